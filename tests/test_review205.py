r"""review205: the pre-integrated TF gradient's table adjoint without recompiles, its composites kept per TF (issue 17,
goal 3).

A user differentiates a TF's colours and opacities with ``order="preintegrated"`` and times the gradient against a
forward render (``benchmarks/grad_cost_preintegrated.py``, the MNI scan, a 64-point TF, table 1024). Before, the
same gradient took 167 to 587 ms from call to call in one process (8 calls, near idle; BENCHMARKS.md review205):
``tf_adjoint`` handed NumPy arrays to Dr.Jit (the entries' indices, the pieces' lanes, the offsets, the entries'
adjoints), whose LLVM backend maps a NumPy array's memory as it is and emits ``align 64`` loads for an input at a
64-byte aligned address, ``align 1`` elsewhere: the same kernel took another hash and was compiled again (or loaded
from the disk cache) whenever NumPy's allocator placed an array otherwise (the walk's kernel of 2363 operations: 4
hashes in 8 gradients, up to 370 ms of LLVM each). After (the arrays copied to aligned memory, now
``rcq.backend.device_array``'s copy): 175 to 195 ms, one hash per kernel.
Also (``CACHE_COMPOSITES``) the shared adjoint's interval composites and their finiteness, which depend on the TF,
range, size and step alone, are made once per TF, not at every gradient (a TF fit's views of one step share them).

Neither changes a bit of the result: aligned loads load the same values, and the kept composites are the arrays the
call would make (tests below, bit for bit, and review159's central differences of the float64 twin through them).

Then (``FUSED_WALK``) each entry's own pieces are carried in the walk that makes them, each piece's depth coefficient
from the table's own C and depth (known before the walk) instead of the walk's: no count walk, no record, no flat
pass. Measured (BENCHMARKS.md review205, alternated, loaded): ``tf_adjoint`` alone 601 -> 380 ms at 64 points
(shared), 67.6 -> 35.5 ms at 7 (reverse); the 64-point gradient 7.74 -> 5.85 forward renders. The gradient moves
within review185's bound of before (measured 2.9e-8 and 8.5e-8 of the largest), tested below on review185's cases,
with pieces sent to the forward passes' fallback, and against review159's central differences of the float64 twin.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest


def _load_alignments(make):
    """The alignments of the vector loads of the kernel ``make() * 3 + 1`` (Dr.Jit's kernel history)."""
    x = make()
    dr.sync_thread()
    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.eval(x * 3.0 + 1.0)
        dr.sync_thread()
        hist = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    ir = [k["ir"].getvalue() for k in hist if k.get("type") == dr.KernelType.JIT][0]
    return {line.split("align")[1].split(",")[0].strip() for line in ir.splitlines() if "load <" in line}


@pytest.mark.parametrize("offset", [0, 1, 3, 5, 16])
@pytest.mark.parametrize("dtype", [np.float32, np.uint32])
def test_aligned_copies_are_aligned_and_equal(offset, dtype):
    """``rcq.backend.aligned_copy`` (what ``device_array`` hands to Dr.Jit, and so every array tf_adjoint uploads) of
    a view at any offset (4 bytes apart: every address mod 64 that NumPy's 16-byte aligned allocations and their
    slices give): at a multiple of 64, the same values, the asked dtype, contiguous."""
    from rcq.backend import aligned_copy

    base = np.arange(50_000 + offset, dtype=np.float64)[offset:]
    out = aligned_copy(base, dtype)
    assert out.ctypes.data % 64 == 0 and out.flags.c_contiguous and out.dtype == dtype
    assert np.array_equal(out, base.astype(dtype))


def test_dr_jit_loads_a_mapped_array_by_its_address():
    """The mechanism the switch works around, so that this test fails if Dr.Jit changes it: a Dr.Jit array made of
    a NumPy view at an address 4 bytes past a multiple of 64 is loaded by ``align 1`` loads; of ``aligned_copy``'s
    copy, by loads aligned to a whole vector of floats, 4 bytes times Dr.Jit's lanes (so the kernel's IR, and hash,
    do not depend on where NumPy put the array): ``align 64`` on an AVX-512 machine (16 lanes), ``align 32`` with
    AVX2 alone (8 lanes: review300, under ``RCQ_TEST_LLVM_TARGET=haswell`` this test expected 64 and read 32)."""
    from rcq.backend import aligned_copy
    from tests import conftest

    lanes = (conftest.llvm_target() or (None, None, 16))[2]

    raw = np.zeros(50_000 + 32, np.float32)
    at = ((-raw.ctypes.data) % 64) // 4 + 1  # 4 bytes past a multiple of 64
    view = raw[at:at + 50_000]
    assert view.ctypes.data % 64 == 4
    assert _load_alignments(lambda: mi.Float(view)) == {"1"}
    assert _load_alignments(lambda: mi.Float(aligned_copy(view))) == {str(4 * lanes)}


def _case(rng, K=9, n=40):
    from rcq.optics.transfer import LinearTF

    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0]
    a = rng.uniform(0.0, 0.8, K)
    a[1], a[2] = 0.0, 1.0  # an opacity of 0 and one of 1 (hard values)
    c = rng.uniform(0.0, 1.0, (K, 3))
    c[3, 0] = 1.0
    tf = LinearTF(np.c_[x, c, a])
    keep = rng.uniform(size=n * n) < 0.5
    g = (rng.normal(size=(n * n, 4)) * keep[:, None]).astype(np.float32).ravel()
    t = (rng.normal(size=n * n) * keep).astype(np.float32)
    return tf, n, g, t


def _kernel_hashes(fn):
    dr.sync_thread()
    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        out = fn()
        dr.sync_thread()
        hist = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return out, [k["hash"] for k in hist if k.get("type") == dr.KernelType.JIT and k.get("operation_count", 0) > 100]


@pytest.mark.parametrize("method", ["shared", "reverse"])
def test_switches_change_no_bit_and_the_kernels_keep_their_hashes(rng, monkeypatch, one_thread, method):
    """tf_adjoint (shared and reverse, 9 points with an opacity of 0 and one of 1, table 40, half the entries' adjoints
    random and 0 elsewhere, the depth's too) with CACHE_COMPOSITES on, 5 calls, and off: the same
    bits each call (on one thread, ``one_thread``: on two the float64 scatter-adds' per-thread sums split the pieces
    by chance, an A/A difference of an ulp); and on, every call ran the same kernels (the same list of hashes of
    the kernels above 100 operations), where before an entry array's address mod 64 picked one of two IRs per
    input (with the arrays uploaded unaligned, review205's switch before its copies became
    ``device_array``'s, this test failed in 4 of 6 runs: by chance, where NumPy's
    allocator put the arrays)."""
    from rcq.volume import preintegrate as P

    tf, n, g, t = _case(rng)
    monkeypatch.setattr(P, "CACHE_COMPOSITES", False)
    ref = P.tf_adjoint(tf, 0.0, 1.0, n, 1.7, g, t, method=method)
    assert np.abs(ref[0]).max() > 0.01 and np.abs(ref[1]).max() > 0.01
    monkeypatch.setattr(P, "CACHE_COMPOSITES", True)
    monkeypatch.setattr(P, "_COMPOSITES", {})
    seen = []
    for _ in range(5):
        # (a NumPy array of a new size between calls: the allocator's next addresses differ)
        junk = np.empty(int(rng.integers(1, 4000)), np.float32)
        out, hashes = _kernel_hashes(lambda: P.tf_adjoint(tf, 0.0, 1.0, n, 1.7, g, t, method=method))
        del junk
        assert np.array_equal(out[0], ref[0]) and np.array_equal(out[1], ref[1])
        seen.append(hashes)
    assert all(h == seen[1] for h in seen[1:]), "the same tf_adjoint compiled other kernels"


def test_kept_composites_are_the_ones_a_call_makes_and_follow_the_tf(rng, monkeypatch, one_thread):
    """CACHE_COMPOSITES: the second call with the same TF takes the kept composites (_interval_composites runs once,
    a spy counts it) and gives the first call's bits; a TF with other opacities, or the same TF at another step
    length or table size, is another key (its result bit for bit that of a call without the cache, so nothing stale
    is read), and at most COMPOSITES_KEPT keys are kept (on one thread: see above)."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume import preintegrate as P

    tf, n, g, t = _case(rng)
    calls = []
    orig = P._interval_composites

    def spy(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    monkeypatch.setattr(P, "_interval_composites", spy)
    monkeypatch.setattr(P, "_COMPOSITES", {})
    monkeypatch.setattr(P, "CACHE_COMPOSITES", True)
    first = P.tf_adjoint(tf, 0.0, 1.0, n, 1.7, g, t, method="shared")
    again = P.tf_adjoint(tf, 0.0, 1.0, n, 1.7, g, t, method="shared")
    assert len(calls) == 1
    assert np.array_equal(first[0], again[0]) and np.array_equal(first[1], again[1])
    pts = tf.points.copy()
    pts[:, 4] = np.clip(pts[:, 4] * 0.7 + 0.05, 0.0, 1.0)
    other = LinearTF(pts)
    variants = [(other, n, 1.7), (tf, n, 3.0), (tf, n - 8, 1.7)]
    kept = [P.tf_adjoint(T, 0.0, 1.0, m, L, g[:4 * m * m], t[:m * m], method="shared") for T, m, L in variants]
    assert len(calls) == 4
    monkeypatch.setattr(P, "CACHE_COMPOSITES", False)
    for (T, m, L), out in zip(variants, kept, strict=True):
        fresh = P.tf_adjoint(T, 0.0, 1.0, m, L, g[:4 * m * m], t[:m * m], method="shared")
        assert np.array_equal(out[0], fresh[0]) and np.array_equal(out[1], fresh[1])
    assert not np.array_equal(kept[0][1], first[1])
    monkeypatch.setattr(P, "CACHE_COMPOSITES", True)
    monkeypatch.setattr(P, "COMPOSITES_KEPT", 2)
    P.tf_adjoint(tf, 0.0, 1.0, n, 2.5, g, t, method="shared")
    assert len(P._COMPOSITES) <= 2


# slow tier (session 37): the default run keeps the kept composites' giving a call's own bits (the same TF's second
# call, and fresh ones for another key) in
# tests/test_review205.py::test_kept_composites_are_the_ones_a_call_makes_and_follow_the_tf, and the shared
# adjoint through mi.render against review159's central differences in
# tests/test_review205.py::test_review159s_finite_differences_hold_with_the_fused_walk
@pytest.mark.slow
def test_review159s_finite_differences_hold_with_kept_composites(rng, monkeypatch):
    """review159's check of mi.render's TF gradient against the float64 twin's central differences (every colour
    and opacity within 2e-4 of max|fd|; f = 1, table 32), with the shared adjoint, the switches on, run twice: the
    second run's gradients take the composites the first kept (a spy sees one _interval_composites per TF)."""
    import importlib.util
    from pathlib import Path

    from rcq.volume import preintegrate as P

    spec = importlib.util.spec_from_file_location("_review159_for_205", Path(__file__).with_name("test_review159.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    made, taken = [], []
    orig = P._shared_composites

    def spy(tf, *a, **k):
        before = len(P._COMPOSITES)
        out = orig(tf, *a, **k)
        (made if len(P._COMPOSITES) != before or not P._COMPOSITES else taken).append(1)
        return out

    monkeypatch.setattr(P, "TF_ADJOINT", "shared")
    monkeypatch.setattr(P, "CACHE_COMPOSITES", True)
    monkeypatch.setattr(P, "_COMPOSITES", {})
    monkeypatch.setattr(P, "_shared_composites", spy)
    for _ in range(2):
        mod.test_reverse_tf_gradients_match_central_differences_of_the_twin(rng, mod.CASES[0])
    assert made and taken


def _review185():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_review185_for_205", Path(__file__).with_name("test_review185.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _totals(tf, n, length):
    from rcq.volume.preintegrate import PreintegrationTable

    table = PreintegrationTable(tf, 0.0, 1.0, n, length)
    return table, (table.texture.tensor().array, None if table.depth is None else table.depth.tensor().array)


# slow tier (session 34): the default run keeps each case once, each method on three of them, in
# tests/test_review205.py::test_fused_walk_within_review185s_bound_of_the_walk_that_records (shared 0, 2, 4; reverse
# 1, 3, 5)
@pytest.mark.parametrize("method, case", [
    (m, c) if (c % 2 == 0) == (m == "shared") else pytest.param(m, c, marks=pytest.mark.slow)
    for c in range(6) for m in ("shared", "reverse")])
def test_fused_walk_within_review185s_bound_of_the_walk_that_records(rng, monkeypatch, method, case):
    """FUSED_WALK: tf_adjoint given the table (``totals``) carries each piece in the walk that makes it, its depth's
    coefficient g_tau - g_C . (C - C_after) from the table's C and depth, not the walk's own, which lie within the
    builds' 1e-6 of them (review183: 9.5e-7): the coefficient moves by g_C . dC, each entry's share by dC times its
    depth's derivative, within review185's 1e-5 of the largest component (its ``_compare``, the opacities of exactly
    1 finite alone), against the code before (totals None: count, record, carry), on review185's six cases (K, n,
    step length; opacities 0 and 1 and colours 0 and 1 in the hard ones, points on the table's grid in two), the
    entries' adjoints random, a third 0, the depth's too. Where a piece's reverse pass is not finite
    (opacity 1) would go to the fallback's forward passes (none is, here: the next test sends some there)."""
    from rcq.volume import preintegrate as P

    mod = _review185()
    K, n, length, hard, x = mod.CASES[case]
    tf = mod._tf(rng, K, hard, x)
    g, gt = mod._adjoints(rng, n)
    table, totals = _totals(tf, n, length)
    gt = gt if table.depth is not None else None
    before = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method)
    after = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    assert np.abs(before[0]).max() > 0.1 and np.abs(before[1]).max() > 0.1
    mod._compare(after, before, tf)
    monkeypatch.setattr(P, "FUSED_WALK", False)
    old = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    assert np.array_equal(old[0], before[0]) or np.abs(old[0] - before[0]).max() <= 1e-12 * np.abs(before[0]).max()


# slow tier (session 35): [0.3-shared] and [1.0-reverse]; the default run keeps each share and each method once, in
# [0.3-reverse] and [1.0-shared]
@pytest.mark.parametrize("share, method", [pytest.param(0.3, "shared", marks=pytest.mark.slow), (0.3, "reverse"),
                                           (1.0, "shared"), pytest.param(1.0, "reverse", marks=pytest.mark.slow)])
def test_fused_walk_leaves_pieces_to_the_forward_passes(rng, monkeypatch, method, share):
    """The fused walk leaves a piece whose reverse pass is not finite to review171's forward passes (its entry's
    pieces recorded again, _fused_fallback, then _carry_pieces' forward_only). No piece of these TFs is such (nor of
    the MNI scan's, measured: no entry flagged on review185's six cases and two TFs with an opacity of 1 inside), so a
    share of them (FUSED_SEND: 30 %, all, by the piece's start) is sent there besides, as review175's test does for
    its reverse pass: the gradient is the recording walk's within review185's bound (review185's case 2: K = 6,
    table 24, step 2, hard), so each sent piece's opacities' share is added once, to the right points; a spy sees the
    fallback's entries, and with the fallback patched out the opacities are farther than the bound (the test sees
    its work)."""
    from rcq.volume import preintegrate as P

    mod = _review185()
    tf = mod._tf(rng, 6, True)
    n, length = 24, 2.0
    g, gt = mod._adjoints(rng, n)
    table, totals = _totals(tf, n, length)
    gt = gt if table.depth is not None else None
    before = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method)
    seen = []
    orig = P._fused_fallback

    def spy(tf_, lo, hi, n_, length_, sub, e, *a, **k):
        seen.append(len(e))
        return orig(tf_, lo, hi, n_, length_, sub, e, *a, **k)

    monkeypatch.setattr(P, "FUSED_SEND", share)
    monkeypatch.setattr(P, "_fused_fallback", spy)
    after = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    assert seen and seen[0] > 50
    mod._compare(after, before, tf)
    monkeypatch.setattr(P, "_fused_fallback", lambda *a, **k: None)
    without = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    scale = max(1.0, np.abs(before[0]).max(), np.abs(before[1]).max())
    assert np.abs(without[1] - before[1]).max() > 1e-3 * scale


def test_review159s_finite_differences_hold_with_the_fused_walk(rng, monkeypatch):
    """review159's check of mi.render's TF gradient against the float64 twin's central differences (every colour and
    opacity within 2e-4 of max|fd|; f = 1 and f = 3, table 32) and its hard TF (an opacity of 0 and one of 1: the
    one-sided difference at the 0, a finite gradient at the 1), through tf_gradient, which hands tf_adjoint its
    table: the fused walk is the one taken (a spy counts _fused_block's calls), for reverse and shared alike."""
    from rcq.volume import preintegrate as P

    mod = _review185()._review159()
    calls = []
    orig = P._fused_block

    def spy(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    monkeypatch.setattr(P, "FUSED_WALK", True)
    monkeypatch.setattr(P, "_fused_block", spy)
    # (session 34) each method on one of f = 1 and f = 3, the hard TF once: three of the six checks before (16 s
    # cold); the other three are the same code on the other f (the shared adjoint's at f = 1 and 3 with its hard TF
    # in the slow tier: tests/test_review185.py::test_review159s_finite_differences_hold_with_shared)
    for method, cases, hard in (("reverse", (mod.CASES[3],), False), ("shared", (mod.CASES[0],), True)):
        monkeypatch.setattr(P, "TF_ADJOINT", method)
        for integrator in cases:
            mod.test_reverse_tf_gradients_match_central_differences_of_the_twin(rng, integrator)
        if hard:
            mod.test_opacities_of_zero_and_one_take_the_one_sided_derivative(rng)
    assert len(calls) >= 4  # (6 measured for these three checks; 8 asserted for the six before)
