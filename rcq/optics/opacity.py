r"""Opacity, optical depth and the opacity correction for the step length.

A sample of opacity :math:`\alpha` defined over one voxel length :math:`h`
stands for a piece of homogeneous material of optical depth
:math:`\tau_h = -\ln(1-\alpha)`. Over a segment of length :math:`\ell` the
optical depth is :math:`\tau = \tau_h\,\ell/h` and the opacity

.. math::

    \alpha' = 1 - (1-\alpha)^{\ell/h} = -\operatorname{expm1}(\operatorname{log1p}(-\alpha)\,\ell/h),

which for uniform steps :math:`\ell = h/f` is Bentum's correction
:math:`\alpha' = 1 - \sqrt[f]{1-\alpha}` (report, section 3.3).

Float32 has neither ``log1p`` nor ``expm1`` in Dr.Jit 1.5, and the naive
``1 - a`` rounds ``a = 1e-9`` to exactly 1. Both functions are therefore
evaluated piecewise: a Taylor polynomial below a switch-over point, where the
naive formula loses digits, and the library ``log``/``exp`` above it, where
it does not. The switch-over points and the degrees are chosen so that the
truncation error of the polynomial is below float32 rounding (derivations
beside each function). Each function has a float64 NumPy twin (``*_ref``).

Fixed-point compositing codes a sample's opacity to N bits, up to N = 32.
Float32's correction errs by up to about :math:`2\cdot10^{-6}`
relatively (measured 22 units of :math:`2^{-24}`), more than an LSB of
:math:`\alpha' 2^N` from N = 18, so the fixed-point path corrects in float64
instead (:func:`segment_opacity_f64`, relative error below
:math:`2^{-48}`, derived there).
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from rcq.optics.clamp import clip_of, density, max_of, min_of

#: Below this opacity, log(1 - a) uses its Taylor series.
LOG1P_SWITCH = 0.0625
#: Below this optical depth, 1 - exp(-tau) uses its Taylor series.
EXPM1_SWITCH = 0.0625
#: Optical depths are clamped here: exp(-TAU_MAX) is 0 in float32 and the
#: compensated sums stay finite (no inf - inf = NaN).
TAU_MAX = 1.0e6


def log_normal(x):
    r"""``dr.log(x)`` for positive normal finite float32 x, bit for bit: Dr.Jit 1.5's own Cephes polynomial
    (``include/drjit/math.h``: ``frexp``, the :math:`1/\sqrt 2` fold, Estrin's scheme of its nine coefficients,
    the two-part :math:`\ln 2`), the same operations in the same order, without the special cases that only zeros,
    denormals, negatives, infinities and NaN take (``frexp``'s normal test and its selects, the results -inf and
    inf, the NaN mask): 13 fewer instructions per call in the march's loop (review177). Any other x gives an
    unspecified finite value. On the GPU backends ``dr.log`` itself is returned: there Dr.Jit takes the hardware's
    ``lg2`` times ln 2 (``src/extra/math.cpp``, ``jit_var_log``), which has no special cases to leave out, so the
    kernel is the one before, bit for bit."""
    F = type(x)
    if dr.backend_v(F) != dr.JitBackend.LLVM:
        return dr.log(x)
    I = dr.int32_array_t(F)  # noqa: E741
    xi = dr.reinterpret_array(I, x)
    e = F(((xi & 0x7F800000) >> 23) - 0x7F)  # (an arithmetic shift of a positive exponent field)
    xm = dr.reinterpret_array(F, (xi & ~0x7F800000) | 0x3F000000)  # the mantissa in [1/2, 1)
    ge = xm >= 0.7071067811865476
    e = dr.select(ge, e + 1.0, e)
    xm = xm + (dr.select(ge, 0.0, xm) - 1.0)
    c = [3.3333331174e-1, -2.4999993993e-1, 2.0000714765e-1, -1.6668057665e-1, 1.4249322787e-1,
         -1.2420140846e-1, 1.1676998740e-1, -1.1514610310e-1, 7.0376836292e-2]
    x2 = xm * xm
    x4 = x2 * x2
    x8 = x4 * x4
    p = [dr.fma(xm, c[2 * i + 1], c[2 * i]) for i in range(4)]
    q = [dr.fma(x2, p[1], p[0]), dr.fma(x2, p[3], p[2])]
    y = dr.fma(x8, c[8], dr.fma(x4, q[1], q[0]))
    y = y * (xm * x2)
    y = dr.fma(e, -2.121944400546905827679e-4, y)
    r = xm + dr.fma(-0.5, x2, y)
    return dr.fma(e, 0.693359375, r)


def exp_nonpositive(x):
    r"""``dr.exp(x)`` for float32 :math:`x \le 88` (a transmittance's :math:`e^{-\tau}`, :math:`\tau \ge 0`), bit
    for bit: Dr.Jit 1.5's own Cephes exponential (``include/drjit/math.h``: :math:`n = \lfloor x/\ln 2 + 1/2
    \rfloor`, the two-part :math:`\ln 2`, Estrin's scheme of its six coefficients, ``ldexp``), the same operations
    in the same order, without its overflow case (:math:`x > 88.376`: inf), which no such x takes; x below
    :math:`-88.376` (and -inf) still gives 0, NaN gives NaN. 2 fewer instructions per call in the march's loop
    (review207). On the GPU backends ``dr.exp`` itself is returned (the hardware's ``ex2``, no special cases to
    leave out), as :func:`log_normal` does."""
    F = type(x)
    if dr.backend_v(F) != dr.JitBackend.LLVM:
        return dr.exp(x)
    n = dr.floor(dr.fma(1.44269504088896340736, x, 0.5))
    y = dr.fma(n, -0.693359375, x)
    y = dr.fma(n, 2.12194440e-4, y)
    y2 = dr.square(y)
    r = [dr.fma(y, 1.6666665459e-1, 5.0000001201e-1), dr.fma(y, 8.3334519073e-3, 4.1665795894e-2),
         dr.fma(y, 1.9875691500e-4, 1.3981999507e-3)]
    z = dr.fma(dr.square(y2), r[2], dr.fma(y2, r[1], r[0]))
    z = dr.fma(z, y2, y + 1.0)
    scale = dr.reinterpret_array(F, (dr.int32_array_t(F)(n) + 0x7F) << 23)
    return dr.select(x < -88.3762588501, 0.0, z * scale)


def neg_log1m_series(a):
    """:func:`neg_log1m`'s series for an opacity ``a`` in [0, LOG1P_SWITCH): ``a (1 + a/2 + ... + a^6/7)`` in Horner
    form (its expressions, so its bits; also :func:`rcq.volume.preintegrate._neg_log1m_small`'s)."""
    p = dr.fma(a, 1.0 / 7.0, 1.0 / 6.0)
    p = dr.fma(a, p, 1.0 / 5.0)
    p = dr.fma(a, p, 1.0 / 4.0)
    p = dr.fma(a, p, 1.0 / 3.0)
    p = dr.fma(a, p, 1.0 / 2.0)
    p = dr.fma(a, p, 1.0)
    return a * p


#: (review247, test-only: the exact compositing's pieces measured) :func:`neg_log1m` takes its series below
#: ``LOG1P_SWITCH``. False: :math:`-\ln(1 - a)` everywhere (the naive formula, whose ``1 - a`` rounds thin fog's
#: opacities: a = 1e-6 is 0.9999990 +- 3e-8, 3 % off in the depth)
LOG1M_SERIES = True


def neg_log1m(a, clipped: bool = False):
    r"""Optical depth of an opacity: :math:`-\ln(1-a)` for a in [0, 1].

    For :math:`a < 1/16` the series :math:`\sum_{k=1}^{7} a^k/k` is used. Its
    truncation error is below :math:`a^8/8 \cdot 1/(1-a) < a \cdot
    (1/16)^7/7.5 \approx 5\cdot10^{-10} a`, far below float32's
    :math:`6\cdot10^{-8}` relative rounding. Above, ``1 - a`` loses at most
    :math:`2^{-25}` absolutely, i.e. :math:`<2^{-25}/(a(1-a))` relatively
    in the logarithm: :math:`\le 5\cdot10^{-7}` at the switch-over, and
    ``1 - a`` is exact for :math:`a \ge 1/2` (Sterbenz). a = 1 gives
    ``TAU_MAX`` rather than infinity.

    The clip and the two guards are :mod:`rcq.optics.clamp`'s (Dr.Jit's bits for every non-NaN a; the
    bounds are not zeros of the sign that could differ).

    ``clipped``: the caller's a is already in [0, 1], never NaN: a linear TF's opacity of a finite value, which
    :func:`~rcq.optics.clamp.clip_of` clipped (review177). The clip is then the identity and is left out; so is
    the clamp of tau at ``TAU_MAX``, which no a reaches (the series is below 0.07, the logarithm of
    :math:`1 - a \ge 2^{-24}` at most 16.7), and the logarithm is :func:`log_normal`, ``dr.log`` without the
    special cases that no argument here takes. The same bits for every a in [0, 1] (a = 1 is ``TAU_MAX`` either
    way; a NaN, which the caller rules out, would give a finite depth instead of 87.5).
    """
    if not clipped:
        a = clip_of(a, 0.0, 1.0)
    series = neg_log1m_series(a)
    direct = -(log_normal if clipped else dr.log)(max_of(1.0 - a, 1e-38))
    tau = dr.select(a < LOG1P_SWITCH, series, direct) if LOG1M_SERIES else direct
    # a = 1 is opaque at any step: TAU_MAX, not -log(1e-38) = 87.5, which
    # divided by f = 64 would leave a fully opaque voxel 25 % transparent.
    return dr.select(a >= 1.0, TAU_MAX, tau if clipped else min_of(tau, TAU_MAX))


def one_minus_exp(tau):
    r"""Opacity of an optical depth: :math:`1 - e^{-\tau}` for tau >= 0.

    For :math:`\tau < 1/16` the series :math:`\sum_{k=1}^{6}
    (-1)^{k+1}\tau^k/k!` is used: the first omitted term bounds its error,
    :math:`\tau^7/7! < \tau\,(1/16)^6/5040 \approx 1.2\cdot10^{-11}\tau`.
    Above, :math:`e^{-\tau} \le 0.94` carries an absolute rounding error of
    about :math:`6\cdot10^{-8}`, relatively :math:`\le 10^{-6}` of the
    result at the switch-over and less beyond it.
    """
    # (rcq.optics.clamp: dr.maximum's bits for non-NaN tau against +0; an attached tau, forward mode's camera march,
    # keeps its derivative at tau = 0, the derivative from above of a density at 0: review289's density)
    t = density(tau)
    direct = 1.0 - dr.exp(-t)
    return dr.select(t < EXPM1_SWITCH, one_minus_exp_series(t), direct)


def one_minus_exp_series(t):
    r""":func:`one_minus_exp`'s series alone, :math:`\sum_{k=1}^{6} (-1)^{k+1}t^k/k!`, for
    :math:`0 \le t < 1/16` (its error bound is derived there)."""
    # Horner form of t*(1 - t/2 + t^2/6 - t^3/24 + t^4/120 - t^5/720)
    p = dr.fma(t, -1.0 / 720.0, 1.0 / 120.0)
    p = dr.fma(t, p, -1.0 / 24.0)
    p = dr.fma(t, p, 1.0 / 6.0)
    p = dr.fma(t, p, -1.0 / 2.0)
    p = dr.fma(t, p, 1.0)
    return t * p


def correct_opacity(alpha, f):
    r"""Bentum's opacity correction :math:`1 - (1-\alpha)^{1/f}` (section 3.3).

    ``f`` is the number of samples per voxel length (any positive value,
    float or Dr.Jit array). Accurate from :math:`\alpha = 10^{-9}` to
    :math:`1 - 10^{-7}` (see :func:`neg_log1m`, :func:`one_minus_exp`);
    :math:`\alpha = 1` gives 1 at every f (:math:`1 - 0^{1/f}`), not the
    opacity of ``TAU_MAX / f``, which falls to :math:`1 - e^{-1}` at f = 1e6.
    """
    return dr.select(alpha >= 1.0, 1.0, one_minus_exp(neg_log1m(alpha) / f))


# --------------------------------------------------------------------------
# float64 Dr.Jit versions, for fixed-point codes

#: Bound on the relative error of :func:`segment_opacity_f64` (derived there).
SEGMENT_OPACITY_F64_ERROR = 2.0**-48


def _f64(x):
    return dr.float64_array_t(x)(x) if dr.is_array_v(x) else x


def neg_log1m_f64(a):
    r"""Float64 :math:`-\ln(1-a)` for a in [0, 1] by Kahan's ``log1p``: :math:`a\,\ln w/(w-1)`, w = fl(1 - a).

    Why it is accurate (Goldberg 1991, theorem 4): :math:`-\ln(1-a) = a\,g(1-a)`
    with :math:`g(w) = \ln w/(w-1)`, and the formula evaluates g at the
    rounded w instead of 1 - a. ``w - 1`` is exact (Sterbenz, w in [1/2, 1]),
    and w differs from 1 - a only where a < 1/2, by a relative
    :math:`\varepsilon = 2^{-53}` at most; there :math:`|w\,g'(w)/g(w)| =
    |1/\ln w - w/(w-1)| \le 1/2`, so g moves by :math:`\varepsilon/2`.
    With ``log`` within 1 ulp (:math:`2\varepsilon`, measured in the tests)
    and one rounding each for the division and the product, the relative
    error is at most :math:`4.5\varepsilon`. ``w == 1`` (a below
    :math:`2^{-53}`) returns a, off by :math:`a/2 < \varepsilon`
    relatively; a = 1 gives +inf.
    """
    a = dr.clip(_f64(a), 0.0, 1.0)
    w = 1.0 - a
    return dr.select(w == 1.0, a, a * dr.log(w) / (w - 1.0))


def one_minus_exp_f64(t):
    r"""Float64 :math:`1 - e^{-t}` for t >= 0 (or +inf) by Kahan's ``expm1``: :math:`(1-u)\,t/(-\ln u)`, u = fl(e^{-t}).

    Why it is accurate: :math:`1 - e^{-t} = t\,k(u)` with :math:`k(u) =
    (1-u)/(-\ln u)` evaluated at the rounded u; the error of u nearly
    cancels, since :math:`|u\,k'(u)/k(u)| = |u/(1-u) + 1/\ln u| \le 1/2`. With
    ``exp`` within 2 ulp (:math:`4\varepsilon`, measured), 1 - u exact for
    u >= 1/2 (Sterbenz) and within :math:`\varepsilon` below, ``log`` within
    :math:`2\varepsilon`, and two more roundings: at most :math:`7\varepsilon`.
    u == 1 (t below :math:`2^{-53}`) returns t (off by t/2 relatively);
    u == 0 (t > 745) returns 1, off by less than :math:`2^{-1074}`.
    """
    t = dr.maximum(_f64(t), 0.0)
    u = dr.exp(-t)
    return dr.select(u == 1.0, t, dr.select(u == 0.0, 1.0, (1.0 - u) * t / (-dr.log(u))))


def segment_opacity_f64(alpha, ratio):
    r"""Float64 opacity :math:`\alpha' = 1 - (1-\alpha)^r` of a segment r times the length alpha is given for.

    ``ratio`` r == 1 returns alpha itself (exactly). Otherwise the relative
    error is at most :math:`4.5\varepsilon` (:func:`neg_log1m_f64`) plus
    :math:`\varepsilon` (the product with r; a relative error of
    :math:`\tau` passes to :math:`\alpha'` times :math:`\tau e^{-\tau}/
    (1-e^{-\tau}) \le 1`) plus :math:`7\varepsilon`
    (:func:`one_minus_exp_f64`): :math:`12.5\varepsilon < 2^{-49}`, stated
    with a factor 2 to spare as :data:`SEGMENT_OPACITY_F64_ERROR` =
    :math:`2^{-48}` and checked in the tests. r is taken as given: where it is
    a float32 segment length over h, :math:`\alpha'` is the opacity of that
    float32 length.
    """
    alpha = _f64(alpha)
    ratio = _f64(ratio)
    corrected = one_minus_exp_f64(neg_log1m_f64(alpha) * ratio)
    # alpha = 1: 1 over any positive length (inf * r); a zero length has no opacity.
    corrected = dr.select(ratio > 0.0, dr.select(alpha >= 1.0, 1.0, corrected), 0.0)
    return dr.select(ratio == 1.0, alpha, corrected)


# --------------------------------------------------------------------------
# float64 NumPy twins


def neg_log1m_ref(a):
    """float64 twin of :func:`neg_log1m`."""
    a = np.clip(np.asarray(a, dtype=np.float64), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        return np.minimum(-np.log1p(-a), TAU_MAX)


def one_minus_exp_ref(tau):
    """float64 twin of :func:`one_minus_exp`."""
    return -np.expm1(-np.maximum(np.asarray(tau, dtype=np.float64), 0.0))


def correct_opacity_ref(alpha, f):
    """float64 twin of :func:`correct_opacity` (1 at alpha >= 1, as there)."""
    alpha = np.asarray(alpha, dtype=np.float64)
    return np.where(alpha >= 1.0, 1.0, one_minus_exp_ref(neg_log1m_ref(alpha) / np.asarray(f, dtype=np.float64)))
