"""Compositing strategies for the ray march and for :func:`rcq.composite`.

Each strategy is a plain object (not loop state) with:

* ``reverse``: whether samples come back to front;
* ``init(n, background)``: the loop state (a Dr.Jit PyTree) for n rays;
* ``step(state, tau, color)``: add a sample of optical depth ``tau`` (and
  colour, None for absorption only);
* ``alive(state)``: the early-termination mask, or None if it never stops;
* ``finish(state)``: ``(C, T)``; ``C`` includes the background for the back-
  to-front strategies (it starts the buffer), ``T`` is None there.

Float front to back is :mod:`rcq.optics.composite` (Kahan-compensated
optical depth). Float back to front keeps ``C += alpha (c - C)`` with Kahan
compensation, which is ``C (1 - alpha) + c alpha`` without forming
``1 - alpha`` (so fog survives there too). Fixed point is
:mod:`rcq.optics.fixedpoint`.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics import fixedpoint as fx
from rcq.optics.composite import FrontToBack, ftb_step, kahan_add
from rcq.optics.opacity import one_minus_exp

COMPOSITINGS = ("front_to_back", "back_to_front")


class FloatFrontToBack:
    reverse = False

    def __init__(self, termination: float, with_color: bool):
        self.with_color = with_color
        self.stop = termination > 0
        self.tau_stop = float(-np.log(termination)) if self.stop else 0.0

    def init(self, n, background=None):
        return FrontToBack.zeros(n, self.with_color)

    def step(self, state, tau, color):
        return ftb_step(state, tau, color)

    def alive(self, state):
        return state.tau < dr.opaque(mi.Float, self.tau_stop) if self.stop else None

    def finish(self, state):
        return state.C, state.transmittance()


@dataclass
class _BTF:
    C: mi.Color3f
    C_err: mi.Color3f


class FloatBackToFront:
    reverse = True

    def __init__(self, with_color: bool):
        self.with_color = with_color

    def init(self, n, background=None):
        C = dr.zeros(mi.Color3f, n) if background is None else mi.Color3f(background)
        return _BTF(C, dr.zeros(mi.Color3f, n))

    def step(self, state, tau, color):
        alpha = one_minus_exp(dr.minimum(tau, 1e6))
        target = color if color is not None else mi.Color3f(0.0)
        C, err = kahan_add(state.C, state.C_err, alpha * (target - state.C))
        return _BTF(C, err)

    def alive(self, state):
        return None

    def finish(self, state):
        return state.C, None


@dataclass
class _FixedFTB:
    C0: object
    C1: object
    C2: object
    A: object


@dataclass
class _FixedBTF:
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
        U = dr.uint64_array_t(mi.Float)
        z = lambda: dr.zeros(U, n)  # noqa: E731
        return _FixedFTB(z(), z(), z(), z())

    def step(self, state, tau, color):
        ia = fx.quantize(one_minus_exp(dr.minimum(tau, 1e6)), self.bits, self.rounding)
        U = dr.uint64_array_t(mi.Float)
        if color is None:
            ic = [U(0)] * 3
        else:
            ic = [fx.quantize(color[j], self.bits, self.rounding) for j in range(3)]
        C, A = fx.ftb_step([state.C0, state.C1, state.C2], state.A, ic, ia, self.bits, self.rounding)
        return _FixedFTB(C[0], C[1], C[2], A)

    def alive(self, state):
        if not self.stop:
            return None
        return state.A < dr.uint64_array_t(mi.Float)(self.limit)

    def finish(self, state):
        b = self.bits
        C = mi.Color3f(fx.to_float(state.C0, b), fx.to_float(state.C1, b), fx.to_float(state.C2, b))
        return (C if self.with_color else None), 1.0 - fx.to_float(state.A, b)


class FixedBackToFront:
    reverse = True

    def __init__(self, bits: int, rounding: str, with_color: bool):
        self.bits, self.rounding, self.with_color = bits, rounding, with_color

    def init(self, n, background=None):
        U = dr.uint64_array_t(mi.Float)
        if background is None:
            return _FixedBTF(dr.zeros(U, n), dr.zeros(U, n), dr.zeros(U, n))
        bg = mi.Color3f(background)
        q = [fx.quantize(bg[j], self.bits, self.rounding) + dr.zeros(U, n) for j in range(3)]
        return _FixedBTF(*q)

    def step(self, state, tau, color):
        U = dr.uint64_array_t(mi.Float)
        ia = fx.quantize(one_minus_exp(dr.minimum(tau, 1e6)), self.bits, self.rounding)
        ic = [U(0)] * 3 if color is None else [fx.quantize(color[j], self.bits, self.rounding) for j in range(3)]
        C = fx.btf_step([state.C0, state.C1, state.C2], ic, ia, self.bits, self.rounding)
        return _FixedBTF(*C)

    def alive(self, state):
        return None

    def finish(self, state):
        b = self.bits
        return mi.Color3f(fx.to_float(state.C0, b), fx.to_float(state.C1, b), fx.to_float(state.C2, b)), None


def make(compositing: str, accumulation_bits: int, rounding: str, termination: float, with_color: bool):
    if accumulation_bits == 0:
        if compositing == "front_to_back":
            return FloatFrontToBack(termination, with_color)
        return FloatBackToFront(with_color)
    if compositing == "front_to_back":
        return FixedFrontToBack(accumulation_bits, rounding, termination, with_color)
    return FixedBackToFront(accumulation_bits, rounding, with_color)
