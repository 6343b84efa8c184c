"""Finding libLLVM: versions from names, and the choice among candidates."""

import os

from rcq import backend


def test_versions_from_names():
    assert backend.llvm_version_of("/x/libLLVM-19.so") == 19
    assert backend.llvm_version_of("/x/libLLVM.so.19.1") == 19
    assert backend.llvm_version_of("/x/libLLVM-14.0.6.so.1") == 14
    assert backend.llvm_version_of("/x/libLLVM-15.so.1") == 15
    assert backend.llvm_version_of("/x/libfoo.so") is None


def test_newest_usable_is_chosen(tmp_path):
    for name in ("libLLVM-14.so.1", "libLLVM-15.so.1", "libLLVM.so.19.1", "libLLVM-17.so"):
        (tmp_path / name).write_bytes(b"")
    path, rejected = backend.find_libllvm((str(tmp_path / "libLLVM*.so*"),))
    assert os.path.basename(path) == "libLLVM.so.19.1"
    assert len(rejected) == 2 and all("version 1" in r for r in rejected)


def test_none_usable(tmp_path):
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"")
    path, rejected = backend.find_libllvm((str(tmp_path / "libLLVM*.so*"),))
    assert path is None and "version 15" in rejected[0]


def _misaligned(values, offset: int):
    """A NumPy view of ``values`` (float32) starting ``offset`` bytes past a 64-byte boundary."""
    import numpy as np

    buf = np.empty(values.nbytes + 128, np.uint8)
    start = (-buf.ctypes.data) % 64 + offset
    view = buf[start:start + values.nbytes].view(np.float32)
    view[:] = values
    assert view.ctypes.data % 64 == offset
    return view


def test_device_array_gathers_packets_wherever_numpy_put_the_values():
    """Dr.Jit's LLVM backend maps a NumPy array's memory and gathers four adjacent values as one packet
    only where it starts on a 64-byte boundary: ``mi.Float(values)`` at another address traces a different
    kernel (separate gathers), so where NumPy allocated a TF's segment table chose the kernel (the 64-point
    TF render's kernel reuse failed at random: tests/optics/test_transfer_search.py). ``device_array``
    gives the packet gather and the same kernel at every offset, and the same values."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    values = np.arange(64, dtype=np.float32) * 0.25 - 3.0

    def kernel(arr):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history()
            v = dr.gather(mi.Vector4f, arr, dr.arange(mi.UInt32, 16))
            dr.eval(v)
            k = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT][-1]
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        return k["hash"], "gather_4x" in k["ir"].getvalue(), np.array(v)

    got = [kernel(backend.device_array(mi.Float, _misaligned(values, off))) for off in (0, 4, 16, 32, 60)]
    assert all(g[0] == got[0][0] and g[1] for g in got)
    for g in got:
        np.testing.assert_array_equal(g[2], values[:64].reshape(16, 4).T)
    plain = [kernel(mi.Float(_misaligned(values, off))) for off in (0, 4)]
    assert plain[0][1] and not plain[1][1] and plain[0][0] != plain[1][0]  # what the helper prevents
