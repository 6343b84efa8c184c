r"""A user's review of the one-pass TF adjoint, the pre-classified adjoint at the flush (``pre_direct``,
``_padded_values``), the many-point TF search and the shared skip cache, through ``mi.render`` as a Mitsuba
user calls it (helpers and tolerances of ``tests/test_review3.py``: gradients of :math:`\sum w\cdot I` by
``dr.backward`` through ``mi.render(scene, params, seed_grad=SG)``, central differences at ``seed=SG``).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer
from tests.test_review3 import ALPHA, COLOR, FD_TOL, PTS, _blob, _fd, _grad, _persp, _rel, _scene, _weights

SECOND = _persp((12, 10), origin=(-3, 1, 3))


def test_pre_phong_gradient_of_the_second_sensor_is_its_images_derivative():
    """``order="pre"`` shades each voxel once, for one view direction. The image of ``mi.render(scene,
    sensor=1)`` takes the first sensor's (Mitsuba's ``sample`` is not told the sensor; rendering from the
    rendered sensor's is tests/test_review4.py's xfail: overriding ``render`` loses Ctrl-C), while its
    gradient took sensor 1's: the gradient was 3.2e-2 off the image's central differences (so a multi-view
    ``rcq fit`` of a pre-classified Phong scene followed the derivative of other images than those it
    compared). Now both take the first sensor's: to FD_TOL. The post-classified order shades per sample
    from the ray itself and was right already; the first sensor's gradient stays right."""
    integrator = {"tf": "linear", "tf_points": PTS, "termination": 0.0, "order": "pre", "shading": "phong"}
    two = _scene(_blob(), integrator, sun=True, sensor2=SECOND)
    keys = [COLOR, ALPHA]
    for sensor in (1, 0):
        w = _weights(two, sensor=sensor)
        g = _grad(two, keys, w, sensor=sensor)
        entries = np.argsort(-np.abs(g))[:3]
        fd = _fd(two, keys, w, entries, sensor=sensor)
        assert np.abs(fd).max() > 1.0
        assert np.abs(g[entries] - fd).max() < FD_TOL * np.abs(fd).max(), sensor


# slow tier (session 36): [none-trilinear] and [none-goss]; the default run keeps the one read across TF changes in
# [phong-trilinear] (which also checks the reads again on a diffuse or light change)
@pytest.mark.parametrize("shading, interpolation", [pytest.param("none", "trilinear", marks=pytest.mark.slow),
                                                    ("phong", "trilinear"),
                                                    pytest.param("none", "goss", marks=pytest.mark.slow)])
def test_a_tf_fit_reads_the_voxels_values_once(shading, interpolation, monkeypatch):
    """``VolumeRenderer._padded_values`` keeps the padded voxels' values (and Phong factors) while the grid,
    lights, view and shading stay: a TF fit changes only the TF, so three gradients with three TFs read the
    voxels once. Its key held the whole classification key, the TF's points included, so every iteration of
    a fit read them again (3 reads; on the MNI scan a pass over 8.7 M voxels with their gradients per
    iteration). A change of what they depend on still reads them again (the diffuse coefficient, the
    light), and each gradient equals a fresh scene's with the same values (no stale entry)."""
    calls = []
    real = rcq.renderer.voxel_values
    monkeypatch.setattr(rcq.renderer, "voxel_values", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "order": "pre", "shading": shading,
                         "interpolation": interpolation}, sun=True)
    w = _weights(d)
    scene = mi.load_dict(d)

    def alphas(it):
        return mi.Float((np.array([0.05, 0.5, 0.6, 0.7]) * (0.9 - 0.2 * it)).astype(np.float32))

    def fresh(it, **changes):
        s = mi.load_dict(d)
        p = mi.traverse(s)
        p[ALPHA] = alphas(it)
        for k, v in changes.items():
            p[k] = v
        p.update()
        return _grad(d, [COLOR, ALPHA], w, scene=s)

    for it in range(3):
        params = mi.traverse(scene)
        params[ALPHA] = alphas(it)
        params.update()
        g = _grad(d, [COLOR, ALPHA], w, scene=scene)
    assert len(calls) == 1
    assert _rel(g, fresh(2)) < 1e-5
    if shading == "phong":
        for key, value in (("integrator.diffuse", mi.Float(0.25)), ("sun.irradiance.value", mi.Color3f(0.4, 2, 0.9))):
            calls.clear()
            params = mi.traverse(scene)
            params[key] = value
            params.update()
            g = _grad(d, [COLOR, ALPHA], w, scene=scene)
            assert len(calls) == 1, key  # read again (a fresh scene's renderer reads its own below)
            assert _rel(g, fresh(2, **{"integrator.diffuse": mi.Float(0.25)}, **(
                {"sun.irradiance.value": value} if key.startswith("sun") else {}))) < 1e-5, key


def test_an_optimisers_opacity_just_above_1_is_named_with_its_digits():
    """An Adam step leaves an opacity at 1.0000033; params.update(opt) refused it, rightly, saying "alpha must
    lie in [0, 1] (got 1)": a value inside the range as shown. Now the digits that put it outside are shown;
    values that :g shows outside the range keep their short form (the README's "got 1.5")."""
    from rcq.errors import OptionError

    scene = mi.load_dict(_scene(_blob(8), {"tf": "linear", "tf_points": PTS}))
    params = mi.traverse(scene)
    for value, shown in ((1.0000033, "1.0000033"), (-1e-7, "-1e-07"), (1.5, "1.5")):
        alpha = np.array([0.05, 0.5, 0.6, 0.7], np.float32)
        alpha[1] = value
        params[ALPHA] = mi.Float(alpha)
        with pytest.raises(OptionError, match=r"control point 2 .*alpha must lie in \[0, 1\] \(got ([^)]*)\)") as e:
            params.update()
        got = e.value.args[0].rsplit("(got ", 1)[1].split(")", 1)[0]  # the value, before what follows it
        assert got.startswith(shown) and not 0.0 <= float(got) <= 1.0, got


VOLUME_TF_POINTS = "0 0.2 0.3 0.9 0; 0.5 0.9 0.6 0.1 0.6; 1 1 1 1 0.9"


# slow tier (session 36): [phong] and [pre]; the default run keeps the volume_tf gradient and its refusal in [post]
@pytest.mark.parametrize("extra", [{}, pytest.param({"shading": "phong"}, marks=pytest.mark.slow),
                                   pytest.param({"order": "pre"}, marks=pytest.mark.slow)],
                         ids=["post", "phong", "pre"])
def test_volume_tf_on_the_one_volume_is_the_gradients_tf(extra):
    """``volume_tf`` may give the scene's only volume its own TF: the image is rendered with it (the forward
    plan takes ``for_volume``), but the gradient plan took the integrator's TF, so the data gradient was
    that of another image (1.77 and 0.81 of its largest entry off, post unshaded and Phong) and the
    integrator's TF arrays, which the image does not depend on, got a nonzero gradient silently. Now the data
    gradient equals the one of the same TF put on the integrator (the same kernels: to 1e-6, the threaded
    scatter-adds' order), and a gradient of the integrator's TF is refused naming volume_tf."""
    import json

    from rcq.errors import OptionError

    data_key = "cube.interior_medium.sigma_t.data"
    vt = json.dumps({"cube": {"tf": "linear", "tf_points": VOLUME_TF_POINTS}})
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "volume_tf": vt, **extra}, sun=True)
    same = _scene(_blob(), {"tf": "linear", "tf_points": VOLUME_TF_POINTS, **extra}, sun=True)
    w = _weights(d)
    g = _grad(d, [data_key], w)
    assert np.abs(g).max() > 0.1
    assert _rel(g, _grad(same, [data_key], w)) < 1e-6
    with pytest.raises(RuntimeError) as info:  # by mi.render, before the forward render (tests/test_review25.py)
        _grad(d, [ALPHA], w)
    cause = info.value
    while cause.__cause__ is not None or cause.__context__ is not None:
        cause = cause.__cause__ or cause.__context__
    assert isinstance(cause, OptionError), cause
    assert "integrator.tf_points_alpha, but 'volume_tf' gives the volume 'cube'" in str(cause), cause


def _rss_mib() -> float:
    with open("/proc/self/status", encoding="utf-8") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    pytest.skip("no /proc/self/status")


@pytest.mark.parametrize("order", ["post", "pre"])
def test_a_fitting_loop_does_not_grow(order):
    """12 Adam iterations of a 256-point TF's colours and opacities at 64^2 (mi.render + dr.backward +
    params.update(opt)): the one pass's per-ray rows are 16 B x 256 points x 4096 rays = 16 MiB per
    iteration, so keeping them (or the pre-classified flush's voxel arrays, or a cache entry per TF) would
    add 112 MiB from iteration 5 to 12; measured flat (0 MiB, as over 30), bound 48 MiB. The loss falls (0.832
    of the first at the 12th, both orders; bound 0.9). (Session 34: 12 in place of 30 iterations, 17 and 23 s
    for 30 at a load of 8.)"""
    import gc

    K = 256
    pts = "; ".join(f"{x:.6f} 0.5 0.4 0.3 {0.1 + 0.5 * x:.6f}" for x in np.linspace(0, 1, K))
    d = _scene(_blob(12), {"tf": "linear", "tf_points": pts, "order": order}, sensor=_persp((64, 64)))
    target = mi.TensorXf(np.zeros((64, 64, 3), np.float32))
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.01)
    opt[ALPHA], opt[COLOR] = params[ALPHA], params[COLOR]
    params.update(opt)
    losses, rss = [], []
    for it in range(12):
        img = mi.render(scene, params, seed=it)
        loss = dr.mean(dr.square(img - target))
        dr.backward(loss)
        losses.append(float(np.array(loss).ravel()[0]))
        opt.step()
        opt[ALPHA], opt[COLOR] = dr.clip(opt[ALPHA], 0.0, 1.0), dr.clip(opt[COLOR], 0.0, 1.0)
        params.update(opt)
        gc.collect()
        rss.append(_rss_mib())
    assert losses[-1] < 0.9 * losses[0]
    assert rss[-1] - rss[4] < 48.0, rss
