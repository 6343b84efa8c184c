"""The environment's single scattering: cost and noise against env_samples (K).

The issue's scene (the scatter.xml blobs, albedo 0.8, HG g = 0.3, a
directional light and a constant environment of 0.2; or an envmap with a
bright patch) rendered at K = 0 (the environment's term off: what the scene
cost before), 1, 2, 4. For each K: seconds per frame (alternating K, median
of the rounds, after a warm-up) and the per-pixel variance of one frame over
seeds; the efficiency 1 / (variance x time) says which K buys the most
precision per second (a K that halves the variance at twice the time is no
better than twice the spp).

    python benchmarks/env_scatter.py [--res 48] [--spp 4] [--rounds 3] [--seeds 6] [--json results-env-scatter.json]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np
from common import add_variant, git_rev, machine, save_json


def _scene(mi, integrator, env, res, spp, vol):
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sun": {"type": "directional", "direction": [-0.5, -1, -0.3],
                 "irradiance": {"type": "rgb", "value": [3.0, 2.8, 2.5]}},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 6.0, "phase": {"type": "hg", "g": 0.3},
                               "sigma_t": {"type": "gridvolume", "filename": vol,
                                           "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}}
    d["env"] = env
    return mi.load_dict(d)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=48)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=6, help="renders per K for the pixel variance (at least 2)")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    if args.seeds < 2:
        ap.error("--seeds: a variance needs at least 2 renders per K")

    import mitsuba as mi

    import rcq
    import rcq.scenes

    rcq.set_variant(args.variant)
    vol = rcq.scenes.path("data/absorb.vol")
    folder = tempfile.mkdtemp(prefix="rcq-env-")
    h, w = 16, 32
    v, u = np.mgrid[0:h, 0:w]
    img = np.full((h, w, 3), 0.05, np.float32) + (0.1 * (1 - v / (h - 1)))[..., None].astype(np.float32)
    img[((u - 9) ** 2 + (v - 4) ** 2) < 10] = [4.0, 3.2, 2.2]
    sky = os.path.join(folder, "sky.exr")
    mi.util.write_bitmap(sky, mi.Bitmap(img), write_async=False)
    envs = {"constant 0.2": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}},
            "envmap": {"type": "envmap", "filename": sky}}
    ks = (0, 1, 2, 4, 8)
    result = {"machine": machine(), "git": git_rev(), "date": time.strftime("%Y-%m-%d"), "args": vars(args),
              "cases": {}}
    import warnings

    warnings.simplefilter("ignore")  # env_samples=0 warns that the term is left out: that is the baseline
    for env_name, env in envs.items():
        scenes = {k: _scene(mi, {"type": "raycast", "samples_per_voxel": 2.0, "env_samples": k}, env,
                            args.res, args.spp, vol) for k in ks}
        for k in ks:  # warm-up: compile
            mi.render(scenes[k], spp=args.spp, seed=0)
        times = {k: [] for k in ks}
        for r in range(args.rounds):
            for k in (ks if r % 2 == 0 else tuple(reversed(ks))):
                t0 = time.perf_counter()
                np.array(mi.render(scenes[k], spp=args.spp, seed=r))
                times[k].append(time.perf_counter() - t0)
        rows = {}
        for k in ks:
            frames = np.stack([np.array(mi.render(scenes[k], spp=args.spp, seed=100 + s))[..., :3]
                               for s in range(args.seeds)])
            var = float(frames.var(axis=0, ddof=1).mean())
            sec = statistics.median(times[k])
            rows[k] = {"seconds": sec, "pixel_variance": var, "mean": float(frames.mean()),
                       "time_vs_k0": sec / statistics.median(times[0]),
                       "efficiency": (1.0 / (var * sec)) if var > 0 else None}
            print(f"{env_name}: K={k}: {sec:.3f} s ({rows[k]['time_vs_k0']:.2f} x K=0), pixel variance {var:.3g}, "
                  f"image mean {rows[k]['mean']:.4f}, 1/(var*s) {rows[k]['efficiency'] or 0:.3g}")
        result["cases"][env_name] = rows
    if args.json:
        save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
