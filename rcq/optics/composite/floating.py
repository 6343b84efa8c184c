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

    C \mathrel{+}= w_k\,c_k, \qquad \tau \mathrel{+}= \tau_k, \qquad
    w_k = T_k\,\alpha_k = T_k\,(1 - e^{-\tau_k}) = T_k - T_{k+1},

the same analytic sum as the report's loop. The weight is formed with one
exponential per sample: :math:`T_{k+1} = e^{-\tau}` of the new sum is
carried in the state (the next sample's :math:`T_k`), and

* :math:`\tau_k \ge 1/16`: :math:`w_k = T_k - T_{k+1}`. Each of the two
  is :math:`e^{-\tau}` of a compensated sum, off by about
  :math:`\delta = (1 + \tau)\,\varepsilon` relatively; their difference
  is exact where :math:`\tau_k \le \ln 2` (Sterbenz), so :math:`w_k` is
  off by :math:`\le 2\delta T_k`, relatively :math:`2\delta/\alpha_k
  \le 34\,\delta` (:math:`\alpha_k \ge 1 - e^{-1/16} = 0.0606`). In
  a sum the errors telescope: :math:`\sum_k c_k (T_k - T_{k+1})` moves by
  at most :math:`\delta` times the colour's variation along the ray, not
  by the sum of the per-sample errors.
* :math:`\tau_k < 1/16`: :math:`w_k = T_k` times
  :func:`~rcq.optics.opacity.one_minus_exp`'s series of :math:`\tau_k`
  (there :math:`T_k - T_{k+1}` would cancel: in fog, :math:`\tau_k =
  10^{-9}` leaves :math:`T_{k+1} = T_k`).

(Before, each sample also evaluated :math:`1 - e^{-\tau_k}` with its own
exponential: BENCHMARKS.md, review75.)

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

from rcq.optics import clamp
from rcq.optics.clamp import min_of
from rcq.optics.opacity import EXPM1_SWITCH, TAU_MAX, exp_nonpositive, one_minus_exp, one_minus_exp_series


def kahan_add(s, err, x, zero=None):
    """Compensated ``s + x``; returns the new ``(s, err)``.

    Adding exactly 0 changes nothing. (Plain Kahan would fold the pending
    compensation into the sum there, moving it by up to an ulp, so a march
    that skips empty space would not be bit for bit the one that samples it.)
    ``zero``: the caller's mask of where x is 0 (front to back shares one,
    ``tau_k == 0``, among its four sums), else ``x == 0``.
    """
    y = x - err
    t = s + y
    kept = s  # (the sum where x is 0)
    if zero is None:
        zero = x == 0.0
    elif clamp.DENSITY_SLOPE_AT_ZERO and dr.grad_enabled(x):
        # (review289) an attached x of value 0 (forward mode's camera march: a density of 0 has its derivative from
        # above, rcq.optics.clamp.density) keeps its derivative: s + (x - detach(x)) is s's value (x - x = +0) and
        # the derivative of s + x; the select alone passed s's and dropped x's. Where x's derivative is 0 (a TF's
        # opacity 0: the clip's bound) it adds none
        kept = s + (x - dr.detach(x))
    if GUARD_NONZERO:  # (the same selects, the mask the other way round)
        some = ~zero
        return dr.select(some, t, kept), dr.select(some, (t - s) - y, err)
    return dr.select(zero, kept, t), dr.select(zero, err, (t - s) - y)


#: (review207) :func:`kahan_add`'s guard selects the new sum where x is not 0 (``select(~zero, t, s)``), the
#: polarity of the loop's own mask (``select(active, new, old)``), so that LLVM folds the two into one masked
#: operation: the same bits, 23 fewer instructions a sample in the throughput loop (419 -> 396). False: the old
#: sum where x is 0 (``select(zero, s, t)``, the code before), which LLVM kept as two blends per sum
GUARD_NONZERO = True

#: (review207) the transmittance :math:`e^{-\tau}` by :func:`rcq.optics.opacity.exp_nonpositive`: ``dr.exp``'s bits
#: for :math:`\tau \ge 0` without its overflow case; False: ``dr.exp`` (the code before)
EXP_NONPOSITIVE = True


#: (review247, test-only: the exact compositing's pieces measured, BENCHMARKS.md "review247") front to back's
#: optical depth summed with Kahan's compensation (:func:`kahan_add`). False: ``tau + tau_k`` (no compensation; its
#: error is the pieces' benchmark's to measure, never a user's render)
COMPENSATED_DEPTH = True
#: (review247, test-only) front to back's colour summed with Kahan's compensation. False: ``C + w_k c_k``
COMPENSATED_COLOR = True
#: (review247, test-only) the weight of a thin sample (:math:`\tau_k < 1/16`) by the series of
#: :math:`1 - e^{-\tau_k}` (:func:`ftb_weight`). False: :math:`T_k - T_{k+1}` for every sample (it cancels in fog)
WEIGHT_SERIES = True


@dataclass
class FrontToBack:
    """Loop state of float front-to-back compositing (a Dr.Jit PyTree).

    ``T`` (with colour): :math:`e^{-\\tau}` of the sum ``tau``, formed once per step (see the module
    docstring); None for absorption only, where it is formed at the end."""

    tau: mi.Float
    tau_err: mi.Float
    C: mi.Color3f | None = None
    C_err: mi.Color3f | None = None
    T: mi.Float | None = None

    @staticmethod
    def zeros(n: int, with_color: bool) -> "FrontToBack":
        z = lambda t: dr.zeros(t, n)  # noqa: E731
        if with_color:
            # T = e^0 = 1, as dr.exp(-tau) gives it for tau = 0 (a sum that stays 0 keeps T's bits)
            return FrontToBack(z(mi.Float), z(mi.Float), z(mi.Color3f), z(mi.Color3f), dr.full(mi.Float, 1.0, n))
        return FrontToBack(z(mi.Float), z(mi.Float))

    def transmittance(self):
        return dr.exp(-self.tau) if self.T is None else self.T


def ftb_weight(T_k, T_next, tau_k):
    """:math:`w_k = T_k \\alpha_k` of a sample of optical depth ``tau_k`` (clamped at ``TAU_MAX``) between
    the transmittances before and after it: :math:`T_k - T_{k+1}` from :math:`\\tau_k = 1/16` on, else
    :math:`T_k` times the series of :math:`1 - e^{-\\tau_k}` (the module docstring derives both)."""
    if not WEIGHT_SERIES:  # (review247's stripped variant, test-only)
        return T_k - T_next
    return dr.select(tau_k < EXPM1_SWITCH, T_k * one_minus_exp_series(tau_k), T_k - T_next)


def ftb_step(state: FrontToBack, tau_k, color_k=None) -> FrontToBack:
    """Add one sample of optical depth ``tau_k`` (and colour) behind ``state``.

    ``color_k`` is None for absorption only: then no colour work is traced.
    """
    tau_k = min_of(tau_k, TAU_MAX)  # (rcq.optics.clamp: Dr.Jit's bits for non-NaN tau_k)
    empty = tau_k == 0.0
    if COMPENSATED_DEPTH:
        tau, tau_err = kahan_add(state.tau, state.tau_err, tau_k, empty)
    else:  # (review247's stripped variant, test-only: adding 0 leaves the sum's bits)
        tau, tau_err = state.tau + tau_k, state.tau_err
    # an empty sample leaves tau, so T, as they were: dr.exp(-tau) of the same bits
    # (tau >= 0: a sum of depths in [0, TAU_MAX]; exp_nonpositive is dr.exp's bits there)
    T = None if state.T is None else (exp_nonpositive if EXP_NONPOSITIVE else dr.exp)(-tau)
    if color_k is None:  # (several volumes: an absorbing one in a state with colour keeps T up to date)
        return FrontToBack(tau, tau_err, state.C, state.C_err, T)
    if not COMPENSATED_COLOR:  # (review247's stripped variant, test-only)
        return FrontToBack(tau, tau_err, dr.fma(ftb_weight(state.T, T, tau_k), color_k, state.C), state.C_err, T)
    C, C_err = kahan_add(state.C, state.C_err, ftb_weight(state.T, T, tau_k) * color_k, empty)
    return FrontToBack(tau, tau_err, C, C_err, T)


@dataclass
class BackToFront:
    """Loop state of float back-to-front compositing (a Dr.Jit PyTree)."""

    C: mi.Color3f
    C_err: mi.Color3f


def btf_step(state: BackToFront, tau_k, color_k=None) -> BackToFront:
    """Put one sample of optical depth ``tau_k`` (and colour) in front of ``state``."""
    alpha = one_minus_exp(min_of(tau_k, TAU_MAX))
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
