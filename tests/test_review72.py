"""Review 72: pre-integrated classification's hard cases (a nearly opaque entry's partial segments, the linear
TF's table build)."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march import march
from rcq.march.march_ref import march_ref
from rcq.optics.transfer import LinearTF, WindowTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import Grid

PLAIN = np.array([[0, 0, 0, 0, 0], [0.3, 1, 0.5, 0, 0.2], [0.6, 0.2, 1, 0.3, 0.6], [1, 0, 0, 1, 0.9]], float)


def _grid(data):
    M = np.eye(4)
    M[:3, :3] *= 0.5
    M[:3, 3] = 0.5  # world [-1, 1]^3 -> the unit cube
    grid = Grid(data=np.asarray(data, np.float32), to_local=M)
    grid.store()
    return grid


def _march(grid, opts, o, d):
    C, T, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                    mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    return np.array(C, np.float64).T, np.array(T, np.float64)


def _edge_rays(L, y):
    """Rays at 45 degrees across the box's edge x = 1, z = -1 (world [-1, 1]^3): each enters the face z = -1 at
    x = 1 - L / sqrt(2) and leaves the face x = 1, a chord of length L inside the box."""
    d = np.tile(np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0), (len(L), 1))
    P = np.stack([1.0 - L / np.sqrt(2.0), y, -np.ones(len(L))], 1)
    return P - 3.0 * d, d


def test_a_short_segment_through_a_nearly_opaque_entry_is_not_opaque():
    """A user renders a dense iso window (opacity 0.9999 per voxel, the material filling the box) at the coarse
    rate pre-integration is for, f = 0.5: a whole step's optical depth is 2 (-ln 1e-4) = 18.4, and its table
    entry's float32 opacity 1 - e^-18.4 rounds to exactly 1. Rays that cross the box's edge have one segment,
    shorter than the step (chord L): its optical depth is the entry's scaled by L / dt, so the transmittance is
    exactly (1 - 0.9999)^(L / h) (constant value: the entry is exact, the scaling too). Before, the scaling
    took -ln(1 - 1) and every such ray was opaque: T = 0 and colour 1 where T = 0.946 (L = 0.003 dt) to 6e-8
    (0.9 dt). Now partial segments of a nearly opaque entry take its optical depth from the entries' depths
    (the table keeps them): -ln T within 5e-5 of the exact value of the TF's float32 opacity."""
    grid = _grid(np.full((12, 12, 12), 0.42))
    h = grid.voxel_length
    opts = RaycastOptions(tf=WindowTF(0.4, 0.45, color=(1, 0.5, 0.2), alpha=0.9999), order="preintegrated",
                          termination=0.0, preintegration_table=64, samples_per_voxel=0.5)
    L = np.array([0.003, 0.01, 0.03, 0.1, 0.3, 0.6, 0.9]) * (h / 0.5)
    o, d = _edge_rays(L, np.zeros(len(L)))
    C, T = _march(grid, opts, o, d)
    T_exact = (1.0 - np.float64(np.float32(0.9999))) ** (L / h)  # the kernel's TF holds float32 opacities
    # the optical depth, within the float32 chord's rounding (an ulp of t = 3 is 2.4e-7: 1.3e-5 in depth)
    with np.errstate(divide="ignore"):
        np.testing.assert_allclose(-np.log(T), -np.log(T_exact), atol=5e-5)
    np.testing.assert_allclose(C, (1.0 - T_exact)[:, None] * [1.0, 0.5, 0.2], atol=2e-5)
    # fixed-point compositing codes the same opacity (it took 1 - (1 - alpha)^r of the float32 alpha: 1)
    _, T16 = _march(grid, opts.with_(accumulation_bits=16), o, d)
    np.testing.assert_allclose(T16, T_exact, atol=4e-5)


@pytest.mark.parametrize("name, tf, kw, tol", [
    ("window 0.9999 at f = 0.5", WindowTF(0.3, 0.7, color=(1, 0.5, 0.2), alpha=0.9999), {"samples_per_voxel": 0.5},
     1e-4),
    ("4-point TF, unit h/30", LinearTF(PLAIN), {"opacity_unit_distance": 1 / 6 / 30}, 3e-4),
    ("4-point TF, unit h/1000", LinearTF(PLAIN), {"opacity_unit_distance": 1 / 6 / 1000}, 1e-3),
])
def test_short_segments_through_dense_random_data_agree_with_the_twin(name, tf, kw, tol):
    """Random values in [0, 1] on a 12^3 grid, 200 rays across the box's edge with chords of 0.003 to 1 step
    (one partial segment each), kernel against its float64 twin (`march_ref`, the same 64^2 grid of entries,
    bilinear in the opacity: its depth is -ln sum_k W_k e^-tau_k, from the entries' depths tau_k). Measured
    max |T - T_ref| before -> after: the window (depth 18.4 a step) 0.94 -> 2.9e-5; the 4-point TF (opacity
    up to 0.9 per unit) at an opacity unit of h/30 (depths up to 35 a step) 0.94 -> 9.6e-5, at h/1000 (depths
    up to 1150) 0.91 -> 2.8e-4; there the twin itself was wrong (its float64 alpha is 1 from a depth of 37:
    T_ref 0 where the kernel's T, now, is 0.946)."""
    rng = np.random.default_rng(72)
    grid = _grid(rng.uniform(0, 1, (12, 12, 12)))
    assert grid.voxel_length == pytest.approx(1 / 6)
    opts = RaycastOptions(tf=tf, order="preintegrated", termination=0.0, preintegration_table=64, **kw)
    dt = grid.voxel_length / opts.samples_per_voxel
    o, d = _edge_rays(dt * 10 ** rng.uniform(-2.5, 0, 200), rng.uniform(-0.9, 0.9, 200))
    C, T = _march(grid, opts, o, d)
    C_ref, T_ref = march_ref(grid, opts, o, d)
    assert T_ref.mean() > 0.05, name  # the rays are not all opaque
    assert np.abs(T - T_ref).max() < tol and np.abs(C - C_ref).max() < tol, (name, np.abs(T - T_ref).max())


STEEP = np.array([[0, 1, 0, 0, 0], [0.5, 1, 0, 0, 0], [0.5 + 1e-6, 0, 1, 0, 0.9], [1, 0, 1, 0, 0.9]], float)


def _random_tf_and_length(seed, k):
    """review66's random TF and step draws (its ``_random_tf``, then the length 10^U(-2, 3)), the k-th of them."""
    rng = np.random.default_rng(seed)
    for _ in range(k + 1):
        x = np.unique(np.r_[0.0, np.sort(rng.uniform(0, 1, rng.integers(1, 6))), 1.0])
        pts = np.hstack([x[:, None], rng.uniform(0, 1, (len(x), 4))])
        lam = float(10 ** rng.uniform(-2, 3))
    return pts, lam


RANDOM, RANDOM_LAM = _random_tf_and_length(66, 1)


@pytest.mark.parametrize("name, pts, lam, tol", [
    ("4-point TF, f = 1", PLAIN, 1.0, 6e-6),
    ("4-point TF, f = 8", PLAIN, 0.125, 2e-6),
    ("4-point TF, opacity unit h/100", PLAIN, 100.0, 6e-6),
    ("steep ramp, f = 0.5", STEEP, 2.0, 4e-6),
    ("random TF", RANDOM, RANDOM_LAM, 1e-5),
])
def test_a_linear_tfs_table_agrees_with_the_twin_to_a_few_1e6(name, pts, lam, tol):
    """Every entry of a 32^2 table (values 0 .. 1, a step of lam opacity units) against `preintegral_ref`.
    review66's table cut each entry at 64 uniform points, and a cut of optical depth below 1e-2 took its
    colour by a series that holds the extinction constant across it (first order where the opacity varies
    across it): measured max |C - C_ref| 2.0e-5 (4-point TF, f = 1), 7.5e-6 (f = 8), 7.1e-5 (unit h/100),
    1.3e-5 (the steep ramp), up to 6.3e-4 (a random TF). Now each affine piece is cut by its own depth (at
    most 1 a sub-piece) and the colour weights are Gauss-Legendre means of one_minus_exp at the nodes'
    closed-form depths, exact in the small-depth limit: 2.4e-6, 3.9e-7, 1.8e-6, 1.1e-6, 2.1e-6 (and 5 to 12
    times faster to build, BENCHMARKS.md "review72")."""
    from rcq.march.march_ref import preintegral_ref
    from rcq.volume.preintegrate import build_table

    n = 32
    tf = LinearTF(pts)
    T = np.array(build_table(tf, 0.0, 1.0, n, lam), np.float64).reshape(-1, 4)
    v = np.arange(n) / (n - 1)
    C, A = preintegral_ref(tf, np.repeat(v, n), np.tile(v, n), lam)
    assert A.max() > 0.05
    err_c, err_a = np.abs(T[:, :3] - C).max(), np.abs(T[:, 3] - A).max()
    assert err_c < tol and err_a < 2e-6, (name, err_c, err_a)


def test_a_dense_blocks_silhouette_rendered_preintegrated_is_posts():
    """A user renders a block of material (value 0.42 throughout a 16^3 grid, turned 35 and 25 degrees) through
    an iso window [0.4, 0.45] of opacity 0.9999 per voxel, pre-integrated at f = 0.5, against post at f = 64
    (converged: the value is constant, so each ray's transmittance is (1 - 0.9999)^(chord / h) in both). Rays
    near the silhouette cross a corner or an edge: one segment, shorter than the step. Before, every such
    segment was opaque (a whole step's depth is 18.4, its float32 opacity 1): at 24^2, 4 spp, 26 of the 286
    pixels the block covers were more than 1/255 too bright, up to 0.30 (red 0.75 against 0.446). Now none,
    within 1.8e-7."""
    from tests.conftest import grid_scene

    sensor = {"type": "orthographic",
              "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
              @ mi.ScalarTransform4f().scale([1.9, 1.9, 1]),
              "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 4}}
    rot = mi.ScalarTransform4f().rotate([0, 1, 0], 35) @ mi.ScalarTransform4f().rotate([1, 0, 0], 25)
    tf = {"type": "raycast", "tf": "window", "tf_lo": 0.4, "tf_hi": 0.45, "tf_alpha": 0.9999, "tf_color": "1 0.5 0.2",
          "termination": 0.0}
    data = np.full((16, 16, 16), 0.42, np.float32)

    def render(**kw):
        scene = mi.load_dict(grid_scene(data, integrator={**tf, **kw}, sensor=sensor, to_world=rot))
        return np.array(mi.render(scene, seed=1), np.float64)[..., :3]

    post = render(order="post", samples_per_voxel=64.0)
    pre = render(order="preintegrated", samples_per_voxel=0.5)
    assert (post.max(axis=-1) > 0.0).sum() > 200  # the block covers the frame's middle
    diff = np.abs(pre - post).max(axis=-1)
    assert diff.max() < 1e-4, (int((diff > 1 / 255).sum()), diff.max())


def test_fixed_point_without_opacity_correction_still_marches():
    """review72 hands each segment's optical depth to the fixed-point opacity (for pre-integrated partial
    segments); its first version called the uncorrected rule (every sample a whole voxel's opacity) with it
    too, which took three arguments: fixed point with opacity_correction=false raised TypeError inside the
    loop. Kernel against twin, 12 bits, a 4-point TF (opacities up to 0.18), 50 random rays: within 8 codes
    (measured 2.1)."""
    rng = np.random.default_rng(72)
    grid = _grid(rng.uniform(0, 1, (12, 12, 12)))
    o = rng.normal(size=(50, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (50, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    opts = RaycastOptions(tf=LinearTF(PLAIN * [1, 1, 1, 1, 0.2]), termination=0.0, accumulation_bits=12,
                          opacity_correction=False, samples_per_voxel=0.5)
    C, T = _march(grid, opts, o, d)
    C_ref, T_ref = march_ref(grid, opts, o, d)
    assert T_ref.max() > 0.05 and np.abs(T - T_ref).max() < 2.0**-9 and np.abs(C - C_ref).max() < 2.0**-9
