r"""The linear TF's explicit adjoint: the control points' gradient summed per segment of the TF in registers.

The replay (:mod:`rcq.march.adjoint`) gives each sample i the detached weights
:math:`w_c = \delta C\,T_i a_i` (colour) and :math:`w_\tau = \delta C\cdot(T_{i+1}
c_i - R_i) - \delta T\,T_N` (optical depth), so that the loss's derivative with
respect to anything the sample depends on is that of :math:`w_\tau\,\min(\tau_i,
\tau_{max}) + w_c\cdot c_i`. Through Dr.Jit's AD (the AD path) that costs a
``dr.backward_from`` per sample and eight scatter-adds (the adjoints of the TF
lookup's eight gathers) into the K-entry arrays. Here the chain is written out.

**The chain.** Post-classified, a sample of value v falls in the TF segment k
(:math:`x_k \le v < x_{k+1}`, :meth:`~rcq.optics.transfer.LinearTF.lookup_arrays`;
``k1 = min(k + 1, K - 1)``) with weight t in [0, 1]:

.. math::

    \hat c = c_k + (c_{k1} - c_k)\,t,\quad c = \operatorname{clip}(\hat c, 0, 1),\quad
    \hat a = a_k + (a_{k1} - a_k)\,t,\quad \alpha = \operatorname{clip}(\hat a, 0, 1),

shaded (Phong) :math:`c' = c\,m + s` (:func:`~rcq.optics.shade.blinn_phong_factors`;
m and s do not depend on the TF; unshaded m = 1, s = 0), and the opacity
corrected for the step, :math:`\tau = -\ln(1-\alpha)\,r` with :math:`r = \ell/h`
(1 without opacity correction). Hence

.. math::

    \frac{\partial\mathcal L}{\partial \hat c} = w_c\,m\,[0 < \hat c \le 1],\qquad
    \frac{\partial\mathcal L}{\partial \hat a} = w_\tau\,[\tau \le \tau_{max}]\;
        \frac{r\,[0 < \hat a < 1]}{1 - \alpha},

and :math:`\partial\hat c/\partial c_k = 1 - t`, :math:`\partial\hat c/\partial
c_{k1} = t` (the same for a). The brackets are Dr.Jit's derivatives of its
clips, which the AD path takes: ``clip(x, 0, 1) = minimum(maximum(x, 0), 1)``
passes the derivative where :math:`0 < x \le 1` (a tie of ``maximum`` gives it to
the constant, of ``minimum`` to x; measured); :func:`~rcq.optics.opacity.neg_log1m`
clips again (the same bracket), selects the constant ``TAU_MAX`` where
:math:`\alpha \ge 1` (derivative 0, hence :math:`\hat a < 1`) and is
:math:`1/(1-\alpha)` elsewhere: its series below 1/16 differentiates to
:math:`\sum_{j<7} \alpha^j = (1 - \alpha^7)/(1-\alpha)`, within
:math:`\alpha^7 < 2^{-28}` of it, below float32 rounding; the replay's
``min(tau, TAU_MAX)`` passes the derivative where :math:`\tau \le \tau_{max}`.
So a sample exactly at opacity 0 contributes nothing to the opacities, as
through AD.

**Summed per TF segment.** The eight partials (:math:`c_k` rgb, :math:`a_k`,
:math:`c_{k1}` rgb, :math:`a_{k1}`) are added in registers while a ray's k stays
the same and scatter-added (:attr:`TFAdjoint.grad`, four entries per point:
r, g, b, alpha) when it changes and at the end: the same terms as the AD
path's, summed in another order (and :math:`g(1-t)` where AD forms
:math:`g - g\,t`), equal to float32 rounding. A ray's values change slowly
against the TF's spacing (f samples per voxel), so most samples add in
registers; :meth:`rcq.march.adjoint.Replay.by_cells` does the same for the
grid's corners in physical mode.

**One pass** (post-classified; :attr:`rcq.renderer.VolumeRenderer.tf_one_pass`). The replay needs the
ray's final state only through :math:`R_i = C - C_{\le i}` and :math:`T_N` in :math:`w_\tau`, which is
affine in them: with :math:`D_i = \delta C\cdot C_{\le i}`,

.. math::

    w_\tau = \underbrace{\delta C\cdot T_{i+1} c_i + D_i}_{P_i}
        - \underbrace{(D_N + \delta T\,T_N)}_{Q},

:math:`P_i` known as the march goes and Q a number per ray, known at its end. So an opacity point's
gradient from one ray is :math:`\sum_i (P_i - Q)\,q_i = U - Q\,V` with :math:`U = \sum_i P_i q_i`,
:math:`V = \sum_i q_i` (:math:`q_i` the sample's factor :math:`[\tau \le \tau_{max}]\,r\,[0 < \hat a <
1]/(1-\alpha)` times the point's weight 1 - t or t). The march sums U and V per run of a TF segment,
as it sums the colours' partials (which need only :math:`w_c`, known as it goes), adds them to the ray's
own row (two float64 per ray and point, no two lanes writing one entry: a non-atomic add), and after the
march each point takes :math:`\sum_{rays} (U - Q V)`: no primal march before the replay (measured:
BENCHMARKS.md, "One pass").

*Stability.* U and :math:`Q V` are each about :math:`C \sum q`, and their difference can be far smaller
(a ray's late samples, whose :math:`w_\tau` is :math:`O(T_{i+1})`), so U, V, D and Q are float64:
:math:`D_i` adds the float32 products :math:`\delta C\cdot(T_i a_i c_i)` (each within 3 float32
roundings of itself, the compensated colour sum's error structure: relative to each term, not to C), and
the rest is float64 arithmetic, whose rounding, :math:`2^{-52}(|P_i| + |Q|)\,q_i` per sample, stays
below the float32 rounding of the two-pass :math:`w_\tau` wherever :math:`|w_\tau| > 2^{-28}(|P_i| +
|Q|)`, and in all below :math:`2^{-51}(\|\delta C\|_1 c_{max} + |\delta T|)\sum_i q_i` per ray (:math:`|P_i|,
|Q| \le \|\delta C\|_1 c_{max} + |\delta T|`, since :math:`T_{i+1} c_i + C_{\le i} \le c_{max}`
channel by channel). Nothing is divided (DiffDVR's
inversion divides by :math:`1 - \alpha`). The rows cost 16 K bytes per ray (K points). From
:attr:`TFAdjoint.MASKED_FROM` points (off by default: measured slower than zeroing on a CPU) they are not
zeroed: a ray keeps a 64-bit mask of the points
whose rows it has written, stores a row where it writes it first and adds after, and the sum over rays
reads the written rows alone (the same adds in the same order: the zeroed rows' bits). Above
:attr:`TFAdjoint.MASKED_ROWS` (64) points, or above
:attr:`~rcq.renderer.VolumeRenderer.tf_one_pass_bytes` of rows, the renderer keeps two passes (zeroing
and summing the rows of 128 points cost more than the primal march). Tested against the
AD replay to the same bound as two passes, on near-opaque rays (T below float32's smallest normal) and
fog (``tests/test_gradients_tf_explicit.py``, ``tests/test_tf_one_pass.py``).

The linear TF takes this path, with the TF's colours or opacities asked and
nothing else but the Phong coefficients (the renderer decides,
:attr:`rcq.renderer.VolumeRenderer.tf_explicit`). Post-classified, the Phong
coefficients' share goes through AD: the shaded colour is computed with them
attached (the TF's colour detached) and :math:`w_c\cdot c'` back-propagated
per sample, as the AD path does for everything. Pre-classified (trilinear,
clamped borders; :class:`PreAdjoint`), the replay gathers the classified
grid's gradient per cell (its 8 corners' r, g, b, alpha in registers) and,
with the TF's arrays alone asked, carries each corner's share through the
voxel's classification to the TF's points when the ray leaves the cell
(:attr:`PreAdjoint.direct`, :func:`voxel_segments`: unshaded, with Phong's
factors, or Goss's opacity weighting unshaded); else (the Phong coefficients
asked too) it scatter-adds the classified grid's gradient and the
classification carries it by AD. The rest (Goss with Phong, other borders,
the grid's data, the medium's scale) keeps the AD path.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from rcq.march.adjoint import PACKED_BUDGET, colour_weight, expand_copies, packet_mode, segment_weights
from rcq.optics.opacity import TAU_MAX, neg_log1m
from rcq.optics.shade import blinn_phong_factors, view_vector
from rcq.volume.channels import scatter_channels
from rcq.volume.classify import voxel_values
from rcq.volume.gradient import gradient
from rcq.volume.lookup import PAD, ChannelLookup, corner_weights
from rcq.volume.preintegrate import OPAQUE_SWITCH, _corner_indices, _depth_terms, depth_shares

NO_SEGMENT = 0xFFFFFFFF


@dataclass
class RunState:
    """The replay's loop state with an explicit adjoint: the compositing state, the run's key (the TF
    segment the ray's last sample fell in, or the cell it lay in: its base index in the padded grid;
    ``NO_SEGMENT`` before the first) and the partials gathered while the key stays the same."""

    inner: object
    key: mi.UInt32
    g: tuple


@dataclass
class OnePassState(RunState):
    r""":class:`RunState` and, in one pass, :math:`D_i = \delta C\cdot C_{\le i}` summed in float64 and
    the ray's mask of the TF points whose rows it has written (``UInt64``, K <= 64; else None)."""

    D: object = None
    touched: object = None


class _RunSums:
    """What both explicit adjoints share: the loop state's wrapping, the flush at the end, the compositor
    seen through :class:`RunState` and the scatter-adds' mode. A subclass sets :attr:`PARTS` and
    ``_flush(key, g, active)``."""

    #: how the scatter-adds run; None: Expand on the CPU (a copy of the target per thread, where a point's
    #: or corner's four entries go as one packet scatter-add, ``dr.JitFlag.PacketOps``), Dr.Jit's choice on
    #: the GPU (atomics)
    reduce_mode = None
    PARTS = 0

    def _mode(self):
        return packet_mode() if self.reduce_mode is None else self.reduce_mode

    def wrap(self, acc):
        n = dr.width(acc.tau)
        return RunState(acc, dr.full(mi.UInt32, NO_SEGMENT, n), tuple(dr.zeros(mi.Float, n) for _ in range(self.PARTS)))

    def unwrap(self, state):
        self._flush(state.key, state.g, state.key != NO_SEGMENT)
        return state.inner

    def compositor(self, comp):
        return _TFCompositor(comp)

    def _add(self, state, new, key, parts, drop=None, touched=None):
        """The next loop state: the sample's ``parts`` added to the run's sums while ``key`` stays the same,
        the sums flushed and restarted where it changes (``drop``, default :attr:`drop`, and ``absolute``: the
        tests' hooks). With ``touched`` (the one pass's mask of written rows), ``(state, touched)``."""
        drop = self.drop if drop is None else drop
        if drop is not None and drop >= 0:
            parts[drop] = mi.Float(0.0)
        if self.absolute:
            parts = [dr.abs(pj) for pj in parts]
        same = key == state.key
        flushed = self._flush(state.key, state.g, ~same & (state.key != NO_SEGMENT), touched)
        g = tuple(dr.select(same, gj, 0.0) + pj for gj, pj in zip(state.g, parts, strict=True))
        return RunState(new, key, g) if touched is None else (RunState(new, key, g), flushed)


def _color_alpha(grad, K: int):
    """A TF's gradient (4K entries: r, g, b, alpha of each point, float32 or float64) as ``(mi.Color3f,
    mi.Float)`` of K entries each."""
    i = dr.arange(mi.UInt32, K) * 4
    g = [mi.Float(dr.gather(type(grad), grad, i + j)) for j in range(4)]
    return mi.Color3f(g[0], g[1], g[2]), g[3]


class _TFCompositor:
    """The compositor seen through :class:`RunState` (the loop's ``alive`` reads the compositing state)."""

    def __init__(self, comp):
        self.comp, self.reverse, self.uses_alpha = comp, comp.reverse, comp.uses_alpha

    def alive(self, state):
        return self.comp.alive(state.inner)


def explicit_classifier(grid, opts, lights, tf, color, alpha):
    r"""The post classifier of :mod:`rcq.volume.classify` on the linear TF ``tf`` with the colours and
    opacities ``color``, ``alpha`` (detached here), with ``explicit(p, x, V) -> (colour, alpha, (k, k1,
    t, dc, da))`` (and ``explicit_value(v)``, the same of a value read ahead, where no gradient is
    needed): ``dc`` = :math:`\partial c'/\partial\hat c` (colour), ``da`` = :math:`\partial
    (-\ln(1-\alpha))/\partial\hat a` (see the module docstring). The same arithmetic as the
    primal's classifier: the same bits."""
    color, alpha = dr.detach(color), dr.detach(alpha)
    tex, res = grid.lookup, grid.resolution
    A = grid.to_local[:3, :3].tolist()
    need_g = opts.needs_gradient
    phong = opts.phong if opts.shading == "phong" else None

    def explicit(p, x, V):
        if need_g:
            v, g = gradient(tex, p, res, A, with_value=True)
        else:
            v, g = tex.eval(p)[0], None
        return of_value(v, g, x, V)

    def of_value(v, g=None, x=None, V=None):
        k, k1, t, raw_c, raw_a = tf.lookup_arrays(v, color, alpha)
        c, a = dr.clip(raw_c, 0.0, 1.0), dr.clip(raw_a, 0.0, 1.0)
        m = 1.0
        if phong is not None:
            m, s = blinn_phong_factors(g, V, x, lights, phong)
            c = c * m
            if s is not None:
                c += s
        dc = dr.select((raw_c > 0.0) & (raw_c <= 1.0), dr.detach(m), 0.0)
        da = dr.select((raw_a > 0.0) & (raw_a < 1.0), dr.rcp(1.0 - a), 0.0)
        return c, a, (k, k1, t, dc, da)

    def classify(p, x, V):
        c, a, _ = explicit(p, x, V)
        return c, a

    if not need_g:  # the march may read the value one sample ahead (rcq.march.march): the TF of v is all
        classify.explicit_value = of_value
        classify.from_value = lambda v: of_value(v)[:2]
    classify.explicit = explicit
    return classify


class TFAdjoint(_RunSums):
    """The explicit adjoint's host side (not loop state): :attr:`grad` (``mi.Float``, 4K entries: r, g,
    b, alpha of each point) receives the gradient."""

    PARTS = 8

    def __init__(self, K: int, drop: int | None = None, absolute: bool = False, one_pass: bool = False,
                 drop_q: bool = False, alpha: bool = True):
        self.K = K
        #: tests only: sum the terms' magnitudes instead (the scale of a tolerance)
        self.absolute = absolute
        self.grad = dr.zeros(mi.Float, 4 * K)
        #: tests only: the partial (0-7: c_k rgb, a_k, c_k1 rgb, a_k1) left out, to show the tests see it
        self.drop = drop
        #: no primal march before this one (see "One pass" in the module docstring)
        self.one_pass = one_pass
        if one_pass and absolute:
            raise ValueError("TFAdjoint: the terms' magnitudes are the two-pass adjoint's (absolute=True)")
        #: tests only (one pass): the final state's share Q left out
        self.drop_q = drop_q
        #: the opacities' gradient wanted (one pass without it: no rows, the colours' weights need none)
        self.alpha = alpha
        self.PARTS = (10 if alpha else 6) if one_pass else 8

    @staticmethod
    def rows_bytes(K: int, rays: int) -> int:
        """The one-pass adjoint's per-ray rows (two float64 per ray and point)."""
        return 16 * K * rays

    #: from MASKED_FROM to MASKED_ROWS TF points the one pass's rows are not zeroed: each ray keeps a 64-bit
    #: mask of the points whose rows it has written, stores where it writes a row first and adds after, and
    #: the sum over rays reads its written rows alone. Off by default (MASKED_FROM above MASKED_ROWS): on an
    #: idle 2-core CPU the mask's per-sample test and its evaluation of the loop's state before the last
    #: flush cost more than zeroing the rows (MNI, 256^2, 64 points, unshaded: 3.23 forward renders against
    #: 2.99 zeroed, alternated 15 times; Phong 2.67 against 2.63; 48 points 3.54 against 2.93; BENCHMARKS.md,
    #: "Rows without zeroing"). Kept, tested bit for bit against zeroed rows, for devices where a memset of
    #: the rows is dearer than the mask (set MASKED_FROM, e.g. 40)
    MASKED_FROM, MASKED_ROWS = 65, 64

    def _masked(self) -> bool:
        return self.one_pass and self.alpha and self.MASKED_FROM <= self.K <= self.MASKED_ROWS

    def _new_rows(self, F64, size: int):
        """The one pass's rows: uninitialised where the mask says which are written, else zeros."""
        return dr.empty(F64, size) if self._masked() else dr.zeros(F64, size)

    def wrap(self, acc):
        if not self.one_pass:
            return super().wrap(acc)
        n = dr.width(acc.tau)
        F64 = dr.float64_array_t(mi.Float)
        self.n, self.ray = n, dr.arange(mi.UInt32, n)
        # (U, V) of point k and ray r at 2 (k n + r); masked, only the rows a ray has written are read
        self.rows = None
        touched = None
        if self.alpha:
            self.rows = self._new_rows(F64, 2 * self.K * n)
        if self._masked():
            touched = dr.zeros(dr.uint64_array_t(mi.UInt32), n)
        g = [dr.zeros(F64 if j in (3, 7, 8, 9) and self.alpha else mi.Float, n) for j in range(self.PARTS)]
        return OnePassState(acc, dr.full(mi.UInt32, NO_SEGMENT, n), tuple(g), dr.zeros(F64, n), touched)

    def unwrap(self, state):
        if not self._masked():
            acc = super().unwrap(state)
        else:  # the last run's flush, through the mask (the loop's state evaluated first, with its scatters)
            dr.eval(state)
            acc = state.inner
            state = OnePassState(acc, state.key, state.g, state.D,
                                 self._flush(state.key, state.g, state.key != NO_SEGMENT, state.touched))
        if self.one_pass and self.alpha:  # the opacities' share: sum over rays of U - Q V, per point
            F64 = dr.float64_array_t(mi.Float)
            Q = F64(0.0) if self.drop_q else state.D + F64(self.replay.dT) * F64(acc.transmittance())
            dr.eval(Q, self.rows, state.touched)  # the loop's outputs and its scatters in one kernel
            j = dr.arange(mi.UInt32, self.K * self.n)  # entry (k, r): k n + r
            i = j * 2
            valid = True
            if state.touched is not None:  # a row the ray never wrote holds whatever the memory held
                U64 = dr.uint64_array_t(mi.UInt32)
                k = U64(dr.repeat(dr.arange(mi.UInt32, self.K), self.n))
                valid = ((dr.tile(state.touched, self.K) >> k) & 1) != 0
            U, V = dr.gather(F64, self.rows, i, valid), dr.gather(F64, self.rows, i + 1, valid)
            W = dr.select(valid, U - dr.tile(Q * dr.full(F64, 1.0, self.n), self.K) * V, 0.0)
            ga = mi.Float(dr.block_sum(W, self.n))
            # K distinct entries: Direct (Dr.Jit 1.5's LLVM scatter-adds in the other modes add a NaN as 0)
            dr.scatter_reduce(dr.ReduceOp.Add, self.grad, ga, dr.arange(mi.UInt32, self.K) * 4 + 3,
                              mode=dr.ReduceMode.Direct)
            self.rows = None
        return acc

    def color_alpha(self):
        """The gradient as ``(mi.Color3f, mi.Float)``, K entries each."""
        return _color_alpha(self.grad, self.K)

    def _flush(self, k, g, active, touched=None):
        """Scatter-add the partials of segment k: the four entries (r, g, b, alpha) of point k and of
        point k1 = min(k + 1, K - 1), each one 4-wide scatter-add (a packet store on the CPU). One pass, the
        opacities' (U, V) to the ray's own rows; with the mask ``touched``, stored where the ray writes a row
        first, and the mask returned."""
        mode = self._mode()
        k1 = dr.minimum(k + 1, self.K - 1)
        if not self.one_pass:
            for idx, part in ((k, g[:4]), (k1, g[4:])):
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(*part), idx, active, mode=mode)
            return
        if not self.alpha:  # the colours alone (see _one_pass_stepper)
            for idx, col in ((k, g[:3]), (k1, g[3:6])):
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(*col, 0.0), idx, active, mode=mode)
            return
        for idx, col, U, V in ((k, g[:3], g[3], g[8]), (k1, g[4:7], g[7], g[9])):
            dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(*col, 0.0), idx, active, mode=mode)
            row = idx * self.n + self.ray  # the ray's own row: no two lanes or threads write one entry
            add = active
            if touched is not None:  # (k1 = k at the last point: the second write adds to the first)
                U64 = type(touched)
                bit = U64(1) << U64(idx & 63)  # (inactive lanes hold NO_SEGMENT: no shift past the word)
                first = (touched & bit) == U64(0)
                dr.scatter(self.rows, mi.Vector2d(U, V), row, active & first)
                add = active & ~first
                touched = dr.select(active, touched | bit, touched)
            dr.scatter_reduce(dr.ReduceOp.Add, self.rows, mi.Vector2d(U, V), row, add,
                              mode=dr.ReduceMode.NoConflicts)
        return touched

    def stepper(self, replay, comp):
        """``step(state, tau, color, info) -> state``: the compositing step and the sample's eight partials
        (``info``: ``(k, k1, t, dc, da, r)`` from :func:`explicit_classifier` and the march's step ratio r).
        The weights are those of :meth:`rcq.march.adjoint.Replay.stepper`, formed the same way."""
        inner = comp  # the compositor itself (FloatFrontToBack)
        if self.one_pass:
            return self._one_pass_stepper(replay, comp)

        def step(state, tau, color_ad, info):
            k, _, t, dc, da, r = info
            acc = state.inner
            color = dr.detach(color_ad)
            new = inner.step(acc, tau, color)
            w_tau, w_c = segment_weights(replay, acc, new, tau, color)
            with dr.resume_grad():  # the Phong coefficients asked too: their share through AD
                if dr.grad_enabled(color_ad):
                    dr.backward_from(dr.sum(w_c * color_ad))
            gc = w_c * dc
            ga = dr.select(tau <= TAU_MAX, w_tau, 0.0) * (da * r)
            u = 1.0 - t
            parts = [gc.x * u, gc.y * u, gc.z * u, ga * u, gc.x * t, gc.y * t, gc.z * t, ga * t]
            return self._add(state, new, k, parts)

        return step

    def _one_pass_stepper(self, replay, comp):
        """The stepper without a primal march before it: the colours' partials as :meth:`stepper` forms
        them, the opacities' as ``P q`` and ``q`` in float64 (``q`` = the opacity chain's factor times the
        point's weight), summed per run and added to the ray's rows (see "One pass")."""
        F64 = dr.float64_array_t(mi.Float)
        self.replay = replay

        def step(state, tau, color_ad, info):
            k, _, t, dc, da, r = info
            acc = state.inner
            color = dr.detach(color_ad)
            new = comp.step(acc, tau, color)
            w_c = colour_weight(replay, acc, new, tau)
            with dr.resume_grad():  # the Phong coefficients asked too: their share through AD
                if dr.grad_enabled(color_ad):
                    dr.backward_from(dr.sum(w_c * color_ad))
            gc = w_c * dc
            u = 1.0 - t
            if not self.alpha:  # the colours alone: their weight w_c is all (no opacity sums, no rows)
                drop = {0: 0, 1: 1, 2: 2, 4: 3, 5: 4, 6: 5}.get(self.drop, -1)  # the tests' index, 6 parts
                out = self._add(state, new, k, [gc.x * u, gc.y * u, gc.z * u, gc.x * t, gc.y * t, gc.z * t], drop)
                return OnePassState(out.inner, out.key, out.g, state.D, state.touched)
            D = state.D  # delta C . C_{<= i}: this segment's colour added (drop_rest, tests: R_i = 0)
            if not replay.drop_rest:
                D = D + F64(dr.sum(w_c * color))
            P = D + F64(dr.sum(replay.dC * (new.transmittance() * color)))
            q = F64(dr.select(tau <= TAU_MAX, da * r, 0.0))
            qu, qt = q * F64(u), q * F64(t)
            parts = [gc.x * u, gc.y * u, gc.z * u, P * qu, gc.x * t, gc.y * t, gc.z * t, P * qt, qu, qt]
            if self.drop in (3, 7):  # tests: an opacity partial left out is its U and V
                parts[8 if self.drop == 3 else 9] = F64(0.0)
            if state.touched is None:
                out, touched = self._add(state, new, k, parts), None
            else:
                out, touched = self._add(state, new, k, parts, touched=state.touched)
            return OnePassState(out.inner, out.key, out.g, D, touched)

        return step


# -- pre-classified (trilinear): the classified grid's gradient by cells ------------------------------------
def explicit_pre_classifier(rgba: ChannelLookup, goss: bool = False):
    """The pre classifier (trilinear) on the classified grid ``rgba`` (detached here), with ``explicit(p, x,
    V) -> (colour, alpha, (base, w, da, inv))``: the sample's cell, its weights, ``da`` =
    :math:`\\partial(-\\ln(1-\\alpha))/\\partial\\alpha` (0 outside (0, 1), as Dr.Jit's clip in
    :func:`~rcq.optics.opacity.neg_log1m` gives it) and, with ``goss`` (the grid holds opacity-weighted
    colours P: :math:`c = P/\\alpha`, :func:`rcq.volume.classify.pre_classifier`), :math:`1/\\alpha` (0 where
    :math:`\\alpha = 0`), else None. The same arithmetic as the primal's: the same bits."""
    lookup = ChannelLookup(dr.detach(rgba.array), rgba.res, rgba.channels, rgba.wrap, rgba.filter)

    def explicit(p, x, V):
        (r, g, b, a), base, w = lookup.cell(p)
        da = dr.select((a > 0.0) & (a < 1.0), dr.rcp(1.0 - a), 0.0)
        if goss:
            inv = dr.select(a > 0.0, dr.rcp(a), 0.0)
            return mi.Color3f(r * inv, g * inv, b * inv), a, (base, w, da, inv)
        return mi.Color3f(r, g, b), a, (base, w, da, None)

    def classify(p, x, V):
        c, a, _ = explicit(p, x, V)
        return c, a

    classify.explicit = explicit
    classify.offsets = lookup.corner_offsets()
    return classify


class PreAdjoint(_RunSums):
    r"""The pre-classified TF's explicit adjoint (trilinear, clamped borders): the gradient of the padded,
    interleaved RGBA grid (:attr:`grad`, as the classified lookup's array), gathered per cell as
    :meth:`rcq.march.adjoint.Replay.by_cells` gathers the data's; the renderer carries it back through the
    classification to the TF's colours and opacities, written out where only they are asked and the
    classification is unshaded (:func:`classification_adjoint`), else by AD (the Phong coefficients; with
    Phong the written-out pass would recompute every voxel's gradient, measured no faster).

    A sample's colour is :math:`c = \sum_k w_k c_k` and its opacity :math:`\alpha = \sum_k w_k \alpha_k` over
    its cell's corners (trilinear weights :math:`w_k`, :func:`~rcq.volume.lookup.corner_weights`), so
    :math:`\partial\mathcal L/\partial c_k = w_k\,w_c` and :math:`\partial\mathcal L/\partial\alpha_k = w_k\,
    w_\tau\,[\tau \le \tau_{max}]\,r\,[0 < \alpha < 1]/(1-\alpha)` (the chain of the module docstring, with
    no clip before the correction's own)."""

    PARTS = 32  # 8 corners' r, g, b, alpha, corner after corner

    def __init__(self, classify, size: int, drop: int | None = None, absolute: bool = False, direct=None):
        self.offsets = classify.offsets
        self.drop, self.absolute = drop, absolute
        #: the classification's adjoint at the flush (:func:`voxel_segments`: ``(t, code, K)``), or None: the
        #: classified grid's gradient in :attr:`grad`, carried to the TF afterwards
        self.direct = direct
        # direct: float64, since every flush adds to the same 4K entries (float32 lost 2.6e-3 of the largest
        # entry over the 10^6 flushes of a 256^2 MNI gradient)
        self.grad = dr.zeros(mi.Float, size) if direct is None else dr.zeros(dr.float64_array_t(mi.Float),
                                                                             4 * direct[2])

    def color_alpha(self):
        """(direct) The TF's gradient as ``(mi.Color3f, mi.Float)``, K entries each."""
        return _color_alpha(self.grad, self.direct[2])

    def _flush(self, base, g, active, touched=None):
        """Scatter-add the cell's partials: per corner its four channels, one 4-wide scatter-add; direct,
        through the corner voxel's classification to its two TF points (two 4-wide scatter-adds)."""
        mode = self._mode()
        for j, off in enumerate(self.offsets):
            part = g[4 * j:4 * j + 4]
            if self.direct is None:
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(*part), base + off, active, mode=mode)
                continue
            t_arr, code_arr, K = self.direct[:3]
            t = dr.gather(mi.Float, t_arr, base + off, active)
            code = dr.gather(mi.UInt32, code_arr, base + off, active)
            k = code & SEGMENT_MASK
            part = list(part)
            m, goss = self.direct[3:5]
            if goss is not None:  # Goss: the grid holds P = c alpha: dP/dc = alpha, dP/dalpha = c = P / alpha
                P = dr.gather(mi.Vector4f, goss, base + off, active)  # the voxel's (P, alpha), as classified
                inv = dr.select(P[3] > 0.0, dr.rcp(P[3]), 0.0)  # alpha = 0: its bracket is 0 (below)
                part[3] = part[3] + (part[0] * P[0] + part[1] * P[1] + part[2] * P[2]) * inv
                part[:3] = [part[c] * P[3] for c in range(3)]
            if m is not None:  # Phong's factor: c' = c m + s
                mv = dr.gather(mi.Vector4f, m, base + off, active)
                part[:3] = [part[c] * mv[c] for c in range(3)]
            gc = [dr.select((code & (1 << (24 + c))) != 0, part[c], 0.0) for c in range(4)]
            u = 1.0 - t
            for idx, wt in ((k, u), (dr.minimum(k + 1, K - 1), t)):
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4d(*(x * wt for x in gc)), idx, active,
                                  mode=mode)

    def stepper(self, replay, comp):
        """``step(state, tau, color, info) -> state`` (``info``: ``(base, w, da, r)``); the weights as
        :meth:`TFAdjoint.stepper` forms them."""
        inner = comp

        def step(state, tau, color, info):
            base, w, da, inv, r = info
            acc = state.inner
            new = inner.step(acc, tau, color)
            w_tau, w_c = segment_weights(replay, acc, new, tau, color)
            ga = dr.select(tau <= TAU_MAX, w_tau, 0.0) * (da * r)
            if inv is None:
                ch = (w_c.x, w_c.y, w_c.z, ga)
            else:  # Goss: c = P / alpha, so dL/dP = w_c / alpha and alpha takes - w_c . c / alpha besides
                gP = w_c * inv
                # (absolute, tests: the terms' magnitudes, each of the alpha's summed as such)
                tail = dr.sum(dr.abs(gP * color)) if self.absolute else -dr.sum(gP * color)
                ch = (gP.x, gP.y, gP.z, (dr.abs(ga) if self.absolute else ga) + tail)
            parts = [wk * c for wk in corner_weights(w) for c in ch]
            return self._add(state, new, base, parts)

        return step


#: the TF segment's bits in :func:`voxel_segments`' codes (the four clip brackets above them)
SEGMENT_MASK = (1 << 24) - 1


def voxel_segments(grid, opts, tf, color, alpha, v=None, m=None, goss=None):
    r"""``(t, code, K)`` per voxel of the padded grid (unshaded): the weight t of the voxel's value in its TF
    segment k, and ``code = k | b_r << 24 | b_g << 25 | b_b << 26 | b_a << 27`` with the brackets
    :math:`b = [0 < \hat c \le 1]` of :func:`classification_adjoint` (the derivative of the classification's
    clips), so that a voxel's partials go to the TF's points k and k + 1 as there, at :class:`PreAdjoint`'s
    flush (``direct``): the TF's gradient without the padded grid's (16 bytes per voxel) or the pass over
    every voxel that carries it afterwards. The same voxels and values as :func:`classification_adjoint`
    (``v``: the padded voxels' values, :func:`~rcq.volume.classify.voxel_values`, if the caller has them).
    Returns ``(t, code, K, m, goss)``: ``m`` the colour's factor per voxel, 4 per voxel (None: 1), shaded
    (Phong) the voxels' shading factors given (:func:`voxel_shading`; :math:`c' = c\,m + s`); ``goss``
    (unshaded; else None): the classified grid's array, which holds :math:`P = c\,\alpha` and
    :math:`\alpha` per voxel, so that the flush takes :math:`\partial P/\partial c = \alpha` and
    :math:`\partial P/\partial\alpha = c = P/\alpha` from the voxel it reads (with
    :func:`~rcq.volume.classify.classify_voxels`' clips' brackets on c and alpha)."""
    if tf.points.shape[0] > SEGMENT_MASK + 1:
        raise ValueError(f"voxel_segments: at most {SEGMENT_MASK + 1} TF points (got {tf.points.shape[0]})")
    color, alpha = dr.detach(color), dr.detach(alpha)
    if v is None:
        v, _, _ = voxel_values(grid, opts, PAD)
    k, _, t, raw_c, raw_a = tf.lookup_arrays(v, color, alpha)
    code = mi.UInt32(k)
    for c, raw in enumerate((raw_c.x, raw_c.y, raw_c.z, raw_a)):
        code |= dr.select((raw > 0.0) & (raw <= 1.0), mi.UInt32(1 << (24 + c)), mi.UInt32(0))
    if goss is not None and m is not None:
        raise ValueError("voxel_segments: Goss with shading keeps the classification's adjoint by AD")
    dr.eval(t, code)
    return t, code, tf.points.shape[0], m, goss


def _per_voxel(channels):
    """Three per-voxel arrays as one of 4 per voxel (r, g, b, 0: one packet gather)."""
    n = dr.width(channels[0])
    flat = dr.zeros(mi.Float, 4 * n)
    scatter_channels(flat, (channels[0], channels[1], channels[2], None), dr.arange(mi.UInt32, n))  # (review220)
    return flat


def voxel_shading(grid, opts, lights, view, v=None, g=None, x=None):
    """The padded grid's voxels' Phong factors m (:func:`~rcq.optics.shade.blinn_phong_factors`, the view
    fixed as the classification fixes it), 4 per voxel (r, g, b, 0: one packet gather)."""
    if v is None:
        v, g, x = voxel_values(grid, opts, PAD)
    m, _ = blinn_phong_factors(g, view_vector(view), x, lights, opts.phong)
    m = dr.detach(mi.Color3f(m))
    flat = _per_voxel([m[c] for c in range(3)])
    dr.eval(flat)
    return flat


def classification_adjoint(grid, opts, lights, view, tf, color, alpha, grad_rgba, K: int):
    r"""The TF's gradient, ``(mi.Color3f, mi.Float)`` of K entries, from the padded pre-classified grid's
    (``grad_rgba``, 4 per voxel, :attr:`PreAdjoint.grad`): the classification's adjoint written out, per voxel
    as the module docstring's chain per sample, without the opacity correction (a voxel stores
    :math:`\alpha = \operatorname{clip}(\hat a, 0, 1)`: derivative :math:`[0 < \hat a \le 1]`) and with the
    voxel's shading factor m (:func:`~rcq.optics.shade.blinn_phong_factors`, the view fixed as the
    classification fixes it). The same voxels as :func:`rcq.volume.classify.classify_voxels` (padding
    included: each padded voxel is classified, and read, on its own); the partials of each voxel's two
    points are scatter-added (two 4-wide scatter-adds)."""
    color, alpha = dr.detach(color), dr.detach(alpha)
    v, g, x = voxel_values(grid, opts, PAD)
    k, k1, t, raw_c, _raw_a = tf.lookup_arrays(v, color, alpha)
    m = 1.0
    if opts.shading == "phong":
        m, _ = blinn_phong_factors(g, view_vector(view), x, lights, opts.phong)
        m = dr.detach(m)
    n = dr.width(v)
    idx = dr.arange(mi.UInt32, n) * 4
    G = [dr.gather(mi.Float, grad_rgba, idx + j) for j in range(4)]
    gc = mi.Color3f(G[0], G[1], G[2]) * dr.select((raw_c > 0.0) & (raw_c <= 1.0), m, 0.0)
    ga = dr.select((_raw_a > 0.0) & (_raw_a <= 1.0), G[3], 0.0)
    out = dr.zeros(mi.Float, 4 * K)
    mode = packet_mode()
    u = 1.0 - t
    for where, wt in ((k, u), (k1, t)):
        dr.scatter_reduce(dr.ReduceOp.Add, out, mi.Vector4f(gc.x * wt, gc.y * wt, gc.z * wt, ga * wt), where,
                          mode=mode)
    i = dr.arange(mi.UInt32, K) * 4
    o = [dr.gather(mi.Float, out, i + j) for j in range(4)]
    return mi.Color3f(o[0], o[1], o[2]), o[3]


# -- pre-integrated: the table entries' adjoint, written out (review192) ---------------------------------------------

#: (review246) :class:`TableAdjoint` given the cells the gradient's render read (its marks,
#: :meth:`~rcq.volume.preintegrate.PreintegrationTable.marked`, one store a lookup) sums the replay's adjoint into
#: the entries of their :data:`COMPACT_TILE`^2 tiles alone (4 and 1 floats each, a place per entry of a marked tile,
#: :attr:`TableAdjoint.slots`), not into all n^2: ``Expand``'s copies per thread to clear and sum shrink with them
#: (the 64-point TF's table of 1024^2: 272 089 entries read of 1 048 576, their tiles 40 % of the table). The same
#: terms in the same order into the same float32 sums (the same bits on one thread; ``tests/test_review246.py``).
#: **Off** (False: the whole table's sums, the code before; also where no marks came, a backward pass that marched its
#: own primal): measured no faster (BENCHMARKS.md review246, ``benchmarks/review246_compact.py``, loads 4.8 to 10):
#: Expand's copies 25.8 -> 13.0 ms at load 8.4, but the tiles' set-up (a pass over the n^2 marks, two compresses) and
#: a sync before the replay is traced took it back: the 64-point gradient 1.047 of off (all threads' CPU 1.037), the
#: 7-point one 0.985 (CPU 1.073). To be measured idle before it is turned on.
COMPACT_TABLE = False
#: :attr:`TableAdjoint.slots`' value of a tile the render did not mark
NO_SLOT = 0xFFFFFFFF
#: (review246) the compacted sums' tiles: :data:`COMPACT_TILE` x :data:`COMPACT_TILE` entries, a place for each in a
#: tile the render read: a corner's place is its tile's slot (a gather from the tiles' map, 64 KiB at n = 1024: in
#: the cache) and its place in it. A place per entry (a 4 MiB map) cost the replay's kernel a fifth more, its two
#: gathers a sample mostly cache misses; the 8 x 8 tiles the MNI scan's 64-point TF's samples read hold 40 % of the
#: table's entries, the entries themselves 26 %
COMPACT_TILE = 8


class TableAdjoint:
    r"""The pre-integration table's explicit adjoint (review192): the replay's gradient of each table entry (its
    :math:`(C_r, C_g, C_b, \alpha)`, :attr:`grad`, 4 per entry, and, with the table's depths, its optical depth
    :math:`\tau_e`, :attr:`grad_tau`) summed by one 4-wide scatter-add per bilinear corner of each sample, as
    Dr.Jit's AD summed it into the gradient of the zero-valued entries ``Z`` of
    :meth:`~rcq.volume.preintegrate.PreintegrationTable.tf_carried` (the replay through AD: the lookup's and the
    depth's backward pass per sample), which :meth:`gradient` then carries to the TF's points
    (:func:`~rcq.volume.preintegrate.tf_adjoint`).

    **The chain.** A segment's entry is the bilinear lookup :math:`E = \sum_k W_k E_k` of its four corners (the
    texture's bits; :func:`~rcq.volume.preintegrate._corner_indices` gives the corners and weights the AD path's
    ``Z`` gathers took), its colour :math:`c = R\,\iota` with :math:`\iota = 1/\alpha` (0 where
    :math:`\alpha = 0`, the lookup's select) and its depth :math:`\tau = -\ln(1-\alpha)\,r` (r the segment's
    length over the step; :func:`~rcq.optics.opacity.neg_log1m`). With the replay's weights :math:`w_c`,
    :math:`w_\tau` (:func:`~rcq.march.adjoint.segment_weights`, the loss's derivative
    :math:`w_\tau\,\min(\tau, \tau_{max}) + w_c\cdot c` per sample):

    .. math::

        \frac{\partial\mathcal L}{\partial R} = w_c\,\iota,\qquad
        \frac{\partial\mathcal L}{\partial\alpha} = w_\tau\,[\tau \le \tau_{max}]\,
            \frac{r\,[0 < \alpha < 1]}{1 - \alpha} - \sum_{ch} w_{c,ch}\,R_{ch}\,\iota^2,

    the second term the derivative of :math:`\iota` (Dr.Jit's of ``rcp``, :math:`-\iota^2`, where
    :math:`\alpha > 0`), written :math:`-(w_c\,\iota)\cdot c`; the brackets are Dr.Jit's derivatives of
    ``neg_log1m``'s clip and selects (as :mod:`rcq.march.adjoint_tf`'s module docstring derives them; its series
    below 1/16 differentiates to :math:`(1 - \alpha^7)/(1-\alpha)`, within :math:`2^{-28}` of the
    :math:`1/(1-\alpha)` taken here). Each corner takes :math:`W_k` times them. Where the segment is partial and
    :math:`\alpha \ge` :data:`~rcq.volume.preintegrate.OPAQUE_SWITCH` (the table's depths,
    :meth:`~rcq.volume.preintegrate.PreintegrationTable.partial_depth`), :math:`\tau = (m - \ln S)\,r` does not
    depend on :math:`\alpha`: each corner's depth takes :math:`w_\tau\,[\tau \le \tau_{max}]\,r\,W_k
    e^{m - \tau_k}/S` (:func:`~rcq.volume.preintegrate.depth_shares`) instead. The same terms as the AD path's
    in another order: equal to float32 rounding.

    What it saves (MNI, 256^2, 7-point TF): the AD path's backward pass of the lookup per sample, whose replay
    kernel took 1.5 to 1.8 times the forward's march (BENCHMARKS.md, "review192")."""

    #: the scatter-adds leave out the samples whose entry has opacity 0 (their adjoint is 0: 54 % of the MNI scan's
    #: samples with its 7-point TF); False: every sample scatters (tests: the same sums)
    SKIP_CLEAR = True
    #: how the scatter-adds run; None: :meth:`default_mode`
    reduce_mode = None
    #: tests only: ``"abs"`` sums the terms' magnitudes, ``"count"`` counts them (1 per corner of weight > 0)
    magnitude = None

    @staticmethod
    def default_mode(n: int):
        """LLVM: ``Expand`` (a copy of the entries' adjoint per thread, non-atomic packet adds) where the copies
        (20 bytes per entry with the depths') fit :data:`rcq.march.adjoint.PACKED_BUDGET`, else ``Auto``
        (Dr.Jit's choice; measured: the 64-point TF's table of 1024^2 entries, 16 MiB a copy, took 4.2 forward
        marches by AD's atomics, 1.4 expanded); ``Auto`` elsewhere."""
        if packet_mode() == dr.ReduceMode.Expand and 20 * n * n * expand_copies() <= PACKED_BUDGET:
            return dr.ReduceMode.Expand
        return dr.ReduceMode.Auto

    def __init__(self, table, marks=None):
        """``marks`` (review246, :data:`COMPACT_TABLE`): ``mi.Bool`` per entry, the first corners of the cells the
        render's lookups read (:meth:`~rcq.volume.preintegrate.PreintegrationTable.marked`): :attr:`grad` and
        :attr:`grad_tau` then hold the entries of those cells' tiles alone, :attr:`entries` the cells' corners
        (ascending) and their places."""
        self.table = table
        n = table.n
        #: (review246) the marked entries (``mi.UInt32``, ascending) and their places in :attr:`grad` (``(entries,
        #: places)``), and each tile's slot (NO_SLOT: not marked); None: the whole table's sums
        self.entries = self.slots = None
        size = n * n
        b = COMPACT_TILE
        self._tiles_x = -(-n // b)
        if marks is not None and COMPACT_TABLE:
            # an entry is a corner of the cells at it, one column, one row and both before it (the marks are
            # each lookup's first corner; its others the next column's and row's, or itself where clamped)
            i = dr.arange(mi.UInt32, n * n)
            col, row = i % n, i // n
            used = dr.gather(mi.Bool, marks, i) | dr.gather(mi.Bool, marks, i - 1, col > 0)
            used |= dr.gather(mi.Bool, marks, i - n, row > 0)
            used |= dr.gather(mi.Bool, marks, i - n - 1, (row > 0) & (col > 0))
            ent = dr.compress(used)
            if dr.width(ent):
                tile = self._tile(ent)
                tiles = dr.zeros(mi.Bool, self._tiles_x * self._tiles_x)
                dr.scatter(tiles, True, tile)
                kept = dr.compress(tiles)
                self.slots = dr.full(mi.UInt32, NO_SLOT, self._tiles_x * self._tiles_x)
                dr.scatter(self.slots, dr.arange(mi.UInt32, dr.width(kept)), kept)
                self.entries, size = (ent, self._place(ent)), dr.width(kept) * b * b
        self.grad = dr.zeros(mi.Float, 4 * size)
        self.grad_tau = None if table.depth is None else dr.zeros(mi.Float, size)

    def _tile(self, e):
        """The tile of the entries ``e`` (row-major tiles of :data:`COMPACT_TILE`^2 entries)."""
        n, b = self.table.n, COMPACT_TILE
        return (e // n // b) * self._tiles_x + (e % n) // b

    def _place(self, e):
        """The places in :attr:`grad` (compacted) of the entries ``e``: their tile's slot, then row-major in it
        (NO_SLOT's product where the tile is not marked: masked by the caller)."""
        n, b = self.table.n, COMPACT_TILE
        return dr.gather(mi.UInt32, self.slots, self._tile(e)) * (b * b) + ((e // n) % b) * b + (e % n) % b

    def wrap(self, acc):
        return acc

    def unwrap(self, state):
        return state

    def compositor(self, comp):
        return comp

    def explicit_table(self):
        """The table as the replay's march reads it: ``lookup(s_f, s_b) -> (colour, alpha, info)`` and
        ``partial_depth(s_f, s_b, alpha, ratio, partial, info) -> (tau, info)``, the primal's bits."""
        return _ExplicitTable(self.table)

    def gradient(self):
        """``(grad_color (K, 3), grad_alpha (K,))`` (NumPy): :attr:`grad` carried to the TF's points."""
        given = (self.grad, self.grad_tau)
        if self.entries is None:  # (the whole table's sums: the call as before review246)
            return self.table.tf_gradient(given=given)
        return self.table.tf_gradient(given=given, entries=self.entries)

    def stepper(self, replay, comp):
        """``step(acc, tau, color, info) -> acc``: the compositing step and the entries' adjoint scattered
        (``info``: :class:`_ExplicitTable`'s ``(p, inv, da, we)``)."""
        n, magnitude = self.table.n, self.magnitude
        mode = self.reduce_mode if self.reduce_mode is not None else self.default_mode(n)
        slots = self.slots

        def step(acc, tau, color, info):
            p, inv, da, we = info
            new = comp.step(acc, tau, color)
            w_tau, w_c = segment_weights(replay, acc, new, tau, color)
            g_tau = dr.select(tau <= TAU_MAX, w_tau, 0.0)
            g_c = w_c * inv
            g_a = g_tau * da - dr.sum(g_c * color)
            if magnitude == "abs":  # (tests: the terms' magnitudes, the scale of a rounding bound)
                g_tau, g_a = dr.abs(g_tau), dr.abs(g_tau * da) + dr.sum(dr.abs(g_c * color))
                g_c = dr.abs(g_c)
            elif magnitude == "count":  # (tests: 1 per term, the number of terms each entry sums)
                g_tau, g_a, g_c = mi.Float(1.0), mi.Float(1.0), mi.Color3f(1.0)
            idx, W = _corner_indices(p, n, n)
            if magnitude == "count":
                W = [dr.select(w_k != 0.0, 1.0, 0.0) for w_k in W]
                we = None if we is None else [dr.select(we_k != 0.0, 1.0, 0.0) for we_k in we]
            # (inside the march's loop, which masks the scatters with its own active lanes; an entry of opacity 0
            # has inv = 0 and da = 0, its adjoint 0: left out where SKIP_CLEAR)
            live = (inv > 0.0) if self.SKIP_CLEAR else True
            if slots is not None:  # (review246) each corner's place in the marked tiles (all there: the render
                # marked each lookup's cell at opacity > 0, and the replay's lookups are its own)
                ok = mi.Bool(True)
                for i_k in idx:
                    ok &= dr.gather(mi.UInt32, slots, self._tile(i_k)) != NO_SLOT
                live = live & ok
                idx = tuple(self._place(i_k) for i_k in idx)
            for i_k, w_k in zip(idx, W, strict=True):
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(g_c.x * w_k, g_c.y * w_k, g_c.z * w_k,
                                                                          g_a * w_k), i_k, live, mode=mode)
            if we is not None:
                for i_k, we_k in zip(idx, we, strict=True):
                    dr.scatter_reduce(dr.ReduceOp.Add, self.grad_tau, g_tau * we_k, i_k, live, mode=mode)
            return new

        return step


class _ExplicitTable:
    """A :class:`~rcq.volume.preintegrate.PreintegrationTable`'s lookups for :class:`TableAdjoint`'s replay: the
    same arithmetic as its :meth:`~rcq.volume.preintegrate.PreintegrationTable.lookup` and
    :meth:`~rcq.volume.preintegrate.PreintegrationTable.partial_depth` (less the zero-valued ``Z`` terms), with
    what the adjoint needs of them."""

    def __init__(self, table):
        self.table = table

    def lookup(self, s_f, s_b):
        t = self.table
        p = t._position(s_f, s_b)
        r, g, b, alpha = t.texture.eval(p)
        inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
        return mi.Color3f(r * inv, g * inv, b * inv), alpha, (p, inv)

    def partial_depth(self, s_f, s_b, alpha, ratio, partial, info):
        t = self.table
        p, inv = info
        tau = neg_log1m(alpha) * ratio
        da = dr.select((alpha > 0.0) & (alpha < 1.0), dr.rcp(1.0 - alpha), 0.0) * ratio
        if t.depth is None:
            return tau, (p, inv, da, None)
        nf = float(t.n)

        def deep(p, ratio, tau, da):
            W, tk, m, S = _depth_terms(t.depth, p, nf, nf)
            return ((m - dr.log(S)) * ratio, mi.Float(0.0), *(we * ratio for we in depth_shares(W, tk, m, S)))

        def shallow(p, ratio, tau, da):
            return (tau, da, mi.Float(0.0), mi.Float(0.0), mi.Float(0.0), mi.Float(0.0))

        out = dr.if_stmt((p, ratio, tau, da), partial & (alpha >= OPAQUE_SWITCH), deep, shallow)
        return out[0], (p, inv, out[1], tuple(out[2:]))
