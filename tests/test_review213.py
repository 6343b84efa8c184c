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


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
@pytest.mark.parametrize("rounding", ["nearest", "truncate"])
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
    dr.kernel_history()  # clear
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        fn()
        return {h["hash"] for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT}
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def _kernels_built(fn):
    dr.kernel_history()  # clear
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        fn()
        return len({h["hash"] for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT})
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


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
    assert literal >= 6 * opaque > 0, (literal, opaque)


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
    # the kernels of M = 10..15 are those of M = 4..9 when opaque; with literals each M brings its own
    seen = {flag: [_hashes(lambda flag=flag, r=r: [run(b, "linear", flag) for b in r])
                   for r in (range(4, 10), range(10, 16))] for flag in (False, True)}
    assert seen[True][1] <= seen[True][0] and seen[True][1], seen[True]
    assert len(seen[False][1] - seen[False][0]) >= 6, seen[False]
