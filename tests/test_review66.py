"""Review 66: the pre-integration table's accuracy on thick, steep TFs, against its float64 twin."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march import march
from rcq.march.march_ref import march_ref, preintegral_ref
from rcq.optics.transfer import LinearTF, WindowTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import Grid
from rcq.volume.preintegrate import build_table

PLAIN = np.array([[0, 0, 0, 0, 0], [0.3, 1, 0.5, 0, 0.2], [0.6, 0.2, 1, 0.3, 0.6], [1, 0, 0, 1, 0.9]], float)
#: red to green over 1e-6 in value, opacity 0 to 0.9
STEEP = np.array([[0, 1, 0, 0, 0], [0.5, 1, 0, 0, 0], [0.5 + 1e-6, 0, 1, 0, 0.9], [1, 0, 1, 0, 0.9]], float)


def _grid(data):
    M = np.eye(4)
    M[:3, :3] *= 0.5
    M[:3, 3] = 0.5  # world [-1, 1]^3 -> the unit cube
    grid = Grid(data=np.asarray(data, np.float32), to_local=M)
    grid.store()
    return grid


def _rays(rng, n):
    o = rng.normal(size=(n, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _kernel_and_twin(grid, opts, o, d):
    C, T, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                    mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    C_ref, T_ref = march_ref(grid, opts, o, d)
    return np.array(C, np.float64).T, np.array(T, np.float64), C_ref, T_ref


def _random_tf(rng):
    x = np.unique(np.r_[0.0, np.sort(rng.uniform(0, 1, rng.integers(1, 6))), 1.0])
    return LinearTF(np.hstack([x[:, None], rng.uniform(0, 1, (len(x), 4))]))


def _table_error(tf, lam, n=32):
    T = np.array(build_table(tf, 0.0, 1.0, n, lam), np.float64).reshape(-1, 4)
    v = np.arange(n) / (n - 1)
    C, A = preintegral_ref(tf, np.repeat(v, n), np.tile(v, n), lam)
    return np.abs(T[:, :3] - C).max(), np.abs(T[:, 3] - A).max()


def _gl4_transmittance_error(x_max):
    """The largest error of the 4-point Gauss-Legendre mean of e^(-x t) over t in [0, 1] against its exact value
    (1 - e^-x) / x, over depths x up to ``x_max``: what the table's S of a sub-piece of depth x (its optical depth
    linear in t) can miss. 0 below x = 2 (< 1e-6), 6.9e-4 at x = 10, 6.2e-3 at 20, at most 0.0146 (x = 48)."""
    xs, ws = np.polynomial.legendre.leggauss(4)
    x = np.geomspace(1e-3, max(x_max, 1e-3), 4000)[:, None]
    s_gl = (0.5 * ws * np.exp(-x * 0.5 * (xs + 1))).sum(axis=1)
    return float(np.abs(s_gl + np.expm1(-x[:, 0]) / x[:, 0]).max())


def test_table_entries_agree_with_the_twins_preintegral_on_thick_and_steep_tfs(rng):
    """Every entry of a 32^2 table (values 0 .. 1) against `preintegral_ref` (closed form per affine piece of
    the TF), the step's length Lambda in opacity units: 6.25e4 is a 1/16 voxel at an opacity unit of 1e-6.
    The table took 64 midpoint sub-steps, first order where a sub-step holds a steep ramp or becomes opaque
    (and a control point rounded to a sub-step's wrong side bent it). Measured max |C - C_ref| (64^2 table),
    before -> after: plain TF at Lambda 6.25e4 0.024 -> 5e-4; steep TF (red to green over 1e-6, opacity 0
    to 0.9) at Lambda 2 (f = 0.5) 0.030 -> 2e-5 (alpha 0.030 -> 2e-6); the steep TF at Lambda 6.25e4 0.43
    -> 0.013; a window at Lambda 1 0.016 -> 2e-6; random TFs up to 0.048 -> 8e-4 (alpha 0.023 -> 1e-5). Now
    the table is cut at the TF's control points and each piece is integrated in closed form (optical depth)
    and by parts (colour)."""
    steep, plain = LinearTF(STEEP), LinearTF(PLAIN)
    window = WindowTF(0.4, 0.45, color=(1, 0.5, 0.2), alpha=0.7)
    cases = [("plain thick", plain, 6.25e4, 3e-3, 1e-5), ("steep f=0.5", steep, 2.0, 1e-3, 1e-4),
             ("steep thick", steep, 6.25e4, 0.05, 1e-5), ("window", window, 1.0, 1e-4, 1e-4),
             ("plain f=1", plain, 1.0, 2e-4, 1e-5)]
    # Random TFs: 5e-3 in colour, plus what the table's 4-point Gauss-Legendre mean of the transmittance can miss
    # on its thickest sub-piece. A sub-piece is at least 1/M wide (M = 64, preintegrate._build_table_linear), so
    # at Lambda kappa_max / M > 5 (kappa_max = -ln(1 - the TF's largest opacity)) its depth x is no longer
    # small, and the piece's colour, c_a + (c_b - c_a) S by parts, is off by |c_b - c_a| |S_GL - S| <=
    # _gl4_transmittance_error(x) (0 below x = 2, 7e-4 at 10, 0.0146 at most, at x = 48). Measured over 2600
    # random TFs (seeds 0 to 649): the error's median 6e-7, its 99th percentile 7.7e-4, at most 1.4e-4 where
    # x < 8, but the thick ones reach 8.3e-3 (seed 339: Lambda 930, x = 45) and 6.3e-3 (seed 205: Lambda 766,
    # x = 31), which failed the flat 5e-3 this test had (seed 28: 4.4e-3 at x = 46, 2.4e-4 with M = 256: the
    # sub-pieces' 1/M floor is the cause); each measured error is at most 0.43 of its bound. The old 64 uniform
    # midpoint sub-steps (0.048 on random TFs, the docstring) still fail it: the bound is at most 0.0196.
    for i in range(4):
        tf, lam = _random_tf(rng), float(10 ** rng.uniform(-2, 3))
        kappa_max = -np.log1p(-min(float(np.clip(tf.points[:, 4], 0, 1).max()), 1 - 1e-12))
        cases.append((f"random {i}", tf, lam, 5e-3 + _gl4_transmittance_error(lam * kappa_max / 64), 1e-4))
    for name, tf, lam, tol_c, tol_a in cases:
        err_c, err_a = _table_error(tf, lam)
        assert err_c < tol_c and err_a < tol_a, (name, lam, err_c, err_a)


# slow tier (session 36): 1.3 s cold; the default run keeps the fault this guards (the table's 64 midpoint sub-steps
# on steep and thick TFs) entry by entry against the twin's preintegral, the same TFs and depths, in
# ::test_table_entries_agree_with_the_twins_preintegral_on_thick_and_steep_tfs, and the preintegrated march
# against march_ref on random data in
# tests/test_review72.py::test_short_segments_through_dense_random_data_agree_with_the_twin
@pytest.mark.slow
def test_preintegrated_march_agrees_with_its_twin_on_steep_walls():
    """Kernel against twin (`march_ref`, the same 64-entry table grid), order='preintegrated', 200 random
    rays through a 12^3 grid of random values in [0, 1], termination 0. Measured max |C - C_ref|, before ->
    after: plain TF at an opacity unit of 1e-6: 5.9e-3 -> 9.3e-6; the steep TF (red to green over 1e-6 in
    value, opacity 0 to 0.9) at f = 0.5: 0.023 -> 1.5e-5 (T 0.023 -> 3.6e-6); the steep TF at an opacity
    unit of 1e-6: 0.36 -> 0.015 (the twin's own 24-point quadrature of a wall that turns opaque within
    1e-6 in value is coarse there too)."""
    rng = np.random.default_rng(66)
    grid = _grid(rng.uniform(0, 1, (12, 12, 12)))
    o, d = _rays(rng, 200)
    cases = [("plain thick", PLAIN, {"opacity_unit_distance": 1e-6}, 5e-3),
             ("steep f=0.5", STEEP, {"samples_per_voxel": 0.5}, 2e-3),
             ("steep thick", STEEP, {"opacity_unit_distance": 1e-6}, 5e-2)]
    for name, pts, kw, tol in cases:
        opts = RaycastOptions(tf=LinearTF(pts), order="preintegrated", termination=0.0, preintegration_table=64,
                              **kw)
        C, T, C_ref, T_ref = _kernel_and_twin(grid, opts, o, d)
        assert np.all(np.isfinite(C)), name
        err_c, err_t = np.abs(C - C_ref).max(), np.abs(T - T_ref).max()
        assert err_c < tol and err_t < 1e-4, (name, err_c, err_t)
