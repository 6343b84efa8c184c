r"""review175: the pre-integration table's adjoint to a linear TF's points, without the pieces of width 0 and by one
reverse pass per piece (issue 17, goal 3).

A user differentiates a TF's colours and opacities with ``order="preintegrated"`` (``mi.render(scene, params)``
then ``dr.backward``; ``rcq fit``). Before, review171's table adjoint (``tf_adjoint(method="pieces")``) walked
every entry some ray took twice (a count of its pieces, then a record of each), then evaluated each piece 5 times
(the colours' share, then a forward-mode pass per point its quarter points read). But the build's loop steps past
every break behind the entry's first value by a piece of width 0 (it starts at the TF's first break, or last,
falling): on the MNI scan 75 % of the 64-point TF's 9.5 M pieces and 58 % of the 7-point TF's 127 k. Now
(``method="reverse"``, the default): the walk starts at the first break ahead (a binary search,
``_breaks_behind``; C and tau keep their bits), the count is the loop's cuts alone (``_piece_bound``, no piece
evaluated), and the opacities' share is one reverse pass per piece (by its two quarter points' opacities, then to
the points by their interpolation weights). Measured (BENCHMARKS.md, review175; a loaded machine, alternated in
one process): the 64-point TF's table adjoint 4.9 to 7.9 times faster, the 7-point one 1.8 to 2.5 times.

The bound against review171's pieces: the same pieces (the skipped ones add exactly 0), the same float32 primal
of each; the derivative of each piece is taken by the chain rule in another order (reverse: by each quarter
point's opacity, then times the hat weight; forward: the hat weight as the tangent), a few float32 ulps of each
piece's term, summed in float64 over at most some thousands of pieces per point here: far below review171's
bound of 1e-5 of the largest component (at least 1) against review159's lanes, which is used for both (measured:
1e-8 to 4e-8 on the MNI scan).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

TOL = 1e-5


def _tf(rng, K, hard=False, x=None):
    from rcq.optics.transfer import LinearTF

    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0] if x is None else np.asarray(x, np.float64)
    K = len(x)
    a = rng.uniform(0.0, 0.8, K)
    c = rng.uniform(0.0, 1.0, (K, 3))
    if hard:  # an opacity of 1 and of 0 inside, zero opacity at the first points (a support), colours of 0 and 1
        a[0], a[1], a[2], a[3] = 0.0, 0.0, 1.0, 0.0
        c[2, 0], c[3, 0], c[1, 1] = 1.0, 1.0, 0.0
    return LinearTF(np.c_[x, c, a])


def _adjoints(rng, n, gt=True):
    keep = rng.uniform(size=n * n) < 0.67
    g = (rng.normal(size=(n * n, 4)) * keep[:, None]).astype(np.float32).ravel()
    t = (rng.normal(size=n * n) * keep).astype(np.float32) if gt else None
    return mi.Float(g), None if t is None else mi.Float(t)


# (the fourth and fifth: control points on the table's grid, so that entries start and end exactly on a break)
CASES = [(9, 24, 1.7, False, None), (5, 32, 0.5, True, None), (7, 40, 6.0, False, None), (6, 16, 3.0, True, None),
         (5, 21, 1.0, True, [0.0, 0.25, 0.5, 0.75, 1.0]), (6, 11, 2.0, False, [0.0, 0.1, 0.3, 0.6, 0.9, 1.0])]
#: the default run's case of each test over CASES: the fifth (the hard TF: opacities of 0 and 1, a zero opacity below
#: the second point; its points on the table's grid, entries starting and ending exactly on a break); the rest slow
TIERED = [c if i == 4 else pytest.param(*c, marks=pytest.mark.slow) for i, c in enumerate(CASES)]


# slow tier (session 35): the default run keeps the hard TF with its points on the grid in [5-21-1.0-True-x4]
@pytest.mark.parametrize("K,n,length,hard,x", TIERED)
def test_reverse_adjoint_equals_review171s_pieces_and_review159s_lanes(rng, K, n, length, hard, x):
    """tf_adjoint(method="reverse") against "pieces" (review171's) and "lanes" (review159's, the reference), every
    entry's adjoint random but a third 0 (entries no ray took), the depth's too: within 1e-5 of the largest
    component (module docstring), every point's colour and opacity; the TFs with opacities of 0 and 1, a zero
    opacity below the second point (the walk starts past the support's lower end), points on the table's grid."""
    from rcq.volume.preintegrate import tf_adjoint

    tf = _tf(rng, K, hard, x)
    g, gt = _adjoints(rng, n)
    out = {m: tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=m) for m in ("lanes", "pieces", "reverse")}
    ref_c, ref_a = out["lanes"]
    scale = max(1.0, np.abs(ref_c).max(), np.abs(ref_a).max())
    assert np.abs(ref_a).max() > 0.1 and np.abs(ref_c).max() > 0.1  # (not a vacuous comparison)
    gc, ga = out["reverse"]
    for m in ("lanes", "pieces"):
        assert np.abs(gc - out[m][0]).max() <= TOL * scale, m
        assert np.abs(ga - out[m][1]).max() <= TOL * scale, m


def test_the_default_is_reverse_and_a_bad_method_is_refused():
    """TF_ADJOINT is "auto" (review191: reverse or shared by the whole TF intervals crossed; reverse before; the
    renderer's tf_gradient takes it); method="fast": ValueError naming the parameter and the allowed."""
    from rcq.volume import preintegrate

    assert preintegrate.TF_ADJOINT == "auto"
    tf = _tf(np.random.default_rng(0), 4)
    with pytest.raises(ValueError, match="method must be 'lanes', 'pieces' or 'reverse'"):
        preintegrate.tf_adjoint(tf, 0.0, 1.0, 8, 1.0, dr.full(mi.Float, 1.0, 8 * 8 * 4), None, method="fast")


def _walk(tf, n, length, skip, rec=True):
    from rcq.volume import preintegrate

    idx = dr.arange(mi.UInt32, n * n)
    C0 = mi.Color3f(*tf.points[:, 1:4].astype(np.float32).T)
    A0 = mi.Float(tf.points[:, 4].astype(np.float32))
    C, tau, cnt = preintegrate._walk_pieces(tf, 0.0, 1.0, n, length, 64, idx, C0, A0, skip=skip)
    counts = np.array(cnt).astype(np.int64)
    out = [np.array(C[ch]) for ch in range(3)] + [np.array(tau)]
    if not rec:
        return out, counts, None
    offsets = mi.UInt32((np.cumsum(counts) - counts).astype(np.uint32))
    bufs = [dr.zeros(mi.Float, int(counts.sum())) for _ in range(8)]
    preintegrate._walk_pieces(tf, 0.0, 1.0, n, length, 64, idx, C0, A0, offsets, bufs, skip=skip)
    return out, counts, [np.array(b) for b in bufs]


# slow tier (session 35): the default run keeps the hard TF with its points on the grid in [5-21-1.0-True-x4]
@pytest.mark.parametrize("K,n,length,hard,x", TIERED)
def test_the_walk_skips_the_pieces_of_width_zero_alone(rng, K, n, length, hard, x):
    """_walk_pieces(skip=True) against skip=False on every entry of the table (rising, falling, constant; starting
    and ending on breaks where the points are on the grid): each entry's colour and depth the same bits, and the
    same pieces of positive width, bit for bit (interval, transmittance before, colour after; the ends by value:
    the walk before stepped onto a break at s_f of a falling entry, u = (x - s_f)/d = -0.0), in the same order;
    what it leaves out are pieces of width 0 alone, and it leaves out some (before: every rising entry stepped
    from the TF's first break)."""
    tf = _tf(rng, K, hard, x)
    a, ca, ra = _walk(tf, n, length, False)
    b, cb, rb = _walk(tf, n, length, True)
    for va, vb in zip(a, b, strict=True):
        assert np.array_equal(va.view(np.uint32), vb.view(np.uint32))
    pos_a = ra[1] > ra[0]
    pos_b = rb[1] > rb[0]
    assert np.all(rb[1] >= rb[0])
    for k in range(8):  # (u, u_next by value: a break at s_f of a falling entry, u = -0.0 before, 0.0 now)
        if k < 2:
            assert np.array_equal(ra[k][pos_a], rb[k][pos_b]), k
        else:
            assert np.array_equal(ra[k][pos_a].view(np.uint32), rb[k][pos_b].view(np.uint32)), k
    assert (cb <= ca).all() and cb.sum() < ca.sum()


@pytest.mark.parametrize("alpha,length,deep", [(0.6, 1.0, False), (0.999, 12.0, True)])
def test_the_count_without_pieces_bounds_the_walk(rng, alpha, length, deep):
    """_piece_bound (the loop's cuts alone) against the walk's own count (skip=True), every entry: equal where no
    entry's depth passes DEPTH_DONE = 25 (opacities 0.57 to 0.6, one step: depth at most 0.92); larger for some
    where it does (opacities 0.949 to 0.999 over 12 steps: every entry's depth 35 to 83, so past 25 the walk takes
    each affine piece whole where the bound counts its sub-pieces of depth 1),
    never smaller; there the reverse adjoint, whose records leave the slots past an entry's own pieces as pieces
    of width 0, still equals review171's pieces within the bound."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume import preintegrate

    K, n = 7, 24
    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0]
    tf = LinearTF(np.c_[x, rng.uniform(0, 1, (K, 3)), rng.uniform(0.95, 1.0, K) * alpha])
    _, counts, _ = _walk(tf, n, length, True, rec=False)
    bound = np.array(preintegrate._piece_bound(tf, 0.0, 1.0, n, length, 64, dr.arange(mi.UInt32, n * n)))
    assert (bound >= counts).all()
    assert (bound > counts).any() == deep
    g, gt = _adjoints(rng, n)
    gc, ga = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="reverse")
    rc, ra = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="pieces")
    scale = max(1.0, np.abs(rc).max(), np.abs(ra).max())
    assert np.abs(ra).max() > 0.1
    assert np.abs(gc - rc).max() <= TOL * scale and np.abs(ga - ra).max() <= TOL * scale


# slow tier (session 35): the default run keeps a random subset sent to the forward passes in [0.3]
@pytest.mark.parametrize("share", [0.3, pytest.param(1.0, marks=pytest.mark.slow)])
def test_pieces_left_to_the_forward_passes(rng, monkeypatch, share):
    """The reverse pass leaves the pieces where it is not finite to review171's forward passes (which drop what is
    not finite point by point). No piece of these TFs is such (nor of the MNI scan's), so a share of them, chosen
    at random (30 %, all), is sent there besides: the gradient equals review171's pieces within the bound, so
    the forward passes on a compressed subset add each piece's share once, to the right points."""
    from rcq.volume import preintegrate

    orig = preintegrate._reverse_opacities
    sent = []

    def spy(*a, **k):
        mask = mi.Bool(rng.uniform(size=dr.width(a[0])) < share)
        sent.append(int(dr.count(mask)[0]))
        return orig(*a, forward_also=mask, **k)

    tf = _tf(rng, 6, True)
    n = 24
    g, gt = _adjoints(rng, n)
    rc, ra = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 2.0, g, gt, method="pieces")
    monkeypatch.setattr(preintegrate, "_reverse_opacities", spy)
    gc, ga = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 2.0, g, gt, method="reverse")
    assert sent and sent[0] > 100
    scale = max(1.0, np.abs(rc).max(), np.abs(ra).max())
    assert np.abs(gc - rc).max() <= TOL * scale and np.abs(ga - ra).max() <= TOL * scale


# slow tier (session 35): the default run keeps the hard TF with its points on the grid in [5-21-1.0-True-x4]
@pytest.mark.parametrize("K,n,length,hard,x", TIERED)
def test_the_plain_build_skips_them_too_with_the_same_bits(rng, monkeypatch, K, n, length, hard, x):
    """build_tables (the forward table, rebuilt at each change of the TF: each step of a TF fit) steps past the
    breaks behind each entry's start without a piece of width 0 now, as the adjoint's walk: the table and the
    depths the same bits as the build with skip=False (before: every entry's loop started at the TF's first break;
    measured 2.0 times faster at 64 points, 1.5 at 7, BENCHMARKS.md review175). The default skips where wrt is None
    alone (a differentiated build keeps review117's tangents at a break on the entry's start). (review183: with
    SHARED_BUILD False, the reference build; the default shares whole intervals, tests/test_review183.py.)"""
    from rcq.volume import preintegrate

    monkeypatch.setattr(preintegrate, "SHARED_BUILD", False)
    tf = _tf(rng, K, hard, x)
    a = preintegrate._build_table_linear(tf, 0.0, 1.0, n, length, 64, skip=False)
    calls = []
    orig = preintegrate._breaks_behind

    def spy(*args):
        calls.append(1)
        return orig(*args)

    monkeypatch.setattr(preintegrate, "_breaks_behind", spy)
    b = preintegrate.build_tables(tf, 0.0, 1.0, n, length)
    assert calls == [1]
    for va, vb in ((a[0].array, b[0].array), (a[1], b[1])):
        assert np.array_equal(np.array(va).view(np.uint32), np.array(vb).view(np.uint32))
    preintegrate.build_tables(tf, 0.0, 1.0, n, length, wrt="lo")
    assert calls == [1]
