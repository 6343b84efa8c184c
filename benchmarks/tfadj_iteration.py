"""One TF-reconstruction iteration (tf_reconstruction.py's setup) with the explicit TF adjoint and through AD.

The MNI152 scan, its TF resampled to 64 points, 8 views at ``--res`` (Phong, as tf_reconstruction.py),
targets at 4 spp; from the flat start, ``fit.fit_parameters`` runs ``--iterations`` iterations (8 renders and
8 adjoint replays each, one Adam step) with ``VolumeRenderer.tf_explicit`` on and off, alternated
``--repeats`` times in one process (each first as often); each run's median seconds per iteration after
its first, then the median over the runs and of the paired runs' ratios. Both must follow the same
course (the losses are compared).

    python benchmarks/tfadj_iteration.py [--res 256] [--iterations 3] [--repeats 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
from common import add_variant, git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shading", default="phong", choices=("none", "phong"))
    ap.add_argument("--json", default="results-tfadj-iteration.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading=args.shading)
    integ = scene.integrator()
    truth = fit.resample_tf(integ.options.tf.points, 64)
    integ.set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in truth))
    sensors = fit.orbit_sensors(args.views, args.res, radius=3.9, elevation=25.0, fov=30.0)
    targets = fit.render_views(scene, sensors, spp=4)
    runs = {True: [], False: []}
    losses = {True: None, False: None}
    for rep in range(args.repeats):
        for explicit in ((True, False) if rep % 2 == 0 else (False, True)):  # each first as often
            integ.renderer.tf_explicit = explicit
            fit.set_flat_tf(scene, 0.5, 0.05)
            keys = fit.tf_keys(scene)
            res = fit.fit_parameters(scene, targets, keys, sensors=sensors, iterations=args.iterations, lr=0.02,
                                     bounds={k: (0.0, 1.0) for k in keys})
            runs[explicit].append(res.seconds_per_iteration())
            losses[explicit] = list(res.loss)
    med = {k: statistics.median(v) for k, v in runs.items()}
    pair = statistics.median(e / a for e, a in zip(runs[True], runs[False], strict=True))
    diff = float(np.max(np.abs(np.array(losses[True]) - np.array(losses[False])) / np.array(losses[False])))
    print(f"{args.views} views at {args.res}^2, 64-entry TF, {args.shading}: explicit {med[True]:.3f} s/iteration, "
          f"AD {med[False]:.3f} s/iteration (median of the runs' ratios {pair:.2f}); losses agree to {diff:.1e}")
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "args": vars(args),
                   "seconds_per_iteration": {"explicit": runs[True], "ad": runs[False]},
                   "median": {"explicit": med[True], "ad": med[False]}, "median_ratio": pair,
                   "loss": {"explicit": losses[True], "ad": losses[False]}, "max_rel_loss_diff": diff}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
