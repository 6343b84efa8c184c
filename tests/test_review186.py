"""review186: the shared table build (review183's) and the entry-by-entry build walk their pieces by one loop body.

review183's :func:`rcq.volume.preintegrate._build_table_shared` had two piece loops (the pieces up to an entry's first
whole TF interval, and those after its last), each a copy of :func:`_build_table_linear`'s loop body, and
:func:`_piece_terms_linear` (the composites' pieces) a third copy of its arithmetic: a fix to one (review103's
slivers, review117's piece ends, review159's clip) would have left the others as they were, and the forward table
(the shared build) would no longer be what the TF's derivatives and adjoint (the entry-by-entry build) take. Now
both builds' loops call :func:`_linear_piece` (one piece: its end, its terms, the walk's C, T, tau and break
index), whose arithmetic is :func:`_piece_terms_linear`, the composites' too; the constants come from
:func:`_linear_constants` in all three.

Same bits as before (a probe, the module before and after alternated in one process: 234 comparisons, 7- and
64-point TFs with opacities 0 and 1, an interval opaque throughout, depths up to 170, ranges [0, 1], [-0.5, 0.5] and
[1000, 1001]: ``_build_table_linear`` plain, skip=False, tie_inside, ``range_derivatives`` (wrt lo and hi),
``tf_tangents`` and ``tf_adjoint(method="lanes")`` (by_lane, wrt="tf"), and ``_build_table_shared``; none differed),
and the same kernels (each of those builds' JIT kernels has the hash it had: the same code, so the same speed;
``benchmarks/review186_builds.py``, BENCHMARKS.md review186).
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

mi.set_variant("llvm_ad_rgb")


def _tf(rng, K, lo, hi, kind):
    from rcq.optics.transfer import LinearTF

    x = lo + (hi - lo) * np.r_[0.0, np.sort(rng.uniform(0.05, 0.85, K - 3)), 0.9, 1.0]
    a = rng.uniform(0.0, 0.8, K)
    c = rng.uniform(0.0, 1.0, (K, 3))
    if kind == "hard":  # an isolated opacity of 1 between zeros (slivers), an interval opaque throughout (the last,
        # [0.9, 1] of the range: entries that end inside it cross at most one point)
        a[0], a[1], a[2], a[3], a[K - 2], a[K - 1] = 0.0, 0.0, 1.0, 0.0, 1.0, 1.0
        c[2, 0], c[1, 1] = 1.0, 0.0
    if kind == "deep":  # entries past DEPTH_DONE = 25
        a = rng.uniform(0.95, 0.999, K)
    return LinearTF(np.c_[x, c, a])


def _flat(table, tau):
    return np.array(table.array, np.float32).reshape(-1, 4), np.array(tau, np.float32)


def test_one_change_to_the_piece_arithmetic_reaches_both_builds(rng, monkeypatch):
    """A developer changes the pieces' arithmetic (here: every piece's colour share taken as 0, through
    ``_piece_terms_linear``). Before: only the composites of whole intervals followed; the entry-by-entry build kept
    its colours (its own copy of the arithmetic), and so did the shared build's entries that span no whole interval
    (two more copies): colours up to about 0.5 left in both tables. Now both tables' colours are 0 on every entry
    (C is a sum of T times the pieces' shares), and their opacities and depths keep their bits (the shares do not
    enter them)."""
    from rcq.volume import preintegrate as P

    tf = _tf(rng, 7, 0.0, 1.0, "plain")
    n, L = 24, 2.0
    before = [_flat(*f(tf, 0.0, 1.0, n, L, 64)) for f in (P._build_table_linear, P._build_table_shared)]
    assert all(np.abs(t[:, :3]).max() > 0.05 for t, _ in before)
    orig = P._piece_terms_linear

    def no_colour(*args, **kwargs):
        c, e, dtau = orig(*args, **kwargs)
        return c * 0.0, e, dtau

    monkeypatch.setattr(P, "_piece_terms_linear", no_colour)
    after = [_flat(*f(tf, 0.0, 1.0, n, L, 64)) for f in (P._build_table_linear, P._build_table_shared)]
    for (t0, tau0), (t1, tau1) in zip(before, after, strict=True):
        assert not np.any(t1[:, :3]), "colour left"
        assert np.array_equal(t1[:, 3].view(np.uint32), t0[:, 3].view(np.uint32))
        assert np.array_equal(tau1.view(np.uint32), tau0.view(np.uint32))


def _no_whole_interval(tf, lo, hi, n):
    """The entries (row-major) whose value range holds at most one of the TF's points (widened by 1e-5 of the
    range's magnitude, more than float32's rounding of the entries' ends): none spans a TF interval whole."""
    v = lo + (hi - lo) * np.arange(n) / (n - 1)
    s_f, s_b = np.repeat(v, n), np.tile(v, n)
    tol = 1e-5 * max(abs(lo), abs(hi), hi - lo)
    a, b = np.minimum(s_f, s_b) - tol, np.maximum(s_f, s_b) + tol
    x = tf.points[:, 0]
    inside = ((x[None, :] >= a[:, None]) & (x[None, :] <= b[:, None])).sum(axis=1)
    return inside <= 1


@pytest.mark.parametrize("K,lo,hi,kind,L", [(7, 0.0, 1.0, "hard", 3.0), (7, 0.0, 1.0, "deep", 60.0),
                                            (64, 0.0, 1.0, "plain", 1.7), (64, 0.0, 1.0, "hard", 30.0),
                                            (7, -0.5, 0.5, "plain", 2.0), (64, -0.5, 0.5, "deep", 400.0),
                                            (7, 1000.0, 1001.0, "hard", 3.0), (64, 1000.0, 1001.0, "plain", 1.7)])
def test_entries_that_span_no_whole_interval_have_the_reference_bits(rng, K, lo, hi, kind, L):
    """A TF fit's forward table is the shared build; the TF's derivatives and adjoint take the entry-by-entry build.
    An entry whose values cross at most one TF point spans no interval whole, so the shared build walks all its
    pieces by the one loop body: its colour, opacity and depth are the reference's bits (the rest of the table
    differs by float32's rounding of the composites, within 1e-5: test_review183). Checked on 7 and 64 points,
    opacities 0 and 1 (slivers, an interval opaque throughout), depths past DEPTH_DONE = 25 (asserted reached
    where the case is deep), ranges [0, 1], [-0.5, 0.5], [1000, 1001]; diagonal entries (d = 0) among them."""
    from rcq.volume import preintegrate as P

    tf = _tf(rng, K, lo, hi, kind)
    n = 40 if K == 7 else 160  # (at 64 points, entries up to about two steps long cross at most one point)
    (t_r, tau_r), (t_s, tau_s) = (_flat(*f(tf, lo, hi, n, L, 64)) for f in (P._build_table_linear,
                                                                          P._build_table_shared))
    sel = _no_whole_interval(tf, lo, hi, n)
    assert sel.sum() >= 2 * n  # the diagonal and more
    assert np.array_equal(t_s[sel].view(np.uint32), t_r[sel].view(np.uint32))
    assert np.array_equal(tau_s[sel].view(np.uint32), tau_r[sel].view(np.uint32))
    if kind == "deep":
        assert (tau_r[sel] > 25.0).any()
    if kind == "hard":
        assert (tau_r[sel] >= 1e30).any() and (t_r[sel, 3] < 1.0).any()
