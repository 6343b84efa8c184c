"""Peak memory of a reverse-mode gradient against the number of samples per ray.

Each run is a fresh process: a 32^3 grid, a 128^2 image (one ray per pixel),
physical mode, the gradient of sum(w * image) with respect to sigma_t.data.
It reports the resident set size after a primal render (the kernels and the
scene in memory) and the peak (``ru_maxrss``) after the gradient; the
difference is what the gradient adds. Two ways:

* ``replay``: ``mi.render(..., params) + dr.backward`` (rcq.march.adjoint);
* ``naive``: Dr.Jit's AD through an evaluated loop (a kernel per step, the
  AD graph kept for every step), ``dr.backward_from`` of the same loss: what
  an integrator without an adjoint would do.

f = samples per voxel (1 .. 64); a ray crosses about 32 voxels, so up to about
2000 samples per ray. ``--what tf``: the TF's colours and opacities instead (post-classified, the BENCH_TF
of common.py: the explicit adjoint in one pass, whose per-ray rows grow with the rays and the TF's points,
not with the steps).

    python benchmarks/grad_memory.py [--fs 1,2,4,8,16,32,64] [--naive-max 16] [--what data|tf] [--json ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from common import DEFAULT_VARIANT, add_variant, git_rev, machine

CHILD = r"""
import resource, sys
import numpy as np
import rcq, drjit as dr, mitsuba as mi
rcq.set_variant({variant!r})
from common import sphere_density, volume_scene
from common import BENCH_TF
tf = {{"tf": "linear", "tf_points": BENCH_TF}} if {what!r} == "tf" else {{}}
data = sphere_density(32) * (1.0 if tf else 0.05)
scene = mi.load_dict(volume_scene(data, res=128, integrator={{"type": "raycast", "samples_per_voxel": {f},
                                                             "termination": 0.0, **tf}}))
keys = [k for k in mi.traverse(scene).keys() if k.endswith(("tf_points_color", "tf_points_alpha") if tf
                                                           else "sigma_t.data")]
key = keys[0]
img = mi.render(scene, spp=1); dr.eval(img); dr.sync_thread()
def rss():
    with open("/proc/self/status") as fh:
        return int([l for l in fh if l.startswith("VmRSS")][0].split()[1]) / 1024
before = rss()
params = mi.traverse(scene)
for k in keys:
    dr.enable_grad(params[k])
params.update()
w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (128, 128, 3)).astype(np.float32))
if {mode!r} == "replay":
    img = mi.render(scene, params=params, spp=1)
    dr.backward(dr.sum(img * w))
else:
    integ = scene.integrator(); R = integ.renderer
    with dr.suspend_grad():
        film, sampler, spp, ray, weight, pos = integ._rays(scene, 0, 0, 1)
    with dr.resume_grad():
        plan = R.gradient_plan(scene); plan.loop_mode = "evaluated"
        L, _ = R.sample(scene, ray, mi.Bool(True), sampler, plan=plan)
        dr.backward_from(dr.sum(L * mi.Color3f(w.array[0::3], w.array[1::3], w.array[2::3])))
g = [dr.grad(params[k]) for k in keys]; dr.eval(g); dr.sync_thread()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(before, peak, sum(float(np.abs(np.array(x)).sum()) for x in g))
"""


def run(mode: str, f: float, what: str = "data", variant: str = DEFAULT_VARIANT) -> dict:
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD.format(f=f, mode=mode, what=what, variant=variant)],
                         capture_output=True, text=True,
                         cwd=__file__.rsplit("/", 1)[0], timeout=1800)
    if out.returncode != 0:
        return {"mode": mode, "f": f, "error": out.stderr.strip().splitlines()[-1][:300]}
    before, peak, gsum = (float(x) for x in out.stdout.split())
    return {"mode": mode, "what": what, "f": f, "rss_before_mib": round(before, 1), "peak_mib": round(peak, 1),
            "added_mib": round(peak - before, 1), "grad_l1": gsum, "seconds": round(time.perf_counter() - t, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fs", default="1,2,4,8,16,32,64")
    ap.add_argument("--naive-max", type=float, default=16.0, help="largest f for the naive way")
    ap.add_argument("--what", default="data", choices=["data", "tf"],
                    help="the gradient's parameter: the grid's data (physical mode) or the TF's colours and "
                         "opacities (post-classified: the explicit adjoint, in one pass; replay only)")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    rows = []
    for f in (float(x) for x in args.fs.split(",")):
        for mode in ("replay", "naive"):
            if mode == "naive" and (f > args.naive_max or args.what == "tf"):
                continue
            row = run(mode, f, args.what, args.variant)
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"machine": machine(), "rev": git_rev(), "date": time.strftime("%Y-%m-%d"), "rows": rows},
                      fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
