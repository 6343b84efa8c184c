"""review308: the default test run's time (the brief: about 10 minutes on CI's 2 cores; 22:23 measured there).

A test author built a replay's rays as ``mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), ...)`` (test_review167's,
181's and 245's helpers, which 188, 241 and 260 take): Dr.Jit's LLVM backend maps the rows of that one NumPy array
instead of copying them and traces a mapped input's loads as aligned (``align 64``) or not (``align 1``) by where the
row starts. Row 1 of 40 rays starts 160 bytes in (never aligned), rows 0 and 2 as NumPy placed the copy: the replay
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


def test_the_columns_trace_the_kernel_of_dr_jits_own_arrays_wherever_numpy_put_them():
    """40 points (row 1 of the old transposed copy 160 bytes past row 0: unaligned for every placement) given as
    views at byte offsets 0, 4, 8 and 12 of one buffer: each ``_columns`` point array gives the kernel hash of the
    same arithmetic on Dr.Jit's own (aligned) arrays of the same width, the one kernel a replay reuses. The old
    ``mi.Point3f(*o.T.astype(np.float32))`` gives another hash for every offset (row 1's ``align 1`` loads): checked
    here as well, so that the reference is not blind to the alignment."""
    n = 40
    own = mi.Point3f(*(dr.arange(mi.Float, n) + float(k) for k in range(3)))
    dr.eval(own)
    ref = _hash(own)
    buf = np.arange(3 * n + 16, dtype=np.float32)
    for off in range(4):
        o = buf[off:off + 3 * n].reshape(n, 3)
        assert _hash(_columns(mi.Point3f, o)) == ref, off
        assert np.array_equal(np.array(_columns(mi.Point3f, o)), o.T)  # the same values, in the same order
        assert _hash(mi.Point3f(*o.T.astype(np.float32))) != ref, off
