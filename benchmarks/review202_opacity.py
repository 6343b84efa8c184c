"""review202: the throughput scene (256^3, 512^2, f = 2, post, unshaded, review194_order.py's) with ``opacity_aov``
on, ``tile_lanes`` on against off, alternated frame by frame in one process; the same pair without the opacity AOV
(review194's case) beside it. Prints paired medians of frame time, tiles over rows, and whether the images match.

On the merged code an opacity AOV's render never tiles, so its pair is an A/A; review202 ran it on commits 9385be6
(the AOV's render tiled, its whole compositing state gathered back) and the one after (the opacity alone gathered
back), found both slower than rows and left the AOV's render in rows (BENCHMARKS.md, "review202").

    cd benchmarks && python review202_opacity.py --rounds 21
"""

from __future__ import annotations

import argparse
import time

import drjit as dr
import numpy as np
from common import BENCH_TF, add_variant, machine, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=9)
    add_variant(ap)
    args = ap.parse_args(argv)
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    scenes = {}
    for aov in (True, False):
        integ = {"type": "raycast", "tf": "linear", "tf_points": BENCH_TF, "samples_per_voxel": 2.0, "order": "post",
                 "interpolation": "trilinear", "shading": "none", "opacity_aov": aov}
        scenes[aov] = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    times = {(aov, on): [] for aov in (True, False) for on in (True, False)}
    images = {}
    for r in range(args.rounds + 1):
        for aov in (True, False):
            renderer = scenes[aov].integrator().renderer
            for on in ((True, False) if r % 2 else (False, True)):
                renderer.tile_lanes = on
                t = time.perf_counter()
                img = mi.render(scenes[aov])
                dr.eval(img)
                dr.sync_thread()
                if r:  # (round 0 compiles)
                    times[aov, on].append(time.perf_counter() - t)
                images[aov, on] = np.array(img)
    print(machine())
    for aov in (True, False):
        ratios = np.array(times[aov, True]) / np.array(times[aov, False])
        on, off = np.median(times[aov, True]), np.median(times[aov, False])
        print(f"opacity_aov={aov}: tiles {on:.3f} s, rows {off:.3f} s,"
              f" paired median tiles/rows {np.median(ratios):.3f} (per round {ratios.min():.2f}-{ratios.max():.2f}),"
              f" image equal {np.array_equal(images[aov, True], images[aov, False])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
