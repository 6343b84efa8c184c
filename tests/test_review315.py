"""review315: the switches that make a parallel sum's order vary on purpose (tests/conftest.py).

Session 31's CI (a fresh clone, 2 cores) failed test_review258 and test_review302, both passing here: each compared
two results bit for bit that a scatter-add sums across Dr.Jit's threads, in the order the threads took the
kernel's blocks. ``RCQ_TEST_THREADS=N`` runs the test process on N threads and ``RCQ_TEST_BLOCK_SIZE=B`` sets
Dr.Jit's LLVM block size, so that such a test fails here before CI (under 16 threads test_review258 failed its bit
comparison in 2 of 3 runs). Checked here: both take, in a child that loads the suite's conftest; the block size is
the one a reduction is cut by (a sum of 2^20 float32 values rounds otherwise); a bad value is refused naming the
variable (not a C++ exception through ctypes, which aborts the process).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests import conftest

CONFTEST = os.path.join(os.path.dirname(__file__), "conftest.py")

# The child: the suite's conftest (its variant and the switches the environment names), then the thread count and
# block size Dr.Jit reports and the bits of dr.sum of the values in argv[2] (a .npy file).
CHILD = r"""
import importlib.util, json, sys
import numpy as np
spec = importlib.util.spec_from_file_location("rcq_test_conftest", sys.argv[1])
c = importlib.util.module_from_spec(spec)
spec.loader.exec_module(c)
import drjit as dr
x = dr.llvm.Float(np.load(sys.argv[2]))
s = dr.sum(x)
dr.eval(s)
print(json.dumps({"threads": dr.thread_count(), "block": c.llvm_block_size(),
                  "sum": int(np.array([s[0]], np.float32).view(np.uint32)[0])}))
"""


def _child(tmp_path, values, **env_set):
    env = {k: v for k, v in os.environ.items() if k not in ("RCQ_TEST_THREADS", "RCQ_TEST_BLOCK_SIZE")}
    env.update(env_set)
    path = tmp_path / "x.npy"
    np.save(path, values)
    return subprocess.run([sys.executable, "-c", CHILD, CONFTEST, str(path)], capture_output=True, text=True,
                          env=env, timeout=300, cwd=str(tmp_path))


@pytest.mark.skipif(conftest.llvm_block_size() is None, reason="no jit_llvm_set_block_size symbol in this Dr.Jit")
def test_the_thread_and_block_switches_take(tmp_path):
    """``RCQ_TEST_THREADS=3``: 3 threads; ``RCQ_TEST_BLOCK_SIZE=256``: Dr.Jit's block size 256, and a reduction is
    cut by it: dr.sum of 2^20 float32 values (2^24 and ones: Dr.Jit 1.5's LLVM reduce sums each block of B values in
    turn, then the 2^20 / B partial sums) gives other bits than at the default 16384 (64 partials against 4096);
    unset, the default and this machine's threads. Without the switch (a block size not set) the two sums are the
    same bits: the check would fail."""
    # (not random values: two orders of 2^20 uniform draws round to the same float32 sum often enough that the
    # session-32 fresh clone drew such a seed, 1224746638 both ways. 2^24 first and 2^20 - 1 ones: a sum that
    # starts a run at 2^24 loses every 1 added to it (2^24 + 1 rounds to 2^24, float32's spacing there is 2),
    # and the run that starts at 2^24 is the first block's (or its first lane's) whole length, B or B/W values;
    # every other run of ones sums exactly. So the sum is 2^24 + 2^20 - (the length of that run): it depends on
    # the block size. Dr.Jit 1.5 sums a block's W lanes side by side, the run is B/W: on AVX2's 8 lanes
    # 2^24 + 1046528 at B = 16384 against 2^24 + 1048544 at 256, measured; 16 lanes: 1047552 against 1048560)
    values = np.ones(2 ** 20, np.float32)
    values[0] = 2.0**24
    runs = {k: _child(tmp_path, values, **e) for k, e in (
        ("unset", {}), ("set", {"RCQ_TEST_THREADS": "3", "RCQ_TEST_BLOCK_SIZE": "256"}),
        ("threads", {"RCQ_TEST_THREADS": "3"}))}
    for proc in runs.values():
        assert proc.returncode == 0, proc.stderr[-3000:]
    out = {k: json.loads(p.stdout.strip().splitlines()[-1]) for k, p in runs.items()}
    assert out["unset"]["block"] == 16384 and out["unset"]["threads"] == os.cpu_count()  # (Dr.Jit's default)
    assert out["set"]["threads"] == 3 and out["set"]["block"] == 256
    assert out["threads"]["threads"] == 3 and out["threads"]["block"] == 16384
    # (threads alone: the same partition into blocks of 16384 as unset on a machine of 2 cores or more, so the same
    # bits; one core, unset, sums in one block; the block size: another partition)
    if (os.cpu_count() or 1) > 1:
        assert out["threads"]["sum"] == out["unset"]["sum"]
    assert out["set"]["sum"] != out["unset"]["sum"]


# slow tier (session 35): a thread count of 0; the default run keeps its refusal's branch (conftest._positive: a
# value that is no integer is taken as 0, then refused as under 1) in [RCQ_TEST_THREADS-two-RCQ_TEST_THREADS: a
# positive integer, not 'two']
@pytest.mark.parametrize("name, value, says", [
    pytest.param("RCQ_TEST_THREADS", "0", "RCQ_TEST_THREADS: a positive integer, not '0'", marks=pytest.mark.slow),
    ("RCQ_TEST_THREADS", "two", "RCQ_TEST_THREADS: a positive integer, not 'two'"),
    ("RCQ_TEST_BLOCK_SIZE", "100", "RCQ_TEST_BLOCK_SIZE: a power of two of at least"),
])
def test_a_bad_value_is_refused_naming_the_variable(tmp_path, name, value, says):
    """A thread count that is not a positive integer, a block size that is not a power of two: refused at the
    suite's start, naming the variable (Dr.Jit's own refusal of a block size is a C++ exception that ctypes
    cannot carry: the process would abort)."""
    if name == "RCQ_TEST_BLOCK_SIZE" and conftest.llvm_block_size() is None:
        pytest.skip("no jit_llvm_set_block_size symbol in this Dr.Jit")
    proc = _child(tmp_path, np.ones(4, np.float32), **{name: value})
    assert proc.returncode != 0
    assert says in proc.stderr, proc.stderr[-2000:]
