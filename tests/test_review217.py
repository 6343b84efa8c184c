r"""review217: the pre-integrated TF gradient's table adjoint with the entries' adjoint kept in Dr.Jit, the composite
lanes carried in their walk, and leveled tables given the fused walk (issue 17, goal 3).

A user differentiates a 64-point TF's colours and opacities with ``order="preintegrated"`` (MNI scan, 256^2, table
1024) and times the gradient against a forward render: 6.42x idle (Session 24), goal 3 is at most 3x. Half of
``tf_adjoint``'s time was outside its kernels (review205): the replay's 4 n^2 entries' adjoint (16 MiB) copied to
NumPy, a NumPy mask, ``flatnonzero``, ``G[ent]`` uploads; then the composite lanes' pieces counted, recorded and
carried by two walks and a flat pass, their mask uploaded from a Python list. Now (``rcq.volume.preintegrate``):

* ``DEVICE_ENTRIES``: the mask, the entries' indices (``dr.compress``), the whole-interval count that decides
  ``method="auto"`` and each entry's adjoint stay in Dr.Jit: the same entries in the same order, the same float32
  values, so the same bits (tested on one thread);
* ``FUSED_COMPOSITES``: the composite lanes carried in the walk that makes their pieces, each piece's depth coefficient
  from the kept composite's colour (within review183's 1e-6 of the walk's own): within review185's bound of before;
  a lane with a piece whose reverse pass is not finite sends all of them back to the walk that records (bit for bit);
* ``LEVELED_FUSED``: a leveled table's levels (``error_target``) take review205's fused walk, each level's entries
  read from the stack (a level without depths: 1 - alpha), where before they took the walk that counts and records;
* ``KNOWN_SEGMENT``: the fused walks' TF lookups take their segment from the piece's interval, checked against its two
  breaks and moved where rounding passed one (``_lookup_near``), not by 63 compares a lookup at 64 points: the same
  segment, so the same bits.

Measured (BENCHMARKS.md review217, loaded, alternated): ``tf_gradient`` on a gradient's captured 64-point adjoints 698
-> 511 ms (0.73, A/A 0.96), the host's share 351 -> 168 ms; the 64-point gradient 6.59 -> 5.33 forward renders (0.81);
7 points unchanged. The reference: central differences of the float64 twin on a 64-point TF (a wrong composite carry,
dropped on purpose, fails them).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest


def _mod(name):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(f"_{name}_for_217", Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _hard_adjoints(rng, n, depth=True):
    """Entries' adjoints of a table of n: a third 0, some with one component alone not 0 (each of r, g, b, alpha, and
    the depth's), some -0.0 everywhere (not used: the NumPy mask's ``!= 0``), the rest random."""
    g = rng.normal(size=(n * n, 4)).astype(np.float32)
    gt = rng.normal(size=n * n).astype(np.float32)
    kind = rng.integers(0, 9, n * n)
    g[kind < 3] = 0.0
    gt[kind < 3] = 0.0
    for ch in range(4):  # one component alone
        one = kind == 3 + ch
        g[one] = 0.0
        g[one, ch] = 1.5
        gt[one] = 0.0
    only_tau = kind == 7
    g[only_tau] = 0.0
    gt[only_tau] = -0.75
    neg0 = (kind == 8) & (rng.uniform(size=n * n) < 0.5)
    g[neg0] = -0.0
    gt[neg0] = -0.0
    return g.ravel(), (gt if depth else None)


# slow tier (session 35): cases 0 and 2 (review185's easy TFs); the default run keeps each method on the hard TF with
# its points on the grid in [4-shared], [4-reverse] and [4-auto] ("auto" counts the whole intervals of the device
# entries, _whole_intervals_device)
@pytest.mark.parametrize("case, method", [
    pytest.param(c, m, id=f"{c}-{m}", marks=[] if c == 4 else [pytest.mark.slow])
    for c in (0, 2, 4) for m in ("shared", "reverse", "auto")])
def test_device_entries_change_no_bit(rng, monkeypatch, one_thread, method, case):
    """DEVICE_ENTRIES on against off (the NumPy mask, flatnonzero and uploads: the code before), the adjoints handed as
    Dr.Jit arrays (what tf_gradient hands now) and as NumPy: the same bits, on review185's cases (opacities 0 and 1 and
    colours 0 and 1 in the hard ones), adjoints with one component alone not 0 (each channel and the depth's: an
    entry the mask must keep) and -0.0 (one it must not); the device path is the one taken (a spy). Checked to fail:
    with _device_entries' depth term left out the sums differ (the entries with the depth's adjoint alone vanish)."""
    from rcq.volume import preintegrate as P

    mod = _mod("test_review185")
    K, n, length, hard, x = mod.CASES[case]
    tf = mod._tf(rng, K, hard, x)
    table = P.PreintegrationTable(tf, 0.0, 1.0, n, length)
    totals = table._totals(0)
    g, gt = _hard_adjoints(rng, n, table.depth is not None)
    monkeypatch.setattr(P, "FUSED_COMPOSITES", False)
    monkeypatch.setattr(P, "DEVICE_ENTRIES", False)
    ref = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    assert np.abs(ref[0]).max() > 0.1 and np.abs(ref[1]).max() > 0.1
    monkeypatch.setattr(P, "DEVICE_ENTRIES", True)
    calls = []
    orig = P._device_entries

    def spy(*a):
        out = orig(*a)
        calls.append(dr.width(out))
        return out

    monkeypatch.setattr(P, "_device_entries", spy)
    used = int(((g.reshape(-1, 4) != 0).any(axis=1) | (False if gt is None else gt != 0)).sum())
    for gg, tt in ((mi.Float(g), None if gt is None else mi.Float(gt)), (g, gt)):
        out = P.tf_adjoint(tf, 0.0, 1.0, n, length, gg, tt, method=method, totals=totals)
        assert np.array_equal(out[0], ref[0]) and np.array_equal(out[1], ref[1])
    assert calls == [used, used]


def test_device_entries_of_no_adjoint_and_wrong_sizes(rng, monkeypatch):
    """No entry used (every adjoint 0 or -0.0): zeros, as before; an adjoint array of the wrong size: a ValueError
    that names the array and how many it must hold (before: NumPy's reshape error)."""
    from rcq.volume import preintegrate as P

    mod = _mod("test_review185")
    tf = mod._tf(rng, 6, True)
    n = 16
    totals = P.PreintegrationTable(tf, 0.0, 1.0, n, 1.0)._totals(0)
    g = np.zeros(4 * n * n, np.float32)
    g[::7] = -0.0
    gc, ga = P.tf_adjoint(tf, 0.0, 1.0, n, 1.0, mi.Float(g), None, totals=totals)
    assert not gc.any() and not ga.any() and gc.shape == (6, 3)
    with pytest.raises(ValueError, match=f"g must hold {4 * n * n} adjoints"):
        P.tf_adjoint(tf, 0.0, 1.0, n, 1.0, mi.Float(g[:-4]), None, totals=totals)
    with pytest.raises(ValueError, match=f"g_tau must hold {n * n} adjoints"):
        P.tf_adjoint(tf, 0.0, 1.0, n, 1.0, mi.Float(g), mi.Float(g[:n * n - 1]), totals=totals)


# slow tier (session 35): the default run keeps the hard TF with its points on the grid in [4]
@pytest.mark.parametrize("case", [c if c == 4 else pytest.param(c, marks=pytest.mark.slow) for c in range(6)])
def test_fused_composites_within_review185s_bound(rng, monkeypatch, case):
    """FUSED_COMPOSITES: the composite lanes carried in their walk, each piece's depth coefficient B - A . (c_q -
    c_<=j) from the kept composite's colour c_q (_interval_composites', the build's arithmetic) where the recording
    walk took its own (the adjoint's arithmetic): they lie within review183's 1e-6, so the coefficient moves by
    A . dc_q and each lane's share by that times its depth's derivative, within review185's bound (its _compare: 1e-5
    of the largest component) of the code before, on review185's six cases; the fused carry is taken (a spy sees it
    return True) and the composite lanes carry a share the test can see (with them dropped, farther than the bound)."""
    from rcq.volume import preintegrate as P

    mod = _mod("test_review185")
    K, n, length, hard, x = mod.CASES[case]
    tf = mod._tf(rng, K, hard, x)
    g, gt = mod._adjoints(rng, n)
    table = P.PreintegrationTable(tf, 0.0, 1.0, n, length)
    totals = table._totals(0)
    gt = gt if table.depth is not None else None
    monkeypatch.setattr(P, "FUSED_COMPOSITES", False)
    before = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", totals=totals)
    monkeypatch.setattr(P, "FUSED_COMPOSITES", True)
    taken = []
    orig = P._composites_fused

    def spy(*a):
        taken.append(orig(*a))
        return taken[-1]

    monkeypatch.setattr(P, "_composites_fused", spy)
    after = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", totals=totals)
    assert taken == [True]
    mod._compare(after, before, tf)
    monkeypatch.setattr(P, "_composites_fused", lambda *a: True)  # (the composites' share dropped)
    without = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", totals=totals)
    scale = max(np.abs(before[0]).max(), np.abs(before[1]).max())
    assert max(np.abs(without[0] - before[0]).max(), np.abs(without[1] - before[1]).max()) > 1e-3 * scale


def test_fused_composites_fall_back_to_the_walk_that_records(rng, monkeypatch, one_thread):
    """A composite lane with a piece whose reverse pass is not finite (none of the tests' TFs has one, so review205's
    FUSED_SEND sends 30 % of the pieces there, by their start): the fused sums are dropped (nothing added) and every
    lane takes the walk that records, so the result is FUSED_COMPOSITES off's bit for bit (one thread)."""
    from rcq.volume import preintegrate as P

    mod = _mod("test_review185")
    tf = mod._tf(rng, 6, True)
    n, length = 24, 2.0
    g, gt = mod._adjoints(rng, n)
    table = P.PreintegrationTable(tf, 0.0, 1.0, n, length)
    gt = gt if table.depth is not None else None
    monkeypatch.setattr(P, "FUSED_SEND", 0.3)
    monkeypatch.setattr(P, "FUSED_COMPOSITES", False)
    before = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", totals=table._totals(0))
    monkeypatch.setattr(P, "FUSED_COMPOSITES", True)
    taken = []
    orig = P._composites_fused

    def spy(*a):
        taken.append(orig(*a))
        return taken[-1]

    monkeypatch.setattr(P, "_composites_fused", spy)
    after = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method="shared", totals=table._totals(0))
    assert taken == [False]
    assert np.array_equal(after[0], before[0]) and np.array_equal(after[1], before[1])


def _leveled(rng, K=7, n=24, length=2.5, count=3):
    from rcq.optics.transfer import LinearTF
    from rcq.volume.preintegrate import LeveledTable

    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0]
    a = rng.uniform(0.05, 0.5, K)
    # an opacity of 0, and a largest of 0.6 (-ln 0.4 = 0.92 a unit step): at a step of 2.5 its entries reach a depth
    # of 2.3, past ln 2 (depths kept), at 0.625 at most 0.57 (none)
    a[2], a[4] = 0.0, 0.6
    c = rng.uniform(0.0, 1.0, (K, 3))
    c[1, 2] = 1.0
    tf = LinearTF(np.c_[x, c, a])
    table = LeveledTable(tf, 0.0, 1.0, n, length, count)
    color, alpha = mi.Color3f(*[mi.Float(c[:, j].astype(np.float32)) for j in range(3)]), mi.Float(a.astype(np.float32))
    return tf, table.tf_carried(color, alpha), n, count


def test_leveled_tables_take_the_fused_walk(rng, monkeypatch):
    """LEVELED_FUSED: a leveled table's tf_gradient (3 levels, steps 2.5, 1.25, 0.625: the first with depths, the last
    without, so both of _entry_terms' depth branches and the level's offset in the stack are read) walks each level
    fused (a spy counts _fused_block's calls, 0 before) within review185's bound of the code before (the walk that
    counts, records, then carries), its adjoints random with a third 0 (the depth's only where the stack keeps
    depths). Measured: the opacities within 1.0e-7 of the largest, the colours equal. Checked to fail: with the
    level's offset in the stack left out (every level read level 0's entries) the opacities differ by 0.2 of it."""
    from rcq.volume import preintegrate as P

    mod = _mod("test_review185")
    tf, table, n, count = _leveled(rng)
    assert table._level_depths[0] and not table._level_depths[-1]
    rows = n * n * count
    keep = rng.uniform(size=rows) < 0.66
    g = (rng.normal(size=(rows, 4)) * keep[:, None]).astype(np.float32).ravel()
    gt = (rng.normal(size=rows) * keep).astype(np.float32)
    given = (mi.Float(g), mi.Float(gt))
    calls = []
    orig = P._fused_block

    def spy(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    monkeypatch.setattr(P, "_fused_block", spy)
    monkeypatch.setattr(P, "LEVELED_FUSED", False)
    before = table.tf_gradient(given=given)
    assert not calls
    monkeypatch.setattr(P, "LEVELED_FUSED", True)
    after = table.tf_gradient(given=given)
    assert len(calls) == count
    assert np.abs(before[0]).max() > 0.1 and np.abs(before[1]).max() > 0.1
    mod._compare(after, before, tf)


# -- against the float64 twin: a 64-point TF -----------------------------------------------------------------------
def _pts64():
    """A 64-point TF over [0, 1]: smooth colours and opacities, with exact 0s and 1s (opacity 0 at two points, 1 at
    one, red 1 at two neighbours)."""
    x = np.linspace(0.0, 1.0, 64)
    r = np.clip(0.5 + 0.5 * np.sin(7 * x), 0, 1)
    gr = 0.2 + 0.6 * x
    b = np.clip(0.9 - 0.8 * x ** 2, 0, 1)
    a = 0.15 + 0.5 * np.abs(np.sin(5 * x))
    a[10], a[11], a[40] = 0.0, 0.0, 1.0
    r[20], r[21] = 1.0, 1.0
    return "; ".join(" ".join(f"{v:.6g}" for v in row) for row in np.c_[x, r, gr, b, a])


def test_a_64_point_tf_gradient_matches_central_differences_of_the_twin(rng, monkeypatch):
    """The 64-point TF (hard values, :func:`_pts64`) with order="preintegrated", f = 1, table 64, through
    renderer.backward (the replay, TableAdjoint, tf_gradient, tf_adjoint with the switches on: the entries in Dr.Jit,
    the fused walk, the known segments and the fused composites, a spy sees them): 8 opacities and 6 colours across
    the TF (the opacities' neighbours of 0 and 1 among them) within review159's 2e-4 of max|fd| of the float64 twin's
    central differences (h = 1e-4; review159's derivation of the tolerance: the twin's entries agree with the float32
    table to 2e-5, the build's derivative is that of a quadrature with its cuts held; the opacity of 1 and the 0s are
    left out of the FD set: one-sided there, review159's own test). Measured 3.0e-6 (opacities), 1.7e-6 (colours).
    And a wrong adjoint fails it: the composite lanes' share dropped (their carry said done), the opacities err by
    more than the tolerance."""
    from rcq.volume import preintegrate as P
    from tests.test_gradients import _clear_preintegrated_rays, _reverse, _scene, _twin_loss

    monkeypatch.setattr(P, "TF_ADJOINT", "shared")
    integrator = {"tf": "linear", "tf_points": _pts64(), "order": "preintegrated", "preintegration_table": 64}
    data = np.random.default_rng(5).uniform(0, 1, (4, 5, 6)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0
    o, d = _clear_preintegrated_rays(rng, _scene(rng, integrator, data=data)[0], h=1e-4)
    dL = rng.uniform(0, 1, (48, 3))
    taken = []
    orig = P._composites_fused

    def spy(*a):
        taken.append(orig(*a))
        return taken[-1]

    monkeypatch.setattr(P, "_composites_fused", spy)
    seen = {"entries": 0, "near": 0}
    orig_entries, orig_near = P._device_entries, P._lookup_near

    def count(name, fn):
        def run(*a):
            seen[name] += 1
            return fn(*a)
        return run

    monkeypatch.setattr(P, "_device_entries", count("entries", orig_entries))
    monkeypatch.setattr(P, "_lookup_near", count("near", orig_near))
    # (session 34: 8 opacities and 6 colours, was 16 and 12: the twin's central differences were most of the test's
    # 11 s warm; kept: both ends and the opacities' neighbours of the 0s (9, 12) and of the 1 (39, 41))
    pick_a = np.r_[0, 9, 12, 25, 39, 41, 55, 63]
    # (colours inside (h, 1 - h): a colour of 1 cannot be raised, review159's own test takes it one-sided)
    pick_c = [(0, 3), (0, 44), (1, 30), (1, 63), (2, 15), (2, 52)]
    h = 1e-4
    for kind, picks in (("tf_points_alpha", [(i,) for i in pick_a]), ("tf_points_color", pick_c)):
        scene, _ = _scene(rng, integrator, data=data)
        R = scene.integrator().renderer
        grid, opts = R.grid(scene), R.options
        x0 = opts.tf.points[:, 1:4].T.copy() if kind == "tf_points_color" else opts.tf.points[:, 4].copy()
        assert all(2 * h < x0[idx] < 1 - 2 * h for idx in picks)

        def loss(x, kind=kind, scene=scene, grid=grid, opts=opts):
            return _twin_loss(scene, o, d, dL, grid, opts.with_traversed({kind: x.T if x.ndim == 2 else x}))

        fd = []
        for idx in picks:
            up, dn = x0.copy(), x0.copy()
            up[idx] += h
            dn[idx] -= h
            fd.append((loss(up) - loss(dn)) / (2 * h))
        fd = np.array(fd)
        g = _reverse(scene, f"integrator.{kind}", o, d, dL)
        g = (g.reshape(x0.shape) if kind == "tf_points_color" else g)[tuple(np.array(picks).T)]
        err = np.abs(g - fd).max() / np.abs(fd).max()
        print(f"64 points {kind}: max|g - fd| / max|fd| = {err:.2e} (max|fd| {np.abs(fd).max():.3g})")
        assert np.abs(fd).max() > 1e-2
        assert err < 2e-4, kind
        if kind == "tf_points_alpha":  # a wrong adjoint: the composites' share dropped
            assert taken and all(taken) and seen["entries"] and seen["near"]
            monkeypatch.setattr(P, "_composites_fused", lambda *a: True)
            scene2, _ = _scene(rng, integrator, data=data)
            wrong = _reverse(scene2, f"integrator.{kind}", o, d, dL)[pick_a]
            monkeypatch.setattr(P, "_composites_fused", spy)
            assert np.abs(wrong - fd).max() / np.abs(fd).max() > 2e-4


@pytest.mark.parametrize("K", [5, 64, 300])
def test_lookup_near_finds_the_counts_segment_from_any_guess(rng, K):
    """KNOWN_SEGMENT: _lookup_near (the segment from the piece's interval, moved up or down where the value lies past
    a break) against LinearTF.lookup_arrays (the count of breaks at or below the value; from 256 points its binary
    search), bit for bit in every output (k, k1, t, colour, opacity; compared as uint32, so NaN's bits too), for
    every guess q in 0 .. K from each value: values random, exactly at each break and one float32 ulp either side,
    below the first and above the last, -inf, +inf and NaN, on a TF whose positions include a float32 tie (1/3 and
    1/3 + 1e-12: one float32 value, the count takes the later point). Checked to fail: with the loop's downward step
    left out, a guess above the value keeps its wrong segment."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume.preintegrate import _lookup_near

    x = np.r_[0.0, np.sort(rng.uniform(0.01, 0.99, K - 4)), 1 / 3, 1 / 3 + 1e-12, 1.0]
    x = np.unique(x)
    x = np.sort(np.r_[x, np.linspace(0.001, 0.002, K - x.size)]) if x.size < K else x
    assert x.size == K and np.any(np.diff(x.astype(np.float32)) == 0)
    tf = LinearTF(np.c_[x, rng.uniform(0, 1, (K, 3)), rng.uniform(0, 1, K)])
    x32 = x.astype(np.float32)
    v = np.r_[rng.uniform(-0.1, 1.1, 64), x32, np.nextafter(x32, np.float32(-1)), np.nextafter(x32, np.float32(2)),
              -np.inf, np.inf, np.nan].astype(np.float32)
    C0 = mi.Color3f(*[mi.Float(tf.points[:, 1 + c].astype(np.float32)) for c in range(3)])
    A0 = mi.Float(tf.points[:, 4].astype(np.float32))
    X = mi.Float(x32)
    vv = mi.Float(np.tile(v, K + 1))
    qq = mi.UInt32(np.repeat(np.arange(K + 1, dtype=np.uint32), v.size))
    ref = tf.lookup_arrays(vv, C0, A0)
    out = _lookup_near(X, K, qq, vv, C0, A0)

    def bits(a):
        return np.asarray(a).view(np.uint32) if np.asarray(a).dtype == np.float32 else np.asarray(a)

    for r, o in zip(ref, out, strict=True):
        assert np.array_equal(bits(r), bits(o))
    assert np.asarray(ref[0]).max() == K - 1 and np.asarray(ref[0]).min() == 0


# slow tier (session 37): [easy] (cases 0 and 2, review185's easy TFs, as in test_device_entries_change_no_bit above);
# the default run keeps the known segment's same bits on the hard TFs and the TFs with points on the grid in
# tests/test_review217.py::test_known_segment_changes_no_bit_of_the_adjoint[hard] (cases 1, 3, 4, 5; 4.3 s cold all six)
@pytest.mark.parametrize("cases", [pytest.param((1, 3, 4, 5), id="hard"),
                                   pytest.param((0, 2), id="easy", marks=pytest.mark.slow)])
def test_known_segment_changes_no_bit_of_the_adjoint(rng, monkeypatch, one_thread, cases):
    """KNOWN_SEGMENT on against off in tf_adjoint's fused walks (shared and reverse) and the fused composites, on
    review185's six cases with the hard adjoints above: the same bits (one thread)."""
    from rcq.volume import preintegrate as P

    mod = _mod("test_review185")
    for case in cases:
        K, n, length, hard, x = mod.CASES[case]
        tf = mod._tf(rng, K, hard, x)
        table = P.PreintegrationTable(tf, 0.0, 1.0, n, length)
        g, gt = _hard_adjoints(rng, n, table.depth is not None)
        for method in ("shared", "reverse"):
            monkeypatch.setattr(P, "KNOWN_SEGMENT", False)
            ref = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=table._totals(0))
            monkeypatch.setattr(P, "KNOWN_SEGMENT", True)
            out = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=table._totals(0))
            assert np.array_equal(out[0], ref[0]) and np.array_equal(out[1], ref[1]), (case, method)
