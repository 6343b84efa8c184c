"""review300: another machine's float32 roundings, emulated; the bounds and rates that CI's machine could fail.

What went wrong: session 30's submission failed CI (a fresh clone, 2 cores) on
test_review232::test_tf_adjoint_with_the_switch_within_its_bound_of_the_ad[0-shared] at 1.13e-6 of the largest
component, where the bound was 2^-20 (9.5e-7) and 2000 seeds here reached 7.8e-7: the bound was this machine's
measurement. This machine has AVX-512 (Dr.Jit's LLVM backend: 16 lanes, ``dr.rsqrt``/``dr.rcp`` from
``rsqrt14``/``rcp14`` and a Newton step); a machine with AVX2 alone (GitHub's AMD EPYC 7763) gets 8 lanes and
``rsqrt``/``rcp`` (12 bits) with theirs, so every normalised direction rounds otherwise, and each reduction and
scatter-add meets its terms in other lane and block partitions.

Now tests/conftest.py's ``RCQ_TEST_LLVM_TARGET=haswell`` builds the test process's kernels for such a CPU
(Dr.Jit's ``jit_llvm_set_target``, its C++ symbol in libdrjit-core.so: ``target-cpu``, ``target-features`` and
the vector width), so that a bound can be measured on both (benchmarks/review300_tails.py, BENCHMARKS.md
"review300"). Under it test_review232's case 0 gives this machine's bits (150 seeds; on 1 thread and 2 too):
CI's 1.13e-6 was that test's own tail, not CI's machine (seed 1132 reaches 9.29e-7 here, 0.975 of 2^-20).
Checked here: the switch takes (the kernels' target and width, and
``dr.rsqrt`` rounding otherwise than this machine's AVX-512 where it has AVX-512), a bad value is refused naming
the variable, and unset the target is this machine's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests import conftest

CONFTEST = os.path.join(os.path.dirname(__file__), "conftest.py")

# The child: the suite's conftest (its variant, its pipeline and the target the environment names), then the
# target Dr.Jit reports and the bits of dr.rsqrt over 4096 values spanning two binades.
CHILD = r"""
import importlib.util, json, sys
import numpy as np
spec = importlib.util.spec_from_file_location("rcq_test_conftest", sys.argv[1])
c = importlib.util.module_from_spec(spec)
spec.loader.exec_module(c)
import drjit as dr
x = dr.llvm.Float(np.linspace(0.5, 2.0, 4096, dtype=np.float32))
y = dr.rsqrt(x)
dr.eval(y)
cpu, features, width = c.llvm_target()
print(json.dumps({"cpu": cpu, "features": features, "width": width, "fast_math": bool(dr.flag(dr.JitFlag.FastMath)),
                  "rsqrt": np.array(y, np.float32).view(np.uint32).tolist()}))
"""


def _child(tmp_path, target, fast_math=True):
    env = {k: v for k, v in os.environ.items() if k not in ("RCQ_TEST_LLVM_TARGET", "RCQ_TEST_FAST_MATH")}
    if target is not None:
        env["RCQ_TEST_LLVM_TARGET"] = target
    if not fast_math:
        env["RCQ_TEST_FAST_MATH"] = "0"
    proc = subprocess.run([sys.executable, "-c", CHILD, CONFTEST], capture_output=True, text=True, env=env,
                          timeout=300, cwd=str(tmp_path))
    return proc


@pytest.mark.skipif(conftest.llvm_target() is None, reason="no jit_llvm_set_target symbol in this Dr.Jit")
def test_the_target_switch_builds_for_another_cpu(tmp_path):
    """A user (the lead) runs a test file under ``RCQ_TEST_LLVM_TARGET=haswell`` to see CI's roundings: the
    kernels' target is Haswell with 8 lanes and AVX2's features; ``haswell:4`` gives 4 lanes (session 35: checked
    by the next test's child, one process fewer here); unset, this machine's own CPU and width. Where this machine
    has AVX-512 (16 lanes) ``dr.rsqrt`` of 4096 values rounds otherwise under the switch (measured here: 44 % of
    100000 values differ, by an ulp), the same bits unset."""
    import numpy as np

    own, hw = (_child(tmp_path, t) for t in (None, "haswell"))
    for proc in (own, hw):
        assert proc.returncode == 0, proc.stderr[-3000:]
    own, hw = (json.loads(p.stdout.strip().splitlines()[-1]) for p in (own, hw))
    here = conftest.llvm_target()
    assert (own["cpu"], own["width"]) == (here[0], here[2]) and own["width"] in (4, 8, 16)
    assert (hw["cpu"], hw["width"], hw["features"]) == ("haswell", 8, conftest.LLVM_TARGET_FEATURES)
    a, b = np.array(own["rsqrt"], np.uint32), np.array(hw["rsqrt"], np.uint32)
    ulps = np.abs(a.astype(np.int64) - b.astype(np.int64))
    assert ulps.max() <= 4  # (both a rounding of 1/sqrt(x): Newton's step after 12 or 14 bits)
    if own["width"] == 16:
        assert (ulps > 0).mean() > 0.05, (ulps > 0).mean()  # AVX2's rsqrt, not this machine's rsqrt14


def test_a_bad_target_is_refused_naming_the_variable(tmp_path):
    """``RCQ_TEST_LLVM_TARGET=haswell:12``: refused at the suite's start, the message naming the variable and
    what it takes (not Dr.Jit building 12-lane kernels)."""
    if conftest.llvm_target() is None:
        pytest.skip("no jit_llvm_set_target symbol in this Dr.Jit")
    proc = _child(tmp_path, "haswell:12")
    assert proc.returncode != 0
    assert "RCQ_TEST_LLVM_TARGET: cpu[:width[:features]], width 4, 8 or 16, not 'haswell:12'" in proc.stderr


@pytest.mark.skipif(conftest.llvm_target() is None, reason="no jit_llvm_set_target symbol in this Dr.Jit")
def test_without_fast_math_rsqrt_is_the_same_on_both_targets(tmp_path):
    """``RCQ_TEST_FAST_MATH=0``: Dr.Jit's FastMath flag off in the test process, and ``dr.rsqrt`` of the 4096
    values the same bits under the Haswell target as under this machine's (Dr.Jit's rsqrt is then sqrt(1/x), an
    IEEE square root of an IEEE division: no CPU estimate), each within an ulp of float64's 1/sqrt(x) (the
    division and the root round once each); with the flag on (the default) the two targets differ where this
    machine has AVX-512 (the test above). (session 35) The Haswell child is ``haswell:4``: the switch's width
    taken (4 lanes), the test above's third child before, and the same bits at another width too."""
    import numpy as np

    procs = [_child(tmp_path, t, fast_math=False) for t in (None, "haswell:4")]
    for proc in procs:
        assert proc.returncode == 0, proc.stderr[-3000:]
    own, hw = (json.loads(p.stdout.strip().splitlines()[-1]) for p in procs)
    assert not own["fast_math"] and not hw["fast_math"] and (hw["cpu"], hw["width"]) == ("haswell", 4)
    assert own["rsqrt"] == hw["rsqrt"]
    x = np.linspace(0.5, 2.0, 4096, dtype=np.float32).astype(np.float64)
    got = np.array(own["rsqrt"], np.uint32).view(np.float32).astype(np.float64)
    assert np.all(np.abs(got - 1.0 / np.sqrt(x)) <= 2.0 ** -23 / np.sqrt(x))
