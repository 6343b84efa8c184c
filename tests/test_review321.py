"""review321: the test processes generate Dr.Jit's kernels at LLVM's code-generation level None.

What went wrong: the default run took 43:17 on a fresh clone of this 2-core machine (session 32) and CI's 35
minutes, most of it LLVM building kernels (test_review109: 307 s cold, 10 s warm). With review236's O0 pass
pipeline, code generation at Dr.Jit's ``LLVMCodeGenLevelAggressive`` was all of a build left (13.8 of 14.1 s
over test_extent's 106 kernels, thread CPU); at ``LLVMCodeGenLevelNone`` it is 0.38 to 0.41 of that
(BENCHMARKS.md, review321). tests/conftest.py (``llvm_codegen_level``) patches the level Dr.Jit passes to
``LLVMCreateTargetMachine`` before Dr.Jit starts its LLVM backend, in the pytest processes only. These tests
check that no value a test can see changes (a code-generation level chooses instructions and registers; Dr.Jit's
IR has no fast-math flags), that the patch is live (the same kernels' object code is larger at level None: the
fast register allocator spills), and that a wrong level is refused by name.
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

import pytest

from tests import conftest
from tests.test_review236 import CHILD, CONFTEST, assert_same_bits

# (review236's child, which prints the conftest's pipeline and cache and three scenes' images and gradients,
# with the level its conftest left in the calls' immediates)
CHILD_LEVEL = CHILD.replace('out = {"pipeline": c.llvm_pipeline(),',
                            'out = {"level": c.llvm_codegen_level(), "pipeline": c.llvm_pipeline(),', 1)


def _child(tmp_path, name, level):
    env = {k: v for k, v in os.environ.items()
           if k not in ("RCQ_TEST_LLVM_O2", "RCQ_TEST_LLVM_CODEGEN", "DRJIT_CACHE_DIR")}
    env["DRJIT_CACHE_DIR"] = str(tmp_path / name / "cache")  # (empty: this build compiles every kernel)
    # one Dr.Jit thread (session 36): the reverse gradients' sums into the grid take the order the threads reach
    # them: the same build on 2 threads gave 4 different sets of bits in 12 processes (one set in 8 of 8
    # on one thread); the fresh clone's cold run failed test_review321 on 89 of 1728 post entries, 1 ulp each
    env["RCQ_TEST_THREADS"] = "1"
    if level is not None:
        env["RCQ_TEST_LLVM_CODEGEN"] = str(level)
    proc = subprocess.run([sys.executable, "-c", CHILD_LEVEL, CONFTEST], capture_output=True, text=True,
                          env=env, timeout=600, cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _kernels(cache):
    return {os.path.basename(f): os.path.getsize(f) for f in glob.glob(os.path.join(cache, "*.llvm.*"))}


@pytest.mark.skipif(conftest.LLVM_CODEGEN_LEVEL == 3, reason="the code-generation patch is off or did not apply")
def test_level_none_gives_the_same_bits_as_drjits_own_level(tmp_path):
    """Three scenes (post-classified Phong with its opacity AOV, jitter and termination; pre-classified Phong;
    pre-integrated: images and reverse gradients to the grid data) built at level None (the suite's default) and
    at level 3 (Dr.Jit's, ``RCQ_TEST_LLVM_CODEGEN=3``), each in a fresh process with an empty cache of its own:
    equal bit for bit. The patch is live: the first process reports level 0 in both calls' immediates, and the
    kernels both processes built (the same IR, so the same file names) take more bytes at level None (1.37 times
    seen on the demo's 17 kernels: no register allocation worth the name). Fails with the patch missed (the
    level reads 3, the sizes agree)."""
    fast = _child(tmp_path, "cg0", level=None)
    own = _child(tmp_path, "cg3", level=3)
    assert fast["level"] == 0 and own["level"] == 3, (fast["level"], own["level"])
    assert fast["cache"] == str(tmp_path / "cg0" / "cache" / ".drjit-rcq-tests-O0-cg0"), fast["cache"]
    assert own["cache"] == str(tmp_path / "cg3" / "cache" / ".drjit-rcq-tests-O0"), own["cache"]
    a, b = _kernels(fast["cache"]), _kernels(own["cache"])
    both = sorted(set(a) & set(b))
    assert len(both) > 10, (len(a), len(b))
    assert sum(a[k] for k in both) > 1.1 * sum(b[k] for k in both), (sum(a[k] for k in both),
                                                                     sum(b[k] for k in both))
    assert_same_bits(fast, own)


def test_this_process_generates_at_level_none_into_its_own_cache():
    """The pytest process itself: level 0 unless ``RCQ_TEST_LLVM_CODEGEN`` or ``RCQ_TEST_LLVM_O2=1`` says
    otherwise, read back from the calls' immediates; its kernels in a cache named for the level. Once the
    backend has started the level can no longer be set: the call says None and changes nothing."""
    if conftest.LLVM_CODEGEN_LEVEL == 3:
        pytest.skip("the code-generation patch is off or did not apply")
    assert conftest.llvm_codegen_level() == conftest.LLVM_CODEGEN_LEVEL
    assert os.path.basename(os.environ["DRJIT_CACHE_DIR"]) == f".drjit-rcq-tests-O0-cg{conftest.LLVM_CODEGEN_LEVEL}"
    assert conftest.llvm_codegen_level(3) is None
    assert conftest.llvm_codegen_level() == conftest.LLVM_CODEGEN_LEVEL


def test_a_wrong_level_is_refused_by_name(tmp_path):
    """A level outside 0 to 3 is refused naming what is allowed, by the function and by the variable (before
    anything is patched or imported)."""
    with pytest.raises(ValueError, match="level: an LLVM code-generation level 0 to 3"):
        conftest.llvm_codegen_level(4)
    env = dict(os.environ, RCQ_TEST_LLVM_CODEGEN="fast")
    proc = subprocess.run([sys.executable, "-c", "import importlib.util, sys; s = importlib.util."
                           "spec_from_file_location('c', sys.argv[1]); s.loader.exec_module("
                           "importlib.util.module_from_spec(s))", CONFTEST],
                          capture_output=True, text=True, env=env, timeout=120, cwd=str(tmp_path))
    assert proc.returncode != 0
    assert "RCQ_TEST_LLVM_CODEGEN: an LLVM code-generation level 0 to 3" in proc.stderr, proc.stderr[-2000:]
    assert "'fast'" in proc.stderr


@pytest.mark.own_process_level3
def test_a_marked_test_runs_in_a_process_of_its_own_at_drjits_level():
    """``own_process_level3`` (tests/conftest.py's LEVEL3_TESTS: the compares against volpath whose kernels ran 2 to
    4 times slower unoptimised): where this process generates code at level None, the test's body runs in a pytest
    process of its own at Dr.Jit's level 3, with its kernels in the level-3 cache. Fails if the hook ran the body
    here (the level would read 0 and the child's variable be unset)."""
    assert conftest.LLVM_CODEGEN_LEVEL == 3
    if conftest.llvm_codegen_level() is not None:
        assert conftest.llvm_codegen_level() == 3
    if os.environ.get("RCQ_TEST_LLVM_CODEGEN", "0") != "3" and os.environ.get("RCQ_TEST_LLVM_O2") != "1":
        pytest.fail("the body ran in a process generating code at level None")
    if os.environ.get("RCQ_TEST_OWN_PROCESS"):
        assert os.path.basename(os.environ["DRJIT_CACHE_DIR"]) == ".drjit-rcq-tests-O0"


def test_level3_tests_name_tests_that_exist():
    """Every entry of LEVEL3_TESTS names a test of the suite (a renamed test would silently run at level None)."""
    import ast

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for entry in conftest.LEVEL3_TESTS:
        path, _, name = entry.partition("::")
        tree = ast.parse(open(os.path.join(root, path), encoding="utf-8").read())
        assert name in {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}, entry
