r"""Front-to-back compositing in float32 that survives fog.

The report's front-to-back loop (section 3.2) is

.. math::

    C \leftarrow C + c_k\,\alpha_k\,(1-A), \qquad A \leftarrow A + \alpha_k\,(1-A).

Kept literally in float32 it fails in thin fog: with :math:`\alpha_k =
10^{-9}`, :math:`1-\alpha_k` rounds to 1, and a million samples leave the
transmittance :math:`T = 1-A` at exactly 1 instead of :math:`0.9990005`.

Formulation used here: the state is the optical depth :math:`\tau =
\sum_k -\ln(1-\alpha_k)` and the colour :math:`C`, both summed with Kahan's
compensated summation (error bounded by :math:`2\varepsilon\sum|x_k|`
instead of :math:`n\varepsilon\sum|x_k|`), and :math:`T = e^{-\tau}` is
formed from the sum at every step. Each sample adds

.. math::

    C \mathrel{+}= T\,\alpha_k\,c_k, \qquad \tau \mathrel{+}= \tau_k,

with :math:`\alpha_k = 1 - e^{-\tau_k}` from :func:`~rcq.optics.opacity.one_minus_exp`.
This is the same analytic sum as the report's loop. Dr.Jit's LLVM backend
does not reassociate floating-point arithmetic, so the compensation is kept
(a test checks the fog case).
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


# --------------------------------------------------------------------------
# float64 twin


def front_to_back_ref(colors, alphas, background=None):
    """float64 front-to-back compositing of whole sample sequences.

    Args:
        colors: (rays, samples, 3) or None for absorption only.
        alphas: (rays, samples) opacities of the samples (already corrected
            for the step).
        background: (rays, 3) or (3,) radiance behind the volume, or None.

    Returns:
        ``(C (rays, 3), T (rays,))``: the composited colour including the
        attenuated background, and the remaining transmittance.
    """
    alphas = np.asarray(alphas, dtype=np.float64)
    rays, n = alphas.shape
    C = np.zeros((rays, 3))
    T = np.ones(rays)
    for k in range(n):
        if colors is not None:
            C += (T * alphas[:, k])[:, None] * np.asarray(colors, dtype=np.float64)[:, k]
        T = T * (1.0 - alphas[:, k])
    if background is not None:
        C += T[:, None] * np.broadcast_to(np.asarray(background, dtype=np.float64), (rays, 3))
    return C, T
