"""Property-based tests (hypothesis): kernels against their twins on hard inputs.

Opacities include exactly 0 and 1, 1e-12 and 1 - 1e-7; colours 0 and 1; bits
1 to 32; f 0.5 to 64. Properties: no NaN or Inf, results in [0, 1], and
within the stated bounds of the float64 (or integer) twin.
"""

import mitsuba as mi
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rcq
from rcq.march.march_ref import goss_or_trilinear_ref
from rcq.optics import opacity as op
from rcq.volume.classify import pre_classifier

SPECIAL_ALPHA = [0.0, 1.0, 1e-12, 1e-9, 1.0 - 1e-7, 0.5, 0.0625]
alphas = st.one_of(st.sampled_from(SPECIAL_ALPHA), st.floats(0.0, 1.0, allow_nan=False, width=32))
colors = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0, allow_nan=False, width=32))
rates = st.one_of(st.sampled_from([0.5, 1.0, 64.0]), st.floats(0.5, 64.0, allow_nan=False))
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: (session 36) the two heaviest properties here (1.7 and 1.1 s cold at 60 examples) draw 25 examples a run; the
#: twin comparison, its hard inputs and its bound are unchanged (hypothesis draws new examples each run)
FEW = settings(SETTINGS, max_examples=25)


@st.composite
def sequences(draw, max_rays=4, max_samples=12):
    rays = draw(st.integers(1, max_rays))
    n = draw(st.integers(1, max_samples))
    a = np.array(draw(st.lists(alphas, min_size=rays * n, max_size=rays * n))).reshape(rays, n)
    c = np.array(draw(st.lists(colors, min_size=rays * n * 3, max_size=rays * n * 3))).reshape(rays, n, 3)
    bg = np.array(draw(st.lists(colors, min_size=3, max_size=3)))
    return c, a, bg


@SETTINGS
@given(st.lists(alphas, min_size=1, max_size=50), rates)
def test_opacity_correction_property(a, f):
    a = np.array(a, dtype=np.float32)
    got = np.array(op.correct_opacity(mi.Float(a), f), dtype=np.float64)
    ref = op.correct_opacity_ref(a.astype(np.float64), f)
    assert np.all(np.isfinite(got)) and np.all((got >= 0) & (got <= 1))
    # Relative accuracy where alpha' is not within float32 rounding of 1;
    # below the float32 normal range (1.2e-38) the backend flushes to zero.
    small = ref < 0.5
    assert np.all(np.abs(got[small] - ref[small]) <= 2e-6 * ref[small] + 1e-36)
    assert np.all(np.abs(got - ref) <= 2e-6 * np.maximum(ref, 1e-30) + 6e-8)


@SETTINGS
@given(sequences(), st.sampled_from(["front_to_back", "back_to_front"]))
def test_float_compositing_property(seq, compositing):
    c, a, bg = seq
    C, A = rcq.composite(c, a, bg, compositing=compositing)
    C_ref, A_ref = rcq.composite_ref(c, a.astype(np.float32).astype(np.float64), bg, compositing=compositing)
    assert np.all(np.isfinite(C)) and np.all((C >= -1e-7) & (C <= 1 + 1e-6))
    # float32 inputs, compensated sums: 1e-6 absolute over <= 12 samples.
    assert np.abs(C - C_ref).max() < 2e-6
    if A is not None:
        assert np.all((A >= 0) & (A <= 1)) and np.abs(A - A_ref).max() < 2e-6


@FEW
@given(sequences(), st.integers(1, 32), st.sampled_from(["nearest", "truncate"]),
       st.sampled_from(["front_to_back", "back_to_front"]))
def test_fixed_point_property(seq, bits, rounding, compositing):
    c, a, bg = seq
    kw = dict(compositing=compositing, accumulation_bits=bits, rounding=rounding)
    C, A = rcq.composite(c, a, bg, **kw)
    Ci, Ai = rcq.composite_int_ref(c, a, bg, **kw)
    assert np.array_equal(C, Ci)  # bit for bit
    if A is not None:
        assert np.array_equal(A, Ai) and np.all((A >= 0) & (A <= 1))
    assert np.all(np.isfinite(C))
    # Against float64: each of n samples adds at most one rounding of the
    # buffer (2^-bits) per channel and the rounding of its inputs; values
    # stay within [0, 1] plus the background weight.
    C_ref, _ = rcq.composite_ref(c, a.astype(np.float32).astype(np.float64), bg, compositing=compositing)
    n = a.shape[1]
    assert np.abs(C - C_ref).max() <= (4 * n + 4) * 2.0**-bits + 1e-6


@FEW
@given(st.lists(st.floats(0, 1, allow_nan=False, width=32), min_size=32, max_size=32),
       st.lists(st.sampled_from([0.0, 1e-12, 1.0, 0.3]), min_size=8, max_size=8),
       st.lists(st.floats(0, 1, allow_nan=False), min_size=3, max_size=3))
def test_goss_interpolation_property(rgba, alpha8, p):
    arr = np.array(rgba, dtype=np.float64).reshape(2, 2, 2, 4)
    arr[..., 3] = np.array(alpha8).reshape(2, 2, 2)
    arr[..., :3] *= arr[..., 3:]
    tex = mi.Texture3f(mi.TensorXf(arr.astype(np.float32)), use_accel=False)
    pt = np.array([p]) * 0.5 + 0.25
    c, a = pre_classifier(tex, "goss")(mi.Point3f(*pt.T.astype(np.float32)), None, None)
    c = np.array(c).T
    c_ref, a_ref = goss_or_trilinear_ref(arr.astype(np.float32).astype(np.float64), pt, "goss")
    assert np.all(np.isfinite(c)) and np.all(np.isfinite(np.array(a)))
    assert np.all((c >= -1e-6) & (c <= 1 + 1e-5))
    if a_ref[0] > 1e-4:
        assert np.abs(c - c_ref).max() < 1e-3


@SETTINGS
@given(st.lists(colors, min_size=1, max_size=40), st.integers(1, 32), st.sampled_from(["nearest", "truncate"]))
def test_quantization_property(x, bits, rounding):
    from rcq.optics.composite import fixed as fx
    from rcq.optics.composite import twins

    x = np.array(x, dtype=np.float32)
    k = np.array(fx.quantize(mi.Float(x), bits, rounding), dtype=np.uint64)
    ref = [twins.code(float(v), bits, rounding) for v in x]
    assert k.tolist() == ref
    assert np.all(k <= 2**bits)
    assert np.all(np.abs(k / 2.0**bits - x) <= (0.5 if rounding == "nearest" else 1.0) * 2.0**-bits + 1e-12)
