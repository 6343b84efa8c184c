"""The segment layout, against hand-computed cases, in Dr.Jit and in float64."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march import segments


def _dr(j, t0, t1, dt, offset):
    n = segments.count(mi.Float(t0), mi.Float(t1), mi.Float(dt), mi.Float(offset))
    s, e = segments.bounds(mi.Float(j), mi.Float(t0), mi.Float(t1), mi.Float(dt), n, mi.Float(offset))
    return float(n[0]), float(s[0]), float(e[0])


def _np(j, t0, t1, dt, offset):
    n = segments.count(t0, t1, dt, offset, xp=segments.NUMPY)
    s, e = segments.bounds(np.float64(j), t0, t1, dt, n, offset, xp=segments.NUMPY)
    return float(n), float(s), float(e)


@pytest.mark.parametrize("impl", [_dr, _np], ids=["drjit", "numpy"])
@pytest.mark.parametrize("offset, expected", [
    # [1, 2.25] at dt = 0.5: n = ceil(1.25 / 0.5) = 3; two whole segments, the last 0.25 long, ending at t1.
    (0.0, [(1.0, 1.5), (1.5, 2.0), (2.0, 2.25)]),
    # jitter offset 0.25: cuts at 1 - 0.25 + 0.5 j; n = ceil(1.5 / 0.5) = 3; the first 0.25 long.
    (0.25, [(1.0, 1.25), (1.25, 1.75), (1.75, 2.25)]),
])
def test_hand_computed_layout(impl, offset, expected):
    for j, (s_exp, e_exp) in enumerate(expected):
        n, s, e = impl(j, 1.0, 2.25, 0.5, offset)
        assert n == len(expected) and (s, e) == (s_exp, e_exp)  # values exact in binary


def test_exact_multiple_has_no_empty_last_segment():
    # [0, 2] at dt = 0.5: n = 4 exactly, the last segment whole (not an extra one of length 0).
    assert _np(3, 0.0, 2.0, 0.5, 0.0) == (4.0, 1.5, 2.0)
    assert _dr(3, 0.0, 2.0, 0.5, 0.0) == (4.0, 1.5, 2.0)


def test_segments_tile_the_interval(rng):
    t0 = rng.uniform(-5, 5, 500)
    t1 = t0 + rng.uniform(1e-3, 10, 500)
    dt = rng.uniform(0.01, 1, 500)
    offset = rng.uniform(0, 1, 500) * dt
    n = segments.count(t0, t1, dt, offset, xp=segments.NUMPY)
    prev_e = t0.copy()
    for j in range(int(n.max())):
        live = j < n
        s, e = segments.bounds(np.float64(j), t0, t1, dt, n, offset, xp=segments.NUMPY)
        assert np.all(np.abs(s - prev_e)[live] < 1e-12)  # each starts where the last ended
        inner = live & (j > 0) & (j < n - 1)
        assert np.allclose((e - s)[inner], dt[inner])  # whole steps between the first and the last
        assert np.all((e - s)[live] > 0)
        prev_e = np.where(live, e, prev_e)
    assert np.allclose(prev_e, t1, rtol=0, atol=1e-12)  # the last ends at t1


def test_kernel_and_float64_cut_the_same_way(rng):
    t0 = rng.uniform(0, 3, 1000).astype(np.float32)
    t1 = (t0 + rng.uniform(0.1, 4, 1000)).astype(np.float32)
    dt = np.float32(0.137)
    j = rng.integers(0, 20, 1000).astype(np.float32)
    n_dr = segments.count(mi.Float(t0), mi.Float(t1), mi.Float(dt))
    s_dr, e_dr = segments.bounds(mi.Float(j), mi.Float(t0), mi.Float(t1), mi.Float(dt), n_dr)
    dr.eval(s_dr, e_dr)
    n = segments.count(t0.astype(np.float64), t1.astype(np.float64), float(dt), xp=segments.NUMPY)
    s, e = segments.bounds(j.astype(np.float64), t0.astype(np.float64), t1.astype(np.float64), float(dt), n,
                           xp=segments.NUMPY)
    live = j < n
    assert np.allclose(np.array(s_dr)[live], s[live], atol=1e-5) and np.allclose(np.array(e_dr)[live], e[live],
                                                                                  atol=1e-5)


def test_a_step_per_ray():
    # error_target gives each ray its own dt (an array): ray 0 cuts [1, 2.25] at 0.5 (3
    # segments, the last 0.25 long), ray 1 cuts [0, 1] at 0.375 with offset 0.125 (cuts at
    # -0.125 + 0.375 j: n = ceil(1.125 / 0.375) = 3; segments [0, 0.25], [0.25, 0.625], [0.625, 1]).
    t0, t1 = [1.0, 0.0], [2.25, 1.0]
    dt, off = [0.5, 0.375], [0.0, 0.125]
    expected = [[(1.0, 1.5), (1.5, 2.0), (2.0, 2.25)], [(0.0, 0.25), (0.25, 0.625), (0.625, 1.0)]]
    n = segments.count(mi.Float(t0), mi.Float(t1), mi.Float(dt), mi.Float(off))
    n_np = segments.count(np.array(t0), np.array(t1), np.array(dt), np.array(off), xp=segments.NUMPY)
    assert list(n) == [3.0, 3.0] and list(n_np) == [3.0, 3.0]
    for j in range(3):
        s, e = segments.bounds(mi.Float(j), mi.Float(t0), mi.Float(t1), mi.Float(dt), n, mi.Float(off))
        s_np, e_np = segments.bounds(np.float64(j), np.array(t0), np.array(t1), np.array(dt), n_np,
                                     np.array(off), xp=segments.NUMPY)
        for r in range(2):
            assert (s[r], e[r]) == expected[r][j] == (s_np[r], e_np[r])  # exact in binary


def test_a_last_segment_never_has_a_negative_length(monkeypatch):
    """float32 intervals whose length is a whole number of steps (k dt rounded, then added to t0): for some the
    division in ``count`` rounds (t1 - t0)/dt up past k, so n = k + 1 and the last segment's start t0 + k dt
    (one rounding, fma) lies up to an ulp past t1. Its length was then negative (review36: 42 of these 2 M,
    down to -2.4e-7), and a negative length gives a negative corrected opacity. The start is now clamped to the
    end: such a segment has length 0, every other length is unchanged.

    review316: the count's slack (``COUNT_SLACK`` 2^-20) takes such a ratio, within a few ulps above k, as k: on
    these intervals none arises (checked first), so the clamp is checked on the count without it (0: the count
    before review316), where the 42 do. The clamp stays: with jitter's offset (a second rounding) and t0 far
    larger than t1 - t0 the slack does not rule the case out (none seen in 2 M jittered intervals either)."""
    rng = np.random.default_rng(1)
    n_rays = 2_000_000
    t0 = rng.uniform(0, 10, n_rays).astype(np.float32)
    rng.uniform(0, 3, n_rays)  # (a draw of review36's probe, kept so that the same dt and k follow)
    dt = np.float32(0.25 / 64 * rng.choice([1, 0.7, 3.1]))
    t1 = (t0 + (rng.integers(1, 400, n_rays) * dt).astype(np.float32)).astype(np.float32)
    T0, T1, DT = mi.Float(t0), mi.Float(t1), mi.Float(dt)
    n = segments.count(T0, T1, DT)
    assert (np.array(dr.fma(n - 1.0, DT, T0)) > t1).sum() == 0  # the slack counts k: no start past t1
    monkeypatch.setattr(segments, "COUNT_SLACK", 0.0)
    n = segments.count(T0, T1, DT)
    s, e = segments.bounds(n - 1.0, T0, T1, DT, n)
    unclamped = np.array(dr.fma(n - 1.0, DT, T0))
    assert (unclamped > t1).sum() > 0  # the case arises in these intervals (42 of them)
    length = np.array(e - s)
    assert length.min() >= 0.0
    assert np.array_equal(np.array(s)[unclamped <= t1], np.maximum(unclamped, t0)[unclamped <= t1])
