"""Cost of reading a gridvolume's placement (rcq.volume.placement.grid_to_local).

Each grid size runs in a fresh process: a rotated, scaled N^3 gridvolume is
loaded, the peak resident set size is reset (``/proc/self/clear_refs``),
then ``grid_to_local`` runs (Dr.Jit's allocation cache flushed first, so
that what it allocates shows); reported are its wall time (first call, kernels
compiled, and a second call, kernels cached) and the peak resident memory it
added over the loaded scene.

    python benchmarks/placement_cost.py [--n 256 512] [--json results-placement.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from common import add_variant, git_rev, machine

CHILD = r"""
import time
import rcq, drjit as dr, mitsuba as mi, numpy as np
rcq.set_variant({variant!r})
from rcq.volume.placement import grid_to_local

def rss(field):
    for line in open("/proc/self/status"):
        if line.startswith(field):
            return int(line.split()[1]) * 1024

n = {n}
i = dr.arange(mi.UInt32, n ** 3)
data = mi.TensorXf(mi.Float(i % 7) * 0.1, (n, n, n, 1))
T = mi.ScalarTransform4f().translate([0.3, -1.2, 2.0]).rotate([0.6, 0.8, 0.0], 37).scale([0.6, 1.1, 2.4])
med = mi.load_dict({{"type": "heterogeneous", "sigma_t": {{"type": "gridvolume", "data": data, "to_world": T}}}})
del data, i
params = mi.traverse(med)
dr.eval(params["sigma_t.data"]); dr.sync_thread()
times = []
for _ in range(2):
    dr.flush_malloc_cache()  # no reuse of freed buffers: what the call allocates shows
    loaded = rss("VmRSS")
    open("/proc/self/clear_refs", "w").write("5")
    t0 = time.perf_counter()
    L = grid_to_local(params)
    dr.sync_thread()
    times.append(time.perf_counter() - t0)
    peak = rss("VmHWM")
err = np.abs(L - np.array(T.inverse().matrix, dtype=np.float64)).max()
print(times[0], times[1], loaded, peak, err)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--json", default="results-placement.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import os

    here = os.path.dirname(os.path.abspath(__file__))
    rows = []
    for n in args.n:
        out = subprocess.run([sys.executable, "-c", CHILD.format(n=n, variant=args.variant)],
                             capture_output=True, text=True, check=True).stdout.split()
        first, second, loaded, peak, err = (float(x) for x in out[-5:])
        row = {"n": n, "seconds_first": first, "seconds_cached": second, "loaded_bytes": loaded,
               "peak_extra_bytes": peak - loaded, "grid_bytes": 4 * n**3, "max_coef_error": err}
        rows.append(row)
        print(f"{n}^3: {first:.2f} s first call, {second:.2f} s cached; peak +{(peak - loaded) / 2**20:.0f} MiB "
              f"(grid {4 * n**3 / 2**20:.0f} MiB); max |L - L_true| {err:.1e}", flush=True)
    with open(os.path.join(here, args.json), "w", encoding="utf-8") as fh:
        json.dump({"machine": machine(), "rev": git_rev(), "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
