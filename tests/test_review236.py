"""review236: the test processes build Dr.Jit's kernels with LLVM's ``default<O0>`` pass pipeline.

What went wrong: the default run (``bash run.sh test``, 2 workers) took 11:22 and 12:18 on a fresh clone, and
most of a heavy file's time was LLVM building kernels (review210, review220: 44 to 81 %), each kernel distinct
in structure. Dr.Jit 1.5 runs ``default<O2>`` on every kernel before code generation: 41 % of a build's CPU
over 188 kernels of test_extent and test_review102 (5.9 to 7.0 of 14.8 to 17.0 s, thread CPU, alternated;
O0: 0.03 to 0.05 s, the whole build 0.57 to 0.59 of before). tests/conftest.py (``LLVM_PIPELINE_O0``) patches
that string in the pytest processes only; these tests check that this changes no value a test can see (no
pass of the pipeline changes a float result: no fast-math flags in Dr.Jit's IR, ``dr.fma`` is ``llvm.fma``)
and that the patch is live. Each build runs in a process of its own with an empty kernel cache (Dr.Jit keys
its cache by the IR alone: a kernel built at O2 would be read back for O0, and the other way round).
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

# The child: the suite's conftest (its switch, its cache directory, its patch), then three scenes that reach
# the march's main kernels: post-classified Phong with a sun, pre-classified Phong, pre-integrated; each
# rendered (the first with its opacity AOV, jittered, with early termination), and its reverse gradient to
# the grid data through mi.render.
# The data: a blob with exact zeros outside it and exact ones at its core (clipped), 12^3.
CHILD = r"""
import importlib.util, json, os, sys
import numpy as np
spec = importlib.util.spec_from_file_location("rcq_test_conftest", sys.argv[1])
c = importlib.util.module_from_spec(spec)
spec.loader.exec_module(c)
import drjit as dr, mitsuba as mi
out = {"pipeline": c.llvm_pipeline(), "cache": os.environ.get("DRJIT_CACHE_DIR"), "built": 0}
dr.set_flag(dr.JitFlag.KernelHistory, True)
n = 12
z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
data = np.clip(1.6 - 1.6 * np.sqrt((x - 0.2) ** 2 + y ** 2 + z ** 2), 0, 1).astype(np.float32)
pts = "0 0 0 0 0; 0.2 0.9 0.3 0.1 0.05; 0.6 0.2 0.8 0.3 0.4; 1 1 1 1 0.9"
post = {"order": "post", "shading": "phong", "opacity_aov": True, "jitter": True, "termination": 0.2}
for name, extra in (("post", post),
                    ("pre", {"order": "pre", "shading": "phong"}),
                    ("preintegrated", {"order": "preintegrated"})):
    d = c.grid_scene(data, integrator={"type": "raycast", "tf": "linear", "tf_points": pts, **extra},
                     res=(8, 6))
    d["sun"] = {"type": "directional", "direction": [0.3, -1, -0.4], "irradiance": 3.0}
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    key = "cube.interior_medium.sigma_t.data"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, seed=3)
    w = np.linspace(0.1, 1.0, np.prod(img.shape), dtype=np.float32).reshape(img.shape)
    dr.backward(dr.sum(img * mi.TensorXf(w)))
    out[name] = {"img": np.array(img).view(np.uint32).ravel().tolist(),
                 "grad": np.array(dr.grad(params[key])).view(np.uint32).ravel().tolist()}
    out["built"] += sum(1 for k in dr.kernel_history()
                        if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit"))
print(json.dumps(out))
"""


def _child(tmp_path, name, o2):
    env = {k: v for k, v in os.environ.items() if k not in ("RCQ_TEST_LLVM_O2", "DRJIT_CACHE_DIR")}
    env["DRJIT_CACHE_DIR"] = str(tmp_path / name / "cache")  # (empty: this build compiles every kernel)
    # one Dr.Jit thread (session 36): the reverse gradients' sums into the grid take the order the threads reach
    # them: the same build on 2 threads gave 4 different sets of bits in 12 processes (one set in 8 of 8
    # on one thread); the fresh clone's cold run failed test_review321 on 89 of 1728 post entries, 1 ulp each
    env["RCQ_TEST_THREADS"] = "1"
    if o2:
        env["RCQ_TEST_LLVM_O2"] = "1"
    proc = subprocess.run([sys.executable, "-c", CHILD, CONFTEST], capture_output=True, text=True, env=env,
                          timeout=600, cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(conftest.llvm_pipeline() is None, reason="no default<On> string in this Dr.Jit's library")
def test_o0_builds_give_the_same_bits_as_drjits_o2(tmp_path):
    """The same three scenes (images, one with its opacity AOV, and reverse gradients to the grid data:
    post-classified Phong, pre-classified Phong, pre-integrated) built at O0 (the suite's switch) and at O2
    (Dr.Jit's, the switch off), each in a fresh process with an empty cache: equal bit for bit. Fails if the
    suite's switch is off or its patch missed (the first process then reports default<O2>)."""
    o0 = _child(tmp_path, "o0", o2=False)
    o2 = _child(tmp_path, "o2", o2=True)
    assert o0["pipeline"] == "default<O0>", o0["pipeline"]
    assert o2["pipeline"] == "default<O2>", o2["pipeline"]
    # conftest's own cache for the O0 build, inside the DRJIT_CACHE_DIR it was given (beside it, as before the
    # second reader's mend, a DRJIT_CACHE_DIR=/tmp put it in /); the O2 build keeps the one it was given
    # (review321: named for its code-generation level, .drjit-rcq-tests-O0-cg0, where that patch applies)
    assert o0["cache"] == str(tmp_path / "o0" / "cache" / conftest._CACHE_NAME), o0["cache"]
    assert o2["cache"] == str(tmp_path / "o2" / "cache"), o2["cache"]
    # each built its kernels (an empty cache; the counts may differ by a kernel or two between processes:
    # 53 against 51 seen under -n 2)
    assert o0["built"] > 10 and o2["built"] > 10, (o0["built"], o2["built"])
    assert_same_bits(o0, o2)


def assert_same_bits(one, other):
    """Two children's three scenes, images and gradients, equal bit for bit (and not all zero)."""
    for name in ("post", "pre", "preintegrated"):
        for what in ("img", "grad"):
            a, b = np.array(one[name][what], np.uint32), np.array(other[name][what], np.uint32)
            assert a.shape == b.shape and a.size > 0
            assert np.any(a.view(np.float32) != 0), (name, what)  # (a zero image would say nothing)
            np.testing.assert_array_equal(a, b, err_msg=f"{name} {what}")


def test_this_process_builds_at_o0_into_its_own_cache():
    """The pytest process itself: the switch is on unless RCQ_TEST_LLVM_O2=1, the patch took, and the kernels
    go to the test cache, not to the user's ``~/.drjit`` (an O0 kernel there would be read by a user's rcq)."""
    if not conftest.LLVM_PIPELINE_O0:
        pytest.skip("RCQ_TEST_LLVM_O2=1: Dr.Jit's own O2")
    if conftest.llvm_pipeline() is None:
        pytest.skip("no default<On> string in this Dr.Jit's library")
    assert conftest.llvm_pipeline() == "default<O0>"
    cache = os.environ["DRJIT_CACHE_DIR"]
    assert os.path.basename(cache) == conftest._CACHE_NAME and os.path.isdir(cache), cache
    assert conftest._CACHE_NAME.startswith(".drjit-rcq-tests-O0")
    assert os.path.normpath(cache) != os.path.normpath(os.path.join(os.path.expanduser("~"), ".drjit"))


def test_llvm_pipeline_refuses_an_unknown_level():
    """A level other than O0 to O3 is refused with its name, before anything is written (the string keeps its
    length: default<On>)."""
    before = conftest.llvm_pipeline()
    if before is None:
        pytest.skip("no default<On> string in this Dr.Jit's library")
    with pytest.raises(ValueError, match="level"):
        conftest.llvm_pipeline("O10")
    assert conftest.llvm_pipeline() == before
