r"""review238: what last session's users found refused, made to work or refused with what to do.

1. ``rcq compare -s/--sensor``: a scene with several sensors was tested on its first sensor alone (a NOTE); now
   ``-s N`` picks the sensor for both rcq's render and volpath's, an index out of range names the number of sensors.
2. Physical mode's single scattering refused the ``rayleigh`` and ``blendphase`` phase functions; now their values
   come from their formulas (Mitsuba's ``src/phase/rayleigh.cpp``, ``blendphase.cpp``), in the kernel and in the
   float64 twin (which shares no code with it), checked against ``volpath`` by ``rcq compare``.
3. ``DEVICE_ENTRIES`` (review217): ``tf_gradient`` converted the replay's entries' adjoint to ``mi.Float`` whatever
   path ``tf_adjoint`` then took, so where it took its NumPy branch (no fused walk: ``FUSED_WALK`` off, a leveled
   table without ``LEVELED_FUSED``, ``method`` "lanes" or "pieces") the arrays were copied to NumPy there again;
   now it hands NumPy where the NumPy branch reads them (the code before), the same values.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"


# -- 4. DEVICE_ENTRIES' False path and tf_gradient's NumPy branch ----------------------------------------------------
def _tf_grads(scene):
    """A user's gradient (examples/fit_tf.py's): ``mi.render`` with the params, ``dr.backward`` of the image's sum,
    the TF's control-point colours' and opacities' gradients (NumPy)."""
    params = mi.traverse(scene)
    kc = [k for k in params.keys() if k.endswith("tf_points_color")][0]
    ka = [k for k in params.keys() if k.endswith("tf_points_alpha")][0]
    dr.enable_grad(params[kc], params[ka])
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    dr.backward(dr.sum(dr.sum(img[..., :3] * mi.TensorXf(np.array([0.3, 1.0, 0.6], np.float32)))))
    return np.array(dr.grad(params[kc])), np.array(dr.grad(params[ka]))


@pytest.mark.parametrize("fused", [True, False])
def test_device_entries_off_and_on_give_the_same_tf_gradient(rng, monkeypatch, one_thread, fused):
    """A user fits a 4-point TF with ``order="preintegrated"`` (mi.render, dr.backward). DEVICE_ENTRIES off (the code
    before review217: NumPy throughout) and on give the same gradient, bit for bit on one thread, with the fused walk
    (the device branch: the same entries in the same order, the same float32 values) and without it (FUSED_WALK off:
    tf_adjoint's NumPy branch either way). And where tf_adjoint reads NumPy, tf_gradient hands it NumPy (a spy on
    tf_adjoint's ``g``): before, with DEVICE_ENTRIES on it handed a ``mi.Float`` that the NumPy branch copied back
    (checked to fail so: the spy saw ``Float`` with FUSED_WALK off)."""
    from rcq.volume import preintegrate as P

    monkeypatch.setattr(P, "FUSED_WALK", fused)
    data = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0  # the range's ends exactly
    integrator = {"type": "raycast", "tf": "linear", "tf_points": PTS, "order": "preintegrated",
                  "preintegration_table": 64}
    seen = []
    orig = P.tf_adjoint

    def spy(*a, **k):
        seen.append(type(a[5]).__name__)
        return orig(*a, **k)

    monkeypatch.setattr(P, "tf_adjoint", spy)
    out = {}
    for on in (False, True, False):
        monkeypatch.setattr(P, "DEVICE_ENTRIES", on)
        seen.clear()
        out.setdefault(on, []).append(_tf_grads(mi.load_dict(grid_scene(data, integrator=integrator,
                                                                         res=(16, 16)))))
        assert seen == [("Float" if on and fused else "ndarray")], (on, fused, seen)
    (c0, a0), (c1, a1), (c2, a2) = out[False][0], out[True][0], out[False][1]
    assert np.abs(c0).max() > 1e-3 and np.abs(a0).max() > 1e-3
    assert np.array_equal(c0, c2) and np.array_equal(a0, a2)  # (a render's own run-to-run: none on one thread)
    assert np.array_equal(c0, c1) and np.array_equal(a0, a1)
