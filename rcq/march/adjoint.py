r"""The adjoint replay of a front-to-back march: reverse-mode gradients in memory that does not grow with the steps.

A ray's radiance is :math:`L = S(C) + T_N L_{env}` with (front to back,
segments :math:`i = 0 \dots N-1`, :mod:`rcq.optics.composite.floating`)

.. math::

    C = \sum_i T_i\,a_i\,c_i,\qquad T_i = e^{-\sum_{j<i}\tau_j},\qquad
    a_i = 1 - e^{-\tau_i},\qquad T_N = e^{-\sum_j \tau_j}.

Each :math:`\tau_i` enters its own :math:`a_i` and every later :math:`T_k`
(:math:`\partial T_k/\partial\tau_i = -T_k` for :math:`k > i`), each
:math:`c_i` only its own term. With the adjoint radiance :math:`\delta C`
(:math:`\partial\mathcal{L}/\partial C`, colour) and :math:`\delta T`
(:math:`\partial\mathcal{L}/\partial T_N = \delta L\cdot L_{env} - \delta A`
with the opacity AOV :math:`A = 1 - T_N`):

.. math::

    \frac{\partial\mathcal{L}}{\partial c_i} = \delta C\,T_i a_i, \qquad
    \frac{\partial\mathcal{L}}{\partial\tau_i}
      = \delta C\cdot\Bigl(T_i e^{-\tau_i} c_i - \sum_{k>i} T_k a_k c_k\Bigr) - \delta T\,T_N
      = \delta C\cdot\bigl(T_{i+1}\,c_i - R_i\bigr) - \delta T\,T_N,

where :math:`R_i = C - C_{\le i}` is the colour still to come behind
segment i. The replay walks the same segments front to back a second time
(the same loop body, :func:`rcq.march.march._march_interval` with
``replay``), keeping only the compositing state (:math:`\tau`, C and their
Kahan compensations: the primal's loop state, nothing per step). At each
segment it recomputes :math:`\tau_i` and :math:`c_i` with the parameters
attached and back-propagates the surrogate
:math:`w_\tau\,\tau_i + w_c\cdot c_i` with the detached weights above
(``dr.backward_from`` inside the recorded loop, as Mitsuba's
``prbvolpath`` does): one scatter-add per parameter read, no tape.

**Stability, in** :math:`\tau` **not** :math:`\alpha`. Nothing is divided:
DiffDVR's inversion of the compositing divides by :math:`1 - \alpha_i`,
which is :math:`10^{-7}` on a near-opaque segment and amplifies float32
rounding by :math:`10^{7}`. Here the weights are products of quantities the
primal march computes anyway (:math:`T_i`, :math:`T_{i+1}`, :math:`a_i`,
bounded by 1), and the one subtraction, :math:`R_i`, is taken between the
compensated sums :math:`(C - e_C) - (C_{\le i} - e_{\le i})`. The replay
repeats the primal's arithmetic operation for operation (same kernel code,
same inputs), so its partial sums are the primal's bit for bit: at the last
segment :math:`R = 0` exactly, and before it the difference of two float32
numbers within a factor 2 of each other is exact (Sterbenz), leaving the
error of the compensated sums themselves, about :math:`2\varepsilon R_i +
O(\varepsilon^2 C)` (:math:`\varepsilon = 2^{-24}`), relative to the tail, not
to the whole of C. On a ray with T down to :math:`10^{-30}` every weight is
either a product of small numbers (no cancellation) or this tail; on a
fog-thin ray (:math:`\tau_i \approx 10^{-9}`) :math:`a_i` comes from the
series of :func:`~rcq.optics.opacity.one_minus_exp` and :math:`T` from the
compensated sum, both accurate to float32 rounding
(``tests/test_gradients.py`` checks both).

Optical depths are clamped at :data:`~rcq.optics.opacity.TAU_MAX` as the
compositing clamps them (the derivative is 0 beyond). Early termination stops
both passes at the same segment (the same bits): the gradient is that of the
terminated image, which is piecewise smooth in the parameters (the cut moves
in whole segments, a set of measure zero); see the README's "Gradients".
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from rcq.errors import OptionError
from rcq.optics.composite.floating import FloatFrontToBack
from rcq.optics.opacity import TAU_MAX, one_minus_exp


class Replay:
    """The primal's results and the adjoint radiance of a wavefront of rays (host-side, not loop state).

    ``dC`` (``mi.Color3f`` or None): the adjoint of the composited colour;
    ``dT`` (``mi.Float``): of the final transmittance; ``C``, ``C_err``: the
    primal's final compensated colour (None without colour); ``T``: its final
    transmittance.
    """

    def __init__(self, dC, dT, C, C_err, T, drop_rest: bool = False):
        self.dC, self.dT, self.C, self.C_err, self.T = dC, dT, C, C_err, T
        #: tests only: drop the colour to come (R_i), to show the tests see it
        self.drop_rest = drop_rest

    def stepper(self, comp):
        """``step(acc, tau, color, after=None) -> acc``: the compositing step, and the segment's
        back-propagation.

        ``tau`` and ``color`` are attached to the parameters (computed under
        ``dr.resume_grad``); the state stays detached. ``after(w_c)``, if
        given, back-propagates ``w_c . color`` where ``color`` was computed
        detached (the single-scattering source, whose shadow march is a loop).
        """
        if not isinstance(comp, FloatFrontToBack):
            raise OptionError("gradients need compositing='front_to_back' with accumulation_bits=0")
        dC, dT, C_N, C_N_err, T_N = self.dC, self.dT, self.C, self.C_err, self.T
        drop_rest = self.drop_rest

        def step(acc, tau, color, after=None):
            tau_d = dr.detach(tau)
            color_d = None if color is None else dr.detach(color)
            new = comp.step(acc, tau_d, color_d)
            with dr.resume_grad():
                w_tau = -dT * T_N
                w_c = None
                if color is not None and dC is not None:
                    rest = mi.Color3f(0.0) if drop_rest else (C_N - new.C) - (C_N_err - new.C_err)
                    w_tau = w_tau + dr.sum(dC * (new.transmittance() * color_d - rest))
                    w_c = dC * (acc.transmittance() * one_minus_exp(dr.minimum(tau_d, TAU_MAX)))
                surrogate = w_tau * dr.minimum(tau, TAU_MAX)
                if w_c is not None:
                    surrogate = surrogate + dr.sum(w_c * color)
                if dr.grad_enabled(surrogate):
                    dr.backward_from(surrogate)
            if after is not None and w_c is not None:  # the colour's own dependence (single scattering)
                after(dr.detach(w_c))
            return new

        return step
