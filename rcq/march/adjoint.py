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

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from rcq.errors import OptionError
from rcq.optics.composite.floating import FloatFrontToBack
from rcq.optics.opacity import TAU_MAX, one_minus_exp
from rcq.volume.lookup import corner_weights


@dataclass
class CellState:
    """The replay's loop state by cells: the compositing state, the cell the ray is in (its base index in
    the padded grid, ``NO_CELL`` before the first) and the gradient gathered for its 8 corners."""

    inner: object
    base: mi.UInt32
    g: tuple


NO_CELL = 0xFFFFFFFF


class _CellCompositor:
    """The compositor seen through :class:`CellState` (the loop's ``alive`` reads the compositing state)."""

    def __init__(self, comp):
        self.comp, self.reverse, self.uses_alpha = comp, comp.reverse, comp.uses_alpha

    def alive(self, state):
        return self.comp.alive(state.inner)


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
        #: physical absorption by cells: the padded grid's gradient (``mi.Float``), else None (see
        #: :meth:`by_cells`)
        self.cells = None
        self._offsets = None
        #: the linear TF's explicit adjoint (:class:`rcq.march.adjoint_tf.TFAdjoint`), else None
        self.tf = None

    def by_cells(self, lookup) -> "Replay":
        r"""Physical mode without scattering, the grid's data the only parameter: the explicit adjoint.

        :math:`\tau_i = \max(v_i, 0)\,s\,\ell` with the trilinear value
        :math:`v_i = \sum_k w_{ik} d_k`, so :math:`\partial\mathcal{L}/\partial d_k
        = \sum_i w_\tau(i)\,s\,\ell\,[v_i > 0]\,w_{ik}`. A ray's consecutive
        samples share a cell (f per voxel): the replay sums the eight corners'
        shares in registers while the cell stays the same and scatter-adds them
        when it changes (and at the end), instead of eight scatter-adds per
        sample through Dr.Jit's AD. The sum is the same, in another order.
        ``lookup``: the grid's detached :class:`~rcq.volume.lookup.DataLookup`;
        :attr:`cells` receives the padded grid's gradient (its padding maps back
        to the border voxels through the attached lookup's gather)."""
        self.cells = dr.zeros(mi.Float, dr.width(lookup.array))
        self._offsets = lookup.corner_offsets()
        return self

    # -- the loop state's wrapping (by cells only) ------------------------------
    def wrap(self, acc):
        if self.tf is not None:
            return self.tf.wrap(acc)
        if self.cells is None:
            return acc
        n = dr.width(acc.tau)
        return CellState(acc, dr.full(mi.UInt32, NO_CELL, n), tuple(dr.zeros(mi.Float, n) for _ in range(8)))

    def unwrap(self, state):
        if self.tf is not None:
            return self.tf.unwrap(state)
        if self.cells is None:
            return state
        self._flush(state.base, state.g, state.base != NO_CELL)
        return state.inner

    def compositor(self, comp):
        if self.tf is not None:
            return self.tf.compositor(comp)
        return comp if self.cells is None else _CellCompositor(comp)

    #: how the cells' scatter-adds run (Dr.Jit's choice: a copy per thread on the CPU, atomics on the GPU)
    reduce_mode = dr.ReduceMode.Auto

    def _flush(self, base, g, active):
        for off, gk in zip(self._offsets, g, strict=True):
            dr.scatter_reduce(dr.ReduceOp.Add, self.cells, gk, base + off, active & (gk != 0.0),
                              mode=self.reduce_mode)

    def stepper(self, comp):
        """``step(acc, tau, color, after=None) -> acc``: the compositing step, and the segment's
        back-propagation.

        ``tau`` and ``color`` are attached to the parameters (computed under
        ``dr.resume_grad``); the state stays detached. ``after(w_c)``, if
        given, back-propagates ``w_c . color`` where ``color`` was computed
        detached (the single-scattering source, whose shadow march is a loop).
        """
        if self.tf is not None:
            comp = comp.comp if hasattr(comp, "comp") else comp
            if not isinstance(comp, FloatFrontToBack):
                raise OptionError("gradients need compositing='front_to_back' with accumulation_bits=0")
            return self.tf.stepper(self, comp)
        if not isinstance(comp, (FloatFrontToBack, _CellCompositor)):
            raise OptionError("gradients need compositing='front_to_back' with accumulation_bits=0")
        dC, dT, C_N, C_N_err, T_N = self.dC, self.dT, self.C, self.C_err, self.T
        drop_rest = self.drop_rest
        if self.cells is not None:
            inner, flush = comp.comp, self._flush

            def step_cells(state, tau, color, cell):
                base, w, dtau_dv = cell
                new = inner.step(state.inner, tau, None)
                gv = (-dT * T_N) * dtau_dv  # dL/dv: physical mode without colour, dL/dtau = -dT T_N
                same = base == state.base
                flush(state.base, state.g, ~same & (state.base != NO_CELL))
                g = tuple(dr.select(same, gk, 0.0) + gv * wk for gk, wk in zip(state.g, corner_weights(w),
                                                                            strict=True))
                return CellState(new, base, g)

            return step_cells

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
