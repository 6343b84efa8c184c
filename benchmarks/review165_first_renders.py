"""review165: the first three renders of preintegrated settings whose tables are new, each run in a child process
with an empty Dr.Jit kernel cache (its own HOME), and the seconds the backend spent compiling.

Before review165 the render that built a table (inside the trace of Mitsuba's render) compiled a march kernel
that the later renders did not use: the second render compiled another. Run it at two commits and compare:

    python benchmarks/review165_first_renders.py [--runs 3] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

from common import add_variant

CHILD = r"""
import json, sys, time
import drjit as dr, mitsuba as mi
import rcq, rcq.scenes
from rcq.io.scene import render
variant = sys.argv[1]
rcq.set_variant(variant)
scene = mi.load_file(rcq.scenes.path("demo.xml"), res="64", spp="1")
integ = scene.integrator()
integ.set_options(order="post", samples_per_voxel=8.0)
render(scene, spp=1, seed=0)
dr.set_flag(dr.JitFlag.KernelHistory, True)
out = []
for f in (0.5, 1.0, 2.0):
    integ.set_options(order="preintegrated", samples_per_voxel=f)
    times, compile_s = [], 0.0
    for _ in range(3):
        dr.kernel_history()
        t0 = time.perf_counter()
        render(scene, spp=1, seed=0)
        times.append(time.perf_counter() - t0)
        compile_s += sum(k["backend_time"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT) / 1e3
    out.append({"f": f, "seconds": times, "compile_s": compile_s})
print(json.dumps(out))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    add_variant(ap)
    args = ap.parse_args()
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as home:  # an empty kernel cache (Dr.Jit keeps it in $HOME/.drjit)
            res = subprocess.run([sys.executable, "-c", CHILD, args.variant], capture_output=True, text=True,
                                 env={**os.environ, "HOME": home}, cwd=home, check=True)
        rows = json.loads(res.stdout.strip().splitlines()[-1])
        print(f"run {run + 1}: " + "; ".join(
            f"f={r['f']:g}: {' '.join(f'{t:.3f}' for t in r['seconds'])} s (compiled {r['compile_s']:.2f} s)"
            for r in rows))


if __name__ == "__main__":
    main()
