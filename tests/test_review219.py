"""review219: the throughput frame's fixed and per-sample parts (issue 19); review207's apron bricks removed.

Review207 left ``rcq.volume.packed.APRON`` in the code, switched off: each 8^3 brick stored with its cells' far
corners, 9^3 voxels, so that the trilinear lookup took each axis's brick term once (419 -> 404 instructions a
sample), at (9/8)^3 = 1.42 times the grid's memory (a float32 render's peak 4.20 -> 6.04 bytes a voxel). Review219
timed it against the shipped bricks in five alternated A/B runs of 61 to 81 rounds (``benchmarks/review207_body.py``
and ``benchmarks/review219_ab.py``; BENCHMARKS.md, "review219"): frame 0.987, 1.032, 0.988, 0.994 and 1.014 of the
shipped bricks' time against A/A runs of 1.002, 1.013, 0.987, 0.971 and 0.982; the march kernel 0.987, 1.020,
0.985, 1.017 and 1.023 against 1.001, 1.012, 1.006, 1.021 and 0.990. No win the machine resolves, for 1.42 times
the memory: the path is deleted and the bricks are stored as before review207, with shifts and masks again.
"""

from __future__ import annotations

import importlib

import drjit as dr
import mitsuba as mi
import numpy as np


def test_bricks_hold_no_apron(rng):
    """A user stores a 19 x 21 x 18 float32 grid (padded by 3 a side: 25 x 27 x 24, in 4 x 4 x 3 bricks of 8^3,
    the last ones cut): the device array holds exactly 8^3 voxels a brick, 4 * 4 * 3 * 512 = 24576 words, the
    rows' 16200 rounded up to whole bricks, not the apron's 9^3 a brick (34992 words, 1.42 times). Each word is
    the padded voxel its brick index names (brick (bx, by, bz) at local (i, j, k), i, j, k in 0..7, holds voxel
    (8 bx + i, 8 by + j, 8 bz + k) clipped to the padded grid), written here from that formula, not read from the
    lookup's strides. Fails with the apron on (review207's code with APRON True: 34992 words)."""
    from rcq.volume.lookup import PAD
    from rcq.volume.packed import BRICK, PackedLookup

    packed = importlib.import_module("rcq.volume.packed")
    assert not hasattr(packed, "APRON")
    data = rng.uniform(0, 1, (18, 21, 19)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0  # (exact ends: the edge copies of the padding hold them)
    lut = PackedLookup(data, "float32")
    padded = np.pad(data, PAD, mode="edge")
    Zp, Yp, Xp = padded.shape
    assert (Zp, Yp, Xp) == (24, 27, 25) and BRICK == 8
    assert lut.bricks == (4, 4, 3)
    words = np.array(lut.array)
    assert words.size == 4 * 4 * 3 * 512 == 24576
    j = np.arange(words.size)
    b, r = j // 512, j % 512
    x = np.minimum((b % 4) * 8 + r % 8, Xp - 1)
    y = np.minimum((b // 4 % 4) * 8 + r // 8 % 8, Yp - 1)
    z = np.minimum((b // 16) * 8 + r // 64, Zp - 1)
    np.testing.assert_array_equal(words, padded[z, y, x])


def test_bricked_lookup_is_the_rows_lookup_at_brick_edges(rng):
    """The lookup from the bricks equals the row-by-row DataLookup bit for bit (the images are the same) at the
    points where a cell's far corners lie in the next brick (padded X0 = 7 and 15 on every axis: p n - 0.5 in [4, 5)
    and [12, 13)), which is what the apron had changed, at exact voxel centres and at the box's corners."""
    from rcq.volume.lookup import DataLookup
    from rcq.volume.packed import PackedLookup

    data = rng.uniform(0, 1, (18, 21, 19)).astype(np.float32)
    res = np.array([19, 21, 18], dtype=np.float64)
    edge = (rng.choice([4.0, 12.0], (2000, 3)) + rng.uniform(0, 1, (2000, 3)) + 0.5) / res
    centres = (rng.integers(0, 18, (500, 3)) + 0.5) / res
    p_np = np.concatenate([edge, centres, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]]).astype(np.float32)
    p = mi.Point3f(*(mi.Float(p_np[:, i]) for i in range(3)))
    want = np.array(DataLookup(data, "float32").eval(p)[0])
    got = np.array(PackedLookup(data, "float32").eval(p)[0])
    assert np.unique(want).size > 1000
    np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))
    dr.sync_thread()


def _misaligned(a: np.ndarray) -> np.ndarray:
    """A copy of ``a`` (uint32) that starts 4 bytes past a 64-byte boundary: where NumPy may allocate it."""
    buf = np.empty(a.size + 32, np.uint32)
    start = ((4 - buf.ctypes.data) % 64) // 4
    view = buf[start:start + a.size]
    view[...] = a
    assert view.ctypes.data % 64 == 4
    return view


def _tiled_march_ir(data, monkeypatch, aligned: bool):
    """(image, the tiled render's march and splat kernels' IR) of a 20 x 13 render, every render tiled
    (``tile_lanes_min`` 1), the permutation handed over from misaligned NumPy memory."""
    import rcq.renderer as R
    from tests.conftest import grid_scene

    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear",
             "tf_points": "0 0 0 0 0; 0.5 1 0.5 0 0.4; 1 0 0.5 1 0.9"}
    scene = mi.load_dict(grid_scene(data, integrator=integ, res=(20, 13)))
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(R, "TILES_ALIGNED", aligned)
    tiles = R._tile_lanes
    monkeypatch.setattr(R, "_tile_lanes", lambda *a: _misaligned(tiles(*a)))
    renderer.__dict__.pop("_lane_tiles", None)  # (review221: a cache keyed by film and spp)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        irs = [k.get("ir") for k in dr.kernel_history((dr.KernelType.JIT,))]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
    return np.array(img), irs


def test_tiles_permutation_is_read_aligned(rng, monkeypatch, one_thread):
    """A user renders a tiled frame (review194's tiles): Dr.Jit maps the permutation's NumPy memory and marks a
    vector load of it ``align 1`` unless it starts on 64 bytes, so the march kernel's and the splat's IR, and
    their hashes, depended on where NumPy had allocated the permutation: the throughput frame's march kernel had
    two hashes, one in 4 of 11 processes, its splat in 2 of 11, and a process whose variant was not in the kernel
    cache compiled it again. Now (``rcq.renderer.TILES_ALIGNED``) the permutation and its inverse are 64-byte
    aligned copies: from NumPy memory 4 bytes past a boundary, every vector load of 32-bit lanes in the tiled
    kernels is ``align 64`` (``align 32`` for AVX2's 8 lanes), and the image is the one before bit for bit. Fails
    with TILES_ALIGNED off (the march kernel's load of the permutation ``align 1``)."""
    data = rng.uniform(0.0, 1.0, (9, 10, 11)).astype(np.float32)
    data[:, :, :3] = 0.0  # (an empty slab: the walk skips it)
    img, irs = _tiled_march_ir(data, monkeypatch, True)
    before, irs_before = _tiled_march_ir(data, monkeypatch, False)
    np.testing.assert_array_equal(img, before)
    assert np.abs(img).max() > 0

    def loads(ir_list):
        # (each kernel's vector loads of 32-bit lanes, <W x i32>: W is 16 on AVX-512, 8 on AVX2; Dr.Jit marks an
        # aligned one with its own width in bytes, 4 W: align 64 on AVX-512, align 32 on AVX2, the session-32
        # fresh clone's AMD EPYC, where the test looked for <16 x i32> alone and found none)
        import re
        return [(int(w), int(a)) for ir in ir_list if "rcq_march" in ir
                for w, a in re.findall(r"load <(\d+) x i32>, ptr %\w+, align (\d+)", ir)]

    widths = {w for w, _ in loads(irs)}
    assert len(widths) == 1 and widths <= {4, 8, 16}, widths
    (width,) = widths
    assert loads(irs) and {a for _, a in loads(irs)} == {4 * width}
    assert (width, 1) in loads(irs_before)  # (the twin: the misaligned permutation does show in the IR before)
