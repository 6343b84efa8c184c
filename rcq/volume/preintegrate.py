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
:math:`(s_f, s_b)` over the data's value range and is looked up bilinearly.

**Construction** (accurate quadrature, in Dr.Jit): each entry is a ray march
of M = 64 sub-segments over the linear value profile, sampled at
sub-segment midpoints and composited exactly (each sub-segment's
:math:`T_j (1 - e^{-\tau_j}) c_j`). On a piece
where the TF is smooth this is the midpoint rule for the inner and outer
integrals, error :math:`O((\ell/M)^2)`; at a kink of a piecewise-linear TF
the error per kink is :math:`O((\ell/M)^2)` too, and at a jump of a window
TF (a discontinuity of :math:`\kappa c`) at most the jump times the length of
one sub-segment, :math:`\le \Delta(\kappa c)\,\ell/M` in C and
:math:`\le \Delta\kappa\,\ell/M` in :math:`\tau`. The table is rebuilt only
when the TF, the step or the resolution changes. Measured (tests): against
a float64 integration, 1e-4 to 3e-4 at M = 64 and second-order convergence
for piecewise-linear TFs; about 0.03 (f = 0.5) to 0.016 (f = 1) at M = 64
and first order for a window TF, whose jumps dominate.

Segments shorter than the step (the last one, and the first with jitter)
are not in the table: they take the entry of their own end values (a whole
step's) with its optical depth scaled by their length over the step (exact
for a constant value; :mod:`rcq.march.march`). The float64 twin of the
table and of the march is :mod:`rcq.march.march_ref` (its own
pre-integration, :func:`~rcq.march.march_ref.preintegral_ref`).
"""

from __future__ import annotations

import math
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.opacity import neg_log1m, one_minus_exp


@dr.syntax
def build_table(tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
    """(n, n, 4) TensorXf: (C_r, C_g, C_b, alpha) for s_f (rows) x s_b (columns)."""
    idx = dr.arange(mi.UInt32, n * n)
    i, j = idx // n, idx % n
    # the data's range and the step as opaque values (kernel inputs, not literals): new data (a density
    # fit) or a new f (params.update()) reuse the compiled kernel; the same float32 values as literals
    op = lambda v: dr.opaque(mi.Float, v)  # noqa: E731
    step = op((hi - lo) / max(n - 1, 1))
    lo_f = op(lo)
    s_f = lo_f + mi.Float(i) * step
    s_b = lo_f + mi.Float(j) * step
    classify = tf.eval  # a callable: the TF dataclass itself must not enter the loop
    # M sub-segments: plain float32 sums suffice (M <= a few hundred terms).
    tau = dr.zeros(mi.Float, n * n)
    C = dr.zeros(mi.Color3f, n * n)
    inv_m = 1.0 / substeps
    tau_scale = op(length_over_h * inv_m)
    k, k_end = _substeps_to_take(tf, s_f, s_b, substeps)
    while k < k_end:
        u = (mi.Float(k) + 0.5) * inv_m
        color, alpha = classify(dr.fma(u, s_b - s_f, s_f))
        tau_k = neg_log1m(alpha) * tau_scale
        C += dr.exp(-tau) * one_minus_exp(tau_k) * color
        tau += tau_k
        k += 1
    flat = dr.zeros(mi.Float, n * n * 4)
    for c, val in enumerate((C[0], C[1], C[2], one_minus_exp(tau))):
        dr.scatter(flat, val, idx * 4 + c)
    return mi.TensorXf(flat, shape=(n, n, 4))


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


class PreintegrationTable:
    """The table and its bilinear lookup."""

    def __init__(self, tf, lo: float, hi: float, n: int, length_over_h: float, substeps: int = 64):
        t0 = time.perf_counter()
        self.lo, self.hi, self.n = float(lo), float(hi), int(n)
        tensor = build_table(tf, self.lo, self.hi, self.n, float(length_over_h), substeps)
        dr.eval(tensor)
        self.texture = mi.Texture2f(tensor, use_accel=False, filter_mode=dr.FilterMode.Linear,
                                    wrap_mode=dr.WrapMode.Clamp)
        dr.sync_thread()
        self.build_seconds = time.perf_counter() - t0
        self.bytes = self.n * self.n * 4 * 4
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

    def lookup(self, s_f, s_b):
        """(colour per unit opacity, alpha) of a full-length segment."""
        db, df = s_b - self._lo, s_f - self._lo
        if self._pre is not None:
            db, df = db * self._pre, df * self._pre
        x = dr.fma(db, self._scale, self._off)  # texture x = column = back value
        y = dr.fma(df, self._scale, self._off)
        r, g, b, alpha = self.texture.eval(mi.Point2f(x, y))
        inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
        return mi.Color3f(r * inv, g * inv, b * inv), alpha


def auto_resolution(tf, lo: float, hi: float) -> int:
    """A table resolution with about 12 entries across the TF's narrowest feature.

    A segment whose end lies inside a feature (a window, a control-point
    interval) varies over the feature's width, and bilinear interpolation
    needs several entries there. The feature: the window's width, or the
    smallest spacing of control points inside the data range. Rounded up to
    a power of two, clamped to 256 .. 4096 (at 4096 the table is 256 MiB).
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


def make_table(grid, opts) -> PreintegrationTable:
    """The table for this grid's value range, the options' TF, f and resolution (the renderer caches it)."""
    lo, hi = float(grid.data.min()), float(grid.data.max())
    if hi <= lo:
        hi = lo + 1.0
    n = opts.preintegration_table or auto_resolution(opts.tf, lo, hi)
    h = grid.voxel_length
    u = opts.opacity_unit(h)  # the TF's opacities are per u: a segment of h/f is (h/f)/u of them
    return PreintegrationTable(opts.tf, lo, hi, n, 1.0 / opts.samples_per_voxel if u == h else
                               (h / opts.samples_per_voxel) / u)
