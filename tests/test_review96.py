r"""review96 (issue 17, goal 3): the backward pass of ``mi.render(scene, params)`` + ``dr.backward`` no longer reads
the scene again and again, waits for its own kernels, or evaluates a sum nobody reads.

On the sphere of ``benchmarks/grad_cost_shaped.py`` (256^2, physical absorption), the backward pass
(``RaycastIntegrator.render_backward``) read the scene's media 7 times (``VolumeRenderer.grids``: each a
traversal of every medium and a read-back of its albedo to the host for the key) and the camera's world
transform once (``_camera_pose``, for the camera-outside check's key): 8 read-backs of JIT values with
``np.array``, each of which waits for every kernel in flight (in cProfile, 4.5 ms a backward in ``np.array``,
nearly all the camera's, read after the splat's adjoint had been launched). And it took the padded grid's gradient to
the scene's tensor as ``dr.backward_from(dr.sum(padded_array * padded_grad))``, whose primal (the padded
gather's values times the gradient, summed: a kernel and two reductions) nobody reads. Now the media are read
once a backward pass (``VolumeRenderer.held_grids``), the camera's matrix still once (review96 read it once per
JIT variable, but a cache hit skipped the read that, on a miss, ran the kernels scheduled by then: a frame's
kernels depended on the cache's history, and tests/test_review7.py's kernel-reuse tests failed in 1 to 3 of 8
runs under pytest-xdist; the lead took the cache out), and the padded gradient is given to the padded
array's AD variable directly (``dr.accum_grad`` + ``dr.traverse``): 30 kernels where there were 34, the same
gradient bit for bit (the kept state's key semantics: tests/test_review71, 83, 87, 95).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq.renderer
from rcq.volume.lookup import fold_padding_ref

W, H, SEED = 12, 10, 3
DATA = "medium_shape.interior_medium.sigma_t.data"
RES = (8, 10, 9)  # (X, Y, Z) of the (Z, Y, X) = (9, 10, 8) data


def _data():
    rng = np.random.default_rng(5)
    data = rng.uniform(0, 1, (9, 10, 8)).astype(np.float32)
    data[0, 0, 0] = 0.0  # a zero voxel at a corner of the grid (its padding's copies fold onto it)
    return data


def _scene():
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.4, 0.5, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": {"type": "sphere", "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                        "to_world": T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8])
                        .scale(1.6)}}},
    })


def _weights():
    return mi.TensorXf(np.random.default_rng(2).uniform(0, 1, (H, W, 3)).astype(np.float32))


class _CountingNumpy:
    """rcq.renderer's ``np`` with its ``array`` counting the Dr.Jit values it reads back to the host."""

    def __init__(self):
        self.reads = []

    def array(self, value, *a, **k):
        if dr.is_array_v(value):
            self.reads.append(type(value).__name__)
        return np.array(value, *a, **k)

    def __getattr__(self, name):
        return getattr(np, name)


def test_the_backward_pass_reads_the_media_once_and_waits_for_no_kernel(monkeypatch):
    """A user renders with ``mi.render(scene, params)`` and calls ``dr.backward``. Before, the backward pass
    traversed the medium 7 times (``volume_shapes``, the first step of ``grids``, counted) and read 8 Dr.Jit
    values back to the host (7 albedos, 1 camera matrix); now 1 traversal and 1 read-back (the albedo, for the
    scene's key, before any kernel of the backward pass; review96 left the camera matrix's too, which review139 took
    away: the render of the same rays checked the camera), none since review227 (the albedo's variable read by the
    render's key, kept). The camera's matrix is read anew where
    ``params.update()`` set a new pose (a new variable): a camera check keyed on the new pose."""
    scene = _scene()
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=SEED)
    dr.eval(img)
    shapes = [0]
    volume_shapes = rcq.renderer.volume_shapes

    def counted(*a, **k):
        shapes[0] += 1
        return volume_shapes(*a, **k)

    counting = _CountingNumpy()
    monkeypatch.setattr(rcq.renderer, "volume_shapes", counted)
    monkeypatch.setattr(rcq.renderer, "np", counting)
    dr.backward(dr.sum(img * _weights(), axis=None))
    monkeypatch.undo()
    assert shapes[0] == 1
    # the albedo (review96 read the camera's pose too; since review139 the replay of the render's kept rays does
    # not check the camera again: that render checked the same scene, sensor and pose); since review227 not the
    # albedo either (rcq.renderer.HOLD_CONSTANT_READS: read once per variable, by the render's key before)
    assert sorted(counting.reads) == ([] if rcq.renderer.HOLD_CONSTANT_READS else ["Float"]), counting.reads
    assert np.abs(np.array(dr.grad(params[DATA]))).max() > 0
    # a new pose: read (a new variable), so that the camera check sees where the camera is now
    renderer = scene.integrator().renderer
    before = len(renderer._camera_checked)
    params["sensor.to_world"] = mi.ScalarTransform4f().look_at(origin=[0.3, 0.5, 3.4], target=[0, 0, 0],
                                                              up=[0, 1, 0])
    params.update()
    dr.eval(mi.render(scene, seed=SEED))
    assert len(renderer._camera_checked) == before + 1


def test_the_padded_gradient_is_folded_without_a_sum_over_the_padded_grid(monkeypatch):
    """The data gradient of the sphere's image: the backward pass sums nothing over the padded grid (14 x 16
    x 15 = 3360 elements here; before, one ``dr.sum`` of the padded array times its gradient: on the 256^2 sphere a
    kernel and two reductions, 0.2 ms), and the tensor's gradient is the replay's padded gradient folded onto the voxels
    that each padded element copies by NumPy's own edge padding in float64 (``fold_padding_ref``: ``np.pad`` of
    the indices, ``np.add.at``): within float32 rounding of the scatter-adds' sums (rtol 1e-6 of the largest).
    (review305's pairs, where the replay takes its packet flush, are summed straight into the tensor, no padded
    gradient: ``PHYSICAL_FOLDED``, checked by tests/test_review305.py; pinned off here, the padded path this test is
    about, which every other flush takes.)"""
    from rcq.march import adjoint as A

    monkeypatch.setattr(A, "PHYSICAL_FOLDED", False)
    scene = _scene()
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    padded = []
    unwrap = rcq.renderer.Replay.unwrap

    def kept(self, state):
        out = unwrap(self, state)
        padded.append(self.cells)
        return out

    monkeypatch.setattr(rcq.renderer.Replay, "unwrap", kept)
    img = mi.render(scene, params, seed=SEED)
    dr.eval(img)
    n = (RES[0] + 6) * (RES[1] + 6) * (RES[2] + 6)
    sums = []
    dr_sum = dr.sum

    def counted(value, *a, **k):
        if dr.is_array_v(value) and dr.width(value) == n:
            sums.append(n)
        return dr_sum(value, *a, **k)

    monkeypatch.setattr(dr, "sum", counted)
    dr.backward(dr.sum(img * _weights(), axis=None))
    monkeypatch.undo()
    grad = np.array(dr.grad(params[DATA]), dtype=np.float64).ravel()
    assert sums == []
    assert len(padded) == 1 and dr.width(padded[0]) == n
    expected = fold_padding_ref(np.array(padded[0], dtype=np.float64), RES)
    assert np.abs(expected).max() > 0
    np.testing.assert_allclose(grad, expected, rtol=0, atol=1e-6 * np.abs(expected).max())
