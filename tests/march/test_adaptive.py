"""error_target: each ray's step from the bound on its quadrature error (rcq.march.adaptive)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import load_scene, render
from rcq.march.adaptive import block_rates, derivative_bounds, step_length
from rcq.march.intervals import local_ray
from rcq.march.march import march
from rcq.march.march_ref import adaptive_step_ref, march_ref
from rcq.march.skip import BLOCK
from rcq.optics.transfer import LinearTF, WindowTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import find_grid, trilinear_ref
from tests.conftest import grid_scene, scene_path

LSB = 1.0 / 255.0


def _rays(rng, n, grid):
    centre = (grid.to_world @ np.array([0.5, 0.5, 0.5, 1.0]))[:3]
    o = rng.normal(size=(n, 3))
    o = centre + 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = centre + rng.uniform(-0.6, 0.6, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _grid(rng, shape=(20, 19, 23)):
    # smooth blobs (so that the bound asks for steps between h/64 and h) and a zero corner
    z, y, x = np.meshgrid(*(np.linspace(0, 1, s) for s in shape), indexing="ij")
    c = rng.uniform(0.3, 0.7, 3)
    data = np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / 0.05)
    data[:6, :6, :6] = 0.0
    T4 = mi.ScalarTransform4f().rotate(rng.normal(size=3).tolist(), float(rng.uniform(0, 90)))
    return find_grid(mi.load_dict(grid_scene(data.astype(np.float32), to_world=T4, scale=3.0)))


def _march(grid, opts, o, d, jitter=None):
    C, T, steps = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                        mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True, jitter=jitter)
    return (None if C is None else np.array(C, np.float64).T), np.array(T, np.float64), np.array(steps)


TFS = {
    "physical": None,
    "linear": LinearTF([[0.0, 0, 0, 0, 0], [0.3, 0.2, 0.5, 0.9, 0.05], [0.7, 1.0, 0.6, 0.2, 0.4],
                        [1.0, 1.0, 1.0, 1.0, 0.8]]),
    "window": WindowTF(0.4, 0.6, color=(1, 0.5, 0.2), alpha=0.3),
}


# slow tier (session 34): the default run keeps the kernel's steps against the float64 twin in a TF mode in
# tests/march/test_adaptive.py::test_step_sequence_matches_the_float64_twin[window] (its jumps: the hard TF case),
# the linear TF's bound in test_bound_holds_against_the_float64_twin[linear]
@pytest.mark.parametrize("mode", [pytest.param("linear", marks=pytest.mark.slow), "physical", "window"])
def test_step_sequence_matches_the_float64_twin(rng, mode):
    # The twin walks the blocks in float64 on its own and solves for the step;
    # the kernel's step shows in its sample count n = ceil((t1 - t0) / dt).
    grid = _grid(rng)
    targets = [0.25 * LSB, 1.0 * LSB, 4.0 * LSB, 16.0 * LSB]
    if mode == "window":
        # its jumps make a first-order bound (J l / 2 per crossing, ~3 crossings per cell): a step
        # above the h/64 clamp needs a target of about 0.3 here, so that the steps differ
        targets = [0.4, 0.7, 1.0, 2.0]
    o, d = _rays(rng, 1500, grid)
    # The twin's walk on the kernel's own float32 ray (its transform is checked elsewhere), so
    # that what differs is the walk and the solve: float32 against float64.
    ak, bk, hit, tn, tf = local_ray(grid.to_local, mi.Point3f(*o.T.astype(np.float32)),
                                    mi.Vector3f(*d.T.astype(np.float32)))
    a, b = (np.array(v, np.float64).T for v in (ak, bk))
    t0, t1 = np.maximum(np.array(tn, np.float64), 0.0), np.array(tf, np.float64)
    active = np.array(hit) & (t1 > t0)
    # a random target of the first three; where every ray of this grid sits at the h/64 clamp there (the steps
    # all equal: nothing of the walk and the solve would be tested; 2 of 31 seeds at 1/4 and 1 LSB), the next
    # larger one
    first = int(rng.integers(0, 3))
    for eps in targets[first:]:
        opts = RaycastOptions(tf=TFS[mode], termination=0.0, error_target=eps, samples_per_voxel=0.5,
                              empty_space_skipping=False)
        dt = adaptive_step_ref(grid, opts, a, b, np.where(active, t0, 0), np.where(active, t1, 0), active)
        if dt[active].min() < 0.9 * dt[active].max():
            break
    C, T, steps = _march(grid, opts, o, d)
    h = grid.voxel_length
    assert dt[active].min() < 0.9 * dt[active].max()  # the steps differ between rays
    assert h / 64 <= dt[active].min() and dt[active].max() <= 2 * h
    n_ref = np.where(active, np.ceil((t1 - t0) / dt), 0)
    assert np.mean(np.abs(steps - n_ref) > 1) < 0.002  # float32 against float64 at a ceil
    # A ray whose walk meets a tie (a probe a nudge past one block plane lands on another: CI seed 946472970,
    # the probe 6e-7 block units before a y plane, so float32 took a sliver block of 2 x 9.56 of bound the
    # float64 walk did not, 1292 samples against 1237) takes either block, as the twin does for directions
    # either side of its own. So each ray's count must lie within the range of the twin's counts over its
    # direction and 4 turned by 2e-6 of it (a probe moves ~6e-6 block units, float32's rounding there ~3e-7;
    # the lengths change by 2e-6, far under the bound's 1e-3 n + 1).
    lo, hi = n_ref.copy(), n_ref.copy()
    for u in rng.normal(size=(2, 3)):
        for sign in (1.0, -1.0):
            bp = b + sign * 2e-6 * np.linalg.norm(b, axis=1, keepdims=True) * u / np.linalg.norm(u)
            dtp = adaptive_step_ref(grid, opts, a, bp, np.where(active, t0, 0), np.where(active, t1, 0), active)
            n_p = np.where(active, np.ceil((t1 - t0) / dtp), 0)
            lo, hi = np.minimum(lo, n_p), np.maximum(hi, n_p)
    assert np.mean(hi - lo > 1e-3 * n_ref + 1) < 0.002  # ties are rare: the turn is not what lets rays pass
    assert np.all((steps >= lo - 1e-3 * lo - 1) & (steps <= hi + 1e-3 * hi + 1))
    C_ref, T_ref = march_ref(grid, opts, o, d)
    tol = 2e-4 if mode != "window" else 1e-3
    assert np.quantile(np.abs(T - T_ref), 0.99) < tol
    if C is not None:
        assert np.quantile(np.abs(C - C_ref).max(axis=1), 0.99) < tol


@pytest.mark.parametrize("options", [
    {},
    {"compositing": "back_to_front"},
    {"accumulation_bits": 12},
    {"jitter": True},
    {"shading": "phong"},
])
def test_skipping_changes_no_bit_with_error_target(options):
    scene = load_scene(scene_path("iso.xml"), res="40")
    r = scene.integrator().renderer
    r.count_samples = True
    scene.integrator().set_options(error_target=LSB, samples_per_voxel=0.5, **options)
    out = {}
    for skip in (False, True):
        r.set_options(empty_space_skipping=skip)
        out[skip] = (np.array(render(scene, seed=2)), float(dr.sum(r.last_steps)[0]))
    assert np.array_equal(out[False][0], out[True][0])
    assert out[True][1] < 0.8 * out[False][1]


# slow tier (session 36): [4.0]; the default run keeps the target met against the converged image, and missed by
# the uniform coarsest rate, in [1.0] (the tighter target)
@pytest.mark.parametrize("eps_lsb", [pytest.param(4.0, marks=pytest.mark.slow), 1.0])
def test_target_met_against_the_converged_image(eps_lsb):
    scene = load_scene(scene_path("demo.xml"), res="32", spp="1")
    r = scene.integrator().renderer
    r.set_options(samples_per_voxel=64.0)
    ref = np.array(render(scene, seed=1))
    r.set_options(samples_per_voxel=0.5, error_target=eps_lsb * LSB)
    img = np.array(render(scene, seed=1))
    assert np.abs(img - ref).max() <= eps_lsb * LSB
    # the check can fail: the uniform rate of the coarsest step misses the target
    r.set_options(samples_per_voxel=0.5, error_target=0.0)
    assert np.abs(np.array(render(scene, seed=1)) - ref).max() > eps_lsb * LSB


def test_derivative_bounds_hold_inside_each_block(rng):
    # |v'| <= G and |v''| <= H along random unit world directions at random
    # points of each block (finite differences of the float64 trilinear twin,
    # inside one cell: points away from the cell faces).
    data = rng.uniform(0, 1, (12, 17, 9)).astype(np.float32)
    T4 = mi.ScalarTransform4f().scale([1.0, 0.7, 1.3])
    grid = find_grid(mi.load_dict(grid_scene(data, to_world=T4)))
    G, H, F, _ = derivative_bounds(grid)
    res = np.array(grid.resolution, np.float64)
    M = grid.to_local[:3, :3]
    n = 20000
    vox = rng.uniform(0, 1, (n, 3)) * (res - 1)  # voxel centres at integers: cells [i, i + 1)
    vox = np.floor(vox) + rng.uniform(0.2, 0.8, (n, 3))
    u = (vox + 0.5) / res
    w = rng.normal(size=(n, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    du = w @ M.T  # unit-cube displacement per world unit
    e = 1e-3 / np.max(np.abs(du) * res, axis=1, keepdims=True)
    f = [trilinear_ref(data.astype(np.float64), u + k * e * du) for k in (-1, 0, 1)]
    d1 = np.abs(f[2] - f[0]) / (2 * e[:, 0])
    d2 = np.abs(f[2] - 2 * f[1] + f[0]) / e[:, 0] ** 2
    blk = np.floor(vox / BLOCK).astype(int)
    idx = (blk[:, 2], blk[:, 1], blk[:, 0])
    assert np.all(d1 <= G[idx] * (1 + 1e-6) + 1e-9)
    assert np.all(d2 <= H[idx] * (1 + 1e-3) + 1e-3)
    # and G is not absurdly loose. G sums the axes' largest differences (|v'| <= sum_i r_i |w_i| max|d_i v|), met only
    # along one axis at the block's steepest voxel, so random (point, direction) pairs reach about a third of it: over
    # 2000 seeds (100 to 2099) this 99.9 % quantile of |v'| / G was 0.294 to 0.380 (median 0.331, sd 0.011; seeds 643
    # and 1484 fell under the old 0.3: 0.2996, 0.2941). 0.25 is 7 sd under the median; a G twice as loose gives at
    # most 0.19 on those seeds and fails.
    assert np.quantile(d1 / G[idx], 0.999) > 0.25


def test_step_length_solves_the_quadratic():
    A = np.array([0.0, 1e4, 0.0, 3.0, 0.0])
    B = np.array([0.0, 0.0, 2.0, 5.0, 0.0])
    l = step_length(A, B, 1e-2, 1e-6, 1.0)
    assert l[0] == 1.0 and l[4] == 1.0  # no error at any step: the largest
    assert np.isclose(l[1], 1e-3) and np.isclose(l[2], 5e-3)
    assert np.isclose(3.0 * l[3] ** 2 + 5.0 * l[3], 1e-2)
    assert step_length(np.array([1e12]), np.array([0.0]), 1e-2, 1e-3, 1.0)[0] == 1e-3  # clamped


def test_zero_rates_where_the_tf_is_flat(rng):
    # A constant TF over a block's range makes no quadrature error there.
    data = np.zeros((16, 16, 16), np.float32)
    data[9:, :, :] = rng.uniform(0.5, 1.0, (7, 16, 16))  # block 0 reads voxels 0 to 8: all 0
    grid = find_grid(mi.load_dict(grid_scene(data)))
    tf = LinearTF([[0.0, 0.5, 0.5, 0.5, 0.2], [0.1, 0.5, 0.5, 0.5, 0.2], [0.4, 1, 1, 1, 0.7]])
    rates = block_rates(grid, RaycastOptions(tf=tf, error_target=LSB))
    assert np.all(rates[0, :, :, :4] == 0.0) and np.all(rates[1, :, :, 0] > 0.0)
    assert np.allclose(rates[0, ..., 4], -np.log1p(-0.2) / grid.voxel_length)


@pytest.mark.parametrize("bad", [
    {"opacity_correction": False},
    {"tf": "levoy", "tf_iso": 0.5},
])
def test_refused_where_there_is_no_bound(bad):
    with pytest.raises(OptionError, match="error_target"):
        RaycastOptions(tf=bad.pop("tf", "window"), tf_lo=0.2, tf_hi=0.5, error_target=LSB, **bad) \
            if "tf_iso" not in bad else RaycastOptions(error_target=LSB, **bad)


def test_uniform_rate_keeps_the_walk_out_of_the_kernel():
    scene = load_scene(scene_path("iso.xml"), res="16")
    plan = scene.integrator().renderer.plan(scene) if hasattr(scene.integrator().renderer, "plan") else None
    opts = RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.5)
    assert opts.error_target == 0.0
    grid = find_grid(scene)
    assert make_plan(grid, opts).skipper.rates is None
    assert make_plan(grid, opts.with_(error_target=LSB)).skipper.rates is not None
    del plan


# slow tier (session 34): the default run keeps the bound in a TF mode in
# tests/march/test_adaptive.py::test_bound_holds_against_the_float64_twin[linear] (the seed-sensitive case), the
# window TF's steps against the twin in test_step_sequence_matches_the_float64_twin[window]
@pytest.mark.parametrize("mode", ["linear", "physical", pytest.param("window", marks=pytest.mark.slow)])
def test_bound_holds_against_the_float64_twin(rng, mode):
    # The bound itself, not only its use: on random rays through a random
    # smooth grid, the float64 twin's error at step l against its own
    # converged result (l_fine = h/64) stays below A l^2 + B l, plus the
    # bound at l_fine for the reference's own error. Steps from 2h down.
    grid = _grid(rng)
    opts = RaycastOptions(tf=TFS[mode], termination=0.0)
    o, d = _rays(rng, 400, grid)
    M = grid.to_local
    a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
    from rcq.march.intervals import unit_box_interval_ref
    from rcq.march.march_ref import bound_sums_ref
    hit, tn, tf = unit_box_interval_ref(a, b)
    t0, t1 = np.maximum(tn, 0.0), tf
    active = hit & (t1 > t0)
    A, B = bound_sums_ref(grid, opts, a, b, np.where(active, t0, 0), np.where(active, t1, 0), active)
    h = grid.voxel_length

    def out(f):
        C, T = march_ref(grid, opts.with_(samples_per_voxel=f), o, d)
        return T[:, None] if C is None else C

    ref = out(64.0)
    fine = A * (h / 64) ** 2 + B * (h / 64)
    # The bound's documented gap (rcq.march.adaptive, "Where it is not a bound"): a piece of a block shorter
    # than an eighth of a voxel adds nothing, so a ray whose whole chord is such a sliver has A = B = 0 (seed
    # 2538794090: a chord of 0.075 h, an error of 1.3e-11). Its error has a bound of its own: both estimates
    # composite optical depths within [0, tau_s], tau_s = L tau_max over the chord L, so T lies in
    # [exp(-tau_s), 1] and C in [0, (1 - exp(-tau_s)) c_max] for each, and they differ by at most
    # (1 - exp(-tau_s)) max(c_max, 1); tau_max = scale max(data) (physical) or -log(1 - alpha_max) / h (a TF).
    res = np.array(grid.resolution, np.float64)
    nudge = 0.25 / np.max(np.abs(b) * res, axis=1)  # the walk's, in bound_sums_ref
    sliver = active & (t1 - t0 <= 0.5 * nudge)
    if opts.tf is None:
        tau_max = grid.scale * float(grid.data.max())
    else:
        alpha_max = float(np.max(opts.tf.points[:, 4])) if hasattr(opts.tf, "points") else opts.tf.alpha
        tau_max = -np.log1p(-min(alpha_max, 1 - 1e-6)) / h
    # (rays that miss have t1 < t0, or infinities: their chord is taken as 0, never exponentiated)
    gap = -np.expm1(-np.where(sliver, t1 - t0, 0.0) * tau_max)
    worst = 0.0
    for f in (0.5, 1.0, 2.0, 4.0):
        l = h / f
        err = np.abs(out(f) - ref).max(axis=1)
        bound = A * l * l + B * l + fine + gap
        assert np.all(err <= bound + 1e-12), np.max(err - bound)
        worst = max(worst, float(np.max(err / np.maximum(bound, 1e-30))))
    # a bound 10^5 times smaller would fail: the check has errors to check (it is worst case: the largest
    # error / bound over rays and steps was, in linear, 9.7e-5 to 2.2e-3 over 444 seeds (2 to 242, 1000 to
    # 1202; median 2.7e-4, log10 sd 0.21; seed 1122 fell under the old 1e-4), in physical 1.6e-3 to 2.2e-2 and
    # in window 2.1e-3 to 9.1e-3 over 30 seeds each; 1e-5 is 7 sd of log10 under linear's median). An error
    # of zero everywhere (a twin that ignored f) gives 0 and fails.
    assert worst > 1e-5


def test_fixed_point_and_back_to_front_follow_the_rays_own_step():
    # Fixed point codes each segment's opacity with r = dt / h of the ray's own step (a wrong r,
    # e.g. 1/f, would show at once); back to front composites the same segments in reverse.
    scene = load_scene(scene_path("demo.xml"), res="24", spp="1")
    integ = scene.integrator()
    integ.set_options(error_target=4 * LSB, samples_per_voxel=0.5, termination=0.0)  # b2f has none
    base = np.array(render(scene, seed=1))
    integ.set_options(accumulation_bits=20)
    r = integ.renderer
    r.count_samples = True
    fixed = np.array(render(scene, seed=1))
    n_max = float(dr.max(r.last_steps)[0])
    integ.set_options(accumulation_bits=0, compositing="back_to_front")
    b2f = np.array(render(scene, seed=1))
    # each sample's colour and opacity are rounded to 2^-20 (half that each, nearest): at most
    # 2^-20 per sample along the longest ray, against float32's own rounding (far smaller)
    assert np.abs(fixed - base)[..., :3].max() <= n_max * 2.0 ** -20
    assert np.abs(b2f - base)[..., :3].max() < 1e-4
    integ.set_options(compositing="front_to_back", accumulation_bits=20, samples_per_voxel=2.0,
                      error_target=0.0)
    assert np.abs(np.array(render(scene, seed=1)) - base)[..., :3].max() > 1e-3  # and the check can fail


@pytest.mark.parametrize("fmt", ["float16", "uint8"])
def test_stored_formats_take_their_own_bounds(fmt):
    scene = load_scene(scene_path("iso.xml"), res="16")
    integ = scene.integrator()
    integ.set_options(error_target=LSB)
    render(scene)
    grid = find_grid(scene, data_format=fmt)
    G32 = derivative_bounds(find_grid(scene))[0]
    G = derivative_bounds(grid)[0]
    stored = grid.stored_data()
    d = np.abs(np.diff(np.asarray(stored, np.float64), axis=2))
    assert G.shape == G32.shape and np.all(np.isfinite(G))
    assert d.max() * np.linalg.norm(grid.to_local[0, :3]) * grid.resolution[0] <= G.max() * (1 + 1e-9)


def test_gradients_replay_the_rays_own_step(rng, monkeypatch):
    # The adjoint replay walks the same segments (the same _march_interval, the same walk and
    # step): its gradient agrees with central differences of the float64 twin at the same
    # steps. The step is chosen from the data but held fixed in the derivative, as the layout
    # is (the grid's cached block bounds keep the twin's steps those of the unperturbed data).
    # The data lie in [0.4, 0.5], inside one TF segment (0.35 to 0.7): there the bound lets each ray take
    # its own step, 10 to 18 per voxel over these rays (measured on four seeds), where data over the TF's whole range
    # (uniform in [0, 1]) held every ray at the ceiling F_MAX = 64, the same step for all, which a replay
    # at any one fixed step would have passed (and cost 49 s of central differences at 556 steps a ray).
    # review317: a 3 x 4 x 5 grid (60 entries, each two evaluations of the twin; 4 x 5 x 6 before): the rays
    # still take their own steps, 5.9 to 15.9 per voxel, spread by at least 1.30x on every one of 200 seeds
    # (the assertion below asks 1.2x); the test took 106 s before, 78 s after (2-core machine, load about 20).
    from rcq.march.adaptive import F_MAX
    from rcq.march.intervals import unit_box_interval_ref
    from rcq.march.march_ref import adaptive_step_ref
    from tests.test_gradients import KEYS, PTS, TOL, _fd, _rays, _reverse, _scene

    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    integrator = {"tf": "linear", "tf_points": PTS, "error_target": 2 * LSB, "samples_per_voxel": 0.5}
    data = np.random.default_rng(3).uniform(0.4, 0.5, (3, 4, 5)).astype(np.float32)
    for kind in ("data", "tf_points_alpha"):
        scene, _ = _scene(np.random.default_rng(3), integrator, data=data)
        grid, opts = scene.integrator().renderer.grid(scene), scene.integrator().renderer.options
        M = grid.to_local
        a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
        hit, t_near, t_far = unit_box_interval_ref(a, b)
        t0 = np.maximum(t_near, 0.0)
        on = hit & (t_far > t0)
        behind = scene.integrator().renderer.behind(scene)  # the sky's radiance behind the samples, as the kernel
        step = adaptive_step_ref(grid, opts, a, b, np.where(on, t0, 0.0), np.where(on, t_far, 0.0), on, behind)
        rate = grid.voxel_length / step[on]
        assert rate.max() < F_MAX and rate.max() > 1.2 * rate.min() and rate.min() > opts.samples_per_voxel, rate
        # The TF enters the bound: a central difference in a TF opacity would move the twin's steps with it
        # (by 2.7e-4 of the largest entry here), a derivative the renderer does not take; the twin keeps the
        # unperturbed steps, as the renderer's derivative does
        monkeypatch.setattr("rcq.march.march_ref.adaptive_step_ref", lambda *args, step=step: step)
        g = _reverse(scene, KEYS.get(kind, f"integrator.{kind}"), o, d, dL)
        # A central difference whose step straddles a kink of the twin's loss (a sample within
        # h of a TF control point: seed 2017354334 at h = 1e-5 gave 2.3e-4, at 1e-6 5e-7) is a
        # wrong reference; one ten times shorter rarely straddles the same kink, and its float64
        # rounding stays ~eps |L| / h = 1e-8 of entries of order 0.1. A wrong adjoint disagrees
        # with both references, so the closer one is compared.
        errs = []
        for h in (1e-5, 1e-6):
            fd = _fd(scene, kind, o, d, dL, h=h)
            errs.append(np.abs(g.reshape(fd.shape) - fd).max() / np.abs(fd).max())
            if errs[-1] < TOL:
                break  # the shorter step only where the first reference may straddle a kink
        assert min(errs) < TOL, (kind, errs)
        monkeypatch.undo()


@pytest.mark.parametrize("field, value", [("wrap", "repeat"), ("wrap", "mirror"), ("filter", "nearest")])
def test_refused_on_reads_the_bound_does_not_model(field, value):
    # The per-block bounds are taken from clamped trilinear reads: a wrapped border reads the
    # opposite face's voxels, and nearest data jump at every cell face (no derivative bound).
    from rcq.errors import SceneError

    scene = load_scene(scene_path("iso.xml"), res="16")
    grid = find_grid(scene)
    opts = RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.5, error_target=LSB)
    make_plan(grid, opts)  # clamp, trilinear: accepted
    setattr(grid, field, value)
    with pytest.raises(SceneError, match=f"error_target.*{value!r}"):
        make_plan(grid, opts)


def test_error_target_with_few_accumulation_bits_warns_that_rounding_is_not_bounded():
    """``error_target=1/255`` with ``accumulation_bits=8``: the bound covers the quadrature error only, and the
    short steps it asks for each round the 8-bit buffer (review36 measured the image 0.15 from the float image,
    where the uniform f = 2 at 8 bits is 0.0067; at 16 bits 1.7e-4 to 2.8e-4). Below 16 bits the options now
    warn, naming both options; at 16 bits and without fixed point they do not."""
    import warnings

    from rcq.options import RaycastOptions

    with pytest.warns(UserWarning, match=r"error_target=0.00392.*accumulation_bits=8"):
        RaycastOptions(error_target=LSB, accumulation_bits=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RaycastOptions(error_target=LSB, accumulation_bits=16)
        RaycastOptions(error_target=LSB)
        RaycastOptions(accumulation_bits=8)
