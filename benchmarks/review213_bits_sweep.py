"""review213: kernels built and time over an accumulation_bits sweep (N = 4..16), literal vs opaque bit counts.

Each run is a fresh process with a fresh HOME (an empty ~/.drjit kernel cache, as on CI), alternated
literal/opaque. It sweeps ``rcq.composite`` (both orders, both roundings, 24 rays x 60 samples) and a raycast
render (16^3 grid, 16x16 film, front to back, nearest) over N = 4..16 and counts the distinct JIT kernels
compiled (KernelHistory, not from the cache).

    PYTHONPATH=. python benchmarks/review213_bits_sweep.py [pairs] [--variant NAME]
"""

import json
import os
import subprocess
import sys
import tempfile

from common import variant_from_argv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VARIANT = variant_from_argv()

CHILD = r"""
import json, sys, time
import numpy as np
import drjit as dr, mitsuba as mi
import rcq
from rcq.optics.composite import fixed as fx
fx.OPAQUE_BITS = sys.argv[1] == "opaque"
variant = sys.argv[2]
rcq.set_variant(variant)
from rcq.io.scene import render
from tests.conftest import grid_scene

def built():
    return {h["hash"] for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT and not h.get("cache_hit")}

rng = np.random.default_rng(3)
a = 10.0 ** rng.uniform(-6, 0, (24, 60)); c = rng.uniform(0, 1, (24, 60, 3))
rcq.composite(c, a, accumulation_bits=0)
dr.set_flag(dr.JitFlag.KernelHistory, True)
t0 = time.perf_counter(); seen = set()
for bits in range(4, 17):
    for comp in ("front_to_back", "back_to_front"):
        for rnd in ("nearest", "truncate"):
            rcq.composite(c, a, compositing=comp, accumulation_bits=bits, rounding=rnd)
    seen |= built()
t_comp = time.perf_counter() - t0; k_comp = len(seen)
n = 16
z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
data = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.05).astype(np.float32)
scene = mi.load_dict(grid_scene(data, integrator={"type": "raycast", "tf": "linear", "termination": 0.0,
                                             "tf_points": "0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.9"},
                                res=(16, 16)))
r = scene.integrator().renderer
r.set_options(accumulation_bits=8); render(scene, seed=1); built()
t0 = time.perf_counter(); seen = set(); imgs = {}
for bits in range(4, 17):
    r.set_options(accumulation_bits=bits)
    imgs[bits] = float(np.array(render(scene, seed=1), np.float64)[..., :3].sum())
    seen |= built()
t_rend = time.perf_counter() - t0
print(json.dumps(dict(t_comp=t_comp, k_comp=k_comp, t_rend=t_rend, k_rend=len(seen), sums=imgs)))
"""


def run(mode):
    with tempfile.TemporaryDirectory() as home:
        env = dict(os.environ, HOME=home, PYTHONPATH=ROOT)
        out = subprocess.run([sys.executable, "-c", CHILD, mode, VARIANT], env=env, cwd=ROOT, capture_output=True,
                             text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    pairs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    res = {"literal": [], "opaque": []}
    for i in range(pairs):
        for mode in ("literal", "opaque"):
            r = run(mode)
            res[mode].append(r)
            print(i, mode, {k: (round(v, 2) if isinstance(v, float) else v) for k, v in r.items() if k != "sums"},
                  flush=True)
    assert all(x["sums"] == res["literal"][0]["sums"] for m in res for x in res[m]), "images differ"
    with open("/proc/loadavg") as f:
        print("load", f.read().strip())
    med = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
    for key in ("t_comp", "t_rend"):
        ratios = [o[key] / lit[key] for lit, o in zip(res["literal"], res["opaque"], strict=True)]
        print(key, "literal", round(med([x[key] for x in res["literal"]]), 2), "opaque",
              round(med([x[key] for x in res["opaque"]]), 2), "ratio median", round(med(ratios), 3),
              [round(x, 3) for x in ratios])


if __name__ == "__main__":
    main()
