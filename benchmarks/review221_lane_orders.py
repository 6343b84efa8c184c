"""review221: preview renders alternating spp 1 and 4 at 256^2 (a 128^3 grid, f = 1, post, unshaded: the
throughput scene's TF), the tile orders kept by film and spp (``rcq.renderer.KEEP_LANE_ORDERS``) against the one
order of before, rebuilt at each change of spp; a scene an arm, the arms alternated round by round in one process
(A B, B A, ...), each round rendering spp 1, 4, 1, 4 in each. Prints paired medians of the render time at each
spp, the time a render spends in ``VolumeRenderer._lane_order`` (its orders evaluated), the rebuild's own time
(:func:`rcq.renderer._tile_lanes`, its inverse and the two ``mi.UInt32``), and whether the images match.

    cd benchmarks && python review221_lane_orders.py --rounds 9
"""

from __future__ import annotations

import argparse
import time

import drjit as dr
import numpy as np
from common import BENCH_TF, add_variant, machine, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=9)
    add_variant(ap)
    args = ap.parse_args(argv)
    import mitsuba as mi

    import rcq
    import rcq.renderer as R

    rcq.set_variant(args.variant)
    integ = {"type": "raycast", "tf": "linear", "tf_points": BENCH_TF, "samples_per_voxel": 1.0, "order": "post",
             "interpolation": "trilinear", "shading": "none"}
    data = sphere_density(args.n)
    scenes = {keep: mi.load_dict(volume_scene(data, res=args.res, integrator=integ)) for keep in (True, False)}
    times = {(keep, spp): [] for keep in (True, False) for spp in (1, 4)}
    ordering = {(keep, spp): [] for keep in (True, False) for spp in (1, 4)}  # the time in _lane_order itself
    order_of = type(scenes[True].integrator().renderer)._lane_order
    spent = [0.0]

    def timed(self, *a, **k):
        t0 = time.perf_counter()
        try:
            out = order_of(self, *a, **k)
            if out is not None:
                dr.eval(*out)
                dr.sync_thread()
            return out
        finally:
            spent[0] += time.perf_counter() - t0

    for scene in scenes.values():  # (a scene an arm: the kept orders of one stay kept across the rounds)
        renderer = scene.integrator().renderer
        renderer._lane_order = timed.__get__(renderer)
    images = {}
    for r in range(args.rounds + 1):
        for keep in ((True, False) if r % 2 else (False, True)):
            R.KEEP_LANE_ORDERS = keep
            for spp in (1, 4, 1, 4):
                spent[0] = 0.0
                t = time.perf_counter()
                img = mi.render(scenes[keep], spp=spp, seed=1)
                dr.eval(img)
                dr.sync_thread()
                if r:  # (round 0 compiles)
                    times[keep, spp].append(time.perf_counter() - t)
                    ordering[keep, spp].append(spent[0])
                images[keep, spp] = np.array(img)
    build = []
    for _ in range(2 * args.rounds + 1):
        t = time.perf_counter()
        perm = R._tile_lanes(args.res, args.res, 4)
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(perm.size, dtype=np.uint32)
        a, b = mi.UInt32(perm), mi.UInt32(inverse)
        dr.eval(a, b)
        dr.sync_thread()
        build.append(time.perf_counter() - t)
    print(machine())
    print(f"{args.res}^2, {args.n}^3 grid; rebuild of the spp 4 order alone: median {np.median(build) * 1e3:.2f} ms")
    for spp in (1, 4):
        kept, one = np.array(times[True, spp]), np.array(times[False, spp])
        ratios = kept / one
        print(f"spp {spp}: kept {np.median(kept) * 1e3:.1f} ms, one order {np.median(one) * 1e3:.1f} ms, paired "
              f"median kept/one {np.median(ratios):.3f} ({ratios.min():.2f}-{ratios.max():.2f}, {ratios.size} "
              f"renders), image equal {np.array_equal(images[True, spp], images[False, spp])}; in _lane_order: "
              f"kept {np.median(ordering[True, spp]) * 1e3:.2f} ms, one order "
              f"{np.median(ordering[False, spp]) * 1e3:.2f} ms a render (median)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
