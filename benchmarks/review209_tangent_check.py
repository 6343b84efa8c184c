"""review209: the cost of telling a gridvolume's filter and wrap mode apart by Mitsuba's lookup of a random field
(``rcq/volume/grid.py``'s RESOLVE_BY_TANGENT), which runs at a grid's first reading where its data match several
pairs (a constant grid). Alternated with it off in one process: a constant N^3 grid in a cube, a 64^2 view at
4 spp, each sample a fresh scene's load and first render (the reading, the check and the placement with it).

    python benchmarks/review209_tangent_check.py [--variant llvm_ad_rgb] [--pairs 5] [--n 128] [--off-first]
"""

import argparse
import platform
import time
import warnings

import mitsuba as mi
import numpy as np
from common import add_variant

ap = argparse.ArgumentParser()
add_variant(ap)
ap.add_argument("--pairs", type=int, default=5)
ap.add_argument("--n", type=int, default=128)
ap.add_argument("--off-first", action="store_true", help="each pair off then on (the order's share)")
args = ap.parse_args()
warnings.simplefilter("ignore")
mi.set_variant(args.variant)
import rcq  # noqa: E402,F401
import rcq.volume.grid as grid_mod  # noqa: E402

T = mi.ScalarTransform4f
grid = mi.VolumeGrid(np.full((args.n,) * 3 + (1,), 0.5, np.float32))


def first_render() -> float:
    t = time.perf_counter()
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[1.5, 1, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": 64, "height": 64}},
        "em": {"type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "grid": grid, "filter_type": "nearest",
                                          "to_world": T().translate(-1).scale(2)}}}})
    np.array(mi.render(scene))
    return time.perf_counter() - t


first_render()  # kernels compiled once
times = {True: [], False: []}
for _ in range(args.pairs):
    for switch in ((False, True) if args.off_first else (True, False)):
        grid_mod.RESOLVE_BY_TANGENT = switch
        times[switch].append(first_render())
on, off = np.median(times[True]), np.median(times[False])
print(f"{platform.node()} {args.variant} {args.n}^3 constant grid, nearest: load + first render, "
      f"tangent check on {on:.3f} s, off {off:.3f} s (medians of {args.pairs}), on/off {on / off:.3f}; "
      f"pairs {[round(a / b, 3) for a, b in zip(times[True], times[False], strict=True)]}")
