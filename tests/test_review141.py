"""review141: how far an estimate of the error could take ``error_target`` (issue 19).

The issue's goal is error_target at least 2x faster than the cheapest uniform f that meets the same target, at
1 LSB. Before (and still: no option of rcq changed here), error_target took 10 to 40 times the uniform's
samples and 5 to 14 times its time in review141's run (5 to 50 in the issue's), because its bound is 10^3 to
10^4 times the error. review141 measured
what a per-ray step could reach at best and what two estimates give (``benchmarks/review141_estimates.py``,
BENCHMARKS.md "review141"): a per-ray oracle that knows each ray's error saves 1.9x (demo, 4 LSB) to 4.9x
(MNI, 1 LSB) in samples, so an estimate could over-estimate the error by at most 1.7x at 1 LSB on the demo
(the midpoint rule's order 2: samples go as the square root of the error); the Richardson estimate from two
pilot renders meets every target only with a safety factor of 8 and a 5x5 max, at 1.3 to 2.4 times the
uniform's samples; the tightened a-priori estimates still take 9 to 43 times. These tests pin the pieces that
measurement rests on: its selection rules, the order of convergence it assumes, and that a ray's colour under
error_target is the uniform render's at the ray's own step (so that picking each pixel from the uniform
renders is a per-ray-step render).
"""

import os
import sys

import mitsuba as mi
import numpy as np

from rcq.march.intervals import local_ray
from rcq.march.march import march
from rcq.march.march_ref import adaptive_step_ref
from rcq.optics.transfer import LinearTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene

LSB = 1.0 / 255.0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _estimates():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    try:
        import review141_estimates
    finally:
        sys.path.pop(0)
    return review141_estimates


def test_oracle_takes_the_cheapest_rate_from_which_every_finer_one_meets_the_target():
    """The oracle of review141's table gives each pixel the cheapest rate from which every finer rate meets the
    target: an error that dips under the target at one rate and rises again (the per-pixel error is not
    monotone in f: segment phases) does not count. Three pixels, four rates, target 1: pixel a's errors 5,
    0.5, 2, 0.1 (the first rate that meets is index 1, but index 2 does not: index 3); b's 0.2, 0.3, 0.1, 0
    (index 0); c's never meet (the finest, 3). ``robust=False`` (the most any rule could save) takes the dip:
    a at index 1. The cheapest uniform rate is the first whose largest error meets the target, as
    error_target.py's bisection takes it: none of the four with pixel c (the finest, 3); a and b: index 1;
    b alone: index 0."""
    est = _estimates()
    errs = np.array([[5.0, 0.2, 5.0], [0.5, 0.3, 5.0], [2.0, 0.1, 5.0], [0.1, 0.0, 5.0]])[:, None, :]
    assert est.oracle_levels(errs, 1.0).tolist() == [[3, 0, 3]]
    assert est.oracle_levels(errs, 1.0, robust=False).tolist() == [[1, 0, 3]]
    assert est.cheapest_uniform(errs, 1.0) == 3
    assert est.cheapest_uniform(errs[..., :2], 1.0) == 1
    assert est.cheapest_uniform(errs[..., 1:2], 1.0) == 0


def test_richardson_need_meets_the_target_exactly_for_an_order_two_error(rng):
    """The Richardson estimate: a pixel whose error is C / f^2 (order 2) has P(f1) - P(2 f1) = C (4 - 1) / (2
    f1)^2, so ``|P(2 f1) - P(f1)| / 3`` is its error at 2 f1 exactly, and the rate asked, ``2 f1 sqrt(e / t)``,
    gives the error t exactly (t / S with a safety factor S). Fresh random C and exact values I per pixel;
    f1 = 0.5. A pixel whose error is already under the target keeps 2 f1 (the pilot's rate); the 3x3 max
    hands a pixel's need to its eight neighbours and to no pixel further."""
    est = _estimates()
    C = rng.uniform(1e-4, 1e-1, (6, 7, 3))
    exact = rng.uniform(0.0, 1.0, (6, 7, 3))
    p1, p2 = exact + C / 0.5 ** 2, exact + C / 1.0 ** 2
    t = 1e-3
    for S in (1.0, 4.0):
        f = est.richardson_need(p1, p2, 1.0, t, S, 1)
        err_at_f = C.max(axis=-1) / f ** 2
        big = C.max(axis=-1) > t / S
        assert np.allclose(err_at_f[big], t / S, rtol=1e-9)
        assert np.all(f[~big] == 1.0)
    spike = np.zeros((7, 7, 3))
    spike[3, 3, 0] = 3.0 * 0.25  # e(2 f1) = 0.25 at the centre only
    f = est.richardson_need(np.zeros_like(spike), spike, 1.0, 0.01, 1.0, 3)
    assert np.allclose(f[2:5, 2:5], 5.0)  # 1 * sqrt(0.25 / 0.01)
    f[2:5, 2:5] = 1.0
    assert np.all(f == 1.0)


def _midpoint(fn, a, b, ell, phase):
    """The composite midpoint rule of ``fn`` on [a, b] with segments of length ``ell`` starting at a - phase
    ell (the parts outside [a, b] where ``fn`` is 0)."""
    s = np.arange(a - phase * ell, b, ell)
    return float(np.sum(fn(s + 0.5 * ell)) * ell)


def test_a_kinks_midpoint_error_is_at_most_sigma_l2_over_8_and_sigma_l2_over_24_on_average():
    """The midpoint rule on one segment [0, l] of f(t) = sigma max(t - u, 0) (a kink of slope jump sigma at
    u): the integral is sigma (l - u)^2 / 2 and the midpoint gives sigma l max(l/2 - u, 0), so the error is
    sigma u^2 / 2 for u < l/2 and sigma (l - u)^2 / 2 above: largest, sigma l^2 / 8, at the midpoint (the
    strict bound's charge, rcq.march.adaptive), 0 at either end, and on average over u, 2 int_0^{l/2} u^2/2
    du / l = sigma l^2 / 24: a third of the charge, and of the kink's sign (a signed error, the part that
    sums to the slope's change along the ray). Numerically, at 2001 kink positions, sigma = 1.7, l = 0.3."""
    sigma, ell = 1.7, 0.3
    u = np.linspace(0.0, ell, 2001)
    exact = sigma * (ell - u) ** 2 / 2.0
    mid = sigma * ell * np.maximum(ell / 2.0 - u, 0.0)
    e = exact - mid
    assert np.isclose(e.max(), sigma * ell ** 2 / 8.0, rtol=1e-9)
    assert np.isclose(u[np.argmax(e)], ell / 2.0, atol=ell / 2000)
    assert abs(e[0]) < 1e-15 and abs(e[-1]) < 1e-15
    assert np.isclose(np.trapezoid(e, u) / ell, sigma * ell ** 2 / 24.0, rtol=1e-6)


def test_kinks_give_an_order_two_envelope_but_no_order_two_error_at_a_fixed_phase():
    """Why the Richardson estimate needs a safety factor of 8 and a 5x5 max (BENCHMARKS.md, review141). A tent
    (height 1, half-width w = 0.3717 at c = 0.1234: kinks of slope jump 1/w, -2/w, 1/w, the shape a
    piecewise-linear TF gives a value's crossing) under the composite midpoint rule at steps l = 0.1 to
    0.0125: each kink's error is sigma u^2 / 2 or sigma (l - u)^2 / 2 (u its place in its segment), sigma l^2
    / 24 on average over u, and the three means cancel (the slope jumps sum to 0: the integrand starts and
    ends flat), so the error averaged over 256 phases is under 1e-3 of its largest; the largest over the
    phases stays under the strict bound's charge sum |sigma| l^2 / 8 and goes as l^2 (its coefficient between
    0.25 and 0.75 at every l): the envelope is of order 2. At one phase (0, as without jitter) the error is
    each kink's fluctuation at where it falls, which moves with l: the ratio of the errors at l and l/2 is
    -1.2, -49 and 1.0 here, never the 4 that Richardson's 2^2 - 1 assumes."""
    c, w = 0.1234, 0.3717

    def tent(t):
        return np.maximum(0.0, 1.0 - np.abs(np.asarray(t, np.float64) - c) / w)

    steps = (0.1, 0.05, 0.025, 0.0125)
    phases = np.linspace(0.0, 1.0, 256, endpoint=False)
    at0 = []
    for ell in steps:
        e = np.array([_midpoint(tent, -1.0, 1.0, ell, p) - w for p in phases])  # exact area: w
        assert abs(e.mean()) < 1e-3 * np.abs(e).max()
        assert np.abs(e).max() <= (4.0 / w) * ell ** 2 / 8.0
        assert 0.25 < np.abs(e).max() / ell ** 2 < 0.75
        at0.append(e[0])
    ratios = [at0[i] / at0[i + 1] for i in range(3)]
    assert not any(3.0 < r < 5.4 for r in ratios), ratios
    assert min(ratios) < 1.5 and max(abs(r) for r in ratios) > 8.0


def test_a_smooth_integrand_that_vanishes_at_its_ends_converges_faster_than_order_two():
    """The strict bound charges every segment its curvature term l^3 |phi''| / 24; along the ray those signed
    errors cancel: for a C-infinity bump exp(-1 / (1 - t^2)) on [-1, 1] the Euler-Maclaurin boundary terms all
    vanish, and the midpoint rule's error falls faster than any power of l. Halving l from 0.2 to 0.1 and
    from 0.1 to 0.05 divides it by more than 10 (16 and 45 at phase 0, 17 and 46 at phase 0.3), against 4 for
    order 2: the part of the bound that the measured errors do not show."""
    def bump(t):
        t = np.asarray(t, np.float64)
        out = np.zeros_like(t)
        inside = np.abs(t) < 1.0
        out[inside] = np.exp(-1.0 / (1.0 - t[inside] ** 2))
        return out

    fine = _midpoint(bump, -1.0, 1.0, 1e-6, 0.0)
    for phase in (0.0, 0.3):
        e = [abs(_midpoint(bump, -1.0, 1.0, ell, phase) - fine) for ell in (0.2, 0.1, 0.05)]
        assert e[0] > 10.0 * e[1] and e[1] > 10.0 * e[2], e


def test_a_rays_colour_under_error_target_is_the_uniform_render_at_its_own_step(rng):
    """What review141's simulation rests on: a ray's colour under error_target is the uniform march's at the
    ray's own step (the same segments from the interval's start, rays independent of each other), so a
    per-ray-step render is a per-pixel pick of uniform renders. Fresh random blob and rays; the march with
    error_target (the first of 1, 4, 16, 64 LSB whose steps spread by 2x) against, for each of 8 rays
    across that spread, the uniform march at
    samples_per_voxel = h / (that ray's step from the float64 twin's walk): equal to 2e-5 (the twin's step
    and the kernel's float32 one round apart). Would fail if error_target's rays cut their segments
    otherwise (per block, from the camera) or saw other rays' steps."""
    z, y, x = np.meshgrid(*(np.linspace(0, 1, s) for s in (20, 19, 23)), indexing="ij")
    tf = LinearTF([[0.0, 0, 0, 0, 0], [0.3, 0.2, 0.5, 0.9, 0.05], [0.7, 1.0, 0.6, 0.2, 0.4], [1.0, 1, 1, 1, 0.8]])
    # (session 31: a blob and rays whose steps spread under 2x at every target, RCQ_SEED=3168958799, failed the
    # premise, not the property; up to 4 fresh draws, the first whose steps spread)
    for _draw in range(4):
        c = rng.uniform(0.3, 0.7, 3)
        data = np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / 0.05).astype(np.float32)
        grid = find_grid(mi.load_dict(grid_scene(data, scale=3.0)))
        centre = (grid.to_world @ np.array([0.5, 0.5, 0.5, 1.0]))[:3]
        o = rng.normal(size=(400, 3))
        o = centre + 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
        d = centre + rng.uniform(-0.4, 0.4, (400, 3)) - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o32, d32 = mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32))
        ak, bk, hit, tn, tf_ = local_ray(grid.to_local, o32, d32)
        a, b = (np.array(v, np.float64).T for v in (ak, bk))
        t0, t1 = np.maximum(np.array(tn, np.float64), 0.0), np.array(tf_, np.float64)
        active = np.array(hit) & (t1 > t0)
        h = grid.voxel_length
        spread = False
        for eps in (1.0, 4.0, 16.0, 64.0):  # the first target whose steps spread (many rays sit at h/64 at 1 LSB)
            opts = RaycastOptions(tf=tf, termination=0.0, error_target=eps * LSB, samples_per_voxel=0.5,
                                  empty_space_skipping=False)
            dt = adaptive_step_ref(grid, opts, a, b, np.where(active, t0, 0), np.where(active, t1, 0), active)
            C_ad = np.array(march(make_plan(grid, opts), o32, d32, mi.Float(np.inf), True)[0], np.float64).T
            lit = np.flatnonzero(active & (C_ad.max(axis=1) > 1e-3))
            if np.quantile(dt[lit], 0.9) > 2.0 * np.quantile(dt[lit], 0.1):
                spread = True
                break
        if spread:
            break
    order = lit[np.argsort(dt[lit])]
    picks = order[np.linspace(0, len(order) - 1, 8).astype(int)]
    assert dt[picks].max() > 2.0 * dt[picks].min()  # the steps differ
    for j in picks:
        uni = opts.with_(error_target=0.0, samples_per_voxel=float(h / dt[j]))
        C_u = np.array(march(make_plan(grid, uni), mi.Point3f(*o[j:j + 1].T.astype(np.float32)),
                             mi.Vector3f(*d[j:j + 1].T.astype(np.float32)), mi.Float(np.inf), True)[0],
                       np.float64).T[0]
        assert np.abs(C_u - C_ad[j]).max() < 2e-5, (j, dt[j] / h, C_u, C_ad[j])


def test_estimate_rates_prototype_keeps_the_strict_layout(rng):
    """The a-priori prototype of review141's table (benchmarks only) fills :func:`block_rates`' five columns,
    its attenuation column the strict one unless ``mean_kappa`` (then at least it: the mean extinction of a
    block is never below its least), and its coefficients non-negative."""
    from rcq.march.adaptive import block_rates

    est = _estimates()
    data = rng.uniform(0.0, 1.0, (17, 16, 18)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data, scale=3.0)))
    tf = LinearTF([[0.0, 0, 0, 0, 0], [0.3, 0.2, 0.5, 0.9, 0.05], [0.7, 1.0, 0.6, 0.2, 0.4], [1.0, 1, 1, 1, 0.8]])
    opts = RaycastOptions(tf=tf, error_target=LSB)
    strict = block_rates(grid, opts)
    e = est.estimate_rates(grid, opts)
    assert e.shape == strict.shape and np.all(e >= 0.0)
    assert np.array_equal(e[..., 4], strict[..., 4])
    m = est.estimate_rates(grid, opts, mean_kappa=True)
    assert np.all(m[..., 4] >= strict[..., 4])
