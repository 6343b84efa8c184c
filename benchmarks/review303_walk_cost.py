"""review303: the cost of the camera rays' walk for hidden lamps inside a medium (rcq.march.surfaces._walk_lamps), the
render with :data:`rcq.march.surfaces.LAMPS_IN_MEDIA_STOP` off (review296's pass, no walk), on with every ray walking
(LAMP_RAYS_ONLY off) and on with the lamp's rays alone, and the same rectangle without its emitter (a plain surface,
no walk: the cost of drawing the lamp's face alone), in turn in one process, paired medians;
tests/test_review303.py's ball of fog with a lamp at its centre (homogeneous and a 16^3 blob), its 24 x 24 camera at
spp samples a pixel, synced (dr.sync_thread) around each.

    PYTHONPATH=. python benchmarks/review303_walk_cost.py [spp] [reps]
"""
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq

rcq.set_variant()

from rcq.march import surfaces  # noqa: E402
from tests.test_review303 import _ball_scene  # noqa: E402

CONFIGS = {"pass": (False, True, True), "walk all": (True, False, True), "walk lamp rays": (True, True, True),
           "plain surface": (True, True, False)}  # (LAMPS_IN_MEDIA_STOP, LAMP_RAYS_ONLY, the rectangle emits)


def main():
    spp = int(sys.argv[1]) if len(sys.argv) > 1 else 256
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 7
    for kind in ("homogeneous", "heterogeneous"):
        scenes = {True: _ball_scene(kind), False: _ball_scene(kind, emits=False)}
        times = {k: [] for k in CONFIGS}
        for i in range(reps + 1):
            for name, (stop, only, emits) in CONFIGS.items():
                surfaces.LAMPS_IN_MEDIA_STOP, surfaces.LAMP_RAYS_ONLY = stop, only
                dr.sync_thread()
                t0 = time.perf_counter()
                dr.eval(mi.render(scenes[emits], spp=spp, seed=i))
                dr.sync_thread()
                if i:  # (the first round compiles)
                    times[name].append(time.perf_counter() - t0)
        base = np.array(times["pass"])
        print(f"{kind}: " + "; ".join(
            f"{name} {np.median(t) * 1e3:.1f} ms (x{np.median(np.array(t) / base):.2f} of pass, paired median)"
            for name, t in times.items()))


if __name__ == "__main__":
    main()
