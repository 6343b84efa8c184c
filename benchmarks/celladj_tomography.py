"""The density tomography's raycast seconds per iteration with the replay by cells' packed flush and without
(issue 17, celladj), alternated in one process: ``rounds`` times, each a short fit of each setting.

    cd benchmarks && ../.venv/bin/python celladj_tomography.py [--iterations 12] [--rounds 3] [--json ...]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from common import git_rev, machine
from density_tomography import run, scene_dict, tutorial_sensors  # noqa: F401


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--target-spp", type=int, default=256)
    ap.add_argument("--json", default="results-celladj-tomography.json")
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant("llvm_ad_rgb")
    import mitsuba as mi  # noqa: F401

    import rcq.renderer as R
    from rcq.analysis import fit
    from rcq.scenes.generate import blobs

    truth = blobs((64,) * 3, count=16, seed=5)
    sensors = tutorial_sensors(64)
    targets = fit.render_views(mi.load_dict(scene_dict(truth, {"type": "volpath", "max_depth": 64}, 4.0)), sensors,
                               spp=args.target_spp)
    settings = {"scalar flush": False, "packed flush": None, "through AD": "ad"}
    out = {k: {"per_iteration_16": [], "per_iteration_64": [], "volume_rmse": []} for k in settings}
    for _ in range(args.rounds):
        for name, packed in settings.items():
            R.VolumeRenderer.by_cells = packed != "ad"
            R.VolumeRenderer.packed_cells = None if packed == "ad" else packed
            row = run("raycast", truth, targets, sensors, iterations=args.iterations, lr=0.02, spp=1, scale=4.0,
                      eval_spp=1, volpath_spp=0)
            out[name]["per_iteration_16"].append(row["seconds_per_iteration_16"])
            out[name]["per_iteration_64"].append(row["seconds_per_iteration_64"])
            out[name]["volume_rmse"].append(row["volume_rmse"])
            print(name, f"{row['seconds_per_iteration_16']:.4f} {row['seconds_per_iteration_64']:.4f} "
                  f"rmse {row['volume_rmse']:.5f}", flush=True)
    R.VolumeRenderer.by_cells, R.VolumeRenderer.packed_cells = True, None
    summary = {k: {m: float(np.median(v[m])) for m in v} for k, v in out.items()}
    for k, v in summary.items():
        print(f"{k:14s} 16^3 {v['per_iteration_16']:.4f} s  64^3 {v['per_iteration_64']:.4f} s")
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
                   "commit": git_rev(), "args": vars(args), "median": summary, "all": out}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
