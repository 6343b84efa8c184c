"""Empty-space skipping over blocks of voxels.

The grid is cut into blocks of k^3 voxels (k = 8). A block is *empty* when no
point inside it can have a nonzero opacity: the trilinear interpolant at a
point of block b reads the voxels of b and one voxel beyond it on every
side, and lies between their minimum and maximum (widened by float32
rounding). Those extrema are computed exactly, axis by axis
(:func:`_block_extrema`), so the block is empty when

* post: the TF's largest opacity over that value range is 0;
* pre: the largest pre-classified opacity over those voxels is 0;
* physical: the largest extinction over those voxels is at most 0.

A sample inside an empty block contributes exactly nothing (optical depth 0,
so no colour and no change of T, also in fixed point), so not taking it
changes no bit of the image. Before the march, a walk over the blocks along
each ray (:func:`occupied_interval`, no samples) finds where its first
non-empty block begins, where its last one ends, and its longest run of
empty blocks in between; the march visits only the segments inside the
first and last and jumps once over the gap. Rays that meet no non-empty
block take no sample at all; :func:`visit_range` turns those times into the
range of segment indices the march visits. The block flags are rebuilt with the TF or the data; the data's per-block
bounds, which do not depend on the TF, are computed once per grid.

**The lead** (:meth:`Skipper.lead`, review151): the walk's first steps, up to the ray's first non-empty
block, only move its state; they are taken by jumps over boxes of empty blocks (each block's chessboard
distance to the nearest non-empty block, :func:`empty_distance`), each to a state the block walk itself
takes (:func:`_lead_walk` says why), so that the walk's results are the same bits. Only on grids with
deep empty space (:attr:`Skipper.LEAD_DEEP`): a small sphere in a 256^3 grid, the walk's steps from 36 to
6 a ray, the frame 0.8 of its time; on the throughput scene and the bundled scenes, whose leading empty runs
are short, it paid nothing and cost up to 5 % (BENCHMARKS.md, "review151").

**Every gap.** Three ways to jump more than the longest gap, all exact by
the same rule (a gap's whole segments, :func:`_gap_visits`), measured in
BENCHMARKS.md (issue 19):

* ``skip_gaps`` K (an option, 1 to 8): the walk keeps each ray's K
  longest gaps (:func:`_keep_longest`), the march jumps them by K compares
  per sample (:func:`jump_gaps`); K = 1 is the longest gap alone. The
  default, 0 (``auto``, review208), picks K per scene and camera from the
  block flags on the host (:func:`choose_gap_count`: the estimated time of
  each K, the gaps the camera's rays cross against the compares they
  cost), K = 1 where no K saves more than 5 %. Once per scene first (review214,
  :func:`settled_by_flags`): where the flags settle K = 1 for every camera, no estimate per camera.
* :attr:`Skipper.every_gap` (off): every gap, found lazily as Open VKL's
  interval iterators do: the march keeps the next gap in its loop state and,
  on reaching it, walks the blocks on to the one after
  (:func:`gap_walker`; a nested loop, per block, not per sample).
* :meth:`Skipper.jumper` (off, :attr:`Skipper.per_sample`): at every
  sample, a jump over the rest of the empty block the next segment begins in.

K = 4 takes the samples the lazy walk takes on every scene measured, in
less time (the nested walk runs for a whole SIMD packet whenever one of its
rays jumps); the per-sample jump takes slightly fewer samples on
block-aligned gaps (its probe a nudge into a segment also drops the segment
that begins within the nudge before an empty block) and more where a gap
spans several blocks (it stops at each block's face), and costs most. With
``error_target`` the same walk also sums each ray's error bound
(:mod:`rcq.march.adaptive`); its steps do not depend on the flags, so the
sums, and the step, are the same with skipping on or off.

Pre-integrated segments read the table at both ends, and the table's
bilinear lookup may give opacity between two values where the TF has none,
so a block is empty for ``preintegrated`` when its largest value lies below
the table's zero corner: the largest k with a zero opacity in every entry
(i, j <= k), less one entry for the interpolation (:func:`_zero_corner`).
Only the leading and trailing empty space is dropped there (a jump over a
gap would break the carried end value; ``skip_gaps``, the lazy walk and the
per-sample jump are off there too: handling a jump would take one more
lookup after it).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics import clamp
from rcq.optics.clamp import max_of, min_of
from rcq.volume.grid import Grid

BLOCK = 8


def _outside_ends(a: np.ndarray, axis: int, k: int, wrap: str = "clamp"):
    """The voxels just outside each block along ``axis``: bk - 1 and bk + k, where the first block's
    voxel -1 and the last block's voxel L are what the wrap mode reads there (clamp and mirror: 0 and
    L - 1; repeat: L - 1 and 0), by basic slicing (no fancy-indexed copy of the grid)."""
    L = a.shape[axis]
    B = -(-L // k)

    def sl(*args):
        return a[(slice(None),) * axis + (slice(*args),)]

    first, last = (sl(L - 1, L), sl(0, 1)) if wrap == "repeat" else (sl(0, 1), sl(L - 1, L))
    before = np.concatenate([first, sl(k - 1, (B - 1) * k, k)], axis=axis)
    after = np.concatenate([sl(k, (B - 1) * k + 1, k), last], axis=axis)
    return before, after


def _block_extrema(values: np.ndarray, k: int, wrap: str = "clamp"):
    """Per-block (min, max) of the values within each block plus one voxel around it.

    Block b along an axis of length L holds voxels [bk, bk + k); its samples
    lie at voxel coordinates x in [bk - 1/2, bk + k - 1/2), whose trilinear
    lookups read voxels floor(x) and floor(x) + 1, clamped: [bk - 1, bk + k].
    The box of those voxels is a product of intervals, so its extrema are
    taken axis by axis: the block's own extrema (``reduceat``, which also
    handles a ragged last block) and the two voxels beyond its ends. Each
    pass shrinks the array k times, and no copy of the full grid is made.

    ``wrap``: what the lookup reads beyond the border (the gridvolume's
    ``wrap_mode``). Under ``repeat`` voxel -1 is voxel L - 1 and voxel L is
    voxel 0; under ``mirror`` (index i -> 2L - 1 - i on odd periods) they
    are voxels 0 and L - 1, as under ``clamp``. A point beyond the box reads
    what a point inside reads (:class:`Skipper` maps it there), so these
    bounds cover every lookup of the wrapped grid.
    """
    return _block_bound(values, k, wrap, np.minimum), _block_bound(values, k, wrap, np.maximum)


def _block_bound(values: np.ndarray, k: int, wrap: str, op) -> np.ndarray:
    """One of :func:`_block_extrema`'s two: ``op`` np.minimum (the blocks' minima) or np.maximum.

    One row of blocks along z at a time: its planes and the two beyond its ends (wrapped as
    :func:`_outside_ends` wraps them) reduced to one (Y, X) plane, then y and x on that plane. The box is
    a product of intervals, so the order of the axes does not change the extrema. (Reducing x first over
    the whole grid made strided passes and grid-sized temporaries: 0.76-1.5 s for both bounds of a 256^3
    grid on a loaded 2-core machine, now 0.10 s; at 512^3 the first frame's block bounds took most of its
    9.4 s of plans.)"""
    Z = values.shape[0]
    B = -(-Z // k)
    rows = []
    for b in range(B):
        z0, z1 = b * k, min(b * k + k, Z)
        before = b * k - 1 if b > 0 else (Z - 1 if wrap == "repeat" else 0)
        after = (b + 1) * k if b < B - 1 else (0 if wrap == "repeat" else Z - 1)
        plane = op.reduce(values[z0:z1], axis=0)
        op(plane, values[before], out=plane)
        op(plane, values[after], out=plane)
        out = plane[None]
        for axis in (2, 1):
            lo, hi = _outside_ends(out, axis, k, wrap)
            out = op(_block_reduce(out, axis, k, op), op(lo, hi))
        rows.append(out)
    return np.concatenate(rows, axis=0)


def _block_reduce(a: np.ndarray, axis: int, k: int, op) -> np.ndarray:
    """``op`` (np.minimum or np.maximum) over each block of ``k`` along ``axis`` (a ragged last block
    too): what ``op.reduceat`` at 0, k, 2k, ... gives, the same values, by k strided passes (voxel i of
    every block at once) instead of one small reduction per block (4x faster at 128^3, where reduceat's
    per-segment loop along the last axis took most of a data fit's per-iteration rebuild)."""
    def sl(start):
        return (slice(None),) * axis + (slice(start, None, k),)

    out = np.array(a[sl(0)])  # voxel 0 of every block: B entries along the axis
    for i in range(1, min(k, a.shape[axis])):
        part = a[sl(i)]  # B entries, or B - 1 where the ragged last block has no voxel i
        n = part.shape[axis]
        head = out[(slice(None),) * axis + (slice(0, n),)]
        op(head, part, out=head)
    return out


#: :func:`data_bounds` and :func:`data_max` reduce the grid's blocks on the device (:func:`_device_block_bound`:
#: three gather kernels, the same values) where the grid knows its device array (:attr:`Grid.device_values`); a
#: density fit's grid is new at every step, and the host's NumPy passes took 0.08 s of each step on the MNI scan
#: (review211). False: NumPy's passes on the host (the code before)
DEVICE_BOUNDS = True


def _device_block_bound(values, shape: tuple, k: int, wrap: str, op) -> np.ndarray:
    """:func:`_block_bound` on the device: ``values`` the flat float32 array of a (Z, Y, X) grid, ``op``
    np.minimum or np.maximum; the (BZ, BY, BX) float32 bounds read back (:func:`_device_block_bounds` of one op)."""
    return _device_block_bounds(values, shape, k, wrap, (op,))[0]


def _device_block_bounds(values, shape: tuple, k: int, wrap: str, ops) -> tuple:
    """:func:`_device_block_bound` of each op of ``ops`` from the same gathers (min and max: one pass over the grid,
    not one each), read back at the end. One kernel per axis (x, then y, then z):
    each output entry the ``op`` of the ``k + 2`` voxels of its block's stencil along that axis, gathered: the
    block's own (an index past the grid's end, in a ragged last block, clamped to its last voxel, which the block
    holds) and the two beyond its ends as :func:`_block_bound` takes them (clamped; wrapped under ``repeat``).
    Min and max are exact and the stencil a product of intervals, so the values are NumPy's (a -0.0 and 0.0 may
    swap: equal as numbers)."""
    dops = [dr.minimum if op is np.minimum else dr.maximum for op in ops]
    dims = [int(n) for n in shape]  # (Z, Y, X)
    arrs = [values] * len(ops)
    for axis in (2, 1, 0):
        L = dims[axis]
        B = -(-L // k)
        out_dims = list(dims)
        out_dims[axis] = B
        n_out = out_dims[0] * out_dims[1] * out_dims[2]
        i = dr.arange(mi.UInt32, n_out)
        inner = 1
        for a in range(axis + 1, 3):
            inner *= out_dims[a]
        b = (i // inner) % B
        rest = i - b * inner  # the out index with its axis coordinate 0 (the same in the input but for the stride)
        outer = i // (inner * B)
        base = outer * (inner * L) + (rest - outer * (inner * B))
        accs = [None] * len(ops)
        for j in range(-1, k + 1):
            if j == -1:
                idx = dr.select(b > 0, b * k - 1, mi.UInt32(L - 1 if wrap == "repeat" else 0))
            elif j == k:
                idx = dr.select(b < B - 1, (b + 1) * k, mi.UInt32(0 if wrap == "repeat" else L - 1))
            else:
                idx = dr.minimum(b * k + j, L - 1)
            for m, (arr, dop) in enumerate(zip(arrs, dops, strict=True)):
                # (the first axis's ops read the same array: Dr.Jit merges their gathers)
                v = dr.gather(mi.Float, arr, base + idx * inner)
                accs[m] = v if accs[m] is None else dop(accs[m], v)
        dr.eval(*accs)
        arrs, dims = accs, out_dims
    return tuple(np.array(a, dtype=np.float32).reshape(tuple(dims)) for a in arrs)


def _device_ok(grid: Grid) -> bool:
    dev = getattr(grid, "device_values", None)
    return (DEVICE_BOUNDS and dev is not None and grid.data.dtype == np.float32 and grid.data.ndim == 3
            and dr.width(dev) == grid.data.size)


def data_bounds(grid: Grid, k: int = BLOCK):
    """The data's per-block (min, max), computed once per grid (they do not depend on the TF); on the device
    where it can (:data:`DEVICE_BOUNDS`)."""
    key = (k, grid.wrap)
    if key not in grid.block_bounds:
        if _device_ok(grid):
            grid.block_bounds[key] = _device_block_bounds(grid.device_values, grid.data.shape, k, grid.wrap,
                                                          (np.minimum, np.maximum))
        else:
            grid.block_bounds[key] = _block_extrema(grid.data, k, grid.wrap)
    return grid.block_bounds[key]


def data_max(grid: Grid, k: int = BLOCK):
    """The data's per-block max alone (:func:`data_bounds`' second), computed once per grid: all that physical
    mode's and pre-integration's flags read, at half the cost of both (a data fit's grid is new every
    iteration, its bounds computed afresh for the new data)."""
    both = grid.block_bounds.get((k, grid.wrap))
    if both is not None:
        return both[1]
    key = (k, grid.wrap, "max")
    if key not in grid.block_bounds:
        grid.block_bounds[key] = (_device_block_bound(grid.device_values, grid.data.shape, k, grid.wrap, np.maximum)
                                  if _device_ok(grid) else _block_bound(grid.data, k, grid.wrap, np.maximum))
    return grid.block_bounds[key]


def _zero_corner(table) -> float:
    """The value below which every pre-integrated segment has zero opacity (-inf if none).

    Entry (i, j) holds the segment from value lo + i step to lo + j step. A
    lookup with both values <= lo + (k - 1) step reads entries i, j <= k
    (bilinear: the cell and its upper neighbour); if all of those are 0, so
    is the result. A thousandth of a step is kept for the coordinate's
    float32 rounding.
    """
    tensor = table.texture.tensor()
    n = tensor.shape[0]
    alpha = np.array(dr.gather(mi.Float, tensor.array, dr.arange(mi.UInt32, n * n) * 4 + 3)).reshape(n, n)
    corner = np.maximum.accumulate(np.maximum.accumulate(alpha, axis=0), axis=1).diagonal()
    k = int(np.count_nonzero(corner == 0.0)) - 1  # corner is non-decreasing
    if k < 1:
        return -np.inf
    step = (table.hi - table.lo) / (n - 1)
    return table.lo + (k - 1 - 1e-3) * step


def zero_blocks_kept(opts) -> bool:
    """Whether a gradient plan of ``opts`` (physical mode) marches the blocks whose data are all 0 (review289):
    the data's gradient asked, its derivative from above at 0 (:data:`rcq.optics.clamp.DENSITY_SLOPE_AT_ZERO`;
    :func:`empty_blocks`, "Gradients")."""
    return bool(clamp.DENSITY_SLOPE_AT_ZERO and getattr(opts, "tf", None) is None
                and any(k.startswith("sigma_t.data") for k in (getattr(opts, "gradient_of", None) or ())))


def empty_blocks(grid: Grid, opts, k: int = BLOCK, *, classified=None, table=None) -> np.ndarray:
    r"""(BZ, BY, BX) bool: blocks where every sample has zero opacity.

    ``classified``: the pre-classified RGBA lookup (``order="pre"``);
    ``table``: the pre-integration table (``order="preintegrated"``).
    ``opts.gradient_of`` (the plan of a gradient,
    :meth:`rcq.renderer.VolumeRenderer.gradient_plan`): the parameters asked.

    **Gradients.** Skipping a block is exact for a gradient when every sample
    in it contributes nothing to it either. The replay back-propagates, per
    sample, :math:`w_\tau\,\tau_i + w_c\cdot c_i` with
    :math:`w_c = \delta C\,T_i a_i` (:mod:`rcq.march.adjoint`). In a block
    that is empty by the rules above :math:`\tau_i = 0` and
    :math:`a_i = 0` exactly, so the colour's term is 0 for every parameter
    (TF colours, Phong coefficients, the data through the shading normal, the
    single-scattering source); what is left is
    :math:`w_\tau\,\partial\tau_i/\partial\theta`, per kind:

    * TF mode (post, pre, Goss; the TF's colours and opacities, the data):
      the opacity is :math:`\alpha = \mathrm{clip}(\alpha_k + t(\alpha_{k+1}
      - \alpha_k), 0, 1)` (:meth:`rcq.optics.transfer.LinearTF.eval_arrays`;
      :meth:`~rcq.optics.transfer.LinearTF.eval`, the data's gradient alone,
      clips its segment's line alike; pre: the same at the voxels, then
      interpolated). Mathematically, where
      that is 0 its derivative in the control-point opacities is one-sided:
      :math:`h_j(v)` (the hat of point j, nonzero on
      :math:`(x_{j-1}, x_{j+1})`) from above, 0 from below; and in the data at
      a point where the opacity rises, the slope of the rising side. The
      gradient rcq computes, with or without skipping, takes the clamped side:
      the clip's derivative at its bound is 0 (Dr.Jit's ``maximum`` passes a
      tie's gradient to its second argument, the bound: pinned by
      ``tests/test_gradients_skip.py``). So wherever the computed opacity is 0,
      :math:`\partial\alpha/\partial\theta = 0` for the opacities, the data
      (:math:`\partial\alpha/\partial t` is multiplied by the same 0) and
      trivially the colours: the forward rule is exact for every TF
      parameter, and kept as it is. (Were the derivative from above wanted,
      no block could be skipped for the opacities, since the hats cover every
      value, and for the data only blocks whose range keeps clear of the
      closed support of the opacity.) Pre-integrated (the data only; the
      table's TF gradients are refused): the table is 0 on every entry the
      bilinear lookup reads below the zero corner, so is its derivative.
    * Physical mode (the data, the medium's ``scale``):
      :math:`\tau = \max(v, 0)\,s\,\ell`, so :math:`\partial\tau/\partial s = \max(v, 0)\,\ell` (0 on both sides
      where :math:`v \le 0`) and, for the data, the derivative is one-sided at :math:`v = 0`: 0 from below,
      :math:`s\,\ell` from above. A datum at 0 raised by :math:`h > 0` raises every sample of its cells (all of
      whose corners are :math:`\ge 0`) by :math:`W_c h`, linearly: the image's derivative in a voxel of datum 0
      from above is :math:`\sum_i w_\tau(i)\,s\,\ell\,W_{ic}`, over every sample in the voxel's eight cells,
      nonzero wherever a ray passes (prbvolpath's :math:`\sigma_t = s\,v` has it everywhere: review281 measured
      4.3 % of the CT's gradient over its zero voxels, 27 standard errors, missing before). Since review289 rcq
      takes that side (:data:`rcq.optics.clamp.DENSITY_SLOPE_AT_ZERO`: :math:`\partial\tau/\partial v
      = s\,\ell\,[v \ge 0]`, in :meth:`rcq.march.adjoint.Replay.by_cells`' weights, the shadow shares and AD's
      :func:`rcq.optics.clamp.density`), so that a fit clipping its data at 0 can leave 0 again. Which blocks a
      data gradient may then skip: a block's samples interpolate its voxels and the one beyond on every side
      (:func:`data_max`' support); where all of those are :math:`< 0` every sample is :math:`v < 0` (a convex
      combination of negative numbers is negative in float32 too: the rounded sum of non-positive terms with one
      negative is negative), and :math:`[v \ge 0] = 0` with both sides' derivatives 0: skipped exactly. A block
      whose largest datum is 0 holds samples of :math:`v = 0` whose corners take :math:`s\,\ell\,W_c` each: it must
      be marched and replayed (``empty &= max < 0``), every cell of it, not only those beside nonzero data (a
      cell of eight zeros has the derivative :math:`s\,\ell\,W_c` at every sample: the voxels deep in an
      all-zero region, seen by the rays through it, get theirs too). No cheaper exact rule: the gradient in
      every such voxel is nonzero for every ray through it. A gradient of the scale alone (no data) keeps
      skipping the blocks of data all :math:`\le 0` (:func:`zero_blocks_kept`), and the forward render keeps the
      image's rule; neither changes any bit. With the switch off, the clamped side: :math:`[v > 0]` and the
      blocks of data :math:`\le 0` skipped (the code before).
    * TF modes, the data from above: :math:`\alpha(v)` is 0 on the block's value range; its derivative from above
      at the largest value :math:`v_{max}` is the right derivative of the TF's opacity there, 0 where the TF is
      flat zero on some :math:`[v_{max}, v_{max} + \epsilon)` (so skipping stays exact: the widened range of
      :func:`empty_blocks` ends below the next rise), nonzero only where a rising segment begins exactly at
      :math:`v_{max}` (a control point of opacity 0 on the block's largest value; the margin keeps a block
      within 5e-7 relative of it, test_gradients_skip's 0.29999 block). There rcq keeps the clamped side
      (``clip``'s bound, above): kept as it was, since a TF point on the data's largest value of a block is an
      edge that the fit of the TF's opacities (the hats, above) does not reach either.
    """
    # Rounding to the stored format (float16, uint8) is monotone: a block's
    # stored extrema are the stored values of its extrema.
    stored = grid.lookup.stored if grid.lookup is not None else (lambda v: np.asarray(v, np.float64))
    if opts.tf is None:
        # every voxel positive (a density fit clamped above 0, a scan's sigma_t): no block can be empty, and
        # the per-block maxima, computed afresh for each iteration's new data, are not needed (rounding to the
        # stored format is monotone: each block's stored max is at least the stored global min)
        if grid.scale > 0.0 and float(stored(np.min(grid.data, keepdims=True)).ravel()[0]) > 0.0:
            return np.zeros(tuple(-(-n // k) for n in grid.data.shape), bool)
        mx = data_max(grid, k)
        empty = stored(mx) * grid.scale <= 0.0
        asked = getattr(opts, "gradient_of", None)
        if asked:
            # a gradient of the data or the scale: tau = max(v, 0) s l, d tau/d s = max(v, 0) l, so a block
            # whose data are all <= 0 (whatever s); the data's from above (review289): all < 0. See "Gradients"
            empty &= (stored(mx) < 0.0) if zero_blocks_kept(opts) else (stored(mx) <= 0.0)
        return empty
    if opts.order == "preintegrated":
        mx = data_max(grid, k)
        return stored(mx) <= _zero_corner(table)
    if opts.order == "pre":
        _, mx = _block_extrema(classified.channel_host(3), k, grid.wrap)
        return mx <= 0.0
    mn, mx = (stored(m) for m in data_bounds(grid, k))
    # float32 interpolation of values in [mn, mx] stays within a few ulps of
    # that range; a block of equal values (zeros, typically) interpolates exactly.
    margin = 5e-7 * np.maximum(np.abs(mx), np.abs(mn))
    return opts.tf.max_alpha_over(mn - margin, mx + margin) <= 0.0


class Skipper:
    """Block flags, and the block lookup and block exit along rays (for the walk).

    :meth:`for_ray` does the per-ray work once, before the walk's loop; each
    step then costs a block index, one gather and three fused plane
    distances.

    ``wrap`` (the gridvolume's ``wrap_mode``): beyond the box, a point lies
    in the block its wrapped coordinate lies in (``repeat``: u - floor(u);
    ``mirror``: u modulo 2, reflected to 2 - u on the second half, where the
    trilinear lookup reads the same corners with the same weights), and the
    ray leaves that block's image in the period it is in. ``clamp`` keeps
    the border block (its bounds cover the clamped reads).
    """

    def __init__(self, empty: np.ndarray, resolution, k: int = BLOCK, wrap: str = "clamp",
                 rates: np.ndarray | None = None):
        self.k, self.wrap = k, wrap
        self.nb = empty.shape[::-1]  # (BX, BY, BZ)
        self.res = resolution  # (X, Y, Z)
        self.flags = mi.Float(empty.astype(np.float32).ravel())
        self.fraction = float(empty.mean())
        self.empty = empty  # (BZ, BY, BX) bool, host side: skip_gaps "auto" reads it (gap_count)
        self._auto_gaps = {}  # camera position (or None) -> skip_gaps auto's K (gap_count)
        self._settled = {}  # f -> settled_by_flags (review214; settled)
        #: whether the march skips by the flags (False: the walk only sums ``rates``)
        self.skips = self.fraction > 0.0
        #: per block (a_L, a_1, b_L, b_1) of :func:`rcq.march.adaptive.block_rates`, or None
        self.rates = None if rates is None else mi.Float(np.asarray(rates, np.float32).ravel())
        #: per block, the chessboard distance in blocks to the nearest non-empty block (0 there; every block
        #: within distance - 1 of it is empty), for :meth:`lead`; None without a lead (:attr:`LEAD`)
        self.distance = None
        if self.LEAD and wrap == "clamp" and self.skips and rates is None:  # (the rated walk sums every block)
            distance = empty_distance(empty)
            if np.mean(distance >= 3.0) >= self.LEAD_DEEP:
                self.distance = mi.Float(distance.ravel())
        self._cells = {}  # MACRO -> macro_cells' device array (the cells property)

    #: whether the walk of :func:`occupied_interval` first crosses a ray's leading empty blocks by boxes of
    #: empty blocks (:meth:`lead`; BENCHMARKS.md, "review151")
    LEAD = True

    #: the lead only where at least this share of the blocks lie 3 or more blocks from a non-empty one (boxes
    #: 5 blocks wide): measured, the lead made a small sphere's frame (0.93 of the blocks) 0.8 of its time and
    #: cost up to 5 % on the throughput scene (0.35) and the bundled scenes (0 to 0.45), whose leading empty
    #: runs are a few blocks long (BENCHMARKS.md, "review151")
    LEAD_DEEP = 0.5

    #: also jump, at every sample, over the rest of an empty block that the next segment starts in
    #: (:meth:`jumper`); False: only the walk's leading, trailing and longest empty runs. Off: on
    #: the scaling spheres, the demo, the MNI scan and 40 sparse balls it saved 1 to 9 % of the
    #: samples and cost 3 to 25 % more time (its block lookup at every sample; BENCHMARKS.md).
    per_sample = False

    def gap_count(self, option: int, camera=None, f: float = 2.0) -> int:
        """The K of ``skip_gaps``: the option's value, or where it is 0 (``auto``) this scene's
        :func:`choose_gap_count` for the camera at ``camera`` (its position in the unit-cube frame, or None:
        the view-less estimate) and f samples a voxel, computed on the host (no kernel) and kept for the last
        few."""
        if option != 0:
            return option
        if not AUTO_GAPS:
            return 1
        if AUTO_SETTLE and self.settled(f, compute=False):
            return 1
        if camera is not None and all(0.0 <= c <= 1.0 for c in camera):
            camera = None  # a camera inside the box: its rays fan out every way, the lines of no view
        origin = None if camera is None else tuple(round(float(c), 4) for c in camera)
        key = (origin, float(f))
        if key not in self._auto_gaps:
            if AUTO_SETTLE and self._auto_gaps and self.settled(f):
                return 1  # a second view: the camera moves, ask the flags once whether any view can matter
            near = self._near(origin, float(f)) if AUTO_REUSE_ANGLE > 0.0 else None
            if len(self._auto_gaps) >= 8:
                self._auto_gaps.pop(next(iter(self._auto_gaps)))
            self._auto_gaps[key] = near if near is not None else choose_gap_count(self.empty, f, origin=origin,
                                                                                 k=self.k)
        return self._auto_gaps[key]

    def settled(self, f: float = 2.0, compute: bool = True) -> bool:
        """Whether ``skip_gaps`` auto is K = 1 for every camera of this scene, from the flags alone (review214):
        :func:`settled_by_flags`, once per flags and f (it does not depend on the camera). ``compute`` False: only
        if already known (else False). :meth:`gap_count` asks it at a second camera position only: the test costs
        10 to 35 ms on the bundled scenes, 10 to 35 estimates, which a fixed camera (a TF being edited: new flags
        at every edit) would pay at every edit for nothing."""
        f = float(f)
        if f not in self._settled:
            if not compute:
                return False
            self._settled[f] = settled_by_flags(self.empty, f, k=self.k)
        return self._settled[f]

    def _near(self, origin, f: float):
        """A K already estimated for a camera seen from the cube's centre within :data:`AUTO_REUSE_ANGLE` of
        ``origin``'s direction and at a distance within 10 % of its own (None: none, or no camera)."""
        if origin is None:
            return None
        v = np.asarray(origin, np.float64) - 0.5
        dv = float(np.linalg.norm(v))
        cos = np.cos(np.radians(AUTO_REUSE_ANGLE))
        for (o, g), K in reversed(self._auto_gaps.items()):
            if o is None or g != f:
                continue
            w = np.asarray(o, np.float64) - 0.5
            dw = float(np.linalg.norm(w))
            if abs(dw - dv) <= 0.1 * dv and float(v @ w) >= cos * dv * dw:
                return K
        return None

    #: jump every empty gap inside the occupied span, each found by a walk over the blocks as the
    #: march reaches it (:func:`gap_walker`), instead of the walk's longest gap alone. Off: it took
    #: 0.3 to 18 % fewer samples and 1.04 to 1.23 times the time on the scaling spheres, sparse
    #: balls, the demo and the MNI scan; ``skip_gaps=4`` takes the same samples for less
    #: (BENCHMARKS.md, "Every empty gap, lazily").
    every_gap = False

    def jumper(self, a, b, t0, t1, inv_dt, offset, n, *, reverse: bool):
        """A callable ``jump(i) -> i``: the visit counter past the segments that lie wholly in the
        empty block where segment i begins (in the march's direction), or ``i`` itself.

        The block is found a nudge (a quarter of the shortest voxel crossing, as in
        :func:`occupied_interval`) into the segment, and left at its exit plane ``t_x``
        (front to back; back to front, the ray ``a - t b`` is walked): segments up to ``t_x``
        hold no opacity (the block's bounds cover its stencil half a voxel beyond it, so also
        the nudge's sliver), so the march need not take them. Times become segment units as in
        :func:`visit_range`, with its margin towards visiting more.
        """
        res = self.res
        crossings = dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2])
        nudge = 0.25 * dr.rcp(crossings)
        step = self.for_ray(a, -b if reverse else b)
        dt = dr.rcp(inv_dt)

        def x_of(t):
            x = (t - t0 + offset) * inv_dt
            return x, dr.fma(dr.abs(x), 1e-6, 0.01)

        def jump(i):
            j = (n - 1.0 - i) if reverse else i
            # where segment j begins in the march's direction: its start front to back, its end back to front
            edge = dr.select(j > 0.0, dr.fma(j, dt, t0) - offset, t0) if not reverse else dr.select(
                j + 1.0 >= n, t1, dr.fma(j + 1.0, dt, t0) - offset)
            probe = dr.minimum(edge + nudge, t1) if not reverse else dr.maximum(edge - nudge, t0)
            empty, t_x, _ = step(a + b * probe)
            x, m = x_of(-t_x if reverse else t_x)
            if reverse:
                to = n - dr.ceil(x + m)  # segments from ceil(x + m) up start after t_x
            else:
                to = dr.floor(x - m)  # segments below it end before t_x
            return dr.select(empty & (to > i), to, i)

        return jump

    def lead(self, a, b, t0, t1, nudge, active):
        """Where the walk of :func:`occupied_interval` may begin instead of t0: a state that walk
        takes from t0 after only empty probes, reached by jumps over boxes of empty blocks
        (:func:`_lead_walk`); t0 without a lead (:attr:`LEAD`)."""
        if self.distance is None:
            return mi.Float(t0)
        return _lead_walk(self, a, b, t0, t1, nudge, active)

    @property
    def cells(self):
        """Per block, its flag with its macro cell's (:func:`macro_cells`: 1 empty, 0 not, 2 empty and -1 not empty in
        a cell of :data:`MACRO`^3 blocks all alike), made at the first walk that asks; None where the walk takes
        every block (:data:`MACRO_WALK` off, a wrapped grid, nothing to skip, or the error target's rated walk)."""
        if not (MACRO_WALK and self.wrap == "clamp" and self.skips and self.rates is None):
            return None
        if MACRO not in self._cells:
            self._cells[MACRO] = mi.Float(macro_cells(self.empty, MACRO).ravel())
        return self._cells[MACRO]

    def for_ray(self, a, b, macro: bool = False):
        """A callable ``step(p) -> (empty, t, index)`` for the rays ``a + t b`` (unit-cube frame).

        ``empty``: whether the block holding p is empty; ``t``: where the ray
        leaves it. ``macro`` (with :attr:`cells`): ``step(p) -> (empty, t, index, blk, alike)``, also the block's
        coordinates (floats) and whether its macro cell's blocks are all alike (:data:`MACRO_WALK`), from the same
        arithmetic and one gather of :attr:`cells` in place of the flags'.
        """
        k, nb, res = self.k, self.nb, self.res
        flags = self.cells if macro else self.flags
        per_axis = []
        for i in range(3):
            flat = b[i] == 0.0
            inv = dr.select(flat, 0.0, dr.rcp(dr.select(flat, 1.0, b[i])))
            # The plane the ray leaves by: the block's upper face when it
            # moves towards +x_i, else the lower one.
            side = dr.select(b[i] > 0.0, 1.0, 0.0)
            per_axis.append((flat, inv, side, k / res[i], res[i] / k, float(nb[i] - 1)))

        if self.wrap != "clamp":
            return self._wrapped_step(a, per_axis)

        def step(p):
            # select, not clip: a NaN point (masked lanes) must give a valid index too. The minima are
            # rcq.optics.clamp's selects, dr.minimum's bits here: the block coordinate is +0 or positive, the
            # planes finite, and where two exit times are zeros of opposite signs (a ray starting on two
            # planes) the walk's maximum with t + nudge > 0 takes neither.
            blk = [dr.floor(p[i] * ax[4]) for i, ax in enumerate(per_axis)]
            blk = [min_of(dr.select(v > 0.0, v, 0.0), ax[5]) for v, ax in zip(blk, per_axis, strict=True)]
            bx, by, bz = (mi.UInt32(v) for v in blk)
            index = (bz * nb[1] + by) * nb[0] + bx
            flag = dr.gather(mi.Float, flags, index)
            empty = flag > 0.5
            t = None
            for i, (flat, inv, side, size, _, _) in enumerate(per_axis):
                plane = min_of((blk[i] + side) * size, 1.0)
                t_i = dr.select(flat, dr.inf, (plane - a[i]) * inv)
                t = t_i if t is None else min_of(t, t_i)
            if macro:
                return empty, t, index, blk, (flag > 1.5) | (flag < -0.5)
            return empty, t, index

        return step

    def _wrapped_step(self, a, per_axis):
        """``step`` for ``repeat`` and ``mirror`` (see the class docstring)."""
        nb, flags, mirror = self.nb, self.flags, self.wrap == "mirror"

        def step(p):
            blk, t = [], None
            for i, (flat, inv, side, size, per_block, last) in enumerate(per_axis):
                period = 2.0 if mirror else 1.0
                base = period * dr.floor(p[i] * (1.0 / period))
                q = p[i] - base
                reflected = (q > 1.0) if mirror else mi.Bool(False)
                u = dr.select(reflected, 2.0 - q, q)
                v = dr.floor(u * per_block)
                v = dr.minimum(dr.select(v > 0.0, v, 0.0), last)  # also a NaN point (masked lanes)
                blk.append(v)
                lo, hi = v * size, dr.minimum((v + 1.0) * size, 1.0)
                # the block's faces where the ray is: this period's image of [lo, hi]
                face_lo = dr.select(reflected, base + 2.0 - hi, base + lo)
                face_hi = dr.select(reflected, base + 2.0 - lo, base + hi)
                plane = dr.select(side > 0.0, face_hi, face_lo)
                t_i = dr.select(flat, dr.inf, (plane - a[i]) * inv)
                t = t_i if t is None else dr.minimum(t, t_i)
            bx, by, bz = (mi.UInt32(v) for v in blk)
            index = (bz * nb[1] + by) * nb[0] + bx
            empty = dr.gather(mi.Float, flags, index) > 0.5
            return empty, t, index

        return step


#: ``skip_gaps`` 0 (auto) picks K per scene (:func:`choose_gap_count`); False: auto takes 1, the longest gap alone
#: (the default before review208)
AUTO_GAPS = True

#: (review214) ``skip_gaps`` auto first asks once per scene whether the flags alone settle K = 1 for every camera
#: (:func:`settled_by_flags`), and then takes no estimate per camera; False: an estimate per camera position (review208)
AUTO_SETTLE = True

#: (review214) ``skip_gaps`` auto keeps a K estimated for a camera for a later one whose direction from the cube's
#: centre is within this angle, in degrees, and its distance within 10 % (:meth:`Skipper._near`); 0: an estimate at
#: every new position (review208). Why 4.5: the estimate's 24 x 24 lines cross the plane through the centre 2 x 0.866
#: / 24 = 0.072 of the box apart; turning the view by 4.5 degrees (0.079 rad) about the centre moves a line by at most
#: 0.079 x 0.866 = 0.068 where it leaves the cube, less than that spacing: the new camera's lines lie among the old
#: ones, and the two estimates differ as two samplings of the same view do.
AUTO_REUSE_ANGLE = 4.5

#: (review214) the directions :func:`settled_by_flags` tries, each alone: :data:`_GAIN_DIRECTIONS` and the twelve face
#: diagonals (six lines up to sign)
_SETTLE_DIRECTIONS = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1),
                      (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1))


def settled_by_flags(empty: np.ndarray, f: float = 2.0, k_max: int = 8, k: int = BLOCK) -> bool:
    """Whether the block flags alone settle ``skip_gaps`` auto at K = 1 for every camera (review214): True where
    no line of parallel rays along any of :data:`_SETTLE_DIRECTIONS`, 24 x 24 of them each, crosses two interior
    gaps (so K > 1 saves nothing along them: :func:`_gap_probes`' saved[K] equals saved[1]), or where, direction
    by direction, :func:`choose_gap_count`'s model saves at most half of :data:`GAP_MARGIN` with any K. A camera's
    rays through the box lie within atan(0.87 / distance) of its view; a scene that saves less than half the
    margin along each of 13 directions spread over the sphere, at most 35 degrees from any view, is taken to
    save less than the margin along the camera's. An estimate like the camera's own, not a proof: a scene whose
    gaps lie along one direction between these shows fewer (the view-less estimate's caveat). Costs about
    13 view-less estimates, once per flags (a few to some tens of ms)."""
    if not np.any(~empty) or not np.any(empty):
        return True
    for d in _SETTLE_DIRECTIONS:
        saved, spans, inside = _gap_probes(empty, k_max, directions=(d,))
        if spans == 0.0 or saved[k_max] == saved[1]:
            continue
        ratio = _times(saved, spans, inside, f, k_max, k)
        if min(ratio) < 1.0 - 0.5 * GAP_MARGIN:
            return False
    return True


#: what each gap slot beyond the first costs (:func:`choose_gap_count`'s model), as a share of a sample's time: its
#: compare and select per sample (:func:`jump_gaps`), from the scaling spheres, whose rays have almost no interior
#: gap (0.5 to 0.8 % of the samples): K = 8 took 1.04 to 1.28 of K = 1's time (median; four runs on a loaded machine)
#: on the sample-bound ones (BENCHMARKS.md, "review208")
GAP_SLOT_COST = 0.017

#: the same for a step of the block walk (:func:`_keep_longest`'s insertion): K = 8 took about 1.06 of K = 1's time
#: (0.96 to 1.21 by run: noise) on the walk-bound sphere (empty fraction 1.00, 0.7 M samples, some 10 M walk steps)
GAP_SLOT_WALK_COST = 0.008

#: a step of the block walk against a sample, in time: the sphere of empty fraction 1.00 took about 8.6 ms besides
#: its samples' 2.7 ms (4.1 ns a sample from the 0.97 sphere's 3.4 M samples in 22 ms), for about 0.4 x 262 k rays
#: crossing some 45 blocks each (BENCHMARKS.md, "review208"; a rough figure, and a larger one only makes the choice
#: more cautious: it dilutes the samples' share of the time)
WALK_STEP_COST = 0.4

#: skip_gaps auto leaves K = 1 only for an estimated time at most this share of K = 1's: the margin covers the
#: estimate's own error (its lines are not the camera's rays) and the noise of the measured costs
GAP_MARGIN = 0.05

#: the directions of :func:`gap_gains`' lines (unit-cube frame): the three axes and the four body diagonals
_GAIN_DIRECTIONS = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1))


def _lines(origin, lines: int, half: float, directions=_GAIN_DIRECTIONS):
    """:func:`gap_gains`' lines: ``(origins (L, 3), unit directions (L, 3), t0 (L,))``, each line probed from t0 over
    a length 2 ``half`` (the cube's diagonal): a fan from the camera at ``origin`` through a ``lines`` x ``lines``
    grid on the plane through the cube's centre across the view, or without a camera, parallel lines along each of
    :data:`_GAIN_DIRECTIONS` through such a grid."""
    us = (np.arange(lines) + 0.5) / lines * 2.0 * half - half
    centre = np.full(3, 0.5)
    views = [centre - np.asarray(origin, np.float64)] if origin is not None else directions
    out = []
    for d in views:
        d = np.asarray(d, np.float64) / np.linalg.norm(d)
        e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        target = (centre + us[:, None, None] * e1 + us[None, :, None] * e2).reshape(-1, 3)
        if origin is None:
            out.append((target - half * d, np.broadcast_to(d, target.shape), np.zeros(len(target))))
        else:
            o = np.broadcast_to(np.asarray(origin, np.float64), target.shape)
            ray = target - o
            dist = np.linalg.norm(ray, axis=1)
            out.append((o, ray / dist[:, None], dist - half))
    return [np.concatenate(parts) for parts in zip(*out, strict=True)]


def gap_gains(empty: np.ndarray, k_max: int = 8, lines: int = 24, origin=None) -> np.ndarray:
    """``S[K]`` for K = 0 .. k_max (:func:`_gap_probes`' saved probes over its spans)."""
    saved, spans, _ = _gap_probes(empty, k_max, lines, origin)
    return saved / spans if spans > 0.0 else saved


def _gap_probes(empty: np.ndarray, k_max: int = 8, lines: int = 24, origin=None, directions=_GAIN_DIRECTIONS):
    """``(saved, spans, inside)``: over the rays below, the probes in each ray's K longest gaps (``saved[K]``,
    K = 0 .. k_max), in their occupied spans, and inside the cube (where the block walk steps). ``S[K]``
    (:func:`gap_gains`) for K = 0 .. k_max: the share of the samples inside the rays' occupied spans (from the first
    non-empty block to the last) that lie in their K longest interior gaps, estimated on the host from the
    block flags alone (no kernel, a few ms).

    The rays: with ``origin`` (the camera's position in the unit-cube frame, outside the cube), ``lines`` x
    ``lines`` rays from it through the cube (:func:`_lines`: a pinhole's rays, the frame's corners aside);
    without, parallel lines along each of the three axes and the four body diagonals (:data:`_GAIN_DIRECTIONS`;
    a scene whose gaps lie along another direction shows fewer). Each is probed every half block (of the
    largest block count's side), the probe's block found as :meth:`Skipper.for_ray`'s step finds it
    (``floor(u res / k)``, clamped). On each ray the run of probes from the first non-empty one to the last is its
    span; the runs of empty probes inside it are its gaps, sorted longest first; ``S[K]`` is the sum over rays
    of the K longest gaps' probes over the sum of the spans. With K gaps jumped the march takes about ``1 - S[K]``
    of the spans' samples (it jumps whole segments only: a gap loses a segment or two at its ends, so this
    overstates short gaps' gains by about 1 / (8 f) per block)."""
    nbz, nby, nbx = empty.shape
    step = 0.5 / float(max(empty.shape))
    half = 0.5 * np.sqrt(3.0)
    ts = np.arange(0.0, 2.0 * half + step, step, dtype=np.float32)
    saved = np.zeros(k_max + 1)
    o, d, t0 = _lines(origin, lines, half, directions)
    start = (o + t0[:, None] * d).astype(np.float32)  # where each line's probes begin (float64: a far camera)
    d = d.astype(np.float32)
    inside = np.ones((len(start), len(ts)), bool)
    index = np.zeros(inside.shape, np.int32)
    for axis, (count, stride) in enumerate(((nbx, 1), (nby, nbx), (nbz, nbx * nby))):
        u = start[:, axis, None] + ts[None, :] * d[:, axis, None]  # (L, T): the probes' coordinates on the axis
        inside &= (u >= 0.0) & (u < 1.0)
        index += np.clip(np.floor(u * np.float32(count)), 0, count - 1).astype(np.int32) * stride
    full = ~empty.ravel()[index] & inside
    has = full.any(axis=1)
    n_inside = float(np.count_nonzero(inside))
    if not has.any():
        return saved, 0.0, n_inside
    full = full[has]
    n, T = full.shape
    first = np.argmax(full, axis=1)
    last = T - 1 - np.argmax(full[:, ::-1], axis=1)
    pos = np.arange(T)[None, :]
    gap = ~full & (pos > first[:, None]) & (pos < last[:, None])
    starts = gap & ~np.concatenate([np.zeros((n, 1), bool), gap[:, :-1]], axis=1)
    run = np.cumsum(starts, axis=1) - 1
    R = int(run.max()) + 1 if gap.any() else 1  # the most gaps a line has
    line = np.broadcast_to(np.arange(n)[:, None], gap.shape)
    lengths = np.bincount((line * R + run)[gap], minlength=n * R).reshape(n, R)
    longest = -np.sort(-lengths, axis=1)[:, :k_max]
    saved[1:1 + longest.shape[1]] = np.cumsum(longest, axis=1).sum(axis=0)
    saved[1:] = np.maximum.accumulate(saved[1:])  # (fewer than k_max probes a line: the rest as its last)
    return saved, float(np.sum(last - first + 1)), n_inside


def choose_gap_count(empty: np.ndarray, f: float = 2.0, k_max: int = 8, origin=None, k: int = BLOCK) -> int:
    r"""``skip_gaps`` auto: the K of 1 .. k_max whose estimated time is least, K = 1 (the longest gap alone,
    the kernel of the default before) unless that saves more than :data:`GAP_MARGIN`.

    The time's model, in units of one sample's: the block walk's steps W (one a block; :func:`_gap_probes`
    probes every half block, so W is half its probes inside the cube) at :data:`WALK_STEP_COST` each, and the
    samples :math:`N_K` of the spans less their K longest gaps (a probe is k/2 voxels, k f / 2 samples at f
    samples a voxel), each slot past the first costing :data:`GAP_SLOT_WALK_COST` a step and
    :data:`GAP_SLOT_COST` a sample:

    .. math:: \text{time}_K = c_W W (1 + c_w (K - 1)) + N_K (1 + c_s (K - 1)).

    Leading and trailing empty space, which every K drops alike, is in neither term. The rays' pixels' own cost
    (camera rays, the film) is left out, which only overstates the gain's share: the margin covers it."""
    ratio = gap_times(empty, f, k_max, origin, k)
    best = int(np.argmin(ratio))
    return best + 1 if ratio[best] < 1.0 - GAP_MARGIN else 1


def gap_times(empty: np.ndarray, f: float = 2.0, k_max: int = 8, origin=None, k: int = BLOCK) -> list:
    """:func:`choose_gap_count`'s estimated times for K = 1 .. k_max, as ratios to K = 1's (all 1 for rays
    without a non-empty block)."""
    saved, spans, inside = _gap_probes(empty, k_max, origin=origin)
    return _times(saved, spans, inside, f, k_max, k)


def _times(saved, spans, inside, f, k_max, k) -> list:
    """:func:`gap_times` from :func:`_gap_probes`' figures."""
    if spans == 0.0:
        return [1.0] * k_max
    per_probe = 0.5 * k * f

    def time(K):
        walk = WALK_STEP_COST * 0.5 * inside * (1.0 + GAP_SLOT_WALK_COST * (K - 1))
        return walk + (spans - saved[K]) * per_probe * (1.0 + GAP_SLOT_COST * (K - 1))

    return [time(K) / time(1) for K in range(1, k_max + 1)]


def empty_distance(empty: np.ndarray) -> np.ndarray:
    """(BZ, BY, BX) float32: each block's chessboard distance in blocks to the nearest non-empty block (0 on
    those): every block within distance - 1 of a block (a box of 2 distance - 1 blocks a side) is empty. Blocks
    beyond the grid count as empty (the walk's probes beyond it read the border blocks). No non-empty block:
    the largest distance, the grid's size.

    By dilation: the blocks within d of a non-empty one are those within d - 1, grown by one block along
    each axis in turn (a 3^3 cube is the product of three 3-block segments); one pass per distance up to the
    largest (NumPy, no SciPy: ``scipy.ndimage``'s import took 0.15 to 1.4 s of a first render)."""
    out = np.full(empty.shape, float(max(empty.shape)), np.float32)
    near = ~empty
    d = 0
    while near.any() and not near.all():
        out[near & (out > d)] = d
        d += 1
        for axis in range(3):
            grown = near.copy()
            lo = (slice(None),) * axis
            grown[lo + (slice(1, None),)] |= near[lo + (slice(None, -1),)]
            grown[lo + (slice(None, -1),)] |= near[lo + (slice(1, None),)]
            near = grown
    if near.all():
        out[out > d] = d
    return out


@dr.syntax
def _lead_walk(skipper: "Skipper", a, b, t0, t1, nudge, active):
    r"""The block walk's state past the ray's leading empty blocks (:meth:`Skipper.lead`).

    :func:`occupied_interval`'s walk goes from state t to :math:`F(t) = \max(E(B), t^+)`, where
    :math:`t^+` = fl(t + nudge), B is the block the probe :math:`a + b\,t^+` falls in and E(B) the
    least of B's exit planes' crossing times :math:`(P - a_j)/b_j` (float32, as ``for_ray``
    computes them). Before its first non-empty block every step only moves t, and the walk's results
    depend on the state at which a probe first meets a non-empty block: so this walk may replace the
    first steps only by a jump to a state the walk itself takes, with every probe it skips in an
    empty block. From state t whose probe lies in block B at distance D >= 1 from the nearest
    non-empty block (:func:`empty_distance`), the box of blocks within D - 1 of B is empty; its exit
    planes are blocks' planes, so its exit time c (the least crossing of its exit planes, bit for
    bit the walk's value) is a crossing. It jumps to c when

    * the block :math:`B_b` holding the point at :math:`t_b = c - \text{nudge} - 5\sigma` has
      :math:`E(B_b) = c`, and :math:`t^+ < t_b`, c < t1;

    to t1, ending the walk, where the ray leaves the grid inside the box (:math:`t_1 < c - 2\sigma`, c
    counting only the box's planes inside the grid: past a face a probe reads the border block, which is
    in the box), since every probe left is empty; else it takes the walk's own step, F(t). It stops,
    leaving the walk to go on from t, at a block within 2 of a non-empty one (D <= 2: a box of at most 3
    blocks a side, whose jump costs more than the walk's own steps it saves; measured, going on there made
    the throughput scene up to 5 % slower), or at t1.

    Why the walk from t reaches c, probing only the box: let :math:`\sigma` bound, on every axis
    that moves, the time between a computed crossing and the times at which the computed probe
    position lies on the other side of that plane (float32 positions, crossings and block floors:
    :math:`2^{-18}(1 + |a_j| + |b_j|\,t_1)/|b_j|`, about 64 times what their roundings can give).
    A walk state is t, a crossing (E(B)), or :math:`t^+` where :math:`E(B) < t^+` (the max), which
    happens only within :math:`\sigma` after a crossing. :math:`B_b` contains the probe at
    :math:`t_b`, so on each axis its entry plane is crossed by :math:`t_b + \sigma`, and its exit
    planes not before c: no axis has a crossing in :math:`(t_b + \sigma, c)`, so every state before
    c is at most :math:`t_b + 2\sigma` and probes before :math:`c - 2\sigma`. Such a probe lies
    before each of the box's exit planes (their crossings are at least c) and, the position being
    monotone in t, not before B: inside the box, an empty block, whose exit is at most c (its exit
    plane on c's axis is the box's or one before it). Each step moves t by at least the nudge, no
    step passes c and none stops in :math:`[t_b + 2\sigma, c)`: the walk lands on c. Where the test
    fails (a plane of another axis within a nudge before c, a ray almost parallel to an axis, the ray
    ending in the box) the walk's own step is taken. ``tests/test_review151.py`` compares the walk's
    results with and without the lead, and checks that the walk takes the lead's state.
    """
    k, res, nb = skipper.k, skipper.res, skipper.nb
    distance = skipper.distance
    axes = []
    sigma = dr.zeros(mi.Float, dr.width(t0))
    for i in range(3):
        flat = b[i] == 0.0
        mag = dr.abs(b[i])
        inv = dr.select(flat, 0.0, dr.rcp(dr.select(flat, 1.0, b[i])))
        side = dr.select(b[i] > 0.0, 1.0, 0.0)
        slack = dr.select(flat, 0.0, (1.0 + dr.abs(a[i]) + mag * t1) * dr.rcp(dr.select(flat, 1.0, mag)))
        sigma = dr.maximum(sigma, slack)
        axes.append((flat, inv, side, k / res[i], res[i] / k, float(nb[i] - 1)))
    sigma = sigma * 2.0 ** -18
    back = nudge + 5.0 * sigma

    def exit_time(blk, reach=None):
        """The least crossing of the exit planes of block blk (``for_ray``'s arithmetic), or of the box of
        blocks within reach - 1 of it (its exit planes: blk + reach, or blk + 1 - reach), less those at or
        beyond the grid's faces (past which a probe reads the border blocks, inside the box)."""
        t = None
        for i, (flat, inv, side, size, _, last) in enumerate(axes):
            if reach is None:
                face, inner = blk[i] + side, ~flat
            else:
                face = blk[i] + dr.select(side > 0.0, reach, 1.0 - reach)
                inner = ~flat & dr.select(side > 0.0, face <= last, face > 0.0)
            plane = min_of(face * size, 1.0)
            t_i = dr.select(inner, (plane - a[i]) * inv, dr.inf)
            t = t_i if t is None else min_of(t, t_i)
        return t

    t = mi.Float(t0)
    live = mi.Bool(active) & (t < t1)
    while live:
        probe = min_of(t + nudge, t1)
        blk = _coords(a + b * probe, axes, 4, 5)
        reach = dr.gather(mi.Float, distance, (mi.UInt32(blk[2]) * nb[1] + mi.UInt32(blk[1])) * nb[0]
                          + mi.UInt32(blk[0]))
        c = exit_time(blk, reach)
        t_b = c - back
        jump = (probe < t_b) & (c < t1) & (exit_time(_coords(a + b * t_b, axes, 4, 5)) == c)
        # the ray leaves the grid inside the box: every probe left is empty, the walk ends
        done = t1 < c - 2.0 * sigma
        # a box under 5 blocks wide: a jump of a block or two, at the cost of about three of the walk's own
        # steps (a longer chain of dependent operations): stop there
        wide = reach > 2.5
        t = dr.select(wide, dr.select(done, t1, dr.select(jump, c, max_of(exit_time(blk), t + nudge))), t)
        live &= wide & (t < t1)
    return t


def _coords(p, axes, scale: int, last: int):
    """The block (or macro-block) coordinates of the points p as ``Skipper.for_ray``'s step takes them: the
    floor of p times ``axes[i][scale]`` (blocks per unit), clamped to [0, ``axes[i][last]``] (a NaN point too)."""
    out = []
    for i, ax in enumerate(axes):
        v = dr.floor(p[i] * ax[scale])
        out.append(min_of(dr.select(v > 0.0, v, 0.0), ax[last]))
    return out


#: (review235) the block walk of :func:`occupied_interval` (the one walk: :data:`SPLIT_WALK` off or not taken) crosses a
#: macro cell of MACRO^3 blocks whose blocks are all empty, or all not empty, in one step (:func:`_macro_crossing`), to
#: a state the walk itself takes, so that its results are the same bits; it descends to single blocks only in cells
#: that mix both. Off: on the throughput scene it took 0.60 of the walk's iterations (21.0 against 35.2 a packet, at 2^3
#: or 4^3 blocks a cell) at 2.35 times the instructions an iteration (209 against 89), and its march kernel without
#: samples took 1.06 to 1.12 of its time (BENCHMARKS.md, "review235"). False: every block (the code before)
MACRO_WALK = False

#: the macro cell's side in blocks (:data:`MACRO_WALK`)
MACRO = 4


def macro_cells(empty: np.ndarray, m: int) -> np.ndarray:
    """(BZ, BY, BX) float32: each block's flag (1 empty, 0 not) with its macro cell's: 2 for an empty block and -1
    for a non-empty one where every block of its cell of m^3 blocks (the grid's last cells ragged: the blocks the
    grid has) is alike. ``> 0.5`` is empty and ``> 0.0`` too, as the flags read."""
    out = empty.astype(np.float32)
    shape = tuple(-(-n // m) * m for n in empty.shape)
    for value, blocks in ((2.0, empty), (-1.0, ~empty)):
        pad = np.ones(shape, bool)
        pad[:empty.shape[0], :empty.shape[1], :empty.shape[2]] = blocks
        cells = pad.reshape(shape[0] // m, m, shape[1] // m, m, shape[2] // m, m).all(axis=(1, 3, 5))
        alike = np.repeat(np.repeat(np.repeat(cells, m, 0), m, 1), m, 2)[:empty.shape[0], :empty.shape[1],
                                                                          :empty.shape[2]]
        out[alike] = value
    return out


def _macro_crossing(skipper: "Skipper", a, b, t1, nudge):
    r"""``cross(blk, probe, alike, empty) -> (jump, c, done)`` for :func:`occupied_interval`'s macro walk
    (:data:`MACRO_WALK`): from the state whose probe lies in block blk, the walk may go on from c, its macro cell's
    exit, where ``jump``; its probes left are all empty where ``done``.

    Between two probes that meet a non-empty block and an empty one, the walk's results change only at probes whose
    block is of the other kind than the last probe's: ``first``, ``run_end`` and a gap are set where the kind changes,
    and ``last`` takes every non-empty probe's exit, which only grows. So where the probe at the state t lies in a
    macro cell of blocks all alike, its own step taken as the walk takes it, the walk may go on from any later state
    it takes whose probes in between all lie in that cell: their kind is the probe's, and a run of non-empty probes
    leaves ``last`` at its own last probe's exit, which is the state after it. c is such a state by
    :func:`_lead_walk`'s argument, which holds for any box of blocks holding the probe (its exit planes are blocks'
    planes, computed with the walk's arithmetic, a block's coordinate times ``k / res``): its test (the block at
    :math:`t_b = c - \text{nudge} - 5\sigma` leaves at c, the probe before :math:`t_b`, c < t1) and its end (the ray
    leaves the grid inside the box, :math:`t_1 < c - 2\sigma`, c counting only the cell's planes inside the grid),
    the latter for a cell of empty blocks alone (the last of a run of non-empty probes is then not known)."""
    k, res, nb, m = skipper.k, skipper.res, skipper.nb, float(MACRO)
    axes = []
    sigma = None
    for i in range(3):
        flat = b[i] == 0.0
        mag = dr.abs(b[i])
        inv = dr.select(flat, 0.0, dr.rcp(dr.select(flat, 1.0, b[i])))
        side = dr.select(b[i] > 0.0, 1.0, 0.0)
        slack = dr.select(flat, 0.0, (1.0 + dr.abs(a[i]) + mag * t1) * dr.rcp(dr.select(flat, 1.0, mag)))
        sigma = slack if sigma is None else dr.maximum(sigma, slack)
        axes.append((flat, inv, side, k / res[i], res[i] / k, float(nb[i] - 1)))
    sigma = sigma * 2.0 ** -18
    back = nudge + 5.0 * sigma

    def cross(blk, probe, alike, empty):
        c = None
        for i, (flat, inv, side, size, _, last) in enumerate(axes):
            face = (dr.floor(blk[i] * (1.0 / m)) + side) * m  # (blk an integer below 2^24, 1/m a power of two)
            inner = ~flat & dr.select(side > 0.0, face <= last, face > 0.0)
            t_i = dr.select(inner, (min_of(face * size, 1.0) - a[i]) * inv, dr.inf)
            c = t_i if c is None else min_of(c, t_i)
        t_b = c - back
        e = None  # the exit of the block holding the point at t_b, as the walk's step computes it
        for i, ((flat, inv, side, size, _, _), v) in enumerate(zip(axes, _coords(a + b * t_b, axes, 4, 5),
                                                                   strict=True)):
            t_i = dr.select(flat, dr.inf, (min_of((v + side) * size, 1.0) - a[i]) * inv)
            e = t_i if e is None else min_of(e, t_i)
        jump = alike & (probe < t_b) & (c < t1) & (e == c)
        done = alike & empty & (t1 < c - 2.0 * sigma)
        return jump, c, done

    return cross


#: (review235) the block walk of :func:`occupied_interval` (the longest gap alone, no lead, no error target) walks each
#: ray's chord as two halves in one loop, each iteration a step of each (:func:`_split_walk`): the walk is a chain of
#: dependent operations a step (its probe, block, exit planes, next state), so two independent chains take about the
#: time of one, in about half the iterations; the same results, bit for bit. On the LLVM backend only (a GPU overlaps
#: other warps' chains instead; not measured there). False: one walk over the whole chord (the code before)
SPLIT_WALK = True


def occupied_interval(skipper: "Skipper", a, b, t0, t1, active, rates: bool = False, gaps: str = "longest",
                      count: int = 1):
    """Where each ray's non-empty blocks begin and end, and its largest gap between them.

    Returns ``(t_first, t_last, gap_start, gap_end)``: the ray enters its
    first non-empty block at t_first (+inf where every block on the ray is
    empty) and leaves its last at t_last; [gap_start, gap_end] is the longest
    run of empty blocks between two non-empty ones (both +inf if there is
    none).

    A walk over the blocks along ``a + t b`` for t in [t0, t1], no samples
    taken. Each step finds the block a little past the current t, nudged by
    a quarter of the ray's shortest voxel crossing (for progress through
    edges and corners). The nudge can step over a sliver of a block shorter
    than that, but it is conservative: every point of the sliver lies within
    a quarter voxel of the block found, and that block's bounds cover the
    trilinear stencils of all points up to half a voxel outside it
    (:func:`_block_extrema`), so a sliver next to an empty block holds no
    opacity.

    ``rates``: also return ``(A, B)``, the sums over the blocks crossed of
    ``w (a_L L + a_1)`` and ``w (b_L L + b_1)`` (``skipper.rates``, L the
    length of [t0, t1] in the block, w = exp(-sum kappa_min L) over the
    blocks before): the ray's error bound is ``A l^2 + B l`` at step l
    (:mod:`rcq.march.adaptive`). The walk's steps do not depend on the
    flags, so the sums are the same with skipping on or off.

    ``count`` K > 1 (the ``skip_gaps`` option): the K longest gaps instead, longest first:
    ``gap_start`` and ``gap_end`` are tuples of K (+inf in slots without one).

    ``gaps="ends"`` (for the lazy walk of :func:`gap_walker`): instead of the
    longest gap, the first and the last run of empty blocks between two
    non-empty ones, ``(t_first, t_last, first_start, first_end, last_start,
    last_end)`` (+inf where there is none; the same run where there is one).

    :data:`SPLIT_WALK` (LLVM): the longest gap alone, without a lead or ``rates``, walked in two halves
    (:func:`_split_walk`), the same results on every active ray with t0 < t1. An active ray with t0 == t1 differs
    (the one walk takes one step and records that block, the split walk none: +inf / -inf; the session's second
    reader): rcq's callers pass ``active & (length > 0)``, so no image depends on it; a caller of its own with
    empty chords should mask them off.
    """
    if (SPLIT_WALK and not rates and gaps == "longest" and count == 1 and skipper.distance is None
            and dr.backend_v(mi.Float) == dr.JitBackend.LLVM):
        return _split_walk(skipper, a, b, t0, t1, active)
    return _walk(skipper, a, b, t0, t1, active, rates, gaps, count)


def _nudge(skipper: "Skipper", b):
    """The walk's nudge: a quarter of the ray's shortest voxel crossing (:func:`occupied_interval`)."""
    res = skipper.res
    crossings = dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2])
    return 0.25 * dr.rcp(crossings)  # |b| > 0: at least one axis crosses voxels


@dr.syntax
def _split_walk(skipper: "Skipper", a, b, t0, t1, active):
    r""":func:`occupied_interval`'s walk (the longest gap) as two halves walked side by side (:data:`SPLIT_WALK`).

    The walk's states depend on the geometry alone (the flags only decide what is recorded at each probe), and by
    :func:`_lead_walk`'s argument it lands on c, a crossing of an exit plane, wherever the block holding the point at
    :math:`t_b = c - \text{nudge} - 5\sigma` leaves at c (the walk's own arithmetic), its first probe lies before
    :math:`t_b` and c < t1. Here c is the exit of the block holding the chord's midpoint, tested so once a ray; where
    it holds, the walk from t0 to c (stopped at c) and the walk from c to t1 are the one walk's two parts, probe for
    probe, taken in one loop, a step of each an iteration; elsewhere the first part is the whole walk and the second
    none. The parts' records join as the one walk's do (front to back, a gap the longest when strictly longer than
    those before it): the first non-empty block is the first part's, else the second's; the last the second's, else
    the first's; the gaps are the first part's, then the one across c (from the run open at c, or from c itself
    where the first part ended on a non-empty block and the second begins on an empty one, to the second part's first
    non-empty block), then the second part's own.
    """
    step = skipper.for_ray(a, b)
    nudge = _nudge(skipper, b)
    width = dr.width(t0)
    sigma = None
    for i in range(3):
        flat = b[i] == 0.0
        mag = dr.abs(b[i])
        slack = dr.select(flat, 0.0, (1.0 + dr.abs(a[i]) + mag * t1) * dr.rcp(dr.select(flat, 1.0, mag)))
        sigma = slack if sigma is None else dr.maximum(sigma, slack)
    sigma = sigma * 2.0 ** -18
    c = step(a + b * (0.5 * (t0 + t1)))[1]
    t_b = c - (nudge + 5.0 * sigma)
    split = mi.Bool(active) & (min_of(t0 + nudge, t1) < t_b) & (c < t1) & (step(a + b * t_b)[1] == c)
    inf = dr.full(mi.Float, dr.inf, width)
    # the first part (to c where split, else to t1) and the second (from c)
    end1 = dr.select(split, c, t1)
    t, first, last, g_s, g_e, run = mi.Float(t0), mi.Float(inf), -inf, mi.Float(inf), mi.Float(inf), mi.Float(inf)
    u, first2, last2, h_s, h_e, run2 = (dr.select(split, c, t1), mi.Float(inf), -inf, mi.Float(inf),
                                        mi.Float(inf), mi.Float(inf))
    live1 = mi.Bool(active) & (t < end1)
    live2 = mi.Bool(split)
    live = live1 | live2
    while live:
        empty, t_exit, _ = step(a + b * min_of(t + nudge, t1))
        t_exit = max_of(t_exit, t + nudge)
        seen = first < dr.inf
        longer = ~empty & seen & (run < dr.inf) & ((t - run) > dr.select(g_s < dr.inf, g_e - g_s, 0.0)) & live1
        g_s = dr.select(longer, run, g_s)
        g_e = dr.select(longer, t, g_e)
        run = dr.select(live1, dr.select(~empty, dr.inf, dr.select(seen & (run == dr.inf), t, run)), run)
        first = dr.select(live1 & ~empty & ~seen, t, first)
        last = dr.select(live1 & ~empty, max_of(t_exit, last), last)
        t = dr.select(live1, t_exit, t)
        live1 &= t < end1
        # the second part: the same step
        empty2, u_exit, _ = step(a + b * min_of(u + nudge, t1))
        u_exit = max_of(u_exit, u + nudge)
        seen2 = first2 < dr.inf
        longer2 = ~empty2 & seen2 & (run2 < dr.inf) & ((u - run2) > dr.select(h_s < dr.inf, h_e - h_s, 0.0)) & live2
        h_s = dr.select(longer2, run2, h_s)
        h_e = dr.select(longer2, u, h_e)
        run2 = dr.select(live2, dr.select(~empty2, dr.inf, dr.select(seen2 & (run2 == dr.inf), u, run2)), run2)
        first2 = dr.select(live2 & ~empty2 & ~seen2, u, first2)
        last2 = dr.select(live2 & ~empty2, max_of(u_exit, last2), last2)
        u = dr.select(live2, u_exit, u)
        live2 &= u < t1
        live = live1 | live2
    seen = first < dr.inf
    found2 = first2 < dr.inf
    # the gap across c: from the run open at c (or c) to the second part's first non-empty block
    across_s = dr.select(run < dr.inf, run, c)
    across = seen & found2 & ((first2 - across_s) > dr.select(g_s < dr.inf, g_e - g_s, 0.0))
    g_s = dr.select(across, across_s, g_s)
    g_e = dr.select(across, first2, g_e)
    later = (h_s < dr.inf) & ((h_e - h_s) > dr.select(g_s < dr.inf, g_e - g_s, 0.0))
    g_s = dr.select(later, h_s, g_s)
    g_e = dr.select(later, h_e, g_e)
    return dr.select(seen, first, first2), dr.select(found2, last2, last), g_s, g_e


@dr.syntax
def _walk(skipper: "Skipper", a, b, t0, t1, active, rates: bool = False, gaps: str = "longest", count: int = 1):
    """:func:`occupied_interval`'s walk over the whole chord, one block a step."""
    step = skipper.for_ray(a, b)
    res = skipper.res
    crossings = dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2])
    nudge = 0.25 * dr.rcp(crossings)  # |b| > 0: at least one axis crosses voxels
    width = dr.width(t0)
    t = mi.Float(t0)
    first = dr.full(mi.Float, dr.inf, width)
    last = dr.full(mi.Float, -dr.inf, width)
    count = 1 if gaps == "ends" else count
    gap_start = dr.full(mi.Float, dr.inf, width)
    gap_end = dr.full(mi.Float, dr.inf, width)
    if count > 1:
        gap_start = tuple(dr.full(mi.Float, dr.inf, width) for _ in range(count))
        gap_end = tuple(dr.full(mi.Float, dr.inf, width) for _ in range(count))
    run_end = dr.full(mi.Float, dr.inf, width)  # where the current run of empty blocks began
    ends = gaps == "ends"
    last_start = last_end = dr.full(mi.Float, dr.inf, width) if ends else None
    sum_a = dr.zeros(mi.Float, width)
    sum_b = dr.zeros(mi.Float, width)
    tau_lo = dr.zeros(mi.Float, width)
    table = skipper.rates if rates else None
    live = mi.Bool(active)
    if table is None and skipper.distance is not None:
        # before the first non-empty block only t moves: the leading empty blocks by boxes (Skipper.lead)
        t = skipper.lead(a, b, t0, t1, nudge, active)
        live &= (t == t0) | (t < t1)  # a lead that walked to t1 met only empty blocks: no step left
    macro = table is None and skipper.cells is not None
    # (MACRO_WALK) the macro cell's exit, where its blocks are all alike
    cross = _macro_crossing(skipper, a, b, t1, nudge) if macro else None
    step = skipper.for_ray(a, b, macro=True) if macro else step
    while live:
        # (rcq.optics.clamp's selects, dr.minimum's and dr.maximum's bits: t + nudge > 0 and finite, t1 finite)
        probe = min_of(t + nudge, t1)
        found = step(a + b * probe)
        empty, t_exit, index = found[:3]
        t_exit = max_of(t_exit, t + nudge)
        done = None
        if dr.hint(macro, mode="scalar"):
            jump, c, done = cross(found[3], probe, found[4], empty)
            t_exit = dr.select(jump, c, t_exit)  # the walk's state at c; the cell's last probe leaves at c
        if table is not None:
            length = dr.minimum(t_exit, t1) - t
            base = index * 5
            # the largest transmittance the ray can have here; nothing for a sliver under
            # an eighth of a voxel (a block left at t1 within rounding, by one walk and not another)
            w = dr.select(length > 0.5 * nudge, dr.exp(-tau_lo), 0.0)
            sum_a += w * dr.fma(dr.gather(mi.Float, table, base), length, dr.gather(mi.Float, table, base + 1))
            sum_b += w * dr.fma(dr.gather(mi.Float, table, base + 2), length, dr.gather(mi.Float, table, base + 3))
            tau_lo += dr.gather(mi.Float, table, base + 4) * length
        seen = first < dr.inf
        # An empty run between two non-empty blocks ends here: keep the longest (or the first and the last).
        closes = ~empty & seen & (run_end < dr.inf)
        if ends:
            gap_first = closes & (gap_start == dr.inf)
            gap_start = dr.select(gap_first, run_end, gap_start)
            gap_end = dr.select(gap_first, t, gap_end)
            last_start = dr.select(closes, run_end, last_start)
            last_end = dr.select(closes, t, last_end)
        elif count > 1:
            gap_start, gap_end = _keep_longest(gap_start, gap_end, closes, run_end, t)
        else:
            longer = closes & ((t - run_end) > dr.select(gap_start < dr.inf, gap_end - gap_start, 0.0))
            gap_start = dr.select(longer, run_end, gap_start)
            gap_end = dr.select(longer, t, gap_end)
        run_end = dr.select(~empty, dr.inf, dr.select(seen & (run_end == dr.inf), t, run_end))
        first = dr.select(~empty & ~seen, t, first)
        last = dr.select(~empty, max_of(t_exit, last), last)
        t = t_exit
        if dr.hint(macro, mode="scalar"):
            t = dr.select(done, t1, t)  # the ray leaves the grid in a cell of empty blocks: every probe left is empty
        live &= t < t1
    out = (first, last, gap_start, gap_end) + ((last_start, last_end) if ends else ())
    return (out + (sum_a, sum_b)) if rates else out


def _keep_longest(starts, ends, closes, run_start, t):
    """The K longest runs so far, longest first, with the run [run_start, t] where it ``closes``: an
    insertion into the sorted slots (a run longer than slot k moves slot k down), strictly longer as
    :func:`occupied_interval`'s one gap (K = 1 is that rule)."""
    length = t - run_start
    better = [closes & (length > dr.select(s < dr.inf, e - s, 0.0)) for s, e in zip(starts, ends, strict=True)]
    new_s, new_e = [], []
    for k in range(len(starts)):
        s = dr.select(better[k], run_start, starts[k])
        e = dr.select(better[k], t, ends[k])
        if k > 0:  # better is monotone in k: slot k - 1 beaten too, so slot k takes its old value
            s = dr.select(better[k - 1], starts[k - 1], s)
            e = dr.select(better[k - 1], ends[k - 1], e)
        new_s.append(s)
        new_e.append(e)
    return tuple(new_s), tuple(new_e)


def gap_count(plan) -> int:
    """The K of ``skip_gaps`` for a march plan with a skipper (:class:`rcq.march.march.MarchPlan`): the plan's own
    (the renderer's choice for its camera), else :meth:`Skipper.gap_count` of the option."""
    if plan.skip_gaps is not None:
        return plan.skip_gaps
    return plan.skipper.gap_count(plan.opts.skip_gaps, f=plan.opts.samples_per_voxel)


def jump_gaps(i, gap_from, gap_to):
    """The visit counter past the gap it has reached: ``gap_from``/``gap_to`` one gap's, or tuples of
    K (the ``skip_gaps`` option); a jump never lands on another gap's start (a non-empty block lies
    between two gaps, so the next one's first segment is at least one past the last one's end)."""
    if isinstance(gap_from, tuple):
        # (K selects in a chain, each on the last's result; review208's trial of K independent compares and a sum,
        # JUMP_SUM, showed no steady difference and was taken out: review222)
        for g_from, g_to in zip(gap_from, gap_to, strict=True):
            i = dr.select(i == g_from, g_to, i)
        return i
    return dr.select(i == gap_from, gap_to, i)



def visit_range(skipper: Skipper, a, b, t0, t1, inv_dt, offset, n, active, *, reverse: bool, jump_gap: bool,
                walked=None, every_gap: bool = False, count: int = 1):
    """The segments the march visits: ``(j_lo, j_hi, gap_from, gap_to, active, lazy)``.

    Segment j (:mod:`rcq.march.segments`) spans ``[t0 - offset + j dt, + dt]``
    (``inv_dt`` = 1 / dt);
    those wholly before the ray's first non-empty block, after its last, or
    inside its longest empty gap (:func:`occupied_interval`) lie in empty
    blocks. The march visits ``j_lo <= j < j_hi``; with ``jump_gap``, its visit
    counter i (j = i front to back, n - 1 - i back to front) jumps from
    ``gap_from`` to ``gap_to`` (None without a jump). Times are turned into
    segment units x; float32 rounding misplaces x by about 1e-7 x, and the
    margin ``1e-6 |x| + 0.01`` moves every bound by more than that towards
    visiting more, so no segment that holds opacity is dropped.

    ``every_gap`` (with ``jump_gap``): every gap, found lazily as the march
    reaches it (:func:`gap_walker`): ``gap_from`` and ``gap_to`` are None and
    ``lazy`` is ``((gap_from, gap_to, s), advance)``, the walk's first state
    (the march's loop state) and its step; ``lazy`` is None otherwise. The
    walk before the march then keeps the first and the last gap instead of
    the longest (where to begin and where to stop), unless ``walked`` is given.

    ``walked``: the first four results of :func:`occupied_interval` when the
    caller has walked already (the error target needs the walk's sums first).
    """
    lazy = every_gap and jump_gap
    runs = None
    if walked is not None:
        t_first, t_last, g_start, g_end = walked
    elif lazy:
        t_first, t_last, *runs = occupied_interval(skipper, a, b, t0, t1, active, gaps="ends")
    else:
        t_first, t_last, g_start, g_end = occupied_interval(skipper, a, b, t0, t1, active, count=count)

    def x_of(t):
        return _segment_units(t, t0, inv_dt, offset)

    x, m = x_of(t_first)
    found = t_first < dr.inf
    j_lo = dr.select(found, dr.maximum(dr.floor(x - 1.0 - m), 0.0), n)
    x, m = x_of(t_last)
    j_hi = dr.select(found, dr.minimum(dr.floor(x + m) + 1.0, n), 0.0)
    active = active & (j_lo < j_hi)
    gap_from = gap_to = None
    if lazy:
        start, advance = gap_walker(skipper, a, b, t0, t1, inv_dt, offset, n, t_first, t_last, reverse=reverse,
                                    runs=runs)
        return j_lo, j_hi, None, None, active, (start(active), advance)
    if jump_gap:
        many = isinstance(g_start, tuple)
        gap_from, gap_to = [], []
        for g_s, g_e in zip(*((g_start, g_end) if many else ((g_start,), (g_end,))), strict=True):
            g_from, g_to, valid = _gap_visits(g_s, g_e, t0, inv_dt, offset, n, reverse)
            valid &= g_s < dr.inf
            gap_from.append(dr.select(valid, g_from, -1.0))
            gap_to.append(dr.select(valid, g_to, -1.0))
        gap_from, gap_to = (tuple(gap_from), tuple(gap_to)) if many else (gap_from[0], gap_to[0])
    return j_lo, j_hi, gap_from, gap_to, active, None


def _segment_units(t, t0, inv_dt, offset):
    """``(x, m)``: time t in segment units (segment j spans [j, j + 1]) and the margin for its rounding
    (:func:`visit_range`)."""
    x = (t - t0 + offset) * inv_dt
    return x, dr.fma(dr.abs(x), 1e-6, 0.01)


def _gap_visits(g_start, g_end, t0, inv_dt, offset, n, reverse: bool):
    """``(gap_from, gap_to, valid)``: the visit counter's jump over the whole segments inside the empty
    time span [g_start, g_end] (:func:`visit_range`'s rule, with its margin towards visiting more);
    ``valid``: at least one segment lies inside."""
    x, m = _segment_units(g_start, t0, inv_dt, offset)
    k_from = dr.ceil(x + m)  # the first segment that starts in the gap
    x, m = _segment_units(g_end, t0, inv_dt, offset)
    k_to = dr.floor(x - m)  # segments below it end in the gap
    valid = k_to > k_from
    if reverse:
        return n - k_to, n - k_from, valid
    return k_from, k_to, valid


def gap_walker(skipper: Skipper, a, b, t0, t1, inv_dt, offset, n, t_first, t_last, *, reverse: bool, runs=None):
    """Every empty gap of each ray, found lazily: ``(start, advance)`` for the march's loop.

    The walk of :func:`occupied_interval` (the block a nudge past s, left at its exit plane, the
    nudge's sliver covered by the block's bounds), taken in pieces as the march goes, in the
    march's direction: front to back along ``a + s b``; back to front along ``a + s (-b)``,
    s = -t (the same walk on the mirrored ray). A *gap* is a run of empty probes from s_a to s_b
    closed by a non-empty one at s_b: every point of [s_a, s_b] lies in (or within the nudge
    of) an empty block, so the whole segments inside it, by :func:`visit_range`'s rule
    (:func:`_gap_visits`), hold no opacity. Runs holding no whole segment are passed over. Where
    the walk stops only decides how many gaps are found, never whether a jump is exact.

    ``runs``: the first and the last gap of the walk before the march (``occupied_interval(...,
    gaps="ends")``), or None (then the walk starts at the ray's first non-empty block, t_first,
    or its last, t_last, back to front, and stops at the other). Front to back the first gap is
    the walk's own first, taken as it is, the walk goes on from its end, and stops after the
    last gap's end (past it the pre-walk found no more gaps: the walk from there retraces the
    pre-walk's steps, the same arithmetic from the same t). Back to front the first gap is the
    walk's last, and the walk stops a nudge past the first one's start.

    The state is ``(gap_from, gap_to, s)``: the next jump of the visit counter (+inf: none left)
    and where the walk stands. ``start(active)`` gives the first state. ``advance(i, state,
    active) -> (i, state)``: where the counter i has reached gap_from it jumps to gap_to, and the
    walk goes on from s to the following gap: a nested loop, one step per block (not per
    sample), taken only by the rays that jumped.
    """
    res = skipper.res
    crossings = dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2])
    nudge = 0.25 * dr.rcp(crossings)
    bw = -b if reverse else b
    step = skipper.for_ray(a, bw)
    s_end = -t0 if reverse else t1  # probes stay inside the interval, as the walk's do
    if runs is None:
        s_limit = -t_first if reverse else t_last
        s_start, seed = (-t_last if reverse else t_first), None
    else:
        first_start, first_end, last_start, last_end = runs
        has = first_start < dr.inf
        if reverse:
            s_limit, s_start, seed = nudge - first_start, -last_start, (last_start, last_end)
        else:
            s_limit, s_start, seed = last_end + 0.5 * nudge, first_end, (first_start, first_end)
        s_limit, s_start = dr.select(has, s_limit, -dr.inf), dr.select(has, s_start, dr.inf)  # none: no walk
    ray = (step, a, bw, nudge, s_end, s_limit, t0, inv_dt, offset, n, reverse)

    def start(active):
        s = mi.Float(s_start)
        inf = dr.full(mi.Float, dr.inf, dr.width(s))
        if seed is None:
            return _walk_to_gap(ray, inf, inf, s, mi.Bool(active))
        gap_from, gap_to, valid = _gap_visits(*seed, t0, inv_dt, offset, n, reverse)
        valid &= seed[0] < dr.inf
        gap_from, gap_to = dr.select(valid, gap_from, dr.inf), dr.select(valid, gap_to, dr.inf)
        # a first gap holding no whole segment: walk on to the next one
        return _walk_to_gap(ray, gap_from, gap_to, s, mi.Bool(active) & ~valid)

    def advance(i, state, active):
        gap_from, gap_to, s = state
        hit = i >= gap_from  # the counter steps by one up to gap_from (a gap never begins before the last ends)
        i = dr.select(hit & (i < gap_to), gap_to, i)
        return i, _walk_to_gap(ray, gap_from, gap_to, s, active & hit)

    return start, advance


@dr.syntax
def _walk_to_gap(ray, gap_from, gap_to, s, go):
    """:func:`gap_walker`'s walk: from s to the next gap, on the lanes ``go`` (the others keep their state)."""
    step, a, bw, nudge, s_end, s_limit, t0, inv_dt, offset, n, reverse = ray
    gap_from = dr.select(go, dr.inf, gap_from)
    gap_to = dr.select(go, dr.inf, gap_to)
    run = dr.full(mi.Float, dr.inf, dr.width(s))  # where the current run of empty probes began
    live = go & (s <= s_limit)
    while live:
        empty, s_exit, _ = step(a + bw * dr.minimum(s + nudge, s_end))
        s_exit = dr.maximum(s_exit, s + nudge)
        g_start, g_end = (-s, -run) if reverse else (run, s)
        g_from, g_to, valid = _gap_visits(g_start, g_end, t0, inv_dt, offset, n, reverse)
        found = ~empty & (run < dr.inf) & valid
        gap_from = dr.select(found, g_from, gap_from)
        gap_to = dr.select(found, g_to, gap_to)
        run = dr.select(empty, dr.minimum(run, s), dr.inf)
        s = s_exit
        live &= ~found & (s <= s_limit)
    return gap_from, gap_to, s
