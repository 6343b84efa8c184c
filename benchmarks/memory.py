"""Peak memory of a 512^3 grid in every order and data format.

Each configuration runs in a fresh process (so that peaks do not mix). It
reports the resident set size once Mitsuba has loaded the scene (its own
copy of the grid included) and the peak (``ru_maxrss``) after rcq's set-up
and one 256^2 frame: the difference is what rcq adds.

    python benchmarks/memory.py [--n 512] [--json results-memory.json]
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from common import add_variant, save_rows

ORDERS = ("post", "pre", "preintegrated")

CHILD = r"""
import resource, sys, time
import rcq, drjit as dr, mitsuba as mi
rcq.set_variant({variant!r})
from common import BENCH_TF, sphere_density, volume_scene
data = sphere_density({n})
integ = {{"type": "raycast", "samples_per_voxel": 1.0, "tf": "linear", "tf_points": BENCH_TF,
          "order": {order!r}, "data_format": {fmt!r}}}
scene = mi.load_dict(volume_scene(data, res=256, integrator=integ))
del data
import os
loaded = int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
t0 = time.perf_counter()
img = mi.render(scene, spp=1); dr.eval(img); dr.sync_thread()
print(time.perf_counter() - t0, loaded, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--json", default="results-memory.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import os

    here = os.path.dirname(os.path.abspath(__file__))
    rows = []
    for order in ORDERS:
        for fmt in ("float32", "float16", "uint8"):
            code = CHILD.format(n=args.n, order=order, fmt=fmt, variant=args.variant)
            # run in benchmarks/, whose common.py the child imports (python -c puts its cwd first on sys.path)
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1200, cwd=here)
            if out.returncode != 0:
                print(order, fmt, "FAILED", out.stderr[-500:])
                continue
            sec, loaded, peak = (float(v) for v in out.stdout.split()[-3:])
            rows.append({"order": order, "data_format": fmt, "first_frame_s": sec, "loaded_gib": loaded / 2**30,
                         "peak_gib": peak / 2**30, "rcq_adds_gib": (peak - loaded) / 2**30})
            print(f"{args.n}^3 {order:14s} {fmt}: first frame {sec:.2f} s, RSS after loading {loaded / 2**30:.2f} "
                  f"GiB, peak {peak / 2**30:.2f} GiB (rcq adds {(peak - loaded) / 2**30:.2f} GiB)", flush=True)
    save_rows(args.json, args, rows, n=args.n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
