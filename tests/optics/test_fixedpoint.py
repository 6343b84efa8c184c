"""Fixed-point compositing: bit-exact against the integer twin; float modes."""

import mitsuba as mi
import numpy as np
import pytest

import rcq
from rcq.errors import OptionError
from rcq.optics import fixedpoint as fx


def _sequences(rng, rays=24, n=60):
    """Opacities 0, 1, 1e-12 .. 1 and colours 0 .. 1, mixed."""
    a = 10.0 ** rng.uniform(-12, 0, (rays, n))
    a[rng.uniform(size=a.shape) < 0.1] = 0.0
    a[rng.uniform(size=a.shape) < 0.01] = 1.0
    c = rng.uniform(0, 1, (rays, n, 3))
    c[rng.uniform(size=c.shape) < 0.05] = 0.0
    c[rng.uniform(size=c.shape) < 0.05] = 1.0
    return c, a


def test_mul128_is_exact(rng):
    a = rng.integers(0, 2**63, 500, dtype=np.uint64) * 2 + rng.integers(0, 2, 500, dtype=np.uint64)
    b = rng.integers(0, 2**63, 500, dtype=np.uint64)
    U = type(fx.quantize(mi.Float(0.0), 8, "nearest"))
    hi, lo = fx.mul128(U(a), U(b))
    for x, y, h, l in zip(a.tolist(), b.tolist(), np.array(hi).tolist(), np.array(lo).tolist(), strict=True):
        assert (h << 64) | l == x * y


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
@pytest.mark.parametrize("rounding", ["nearest", "truncate"])
def test_fixed_point_equals_integer_twin_bit_for_bit(rng, compositing, rounding):
    c, a = _sequences(rng)
    bg = rng.uniform(0, 1, 3)
    for bits in sorted({1, 2, 8, 12, 14, 16, 20, 24, 31, 32} | {int(rng.integers(1, 33))}):
        C, A = rcq.composite(c, a, bg, compositing=compositing, accumulation_bits=bits, rounding=rounding)
        Ci, Ai = rcq.composite_int_ref(c, a, bg, compositing=compositing, accumulation_bits=bits,
                                       rounding=rounding)
        assert np.array_equal(C, Ci), bits
        if compositing == "front_to_back":
            assert np.array_equal(A, Ai), bits


def test_float_modes_match_float64_twin_and_each_other(rng):
    c, a = _sequences(rng)
    bg = rng.uniform(0, 1, 3)
    C_f, A_f = rcq.composite(c, a, bg)
    C_b, _ = rcq.composite(c, a, bg, compositing="back_to_front")
    C_ref, A_ref = rcq.composite_ref(c, a, bg)
    C_ref_b, _ = rcq.composite_ref(c, a, bg, compositing="back_to_front")
    # The two float64 loops are the same analytic sum (report, section 3.2).
    assert np.abs(C_ref - C_ref_b).max() < 1e-12
    # float32 kernels: a few ulps per sample, compensated sums: 1e-6.
    assert np.abs(C_f - C_ref).max() < 1e-6 and np.abs(A_f - A_ref).max() < 1e-6
    assert np.abs(C_b - C_ref).max() < 1e-6
    assert np.abs(C_f - C_b).max() < 2e-6  # front to back and back to front agree


def test_error_falls_as_bits_rise(rng):
    c, a = _sequences(rng, rays=64, n=100)
    a = np.minimum(a, 0.05)  # many small opacities: where precision matters
    C_ref, _ = rcq.composite_ref(c, a)
    errs = []
    for bits in (8, 10, 12, 14, 16, 20, 24):
        C, _ = rcq.composite(c, a, accumulation_bits=bits)
        errs.append(np.abs(C - C_ref).max())
    # Each 2 more bits cut the worst error at least in half, until float32
    # inputs (24-bit mantissa) limit it.
    for e0, e1 in zip(errs[:4], errs[1:5], strict=True):
        assert e1 < 0.5 * e0, errs
    assert errs[-1] < 1e-6


def test_fog_vanishes_in_8_bits_and_survives_in_float():
    # 1024 samples of opacity 1/1024 (the report's section 3.4: 1024 samples
    # of fog): float keeps T = (1 - 1/1024)^1024 = 0.3677; an 8-bit buffer
    # rounds 1/1024 (a quarter of its LSB) to 0, so the fog disappears.
    a = np.full((1, 1024), 1 / 1024)
    c = np.full((1, 1024, 3), 0.5)
    _, A = rcq.composite(c, a)
    assert abs((1 - A[0]) - (1 - 1 / 1024) ** 1024) < 1e-6
    _, A8 = rcq.composite(c, a, accumulation_bits=8)
    assert A8[0] == 0.0


def test_back_to_front_survives_fog():
    # 1e6 samples of opacity 1e-9 in front of background 1, colour 0: the
    # float back-to-front C += alpha (c - C) keeps C = T = 0.9990005 to 1e-6
    # (the literal C (1 - alpha) would stay at 1 in float32).
    n = 1_000_000
    C, _ = rcq.composite(np.zeros((1, n, 3)), np.full((1, n), 1e-9), [1.0, 1.0, 1.0],
                         compositing="back_to_front")
    T = np.exp(n * np.log1p(-1e-9))
    assert np.all(np.abs(C - T) / T < 1e-6)


@pytest.mark.parametrize("kw, words", [
    ({"accumulation_bits": 33}, "accumulation_bits"),
    ({"accumulation_bits": -1}, "accumulation_bits"),
    ({"rounding": "up"}, "rounding"),
    ({"compositing": "sideways"}, "compositing"),
])
def test_composite_rejects_bad_options(kw, words):
    with pytest.raises(OptionError, match=words):
        rcq.composite(np.zeros((1, 2, 3)), np.zeros((1, 2)), **kw)


def test_composite_rejects_bad_arrays():
    with pytest.raises(OptionError, match="alphas"):
        rcq.composite(None, np.array([[0.5, 1.5]]))
    with pytest.raises(OptionError, match="colors"):
        rcq.composite(np.zeros((1, 3, 3)), np.zeros((1, 2)))
    with pytest.raises(OptionError, match="alphas"):
        rcq.composite(None, np.array([[np.nan]]))
