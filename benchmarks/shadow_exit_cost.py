"""What shadow rays that leave through the medium's shape cost, against the grid-box shadow march.

A sphere medium (radius 0.8 in the grid's [-1, 1]^3 box; the scatter.xml blobs,
albedo 0.8, one directional light, no environment): shadow rays walked through
the shape with ``scene.ray_intersect`` (right: where volpath's leave) against
the box-clipped shadow march raycast used before (wrong on this scene: 13
standard errors off, tests/march/test_scatter_shapes.py). Alternating, in one
process, after a warm-up of each.

    python benchmarks/shadow_exit_cost.py [--res 96] [--spp 4] [--rounds 5] [--json results-shadow-exit.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, git_rev, machine, save_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi

    import rcq
    import rcq.scenes
    from rcq.march import scatter

    rcq.set_variant(args.variant)
    T = mi.ScalarTransform4f

    def scene():
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 2.0},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": args.res, "height": args.res, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": args.spp}},
            "sun": {"type": "directional", "direction": [-0.5, -1, -0.3], "irradiance": {"type": "rgb", "value": 3.0}},
            "ball": {"type": "sphere", "radius": 0.8, "bsdf": {"type": "null"},
                     "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 6.0,
                                  "phase": {"type": "hg", "g": 0.3},
                                  "sigma_t": {"type": "gridvolume", "filename": rcq.scenes.path("data/absorb.vol"),
                                              "to_world": T().translate([-1, -1, -1]).scale(2)}}}})

    original = scatter.make_shadow
    box = lambda grid, dt, exit=None: original(grid, dt, None)  # noqa: E731
    modes = {"shape exit": original, "grid box (before)": box}
    scenes = {k: scene() for k in modes}
    times = {k: [] for k in modes}

    def frame(k):
        scatter.make_shadow = modes[k]
        try:
            t0 = time.perf_counter()
            img = mi.render(scenes[k], spp=args.spp, seed=1)
            dr.eval(img)
            dr.sync_thread()
            return time.perf_counter() - t0
        finally:
            scatter.make_shadow = original

    for k in modes:
        frame(k)
    for r in range(args.rounds):
        for k in (list(modes) if r % 2 == 0 else list(reversed(modes))):
            times[k].append(frame(k))
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["shape exit"] / med["grid box (before)"]
    for k in modes:
        print(f"{k}: {med[k]:.3f} s per frame ({args.res}^2, {args.spp} spp)")
    print(f"shape exit / grid box: {ratio:.2f}")
    if args.json:
        save_json(args.json, {"machine": machine(), "git": git_rev(), "date": time.strftime("%Y-%m-%d"),
                              "args": vars(args), "seconds": med, "all": times, "ratio": ratio})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
