r"""Float32 compositing in either order, kept accurate in thin fog.

The report's loops (sections 3.1, 3.2) are

.. math::

    \text{front to back:}\quad C \leftarrow C + c_k\,\alpha_k\,(1-A),\quad
    A \leftarrow A + \alpha_k\,(1-A); \qquad
    \text{back to front:}\quad C \leftarrow C\,(1-\alpha_k) + c_k\,\alpha_k.

Kept literally in float32 they fail in thin fog: with :math:`\alpha_k =
10^{-9}`, :math:`1-\alpha_k` rounds to 1, and a million samples leave the
transmittance :math:`T = 1-A` at exactly 1 instead of :math:`0.9990005`.

**Front to back** keeps the optical depth :math:`\tau = \sum_k
-\ln(1-\alpha_k)` and the colour :math:`C`, both summed with Kahan's
compensated summation (error bounded by :math:`2\varepsilon\sum|x_k|`
instead of :math:`n\varepsilon\sum|x_k|`), and forms :math:`T = e^{-\tau}`
from the sum at every step. Each sample adds

.. math::

    C \mathrel{+}= T\,\alpha_k\,c_k, \qquad \tau \mathrel{+}= \tau_k,

with :math:`\alpha_k = 1 - e^{-\tau_k}` from
:func:`~rcq.optics.opacity.one_minus_exp`: the same analytic sum as the
report's loop.

**Back to front** keeps :math:`C \mathrel{+}= \alpha_k (c_k - C)`, Kahan
compensated, which is :math:`C (1 - \alpha_k) + c_k \alpha_k` without
forming :math:`1 - \alpha_k`.

Dr.Jit's LLVM backend does not reassociate floating-point arithmetic, so the
compensation is kept (a test checks the fog case).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.opacity import TAU_MAX, one_minus_exp


def kahan_add(s, err, x):
    """Compensated ``s + x``; returns the new ``(s, err)``.

    Adding exactly 0 changes nothing. (Plain Kahan would fold the pending
    compensation into the sum there, moving it by up to an ulp, so a march
    that skips empty space would not be bit for bit the one that samples it.)
    """
    y = x - err
    t = s + y
    zero = x == 0.0
    return dr.select(zero, s, t), dr.select(zero, err, (t - s) - y)


@dataclass
class FrontToBack:
    """Loop state of float front-to-back compositing (a Dr.Jit PyTree)."""

    tau: mi.Float
    tau_err: mi.Float
    C: mi.Color3f | None = None
    C_err: mi.Color3f | None = None

    @staticmethod
    def zeros(n: int, with_color: bool) -> "FrontToBack":
        z = lambda t: dr.zeros(t, n)  # noqa: E731
        if with_color:
            return FrontToBack(z(mi.Float), z(mi.Float), z(mi.Color3f), z(mi.Color3f))
        return FrontToBack(z(mi.Float), z(mi.Float))

    def transmittance(self):
        return dr.exp(-self.tau)


def ftb_step(state: FrontToBack, tau_k, color_k=None) -> FrontToBack:
    """Add one sample of optical depth ``tau_k`` (and colour) behind ``state``.

    ``color_k`` is None for absorption only: then no colour work is traced.
    """
    tau_k = dr.minimum(tau_k, TAU_MAX)
    if color_k is not None:
        weight = state.transmittance() * one_minus_exp(tau_k)
        C, C_err = kahan_add(state.C, state.C_err, weight * color_k)
    else:
        C, C_err = state.C, state.C_err
    tau, tau_err = kahan_add(state.tau, state.tau_err, tau_k)
    return FrontToBack(tau, tau_err, C, C_err)


@dataclass
class BackToFront:
    """Loop state of float back-to-front compositing (a Dr.Jit PyTree)."""

    C: mi.Color3f
    C_err: mi.Color3f


def btf_step(state: BackToFront, tau_k, color_k=None) -> BackToFront:
    """Put one sample of optical depth ``tau_k`` (and colour) in front of ``state``."""
    alpha = one_minus_exp(dr.minimum(tau_k, TAU_MAX))
    target = color_k if color_k is not None else mi.Color3f(0.0)
    C, err = kahan_add(state.C, state.C_err, alpha * (target - state.C))
    return BackToFront(C, err)


# --------------------------------------------------------------------------
# strategies (see rcq.optics.composite for the protocol)


class FloatFrontToBack:
    reverse = False
    uses_alpha = False

    def __init__(self, termination: float, with_color: bool):
        self.with_color = with_color
        self.stop = termination > 0
        self.tau_stop = float(-np.log(termination)) if self.stop else 0.0

    def init(self, n, background=None):
        return FrontToBack.zeros(n, self.with_color)

    def step(self, state, tau, color, alpha=None):
        return ftb_step(state, tau, color)

    def alive(self, state):
        return state.tau < dr.opaque(mi.Float, self.tau_stop) if self.stop else None

    def finish(self, state):
        return state.C, state.transmittance()

    def opacity(self, state):
        """A = 1 - T from the compensated optical depth, ``one_minus_exp(tau)``: thin fog keeps its relative
        precision (the float32 ``1 - T`` of A = 8e-7 was 3 % off)."""
        return one_minus_exp(state.tau - state.tau_err)


class FloatBackToFront:
    reverse = True
    uses_alpha = False

    def __init__(self, with_color: bool):
        self.with_color = with_color

    def init(self, n, background=None):
        C = dr.zeros(mi.Color3f, n) if background is None else mi.Color3f(background)
        return BackToFront(C, dr.zeros(mi.Color3f, n))

    def step(self, state, tau, color, alpha=None):
        return btf_step(state, tau, color)

    def alive(self, state):
        return None

    def finish(self, state):
        return state.C, None

    def opacity(self, state):
        return None
