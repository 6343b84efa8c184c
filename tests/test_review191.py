r"""review191: the pre-integration table's adjoint writes a piece's four shares of a TF point as one packet, and
``tf_adjoint``'s default picks ``"reverse"`` or ``"shared"`` by the whole TF intervals crossed (issue 17, goal 3).

A user differentiates a TF's colours and opacities with ``order="preintegrated"`` (the MNI scan, a 64-point TF, a
table of 1024). Before, review175's carry of the recorded pieces (``_carry_pieces``, reverse pass) scatter-added
each share on its own: per piece, the three colours' and the opacity's shares to the two points of each quarter
point's interpolant, 16 float64 scatter-adds (8 of them masked to the pieces within rounding of a break), a fifth
of the reverse pass's time (measured: 8 scatter-adds of the 2.35 M pieces into 64 points 69 ms of CPU, 2 packets of
4 floats 12 ms). Now (``PACKET_SCATTER``) the four shares of a point are one packet scatter-add into a point-major
(K, 4) array: 4 per piece (2 masked), the same float64 terms, their sums in another order alone (measured on the
MNI scan's adjoint: 2e-15 of the largest component apart; tf_adjoint 0.90 of its CPU time with reverse, 0.90 with
shared, whose whole intervals' four sums per composite lane went into one packet too).

Before, ``TF_ADJOINT`` was ``"reverse"`` though ``"shared"`` was 0.75 of its CPU time at 64 points and 0.56 at
128 (and 1.4 to 7.8 times it at 32, 16 and 7 points). Now ``"auto"`` takes shared where the entries used cross at
least ``SHARED_FROM`` (1 M) whole TF intervals (``whole_intervals``: 7 k, 43 k, 0.37 M, 2.2 M and 7.9 M on the MNI
scan's adjoints at 7, 16, 32, 64 and 128 points), reverse elsewhere.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

# (K, n, step length, hard: opacities 0 and 1, colours 0 and 1 and past them, points on the table's grid)
CASES = [(9, 24, 1.7, False, None), (5, 32, 0.5, True, None), (6, 16, 3.0, True, None),
         (5, 21, 1.0, True, [0.0, 0.25, 0.5, 0.75, 1.0]), (6, 11, 2.0, False, [0.0, 0.1, 0.3, 0.6, 0.9, 1.0])]
#: the default run's case of the carry's tests: the fourth (the hard TF, its points on the table's grid); the rest slow
TIERED = [c if i == 3 else pytest.param(*c, marks=pytest.mark.slow) for i, c in enumerate(CASES)]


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


def _colours(tf, hard):
    """The colours the adjoint is taken at (a fit's traversed array, which may leave [0, 1]: the pieces' colours
    clipped there, their shares 0): the TF's, two of them past 0 and 1 where ``hard``."""
    c = np.array(tf.points[:, 1:4], np.float32)
    if hard:
        c[1, 0], c[3, 2] = -0.2, 1.3
    return mi.Color3f(c.T)


def _adjoints(rng, n):
    keep = rng.uniform(size=n * n) < 0.67
    g = (rng.normal(size=(n * n, 4)) * keep[:, None]).astype(np.float32).ravel()
    t = (rng.normal(size=n * n) * keep).astype(np.float32)
    return mi.Float(g), mi.Float(t)


# slow tier (session 35): the default run keeps the hard TF with its points on the grid in [5-21-1.0-True-x3]
@pytest.mark.parametrize("K,n,length,hard,x", TIERED)
def test_packet_carry_is_the_same_sums(rng, monkeypatch, K, n, length, hard, x):
    """``method="reverse"``: the packet carry's gradient against the per-share scatter-adds' (``PACKET_SCATTER``
    False, review175's): the same float64 terms (each share taken to float64, then the two quarter points' of a point
    added), summed in another order. Each sum of m terms t_i differs from another order's by at most 2 (m - 1)
    2^-53 sum |t_i|; the terms are recorded (a spy on ``_hat_scatter_points``: the shares per quarter point, each
    hat share at most |v|), so the bound is that of these sums, per component, plus one rounding of the result
    (the forward passes' shares, of pieces whose reverse pass is not finite, added after it alike in both)."""
    from rcq.volume import preintegrate

    tf = _tf(rng, K, hard, x)
    g, gt = _adjoints(rng, n)
    monkeypatch.setattr(preintegrate, "PACKET_SCATTER", False)
    col = _colours(tf, hard)
    old = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="reverse", color=col)
    monkeypatch.setattr(preintegrate, "PACKET_SCATTER", True)
    mass, terms = np.zeros((K, 4)), [0]
    orig = preintegrate._hat_scatter_points

    def spy(K_, shares, at1, at3):
        ends = [(np.array(at[0]), np.array(at[1])) for at in (at1, at3)]
        for ch, (v1, v3) in enumerate(shares):
            for (k, kk), v in zip(ends, (v1, v3), strict=True):
                a = np.abs(np.array(v, np.float64))
                np.add.at(mass[:, ch], k, a)  # (each hat share at most |v|: 1 - t and t in [0, 1])
                np.add.at(mass[:, ch], kk, a)
        terms[0] += 4 * dr.width(at1[0])
        return orig(K_, shares, at1, at3)

    monkeypatch.setattr(preintegrate, "_hat_scatter_points", spy)
    new = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="reverse", color=col)
    assert terms[0] > 0
    bound = 2.0 * terms[0] * 2.0 ** -53 * mass + 2.0 ** -52 * np.abs(np.c_[old[0], old[1]])
    assert (np.abs(new[0] - old[0]) <= bound[:, :3]).all()
    assert (np.abs(new[1] - old[1]) <= bound[:, 3]).all()
    assert np.abs(old[1]).max() > 0.01 and np.abs(old[0]).max() > 0.01


# slow tier (session 35): the default run keeps the hard TF with its points on the grid in [5-21-1.0-True-x3]
@pytest.mark.parametrize("K,n,length,hard,x", TIERED)
def test_packet_carry_shared(rng, monkeypatch, K, n, length, hard, x):
    """``method="shared"``: the same against ``PACKET_SCATTER`` False, whose composites' sums A and B (float64,
    another order now: one packet of four per lane) are taken to float32, so a float64 difference can move them by
    an ulp: review185's bound (1e-5 of the largest component, at least 1; the depth's condition 1/(1 - alpha)
    times 16 float32 ulps where the opacities near 1; an opacity of exactly 1 finite alone)."""
    from rcq.volume import preintegrate

    tf = _tf(rng, K, hard, x)
    g, gt = _adjoints(rng, n)
    monkeypatch.setattr(preintegrate, "PACKET_SCATTER", False)
    col = _colours(tf, hard)
    old = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", color=col)
    monkeypatch.setattr(preintegrate, "PACKET_SCATTER", True)
    new = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", color=col)
    scale = max(1.0, np.abs(old[0]).max(), np.abs(old[1]).max())
    one = tf.points[:, 4] >= 1.0
    tol = max(1e-5, 16 * 2.0 ** -24 / (1.0 - tf.points[~one, 4].max()))
    assert np.abs(new[0] - old[0]).max() <= tol * scale
    assert np.abs(new[1][~one] - old[1][~one]).max() <= tol * scale
    assert np.isfinite(new[1]).all()


def test_a_piece_writes_four_scatters_not_sixteen(rng, monkeypatch):
    """The carry's scatter-adds over the recorded pieces (arrays of the pieces' width): 4 (2 packets, 2 masked to
    the pieces within rounding of a break) per reverse pass, each carrying 4 floats; before, 16 single ones
    (review175's ``_hat_scatter``: 4 per share, 3 colours and the opacity)."""
    from rcq.volume import preintegrate

    tf = _tf(rng, 7)
    n = 32
    g, gt = _adjoints(rng, n)
    widths = []
    scatter_add, scatter_reduce = dr.scatter_add, dr.scatter_reduce

    def spy_add(target, value, index, active=True, **k):
        widths.append(("single", dr.width(index)))
        return scatter_add(target, value, index, active, **k)

    def spy_reduce(op, target, value, index, active=True, **k):
        widths.append(("packet" if not isinstance(value, mi.Float64) else "single", dr.width(index)))
        return scatter_reduce(op, target, value, index, active, **k)

    walked = []
    orig = preintegrate._carry_pieces

    def spy_carry(*a, **k):
        walked.append(dr.width(a[3]))
        return orig(*a, **k)

    monkeypatch.setattr(preintegrate, "_carry_pieces", spy_carry)
    monkeypatch.setattr(dr, "scatter_add", spy_add)
    monkeypatch.setattr(dr, "scatter_reduce", spy_reduce)
    preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 1.0, g, gt, method="reverse")
    monkeypatch.undo()
    assert len(walked) == 1 and walked[0] > 1000
    per_piece = [kind for kind, w in widths if w == walked[0]]
    assert per_piece.count("packet") == 4 and per_piece.count("single") == 0


def _whole_twin(tf, lo, hi, n, ent):
    """Per entry, by a loop over the TF's breaks: the float32 values s_f = lo + i step, s_b = lo + j step (as
    ``_entries``), the breaks past s_f up to s_b in ray order (rising s_f < x <= s_b, falling s_b <= x < s_f: a
    break at s_f is behind the walk's start), less one, at least 0; summed."""
    x = [np.float32(v) for v in tf.points[:, 0]]
    step = np.float32((hi - lo) / max(n - 1, 1))
    total = 0
    for e in ent:
        i, j = divmod(int(e), n)
        s_f = np.float32(np.float32(lo) + np.float32(np.float32(i) * step))
        s_b = np.float32(np.float32(lo) + np.float32(np.float32(j) * step))
        if s_f < s_b:
            crossed = sum(1 for xb in x if s_f < xb <= s_b)
        elif s_f > s_b:
            crossed = sum(1 for xb in x if s_b <= xb < s_f)
        else:
            crossed = 0
        total += max(crossed - 1, 0)
    return total


@pytest.mark.parametrize("K,n,length,hard,x", CASES + [(5, 17, 1.0, False, [0.0, 0.25, 0.5, 0.75, 1.0])])
def test_whole_intervals_against_a_loop(rng, K, n, length, hard, x):
    """``whole_intervals`` (the count ``method="auto"`` decides by) against a loop per entry and break, on random
    entries and on the hard ones: the diagonal (none), the first row and column (from and to the first point,
    x = 0) and entries whose ends lie on a break (points on the table's grid; at 17 entries, step 1/16, exactly)."""
    from rcq.volume import preintegrate

    tf = _tf(rng, K, hard, x)
    ent = np.unique(np.r_[rng.integers(0, n * n, 200), np.arange(n) * (n + 1), np.arange(n), np.arange(n) * n])
    assert preintegrate.whole_intervals(tf, 0.0, 1.0, n, ent) == _whole_twin(tf, 0.0, 1.0, n, ent)
    assert preintegrate.whole_intervals(tf, 0.0, 1.0, n, np.arange(n) * (n + 1)) == 0  # the diagonal
    assert preintegrate.whole_intervals(tf, 0.0, 1.0, n, []) == 0


def test_whole_intervals_at_breaks_on_the_grid():
    """Points at 0, 1/4, 1/2, 3/4, 1 and a table of 17 (step 1/16, exact in float32): the entry from 0 to 1 crosses
    the breaks 1/4, 1/2, 3/4 and 1 past its start: 3 whole intervals (the walk's pieces reach the first break, then
    takes [1/4, 1/2], [1/2, 3/4], [3/4, 1] whole); from 1/4 to 3/4: 1 (1/4 is behind the start: [1/4, 1/2] in
    pieces, [1/2, 3/4] whole); from 3/4 to 1/4 (falling): 1 alike; from 1/4 to 1/2: 0; from 0 to 0.3: 0."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume import preintegrate

    x = [0.0, 0.25, 0.5, 0.75, 1.0]
    tf = LinearTF(np.c_[x, np.full((5, 3), 0.5), np.full(5, 0.3)])
    n = 17
    for (i, j), want in {(0, 16): 3, (4, 12): 1, (12, 4): 1, (4, 8): 0, (0, 5): 0, (16, 0): 3}.items():
        assert preintegrate.whole_intervals(tf, 0.0, 1.0, n, [i * n + j]) == want, (i, j)


@pytest.mark.parametrize("share_from,expected", [(0, "shared"), (10**12, "reverse")])
def test_auto_takes_shared_from_the_threshold(rng, monkeypatch, share_from, expected):
    """``TF_ADJOINT`` is ``"auto"``: with ``SHARED_FROM`` at 0 the table adjoint is review185's shared one, at
    1e12 review175's reverse one, and the gradient is that method's own."""
    from rcq.volume import preintegrate

    assert preintegrate.TF_ADJOINT == "auto" and preintegrate.SHARED_FROM == 1_000_000
    tf = _tf(rng, 7)
    n = 24
    g, gt = _adjoints(rng, n)
    monkeypatch.setattr(preintegrate, "SHARED_FROM", share_from)
    called = []
    for name in ("_tf_adjoint_shared", "_tf_adjoint_pieces"):
        orig = getattr(preintegrate, name)

        def spy(*a, _orig=orig, _name=name, **k):
            called.append(_name)
            return _orig(*a, **k)

        monkeypatch.setattr(preintegrate, name, spy)
    out = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 1.5, g, gt)
    assert called == ["_tf_adjoint_shared" if expected == "shared" else "_tf_adjoint_pieces"]
    ref = preintegrate.tf_adjoint(tf, 0.0, 1.0, n, 1.5, g, gt, method=expected)
    # (two calls of one method: the same terms, their float64 sums in the order the threads took them; well within
    # review175's 1e-5 of the largest component)
    scale = max(1.0, np.abs(ref[0]).max(), np.abs(ref[1]).max())
    assert np.abs(out[0] - ref[0]).max() <= 1e-5 * scale and np.abs(out[1] - ref[1]).max() <= 1e-5 * scale


def test_auto_is_refused_by_name_when_misspelt():
    """method="automatic": ValueError naming the parameter and every allowed value, "auto" among them."""
    from rcq.volume import preintegrate

    tf = _tf(np.random.default_rng(0), 4)
    with pytest.raises(ValueError, match="method must be .*'shared' or 'auto'.*'automatic'"):
        preintegrate.tf_adjoint(tf, 0.0, 1.0, 8, 1.0, dr.full(mi.Float, 1.0, 8 * 8 * 4), None, method="automatic")
