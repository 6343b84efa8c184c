r"""review185: the pre-integration table's adjoint with each whole TF interval's pieces carried once per (table
diagonal, interval), ``tf_adjoint(method="shared")`` (issue 17, goal 3).

A user differentiates a TF's colours and opacities with ``order="preintegrated"``. Before, review175's table
adjoint (``method="reverse"``, the default) walked and then reverse-differentiated every piece of every entry some
ray took: on the MNI scan with a 64-point TF 2.35 M pieces, of which 1.81 M lie in a TF interval the entry crosses
whole. Every entry of one diagonal (s_b - s_f fixed) crosses such an interval by the same pieces (review183's
build shares them, ``_interval_composites``), and the loss's part by each of them is linear in the entry's adjoint
(``_tf_adjoint_shared``'s docstring derives it): so ``method="shared"`` sums the entries' adjoints onto the
(diagonal, interval) composites (A = sum T_q g_C, B = sum g_tau - g_C . (C - C_after q)) and carries the 30 k
composite pieces once, the entries' 537 k partial pieces as review175 did. Measured (BENCHMARKS.md review185,
alternated in one process, two runs): the 64-point TF's tf_adjoint 0.639 and 0.515 s against reverse's 0.812 and
0.583 s, the 7-point TF's 0.136 and 0.087 s against 0.036 and 0.054 s (almost no entry crosses a whole interval
there), so the default stays ``"reverse"``.

The bound against review175's reverse (and review159's lanes, the reference): the same pieces' derivatives, of
the same float32 primal but for the composite pieces' values, taken from the interval's first break
(x + u d) rather than from the entry's s_f (s_f + u' d), a few float32 ulps (6e-8 relative each) of each value,
and of the composites' transmittances (products in another order), the sums A and B in float64: a few ulps of
each piece's term where its derivative is of order one, summed in float64, within review175's 1e-5 of the largest
component (at least 1) (measured 2e-9 to 8e-7), where the opacities are not near 1: there each value's ulp
moves the depth's derivative by its condition 1/(1 - alpha) (opacities up to 0.999: measured up to 3.7e-5 of the
largest, bound 16 ulps times 1000, 9.5e-4). Not at a point of opacity exactly 1: the derivative there diverges
(the depth's -ln(1 - alpha) by alpha, 1/(1 - alpha), integrated up to the point: logarithmically), and each split
of the interval into pieces rounds it to another finite number (measured: 2.3 to 21 apart on derivatives of 45 to
262 at alpha = 1; 1e-3 at alpha = 0.999 on 58, 0.1 at 0.99999 on 2e5): there both are finite, as review159 asks.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

TOL = 1e-5

# (as review175's: K, n, step length, hard (opacities 0 and 1, colours 0 and 1), points on the table's grid)
CASES = [(9, 24, 1.7, False, None), (5, 32, 0.5, True, None), (7, 40, 6.0, False, None), (6, 16, 3.0, True, None),
         (5, 21, 1.0, True, [0.0, 0.25, 0.5, 0.75, 1.0]), (6, 11, 2.0, False, [0.0, 0.1, 0.3, 0.6, 0.9, 1.0])]


def _tf(rng, K, hard=False, x=None):
    from rcq.optics.transfer import LinearTF

    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0] if x is None else np.asarray(x, np.float64)
    K = len(x)
    a = rng.uniform(0.0, 0.8, K)
    c = rng.uniform(0.0, 1.0, (K, 3))
    if hard:  # opacity 0 at the first two points, 1 at the third, 0 at the fourth; colours of 0 and 1
        a[0], a[1], a[2], a[3] = 0.0, 0.0, 1.0, 0.0
        c[2, 0], c[3, 0], c[1, 1] = 1.0, 1.0, 0.0
    return LinearTF(np.c_[x, c, a])


def _adjoints(rng, n):
    keep = rng.uniform(size=n * n) < 0.67
    g = (rng.normal(size=(n * n, 4)) * keep[:, None]).astype(np.float32).ravel()
    t = (rng.normal(size=n * n) * keep).astype(np.float32)
    return mi.Float(g), mi.Float(t)


def _compare(out, ref, tf):
    """``out`` against ``ref`` within TOL of the largest component (or, where the TF's opacities near 1, 16 float32
    ulps of the values amplified by the depth's condition 1/(1 - alpha), module docstring), the opacities of
    exactly 1 finite alone."""
    scale = max(1.0, np.abs(ref[0]).max(), np.abs(ref[1]).max())
    one = tf.points[:, 4] >= 1.0
    a_max = tf.points[~one, 4].max()
    tol = max(TOL, 16 * 2.0 ** -24 / (1.0 - a_max))
    assert np.abs(out[0] - ref[0]).max() <= tol * scale
    assert np.abs(out[1][~one] - ref[1][~one]).max() <= tol * scale
    assert np.isfinite(out[1]).all()


# slow tier (session 34): the default run keeps random and hard TFs, a short and a long table, and given control
# points in tests/test_review185.py::test_shared_equals_reverse_and_review159s_lanes's first, second and last cases
@pytest.mark.parametrize("K,n,length,hard,x", [
    c if i in (0, 1, 5) else pytest.param(*c, marks=pytest.mark.slow) for i, c in enumerate(CASES)])
def test_shared_equals_reverse_and_review159s_lanes(rng, K, n, length, hard, x):
    """tf_adjoint(method="shared") against "reverse" (review175's) and "lanes" (review159's, the reference): every
    entry's adjoint random, a third 0, the depth's too; within 1e-5 of the largest component (module docstring),
    every colour and every opacity but those exactly 1 (finite there). Before: method="shared" was a ValueError.
    Entries do cross whole intervals here (the sharing is exercised: checked by the next test's spy)."""
    from rcq.volume.preintegrate import tf_adjoint

    tf = _tf(rng, K, hard, x)
    g, gt = _adjoints(rng, n)
    out = {m: tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=m) for m in ("lanes", "reverse", "shared")}
    assert np.abs(out["lanes"][0]).max() > 0.1 and np.abs(out["lanes"][1]).max() > 0.1
    for m in ("lanes", "reverse"):
        _compare(out["shared"], out[m], tf)


# slow tier (session 35): [0.6-1.0] (1.5 s cold); the default run keeps the whole intervals carried once per diagonal
# (fewer pieces than review175's bound, fewer again in the composites) and the gradient within the bound in
# [0.999-12.0], whose entries are also deep past DEPTH_DONE
@pytest.mark.parametrize("alpha,length", [pytest.param(0.6, 1.0, marks=pytest.mark.slow), (0.999, 12.0)])
def test_whole_intervals_are_carried_once_per_diagonal_and_deep_entries_agree(rng, monkeypatch, alpha, length):
    """A 12-point TF, table 48 (entries spanning up to 47/48 of the range cross up to 10 intervals whole): the
    entries' own pieces carried (the first _carry_pieces call) are fewer than review175's (its _piece_bound
    count) by the whole intervals' pieces, which go to the composites (the second call, fewer again), and the
    gradient is reverse's within the bound; also with opacities 0.949 to 0.999 over 12 steps, every entry deep
    past DEPTH_DONE = 25 (there the entries' build widens pieces by the entry's depth, the composites' by their
    own: the pieces past it differ, weighted below e^-25, and tau's adjoint g_tau reaches them)."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume import preintegrate

    K, n = 12, 48
    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0]
    tf = LinearTF(np.c_[x, rng.uniform(0, 1, (K, 3)), rng.uniform(0.95, 1.0, K) * alpha])
    g, gt = _adjoints(rng, n)
    ref = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="reverse")
    widths = []
    orig = preintegrate._carry_pieces

    def spy(*a, **k):
        widths.append(dr.width(a[3]))
        return orig(*a, **k)

    monkeypatch.setattr(preintegrate, "_carry_pieces", spy)
    out = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared")
    ent = np.flatnonzero(np.any(np.array(g).reshape(-1, 4) != 0, axis=1) | (np.array(gt) != 0))
    bound = int(np.array(preintegrate._piece_bound(tf, 0.0, 1.0, n, length, 64, mi.UInt32(ent))).sum())
    assert len(widths) == 2
    assert widths[0] < 0.8 * bound and widths[1] < widths[0]
    assert np.abs(ref[1]).max() > 0.1
    _compare(out, ref, tf)


# slow tier (session 35): [1.0] (1.3 s cold); the default run keeps composites left to the entries, the gradient
# within the bound of reverse's, in [0.5]
@pytest.mark.parametrize("share", [0.5, pytest.param(1.0, marks=pytest.mark.slow)])
def test_composites_left_to_the_entries(rng, monkeypatch, share):
    """A composite whose pieces' reverse pass is not finite (a piece at an opacity of 1: review175 drops what is
    not finite per entry's piece, not linearly in the entries' adjoints) is walked by the entries themselves: half
    of them, then all, marked so at random; the gradient is reverse's within the bound (all: the same pieces as
    reverse's, measured the same bits)."""
    from rcq.volume import preintegrate

    orig = preintegrate._composites_finite

    def marked(*a):
        good = orig(*a)
        return good & mi.Bool(rng.uniform(size=dr.width(good)) >= share)

    tf = _tf(rng, 7, False)
    n = 32
    g, gt = _adjoints(rng, n)
    ref = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 2.0, g, gt, method="reverse")
    monkeypatch.setattr(preintegrate, "_composites_finite", marked)
    out = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 2.0, g, gt, method="shared")
    _compare(out, ref, tf)


def test_a_bad_method_names_shared_too():
    """method="fast": ValueError naming the parameter and the four allowed (before: three)."""
    from rcq.volume import preintegrate

    assert preintegrate.TF_ADJOINT == "auto"  # (review191; "reverse" before)
    tf = _tf(np.random.default_rng(0), 4)
    with pytest.raises(ValueError, match="method must be 'lanes', 'pieces' or 'reverse' .*or 'shared'"):
        preintegrate.tf_adjoint(tf, 0.0, 1.0, 8, 1.0, dr.full(mi.Float, 1.0, 8 * 8 * 4), None, method="fast")


def _review159():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_review159_for_185", Path(__file__).with_name("test_review159.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# slow tier (session 34): the default run keeps the shared adjoint against review159's central differences (f = 1,
# the hard TF) in tests/test_review205.py::test_review159s_finite_differences_hold_with_the_fused_walk
@pytest.mark.slow
def test_review159s_finite_differences_hold_with_shared(rng, monkeypatch):
    """review159's checks of mi.render's TF gradient (reverse mode, dr.backward) against the float64 twin's
    differences, with TF_ADJOINT = "shared" (what a user who sets it gets): central differences of every colour
    and opacity within 2e-4 of max|fd| (f = 1 and f = 3, table 32), and the hard TF (an opacity of 1 and one of
    0): the one-sided difference at the 0, a finite gradient at the 1. The shared adjoint is the one taken (a
    spy counts its calls)."""
    from rcq.volume import preintegrate

    mod = _review159()
    calls = []
    orig = preintegrate._tf_adjoint_shared

    def spy(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    monkeypatch.setattr(preintegrate, "TF_ADJOINT", "shared")
    monkeypatch.setattr(preintegrate, "_tf_adjoint_shared", spy)
    for integrator in (mod.CASES[0], mod.CASES[3]):
        mod.test_reverse_tf_gradients_match_central_differences_of_the_twin(rng, integrator)
    mod.test_opacities_of_zero_and_one_take_the_one_sided_derivative(rng)
    assert len(calls) >= 4
