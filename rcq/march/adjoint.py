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

**Without a primal** (review259, :data:`rcq.renderer.TAU_WALK`). Where the backward pass would march a
primal of its own only to learn C and :math:`T_N` (single scattering under a sky: ``seed_grad``'s rays, whose
environment directions the forward render never drew), the weight is split as

.. math::

    w_\tau = \underbrace{\delta C\cdot\bigl(T_{i+1} c_i + C_{\le i}\bigr)}_{P_i}
        - \underbrace{\bigl(\delta C\cdot C + \delta T\,T_N\bigr)}_{K},

:math:`P_i` known at the segment (:math:`C_{\le i}` the replay's own compensated running sum) and K one number
per ray, known at the replay's end (the replay repeats the primal's arithmetic: its final state is the primal's
bits). The replay (:attr:`Replay.split`) back-propagates :math:`P_i\tau_i + w_c\cdot c_i` (the colours' and the
shadow walks' shares unchanged) and stores K of its state after each segment (:attr:`Replay.final_K`); a second
walk of the camera rays (:attr:`Replay.depths_only`: the gradient plan without colour or source, so no shadow
rays, by cells where the grid's data alone is asked) back-propagates :math:`-K\tau_i`. Early termination
reads the compensated depth alone, and the walk forms each depth with the replay's arithmetic
(:func:`rcq.march.march._segment`'s ``cells == "depths"``), so both stop at the same segment bit for bit;
skipping, jitter (the walk's sampler a clone, advanced past the environment's seed) and pieces are the same
too. Memory: a float per ray, nothing per step.

*Its error.* Today's subtraction :math:`C - C_{\le i}` is taken per segment between compensated sums (error
relative to the tail :math:`R_i`); the split moves it to the voxel's sum, between the replay's terms
:math:`P_i\,\partial\tau_i/\partial\theta` and the walk's :math:`-K\,\partial\tau_i/\partial\theta`, each a
float32 product within :math:`8u` of itself (:math:`u = 2^{-24}`), with :math:`|P_i|, K \le B =
\|\delta C\,c_{max}\|_1 + |\delta T|` (channel by channel :math:`T_{i+1}c_i + C_{\le i} \le c_{max}`). So a
segment's share errs by at most :math:`16u\,B\,|\partial\tau_i/\partial\theta|` in absolute terms, in units of
:math:`u\,K\,\partial\tau`, where today's errs by :math:`O(u)` of :math:`|w_\tau|\,|\partial\tau|`; the voxel's float32
sum of its n terms adds :math:`\gamma_n` of their magnitudes (Higham 4.2) either way, now of terms of size
:math:`B\,\partial\tau` rather than :math:`|w_\tau|\,\partial\tau`. The two agree where :math:`|w_\tau|` is of the
order of K (thin media, fog: unchanged); behind a near-opaque front :math:`|w_\tau| \approx |\delta C\cdot R_i +
\delta T\,T_N|` is tiny and K is not: those voxels' small gradients lose digits (measured: entries 6e-6 of the
largest, 3.2e-5 -> 3.9e-2 relative error; the largest error 1.0e-6 -> 9.3e-6 of max|g|;
``tests/test_review259.py``, which checks both paths against the float64 twin and each other within this bound).
The renderer takes the split only where the primal it saves holds shadow walks (single scattering).

Optical depths are clamped at :data:`~rcq.optics.opacity.TAU_MAX` as the
compositing clamps them (the derivative is 0 beyond). Early termination stops
both passes at the same segment (the same bits): the gradient is that of the
terminated image, which is piecewise smooth in the parameters (the cut moves
in whole segments, a set of measure zero); see the README's "Gradients".
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from types import SimpleNamespace

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError
from rcq.optics import clamp
from rcq.optics.clamp import density_slope
from rcq.optics.composite.floating import FloatFrontToBack, ftb_weight
from rcq.optics.opacity import TAU_MAX
from rcq.volume.lookup import PAD, DataLookup, _trilinear, clamped_cell, corner_weights, trilinear_at
from rcq.volume.packed import CellBricks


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


def segment_weights(replay, acc, new, tau, color):
    r"""``(w_tau, w_c)``: the weights of a segment's optical depth and colour in the adjoint (the module
    docstring), :math:`w_\tau = -\delta T\,T_N + \delta C\cdot(T_{i+1} c_i - R_i)` and :math:`w_c =
    \delta C\,T_i a_i`, from the state before (``acc``) and after (``new``) the segment, detached ``tau``
    and ``color``, and the primal's results on ``replay`` (:class:`Replay`); :math:`R_i` is taken
    between the compensated sums. Written once for the replay through AD and the explicit adjoints
    (:mod:`rcq.march.adjoint_tf`)."""
    dC = replay.dC
    if replay.split:  # (review259) no primal: K = dC . C + dT T_N left to the depths' walk (Replay.split)
        done = mi.Color3f(0.0) if replay.drop_rest else new.C - new.C_err
        return dr.sum(dC * (new.transmittance() * color + done)), colour_weight(replay, acc, new, tau)
    rest = mi.Color3f(0.0) if replay.drop_rest else (replay.C - new.C) - (replay.C_err - new.C_err)
    w_tau = -replay.dT * replay.T + dr.sum(dC * (new.transmittance() * color - rest))
    return w_tau, colour_weight(replay, acc, new, tau)


def colour_weight(replay, acc, new, tau):
    r""":math:`w_c = \delta C\,T_i a_i`, the weight of a segment's colour (``acc``, ``new``: the states before
    and after it), :math:`T_i a_i` formed as the compositing step forms it
    (:func:`~rcq.optics.composite.floating.ftb_weight`)."""
    return replay.dC * ftb_weight(acc.transmittance(), new.transmittance(), dr.minimum(tau, TAU_MAX))


class Replay:
    """The primal's results and the adjoint radiance of a wavefront of rays (host-side, not loop state).

    ``dC`` (``mi.Color3f`` or None): the adjoint of the composited colour;
    ``dT`` (``mi.Float``): of the final transmittance; ``C``, ``C_err``: the
    primal's final compensated colour (None without colour); ``T``: its final
    transmittance.
    """

    def __init__(self, dC, dT, C, C_err, T, drop_rest: bool = False, split: bool = False, depths_only: bool = False):
        self.dC, self.dT, self.C, self.C_err, self.T = dC, dT, C, C_err, T
        #: tests only: drop the colour to come (R_i), to show the tests see it (with :attr:`split`: the colour
        #: composited so far, C_{<=i})
        self.drop_rest = drop_rest
        #: (review259, :data:`rcq.renderer.TAU_WALK`) a replay with no primal march before it (``C``, ``C_err``,
        #: ``T`` None): each depth's weight is its part known at the segment, :math:`\delta C\cdot(T_{i+1} c_i +
        #: C_{\le i})`; the rest, :math:`-K` with :math:`K = \delta C\cdot C + \delta T\,T_N` one number a ray,
        #: from this replay's own final state, is a :attr:`depths_only` walk's (the module docstring, "Without a
        #: primal")
        self.split = split
        #: (review259) with :attr:`split`: each ray's :math:`K = \delta C\cdot C + \delta T\,T` of its state after
        #: its last segment, stored by the replay's loop at every segment (one store a sample): the loop's outputs,
        #: read after the loop's own kernel (launched at its end where it back-propagates through AD), would be
        #: a second kernel of the whole loop without its scatters (measured: 1074 operations, about a primal march)
        self.final_K = None
        #: (review259) the walk of the depths alone after a :attr:`split` replay: ``dC`` None, ``dT`` the rays' K,
        #: ``T`` 1: each depth's weight :math:`-K`; the march's colour (a TF's) is not composited (the plan's
        #: compositor has none) and no source is walked
        self.depths_only = depths_only
        #: physical absorption by cells: the padded grid's gradient (``mi.Float``), else None (see
        #: :meth:`by_cells`)
        self.cells = None
        self._offsets = None
        #: (review330) the :class:`ZeroBlockCells` of :attr:`cell_lookup` where :data:`ZERO_BLOCKS_NO_GATHER` applies,
        #: else None (:attr:`march_lookup`)
        self.zero_cells = None
        #: the linear TF's explicit adjoint (:class:`rcq.march.adjoint_tf.TFAdjoint`), else None
        self.tf = None
        #: :class:`DeviceSlots` that held fewer slots than the render marked bricks: this replay's shares are
        #: incomplete and :attr:`cells` is none of them (the caller replays again)
        self.slots_overflow = False
        #: with slots: :func:`compact_corner_sums`' ``kept`` (the caller's, from one gradient to the next), or None
        self.kept_gradient = None
        #: the shadow walks' :class:`ShadowShares` of this replay (review245; the renderer's, finished after it)
        self.shadow_shares = []

    def by_cells(self, lookup, packed: bool | None = None, samples: float = 0.0, brick: int | None = None,
                 slots: "CellSlots | None" = None, compositor=None) -> "Replay":
        r"""Physical mode without scattering, the grid's data the only parameter: the explicit adjoint.

        :math:`\tau_i = \max(v_i, 0)\,s\,\ell` with the trilinear value
        :math:`v_i = \sum_k w_{ik} d_k`, so :math:`\partial\mathcal{L}/\partial d_k
        = \sum_i w_\tau(i)\,s\,\ell\,[v_i \ge 0]\,w_{ik}` (from above at :math:`v_i = 0`: review289,
        :func:`rcq.optics.clamp.density_slope`). A ray's consecutive
        samples share a cell (f per voxel): the replay sums the eight corners'
        shares in registers while the cell stays the same and scatter-adds them
        when it changes (and at the end), instead of eight scatter-adds per
        sample through Dr.Jit's AD. The sum is the same, in another order.
        ``lookup``: the grid's detached :class:`~rcq.volume.lookup.DataLookup`;
        :attr:`cells` receives the padded grid's gradient (its padding maps back
        to the border voxels through the attached lookup's gather).

        ``packed`` (None: where :func:`packed_pays` for about ``samples`` samples in all): a flush writes the eight
        shares as one packet into a cell-major array (cell c's corner k at
        ``8 c + k``, :func:`corner_sums` adds them up per voxel afterwards)
        instead of eight scalar scatter-adds; on the LLVM backend in Dr.Jit's
        ``Expand`` mode (a copy per thread, plain vector adds, no atomics).
        Where a ray changes cells at about every second sample (f = 2; measured
        0.58 flushes per sample on the absorb scene) the eight masked scalar
        scatters cost more than the rest of the replay (BENCHMARKS.md, "Cheaper
        data gradients"). The same terms are added per corner, in another order.
        With the packet, each sample writes its own shares (:attr:`flush_each_sample`, review150): no cell is
        carried from one sample to the next, and the packet's lanes all write at every sample.

        ``brick`` (with the packet flush): the cells in bricks of ``brick``\ :sup:`3`
        (:class:`~rcq.volume.packed.CellBricks`, :attr:`cell_lookup`), the packed array in the same order, where
        it fits the budget too; the same values and shares, the same sums bit for bit, fewer cache lines per
        flush (review139). None: row by row.

        ``slots`` (:class:`CellSlots`, review160): the packet flush into a compacted packed array, 8 floats per
        place of the bricks that :attr:`CellSlots.table` gives a slot (those the render of these rays marked, with a
        cell in a non-empty skip block: elsewhere every share is 0, :func:`block_bricks`), and the shares
        summed per voxel straight into the scene's (Z, Y, X) tensor (:func:`compact_corner_sums`):
        :attr:`cells` is then that tensor's gradient (:attr:`cells_folded`), not the padded grid's. ``packed``,
        ``brick`` and ``samples`` are the caller's to check (:meth:`CellSlots.pays`); the slots' bricks are
        ``slots.bricks``.

        ``compositor`` (the plan's, with its early termination; None: not known): where given, a grid with no negative
        voxel lets :data:`FREE_LANES_NO_GATHER` read no value on the lanes whose ray ran to its end."""
        check_cell_brick(brick)
        #: the compacted packed array's slots (:class:`CellSlots`), or None
        self._slots = slots
        #: whether :attr:`cells` is the (Z, Y, X) tensor's gradient (the compacted array's sums) rather than the
        #: padded grid's
        self.cells_folded = slots is not None
        #: (review305) :data:`PHYSICAL_PAIRS`' layout, (X, Xq, Y, nq) (:func:`physical_pair_index`), or None
        self._pairs = None
        if slots is not None:  # (``lookup``: the slots' bricks, CellBricks or TensorCells)
            self.cells = mi.Float(0.0)  # (the sums come at unwrap)
            self._offsets = None
            self._bricks = self.cell_lookup = slots.bricks
            self._packed = dr.zeros(mi.Float, slots.floats())
            return self
        n = dr.width(lookup.array)
        self._offsets = lookup.corner_offsets()
        self._packed = self._bricks = None
        #: what the replay's march reads the cells from: ``lookup``, or its :class:`~rcq.volume.packed.CellBricks`
        self.cell_lookup = lookup
        self.cells = dr.zeros(mi.Float, n)
        physical = False
        if packed is None:
            packed = packed_pays(n, samples)
            # (review305) physical absorption's replay (no colour; not the walk of the depths nor the split replay):
            # the packet where it pays by its own measure, the cells row by row (no bricks built)
            physical = (not packed and self.dC is None and not self.depths_only and not self.split
                        and physical_packed_pays(n, samples))
            packed = packed or physical
        # the bricks built only where they are used: where their packed array pays, or the packet was asked where
        # the rows' does not pay either (their places known without building them: CellBricks.places_of; a build is
        # a gather over every place, evaluated, review154)
        if packed and brick and not physical and (packed_pays(CellBricks.places_of(lookup.res, brick), samples)
                                 or not packed_pays(n, samples)):  # (packed asked: kept so)
            self._bricks = self.cell_lookup = CellBricks(lookup, brick)
        if packed and physical and physical_pairs(n, samples):
            _, X, XY = lookup.strides
            Xq = X + (X & 1)
            nq = (n // X) * Xq  # (the padded rows, each Xq long: even)
            self._pairs = (X, Xq, XY // X, nq)
            self._pairs_res = lookup.res
            self._packed = dr.zeros(mi.Float, 2 * nq)
        elif packed:
            self._packed = dr.zeros(mi.Float, 8 * (n if self._bricks is None else self._bricks.places))
        if (ZERO_BLOCKS_NO_GATHER and self.dC is None and not self.depths_only and not self.split
                and type(lookup) is DataLookup and lookup.format == "float32" and lookup.wrap == "clamp"
                and lookup.filter == "trilinear"):
            X, Y, Z = lookup.res
            padded = np.asarray(lookup.array, dtype=np.float32).reshape(Z + 2 * PAD, Y + 2 * PAD, X + 2 * PAD)
            flags = zero_cell_blocks(padded, lookup.res)
            flags = flags if flags.mean() > ZERO_BLOCKS_MIN_SHARE else None
            free = self._free_lanes(padded, compositor)
            if flags is not None or free is not None:
                self.zero_cells = ZeroBlockCells(self.cell_lookup, lookup, flags, free)
        return self

    def _free_lanes(self, padded: np.ndarray, compositor):
        """:data:`FREE_LANES_NO_GATHER`'s lanes (``mi.Bool``, the replay's): those whose primal ray ran to its end
        (no early termination: its final transmittance :attr:`T` at least ``1 + 2^-7`` times the compositor's
        termination, or none asked), on a grid none of whose padded voxels is negative or NaN; None where the switch
        is off, the compositor is not known, the grid holds a negative voxel or a NaN, or these lanes are no more than
        :data:`FREE_LANES_MIN_SHARE` of the replay's."""
        # (clamp's switch read at the call, as tests set it: with DENSITY_SLOPE_AT_ZERO off the derivative is the
        # clamped side's, [v > 0], 0 at v = +0, so no lane is free)
        if not FREE_LANES_NO_GATHER or not clamp.DENSITY_SLOPE_AT_ZERO or compositor is None \
                or not isinstance(self.T, mi.Float) or dr.width(self.T) < 1 or not bool(np.all(padded >= 0.0)):
            return None
        if getattr(compositor, "stop", False):
            free = self.T >= mi.Float(float(np.exp(-compositor.tau_stop)) * (1.0 + 2.0**-7))
        else:
            free = dr.full(mi.Bool, True, dr.width(self.T))
        dr.eval(free)
        if dr.count(free)[0] <= FREE_LANES_MIN_SHARE * dr.width(free):
            return None
        return free

    @property
    def march_lookup(self):
        """What the replay's march reads the cells from (after :meth:`by_cells`): :attr:`zero_cells` where it is set
        (:data:`ZERO_BLOCKS_NO_GATHER`), else :attr:`cell_lookup`."""
        return self.cell_lookup if self.zero_cells is None else self.zero_cells

    # -- the loop state's wrapping (by cells only) ------------------------------
    #: the packet flush writes each sample's eight shares at once into the cell-major array (review150): no cell
    #: tracked across samples (no loop state for it, no selects), and every active lane writes at every sample, so
    #: Dr.Jit's packet scatter takes the same branch for each lane of a packet. False: the shares summed while a
    #: ray stays in a cell and flushed when it changes cells (review139's code). The same terms per corner, added
    #: in another order (the sum's rounding: ``tests/test_review150.py`` bounds the difference). The eight scalar
    #: scatter-adds' flush (the packed array off) keeps summing per cell either way: it costs per active lane
    flush_each_sample = True
    #: with :attr:`flush_each_sample`, the packet is written only by the samples whose value's adjoint dL/dv is not 0
    #: (review193): their eight shares dL/dv w_k are then all 0 (+-0), and adding them changes no sum but a zero's sign.
    #: On the MNI scan in TF mode 46.5 % of the replayed samples have a nonzero dL/dv (every sample with opacity 0:
    #: :func:`rcq.march.march._segment`'s d tau / d v and colour weight are both 0 there) and 65 % lie in a brick with a
    #: slot: the packet's lanes (and the slot table's gathers) 0.71 of before. False: every active sample writes
    flush_nonzero = True
    #: tests only, with :attr:`flush_each_sample`: each sample writes its terms' magnitudes (``"abs"``: |dL/dv| times
    #: the corner weights) or ``"count"`` (1 for each corner of nonzero weight) in place of its terms: the scale and
    #: the number of terms of each voxel's sum, for a rounding bound (``tests/test_review150.py``)
    term_magnitude = None

    def _each_sample(self) -> bool:
        """Whether the replay by cells flushes every sample (:attr:`flush_each_sample`, with the packet flush)."""
        return self.cells is not None and self._packed is not None and self.flush_each_sample

    def wrap(self, acc):
        if self.split:  # (review259) each ray's K, rewritten at every segment (see final_K)
            n = dr.width(acc.tau)
            self.final_K = dr.zeros(mi.Float, n) + self.dT  # (C = 0, T = 1 before the first segment)
            self._lane = dr.arange(mi.UInt32, n)
            dr.eval(self.final_K)
        if self.tf is not None:
            return self.tf.wrap(acc)
        if self.cells is None or self._each_sample():
            return acc
        n = dr.width(acc.tau)
        return CellState(acc, dr.full(mi.UInt32, NO_CELL, n), tuple(dr.zeros(mi.Float, n) for _ in range(8)))

    def unwrap(self, state):
        if self.tf is not None:
            return self.tf.unwrap(state)
        if self.cells is None:
            return state
        each = self._each_sample()
        if not each:
            self._flush(state.base, state.g, state.base != NO_CELL)
        if self._slots is not None:
            if self._slots.deferred and not self._slots.resolve():  # (marked past the capacity: replayed again)
                self.slots_overflow = True
                self.cells = mi.Float(0.0)
                return state if each else state.inner
            self.cells = compact_corner_sums(self._packed, self._slots, self.kept_gradient)
        elif self._pairs is not None and PHYSICAL_FOLDED:  # (review305) the tensor's own gradient
            self.cells = physical_pair_fold(self._packed, self._pairs, self._pairs_res)
            self.cells_folded = True
        elif self._pairs is not None:
            self.cells = physical_pair_sums(self._packed, self._pairs, dr.width(self.cells))
        elif self._bricks is not None:
            self.cells = self._bricks.corner_sums(self._packed)
        elif self._packed is not None:
            self.cells = corner_sums(self._packed, self._offsets, dr.width(self.cells))
        return state if each else state.inner

    def compositor(self, comp):
        if self.tf is not None:
            return self.tf.compositor(comp)
        return comp if self.cells is None or self._each_sample() else _CellCompositor(comp)

    #: how the cells' scatter-adds run (Dr.Jit's choice: a copy per thread on the CPU, atomics on the GPU)
    reduce_mode = dr.ReduceMode.Auto
    #: the scalar flush carries the corners shared with the next cell (one step along 1 to 3 axes) over
    #: instead of flushing them (:meth:`_carry`); False (the default): every corner is flushed at every
    #: change of cell. Measured slower: 143.5 against 131.2 ms for the 256^2 absorb backward with the
    #: scalar flush (alternated; BENCHMARKS.md, "Cheaper data gradients"): a masked scatter costs about
    #: as much with fewer active lanes (Dr.Jit's LLVM scatter-add walks the packet's lanes up to the last
    #: active one), and the carry's 64 selects per sample cost more than the lanes it saves
    share_corners = False

    def _carry(self, old, new, g):
        r"""The corner sums for the cell ``new`` from those of ``old``: flushed (scatter-added) where the
        cell changes, returned as they continue into the new cell's slots.

        A step of :math:`(d_x, d_y, d_z) \in \{-1, 0, 1\}^3` cells keeps the corners that both cells
        share: new corner (i, j, k) is old corner (i + d_x, j + d_y, k + d_z) where that is one (each
        coordinate in {0, 1}); the others are flushed. One step along one axis keeps 4 of 8, along two 2,
        along three 1; the same cell keeps all 8; a longer jump (skipping, a first sample) none. The step
        is read from the base indices' difference, :math:`\Delta = d_x + d_y s_y + d_z s_z` with the
        padded strides: :math:`e = \Delta + s_z + s_y + 1 = e_x + e_y s_y + e_z s_z` with every
        :math:`e \in \{0, 1, 2\}` for a one-cell step, decoded by integer division; no other step
        decodes into that range, since a cell's x index (PAD - 1 .. N + PAD) moves by at most N + 1 <
        s_y - 2 (and alike for y). Measured on the MNI scan at f = 1: 7.46 corner scatters per sample
        without the carry, 4.92 with it (benchmarks/celladj_cell_changes.py). The packet flush writes all
        eight at every change (one packet however many are shared): it carries nothing."""
        started = old != NO_CELL
        if self._packed is not None or not self.share_corners:
            same = new == old
            self._flush(old, g, ~same & started)
            return tuple(dr.select(same, gk, 0.0) for gk in g)
        sy, sz = self._offsets[2], self._offsets[4]
        e = mi.Int32(new) - mi.Int32(old) + (sz + sy + 1)
        ez = e // sz
        r = e - ez * sz
        ey = r // sy
        ex = r - ey * sy
        near = started & (e >= 0) & (ex <= 2) & (ey <= 2) & (ez <= 2)
        eq = [[near & (c == k) for k in range(3)] for c in (ex, ey, ez)]  # eq[axis][e_axis]
        # along one axis: new index 0 comes from old index e - 1 (e in 1, 2), new 1 from old e (e in 0, 1)
        sources = {0: ((0, 1), (1, 2)), 1: ((0, 0), (1, 1))}  # new index -> ((old index, e), ...)
        out = []
        for c in range(8):
            idx = (c & 1, (c >> 1) & 1, (c >> 2) & 1)
            gk = mi.Float(0.0)
            for ox, mx in sources[idx[0]]:
                for oy, my in sources[idx[1]]:
                    for oz, mz in sources[idx[2]]:
                        gk = dr.select(eq[0][mx] & eq[1][my] & eq[2][mz], g[ox + 2 * oy + 4 * oz], gk)
            out.append(gk)
        # old index 0 continues where e in (0, 1), old 1 where e in (1, 2)
        kept = [[eq[a][0] | eq[a][1], eq[a][1] | eq[a][2]] for a in range(3)]
        for c, off in enumerate(self._offsets):
            carried = kept[0][c & 1] & kept[1][(c >> 1) & 1] & kept[2][(c >> 2) & 1]
            dr.scatter_reduce(dr.ReduceOp.Add, self.cells, g[c], old + off, started & ~carried & (g[c] != 0.0),
                              mode=self.reduce_mode)
        return tuple(out)

    def _flush(self, base, g, active):
        if self._slots is not None and PAIR_LAYOUT:  # four packets of two floats: the corners' (x, x + 1) pairs
            slot, local, active = self._slots.slot_of(base, active)
            for dy, dz, index in pair_places(self._slots, slot, local):
                k = 2 * dy + 4 * dz
                dr.scatter_reduce(dr.ReduceOp.Add, self._packed, _array_x((g[k], g[k + 1])), index, active,
                                  mode=packet_mode())
            return
        if self._pairs is not None:  # (review305) four packets of two: the corners' (x0, x0 + 1) on their rows
            for dy, dz in ((0, 0), (1, 0), (0, 1), (1, 1)):
                k = 2 * dy + 4 * dz
                dr.scatter_reduce(dr.ReduceOp.Add, self._packed, _array_x((g[k], g[k + 1])),
                                  physical_pair_index(self._pairs, base, dy, dz), active, mode=packet_mode())
            return
        if self._slots is not None:  # the place's slot: its brick's, the place's own index within the brick
            base, active = self._slots.compact(base, active)
        if self._packed is not None:
            dr.scatter_reduce(dr.ReduceOp.Add, self._packed, _array_x(g), base, active, mode=packet_mode())
            return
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
        dC, dT, T_N = self.dC, self.dT, self.T
        split, depths_only = self.split, self.depths_only

        def store_K(new):
            """(review259, :attr:`split`) K of the state after this segment, in the ray's entry of :attr:`final_K`
            (inside the march's loop: its active lanes only, the last one written the ray's final state's)."""
            C = getattr(new, "C", None)
            K = dT * new.transmittance()
            if C is not None and dC is not None:
                K = K + dr.sum(dC * (C - new.C_err))
            dr.scatter(self.final_K, K, self._lane)
        if self.cells is not None:
            def value_grad(acc, new, tau, color, cell):
                """dL/dv of the sample's trilinear value v (``cell``: what ``_segment`` gives by cells)."""
                dtau_dv = cell[2]
                if depths_only:  # (review259) -K d tau / d v, as the step below clamps (0 beyond TAU_MAX)
                    return -dT * T_N * dr.select(tau < TAU_MAX, dtau_dv, 0.0)
                if color is not None and dC is not None:
                    # TF mode: dL/dv = w_tau dtau/dv + w_c . dc/dv with the weights of step() below
                    w_tau, w_c = segment_weights(self, acc, new, tau, color)
                    return w_tau * dr.select(tau < TAU_MAX, dtau_dv, 0.0) + dr.sum(w_c * cell[3])
                if split:  # (no colour: all of dL/dtau = -dT T_N is the walk's)
                    return mi.Float(0.0)
                return -dT * T_N * dtau_dv  # physical mode without colour: dL/dtau = -dT T_N

            if self._each_sample():
                flush, magnitude = self._flush, self.term_magnitude
                # (the magnitudes' count of terms for a rounding bound counts every sample's, as before)
                nonzero = self.flush_nonzero and magnitude != "count"

                def step_sample(acc, tau, color, cell):
                    base, w = cell[:2]
                    new = comp.step(acc, tau, None if depths_only else color)
                    if split:
                        store_K(new)
                    gv = value_grad(acc, new, tau, color, cell)
                    terms = tuple(gv * wk for wk in corner_weights(w))
                    if magnitude == "abs":
                        terms = tuple(dr.abs(t) for t in terms)
                    elif magnitude == "count":
                        terms = tuple(dr.select(wk != 0.0, 1.0, 0.0) for wk in corner_weights(w))
                    # (inside the march's loop, which masks the scatter with its own active lanes; flush_nonzero:
                    # and with the samples whose shares are not all 0)
                    write = (gv != 0.0) if nonzero else mi.Bool(True)
                    if FLUSH_BRANCH and nonzero and color is not None:  # (TF mode: skipped by a packet none of
                        # whose lanes writes)
                        dr.if_stmt((base, terms, write), write, flush, _no_flush)
                    else:
                        flush(base, terms, write)
                    return new

                return step_sample

            inner, carry = comp.comp, self._carry

            def step_cells(state, tau, color, cell):
                base, w = cell[:2]
                acc = state.inner
                new = inner.step(acc, tau, None if depths_only else color)
                if split:
                    store_K(new)
                gv = value_grad(acc, new, tau, color, cell)
                g = carry(state.base, base, state.g)
                g = tuple(gk + gv * wk for gk, wk in zip(g, corner_weights(w), strict=True))
                return CellState(new, base, g)

            return step_cells

        def step(acc, tau, color, after=None):
            if depths_only:  # (review259) the walk of the depths: no colour composited, none back-propagated
                color = after = None
            tau_d = dr.detach(tau)
            color_d = None if color is None else dr.detach(color)
            new = comp.step(acc, tau_d, color_d)
            if split:
                store_K(new)
            with dr.resume_grad():
                if color is not None and dC is not None:
                    w_tau, w_c = segment_weights(self, acc, new, tau_d, color_d)
                elif dC is not None and getattr(new, "C", None) is not None and ABSORBER_REST:
                    # an absorbing volume's segment in a coloured state (several media: a medium of albedo 0
                    # before one that scatters): c_i = 0, and it dims the colour composited behind it, R_i
                    # (review196: that term was left out, the gradient of such a medium 2.3 to 21 % off; the
                    # replay by cells, one volume's physical absorption, has no colour)
                    w_tau, w_c = segment_weights(self, acc, new, tau_d, mi.Color3f(0.0))[0], None
                elif split:  # (no colour: all of dL/dtau = -dT T_N is the walk's)
                    w_tau, w_c = mi.Float(0.0), None
                else:
                    w_tau, w_c = -dT * T_N, None
                surrogate = w_tau * dr.minimum(tau, TAU_MAX)
                if w_c is not None:
                    surrogate = surrogate + dr.sum(w_c * color)
                if dr.grad_enabled(surrogate):
                    dr.backward_from(surrogate)
            if after is not None and w_c is not None:  # the colour's own dependence (single scattering)
                after(dr.detach(w_c))
            return new

        return step


#: (review225) the packet flush of :attr:`Replay.flush_nonzero` in a branch (``dr.if_stmt`` on the samples that write):
#: a packet none of whose lanes writes skips it, the slot table's gather and the packet scatters' walk over their 16
#: lanes (drjit-core's ``Expand`` scatter tests each lane's mask in turn, 64 tests a sample with :data:`PAIR_LAYOUT`'s
#: four packets). On the MNI scan in TF mode 45.5 % of the replay's packet iterations have no lane that writes (the
#: samples of opacity 0), and the replay's loop runs 887 instructions an iteration against 1055 (LLVM 19, AVX-512;
#: benchmarks/review225_replay_asm.py --lanes). TF mode only: in physical mode (dL/dv is 0 only where the value is
#: not positive) every lane of the box case's packets writes, and the branch's test would be 3 instructions more. The
#: same stores of the same values: the same gradient bit for bit. False: the flush traced in the loop's body, its
#: lanes walked at every sample (the code before)
FLUSH_BRANCH = True


def _no_flush(base, terms, write):
    """The branch of :data:`FLUSH_BRANCH` taken where no lane writes: nothing."""


#: an absorbing volume's segment (no colour) in a coloured state, several media's replay: its depth's weight takes
#: the colour composited behind it, -dC . R_i (review196); False: -dT T_N alone (the code before, which left the
#: dimming of the colour behind out of the gradient of a medium of albedo 0 in front of one that scatters)
ABSORBER_REST = True


#: the most memory (bytes) the packed corner array of :meth:`Replay.by_cells` may take, with the LLVM
#: backend's copy per thread; a larger grid flushes by eight scalar scatter-adds instead. (64 MiB: until
#: review118 written as 256 MiB against 8 copies counted where Dr.Jit makes 2, the same limit)
PACKED_BUDGET = 64 * 2**20

#: samples per float of the expanded packed array above which the packet flush pays for the array's
#: clearing and reduction: measured (BENCHMARKS.md, "Cheaper data gradients"), a sample costs about 3 ns
#: less with the packet flush (0.58 flushes per sample, 7.9 against 2.7 ns each), a float of the
#: expanded array about 0.64 ns to clear and reduce: 0.64 / 3, rounded to 1 / 4. (That section counted
#: 4 times the floats, 8 copies where there were 2, and wrote 0.16 ns and 1 / 16: the same rule)
PACKED_SAMPLES_PER_FLOAT = 1.0 / 4.0

#: :class:`CellSlots` and :class:`DeviceSlots` allocate their slots rounded up to :func:`slots_allocated` (at most
#: an eighth more, never written: zeros). The compacted array's size is a literal of the replay's kernel (Dr.Jit's
#: ``ReduceMode.Expand`` offsets each thread's copy of the target by its size), so where the marked bricks'
#: count moved from one gradient to the next (a reconstruction's views of one iteration, each step's new data) the
#: replay compiled again: 3 kernels an iteration on review206's 16^3 grid in TF mode at 3 views (920 operations,
#: 7936 and 8960 places). With it the renderer also keeps the most slots allocated so far for bricks of one shape
#: (:meth:`CellSlots.reserve`): the size then only grows, a few times in a fit's first iterations. False: exactly
#: the marked bricks (the capacity's), no floor (the code before; :class:`DeviceSlots`' capacity stays an opaque
#: value either way).
ROUND_SLOTS = True


def slots_allocated(count: int) -> int:
    """``count`` slots rounded up to a multiple of 2^(k - 3) for ``count`` in [2^k, 2^(k+1)): eight sizes an octave,
    at most an eighth more; ``count`` itself below 8 or with :data:`ROUND_SLOTS` off."""
    count = int(count)
    if not ROUND_SLOTS or count < 8:
        return count
    step = 1 << (count.bit_length() - 4)
    return -(-count // step) * step


def _llvm() -> bool:
    return dr.backend_v(mi.Float) == dr.JitBackend.LLVM


def expand_copies() -> int:
    """How many copies of a target Dr.Jit's ``Expand`` mode makes: on LLVM one per worker of its thread pool,
    ``dr.thread_count()`` (drjit-core's ``jitc_llvm_expand_replication_factor``: ``pool_size()`` workers, one
    copy each for a target of more than one element); 1 elsewhere. Until review118 this was read from the
    size of the clearing kernel of a 16-element Expand scatter in Dr.Jit's kernel history, which is in bytes
    (``memset_async`` clears ``size * isize`` bytes): 128 on 2 threads, read as 8 copies of 16 floats."""
    if not _llvm():
        return 1
    return max(dr.thread_count(), 1)


def check_cell_brick(brick) -> None:
    """OptionError unless ``brick`` (:attr:`rcq.renderer.VolumeRenderer.cell_brick`, :meth:`Replay.by_cells`'
    ``brick``) is None or a whole power of two: checked at every replay by cells, not only where the packet flush
    pays (a wrong value was ignored on a small grid and refused by a large one's)."""
    if brick is None or (type(brick) is int and brick >= 1 and not brick & (brick - 1)):
        return
    raise OptionError(f"VolumeRenderer.cell_brick must be None (the cells row by row) or a whole power of two, the "
                      f"bricks' edge in cells (1, 2, 4 the default, 8, ...), not {brick!r}")


def packed_pays(n: int, samples: float) -> bool:
    """Whether the packed corner array of an ``n``-voxel padded grid (8 floats per cell, one copy per
    :func:`expand_copies`) fits :data:`PACKED_BUDGET` and about ``samples`` replayed samples pay for it
    (:data:`PACKED_SAMPLES_PER_FLOAT`). The 5 views at 64^2 of the density tomography (64^3) do not: the
    array's clearing cost more than the scatters it saved there (measured)."""
    floats = 8 * n * expand_copies()
    return 4 * floats <= PACKED_BUDGET and samples >= PACKED_SAMPLES_PER_FLOAT * floats


#: (review305, issue 17 goal 3) physical mode's replay by cells (absorption without colour: every share is
#: :math:`-\delta T\,T_N\,\partial\tau/\partial v\,w_k`, the MNI scan with ``tf=none``) takes the packet flush where
#: its expanded array fits :data:`PHYSICAL_PACKED_BUDGET` and about ``samples`` samples pay for it
#: (:func:`physical_packed_pays`), not only where :func:`packed_pays` says so. Since review289 such a replay marches
#: the blocks of zeros (their derivative from above), where a ray changes cells at about every sample: the eight
#: scalar scatter-adds (Dr.Jit's Local mode, atomics: the grid's 9.46 M padded voxels are over its expand
#: threshold) ran at nearly every sample, 2.1 to 2.9 s of the MNI scan's 2.8 to 3.6 s gradient at 256^2 (load
#: 14-19). The gradient now 0.49 of before there (10.6 forward renders against 21.8), 0.27 on the demo with
#: ``tf=none`` (BENCHMARKS.md "review305"). The same terms per corner, in another order (one per sample against one
#: per run of samples in a cell: the sums differ by rounding, tests/test_review305.py bounds it as test_review150
#: does). TF mode's replay (colour) is left alone, as are the walk of the depths and the split replay of single
#: scattering. False: :func:`packed_pays` alone (the code before)
PHYSICAL_PACKED = True

#: the most memory (bytes) :data:`PHYSICAL_PACKED`'s expanded array may take (:data:`PHYSICAL_PAIRS`' 2 floats a
#: padded voxel, else 8, one copy per :func:`expand_copies`): the MNI scan's 9.46 M padded voxels take 152 MB in
#: pairs on 2 threads (605 MB of 8 floats; the process's peak resident memory 1.12 GB against 0.50 GB with the scalar
#: flush alone, measured with both layouts run); 16 threads: 1.2 GB in pairs, over it (the scalar flush kept). The
#: demo's 128^3 grid (2.41 M padded voxels) takes 8 floats a cell, 154 MB (:data:`PHYSICAL_PAIRS_BELOW`)
PHYSICAL_PACKED_BUDGET = 1 << 30

#: :data:`PHYSICAL_PACKED`'s break-even, estimated samples (:meth:`Replay.by_cells`' ``samples``: rays times
#: samples per voxel times the grid's longest side, 1.53e7 for the MNI scan at 256^2) per float of the expanded array
#: (:func:`physical_packed_pays`). Measured on the MNI scan in pairs, alternated against the scalar flush (load
#: 13-15, 2 threads): at 64^2 (0.025 a float) 0.97 of its time, at 128^2 (0.10) 0.57 to 0.59, at 256^2 (0.40)
#: 0.49; of 8 floats a cell at 256^2 (0.10) 0.54 to 0.55, the array's clearing, reduction and corner sums there
#: about 4.3 ns a float against 97 to 150 ns an estimated sample saved (break-even 0.03 to 0.045). 1/20: the packet
#: where it saves
PHYSICAL_PACKED_SAMPLES_PER_FLOAT = 1.0 / 20.0


def physical_pairs(n: int, samples: float) -> bool:
    """Whether :data:`PHYSICAL_PACKED`'s array of an ``n``-voxel padded grid is laid out in pairs
    (:data:`PHYSICAL_PAIRS`): where the 8 floats a cell would not fit :data:`PHYSICAL_PACKED_BUDGET` or about
    ``samples`` samples are under :data:`PHYSICAL_PAIRS_BELOW` a float of them."""
    floats = 8 * n * expand_copies()
    return bool(PHYSICAL_PAIRS and (4 * floats > PHYSICAL_PACKED_BUDGET or samples < PHYSICAL_PAIRS_BELOW * floats))


def physical_packed_pays(n: int, samples: float) -> bool:
    """Whether :data:`PHYSICAL_PACKED`'s array of an ``n``-voxel padded grid (2 floats a voxel in pairs,
    :func:`physical_pairs`, else 8; one copy per :func:`expand_copies`) fits :data:`PHYSICAL_PACKED_BUDGET` and
    about ``samples`` samples pay for it (:data:`PHYSICAL_PACKED_SAMPLES_PER_FLOAT`); False with the switch off."""
    floats = (2 if physical_pairs(n, samples) else 8) * n * expand_copies()
    return bool(PHYSICAL_PACKED and 4 * floats <= PHYSICAL_PACKED_BUDGET
                and samples >= PHYSICAL_PACKED_SAMPLES_PER_FLOAT * floats)


#: (review305) :data:`PHYSICAL_PACKED`'s array in pairs of the padded grid's own voxels, not 8 floats a cell: a
#: sample writes four packets of two, its corners (x0, x0 + 1) on its four rows, at the pair that starts at the
#: row's voxel x0 (:func:`physical_pair_index`): pairs starting at an even voxel in the array's first half, at an odd
#: one in its second, the rows laid out with an even length (the padded row's, one more where it is odd) so that a
#: cell's four rows start with x0's parity. 2 floats a voxel instead of 8: the MNI scan's array 152 MB instead of
#: 605 on 2 threads, its clearing and the copies' reduction a quarter, and the corner sums two gathers a voxel
#: (:func:`physical_pair_sums`) instead of eight. Its packets cost more a sample (four of two, not one of eight): at
#: 256^2 the MNI scan's gradient 0.89 of the 8 floats' (0.49 against 0.55 of the scalar flush's), the demo's
#: (``tf=none``) 1.27 (0.34 against 0.27), load 11-14. The same terms per voxel, added in another order (a voxel's
#: float in a half holds the terms of the cells that share it there; tests/test_review305.py bounds the difference).
#: Where a grid's voxels see many samples the 8 floats' one packet pays more than the smaller array:
#: :data:`PHYSICAL_PAIRS_BELOW`. False: cell-major, 8 floats a padded voxel (:func:`corner_sums`)
PHYSICAL_PAIRS = True

#: :data:`PHYSICAL_PAIRS` where the estimated samples per float of the 8 floats' array are under this
#: (:func:`physical_pairs`). From the MNI scan's kernels at 256^2 (benchmarks/review305_kernels.py, load 12-13): the
#: pairs' packets cost 240 ms more in the replay (16 ns an estimated sample) and save 3/4 of the array's clearing
#: and reduction and 6 of the corner sums' 8 gathers (with :data:`PHYSICAL_FOLDED`, the fold's scatter-add: 490 ms,
#: 3.9 ns a float of the 8 floats' array): break-even 3.9 / 16 = 0.24 a float. The MNI scan at 256^2 is 0.10 (pairs
#: 0.89 of the 8 floats' time), the demo (``tf=none``, 128^3) 1.74 (the 8 floats 0.79 of the pairs'): 1/4
PHYSICAL_PAIRS_BELOW = 1.0 / 4.0


#: (review305) :data:`PHYSICAL_PAIRS`' sums go straight to the scene's (Z, Y, X) tensor (:func:`physical_pair_fold`:
#: each voxel's own padded place's two floats gathered, the padding's shell of places scatter-added onto the border
#: voxels they copy), :attr:`Replay.cells_folded` as the compacted slots' are, in place of the padded grid's
#: gradient and Dr.Jit's adjoint of the padding gather (a scatter-add of all 9.46 M padded elements on the MNI scan,
#: atomics: 152 to 160 ms, load 12-13). The same terms per voxel, summed in another order. False: the padded grid's
#: gradient (:func:`physical_pair_sums`) folded by the padding gather's adjoint (the code before)
PHYSICAL_FOLDED = True

#: (res) -> (the padding's shell places, the voxels they copy): :func:`physical_pair_fold`'s, the last grid size's
_SHELL = {}


def _padding_shell(res):
    """``(places, voxels)`` (``mi.UInt32``): the padded grid's places outside its interior (a coordinate in the PAD
    layers on either side) and the flat (Z, Y, X) index of the voxel each copies (NumPy's edge padding), built on the
    host once per grid size."""
    key = (tuple(int(n) for n in res), mi.variant())
    if key not in _SHELL:
        X, Y, Z = key[0]
        _SHELL.clear()
        index = np.pad(np.arange(X * Y * Z, dtype=np.uint32).reshape(Z, Y, X), PAD, mode="edge")
        inner = np.zeros(index.shape, bool)
        inner[PAD:PAD + Z, PAD:PAD + Y, PAD:PAD + X] = True
        places = np.flatnonzero(~inner.ravel()).astype(np.uint32)
        _SHELL[key] = (mi.UInt32(places), mi.UInt32(index.ravel()[places]))
    return _SHELL[key]


def physical_pair_fold(packed, pairs, res):
    """The scene's (Z, Y, X) tensor's gradient from :data:`PHYSICAL_PAIRS`' array (:data:`PHYSICAL_FOLDED`): per voxel
    the two floats of its own padded place (:func:`physical_pair_sums`' terms), and the shell's places' (the
    padding, :func:`_padding_shell`) scatter-added onto the voxels they copy."""
    X, Y, Z = (int(n) for n in res)
    Xp, Yp = X + 2 * PAD, Y + 2 * PAD
    v = dr.arange(mi.UInt32, X * Y * Z)
    place = (v % X + PAD) + ((v // X) % Y + PAD) * Xp + (v // (X * Y) + PAD) * (Xp * Yp)
    out = _pair_sum(packed, pairs, place)
    places, voxels = _padding_shell(res)
    dr.scatter_reduce(dr.ReduceOp.Add, out, _pair_sum(packed, pairs, places), voxels)
    return out


def _pair_sum(packed, pairs, place):
    """The two floats of :data:`PHYSICAL_PAIRS`' array that hold the padded places ``place``
    (:func:`physical_pair_sums`)."""
    X, Xq, _, nq = pairs
    q = place if Xq == X else place + place // X
    return dr.gather(mi.Float, packed, q) + dr.gather(mi.Float, packed, nq + q - 1, q >= 1)


#: (review330, issue 17 goal 3) physical absorption's replay by cells (:meth:`Replay.by_cells` with no colour, not
#: single scattering's walk of the depths or split replay; the grid float32, clamped, trilinear) reads a sample's value
#: without its cell's eight gathers where every voxel any cell of its block of :data:`ZERO_BLOCK`\ :sup:`3` cells reads
#: is exactly 0 (:func:`zero_cell_blocks`: one flag a block, gathered, :class:`ZeroBlockCells`): v = +0 there, the
#: trilinear lerps' own bits of eight zeros (of either sign), so the same terms in the same order and the gradient the
#: switch off's bit for bit (tests/test_review330.py). The corner weights and the flush of the adjoint stay (the
#: derivative at 0 is from above, review289). Measured (BENCHMARKS.md "review330", the 2-core AMD EPYC Zen 3, AVX2,
#: ``benchmarks/review330_grad.py --res 256``, alternated in one process, load 3.3-5): on the MNI scan with ``tf=none``
#: (0.736 of its blocks flagged, 0.690 of its replayed samples in them) the replay's kernel 0.70 to 0.83 of before
#: (paired medians 0.741 and 0.831; 349 -> 384 operations), the gradient 0.82 to 0.90 (paired 0.822 and 0.948, CPU time
#: 0.82 to 0.89): 6.2 to 7.4 forward renders against 6.9 to 8.5; the flags 7 to 17 ms of it. The absorb scene and the
#: demo flag no block: their replay unchanged (:data:`ZERO_BLOCKS_MIN_SHARE`); forced there, the flag's path costs 7 to
#: 9 % of the demo's CPU time. At load 7 one run saw no gain (1.04 CPU). False: every sample's eight gathers (the code
#: before)
ZERO_BLOCKS_NO_GATHER = True

#: the edge of :data:`ZERO_BLOCKS_NO_GATHER`'s blocks, in cells (a power of two: the block is the cell's index
#: shifted): the skipper's (rcq.march.skip.BLOCK), 8
ZERO_BLOCK = 8

#: (review330) :data:`ZERO_BLOCKS_NO_GATHER` where more than this share of the blocks is flagged (the blocks' share a
#: stand-in for the replayed samples'); elsewhere the replay of before. Estimated from two measures, not swept: the
#: flag's path costs about 0.1 of the replay where it finds nothing (the demo forced: its kernel 1.13 of before
#: paired, CPU 1.07 to 1.09) and saves 0.26 of it at 0.74 of the blocks (the MNI scan), so a skipped sample saves
#: about 0.5 of its cost and the break-even is near 0.2 of the samples: 1/4
ZERO_BLOCKS_MIN_SHARE = 0.25

#: (review330) :class:`ZeroBlockCells`' eight gathers in a branch (``dr.if_stmt`` on the samples outside the zero
#: blocks: a packet all of whose lanes are in them skips the gathers); False: the gathers masked, each lane's (the
#: instruction run for every packet)
ZERO_BLOCKS_BRANCH = True

#: (review332, issue 17 goal 3) physical absorption's replay by cells (where :data:`ZERO_BLOCKS_NO_GATHER` applies)
#: reads no value at all on the lanes whose ray ran to its end, where no voxel of the grid is negative. There a
#: sample's value enters the replay only through [v >= 0] (dL/dv = -dT T_N s l [v >= 0], :meth:`Replay.by_cells`),
#: which is 1 for every trilinear value of non-negative voxels (a sum of products of non-negative numbers), and
#: through the compositing state, which decides nothing but early termination: a lane whose primal ray was not
#: terminated (its final transmittance T_N at least 1 + 2^-7 times the termination; the replay's T then stays above it
#: at every sample, the same operations as the primal's, which never fell below it) runs to the same end with v = +0
#: (T = 1). The same shares in the same order: the gradient the switch off's bit for bit. Lanes that were terminated,
#: and every lane of a grid with a negative voxel or a NaN, gather as before. False: only
#: :data:`ZERO_BLOCKS_NO_GATHER`'s blocks (the code before)
FREE_LANES_NO_GATHER = True

#: (review332) :data:`FREE_LANES_NO_GATHER` where more than this share of the replay's lanes is free
FREE_LANES_MIN_SHARE = 0.25


def zero_cell_blocks(padded: np.ndarray, res, k: int | None = None, reach: int = 1) -> np.ndarray:
    r"""``uint32`` flags, shape (Bz, By, Bx): 1 for a block of cells every one of whose cells' eight corners is
    exactly 0 (``!= 0`` false: -0 is 0, NaN is not), from the padded grid ``padded`` ((Z + 6, Y + 6, X + 6), the
    replay's rows as :class:`~rcq.volume.lookup.DataLookup` stores them) of ``res`` (X, Y, Z).

    Along an axis of N voxels a cell's lower corner is x0 in [-1, N] (:func:`~rcq.volume.lookup.clamped_cell`), its
    index c = x0 + 1 in [0, N + 1], its block c // k (``k``: :data:`ZERO_BLOCK`), B = (N + 1) // k + 1 blocks. The
    cells of block b read voxels x0 and x0 + 1 for x0 in [bk - 1, bk + k - 2]: [bk - 1, bk + k - 1], k + 1 of them,
    which the padded array holds (its edge copies where they pass the border: PAD = 3 covers -1 and N + 1). In
    the padded slice from voxel -1 on (index voxel + 1) that is [bk, bk + k]: the window's own k voxels, reduced by
    ``any`` over a (B, k) reshape, and the next block's first (``reach`` = 1; tests only: 0 leaves it out, a flag
    one voxel too generous). The box of a block's voxels is a product of intervals: the axes are reduced one after
    another."""
    k = ZERO_BLOCK if k is None else k
    X, Y, Z = res
    nz = padded[PAD - 1:Z + PAD + 2, PAD - 1:Y + PAD + 2, PAD - 1:X + PAD + 2] != 0.0
    for axis in (0, 1, 2):  # (z first: the largest reduction over whole planes)
        a = np.moveaxis(nz, axis, 0)
        L = a.shape[0]  # N + 3
        B = (L - 2) // k + 1
        full = np.zeros((B * k + 1,) + a.shape[1:], bool)  # (past the end: False, a window clipped there)
        full[:L] = a
        own = full[:B * k].reshape((B, k) + a.shape[1:]).any(axis=1)  # the windows' own k voxels
        if reach:
            own |= full[k::k]  # and the next window's first
        nz = np.moveaxis(own, 0, axis)
    return (~nz).astype(np.uint32)


class ZeroBlockCells:
    """:data:`ZERO_BLOCKS_NO_GATHER`'s view of a replay's cell lookup ``inner`` (the rows' :class:`~rcq.volume.lookup
    .DataLookup` or their :class:`~rcq.volume.packed.CellBricks`): :meth:`cell` is ``inner.cell``'s ``(v, base, w)``
    with v = 0 taken without its gathers in the blocks ``flags`` (:func:`zero_cell_blocks`) marks; the rest of the
    lookup is ``inner``'s."""

    def __init__(self, inner, rows, flags: np.ndarray | None, free=None):
        self.inner, self.res = inner, rows.res
        #: (review332, :data:`FREE_LANES_NO_GATHER`) the lanes (``mi.Bool``, the replay's) that read no value
        #: anywhere, or None
        self.free = free
        #: the blocks flagged (a number, for the record and the tests; 0 without flags)
        self.zero_blocks = 0 if flags is None else int(flags.sum())
        self.flags = None
        if flags is not None:
            self.shape = flags.shape  # (Bz, By, Bx)
            self.shift = int(ZERO_BLOCK).bit_length() - 1
            self.flags = mi.UInt32(np.ascontiguousarray(flags).ravel())

    def __getattr__(self, name):
        return getattr(self.__dict__["inner"], name)

    def zero(self, p):
        """Whether the sample at ``p`` takes v = +0 without gathers: its lane is one of :attr:`free`, or its cell
        lies in a flagged block (its lower corner's coordinates, the same :func:`~rcq.volume.lookup.clamped_cell`
        expression as the lookup's: Dr.Jit's value numbering forms it once)."""
        if self.flags is None:
            return self.free
        block = self._block(p)
        return block if self.free is None else block | self.free

    def _block(self, p):
        """Whether the cell of ``p`` lies in a flagged block."""
        idx = None
        for axis, stride in ((2, self.shape[1] * self.shape[2]), (1, self.shape[2]), (0, 1)):
            _, x0 = clamped_cell(p[axis], self.res[axis])
            term = (mi.UInt32(x0 + 1.0) >> self.shift) * stride
            idx = term if idx is None else idx + term
        return dr.gather(mi.UInt32, self.flags, idx) != 0

    def cell(self, p):
        inner = self.inner
        zero = self.zero(p)
        if isinstance(inner, CellBricks):
            w, lo, hi = inner.cell_terms(p)
            base = lo[0] + lo[1] + lo[2]
            args = (tuple(lo), tuple(hi), tuple(w))

            def value(lo, hi, w):
                return inner.cell_value(lo, hi, w)
        else:
            base, w = inner._cell(p)
            args = (base, tuple(w))

            def value(base, w):
                return _trilinear(inner._fetch, base, w, inner.strides)
        if ZERO_BLOCKS_BRANCH:
            v = dr.if_stmt(args, ~zero, value, lambda *_: mi.Float(0.0))
        else:
            v = self._masked(args, ~zero)
        return v, base, list(w)

    def _masked(self, args, keep):
        """The value by gathers masked to the lanes ``keep`` (:data:`ZERO_BLOCKS_BRANCH` off): 0 elsewhere."""
        inner = self.inner
        if isinstance(inner, CellBricks):
            lo, hi, (fx, fy, fz) = args

            def at(i, j, k):
                return dr.gather(mi.Float, inner.array, (hi[0] if i else lo[0]) + (hi[1] if j else lo[1])
                                 + (hi[2] if k else lo[2]), keep)

            return trilinear_at(at, fx, fy, fz)
        base, w = args
        return _trilinear(lambda i: dr.gather(mi.Float, inner.array, i, keep), base, w, inner.strides)


def physical_pair_index(pairs, base, dy: int, dz: int):
    """The pair (:data:`PHYSICAL_PAIRS`; ``pairs`` = (X, Xq, Y, nq): the padded row's length, the array's even row
    length, the padded grid's rows per plane and the array's floats a half) that holds the corners (x0, x0 + 1) of
    the cell at the padded grid's ``base`` on its row y0 + ``dy``, z0 + ``dz``: the row's voxel x0 at ``q`` of the
    even-row layout (``base`` plus one per row before it where X is odd), its pair ``q >> 1`` in the half of its
    parity; its float ``2 pair + ox`` is corner (ox, dy, dz)."""
    X, Xq, Y, nq = pairs
    q = base if Xq == X else base + base // X
    q = q + (dy * Xq + dz * Xq * Y)
    return (q >> 1) + (q & 1) * (nq // 2)


def physical_pair_sums(packed, pairs, n: int):
    """Per voxel v of the ``n``-voxel padded grid, the sum of its two floats of :data:`PHYSICAL_PAIRS`' array, q its
    place in the even-row layout: ``packed[q]`` in the even pairs' half (pair i holds voxels 2i, 2i + 1 at floats 2i,
    2i + 1) and ``packed[nq + q - 1]`` in the odd pairs' (pair i holds voxels 2i + 1, 2i + 2 at floats nq + 2i,
    nq + 2i + 1; voxel 0 is in none)."""
    return _pair_sum(packed, pairs, dr.arange(mi.UInt32, n))


def packet_mode():
    """LLVM: ``Expand`` (Dr.Jit writes packets only to per-thread copies there); elsewhere ``Auto``."""
    return dr.ReduceMode.Expand if _llvm() else dr.ReduceMode.Auto


def _array_x(values):
    """The dynamic array of Dr.Jit arrays (``ArrayXf`` of the variant's backend) that scatters as one packet."""
    return sys.modules[type(values[0]).__module__].ArrayXf(*values)


def corner_sums(packed, offsets, n: int):
    """Per voxel v of the padded grid, the sum over the corners k of the packed shares of the cell whose
    corner k it is: ``packed[8 (v - offsets[k]) + k]`` where ``v >= offsets[k]`` (cell bases are never
    negative)."""
    idx = dr.arange(mi.UInt32, n)
    total = mi.Float(0.0)
    for k, off in enumerate(offsets):
        total += dr.gather(mi.Float, packed, (idx - off) * 8 + k, idx >= off)
    return total


class CellMarks:
    r"""The bricks of :class:`~rcq.volume.packed.CellBricks` (``brick``\ :sup:`3` cells, its grid shifted by
    ``origin``) that a render's samples lie in (review160): :meth:`mark` inside the march's loop (the render of the
    rays whose gradient follows, :attr:`rcq.march.march.MarchPlan.marks`) stores 1 at the brick of the cell of each
    active sample's point, the cell :meth:`CellBricks.cell <rcq.volume.packed.CellBricks.cell>` takes for that
    point (:func:`~rcq.volume.lookup.clamped_cell`'s lower corner x0, c = x0 + 1), so the replay of those rays,
    which takes the same points bit for bit, flushes only into marked bricks. Plain stores of the same value (no
    reduction): a race between lanes writes 1 either way. :attr:`flags`: ``mi.UInt32``, one per brick."""

    def __init__(self, res, brick: int, origin: int):
        self.res, self.brick, self.origin = tuple(int(n) for n in res), brick, origin
        self.shift = brick.bit_length() - 1
        self.nb = CellBricks._bricks_per_axis(self.res, brick, origin)
        self.flags = dr.zeros(mi.UInt32, self.nb[0] * self.nb[1] * self.nb[2])

    def mark(self, p, active):
        self.store(self.index(p), active)

    def index(self, p):
        """The brick (its index in :attr:`flags`) of the cell of the point ``p``."""
        idx = mi.UInt32(0)
        stride = 1
        for axis in range(3):
            _, x0 = clamped_cell(p[axis], self.res[axis])
            q = mi.UInt32(x0 + float(1 + self.origin))  # c + origin, c = x0 + 1 in [0, N + 1]
            idx += (q >> self.shift) * stride
            stride *= self.nb[axis]
        return idx

    def store(self, idx, active):
        """Marks the bricks ``idx`` (:meth:`index`) where ``active``."""
        dr.scatter(self.flags, mi.UInt32(1), idx, active)


class CellSlots:
    r"""The compacted packed corner array of the replay by cells (review160): a slot of ``brick``\ :sup:`3`
    places (8 floats each; in pairs, :data:`PAIR_LAYOUT`, 2 (B + 1)^2 B floats a slot) for each brick of
    :class:`~rcq.volume.packed.CellBricks` that ``used`` names (the bricks a render of the same rays marked,
    :class:`CellMarks`: every cell a replayed sample lies in), none for the others.

    :attr:`table` (``mi.UInt32``, one entry per brick of the bricks' order): the brick's slot, or :attr:`NONE`
    (a sample there is masked out of the packet scatter: none where the marks came from the same samples);
    :attr:`places`: the compacted array's places (the slots allocated, :func:`slots_allocated`, times
    ``brick``\ :sup:`3`); :attr:`out_bricks`: the bricks whose voxels can receive a share (the slots' bricks and
    their neighbours one brick up along any axes: a voxel at place c is corner 1 of the cell at c - 1), which
    :func:`compact_corner_sums` visits."""

    NONE = 0xFFFFFFFF

    #: whether :meth:`resolve` is still to come (:class:`DeviceSlots`)
    deferred = False

    def __init__(self, bricks: CellBricks, used: np.ndarray):
        """``used``: (nbz, nby, nbx) bool, the bricks (in ``bricks``' order, x fastest) that get a slot."""
        self.bricks = bricks
        used = np.asarray(used, dtype=bool).reshape(tuple(bricks.nb[::-1]))
        self.count = int(used.sum())
        #: the slots the compacted array holds (:func:`slots_allocated`; :meth:`reserve`)
        self.allocated = slots_allocated(self.count)
        slot = np.full(used.size, self.NONE, np.uint32)
        slot[used.ravel()] = np.arange(self.count, dtype=np.uint32)
        self.table = mi.UInt32(slot)
        self._finish(used)
        dr.eval(self.table, self.out_bricks)

    def _finish(self, used):
        """:attr:`out_bricks`, :attr:`B3`, :attr:`places` and :attr:`fraction` from ``used`` (with :attr:`count`)."""
        bricks = self.bricks
        out = used.copy()
        for axis in range(3):  # one brick up along each axis, in turn (all 8 shifts in the end)
            shifted = np.zeros_like(out)
            dst, src = [slice(None)] * 3, [slice(None)] * 3
            dst[axis], src[axis] = slice(1, None), slice(None, -1)
            shifted[tuple(dst)] = out[tuple(src)]
            out |= shifted
        #: :attr:`out_bricks` on the host (numpy uint32): what :func:`clear_kept_gradient` compares
        self.out_bricks_host = np.flatnonzero(out.ravel()).astype(np.uint32)
        self.out_bricks = mi.UInt32(self.out_bricks_host)
        self.B3 = bricks.brick**3
        self.places = self.allocated * self.B3  # (the array as allocated)
        #: the fraction of the bricks that get a slot
        self.fraction = self.count / used.size

    def reserve(self, slots: int) -> None:
        """Allocate at least ``slots`` slots (the caller's largest before, review206: the array's size is a literal of
        the replay's kernel, so that it only grows), rounded as :func:`slots_allocated`; the slots handed out stay the
        same. Before the replay allocates the array."""
        self.allocated = slots_allocated(max(self.allocated, int(slots)))
        self.places = self.allocated * self.B3

    def pays(self, samples: float) -> bool:
        """Whether the compacted array (one copy per :func:`expand_copies`) fits :data:`PACKED_BUDGET` and about
        ``samples`` replayed samples pay for it (:data:`PACKED_SAMPLES_PER_FLOAT`), as :func:`packed_pays`; its
        cell-major size (8 floats a place) also with :data:`PAIR_LAYOUT` (the same path taken as before). Judged by
        the slots handed out, not by the array as :meth:`reserve` may have enlarged it (review206's floor, this
        renderer's largest, for one replay kernel: judged by it, a small grid's second gradient, its array 16 slots
        larger than it needs, went to AD's scatter-adds instead of the compact flush; tests/test_review203.py)."""
        return _slots_pay(self.count, self.B3, samples)

    def compact(self, place, active):
        """``(index, active)``: the compacted place of the cell at ``place`` (its brick's slot times the brick's
        places, plus its place within the brick, :meth:`slot_of`), and ``active`` where its brick has a slot."""
        slot, local, active = self.slot_of(place, active)
        return slot * self.B3 + local, active

    def slot_of(self, place, active):
        """``(slot, local, active)``: the slot of the brick of the cell at ``place``, the cell's place within the
        brick, and ``active`` where the brick has a slot (:data:`PAIR_LAYOUT`)."""
        slot = dr.gather(mi.UInt32, self.table, place >> (3 * self.bricks.shift), active)
        return slot, place & (self.B3 - 1), active & (slot != self.NONE)

    def floats(self) -> int:
        """The compacted array's floats as allocated: 8 per place (cell-major), or with :data:`PAIR_LAYOUT` 2 (B +
        1)^2 B per slot (B = the brick's edge: :func:`pair_places`)."""
        if PAIR_LAYOUT:
            B = self.bricks.brick
            return (self.places // self.B3) * 2 * (B + 1) ** 2 * B
        return 8 * self.places


def _slots_pay(slots: int, B3: int, samples: float) -> bool:
    """Whether a compacted array of ``slots`` slots of ``B3`` places, cell-major (8 floats a place, one copy per
    :func:`expand_copies`), fits :data:`PACKED_BUDGET` and about ``samples`` replayed samples pay for it
    (:data:`PACKED_SAMPLES_PER_FLOAT`): :meth:`CellSlots.pays` and :meth:`DeviceSlots.pays`."""
    floats = 8 * slots * B3 * expand_copies()
    return slots > 0 and 4 * floats <= PACKED_BUDGET and samples >= PACKED_SAMPLES_PER_FLOAT * floats


class DeviceSlots(CellSlots):
    r""":class:`CellSlots` whose table is formed on the device from the render's marks (review176): no read-back
    before the replay is traced, so its tracing overlaps the render's kernel (before, :class:`CellSlots` was built
    from the marks read back, which waited for that kernel with the host idle).

    A brick gets slot :math:`\sum_{b' < b} u_{b'}` (an exclusive prefix sum, ``dr.prefix_sum``: the order
    :class:`CellSlots` gives them) where it is marked (``flags``, :attr:`CellMarks.flags`) and ``allowed`` (the
    skip blocks' and opaque bricks, host bool), and that slot is under ``capacity`` (slots; the caller's, from this
    grid's gradients before); the compacted array holds ``capacity`` slots. :meth:`resolve` (after the replay is
    traced, before its shares are summed) reads the marks back and says whether every marked brick got a slot:
    where more were marked than ``capacity`` the replay dropped the shares of the bricks past it, and the caller
    replays again with :class:`CellSlots` of the marks (:attr:`count` then the bricks marked)."""

    deferred = True

    def __init__(self, bricks: CellBricks, flags, allowed: np.ndarray, capacity: int, allowed_device=None):
        self.bricks, self.flags, self.capacity = bricks, flags, int(capacity)
        self.allocated = slots_allocated(self.capacity)  # (the array's slots, at least the capacity: ROUND_SLOTS)
        self.allowed = np.asarray(allowed, dtype=bool).reshape(tuple(bricks.nb[::-1]))
        if allowed_device is None:
            allowed_device = mi.UInt32(self.allowed.ravel().astype(np.uint32))
        used = dr.select((flags != 0) & (allowed_device != 0), mi.UInt32(1), mi.UInt32(0))
        slot = dr.prefix_sum(used)
        # (the capacity opaque: a kernel input, not a literal; review206)
        self.table = dr.select((used != 0) & (slot < dr.opaque(mi.UInt32, self.capacity)), slot, mi.UInt32(self.NONE))
        self.B3 = bricks.brick**3
        self.places = self.allocated * self.B3
        self.count = None  # (known at resolve)
        self.out_bricks = None
        dr.schedule(self.table)

    def pays(self, samples: float) -> bool:
        """:meth:`CellSlots.pays` of ``capacity`` slots (the slots it can hand out; not the array as
        :meth:`reserve` may have enlarged it, as :meth:`CellSlots.pays`)."""
        return _slots_pay(self.capacity, self.B3, samples)

    def resolve(self) -> bool:
        """The marks read back (the render's kernel done): :attr:`count`, :attr:`out_bricks` and :attr:`fraction`
        as :class:`CellSlots` has them; False where more bricks were marked than the capacity holds (the replay's
        shares of those past it were dropped)."""
        used = (np.array(self.flags).reshape(self.allowed.shape) != 0) & self.allowed
        self.count = int(used.sum())
        if self.count > self.capacity:
            return False
        self.deferred = False
        self._finish(used)  # (places: the array as allocated)
        dr.eval(self.out_bricks)
        return True


def block_bricks(bricks: CellBricks, empty: np.ndarray, k: int) -> np.ndarray:
    r"""(nbz, nby, nbx) bool: the bricks of ``bricks`` (review160) with a cell in a block that the skip flags ``empty``
    ((BZ, BY, BX) bool, blocks of ``k`` voxels, :func:`rcq.march.skip.empty_blocks`) call non-empty.

    A block is empty when the TF's largest opacity over the values of its voxels and one voxel beyond it on every
    side (widened by float32's interpolation rounding) is 0, and there every sample's gradient is 0 for every
    parameter, the data included (:func:`rcq.march.skip.empty_blocks`, "Gradients": the opacity's and the colour's
    terms both carry a factor that is exactly 0). A cell's samples interpolate its eight corners only: along one axis
    the cell with lower corner x0 (in [-1, N], :func:`rcq.volume.lookup.clamped_cell`) reads voxels x0 and x0 + 1
    clamped into [0, N - 1], both within the support of block :math:`\lfloor \mathrm{clip}(x_0, 0, N - 1) / k
    \rfloor` (x0 in [kb, kb + k - 1] reads [kb, kb + k]; x0 = -1 and N the border voxel), whatever the sample's point.
    So a cell whose block is empty gets only zero shares, and a brick whose cells all lie in empty blocks needs no
    slot. The cell at c = x0 + 1 sits at place c + origin (:class:`~rcq.volume.packed.CellBricks`)."""
    res, B, nb = bricks.res, bricks.brick, bricks.nb
    nonempty = ~np.asarray(empty, dtype=bool)  # (BZ, BY, BX)
    maps = []
    for a in range(3):
        n = int(res[a])
        q = np.arange(nb[a] * B)  # the places along the axis
        c = q - bricks.origin  # the cell coordinate X0 - LO there (below 0: no cell)
        block = np.clip(c - 1, 0, n - 1) // k  # the block of the cell at c
        m = np.zeros((nb[a], nonempty.shape[2 - a]), bool)
        m[(q // B)[c >= 0], block[c >= 0]] = True
        maps.append(m)
    # each brick's cells in one block (origin B - 1, B dividing k): a look-up
    if all((m.sum(axis=1) == 1).all() for m in maps):
        bx, by, bz = (m.argmax(axis=1) for m in maps)
        return nonempty[bz[:, None, None], by[None, :, None], bx[None, None, :]]
    used = nonempty.astype(np.int64)
    for m, letters in zip(maps, ("zyx,Xx->zyX", "zyX,Yy->zYX", "zYX,Zz->ZYX"), strict=True):
        used = np.einsum(letters, used, m.astype(np.int64))
    return used > 0


def opaque_bricks(bricks: CellBricks, data: np.ndarray, tf) -> np.ndarray:
    r"""(nbz, nby, nbx) bool: the bricks of ``bricks`` (review160) whose cells' corners, ``data`` ((Z, Y, X) float32,
    the values the replay reads), span a value range where the TF (``tf.max_alpha_over``) has a nonzero opacity: the
    skip flags' rule (:func:`rcq.march.skip.empty_blocks`, with its widening by float32's interpolation rounding) on
    each brick's own cells instead of a block's voxels and one beyond, finer than :func:`block_bricks` (of the MNI
    scan's 39,156 bricks with a cell in a non-empty block, 33,600). Along one axis brick q's cells, c = x0 + 1 in
    [qB - origin, qB - origin + B - 1], read the voxels x0 and x0 + 1 clamped into [0, N - 1]: the voxels [qB - origin
    - 1, qB - origin + B - 1], whose range bounds every sample's value there; where the TF's opacity is 0 over it
    every share is 0 (:func:`block_bricks` says why). (A brick past the last cell reads the border voxel: it may count
    as opaque; no sample marks it.) Per axis a gather of the clamped voxels and B + 1 strided minima and maxima."""
    res, B, nb, o = bricks.res, bricks.brick, bricks.nb, bricks.origin
    lo = hi = np.asarray(data, dtype=np.float32)
    for a in range(3):
        ax, n, m = 2 - a, int(res[a]), int(nb[a])
        take = np.clip(np.arange(m * B + 1) - (o + 1), 0, n - 1)  # place p of the axis: voxel p - origin - 1
        out = []
        for arr, red in ((lo, np.minimum), (hi, np.maximum)):
            x = np.take(arr, take, axis=ax)
            part = [slice(None)] * 3
            part[ax] = slice(0, m * B, B)
            acc = x[tuple(part)].copy()
            for j in range(1, B + 1):  # brick q: the places qB .. qB + B
                part[ax] = slice(j, j + m * B, B)
                red(acc, x[tuple(part)], out=acc)
            out.append(acc)
        lo, hi = out
    mn, mx = lo.astype(np.float64), hi.astype(np.float64)
    margin = 5e-7 * np.maximum(np.abs(mx), np.abs(mn))
    return tf.max_alpha_over(mn - margin, mx + margin) > 0.0


def _place_coords(slots: CellSlots):
    """The places of :attr:`CellSlots.out_bricks`, a lane each: their coordinates c = X - LO per axis (x, y, z)."""
    br = slots.bricks
    B, s, B3, nb, o = br.brick, br.shift, slots.B3, br.nb, br.origin
    j = dr.arange(mi.UInt32, dr.width(slots.out_bricks) * B3)
    b = dr.gather(mi.UInt32, slots.out_bricks, j >> (3 * s))
    loc = j & (B3 - 1)
    # (wrapping below the origin: far above every grid, refused below)
    return ((b % nb[0]) * B + (loc & (B - 1)) - o, ((b // nb[0]) % nb[1]) * B + ((loc >> s) & (B - 1)) - o,
            (b // (nb[0] * nb[1])) * B + (loc >> (2 * s)) - o)


def _place_voxels(slots: CellSlots, coords):
    """``(idx, inside, interior)`` of the places at ``coords``: the (Z, Y, X) index of the voxel each copies, whether
    it is a place a corner takes, and whether it is that voxel's only place (an interior voxel's)."""
    inside, interior = mi.Bool(True), mi.Bool(True)
    vox = []
    for a, c in enumerate(coords):
        n = int(slots.bricks.res[a])
        inside &= c <= n + 2  # a place a corner takes (X <= N + PAD + 1; not one below the origin)
        interior &= (c >= 2) & (c <= n - 1)  # voxel c - 1 in [1, N - 2]: no other place copies it
        vox.append(mi.UInt32(dr.clip(mi.Int32(c) - 1, 0, n - 1)))  # X - PAD = c - 1, clipped
    X, Y, _ = (int(n) for n in slots.bricks.res)
    return (vox[2] * Y + vox[1]) * X + vox[0], inside, interior


#: (review204) the compacted packed array (:class:`CellSlots`) in pairs: per slot, for each of the brick's (B + 1)^2
#: rows of voxels along x (y and z from 0 to B, the brick's cells' corners) and each of its B cells along x, the two
#: floats of the corners x and x + 1; a sample writes four packets of two (its corners' rows y, y + 1 and z, z + 1)
#: instead of one of eight, and the cells of a brick that share a voxel's row share its floats. 200 floats a slot of
#: 4^3 instead of 512: Dr.Jit's two copies 15.2 MB instead of 38.9 on the MNI scan, their clearing and reduction that
#: much smaller. The same terms per voxel, added in another order (a row's float holds up to four cells' terms before
#: the corner sums add the rows up; tests/test_review204.py bounds the difference). Whether the array pays is still
#: judged by the cell-major size (:meth:`CellSlots.pays`: the same path taken). False: cell-major, 8 floats a place
#: (review160, the code before)
PAIR_LAYOUT = True


def pair_index(slots, slot, local, oy, oz):
    """The pair (:data:`PAIR_LAYOUT`) of the cell at ``local`` in the brick of ``slot`` that holds its corners (x0,
    x0 + 1) on the row y0 + ``oy``, z0 + ``oz``: ``slot (B + 1)^2 B + ((lz + oz)(B + 1) + ly + oy) B + lx``; its
    float ``2 pair + ox`` is corner (ox, oy, oz)."""
    B, sh = slots.bricks.brick, slots.bricks.shift
    lx, ly, lz = local & (B - 1), (local >> sh) & (B - 1), local >> (2 * sh)
    return slot * ((B + 1) ** 2 * B) + ((lz + oz) * (B + 1) + (ly + oy)) * B + lx


def pair_places(slots, slot, local):
    """``(oy, oz, pair)`` for the four rows of a cell's corners (:func:`pair_index`)."""
    return [(oy, oz, pair_index(slots, slot, local, oy, oz)) for oz in (0, 1) for oy in (0, 1)]


#: (review204) the kept gradient's array (:func:`compact_corner_sums`' ``kept``) cleared only where this gradient's sums
#: do not overwrite it: at the last call's bricks but those of this call's that hold no border place (the sums store,
#: not add, at every place of those whatever was there). A grid's steady gradients (the same marked bricks each time)
#: then clear only their bricks on the grid's border: none on the MNI scan, a kernel of 855,616 lanes less a gradient.
#: The clearing waits for the new places (in :func:`compact_corner_sums`, after the replay is traced) instead of running
#: before the replay. The same array bit for bit. False: every place of the last call cleared by a kernel of its own,
#: launched before the replay is traced (review176, the code before)
CLEAR_CHANGED_PLACES = True


def _border_bricks(geometry) -> np.ndarray:
    """(nbz * nby * nbx,) bool, read-only, the bricks of ``geometry`` (:class:`~rcq.volume.packed.CellBricks`' brick,
    origin, nb, res) with a place that copies a border voxel: along some axis a place c = q B - origin + j (j < B)
    with c <= 1 or c >= N (:func:`_place_voxels`' places that are not a voxel's only one). Kept per layout."""
    return _border_bricks_of(*_layout(geometry))


def _layout(geometry) -> tuple:
    """``(brick, origin, nb, res)`` of ``geometry`` as ints: what places its bricks' places on the grid."""
    return (int(geometry.brick), int(geometry.origin), tuple(int(n) for n in geometry.nb),
            tuple(int(n) for n in geometry.res))


@functools.lru_cache(maxsize=8)
def _border_bricks_of(brick: int, origin: int, nb: tuple, res: tuple) -> np.ndarray:
    per = []
    for a in range(3):
        lo = np.arange(nb[a]) * brick - origin
        per.append((lo <= 1) | (lo + brick - 1 >= res[a]))
    bx, by, bz = per
    out = (bz[:, None, None] | by[None, :, None] | bx[None, None, :]).ravel()
    out.flags.writeable = False
    return out


def _bricks_to_clear(last, slots) -> np.ndarray | None:
    """The bricks (numpy uint32) whose places :func:`clear_kept_gradient` clears before ``slots``' sums are written
    (:data:`CLEAR_CHANGED_PLACES`): the last call's (``last``) but ``slots``' out bricks with no place on the grid's
    border (a subset of the last call's, which the code before cleared); None (all of the last call's) where the two do
    not share a layout or a host copy is missing.

    Why these suffice: every nonzero entry of the array lies at a place of ``last`` (the sums write no other). A brick
    of ``slots`` with no border place has only places that are their voxel's only one (interior along every axis,
    :func:`_place_voxels`), and the sums store (not add) at each of them, 0 included: whatever the array held there is
    overwritten. Every other place of ``last`` is cleared: those of its bricks that ``slots`` leaves out, and those of
    its bricks that ``slots`` keeps with a border place (where the sums add to the border voxels, so each such voxel
    they reach that ``last`` wrote is zero first; one only ``slots``' new bricks reach held nothing)."""
    a, b = last.bricks, slots.bricks
    old, new = getattr(last, "out_bricks_host", None), getattr(slots, "out_bricks_host", None)
    if old is None or new is None or _layout(a) != _layout(b):
        return None
    border = _border_bricks(b)
    stored = np.zeros(border.size, bool)
    stored[new] = ~border[new]  # (overwritten by the sums' stores)
    return old[~stored[old]]


def clear_kept_gradient(kept: dict | None, res, slots=None):
    """The array :func:`compact_corner_sums` returned last (``kept``) with that call's places cleared, evaluated (a
    kernel of its own, before any new store), or None where there is none for a grid of ``res``. Idempotent: the
    cleared array is kept without its places, and a second call returns it as it is.

    ``slots`` (the places the sums are about to write; :func:`compact_corner_sums`, after the replay is traced) with
    :data:`CLEAR_CHANGED_PLACES`: only :func:`_bricks_to_clear`' bricks are cleared, and no kernel where there are
    none (the array then counts as cleared: only for the sums of ``slots`` that follow at once). ``slots`` None, or
    the switch off: every place of the last call (review176's clearing, which the renderer launches before the
    replay is traced where the switch is off; with it on the renderer does not call this: review222)."""
    last = None if kept is None else kept.get("slots")
    X, Y, Z = (int(n) for n in res)
    if kept is None or kept.get("out") is None or dr.width(kept["out"]) != X * Y * Z:
        return None
    out = kept["out"]
    if last is not None:
        if CLEAR_CHANGED_PLACES and slots is not None:
            todo = _bricks_to_clear(last, slots)
            if todo is not None:
                last = None if todo.size == 0 else SimpleNamespace(bricks=last.bricks, B3=last.B3,
                                                                   out_bricks=mi.UInt32(todo))
        if last is not None and dr.width(last.out_bricks) > 0:
            was, was_inside, _ = _place_voxels(last, _place_coords(last))
            dr.scatter(out, 0.0, was, was_inside)  # (every nonzero entry lies at one of the last call's places)
            dr.eval(out)
        kept.update(out=out, slots=None)
    return out


def compact_corner_sums(packed, slots: CellSlots, kept: dict | None = None):
    r"""The scene's (Z, Y, X) tensor's gradient from the compacted packed array (:class:`CellSlots`): per place
    of :attr:`CellSlots.out_bricks` (a voxel at padded coordinates X = c + LO), the sum over the corners k of the
    shares of the cell whose corner k it is, in :func:`corner_sums`' order and with
    :meth:`~rcq.volume.packed.CellBricks.corner_sums`' rule for which cells exist, the cells without a slot
    reading 0; then scatter-added to the voxel the padded place copies, :math:`\mathrm{clip}(X - PAD, 0, N - 1)`
    per axis (the edge padding's adjoint, :func:`rcq.volume.lookup.fold_padding`'s map: the border places add to
    the border voxel). No padded grid's gradient and no fold over it: only the slots' neighbourhood is visited.

    ``kept`` (a dict, the caller's, kept from one gradient to the next; review176): the tensor's gradient is written
    into the array the last call returned (``kept["out"]``), its last places cleared first (a kernel of their own:
    the slots' neighbourhood, not the whole tensor), instead of into a new array of zeros (a memset of the whole
    tensor, 35 MB on the MNI scan). Where anything else still holds that array (the user's gradient kept, AD's
    gradient not reset) Dr.Jit copies it before writing (a scatter's copy on write): the values held stay theirs."""
    br = slots.bricks
    coords = _place_coords(slots)
    axes = []
    for a, c in enumerate(coords):
        top = br.res[a] + PAD
        per = []
        for o in (0, 1):
            cc = c - o  # the cell's coordinate (wraps below 0: then far above top, refused)
            per.append((cc <= top - br.LO, br._term(cc, a)))
        axes.append(per)
    total = mi.Float(0.0)
    if PAIR_LAYOUT:  # (a voxel's row in the brick below along y or z only where the voxel is its brick's first there:
        # elsewhere the cell below shares the voxel's brick and row, whose float holds both cells' terms)
        first = [mi.Bool(True)] + [((c + br.origin) & (br.brick - 1)) == 0 for c in coords[1:]]
    for k in range(8):
        bits = (k & 1, (k >> 1) & 1, (k >> 2) & 1)
        (vx, tx), (vy, ty), (vz, tz) = (axes[a][bits[a]] for a in range(3))
        if PAIR_LAYOUT:
            valid = vx & vy & vz
            for a in (1, 2):
                if bits[a]:
                    valid &= first[a]
            slot, local, ok = slots.slot_of(tx + ty + tz, valid)
            total += dr.gather(mi.Float, packed, 2 * pair_index(slots, slot, local, bits[1], bits[2]) + bits[0], ok)
        else:
            idx, ok = slots.compact(tx + ty + tz, vx & vy & vz)
            total += dr.gather(mi.Float, packed, idx * 8 + k, ok)
    X, Y, Z = (int(n) for n in br.res)
    idx, inside, interior = _place_voxels(slots, coords)
    out = clear_kept_gradient(kept, br.res, slots)
    if out is None:
        out = dr.zeros(mi.Float, X * Y * Z)
    # an interior voxel's one place stores its sum; a border voxel's (2 or 3 places per axis) add up, atomically in
    # place (Local: not Expand, which Dr.Jit's Auto picks on the CPU below a million entries, whose per-thread copies
    # summed back over the target lost the plain stores beside them on two threads: measured, tests/test_review160.py)
    dr.scatter(out, total, idx, inside & interior)
    dr.scatter_reduce(dr.ReduceOp.Add, out, total, idx, inside & ~interior & (total != 0.0),
                      mode=dr.ReduceMode.Local)
    if kept is not None:  # (the places' geometry alone: not the slots' lookup, its bricks, nor their tables)
        br = slots.bricks
        geometry = SimpleNamespace(brick=br.brick, shift=br.shift, nb=tuple(br.nb), origin=br.origin,
                                   res=tuple(br.res))
        kept.update(out=out, slots=SimpleNamespace(bricks=geometry, B3=slots.B3, out_bricks=slots.out_bricks,
                                                   out_bricks_host=getattr(slots, "out_bricks_host", None)))
    return out


#: (review245) reverse mode's shadow walks (single scattering, physical mode): each shadow segment's optical depth
#: back-propagated by its corner shares written out (:class:`ShadowShares`): the segment's value read from the detached
#: lookup, its eight shares written as one packet into a cell-major array (``8 c + k``, :func:`corner_sums`; on LLVM
#: in ``Expand`` mode, :func:`packet_mode`) and the summed grid adjoint handed to the data's gradient once after the
#: replay, as the camera rays' :meth:`Replay.by_cells` does. The same terms as AD's, in another order and with other
#: roundings of each term (the class says why). False: the segment's depth recomputed attached and
#: ``dr.backward_from``'d inside the walk (:func:`rcq.march.scatter._segment_tau`; Dr.Jit's 8 scalar scatter-adds per
#: shadow lookup: the code before)
SHADOW_SHARES = True

#: (review252) the most memory (bytes) the shadow shares' packed array (:class:`ShadowShares`: 8 floats a padded voxel,
#: one copy per :func:`expand_copies`) may take, in place of :data:`PACKED_BUDGET`: past it, eight scalar scatter-adds
#: a segment (atomics into the padded grid's gradient). The shadow walks write some 100 segments a camera sample, and a
#: large grid missed the array: the blob of ``grad_albedo_cost.py`` under a sun, sigma_t.data, 64^2 at 4 spp, gradient /
#: forward at 128^3 (130^3 padded: 141 MB on 2 threads) 14.7 by the scalar scatter-adds, 4.2 by the packet; at 256^3
#: (1.10 GB) 17.8 and 4.2 (BENCHMARKS.md, "review252"). 2 GiB: a 256^3 grid on up to 3 threads, a 128^3 one on up
#: to 30. None: :data:`PACKED_BUDGET` (the code before)
SHADOW_PACKED_BUDGET = 2 << 30


def shadow_budget() -> int:
    """The bytes :class:`ShadowShares`' packed array may take (:data:`SHADOW_PACKED_BUDGET`, else
    :data:`PACKED_BUDGET`)."""
    return PACKED_BUDGET if SHADOW_PACKED_BUDGET is None else SHADOW_PACKED_BUDGET


class ShadowShares:
    r"""The shadow walks' data adjoint of one attached grid, by corner sums (:data:`SHADOW_SHARES`, review245).

    A shadow ray from a camera sample toward light (or environment direction) l has :math:`T_l = e^{-\sum_k
    \tau_k}`, :math:`\tau_k = \max(v_k, 0)\,s\,\ell_k`: :math:`v_k` the trilinear value at segment k's midpoint
    :math:`p_k` (unit-cube frame: the grid's ``to_local`` applied once to the ray, :func:`rcq.march.scatter
    ._shadow_frame`), s the medium's ``scale``, :math:`\ell_k = e_k - s_k` the segment's length (unit-cube units, the
    walk's own ``segments.bounds``). The replay's ``after(w_c)`` back-propagates :math:`w_c\cdot J` through it with
    the weight :math:`\omega = \partial(w_c\cdot J)/\partial\tau_k = -(w_c\cdot\varpi\,p\,E_l)\,T_l` (the same for
    every k of the ray; ``weight``). With the clamped lookup (:func:`rcq.volume.lookup.clamped_cell`: the cell's base
    :math:`b_k` in the padded grid and the fractions f), :math:`v_k = \sum_c W_c(f_k)\,D_{b_k + o_c}` over the eight
    corners c at offsets :math:`o_c` (:meth:`~rcq.volume.lookup.DataLookup.corner_offsets`), :math:`W_c` the products
    of :math:`f` or :math:`1 - f` per axis (:func:`~rcq.volume.lookup.corner_weights`: the nested lerps are
    multilinear, and their derivative in a corner is exactly that product), D the padded array, itself a gather of the
    scene's tensor (:meth:`~rcq.volume.lookup.DataLookup.attached`). So

    .. math::

        \frac{\partial(w_c\cdot J)}{\partial D_j} = \sum_k \omega\,[v_k \ge 0]\,s\,\ell_k
            \sum_c W_c(f_k)\,[b_k + o_c = j], \qquad
        \frac{\partial(w_c\cdot J)}{\partial s} = \sum_k \omega\,\max(v_k, 0)\,\ell_k .

    (:math:`[v_k \ge 0]`: the derivative from above at v = 0, :data:`rcq.optics.clamp.DENSITY_SLOPE_AT_ZERO`,
    review289; :math:`[v_k > 0]` with it off.) Dr.Jit's AD of ``backward_from(omega * tau_k)`` computes the same
    chain term by term: :func:`rcq.optics.clamp.density`'s derivative is that mask, the products' partials
    :math:`s\,\ell_k`, each lerp's partials :math:`1 - t` and t (formed as :math:`g - g t` and :math:`g t`), each
    gather's adjoint a scatter-add of its term into the padded array's gradient at :math:`b_k + o_c`. :meth:`add`
    writes term c of segment k at ``8 b_k + c`` (one packet), and :func:`corner_sums` gives padded element j the sum
    over c of the entries at ``8 (j - o_c) + c``: every term AD adds to j, no other. :meth:`finish` hands that
    padded gradient to D's gradient (the padding gather's adjoint, AD's or the renderer's explicit fold, takes it to
    the tensor) and the scale's sum to the attached scale, once. The terms differ from AD's by their roundings (a
    product of three factors and two more products here, AD's chain of five to six operations: a few float32 ulps
    each) and the sums by their order (Dr.Jit's per-thread copies): tests/test_review245.py bounds both. The
    returned depth is the forward's expression on the same values (the detached array), the same bits.

    Taken where the lookup is a float32 :class:`~rcq.volume.lookup.DataLookup` with clamped borders and trilinear
    filtering (:meth:`takes`; its corners are one base index plus offsets), attached (a gradient asked of its data);
    elsewhere (``repeat``, ``mirror``, ``nearest``) the walk keeps AD's back-propagation."""

    #: tests only: each segment writes its terms' magnitudes (``"abs"``), the segment's own |omega [v > 0] s l| for
    #: each corner of nonzero weight (``"segment"``: the scale of AD's lerp partials' roundings) or 1 per corner
    #: (``"count"``) in place of its terms, for a rounding bound (as :attr:`Replay.term_magnitude`)
    term_magnitude = None

    def __init__(self, lookup, scale=None):
        #: the attached lookup (its padded array receives the gradient) and its detached copy (the values read)
        self.lookup, self.rows = lookup, lookup.detached()
        #: the grid's attached scale (``Grid.scale_ad``), or None: its sum is kept where the walk's scale is it
        self.scale = scale if scale is not None and _attached(scale) else None
        self.n = dr.width(lookup.array)
        self.offsets = self.rows.corner_offsets()
        # (the packet array where it fits the budget with Expand's copies, shadow_budget; else 8 scalar scatter-adds,
        # no AD)
        self.packed = 4 * 8 * self.n * expand_copies() <= shadow_budget()
        self.sums = dr.zeros(mi.Float, 8 * self.n if self.packed else self.n)
        self.scale_sum = None if self.scale is None else dr.zeros(mi.Float, 1)

    @staticmethod
    def takes(lookup) -> bool:
        """Whether :data:`SHADOW_SHARES` applies to the attached ``lookup``."""
        return (SHADOW_SHARES and type(lookup) is DataLookup and lookup.format == "float32" and lookup.wrap == "clamp"
                and lookup.filter == "trilinear" and _attached(lookup.array))

    def add(self, p, weight, sigma_scale, length):
        """The detached optical depth of the segments of midpoints ``p`` (unit cube) and ``length``, their shares
        for the weight ``weight`` written (inside the walk's loop, which masks the scatters with its own lanes)."""
        v, base, w = self.rows.cell(p)
        tau = dr.maximum(v, 0.0) * dr.detach(sigma_scale) * length  # (_segment_tau's expression: its bits)
        self.write(v, base, w, weight, sigma_scale, length)
        return tau

    def write(self, v, base, w, weight, sigma_scale, length):
        """The shares of segments of value ``v`` in the cell ``base`` at fractions ``w`` (:meth:`add`'s lookup, or
        :func:`flush_kept`'s entries kept by the walk: review260) for the weight ``weight``."""
        scale = dr.detach(sigma_scale)
        gv = dr.select(density_slope(v), weight * scale * length, 0.0)  # (review289: [v >= 0])
        if self.term_magnitude == "count":
            terms = tuple(dr.select(wk != 0.0, 1.0, 0.0) for wk in corner_weights(w))
            write = mi.Bool(True)
        elif self.term_magnitude == "segment":
            terms = tuple(dr.select(wk != 0.0, dr.abs(gv), 0.0) for wk in corner_weights(w))
            write = gv != 0.0
        else:
            terms = folded_terms(gv, w) if SHADOW_FOLDED_TERMS else tuple(gv * wk for wk in corner_weights(w))
            if self.term_magnitude == "abs":
                terms = tuple(dr.abs(t) for t in terms)
            write = gv != 0.0
        if self.packed:
            dr.scatter_reduce(dr.ReduceOp.Add, self.sums, _array_x(terms), base, write, mode=packet_mode())
        else:
            for off, t in zip(self.offsets, terms, strict=True):
                dr.scatter_reduce(dr.ReduceOp.Add, self.sums, t, base + off, write & (t != 0.0))
        if sigma_scale is self.scale and self.scale is not None:  # the scale's share, one float (Local: per packet)
            dr.scatter_reduce(dr.ReduceOp.Add, self.scale_sum, weight * dr.maximum(v, 0.0) * length, mi.UInt32(0),
                              weight != 0.0, mode=dr.ReduceMode.Local)
        elif _attached(sigma_scale):  # another attached scale: AD's, for it alone
            with dr.resume_grad():
                dr.backward_from(weight * dr.detach(dr.maximum(v, 0.0) * length) * sigma_scale)

    def padded_gradient(self):
        """The padded grid's gradient of the shares written (per element j, :func:`corner_sums`)."""
        return corner_sums(self.sums, self.offsets, self.n) if self.packed else self.sums

    def finish(self) -> None:
        """The summed adjoint to the data's gradient (the padded array's: a leaf of its own, ``leaf_of``, is folded by
        the renderer after; else through its padding gather's adjoint now) and the scale's to the scale."""
        padded = self.padded_gradient()
        dr.eval(padded)
        with dr.resume_grad():
            dr.accum_grad(self.lookup.array, padded)
            if getattr(self.lookup, "leaf_of", None) is None:
                dr.enqueue(dr.ADMode.Backward, self.lookup.array)
                dr.traverse(dr.ADMode.Backward, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
            if self.scale_sum is not None:
                dr.backward_from(self.scale * self.scale_sum, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)


def folded_terms(gv, w):
    """The eight terms gv W_c of :func:`~rcq.volume.lookup.corner_weights`' corners (x fastest) as (w_x w_y) (gv
    w_z) (:data:`SHADOW_FOLDED_TERMS`): 14 multiplications."""
    fx, fy, fz = w
    gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
    lo, hi = gv * gz, gv * fz
    xy = (gx * gy, fx * gy, gx * fy, fx * fy)
    return tuple(q * lo for q in xy) + tuple(q * hi for q in xy)


def _attached(value) -> bool:
    """Whether ``value`` is attached to the AD graph (the replay runs with gradients suspended, where
    ``dr.grad_enabled`` says False)."""
    with dr.resume_grad():
        return dr.grad_enabled(value)


def attach_shadow_shares(grids) -> list:
    """:class:`ShadowShares` for each of ``grids`` (:class:`~rcq.volume.grid.Grid`) whose lookup :meth:`ShadowShares
    .takes`, set on the lookup as ``shadow_shares`` (what :func:`rcq.march.scatter._segment_tau` reads while the
    replay is traced; :func:`release_shadow_shares` takes it off). One per lookup, however many grids hold it."""
    out, seen = [], set()
    for g in grids:
        lookup = g.lookup
        if id(lookup) in seen or not ShadowShares.takes(lookup):
            continue
        seen.add(id(lookup))
        shares = ShadowShares(lookup, g.scale_ad)
        lookup.shadow_shares = shares
        out.append(shares)
    return out


def release_shadow_shares(shares) -> None:
    """The lookups of ``shares`` without their ``shadow_shares`` (after the replay is traced: the shares' sums are
    then in its kernel, :meth:`ShadowShares.finish` to come)."""
    for s in shares:
        s.lookup.__dict__.pop("shadow_shares", None)


#: (review260) reverse mode's shadow walks walked once (single scattering): the replay's walk for a sample's colour
#: keeps each segment's (midpoint, length, value) in Dr.Jit's per-lane local memory (:class:`KeptSegments`), and its
#: adjoint, once T_l is known (the weight -(w_c . alb p E_l) T_l multiplies every segment's share), writes the kept
#: segments' shares by :meth:`ShadowShares.write` in a loop over the entries (:func:`flush_kept`: no stepping, no
#: lookup, no ``ray_intersect``); a shadow ray of more than :data:`SHADOW_KEPT_SIZE` segments in some medium is walked
#: again as before, for that lane alone. The same terms as the second walk's, each the same bits; their sums in
#: another order only where the lanes of one packet differ in pieces or overflow (tests/test_review260.py). Measured
#: (BENCHMARKS.md, "review260"): on the blob of ``grad_albedo_cost.py`` under a sun the replay's kernel 33 -> 30 ms, the
#: gradient / forward render of sigma_t.data 3.13 -> 2.98 (0.93 to 0.96 of the two walks' time on review245's cases,
#: 0.94 at 128^3): the adjoint's packet scatter, done once a segment either way, is most of the shadow cost. False: the
#: adjoint walks each shadow ray a second time (the code before)
SHADOW_KEPT = True

#: (review260) the most entries of :data:`SHADOW_KEPT`'s local array (12 bytes each, per lane, shadow ray and medium):
#: each walk takes :func:`kept_size`'s, the power of two past the most segments its grid's box holds at its step, up to
#: this; a shadow ray of more segments in a medium falls back to the second walk (:func:`kept_within`). Measured on the
#: blob of ``grad_albedo_cost.py`` under a sun at 2 shadow samples a voxel (``benchmarks/review260_grad.py --count``):
#: up to 56 segments a ray at 24^3 (78 under the sky), 297 at 128^3 (mean 102), 593 at 256^3 (mean 203); a packet with
#: one lane past K walks again for it, so K must hold nearly every ray (128^3 at K = 128: a third of the rays past it,
#: the gradient no faster than the two walks; K = 384: 0.91 of them). 1024: 12 KiB a lane (LLVM: 192 KiB of stack
#: a packet of 16 and array)
SHADOW_KEPT_SIZE = 1024

#: (review273) :data:`SHADOW_KEPT`'s entries hold each segment's cell as the walk's lookup formed it (its base in the
#: padded grid, its fractions f), its length and its value (24 bytes an entry, three local arrays), and the flush
#: writes the shares from them: no cell formed again from the midpoint there. The walk's ``_cell`` of p = a + b t is
#: the lookup's own (``lookup.eval`` forms it on the same floats: Dr.Jit traces it once), and the flush's was the
#: same operations on the same floats, so the terms are the same bits and the sums in the same order: the gradient is
#: the switch off's bit for bit on one thread (tests/test_review273.py). Measured (BENCHMARKS.md, "review273"): the
#: shadow adjoint's cost was not its packet scatter-adds (the lanes' loads, adds and stores: 0.07 to 0.35 of it) but
#: the flush loop around them, of which forming each entry's cell and corner weights was a quarter to a third; the
#: replay's kernel about 0.92 of before under the sun and the sky (the median of 14 runs' paired medians, 0.885 to
#: 1.28, load 9 to 16), the gradient's CPU time 0.93 to 1.03. The local arrays take twice the stack of the 12-byte
#: entries (24 bytes x K x 16 lanes an array per packet on LLVM; on CUDA 24 bytes x K a thread). False: the entries
#: hold (t, length, value) and the flush forms each cell from p = a + b t (review260's, the code before)
SHADOW_KEPT_CELLS = True

#: (review284) where the walk's scale is not an attached one (the shadow shares need v only for [v > 0]), a kept
#: entry of :data:`SHADOW_KEPT_CELLS` holds its length times [v > 0] (``dr.select(v > 0, length, 0)``) in place of
#: the length and the value: two local arrays an entry, not three (20 bytes, not 24: a sixth less of the walk's stack,
#: 20 x K x 16 lanes a packet on LLVM), one local store less a segment in the walk, one read and one select less an
#: entry in the flush. gv = weight s (l [v > 0]) is then the switch off's select(v > 0, weight s l, 0) bit for bit
#: where v > 0, and a zero not written (``gv != 0``) elsewhere: the same terms in the same order, the gradient the
#: switch off's bit for bit on one thread (tests/test_review284.py). Not a measurable speed (BENCHMARKS.md,
#: "review284"): after LLVM's -O3 the flush loop is 226 x86 instructions either way (the scatter's 16 lanes most of
#: them) and the walk 154; kept for the memory, at no cost. False: the value kept and the select formed in the flush
#: (review273's, the code before)
SHADOW_KEPT_MASKED = True

#: (review284, tried, off) :meth:`ShadowShares.write`'s eight terms g_c = gv W_c formed as (gv w_z) (w_x w_y): the
#: two factors gv (1 - f_z) and gv f_z, the four products of the x and y weights, their eight products: 14
#: multiplications, where :func:`~rcq.volume.lookup.corner_weights` and gv W_c take 20. Each term is the same product
#: of four factors rounded three times either way, so it moves by at most 2 gamma_3 (6u) of itself and a voxel's sum
#: by (2 m_v + 5) u of its terms' magnitudes (tests/test_review284.py: measured 0.04 to 0.27 of that). Measured
#: (BENCHMARKS.md, "review284"): 6 of the flush loop's 226 x86 instructions (a packet iteration: the scatter's 16
#: lanes' tests, loads, adds and stores are some 130 of them), under the machine's noise; not worth a gradient's other
#: bits. True: the folded terms; False: gv * corner_weights(w) (the code before, shipped)
SHADOW_FOLDED_TERMS = False


def kept_size(grid, dt) -> int:
    """The entries of a shadow walk's local array through ``grid``'s box at the step ``dt`` (world units: a float or a
    Dr.Jit array of one value, read while the replay is traced): the power of two at or past the longest of the box's
    diagonals over the step plus 8 (a shape's or the media's pieces each round their count up), at least 16, at most
    :data:`SHADOW_KEPT_SIZE` (its own where the step cannot be read). Rays of more segments walk again
    (:func:`kept_within`), so the size is a speed, not a result."""
    cap = SHADOW_KEPT_SIZE
    try:
        step = float(dt[0]) if dr.is_array_v(dt) else float(dt)
        edges = np.asarray(grid.to_world, dtype=np.float64)[:3, :3]
    except (TypeError, ValueError, RuntimeError, AttributeError, IndexError):
        return cap
    diagonal = max(float(np.linalg.norm(edges @ np.array(s, dtype=np.float64)))
                   for s in ((1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)))
    if not (step > 0.0 and np.isfinite(diagonal)):
        return cap
    need = int(np.ceil(diagonal / step)) + 8
    return max(min(cap, 1 << (need - 1).bit_length()), min(cap, 16))


class KeptFrame:
    """What :func:`flush_kept` needs of a shadow ray's medium besides its entries, held by reference (not Dr.Jit loop
    state: the walk's loops carry :class:`KeptSegments`' arrays, not these): the medium's :class:`ShadowShares`, the
    ray's unit-cube origin ``a`` and direction ``b`` (the walk's ``_shadow_frame``) and the walk's ``sigma_scale``
    (the same object: :meth:`ShadowShares.write` tells the attached scale by identity), the array's ``size``
    (:func:`kept_size`) and ``cells``, whether the entries hold their cells (:data:`SHADOW_KEPT_CELLS` when they were
    allocated)."""

    def __init__(self, shares, a, b, scale, size, cells=False, masked=False):
        self.shares, self.a, self.b, self.scale, self.size, self.cells = shares, a, b, scale, size, cells
        #: the entries hold l [v > 0] in place of l and v (:data:`SHADOW_KEPT_MASKED`, with ``cells``)
        self.masked = masked


@dataclass(eq=False)
class KeptSegments:  # (not frozen: Dr.Jit's loops rebuild the dataclasses they traverse)
    """One shadow ray's segments in one medium, kept by its walk (:data:`SHADOW_KEPT`): ``entries`` (``dr.Local``,
    :func:`kept_size` of them: with ``frame.cells`` (:data:`SHADOW_KEPT_CELLS`) three arrays, of ``mi.Vector4f`` (the
    cell's fractions f and the segment's length), ``mi.Float`` (its value v) and ``mi.UInt32`` (the cell's base in
    the padded grid), with ``frame.masked`` (:data:`SHADOW_KEPT_MASKED`) the first holding l [v > 0] for the length
    and the second None; else one of ``mi.Vector3f``: the segment's midpoint t, its length, its value v), ``count``
    (``mi.UInt32``: the segments walked, kept or not) and ``frame`` (:class:`KeptFrame`)."""

    entries: object
    count: object
    frame: object


def kept_segments(lookup, a, b, sigma_scale, size: int):
    """A :class:`KeptSegments` of ``size`` entries (:func:`kept_size`) for a shadow walk through the attached ``lookup``
    (with ``shadow_shares``: the replay's, :func:`attach_shadow_shares`) in the frame ``(a, b)``; None where
    :data:`SHADOW_KEPT` is off or the lookup writes no shares (the walk's adjoint is then its second walk: AD's, or
    nothing for a detached lookup)."""
    shares = getattr(lookup, "shadow_shares", None)
    if not SHADOW_KEPT or shares is None:
        return None
    # (the count as wide as the rays, not a literal 0: drjit-core 1.5 writes a local array at an index of size 1 as
    # one uniform for the packet, the largest of its lanes' (``jitc_llvm_render_array_write``), and a loop variable
    # begun from a literal keeps that size: the lanes of a shape's or the media's walk, whose counts part at their
    # pieces, wrote over each other's entries; checked: benchmarks/review260_local.py --pieces)
    cells = bool(SHADOW_KEPT_CELLS)
    # (SHADOW_KEPT_MASKED: the value is needed for [v > 0] alone where the scale is not attached)
    masked = cells and bool(SHADOW_KEPT_MASKED) and not _attached(sigma_scale)
    if masked:  # (entries[1] None: the base stays entries[2], as with the value kept)
        entries = (dr.alloc_local(mi.Vector4f, size), None, dr.alloc_local(mi.UInt32, size))
    elif cells:
        entries = (dr.alloc_local(mi.Vector4f, size), dr.alloc_local(mi.Float, size), dr.alloc_local(mi.UInt32, size))
    else:
        entries = dr.alloc_local(mi.Vector3f, size)
    return KeptSegments(entries, dr.zeros(mi.UInt32, dr.width(a)),
                        KeptFrame(shares, a, b, sigma_scale, size, cells, masked))


def walks_again(lookup) -> bool:
    """Whether a shadow walk through ``lookup`` without :class:`KeptSegments` (no shares) has an adjoint of its own:
    all but a :class:`~rcq.volume.lookup.DataLookup` (or its bricked :class:`~rcq.volume.packed.PackedLookup`) of a
    detached array (a medium not asked) are taken to."""
    return getattr(lookup, "shadow_shares", None) is None and not (isinstance(lookup, DataLookup)
                                                                  and not _attached(lookup.array))


def keep_segment(kept: KeptSegments, mid, length, v) -> KeptSegments:
    """``kept`` with the segment of midpoint ``mid`` (the walk's t), ``length`` and value ``v`` appended where there
    is room (inside the walk's loop, which masks the write with its lanes); counted either way. With ``frame.cells``
    the entry holds the cell of p = a + b t (:data:`SHADOW_KEPT_CELLS`: the lookup's ``_cell`` of the walk's own
    point, which its ``eval`` formed) in place of t."""
    frame = kept.frame
    n = frame.size
    at, room = dr.minimum(kept.count, n - 1), kept.count < n
    if frame.masked:  # (SHADOW_KEPT_MASKED: l [v > 0], the cell)
        base, w = frame.shares.rows._cell(frame.a + frame.b * mid)
        kept.entries[0].write(mi.Vector4f(w[0], w[1], w[2], dr.select(density_slope(v), length, 0.0)), at, room)
        kept.entries[2].write(base, at, room)
    elif frame.cells:
        base, w = frame.shares.rows._cell(frame.a + frame.b * mid)
        kept.entries[0].write(mi.Vector4f(w[0], w[1], w[2], length), at, room)
        kept.entries[1].write(v, at, room)
        kept.entries[2].write(base, at, room)
    else:
        kept.entries.write(mi.Vector3f(mid, length, v), at, room)
    kept.count = kept.count + 1
    return kept


def kept_within(kept) -> mi.Bool:
    """The lanes of whose shadow ray every medium's segments were all kept (``kept``: a :class:`KeptSegments` or a
    tuple of them and None)."""
    out = mi.Bool(True)
    for k in (kept if isinstance(kept, tuple) else (kept,)):
        if k is not None:
            out &= k.count <= k.frame.size
    return out


@dr.syntax
def _flush_one(kept: KeptSegments, weight, active):
    """The shares of ``kept``'s entries for ``weight`` on the ``active`` lanes (:func:`flush_kept`)."""
    frame = kept.frame
    shares, a, b = frame.shares, frame.a, frame.b
    n = kept.count
    i = mi.UInt32(0)
    go = mi.Bool(active) & (n > 0)
    while dr.hint(go, label="rcq_shadow_kept"):
        if dr.hint(frame.masked, mode="scalar"):  # (SHADOW_KEPT_MASKED: l [v > 0] stands for v and l)
            c = kept.entries[0].read(i)
            shares.write(c[3], kept.entries[2].read(i), (c[0], c[1], c[2]), weight, frame.scale, c[3])
        elif dr.hint(frame.cells, mode="scalar"):  # (SHADOW_KEPT_CELLS: the walk's cell, kept)
            c = kept.entries[0].read(i)
            shares.write(kept.entries[1].read(i), kept.entries[2].read(i), (c[0], c[1], c[2]), weight, frame.scale,
                         c[3])
        else:
            e = kept.entries.read(i)
            base, w = shares.rows._cell(a + b * e[0])  # (the walk's p = a + b t: the same bits, no lookup)
            shares.write(e[2], base, w, weight, frame.scale, e[1])
        i += 1
        go &= i < n


def flush_kept(kept, weight):
    """The shadow adjoint of the lanes :func:`kept_within` ``kept`` (one medium's :class:`KeptSegments` or a tuple,
    as the walk returned them) for the ray's ``weight``, by their entries; the mask of the lanes whose ray must be
    walked again (some medium's segments past its :func:`kept_size`)."""
    within = kept_within(kept)
    for k in (kept if isinstance(kept, tuple) else (kept,)):
        if k is not None:
            _flush_one(k, weight, within)
    return ~within
