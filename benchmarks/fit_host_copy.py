"""A fit step's host work on new grid data: the time of a physical-mode density fit's iteration and the share
of it spent copying each new ``sigma_t.data`` to the host and checking it there (rcq.volume.grid._rebound:
the copy, the NaN/Inf check, the block bounds of empty-space skipping).

    python benchmarks/fit_host_copy.py [--n 64] [--res 64] [--iterations 12] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time

import numpy as np
from common import add_variant, git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=64, help="grid size")
    ap.add_argument("--res", type=int, default=64, help="film size")
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    from density_tomography import scene_dict, tutorial_sensors

    from rcq.analysis import fit
    from rcq.scenes.generate import blobs

    truth = np.asarray(blobs((args.n,) * 3), np.float32)
    sensors = tutorial_sensors(args.res, 2)
    target_scene = mi.load_dict(scene_dict(truth, {"type": "raycast"}, 4.0))
    targets = fit.render_views(target_scene, sensors, spp=1, seed=3)
    start = (0.002 * (1.0 + np.random.default_rng(7).uniform(0, 1, (args.n,) * 3))).astype(np.float32)
    scene = mi.load_dict(scene_dict(start, {"type": "raycast"}, 4.0))
    key = fit.find_key(mi.traverse(scene), "sigma_t.data")
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    res = fit.fit_parameters(scene, targets, [key], sensors=sensors, iterations=args.iterations, lr=0.02, spp=1,
                             bounds={key: (1e-6, 1.0)}, step="view")
    prof.disable()
    total = time.perf_counter() - t0
    st = pstats.Stats(prof)
    parts = {}
    for (file, _, fn), (_, _, _, cum, _) in st.stats.items():
        if fn in ("_rebound", "_check_finite", "_block_extrema", "_block_bound", "_device_values") and "rcq" in file:
            parts[fn] = parts.get(fn, 0.0) + cum
    secs = res.seconds[2:] or res.seconds
    out = {"machine": machine(), "rev": git_rev(), "variant": args.variant, "n": args.n, "res": args.res,
           "views": len(sensors), "iterations": args.iterations,
           "seconds_per_iteration_median": float(np.median(secs)), "profiled_total_s": total,
           "host_parts_cumulative_s": parts,
           "host_parts_per_iteration_s": {k: v / args.iterations for k, v in parts.items()}}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
