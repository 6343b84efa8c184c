r"""The trilinear lookup with neighbours packed into one record: fewer gathers per sample.

:class:`rcq.volume.lookup.DataLookup` reads the eight corners of a cell with
eight 32-bit gathers. On a CPU a gather costs about one element per cycle,
whatever the element's width up to 64 bits, so a record per voxel that also
holds its neighbours brings several corners per gather. The records
(measured against each other in ``benchmarks/packing.py``, lookup-only
loops in one run):

* ``float32``: :math:`(v_{x}, v_{x+1})`, one 64-bit word: four gathers per
  lookup, 16 gathers for the gradient stencil (instead of 32); 8 bytes per
  voxel. A 2x2 quad as a 4-wide packet (``dr.gather(Array4f, ...)``), 16
  bytes per voxel, was slower than today's: Dr.Jit's LLVM packet load is one
  vector load per lane and a transpose;
* ``float16``: :math:`(h_{x}, h_{x+1})`, one 32-bit word: four gathers; 4
  bytes per voxel;
* ``uint8``: the 2x2 :math:`(x, y)` quad of codes, one 32-bit word: two
  gathers; 4 bytes per voxel. The whole 2x2x2 cell in one 64-bit word (one
  gather) was slower: decoding eight codes costs more than the gather saves.

The values are those of :class:`~rcq.volume.lookup.DataLookup` bit for bit:
the same stored value per corner, the same weights, the same nested
``lerp`` in the same order. So the images are the same; what changes is the
memory: 8 bytes per voxel for float32 (twice), 4 for float16 (twice) and
uint8 (four times).

Decoding a half without denormals: the half's magnitude bits moved up by 13
places sit in float32's mantissa and (low) exponent field. A normal half
(exponent :math:`e \ge 1`) is then re-biased by adding :math:`112 \cdot 2^{23}`
(127 - 15). A subnormal one, :math:`m\,2^{-24}`, re-biased by :math:`113 \cdot
2^{23}` reads :math:`2^{-14}(1 + m/1024)`, from which :math:`2^{-14}` is
subtracted exactly (Sterbenz). Multiplying the moved bits by
:math:`2^{112}` instead would be shorter but reads float32 denormals, which
the CPU flushes to zero here (measured: errors of :math:`9\cdot10^{-6}`).

Wrap modes. A record holds the voxels at :math:`i` and :math:`i + 1` along a
packed axis, so a pair of corners at offsets :math:`(o, o+1)` is one record
when the two wrapped indices are consecutive in memory:

* ``clamp``: the coordinate is clamped as in DataLookup, and every record is
  a constant offset from the cell's base index (the padding holds the
  border);
* ``repeat``: the index :math:`q = (x_0 + o) \bmod N` starts the record; the
  padding repeats the grid (``numpy.pad(mode="wrap")``), so voxel
  :math:`N` of the padded array is voxel 0;
* ``mirror``: :math:`q = (x_0 + o) \bmod 2N`. For :math:`q < N` the pair is
  :math:`(q, q + 1)`, with the padding's edge copy for :math:`q = N - 1`
  (mirrored :math:`N` is :math:`N - 1`). For :math:`q \ge N` the pair is
  the reflected :math:`(r, r - 1)`, :math:`r = 2N - 1 - q`: the record
  starting at :math:`r - 1 = 2N - 2 - q \ge -1`, its two values swapped.

Unpacked axes are indexed per corner as in DataLookup.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.volume.lookup import PAD, STENCIL, DataLookup, _lerp, _stencil_gradient

#: (span along x, span along y) of one record, by storage format
SPANS = {"float32": (2, 1), "float16": (2, 1), "uint8": (2, 2)}


def half_to_float(w, high: bool, signed: bool = True):
    """The half in the low (``high`` False) or high 16 bits of the UInt32 ``w``, as an exact float32."""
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


def _shifted(a: np.ndarray, k: int) -> np.ndarray:
    """``a`` moved back by k elements (``out[i] = a[i + k]``), the last k from its last element."""
    out = np.empty_like(a)
    out[:a.size - k] = a[k:]
    out[a.size - k:] = a[-1]
    return out


def cover(needed, span, limits=(-1, 2)):
    """Record starts (ox, oy, oz) that cover the voxel offsets ``needed``, few of them (greedy),
    each record's voxels inside ``limits`` on every packed axis. Plain Python, at trace time."""
    sx, sy = span
    left = set(needed)
    lo, hi = limits
    starts = []
    while left:
        best = None
        for ox, oy, oz in sorted(left):
            for cx in range(ox - sx + 1, ox + 1):
                for cy in range(oy - sy + 1, oy + 1):
                    if cx < lo or cx + sx - 1 > hi or (sy > 1 and (cy < lo or cy + sy - 1 > hi)):
                        continue
                    got = {(cx + a, cy + b, oz) for a in range(sx) for b in range(sy)} & left
                    if best is None or len(got) > len(best[1]):
                        best = ((cx, cy, oz), got)
        starts.append(best[0])
        left -= best[1]
    return starts


class PackedLookup(DataLookup):
    """:class:`~rcq.volume.lookup.DataLookup` with each voxel's record holding its x (and for
    uint8 y) neighbours: same values, fewer gathers. Not for differentiation (the records are
    built on the host)."""

    def _store(self, padded: np.ndarray) -> None:
        self.span = SPANS[self.format]
        if self.wrap == "repeat":
            # The padding repeats the grid, so that a record's neighbour beyond the last voxel is voxel 0.
            inner = padded[PAD:-PAD, PAD:-PAD, PAD:-PAD]
            padded = np.pad(inner, PAD, mode="wrap")
        flat = padded.ravel()
        sy = self.strides[1]
        self.signed = bool(np.signbit(flat).any()) if self.format == "float16" else True
        if self.format == "float32":
            rec = np.stack([flat, _shifted(flat, 1)], -1)
            self.array = mi.UInt64(np.ascontiguousarray(rec).view(np.uint64).ravel())
        elif self.format == "float16":
            rec = np.stack([flat, _shifted(flat, 1)], -1)
            self.array = mi.UInt32(np.ascontiguousarray(rec).view(np.uint32).ravel())
        else:
            rec = np.stack([flat, _shifted(flat, 1), _shifted(flat, sy), _shifted(flat, sy + 1)], -1)
            self.array = mi.UInt32(np.ascontiguousarray(rec).view(np.uint32).ravel())
        del rec

    # -- kernel -------------------------------------------------------------
    def _record(self, idx):
        """The values of the record at idx, in the order (x, y) = (0, 0), (1, 0)[, (0, 1), (1, 1)]."""
        if self.format == "float32":
            q = dr.gather(mi.UInt64, self.array, idx)
            return [dr.reinterpret_array(mi.Float, mi.UInt32(q)),
                    dr.reinterpret_array(mi.Float, mi.UInt32(q >> 32))]
        w = dr.gather(mi.UInt32, self.array, idx)
        if self.format == "float16":
            return [half_to_float(w, False, self.signed), half_to_float(w, True, self.signed)]
        return [dr.fma(mi.Float(c), self.step, self.lo)
                for c in (w & 0xFF, (w >> 8) & 0xFF, (w >> 16) & 0xFF, w >> 24)]

    def _fetch(self, idx):
        return self._record(idx)[0]

    def _axis(self, p, axis: int, starts, packed: bool):
        """Weight and ``{offset: (index term, reversed)}`` for the wrap modes along one axis."""
        n = float(self.res[axis])
        x = dr.fma(p[axis], n, -0.5)
        x = dr.select(dr.isfinite(x), x, -0.5)  # a missed ray's point at t = inf reads a valid index
        x0 = dr.floor(x)
        out = {}
        for o in starts:
            i = x0 + float(o)
            period = n if self.wrap == "repeat" else 2.0 * n
            q = i - period * dr.floor(i / period)
            # The vectorised division may round i / period across an integer: one period back.
            q = dr.select(q < 0.0, q + period, dr.select(q >= period, q - period, q))
            rev = None
            if self.wrap == "repeat":
                m = q
            elif packed:
                rev = q >= n
                m = dr.select(rev, 2.0 * n - 2.0 - q, q)  # the reflected pair's lower voxel, >= -1
            else:
                m = dr.select(q < n, q, 2.0 * n - 1.0 - q)
            m = dr.clip(m, -1.0 if packed else 0.0, n - 1.0)
            out[o] = (mi.UInt32(m + float(PAD)) * self.strides[axis], rev)
        return x - x0, out

    def _voxels(self, p, needed):
        """``(at, w)``: ``at(ix, iy, iz)`` is the voxel at that offset from the cell's corner, for the
        offsets ``needed``, read by as few records as :func:`cover` finds; w the weights."""
        sx, sy = self.span
        starts = cover(needed, self.span)
        got = {}
        if self.wrap == "clamp":
            base, w = self._cell(p)
            S = self.strides
            index = {s: base + ((s[0] * S[0] + s[1] * S[1] + s[2] * S[2]) & 0xFFFFFFFF) for s in starts}
            rev = {s: (None, None) for s in starts}
        else:
            w, terms = [], []
            for axis in range(3):
                wa, t = self._axis(p, axis, sorted({s[axis] for s in starts}),
                                   packed=axis == 0 or (axis == 1 and sy > 1))
                w.append(wa)
                terms.append(t)
            index = {s: terms[0][s[0]][0] + terms[1][s[1]][0] + terms[2][s[2]][0] for s in starts}
            rev = {s: (terms[0][s[0]][1], terms[1][s[1]][1]) for s in starts}
        for s in starts:
            vals = self._record(index[s])
            rx, ry = rev[s]
            rows = [vals[b * sx:(b + 1) * sx] for b in range(sy)]
            if rx is not None:
                rows = [[dr.select(rx, r[1], r[0]), dr.select(rx, r[0], r[1])] for r in rows]
            if ry is not None and sy > 1:
                rows = [[dr.select(ry, rows[1][a], rows[0][a]) for a in range(sx)],
                        [dr.select(ry, rows[0][a], rows[1][a]) for a in range(sx)]]
            for b in range(sy):
                for a in range(sx):
                    got.setdefault((s[0] + a, s[1] + b, s[2]), rows[b][a])

        def at(ix, iy, iz):
            return got[(ix, iy, iz)]

        return at, w

    def eval(self, p):
        """``[v]`` at unit-cube points p, equal to :meth:`DataLookup.eval` bit for bit."""
        at, (fx, fy, fz) = self._voxels(p, [(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        c00 = _lerp(at(0, 0, 0), at(1, 0, 0), fx)
        c10 = _lerp(at(0, 1, 0), at(1, 1, 0), fx)
        c01 = _lerp(at(0, 0, 1), at(1, 0, 1), fx)
        c11 = _lerp(at(0, 1, 1), at(1, 1, 1), fx)
        return [_lerp(_lerp(c00, c10, fy), _lerp(c01, c11, fy), fz)]

    def eval_gradient(self, p):
        """Value and central differences, equal to :meth:`DataLookup.eval_gradient` bit for bit."""
        at, w = self._voxels(p, STENCIL)
        return _stencil_gradient(at, w, self.res)
