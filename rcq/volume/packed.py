r"""The trilinear lookup from a grid stored in bricks: the same values, fewer cache misses per sample.

:class:`rcq.volume.lookup.DataLookup` stores the padded grid row by row
(x fastest). A ray that crosses the grid obliquely then moves to new rows,
new cache lines and new pages at almost every sample, and in the march the
lookup's time is that of its cache misses, not of its gathers: measured
in one process (``benchmarks/packing.py``, BENCHMARKS.md "Fewer gathers
per sample"), replacing the eight-gather lookup by a one-gather
nearest-voxel read left the march's kernel time nearly unchanged, while a
lookup without memory (an analytic field) took a fraction of it.

This module stores the same padded grid in bricks of :data:`BRICK`\ :sup:`3`
voxels, each contiguous (x, then y, then z inside a brick; bricks in the
same order), so that a ray's samples stay within a few kilobytes for
several steps. A voxel at padded coordinates (X, Y, Z) sits at

.. math::

    \mathrm{idx} = \sum_{k} \lfloor X_k / B \rfloor\, S_k + (X_k \bmod B)\, B^{k}

with :math:`S_k` the stride from one brick to the next along axis k. The
index is a sum of one term per axis, so the eight corners (and the
gradient's 32-voxel stencil) need the terms of two (four) coordinates per
axis, computed by shifts and masks, and one addition per corner.

Everything else is :class:`~rcq.volume.lookup.DataLookup`'s: the same
stored value per corner (the same encoding, the same 32-bit word per 8- or
16-bit value), the same weights, the same nested ``lerp`` in the same
order, the same wrap modes (each corner's coordinate wrapped per axis before
its term is taken), so the images are equal bit for bit. The memory is the
same up to rounding each padded axis up to a multiple of :data:`BRICK`.
Bricks stored with their cells' far corners (9^3 a brick, so that a cell's
corners sit at constant offsets: 419 -> 404 instructions a sample) were
timed too (review207, review219): no gain the machine resolved in five A/B
runs, for 1.42 times the memory; removed (BENCHMARKS.md, "review219").

Records that pack neighbours (two float32 in one 64-bit word, two halves or
a 2x2 quad of uint8 codes in one 32-bit word, one gather for several
corners) were measured too: faster in a loop that only looks up along an
axis, slower in the march, where doubling or quadrupling the bytes per voxel
costs more cache misses than the gathers save. :func:`half_to_float` (an
exact half decode without denormals, also used here) is what those records used.

Decoding a half without denormals: the half's magnitude bits moved up by 13
places sit in float32's mantissa and (low) exponent field. A normal half
(exponent :math:`e \ge 1`) is then re-biased by adding :math:`112 \cdot 2^{23}`
(127 - 15). A subnormal one, :math:`m\,2^{-24}`, re-biased by :math:`113
\cdot 2^{23}` reads :math:`2^{-14}(1 + m/1024)`, from which :math:`2^{-14}`
is subtracted exactly (Sterbenz). Multiplying the moved bits by
:math:`2^{112}` would be shorter, but reads float32 denormals, which Dr.Jit's
LLVM kernels flush to zero (measured: errors of :math:`9\cdot10^{-6}`).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from rcq.errors import OptionError
from rcq.volume.lookup import PAD, DataLookup, _stencil_gradient, clamped_cell, corner_reader, trilinear_at

#: edge of a brick, in voxels (a power of two)
BRICK = 8
_SHIFT = BRICK.bit_length() - 1


def half_to_float(w, high: bool, signed: bool = True):
    """The half in the low (``high`` False) or high 16 bits of the UInt32 ``w``, as an exact float32
    (``signed`` False: its magnitude). Derivation in the module's docstring."""
    if high:
        moved, sign = (w >> 3) & 0x0FFFE000, w & 0x80000000
    else:
        moved, sign = (w << 13) & 0x0FFFE000, (w << 16) & 0x80000000
    normal = dr.reinterpret_array(mi.Float, moved + (112 << 23))
    sub = dr.reinterpret_array(mi.Float, moved + (113 << 23)) - 2.0 ** -14
    mag = dr.select(moved < (1 << 23), sub, normal)
    if not signed:
        return mag
    return dr.reinterpret_array(mi.Float, dr.reinterpret_array(mi.UInt32, mag) | sign)


class PackedLookup(DataLookup):
    """:class:`~rcq.volume.lookup.DataLookup` with the padded grid stored in bricks of
    BRICK^3 voxels: the same values bit for bit, fewer cache lines and pages per ray.
    Not for differentiation (the bricks are built on the host)."""

    #: the march may read its values one iteration ahead (rcq.march.march.READ_AHEAD)
    read_ahead = True

    def cell(self, p):
        raise NotImplementedError("PackedLookup has no row-by-row cell index: the replay by cells needs "
                                  "Grid.row_lookup()")

    def corner_offsets(self):
        raise NotImplementedError("PackedLookup's corners are not constant offsets: use Grid.row_lookup()")

    def _check_layout(self, shape) -> None:
        if self.filter != "trilinear":
            raise OptionError(f"PackedLookup reads the trilinear filter only (got filter {self.filter!r}); "
                              "use DataLookup")
        nb = [-(-s // BRICK) for s in shape]
        if BRICK**3 * nb[0] * nb[1] * nb[2] >= 2**32:
            raise OptionError(f"a {shape[2] - 2 * PAD}x{shape[1] - 2 * PAD}x{shape[0] - 2 * PAD} grid in "
                              f"{BRICK}^3 bricks has more voxels than 32-bit indices reach; crop or downsample it")

    def _store(self, padded) -> None:
        self._check_layout(padded.shape)  # before the rows go to the device
        super()._store(padded)

    def _store_rows(self, rows, shape, itemsize: int) -> None:
        B = BRICK
        # shape: (Z + 2 PAD, Y + 2 PAD, X + 2 PAD)
        nb = [-(-s // B) for s in shape]
        self.bricks = (nb[2], nb[1], nb[0])
        #: per axis (x, y, z): the index step from one brick to the next
        self.brick_strides = (B**3, B**3 * nb[2], B**3 * nb[2] * nb[1])
        # The rows go to the device as DataLookup stores them (8- and 16-bit values in the
        # 32-bit words that hold them), and one kernel reorders them into bricks there (on the
        # host, a transposed copy would be a second host copy and single-threaded). Beyond the
        # padded grid the bricks hold edge copies, which no lookup reads.
        per_word = 4 // itemsize
        bits = 32 // per_word
        Zp, Yp, Xp = shape
        w = dr.arange(mi.UInt32, B**3 * nb[0] * nb[1] * nb[2] // per_word)
        out = None
        for k in range(per_word):
            j = w * per_word + k  # the element's place in brick order
            b = j >> (3 * _SHIFT)
            bx, by, bz = b % nb[2], (b // nb[2]) % nb[1], b // (nb[2] * nb[1])
            x = dr.minimum(bx * B + (j & (B - 1)), Xp - 1)
            y = dr.minimum(by * B + ((j >> _SHIFT) & (B - 1)), Yp - 1)
            z = dr.minimum(bz * B + ((j >> (2 * _SHIFT)) & (B - 1)), Zp - 1)
            i = (z * Yp + y) * Xp + x  # its place in the rows
            if per_word == 1:
                out = dr.gather(mi.Float, rows, i)
                break
            code = (dr.gather(mi.UInt32, rows, i // per_word) >> ((i % per_word) * bits)) & ((1 << bits) - 1)
            out = code if out is None else out | (code << (k * bits))
        del rows
        self.array = out
        dr.eval(self.array)

    def _fetch(self, idx):
        if self.format != "float16":
            return super()._fetch(idx)
        word = dr.gather(mi.UInt32, self.array, idx >> 1)
        return half_to_float(word >> ((idx & 1) << 4), False)

    def _voxel_index(self, coords):
        return self._term(coords[0], 0) + self._term(coords[1], 1) + self._term(coords[2], 2)

    def _term(self, X, axis: int):
        """The part of a voxel's index that its padded coordinate X along ``axis`` gives."""
        local = X & (BRICK - 1)
        return (X >> _SHIFT) * self.brick_strides[axis] + (local << (_SHIFT * axis) if axis else local)

    def _coords(self, p, axis: int, offsets):
        """Weight and ``{offset: padded coordinate}`` along one axis, as DataLookup reads them."""
        if self.wrap == "clamp":
            # As rcq.volume.lookup._cell: the padding covers offsets -2 to 2 of x0 in [-1, N].
            w, x0 = clamped_cell(p[axis], self.res[axis])
            X0 = mi.UInt32(x0 + float(PAD))
            return w, {o: X0 + o if o >= 0 else X0 - (-o) for o in offsets}
        n = float(self.res[axis])
        x = dr.fma(p[axis], n, -0.5)
        x = dr.select(dr.isfinite(x), x, -0.5)  # a missed ray's point at t = inf reads a valid index
        x0 = dr.floor(x)
        out = {}
        for o in offsets:
            # As DataLookup._wrapped (rcq.volume.lookup).
            i = x0 + float(o)
            period = n if self.wrap == "repeat" else 2.0 * n
            q = i - period * dr.floor(i / period)
            q = dr.select(q < 0.0, q + period, dr.select(q >= period, q - period, q))
            m = q if self.wrap == "repeat" else dr.select(q < n, q, 2.0 * n - 1.0 - q)
            m = dr.clip(m, 0.0, n - 1.0)
            out[o] = mi.UInt32(m + float(PAD))
        return x - x0, out

    def _voxels(self, p, offsets):
        """``(at, w)``: ``at(ix, iy, iz)`` reads the voxel at those offsets (each in ``offsets``) from
        the cell's corner; w the weights."""
        w, terms = [], []
        for axis in range(3):
            wa, X = self._coords(p, axis, offsets)
            w.append(wa)
            terms.append({o: self._term(x, axis) for o, x in X.items()})
        return corner_reader(self._fetch, terms), w

    def eval(self, p):
        """``[v]`` at unit-cube points p, equal to :meth:`DataLookup.eval` bit for bit."""
        at, (fx, fy, fz) = self._voxels(p, (0, 1))
        return [trilinear_at(at, fx, fy, fz)]

    def eval_gradient(self, p):
        """Value and central differences, equal to :meth:`DataLookup.eval_gradient` bit for bit."""
        at, w = self._voxels(p, (-1, 0, 1, 2))
        return _stencil_gradient(at, w, self.res)


class TensorLookup(PackedLookup):
    r"""The lookup of the scene's own float32 tensor (flat, (Z, Y, X) order, as ``mi.traverse`` gives
    ``sigma_t.data``), attached to the AD graph, read in place: no padded copy.

    :meth:`DataLookup.attached` gathers a padded copy of the tensor (an edge padding through an index map),
    and the replay's gathers read that copy; their adjoint scatter-adds into the copy's gradient, whose own
    adjoint (the padding gather's) scatter-adds it into the tensor's: on the MNI grid a 9.5 M-element gather,
    a 38 MB gradient cleared and a 9.5 M-element scatter per gradient. Here each corner's index is a sum of
    one term per axis (as :class:`PackedLookup` forms it, from the same padded coordinates), and a term is
    the coordinate clipped into the grid, :math:`\mathrm{clip}(X - PAD, 0, N - 1)` times the tensor's
    stride: the voxel that the padded copy holds at X (an edge padding copies the nearest border voxel), so
    every value is the padded lookup's bit for bit, and the replay's gathers scatter their adjoint into the
    tensor's gradient directly. The gradient is the same sum per voxel: an interior voxel's terms in the
    same order; a border voxel's, which the padded copy summed per copy first, in another.

    Trilinear only (:class:`PackedLookup`'s reads, every wrap mode); no cells (:meth:`cell`): the replay by
    cells scatters into a padded grid of its own (:meth:`rcq.march.adjoint.Replay.by_cells`)."""

    read_ahead = False

    @classmethod
    def of(cls, array, res, wrap: str = "clamp") -> "TensorLookup":
        """The lookup of ``array`` (``mi.Float``, the grid of ``res`` = (X, Y, Z) flat in (Z, Y, X) order)."""
        X, Y, Z = (int(n) for n in res)
        self = cls.__new__(cls)
        self.wrap, self.format, self.res, self.filter = wrap, "float32", (X, Y, Z), "trilinear"
        self.lo, self.step = 0.0, 1.0
        self.array = array
        # evaluated now (a no-op for the traversed tensor as Mitsuba keeps it), as DataLookup.attached evaluates its
        # copy: a lazy array's first gather in the march would evaluate it while the loop is traced, and with it
        # whatever is scheduled by then (review98)
        dr.eval(self.array)
        self.strides = (1, X, X * Y)
        return self

    def _term(self, X, axis: int):
        n = self.res[axis]
        return (dr.minimum(dr.maximum(X, PAD) - PAD, n - 1)) * self.strides[axis]

    def _fetch(self, idx):
        return dr.gather(mi.Float, self.array, idx, mode=self.reduce_mode)


class CellBricks:
    r"""The replay by cells' view of a row lookup's padded grid in bricks of ``brick``\ :sup:`3` voxels: the
    values and the packed corner array (:meth:`rcq.march.adjoint.Replay.by_cells`) in the same brick order.

    :class:`~rcq.volume.lookup.DataLookup` keeps the padded grid row by row, and the packed corner array of
    the replay (cell c's 8 corner shares at ``8 c + k``) followed the rows: a ray crossing the grid along z
    moved by a whole padded slice (70 x 70 cells of 32 bytes, 157 KB on a 64^3 grid) from one cell to the
    next, so the replay's flushes were a new cache line and page almost every time, in an array of 8 floats
    per padded voxel. Here the places are those of the voxels a cell can touch alone: :func:`_cell` clamps a
    cell's corner to padded coordinates :math:`X_0 \in [P - 1, N + P]` (P = PAD), so its corners lie in
    :math:`[P - 1, N + P + 1]`, N + 3 per axis, stored from :data:`LO` = P - 1 on in bricks of
    ``brick``\ :sup:`3` (x, then y, then z inside a brick; bricks in the same order), a place a sum of one term
    per axis (:meth:`PackedLookup._term`'s rule with this brick's size); cell c's corner k sits at
    ``8 place(c) + k``. On the 64^3 grid in bricks of 4: 68^3 places against the rows' 70^3.

    The values are the row lookup's own (one gather per place from its padded array; the places beyond
    N + P + 1, which no cell reads, hold the last voxel), the weights and the nested lerps the same
    (:func:`_cell`'s clamp, :func:`~rcq.volume.lookup.trilinear_at`'s order, which is
    :func:`~rcq.volume.lookup._trilinear`'s): every value and share is the row lookup's bit for bit, and
    :meth:`corner_sums` adds each voxel's eight shares in the order :func:`rcq.march.adjoint.corner_sums`
    does, into the row lookup's padded layout (a voxel no cell touches gets 0, as there). Float32, clamped,
    trilinear only (what the replay by cells reads)."""

    #: not read one iteration ahead (rcq.march.march.READ_AHEAD): measured slower here, the next cell carried
    #: as loop state (537 -> 666 ops; the replay 0.92 to 0.96 of the rows' against 0.89 without, review139)
    read_ahead = False
    #: the lowest padded coordinate a cell's corner takes (:func:`rcq.volume.lookup._cell`'s clamp at -1)
    LO = PAD - 1

    def __init__(self, rows: DataLookup, brick: int = 4, origin: int = 0):
        if rows.format != "float32" or rows.wrap != "clamp" or rows.filter != "trilinear":
            raise OptionError("CellBricks: a float32 row lookup with wrap 'clamp' and the trilinear filter, not "
                              f"{rows.format} {rows.wrap} {rows.filter}")
        if type(brick) is not int or brick < 1 or brick & (brick - 1):
            raise OptionError(f"CellBricks: brick must be a power of two, a whole number (1, 2, 4, 8, ...), not "
                              f"{brick!r} (VolumeRenderer.cell_brick)")
        if type(origin) is not int or not 0 <= origin < brick:
            raise OptionError(f"CellBricks: origin must be a whole number in [0, brick), not {origin!r}")
        self.rows, self.res, self.brick = rows, rows.res, brick
        #: the bricks' grid shifted by this many places per axis (review160): coordinate c = X - LO sits at
        #: c + origin, so that with ``origin = brick - 1`` the cells of a skip block of 2 bricks (c in [kb + 1,
        #: kb + k], :class:`rcq.march.adjoint.CellSlots`) fill whole bricks; 0 (the default): the layout before
        self.origin = origin
        self.shift = brick.bit_length() - 1
        self.padded = tuple(n + 2 * PAD for n in self.res)  # (X, Y, Z) padded
        #: per axis the corners' coordinates X - LO in [0, N + 2]
        self.extent = tuple(n + 3 for n in self.res)
        nb = self.nb = self._bricks_per_axis(self.res, brick, origin)
        B3 = brick**3
        self.brick_strides = (B3, B3 * nb[0], B3 * nb[0] * nb[1])
        #: places in all (the packed corner array has 8 floats per place)
        self.places = self.places_of(self.res, brick, origin)
        if 8 * self.places >= 2**32:
            raise OptionError(f"CellBricks: the packed corner array of a {'x'.join(map(str, self.res))} grid (8 floats "
                              f"for each of {self.places} places) has more floats than 32-bit indices reach: leave "
                              "VolumeRenderer.packed_cells None (the packet flush only where it pays, never on a grid "
                              "this large) or set it False (eight scalar scatter-adds)")
        j = dr.arange(mi.UInt32, self.places)
        s, m = self.shift, brick - 1
        b = j >> (3 * s)
        PX, PY, PZ = self.padded
        top = [p - 1 - self.LO for p in self.padded]
        o = origin  # (a place below the origin, which no cell takes, holds the first voxel's value)
        x = dr.minimum(dr.maximum((b % nb[0]) * brick + (j & m), o) - o, top[0]) + self.LO
        y = dr.minimum(dr.maximum(((b // nb[0]) % nb[1]) * brick + ((j >> s) & m), o) - o, top[1]) + self.LO
        z = dr.minimum(dr.maximum((b // (nb[0] * nb[1])) * brick + ((j >> (2 * s)) & m), o) - o, top[2]) + self.LO
        self.array = dr.gather(mi.Float, rows.array, (z * PY + y) * PX + x)
        dr.eval(self.array)

    @staticmethod
    def _bricks_per_axis(res, brick: int, origin: int = 0) -> list[int]:
        """Bricks along each axis (x, y, z): the corners' N + 3 coordinates (from ``origin`` on) rounded up to whole
        bricks."""
        return [-(-(int(n) + 3 + origin) // brick) for n in res]

    @classmethod
    def places_of(cls, res, brick: int, origin: int = 0) -> int:
        r"""How many places (8 floats of the packed corner array each) the bricks of ``brick``\ :sup:`3` hold for a
        grid of ``res`` = (X, Y, Z) voxels, as :attr:`places` of one built: known before building it (its values'
        gather over every place, review154)."""
        nb = cls._bricks_per_axis(res, brick, origin)
        return brick**3 * nb[0] * nb[1] * nb[2]

    def _term(self, X, axis: int):
        """The part of a place that the coordinate X - LO (``X``, ``mi.UInt32``) along ``axis`` gives."""
        if self.origin:
            X = X + self.origin
        local = X & (self.brick - 1)
        return (X >> self.shift) * self.brick_strides[axis] + (local << (self.shift * axis) if axis else local)

    def cell(self, p):
        """``(v, place, (fx, fy, fz))`` as :meth:`DataLookup.cell` gives ``(v, base, w)``, with the place of the
        cell's (x0, y0, z0) corner instead of its row index: the same value and weights, bit for bit."""
        w, lo, hi = self.cell_terms(p)
        return self.cell_value(lo, hi, w), lo[0] + lo[1] + lo[2], w

    def cell_terms(self, p):
        """``(w, lo, hi)``: the weights and, per axis, the places' parts of the cell's lower and upper corners
        (:meth:`cell`'s; :class:`rcq.march.adjoint.ZeroBlockCells` reads the value apart from them)."""
        w, lo, hi = [], [], []
        for axis in range(3):
            wa, x0 = clamped_cell(p[axis], self.res[axis])  # as rcq.volume.lookup._cell (NaN, the border clamped)
            w.append(wa)
            X0 = mi.UInt32(x0 + float(PAD - self.LO))  # X0 - LO, in [0, N + 1]
            lo.append(self._term(X0, axis))
            hi.append(self._term(X0 + 1, axis))
        return w, lo, hi

    def cell_value(self, lo, hi, w):
        """The trilinear value of the cell of :meth:`cell_terms`' ``(w, lo, hi)``: its eight gathers."""
        fx, fy, fz = w

        def at(i, j, k):
            return dr.gather(mi.Float, self.array, (hi[0] if i else lo[0]) + (hi[1] if j else lo[1])
                             + (hi[2] if k else lo[2]))

        return trilinear_at(at, fx, fy, fz)

    def corner_sums(self, packed):
        """Per voxel v of the row lookup's padded grid (row order), the sum over the corners k of the packed
        shares of the cell whose corner k it is (``packed[8 place(v - corner k) + k]``, where that cell is one a
        cell index reaches), k in the order of :func:`rcq.volume.lookup.corner_weights`, as
        :func:`rcq.march.adjoint.corner_sums` adds them."""
        PX, PY, PZ = self.padded
        idx = dr.arange(mi.UInt32, PX * PY * PZ)
        total = mi.Float(0.0)
        coords = (idx % PX, (idx // PX) % PY, idx // (PX * PY))
        # per axis and offset o (0, 1): whether the cell's coordinate X - o is one a cell takes, and its term
        axes = []
        for a, X in enumerate(coords):
            top = self.res[a] + PAD
            per = []
            for o in (0, 1):
                c = X - (self.LO + o)  # (wraps below LO: then far above top, refused)
                per.append((c <= top - self.LO, self._term(c, a)))
            axes.append(per)
        for k in range(8):
            bits = (k & 1, (k >> 1) & 1, (k >> 2) & 1)
            (vx, tx), (vy, ty), (vz, tz) = (axes[a][bits[a]] for a in range(3))
            total += dr.gather(mi.Float, packed, (tx + ty + tz) * 8 + k, vx & vy & vz)
        return total


class TensorCells(CellBricks):
    r"""The replay by cells' view of the scene's tensor read in place (review160): :class:`TensorLookup`'s values
    (detached) with :class:`CellBricks`' places for the cells (its bricks' geometry, ``brick`` and ``origin``), and no
    array of its own: no gather of the grid into bricks, no padded copy, so a grid with new data (a fit's step) costs
    nothing here. :meth:`cell` gives ``(v, place, w)`` as :meth:`CellBricks.cell` does: v is :class:`TensorLookup`'s
    (the padded lookup's bits, as the rows' and the bricks' values), the weights and the place those of
    :func:`~rcq.volume.lookup.clamped_cell`'s cell, the same bits. The packed corner array is the caller's
    (:class:`rcq.march.adjoint.CellSlots`: only the bricks that get a slot); :meth:`corner_sums` is not offered.
    ``tensor`` may be the render's own :class:`PackedLookup` instead (its float32 bricks, the same values:
    ``VolumeRenderer.compact_render_reads``, review176): only its reads (``_voxels``) are taken."""

    def __init__(self, tensor: TensorLookup, brick: int = 4, origin: int = 0):
        if tensor.wrap != "clamp" or tensor.filter != "trilinear":
            raise OptionError(f"TensorCells: a tensor lookup with wrap 'clamp' and the trilinear filter, not "
                              f"{tensor.wrap} {tensor.filter}")
        if type(brick) is not int or brick < 1 or brick & (brick - 1) or type(origin) is not int \
                or not 0 <= origin < brick:
            raise OptionError(f"TensorCells: brick must be a power of two and origin in [0, brick), not {brick!r}, "
                              f"{origin!r}")
        self.rows = None
        self.tensor, self.res, self.brick, self.origin = tensor, tensor.res, brick, origin
        self.shift = brick.bit_length() - 1
        self.padded = tuple(n + 2 * PAD for n in self.res)
        self.extent = tuple(n + 3 for n in self.res)
        nb = self.nb = self._bricks_per_axis(self.res, brick, origin)
        B3 = brick**3
        self.brick_strides = (B3, B3 * nb[0], B3 * nb[0] * nb[1])
        self.places = self.places_of(self.res, brick, origin)
        self.array = None

    def cell(self, p):
        at, (fx, fy, fz) = self.tensor._voxels(p, (0, 1))
        place = mi.UInt32(0)
        for axis in range(3):
            _, x0 = clamped_cell(p[axis], self.res[axis])  # (the weights' own cell: the same expression)
            place += self._term(mi.UInt32(x0 + float(PAD - self.LO)), axis)
        return trilinear_at(at, fx, fy, fz), place, [fx, fy, fz]

    def corner_sums(self, packed):
        raise NotImplementedError("TensorCells: the compacted array's sums are rcq.march.adjoint.compact_corner_sums'")
