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
