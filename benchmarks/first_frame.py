"""Set-up before the first frame of an N^3 grid (review63): each size in a fresh process, a rotated
gridvolume of N^3 float32 values in a cube scene (64 x 64, 1 spp). Reported: ``find_grids`` (rcq's copy,
checks, placement probe and stored lookup) with its parts, the first render (block bounds, camera check,
compiles with a warm or cold ``~/.drjit``, the march), a second render, and the peak resident memory the
set-up added over the loaded scene (``ru_maxrss``). On a machine whose memory the host backs lazily (a
loaded VM), the first touch of fresh memory dominates; the same buffers a second time cost a fraction.

    cd benchmarks && python first_frame.py [--n 256 512] [--json results-first-frame.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from common import add_variant, git_rev, machine

CHILD = r"""
import json, resource, time
import rcq, drjit as dr, mitsuba as mi, numpy as np
rcq.set_variant({variant!r})
from rcq.volume import grid as G

def maxrss():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

n = {n}
S = mi.ScalarTransform4f
i = dr.arange(mi.UInt32, n ** 3)
data = mi.TensorXf(mi.Float(i % 11) * 0.1, (n, n, n, 1))
del i
box = S().rotate([0.6, 0.8, 0.0], 20).translate([-1, -1, -1]).scale(2)
scene = mi.load_dict({{
    "type": "scene",
    "integrator": {{"type": "raycast", "tf": "window", "tf_lo": 0.35, "tf_hi": 0.85}},
    "sensor": {{"type": "perspective", "fov": 40, "to_world": S().look_at([2.5, 1.8, 4.0], [0, 0, 0], [0, 1, 0]),
               "film": {{"type": "hdrfilm", "width": 64, "height": 64}},
               "sampler": {{"type": "independent", "sample_count": 1}}}},
    "cube": {{"type": "cube", "to_world": S().rotate([0.6, 0.8, 0.0], 20), "bsdf": {{"type": "null"}},
             "interior": {{"type": "heterogeneous", "albedo": 0.0,
                          "sigma_t": {{"type": "gridvolume", "data": data, "to_world": box}}}}}},
}})
del data
dr.eval(); dr.sync_thread()
loaded = maxrss()
parts = {{}}
for name in ("grid_to_local", "_check_against_mitsuba"):
    f = getattr(G, name)
    def timed(*a, _f=f, _n=name, **k):
        t = time.perf_counter(); r = _f(*a, **k); dr.sync_thread(); parts[_n] = time.perf_counter() - t; return r
    setattr(G, name, timed)
store = G.Grid.store
def timed_store(self, *a, **k):
    t = time.perf_counter(); r = store(self, *a, **k); dr.sync_thread(); parts["store"] = time.perf_counter() - t
    return r
G.Grid.store = timed_store
t = time.perf_counter(); G.find_grids(scene); dr.sync_thread(); find = time.perf_counter() - t
dr.set_flag(dr.JitFlag.KernelHistory, True)
t = time.perf_counter(); img = mi.render(scene); dr.eval(img); dr.sync_thread(); first = time.perf_counter() - t
jit = [k for k in dr.kernel_history() if str(k.get("type")) == "KernelType.JIT"]
t = time.perf_counter(); img = mi.render(scene); dr.eval(img); dr.sync_thread(); second = time.perf_counter() - t
print(json.dumps({{"n": n, "find_grids_s": find, "parts_s": parts, "first_render_s": first, "second_render_s": second,
                  "kernels": len(jit), "compiled": sum(1 for k in jit if not k.get("cache_hit")),
                  "peak_added_bytes": maxrss() - loaded}}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    rows = []
    for n in args.n:
        out = subprocess.run([sys.executable, "-c", CHILD.format(n=n, variant=args.variant)],
                             capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        row = json.loads(out)
        rows.append(row)
        parts = ", ".join(f"{k} {v:.2f}" for k, v in row["parts_s"].items())
        print(f"{n}^3: find_grids {row['find_grids_s']:.2f} s ({parts}); first render {row['first_render_s']:.2f} s "
              f"({row['compiled']} of {row['kernels']} kernels compiled), second {row['second_render_s']:.2f} s; "
              f"peak +{row['peak_added_bytes'] / 2**20:.0f} MiB", flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"machine": machine(), "rev": git_rev(), "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
