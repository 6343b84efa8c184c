"""Central-difference gradients of the data, against their float64 twin and a ramp."""

import mitsuba as mi
import numpy as np

from rcq.volume.gradient import gradient, gradient_ref


def _p3(a):
    return mi.Point3f(*np.asarray(a, dtype=np.float32).T)


def test_gradient_matches_twin(rng):
    shape = tuple(int(s) for s in rng.integers(2, 9, 3))
    data = rng.uniform(0, 1, shape).astype(np.float32)
    tex = mi.Texture3f(mi.TensorXf(data[..., None]), use_accel=False)
    A = rng.normal(size=(3, 3))
    u = rng.uniform(-0.1, 1.1, (3000, 3))
    g = np.array(gradient(tex, _p3(u), shape[::-1], A.tolist()), dtype=np.float64).T
    g_ref = gradient_ref(data, u, A)
    scale = np.abs(A).sum() * max(shape)  # |dv/du| <= N, times |A|
    assert np.abs(g - g_ref).max() < 1e-5 * scale


def test_gradient_of_a_linear_ramp_is_exact():
    # v = 3 i (i: voxel index along x) on 8 voxels over a unit cube scaled
    # to length 2 in x: dv/dx_world = 3 per voxel / (2/8 world per voxel) = 12,
    # away from the clamped border voxels.
    data = np.broadcast_to(3.0 * np.arange(8, dtype=np.float32), (4, 4, 8)).copy()
    tex = mi.Texture3f(mi.TensorXf(data[..., None]), use_accel=False)
    A = np.diag([0.5, 1.0, 1.0])  # world -> unit cube
    u = np.array([[0.4, 0.5, 0.5], [0.6, 0.3, 0.7]])
    g = np.array(gradient(tex, _p3(u), (8, 4, 4), A.tolist())).T
    np.testing.assert_allclose(g, [[12, 0, 0], [12, 0, 0]], rtol=1e-5, atol=1e-5)
