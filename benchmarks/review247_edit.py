"""What a TF edit costs under ``kernel_tf`` (review247): the throughput scene (256^3, 512^2, f = 2, post, unshaded),
the TF's opacities scaled by a fresh random factor through ``mi.traverse`` + ``params.update()`` (a TF no kernel
cache holds, on disk or in memory), then the frame timed twice: the first after the edit (with the compile under
``"literal"``) and the next. Alternated between the two options, ``--edits`` times each.

    PYTHONPATH=.. python review247_edit.py [--edits 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--edits", type=int, default=5)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    scenes = {k: mi.load_dict(volume_scene(data, res=args.res, integrator={**integ, "kernel_tf": k}))
              for k in ("parameter", "literal")}
    rng = np.random.default_rng(int(time.time() * 1e6) % 2**32)  # a TF no earlier run compiled

    def frame(scene):
        t0 = time.perf_counter()
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return time.perf_counter() - t0

    for s in scenes.values():
        frame(s)
    alpha0 = {k: np.array(mi.traverse(s)["integrator.tf_points_alpha"]) for k, s in scenes.items()}
    t = {k: {"after_edit": [], "next": []} for k in scenes}
    for _ in range(args.edits):
        factor = float(rng.uniform(0.5, 1.0))
        for k, s in scenes.items():
            params = mi.traverse(s)
            params["integrator.tf_points_alpha"] = mi.Float(alpha0[k] * factor)
            params.update()
            t[k]["after_edit"].append(frame(s))
            t[k]["next"].append(frame(s))
    load = open("/proc/loadavg").read().split()[:3]
    result = {"benchmark": "review247_edit", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "load": load, "times_s": t,
              "median_s": {k: {w: statistics.median(v) for w, v in d.items()} for k, d in t.items()}}
    for k, d in result["median_s"].items():
        print(f"{k:9s} frame after a TF edit {d['after_edit']:.3f} s, the next {d['next']:.3f} s "
              f"(the edit's extra {d['after_edit'] - d['next']:.3f} s)")
    print("load", " ".join(load))
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
