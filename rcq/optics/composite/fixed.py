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
``nearest`` (half up) or ``truncate`` (towards zero). The sample's colour and
opacity enter already rounded to N bits (:func:`quantize`): an opacity below
half an LSB becomes 0, which is the report's fog failure.

The strategies :class:`FixedFrontToBack` and :class:`FixedBackToFront` hold
the buffer as UInt64 integers (loop state) and expose it exactly through
``buffer(state)``. The integer twin is
:func:`rcq.optics.composite.twins.composite_int_ref`.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.opacity import TAU_MAX, one_minus_exp


def _u64():
    return dr.uint64_array_t(mi.Float)


def _f64():
    return dr.float64_array_t(mi.Float)


_M32 = 0xFFFFFFFF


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
        h, l = add128(h, l, U(0), U(1 << (s - 1)))
    if s == 64:
        return h
    return (h << (64 - s)) | (l >> s)


def quantize(x, bits: int, rounding: str):
    """float in [0, 1] -> UInt64 k = x 2^bits rounded (clamped to [0, 2^bits])."""
    F = _f64()
    y = F(dr.clip(x, 0.0, 1.0)) * float(2**bits)
    y = dr.floor(y + 0.5) if rounding == "nearest" else dr.floor(y)  # half up, as the twin
    return _u64()(y)


def to_float(k, bits: int):
    return mi.Float(_f64()(k) * (1.0 / float(2**bits)))


def ftb_step(iC, iA, ic, ia, bits: int, rounding: str):
    """One front-to-back step on integers; iC, ic are lists of 3 UInt64."""
    U = _u64()
    one = U(1 << bits)
    y = one - iA  # 1 - A, exact
    out = []
    for cC, cc in zip(iC, ic, strict=True):
        ph, pl = mul128(cc, ia)  # c alpha: 2N bits
        h1, l1 = mul128(pl, y)  # (c alpha)(1 - A): up to 3N bits
        h = h1 + ph * y
        out.append(dr.minimum(cC + shift_round(h, l1, 2 * bits, rounding), one))
    ah, al = mul128(ia, y)
    iA = dr.minimum(iA + shift_round(ah, al, bits, rounding), one)
    return out, iA


def btf_step(iC, ic, ia, bits: int, rounding: str):
    """One back-to-front step on integers: C (1 - alpha) + c alpha."""
    U = _u64()
    one = U(1 << bits)
    keep = one - ia
    out = []
    for cC, cc in zip(iC, ic, strict=True):
        h1, l1 = mul128(cC, keep)
        h2, l2 = mul128(cc, ia)
        h, l = add128(h1, l1, h2, l2)
        out.append(dr.minimum(shift_round(h, l, bits, rounding), one))
    return out


# --------------------------------------------------------------------------
# strategies (see rcq.optics.composite for the protocol)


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
    reverse = False

    def __init__(self, bits: int, rounding: str, termination: float, with_color: bool):
        self.bits, self.rounding, self.with_color = bits, rounding, with_color
        self.stop = termination > 0
        # stop once A >= 1 - termination (A in units of 2^-bits)
        self.limit = int(np.ceil((1.0 - termination) * 2**bits)) if self.stop else 0

    def init(self, n, background=None):
        z = lambda: dr.zeros(_u64(), n)  # noqa: E731
        return FixedFTBState(z(), z(), z(), z())

    def step(self, state, tau, color):
        ia = quantize(one_minus_exp(dr.minimum(tau, TAU_MAX)), self.bits, self.rounding)
        if color is None:
            ic = [_u64()(0)] * 3
        else:
            ic = [quantize(color[j], self.bits, self.rounding) for j in range(3)]
        C, A = ftb_step([state.C0, state.C1, state.C2], state.A, ic, ia, self.bits, self.rounding)
        return FixedFTBState(C[0], C[1], C[2], A)

    def alive(self, state):
        if not self.stop:
            return None
        return state.A < _u64()(self.limit)

    def buffer(self, state):
        """The exact buffer: ``([C0, C1, C2], A)``, UInt64 integers k (value k / 2^bits)."""
        return [state.C0, state.C1, state.C2], state.A

    def finish(self, state):
        b = self.bits
        C = mi.Color3f(to_float(state.C0, b), to_float(state.C1, b), to_float(state.C2, b))
        return (C if self.with_color else None), 1.0 - to_float(state.A, b)


class FixedBackToFront:
    reverse = True

    def __init__(self, bits: int, rounding: str, with_color: bool):
        self.bits, self.rounding, self.with_color = bits, rounding, with_color

    def init(self, n, background=None):
        U = _u64()
        if background is None:
            return FixedBTFState(dr.zeros(U, n), dr.zeros(U, n), dr.zeros(U, n))
        bg = mi.Color3f(background)
        q = [quantize(bg[j], self.bits, self.rounding) + dr.zeros(U, n) for j in range(3)]
        return FixedBTFState(*q)

    def step(self, state, tau, color):
        ia = quantize(one_minus_exp(dr.minimum(tau, TAU_MAX)), self.bits, self.rounding)
        ic = [_u64()(0)] * 3 if color is None else [quantize(color[j], self.bits, self.rounding) for j in range(3)]
        C = btf_step([state.C0, state.C1, state.C2], ic, ia, self.bits, self.rounding)
        return FixedBTFState(*C)

    def alive(self, state):
        return None

    def buffer(self, state):
        """The exact buffer: ``([C0, C1, C2], None)``, UInt64 integers k (value k / 2^bits)."""
        return [state.C0, state.C1, state.C2], None

    def finish(self, state):
        b = self.bits
        return mi.Color3f(to_float(state.C0, b), to_float(state.C1, b), to_float(state.C2, b)), None
