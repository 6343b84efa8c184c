"""Review 62: numerical hard cases against the float64 twins (pre-integration's twin, subnormal TF
opacities, traversed options given bools)."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march import march
from rcq.march.march_ref import march_ref, preintegral_ref
from rcq.optics.transfer import LinearTF, WindowTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import Grid
from rcq.volume.preintegrate import segment_ref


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


def test_preintegral_twin_agrees_with_direct_integration(rng):
    """The twin's pre-integral (closed-form optical depths, integration by parts) against
    `segment_ref`'s brute-force 5e4-point sums, on random segments of a random linear TF, equal ends and
    ends exactly at control points included: measured 5e-12 to 3e-11 (Lambda 0.25 to 4)."""
    tf = LinearTF(np.c_[np.linspace(0, 10, 6), rng.uniform(0, 1, (6, 3)), rng.uniform(0, 0.9, 6)])
    for lam in (0.25, 1.0, 4.0):
        s_f, s_b = rng.uniform(-1, 11, 20), rng.uniform(-1, 11, 20)
        s_b[:5] = s_f[:5]
        s_f[5:10] = tf.points[rng.integers(0, 6, 5), 0]
        s_b[10:15] = tf.points[rng.integers(0, 6, 5), 0]
        C, alpha = preintegral_ref(tf, s_f, s_b, lam)
        for k in range(s_f.size):
            C_k, a_k = segment_ref(tf, float(s_f[k]), float(s_b[k]), lam, points=50_000)
            assert abs(alpha[k] - a_k) < 1e-8 and np.abs(C[k] - C_k).max() < 1e-8, (lam, k)


def _random_tf(rng):
    K = int(rng.integers(2, 7))
    x = np.cumsum(rng.uniform(0.15, 0.4, K)) - 0.3  # spaced: the kernel's quadrature error stays ~1e-4
    return LinearTF(np.c_[x, rng.uniform(0, 1, (K, 3)), rng.uniform(0, 0.9, K)])


def test_preintegrated_march_agrees_with_its_float64_twin_on_random_inputs(rng):
    """`march_ref` had no `preintegrated` branch: with order='preintegrated' it marched post-classified
    (a point sample per segment), so the pre-integrated kernel had no twin. Now the twin pre-integrates each
    table entry itself (`preintegral_ref`) and looks it up bilinearly on the kernel's grid of values. Fresh
    random grids, TFs (2 to 6 points), rays, rates f = 0.5, 1, 2 and tables (auto, 16, 64 entries):
    measured max |C - C_ref| 2.4e-6 to 1.2e-4 and |T - T_ref| below 1.7e-5 (the kernel's 64-point midpoint
    quadrature of each entry: second order, ~1/f^2). The check's power, on a 16-entry table: the twin
    with front and back swapped differs by 0.047 (f = 1) to 0.127 (f = 0.5), shifted by half an entry by
    0.116 to 0.141. Before, the old `march_ref` (post-classified) against the kernel on such a case: 0.39
    (f = 0.5), 0.20 (f = 1), 0.055 (f = 2) in C. (Session 36: one random grid and TF a run, not three, each
    rate on it: the faults above are 0.047 to 0.39 on any draw, 400 times the bound's margin; fresh draws
    come from the ``rng`` fixture's seed each run.)"""
    for _ in range(1):
        tf = _random_tf(rng)
        grid = _grid(rng.uniform(0, 1, (10, 10, 10)))
        o, d = _rays(rng, 100)
        for f in (0.5, 1.0, 2.0):
            opts = RaycastOptions(tf=tf, order="preintegrated", termination=0.0, samples_per_voxel=f,
                                  preintegration_table=int(rng.choice([0, 16, 64])))
            C, T, C_ref, T_ref = _kernel_and_twin(grid, opts, o, d)
            assert np.abs(C - C_ref).max() < 1e-3 and np.abs(T - T_ref).max() < 1e-3, (tf.points, f, opts)
            assert C_ref.max() > 0.05 and T_ref.min() < 0.9  # the rays see the medium


def test_preintegrated_march_twin_hard_cases():
    """Hard cases, kernel against twin: data that are exactly the TF's control points (on the table's grid
    of values: points at multiples of 1/16, a 17-entry table), half the grid one constant value (equal front
    and back values, the 0/0 of pre-integration), an opaque plateau (opacity 1 from 0.75 on: the entry's
    colour is the wall's), rays grazing an edge of the box (chords down to 0: zero-length and sliver
    segments), f = 0.5 and 64 and a thick TF per a short opacity unit. Measured max |C - C_ref|: 3.2e-5
    (control points), 2.4e-4 (f = 0.5), 1.1e-6 (f = 64), 6.9e-3 (opaque: the kernel puts the wall at a
    sub-segment's midpoint, first order in 1/64), 1.1e-4 (opacity unit h/17), 9.5e-4 (a window TF,
    whose jumps the kernel integrates to first order); T within 5e-5 (the window's 9.5e-4). Before: no
    twin (`march_ref` marched these post-classified)."""
    pts = np.array([[0.0, 0.1, 0.2, 0.9, 0.0], [0.25, 0.9, 0.3, 0.1, 0.3], [0.5, 0.2, 0.9, 0.4, 0.05],
                    [0.75, 1.0, 1.0, 0.0, 0.8], [1.0, 0.3, 0.3, 0.3, 0.2]])
    rng = np.random.default_rng(62)
    q = pts[rng.integers(0, 5, (12, 12, 12)), 0]
    q[:, :, :6] = 0.75
    q[0, 0, 0], q[-1, -1, -1] = 0.0, 1.0  # the data's range [0, 1]: the table's values are i / 16
    o, d = _rays(rng, 200)
    # grazing the box's edge x = y = 1 (world): chords from 0 to about 1e-3
    g = np.linspace(0.0, 1e-3, 40)
    o_graze = np.c_[1.0 - g, np.full(40, 1.0), np.full(40, -3.0)]
    d_graze = np.tile([0.0, 0.0, 1.0], (40, 1))
    o, d = np.vstack([o, o_graze + [[0.0, -1e-7, 0.0]]]), np.vstack([d, d_graze])
    opaque = pts.copy()
    opaque[3:, 4] = 1.0
    tf, window = LinearTF(pts), WindowTF(0.3, 0.45, color=(1.0, 0.5, 0.2), alpha=0.8, outside_color=(0, 0, 1))
    cases = [("control points", q, tf, {"preintegration_table": 17}, 1e-4),
             ("control points f=0.5", q, tf, {"preintegration_table": 17, "samples_per_voxel": 0.5}, 1e-3),
             ("control points f=64", q, tf, {"preintegration_table": 17, "samples_per_voxel": 64.0}, 1e-4),
             ("opaque plateau", q, LinearTF(opaque), {"preintegration_table": 17}, 2e-2),
             ("short opacity unit", q, tf, {"preintegration_table": 17, "opacity_unit_distance": 0.01}, 1e-3),
             # a window's jumps: the kernel's quadrature is first order there, at most the jump in
             # kappa (-ln 0.2 = 1.6) over 64 sub-segments (preintegrate's docstring): 0.025
             ("window", rng.uniform(0, 1, (12, 12, 12)), window, {}, 0.025)]
    for name, data, tf, kw, tol in cases:
        opts = RaycastOptions(tf=tf, order="preintegrated", termination=0.0, **kw)
        C, T, C_ref, T_ref = _kernel_and_twin(_grid(data), opts, o if "f=64" not in name else o[::8],
                                              d if "f=64" not in name else d[::8])
        assert np.all(np.isfinite(C)) and np.all(np.isfinite(C_ref)), name
        err_c, err_t = np.abs(C - C_ref).max(), np.abs(T - T_ref).max()
        assert err_c < tol and err_t < max(tol, 1e-4), (name, err_c, err_t)


def _flush_render(scene, a, **kw):
    import warnings

    scene.integrator().set_options(tf=LinearTF([[0, 1, 1, 1, a], [1, 1, 1, 1, a]]), termination=0.0, **kw)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        img = np.array(mi.render(scene, spp=1))
    said = [str(w.message) for w in caught if "smallest normal" in str(w.message)]
    return float(img[..., :3].max()), said


def test_opacities_that_the_kernel_flushes_to_zero_are_said():
    """A TF opacity below float32's smallest normal (1.18e-38), or whose step's optical depth
    -ln(1 - alpha) h/(f u) is, rendered as exactly 0 without a word: the kernel flushes subnormal numbers to
    0. Steps: a black-background 8^3 grid of value 0.5, a linear TF of constant opacity a, colour 1.
    Measured (post): a = 0 renders 0; the largest subnormal 0 at f = 1 and 4 (exact: 9.4e-38); the smallest
    normal 9.4e-38 at f = 1 (exact) and 0 at f = 4; pre-integrated (its table sums a 64th of a step at a
    time), 4 x the smallest normal renders 0 at f = 1, 64 x renders 6.0e-36 at f = 1 and 0 at f = 4. Now
    each case rendered 0 in error warns, naming the control point, the step's optical depth and the
    smallest opacity that renders; every other case says nothing (a = 0 included)."""
    from tests.conftest import grid_scene

    tiny = float(np.finfo(np.float32).tiny)
    sub = float(np.nextafter(np.float32(tiny), np.float32(0)))
    scene = mi.load_dict(grid_scene(np.full((8, 8, 8), 0.5, np.float32),
                                    integrator={"type": "raycast", "tf": "linear", "tf_points": "0 1 1 1 0.5"}))
    for order, a, f, zero in [("post", 0.0, 1, True), ("post", sub, 1, True), ("post", sub, 4, True),
                              ("post", tiny, 1, False), ("post", tiny, 4, True), ("post", 4 * tiny, 4, False),
                              # review72: the linear TF's table takes a constant entry as one piece, not 64,
                              # and flushes where post does (4 x tiny at f = 1 rendered 0, 64 x tiny at f = 4)
                              ("preintegrated", 4 * tiny, 1, False), ("preintegrated", 64 * tiny, 1, False),
                              ("preintegrated", 64 * tiny, 4, False), ("preintegrated", tiny, 4, True)]:
        top, said = _flush_render(scene, a, order=order, samples_per_voxel=f)
        assert (top == 0.0) == zero, (order, a, f, top)
        if a and zero:
            assert len(said) == 1 and "control point 1 (value 0)" in said[0] and "renders as exactly 0" in said[0]
        else:
            assert not said, (order, a, f, said)
            assert a == 0.0 or abs(top - 8 * a) < 1e-3 * 8 * a  # 8 voxels of opacity a, exactly
    # the advice holds: the opacity it names as the least that renders does
    _, said = _flush_render(scene, tiny, order="post", samples_per_voxel=4)
    least = float(said[0].rsplit("at least ", 1)[1])
    top, said = _flush_render(scene, least * 1.001, order="post", samples_per_voxel=4)
    assert top > 0.0 and not said
    # a rate set through mi.traverse is checked as well (the warning comes with the render's plan)
    import warnings

    _flush_render(scene, tiny, order="post", samples_per_voxel=1)
    params = mi.traverse(scene)
    params["integrator.samples_per_voxel"] = 4.0
    params.update()
    with pytest.warns(UserWarning, match=r"control point 1 .*samples_per_voxel=4\) an optical depth of 2\.9"):
        warnings.simplefilter("always")
        assert float(np.array(mi.render(scene, spp=1)).max()) == 0.0
