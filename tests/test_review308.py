"""review308: the default test run's time (the brief: about 10 minutes on CI's 2 cores; 22:23 measured there).

A test author built a replay's rays as ``mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), ...)`` (test_review167's,
181's and 245's helpers, which 188, 241 and 260 take): Dr.Jit's LLVM backend maps the rows of that one NumPy array
instead of copying them and traces a mapped input's loads as aligned (``align 64``) or not (``align 1``) by where the
row starts (session 35: the rows of ``o.T.astype`` are strided, each copied on its own to memory NumPy's allocator
places on a 16-byte boundary, so each row lands on a packet's boundary or not by chance: see the test): the replay
kernel of the same rays (14111 operations on review188's two media) hashed differently from one call to the next and
LLVM built it afresh each time: a two-media shadow gradient 14 to 25 s, loaded (load 14-16), of which 6 to 13 s the
build. With ``_columns`` (each column copied to 64-byte aligned memory, :func:`rcq.backend.device_array`) the second
and later gradients reuse the kernel: 2.3 s (BENCHMARKS.md, "review308").
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from tests.test_review167 import _columns


def _hash(p):
    """The hash of the one kernel that evaluates ``p.x * p.y + p.z`` (a fresh expression: no earlier result)."""
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history()  # (cleared)
        dr.eval(p.x * p.y + p.z)
        (launch,) = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    return launch["hash"]


def _placed(values, at):
    """A contiguous float32 copy of ``values`` whose first element lies ``at`` bytes past a 128-byte boundary (a
    multiple of 4 below 128): memory Dr.Jit maps as it is (a contiguous float32 row is not copied), placed on
    purpose."""
    raw = np.zeros(values.size + 32, np.float32)
    start = ((at - raw.ctypes.data) % 128) // 4
    row = raw[start:start + values.size]
    row[:] = values
    assert row.ctypes.data % 128 == at
    return row


def _starts(p):
    """Where each component of ``p`` starts in memory (the mapped NumPy copy's address, read through DLPack)."""
    return [np.from_dlpack(p[i]).ctypes.data for i in range(3)]


def test_the_columns_trace_the_kernel_of_dr_jits_own_arrays_wherever_numpy_put_them():
    """40 points given as views at byte offsets 0, 4, 8 and 12 of one buffer: each ``_columns`` point array gives
    the kernel hash of the same arithmetic on Dr.Jit's own (aligned) arrays of the same width, the one kernel a
    replay reuses. The control, that the reference is not blind to the alignment: the same rows mapped from NumPy
    memory placed 4 bytes past a 64-byte boundary (off any packet's boundary: Dr.Jit marks a mapped row's loads
    ``align 1`` unless it starts on a multiple of its packet, vector width x 4 bytes: 32 on AVX2, 64 on AVX-512)
    give another hash, and placed on the boundary the reference's own.

    The old ``mi.Point3f(*o.T.astype(np.float32))`` gives the reference's hash exactly where all three of its rows
    happen to start on a packet's boundary, another elsewhere. Its rows are strided (``astype`` keeps ``o.T``'s
    layout, 12 bytes between a row's elements), so each is copied on its own into memory from NumPy's allocator,
    16-byte aligned: on a 32-byte boundary by chance. Session 34's cold fresh clone (xdist, another heap) failed
    the old control here, ``assert hash(old) != ref``, with equal hashes at offset 0. In one process whose heap
    other arrays of about 160 bytes churn (session 35, two churns), 4 of 1600 and 52 of 1200 such copies hashed
    equal to the reference, each exactly where all three rows had landed on a 32-byte boundary (2800 of 2800
    agreed with the relation asserted last here). So that control was no premise; the placed rows are one."""
    from tests.conftest import llvm_target

    n = 40
    own = mi.Point3f(*(dr.arange(mi.Float, n) + float(k) for k in range(3)))
    dr.eval(own)
    ref = _hash(own)
    packet = 4 * (llvm_target() or (0, 0, 16))[2]  # bytes of one packet of float32 lanes
    values = [np.arange(n, dtype=np.float32) + k for k in range(3)]
    for at, same in ((4, False), (0, True), (packet, True), (packet // 2, False)):
        rows = [_placed(v, at) for v in values]
        p = mi.Point3f(*rows)
        assert _starts(p) == [r.ctypes.data for r in rows], at  # mapped where placed, not copied
        assert (_hash(p) == ref) == same, (at, packet)
    buf = np.arange(3 * n + 16, dtype=np.float32)
    for off in range(4):
        o = buf[off:off + 3 * n].reshape(n, 3)
        assert _hash(_columns(mi.Point3f, o)) == ref, off
        assert np.array_equal(np.array(_columns(mi.Point3f, o)), o.T)  # the same values, in the same order
        old = mi.Point3f(*o.T.astype(np.float32))
        assert (_hash(old) == ref) == all(a % packet == 0 for a in _starts(old)), (off, _starts(old), packet)
