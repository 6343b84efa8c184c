r"""A researcher's review of rcq's numerics called as a Python library, without a scene: compositing,
opacities, bit counts, transfer functions, with hard inputs (ties, saturation, thin fog, NumPy scalars).
Each test's docstring says what the user did, what happened before and what happens now, with numbers;
the expected values are derived there from the formulas, not from rcq's own twins."""

from __future__ import annotations

import numpy as np
import pytest

import rcq
from rcq.errors import OptionError


def test_composite_keeps_the_opacity_of_thin_fog():
    r"""A user composites one white sample of opacity 1e-9 front to back in float mode,
    ``rcq.composite(np.ones((1, 1, 3)), [[1e-9]])``. Before: C = 1.0e-9 but A = 0.0 (A was formed as
    1 - T from the float32 transmittance, which is exactly 1 there: an opacity below the colour it
    carries); 1000 samples of 1e-6 gave A = 9.9951e-4 off by 9.6e-6 relatively. Now A comes from the kernel's
    compensated optical depth in float64: A = 1 - (1 - a)^n, i.e. 1e-9 (a rounded to float32:
    9.99999972e-10) and 1 - (1 - 1e-6)^1000 = 9.995002e-4, each to 1e-6 relatively; C <= A to float32
    rounding (a premultiplied colour of at most 1)."""
    C, A = rcq.composite(np.ones((1, 1, 3)), [[1e-9]])
    a32 = float(np.float32(1e-9))
    assert abs(A[0] - a32) <= 1e-6 * a32, A
    assert np.all(C <= A[0] * (1 + 1e-6)), (C, A)

    n, a = 1000, float(np.float32(1e-6))
    C, A = rcq.composite(np.ones((1, n, 3)), np.full((1, n), 1e-6))
    expect = -np.expm1(n * np.log1p(-a))  # 1 - (1 - a)^n in float64
    assert abs(A[0] - expect) <= 1e-6 * expect, (A, expect)
    # with a background of 1: C + (1 - A) * 1 = (colour 1 everywhere) 1
    C, A = rcq.composite(np.ones((1, n, 3)), np.full((1, n), 1e-6), [1.0, 1.0, 1.0])
    assert np.all(np.abs(C - 1.0) < 1e-6), C


@pytest.mark.parametrize("bits", [True, 8.7, "12", 0, 33])
def test_composite_int_ref_refuses_a_bit_count_that_is_not_an_integer(bits):
    r"""A user checks a fixed-point composite against its integer twin,
    ``composite_int_ref(colors, alphas, accumulation_bits=...)``, five white samples of opacity 0.3.
    Before: ``True`` (meant as 'fixed point on') composited in a 1-bit buffer, C = A = 1.0 (float: 1 -
    0.7^5 = 0.832), and 8.7 or "12" ran silently as int() made them (8.7: an 8-bit buffer, 0.83203125),
    while ``rcq.composite`` refuses all three (0e4ffdd). Now the twin refuses them as rcq.composite does,
    naming 'accumulation_bits' and the range 1 to 32; 8 and np.int64(8) still give 213/256 =
    0.83203125 (opacity code round(0.3 * 256) = 77; A in LSBs: A += round_half_up(77 (256 - A) / 256) gives
    77, 131, 169, 195, 213; white colour: C = A)."""
    from rcq.optics.composite.twins import composite_int_ref

    c, a = np.ones((1, 5, 3)), np.full((1, 5), 0.3)
    with pytest.raises(OptionError, match=r"'accumulation_bits' must be an integer from 1 to 32"):
        composite_int_ref(c, a, accumulation_bits=bits)
    for ok in (8, np.int64(8)):
        C, A = composite_int_ref(c, a, accumulation_bits=ok)
        assert A[0] == 213 / 256 and np.all(C == 213 / 256), (C, A)


def test_numpy_scalars_are_numbers_to_the_tfs_and_the_bit_formulas():
    r"""A user with a float32 volume builds a window over its range, ``WindowTF(vol.min(), vol.max())``
    (NumPy returns np.float32 scalars), a Levoy TF at its mean, a window/level ramp from an np.int64, and
    asks the bits of section 3.3 for ``np.float32(0.01)`` at ``np.int64(4)`` samples per voxel. Before:
    each was refused as if out of range ("window 'lo' must be a finite number (got
    np.float32(0.0027384758))", "'epsilon' must lie in (0, 1) (got np.float32(0.01))", "'samples_per_voxel'
    must be > 0 (got np.int64(4))"). Now NumPy's real scalars are numbers (a bool still is not): the
    window is [0.25, 0.75] as given, and the bits are the formula's: alpha' = 1 - (1 - 0.01)^(1/4) =
    2.5094e-3, ceil(-log2 alpha') = ceil(8.64) = 9 under truncation, 8 to nearest."""
    from rcq.optics import precision as pr
    from rcq.optics.transfer import LevoyTF, WindowTF, colormap_tf, window_level_tf

    vol = np.array([0.25, 0.5, 0.75], dtype=np.float32)
    tf = WindowTF(vol.min(), vol.max())
    assert (tf.lo, tf.hi) == (0.25, 0.75) and type(tf.lo) is float
    assert LevoyTF(vol.mean(), radius=np.float32(2)).iso == 0.5
    ramp = window_level_tf(np.int64(400), np.int64(40))
    assert ramp.points[0, 0] == -160.0 and ramp.points[-1, 0] == 240.0
    assert len(colormap_tf("gray", (0, 1), [[0, 0], [1, 1]], samples=np.int64(8)).points) >= 2
    assert pr.bits_supersampling(np.float32(0.01), np.int64(4)) == 9
    assert pr.bits_supersampling(np.float32(0.01), np.int64(4), "nearest") == 8
    for bad in (lambda: WindowTF(True, 2.0), lambda: pr.bits_supersampling(0.01, True)):
        with pytest.raises(OptionError):
            bad()


@pytest.mark.parametrize("K", [3, 40])  # the chain of comparisons, and the binary search from 32 points
def test_a_linear_tf_is_constant_beyond_its_ends_at_infinity_too(K):
    r"""A user evaluates a LinearTF in Dr.Jit at values beyond its points, ``tf.eval(mi.Float([-inf,
    -1e30, 1e30, inf]))`` (a data set whose background is -inf, or a probe at infinity). The docstring says
    the TF is constant beyond its ends, and eval_ref and eval_arrays give the end points' rows there.
    Before: 1e30 and -1e30 gave the end rows, but +-inf gave NaN in every channel (the flat segment's
    0 * (v - x_k) is 0 * inf). Now +-inf gives the end rows too: with points (0, 0,0,0,0) ... (1,
    1,1,1,0.9) colour 0 and opacity 0 below, colour 1 and opacity 0.9 above (float32 of 0.9); NaN stays
    NaN."""
    import mitsuba as mi

    from rcq.optics.transfer import LinearTF

    x = np.linspace(0.0, 1.0, K)
    pts = np.column_stack([x, x, x, x, 0.9 * x])
    tf = LinearTF(pts)
    v = np.array([-np.inf, -1e30, 1e30, np.inf, np.nan], dtype=np.float32)
    rgb, alpha = tf.eval(mi.Float(v))
    rgb, alpha = np.array(rgb).T, np.array(alpha)
    a9 = np.float32(0.9)
    assert np.array_equal(alpha[:4], [0, 0, a9, a9]), alpha
    assert np.array_equal(rgb[:4], [[0] * 3, [0] * 3, [1] * 3, [1] * 3]), rgb
    assert np.isnan(alpha[4]) and np.all(np.isnan(rgb[4]))
    _, _, d_rgb, d_alpha = tf.eval_with_slopes(mi.Float(v[:4]))
    assert np.array_equal(np.array(d_alpha), [0, 0, 0, 0]) and np.all(np.array(d_rgb) == 0)


def test_the_window_and_levoy_twins_take_a_value_at_the_bound_as_the_kernel_does():
    r"""A user plots a window TF and a Levoy TF with their float64 twins, ``WindowTF(0.1, 0.2).eval_ref(
    np.linspace(0, 1, 11))`` and ``LevoyTF(0.1).eval_ref(0.1, 0.0)``. The docstrings say colour and opacity
    for lo <= v <= hi, and opacity alpha_v exactly at the iso-value where the gradient is 0. Before: the
    twins compared the float64 value 0.1 with float32(0.1) = 0.10000000149 (below it: outside the window,
    opacity 0 at v = 0.1; distance 1.5e-9 from the iso: opacity 0), while the kernels, given the same 0.1,
    gave 1 in both. Now the twins compare the value as the kernel reads it (rounded to float32): the window
    holds 0.1 and 0.2 (opacity 1 at values 0.1, 0.2, 0 at 0.0, 0.3), the Levoy TF has opacity 1 at its iso,
    and both agree with the kernels."""
    import mitsuba as mi

    from rcq.optics.transfer import LevoyTF, WindowTF

    v = np.linspace(0.0, 1.0, 11)
    tf = WindowTF(0.1, 0.2)
    _, alpha = tf.eval_ref(v)
    assert np.array_equal(alpha, [0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0]), alpha
    assert np.array_equal(np.array(tf.eval(mi.Float(v))[1]), alpha)
    for lo, hi in ((0.7, 0.8), (1 / 3, 2 / 3)):  # float32(0.7) lies below 0.7, float32(1/3) above 1/3
        assert np.array_equal(WindowTF(lo, hi).eval_ref([lo, hi])[1], [1, 1])
    lv = LevoyTF(0.1)
    assert lv.eval_ref(np.array([0.1, 0.2]), np.array([0.0, 0.0]))[1].tolist() == [1.0, 0.0]
    assert np.array(lv.eval(mi.Float([0.1, 0.2]), mi.Float([0.0, 0.0]))[1]).tolist() == [1.0, 0.0]


def test_the_bit_formulas_are_exact_below_a_power_of_two_and_refuse_what_float64_cannot_hold(capsys):
    r"""A user asks the bits of section 3.3 for an opacity one ulp below 1/16, eps = 0.0625 - 2^-57, at f =
    1 (and below 1/4 at f = 1/2). With eps < 2^-4, eps 2^4 < 1 truncates to 0: the sample needs 5 bits
    (eps 2^5 >= 1) to stay nonzero, and to nearest 4 (eps 2^3 < 1/2 <= eps 2^4); the transmittance eps
    (f = 1) or eps^2 < 2^-4 (f = 1/2) needs 5 bits truncated. Before: 4, 3, 4 and 4, one bit short each
    (``ceil(-log2 x)`` with log2 rounded to the power of two), so a buffer of the bits returned drops the
    sample or makes it opaque. Now the bits come from the float64 value's exponent (frexp), exactly.
    And ``bits_subsampling(0.5, 1e-310)`` raised OverflowError ('cannot convert float infinity to
    integer'), ``rcq bits --epsilon 1e-320 --samples-per-voxel 1e10`` printed 'rcq: error: math domain
    error': now both say which value leaves float64 and what to give. The report's examples hold: 2^-8 at
    f = 1, 4 and 1/2: 8, 10 and 16 bits."""
    from rcq.cli import main
    from rcq.optics import precision as pr

    e4, e2 = float(np.nextafter(2**-4, 0)), float(np.nextafter(0.25, 0))
    assert pr.bits_supersampling(e4, 1) == 5 and pr.bits_supersampling(e4, 1, "nearest") == 4
    assert pr.bits_subsampling(e4, 1) == 5 and pr.bits_subsampling(e2, 0.5) == 5
    assert (pr.bits_supersampling(2**-8, 1), pr.bits_supersampling(2**-8, 4), pr.bits_subsampling(2**-8, 0.5)) \
        == (8, 10, 16)
    with pytest.raises(OptionError, match=r"epsilon\^\(1/f\) of epsilon = 0.5 at samples_per_voxel = 1e-310"):
        pr.bits_subsampling(0.5, 1e-310)
    assert main(["bits", "--epsilon", "1e-320", "--samples-per-voxel", "1e10"]) == 2
    err = capsys.readouterr().err
    assert "corrected opacity alpha'" in err and "more than 1074 bits" in err, err


@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
def test_the_nearest_twin_picks_mitsubas_voxel_on_a_cell_face(wrap):
    r"""A user checks a ``filter_type="nearest"`` grid against the twin, ``nearest_ref(data, u)``, at the
    float32 points the kernel reads, on a row of 10 voxels holding 0 .. 9, at u = float32(0.7) =
    0.69999999 (a cell face) and, beyond the box, float32(11/7) on 7 voxels. Mitsuba's nearest lookup
    (``Texture3f``, as the gridvolume) forms N u in float32: float32(0.69999999 * 10) = 7.0, voxel 7;
    float32(1.5714285 * 7) = 11.0, voxel 11 mod 7 = 4 (repeat) or 2 (mirror: 13 - 11). Before: the twin
    formed N u in float64 (6.9999999, 10.99999976) and read voxel 6 (and 3, 3 of the second), another
    voxel than the lookup it is the twin of. Now it forms N u as the lookup does and agrees with
    Mitsuba's texture at these points."""
    import drjit as dr
    import mitsuba as mi

    from rcq.volume.grid import nearest_ref

    modes = {"clamp": dr.WrapMode.Clamp, "repeat": dr.WrapMode.Repeat, "mirror": dr.WrapMode.Mirror}
    for n, x in ((10, np.float32(0.7)), (7, np.float32(11 / 7))):
        data = np.arange(n, dtype=np.float32).reshape(1, 1, n)
        u = np.array([[x, 0.5, 0.5]], dtype=np.float32)
        tex = mi.Texture3f(mi.TensorXf(data[..., None]), filter_mode=dr.FilterMode.Nearest, wrap_mode=modes[wrap])
        theirs = float(np.array(tex.eval(mi.Point3f(*(mi.Float(float(c)) for c in u[0])))[0])[0])
        expect = {10: 7.0, 7: {"clamp": 6.0, "repeat": 4.0, "mirror": 2.0}[wrap]}[n]
        assert theirs == expect
        assert nearest_ref(data, u.astype(np.float64), wrap)[0] == expect, (n, wrap)


def test_an_opaque_voxel_stays_opaque_at_every_sampling_rate():
    r"""A user corrects opacities for a rate f with ``correct_opacity(mi.Float([1.0]), f)`` (Bentum's
    1 - (1 - alpha)^(1/f), "any positive value" of f) and its twin ``correct_opacity_ref``. For alpha = 1
    the formula is 1 - 0^(1/f) = 1 at every f. Before: the optical depth TAU_MAX = 1e6 divided by f gave
    1 - e^-1 = 0.632 at f = 1e6 and 1 - e^-10 = 0.99995 at f = 1e5 (both the kernel and the twin), while
    segment_opacity_f64 keeps alpha = 1 at 1. Now both give 1 at alpha >= 1; other opacities are as
    before (0.5 at f = 1e6: 1 - 0.5^(1e-6) = 6.931469e-7)."""
    import mitsuba as mi

    from rcq.optics import opacity as op

    for f in (1e5, 1e6):
        assert np.array(op.correct_opacity(mi.Float([1.0]), f))[0] == 1.0
        assert op.correct_opacity_ref(np.array([1.0]), f)[0] == 1.0
    expect = -np.expm1(np.log1p(-0.5) / 1e6)
    assert abs(np.array(op.correct_opacity(mi.Float([0.5]), 1e6))[0] - expect) <= 1e-6 * expect
    assert abs(op.correct_opacity_ref(np.array([0.5]), 1e6)[0] - expect) <= 1e-15


def test_a_point_light_at_the_shaded_point_gives_no_nan():
    """A researcher shades with a point light placed exactly at a sample (``order=pre`` on an odd grid puts
    samples at voxel centres; a light at the box's centre meets one). Before: direction 0 * inf and
    irradiance E / 0: NaN in the kernel and in the twin. Now the light gives that point nothing (direction
    and irradiance 0), in both, and every other point is lit as before (E / r^2 along the unit direction)."""
    import drjit as dr
    import mitsuba as mi

    from rcq.optics.shade import Light

    light = Light("point", (0.5, 0.25, -1.0), (2.0, 3.0, 4.0))
    xs = np.array([[0.5, 0.25, -1.0], [1.5, 0.25, -1.0], [0.5, 2.25, -1.0]])
    L_ref, E_ref = light.at_ref(xs)
    L, E = light.at(mi.Point3f(*(mi.Float(xs[:, i]) for i in range(3))))
    L = np.stack([np.array(L[i]) for i in range(3)], axis=-1)
    E = np.stack([np.array(E[i]) for i in range(3)], axis=-1)
    dr.eval()
    for got in (L_ref, E_ref, L, E):
        assert np.all(np.isfinite(got))
    np.testing.assert_array_equal(L[0], 0.0)
    np.testing.assert_array_equal(E[0], 0.0)
    # the others: unit directions towards the light (it lies -x at distance 1, -y at distance 2), E / r^2
    np.testing.assert_allclose(L[1:], [[-1, 0, 0], [0, -1, 0]], atol=1e-7)
    np.testing.assert_allclose(E[1:], [[2, 3, 4], [0.5, 0.75, 1.0]], rtol=1e-6)
    np.testing.assert_allclose(L_ref, L, atol=1e-7)
    np.testing.assert_allclose(E_ref, E, rtol=1e-6)


def test_composite_refuses_more_samples_than_its_32_bit_indices_reach():
    """A researcher composites one long array: ``rcq.composite`` gathers colour channel ``(ray * samples + k)
    * 3 + j`` with 32-bit indices, which wrap silently from 2^32 / 3 = 1431655765.3 samples on (review17 could
    not allocate that many to show the wrong image). Now a call over the limit is refused before anything
    is allocated or traced, naming the limit (a zero-stride NumPy view of 1 x 2^31 samples: no memory)."""
    import pytest

    import rcq
    from rcq.errors import OptionError

    huge = np.broadcast_to(np.zeros((1, 1)), (1, 2**31))
    with pytest.raises(OptionError, match=r"at most 1431655765 samples in one call"):
        rcq.composite(None, huge)
    ok = np.broadcast_to(np.zeros((1, 1)), (1, 4))
    assert np.isfinite(np.asarray(rcq.composite(None, ok)[1])).all()
