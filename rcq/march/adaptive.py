r"""The step from an error target: a bound on the quadrature error, per block.

With ``error_target`` :math:`\varepsilon > 0` each ray gets its own step
:math:`\ell` (one value per ray, uniform along it, so the segment layout of
:mod:`rcq.march.segments`, the opacity correction by each segment's length,
jitter, both orders, fixed point and skipping stay as they are): the largest
:math:`\ell` whose error bound, summed over the blocks of
:data:`rcq.march.skip.BLOCK`:sup:`3` voxels the ray crosses, stays below
:math:`\varepsilon`. The block walk of :mod:`rcq.march.skip` (no samples)
sums it; this module computes the per-block coefficients on the host.

**From a segment's errors to the pixel.** The march replaces the emission
:math:`g = c\,\kappa` and the extinction :math:`\kappa` on a segment of
length :math:`\ell` by their midpoint values (the exact solution for a
constant field). The composite :math:`C = \sum_j c_j (1 - e^{-\tau_j})
\prod_{i<j} e^{-\tau_i}` has :math:`\partial C/\partial \tau_j = T_j
e^{-\tau_j}(c_j - C_{>j})`, and :math:`0 \le c_j, C_{>j} \le c_{\max}` (below), so
:math:`|\partial C / \partial \tau_j| \le c_{\max}`; to first order in the
errors

.. math::

    |\Delta C| \le \sum_j \big(E_j[g] + c_{\max} E_j[\kappa]\big), \qquad
    E_j[\varphi] = \Big|\int_{s_j}^{e_j} \varphi\,dt - \ell\,\varphi(t_{mid})\Big|,

with :math:`c_{\max}` the largest radiance a sample or what lies behind it can have: the TF's largest
colour, the background's (the environment's largest radiance), other volumes' colours, 1 with the
opacity AOV (physical mode: the output is T times the background, :math:`|\Delta T| \le \sum_j
|\Delta\tau_j|`, so the larger of 1 and the background's radiance); :math:`C_{>j}`, the radiance from
behind sample j (the background included), is a convex combination of those.

**One segment.** :math:`\varphi(t) = \varphi(v(t))`, v the trilinear
interpolant along the ray. In a block, let :math:`|v'| \le G`,
:math:`|v''| \le H` inside a cell, :math:`|\varphi'| \le K_1`,
:math:`|\varphi''| \le K_2` over the block's value range. Then

* a segment inside one cell and one TF piece (Taylor at the midpoint):
  :math:`E \le \ell^3 \max|(\varphi\circ v)''|/24 \le \ell^3 (K_2 G^2 + K_1 H)/24`;
* a kink of :math:`\varphi\circ v` with slope jump :math:`\sigma` in the
  segment: :math:`E \le \sigma \ell^2/8` (worst case: the kink at the
  midpoint, :math:`f = \sigma \max(t - t_k, 0)`); across a cell face
  normal to axis i only the derivative along i jumps (the face's values
  are shared), by a second difference: :math:`\sigma \le K_1 r_i
  |b_i| \max|\Delta_i^2 v|`, :math:`|b_i| r_i` faces per unit length,
  so the faces add at most :math:`F K_1 \ell^2/8` per unit length with
  :math:`F = \sum_i r_i^2 \max|\Delta_i^2 v|`; at a TF node of slope
  jump :math:`\Delta K_1`, :math:`\sigma \le \Delta K_1 G`;
* a jump J of :math:`\varphi` (the window TF's edges): :math:`E \le J\ell/2`
  (the midpoint takes one side).

Along a ray of length L in a block there are :math:`\le L/\ell + 1`
segments, :math:`\le N_c L` cell faces (:math:`N_c = \sum_i r_i`, r_i the
voxels per world unit along axis i) and, since v is a cubic in t inside a
cell, at most :math:`3 (N_c L + 1)` crossings of each TF node. So the
block adds :math:`a\,\ell^2 + b\,\ell` with

.. math::

    a = L\Big(\frac{K_2 G^2 + K_1 H}{24} + \frac{F K_1}{8}
        + \frac{3 N_c G\,\Delta K_1}{8}\Big) + \frac{3 G\,\Delta K_1}{8},
    \qquad b = \frac{3}{2}(N_c L + 1)\,J,

(:func:`block_rates` holds the four coefficients of L and of 1; the walk
sums :math:`A = \sum w\,a`, :math:`B = \sum w\,b`, w = :math:`e^{-\sum
\kappa_{\min} L}` over the blocks before, the largest transmittance the ray
can have there, since :math:`|\partial C/\partial\tau_j| \le c_{\max} T_j`
and likewise for the emission), and the ray's step is the root
of :math:`A\ell^2 + B\ell = \varepsilon`, :math:`\ell = 2\varepsilon/(B +
\sqrt{B^2 + 4A\varepsilon})`, clamped to :math:`[h/64,\ h/f]` (f =
``samples_per_voxel``; below h/64 the target is not guaranteed).

**The block's bounds.** The trilinear derivative along axis i inside a cell
interpolates the cell's four edge differences :math:`\Delta_i v`, so
:math:`|v'| \le G = \sum_i r_i \max|\Delta_i v|`; the pure second
derivatives vanish and :math:`|v''| \le H = 2\sum_{i<j} r_i r_j
\max|\Delta_i\Delta_j v|`, the maxima over the voxels a block's samples
read (the stencil of :func:`rcq.march.skip._block_extrema`). On a TF piece
:math:`\alpha = \alpha_0 + s(v - v_0)` the extinction :math:`\kappa =
-\ln(1-\alpha)/h` has :math:`\kappa' = s/((1-\alpha)h)`, :math:`\kappa'' =
s^2/((1-\alpha)^2 h)`, largest where :math:`\alpha` is (an end of the
piece's overlap with the block's range); :math:`g = c\kappa` has
:math:`|g'| \le |c'|\kappa + c|\kappa'|` and :math:`|g''| \le 2|c'\kappa'| +
c|\kappa''|` (c is linear on the piece); the coefficients are taken per
colour channel and the largest kept.

**Pre-classified** (``order="pre"``, trilinear or Goss): the samples read the classified grid's channels,
trilinear in the cell, so the same analysis holds with the channels in place of the TF of the value, with
no TF node and no jump; :func:`pre_block_rates` derives it.

**Pre-integrated** (``order="preintegrated"``): the table holds, for the segment's end values
:math:`s_f, s_b`, the exact integral of the TF along the linear path :math:`v_{lin}` from :math:`s_f` to
:math:`s_b` (emission, extinction and the self-attenuation between), so a segment's only quadrature error
is the data's departure from that line. Along the ray the composite's sensitivity is bounded as above
(:math:`|\delta C| \le \int T\,(|\delta g| + c_{\max}|\delta\kappa|)\,dt`), and :math:`|\Phi(v) -
\Phi(v_{lin})| \le K_1 |v - v_{lin}|` on a TF piece (:math:`\Phi = g_c + c_{\max}\kappa`, K_1 its slope
over the block's data range: TF kinks cost nothing here, since only the Lipschitz constant enters).
Inside a cell :math:`|v''| \le H` (the trilinear cross terms along the ray: the pure second derivatives
vanish), so :math:`|v - v_{lin}| \le H (t - s)(e - t)/2` and the segment adds :math:`K_1 H \ell^3/12`; a cell
face inside the segment makes a kink of slope jump :math:`\sigma` in v, whose chord error is at most
:math:`\sigma \min(t - s, e - t) \le \sigma\ell/2` and integrates to :math:`\le \sigma\ell^2/8`, and the faces'
jumps per unit length sum to at most F. A jump J of the TF (a window's edge) inside the block's range: a
segment whose v crosses it can have v and :math:`v_{lin}` on its two sides over its whole length (:math:`\le
J\ell`), and v crosses each node at most :math:`3(N_c L + 1)` times. So

.. math::

    a = L\,K_1\Big(\frac{H}{12} + \frac{F}{8}\Big), \qquad b = 3(N_c L + 1)\,J

(the kinks' and the TF curvature's terms of post are gone; a jump's term doubles). Each ray's step is then
rounded down to :math:`(h/f)\,2^{-k}`, the length of one of the tables of
:class:`rcq.volume.preintegrate.LeveledTable` (at most 2 times more samples than the bound asks for), so
that every whole segment reads entries integrated over its own length. *Not covered:* the table's own
bilinear interpolation in :math:`(s_f, s_b)` (a resolution error of order :math:`\Delta s^2` per unit
length, the same at every step: it is in the converged image too, and no step removes it; measured at f =
64 against a 2048-entry table, the automatic 256 entries are 0.063 LSB off on the demo, 0.077 on the MNI
scan, 0.45 on the synthetic CT, and on the CT 512 entries 0.095, 1024 0.011 against 4096: a target below
that needs ``preintegration_table`` raised; BENCHMARKS.md "review124"), and the ray's
partial segments (its last, its first with jitter), which take their end values' entry with the depth
scaled (a colour error of at most the segment's opacity times its colour spread, on two segments per
ray). *Conservative* as post, and: K_1 is the TF's steepest slope over the block's whole range, charged at
every sample; the chord error is charged at its largest; the jump's segments are charged whole.

**Where it is conservative:** the sum of absolute errors bounds the
attenuation :math:`T_j` in front of each segment only by each block's
smallest extinction (0 in every block that meets a surface) and ignores
every cancellation
between segments; each segment is charged the worst derivative of its
block; cell faces and TF nodes are counted as often as a line can cross
them; the colour's optical-depth factor uses the TF's largest colour.
Measured (``tests/march/test_adaptive.py``, ``BENCHMARKS.md``): about 45 to
10^4 times the largest error on random smooth grids (review136: the largest
error over the bound 9.7e-5 to 2.2e-3 in linear over 444 seeds, up to 2.2e-2
in physical), 10^3 to 10^4 on the demo,
the MNI scan and a synthetic CT; taking the derivative and curvature per
cell instead of per block (co-located) changed the demo's coefficients by
under 6 %. A tighter estimate cannot make a per-ray step meet issue 19's
speed goal on those scenes: a per-ray oracle saves only 1.9x (demo, 4 LSB)
to 4.9x (MNI, 1 LSB) over the cheapest uniform rate, and the tightened
estimates and a Richardson estimate from two pilots measured far from it
(BENCHMARKS.md "review141"). Nor can this bound's shape with a step per
block (review240, exact per-block composites at 128^2): with the best
constant for each scene and target, the strict bound's per-block steps
save 1.7x over the cheapest uniform rate on the demo at 1 LSB and lose on
MNI (0.95x) and the CT (0.6x), where an oracle that knows each block's share
of the error saves 2.8x, 5.0x and 5.2x (only 1.1 to 1.2x more than the
per-ray oracle at the floor f >= 0.5, where most blocks already sit).
**Where it is not a bound:** it is first order in the errors (fine at
the small errors it is used for); a segment straddling a block face is
charged by the parts in each block; the walk's nudge (a quarter voxel)
gives a sliver of a block to its neighbour, whose stencil covers it, and
a sliver shorter than an eighth of a voxel adds nothing (so that the
float32 walk and its float64 twin agree where a block is left at the
ray's end within rounding); the clamp at h/64; shading (the lighting's variation inside a segment
is not bounded) and single scattering's source are not covered; opacities are
capped at :math:`1 - 10^{-6}` (an opaque segment hides what follows).
"""

from __future__ import annotations

import numpy as np

from rcq.march.skip import BLOCK, _block_extrema, _outside_ends, data_bounds
from rcq.volume.grid import Grid

#: the finest step: h / F_MAX
F_MAX = 64.0
_ALPHA_CAP = 1.0 - 1e-6


def _diff(d: np.ndarray, ax: int) -> np.ndarray:
    """The forward difference along ``ax`` in float64 (exact for float32 values) with one more edge (the
    last repeated: conservative, and the shape of the grid again), in one new array:
    ``np.pad(np.diff(np.float64(d), axis=ax), ..., mode="edge")``'s values without its full-size
    temporaries."""
    L = d.shape[ax]
    if L < 2:  # one voxel along ax (a homogeneous medium's grid, a 1xNxN slab): no difference
        return np.zeros(d.shape, np.float64)

    def sl(*args):
        return (slice(None),) * ax + (slice(*args),)

    out = np.empty(d.shape, np.float64)
    np.subtract(d[sl(1, None)], d[sl(None, -1)], out=out[sl(None, -1)], dtype=np.float64)
    out[sl(L - 1, L)] = out[sl(L - 2, L - 1)]
    return out


def _reduce_max(mx: np.ndarray, axes, k: int) -> np.ndarray:
    """Along each of ``axes``, the max over each block's stencil (:func:`_block_extrema`'s max, clamped
    borders; a max is exact, so the axes may be reduced in any order and in pieces)."""
    for axis in axes:
        starts = np.arange(0, mx.shape[axis], k)
        before, after = _outside_ends(mx, axis, k)
        mx = np.maximum(np.maximum.reduceat(mx, starts, axis=axis), np.maximum(before, after))
    return mx


#: z-slices of the grid whose differences are made at a time (about 9 float64 copies of the slab)
_SLAB = 32


def derivative_bounds(grid: Grid, k: int = BLOCK):
    """``(G, H, Nc)``: per block, the bounds on |v'| and |v''| along any unit world direction, and the
    cell faces per world unit (see the module docstring).

    The differences are taken in float64 (exact for the stored values) one slab of z-slices at a
    time, with the two slices beyond it that its forward differences read, and reduced over x and y
    at once; the z reduction runs on the reduced arrays (1/64 of the grid). The same maxima as the
    whole grid's differences, bit for bit; before, each of the 9 terms made a float64 copy of the
    whole grid, its difference, a padded copy and its magnitude (24 bytes per voxel in NumPy's arrays;
    a 512^3 grid's first frame peaked at 5.2 GiB, 2.7 without error_target, as now; BENCHMARKS.md)."""
    key = ("deriv", k, grid.data_format)  # of the stored values: rounding moves differences
    if key not in grid.block_bounds:
        grid.block_bounds[key] = _slab_derivative_bounds(grid.stored_slab, grid, k)
    return grid.block_bounds[key]


def _slab_derivative_bounds(slab_of, grid: Grid, k: int):
    """:func:`derivative_bounds`' ``(G, H, F, Nc)`` of the (Z, Y, X) values ``slab_of(lo, hi)`` gives
    (z-slices lo to hi) on ``grid``'s geometry: the data's stored values, or a classified channel."""
    M = np.asarray(grid.to_local, np.float64)[:3, :3]
    # voxels per world unit along the grid's axis i: |row i of to_local| * res_i
    r = np.linalg.norm(M, axis=1) * np.array(grid.resolution, np.float64)
    ax = {0: 2, 1: 1, 2: 0}  # grid axis x, y, z -> array axis of (Z, Y, X)
    terms = [(i,) for i in range(3)] + [(i, j) for i in range(3) for j in range(i, 3)]
    parts = {t: [] for t in terms}
    L = int(grid.resolution[2])
    for z0 in range(0, L, _SLAB):
        z1 = min(L, z0 + _SLAB)
        lo = max(0, min(z0, L - 3))  # a slab of at least 3 slices (or the grid) for the edge repeats
        # z1, z1 + 1: what the forward differences of z1 - 1 read; float16 and uint8 decoded per slab (the
        # whole grid's float64 copy, 8 bytes per voxel, was made and kept for this pass before)
        slab = slab_of(lo, min(L, z1 + 2))
        keep = slice(z0 - lo, z1 - lo)
        for i in range(3):
            d = _diff(slab, ax[i])
            for j in range(i, 3):
                e = _diff(d, ax[j])[keep]
                parts[(i, j)].append(_reduce_max(np.abs(e, out=e), (2, 1), k))
                del e
            e = d[keep]
            parts[(i,)].append(_reduce_max(np.abs(e, out=e), (2, 1), k))
            del d, e
    m = {t: _reduce_max(np.concatenate(parts[t], axis=0), (0,), k) for t in terms}
    G = sum(r[i] * m[(i,)] for i in range(3))
    H = sum(2.0 * r[i] * r[j] * m[(i, j)] for i in range(3) for j in range(i + 1, 3))
    # across a face normal to axis i only the derivative along i jumps, by a second difference
    F = sum(r[i] ** 2 * m[(i, i)] for i in range(3))
    return G, H, F, float(r.sum())


def _tf_pieces(tf, top: float):
    """The TF as nodes: ``(x (K,), left (K, 4), right (K, 4), cmax, linear_kappa)``: (r, g, b, alpha)
    just below and above each node (equal where the TF is continuous), the largest colour, and
    whether the fourth column is kappa itself (physical mode) rather than an opacity.

    Physical mode (``tf`` None, values v s): kappa = max(v s, 0), no emission, colour factor 1
    (the output is T); ``top`` is the largest v s, where the last node goes.
    """
    if tf is None:
        top = max(float(top), 0.0) + 1.0
        x = np.array([0.0, top])
        vals = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, top]])
        return x, vals, vals, 1.0, True
    kind = getattr(tf, "kind", None)
    if kind == "linear":
        x = tf.points[:, 0].copy()
        left = right = tf.points[:, 1:].copy()
    elif kind == "window":
        x = np.array([tf.lo, tf.hi])
        out = np.r_[tf.outside_color, 0.0]
        ins = np.r_[tf.color, tf.alpha]
        left, right = np.array([out, ins]), np.array([ins, out])
    else:
        raise ValueError(f"error_target: no error bound for a {kind!r} transfer function")
    cmax = float(max(left[:, :3].max(), right[:, :3].max()))
    return x, left, right, cmax, False


def _piece_bounds(x, left, right, cmax, mn, mx, h, linear_kappa):
    """Per block (arrays like ``mn``): ``(K1, K2, dK1, J)`` for the combined functional
    g_c + cmax kappa, the largest over the colour channels c."""
    K = len(x)
    shape = mn.shape
    K1 = np.zeros(shape)
    K2 = np.zeros(shape)
    dK1 = np.zeros(shape)
    J = np.zeros(shape)

    def kap(a):  # alpha -> kappa, kappa', kappa'' factors
        if linear_kappa:
            return a, np.ones_like(a), np.zeros_like(a)
        one_m = 1.0 - np.minimum(a, _ALPHA_CAP)
        return -np.log(one_m) / h, 1.0 / (one_m * h), 1.0 / (one_m ** 2 * h)

    slopes = []  # per piece p in [x_p, x_p+1]: (rgb slope (3,), alpha slope)
    for p in range(K - 1):
        s = (left[p + 1] - right[p]) / (x[p + 1] - x[p])
        slopes.append(s)
        lo = np.maximum(x[p], mn)
        hi = np.minimum(x[p + 1], mx)
        valid = lo <= hi
        a_lo = right[p, 3] + s[3] * (lo - x[p])
        a_hi = right[p, 3] + s[3] * (hi - x[p])
        kmax, f1, f2 = kap(np.maximum(a_lo, a_hi))
        k1 = np.abs(s[3]) * f1  # |kappa'| (per unit value)
        k2 = s[3] ** 2 * f2 if not linear_kappa else np.zeros(shape)
        for c in range(3):
            c_lo = right[p, c] + s[c] * (lo - x[p])
            c_hi = right[p, c] + s[c] * (hi - x[p])
            cm = np.maximum(np.abs(c_lo), np.abs(c_hi))
            g1 = np.abs(s[c]) * kmax + cm * k1
            g2 = 2.0 * np.abs(s[c]) * k1 + cm * k2
            K1 = np.where(valid, np.maximum(K1, g1 + cmax * k1), K1)
            K2 = np.where(valid, np.maximum(K2, g2 + cmax * k2), K2)
    zero = np.zeros(4)
    for q in range(K):
        inside = (mn <= x[q]) & (x[q] <= mx)
        s_l = slopes[q - 1] if q > 0 else zero
        s_r = slopes[q] if q < K - 1 else zero
        kl, fl, _ = kap(np.array(left[q, 3]))
        kr, fr, _ = kap(np.array(right[q, 3]))
        kp_l, kp_r = s_l[3] * fl, s_r[3] * fr  # kappa' on either side
        for c in range(3):
            gp_l = s_l[c] * kl + left[q, c] * kp_l
            gp_r = s_r[c] * kr + right[q, c] * kp_r
            jump = abs(right[q, c] * kr - left[q, c] * kl) + cmax * abs(kr - kl)
            kink = abs(gp_r - gp_l) + cmax * abs(kp_r - kp_l)
            dK1 = np.where(inside, np.maximum(dK1, kink), dK1)
            J = np.where(inside, np.maximum(J, jump), J)
    return K1, K2, dK1, J


def _min_kappa(x, left, right, mn, mx, h, linear_kappa):
    """Per block, the smallest extinction the TF takes over [mn, mx] (kappa is monotone in alpha,
    and alpha is linear between the nodes: the least of the range's ends and the nodes inside)."""
    a_lo = np.interp(mn, x, right[:, 3] if len(x) == 1 else _continuous(x, left, right, mn))
    a_hi = np.interp(mx, x, _continuous(x, left, right, mx))
    a = np.minimum(a_lo, a_hi)
    for q in range(len(x)):
        inside = (mn <= x[q]) & (x[q] <= mx)
        a = np.where(inside, np.minimum(a, min(left[q, 3], right[q, 3])), a)
    if linear_kappa:
        return np.maximum(a, 0.0)
    return -np.log1p(-np.minimum(a, _ALPHA_CAP)) / h


def _continuous(x, left, right, v):
    """The opacity column for interpolating at v (the TF is continuous at every node but a jump's:
    there the smaller side is taken)."""
    return np.minimum(left[:, 3], right[:, 3])


def block_rates(grid: Grid, opts, k: int = BLOCK, behind: float = 0.0, rgba=None) -> np.ndarray:
    r"""(BZ, BY, BX, 5) float64: per block the coefficients ``(a_L, a_1, b_L, b_1, kappa_min)``, so that
    a ray crossing the block over a length L adds ``w ((a_L L + a_1) l^2 + (b_L L + b_1) l)`` to the
    bound on its pixel's error at step l, w = exp(-sum of kappa_min L over the blocks before it), the
    largest transmittance the ray can have at the block (the module docstring derives them).

    ``behind``: the largest radiance that can lie behind a sample besides this TF's colours (the
    background, other volumes' colours; 1 for the opacity AOV): :math:`C_{>j}` is a convex combination
    of the colours behind sample j and the background, so the factor on the extinction's errors is
    :math:`\max(c_{\max}, \text{behind})` (a black TF against a bright sky has :math:`c_{\max} = 0`).

    ``rgba``: with ``order="pre"``, the classified grid (:func:`pre_block_rates`)."""
    if opts.order == "pre" and opts.tf is not None:
        if rgba is None:
            raise ValueError("error_target with order='pre': the bound is the classified grid's (pass rgba)")
        return pre_block_rates(grid, opts, rgba, k, behind)
    h = grid.voxel_length
    stored = grid.lookup.stored if grid.lookup is not None else (lambda v: np.asarray(v, np.float64))
    mn, mx = (np.asarray(stored(m), np.float64) for m in data_bounds(grid, k))
    G, H, F, Nc = derivative_bounds(grid, k)
    if opts.tf is None:  # physical: kappa = max(v s, 0), so work in v s
        s = grid.scale
        mn, mx, G, H, F = mn * s, mx * s, G * abs(s), H * abs(s), F * abs(s)
        mn, mx = np.minimum(mn, mx), np.maximum(mn, mx)
    # a margin of a few float32 ulps of the interpolation (as for the empty flags)
    margin = 5e-7 * np.maximum(np.abs(mx), np.abs(mn))
    mn, mx = mn - margin, mx + margin
    x, left, right, cmax, linear_kappa = _tf_pieces(opts.tf, float(mx.max(initial=0.0)))
    cmax = max(cmax, float(behind))
    u = h if opts.tf is None else opts.opacity_unit(h)  # kappa = -ln(1 - alpha) / u: the TF's opacity unit
    K1, K2, dK1, J = _piece_bounds(x, left, right, cmax, mn, mx, u, linear_kappa)
    out = np.empty(mn.shape + (5,))
    out[..., 4] = _min_kappa(x, left, right, mn, mx, u, linear_kappa)
    if opts.order == "preintegrated" and opts.tf is not None:
        # the table's segments: the linear data's exact integral; what is left is the data's own curvature
        # (the module docstring, "Pre-integrated")
        out[..., 0] = K1 * (H / 12.0 + F / 8.0)
        out[..., 1] = 0.0
        out[..., 2] = 3.0 * Nc * J
        out[..., 3] = 3.0 * J
        return out
    out[..., 0] = (K2 * G ** 2 + K1 * H) / 24.0 + F * K1 / 8.0 + 3.0 * Nc * G * dK1 / 8.0
    out[..., 1] = 3.0 * G * dK1 / 8.0
    out[..., 2] = 1.5 * Nc * J
    out[..., 3] = 1.5 * J
    return out


def _kappa_factors(a, u):
    r""":math:`\lambda(\alpha) = -\ln(1-\alpha)/u` and its first two derivatives in alpha (capped at
    :data:`_ALPHA_CAP`), each increasing in alpha."""
    one_m = 1.0 - np.minimum(np.maximum(a, 0.0), _ALPHA_CAP)
    return -np.log(one_m) / u, 1.0 / (one_m * u), 1.0 / (one_m ** 2 * u)


def _goss_factors(a, u):
    r""":math:`q(\alpha) = \lambda(\alpha)/\alpha` (1/u at 0) and its first two derivatives: Goss's emission
    is :math:`g = P\,q(\alpha)`, P = c alpha the trilinear premultiplied colour. :math:`-\ln(1-\alpha)/\alpha
    = \sum_{k \ge 1} \alpha^{k-1}/k` has positive coefficients, so q, q', q'' are increasing in alpha; the series
    below alpha = 1/2 (80 terms: the rest under 1e-19), the closed forms above."""
    a = np.minimum(np.maximum(np.asarray(a, np.float64), 0.0), _ALPHA_CAP)
    k = np.arange(1, 81, dtype=np.float64)
    small = a <= 0.5
    x = np.where(small, a, 0.0)[..., None]
    q = np.sum(x ** (k - 1) / k, axis=-1)
    q1 = np.sum(np.where(k >= 2, (k - 1) * x ** np.maximum(k - 2, 0) / k, 0.0), axis=-1)
    q2 = np.sum(np.where(k >= 3, (k - 1) * (k - 2) * x ** np.maximum(k - 3, 0) / k, 0.0), axis=-1)
    b = np.where(small, 0.75, a)
    L = -np.log1p(-b)
    cq = L / b
    cq1 = 1.0 / (b * (1.0 - b)) - L / b ** 2
    cq2 = -(1.0 - 2.0 * b) / (b * b * (1.0 - b) ** 2) - 1.0 / ((1.0 - b) * b * b) + 2.0 * L / b ** 3
    return (np.where(small, q, cq) / u, np.where(small, q1, cq1) / u, np.where(small, q2, cq2) / u)


def classified_channels(rgba, resolution) -> np.ndarray:
    """(Z, Y, X, 4) float32: the pre-classified grid's stored channels (r, g, b, alpha; Goss: r, g, b times
    alpha), from a :class:`rcq.volume.lookup.ChannelLookup` (its padding cut off) or such an array."""
    from rcq.volume.lookup import PAD

    if isinstance(rgba, np.ndarray):
        return rgba.astype(np.float32)
    X, Y, Z = (int(n) for n in resolution)
    flat = np.asarray(rgba.array, np.float32).reshape(Z + 2 * PAD, Y + 2 * PAD, X + 2 * PAD, 4)
    return flat[PAD:PAD + Z, PAD:PAD + Y, PAD:PAD + X]


def pre_block_rates(grid: Grid, opts, rgba, k: int = BLOCK, behind: float = 0.0) -> np.ndarray:
    r""":func:`block_rates` for ``order="pre"``: the rates of the classified grid's own channels.

    **Pre-classified (classify, then resample).** A sample reads the classified grid's channels
    trilinearly: the opacity :math:`\alpha(t)` and the colour :math:`c(t)` (Goss: the premultiplied
    :math:`P = c\alpha`, and :math:`c = P/\alpha`), each a trilinear field along the ray, so the TF is
    not composed with anything: the functional of one colour channel is

    .. math::

        \Phi = g + c_{\max}\kappa, \quad \kappa = \lambda(\alpha) = -\ln(1-\alpha)/u, \quad
        g = c\,\lambda(\alpha) \ \text{(trilinear)}, \quad g = P\,q(\alpha),\ q = \lambda/\alpha
        \ \text{(Goss)},

    smooth in the channels (no TF node, no jump). With the channels' per-block bounds of the module
    docstring (:math:`G_X \ge |X'|`, :math:`H_X \ge |X''|` in a cell, :math:`F_X` of the second
    differences across faces, X the channel; their maxima :math:`X_{hi}` over the block's stencil) and
    :math:`\lambda, \lambda', \lambda'', q, q', q''` increasing in alpha (:func:`_kappa_factors`,
    :func:`_goss_factors`), taken at the block's largest opacity :math:`\alpha_{hi}`:

    * trilinear: :math:`|\Phi''| \le H_c\lambda + 2G_c\lambda' G_\alpha + (c_{hi} + c_{\max})(\lambda''
      G_\alpha^2 + \lambda' H_\alpha)` (:math:`\Phi'' = c''\lambda + 2c'\lambda'\alpha' + (c +
      c_{\max})(\lambda''\alpha'^2 + \lambda'\alpha'')`);
    * Goss: :math:`|\Phi''| \le H_P q + 2G_P q' G_\alpha + P_{hi}(q'' G_\alpha^2 + q' H_\alpha) +
      c_{\max}(\lambda'' G_\alpha^2 + \lambda' H_\alpha)`;
    * a cell face makes the derivative of each channel jump (its values are shared), so that of
      :math:`\Phi` by at most :math:`\sum_X |\partial\Phi/\partial X|\,\sigma_X`: per unit length
      :math:`(\lambda F_c + (c_{hi} + c_{\max})\lambda' F_\alpha)\,\ell^2/8` (Goss: :math:`(q F_P +
      (P_{hi} q' + c_{\max}\lambda') F_\alpha)\,\ell^2/8`);

    so :math:`a = L\,(|\Phi''|/24 + \text{faces}/8)`, and no term of order :math:`\ell` (b = 0).
    :math:`c_{\max}`: the largest stored colour (Goss: of P/alpha where alpha > 0, the largest colour a
    sample's weighted mean can give) or ``behind``; kappa_min is :math:`\lambda` of the block's least
    opacity. Shading is baked into the classified colours, so it is covered here (not in post).

    **Where it is conservative**, besides the module's: each channel is charged its block's largest
    derivative and curvature, independently of the others (the opacity's steepest point and the colour's
    need not coincide), and every factor is taken at the block's largest opacity; the cross term
    :math:`2G_c\lambda' G_\alpha` assumes the two slopes align. Where alpha nears 1 the factors
    :math:`1/(1-\alpha)^2` grow without bound and the step falls to the h/64 clamp (the target is then not
    guaranteed; a block behind an opaque one is weighted by its transmittance bound and costs little)."""
    h = grid.voxel_length
    u = opts.opacity_unit(h)
    ch = classified_channels(rgba, grid.resolution)
    goss = opts.interpolation == "goss"
    alpha = ch[..., 3]
    mins, maxs, der = [], [], []
    for c in range(4):
        arr = np.ascontiguousarray(ch[..., c])
        mn, mx = _block_extrema(arr, k, "clamp")
        mins.append(np.asarray(mn, np.float64))
        maxs.append(np.asarray(mx, np.float64))
        der.append(_slab_derivative_bounds(lambda lo, hi, arr=arr: arr[lo:hi], grid, k))
    if goss:
        with np.errstate(divide="ignore", invalid="ignore"):
            cols = np.where(alpha[..., None] > 0.0, np.float64(ch[..., :3]) / np.float64(alpha)[..., None], 0.0)
        top = float(cols.max(initial=0.0)) * (1.0 + 1e-6)
    else:
        top = float(np.max(ch[..., :3], initial=0.0))
    cmax = max(top, float(behind), 0.0)
    a_hi = maxs[3] + 5e-7 * np.abs(maxs[3])
    lam, lam1, lam2 = _kappa_factors(a_hi, u)
    Ga, Ha, Fa, _ = der[3]
    a_rate = np.zeros(a_hi.shape)
    for c in range(3):
        Gc, Hc, Fc, _ = der[c]
        c_hi = np.maximum(np.abs(mins[c]), np.abs(maxs[c]))
        if goss:
            q, q1, q2 = _goss_factors(a_hi, u)
            curv = Hc * q + 2.0 * Gc * q1 * Ga + c_hi * (q2 * Ga ** 2 + q1 * Ha) + cmax * (lam2 * Ga ** 2 + lam1 * Ha)
            faces = q * Fc + (c_hi * q1 + cmax * lam1) * Fa
        else:
            curv = Hc * lam + 2.0 * Gc * lam1 * Ga + (c_hi + cmax) * (lam2 * Ga ** 2 + lam1 * Ha)
            faces = lam * Fc + (c_hi + cmax) * lam1 * Fa
        a_rate = np.maximum(a_rate, curv / 24.0 + faces / 8.0)
    out = np.zeros(a_hi.shape + (5,))
    out[..., 0] = a_rate
    out[..., 4] = _kappa_factors(mins[3], u)[0]
    return out


def step_length(A, B, eps: float, l_min: float, l_max: float, xp=np):
    r"""The largest l with :math:`A l^2 + B l \le \varepsilon`, clamped to ``[l_min, l_max]``.

    :math:`2\varepsilon / (B + \sqrt{B^2 + 4 A \varepsilon})` (no cancellation); A = B = 0 gives +inf,
    clamped to ``l_max``. ``xp``: NumPy or Dr.Jit.
    """
    with np.errstate(divide="ignore"):  # A = B = 0: +inf, then l_max (no effect on Dr.Jit arrays)
        root = 2.0 * eps / (B + xp.sqrt(B * B + 4.0 * eps * A))
    return xp.minimum(xp.maximum(root, l_min), l_max)
