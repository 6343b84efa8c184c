"""review213: a fixed-point bit depth is no longer a kernel of its own.

What a user did: swept ``accumulation_bits`` (``rcq sweep --param accumulation_bits=4,...,16``, or
``tests/optics/test_composite_fixed.py``'s loops over 11 bit counts). What went wrong: the bit count entered
:mod:`rcq.optics.composite.fixed`'s kernels as literals (the scale 2^N, the buffer's 1, the shifts by N and 2N,
their rounding constants), so each N compiled its own kernels (review210: 3 to 4 a bit count, LLVM 0.1 to 0.5 s
each). After (``OPAQUE_BITS = True``) they are opaque: ``rcq.composite`` over N = 4..16, both orders and both
roundings, built 52 new kernels before and 4 after (benchmarks/review213_bits_sweep.py, BENCHMARKS.md review213).

The results must be the same bits: checked here against the code before (``OPAQUE_BITS = False``) for every
N = 1..16 on hard inputs (0, 1, the grid k/2^N, the ties (k + 1/2)/2^N, values one float64 ulp either side of
them, 1 - 2^-53), and against the integer twin, which shares no code with either.
"""

import re

import drjit as dr
import numpy as np
import pytest

import rcq
from rcq.optics.composite import fixed as fx


def _hard(bits, rng, n=40):
    """Opacities and colours on the N-bit grid, its ties, an ulp either side, 0, 1 and just under 1."""
    k = np.arange(0, 2**bits + 1, max(1, 2**bits // 16), dtype=np.float64)
    grid = k / 2.0**bits
    ties = (k[:-1] + 0.5) / 2.0**bits
    v = np.concatenate([grid, ties, np.nextafter(grid, 0), np.nextafter(grid, 2), np.nextafter(ties, 0),
                        np.nextafter(ties, 2), [0.0, 1.0, 1.0 - 2.0**-53, 2.0**-bits]])
    v = np.clip(v, 0.0, 1.0)
    a = rng.choice(v, (16, n))
    c = rng.choice(v, (16, n, 3))
    return c, a


def _composite_both(c, a, bg, **kw):
    out = {}
    for flag in (False, True):
        fx.OPAQUE_BITS = flag
        try:
            out[flag] = rcq.composite(c, a, bg, **kw)
        finally:
            fx.OPAQUE_BITS = True
    return out[False], out[True]


# slow tier (session 34): the default run keeps the opaque bits against the literal bits and the integer twin
# (composite_int_ref) for n = 1 to 16 in this test's [nearest-front_to_back] and [truncate-back_to_front]: each
# rounding and each compositing once
@pytest.mark.parametrize("rounding,compositing", [
    ("nearest", "front_to_back"), pytest.param("nearest", "back_to_front", marks=pytest.mark.slow),
    pytest.param("truncate", "front_to_back", marks=pytest.mark.slow), ("truncate", "back_to_front")])
def test_opaque_bits_equal_literal_bits_for_n_1_to_16(rng, compositing, rounding):
    for bits in range(1, 17):
        c, a = _hard(bits, rng)
        bg = np.array([0.0, 1.0, 0.5 + 2.0**-(bits + 1)])
        (C0, A0), (C1, A1) = _composite_both(c, a, bg, compositing=compositing, accumulation_bits=bits,
                                             rounding=rounding)
        assert np.array_equal(C0, C1), bits
        Ci, Ai = rcq.composite_int_ref(c, a, bg, compositing=compositing, accumulation_bits=bits, rounding=rounding)
        assert np.array_equal(C1, Ci), bits
        if compositing == "front_to_back":
            assert np.array_equal(A0, A1) and np.array_equal(A1, Ai), bits


@pytest.mark.parametrize("bits", [31, 32])
def test_opaque_bits_at_the_top_of_the_range(rng, bits):
    # N = 32 front to back shifts the colour product by 64 (its own branch); 31 is the widest shared kernel
    c, a = _hard(16, rng)  # the 16-bit grid's values are exact in 31 and 32 bits too: codes on the grid
    for compositing in ("front_to_back", "back_to_front"):
        (C0, A0), (C1, A1) = _composite_both(c, a, None, compositing=compositing, accumulation_bits=bits)
        assert np.array_equal(C0, C1)
        Ci, _ = rcq.composite_int_ref(c, a, None, compositing=compositing, accumulation_bits=bits)
        assert np.array_equal(C1, Ci)


def test_quantize_codes_of_ties_and_grid(rng):
    # Q_N of the grid k/2^N is k both ways; of the tie (k + 1/2)/2^N it is k (truncate) or k + 1 (nearest, half
    # up); one ulp below the tie: k both ways. Derived from the definition floor(x 2^N [+ 1/2]).
    import mitsuba as mi

    F = dr.float64_array_t(mi.Float)
    for bits in (1, 5, 16):
        k = np.arange(0, 2**bits, dtype=np.float64)
        for flag in (True, False):
            fx.OPAQUE_BITS = flag
            try:
                got = {r: [np.array(fx.quantize(F(x / 2.0**bits), bits, r), dtype=np.int64)
                           for x in (k, k + 0.5, np.nextafter(k + 0.5, 0))] for r in ("nearest", "truncate")}
            finally:
                fx.OPAQUE_BITS = True
            assert np.array_equal(got["truncate"][0], k) and np.array_equal(got["nearest"][0], k)
            assert np.array_equal(got["truncate"][1], k) and np.array_equal(got["nearest"][1], k + 1)
            assert np.array_equal(got["truncate"][2], k) and np.array_equal(got["nearest"][2], k)


def _hashes(fn):
    """The distinct JIT kernels ``fn`` launched, as their LLVM IR less its name and the ``align`` of its loads:
    Dr.Jit maps a numpy input in place and marks the load's alignment (64 or 1 bytes, as the allocator placed the
    array), a second kernel that is no fault of the bit count."""
    dr.kernel_history()  # clear
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        fn()
        hist = [h for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    norm = set()
    for h in hist:
        ir = h["ir"].getvalue() if hasattr(h["ir"], "getvalue") else str(h["ir"])
        norm.add(re.sub(r"drjit_[0-9a-f]{32}", "K", re.sub(r", align \d+", "", ir)))
    return norm


def _kernels_built(fn):
    return len(_hashes(fn))


def test_a_bits_sweep_shares_its_kernels(rng):
    # Kernels launched (distinct hashes) over N = 4..9 front to back: with opaque bits the same kernels for every
    # N (the loop's and the read-back's: a handful); with literals one set a bit count, 6 sets. Counted by hash,
    # so Dr.Jit's cache (which hides compiling, not launching) does not change the figure.
    c, a = _hard(8, rng)

    def sweep():
        for bits in range(4, 10):
            rcq.composite(c, a, None, accumulation_bits=bits)

    fx.OPAQUE_BITS = True
    sweep()  # warm: the first call may build the inputs' conversion kernels too
    opaque = _kernels_built(sweep)
    fx.OPAQUE_BITS = False
    try:
        literal = _kernels_built(sweep)
    finally:
        fx.OPAQUE_BITS = True
    # literal: 4 kernels a bit count (24 seen); opaque: one set for all 6 (4 seen; <= 8 allows a layout variant)
    assert literal >= 4 * 6 and 0 < opaque <= 8, (literal, opaque)


def test_opaque_storage_bits_equal_literal_bits_for_m_1_to_16(rng):
    # storage_bits M (rcq.volume.classify._store, the pre-classified grid's codes k / (2^M - 1)): the opaque
    # level count gives the literal's bits for every M = 1..16 on the code grid, the ties between codes, an ulp
    # either side, 0, 1 and colours above 1; both encodings. (Division by a non-power-of-two literal is not turned
    # into a multiplication; were it, the ties would show it.) And one kernel for all M instead of one each.
    import mitsuba as mi

    from rcq.volume import classify as cl

    def run(bits, enc, flag):
        cl.OPAQUE_BITS = flag
        try:
            L = 2.0**bits - 1
            k = np.arange(0, 2**bits, max(1, 2**bits // 64), dtype=np.float64)
            v = np.concatenate([k / L, (k + 0.5) / L, np.nextafter((k + 0.5) / L, 0), [0.0, 1.0, 1.0 - 2**-24]])
            v = np.resize(v, 200)  # one size for every M (repeating the hard values)
            v32 = np.clip(v, 0, 1).astype(np.float32)
            color = mi.Color3f(mi.Float(v32), mi.Float(v32 * np.float32(3.0)), mi.Float(v32[::-1].copy()))
            c, a = cl._store(color, mi.Float(v32), bits, enc)
            return np.array(c), np.array(a)
        finally:
            cl.OPAQUE_BITS = True

    for enc in ("linear", "sqrt"):
        for bits in range(1, 17):
            (c0, a0), (c1, a1) = run(bits, enc, False), run(bits, enc, True)
            assert np.array_equal(c0, c1) and np.array_equal(a0, a1), (enc, bits)
    # 12 values of M: with literals each M brings its own kernel (at least 12 distinct); opaque, the same few for
    # all (2 seen: the classification and the read-back)
    seen = {flag: _hashes(lambda flag=flag: [run(b, "linear", flag) for b in range(4, 16)]) for flag in (False, True)}
    assert 0 < len(seen[True]) <= 4 and len(seen[False]) >= 12, {k: len(v) for k, v in seen.items()}


def test_opaque_sample_count_same_bits_and_one_kernel(rng):
    # rcq.composite's loop bound (the sequence's sample count) was a literal too: one kernel per count. Opaque
    # (api.OPAQUE_SAMPLES): the same images for counts 1, 2 and 6 (1..6 before session 35: a literal kernel a count
    # and a setting), both orders, float and fixed point (integer indexing and the same loop, only its bound read
    # from memory), and counts 7..9 reuse the kernels of 1..6.
    from rcq.optics.composite import api

    def run(n, flag, **kw):
        api.OPAQUE_SAMPLES = flag
        try:
            c, a = _hard(8, np.random.default_rng(n), n=n)
            return rcq.composite(c, a, np.array([0.25, 0.5, 1.0]), **kw)
        finally:
            api.OPAQUE_SAMPLES = True

    for kw in (dict(accumulation_bits=8), dict(accumulation_bits=0), dict(compositing="back_to_front"),
               dict(compositing="back_to_front", accumulation_bits=12, rounding="truncate")):
        for n in (1, 2, 6):
            (C0, A0), (C1, A1) = run(n, False, **kw), run(n, True, **kw)
            assert np.array_equal(C0, C1), (kw, n)
            assert (A0 is None and A1 is None) or np.array_equal(A0, A1), (kw, n)
    first = _hashes(lambda: [run(n, True, accumulation_bits=8) for n in range(1, 7)])
    later = _hashes(lambda: [run(n, True, accumulation_bits=8) for n in range(7, 10)])
    assert later and later <= first, (len(later - first), len(first))
    lit = [_hashes(lambda r=r: [run(n, False, accumulation_bits=8) for n in r]) for r in (range(1, 7), range(7, 10))]
    assert len(lit[1] - lit[0]) >= 3, lit
