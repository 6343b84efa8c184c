r"""Pre-integrated classification (Engel, Kraus and Ertl 2001).

Between two samples the data is taken to vary linearly, from the front value
:math:`s_f` to the back value :math:`s_b`, over the step length
:math:`\ell = h/f`. With the TF's extinction :math:`\kappa(s) = -\ln(1 -
\alpha(s))/h` and colour :math:`c(s)`, the segment's optical depth and
opacity-weighted colour, self-attenuation included, are

.. math::

    \tau(s_f, s_b) = \ell \int_0^1 \kappa(s(u))\,du, \qquad
    C(s_f, s_b) = \ell \int_0^1 e^{-\ell\int_0^u \kappa(s(v))\,dv}\,
                  \kappa(s(u))\,c(s(u))\,du,

with :math:`s(u) = s_f + u(s_b - s_f)`. The table holds
:math:`(C_r, C_g, C_b, \alpha = 1 - e^{-\tau})` on an N x N grid of
:math:`(s_f, s_b)` over the data's value range and is looked up bilinearly;
where some entry's opacity reaches 1/2, a second N x N texture holds the
entries' :math:`\tau` (for partial segments, below).

**Construction** (in Dr.Jit, float32): for a linear or window TF each entry's
[0, 1] is cut where the value crosses one of the TF's breaks (control points,
a window's ends), so alpha and colour are affine on every piece (their ends
extrapolated from the piece's quarter points, which lie inside it; a window's
constant), and a linear TF's pieces into sub-pieces of optical depth at most
1/2 (:data:`PIECE_DEPTH`, :func:`_build_table_linear`). A piece's optical depth is in closed form
(the mean of :math:`-\ln w` for w = 1 - alpha linear, :func:`_mean_neg_log1m`);
its colour by parts, :math:`e^{-\tau_a} c_a - e^{-\tau_b} c_b + (c_b - c_a) S`,
with S the mean transmittance over the piece, by 4-point Gauss-Legendre at
closed-form depths (:func:`_linear_weights`; a window's in closed form); a
linear TF's entry's opacity from its depth within 1.5 ulp (:func:`_opacity_of_depth`, review233).
review66 cut a linear TF's entries at 64 uniform points besides: 2 to 3.5
times the build time of review62's 64 midpoints; per piece, 10 to 12 times
faster than review66 and as accurate or more (review72; BENCHMARKS.md).
Before (64 midpoint sub-segments, still used
for other TFs, e.g. a differentiated one's arrays) the table was first order
where a sub-segment held a steep ramp or turned opaque, and a control point
rounded to a sub-segment's wrong side bent it: measured against the float64
twin (:func:`~rcq.march.march_ref.preintegral_ref`), up to 0.43 in colour for
a red-to-green ramp 1e-6 wide at an opacity unit of 1e-6 (now 0.013), 0.03
for it at f = 0.5 (now 2e-5), 0.016 for a window (now 2e-6) and 1e-4 to 3e-4
for smooth TFs (now 2e-5; ``tests/test_review66.py``). The table is rebuilt
only when the TF, the step or the resolution changes. review183: the entries of
one diagonal (s_b - s_f fixed) cross each TF interval they span whole by the same
pieces, so those are computed once per (diagonal, interval)
(:func:`_build_table_shared`; 5.3 times faster at 64 points, table 1024; within
1e-5 of :func:`_build_table_linear`, ``SHARED_BUILD = False``, and as near the
float64 twin, ``tests/test_review183.py``).

Segments shorter than the step (the last one, and the first with jitter)
are not in the table: they take the entry of their own end values (a whole
step's) with its optical depth scaled by their length over the step (exact
for a constant value; :mod:`rcq.march.march`). That depth is read from the
entries' own optical depths where the entry is nearly opaque
(:meth:`PreintegrationTable.partial_depth`): the float32 alpha is 1 from a
depth of 16.6 on, and such a segment, a hundredth of a step long, was opaque
where its opacity is 0.17. A window's pieces take its constant opacity and
colour as they are (their quarter points' extrapolation moved 1 - alpha by an
ulp of alpha: 6e-4 relatively at alpha = 0.9999). The float64 twin of the
table and of the march is :mod:`rcq.march.march_ref` (its own
pre-integration, :func:`~rcq.march.march_ref.preintegral_ref`).
"""

from __future__ import annotations

import functools
import math
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.backend import device_array
from rcq.optics.clamp import clip_of, max_of
from rcq.optics.opacity import neg_log1m, neg_log1m_series, one_minus_exp
from rcq.optics.transfer import segment_interpolants
from rcq.volume.channels import scatter_channels


def build_table(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
    """(n, n, 4) TensorXf: (C_r, C_g, C_b, alpha) for s_f (rows) x s_b (columns)."""
    return build_tables(tf, lo, hi, n, length_over_h, substeps)[0]


def build_tables(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64, wrt=None):
    """``(table, tau)``: :func:`build_table`'s (n, n, 4) TensorXf and the entries' optical depths (``mi.Float``,
    n * n, row-major; at most 1e30), of which its alpha is ``one_minus_exp`` (a linear TF's:
    :func:`_opacity_of_depth`, :data:`EXACT_OPACITY`).

    ``wrt`` (``"lo"`` or ``"hi"``): the same build with the tangent 1 on that end of the range, so that a
    ``dr.forward_to`` of the result gives every entry's derivative with respect to it (:func:`range_derivatives`;
    the values are the build's own bits)."""
    from rcq.optics.transfer import LinearTF, WindowTF

    if type(tf) is LinearTF:
        if wrt is None and SHARED_BUILD and n > 1:
            return _build_table_shared(tf, lo, hi, n, length_over_h, substeps)
        # (a range derivative: the pieces' end opacities clipped with the derivative passed, as the TF's own
        # derivatives take them: an end at a point of opacity 0 rounds to 0 or an ulp below, where Dr.Jit's clip
        # gave it the derivative 0, review178; the values are the same bits)
        return _build_table_linear(tf, lo, hi, n, length_over_h, substeps, wrt, tie_inside=wrt in ("lo", "hi"))
    if type(tf) is WindowTF:
        return _build_table_pieces(tf, lo, hi, n, length_over_h, substeps, wrt)
    return _build_table_midpoint(tf, lo, hi, n, length_over_h, substeps, wrt)


def range_derivatives(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
    r"""``(D, D_tau)``: each entry's derivative with respect to the table's range, by forward-mode AD of its own
    float32 build (:func:`build_tables` with ``wrt``): ``D`` the (n, n, 8) TensorXf of
    :math:`(\partial/\partial lo, \partial/\partial hi)` of (C_r, C_g, C_b, alpha), ``D_tau`` the ``mi.Float`` of
    n * n pairs :math:`(\partial\tau/\partial lo, \partial\tau/\partial hi)`, row-major (0 where the depth is
    capped at 1e30, or not finite).

    Entry (i, j) holds the segment from :math:`s_f = lo + i\,(hi - lo)/(n - 1)` to :math:`s_b = lo + j\,(hi -
    lo)/(n - 1)`, so :math:`\partial E/\partial lo = (1 - i/(n-1))\,\partial_f E + (1 - j/(n-1))\,\partial_b E`
    and :math:`\partial E/\partial hi = (i/(n-1))\,\partial_f E + (j/(n-1))\,\partial_b E`: the tangents of
    :func:`_entries`. One forward pass per end, through the build's own symbolic loop: its tangents are loop state
    (memory does not grow with the iterations). Dr.Jit 1.5.0's forward mode of a symbolic loop that gathers from
    a captured float array of another width than the loop's and without AD fails (``jit_var_loop_end(): loop
    state variable ... has a final shape (size K) that is incompatible with that of the loop``); the build's
    constant arrays (the TF's breaks, the widths per interval) are AD variables of zero tangent there
    (:func:`_const`), which it accepts."""
    out, outt = [], []
    for end in ("lo", "hi"):
        with dr.resume_grad():
            table, tau = build_tables(tf, lo, hi, n, length_over_h, substeps, wrt=end)
            # (tau is an interior node of the table too: the default flags would clear its tangent)
            dr.forward_to(table.array, tau, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
            g, gt = dr.grad(table.array), dr.grad(tau)
            capped = dr.detach(tau) >= 1e30
        out.append(dr.select(dr.isfinite(g), g, 0.0))
        outt.append(dr.select(dr.isfinite(gt) & ~capped, gt, 0.0))
        dr.eval(out[-1], outt[-1])
    k = dr.arange(mi.UInt32, n * n * 4)
    flat = dr.zeros(mi.Float, n * n * 8)
    dr.scatter(flat, out[0], (k // 4) * 8 + k % 4)
    dr.scatter(flat, out[1], (k // 4) * 8 + 4 + k % 4)
    q = dr.arange(mi.UInt32, n * n)
    flat_t = dr.zeros(mi.Float, n * n * 2)
    dr.scatter(flat_t, outt[0], 2 * q)
    dr.scatter(flat_t, outt[1], 2 * q + 1)
    return mi.TensorXf(flat, shape=(n, n, 8)), flat_t


def tf_tangents(tf, lo: float, hi: float, n: int, length_over_h: float, d_color, d_alpha, substeps: int = 64,
                idx=None, color=None, alpha=None):
    r"""``(dE, d_tau)``: the derivative of a linear TF's table along a direction of its control points' colours
    ``d_color`` (``mi.Color3f``, K entries) and opacities ``d_alpha`` (``mi.Float``, K), from the table's own
    float32 build (:func:`_build_table_linear`: the same pieces): ``dE`` the ``mi.Float`` of the entries'
    (C_r, C_g, C_b, alpha) tangents, 4 per entry, ``d_tau`` their optical depths', 1 per entry (0 where not
    finite, or where the depth is capped at 1e30: an opaque segment's). ``idx`` (``mi.UInt32``): these entries
    alone (row-major), in their order; None: all n * n. ``color``, ``alpha``: the arrays the tangents are taken
    at (default the TF's points, float32).

    Two builds: the colours' share is the build with the tangents' interpolant as the TF's colour (the entries
    are linear in the colours; 0 where the TF's own colour is clipped below, the side Dr.Jit's clip takes), no
    AD and no clip of the piece's end colours (they are a derivative: the build is linear in them); the
    opacities' by forward-mode AD of the build with the tangent :math:`\epsilon\,\dotlpha(v)` on the
    opacity's interpolant (:math:`\epsilon` of value 0 and tangent 1; the tangents loop state: memory does not
    grow with the pieces). (AD of the colours through the build's extrapolation of a piece's end colour,
    clipped to [0, 1], lost the derivative where a colour of 1 rounded above it.) The pieces' cuts (the
    sub-pieces' widths from the points' opacities, :data:`PIECE_DEPTH`) are held: they place the quadrature, not
    the integral, whose derivative this is to the build's accuracy (2e-5 of the colour, module docstring; the
    derivative's is larger where w = 1 - alpha nears 0 within a sub-piece: up to 9.3e-5 of the largest on
    tests/test_review159's hard TF's last row, 2.1e-4 at review231's sub-pieces of depth 1, :data:`PIECE_DEPTH`)."""
    from rcq.optics.transfer import LinearTF

    if type(tf) is not LinearTF:
        raise TypeError(f"tf_tangents: a linear TF (got {type(tf).__name__})")
    pts = tf.points
    idx = dr.arange(mi.UInt32, n * n) if idx is None else mi.UInt32(idx)
    w = dr.width(idx)
    C0 = mi.Color3f(*pts[:, 1:4].T.astype(np.float32)) if color is None else mi.Color3f(dr.detach(color))
    A0 = mi.Float(pts[:, 4].astype(np.float32)) if alpha is None else mi.Float(dr.detach(alpha))
    dC0, dA0 = mi.Color3f(dr.detach(d_color)), mi.Float(dr.detach(d_alpha))
    with dr.suspend_grad():
        def classify_colour(v):
            *_, raw_c, raw_a = tf.lookup_arrays(v, C0, A0)
            *_, t_c, _ = tf.lookup_arrays(v, dC0, dA0)
            inside = [(raw_c[ch] > 0.0) & (raw_c[ch] <= 1.0) for ch in range(3)]
            return mi.Color3f(*[dr.select(inside[ch], t_c[ch], 0.0) for ch in range(3)]), dr.clip(raw_a, 0.0, 1.0)

        (Cc, _), _ = _build_table_linear(tf, lo, hi, n, length_over_h, substeps, wrt="tf", classify=classify_colour,
                                         idx=idx, by_lane=True, clip_colour=False)
        dr.eval(Cc)
    with dr.resume_grad():
        C, A = mi.Color3f(C0), mi.Float(A0)
        dr.enable_grad(C, A)  # (zero tangents: a captured array of another width needs AD, range_derivatives)
        eps = mi.Float(0.0)
        dr.enable_grad(eps)
        dr.set_grad(eps, 1.0)

        def classify_alpha(v):
            *_, raw_c, raw_a = tf.lookup_arrays(v, C, A)
            *_, t_a = tf.lookup_arrays(v, dC0, dA0)
            return dr.clip(raw_c, 0.0, 1.0), dr.clip(raw_a + eps * t_a, 0.0, 1.0)

        (Cs, alpha_e), tau = _build_table_linear(tf, lo, hi, n, length_over_h, substeps, wrt="tf",
                                                 classify=classify_alpha, idx=idx, by_lane=True, tie_inside=True)
        dr.forward_to(Cs, alpha_e, tau, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
        g = [dr.grad(Cs[0]), dr.grad(Cs[1]), dr.grad(Cs[2]), dr.grad(alpha_e)]
        gt = dr.grad(tau)
        capped = dr.detach(tau) >= 1e30
    g = [dr.select(dr.isfinite(v), v, 0.0) for v in g]
    flat = dr.zeros(mi.Float, 4 * w)
    k = dr.arange(mi.UInt32, w)
    scatter_channels(flat, [g[ch] + (Cc[ch] if ch < 3 else 0.0) for ch in range(4)], k)  # one kernel (review220)
    d_tau = dr.select(dr.isfinite(gt) & ~capped, gt, 0.0)
    dr.eval(flat, d_tau)
    return flat, d_tau


def tf_adjoint(tf, lo: float, hi: float, n: int, length_over_h: float, g, g_tau=None, substeps: int = 64,
               color=None, alpha=None, lanes: int = 1 << 21, method=None, totals=None, entries=None):
    r"""``(grad_color, grad_alpha)`` (NumPy, (K, 3) and (K,)): the table's adjoint carried to the linear TF's
    control points, :math:`\partial\mathcal{L}/\partial\theta_p = \sum_e g_e\,\partial E_e/\partial\theta_p
    + g_{\tau,e}\,\partial\tau_e/\partial\theta_p`, for ``g`` (``mi.Float``, 4 per entry, row-major: the loss's
    derivative by each entry's (C_r, C_g, C_b, alpha), what a replay accumulated into the table; or a NumPy array
    of them) and ``g_tau`` (1 per entry, by its optical depth; None: 0). ``color``, ``alpha``: the arrays the
    derivative is taken at (default the TF's points, float32).

    The build is a symbolic loop, which Dr.Jit differentiates in forward mode only, so the transpose is taken
    by directions, each a lane of a build of the table's own pieces (:func:`_build_table_linear`): a lane is an
    entry e and a point p. Its colour: the entries' colours are linear in the points' colours, with weights of the
    opacities alone, the same in each channel, so the entry built with p's hat :math:`h_p` (the interpolation
    weight :meth:`~rcq.optics.transfer.LinearTF.eval_arrays` gives it) as the TF's colour, no clip of the pieces'
    end colours, is its derivative by p's three colours (0 where the TF's colour is clipped below, Dr.Jit's
    clip's side), without AD. Its opacity: forward-mode AD of the build with the tangent :math:`\epsilon\,h_p`
    on the opacity's interpolant (:math:`\epsilon` of value 0 and tangent 1). Only the pairs where the segment's
    values reach the hat's support :math:`[x_{p-1}, x_{p+1}]` (its ends widened by 1e-5 of the range) are built,
    of the entries whose adjoint is not 0 (the segments some ray took): a segment within one interval of the TF
    reaches 2 points, so the lanes are a few times the entries taken, not 2 K times (the MNI scan's 64^2 view:
    17108 of 65536 entries). Memory: the build's loop state (and tangents) per lane, at most ``lanes`` lanes at
    once, and ``g`` itself (on the device with :data:`DEVICE_ENTRIES`, else NumPy copies): no table per parameter.

    ``method``: ``"lanes"`` (the above, review159's: the reference), ``"pieces"`` (one lane per entry used, its
    pieces' derivatives carried in reverse, :func:`_tf_adjoint_pieces`, review171) or ``"reverse"`` (those pieces
    less the ones of width 0, the opacities' share by one reverse pass per piece, review175) or ``"shared"`` (those
    pieces where they lie in a whole TF interval of the entry summed onto the interval's composite, each carried
    once per (diagonal, interval), :func:`_tf_adjoint_shared`, review185) or ``"auto"`` (review191: shared where the
    entries cross at least :data:`SHARED_FROM` whole TF intervals, :func:`whole_intervals`, else reverse); None:
    :data:`TF_ADJOINT`. ``totals`` (review205): the table itself, ``(rgba, depth)`` (``mi.Float``, 4 per entry and
    1 per entry or None, row-major, as :class:`PreintegrationTable` holds them): ``"shared"`` then carries the pieces
    in their walk (:data:`FUSED_WALK`). ``entries`` (review246, with ``totals``): the entries ``g`` and ``g_tau`` hold,
    ``(indices, places)`` (``mi.UInt32``, the indices ascending: a compacted adjoint, the entries a render marked,
    :meth:`PreintegrationTable.marked`, and where ``g`` holds each, 4 per place, ``g_tau`` 1); those whose adjoint
    is not 0 are walked, in the same order as from the whole table's."""
    from rcq.optics.transfer import LinearTF

    if type(tf) is not LinearTF:
        raise TypeError(f"tf_adjoint: a linear TF (got {type(tf).__name__})")
    pts = tf.points
    K = pts.shape[0]
    method = TF_ADJOINT if method is None else method
    if method not in ("lanes", "pieces", "reverse", "shared", "auto"):
        raise ValueError(f"tf_adjoint: method must be 'lanes', 'pieces' or 'reverse' or 'shared' or 'auto' (the "
                         f"default: reverse or shared, by the whole TF intervals the entries cross) (got {method!r})")
    fused = totals if FUSED_WALK and PACKET_SCATTER else None
    grad_c, grad_a = np.zeros((K, 3)), np.zeros(K)
    if entries is not None and not _device_walk(totals, method):
        raise ValueError("tf_adjoint: entries (a compacted adjoint) needs the fused walk on the device (totals given, "
                         "DEVICE_ENTRIES, FUSED_WALK and PACKET_SCATTER on, a method but 'lanes' or 'pieces')")
    if _device_walk(totals, method):
        # (review217) the entries' mask, their indices and adjoints in Dr.Jit: no copy of the 4 n^2 adjoints to NumPy
        if entries is not None:  # (review246) the compacted adjoint: (the entries, their places in G) where not 0
            ent, at = entries
            G = mi.Float(g)
            Gt = None if g_tau is None else mi.Float(g_tau)
            used = mi.Bool(False)
            for ch in range(4):
                used |= dr.gather(mi.Float, G, 4 * at + ch) != 0.0
            if Gt is not None:
                used |= dr.gather(mi.Float, Gt, at) != 0.0
            sel = dr.compress(used)
            ent = (dr.gather(mi.UInt32, ent, sel), dr.gather(mi.UInt32, at, sel))
        else:
            G, Gt = _on_device(g, 4 * n * n, "g"), None if g_tau is None else _on_device(g_tau, n * n, "g_tau")
            ent = _device_entries(G, Gt, n)
        if _size(ent) == 0:
            return grad_c, grad_a
        if method == "auto":
            method = "shared" if _whole_intervals_device(tf, lo, hi, n, _index(ent)) >= SHARED_FROM else "reverse"
    else:
        G = np.asarray(g, np.float32).reshape(n * n, 4)
        Gt = None if g_tau is None else np.asarray(g_tau, np.float32).ravel()
        # (review191) an entry's four "!= 0" bytes read as one uint32: 2.5 times np.any(axis=1)'s speed, the same mask
        used = (G != 0.0).view(np.uint32).ravel() != 0
        if Gt is not None:
            used |= Gt != 0.0
        ent = np.flatnonzero(used)
        if ent.size == 0:
            return grad_c, grad_a
        if method == "auto":
            method = "shared" if whole_intervals(tf, lo, hi, n, ent) >= SHARED_FROM else "reverse"
    if method == "shared":
        col = pts[:, 1:4].astype(np.float32) if color is None else np.array(dr.detach(color), np.float32).T
        alp = pts[:, 4].astype(np.float32) if alpha is None else np.array(dr.detach(alpha), np.float32).ravel()
        return _tf_adjoint_shared(tf, lo, hi, n, length_over_h, G, Gt, ent, substeps, col, alp, lanes, fused)
    if method in ("pieces", "reverse"):
        col = pts[:, 1:4].astype(np.float32) if color is None else np.array(dr.detach(color), np.float32).T
        alp = pts[:, 4].astype(np.float32) if alpha is None else np.array(dr.detach(alpha), np.float32).ravel()
        return _tf_adjoint_pieces(tf, lo, hi, n, length_over_h, G, Gt, ent, substeps, col, alp, lanes,
                                  method == "reverse", fused)
    # the points whose hat [x_{p-1}, x_{p+1}] a segment's values reach (its ends as _entries makes them, widened by
    # float32's rounding of them many times over): p from the last point at or below the least value, minus one,
    # to the first at or above the largest
    step = (hi - lo) / max(n - 1, 1)
    sf, sb = lo + (ent // n) * step, lo + (ent % n) * step
    tol = 1e-5 * max(abs(lo), abs(hi), hi - lo)
    a, b = np.minimum(sf, sb) - tol, np.maximum(sf, sb) + tol
    x = pts[:, 0].astype(np.float32).astype(np.float64)
    p_lo = np.clip(np.searchsorted(x, a, "right") - 1, 0, K - 1)
    p_hi = np.clip(np.searchsorted(x, b, "left"), 0, K - 1)
    count = p_hi - p_lo + 1
    lane_e = np.repeat(ent, count)
    lane_p = (np.arange(lane_e.size) - np.repeat(np.cumsum(count) - count, count)) + np.repeat(p_lo, count)
    # lanes of like lengths side by side (a packet of lanes loops as long as its longest)
    order = np.argsort(np.repeat(np.abs(sb - sf), count), kind="stable")
    lane_e, lane_p = lane_e[order], lane_p[order]
    col = pts[:, 1:4].astype(np.float32) if color is None else np.array(dr.detach(color), np.float32).T
    alp = pts[:, 4].astype(np.float32) if alpha is None else np.array(dr.detach(alpha), np.float32).ravel()
    for start in range(0, lane_e.size, int(lanes)):
        le, lp = lane_e[start:start + int(lanes)], lane_p[start:start + int(lanes)]
        # the colours: the build is linear in them, so the entries built with point p's hat for colour (where the
        # TF's colour is not clipped) are their derivatives by p's colour, no AD needed
        dC = _lane_build(tf, lo, hi, n, length_over_h, substeps, le, lp, col, alp, None)
        np.add.at(grad_c, lp, (G[le, :3] * dC).astype(np.float64))
        dE, dT = _lane_build(tf, lo, hi, n, length_over_h, substeps, le, lp, col, alp, True)
        w = (G[le] * dE).astype(np.float64).sum(axis=1)
        if Gt is not None:
            w += Gt[le].astype(np.float64) * dT
        np.add.at(grad_a, lp, w)
    return grad_c, grad_a


#: Which :func:`tf_adjoint` carries the table's adjoint to the TF's points: ``"reverse"`` (review175: review171's
#: pieces less those of width 0, counted without evaluating them, the opacities' share by one reverse pass per
#: piece), ``"pieces"`` (one lane per entry used, :func:`_tf_adjoint_pieces`, review171) or ``"lanes"``
#: (review159's, one lane per (entry, point), :func:`tf_adjoint`'s own body: the reference); ``"shared"`` (review185,
#: :func:`_tf_adjoint_shared`: whole intervals once per (diagonal, interval)): 0.79 and 0.88 of reverse's time with
#: the MNI scan's 64-point TF, 3.8 and 1.6 times it with its 7-point one (BENCHMARKS.md review185); ``"auto"`` (the
#: default, review191): ``"shared"`` where the entries used cross at least :data:`SHARED_FROM` whole TF intervals
#: (:func:`whole_intervals`), else ``"reverse"``
TF_ADJOINT = "auto"
#: (review191) the whole TF intervals the entries used must cross for ``method="auto"`` to take ``"shared"``: its
#: time less reverse's, measured on the MNI scan's adjoints (CPU seconds, 7 to 128 points, tables 256 to 2048; a
#: least-squares line through the five), is about 61 ms less 87 ns per whole interval crossed, 0 at 0.7 M: from
#: +38 ms at 35 k (16 points) and +33 ms at 0.30 M (32 points) to -78 ms at 1.8 M (64 points) and -525 ms at
#: 6.7 M (128 points); 1 M leaves a margin to reverse, the default before (BENCHMARKS.md review191)
SHARED_FROM = 1_000_000
#: (review191) :func:`_carry_pieces` with the reverse pass writes a piece's four shares of a point (3 colours, the
#: opacity) as one packet scatter-add (:func:`_hat_scatter_points`); False: a scatter-add per share
#: (:func:`_hat_scatter`, review175's)
PACKET_SCATTER = True
#: The most pieces :func:`_tf_adjoint_pieces` records at once (8 floats each)
PIECES_AT_ONCE = 1 << 22


def whole_intervals(tf, lo: float, hi: float, n: int, ent) -> int:
    """How many whole TF intervals the table's entries ``ent`` (row-major indices) cross between their two values
    (review191): per entry, the TF's breaks past its first value s_f up to its last s_b in ray order (as
    :func:`_entries` makes them, float32: rising s_f < x <= s_b, falling s_b <= x < s_f; a break at s_f is behind
    the walk's start, :func:`_breaks_behind`) less one, at least 0: the intervals :func:`_walk_shared` takes whole,
    summed onto their composites in place of walking their pieces (it takes fewer where a composite is not finite,
    where its depth ends the entry early or a quotient (x - s_f) / d rounds past 1: an estimate for
    :data:`SHARED_FROM`; the MNI scan's adjoints: 1.2 times the walk's count at 16 to 128 points). By the n grid
    values' break counts, NumPy (2.5 ms for the 272 k entries of the 64-point TF's table of 1024)."""
    x = np.asarray(tf.points[:, 0], np.float32)
    step = np.float32((hi - lo) / max(n - 1, 1))
    v = np.float32(lo) + np.arange(n, dtype=np.float32) * step
    below = np.searchsorted(x, v, "left").astype(np.int32)  # breaks < v
    at_most = np.searchsorted(x, v, "right").astype(np.int32)  # breaks <= v
    e = np.asarray(ent).astype(np.int32 if n * n < 2**31 else np.int64)
    i = e // n  # s_f's
    j = e - i * n  # s_b's
    crossed = np.where(i < j, at_most[j] - at_most[i], below[i] - below[j])
    return int(np.maximum(crossed - 1, 0).sum(dtype=np.int64))


#: (review217) :func:`tf_adjoint`, where it carries the pieces in their walk (``totals`` given, :data:`FUSED_WALK`),
#: keeps the entries' adjoint in Dr.Jit: the mask of the entries used, their indices (``dr.compress``), the count of
#: whole intervals that decides ``"auto"`` (:func:`_whole_intervals_device`) and each entry's adjoint (gathered where
#: the walk needs it), so no copy of the 4 n^2 adjoints (16 MiB at n = 1024) to NumPy, no NumPy mask, ``flatnonzero``
#: or fancy indexing per gradient, and the entries whose reverse pass was not finite found by ``dr.compress``. The
#: same entries in the same order and the same float32 values: the same bits (on one thread). False: NumPy (the code
#: before).
DEVICE_ENTRIES = True


def _device_walk(totals, method=None) -> bool:
    """(review238) Whether :func:`tf_adjoint` keeps the entries' adjoint in Dr.Jit (:data:`DEVICE_ENTRIES`: where it
    walks fused, ``totals`` given, by ``method``, None: :data:`TF_ADJOINT`); else it reads them as NumPy, and
    :meth:`PreintegrationTable.tf_gradient` hands it NumPy copies (the code before), not ``mi.Float`` copied back."""
    method = TF_ADJOINT if method is None else method
    return (DEVICE_ENTRIES and FUSED_WALK and PACKET_SCATTER and totals is not None
            and method in ("reverse", "shared", "auto"))


def _on_device(values, size: int, name: str):
    """``values`` (``mi.Float`` or NumPy, ``size`` of them: ``name``'s, for the error) as a ``mi.Float``: a Dr.Jit
    array as it is, NumPy copied to aligned memory (:func:`~rcq.backend.device_array`)."""
    if isinstance(values, mi.Float):
        if dr.width(values) != size:
            raise ValueError(f"tf_adjoint: {name} must hold {size} adjoints (got {dr.width(values)})")
        return values
    return device_array(mi.Float, np.asarray(values, np.float32).reshape(size))


def _device_entries(G, Gt, n: int):
    """The row-major indices (``mi.UInt32``, ascending: NumPy's ``flatnonzero`` order) of the entries whose adjoint
    (``G``: 4 per entry, ``Gt``: 1 per entry or None) has a component that is not 0 (NaN counts, -0 does not: the
    NumPy mask's ``!= 0``)."""
    i = dr.arange(mi.UInt32, n * n)
    used = mi.Bool(False)
    for ch in range(4):
        used |= dr.gather(mi.Float, G, 4 * i + ch) != 0.0
    if Gt is not None:
        used |= Gt != 0.0
    return dr.compress(used)


def _whole_intervals_device(tf, lo: float, hi: float, n: int, ent) -> int:
    """:func:`whole_intervals` of the entries ``ent`` (``mi.UInt32``) in Dr.Jit: the same break counts of the n grid
    values (NumPy, n of them), gathered per entry and summed (one read-back)."""
    x = np.asarray(tf.points[:, 0], np.float32)
    step = np.float32((hi - lo) / max(n - 1, 1))
    v = np.float32(lo) + np.arange(n, dtype=np.float32) * step
    below = device_array(mi.Int32, np.searchsorted(x, v, "left").astype(np.int32))
    at_most = device_array(mi.Int32, np.searchsorted(x, v, "right").astype(np.int32))
    i = ent // n
    j = ent - i * n
    crossed = dr.select(i < j, dr.gather(mi.Int32, at_most, j) - dr.gather(mi.Int32, at_most, i),
                        dr.gather(mi.Int32, below, i) - dr.gather(mi.Int32, below, j))
    return int(dr.sum(mi.UInt64(dr.maximum(crossed - 1, 0)))[0])


def _size(ent) -> int:
    """How many entries ``ent`` holds (NumPy, ``mi.UInt32`` or review246's ``(indices, places)``)."""
    return int(ent.size) if isinstance(ent, np.ndarray) else dr.width(_index(ent))


def _index(ent):
    """The table indices of ``ent``: itself, or of review246's ``(indices, places in a compacted G)`` the first."""
    return ent[0] if isinstance(ent, tuple) else ent


def _take(ent, start: int, stop: int):
    """``ent[start:stop]`` (NumPy, ``mi.UInt32`` or review246's pair, both taken)."""
    if isinstance(ent, tuple):
        return tuple(_take(e, start, stop) for e in ent)
    if isinstance(ent, np.ndarray):
        return ent[start:stop]
    stop = min(stop, dr.width(ent))
    return ent if (start, stop) == (0, dr.width(ent)) else dr.gather(mi.UInt32, ent, dr.arange(mi.UInt32, start, stop))


def _entry_adjoint(ent, G, Gt):
    """``(idx, gC, g_a, g_t)`` of the entries ``ent``: their indices (``mi.UInt32``), colours' adjoint
    (``mi.Color3f``), opacity's and depth's (``mi.Float``; ``g_t`` None without ``Gt``): uploaded from NumPy's
    ``G[ent]`` (the code before), or gathered in Dr.Jit (:data:`DEVICE_ENTRIES`: ``ent``, ``G``, ``Gt`` Dr.Jit
    arrays): the same float32 values."""
    if isinstance(ent, np.ndarray):
        idx = device_array(mi.UInt32, ent.astype(np.uint32))
        Ge = G[ent]
        gC = _device_colour(Ge[:, :3].astype(np.float32))
        g_a = device_array(mi.Float, Ge[:, 3].astype(np.float32))
        g_t = None if Gt is None else device_array(mi.Float, Gt[ent].astype(np.float32))
        return idx, gC, g_a, g_t
    ent, at = ent if isinstance(ent, tuple) else (ent, ent)  # (review246: a compacted G, read at its places)
    gC = mi.Color3f(*[dr.gather(mi.Float, G, 4 * at + ch) for ch in range(3)])
    return ent, gC, dr.gather(mi.Float, G, 4 * at + 3), None if Gt is None else dr.gather(mi.Float, Gt, at)


def _tf_adjoint_pieces(tf, lo, hi, n, length_over_h, G, Gt, ent, substeps, col, alp, lanes, reverse=False,
                       totals=None):
    r""":func:`tf_adjoint` by one lane per entry used (review171). A first walk of each entry's pieces (the build's
    own loop, :func:`_walk_pieces`) counts them; a second gives the entry's colour :math:`C` and depth
    :math:`\tau` and records each piece i (its ends, interval, transmittance :math:`T_i` before it and colour
    :math:`C_{\le i}` after it); then one flat pass over the recorded pieces carries the loss :math:`\mathcal{L}
    = g\cdot(C, \alpha) + g_\tau\tau` to each: with :math:`C = \sum_i T_i P_i`, :math:`T_i = \prod_{j<i}
    e^{-\Delta\tau_j}`,

    .. math:: \partial\mathcal{L} = \sum_i g_C\cdot T_i\,\partial P_i + \big(g_\alpha e^{-\tau} + g_\tau
              - g_C\cdot(C - C_{\le i})\big)\,\partial\Delta\tau_i,

    :math:`C - C_{\le i}` the colour the later pieces add (which :math:`e^{-\Delta\tau_i}` scales; the
    :math:`g_\alpha`, :math:`g_\tau` shares 0 where :math:`\tau \ge 10^{30}`, the capped depth, as the lanes'). A
    piece's :math:`\partial P_i`,
    :math:`\partial\Delta\tau_i` by the opacities: forward-mode AD of that piece alone (no loop; the tangent
    :math:`\epsilon\,h_p` on the interpolant, one pass per distinct point its two quarter points read, at most 4),
    scatter-added to the point; by the colours in closed form (P is linear in them, the end colours extrapolated
    :math:`1.5 c_1 - 0.5 c_3` without clip, 0 where the TF's colour is clipped: review159's lanes' sides). Non-finite
    derivatives are dropped per piece (the lanes': per entry).

    ``reverse`` (review175, ``method="reverse"``): the count is :func:`_piece_bound` (the loop's cuts alone, no piece
    evaluated: the first walk was a whole evaluation of each piece), the walk skips the pieces of width 0 (each
    break behind the entry's first u was one: 75 % of the MNI scan's pieces with a 64-point TF), and the
    opacities' share is one reverse pass per piece (:func:`_reverse_opacities`) with the forward passes on the
    pieces where it is not finite alone. ``totals`` (with ``reverse``, review205): each piece carried in the walk
    that makes it (:func:`_fused_block`)."""
    K = tf.points.shape[0]
    # (float64 sums: a 64-point TF's pieces are some millions, whose float32 sum lost 3e-5 of the largest)
    grad_c = dr.zeros(mi.Float64, 3 * K)
    grad_a = dr.zeros(mi.Float64, K)
    C0, A0 = _device_colour(col), device_array(mi.Float, alp)
    if reverse and totals is not None:  # (review205) each piece carried in the walk that makes it
        for start in range(0, _size(ent), int(lanes)):
            _fused_block(tf, lo, hi, n, length_over_h, substeps, _take(ent, start, start + int(lanes)), G, Gt, C0, A0,
                         None, None, None, None, None, None, grad_c, grad_a, totals)
        return np.array(grad_c, np.float64).reshape(3, K).T, np.array(grad_a, np.float64)
    counts = np.zeros(ent.size, np.int64)
    for start in range(0, ent.size, int(lanes)):
        block = device_array(mi.UInt32, ent[start:start + int(lanes)].astype(np.uint32))
        if reverse:
            cnt = _piece_bound(tf, lo, hi, n, length_over_h, substeps, block)
        else:
            *_, cnt = _walk_pieces(tf, lo, hi, n, length_over_h, substeps, block, C0, A0)
        counts[start:start + int(lanes)] = np.array(cnt).astype(np.int64)  # (np.array(cnt, int64): per element)
    start = 0
    while start < ent.size:
        csum = np.cumsum(counts[start:start + int(lanes)])
        stop = start + max(1, int(np.searchsorted(csum, PIECES_AT_ONCE, "right")))
        _pieces_block(tf, lo, hi, n, length_over_h, substeps, ent[start:stop], counts[start:stop], G, Gt, C0, A0,
                      grad_c, grad_a, reverse)
        start = stop
    return np.array(grad_c, np.float64).reshape(3, K).T, np.array(grad_a, np.float64)


def _piece_constants(tf, length_over_h, substeps):
    """``(X, OPQ, WQ)``: :func:`_build_table_linear`'s breaks, intervals opaque throughout, widest sub-piece per
    interval (without AD)."""
    x = tf.points[:, 0].astype(np.float32)
    a_pts = np.clip(tf.points[:, 4], 0.0, 1.0)
    a_max = np.maximum(np.r_[a_pts[:1], a_pts], np.r_[a_pts, a_pts[-1:]])
    with np.errstate(divide="ignore"):
        kappa = np.where(a_max >= 1.0, np.inf, -np.log1p(-a_max))
    a_min = np.minimum(np.r_[a_pts[:1], a_pts], np.r_[a_pts, a_pts[-1:]])
    width_q = np.where(kappa > 0.0, PIECE_DEPTH / (float(length_over_h) * np.where(kappa > 0, kappa, 1.0)), 1.0)
    WQ = np.clip(np.nan_to_num(width_q, nan=1.0 / substeps), 1.0 / substeps, 1.0).astype(np.float32)
    return device_array(mi.Float, x), mi.Bool((a_min >= 1.0).tolist()), device_array(mi.Float, WQ)


def _piece_terms(ra1, ra3, c_a, c_b, d, width, lam, opq):
    """``(P, dtau, e^-dtau, w_a, w_b, scale)`` of one piece of :func:`_build_table_linear` (``tie_inside``) from its
    quarter points' unclipped opacities ``ra1``, ``ra3``, its end colours, the entry's d = s_b - s_f, its width in
    u, the length ``lam`` and whether its interval is opaque throughout ``opq``: the build's arithmetic."""
    a1, a3 = dr.clip(ra1, 0.0, 1.0), dr.clip(ra3, 0.0, 1.0)
    a_a, a_b = clip01(1.5 * a1 - 0.5 * a3), clip01(1.5 * a3 - 0.5 * a1)
    a_a, a_b = dr.select(d == 0.0, a1, a_a), dr.select(d == 0.0, a1, a_b)
    mean = _mean_neg_log1m(a_a, a_b, clip01)
    mean = dr.select((mean == dr.inf) & (d != 0.0) & ~opq, SLIVER_MEAN, mean)
    dtau = dr.select(width > 0.0, lam * width * mean, 0.0)
    w_a, w_b, scale, ex = _linear_weights(lam * width, a_a, a_b, dtau, mean, clip=clip01)
    return scale * (w_a * c_a + w_b * c_b), dtau, ex, w_a, w_b, scale


def _walk_start(tf, lo, hi, n, length_over_h, substeps, idx, skip):
    """The adjoint walks' start for the entries ``idx``: ``(s_f, d, X, OPQ, WQ, K, lam, u, u_end, rising, ib)``,
    the entries' first value and value step, the pieces' constants, the first and last u the build takes and the
    first break (with ``skip``, the first ahead of u: :func:`_breaks_behind`; K where d = 0)."""
    s_f, s_b = _entries(lo, hi, n, "tf", idx)[1:]
    d = s_b - s_f
    X, OPQ, WQ = _piece_constants(tf, length_over_h, substeps)
    K = int(tf.points.shape[0])
    lam = dr.opaque(mi.Float, length_over_h)
    first, end = _substeps_to_take(tf, s_f, s_b, substeps)
    u = mi.Float(first) * (1.0 / substeps)
    u_end = mi.Float(end) * (1.0 / substeps)
    rising = d > 0.0
    ib0 = _breaks_behind(X, K, s_f, d, rising, u) if skip else mi.UInt32(0)
    return s_f, d, X, OPQ, WQ, K, lam, u, u_end, rising, dr.select(d == 0.0, mi.UInt32(K), ib0)


def _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end):
    """``(u_brk, q, u_next)`` of the adjoint's walks: the next break's u (2 past the last), the TF interval the
    piece lies in and the piece's end (the break, the interval's sub-cut ``WQ``, or the entry's end; one piece to
    the end where the depth passed :data:`DEPTH_DONE`)."""
    xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
    u_brk = dr.select(ib < K, (xb - s_f) / d, 2.0)
    q = dr.select(rising, ib, K - ib)
    wq = dr.select((d == 0.0) | (tau > DEPTH_DONE), 2.0, dr.gather(mi.Float, WQ, q))
    return u_brk, q, _piece_end(u, u + wq, u_brk, u_end)


def _adjoint_piece(lookup, u, u_next, d, s0, C0, A0, lam, opq, T, C, tau):
    """One piece [u, u_next] of an entry (value ``s0 + u d``) by the adjoint's arithmetic (:func:`_piece_terms` of
    the quarter points' extrapolated ends, clipped): ``(T before it, C, T, tau after it)``; the one body of
    :func:`_walk_pieces`, :func:`_walk_composites` and :func:`_walk_shared`'s two piece phases."""
    rc1, ra1 = lookup(dr.fma(dr.fma(0.25, u_next - u, u), d, s0), C0, A0)[3:]
    rc3, ra3 = lookup(dr.fma(dr.fma(0.75, u_next - u, u), d, s0), C0, A0)[3:]
    c1, c3 = dr.clip(rc1, 0.0, 1.0), dr.clip(rc3, 0.0, 1.0)
    c_a, c_b = dr.clip(1.5 * c1 - 0.5 * c3, 0.0, 1.0), dr.clip(1.5 * c3 - 0.5 * c1, 0.0, 1.0)
    P, dtau, ex = _piece_terms(ra1, ra3, c_a, c_b, d, u_next - u, lam, opq)[:3]
    return mi.Float(T), C + T * P, T * ex, tau + dtau


def _record_piece(rec, at, u, u_next, q, T_before, C, lane):
    """A walked piece's record at ``at``: (u, u_next, q, T before it, C after it, lane), as the adjoint reads it."""
    for buf, val in zip(rec, (u, u_next, mi.Float(q), T_before, C[0], C[1], C[2], mi.Float(lane)), strict=True):
        dr.scatter(buf, val, at)


@dr.syntax
def _walk_pieces(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, offset=None, rec=None, skip=False):
    """``(C, tau, count)``: :func:`_build_table_linear`'s loop for the entries ``idx`` (by lane, ``tie_inside``, the
    TF's arrays ``C0``, ``A0``) and each entry's number of pieces; with ``rec`` (8 ``mi.Float`` buffers) and
    ``offset`` (``mi.UInt32`` per lane), piece k of lane l written at ``offset[l] + k``: u, u_next, the interval q
    (as a float), T before it and C_r, C_g, C_b after it, and the lane (as a float).

    ``skip`` (review175): the loop starts at the first break ahead of the entry's first u (:func:`_breaks_behind`),
    not at the TF's first (last, falling): each break behind it was a piece of width 0, which adds exactly nothing
    (its depth is 0, so its colour's scale and every derivative's are 0) and took an iteration: 75 % of the MNI
    scan's 64-point TF's 9.5 M pieces, 58 % of its 7-point TF's 127 k. C and tau keep their bits."""
    s_f, d, X, OPQ, WQ, K, lam, u, u_end, rising, ib = _walk_start(tf, lo, hi, n, length_over_h, substeps, idx, skip)
    width_e = dr.width(idx)
    tau = dr.zeros(mi.Float, width_e)
    T = dr.full(mi.Float, 1.0, width_e)
    C = dr.zeros(mi.Color3f, width_e)
    count = dr.zeros(mi.UInt32, width_e)
    lane = dr.arange(mi.UInt32, width_e)
    recording = rec is not None
    lookup = tf.lookup_arrays  # (a callable: the TF dataclass itself must not enter the loop)
    while u < u_end:
        u_brk, q, u_next = _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end)
        opq = dr.gather(mi.Bool, OPQ, q)
        T_before, C, T, tau = _adjoint_piece(lookup, u, u_next, d, s_f, C0, A0, lam, opq, T, C, tau)
        if dr.hint(recording, mode="scalar"):
            at = offset + count
            _record_piece(rec, at, u, u_next, q, T_before, C, lane)
        count += 1
        ib = dr.select(u_brk <= u_next, ib + 1, ib)
        u = u_next
    return C, mi.Float(dr.minimum(tau, 1e30)), count


@dr.syntax
def _piece_bound(tf, lo, hi, n, length_over_h, substeps, idx):
    """Each entry's number of pieces in :func:`_walk_pieces` with ``skip`` (``mi.UInt32`` per lane of ``idx``), or
    more: its loop's cuts alone, no piece evaluated (review175; the walk took each piece's colour and depth to
    count them). The walk's cuts are these until its depth passes :data:`DEPTH_DONE`, after which it takes each
    affine piece whole (fewer pieces): the bound holds, and is the count where no entry gets that deep."""
    s_f, s_b = _entries(lo, hi, n, "tf", idx)[1:]
    d = s_b - s_f
    X, _, WQ = _piece_constants(tf, length_over_h, substeps)
    K = int(tf.points.shape[0])
    first, end = _substeps_to_take(tf, s_f, s_b, substeps)
    u = mi.Float(first) * (1.0 / substeps)
    u_end = mi.Float(end) * (1.0 / substeps)
    rising = d > 0.0
    ib = dr.select(d == 0.0, mi.UInt32(K), _breaks_behind(X, K, s_f, d, rising, u))
    count = dr.zeros(mi.UInt32, dr.width(idx))
    while u < u_end:
        xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
        u_brk = dr.select(ib < K, (xb - s_f) / d, 2.0)
        q = dr.select(rising, ib, K - ib)
        wq = dr.select(d == 0.0, 2.0, dr.gather(mi.Float, WQ, q))
        u_next = _piece_end(u, u + wq, u_brk, u_end)
        count += 1
        ib = dr.select(u_brk <= u_next, ib + 1, ib)
        u = u_next
    return count


def _breaks_behind(X, K: int, s_f, d, rising, u):
    """How many of the TF's K breaks ``X`` lie behind ``u`` in ray order (rising: from the first, else from the last):
    the count of ib with :func:`_walk_pieces`' own ``(X[ib'] - s_f) / d <= u`` (ib' = ib, or K - 1 - ib falling),
    by a bitwise binary search (that quotient rises with ib in both directions, so the predicate holds on a prefix).
    The walk's ``ib`` steps past each such break by a piece of width 0; it starts here instead."""
    cnt = mi.UInt32(0)
    step = 1 << (K.bit_length() - 1)  # the largest power of two <= K
    while step:
        cand = cnt + step
        ib = dr.minimum(cand, K) - 1
        xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib))
        ok = (cand <= K) & ((xb - s_f) / d <= u)
        cnt = dr.select(ok, cand, cnt)
        step >>= 1
    return cnt


def _pieces_block(tf, lo, hi, n, length_over_h, substeps, ent, counts, G, Gt, C0, A0, grad_c, grad_a,
                  reverse=False):
    """:func:`_tf_adjoint_pieces` for the entries ``ent`` (of ``counts`` pieces): their pieces recorded, then
    carried to the points, scatter-added into ``grad_c`` (3 K, channel-major) and ``grad_a`` (K). ``reverse``
    (review175): the walk skips the pieces of width 0 (:func:`_walk_pieces`' ``skip``; ``counts`` must be its
    counts) and the opacities' share is one reverse pass (:func:`_reverse_opacities`)."""
    total = int(counts.sum())
    idx = device_array(mi.UInt32, ent.astype(np.uint32))
    offsets = device_array(mi.UInt32, (np.cumsum(counts) - counts).astype(np.uint32))
    rec = [dr.zeros(mi.Float, max(total, 1)) for _ in range(8)]
    if reverse:  # (counts a bound, _piece_bound: the slots past a lane's own count keep T = 0, its lane's)
        rec[7] = device_array(mi.Float, np.repeat(np.arange(ent.size, dtype=np.float32), counts))
    with dr.suspend_grad():
        C_tot, tau_tot, made = _walk_pieces(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, offsets, rec,
                                            skip=reverse)
        dr.eval(C_tot, tau_tot, made, rec)
    if total == 0:
        return
    open_ = tau_tot < 1e30
    Ge = G[ent]
    gC = _device_colour(Ge[:, :3].astype(np.float32))
    g_tau = dr.select(open_, device_array(mi.Float, Ge[:, 3].astype(np.float32)) * dr.exp(-tau_tot), 0.0)
    if Gt is not None:
        g_tau += dr.select(open_, device_array(mi.Float, Gt[ent].astype(np.float32)), 0.0)
    # the tau coefficient's share of the later pieces: g_C . C_tot per lane, less g_C . C_after per piece
    lane = mi.UInt32(rec[7])
    u, u_next, q = rec[0], rec[1], mi.UInt32(rec[2])
    T, C_after = rec[3], mi.Color3f(rec[4], rec[5], rec[6])
    g_l = dr.gather(mi.Color3f, gC, lane)
    coef_tau = dr.gather(mi.Float, g_tau, lane) - dr.dot(g_l, dr.gather(mi.Color3f, C_tot, lane) - C_after)
    if reverse:  # a slot past its lane's pieces: u = u_next = 0, a piece of width 0 that adds nothing (T = 0 too)
        made_here = dr.arange(mi.UInt32, total) - dr.gather(mi.UInt32, offsets, lane) < dr.gather(mi.UInt32, made, lane)
        coef_tau = dr.select(made_here, coef_tau, 0.0)
    _, s_f, s_b = _entries(lo, hi, n, "tf", dr.gather(mi.UInt32, idx, lane))
    _carry_pieces(tf, length_over_h, substeps, u, u_next, q, T, g_l, coef_tau, s_f, s_b - s_f, C0, A0, grad_c,
                  grad_a, reverse)


def _carry_pieces(tf, length_over_h, substeps, u, u_next, q, T, g_l, coef_tau, s_f, d, C0, A0, grad_c, grad_a,
                  reverse, forward_only=False):
    """:func:`_pieces_block`'s flat pass: the pieces [u, u_next] (of interval q, values ``s_f + u d``) whose loss
    part is ``T g_l . P + coef_tau dtau`` carried to the points, scatter-added into ``grad_c``, ``grad_a``.
    ``forward_only`` (review205, with ``reverse``): the forward passes on the pieces whose reverse pass is not
    finite alone (:func:`_fused_block` carried the rest, and these pieces' colours, in its walk)."""
    K = tf.points.shape[0]
    _, OPQ, _ = _piece_constants(tf, length_over_h, substeps)
    opq = dr.gather(mi.Bool, OPQ, q)
    lam = dr.opaque(mi.Float, length_over_h)
    width = u_next - u
    v1 = dr.fma(dr.fma(0.25, width, u), d, s_f)
    v3 = dr.fma(dr.fma(0.75, width, u), d, s_f)
    with dr.suspend_grad():
        k_1, k1_1, t_1, rc1, ra1 = tf.lookup_arrays(v1, C0, A0)
        k_3, k1_3, t_3, rc3, ra3 = tf.lookup_arrays(v3, C0, A0)
        c1, c3 = dr.clip(rc1, 0.0, 1.0), dr.clip(rc3, 0.0, 1.0)
        c_a, c_b = dr.clip(1.5 * c1 - 0.5 * c3, 0.0, 1.0), dr.clip(1.5 * c3 - 0.5 * c1, 0.0, 1.0)
    packet = reverse and PACKET_SCATTER
    if reverse:  # the colours' share below from the reverse pass's own primal (one kernel for both)
        # (FUSED_SEND's pieces, tests: a keyword only where asked, as review175's test's spy passes its own)
        also = {"forward_also": _sent_also(u)} if forward_only and FUSED_SEND is not None else {}
        w_a, w_b, scale, bad, g1, g3 = _reverse_opacities(ra1, ra3, c_a, c_b, d, width, lam, opq, T, g_l, coef_tau,
                                                          (k_1, k1_1, t_1), (k_3, k1_3, t_3),
                                                          None if packet or forward_only else grad_a, **also)
        if forward_only:
            dr.eval(bad)
    else:
        with dr.suspend_grad():
            _, _, _, w_a, w_b, scale = _piece_terms(ra1, ra3, c_a, c_b, d, width, lam, opq)
    with dr.suspend_grad():
        if not forward_only:
            # colours: P = scale ((1.5 w_a - 0.5 w_b) c_1 + (1.5 w_b - 0.5 w_a) c_3), c the hats' sum where not
            # clipped
            f1 = T * scale * (1.5 * w_a - 0.5 * w_b)
            f3 = T * scale * (1.5 * w_b - 0.5 * w_a)
            shares = []
            for ch in range(3):
                if reverse:
                    v1, v3 = [dr.select((rc[ch] > 0.0) & (rc[ch] <= 1.0), g_l[ch] * f, 0.0)
                              for rc, f in ((rc1, f1), (rc3, f3))]
                    if packet:
                        shares.append((v1, v3))
                    else:
                        _hat_scatter(grad_c, ch * K, v1, v3, (k_1, k1_1, t_1), (k_3, k1_3, t_3))
                    continue
                for kk, kk1, tt, f, rc in ((k_1, k1_1, t_1, f1, rc1), (k_3, k1_3, t_3, f3, rc3)):
                    m = (rc[ch] > 0.0) & (rc[ch] <= 1.0)
                    val = g_l[ch] * f
                    dr.scatter_add(grad_c, mi.Float64(val * (1.0 - tt)), ch * K + kk, m)
                    dr.scatter_add(grad_c, mi.Float64(val * tt), ch * K + kk1, m & (kk1 != kk))
            if packet:  # (review191) the four shares of a point (3 colours, the opacity) as one packet
                shares.append((g1, g3))
                acc = _hat_scatter_points(K, shares, (k_1, k1_1, t_1), (k_3, k1_3, t_3))
                dr.eval(acc, bad)  # (one kernel: bad read after acc's gather was the reverse pass again)
                i = dr.arange(mi.UInt32, 3 * K)
                dr.scatter_add(grad_c, dr.gather(mi.Float64, acc, 4 * (i % K) + i // K), i)
                dr.scatter_add(grad_a, dr.gather(mi.Float64, acc, 4 * dr.arange(mi.UInt32, K) + 3),
                               dr.arange(mi.UInt32, K))
            dr.eval(grad_c, grad_a, bad if reverse else None)

    def hat(k, k1, t, P):
        return dr.select(k == P, 1.0 - t, 0.0) + dr.select((k1 == P) & (k1 != k), t, 0.0)

    # opacities: one forward pass per distinct point the quarter points read; the third and fourth (the quarter
    # points in two intervals: a piece within rounding of a break) on those pieces alone
    per_piece = (k_1, k1_1, t_1, ra1, k_3, k1_3, t_3, ra3, c_a, c_b, d, width, opq, T, g_l, coef_tau)
    if reverse:  # the forward passes on the pieces whose reverse pass was not finite alone (their per-point drop)
        sel = dr.compress(bad)
        if dr.width(sel) == 0:
            return
        per_piece = [dr.gather(type(v), v, sel) for v in per_piece]
        k_1, k1_1, k_3, k1_3 = per_piece[0], per_piece[1], per_piece[4], per_piece[5]
    slots = ((0, None), (1, k1_1 != k_1), (4, (k_3 != k_1) & (k_3 != k1_1)),
             (5, (k1_3 != k_3) & (k1_3 != k_1) & (k1_3 != k1_1)))
    for which, valid in slots:
        args = per_piece
        if which >= 4:
            sel = dr.compress(valid)
            if dr.width(sel) == 0:
                continue
            args = [dr.gather(type(v), v, sel) for v in per_piece]
            valid = None
        a_k1, a_k11, a_t1, a_ra1, a_k3, a_k13, a_t3, a_ra3, a_ca, a_cb, a_d, a_w, a_opq, a_T, a_g, a_coef = args
        P = args[which]
        with dr.resume_grad():
            eps = mi.Float(0.0)
            dr.enable_grad(eps)
            dr.set_grad(eps, 1.0)
            Pp, dt, *_ = _piece_terms(a_ra1 + eps * hat(a_k1, a_k11, a_t1, P), a_ra3 + eps * hat(a_k3, a_k13, a_t3, P),
                                      a_ca, a_cb, a_d, a_w, lam, a_opq)
            dr.forward_to(Pp, dt, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
            gp = [dr.grad(Pp[ch]) for ch in range(3)]
            gdt = dr.grad(dt)
        gp = [dr.select(dr.isfinite(v), v, 0.0) for v in gp]
        gdt = dr.select(dr.isfinite(gdt), gdt, 0.0)
        val = a_T * dr.dot(a_g, mi.Color3f(*gp)) + dr.select(a_coef != 0.0, a_coef * gdt, 0.0)
        dr.scatter_add(grad_a, mi.Float64(val), P, True if valid is None else valid)
        dr.eval(grad_a)


def _composite_lanes(tf, lo, hi, n, k, X=None):
    """``(s0, d, q, u_end)`` of the (diagonal, interval) lanes ``k`` of :func:`_interval_composites` (its own
    arithmetic): the interval's first value in ray order, the value step, the interval and its span in u (0 where
    no entry crosses it whole); ``X``: the TF's breaks as an array already made (default: made here)."""
    x = tf.points[:, 0].astype(np.float32)
    K = len(x)
    X = device_array(mi.Float, x) if X is None else X
    m = mi.Int32(k // (K + 1)) - (n - 1)
    q = k % (K + 1)
    step = dr.opaque(mi.Float, (hi - lo) / max(n - 1, 1))
    d = mi.Float(m) * step
    rising = m > 0
    inner = (q >= 1) & (q <= K - 1) & (m != 0)
    xa = dr.gather(mi.Float, X, dr.select(inner, q - 1, 0))
    xb = dr.gather(mi.Float, X, dr.select(inner, q, 0))
    s0 = dr.select(rising, xa, xb)
    span = dr.select(inner, (dr.select(rising, xb, xa) - s0) / dr.select(inner, d, 1.0), 0.0)
    return s0, d, q, dr.select(inner & (span <= 1.0 + 1e-3), span, 0.0)


def _composite_start(tf, lo, hi, n, length_over_h, substeps, k):
    """The opening of :func:`_walk_composites` and :func:`_walk_composites_fused` (one walk's start written once):
    ``(s0, d, q, u_end, X, lam, wq0, opq, u, tau, T, C)``, the lanes ``k``'s interval (:func:`_composite_lanes`),
    the TF's breaks and the piece constants of the interval q (:func:`_piece_constants`), the opaque length over
    h, and the walk's state at its start (u 0, depth 0, transmittance 1, colour 0)."""
    s0, d, q, u_end = _composite_lanes(tf, lo, hi, n, k)
    X, OPQ, WQ = _piece_constants(tf, length_over_h, substeps)
    width_e = dr.width(k)
    return (s0, d, q, u_end, X, dr.opaque(mi.Float, length_over_h), dr.gather(mi.Float, WQ, q),
            dr.gather(mi.Bool, OPQ, q), dr.zeros(mi.Float, width_e), dr.zeros(mi.Float, width_e),
            dr.full(mi.Float, 1.0, width_e), dr.zeros(mi.Color3f, width_e))


@dr.syntax
def _walk_composites(tf, lo, hi, n, length_over_h, substeps, k, C0, A0, offset=None, rec=None):
    """``(C, count)``: :func:`_interval_composites`' loop for its lanes ``k`` (review185), each piece by the
    adjoint's arithmetic (:func:`_piece_terms`, the unclipped interpolants) and, with ``rec`` and ``offset``,
    recorded as :func:`_walk_pieces` records (u, u_next, q, T before, C after, lane). Without ``rec`` the count
    is a bound (the cuts alone: the loop's widening past :data:`DEPTH_DONE` only merges pieces)."""
    s0, d, q, u_end, X, lam, wq0, opq, u, tau, T, C = _composite_start(tf, lo, hi, n, length_over_h, substeps, k)
    width_e = dr.width(k)
    count = dr.zeros(mi.UInt32, width_e)
    lane = dr.arange(mi.UInt32, width_e)
    recording = rec is not None
    lookup = tf.lookup_arrays
    while u < u_end:
        if dr.hint(recording, mode="scalar"):
            wq = dr.select(tau > DEPTH_DONE, 2.0, wq0)
        else:
            wq = wq0
        u_next = dr.minimum(u + wq, u_end)
        if dr.hint(recording, mode="scalar"):
            T_before, C, T, tau = _adjoint_piece(lookup, u, u_next, d, s0, C0, A0, lam, opq, T, C, tau)
            at = offset + count
            _record_piece(rec, at, u, u_next, q, T_before, C, lane)
        count += 1
        u = u_next
    return C, count


@dr.syntax
def _walk_composites_fused(tf, lo, hi, n, length_over_h, substeps, k, C0, A0, A, B, Cc, pts):
    """Returns ``bad``. :func:`_walk_composites`' recording walk of its lanes ``k`` recording nothing, each
    piece carried as it is made (:func:`_fused_piece`, into ``pts``, (K, 4) float64) with the lane's sums ``A``
    (``mi.Color3f``) and ``B`` as the entries' colour adjoint and depth coefficient and ``Cc``, the lane's
    composite colour (kept, :func:`_interval_composites`'), as the entry's colour; ``bad``: the lanes with a
    piece whose reverse pass was not finite."""
    s0, d, q, u_end, X, lam, wq0, opq, u, tau, T, C = _composite_start(tf, lo, hi, n, length_over_h, substeps, k)
    K = int(tf.points.shape[0])
    bad = dr.full(mi.Bool, False, dr.width(k))
    lookup = tf.lookup_arrays
    while u < u_end:
        u_next = dr.minimum(u + dr.select(tau > DEPTH_DONE, 2.0, wq0), u_end)
        C, T, tau, worse = _fused_piece(lookup, u, u_next, d, s0, C0, A0, lam, opq, T, C, tau, A, B, Cc, K, pts,
                                        (X, q))
        bad |= worse
        u = u_next
    return bad


#: (review217) :func:`_tf_adjoint_shared`'s composite lanes (the whole TF intervals the entries crossed, their sums A
#: and B) carried in the walk that makes their pieces (:func:`_walk_composites_fused`), as review205's fused walk
#: carries an entry's own, each piece's depth coefficient :math:`B - A\cdot(c_q - c_{\le j})` from the kept
#: composite's colour :math:`c_q` (:func:`_interval_composites`', within review183's 1e-6 of the walk's own): no count
#: walk, no record, no flat pass. Where a piece's reverse pass is not finite, the fused sums are dropped and the lanes
#: take the walk that records (the code before). With ``totals`` (the fused walk) alone. Also the lanes' mask of B
#: uploaded as an aligned array, not a Python list. False: counted, recorded, then carried (the code before).
FUSED_COMPOSITES = True


def _composites_fused(tf, lo, hi, n, length_over_h, substeps, kk, C0, A0, acc, B_np, Cq, grad_c, grad_a) -> bool:
    """:data:`FUSED_COMPOSITES`: the composite lanes ``kk`` carried by :func:`_walk_composites_fused` and added to
    ``grad_c``, ``grad_a``; False (nothing added) where some piece's reverse pass was not finite."""
    K = tf.points.shape[0]
    pts = dr.zeros(mi.Float64, 4 * K)
    with dr.suspend_grad():
        A = mi.Color3f(*[mi.Float(dr.gather(mi.Float64, acc[ch], kk)) for ch in range(3)])
        B = dr.gather(mi.Float, device_array(mi.Float, B_np.astype(np.float32)), kk)
        Cc = dr.gather(mi.Color3f, Cq, kk)
        bad = _walk_composites_fused(tf, lo, hi, n, length_over_h, substeps, kk, C0, A0, A, B, Cc, pts)
        dr.eval(bad, pts)
        if dr.any(bad)[0]:
            return False
        i = dr.arange(mi.UInt32, 3 * K)
        dr.scatter_add(grad_c, dr.gather(mi.Float64, pts, 4 * (i % K) + i // K), i)
        dr.scatter_add(grad_a, dr.gather(mi.Float64, pts, 4 * dr.arange(mi.UInt32, K) + 3), dr.arange(mi.UInt32, K))
        dr.eval(grad_c, grad_a)
    return True


#: :func:`_walk_shared`'s k_first of an entry that crosses no interval whole
NO_LANE = 0xFFFFFFFF


def _shared_start(tf, lo, hi, n, length_over_h, substeps, idx):
    """The opening of :func:`_walk_shared` and :func:`_walk_fused`: :func:`_walk_start`'s values, each entry's row of
    composite lanes (its diagonal's) and the walk's first state ``tau, T, C, k_first, k_last`` (0, 1, 0, none, 0)."""
    start = _walk_start(tf, lo, hi, n, length_over_h, substeps, idx, True)
    K, width_e = start[5], dr.width(idx)
    row = mi.UInt32(mi.Int32(idx % n) - mi.Int32(idx // n) + (n - 1)) * (K + 1)
    return (start, row, dr.zeros(mi.Float, width_e), dr.full(mi.Float, 1.0, width_e), dr.zeros(mi.Color3f, width_e),
            dr.full(mi.UInt32, NO_LANE, width_e), dr.zeros(mi.UInt32, width_e))


def _past_piece(X, K, rising, row, good, s_f, d, u_end, u_brk, u_next, ib, phase, k_first):
    """``(ib, u, phase, k_first)`` after a piece of phase 0 or 2 of :func:`_walk_shared` and :func:`_walk_fused`
    (ending at ``u_next``; ``u_brk``: the next break): the break passed, and phase 0 ended where the next TF interval
    is whole (inside the entry, its composite ``good``), ``k_first`` its composite lane."""
    passed = u_brk <= u_next
    ib = dr.select(passed, ib + 1, ib)
    xb2 = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
    whole = (phase == 0) & passed & (ib < K) & (d != 0.0) & ((xb2 - s_f) / d <= u_end)
    whole &= dr.gather(mi.Bool, good, row + dr.select(rising, ib, K - ib), whole)
    phase = dr.select(whole, mi.UInt32(1), phase)
    k_first = dr.select(whole, row + dr.select(rising, ib, K - ib), k_first)
    return ib, u_next, phase, k_first


def _whole_interval(X, K, rising, row, good, s_f, d, u_end, Cq, Eq, Tq, ib, C, T, tau, gC, acc):
    """``(C, T, tau, kq, u, ib, phase)``: one whole TF interval of phase 1 of :func:`_walk_shared` and
    :func:`_walk_fused`, its composite lane ``kq``; with ``acc`` (a list: one packet array, review191, or four), its
    shares :math:`T_q g_C` and :math:`g_C \\cdot C_{\\le q}` scatter-added at ``kq`` and the state composited (None:
    the walk that counts, the state left); phase 1 goes on where the next interval is whole and ``good``, else 2."""
    q = dr.select(rising, ib, K - ib)
    xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib))
    kq = row + q
    if acc is not None:
        T_before = mi.Float(T)
        C = C + T * dr.gather(mi.Color3f, Cq, kq)
        tau = tau + dr.gather(mi.Float, Tq, kq)
        T = T * dr.gather(mi.Float, Eq, kq)
        if len(acc) == 1:  # (review191) one packet of 4 per lane: acc point-major
            share = _packet64(*[mi.Float64(T_before * gC[ch]) for ch in range(3)], mi.Float64(dr.dot(gC, C)))
            dr.scatter_reduce(dr.ReduceOp.Add, acc[0], share, kq, mode=_packet_mode())
        else:
            for ch in range(3):
                dr.scatter_add(acc[ch], mi.Float64(T_before * gC[ch]), kq)
            dr.scatter_add(acc[3], mi.Float64(dr.dot(gC, C)), kq)
    u = (xb - s_f) / d
    ib = ib + 1
    xb2 = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
    go = (ib < K) & ((xb2 - s_f) / d <= u_end)
    go &= dr.gather(mi.Bool, good, row + dr.select(rising, ib, K - ib), go)
    return C, T, tau, kq, u, ib, dr.select(go, mi.UInt32(1), mi.UInt32(2))


@dr.syntax
def _walk_shared(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, Cq, Eq, Tq, good, offset=None, rec=None,
                 gC=None, acc=None):
    """``(C, tau, count, k_first, k_last)``: :func:`_build_table_shared`'s three phases for the entries ``idx``
    (review185), the pieces of phases 0 and 2 by the adjoint's arithmetic (:func:`_walk_pieces`' with ``skip``),
    each whole interval from the composites ``Cq``, ``Eq``, ``Tq`` where ``good`` (:func:`_composites_finite`; a
    whole interval whose composite is not ends phase 1: the rest are pieces). With ``rec``, each piece recorded as
    :func:`_walk_pieces` records it; ``count``: the pieces; ``k_first``, ``k_last``: the composite lanes of the
    entry's first and last whole intervals (consecutive in its diagonal's row, falling: from the right; k_first
    :data:`NO_LANE` where none).
    With ``acc`` (4 ``mi.Float64``, per composite lane) and ``gC`` (per lane), each whole interval scatter-adds
    :math:`T_q g_C` into ``acc[0:3]`` and :math:`g_C\\cdot C_{\\le q}` into ``acc[3]``. Without ``rec`` the pieces
    are not evaluated and ``count`` is a bound (the cuts alone, as :func:`_piece_bound`)."""
    (s_f, d, X, OPQ, WQ, K, lam, u, u_end, rising, ib), row, tau, T, C, k_first, k_last = _shared_start(
        tf, lo, hi, n, length_over_h, substeps, idx)
    width_e = dr.width(idx)
    count = dr.zeros(mi.UInt32, width_e)
    lane = dr.arange(mi.UInt32, width_e)
    recording = rec is not None
    lookup = tf.lookup_arrays
    phase = mi.UInt32(0)  # 0: up to the first whole interval; 1: whole intervals; 2: the rest
    while (u < u_end) & (phase != 1):
        u_brk, q, u_next = _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end)
        if dr.hint(recording, mode="scalar"):
            opq = dr.gather(mi.Bool, OPQ, q)
            T_before, C, T, tau = _adjoint_piece(lookup, u, u_next, d, s_f, C0, A0, lam, opq, T, C, tau)
            at = offset + count
            _record_piece(rec, at, u, u_next, q, T_before, C, lane)
        count += 1
        ib, u, phase, k_first = _past_piece(X, K, rising, row, good, s_f, d, u_end, u_brk, u_next, ib, phase, k_first)
    while phase == 1:
        C, T, tau, k_last, u, ib, phase = _whole_interval(X, K, rising, row, good, s_f, d, u_end, Cq, Eq, Tq, ib, C,
                                                          T, tau, gC, acc if recording else None)
    while u < u_end:
        u_brk, q, u_next = _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end)
        if dr.hint(recording, mode="scalar"):
            opq = dr.gather(mi.Bool, OPQ, q)
            T_before, C, T, tau = _adjoint_piece(lookup, u, u_next, d, s_f, C0, A0, lam, opq, T, C, tau)
            at = offset + count
            _record_piece(rec, at, u, u_next, q, T_before, C, lane)
        count += 1
        ib = dr.select(u_brk <= u_next, ib + 1, ib)
        u = u_next
    return C, mi.Float(dr.minimum(tau, 1e30)), count, k_first, k_last


def _tf_adjoint_shared(tf, lo, hi, n, length_over_h, G, Gt, ent, substeps, col, alp, lanes, totals=None):
    r""":func:`tf_adjoint` with ``method="shared"`` (review185): review175's per-piece reverse pass on each entry's
    partial pieces (before its first and from its last whole TF interval, :func:`_walk_shared`), and each whole
    interval's share summed onto its (diagonal, interval) composite (:func:`_interval_composites`: the same pieces
    for every entry of the diagonal that crosses the interval whole). With the entry's loss :math:`g_C\cdot C +
    g_\tau\tau` (g_tau as :func:`_pieces_block`'s, :math:`g_\alpha e^{-\tau}` included), an interval q entered at
    transmittance :math:`T_q`, left with the entry's colour :math:`C_{\le q}`, and its sub-piece j (local
    transmittance :math:`t_j`, local colour :math:`c_{\le j}` after it, the interval's :math:`c_q`): the colour
    after piece j is :math:`C_{\le q} - T_q(c_q - c_{\le j})`, so the loss's part by piece j is
    :math:`T_q g_C\cdot t_j\,\partial P_j + \big(g_\tau - g_C\cdot(C - C_{\le q}) - T_q g_C\cdot(c_q -
    c_{\le j})\big)\,\partial\Delta\tau_j`, linear in the entry's adjoint: summed over the entries,
    :math:`A = \sum T_q g_C` and :math:`B = \sum g_\tau - g_C\cdot(C - C_{\le q})` make it
    :func:`_pieces_block`'s lane with g_C = A, g_tau = B, C_tot = c_q, carried by one reverse pass per composite
    piece (:func:`_carry_pieces`). B's :math:`g_\tau - g_C\cdot C` part is the entry's alone, added over its
    consecutive whole intervals by a difference array and a prefix sum. ``totals`` (the table's entries, review205):
    the entries' own pieces carried in their walk (:func:`_fused_block`), and (review217, :data:`FUSED_COMPOSITES`)
    the composite lanes' in theirs (:func:`_composites_fused`); ``ent``, ``G``, ``Gt``: NumPy, or Dr.Jit arrays
    (:data:`DEVICE_ENTRIES`, with ``totals``)."""
    K = tf.points.shape[0]
    grad_c = dr.zeros(mi.Float64, 3 * K)
    grad_a = dr.zeros(mi.Float64, K)
    C0, A0 = _device_colour(col), device_array(mi.Float, alp)
    Cq, Eq, Tq, good = _shared_composites(tf, lo, hi, n, length_over_h, substeps, col, alp, C0, A0)
    lanes_c = (2 * n - 1) * (K + 1)
    # A (3) and sum g_C . C_after, per composite lane (PACKET_SCATTER: one array, 4 per lane)
    acc = [dr.zeros(mi.Float64, 4 * lanes_c)] if PACKET_SCATTER else [dr.zeros(mi.Float64, lanes_c) for _ in range(4)]
    diff = dr.zeros(mi.Float64, lanes_c + 1)  # B's per-entry part, as a difference array
    if totals is not None:  # (review205) the entries' own pieces carried in their walk
        for start in range(0, _size(ent), int(lanes)):
            _fused_block(tf, lo, hi, n, length_over_h, substeps, _take(ent, start, start + int(lanes)), G, Gt, C0,
                         A0, Cq, Eq, Tq, good, acc[0], diff, grad_c, grad_a, totals)
    else:  # counted, recorded, then carried (review185)
        counts = np.zeros(ent.size, np.int64)
        for start in range(0, ent.size, int(lanes)):
            block = device_array(mi.UInt32, ent[start:start + int(lanes)].astype(np.uint32))
            with dr.suspend_grad():
                cnt = _walk_shared(tf, lo, hi, n, length_over_h, substeps, block, C0, A0, Cq, Eq, Tq, good)[2]
            counts[start:start + int(lanes)] = np.array(cnt).astype(np.int64)
        start = 0
        while start < ent.size:
            csum = np.cumsum(counts[start:start + int(lanes)])
            stop = start + max(1, int(np.searchsorted(csum, PIECES_AT_ONCE, "right")))
            _shared_block(tf, lo, hi, n, length_over_h, substeps, ent[start:stop], counts[start:stop], G, Gt, C0,
                          A0, Cq, Eq, Tq, good, acc, diff, grad_c, grad_a)
            start = stop
    if len(acc) == 1:
        acc = [dr.gather(mi.Float64, acc[0], 4 * dr.arange(mi.UInt32, lanes_c) + ch) for ch in range(4)]
    B_np = np.array(acc[3], np.float64) + np.cumsum(np.array(diff, np.float64))[:lanes_c]
    # the composite lanes some entry crossed whole
    with dr.suspend_grad():
        nonzero = device_array(mi.Bool, B_np != 0.0) if FUSED_COMPOSITES else mi.Bool((B_np != 0.0).tolist())
        used = (acc[0] != 0.0) | (acc[1] != 0.0) | (acc[2] != 0.0) | nonzero
        kk = dr.compress(used)
    if dr.width(kk) == 0:
        return np.array(grad_c, np.float64).reshape(3, K).T, np.array(grad_a, np.float64)
    if FUSED_COMPOSITES and totals is not None and _composites_fused(tf, lo, hi, n, length_over_h, substeps, kk, C0,
                                                                      A0, acc, B_np, Cq, grad_c, grad_a):
        return np.array(grad_c, np.float64).reshape(3, K).T, np.array(grad_a, np.float64)
    with dr.suspend_grad():
        _, cnt = _walk_composites(tf, lo, hi, n, length_over_h, substeps, kk, C0, A0)
    cnt = np.array(cnt).astype(np.int64)
    offsets = device_array(mi.UInt32, (np.cumsum(cnt) - cnt).astype(np.uint32))
    total = int(cnt.sum())
    rec = [dr.zeros(mi.Float, max(total, 1)) for _ in range(8)]
    rec[7] = device_array(mi.Float, np.repeat(np.arange(cnt.size, dtype=np.float32), cnt))
    with dr.suspend_grad():
        C_q, made = _walk_composites(tf, lo, hi, n, length_over_h, substeps, kk, C0, A0, offsets, rec)
        dr.eval(C_q, made, rec)
    if total:
        lane = mi.UInt32(rec[7])
        A = mi.Color3f(*[mi.Float(dr.gather(mi.Float64, acc[ch], kk)) for ch in range(3)])
        B = dr.gather(mi.Float, device_array(mi.Float, B_np.astype(np.float32)), kk)
        g_l = dr.gather(mi.Color3f, A, lane)
        coef_tau = dr.gather(mi.Float, B, lane) - dr.dot(g_l, dr.gather(mi.Color3f, C_q, lane)
                                                        - mi.Color3f(rec[4], rec[5], rec[6]))
        made_here = dr.arange(mi.UInt32, total) - dr.gather(mi.UInt32, offsets, lane) < dr.gather(mi.UInt32, made,
                                                                                                   lane)
        coef_tau = dr.select(made_here, coef_tau, 0.0)
        s0, d = _composite_lanes(tf, lo, hi, n, dr.gather(mi.UInt32, kk, lane))[:2]
        _carry_pieces(tf, length_over_h, substeps, rec[0], rec[1], mi.UInt32(rec[2]), rec[3], g_l, coef_tau, s0,
                      d, C0, A0, grad_c, grad_a, True)
    return np.array(grad_c, np.float64).reshape(3, K).T, np.array(grad_a, np.float64)


#: (review205) :func:`_tf_adjoint_shared`'s composites (:func:`_interval_composites`) and their finiteness
#: (:func:`_composites_finite`), which depend on the TF (its points, the arrays the derivative is taken at), the
#: range, the table's size and the step alone, not on the entries' adjoint, are kept for the next call with the same
#: ones (:data:`_COMPOSITES`, the last :data:`COMPOSITES_KEPT`): a TF fit's views of one step, or a gradient of the
#: same TF again, take them once. False: made at each call (the code before; the same kernels, the same bits).
CACHE_COMPOSITES = True
#: how many (TF, range, size, step) keys :data:`_COMPOSITES` keeps (a leveled table asks one per level)
COMPOSITES_KEPT = 8
_COMPOSITES: dict = {}


def _shared_composites(tf, lo, hi, n, length_over_h, substeps, col, alp, C0, A0):
    """``(Cq, Eq, Tq, good)`` of :func:`_tf_adjoint_shared`, evaluated, made or taken from :data:`_COMPOSITES`
    (:data:`CACHE_COMPOSITES`; keyed by the TF's points and the arrays ``col``, ``alp`` byte for byte, the range,
    n, the step, the sub-steps and the Dr.Jit backend)."""
    key = None
    if CACHE_COMPOSITES:
        key = (np.ascontiguousarray(tf.points).tobytes(), np.ascontiguousarray(col, np.float32).tobytes(),
               np.ascontiguousarray(alp, np.float32).tobytes(), float(lo), float(hi), int(n), float(length_over_h),
               int(substeps), dr.backend_v(mi.Float))
        hit = _COMPOSITES.get(key)
        if hit is not None:
            return hit
    with dr.suspend_grad():
        Cq, Eq, Tq = _interval_composites(tf, lo, hi, n, length_over_h, substeps)
        good = _composites_finite(tf, lo, hi, n, length_over_h, substeps, C0, A0)
        dr.eval(Cq, Eq, Tq, good)
    if key is not None:
        while len(_COMPOSITES) >= COMPOSITES_KEPT:
            _COMPOSITES.pop(next(iter(_COMPOSITES)))
        _COMPOSITES[key] = (Cq, Eq, Tq, good)
    return Cq, Eq, Tq, good


def _composites_finite(tf, lo, hi, n, length_over_h, substeps, C0, A0):
    """``mi.Bool`` per lane of :func:`_interval_composites`: whether every piece of that (diagonal, interval) has a
    finite reverse pass (:func:`_reverse_opacities`' criterion, with unit weights: each partial finite). Summing
    entries' adjoints onto a composite is exact only there: elsewhere (a piece at an opacity of 1) review175's drop
    of what is not finite is per entry's piece, not linear in the entries' adjoints, so those entries walk the
    interval's pieces themselves (:func:`_walk_shared`)."""
    K = tf.points.shape[0]
    lanes_c = (2 * n - 1) * (K + 1)
    k = dr.arange(mi.UInt32, lanes_c)
    good = dr.full(mi.Bool, True, lanes_c)
    _, cnt = _walk_composites(tf, lo, hi, n, length_over_h, substeps, k, C0, A0)
    cnt = np.array(cnt).astype(np.int64)
    total = int(cnt.sum())
    if total == 0:
        return good
    offsets = device_array(mi.UInt32, (np.cumsum(cnt) - cnt).astype(np.uint32))
    rec = [dr.zeros(mi.Float, total) for _ in range(8)]
    rec[7] = device_array(mi.Float, np.repeat(np.arange(cnt.size, dtype=np.float32), cnt))
    with dr.suspend_grad():
        _walk_composites(tf, lo, hi, n, length_over_h, substeps, k, C0, A0, offsets, rec)
        dr.eval(rec)
    lane = mi.UInt32(rec[7])
    s0, d = _composite_lanes(tf, lo, hi, n, lane)[:2]
    u, u_next, q = rec[0], rec[1], mi.UInt32(rec[2])
    _, OPQ, _ = _piece_constants(tf, length_over_h, substeps)
    lam = dr.opaque(mi.Float, length_over_h)
    width = u_next - u
    with dr.suspend_grad():
        rc1, ra1 = tf.lookup_arrays(dr.fma(dr.fma(0.25, width, u), d, s0), C0, A0)[3:]
        rc3, ra3 = tf.lookup_arrays(dr.fma(dr.fma(0.75, width, u), d, s0), C0, A0)[3:]
        c1, c3 = dr.clip(rc1, 0.0, 1.0), dr.clip(rc3, 0.0, 1.0)
        c_a, c_b = dr.clip(1.5 * c1 - 0.5 * c3, 0.0, 1.0), dr.clip(1.5 * c3 - 0.5 * c1, 0.0, 1.0)
    with dr.resume_grad():
        r1, r3 = mi.Float(dr.detach(ra1)), mi.Float(dr.detach(ra3))
        dr.enable_grad(r1, r3)
        P, dtau = _piece_terms(r1, r3, c_a, c_b, d, width, lam, dr.gather(mi.Bool, OPQ, q))[:2]
        dr.backward_from(P[0] + P[1] + P[2] + dtau, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
        g1, g3 = dr.grad(r1), dr.grad(r3)
    dr.scatter(good, False, lane, ~(dr.isfinite(g1) & dr.isfinite(g3)))
    dr.eval(good)
    return good


def _shared_block(tf, lo, hi, n, length_over_h, substeps, ent, counts, G, Gt, C0, A0, Cq, Eq, Tq, good, acc, diff,
                  grad_c, grad_a):
    """:func:`_tf_adjoint_shared` for the entries ``ent`` (``counts``: :func:`_walk_shared`'s bounds): their partial
    pieces carried to the points, their whole intervals' shares scatter-added into ``acc`` and ``diff``."""
    total = int(counts.sum())
    idx = device_array(mi.UInt32, ent.astype(np.uint32))
    offsets = device_array(mi.UInt32, (np.cumsum(counts) - counts).astype(np.uint32))
    rec = [dr.zeros(mi.Float, max(total, 1)) for _ in range(8)]
    rec[7] = device_array(mi.Float, np.repeat(np.arange(ent.size, dtype=np.float32), counts))
    Ge = G[ent]
    gC = _device_colour(Ge[:, :3].astype(np.float32))
    with dr.suspend_grad():
        C_tot, tau_tot, made, k_first, k_last = _walk_shared(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0,
                                                             Cq, Eq, Tq, good, offsets, rec, gC, acc)
        dr.eval(C_tot, tau_tot, made, k_first, k_last, rec, acc)
    open_ = tau_tot < 1e30
    g_tau = dr.select(open_, device_array(mi.Float, Ge[:, 3].astype(np.float32)) * dr.exp(-tau_tot), 0.0)
    if Gt is not None:
        g_tau += dr.select(open_, device_array(mi.Float, Gt[ent].astype(np.float32)), 0.0)
    with dr.suspend_grad():
        has = k_first != NO_LANE
        x = mi.Float64(g_tau - dr.dot(gC, C_tot))
        dr.scatter_add(diff, x, dr.minimum(k_first, k_last), has)
        dr.scatter_add(diff, -x, dr.maximum(k_first, k_last) + 1, has)
        dr.eval(diff)
        if total == 0:
            return
        lane = mi.UInt32(rec[7])
        made_here = dr.arange(mi.UInt32, total) - dr.gather(mi.UInt32, offsets, lane) < dr.gather(mi.UInt32, made, lane)
        g_l = dr.gather(mi.Color3f, gC, lane)
        T, C_after = rec[3], mi.Color3f(rec[4], rec[5], rec[6])
        later = dr.gather(mi.Float, g_tau, lane) - dr.dot(g_l, dr.gather(mi.Color3f, C_tot, lane) - C_after)
        coef_tau = dr.select(made_here, later, 0.0)
        _, s_f, s_b = _entries(lo, hi, n, "tf", dr.gather(mi.UInt32, idx, lane))
    _carry_pieces(tf, length_over_h, substeps, rec[0], rec[1], mi.UInt32(rec[2]), T, g_l, coef_tau, s_f, s_b - s_f,
                  C0, A0, grad_c, grad_a, True)


#: (review205) :func:`_tf_adjoint_shared` carries each entry's own pieces to the points in the walk that makes them
#: (:func:`_walk_fused`: the piece's reverse pass and packet scatter-adds in the loop body), its coefficient of the
#: piece's depth :math:`g_\tau - g_C\cdot(C - C_{\le i})` from the table's own C and depth for the entry (the
#: replay read them), known before the walk: no count of the pieces, no record of them, no flat pass over them. Where
#: ``tf_adjoint`` is given no table (``totals`` None) or this is False: the walk counts, records, then carries (the
#: code before). The table's C and depth are the build's (:func:`_build_table_shared`), the walk's own are the
#: adjoint's arithmetic, within 1e-6 of them (review183): the coefficient moves by :math:`g_C\cdot\delta C`, the
#: gradient within review185's 1e-5 of the largest (``tests/test_review205.py``).
FUSED_WALK = True
#: tests only (review205): the share in (0, 1] of the fused walk's pieces sent to the forward passes besides those
#: whose reverse pass is not finite (none of the tests' TFs has such a piece, nor the MNI scan's), chosen by
#: :func:`_sent_also` from the piece's start; None: none
FUSED_SEND = None


def _sent_also(u):
    """The pieces (by their start u) that :data:`FUSED_SEND` sends to the forward passes, or None: the same in the
    fused walk and in its fallback's record (u recorded exactly)."""
    if FUSED_SEND is None:
        return None
    w = u * 7919.0 + 0.31
    return (w - dr.floor(w)) < float(FUSED_SEND)

#: (review205) :func:`_walk_fused` evaluates its phase 0's state before phase 1 (False: not; measured: phase 0 then
#: ran in a kernel of its own for its scatter-adds, and the next kernel marched it again for the state)
PHASE0_EVAL = True


#: (review217) :func:`_fused_piece` finds its quarter points' TF segments from the interval its piece lies in
#: (:func:`_lookup_near`: a guess checked against the segment's two breaks, which the lookup gathers anyway, and moved
#: where a value rounded past one), not by :meth:`~rcq.optics.transfer.LinearTF.lookup_arrays`' count of the breaks
#: at or below the value (K - 1 compares a lookup, two lookups a piece: 126 of a 64-point TF's loop body); the same
#: segment, so the same bits. False: the count (the code before).
KNOWN_SEGMENT = True


@dr.syntax
def _lookup_near(X, K: int, q, v, color, alpha):
    """:meth:`~rcq.optics.transfer.LinearTF.lookup_arrays` of ``v`` (``(k, k1, t, raw_c, raw_a)``, the same arithmetic
    and bits) with its segment k found from the interval q (between breaks q - 1 and q) the value lies in: k = q - 1
    (within [0, K - 1]), moved up while ``v >= X[k + 1]`` and down while not ``v >= X[k]`` (NaN too), which ends at
    the largest k >= 1 with X[k] <= v, else 0: the count's k for sorted X (ties included). A walk's quarter point
    lies inside its piece's interval but where rounding moves it past a break (a piece within rounding of one) or
    the entry's d is 0 (q from no break): a step or a few."""
    k = dr.minimum(dr.select(q > 0, q - 1, 0), K - 1)
    up = (k < K - 1) & (v >= dr.gather(mi.Float, X, dr.minimum(k + 1, K - 1)))
    down = (k > 0) & ~(v >= dr.gather(mi.Float, X, k))
    while up | down:
        k = dr.select(up, k + 1, dr.select(down, k - 1, k))
        up = (k < K - 1) & (v >= dr.gather(mi.Float, X, dr.minimum(k + 1, K - 1)))
        down = (k > 0) & ~(v >= dr.gather(mi.Float, X, k))
    return segment_interpolants(X, K, k, v, color, alpha)


def _fused_piece(lookup, u, u_next, d, s0, C0, A0, lam, opq, T, C, tau, gC, g_tau, Ct, K, pts, near=None):
    r""":func:`_adjoint_piece`'s piece (the same arithmetic, so the walk's C, T and tau keep their bits) with
    :func:`_carry_pieces`' carry of it (reverse, packet) done at once: its loss part :math:`T\,g_C\cdot P +
    c_\tau\,\Delta\tau`, :math:`c_\tau = g_\tau - g_C\cdot(C_t - C_{\le i})` (``Ct`` the entry's colour from the
    table), differentiated by the quarter points' opacities (one reverse pass of the piece's own primal: written out,
    :func:`_piece_reverse`, with :data:`HAND_REVERSE`, else Dr.Jit's AD), and the colours' closed form,
    scatter-added into ``pts`` ((K, 4) float64, point-major, :func:`_hat_scatter_points`).
    Returns ``(C, T, tau, bad)``: after the piece, and where its reverse pass was not finite (its opacities' share
    left out here, as :func:`_reverse_opacities` leaves it: the forward passes take those pieces). ``near``: ``(X,
    q)``, the TF's breaks and the piece's interval, for :func:`_lookup_near` (:data:`KNOWN_SEGMENT`)."""
    width = u_next - u
    if near is not None and KNOWN_SEGMENT:
        def lookup(v, C0, A0):
            return _lookup_near(near[0], K, near[1], v, C0, A0)
    k_1, k1_1, t_1, rc1, ra1 = lookup(dr.fma(dr.fma(0.25, width, u), d, s0), C0, A0)
    k_3, k1_3, t_3, rc3, ra3 = lookup(dr.fma(dr.fma(0.75, width, u), d, s0), C0, A0)
    c1, c3 = dr.clip(rc1, 0.0, 1.0), dr.clip(rc3, 0.0, 1.0)
    c_a, c_b = dr.clip(1.5 * c1 - 0.5 * c3, 0.0, 1.0), dr.clip(1.5 * c3 - 0.5 * c1, 0.0, 1.0)
    if HAND_REVERSE:
        P0, dtau0, ex0, w_a, w_b, scale = _piece_terms(ra1, ra3, c_a, c_b, d, width, lam, opq)
        C_after = C + T * P0
        coef = g_tau - dr.dot(gC, Ct - C_after)
        g1, g3 = _piece_reverse(ra1, ra3, c_a, c_b, d, width, lam, opq, T * gC, dr.select(coef != 0.0, coef, 0.0))
    else:
        with dr.resume_grad():
            r1, r3 = mi.Float(dr.detach(ra1)), mi.Float(dr.detach(ra3))
            dr.enable_grad(r1, r3)
            P, dtau, ex, w_a, w_b, scale = _piece_terms(r1, r3, c_a, c_b, d, width, lam, opq)
            P0, dtau0, ex0 = mi.Color3f(dr.detach(P)), mi.Float(dr.detach(dtau)), mi.Float(dr.detach(ex))
            C_after = C + T * P0
            coef = g_tau - dr.dot(gC, Ct - C_after)
            loss = T * dr.dot(gC, P) + dr.select(coef != 0.0, coef * dtau, 0.0)
            dr.backward_from(loss, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
            g1, g3 = dr.grad(r1), dr.grad(r3)
            w_a, w_b, scale = dr.detach(w_a), dr.detach(w_b), dr.detach(scale)
    ok = dr.isfinite(g1) & dr.isfinite(g3)
    sent = _sent_also(u)
    if sent is not None:
        ok &= ~sent
    g1, g3 = dr.select(ok, g1, 0.0), dr.select(ok, g3, 0.0)
    f1 = T * scale * (1.5 * w_a - 0.5 * w_b)
    f3 = T * scale * (1.5 * w_b - 0.5 * w_a)
    shares = [tuple(dr.select((rc[ch] > 0.0) & (rc[ch] <= 1.0), gC[ch] * f, 0.0) for rc, f in ((rc1, f1), (rc3, f3)))
              for ch in range(3)]
    _hat_scatter_points(K, shares + [(g1, g3)], (k_1, k1_1, t_1), (k_3, k1_3, t_3), pts)
    return C_after, T * ex0, tau + dtau0, ~ok


#: (review232) :func:`_fused_piece` takes its piece's opacity derivatives from :func:`_piece_reverse`, a hand-written
#: reverse pass of :func:`_piece_terms` (the same derivative conventions as Dr.Jit's AD of it, within a few float32
#: roundings of the terms; ``tests/test_review232.py``); False: Dr.Jit's AD traces the reverse pass in each walk
#: kernel (the code before: 1476 of the fused walk kernels' 3422 operations, review229). Measured (BENCHMARKS.md
#: review232, loaded): the walk kernels 3422 and 3396 -> 2524 and 2498 operations, 0.80 to 0.83 of their time; the
#: 64-point gradient 0.965 of before, the table adjoint alone 0.871 of its CPU seconds
HAND_REVERSE = True


def _ome_slope(t):
    """The derivative Dr.Jit's AD gives :func:`~rcq.optics.opacity.one_minus_exp` at t: 0 where t <= 0 (its
    ``dr.maximum(t, 0)`` passes no derivative at the tie), else :math:`e^{-t}` (the series below 1/16 differentiates
    to :math:`\\sum_{k<6} (-t)^k/k!`, within :math:`t^6/720 < 10^{-10}` of it), by the function's own expression
    (``exp(-max(t, 0))``: the same variable as the primal's in the kernel)."""
    return dr.select(t > 0.0, dr.exp(-max_of(t, 0.0)), 0.0)


def _piece_reverse(ra1, ra3, c_a, c_b, d, width, lam, opq, gP, gD):
    r"""``(g1, g3)``: the derivatives of :math:`L = g_P\cdot P + g_D\,\Delta\tau` (``gP`` a colour, ``gD`` a
    float, both constants) by the piece's quarter points' unclipped opacities ``ra1``, ``ra3``, where ``(P,
    dtau)`` are :func:`_piece_terms`' of the same arguments; the reverse pass written out (review232), which
    :func:`_fused_piece` took from Dr.Jit's AD before (:data:`HAND_REVERSE`).

    It recomputes the forward's values by the forward's own expressions (Dr.Jit merges the equal ones with the
    primal's in the kernel) and carries the adjoints back through them, :math:`\bar v` for
    :math:`\partial L/\partial v`. With :math:`G_a = g_P\cdot c_a`, :math:`G_b = g_P\cdot c_b` and P = scale
    (W_a c_a + W_b c_b): :math:`\bar W_a = \mathrm{scale}\,G_a`, :math:`\bar W_b = \mathrm{scale}\,G_b`, and
    :math:`\bar x \mathrel{+}= W_a G_a + W_b G_b` where scale = x (small x). Each Gauss-Legendre node t of
    :func:`_linear_weights` (weight w_g, depth :math:`\tau_g = \lambda w\,t_g`, :math:`e_g = e^{-\tau_g}`):
    W_a's term :math:`w_g w_a` and W_b's :math:`w_g e_g w_b` (where e_g > 0) give :math:`\bar w_a = w_g\bar W_a`,
    :math:`\bar w_b = w_g e_g\bar W_b`, :math:`\bar e_g = w_g w_b\bar W_b`; small x: :math:`w_a = \rho\,g(x\rho)`,
    :math:`w_b = \sigma g(x\sigma)` (:math:`\sigma = 1 - \rho`) give :math:`\bar\rho = \bar w_a(g + y g')(x\rho) -
    \bar w_b(g + y g')(x\sigma)` and :math:`\bar x \mathrel{+}= \bar w_a\rho^2 g'(x\rho) + \bar w_b\sigma^2
    g'(x\sigma)`, :math:`g' = -1/2 + y/3 - y^2/8`; else :math:`w_a = 1 - e^{-\tau_g}`, :math:`w_b = 1 -
    e^{-(x - \tau_g)}` give :math:`\bar\tau_g = \bar w_a e^{-\tau_g} - \bar w_b e^{-(x-\tau_g)}` and :math:`\bar x
    \mathrel{+}= \bar w_b e^{-(x-\tau_g)}` (:func:`_ome_slope`: 0 at a depth <= 0, as the AD's maximum), and
    :math:`\bar\tau_g \mathrel{-}= \bar e_g e_g`. :math:`\rho = \mathrm{clip}(t_g/\bar m)` passes :math:`\bar\rho /
    \bar m` to t_g and :math:`\bar\rho\,t_g` to :math:`1/\bar m` where the clip passes a derivative (Dr.Jit's clip,
    a maximum then a minimum: on (0, 1], not at 0, at 1 yes). :math:`\bar t_g = \lambda w\,\bar\tau_g +` that, to
    :math:`t_\mathrm{near} = t(B + r^2/6 + r^4/20)` (``near``, m > 0; B the node's :math:`-\ln(1 - h)` by the
    series, derivative :math:`1/(1 - h)` for h > 0, 0 at h = 0 as the AD's clip, else :math:`-\ln m`) or to
    :math:`t_\mathrm{far} = t - (w_t\ln w_t - w_a\ln w_a)/\Delta w`, and on through :math:`\ln`, r = (t/2)Δw/m,
    :math:`m = w_a + (t/2)\Delta w`, :math:`w_t = w_a + t\,\Delta w` and :math:`h = a_a + (t/2)(a_b - a_a)` to
    :math:`w_a = 1 - a_a` and :math:`\Delta w = a_a - a_b`. The depth :math:`x = \lambda w\,\bar m` (w > 0) then
    takes :math:`\bar x + g_D` to the mean :math:`\bar m`, as does :math:`1/\bar m` (:math:`-\overline{1/\bar m}
    /\bar m^2`, m > 0); none where the mean was set to :data:`SLIVER_MEAN`. :func:`_mean_neg_log1m`: its series
    :math:`-\ln(1 - (a_a + a_b)/2) + r^2/6 + r^4/20 + r^6/42 + r^8/72`, r = (a_a - a_b)/(w_a + w_b), or its
    direct :math:`1 - (w_b\ln w_b - w_a\ln w_a)/(w_b - w_a)` (:math:`(w\ln w)' = \ln w + 1`, w > 0), nothing
    where both ends are opaque. The ends' clips (``clip01``) pass 1; :math:`a_a = 1.5 a_1 - 0.5 a_3`, :math:`a_b
    = 1.5 a_3 - 0.5 a_1` (both a_1 where d = 0) and the quarter points' ``dr.clip`` (derivative on (0, 1]) give g1
    and g3. Where the AD multiplied an adjoint of 0 by an infinite partial (a branch not taken), Dr.Jit gives 0;
    here the branches not taken are selected out, so the same 0."""
    xs, ws = _gauss_legendre(4)
    # the forward (the expressions of _piece_terms, _mean_neg_log1m and _linear_weights)
    a1, a3 = dr.clip(ra1, 0.0, 1.0), dr.clip(ra3, 0.0, 1.0)
    flat = d == 0.0
    a_a = dr.select(flat, a1, clip01(1.5 * a1 - 0.5 * a3))
    a_b = dr.select(flat, a1, clip01(1.5 * a3 - 0.5 * a1))
    aa, ab = clip01(a_a), clip01(a_b)
    wa, wb = 1.0 - aa, 1.0 - ab
    s = wa + wb
    pos = s > 0.0
    s1 = dr.select(pos, s, 1.0)
    r = dr.select(pos, (aa - ab) / s1, 0.0)
    r2 = r * r
    hs = 0.5 * (aa + ab)
    series = neg_log1m(hs) + r2 * (1.0 / 6.0 + r2 * (1.0 / 20.0 + r2 * (1.0 / 42.0 + r2 / 72.0)))
    lwa = dr.log(dr.select(wa > 0.0, wa, 1.0))
    lwb = dr.log(dr.select(wb > 0.0, wb, 1.0))
    xla = dr.select(wa > 0.0, wa * lwa, 0.0)
    den = dr.select(wb != wa, wb - wa, 1.0)
    num = dr.select(wb > 0.0, wb * lwb, 0.0) - xla
    use_series = dr.abs(r) < 0.1
    mean0 = dr.select(s <= 0.0, dr.inf, dr.select(use_series, series, 1.0 - num / den))
    sliver = (mean0 == dr.inf) & (d != 0.0) & ~opq
    mean = dr.select(sliver, SLIVER_MEAN, mean0)
    lw = mi.Float(lam * width)
    x = dr.select(width > 0.0, lw * mean, 0.0)
    small = x < 1e-2
    inv_mean = dr.select(mean > 0.0, dr.rcp(dr.select(mean > 0.0, mean, 1.0)), 0.0)
    dw = aa - ab
    g = lambda y: dr.fma(y, dr.fma(y, dr.fma(y, -1.0 / 24.0, 1.0 / 6.0), -0.5), 1.0)  # noqa: E731
    g_slope = lambda y: dr.fma(y, dr.fma(y, -1.0 / 8.0, 1.0 / 3.0), -0.5)  # noqa: E731
    nodes, W_a, W_b = [], mi.Float(0.0), mi.Float(0.0)
    for xg, wg in zip((0.5 * (xs + 1.0)).tolist(), (0.5 * ws).tolist(), strict=True):
        wt = dr.fma(xg, dw, wa)
        m = wa + 0.5 * xg * dw
        m1 = dr.select(m > 0.0, m, 1.0)
        rn = dr.select(m > 0.0, 0.5 * xg * dw / m1, 0.0)
        near = dr.abs(rn) < 0.1
        arg = dr.select(near, m, wt)
        lg = dr.log(dr.select(arg > 0.0, arg, 1.0))
        rn2 = rn * rn
        hm = aa + 0.5 * xg * (ab - aa)
        low = hm < 0.0625
        t_near = xg * (dr.select(low, _node_depth(hm), -lg) + rn2 * (1.0 / 6.0 + rn2 / 20.0))
        xlt = dr.select(wt > 0.0, wt * lg, 0.0)
        dwn = dr.select(near, 1.0, dw)
        quot = (xlt - xla) / dwn
        tg = dr.select(near, dr.select(m > 0.0, t_near, dr.inf), xg - quot)
        tau_g = dr.select(lw > 0.0, lw * tg, 0.0)
        eg = dr.exp(-tau_g)
        v = tg * inv_mean
        rho = dr.select(inv_mean > 0.0, dr.clip(v, 0.0, 1.0), 0.0)
        y1, y2 = x * rho, x * (1.0 - rho)
        w_a = dr.select(small, rho * g(y1), one_minus_exp(tau_g))
        yb = x - tau_g
        w_b = dr.select(small, (1.0 - rho) * g(y2), one_minus_exp(yb))
        W_a += wg * w_a
        W_b += dr.select(eg > 0.0, wg * eg * w_b, 0.0)
        nodes.append((xg, wg, wt, m, rn, near, arg, lg, hm, low, dwn, quot, tg, tau_g, eg, v, rho, y1, y2, w_b, yb))
    # the reverse
    G_a, G_b = dr.dot(gP, c_a), dr.dot(gP, c_b)
    scale = dr.select(small, x, 1.0)
    bWa, bWb = scale * G_a, scale * G_b
    bx = dr.select(small, W_a * G_a + W_b * G_b, 0.0)
    b_inv, b_xla, b_wa, b_dw, b_aa, b_ab = (mi.Float(0.0) for _ in range(6))
    for xg, wg, wt, m, rn, near, arg, lg, hm, low, dwn, quot, tg, tau_g, eg, v, rho, y1, y2, w_b, yb in nodes:
        bwa = wg * bWa
        seen = eg > 0.0
        bwb = dr.select(seen, wg * eg * bWb, 0.0)
        b_eg = dr.select(seen, wg * w_b * bWb, 0.0)
        s1p, s2p = g_slope(y1), g_slope(y2)
        b_rho = dr.select(small, bwa * dr.fma(y1, s1p, g(y1)) - bwb * dr.fma(y2, s2p, g(y2)), 0.0)
        sig = 1.0 - rho
        b_y = dr.select(small, 0.0, bwb * _ome_slope(yb))
        bx += dr.select(small, bwa * rho * rho * s1p + bwb * sig * sig * s2p, b_y)
        b_tau = dr.select(small, 0.0, bwa * _ome_slope(tau_g) - b_y) - b_eg * eg
        live = (inv_mean > 0.0) & (v > 0.0) & (v <= 1.0)
        b_tg = dr.select(live, b_rho * inv_mean, 0.0) + dr.select(lw > 0.0, b_tau * lw, 0.0)
        b_inv += dr.select(live, b_rho * tg, 0.0)
        b_tn = dr.select(near & (m > 0.0), b_tg, 0.0)
        b_tf = dr.select(near, 0.0, b_tg)
        # t_far = t - quot, quot = (xlt - xla) / dw (~near: dwn = dw)
        b_num = -b_tf / dwn
        b_dw -= b_num * quot
        b_xla -= b_num
        ok_t = wt > 0.0
        b_wt = dr.select(ok_t, b_num * lg, 0.0)
        b_lg = dr.select(ok_t, b_num * wt, 0.0)
        # t_near = t (B + r^2/6 + r^4/20) (near, m > 0: there arg = m, so one reciprocal of arg serves ln and rn)
        b_B = xg * b_tn
        b_r = 2.0 * rn * (b_B * (1.0 / 6.0 + rn * rn / 10.0))
        b_hm = dr.select(low & (hm > 0.0), b_B / (1.0 - hm), 0.0)
        b_lg -= dr.select(low, 0.0, b_B)
        inv_arg = dr.select(arg > 0.0, dr.rcp(dr.select(arg > 0.0, arg, 1.0)), 0.0)
        b_arg = b_lg * inv_arg
        b_m = dr.select(near, b_arg, 0.0)
        b_wt += dr.select(near, 0.0, b_arg)
        # rn = (t/2) dw / m (b_r is 0 but where near and m > 0)
        u_r = b_r * inv_arg
        b_dw += (0.5 * xg) * u_r
        b_m -= u_r * rn
        b_wa += b_m + b_wt
        b_dw += (0.5 * xg) * b_m + xg * b_wt
        b_aa += b_hm * (1.0 - 0.5 * xg)
        b_ab += b_hm * (0.5 * xg)
    b_mean = dr.select(mean > 0.0, -b_inv * inv_mean * inv_mean, 0.0)
    b_wa += dr.select(wa > 0.0, b_xla * (lwa + 1.0), 0.0)
    b_mean += dr.select(width > 0.0, (bx + gD) * lw, 0.0)
    b_m0 = dr.select(sliver, 0.0, b_mean)
    # _mean_neg_log1m: the series or the direct form
    ser, dire = pos & use_series, pos & ~use_series
    b_hs = dr.select(ser & (hs > 0.0), b_m0 / (1.0 - hs), 0.0)
    b_rm = 2.0 * r * dr.select(ser, b_m0 * (1.0 / 6.0 + r2 * (1.0 / 10.0 + r2 * (1.0 / 14.0 + r2 / 18.0))), 0.0)
    b_n = dr.select(pos, b_rm / s1, 0.0)
    b_s = dr.select(pos, -b_rm * r / s1, 0.0)
    b_N = dr.select(dire, -b_m0 / den, 0.0)
    b_den = dr.select(dire, b_m0 * (num / den) / den, 0.0)
    b_wb = dr.select(wb > 0.0, b_N * (lwb + 1.0), 0.0) + b_den
    b_wa += dr.select(wa > 0.0, -b_N * (lwa + 1.0), 0.0) - b_den + b_s
    b_wb += b_s
    b_aa += 0.5 * b_hs + b_n + b_dw - b_wa
    b_ab += 0.5 * b_hs - b_n - b_dw - b_wb
    b_a1 = dr.select(flat, b_aa + b_ab, 1.5 * b_aa - 0.5 * b_ab)
    b_a3 = dr.select(flat, 0.0, 1.5 * b_ab - 0.5 * b_aa)
    return (dr.select((ra1 > 0.0) & (ra1 <= 1.0), b_a1, 0.0), dr.select((ra3 > 0.0) & (ra3 <= 1.0), b_a3, 0.0))


@dr.syntax
def _walk_fused(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, Cq, Eq, Tq, good, gC, acc, g_tau, Ct, pts):
    """``(C, tau, k_first, k_last, bad)``: :func:`_walk_shared`'s walk recording nothing, each piece of phases 0 and 2
    carried as it is made (:func:`_fused_piece`, into ``pts[0]`` and ``pts[1]``: phase 0's and 2's, two arrays, as
    one array's packet scatter-adds from two loops made two kernels, the second marching phase 0 again, 3.4 k
    operations a lane), the whole intervals' shares into ``acc`` as there; ``bad``: the entries with a piece whose
    reverse pass was not finite."""
    (s_f, d, X, OPQ, WQ, K, lam, u, u_end, rising, ib), row, tau, T, C, k_first, k_last = _shared_start(
        tf, lo, hi, n, length_over_h, substeps, idx)
    bad = dr.full(mi.Bool, False, dr.width(idx))
    lookup = tf.lookup_arrays
    phase = mi.UInt32(0)  # 0: up to the first whole interval; 1: whole intervals; 2: the rest
    while (u < u_end) & (phase != 1):
        u_brk, q, u_next = _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end)
        opq = dr.gather(mi.Bool, OPQ, q)
        C, T, tau, worse = _fused_piece(lookup, u, u_next, d, s_f, C0, A0, lam, opq, T, C, tau, gC, g_tau, Ct, K,
                                        pts[0], (X, q))
        bad |= worse
        ib, u, phase, k_first = _past_piece(X, K, rising, row, good, s_f, d, u_end, u_brk, u_next, ib, phase, k_first)
    # (phase 0's state evaluated here: else its loop ran in a kernel of its own for its scatter-adds, and the next
    # kernel marched it again for the state, 3.4 k operations a lane)
    if dr.hint(PHASE0_EVAL, mode="scalar"):
        dr.eval(u, ib, C, T, tau, bad, phase, k_first, pts[0])
    while phase == 1:
        C, T, tau, k_last, u, ib, phase = _whole_interval(X, K, rising, row, good, s_f, d, u_end, Cq, Eq, Tq, ib, C,
                                                          T, tau, gC, [acc])
    while u < u_end:
        u_brk, q, u_next = _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end)
        opq = dr.gather(mi.Bool, OPQ, q)
        C, T, tau, worse = _fused_piece(lookup, u, u_next, d, s_f, C0, A0, lam, opq, T, C, tau, gC, g_tau, Ct, K,
                                        pts[1], (X, q))
        bad |= worse
        ib = dr.select(u_brk <= u_next, ib + 1, ib)
        u = u_next
    return C, mi.Float(dr.minimum(tau, 1e30)), k_first, k_last, bad


@dr.syntax
def _walk_pieces_fused(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, gC, g_tau, Ct, pts):
    """``(C, tau, bad)``: :func:`_walk_pieces`' walk with ``skip`` recording nothing, each piece carried as it is made
    (:func:`_fused_piece`, into ``pts``); ``bad`` as :func:`_walk_fused`'s."""
    s_f, d, X, OPQ, WQ, K, lam, u, u_end, rising, ib = _walk_start(tf, lo, hi, n, length_over_h, substeps, idx, True)
    width_e = dr.width(idx)
    tau = dr.zeros(mi.Float, width_e)
    T = dr.full(mi.Float, 1.0, width_e)
    C = dr.zeros(mi.Color3f, width_e)
    bad = dr.full(mi.Bool, False, width_e)
    lookup = tf.lookup_arrays
    while u < u_end:
        u_brk, q, u_next = _next_cut(X, K, WQ, ib, rising, s_f, d, tau, u, u_end)
        opq = dr.gather(mi.Bool, OPQ, q)
        C, T, tau, worse = _fused_piece(lookup, u, u_next, d, s_f, C0, A0, lam, opq, T, C, tau, gC, g_tau, Ct, K,
                                        pts, (X, q))
        bad |= worse
        ib = dr.select(u_brk <= u_next, ib + 1, ib)
        u = u_next
    return C, mi.Float(dr.minimum(tau, 1e30)), bad


def _entry_terms(ent, G, Gt, totals):
    """``(idx, gC, g_tau, Ct, g_a, g_t)`` of :func:`_fused_block`'s entries ``ent``: their indices, colours' adjoint,
    the depth's coefficient :math:`g_\\alpha e^{-\\tau} + g_\\tau` (0 where the depth is capped, 1e30) and colour,
    both from the table's ``totals`` ((rgba, depth or None), ``mi.Float``: 4 and 1 per entry; without depths every
    entry's is below ln 2 and :math:`e^{-\\tau} = 1 - \\alpha`; a third item, review217's: the index in them of the
    table's first entry, a leveled table's level), and the opacity's and depth's adjoints (:func:`_entry_adjoint`)."""
    idx, gC, g_a, g_t = _entry_adjoint(ent, G, Gt)
    rgba, depth, *at = totals
    at = idx if not at or at[0] == 0 else idx + at[0]  # (review217: a leveled table's level, its first entry)
    Ct = mi.Color3f(*[dr.gather(mi.Float, rgba, at * 4 + ch) for ch in range(3)])
    if depth is not None:
        tau_t = dr.gather(mi.Float, depth, at)
        open_, ex = tau_t < 1e30, dr.exp(-tau_t)
    else:
        open_, ex = mi.Bool(True), 1.0 - dr.gather(mi.Float, rgba, at * 4 + 3)
    g_tau = dr.select(open_, g_a * ex, 0.0)
    if g_t is not None:
        g_tau += dr.select(open_, g_t, 0.0)
    return idx, gC, g_tau, Ct, g_a, g_t


def _fused_block(tf, lo, hi, n, length_over_h, substeps, ent, G, Gt, C0, A0, Cq, Eq, Tq, good, acc, diff, grad_c,
                 grad_a, totals):
    """:func:`_shared_block` by :func:`_walk_fused` (:data:`FUSED_WALK`): the entries ``ent``'s own pieces carried in
    their walk, the whole intervals' shares into ``acc`` and ``diff`` (its per-entry part from the walk's own C and
    tau, as :func:`_shared_block`'s), then, for the entries with a piece whose reverse pass was not finite, those
    pieces' forward passes (their walk recorded, :func:`_carry_pieces` with ``forward_only``). ``Cq`` None: review175's
    reverse (:func:`_pieces_block`) by :func:`_walk_pieces_fused`, no whole intervals (``acc``, ``diff`` None)."""
    K = tf.points.shape[0]
    shared = Cq is not None
    idx, gC, g_tau_t, Ct, g_a, g_t = _entry_terms(ent, G, Gt, totals)
    pts = dr.zeros(mi.Float64, 4 * K)
    with dr.suspend_grad():
        if not shared:
            _, _, bad = _walk_pieces_fused(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, gC, g_tau_t, Ct, pts)
            dr.eval(bad, pts)
            i = dr.arange(mi.UInt32, 3 * K)
            dr.scatter_add(grad_c, dr.gather(mi.Float64, pts, 4 * (i % K) + i // K), i)
            dr.scatter_add(grad_a, dr.gather(mi.Float64, pts, 4 * dr.arange(mi.UInt32, K) + 3),
                           dr.arange(mi.UInt32, K))
            dr.eval(grad_c, grad_a)
            sel = _flagged(ent, bad)
    if not shared:
        if sel is not None:
            _fused_fallback(tf, lo, hi, n, length_over_h, substeps, sel, G, Gt, C0, A0, None, None, None, None,
                            grad_c, grad_a, totals)
        return
    pts2 = dr.zeros(mi.Float64, 4 * K)
    with dr.suspend_grad():
        C_tot, tau_tot, k_first, k_last, bad = _walk_fused(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, Cq,
                                                           Eq, Tq, good, gC, acc, g_tau_t, Ct, (pts, pts2))
        dr.eval(C_tot, tau_tot, k_first, k_last, bad, pts, pts2, acc)
        pts = pts + pts2
        open_ = tau_tot < 1e30
        g_tau = dr.select(open_, g_a * dr.exp(-tau_tot), 0.0)
        if g_t is not None:
            g_tau += dr.select(open_, g_t, 0.0)
        has = k_first != NO_LANE
        x = mi.Float64(g_tau - dr.dot(gC, C_tot))
        dr.scatter_add(diff, x, dr.minimum(k_first, k_last), has)
        dr.scatter_add(diff, -x, dr.maximum(k_first, k_last) + 1, has)
        i = dr.arange(mi.UInt32, 3 * K)
        dr.scatter_add(grad_c, dr.gather(mi.Float64, pts, 4 * (i % K) + i // K), i)
        dr.scatter_add(grad_a, dr.gather(mi.Float64, pts, 4 * dr.arange(mi.UInt32, K) + 3), dr.arange(mi.UInt32, K))
        dr.eval(diff, grad_c, grad_a)
        sel = _flagged(ent, bad)
    if sel is not None:
        _fused_fallback(tf, lo, hi, n, length_over_h, substeps, sel, G, Gt, C0, A0, Cq, Eq, Tq, good, grad_c,
                        grad_a, totals)


def _flagged(ent, bad):
    """The entries of ``ent`` where ``bad`` (``mi.Bool`` per entry) holds, as ``ent`` is held (NumPy or
    ``mi.UInt32``: ``dr.compress``, :data:`DEVICE_ENTRIES`), or None where none."""
    if isinstance(ent, np.ndarray):
        sel = np.flatnonzero(np.array(bad, np.bool_))
        return ent[sel] if sel.size else None
    sel = dr.compress(bad)
    if not dr.width(sel):
        return None
    if isinstance(ent, tuple):  # (review246) the pair, both taken
        return tuple(dr.gather(mi.UInt32, e, sel) for e in ent)
    return dr.gather(mi.UInt32, ent, sel)


def _fused_fallback(tf, lo, hi, n, length_over_h, substeps, e, G, Gt, C0, A0, Cq, Eq, Tq, good, grad_c, grad_a,
                    totals):
    """:func:`_fused_block`'s entries ``e`` with a piece whose reverse pass was not finite: their pieces counted and
    recorded (:func:`_walk_shared`, or :func:`_piece_bound` and :func:`_walk_pieces` where ``Cq`` is None), the
    forward passes on those pieces alone (:func:`_carry_pieces`' ``forward_only``), with :func:`_fused_piece`'s
    coefficients (the table's C and depth)."""
    idx, gC, g_tau_t, Ct = _entry_terms(e, G, Gt, totals)[:4]
    shared = Cq is not None
    with dr.suspend_grad():
        if shared:
            counts = np.array(_walk_shared(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, Cq, Eq, Tq, good)[2])
        else:
            counts = np.array(_piece_bound(tf, lo, hi, n, length_over_h, substeps, idx))
    counts = counts.astype(np.int64)
    total = int(counts.sum())
    offsets = device_array(mi.UInt32, (np.cumsum(counts) - counts).astype(np.uint32))
    rec = [dr.zeros(mi.Float, max(total, 1)) for _ in range(8)]
    rec[7] = device_array(mi.Float, np.repeat(np.arange(_size(e), dtype=np.float32), counts))
    with dr.suspend_grad():
        if shared:
            scratch = [dr.zeros(mi.Float64, 4 * dr.width(good))]  # (the whole intervals' shares: already in acc)
            made = _walk_shared(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, Cq, Eq, Tq, good, offsets, rec,
                                gC, scratch)[2]
        else:
            made = _walk_pieces(tf, lo, hi, n, length_over_h, substeps, idx, C0, A0, offsets, rec, skip=True)[2]
        dr.eval(made, rec)
        lane = mi.UInt32(rec[7])
        made_here = dr.arange(mi.UInt32, total) - dr.gather(mi.UInt32, offsets, lane) < dr.gather(mi.UInt32, made, lane)
        g_l = dr.gather(mi.Color3f, gC, lane)
        C_after = mi.Color3f(rec[4], rec[5], rec[6])
        later = dr.gather(mi.Float, g_tau_t, lane) - dr.dot(g_l, dr.gather(mi.Color3f, Ct, lane) - C_after)
        coef_tau = dr.select(made_here, later, 0.0)
        _, s_f, s_b = _entries(lo, hi, n, "tf", dr.gather(mi.UInt32, idx, lane))
    _carry_pieces(tf, length_over_h, substeps, rec[0], rec[1], mi.UInt32(rec[2]), rec[3], g_l, coef_tau, s_f, s_b - s_f,
                  C0, A0, grad_c, grad_a, True, forward_only=True)


def _reverse_opacities(ra1, ra3, c_a, c_b, d, width, lam, opq, T, g_l, coef_tau, at1, at3, grad_a,
                       forward_also=None):
    r"""The opacities' share of :func:`_pieces_block` by one reverse pass (review175): per piece, the loss's part
    :math:`L_i = T_i\,g_C\cdot P_i + c_{\tau,i}\,\Delta\tau_i` (:func:`_tf_adjoint_pieces`) differentiated by its
    two quarter points' unclipped opacities ``ra1``, ``ra3`` (``dr.backward_from``: the pieces are independent, so
    each element's adjoint is its own piece's), each scatter-added to the two points its interpolant reads (``at1``,
    ``at3``: their ``(k, k1, t)``) by its hat weights 1 - t and t: point p's share :math:`\partial L_i/\partial r_1
    h_1(p) + \partial L_i/\partial r_3 h_3(p)` is the forward passes' tangent :math:`\epsilon\,(h_1(p), h_3(p))`
    (review171), one pass in place of two to four. Returns ``(w_a, w_b, scale, bad, g1, g3)``: the piece's weights
    (detached: the colours' share) and where the pass was not finite, whose pieces add nothing here (the forward
    passes take them, dropping what is not finite point by point as review171's), and the two shares, 0 there
    (``grad_a`` None: not scattered here, :func:`_hat_scatter_points` takes them with the colours'). ``forward_also``
    (a mask per piece, or None): pieces left to the forward passes besides (a test's: the MNI scan's pieces are all
    finite)."""
    k_1, k1_1, t_1 = at1
    k_3, k1_3, t_3 = at3
    with dr.resume_grad():
        r1, r3 = mi.Float(dr.detach(ra1)), mi.Float(dr.detach(ra3))
        dr.enable_grad(r1, r3)
        P, dtau, _, w_a, w_b, scale = _piece_terms(r1, r3, c_a, c_b, d, width, lam, opq)
        loss = T * dr.dot(g_l, P) + dr.select(coef_tau != 0.0, coef_tau * dtau, 0.0)
        dr.backward_from(loss, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
        g1, g3 = dr.grad(r1), dr.grad(r3)
        w_a, w_b, scale = dr.detach(w_a), dr.detach(w_b), dr.detach(scale)
    ok = dr.isfinite(g1) & dr.isfinite(g3)
    if forward_also is not None:
        ok &= ~forward_also
    g1, g3 = dr.select(ok, g1, 0.0), dr.select(ok, g3, 0.0)
    if grad_a is not None:
        _hat_scatter(grad_a, 0, g1, g3, at1, at3)
    return w_a, w_b, scale, ~ok, g1, g3


def _hat_scatter(target, base, v1, v3, at1, at3):
    """Scatter-add ``v1`` and ``v3`` (per piece: a share by its quarter points' interpolants, ``at1``, ``at3`` their
    ``(k, k1, t)``) into ``target`` at ``base`` + the points by their hat weights 1 - t and t (k1 only where it is
    not k). Where both quarter points read the same two points (all but the pieces within rounding of a break),
    the two shares go in one scatter per point: 2 scatters a piece, not 4 (review175: the reverse pass's 16
    Float64 scatter-adds a piece were half its time: 0.88 s, 0.41 s without the colours' 12, at 64 points). Each
    share is taken to float64 before the two are added, as before."""
    k_1, k1_1, t_1 = at1
    k_3, k1_3, t_3 = at3
    same = (k_3 == k_1) & (k1_3 == k1_1)
    w1, w3 = mi.Float64(v3 * (1.0 - t_3)), mi.Float64(v3 * t_3)
    dr.scatter_add(target, mi.Float64(v1 * (1.0 - t_1)) + dr.select(same, w1, 0.0), base + k_1)
    dr.scatter_add(target, mi.Float64(v1 * t_1) + dr.select(same, w3, 0.0), base + k1_1, k1_1 != k_1)
    dr.scatter_add(target, w1, base + k_3, ~same)
    dr.scatter_add(target, w3, base + k1_3, ~same & (k1_3 != k_3))


def _packet_mode():
    """The packet scatter-adds' mode: LLVM ``Expand`` (Dr.Jit writes packets only to per-thread copies there, as
    :func:`rcq.march.adjoint.packet_mode`), elsewhere ``Auto``."""
    return dr.ReduceMode.Expand if dr.backend_v(mi.Float) == dr.JitBackend.LLVM else dr.ReduceMode.Auto


def _packet64(*values):
    """The float64 values as one packet (``ArrayXf64`` of the variant's backend)."""
    return sys.modules[mi.Float64.__module__].ArrayXf64(*values)


def _hat_scatter_points(K, shares, at1, at3, acc=None):
    """:func:`_hat_scatter` of the four shares of a piece (``shares``: ``(v1, v3)`` of the colours r, g, b and
    the opacity) by one packet scatter-add of 4 float64 per point (review191), into a point-major (K, 4) array,
    returned (not evaluated; its caller adds it to ``grad_c`` and ``grad_a``): per piece 2 packets where both quarter
    points read the same two points, not 8 scatter-adds (2 a share), whose float64 writes were a fifth of the
    reverse pass's time (measured: 8 single scatter-adds of 2.35 M pieces into 64 points 69 ms of CPU, 2 packets
    of 4 12 ms). The same float64 terms and masks (a share taken to float64 before the two quarter points' are
    added; k1 = k, the last point, masked out), so the sums differ from :func:`_hat_scatter`'s by their order
    alone. ``acc``: the (K, 4) array to add to (review205: :func:`_walk_fused`'s, made before its loop), else a
    new one."""
    k_1, k1_1, t_1 = at1
    k_3, k1_3, t_3 = at3
    same = (k_3 == k_1) & (k1_3 == k1_1)
    mode = _packet_mode()
    lo1, hi1, lo3, hi3 = [], [], [], []
    for v1, v3 in shares:
        w1, w3 = mi.Float64(v3 * (1.0 - t_3)), mi.Float64(v3 * t_3)
        lo1.append(mi.Float64(v1 * (1.0 - t_1)) + dr.select(same, w1, 0.0))
        hi1.append(mi.Float64(v1 * t_1) + dr.select(same, w3, 0.0))
        lo3.append(w1)
        hi3.append(w3)
    acc = dr.zeros(mi.Float64, 4 * K) if acc is None else acc
    dr.scatter_reduce(dr.ReduceOp.Add, acc, _packet64(*lo1), k_1, mode=mode)
    dr.scatter_reduce(dr.ReduceOp.Add, acc, _packet64(*hi1), k1_1, k1_1 != k_1, mode=mode)
    dr.scatter_reduce(dr.ReduceOp.Add, acc, _packet64(*lo3), k_3, ~same, mode=mode)
    dr.scatter_reduce(dr.ReduceOp.Add, acc, _packet64(*hi3), k1_3, ~same & (k1_3 != k_3), mode=mode)
    return acc


def _lane_build(tf, lo, hi, n, length_over_h, substeps, lane_e, lane_p, col, alp, opacity):
    r"""The entry ``lane_e`` of each lane differentiated by its point ``lane_p``'s colour (``opacity`` None: the
    (lanes, 3) colours of the entries built with the hat :math:`h_p` as the TF's colour, 0 where the TF's own
    colour is clipped, the derivative Dr.Jit's clip takes there) or opacity (``(dE (lanes, 4), d_tau (lanes,))``
    by one forward-mode build, the tangent :math:`\epsilon\,h_p` on the opacity's interpolant), NumPy
    (:func:`tf_adjoint`)."""
    with dr.resume_grad(when=opacity is not None):
        C, A = _device_colour(col), device_array(mi.Float, alp)
        eps = mi.Float(0.0)
        if opacity is not None:
            dr.enable_grad(C, A)  # (zero tangents: a captured array of another width needs AD, range_derivatives)
            dr.enable_grad(eps)
            dr.set_grad(eps, 1.0)
        P = device_array(mi.UInt32, lane_p.astype(np.uint32))

        def classify(v):
            k, k1, t, raw_c, raw_a = tf.lookup_arrays(v, C, A)
            h = dr.select(k == P, 1.0 - t, 0.0) + dr.select((k1 == P) & (k1 != k), t, 0.0)
            if opacity is None:
                inside = [(raw_c[ch] > 0.0) & (raw_c[ch] <= 1.0) for ch in range(3)]
                return mi.Color3f(*[dr.select(inside[ch], h, 0.0) for ch in range(3)]), dr.clip(raw_a, 0.0, 1.0)
            return dr.clip(raw_c, 0.0, 1.0), dr.clip(raw_a + eps * h, 0.0, 1.0)

        lanes_e = device_array(mi.UInt32, lane_e.astype(np.uint32))
        (Cs, alpha_e), tau = _build_table_linear(tf, lo, hi, n, length_over_h, substeps, wrt="tf",
                                                 classify=classify, idx=lanes_e,
                                                 by_lane=True, clip_colour=opacity is not None, tie_inside=True)
        if opacity is None:
            dr.eval(Cs)
            return np.stack([np.array(Cs[ch], np.float32) for ch in range(3)], axis=1)
        dr.forward_to(Cs, alpha_e, tau, flags=dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput)
        g = [dr.grad(Cs[0]), dr.grad(Cs[1]), dr.grad(Cs[2]), dr.grad(alpha_e)]
        gt = dr.grad(tau)
        capped = dr.detach(tau) >= 1e30
    g = [dr.select(dr.isfinite(v), v, 0.0) for v in g]
    gt = dr.select(dr.isfinite(gt) & ~capped, gt, 0.0)
    dr.eval(g, gt)
    return np.stack([np.array(v, np.float32) for v in g], axis=1), np.array(gt, np.float64)


def _piece_end(u, u_cut, u_brk, u_end):
    r"""The end of the piece that starts at ``u``: the least of the next cut ``u_cut``, the next break ``u_brk``
    and the entry's end ``u_end``, at least ``u``, its derivative that of the end it is, ties taken in the order
    ``u``, ``u_end``, ``u_brk``, ``u_cut``: an entry ends at u = 1 whatever its values (a cut that lands on it
    exactly, :math:`u_{brk} + k\,w` = 1 after a break, does not move it), and a piece that ends at a break
    moves with the break. ``dr.minimum``'s derivative at a tie took the other operand's: 1.5 to 2.4 % of a
    64-entry table's derivatives with respect to its range were wrong, by up to 2.1 (review117). A break at the
    piece's start (an entry that starts at a control point: the TF's last point at the table's upper end, s_f =
    hi, falling) gives an empty piece, which keeps u's derivative: the break's (70 at 64 entries) made the empty
    piece's end move while its depth and colour, 0 by ``width > 0``, did not, so every such entry's derivative by
    hi was off, -20.5 against the pre-integral's 3.25 (review178). The value is
    ``maximum(minimum(minimum(u_cut, u_brk), u_end), u)``, bit for bit."""
    v = dr.maximum(dr.minimum(dr.minimum(u_cut, u_brk), u_end), u)
    return dr.select(v == u, u, dr.select(v == u_end, u_end, dr.select(v == u_brk, u_brk,
                                                                       dr.select(v == u_cut, u_cut, u))))


def _const(values, wrt):
    """``mi.Float(values)``, an AD variable (of zero tangent) in a build with ``wrt`` (see
    :func:`range_derivatives`)."""
    out = device_array(mi.Float, values) if isinstance(values, np.ndarray) else mi.Float(values)
    if wrt is not None:
        dr.enable_grad(out)
    return out


#: The largest optical depth of a sub-piece of :func:`_build_table_linear` (its 4-point Gauss-Legendre S).
#: review231: at 1 the quadrature's error in an entry's derivative by a point's opacity is 12 times its error in
#: the entry: the hard TF of tests/test_review159 (opacity 0.9 at x = 1, step 0.5 opacity units), entry (255, 205)
#: (value 1 down to 0.804, one sub-piece 0.87 wide where w = 1 - alpha runs from 0.1 to 0.61): C_r 3.5e-6 from the
#: float64 twin, its derivative in alpha_3 8.5e-5, and a ray reading it 3.5e-4 of its TF gradient off the twin
#: (test_review185 failed at RCQ_SEED=1). review233: 1/2 (every walk of the pieces takes it, :func:`_linear_constants`,
#: :func:`_piece_constants`): 2.0e-7, 3.7e-6 and 1.45e-5, the build's time unchanged to the noise (BENCHMARKS.md).
#: What review231 saw worsen at 1/2 was float32 rounding, not the quadrature: test_review117's range share of the
#: least voxel is a sum whose terms cancel to 1/n of themselves, so the entries' rounding, 1.9 ulp rms in alpha
#: (one_minus_exp's 1 - e^-tau below tau = ln 2), moved it by -1.4e-4 at 1/2 and +5e-5 at 1; the entries' opacity is
#: now :func:`_opacity_of_depth`'s (:data:`EXACT_OPACITY`). 1: the sub-pieces before.
PIECE_DEPTH = 0.5
#: review233: a linear TF's entries (:func:`_build_table_linear`, :func:`_build_table_shared`) take their opacity
#: from their optical depth by :func:`_opacity_of_depth`; False: ``one_minus_exp`` (the code before)
EXACT_OPACITY = True
#: :func:`_opacity_of_depth`'s series: 1/k! for k = 1 .. 10
_INV_FACT = tuple(1.0 / math.factorial(k) for k in range(1, 11))


def _opacity_of_depth(tau):
    r"""An entry's opacity :math:`1 - e^{-\tau}` (tau >= 0, up to 1e30) within about an ulp: below
    :math:`\ln 2` the series :math:`\sum_{k=1}^{10} (-1)^{k+1}\tau^k/k!` in Horner form (the first omitted term
    over the sum, :math:`\tau^{10}/(11!\,(1 - e^{-\tau})/\tau) \le 0.0256/(3.99\cdot10^7 \cdot 0.72) = 9\cdot
    10^{-10}`, the inner sums alternate from 1 down to 0.72, so a few roundings of about half an ulp); above it
    :math:`1 - e^{-\tau}` with :math:`e^{-\tau} \le 1/2`, whose rounding is then at most about an ulp of the result.
    ``one_minus_exp`` (the march's) takes :math:`1 - e^{-\tau}` from 1/16 on, which loses up to 1e-6 relatively
    there (16 ulp of alpha) and several ulp up to ln 2: the table's alpha carried 1.9 ulp rms of rounding noise
    (high-passed, against the float64 twin, test_review117's TF), 1.1 with this (review233). The derivative is the
    series' or the exponential's, :math:`e^{-\tau}` to rounding."""
    t = dr.maximum(tau, 0.0)
    p = mi.Float(-_INV_FACT[-1])
    for k in range(len(_INV_FACT) - 2, -1, -1):
        p = dr.fma(t, p, _INV_FACT[k] if k % 2 == 0 else -_INV_FACT[k])
    return dr.select(t < math.log(2.0), t * p, 1.0 - dr.exp(-t))


def _entry_opacity(tau):
    """The opacity of a linear TF's entries from their depths: :func:`_opacity_of_depth`, or ``one_minus_exp`` where
    :data:`EXACT_OPACITY` is False."""
    return _opacity_of_depth(tau) if EXACT_OPACITY else one_minus_exp(tau)


#: The depth past which :func:`_build_table_linear` takes whole affine pieces (their colour is below e^-25)
DEPTH_DONE = 25.0
#: The mean of -ln w over w from 0 to 2^-24 (1 + 24 ln 2): the depth per unit of a piece that lies within
#: float32's rounding of an isolated control point of opacity 1 (:func:`_build_table_linear`)
SLIVER_MEAN = 1.0 + 24.0 * math.log(2.0)


@dr.syntax
def _build_table_linear(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64, wrt=None,
                        classify=None, idx=None, by_lane: bool = False, clip_colour: bool = True,
                        tie_inside: bool = False, skip=None):
    r""":func:`build_table` for a linear TF: each entry's [0, 1] is cut where the value crosses a control point
    (alpha and colour affine between), and each such affine piece into sub-pieces of optical depth at most
    :data:`PIECE_DEPTH` (their width from the piece's largest extinction, the larger of its control points'
    :math:`-\ln(1 - \alpha)`; at least 1/M wide), up to a depth of :data:`DEPTH_DONE`, beyond which each
    affine piece is taken whole (its optical depth exact, its colour weighted below e^-25). A sub-piece's
    depth is in closed form (:func:`_mean_neg_log1m`), its colour by parts with the weights of
    :func:`_linear_weights` (4-point Gauss-Legendre of the transmittance, exact in its limit of small depth).
    review66 took 64 uniform cuts per entry (and the small-depth weights of a constant extinction, first
    order where a cut held a steep ramp): 2 to 3.5 times review62's build time.

    ``tie_inside`` (the TF's derivatives, :func:`tf_tangents`, :func:`tf_adjoint`): the pieces' end opacities
    clipped to [0, 1] with the derivative passed (:func:`clip01`): the end at a point of opacity 0 is
    extrapolated to 0 there, or an ulp below, and Dr.Jit's clip gave it the derivative 0 (every piece next to
    such a point lost its share: 5 to 25 % of that opacity's gradient, review159).

    ``skip`` (review175; None: where ``wrt`` is None, the plain build): the loop starts at the first break ahead of
    the entry's first u (:func:`_breaks_behind`), as :func:`_walk_pieces`' ``skip``: each break behind it was a
    piece of width 0, which adds nothing to C and tau (their bits are the same). Not with ``wrt``: a break exactly
    at the entry's start (u_brk = u) moved the next piece's start with it, a derivative by the range, and a width-0
    piece's tangent can be NaN where a differentiated build drops the entry's."""
    skip = wrt is None if skip is None else skip
    idx, s_f, s_b = _entries(lo, hi, n, wrt, idx)
    width_e = dr.width(idx)
    d = s_b - s_f
    classify = tf.eval if classify is None else classify
    K = len(tf.points)
    # the breaks, the intervals opaque throughout, the widest sub-piece on each interval, the step length
    lin = _linear_constants(tf, length_over_h, substeps, wrt)
    X = lin[0]
    first, end = _substeps_to_take(tf, s_f, s_b, substeps)
    u = mi.Float(first) * (1.0 / substeps)
    u_end = mi.Float(end) * (1.0 / substeps)
    rising = d > 0.0
    ib0 = _breaks_behind(X, K, s_f, d, rising, u) if skip else mi.UInt32(0)
    ib = dr.select(d == 0.0, mi.UInt32(K), ib0)  # the next break in ray order (none: a constant entry)
    tau = dr.zeros(mi.Float, width_e)
    T = dr.full(mi.Float, 1.0, width_e)
    C = dr.zeros(mi.Color3f, width_e)
    # (clip_colour False: a colour that is a derivative, tf_tangents, whose build is linear in it)
    clip_c = _clip_unit if clip_colour else (lambda c: c)  # noqa: E731
    clip_a = clip01 if tie_inside else _clip_unit
    while u < u_end:
        u, ib, C, T, tau, _ = _linear_piece(classify, lin, s_f, d, rising, u_end, u, ib, C, T, tau, clip_c, clip_a)
    tau = mi.Float(dr.minimum(tau, 1e30))
    # by_lane (tf_tangents, tf_adjoint): lane k's (C, alpha), lane k entry idx[k]
    alpha = _entry_opacity(tau)
    out = (C, alpha) if dr.hint(by_lane, mode="scalar") else _tensor(idx, n, C, alpha)
    return out, tau


#: review183: :func:`build_tables`' plain build of a linear TF shares the pieces that span a whole TF interval
#: (:func:`_build_table_shared`); False: :func:`_build_table_linear` for every entry (the reference, its own bits)
SHARED_BUILD = True


@dr.syntax
def _interval_composites(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
    r"""``(C, E, tau)`` (``mi.Color3f``, ``mi.Float``, ``mi.Float``; (2n - 1) (K + 1) lanes, lane
    ``(m + n - 1)(K + 1) + q``): the colour, transmittance and optical depth of TF interval q (between breaks q - 1
    and q) crossed whole by an entry of the table's diagonal m = j - i (value step :math:`d = m\,(hi - lo)/(n -
    1)`; m > 0 rising, m < 0 falling), taken as :func:`_build_table_linear` takes it: the same sub-pieces (from
    the break on, :data:`PIECE_DEPTH` wide in u, the last one to the next break), the same piece arithmetic
    (:func:`_piece_terms_linear`), their colours composited front to back from T = 1. Every entry of the diagonal
    that crosses the interval whole crosses it over the same values with the same d, so the same pieces. The
    interval's span in u, :math:`(x_q - x_{q-1})/|d|`, is above 1 (no entry crosses it) on lanes left at (0, 1, 0),
    as are q = 0, q = K and m = 0. Past a local depth of :data:`DEPTH_DONE` the rest of the interval is one piece
    (the entry's build does so from its own depth, at least this one: colour weighted below e^-25)."""
    X, K, OPQ, WQ, lam = _linear_constants(tf, length_over_h, substeps)
    k = dr.arange(mi.UInt32, (2 * n - 1) * (K + 1))
    s0, d, q, u_end = _composite_lanes(tf, lo, hi, n, k, X)
    u = mi.Float(0.0)
    tau = mi.Float(0.0)
    T = mi.Float(1.0)
    C = dr.zeros(mi.Color3f, dr.width(k))
    wq0 = dr.gather(mi.Float, WQ, q)
    opq = dr.gather(mi.Bool, OPQ, q)
    classify = tf.eval  # a callable: the TF dataclass itself must not enter the loop
    while u < u_end:
        wq = dr.select(tau > DEPTH_DONE, 2.0, wq0)
        u_next = dr.minimum(u + wq, u_end)
        c, e, dtau = _piece_terms_linear(classify, u, u_next, s0, d, lam, opq, constant=False)
        C += T * c
        T *= e
        tau += dtau
        u = u_next
    return C, T, tau


def _linear_constants(tf, length_over_h, substeps, wrt=None):
    """``(X, K, OPQ, WQ, lam)``: the piece walk's constants (:func:`_linear_piece`): the breaks (the TF's points'
    values, float32; an AD variable with ``wrt``, :func:`_const`) and their count, the intervals opaque throughout,
    the widest sub-piece on each interval and the step length."""
    x = tf.points[:, 0].astype(np.float32)
    X = _const(x, wrt)
    # the largest extinction on each interval q of the sorted breaks (q = 0: below the first, K: above the last)
    a_pts = np.clip(tf.points[:, 4], 0.0, 1.0)
    a_max = np.maximum(np.r_[a_pts[:1], a_pts], np.r_[a_pts, a_pts[-1:]])
    with np.errstate(divide="ignore"):
        kappa = np.where(a_max >= 1.0, np.inf, -np.log1p(-a_max))
    # the intervals opaque throughout (both bounding points' opacity 1; beyond the ends, the end point's): only
    # there is a piece's depth infinite. Elsewhere a piece whose two quarter points both read opacity 1 lies
    # within float32's rounding of an isolated control point of opacity 1 (a sliver between a uniform cut and
    # the break, an ulp wide): its depth is its width times a finite mean (review103: the sliver's infinite
    # depth made every entry whose values cross such a point opaque, 1 against the exact 4e-4 at a step of
    # 3.9e-4 opacity units)
    a_min = np.minimum(np.r_[a_pts[:1], a_pts], np.r_[a_pts, a_pts[-1:]])
    OPQ = mi.Bool((a_min >= 1.0).tolist())
    lam = dr.opaque(mi.Float, length_over_h)
    # the widest sub-piece on each interval: PIECE_DEPTH / (lam kappa), at least 1/M (an opaque interval: 1/M)
    width_q = np.where(kappa > 0.0, PIECE_DEPTH / (float(length_over_h) * np.where(kappa > 0, kappa, 1.0)), 1.0)
    WQ = _const(np.clip(np.nan_to_num(width_q, nan=1.0 / substeps), 1.0 / substeps, 1.0).astype(np.float32), wrt)
    return X, len(x), OPQ, WQ, lam


def _device_colour(values):
    """``mi.Color3f`` of the (K, 3) NumPy ``values``, each channel copied to aligned memory
    (:func:`rcq.backend.device_array`: a NumPy array that Dr.Jit's LLVM backend maps in place is read by a
    kernel that depends on where NumPy allocated it, so a TF fit's every gradient could compile its adjoint's
    kernels again; review206)."""
    values = np.asarray(values)
    return mi.Color3f(*(device_array(mi.Float, np.ascontiguousarray(values[:, ch])) for ch in range(3)))


def _clip_unit(a):
    """``dr.clip(a, 0, 1)`` (the pieces' end colours and opacities where no other clip is asked for)."""
    return dr.clip(a, 0.0, 1.0)


def _piece_terms_linear(classify, u, u_next, s_f, d, lam, opq, clip_c=_clip_unit, clip_a=_clip_unit,
                        constant: bool = True):
    """``(c, e, dtau)``: one piece [u, u_next] of an entry from ``s_f`` by ``d`` (:func:`_build_table_linear`,
    :func:`_build_table_shared`, :func:`_interval_composites`): its colour's share less the transmittance before it
    (``C += T c``), its transmittance and optical depth. Its end values extrapolated from the TF at its quarter
    points (``classify``), clipped by ``clip_c`` and ``clip_a`` (:func:`_build_table_linear`'s ``clip_colour`` and
    ``tie_inside``); ``opq``: its interval is opaque throughout (:func:`_linear_constants`). ``constant`` False:
    no entry is constant (d != 0 on every lane that walks, :func:`_interval_composites`), its two selects left out
    (the composites' kernel as review183's)."""
    c1, a1 = classify(dr.fma(dr.fma(0.25, u_next - u, u), d, s_f))
    c3, a3 = classify(dr.fma(dr.fma(0.75, u_next - u, u), d, s_f))
    c_a, c_b = clip_c(1.5 * c1 - 0.5 * c3), clip_c(1.5 * c3 - 0.5 * c1)
    a_a, a_b = clip_a(1.5 * a1 - 0.5 * a3), clip_a(1.5 * a3 - 0.5 * a1)
    # a constant entry's opacity as the TF gives it (1.5 a - 0.5 a rounds: 1 - alpha, all that counts near 1,
    # moved by an ulp of alpha)
    if constant:
        a_a, a_b = dr.select(d == 0.0, a1, a_a), dr.select(d == 0.0, a1, a_b)
    width = u_next - u
    mean = _mean_neg_log1m(a_a, a_b, clip_a)
    # a sliver at an isolated opacity-1 point (see _linear_constants' OPQ): at most the mean of -ln w over w from 0
    # to float32's 2^-24, 1 + 24 ln 2. Not a constant entry (d = 0: one piece, whose opacity is the TF's at its
    # value, and q no interval of its)
    sliver = ((mean == dr.inf) & (d != 0.0)) if constant else mean == dr.inf
    mean = dr.select(sliver & ~opq, SLIVER_MEAN, mean)
    dtau = dr.select(width > 0.0, lam * width * mean, 0.0)
    w_a, w_b, scale, e = _linear_weights(lam * width, a_a, a_b, dtau, mean, clip=clip_a)
    return scale * (w_a * c_a + w_b * c_b), e, dtau


def _linear_piece(classify, lin, s_f, d, rising, u_end, u, ib, C, T, tau, clip_c=_clip_unit, clip_a=_clip_unit):
    """One step of the piece walk of :func:`_build_table_linear` and :func:`_build_table_shared` (their one loop
    body): the piece from ``u`` to the least of the next sub-piece cut, the next break ``ib`` in ray order and the
    entry's end ``u_end`` (:func:`_piece_end`), its terms (:func:`_piece_terms_linear`) added to the walk's ``C``,
    ``T`` and ``tau``. ``lin``: :func:`_linear_constants`. Returns ``(u, ib, C, T, tau, passed)``, ``passed``
    where the piece reached the break (ib moved on)."""
    X, K, OPQ, WQ, lam = lin
    xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
    u_brk = dr.select(ib < K, (xb - s_f) / d, 2.0)
    q = dr.select(rising, ib, K - ib)  # the interval of [u, u_brk]
    # a constant entry is one piece (w_a + w_b = 1 - e^-x exactly, whatever S), as is every piece past DEPTH_DONE
    wq = dr.select((d == 0.0) | (tau > DEPTH_DONE), 2.0, dr.gather(mi.Float, WQ, q))
    u_next = _piece_end(u, u + wq, u_brk, u_end)
    c, e, dtau = _piece_terms_linear(classify, u, u_next, s_f, d, lam, dr.gather(mi.Bool, OPQ, q), clip_c, clip_a)
    passed = u_brk <= u_next
    return u_next, dr.select(passed, ib + 1, ib), C + T * c, T * e, tau + dtau, passed


@dr.syntax
def _build_table_shared(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
    r""":func:`_build_table_linear`'s plain build (``wrt`` None), each entry in three parts: its pieces up to the
    first break behind which the next TF interval lies whole inside the entry, the whole intervals from
    :func:`_interval_composites` (one gather and a few FMAs each: the same pieces, computed once per diagonal and
    interval), then its pieces from the last break on. review183. Both piece loops take the build's own loop body,
    :func:`_linear_piece` (review186: they were copies of it), so an entry that spans no whole interval has the
    build's bits."""
    idx, s_f, s_b = _entries(lo, hi, n, None, None)
    width_e = dr.width(idx)
    d = s_b - s_f
    lin = _linear_constants(tf, length_over_h, substeps)
    X, K = lin[0], lin[1]
    Cq, Eq, Tq = _interval_composites(tf, lo, hi, n, length_over_h, substeps)
    dr.eval(Cq, Eq, Tq)
    first, end = _substeps_to_take(tf, s_f, s_b, substeps)
    u = mi.Float(first) * (1.0 / substeps)
    u_end = mi.Float(end) * (1.0 / substeps)
    rising = d > 0.0
    ib = dr.select(d == 0.0, mi.UInt32(K), _breaks_behind(X, K, s_f, d, rising, u))
    row = mi.UInt32(mi.Int32(idx % n) - mi.Int32(idx // n) + (n - 1)) * (K + 1)
    tau = dr.zeros(mi.Float, width_e)
    T = dr.full(mi.Float, 1.0, width_e)
    C = dr.zeros(mi.Color3f, width_e)
    whole = dr.zeros(mi.Bool, width_e)
    classify = tf.eval  # a callable: the TF dataclass itself must not enter the loop
    phase = mi.UInt32(0)  # 0: up to the first whole interval; 1: whole intervals; 2: the rest
    while (u < u_end) & (phase != 1):
        u, ib, C, T, tau, passed = _linear_piece(classify, lin, s_f, d, rising, u_end, u, ib, C, T, tau)
        # the next interval whole inside the entry (phase 0 alone): its composite
        xb2 = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
        whole = (phase == 0) & passed & (ib < K) & (d != 0.0) & ((xb2 - s_f) / d <= u_end)
        phase = dr.select(whole, mi.UInt32(1), phase)
    while phase == 1:
        q = dr.select(rising, ib, K - ib)
        xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib))
        k = row + q
        C += T * dr.gather(mi.Color3f, Cq, k)
        tau += dr.gather(mi.Float, Tq, k)
        T *= dr.gather(mi.Float, Eq, k)
        u = (xb - s_f) / d
        ib += 1
        xb2 = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
        go = (ib < K) & ((xb2 - s_f) / d <= u_end)
        phase = dr.select(go, mi.UInt32(1), mi.UInt32(2))
    while u < u_end:
        u, ib, C, T, tau, _ = _linear_piece(classify, lin, s_f, d, rising, u_end, u, ib, C, T, tau)
    tau = mi.Float(dr.minimum(tau, 1e30))
    return _tensor(idx, n, C, _entry_opacity(tau)), tau


def clip01(a):
    """``dr.clip(a, 0, 1)``'s value (bit for bit: ``a + (clip(a) - a)`` is exact, Sterbenz), with the derivative
    1: for a piece's end opacity extrapolated from its quarter points, which lies in [0, 1] but for rounding (at a
    point of opacity 0 it rounds to 0 or an ulp below, where Dr.Jit's clip gives the derivative 0)."""
    return a + dr.detach(dr.clip(a, 0.0, 1.0) - a)


@functools.lru_cache(maxsize=None)
def _gauss_legendre(nodes: int):
    """``np.polynomial.legendre.leggauss(nodes)``, once per process (review175: its eigenvalue solve took 1 to 6 ms
    at each of :func:`_linear_weights`' traces, three per table adjoint)."""
    return np.polynomial.legendre.leggauss(nodes)


#: (review232) :func:`_linear_weights` takes a node's small mean opacity's depth (below 1/16) from
#: :func:`_neg_log1m_small`, ``neg_log1m``'s clip and series alone: the same bits and derivatives there, without
#: the logarithm of its other branch, which that select never took (4 logarithms a piece: 232 of the piece's 1382
#: operations). False: ``neg_log1m`` (the code before)
NODE_SERIES = True


def _neg_log1m_small(a):
    """:func:`~rcq.optics.opacity.neg_log1m` of an opacity below 1/16 (its ``LOG1P_SWITCH``): its clip to [0, 1] and
    series, the same expressions, so the same bits and, under AD, the same derivative (the clip's: none at 0);
    neg_log1m's logarithm, its final clamp and its selects pass these values through unchanged there."""
    return neg_log1m_series(clip_of(a, 0.0, 1.0))


def _node_depth(a):
    """A node's depth of a mean opacity ``a`` below 1/16 (:data:`NODE_SERIES`)."""
    return _neg_log1m_small(a) if NODE_SERIES else neg_log1m(a)


def _linear_weights(lw, a_a, a_b, x, mean, nodes: int = 4, clip=None):
    r"""``(w_a, w_b, scale, e^{-x})``: a piece of optical depth x = ``lw * mean`` whose opacity runs linearly
    from ``a_a`` to ``a_b`` (``lw`` its length in opacity units, ``mean`` that of :math:`-\ln(1 - \alpha)`,
    :func:`_mean_neg_log1m`) and colour from c_a to c_b adds :math:`T\,\mathrm{scale}\,(w_a c_a + w_b
    c_b)`: by parts (:func:`_piece_weights`), :math:`w_a = 1 - S = \overline{1 - e^{-\tau(t)}}` and
    :math:`w_b = S - e^{-x} = \overline{e^{-\tau(t)}(1 - e^{-(x - \tau(t))})}`, the means by 4-point
    Gauss-Legendre at the nodes' closed-form depths :math:`\tau(t)` (below), each term by ``one_minus_exp``:
    neither cancels at small x, and the extinction's variation across the piece is kept (the series of
    :func:`_piece_weights` took it constant: first order where a piece holds a steep ramp). Below x = 1e-2,
    scale = x and the weights over x, with :math:`\rho = \tau(t)/x` (``tg / mean``) and :math:`(1 - e^{-y})/y
    = 1 - y/2 + y^2/6 - y^3/24` (omitted terms below :math:`10^{-10}`): :math:`\overline{\rho\,g(x\rho)}`
    and :math:`\overline{e^{-\tau}(1 - \rho)\,g(x(1 - \rho))}`, so that a depth near float32's smallest
    normal is not multiplied into a flushed subnormal (as :func:`_piece_weights`' scale). Where
    :math:`e^{-\tau(t)} = 0` (opaque) the node adds nothing to w_b (not :math:`0 \cdot (1 - e^{-(\infty -
    \infty)})`, NaN)."""
    xs, ws = _gauss_legendre(nodes)
    clip = (lambda a: dr.clip(a, 0.0, 1.0)) if clip is None else clip  # noqa: E731
    aa, ab = clip(a_a), clip(a_b)
    wa = 1.0 - aa
    dw = aa - ab  # w_b - w_a
    lw = mi.Float(lw)
    xla = dr.select(wa > 0.0, wa * dr.log(dr.select(wa > 0.0, wa, 1.0)), 0.0)
    small = x < 1e-2
    inv_mean = dr.select(mean > 0.0, dr.rcp(dr.select(mean > 0.0, mean, 1.0)), 0.0)
    g = lambda y: dr.fma(y, dr.fma(y, dr.fma(y, -1.0 / 24.0, 1.0 / 6.0), -0.5), 1.0)  # noqa: E731
    W_a, W_b = mi.Float(0.0), mi.Float(0.0)
    for xg, wg in zip((0.5 * (xs + 1.0)).tolist(), (0.5 * ws).tolist(), strict=True):
        wt = dr.fma(xg, dw, wa)
        m = wa + 0.5 * xg * dw
        r = dr.select(m > 0.0, 0.5 * xg * dw / dr.select(m > 0.0, m, 1.0), 0.0)
        near = dr.abs(r) < 0.1
        arg = dr.select(near, m, wt)
        lg = dr.log(dr.select(arg > 0.0, arg, 1.0))
        r2 = r * r
        # near: the mean of -ln w over [0, t] by its series about the mean m; small opacities through
        # neg_log1m (-ln m loses them where m rounds near 1)
        t_near = xg * (dr.select(aa + 0.5 * xg * (ab - aa) < 0.0625, _node_depth(aa + 0.5 * xg * (ab - aa)), -lg)
                       + r2 * (1.0 / 6.0 + r2 / 20.0))
        xlt = dr.select(wt > 0.0, wt * lg, 0.0)
        t_far = xg - (xlt - xla) / dr.select(near, 1.0, dw)
        tg = dr.select(near, dr.select(m > 0.0, t_near, dr.inf), t_far)
        tau_g = dr.select(lw > 0.0, lw * tg, 0.0)
        eg = dr.exp(-tau_g)
        rho = dr.select(inv_mean > 0.0, dr.clip(tg * inv_mean, 0.0, 1.0), 0.0)  # (opaque throughout: inf * 0)
        w_a = dr.select(small, rho * g(x * rho), one_minus_exp(tau_g))
        w_b = dr.select(small, (1.0 - rho) * g(x * (1.0 - rho)), one_minus_exp(x - tau_g))
        W_a += wg * w_a
        W_b += dr.select(eg > 0.0, wg * eg * w_b, 0.0)
    return W_a, W_b, dr.select(small, x, 1.0), dr.exp(-x)


def _entries(lo: float, hi: float, n: int, wrt=None, idx=None):
    """``(idx, s_f, s_b)`` of the table's n x n entries: s_f by row, s_b by column, over [lo, hi]. The data's
    range and the step are opaque values (kernel inputs, not literals): new data (a density fit) or a new f
    (params.update()) reuse the compiled kernel; the same float32 values as literals. ``wrt`` (``"lo"``,
    ``"hi"``): s_f and s_b carry the tangent of that end of the range (their values unchanged: an AD variable
    of value 0 added); ``"tf"``: no tangent (the TF's arrays carry it, :func:`tf_tangents`). ``idx``: these
    entries alone (``mi.UInt32``, row-major), in place of all n * n."""
    idx = dr.arange(mi.UInt32, n * n) if idx is None else idx
    i, j = idx // n, idx % n
    step = dr.opaque(mi.Float, (hi - lo) / max(n - 1, 1))
    lo_f = dr.opaque(mi.Float, lo)
    if wrt is not None and wrt != "tf":
        if wrt not in ("lo", "hi"):
            raise ValueError(f"wrt must be 'lo' or 'hi' (got {wrt!r})")
        d_lo, d_hi = mi.Float(0.0), mi.Float(0.0)
        dr.enable_grad(d_lo, d_hi)
        dr.set_grad(d_lo if wrt == "lo" else d_hi, 1.0)
        lo_f = lo_f + d_lo
        step = step + (d_hi - d_lo) * (1.0 / max(n - 1, 1))
    return idx, lo_f + mi.Float(i) * step, lo_f + mi.Float(j) * step


def _tensor(idx, n: int, C, alpha):
    """The (n, n, 4) table of the entries' colours ``C`` and opacities ``alpha``."""
    flat = dr.zeros(mi.Float, n * n * 4)
    scatter_channels(flat, (C[0], C[1], C[2], alpha), idx)  # one kernel for the four (review220)
    return mi.TensorXf(flat, shape=(n, n, 4))


@dr.syntax
def _build_table_pieces(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64, wrt=None):
    """:func:`build_table` for a window TF: the pieces between the uniform cuts (:func:`piece_cuts`) and the
    window's ends, on each of which opacity and colour are constant, in closed form (see the module
    docstring)."""
    idx, s_f, s_b = _entries(lo, hi, n, wrt)
    d = s_b - s_f
    classify = tf.eval  # a callable: the TF dataclass itself must not enter the loop
    # the window's ends (float32, as its eval compares with them), where alpha and colour jump
    x = np.array([tf.lo, tf.hi]).astype(np.float32)
    K = len(x)
    X = _const(x, wrt)
    lam = dr.opaque(mi.Float, length_over_h)
    substeps = piece_cuts(tf, substeps)
    inv_m = 1.0 / substeps
    first, end = _substeps_to_take(tf, s_f, s_b, substeps)
    u = mi.Float(first) * inv_m
    u_end = mi.Float(end) * inv_m
    k = mi.UInt32(first) + 1  # the next uniform cut, k / M
    ib = dr.select(d == 0.0, mi.UInt32(K), mi.UInt32(0))  # the next break in ray order (none: a constant entry)
    rising = d > 0.0
    tau = dr.zeros(mi.Float, n * n)
    T = dr.full(mi.Float, 1.0, n * n)
    C = dr.zeros(mi.Color3f, n * n)
    while u < u_end:
        u_cut = mi.Float(k) * inv_m
        xb = dr.gather(mi.Float, X, dr.select(rising, ib, K - 1 - ib), ib < K)
        u_brk = dr.select(ib < K, (xb - s_f) / d, 2.0)
        u_next = _piece_end(u, u_cut, u_brk, u_end)
        # the piece's value at its quarter point (inside it: the window's value at an end, rounded to the
        # wrong side, would take the other side's); opacity and colour are constant on the piece (review66
        # extrapolated them from two quarter points: 1.5 a - 0.5 a rounds, and an opacity 0.9999's 1 - alpha
        # was 6e-4 off, its depth 6.5e-5)
        c_a, a_a = classify(dr.fma(dr.fma(0.25, u_next - u, u), d, s_f))
        width = u_next - u
        dtau = dr.select(width > 0.0, lam * width * _mean_neg_log1m(a_a, a_a), 0.0)
        S = (1.0 - dr.exp(-dtau)) / dr.select(dtau > 0.0, dtau, 1.0)  # opacity constant: S = (1 - e^{-x})/x
        w_a, w_b, scale, e = _piece_weights(dtau, S)
        C += T * (scale * (w_a * c_a + w_b * c_a))
        T *= e
        tau += dtau
        k = dr.select(u_cut <= u_next, k + 1, k)
        ib = dr.select(u_brk <= u_next, ib + 1, ib)
        u = u_next
    tau = mi.Float(dr.minimum(tau, 1e30))
    return _tensor(idx, n, C, one_minus_exp(tau)), tau  # entry k = i n + j is lane k


def piece_cuts(tf, substeps: int = 64) -> int:
    r"""How many uniform cuts M' (of ``substeps``) :func:`_build_table_pieces` makes in each entry.

    A window's opacity and colour are constant on every piece between its breaks (its ends), so the piece's
    optical depth, its mean transmittance :math:`S = (1 - e^{-x})/x` and the weights of
    :func:`_piece_weights` (exact for a constant extinction, the small-x series included) are exact: the
    uniform cuts add nothing there but float32 rounding, and one cut suffices (measured against 64: within
    5.4e-7 on the tests' windows at lengths 0.25 to 10 opacity units, 1.5 to 3 times faster; session 14).
    Any other TF: all of them (a linear TF's table, :func:`_build_table_linear`, cuts each affine piece by its
    own optical depth instead, down to 1/M wide)."""
    from rcq.optics.transfer import WindowTF

    return 1 if type(tf) is WindowTF else substeps


def _mean_neg_log1m(a_a, a_b, clip=None):
    r"""The mean of :math:`-\ln(1 - \alpha)` over alpha running linearly from ``a_a`` to ``a_b`` (opacities
    in [0, 1]): with w = 1 - alpha, :math:`1 - (w_b\ln w_b - w_a\ln w_a)/(w_b - w_a)` (:math:`0\ln 0 = 0`);
    where the ends nearly agree, with the mean opacity m and :math:`r = (w_b - w_a)/(w_a + w_b)`, the series
    :math:`-\ln(1 - m) + r^2/6 + r^4/20 + r^6/42 + r^8/72` (:math:`|r| < 0.1`: the omitted terms below
    :math:`10^{-12}` relatively; small opacities keep their relative accuracy through
    :func:`~rcq.optics.opacity.neg_log1m`). Elsewhere :math:`|w_b - w_a| \ge 0.1 (w_a + w_b)` bounds the
    float32 cancellation to a few 1e-7 relatively. Both ends opaque: +inf."""
    clip = (lambda a: dr.clip(a, 0.0, 1.0)) if clip is None else clip  # noqa: E731
    aa, ab = clip(a_a), clip(a_b)
    wa, wb = 1.0 - aa, 1.0 - ab
    s = wa + wb
    r = dr.select(s > 0.0, (aa - ab) / dr.select(s > 0.0, s, 1.0), 0.0)
    r2 = r * r
    series = neg_log1m(0.5 * (aa + ab)) + r2 * (1.0 / 6.0 + r2 * (1.0 / 20.0 + r2 * (1.0 / 42.0 + r2 / 72.0)))
    xlx = lambda w: dr.select(w > 0.0, w * dr.log(dr.select(w > 0.0, w, 1.0)), 0.0)  # noqa: E731
    direct = 1.0 - (xlx(wb) - xlx(wa)) / dr.select(wb != wa, wb - wa, 1.0)
    return dr.select(s <= 0.0, dr.inf, dr.select(dr.abs(r) < 0.1, series, direct))


def _piece_weights(x, S):
    r"""``(w_a, w_b, scale, e^{-x})``: a piece of optical depth x, mean transmittance S and colour linear
    from c_a to c_b adds :math:`T\,\mathrm{scale}\,(w_a c_a
    + w_b c_b)`: by parts, :math:`\int_0^1 e^{-\tau}\tau' c\,dt = c_a - e^{-x} c_b + (c_b - c_a) S`, so
    :math:`w_a = 1 - S`, :math:`w_b = S - e^{-x}` (scale 1). Below x = 1e-2, where those cancel, optical
    depth linear across the piece (S = (1 - e^{-x})/x) and the weights' series to :math:`x^3` over x
    (omitted terms below :math:`2 \cdot 10^{-8}` relatively), scale = x: the product keeps the old sums'
    range (an optical depth near float32's smallest normal is not halved into a flushed subnormal). x = inf:
    (1, 0, 1, 0), a wall's colour at its front."""
    small = x < 1e-2
    e = dr.exp(-x)
    wa = dr.select(small, 0.5 + x * (-1.0 / 6.0 + x / 24.0), 1.0 - S)
    wb = dr.select(small, 0.5 + x * (-1.0 / 3.0 + x / 8.0), dr.maximum(S - e, 0.0))
    return wa, wb, dr.select(small, x, 1.0), e


@dr.syntax
def _build_table_midpoint(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64,
                          wrt=None):
    """(n, n, 4) TensorXf: (C_r, C_g, C_b, alpha) for s_f (rows) x s_b (columns)."""
    idx, s_f, s_b = _entries(lo, hi, n, wrt)
    classify = tf.eval  # a callable: the TF dataclass itself must not enter the loop
    # M sub-segments: plain float32 sums suffice (M <= a few hundred terms).
    tau = dr.zeros(mi.Float, n * n)
    C = dr.zeros(mi.Color3f, n * n)
    inv_m = 1.0 / substeps
    tau_scale = dr.opaque(mi.Float, length_over_h * inv_m)
    k, k_end = _substeps_to_take(tf, s_f, s_b, substeps)
    while k < k_end:
        u = (mi.Float(k) + 0.5) * inv_m
        color, alpha = classify(dr.fma(u, s_b - s_f, s_f))
        tau_k = neg_log1m(alpha) * tau_scale
        C += dr.exp(-tau) * one_minus_exp(tau_k) * color
        tau += tau_k
        k += 1
    return _tensor(idx, n, C, one_minus_exp(tau)), mi.Float(dr.minimum(tau, 1e30))


def _substeps_to_take(tf, s_f, s_b, substeps: int):
    """``(first, end)`` (``mi.UInt32`` per entry, or 0 and M): the sub-segments whose value can lie where the
    TF's opacity is not 0 (its :meth:`~rcq.optics.transfer.LinearTF.opacity_support` [A, B]). The others
    add exactly nothing: opacity 0 gives an optical depth of 0 (``neg_log1m(0) = 0``) and a colour weight
    of ``one_minus_exp(0) = 0``, so C and tau keep their bits, and the table is the same bit for bit with
    them left out. A thin window's table was M = 64 TF evaluations per entry, nearly all of them outside
    the window (2048^2 entries for the iso scene's window: 16 s of a loaded machine per table, five per
    rate sweep); an entry whose values cross the window now takes the few that reach it.

    Sub-segment k lies at u_k = (k + 1/2)/M, its value s(u) = fma(u, s_b - s_f, s_f) in float32, within
    2^-24 (|s| + |s_b - s_f|) <= 3 * 2^-24 * max(|s_f|, |s_b|) of the exact line: the range is widened by
    tol = 2^-18 max(|s_f|, |s_b|) (64 times that) in value and by one sub-segment on each side (the
    division's and the product's rounding, far below 1/M). An entry whose ends lie within tol of each other
    takes all of them or none. The TF's own arrays (a differentiated TF, ``_ArrayTF``) keep every one: an
    opacity 0 there still has a derivative."""
    from rcq.optics.transfer import LinearTF, WindowTF

    if type(tf) not in (LinearTF, WindowTF):
        return mi.UInt32(0), substeps
    lo, hi = tf.opacity_support()
    if lo == -math.inf and hi == math.inf:
        return mi.UInt32(0), substeps
    if lo > hi:  # no opacity anywhere: every sub-segment adds nothing
        return mi.UInt32(0), mi.UInt32(0)
    A, B = dr.opaque(mi.Float, lo), dr.opaque(mi.Float, hi)
    d = s_b - s_f
    tol = dr.maximum(dr.abs(s_f), dr.abs(s_b)) * 2.0 ** -18 + 1e-30
    flat = dr.abs(d) <= tol
    inside = (s_f >= A - 2.0 * tol) & (s_f <= B + 2.0 * tol)
    q_a, q_b = (A - tol - s_f) / d, (B + tol - s_f) / d
    u_lo, u_hi = dr.minimum(q_a, q_b), dr.maximum(q_a, q_b)
    m = float(substeps)
    first = dr.clip(dr.floor(u_lo * m - 0.5) - 1.0, 0.0, m)
    end = dr.clip(dr.ceil(u_hi * m - 0.5) + 2.0, 0.0, m)
    first = dr.select(flat, 0.0, first)
    end = dr.select(flat, dr.select(inside, m, 0.0), end)
    return mi.UInt32(first), mi.UInt32(end)


def segment_ref(tf, s_f: float, s_b: float, length_over_h: float, points: int = 20000):
    """float64 twin: the segment's (C (3,), alpha) by direct numerical integration.

    The inner integral is accumulated with the trapezoid rule on a fine grid
    of u, the outer with the midpoint rule on the same grid; when s_f = s_b the
    profile is constant and the closed form is used (the 0/0 case):
    alpha = 1 - (1 - a)^(l/h), C = c alpha.
    """
    if s_f == s_b:
        rgb, a = tf.eval_ref(np.array([s_f]))
        alpha = -np.expm1(np.log1p(-min(float(a[0]), 1 - 1e-15)) * length_over_h)
        return rgb[0] * alpha, alpha
    u = (np.arange(points) + 0.5) / points
    rgb, a = tf.eval_ref(s_f + u * (s_b - s_f))
    kappa = -np.log1p(-np.minimum(a, 1 - 1e-15)) * length_over_h  # per unit u
    tau_before = np.concatenate([[0.0], np.cumsum(kappa)[:-1]]) / points + 0.5 * kappa / points
    C = np.sum(np.exp(-tau_before)[:, None] * kappa[:, None] * rgb, axis=0) / points
    alpha = -np.expm1(-np.sum(kappa) / points)
    return C, alpha


#: The opacity from which a partial segment's optical depth is read from the entries' depths
#: (:meth:`PreintegrationTable.partial_depth`); below it, 1 - alpha is within 2^-24 / 0.5 relatively.
OPAQUE_SWITCH = 0.5
OPAQUE_TAU = math.log(2.0)


def _corner_indices(p, nx: int, ny: int):
    """The four texel indices (row-major, ``ny`` rows of ``nx``) and bilinear weights of the texture position
    ``p`` (detached), as a clamped bilinear texture reads them: (x0, y0), (x1, y0), (x0, y1), (x1, y1)."""
    fx, fy = dr.fma(p.x, float(nx), -0.5), dr.fma(p.y, float(ny), -0.5)
    x0f, y0f = dr.floor(fx), dr.floor(fy)
    wx, wy = fx - x0f, fy - y0f
    x0 = mi.Int32(x0f)
    y0 = mi.Int32(y0f)
    cx = [mi.UInt32(dr.clip(x0 + k, 0, nx - 1)) for k in (0, 1)]
    cy = [mi.UInt32(dr.clip(y0 + k, 0, ny - 1)) for k in (0, 1)]
    idx = (cy[0] * nx + cx[0], cy[0] * nx + cx[1], cy[1] * nx + cx[0], cy[1] * nx + cx[1])
    W = ((1.0 - wx) * (1.0 - wy), wx * (1.0 - wy), (1.0 - wx) * wy, wx * wy)
    return idx, W


def _add_tf_delta(Z, p, nx: int, ny: int, rgba):
    """``rgba`` plus the bilinear lookup of ``Z`` (4 per entry, value 0: the same bits) at the position ``p``,
    its weights detached: the lookup's derivative by the table's entries (:meth:`PreintegrationTable.tf_carried`;
    reverse mode gathers the adjoint into Z's gradient, forward mode reads Z's tangent)."""
    idx, W = _corner_indices(dr.detach(p), nx, ny)
    out = list(rgba)
    for k in range(4):
        z = dr.gather(mi.Vector4f, Z, idx[k])
        for ch in range(4):
            out[ch] = out[ch] + W[k] * z[ch]
    return out


def _tf_levels_tangent(tf, lo, hi, n, lengths, substeps, color, alpha, d_color, d_alpha, depth: bool):
    """``(dE, d_tau)`` of the tables of these lengths, stacked (:func:`tf_tangents` of each)."""
    dEs, dTs = [], []
    for length in lengths:
        dE, dT = tf_tangents(tf, lo, hi, n, length, d_color, d_alpha, substeps, color=color, alpha=alpha)
        dEs.append(np.array(dE, np.float32))
        dTs.append(np.array(dT, np.float32))
    return mi.Float(np.concatenate(dEs)), (mi.Float(np.concatenate(dTs)) if depth else None)


class PreintegrationTable:
    r"""The table and its bilinear lookup.

    **Gradients** (:meth:`attached`, the lookups of a gradient plan of the grid's data). The lookup is the
    bilinear interpolant :math:`\sum_k W_k(p)\,E_k` of four entries at the texture position p of the segment's
    end values; its derivative has two parts:

    * through p (the values, and the range's ends :math:`lo, hi` in p's scale and offset): the interpolant's
      slope, taken from differences of neighbouring entries, :math:`(E_{10} - E_{00}) + t_y\,((E_{11} - E_{01}) -
      (E_{10} - E_{00}))` times :math:`\partial t_x`, which are exact in float32 where the entries lie within a
      factor 2 (Sterbenz), not from the four products :math:`W_k E_k`, whose float32 sum cancels to the slope:
      its rounding, about :math:`2^{-24} |E| n / \Delta E` relatively, grew with the table's size N (forward and
      reverse mode differed by 2.9e-5 of review105's view at N = 256, 5.2e-4 at 1024 and 3.1e-3 at 2048, a
      cancelling sum over the image, its pixel blocks each within 2e-4; now 4.3e-6, 1.2e-6 and 9.1e-6, review117);
    * through the entries themselves: the table spans the data's range (:func:`make_table`), its least to its
      largest value, and every entry moves with it, :math:`\sum_k W_k (\partial E_k/\partial lo\,\delta lo +
      \partial E_k/\partial hi\,\delta hi)` with the entries' derivatives of :func:`range_derivatives`, bilinear
      at the lookup's own weights; :math:`\delta lo` is the mean of the derivatives of the voxels at the least
      value (one voxel where the least is unique; where it is not, the derivative along any direction that moves
      all of them alike, such as the whole grid's; above ``VolumeRenderer.tied_share`` of them the first takes
      it), :math:`\delta hi` alike.

    The values are the lookup's own bits (each added derivative term is ``x - detach(x)`` or a derivative
    times a zero-valued AD variable), so the replay's compositing repeats the primal's."""

    def __init__(self, tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
        t0 = time.perf_counter()
        self.lo, self.hi, self.n = float(lo), float(hi), int(n)
        self.tf, self.length_over_h, self.substeps = tf, float(length_over_h), int(substeps)
        #: gradients (:meth:`attached`): whether the lookups carry derivatives, and of the range's ends
        self._attached, self._ends = False, None
        self._derivatives = None
        #: the TF's gradients (:meth:`tf_carried`): (Z, Z_tau), zero-valued AD arrays of the entries
        self._tf_delta = None
        #: (review246, :meth:`marked`) ``mi.Bool`` per entry: set at the first corner of each lookup at opacity > 0
        self._marks = None
        tensor, tau = build_tables(tf, self.lo, self.hi, self.n, float(length_over_h), substeps)
        dr.eval(tensor, tau)
        self.texture = mi.Texture2f(tensor, use_accel=False, filter_mode=dr.FilterMode.Linear,
                                    wrap_mode=dr.WrapMode.Clamp)
        # The entries' optical depths, kept where some entry's opacity reaches OPAQUE_SWITCH: a partial segment
        # there takes its optical depth from them (partial_depth), not from the float32 alpha, which holds
        # 1 - e^-tau to 2^-24 absolutely (1 from tau = 16.6 on)
        self.depth = None
        if float(dr.max(tau)[0] if dr.width(tau) else 0.0) >= OPAQUE_TAU:
            self.depth = mi.Texture2f(mi.TensorXf(tau, shape=(self.n, self.n, 1)), use_accel=False,
                                      filter_mode=dr.FilterMode.Nearest, wrap_mode=dr.WrapMode.Clamp)
        dr.sync_thread()
        self.build_seconds = time.perf_counter() - t0
        self.bytes = self.n * self.n * 4 * (4 if self.depth is None else 5)
        # the lookup's constants as opaque values: the march kernel is the same for another data range
        span = max(self.hi - self.lo, 1e-30)
        # Texel centres at (i + 0.5)/n hold the grid values lo + i step.
        self._lo = dr.opaque(mi.Float, self.lo)
        scale, pre = (self.n - 1) / span / self.n, 1.0
        if scale < 2.0**-100:
            # a span above about 1e30: the scale nears float32's smallest normal (at a span of 2e38 it was
            # 5e-39, flushed to 0 by the backend: every segment read the table's first column, opacity 0, and
            # the image was black); an exact power of two taken out of it first keeps it normal
            scale, pre = scale * 2.0**64, 2.0**-64
        # traced only where needed: every other table's lookup keeps its one fma per coordinate
        self._pre = None if pre == 1.0 else dr.opaque(mi.Float, pre)
        self._scale = dr.opaque(mi.Float, scale)
        self._off = dr.opaque(mi.Float, 0.5 / self.n)

    def _position(self, s_f, s_b, ends=None):
        r"""The texture position of (s_f, s_b). ``ends``: the zero-valued AD variables ``(d_lo, d_hi)`` of the
        range's ends (:meth:`_end_offsets`): the same bits, with the position's derivative with respect to
        them (:math:`\partial p/\partial lo = -scale + (s - lo)\,scale/span`, the scale's
        :math:`-scale/span` per unit of span)."""
        lo, scale = self._lo, self._scale
        if ends is not None:
            d_lo, d_hi = ends
            lo = lo + d_lo
            scale = scale - scale * ((d_hi - d_lo) * (1.0 / max(self.hi - self.lo, 1e-30)))
        db, df = s_b - lo, s_f - lo
        if self._pre is not None:
            db, df = db * self._pre, df * self._pre
        x = dr.fma(db, scale, self._off)  # texture x = column = back value
        y = dr.fma(df, scale, self._off)
        return mi.Point2f(x, y)

    def lookup(self, s_f, s_b):
        """(colour per unit opacity, alpha) of a full-length segment."""
        if self._attached:
            r, g, b, alpha = self._attached_rgba(s_f, s_b)
        else:
            p = self._position(s_f, s_b)
            r, g, b, alpha = self.texture.eval(p)
            if self._marks is not None:  # (review246) the cell (its first corner) TableAdjoint's replay adds into
                dr.scatter(self._marks, True, _corner_indices(p, self.n, self.n)[0][0], alpha > 0.0)
        if self._tf_delta is not None:
            r, g, b, alpha = _add_tf_delta(self._tf_delta[0], self._position(s_f, s_b), self.n, self.n,
                                           (r, g, b, alpha))
        inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
        return mi.Color3f(r * inv, g * inv, b * inv), alpha

    def attached(self, lo_src=None, hi_src=None) -> "PreintegrationTable":
        """This table (its textures shared) with lookups that carry their derivative as the class docstring says:
        through the values, and where given, through the range's ends, ``lo_src`` and ``hi_src`` (``(array,
        indices)``: the data's AD array and the voxels whose mean moves that end; None: that end held)."""
        import copy

        out = copy.copy(self)
        out._attached = True
        out._ends = None if lo_src is None and hi_src is None else (lo_src, hi_src)
        if out._ends is not None:
            out._derivatives = self.range_derivative_textures()
        return out

    def _tf_lengths(self):
        return [self.length_over_h]

    def marked(self) -> "PreintegrationTable":
        """(review246) This table (its textures shared) whose lookups mark the cells they read: :attr:`_marks`, one
        ``mi.Bool`` per entry, set at the first of the four bilinear corners (:func:`_corner_indices`, as
        :class:`~rcq.march.adjoint_tf.TableAdjoint`'s replay takes them; the other three are it, the next column and
        the next row, or the same where clamped) of each lookup at opacity > 0, by plain stores (every writer stores
        True: no reduction, no copies; one store a lookup, not four: 4 cost the primal's kernel a fifth more). The
        gradient's render marks them, so that its replay sums the entries' adjoint into the entries of those cells
        alone (:data:`rcq.march.adjoint_tf.COMPACT_TABLE`)."""
        import copy

        out = copy.copy(self)
        out._marks = dr.zeros(mi.Bool, self.n * self.n)
        return out

    def tf_carried(self, color, alpha, d_color=None, d_alpha=None):
        r"""This table (its textures shared) with lookups that carry the derivative by its entries, for gradients
        of a linear TF's control-point colours ``color`` and opacities ``alpha`` (the traversed arrays, at whose
        values the table was built): each lookup adds the bilinear lookup, at its own weights, of ``Z`` (4 per
        entry) and each depth read (:meth:`partial_depth`) the share of ``Z_tau`` (1 per entry) its log-sum-exp
        gives each corner, both of value 0 (the same bits). Reverse mode: a replay gathers the adjoint of every
        entry into their gradients, which :meth:`tf_gradient` carries to the points (:func:`tf_adjoint`).
        Forward mode (``d_color``, ``d_alpha``: the arrays' tangents): Z's tangent is the entries' derivative
        along them (:func:`tf_tangents`, one forward-mode build per table). Memory: 4 floats per entry (5 with
        depths) for Z and as many for its gradient or tangent, a table's size, whatever the number of points."""
        import copy

        out = copy.copy(self)
        rows = self.n * len(self._tf_lengths())
        with dr.resume_grad():
            Z = dr.zeros(mi.Float, rows * self.n * 4)
            Zt = dr.zeros(mi.Float, rows * self.n) if self.depth is not None else None
            dr.enable_grad(Z)
            if Zt is not None:
                dr.enable_grad(Zt)
            if d_color is not None or d_alpha is not None:
                K = self.tf.points.shape[0]
                dc = dr.zeros(mi.Color3f, K) if d_color is None else mi.Color3f(dr.detach(d_color))
                da = dr.zeros(mi.Float, K) if d_alpha is None else mi.Float(dr.detach(d_alpha))
                dE, dT = _tf_levels_tangent(self.tf, self.lo, self.hi, self.n, self._tf_lengths(), self.substeps,
                                            color, alpha, dc, da, Zt is not None)
                dr.set_grad(Z, dE)
                if Zt is not None:
                    dr.set_grad(Zt, dT)
        out._tf_delta = (Z, Zt, color, alpha)
        return out

    def tf_gradient(self, given=None, entries=None):
        """``(grad_color (K, 3), grad_alpha (K,))`` (NumPy): what the replay accumulated into the entries
        (:meth:`tf_carried`) carried to the TF's points, summed over the tables (:func:`tf_adjoint`). ``given``:
        ``(g, g_tau)``, the entries' adjoint summed by the replay itself (:class:`rcq.march.adjoint_tf.TableAdjoint`:
        4 per entry, and 1 per entry by its depth or None) instead of Z's gradient. ``entries`` (review246): the
        entries ``given`` holds and their places in it (``(indices, places)``, ``mi.UInt32``, the indices ascending;
        4 and 1 per place): a compacted adjoint (:data:`rcq.march.adjoint_tf.COMPACT_TABLE`)."""
        Z, Zt, color, alpha = self._tf_delta
        if entries is not None:
            return tf_adjoint(self.tf, self.lo, self.hi, self.n, self.length_over_h, given[0], given[1],
                              self.substeps, color=color, alpha=alpha, totals=self._totals(0), entries=entries)
        if given is None:
            with dr.resume_grad():
                given = (dr.grad(Z), None if Zt is None else dr.grad(Zt))
        levels = range(len(self._tf_lengths()))
        if any(_device_walk(self._totals(k)) for k in levels):  # (review217) kept in Dr.Jit where tf_adjoint
            g, gt = mi.Float(given[0]), None if given[1] is None else mi.Float(given[1])  # walks fused
        else:
            g = np.array(given[0], np.float32)
            gt = None if given[1] is None else np.array(given[1], np.float32)
        K = self.tf.points.shape[0]
        gc, ga = np.zeros((K, 3)), np.zeros(K)
        block, block_t = self.n * self.n * 4, self.n * self.n
        for k, length in enumerate(self._tf_lengths()):
            # (review191's NumPy slices where DEVICE_ENTRIES is off; with it, mi.Float blocks gathered by _block)
            c, a = tf_adjoint(self.tf, self.lo, self.hi, self.n, length, _block(g, k, block),
                              None if gt is None else _block(gt, k, block_t), self.substeps,
                              color=color, alpha=alpha, totals=self._totals(k))
            gc += c
            ga += a
        return gc, ga

    def _totals(self, level: int):
        """(review205) The table's own entries for :func:`tf_adjoint`'s fused walk (:data:`FUSED_WALK`):
        ``(rgba, depth or None)``, as it holds them."""
        if self.texture is None:
            return None
        return self.texture.tensor().array, None if self.depth is None else self.depth.tensor().array

    def range_derivative_textures(self):
        """``(D, D_tau)``: textures of :func:`range_derivatives` (8 channels, bilinear as the table; 2 channels,
        read by corner as the depths; None without depths), made once per table."""
        if self._derivatives is None:
            D, D_tau = range_derivatives(self.tf, self.lo, self.hi, self.n, self.length_over_h, self.substeps)
            tex = mi.Texture2f(D, use_accel=False, filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
            tex_tau = None
            if self.depth is not None:
                tex_tau = mi.Texture2f(mi.TensorXf(D_tau, shape=(self.n, self.n, 2)), use_accel=False,
                                       filter_mode=dr.FilterMode.Nearest, wrap_mode=dr.WrapMode.Clamp)
            self._derivatives = (tex, tex_tau)
        return self._derivatives

    def _end_offsets(self, like):
        """``(d_lo, d_hi)``: zero-valued AD variables, as wide as ``like``, that carry the derivatives of the
        range's ends: the mean of gathers of the data array at the voxels that hold the end (their adjoint a
        scatter-add into its gradient, as the data lookup's); 0 for an end held."""
        out = []
        for src in self._ends:
            if src is None:
                out.append(mi.Float(0.0))
                continue
            array, index = src
            v = mi.Float(0.0)
            for i in index:
                v += dr.gather(mi.Float, array, dr.full(mi.UInt32, i, dr.width(like)))
            v *= 1.0 / len(index)
            out.append(v - dr.detach(v))
        return tuple(out)

    def _cell(self, p):
        """``(tx, ty)``: the bilinear weights of the position p (attached: their derivative n dp), as the
        texture's ``fma(p, n, -1/2) - floor``."""
        n = float(self.n)
        fx, fy = dr.fma(p.x, n, -0.5), dr.fma(p.y, n, -0.5)
        return fx - dr.floor(dr.detach(fx)), fy - dr.floor(dr.detach(fy))

    def _attached_rgba(self, s_f, s_b):
        """The table's (C_r, C_g, C_b, alpha) at (s_f, s_b): the texture's bits, their derivative as the class
        docstring says."""
        ends = None if self._ends is None else self._end_offsets(s_f)
        p = self._position(s_f, s_b, ends)
        return _rgba_lookup(self.texture, None if ends is None else self._derivatives[0], p, ends,
                            lambda p: (*self._cell(p), None))

    def partial_depth(self, s_f, s_b, alpha, ratio, partial):
        r"""The optical depth of a segment ``ratio`` times the step long from ``s_f`` to ``s_b``, whose whole
        step's entry has the opacity ``alpha`` (:meth:`lookup`): :math:`-\ln(1 - \alpha)` times ``ratio``.

        Where the segment is ``partial`` (shorter than the step: a ray's first with jitter, its last) and
        alpha at least :data:`OPAQUE_SWITCH`, the same quantity from the entries' optical depths
        :math:`\tau_k` instead of the float32 alpha (which is 1 from :math:`\tau = 16.6` on: a segment of a
        hundredth of a step at :math:`\tau = 27.7` was opaque, its opacity is 0.24): the bilinear weights
        :math:`W_k` of the lookup give :math:`1 - \alpha = \sum_k W_k e^{-\tau_k}`, so
        :math:`-\ln(1 - \alpha) = m - \ln \sum_k W_k e^{m - \tau_k}` with m the least :math:`\tau_k` of
        weight > 0 (the sum then lies in [W_m, 1]: no underflow at any depth). Elsewhere the bits of
        ``neg_log1m(alpha) * ratio``, and no table of depths without an entry that reaches the switch."""
        tau = neg_log1m(alpha) * ratio
        if self.depth is None:
            return tau
        return dr.if_stmt((s_f, s_b, ratio, tau), partial & (alpha >= OPAQUE_SWITCH),
                          lambda s_f, s_b, ratio, tau: self._depth(s_f, s_b) * ratio,
                          lambda s_f, s_b, ratio, tau: tau)

    def _depth(self, s_f, s_b):
        r""":math:`-\ln(1 - \alpha)` of the bilinear lookup's alpha at (s_f, s_b), from the entries' depths.

        Attached (:meth:`attached`): with :math:`S = \sum_k W_k e^{m - \tau_k}`, the derivative
        :math:`-\delta S/S` through the weights (S's slope from differences of its corners' terms, as the
        colour's) plus :math:`\sum_k W_k e^{m - \tau_k}\,\delta\tau_k / S` through the entries' depths
        (m's own derivative cancels)."""
        ends = None if not self._attached or self._ends is None else self._end_offsets(s_f)
        p = self._position(s_f, s_b, ends)
        return _depth_lookup(self.depth, None if ends is None else self._derivatives[1], p, self._attached, ends,
                             float(self.n), float(self.n), lambda p: (*self._cell(p), None),
                             None if self._tf_delta is None else self._tf_delta[1])


def _rgba_lookup(tex, dtex, p, ends, cell):
    """The table's (C_r, C_g, C_b, alpha) at the position ``p`` of the texture ``tex``: the texture's bits, their
    derivative through the bilinear weights from differences of the corners (``cell(p)``: ``(tx, ty, last)``, as
    :func:`_depth_lookup`'s) and, where ``ends`` is given, through the range ends' derivative texture ``dtex``
    (:meth:`PreintegrationTable._attached_rgba`, :meth:`LeveledTable._attached_rgba`)."""
    pd = dr.detach(p)
    out = list(tex.eval(pd))
    corners = tex.eval_fetch(pd)  # (x0, y0), (x1, y0), (x0, y1), (x1, y1)
    tx, ty, last = cell(p)
    for ch in range(4):
        c00, c10, c01, c11 = (c[ch] for c in corners)
        if last is not None:
            c01, c11 = dr.select(last, c00, c01), dr.select(last, c10, c11)
        dx = c10 - c00
        slope = tx * dx + ty * ((c01 - c00) + tx * ((c11 - c01) - dx))
        out[ch] = out[ch] + (slope - dr.detach(slope))
    if ends is not None:
        D = dtex.eval(pd)
        for ch in range(4):
            out[ch] = out[ch] + ends[0] * D[ch] + ends[1] * D[4 + ch]
    return out


def _depth_terms(depth, pd, nx: float, ny: float):
    r"""``(W, t, m, S)`` of :func:`_depth_lookup` at the detached position ``pd``: the bilinear weights, the four
    corners' depths :math:`\tau_k`, the least depth m of weight > 0 and :math:`S = \sum_k W_k e^{m - \tau_k}`
    (the depth is :math:`m - \ln S`)."""
    corners = depth.eval_fetch(pd)  # (x0, y0), (x1, y0), (x0, y1), (x1, y1)
    fx, fy = dr.fma(pd.x, nx, -0.5), dr.fma(pd.y, ny, -0.5)
    wx, wy = fx - dr.floor(fx), fy - dr.floor(fy)
    W = ((1.0 - wx) * (1.0 - wy), wx * (1.0 - wy), (1.0 - wx) * wy, wx * wy)
    t = [c[0] for c in corners]
    m = mi.Float(dr.inf)
    for w_k, t_k in zip(W, t, strict=True):
        m = dr.select(w_k > 0.0, dr.minimum(m, t_k), m)
    S = mi.Float(0.0)
    for w_k, t_k in zip(W, t, strict=True):
        S += dr.select(w_k > 0.0, w_k * dr.exp(m - t_k), 0.0)
    return W, t, m, S


def depth_shares(W, t, m, S):
    r"""The derivative of the depth :math:`m - \ln S` (:func:`_depth_terms`) by each corner's depth:
    :math:`W_k e^{m - \tau_k}/S` (0 for a corner of weight 0; m's own derivative cancels)."""
    inv = dr.rcp(S)
    return [dr.select(w_k > 0.0, w_k * dr.exp(m - t_k), 0.0) * inv for w_k, t_k in zip(W, t, strict=True)]


def _block(values, k: int, size: int):
    """``values[k size:(k + 1) size]`` (NumPy or ``mi.Float``, a leveled table's level k; the whole array where it
    is one block)."""
    if isinstance(values, np.ndarray):
        return values[k * size:(k + 1) * size]
    if k == 0 and dr.width(values) == size:
        return values
    return dr.gather(mi.Float, values, dr.arange(mi.UInt32, k * size, (k + 1) * size))


def _depth_lookup(depth, dtex, p, attached: bool, ends, nx: float, ny: float, cell, tf_delta=None):
    r""":math:`-\ln(1 - \alpha)` of the bilinear lookup at the table position ``p`` of the depth texture
    ``depth`` (``nx`` by ``ny`` texels), from its entries' depths by a log-sum-exp
    (:meth:`PreintegrationTable._depth`, and :meth:`LeveledTable._depth` in a level's rows). Attached: the
    derivative through the weights (``cell(p)``: ``(tx, ty, last)``, ``last`` None or where the lookup's upper
    row belongs to the next level, its difference taken as 0) and, where ``ends`` (the range ends' offsets) is
    given, through the entries' range derivatives ``dtex``."""
    pd = dr.detach(p) if attached else p
    W, t, m, S = _depth_terms(depth, pd, nx, ny)
    out = m - dr.log(S)
    if tf_delta is not None:  # the derivative by the entries' depths (tf_carried): W_k e^{m - tau_k} / S each
        idx, _ = _corner_indices(dr.detach(pd), int(nx), int(ny))
        for we, i_k in zip(depth_shares(W, t, m, S), idx, strict=True):
            out = out + dr.detach(we) * dr.gather(mi.Float, tf_delta, i_k)
    if not attached:
        return out
    # (a corner of weight 0 enters the slope at most as e^0: its one-sided derivative where p lies on its edge)
    e = [dr.exp(dr.minimum(m - t_k, 0.0)) for t_k in t]
    tx, ty, last = cell(p)
    if last is not None:
        e[2], e[3] = dr.select(last, e[0], e[2]), dr.select(last, e[1], e[3])
    dx = e[1] - e[0]
    slope = tx * dx + ty * ((e[2] - e[0]) + tx * ((e[3] - e[2]) - dx))
    inv_S = dr.rcp(S)
    out = out - (slope - dr.detach(slope)) * inv_S
    if ends is not None:
        dcorners = dtex.eval_fetch(pd)
        for w_k, t_k, dc in zip(W, t, dcorners, strict=True):
            we = dr.select(w_k > 0.0, w_k * dr.exp(m - t_k), 0.0) * inv_S
            out = out + we * (ends[0] * dc[0] + ends[1] * dc[1])
    return out


def auto_resolution(tf, lo: float, hi: float) -> int:
    """A table resolution with about 12 entries across the TF's narrowest feature.

    A segment whose end lies inside a feature (a window, a control-point
    interval) varies over the feature's width, and bilinear interpolation
    needs several entries there. The feature: the window's width, or the
    smallest spacing of control points inside the data range. Rounded up to
    a power of two, clamped to 256 .. 4096 (at 4096 the table is 256 MiB; 320 MiB with the entries'
    depths, kept where an entry's opacity reaches 0.5).
    """
    span = max(hi - lo, 1e-12)
    if tf.kind == "window":
        width = max(tf.hi - tf.lo, span / 4096)
    else:
        x = tf.points[:, 0]
        gaps = np.diff(x)
        inside = (x[1:] >= lo) & (x[:-1] <= hi)
        width = float(gaps[inside].min()) if np.any(inside) else span
    n = 12 * span / width
    return int(min(max(2 ** math.ceil(math.log2(max(n, 2))), 256), 4096))


def table_range(grid) -> tuple[float, float]:
    """``(lo, hi)``: the range the table of this grid spans, the data's least to its largest value (constant
    data: [v, v + 1])."""
    lo, hi = grid.value_range()
    if hi <= lo:
        hi = lo + 1.0
    return lo, hi


def make_table(grid, opts) -> PreintegrationTable:
    """The table for this grid's value range, the options' TF, f and resolution (the renderer caches it, keyed
    by the options that make it and the range, :func:`table_range`: new data of the same least and largest
    values keep it, and its range derivatives, review131)."""
    lo, hi = table_range(grid)
    n = opts.preintegration_table or auto_resolution(opts.tf, lo, hi)
    h = grid.voxel_length
    u = opts.opacity_unit(h)  # the TF's opacities are per u: a segment of h/f is (h/f)/u of them
    length = 1.0 / opts.samples_per_voxel if u == h else (h / opts.samples_per_voxel) / u
    if opts.error_target > 0.0:  # a table per power-of-two step the bound may choose (LeveledTable)
        return LeveledTable(opts.tf, lo, hi, n, length, level_count(opts.samples_per_voxel))
    return PreintegrationTable(opts.tf, lo, hi, n, length)


class LeveledTable:
    r"""The tables of ``error_target`` (:mod:`rcq.march.adaptive`): one per step length
    :math:`\ell_k = \ell_0 2^{-k}`, k = 0 .. K (:math:`\ell_0` = h/f; K the largest with :math:`\ell_K \ge`
    h/64), stacked along the rows of one texture, so that each ray's step (a power-of-two fraction of
    :math:`\ell_0`, chosen by the bound) reads the entries of its own length: every whole segment is then the
    exact pre-integral of the linear data between its two samples, as at the uniform rate. ``levels[k]``:
    the :class:`PreintegrationTable` of level k (``levels[0]`` also serves the skipping flags: an entry's
    opacity is 0 at every length or at none). :meth:`bind` gives the rays' lookups for their levels. Memory and
    build time: K + 2 tables' (8 levels at f = 0.5 and level 0's own texture; 2.3 to 2.8 GiB at the largest
    automatic resolution, 4096, against 256 to 320 MiB at the uniform rate; the demo, the MNI scan and the CT
    take 256)."""

    def __init__(self, tf, lo: float, hi: float, n: int, length_over_h: float, count: int, substeps: int = 64):
        t0 = time.perf_counter()
        self.levels = [PreintegrationTable(tf, lo, hi, n, length_over_h * 2.0 ** -k, substeps) for k in range(count)]
        self.count, self.n, self.lo, self.hi = int(count), int(n), float(lo), float(hi)
        self.tf, self.substeps = tf, int(substeps)
        #: gradients (:meth:`attached`, :meth:`tf_carried`), as PreintegrationTable's
        self._attached, self._ends, self._derivatives = False, None, None
        self._tf_delta = None
        self.length_over_h = float(length_over_h)
        base = self.levels[0]
        self.texture = base.texture  # the skipping flags' (rcq.march.skip._zero_corner)
        stack = np.concatenate([np.asarray(t.texture.tensor(), np.float32) for t in self.levels], axis=0)
        self.stack = mi.Texture2f(mi.TensorXf(stack), use_accel=False, filter_mode=dr.FilterMode.Linear,
                                  wrap_mode=dr.WrapMode.Clamp)
        self.depth = None
        if any(t.depth is not None for t in self.levels):
            # a level without an entry of opacity OPAQUE_SWITCH never reads its depths: zeros
            deps = [np.asarray(t.depth.tensor(), np.float32) if t.depth is not None else
                    np.zeros((self.n, self.n, 1), np.float32) for t in self.levels]
            self.depth = mi.Texture2f(mi.TensorXf(np.concatenate(deps, axis=0)), use_accel=False,
                                      filter_mode=dr.FilterMode.Nearest, wrap_mode=dr.WrapMode.Clamp)
        self._lo, self._scale, self._off, self._pre = base._lo, base._scale, base._off, base._pre
        self._inv_count = dr.opaque(mi.Float, 1.0 / self.count)
        self._top = dr.opaque(mi.Float, 1.0 - 0.5 / self.n)
        self.bytes = sum(t.bytes for t in self.levels) + base.bytes
        #: which levels keep depths (review217: the fused walk's totals, :meth:`_totals`)
        self._level_depths = [t.depth is not None for t in self.levels]
        for t in self.levels[1:]:  # in the stack now: only level 0's own texture is read (the flags)
            t.texture = t.depth = None
        dr.sync_thread()
        self.build_seconds = time.perf_counter() - t0

    def _position(self, s_f, s_b, level, ends=None):
        """The stack's texture position of (s_f, s_b) in the level's block of rows. ``ends``: as
        :meth:`PreintegrationTable._position` (the same bits, with the derivative by the range's ends). Attached
        (:meth:`attached`), the row's clip to the block keeps the row's derivative (the value clipped as before;
        the slope's difference across the block's last row is taken as 0 there, :meth:`_cell`, as the single
        table's clamped texture gives)."""
        p = PreintegrationTable._position(self, s_f, s_b, ends)
        # the row within its level's block, kept between the level's first and last texel centres (the
        # bilinear lookup then reads no other level's row)
        x, y = p.x, p.y
        if self._attached:
            yd = dr.detach(y)
            y = y + (dr.clip(yd, self._off, self._top) - yd)  # (within a factor 2 of the bound: exact)
        else:
            y = dr.clip(y, self._off, self._top)
        return mi.Point2f(x, (y + level) * self._inv_count)

    def attached(self, lo_src=None, hi_src=None) -> "LeveledTable":
        """This stack (its textures shared) with lookups that carry their derivative as
        :meth:`PreintegrationTable.attached`'s do (review131): the slope from differences of neighbouring
        entries of the ray's level, and where ``lo_src`` / ``hi_src`` are given the range's share from each
        level's entries' derivatives (:meth:`range_derivative_textures`). Before, the stack's lookup took
        Dr.Jit's texture derivative (the four-corner sum) and held the range."""
        return PreintegrationTable.attached(self, lo_src, hi_src)

    def _tf_lengths(self):
        return [t.length_over_h for t in self.levels]

    def tf_carried(self, color, alpha, d_color=None, d_alpha=None) -> "LeveledTable":
        """:meth:`PreintegrationTable.tf_carried` of every level (Z over the stack's rows)."""
        return PreintegrationTable.tf_carried(self, color, alpha, d_color, d_alpha)

    def tf_gradient(self, given=None):
        """:meth:`PreintegrationTable.tf_gradient`, summed over the levels."""
        return PreintegrationTable.tf_gradient(self, given)

    def _totals(self, level: int):
        """(review217) The level's entries in the stack for :func:`tf_adjoint`'s fused walk: ``(rgba, depth or None,
        first)``, the stack's arrays as they are and the level's first entry in them (its depth None where the level
        kept none: its entries are then below ln 2, and the stack's zeros there are no depths). False
        (:data:`LEVELED_FUSED`): None, the walk that counts, records, then carries (the code before)."""
        if not LEVELED_FUSED:
            return None
        depth = self.depth.tensor().array if self.depth is not None and self._level_depths[level] else None
        return self.stack.tensor().array, depth, level * self.n * self.n

    def range_derivative_textures(self):
        """``(D, D_tau)``: :meth:`PreintegrationTable.range_derivative_textures` of every level, stacked along
        the rows as the table (D_tau None without depths), made once per stack: K + 1 times one table's
        derivatives' time."""
        if self._derivatives is None:
            Ds, Dts = [], []
            for t in self.levels:
                D, D_tau = range_derivatives(self.tf, self.lo, self.hi, self.n, t.length_over_h, self.substeps)
                Ds.append(np.asarray(D, np.float32))
                Dts.append(np.asarray(D_tau, np.float32).reshape(self.n, self.n, 2))
            tex = mi.Texture2f(mi.TensorXf(np.concatenate(Ds, axis=0)), use_accel=False,
                               filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
            tex_tau = None
            if self.depth is not None:
                tex_tau = mi.Texture2f(mi.TensorXf(np.concatenate(Dts, axis=0)), use_accel=False,
                                       filter_mode=dr.FilterMode.Nearest, wrap_mode=dr.WrapMode.Clamp)
            self._derivatives = (tex, tex_tau)
        return self._derivatives

    def _end_offsets(self, like):
        return PreintegrationTable._end_offsets(self, like)

    def _cell(self, p, level):
        """``(tx, ty, last)``: the bilinear weights of the stack position p (attached: their derivative), and
        whether the lookup's lower row is its level's last (there the next row is the next level's: the slope's
        difference across it is taken as 0, as a single table's clamped border gives)."""
        fx, fy = dr.fma(p.x, float(self.n), -0.5), dr.fma(p.y, float(self.n * self.count), -0.5)
        row = dr.floor(dr.detach(fy))
        last = row - dr.detach(level) * float(self.n) >= float(self.n - 1)
        return fx - dr.floor(dr.detach(fx)), fy - row, last

    def _attached_rgba(self, s_f, s_b, level):
        """:meth:`PreintegrationTable._attached_rgba` in the level's block of rows."""
        ends = None if self._ends is None else self._end_offsets(s_f)
        p = self._position(s_f, s_b, level, ends)
        return _rgba_lookup(self.stack, None if ends is None else self._derivatives[0], p, ends,
                            lambda p: self._cell(p, level))

    def bind(self, level):
        """An object with the lookups of :class:`PreintegrationTable` (``lookup``, ``partial_depth``) for rays
        whose step is that of ``level`` (``mi.Float`` per ray, an integer 0 .. K)."""
        table = self

        class Bound:
            @staticmethod
            def lookup(s_f, s_b):
                if table._attached:
                    r, g, b, alpha = table._attached_rgba(s_f, s_b, level)
                else:
                    r, g, b, alpha = table.stack.eval(table._position(s_f, s_b, level))
                if table._tf_delta is not None:
                    r, g, b, alpha = _add_tf_delta(table._tf_delta[0], table._position(s_f, s_b, level), table.n,
                                                   table.n * table.count, (r, g, b, alpha))
                inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
                return mi.Color3f(r * inv, g * inv, b * inv), alpha

            @staticmethod
            def partial_depth(s_f, s_b, alpha, ratio, partial):
                tau = neg_log1m(alpha) * ratio
                if table.depth is None:
                    return tau
                return dr.if_stmt((s_f, s_b, ratio, tau), partial & (alpha >= OPAQUE_SWITCH),
                                  lambda s_f, s_b, ratio, tau: table._depth(s_f, s_b, level) * ratio,
                                  lambda s_f, s_b, ratio, tau: tau)

        return Bound

    def _depth(self, s_f, s_b, level):
        """:meth:`PreintegrationTable._depth` in the level's block of rows (attached: its derivative as there,
        the difference across the level's last row 0, :meth:`_cell`)."""
        ends = None if not self._attached or self._ends is None else self._end_offsets(s_f)
        p = self._position(s_f, s_b, level, ends)
        return _depth_lookup(self.depth, None if ends is None else self._derivatives[1], p, self._attached, ends,
                             float(self.n), float(self.n * self.count), lambda p: self._cell(p, level),
                             None if self._tf_delta is None else self._tf_delta[1])


#: (review217) a :class:`LeveledTable`'s levels take :func:`tf_adjoint`'s fused walk (review205's, with each level's
#: entries from the stack, :meth:`LeveledTable._totals`); False: none (the code before: the walk that counts, records,
#: then carries)
LEVELED_FUSED = True


def level_count(samples_per_voxel: float, f_max: float = 64.0) -> int:
    """K + 1: the levels of :class:`LeveledTable` for the coarsest step h/f, the finest at least h/``f_max``."""
    return int(math.floor(math.log2(f_max / samples_per_voxel) + 1e-9)) + 1
