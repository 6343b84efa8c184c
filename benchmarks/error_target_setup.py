"""error_target's set-up on a big grid: first frame and peak resident memory, with and without it.

Each row runs in a fresh process (so that peaks do not mix): the sphere density of ``common.py``
(n^3 float32, plus noise), one 64^2 frame at 1 spp, post, linear TF; the first frame includes rcq's
set-up (for error_target: the blocks' derivative bounds, ``rcq.march.adaptive.derivative_bounds``).

    python benchmarks/error_target_setup.py [--n 512] [--json results-error-target-setup.json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from common import add_variant, save_rows

CHILD = r"""
import resource, time
import numpy as np
import rcq, drjit as dr, mitsuba as mi
rcq.set_variant({variant!r})
from common import BENCH_TF, sphere_density, volume_scene
data = sphere_density({n})
data += 0.05 * np.random.default_rng(0).standard_normal(data.shape, dtype=np.float32)
np.clip(data, 0, 1, out=data)
integ = {{"type": "raycast", "tf": "linear", "tf_points": BENCH_TF, "error_target": {target!r}}}
scene = mi.load_dict(volume_scene(data, res=64, integrator=integ))
del data
t0 = time.perf_counter()
img = mi.render(scene, spp=1); dr.eval(img); dr.sync_thread()
print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--json", default="results-error-target-setup.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    here = os.path.dirname(os.path.abspath(__file__))
    rows = []
    for target in (0.0, 1e-3):
        out = subprocess.run([sys.executable, "-c", CHILD.format(n=args.n, target=target, variant=args.variant)],
                             capture_output=True, text=True, timeout=1200, cwd=here)
        if out.returncode != 0:
            print(target, "FAILED", out.stderr[-500:])
            continue
        sec, peak = (float(v) for v in out.stdout.split()[-2:])
        rows.append({"error_target": target, "first_frame_s": sec, "peak_gib": peak / 2**30})
        print(f"{args.n}^3 error_target {target:g}: first frame {sec:.2f} s, peak {peak / 2**30:.2f} GiB", flush=True)
    save_rows(args.json, args, rows, n=args.n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
