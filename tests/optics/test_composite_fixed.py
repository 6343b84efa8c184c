"""Fixed-point compositing (rcq.optics.composite.fixed): exact products, bit for bit the integer twin.

The hard inputs are the values on the N-bit grid k/2^N (truncate must keep
code k), the ties (k + 1/2)/2^N (nearest must round them up), 0 and 1, the
report's worst case alpha = c = 2^-N and near-opaque sequences; they are
drawn as often as random floats.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rcq
from rcq.optics.composite import fixed as fx
from rcq.optics.composite.twins import code

BITS = [8, 12, 16, 24]
ORDERS = ["front_to_back", "back_to_front"]
ROUNDINGS = ["nearest", "truncate"]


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


# slow tier (session 34): the default run keeps each rounding and each compositing order against the integer twin in
# tests/optics/test_composite_fixed.py::test_fixed_point_equals_integer_twin_bit_for_bit[nearest-front_to_back] and
# [truncate-back_to_front]
@pytest.mark.parametrize("rounding, compositing", [
    ("nearest", "front_to_back"), pytest.param("nearest", "back_to_front", marks=pytest.mark.slow),
    pytest.param("truncate", "front_to_back", marks=pytest.mark.slow), ("truncate", "back_to_front")])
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


def _hard_values(rng, bits, size):
    """Grid values, ties, 0, 1, 2^-N, 1 - 2^-N and random floats, each a fifth of the draws."""
    one = 2**bits
    k = rng.integers(0, one, size)
    choices = np.stack([
        rng.integers(0, one + 1, size) / one,  # k / 2^N
        (k + 0.5) / one,  # ties
        rng.choice([0.0, 1.0, 1.0 / one, 1.0 - 1.0 / one], size),
        rng.uniform(0, 1, size),
        10.0 ** rng.uniform(-bits * 0.3 - 1, 0, size),  # small ones, down to below an LSB
    ])
    return choices[rng.integers(0, 5, size), np.arange(size)]


@pytest.mark.parametrize("rounding", ROUNDINGS)
@pytest.mark.parametrize("bits", BITS)
def test_one_sample_is_coded_from_its_exact_value(rng, bits, rounding):
    # One sample of colour 1 in front of nothing: A = R(a 2^N / 2^N) = a and
    # C = R(2^N a 2^N / 2^2N) = a, so the buffer shows the opacity's code.
    one = 2**bits
    ks = np.arange(one + 1) if bits <= 12 else np.unique(np.r_[0, 1, 2, one - 1, one, rng.integers(0, one, 4000)])
    grid = ks / one
    ties = (ks[:-1] + 0.5) / one
    x = np.r_[grid, ties, rng.uniform(0, 1, 2000)]
    C, A = rcq.composite(np.ones((x.size, 1, 3)), x[:, None], accumulation_bits=bits, rounding=rounding)
    expected = np.array([code(v, bits, rounding) for v in x])
    assert np.array_equal(A * one, expected)
    assert np.array_equal(C[:, 0] * one, expected)
    # On the grid, the code is k in both roundings; a tie is k + 1 nearest, k truncated.
    assert np.array_equal(expected[:grid.size], ks)
    assert np.array_equal(expected[grid.size:grid.size + ties.size], ks[:-1] + (rounding == "nearest"))


def test_issue_15_smallest_case():
    # alpha = 3/256 at 8 bits truncated is code 3 (it was 2: alpha went
    # through tau and back in float32 and came out below 3/256).
    _, A = rcq.composite(np.ones((1, 1, 3)), [[3 / 256]], accumulation_bits=8, rounding="truncate")
    assert A[0] * 256 == 3.0


# slow tier (session 36): 12 and 16 bits; the default run keeps the fixed-point compositing bit for bit against the
# integer twin on fresh hard sequences at the narrowest and widest buffers, 8 and 24 bits, each rounding and order
# (every width's near-opaque and worst-case sequences: test_near_opaque_and_worst_case_sequences_bit_for_bit)
@pytest.mark.parametrize("compositing", ORDERS)
@pytest.mark.parametrize("rounding", ROUNDINGS)
@pytest.mark.parametrize("bits", [b if b in (8, 24) else pytest.param(b, marks=pytest.mark.slow) for b in BITS])
def test_hard_sequences_bit_for_bit(rng, bits, rounding, compositing):
    rays, n = 16, 24
    a = _hard_values(rng, bits, rays * n).reshape(rays, n)
    c = _hard_values(rng, bits, rays * n * 3).reshape(rays, n, 3)
    bg = _hard_values(rng, bits, 3)
    kw = dict(compositing=compositing, accumulation_bits=bits, rounding=rounding)
    C, A = rcq.composite(c, a, bg, **kw)
    Ci, Ai = rcq.composite_int_ref(c, a, bg, **kw)
    assert np.array_equal(C, Ci)
    if A is not None:
        assert np.array_equal(A, Ai)


@pytest.mark.parametrize("compositing", ORDERS)
@pytest.mark.parametrize("rounding", ROUNDINGS)
@pytest.mark.parametrize("bits", BITS)
def test_near_opaque_and_worst_case_sequences_bit_for_bit(bits, rounding, compositing):
    one = 2.0**bits
    lsb = 1.0 / one
    seqs = [
        [1 - lsb] * 6,  # one LSB of transmittance each: nearest closes it, truncate never does
        [1 - 3 * lsb, 1 - lsb, 1 - 2.5 * lsb, 1 - lsb],  # with a tie
        [1.0, 0.5, 1 - lsb, lsb],  # opaque first: nothing behind counts
        [lsb] * 6,  # the report's worst case, alpha = c = 2^-N
        [0.5 * lsb] * 6,  # half an LSB: a tie at 0
        [0.0, lsb, 0.0, 1.0, 0.0, lsb],
    ]
    n = max(map(len, seqs))
    a = np.array([s + [0.0] * (n - len(s)) for s in seqs])
    c = np.where(np.arange(len(seqs))[:, None, None] == 3, lsb, np.array([1.0, 0.5, 1 - lsb]))
    c = np.broadcast_to(c, a.shape + (3,)).copy()
    kw = dict(compositing=compositing, accumulation_bits=bits, rounding=rounding)
    C, A = rcq.composite(c, a, [1.0, 0.5, 0.0], **kw)
    Ci, Ai = rcq.composite_int_ref(c, a, [1.0, 0.5, 0.0], **kw)
    assert np.array_equal(C, Ci)
    if A is not None:
        assert np.array_equal(A, Ai)
        # Six samples of 1 - 2^-N: nearest reaches 1 at the second, truncate
        # keeps exactly one LSB of transmittance (each step adds floor(a y / 2^N) = 0 at y = 1).
        assert A[0] == (1.0 if rounding == "nearest" else 1 - lsb)


@st.composite
def _hard_case(draw):
    bits = draw(st.sampled_from(BITS + [1, 2, 31, 32]))
    one = 2**bits
    value = st.one_of(
        st.integers(0, one).map(lambda k: k / one),
        st.integers(0, one - 1).map(lambda k: (k + 0.5) / one),
        st.sampled_from([0.0, 1.0, 1.0 / one, 1.0 - 1.0 / one]),
        st.floats(0.0, 1.0, allow_nan=False),
        st.floats(0.0, 1.0, allow_nan=False, width=32),
    )
    rays, n = draw(st.integers(1, 3)), draw(st.integers(1, 8))
    a = np.array(draw(st.lists(value, min_size=rays * n, max_size=rays * n))).reshape(rays, n)
    c = np.array(draw(st.lists(value, min_size=rays * n * 3, max_size=rays * n * 3))).reshape(rays, n, 3)
    bg = np.array(draw(st.lists(value, min_size=3, max_size=3)))
    return bits, c, a, bg


def _property_on_grid_values_and_ties(case, rounding, compositing):
    bits, c, a, bg = case
    kw = dict(compositing=compositing, accumulation_bits=bits, rounding=rounding)
    C, A = rcq.composite(c, a, bg, **kw)
    Ci, Ai = rcq.composite_int_ref(c, a, bg, **kw)
    assert np.array_equal(C, Ci)
    if A is not None:
        assert np.array_equal(A, Ai)


# (session 35) 30 examples in the default run (80 before: 3.6 s cold, each new width, length and rounding another
# kernel); the 80 in the slow tier's test below. The grid values and ties of each width are also fixed cases in
# test_hard_sequences_bit_for_bit and test_near_opaque_and_worst_case_sequences_bit_for_bit.
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_hard_case(), st.sampled_from(ROUNDINGS), st.sampled_from(ORDERS))
def test_fixed_point_property_on_grid_values_and_ties(case, rounding, compositing):
    _property_on_grid_values_and_ties(case, rounding, compositing)


# slow tier (session 35): 80 examples; the default run keeps 30 of the same property in
# test_fixed_point_property_on_grid_values_and_ties
@pytest.mark.slow
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_hard_case(), st.sampled_from(ROUNDINGS), st.sampled_from(ORDERS))
def test_fixed_point_property_on_grid_values_and_ties_80_examples(case, rounding, compositing):
    _property_on_grid_values_and_ties(case, rounding, compositing)


def test_quantize_is_exact_next_to_ties():
    # Float64 values one ulp either side of a grid value and of a tie, at 32
    # bits: y + 0.5 rounds y = k + 1/2 - 2^-22 (one ulp below a tie near 2^31)
    # up to k + 1; the kernel's floor-and-fraction must not.
    F64 = dr.float64_array_t(mi.Float)
    bits = 32
    k = np.array([1, 12345, 2**31, 2**32 - 2], dtype=np.float64)
    for centre in (k / 2.0**bits, (k + 0.5) / 2.0**bits):
        x = np.r_[centre, np.nextafter(centre, 0), np.nextafter(centre, 1)]
        for rounding in ROUNDINGS:
            got = np.array(fx.quantize(F64(x), bits, rounding), dtype=np.uint64)
            assert got.tolist() == [code(v, bits, rounding) for v in x]
