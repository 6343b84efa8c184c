"""The twins of rcq.composite against sequences worked out by hand.

The integer twin is the report's section 3 on exact rationals: values k/2^N,
each input coded Q_N(x) = floor(x 2^N) (truncate) or floor(x 2^N + 1/2)
(nearest, half up), exact products, each buffer write rounded. In codes
(a = alpha 2^N, c = colour 2^N, A and C the buffer's codes, y = 2^N - A):

    front to back:  C += R(c a y / 2^2N),  A += R(a y / 2^N)
    back to front:  C  = R((C (2^N - a) + c a) / 2^N)

with R the rounding to an integer, and every result saturated at 2^N.
"""

from fractions import Fraction

import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.optics.composite.twins import code, composite_int_ref, composite_ref

GREY = [1, 1, 1]


def _ftb(colors, alphas, bits, rounding):
    C, A = composite_int_ref([colors], [alphas], accumulation_bits=bits, rounding=rounding)
    return C[0] * 2**bits, A[0] * 2**bits  # back to codes: exact in float64


def test_codes_of_grid_values_ties_and_ends():
    # k/2^N is code k in both roundings; (k + 1/2)/2^N is k + 1 (half up) or k.
    assert code(Fraction(3, 256), 8, "truncate") == 3 and code(3 / 256, 8, "nearest") == 3
    assert code(Fraction(5, 512), 8, "nearest") == 3 and code(5 / 512, 8, "truncate") == 2
    assert code("4095/4096", 12, "truncate") == 4095
    assert code(0, 16, "nearest") == 0 and code(1, 16, "truncate") == 2**16
    # A hair below a grid value truncates down; a hair below a tie rounds down.
    assert code(Fraction(3, 256) - Fraction(1, 2**40), 8, "truncate") == 2
    assert code(Fraction(5, 512) - Fraction(1, 2**40), 8, "nearest") == 2
    assert code(1.5, 8, "nearest") == 256 and code(-0.25, 8, "nearest") == 0  # clamped to [0, 1]


@pytest.mark.parametrize("rounding", ["nearest", "truncate"])
def test_issue_15_smallest_case(rounding):
    # N = 8, alpha = 3/256 (code 3), colour 1 (code 256), one sample, A = 0:
    # A = R(3 * 256 / 256) = 3; C = R(256 * 3 * 256 / 2^16) = 3.
    C, A = _ftb([GREY], [Fraction(3, 256)], 8, rounding)
    assert A == 3 and np.all(C == 3)


def test_two_samples_front_to_back():
    # N = 8; sample 1: alpha 3/256 (a = 3), colour 1 (c = 256); sample 2:
    # alpha 100/256 (a = 100), colour 1/2 (c = 128).
    # Sample 1: A = 3, C = 3 (as above).
    # Sample 2: y = 256 - 3 = 253;
    #   A += R(100 * 253 / 256) = R(98.828125): 98 truncated, 99 nearest;
    #   C += R(128 * 100 * 253 / 65536) = R(49.4140625): 49 in both.
    cols = [GREY, [0.5] * 3]
    al = [Fraction(3, 256), Fraction(100, 256)]
    C, A = _ftb(cols, al, 8, "truncate")
    assert A == 101 and np.all(C == 52)
    C, A = _ftb(cols, al, 8, "nearest")
    assert A == 102 and np.all(C == 52)


@pytest.mark.parametrize("rounding, expected", [("truncate", 206), ("nearest", 207)])
def test_two_samples_back_to_front_over_a_background(rounding, expected):
    # Same samples, background 1 (code 256), composited back to front:
    # sample 2 first: C = R((256 * 156 + 128 * 100) / 256) = R(206) = 206;
    # sample 1:       C = R((206 * 253 + 256 * 3) / 256) = R(206.5859375).
    C, A = composite_int_ref([[GREY, [0.5] * 3]], [[Fraction(3, 256), Fraction(100, 256)]], GREY,
                             compositing="back_to_front", accumulation_bits=8, rounding=rounding)
    assert A is None and np.all(C[0] * 256 == expected)


def test_report_worst_case_alpha_and_colour_one_lsb():
    # alpha = c = 2^-8 (a = c = 1), 200 samples. Exact: A = 1 - (255/256)^200
    # = 0.543 (139/256). Nearest: A += R((256 - A)/256) adds 1 while
    # (256 - A)/256 >= 1/2, i.e. up to A = 129, then 0: A stalls at 129.
    # Truncate: the first sample adds R(256/256) = 1, every later one
    # floor(255/256) = 0: A = 1. C += R(1 * 1 * (256 - A) / 2^16) <= R(1/256) = 0.
    n = 200
    C, A = _ftb([[2**-8] * 3] * n, [2**-8] * n, 8, "nearest")
    assert A == 129 and np.all(C == 0)
    C, A = _ftb([[2**-8] * 3] * n, [2**-8] * n, 8, "truncate")
    assert A == 1 and np.all(C == 0)
    _, A_exact = composite_ref(np.full((1, n, 3), 2**-8), np.full((1, n), 2**-8))
    assert round(A_exact[0] * 256) == 139


def test_near_opaque_pair_and_opaque_sample():
    # alpha = 1 - 2^-8 (a = 255), colour 1, twice. Sample 1: A = 255, C = 255.
    # Sample 2: y = 1; A += R(255/256), C += R(256 * 255 / 65536) = R(0.996):
    # nearest reaches 256 (opaque), truncate stays at 255 for ever.
    al, cols = [1 - 2**-8] * 2, [GREY] * 2
    C, A = _ftb(cols, al, 8, "nearest")
    assert A == 256 and np.all(C == 256)
    C, A = _ftb(cols, al, 8, "truncate")
    assert A == 255 and np.all(C == 255)
    # alpha = 1 stops everything behind it: A = 256, C = c; the next sample adds 0.
    C, A = _ftb([[0.5] * 3, GREY], [1, Fraction(77, 256)], 8, "truncate")
    assert A == 256 and np.all(C == 128)
    C, A = _ftb([GREY], [0], 8, "nearest")
    assert A == 0 and np.all(C == 0)


def test_24_bits_lsb_and_tie():
    # N = 24: alpha = 2^-24 is code 1 (A = R(1 * 2^24 / 2^24) = 1); alpha =
    # 3 * 2^-25 = 1.5 LSB is code 2 nearest, 1 truncated.
    assert _ftb([GREY], [2**-24], 24, "truncate")[1] == 1
    assert _ftb([GREY], [3 * 2**-25], 24, "nearest")[1] == 2
    assert _ftb([GREY], [3 * 2**-25], 24, "truncate")[1] == 1


def test_inputs_as_fractions_strings_and_floats_agree():
    a = composite_int_ref([[GREY]], [["3/256"]], accumulation_bits=8, rounding="truncate")
    b = composite_int_ref([[GREY]], [[Fraction(3, 256)]], accumulation_bits=8, rounding="truncate")
    c = composite_int_ref(np.ones((1, 1, 3)), np.array([[3 / 256]]), accumulation_bits=8, rounding="truncate")
    assert a[1][0] == b[1][0] == c[1][0] == 3 / 256


def test_front_to_back_background_is_added_after_the_buffer():
    # Background 1/2 behind one sample alpha = 1/4 colour 1 (N = 8): the buffer
    # holds C = 64/256, A = 64/256; C + (1 - A) bg = 0.25 + 0.75 * 0.5.
    C, A = composite_int_ref([[GREY]], [[0.25]], [0.5] * 3, accumulation_bits=8)
    assert np.all(C == 0.625) and A[0] == 0.25


@pytest.mark.parametrize("kw, words", [
    ({"accumulation_bits": 0}, "accumulation_bits"),
    ({"accumulation_bits": 33}, "accumulation_bits"),
    ({"rounding": "up"}, "rounding"),
    ({"compositing": "sideways"}, "compositing"),
])
def test_integer_twin_rejects_bad_options(kw, words):
    with pytest.raises(OptionError, match=words):
        composite_int_ref([[GREY]], [[0.5]], **kw)
