"""review161: the walk with its lost crossings (``rcq.march.extent.LOST_CROSSINGS``) against review157's walk
(the code before), as the forward render's speed, alternated in one process.

    python benchmarks/review161_ab.py [--rounds 8] [--frames 5] [--n 128] [--res 256] [--shift 0]
        [--cases sphere,mesh,tube] [--albedo 0] [--walk] [--json out.json] [--variant llvm_ad_rgb]

Cases (benchmarks/common.py's sphere density and view, its TF, f = 2, 1 spp): ``sphere`` (the medium in a sphere of
radius 1 inside the grid's box [-1, 1]^3: the scene walk's pieces), ``mesh`` (in a cube mesh of half-width 0.55
turned by 37 degrees) and ``tube`` (a cylinder of radius 0.8 and length 1.6 turned likewise, capped by two disks);
``--shift`` translates the grid, the shape and the camera. Both switch settings have their
own kernels, compiled by a first frame each; then each round renders ``--frames`` frames of each setting, their
order alternated from round to round, and takes each setting's median; the ratio new / old is paired per round,
its median and range reported with the images' largest difference. ``--albedo A`` (> 0): physical mode, albedo A,
scale 4 and a sun (single scattering: every march sample's shadow ray walks the shape too). ``--walk``: the camera
rays' pieces alone (``medium_intervals`` of the res^2 rays, one piece each, evaluated), the part that changed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import BENCH_TF, add_variant, machine, sphere_density, volume_scene  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    add_variant(ap)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--shift", type=float, default=0.0)
    ap.add_argument("--cases", default="sphere,mesh,tube")
    ap.add_argument("--albedo", type=float, default=0.0, help="> 0: physical mode, a sun, single scattering")
    ap.add_argument("--walk", action="store_true", help="time the pieces' walk alone (medium_intervals, one piece)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from rcq.march import extent
    from rcq.march.extent import medium_intervals

    T = mi.ScalarTransform4f
    shift = (np.array([1.0, -0.7, 0.4]) * args.shift).tolist()
    summary = {}
    for case in args.cases.split(","):
        integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
        if args.albedo > 0.0:  # physical mode, single scattering of a sun: the shadow rays walk the shape too
            integ = {"type": "raycast", "samples_per_voxel": 2.0}
        d = volume_scene(sphere_density(args.n), res=args.res, integrator=integ)
        interior = d["cube"]["interior"]
        if args.albedo > 0.0:
            interior.update({"albedo": args.albedo, "scale": 4.0})
            d["sun"] = {"type": "directional", "direction": [-0.5, -1.0, -0.3], "irradiance": 3.0}
        interior["sigma_t"]["to_world"] = T().translate(shift) @ interior["sigma_t"]["to_world"]
        d["sensor"]["to_world"] = T().translate(shift) @ d["sensor"]["to_world"]
        if case == "sphere":
            d["cube"] = {"type": "sphere", "center": shift, "radius": 1.0, "bsdf": {"type": "null"},
                         "interior": interior}
        elif case == "tube":  # a capped cylinder of radius 0.8 and length 1.6 turned by 37 degrees, its caps facing out
            axis = (np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)).tolist()
            tube = T().translate(shift).rotate(axis, 37.0) @ T().translate([0, 0, -0.8]) @ T().scale([0.8, 0.8, 1.6])
            d["fog"] = dict(interior, id="fog")
            ref = {"type": "ref", "id": "fog"}
            del d["cube"]
            d["tube"] = {"type": "cylinder", "to_world": tube, "bsdf": {"type": "null"}, "interior": ref}
            d["cap0"] = {"type": "disk", "to_world": tube @ T().scale([1.0, -1.0, -1.0]), "bsdf": {"type": "null"},
                         "interior": ref}
            d["cap1"] = {"type": "disk", "to_world": tube @ T().translate([0.0, 0.0, 1.0]), "bsdf": {"type": "null"},
                         "interior": ref}
        else:
            axis = (np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)).tolist()
            d["cube"]["to_world"] = T().translate(shift).rotate(axis, 37.0).scale(0.55)
        scene = mi.load_dict(d)

        def frame(exact, scene=scene):
            extent.LOST_CROSSINGS = exact
            if args.walk:  # the camera rays' pieces alone (the walk's kernel), not the render
                sensor = scene.sensors()[0]
                i = dr.arange(mi.UInt32, args.res * args.res)
                px = (mi.Point2f(mi.Float(i % args.res), mi.Float(i // args.res)) + 0.5) / args.res
                ray, _ = sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), px, mi.Point2f(0.5, 0.5))
                sh = next(sh for sh in scene.shapes() if sh.is_medium_transition())
                pieces = medium_intervals(scene, sh, sh.interior_medium(), ray.o, ray.d, ray.maxt, mi.Bool(True),
                                          k_max=1)
                dr.eval(pieces)
                dr.sync_thread()
                return np.array([np.array(mi.Float(dr.select(b > a, b - a, 0.0))) for a, b in pieces])
            img = mi.render(scene, spp=1, seed=1)
            dr.eval(img)
            dr.sync_thread()
            return img

        imgs = {e: np.array(frame(e)) for e in (False, True)}  # compile both kernels
        assert args.walk or not scene.integrator().renderer._box_path
        times = {False: [], True: []}
        ratios = []
        for r in range(args.rounds):
            med = {}
            for exact in ((False, True) if r % 2 == 0 else (True, False)):
                ts = []
                for _ in range(args.frames):
                    t0 = time.perf_counter()
                    frame(exact)
                    ts.append(time.perf_counter() - t0)
                med[exact] = statistics.median(ts)
                times[exact].append(med[exact])
            ratios.append(med[True] / med[False])
        extent.LOST_CROSSINGS = True
        summary[case] = {"old_s": statistics.median(times[False]), "new_s": statistics.median(times[True]),
                         "ratio_median": statistics.median(ratios), "ratio_min": min(ratios),
                         "ratio_max": max(ratios), "ratios": ratios,
                         "image_max_diff": float(np.abs(imgs[True] - imgs[False]).max())}
        s = summary[case]
        print(f"{case:8s} old {s['old_s'] * 1e3:8.1f} ms  new {s['new_s'] * 1e3:8.1f} ms"
              f"  ratio x{s['ratio_median']:.3f} ({s['ratio_min']:.3f}-{s['ratio_max']:.3f})"
              f"  image max diff {s['image_max_diff']:.2g}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine(), "args": vars(args), "summary": summary}, f, indent=1)


if __name__ == "__main__":
    main()
