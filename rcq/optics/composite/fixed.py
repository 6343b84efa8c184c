r"""Exact fixed-point compositing, as accumulation-buffer hardware does it.

A value :math:`x \in [0, 1]` held with N fractional bits is the integer
:math:`k = x\,2^N` (0 to :math:`2^N`; the value 1 itself is kept, as a
saturating accumulator does). The report's loops (sections 3.1, 3.2),

.. math::

    \text{front to back:}\quad C \leftarrow C + c\,\alpha\,(1-A),\quad
    A \leftarrow A + \alpha\,(1-A); \qquad
    \text{back to front:}\quad C \leftarrow C\,(1-\alpha) + c\,\alpha,

are evaluated on such integers with every product formed exactly (up to
:math:`3N \le 96` bits, in 128-bit arithmetic built from 64-bit limbs) and
only the value written back to the buffer rounded to N bits:
``nearest`` (half up) or ``truncate`` (towards zero). The buffer saturates
at 1.

**The codes of a sample.** Its colour and opacity enter rounded to N bits
(:func:`quantize`): :math:`Q_N(x) = \lfloor x 2^N \rfloor` (truncate) or
:math:`\lfloor x 2^N + 1/2 \rfloor` (nearest), from the value given, exactly:
the scaling by :math:`2^N` is exact in float64 for a float32 or float64 x,
and so are ``floor`` and the fraction :math:`y - \lfloor y\rfloor` that
decides the half-up step (``y + 0.5`` could round up when y lies within
half an ulp below a tie). An opacity below half an LSB becomes 0: the
report's fog failure.

The opacity coded is the sample's own when the caller has it (``alpha`` of
``step``): :func:`rcq.composite`'s inputs, and in the march a TF opacity at
f = 1 over a whole segment, or without opacity correction. Then the code
is the report's, also for values on the grid :math:`k/2^N` (truncate) and
for ties :math:`(k+1/2)/2^N` (nearest). Otherwise the opacity is computed:
:math:`\hat\alpha` for :math:`\alpha' = 1 - (1-\alpha)^r` with
:func:`~rcq.optics.opacity.segment_opacity_f64`, or for :math:`1 -
e^{-\tau}` (physical mode, given only tau) with
:func:`~rcq.optics.opacity.one_minus_exp_f64`, with
:math:`|\hat\alpha - \alpha'| \le \delta\,\alpha'`, :math:`\delta = 2^{-48}`.
:math:`Q_N` is constant between consecutive boundaries :math:`b` (the
grid :math:`k/2^N` for truncate, the ties :math:`(k+1/2)/2^N` for nearest),
so :math:`Q_N(\hat\alpha) \ne Q_N(\alpha')` needs a boundary between
:math:`\hat\alpha` and :math:`\alpha'`, hence :math:`|\alpha' - b| \le
\delta\alpha' \le 2^{-48}`. That interval is :math:`2\delta\alpha' 2^N \le
2^{-15}` LSB wide for N <= 32, so it holds at most one boundary: the code
moves by at most 1, and only for an :math:`\alpha'` within :math:`2^{-48}`
relatively of a boundary. (:math:`\alpha = 3/4` at f = 2 has :math:`\alpha'
= 1/2` exactly, on the grid: such a case, though the float64 result
happens to be exact there.)

The strategies :class:`FixedFrontToBack` and :class:`FixedBackToFront` hold
the buffer as UInt64 integers (loop state) and expose it exactly through
``buffer(state)``. The integer twin is
:func:`rcq.optics.composite.twins.composite_int_ref`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.opacity import TAU_MAX, one_minus_exp_f64


def _u64():
    return dr.uint64_array_t(mi.Float)


def _f64():
    return dr.float64_array_t(mi.Float)


_M32 = 0xFFFFFFFF

#: (review213) the bit count N (and the headroom m) enter the kernels as opaque values: the scale 2^N, its
#: inverse, the buffer's 1 and top 2^(N+m), the shifts by N and 2N and their rounding constants 2^(s-1), the
#: termination limit. So every N of a sweep (and of the tests) shares one kernel per compositing, rounding and
#: colour/no colour: N = 1 to 32 back to front, 1 to 31 front to back (N = 32 shifts the colour's 3N-bit product
#: by 64, a branch of its own). The bits are the same: the same operations on the same values, only read from
#: memory (tests/test_review213.py, N = 1 to 16 on hard inputs). False: literals, one kernel per N (the code before).
OPAQUE_BITS = True


def _const(T, value):
    """``value`` as a T: opaque under :data:`OPAQUE_BITS` (one kernel for every value), else a literal."""
    return dr.opaque(T, value) if OPAQUE_BITS else T(value)

#: the most integer bits a colour buffer gets above 1 (values up to 2^24): products stay below 2^120, codes
#: below 2^56 (exact in float64)
MAX_HEADROOM = 24


def headroom_for(bound: float) -> int:
    """The integer bits a colour buffer needs to hold colours up to ``bound`` unclipped: 0 for bound <= 1,
    else ceil(log2 bound), at most :data:`MAX_HEADROOM` (an infinite or NaN bound gets that). Exact, from the
    binary exponent: ``np.log2`` of a bound one float64 ulp above 2^k (k >= 4) rounded to k, one bit short."""
    if not np.isfinite(bound) and not bound < 0.0:  # NaN too (it got 0 bits, though documented as this)
        return MAX_HEADROOM
    if not bound > 1.0:
        return 0
    mant, exp = math.frexp(float(bound))  # bound = mant 2^exp, 0.5 <= mant < 1
    return min(exp - 1 if mant == 0.5 else exp, MAX_HEADROOM)


def mul128(a, b):
    """Full 64 x 64 -> 128-bit product of UInt64 arrays, as (hi, lo)."""
    a0, a1 = a & _M32, a >> 32
    b0, b1 = b & _M32, b >> 32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> 32) + (p01 & _M32) + (p10 & _M32)
    lo = (p00 & _M32) | (mid << 32)
    hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32)
    return hi, lo


def add128(h, l, h2, l2):
    lo = l + l2
    carry = dr.select(lo < l, 1, 0)
    return h + h2 + _u64()(carry), lo


def shift_round(h, l, s: int, rounding: str):
    """(h, l) / 2^s rounded (``nearest``: half up; ``truncate``), as UInt64; 1 <= s <= 64."""
    U = _u64()
    if rounding == "nearest":
        h, l = add128(h, l, U(0), _const(U, 1 << (s - 1)))
    if s == 64:
        return h
    if OPAQUE_BITS:
        return (h << _const(U, 64 - s)) | (l >> _const(U, s))
    return (h << (64 - s)) | (l >> s)


def quantize(x, bits: int, rounding: str, top: float = 1.0):
    """Float32 or float64 x in [0, top] -> UInt64 code ``Q_N(x)`` (clamped to [0, top 2^bits]), exactly.

    ``nearest`` rounds half up. See the module docstring for why it is exact (``top`` is a power of two
    up to 2^MAX_HEADROOM: the scaling stays exact, the codes below 2^63).
    """
    F = _f64()
    y = dr.clip(F(x), 0.0, _const(F, float(top))) * _const(F, float(2**bits))
    k = dr.floor(y)
    if rounding == "nearest":
        k = dr.select(y - k >= 0.5, k + 1.0, k)
    return _u64()(k)


def to_float(k, bits: int):
    F = _f64()
    return mi.Float(F(k) * _const(F, 1.0 / float(2**bits)))


def ftb_step(iC, iA, ic, ia, bits: int, rounding: str, headroom: int = 0):
    """One front-to-back step on integers; iC, ic are lists of 3 UInt64; the colours saturate at
    2^headroom (codes up to 2^(bits + headroom)), the opacity at 1."""
    U = _u64()
    one = _const(U, 1 << bits)
    top = _const(U, 1 << (bits + headroom))
    y = one - iA  # 1 - A, exact
    out = []
    for cC, cc in zip(iC, ic, strict=True):
        ph, pl = mul128(cc, ia)  # c alpha: 2N bits
        h1, l1 = mul128(pl, y)  # (c alpha)(1 - A): up to 3N bits
        h = h1 + ph * y  # below 2^(3 bits + headroom) <= 2^120
        out.append(dr.minimum(cC + shift_round(h, l1, 2 * bits, rounding), top))
    ah, al = mul128(ia, y)
    iA = dr.minimum(iA + shift_round(ah, al, bits, rounding), one)
    return out, iA


def btf_step(iC, ic, ia, bits: int, rounding: str, headroom: int = 0):
    """One back-to-front step on integers: C (1 - alpha) + c alpha (colours saturating at 2^headroom)."""
    U = _u64()
    one = _const(U, 1 << bits)
    top = _const(U, 1 << (bits + headroom))
    keep = one - ia
    out = []
    for cC, cc in zip(iC, ic, strict=True):
        h1, l1 = mul128(cC, keep)
        h2, l2 = mul128(cc, ia)
        h, l = add128(h1, l1, h2, l2)
        out.append(dr.minimum(shift_round(h, l, bits, rounding), top))
    return out


# --------------------------------------------------------------------------
# strategies (see rcq.optics.composite for the protocol)


def _opacity_code(tau, alpha, bits: int, rounding: str):
    """The N-bit code of the sample's opacity: of alpha when given, else of 1 - exp(-tau) in float64."""
    if alpha is None:
        alpha = one_minus_exp_f64(dr.minimum(tau, TAU_MAX))
    return quantize(alpha, bits, rounding)


@dataclass
class FixedFTBState:
    """Loop state of fixed-point front to back: the buffer's integers."""

    C0: object
    C1: object
    C2: object
    A: object


@dataclass
class FixedBTFState:
    """Loop state of fixed-point back to front: the colour buffer's integers."""

    C0: object
    C1: object
    C2: object


class FixedFrontToBack:
    """``headroom`` m: the colour buffer holds [0, 2^m] with N fractional bits (codes up to 2^(N+m)), so
    that shaded colours above 1 keep their hue and brightness; the opacity buffer holds [0, 1]."""

    reverse = False
    uses_alpha = True

    def __init__(self, bits: int, rounding: str, termination: float, with_color: bool, headroom: int = 0):
        self.bits, self.rounding, self.with_color = bits, rounding, with_color
        self.headroom = headroom
        self.stop = termination > 0
        # stop once A >= 1 - termination (A in units of 2^-bits)
        self.limit = int(np.ceil((1.0 - termination) * 2**bits)) if self.stop else 0

    def init(self, n, background=None):
        z = lambda: dr.zeros(_u64(), n)  # noqa: E731
        return FixedFTBState(z(), z(), z(), z())

    def step(self, state, tau, color, alpha=None):
        ia = _opacity_code(tau, alpha, self.bits, self.rounding)
        if color is None:
            ic = [_u64()(0)] * 3
        else:
            top = float(2**self.headroom)
            ic = [quantize(color[j], self.bits, self.rounding, top) for j in range(3)]
        C, A = ftb_step([state.C0, state.C1, state.C2], state.A, ic, ia, self.bits, self.rounding, self.headroom)
        return FixedFTBState(C[0], C[1], C[2], A)

    def alive(self, state):
        if not self.stop:
            return None
        return state.A < _const(_u64(), self.limit)

    def buffer(self, state):
        """The exact buffer: ``([C0, C1, C2], A)``, UInt64 integers k (value k / 2^bits)."""
        return [state.C0, state.C1, state.C2], state.A

    def finish(self, state):
        b = self.bits
        C = mi.Color3f(to_float(state.C0, b), to_float(state.C1, b), to_float(state.C2, b))
        return (C if self.with_color else None), 1.0 - to_float(state.A, b)

    def opacity(self, state):
        """The buffer's A itself (``1 - T`` in float32 would round it: 3 % off at A = 8e-7)."""
        return to_float(state.A, self.bits)


class FixedBackToFront:
    """``headroom``: as :class:`FixedFrontToBack`'s (the background starts the buffer, clipped to 2^m)."""

    reverse = True
    uses_alpha = True

    def __init__(self, bits: int, rounding: str, with_color: bool, headroom: int = 0):
        self.bits, self.rounding, self.with_color = bits, rounding, with_color
        self.headroom = headroom

    def init(self, n, background=None):
        U = _u64()
        if background is None:
            return FixedBTFState(dr.zeros(U, n), dr.zeros(U, n), dr.zeros(U, n))
        bg = background if isinstance(background, (tuple, list)) else mi.Color3f(background)
        top = float(2**self.headroom)
        q = [quantize(bg[j], self.bits, self.rounding, top) + dr.zeros(U, n) for j in range(3)]
        return FixedBTFState(*q)

    def step(self, state, tau, color, alpha=None):
        ia = _opacity_code(tau, alpha, self.bits, self.rounding)
        top = float(2**self.headroom)
        ic = [_u64()(0)] * 3 if color is None else [quantize(color[j], self.bits, self.rounding, top)
                                                    for j in range(3)]
        C = btf_step([state.C0, state.C1, state.C2], ic, ia, self.bits, self.rounding, self.headroom)
        return FixedBTFState(*C)

    def alive(self, state):
        return None

    def buffer(self, state):
        """The exact buffer: ``([C0, C1, C2], None)``, UInt64 integers k (value k / 2^bits)."""
        return [state.C0, state.C1, state.C2], None

    def finish(self, state):
        b = self.bits
        return mi.Color3f(to_float(state.C0, b), to_float(state.C1, b), to_float(state.C2, b)), None

    def opacity(self, state):
        return None
