"""review249: what an area light costs in single scattering, against a point light at its centre.

test_review249's blob (16^3 Gaussian, scale 4, albedo 0.8, isotropic, f = 8) lit by one light of each kind in
turn: a ``point`` light at (0, 3, 0); the ``area`` rectangle of test_review249 centred there (a point drawn on it
per march sample by its ``sample_direction``, its shadow march up to it); a ``sphere`` area light behind the blob;
and, for scale, a ``constant`` environment (``env_samples`` 1). Each frame at RES^2, SPP samples a pixel, timed
warm, the kinds alternated one frame at a time, ROUNDS rounds: the median of each kind and its ratio to the point
light's, with ``/proc/loadavg`` before and after. Also the reverse-mode gradient of sigma_t.data (one backward
of the image mean), alternated likewise.

    PYTHONPATH=<checkout> python benchmarks/review249_area.py [--res 64] [--spp 4] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant


def _load() -> str:
    with open("/proc/loadavg", encoding="utf-8") as fh:
        return " ".join(fh.read().split()[:3])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=7)
    add_variant(ap)
    args = ap.parse_args(argv)
    import warnings

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    import rcq  # noqa: F401 (registers raycast)

    warnings.simplefilter("ignore")
    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    lights = {
        "point": {"pt": {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}},
        "area rectangle": {"lamp": {"type": "rectangle",
                                    "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90).scale(0.7),
                                    "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 4, 3]}}}},
        "area sphere": {"ball": {"type": "sphere", "center": [1.8, 1.2, -1.5], "radius": 0.4,
                                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [2, 3, 4]}}}},
        "constant sky": {"sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}},
    }

    def scene(lamp):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 8, "termination": 0.0}, **lamp,
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 4.0,
                                  "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob), "accel": False,
                                              "to_world": T().translate([-1, -1, -1]).scale(2)}}},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": args.res, "height": args.res,
                                "rfilter": {"type": "box"}}}})

    scenes = {k: scene(v) for k, v in lights.items()}
    params = {k: mi.traverse(s) for k, s in scenes.items()}
    keys = {k: next(n for n in p.keys() if n.endswith("sigma_t.data")) for k, p in params.items()}

    def forward(k):
        t = time.perf_counter()
        dr.eval(mi.render(scenes[k], spp=args.spp, seed=1))
        dr.sync_thread()
        return time.perf_counter() - t

    def backward(k):
        p = params[k]
        dr.enable_grad(p[keys[k]])
        p.update()
        t = time.perf_counter()
        img = mi.render(scenes[k], p, spp=args.spp, seed=1, seed_grad=2)
        dr.backward(dr.mean(img, axis=None))
        dr.eval(dr.grad(p[keys[k]]))
        dr.sync_thread()
        took = time.perf_counter() - t
        dr.disable_grad(p[keys[k]])
        p.update()
        return took

    print(f"load before: {_load()}")
    for name, fn in (("forward", forward), ("gradient", backward)):
        for k in scenes:  # warm-up: kernels compiled
            fn(k)
        times = {k: [] for k in scenes}
        for _ in range(args.rounds):
            for k in scenes:
                times[k].append(fn(k))
        base = statistics.median(times["point"])
        for k, v in times.items():
            m = statistics.median(v)
            print(f"{name:8s} {k:15s} median {m * 1e3:8.1f} ms  ratio to point {m / base:5.2f}  "
                  f"(min {min(v) * 1e3:.1f}, max {max(v) * 1e3:.1f})")
    print(f"load after: {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
