"""review183: the plain table build of a linear TF shares the pieces that span a whole TF interval.

A TF fit with ``order="preintegrated"`` rebuilds the pre-integration table at every step (the TF changes). Each
entry (s_f, s_b) was walked piece by piece (:func:`rcq.volume.preintegrate._build_table_linear`): for the MNI scan's
TF resampled at 64 points at table 1024 (``benchmarks/grad_cost_preintegrated.py``'s case) 8.2 to 8.6 s a build
under load 10, against a 2.5 to 3 s gradient. Every entry of one table diagonal (j - i = m, so s_b - s_f = d fixed)
that crosses a TF interval whole crosses it over the same values at the same d, so by the same sub-pieces:
:func:`~rcq.volume.preintegrate._interval_composites` computes each (diagonal, interval)'s colour, transmittance and
depth once ((2n - 1)(K + 1) lanes), and :func:`~rcq.volume.preintegrate._build_table_shared` walks each entry's
pieces up to its first whole interval, gathers the whole ones (C += T C_q, T *= E_q, tau += tau_q), and walks the
rest. Alternated in one process (load 10): 8.31 -> 1.56 s median, 5.3 times (BENCHMARKS.md review183).

Not the reference's bits. Where they differ, and the bound:

* d: the composite's is m * step, the entry's s_b - s_f of its two rounded float32 values, which differ by up to
  2^-24 (|s_f| + |s_b|): the piece widths (x_q - x_{q-1})/|d| and so the interval's depth differ relatively by
  that over |d| (at most eps_d = 2^-24 (|lo| + |hi|)(n - 1)/(hi - lo): 2.8e-6 for [0, 1] at n = 48, 5.6e-3 for
  [1000, 1001], where both builds are 7e-4 off the twin in float32 and the shared one 1.2e-4 more). The float64
  twin (:func:`~rcq.march.march_ref.preintegral_ref`) integrates the segment of the grid's own values, lo + i (hi
  - lo)/(n - 1), whose d is m * step.
* the sub-pieces' u: the composite's start at 0 from the interval's first break, the entry's at its own
  (x_{q-1} - s_f)/d; their quarter points' values agree to float32 rounding (the TF is affine on the interval).
* past an entry's depth of DEPTH_DONE = 25 the reference takes the rest of an interval whole; the composite keeps
  its sub-pieces up to its own depth of 25 (at most the entry's): the depths are both closed forms of the same
  integral (rounding apart), the colours differ by less than e^-25 of a colour.

So the test's bound is against the twin: on every entry the shared build's error in colour and opacity is at most
the reference build's plus 4e-6 (the float32 rounding of a few dozen pieces' sums; measured at most 2.6e-6 between
the two builds), and the two builds agree within 1e-5 in colour and opacity everywhere, in depth relatively within
1e-4 where it is below 20 (above, both opacities are 1 in float32). The reference stays behind
``preintegrate.SHARED_BUILD = False`` (and is :func:`_build_table_linear` itself, which the TF's derivatives and
the adjoint walk, review175, still take: the forward table is now a different float32 rounding of the same integral,
within the bounds above; tests/test_review159.py, test_review171.py, test_review175.py pass).
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import preintegral_ref

mi.set_variant("llvm_ad_rgb")


def _tf(rng, case):
    from rcq.optics.transfer import LinearTF

    K = {"offset": 9, "smooth": 9, "hard": 8, "grid": 5, "deep": 7, "wall": 7, "many": 40}[case]
    if case == "grid":  # control points on the table's grid: entries start and end exactly on a break
        x = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    else:
        x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0] + (1000.0 if case == "offset" else 0.0)
    a = rng.uniform(0.0, 0.8, K)
    c = rng.uniform(0.0, 1.0, (K, 3))
    if case in ("hard", "grid"):  # an isolated opacity of 1 (its slivers), zero opacities, colours of 0 and 1
        a[0], a[1], a[2], a[3] = 0.0, 0.0, 1.0, 0.0
        c[2, 0], c[3, 0], c[1, 1] = 1.0, 1.0, 0.0
    if case == "deep":  # every long entry past DEPTH_DONE
        a = rng.uniform(0.95, 0.999, K)
    if case == "wall":  # two adjacent opacities of 1: an interval opaque throughout (infinite depth)
        a[3], a[4] = 1.0, 1.0
    return LinearTF(np.c_[x, c, a])


# (case, n, length over the opacity unit, lo, hi)
CASES = [("smooth", 48, 1.7, 0.0, 1.0), ("hard", 40, 3.0, 0.0, 1.0), ("grid", 33, 1.0, 0.0, 1.0),
         ("deep", 40, 6.0, 0.0, 1.0), ("wall", 32, 2.0, 0.0, 1.0), ("many", 64, 0.5, 0.0, 1.0),
         ("smooth", 48, 2.0, -0.5, 0.5), ("offset", 48, 1.7, 1000.0, 1001.0)]


def _builds(tf, n, length, lo, hi):
    from rcq.volume import preintegrate

    ref = preintegrate._build_table_linear(tf, lo, hi, n, length, 64)
    sh = preintegrate._build_table_shared(tf, lo, hi, n, length, 64)
    out = []
    for t, tau in (ref, sh):
        out.append((np.array(t.array, np.float64).reshape(-1, 4), np.array(tau, np.float64)))
    return out


@pytest.mark.parametrize("case,n,length,lo,hi", CASES)
def test_the_shared_build_is_as_near_the_float64_twin_as_the_reference(rng, case, n, length, lo, hi):
    """A user's TF fit rebuilds the table each step; the build now shares whole TF intervals per diagonal (5.3 times
    faster at 64 points, table 1024). Every entry of the table against the float64 twin: the shared build's error
    in colour and opacity at most the reference's (review175's build, its own bits) plus 4e-6, and the two builds
    within 1e-5 of each other (measured at most 2.6e-6), their depths relatively within 1e-4 below a depth of 20
    (measured up to 2.5e-5 where an entry crosses an isolated opacity of 1: the slivers' widths are float32's)
    (the same entries capped at 1e30, or both above 20). Hard cases: a point of opacity 1 between zeros (slivers),
    breaks on the table's grid values (entries start and end on a break), an interval opaque throughout, every
    long entry past DEPTH_DONE, 40 points, a range not starting at 0, and one far from 0 ([1000, 1001]: both builds
    7e-4 off the twin there, float32's values; the shared 1.2e-4 more, within its bound eps_d = 5.6e-3)."""
    tf = _tf(rng, case)
    (T_r, tau_r), (T_s, tau_s) = _builds(tf, n, length, lo, hi)
    v = lo + (hi - lo) * np.arange(n) / (n - 1)
    C, A = preintegral_ref(tf, np.repeat(v, n), np.tile(v, n), length)
    ref = np.c_[C, A]
    # the largest relative difference of the two builds' d (module docstring): 2^-24 (|s_f| + |s_b|) / |d|, |d| at
    # least one step; a depth's relative change is that, an opacity's or colour's at most it (tau e^-tau <= 1/e)
    eps_d = 2.0 ** -24 * (abs(lo) + abs(hi)) * (n - 1) / (hi - lo)
    err_r = np.abs(T_r - ref).max(axis=1)
    err_s = np.abs(T_s - ref).max(axis=1)
    assert np.all(err_s <= err_r + 4e-6 + eps_d), (err_s - err_r).max()
    assert np.abs(T_s - T_r).max() <= 1e-5 + eps_d
    assert np.array_equal(tau_r >= 1e30, tau_s >= 1e30)
    low = tau_r < 20.0
    assert np.all(tau_s[~low] > 19.0)
    assert np.all(np.abs(tau_s[low] - tau_r[low]) <= (1e-4 + eps_d) * tau_r[low] + 1e-12)


def test_build_tables_takes_the_shared_build_and_the_switch_the_reference(rng, monkeypatch):
    """build_tables (PreintegrationTable's build) of a linear TF without wrt takes the shared build: its composites
    computed (before review183: none, every entry walked piece by piece); with SHARED_BUILD False the reference,
    bit for bit _build_table_linear's; a differentiated build (wrt) the reference whatever the switch."""
    from rcq.volume import preintegrate

    tf = _tf(rng, "smooth")
    calls = []
    orig = preintegrate._interval_composites

    def spy(*args):
        calls.append(1)
        return orig(*args)

    monkeypatch.setattr(preintegrate, "_interval_composites", spy)
    a = preintegrate.build_tables(tf, 0.0, 1.0, 24, 1.5)
    assert calls == [1]
    b = preintegrate._build_table_shared(tf, 0.0, 1.0, 24, 1.5)
    assert np.array_equal(np.array(a[0].array), np.array(b[0].array))
    monkeypatch.setattr(preintegrate, "SHARED_BUILD", False)
    c = preintegrate.build_tables(tf, 0.0, 1.0, 24, 1.5)
    d = preintegrate._build_table_linear(tf, 0.0, 1.0, 24, 1.5)
    for x, y in ((c[0].array, d[0].array), (c[1], d[1])):
        assert np.array_equal(np.array(x).view(np.uint32), np.array(y).view(np.uint32))
    monkeypatch.setattr(preintegrate, "SHARED_BUILD", True)
    preintegrate.build_tables(tf, 0.0, 1.0, 24, 1.5, wrt="lo")
    assert calls == [1, 1]  # (the second: b above)


def test_an_interval_spanned_whole_by_many_entries_reads_one_composite(rng):
    """The composites themselves: a TF of 3 points (0, 0.5, 1; interval 1 between 0 and 0.5) on a 9-entry table,
    diagonal m = 8 (s_f = 0, s_b = 1, d = 1): interval 1 spans u in [0, 0.5]. Its composite's depth is the closed
    form lam * 0.5 * mean(-ln(1 - alpha)) over alpha linear from a_0 to a_1 (the twin's own piece), and its
    transmittance e^-depth; the diagonal m = 1 (d = 1/8) spans 4 steps, above 1: left at (0, 1, 0)."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume import preintegrate

    a0, a1 = 0.3, 0.6
    tf = LinearTF(np.array([[0.0, 1, 0, 0, a0], [0.5, 0, 1, 0, a1], [1.0, 0, 0, 1, 0.2]]))
    n, lam, K = 9, 2.0, 3
    C, E, T = preintegrate._interval_composites(tf, 0.0, 1.0, n, lam)
    C, E, T = np.array(C), np.array(E), np.array(T)
    w0, w1 = 1 - a0, 1 - a1
    mean = 1 - (w1 * np.log(w1) - w0 * np.log(w0)) / (w1 - w0)
    k = (8 + n - 1) * (K + 1) + 1
    assert abs(T[k] - lam * 0.5 * mean) <= 2e-6 * T[k]
    assert abs(E[k] - np.exp(-T[k])) <= 1e-6
    Cr, Ar = preintegral_ref(tf, np.array([0.0]), np.array([0.5]), lam * 0.5)
    assert np.abs(C[:, k] - Cr[0]).max() <= 1e-5
    k1 = (1 + n - 1) * (K + 1) + 1
    assert T[k1] == 0.0 and E[k1] == 1.0 and np.all(C[:, k1] == 0.0)
