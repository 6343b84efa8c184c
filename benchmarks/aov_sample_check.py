"""review178's check in raycast's ``sample()`` under an outer integrator (``_refuse_naive_ad``: refuses a
derivative recorded through Mitsuba's ``aov``/``moment``) against no check, alternated in one process: the primal
``mi.render`` of an ``aov`` integrator around raycast, a 32^3 grid at 64^2, 1 spp; medians of ``--repeats``.

    cd benchmarks && ../.venv/bin/python aov_sample_check.py [--repeats 8]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=8)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq.plugins.raycast as RP

    T = mi.ScalarTransform4f
    data = np.random.default_rng(0).uniform(0.1, 0.9, (32, 32, 32, 1)).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "aov", "aovs": "dd.y:depth", "inner": {"type": "raycast"}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "sigma_t": {
                     "type": "gridvolume", "data": mi.TensorXf(data),
                     "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
    checked = RP._refuse_naive_ad
    times = {"check": [], "none": []}
    try:
        for rep in range(args.repeats + 1):
            for name in (("check", "none") if rep % 2 == 0 else ("none", "check")):
                RP._refuse_naive_ad = checked if name == "check" else (lambda *a: None)
                t0 = time.perf_counter()
                dr.eval(mi.render(scene, spp=1, seed=rep))
                dr.sync_thread()
                if rep:
                    times[name].append(time.perf_counter() - t0)
    finally:
        RP._refuse_naive_ad = checked
    m = {k: statistics.median(v) for k, v in times.items()}
    print(f"{machine()}, {args.variant}, at {git_rev()}: aov around raycast, 64^2: with the check {m['check']:.4f} s, "
          f"without {m['none']:.4f} s, ratio {m['check'] / m['none']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
