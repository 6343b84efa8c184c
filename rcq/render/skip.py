"""Empty-space skipping over blocks of voxels.

The grid is cut into blocks of k^3 voxels (k = 8). A block is *empty* when no
point inside it can have a nonzero opacity: the trilinear interpolant at a
point of block b reads the voxels of b and one voxel beyond it on every
side, and lies between their minimum and maximum (widened by float32
rounding). Those are bounded by the extrema of b and its 26 neighbouring
blocks (conservative, and cheap to compute), so the block is empty when

* post: the TF's largest opacity over that value range is 0;
* pre: the largest pre-classified opacity over those voxels is 0;
* physical: the largest extinction over those voxels is at most 0.

A sample inside an empty block contributes exactly nothing (optical depth 0,
so no colour and no change of T, also in fixed point), so skipping the
segments whose samples lie in it changes no bit of the image: the march
jumps from a sample in an empty block to the first segment whose sample lies
beyond the block's exit. ``pre``-integrated segments span two samples and are
not skipped. The block flags are rebuilt with the TF or the data.
"""

from __future__ import annotations

import json

import drjit as dr
import mitsuba as mi
import numpy as np

from .volume import Grid

BLOCK = 8


def _block_extrema(values: np.ndarray, k: int):
    """Per-block bounds on the values within each block plus one voxel around it.

    The exact extrema of each block (a reshape), then the extrema over the
    block and its 26 neighbours: a superset of the one-voxel border, so the
    bounds are conservative, and cheap (no filter over the full grid).
    """
    from scipy import ndimage

    Z, Y, X = values.shape
    BZ, BY, BX = -(-Z // k), -(-Y // k), -(-X // k)
    pad = ((0, BZ * k - Z), (0, BY * k - Y), (0, BX * k - X))
    blocks = np.pad(values, pad, mode="edge").reshape(BZ, k, BY, k, BX, k)
    mn, mx = blocks.min(axis=(1, 3, 5)), blocks.max(axis=(1, 3, 5))
    return (ndimage.minimum_filter(mn, size=3, mode="nearest"),
            ndimage.maximum_filter(mx, size=3, mode="nearest"))


def empty_blocks(grid: Grid, opts, lights=(), view=(0.0, 0.0, 1.0), k: int = BLOCK) -> np.ndarray:
    """(BZ, BY, BX) bool: blocks where every sample has zero opacity."""
    if opts.tf is None:
        _, mx = _block_extrema(grid.data.astype(np.float64), k)
        return mx * grid.scale <= 0.0
    if opts.order == "pre":
        from .classify import classified_texture

        tex = classified_texture(grid, opts, lights, view)
        alpha = np.array(tex.tensor(), dtype=np.float64)[..., 3]
        _, mx = _block_extrema(alpha, k)
        return mx <= 0.0
    mn, mx = _block_extrema(grid.data.astype(np.float64), k)
    # float32 interpolation of values in [mn, mx] stays within a few ulps of
    # that range; a block of equal values (zeros, typically) interpolates exactly.
    margin = 5e-7 * np.maximum(np.abs(mx), np.abs(mn))
    lo, hi = mn - margin, mx + margin
    out = np.zeros(mn.shape, bool)
    for idx in np.ndindex(mn.shape):
        out[idx] = opts.tf.max_alpha_in(float(lo[idx]), float(hi[idx])) <= 0.0
    return out


class Skipper:
    """Block lookup and block exit/entry along rays, for the recorded march."""

    def __init__(self, empty: np.ndarray, resolution, k: int = BLOCK):
        self.k = k
        self.nb = empty.shape[::-1]  # (BX, BY, BZ)
        self.res = resolution  # (X, Y, Z)
        self.flags = mi.Float(empty.astype(np.float32).ravel())
        self.fraction = float(empty.mean())

    def block(self, p):
        """Block indices (as floats) of unit-cube points p."""
        return [dr.clip(dr.floor(p[i] * (self.res[i] / self.k)), 0.0, self.nb[i] - 1.0) for i in range(3)]

    def empty(self, blk):
        bx, by, bz = (mi.UInt32(v) for v in blk)
        idx = (bz * self.nb[1] + by) * self.nb[0] + bx
        return dr.gather(mi.Float, self.flags, idx) > 0.5

    def crossing(self, blk, a, b, leaving: bool):
        """t where the ray a + t b leaves (or, backwards, enters) block blk."""
        t = mi.Float(dr.inf) if leaving else mi.Float(-dr.inf)
        for i in range(3):
            lo = blk[i] * (self.k / self.res[i])
            hi = dr.minimum((blk[i] + 1.0) * (self.k / self.res[i]), 1.0)
            flat = b[i] == 0.0
            inv = dr.rcp(dr.select(flat, 1.0, b[i]))
            t_lo, t_hi = (lo - a[i]) * inv, (hi - a[i]) * inv
            if leaving:
                t_i = dr.select(flat, dr.inf, dr.maximum(t_lo, t_hi))
                t = dr.minimum(t, t_i)
            else:
                t_i = dr.select(flat, -dr.inf, dr.minimum(t_lo, t_hi))
                t = dr.maximum(t, t_i)
        return t


def skipper_for(grid: Grid, opts, lights, view, cache: dict):
    key = json.dumps([None if opts.tf is None else opts.tf.to_json(), opts.order, opts.interpolation,
                      opts.shading, opts.storage_bits, opts.alpha_encoding, [repr(li) for li in lights],
                      list(view), grid.scale])
    if key not in cache:
        cache.clear()
        cache[key] = Skipper(empty_blocks(grid, opts, lights, view), grid.resolution)
    return cache[key]
