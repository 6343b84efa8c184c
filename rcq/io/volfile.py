"""Mitsuba's binary ``.vol`` grid format: writing and checking.

Layout (little endian): ``b"VOL"``, version byte 3, int32 encoding (1 =
float32), int32 xres, yres, zres, int32 channels, six float32 bounding-box
numbers (ignored by Mitsuba 3, which places the grid with ``to_world``), then
``xres*yres*zres*channels`` float32 values, x fastest, then y, then z, the
channels interleaved.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from rcq.errors import SceneError

HEADER = struct.Struct("<3sBiiiii6f")


def _header(shape) -> bytes:
    """The .vol header :func:`write_vol` writes for a (Z, Y, X, C) array: float32, the unit box."""
    z, y, x, c = shape
    return HEADER.pack(b"VOL", 3, 1, x, y, z, c, 0, 0, 0, 1, 1, 1)


def vol_digest(data: np.ndarray) -> str:
    """SHA-256 of the file :func:`write_vol` writes for a (Z, Y, X) array, without writing it (in pieces of
    float32 z-slices: no float32 copy of the whole array)."""
    import hashlib

    arr = np.asarray(data)
    h = hashlib.sha256(_header(arr.shape + (1,)))
    step = max(1, (1 << 24) // max(1, arr[0].size if arr.shape[0] else 1))
    for z0 in range(0, arr.shape[0], step):
        h.update(memoryview(np.ascontiguousarray(arr[z0:z0 + step], dtype=np.float32)).cast("B"))
    return h.hexdigest()


def write_vol(path: str, data: np.ndarray) -> None:
    """Write a (Z, Y, X) or (Z, Y, X, C) array as a float32 ``.vol`` file, atomically."""
    arr = np.asarray(data, dtype=np.float32)
    if arr.ndim == 3:
        arr = arr[..., None]
    if arr.ndim != 4:
        raise ValueError(f"write_vol: data must be (Z, Y, X) or (Z, Y, X, C), got {arr.shape}")
    header = _header(arr.shape)
    if os.path.isdir(path):
        raise SceneError(f"cannot write {path!r}: a folder of that name is in the way; remove it or give -o "
                         "another name")
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as fh:
            fh.write(header)
            fh.write(memoryview(np.ascontiguousarray(arr)).cast("B"))  # the array's own bytes, not a copy
        os.replace(tmp, path)
    finally:  # a failed write (disk full) leaves no stray file beside the user's
        if os.path.exists(tmp):
            os.unlink(tmp)


#: What a render of a float32 grid needs per voxel at its peak, the least of any order (``order="pre"``'s RGBA
#: grid is checked when it is made): Mitsuba's float32 grid (4 bytes; reading a .vol it holds two for a
#: moment, 8.1 to 8.2 bytes per voxel at that peak) and what rcq adds (rcq.volume.grid.GRID_BYTES: since
#: review70 rcq reads Mitsuba's grid in place on LLVM, with no host copy of its own), plus
#: :data:`RENDER_BYTES`. Measured (review74, benchmarks/memory_estimates.py, LLVM, post, float32, VmHWM): the
#: peak over the memory before loading 8.32 bytes per voxel + 21 MiB (256^3: 154 MiB, 384^3: 470 MiB); a
#: scan's render (its float32 copy, then the same) about 8.5. Before: 16, counting the host copy review70
#: removed (1.8 times the 384^3 peak: refused grids that fitted)
BYTES_PER_VOXEL = 4 + 4.5
#: What a first render adds whatever the grid's size (its kernels' compilation, the film, Dr.Jit's caches):
#: the intercept of the measures at 256^3 and 384^3, 8 to 26 MiB (float32 and float16; uint8 79)
RENDER_BYTES = 20 << 20


def available_memory() -> int | None:
    """The memory rcq's checks before a render compare their estimates with, in bytes (None where unknown):
    the host's MemAvailable (/proc/meminfo) on a CPU variant; on a ``cuda_*`` variant the smaller of it and
    the GPU's free memory (:func:`gpu_free_memory`), since the estimates count Mitsuba's grid and rcq's
    lookup, which live on the GPU there, with rcq's host copy (before, the host's alone: a grid larger than
    the GPU passed the check and failed in Dr.Jit's allocator). The host's alone where the GPU's is unknown."""
    host = host_available_memory()
    if not _on_cuda():
        return host
    gpu = gpu_free_memory()
    if gpu is None:
        return host
    return gpu if host is None else min(host, gpu)


def _on_cuda() -> bool:
    """Whether Mitsuba's variant (if one is set) is a CUDA one."""
    import sys

    mi = sys.modules.get("mitsuba")
    try:
        return bool(mi is not None and (mi.variant() or "").startswith("cuda_"))
    except Exception:  # no variant set yet
        return False


def gpu_free_memory(device: int = 0) -> int | None:
    """Free memory of CUDA device ``device`` (Dr.Jit's default, 0) in bytes, by the driver's cuMemGetInfo
    in its primary context (the one Dr.Jit uses; retained and released here), None where there is no
    driver or a call fails. Dr.Jit 1.5.0 has no query of its own (``dr.detail`` gives the compute capability
    and CUDA version only). Buffers in Dr.Jit's cache count as used (``dr.flush_malloc_cache()`` frees them)."""
    import ctypes

    try:
        lib = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return None
    try:
        dev, ctx = ctypes.c_int(), ctypes.c_void_p()
        free, total = ctypes.c_size_t(), ctypes.c_size_t()
        if lib.cuInit(0) != 0 or lib.cuDeviceGet(ctypes.byref(dev), device) != 0:
            return None
        if lib.cuDevicePrimaryCtxRetain(ctypes.byref(ctx), dev) != 0:
            return None
        try:
            if lib.cuCtxPushCurrent_v2(ctx) != 0:
                return None
            try:
                ok = lib.cuMemGetInfo_v2(ctypes.byref(free), ctypes.byref(total)) == 0
            finally:
                lib.cuCtxPopCurrent_v2(ctypes.byref(ctypes.c_void_p()))
        finally:
            lib.cuDevicePrimaryCtxRelease_v2(dev)
    except (AttributeError, OSError):  # an old driver without these entry points
        return None
    return int(free.value) if ok else None


def host_available_memory() -> int | None:
    """MemAvailable from /proc/meminfo in bytes (None where unknown)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def check_vol(path: str, memory: int | None = None) -> tuple[int, int, int, int]:
    """Check a ``.vol`` file before Mitsuba reads it; returns (x, y, z, channels).

    Refuses, with a SceneError naming the file: a missing file, a header that
    is not Mitsuba's, an encoding other than float32, a size the machine's
    memory cannot hold (with the estimate, before anything is allocated), and
    a file whose length disagrees with its header (truncated, or a header
    that lies).
    """
    if not os.path.isfile(path):
        raise SceneError(f"volume file {path!r} does not exist")
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(HEADER.size)
    if len(head) < HEADER.size:
        raise SceneError(f"volume file {path!r} is truncated: {size} bytes, shorter than a header")
    magic, version, enc, x, y, z, c, *_ = HEADER.unpack(head)
    if magic != b"VOL":
        raise SceneError(f"volume file {path!r} is not a Mitsuba .vol file (version 3)")
    if version != 3:
        raise SceneError(f"volume file {path!r} is not a Mitsuba .vol file (version 3): its version byte is "
                         f"{version}, and Mitsuba 3 reads version 3 only")
    if enc != 1:
        _, _, be_enc, *be_size = struct.unpack(">3sBiiiii", head[:24])
        if be_enc == 1 and min(be_size) > 0:  # a tool that wrote the header in its own (big-endian) order
            raise SceneError(
                f"volume file {path!r}: its header is big-endian (read so: encoding 1, a "
                f"{'x'.join(map(str, be_size))} grid); Mitsuba's .vol is little-endian, header and data: write it "
                "little-endian (e.g. rcq.io.volfile.write_vol(path, data) of a (Z, Y, X) or (Z, Y, X, C) array)")
        known = {2: "float16", 3: "uint8", 4: "quantized directions"}  # Mitsuba 0.6's other encodings
        said = f" ({known[enc]}, a Mitsuba 0.6 encoding)" if enc in known else ""
        raise SceneError(f"volume file {path!r}: encoding {enc}{said} is not supported (only 1 = float32, the "
                         "one Mitsuba 3 reads): convert the data to float32 (e.g. rcq.io.volfile.write_vol)")
    if min(x, y, z, c) <= 0:
        raise SceneError(f"volume file {path!r}: header gives a size of {x}x{y}x{z}x{c}")
    voxels = x * y * z
    need = int(voxels * (BYTES_PER_VOXEL + 4 * (c - 1))) + RENDER_BYTES
    memory = available_memory() if memory is None else memory
    if memory is not None and need > memory:
        raise SceneError(
            f"volume file {path!r}: a {x}x{y}x{z}x{c} grid needs about {need / 2**30:.1f} GiB "
            f"({BYTES_PER_VOXEL:g} bytes per voxel: Mitsuba's grid and rcq's lookup, and "
            f"{RENDER_BYTES >> 20} MiB for the render) but "
            f"{memory / 2**30:.1f} GiB are available; refusing before allocating"
        )
    expected = HEADER.size + 4 * voxels * c
    if size != expected:
        raise SceneError(
            f"volume file {path!r}: header says {x}x{y}x{z}x{c} float32 ({expected} bytes) "
            f"but the file has {size} bytes"
        )
    return x, y, z, c


def channels_equal(data: np.ndarray, block: int = 1 << 22) -> bool:
    """Whether every channel of a (Z, Y, X, C) array equals the first in every voxel (NaN compares unequal:
    refused as channels that differ, before the NaN check could name it), a few z slices at a time (a mask of
    the whole grid was 400 MiB at 512^3 x 3)."""
    z = data.shape[0]
    step = max(1, block // max(1, int(np.prod(data.shape[1:]))))
    return all(np.array_equal(data[k:k + step, ..., 1:], np.broadcast_to(data[k:k + step, ..., :1],
                                                                          data[k:k + step, ..., 1:].shape))
               for k in range(0, z, step))
