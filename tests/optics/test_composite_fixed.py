"""Fixed-point compositing (rcq.optics.composite.fixed): exact products, bit for bit the integer twin."""

import mitsuba as mi
import numpy as np
import pytest

import rcq
from rcq.optics.composite import fixed as fx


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
