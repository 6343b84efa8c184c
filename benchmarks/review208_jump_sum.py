"""(review208, trial) ``rcq.march.skip.JUMP_SUM``: the K gaps' jump as K independent compares and a sum, against the
chain of K selects, alternated in one process on the scaling sphere of empty fraction 0.48 (sample-bound, no interior
gaps to speak of: the compares' cost alone) and the 40 sparse balls; post, unshaded, f = 2, 512^2, 1 spp.

    cd benchmarks && ../.venv/bin/python review208_jump_sum.py --repeat 15
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--res", type=int, default=512)
    add_variant(ap)
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from rcq.march import skip

    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    c = (np.arange(256, dtype=np.float32) + 0.5) / 256 - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij", sparse=True)
    rr = np.sqrt(x * x + y * y + z * z)
    rng = np.random.default_rng(4)
    balls = np.zeros((256, 256, 256), np.float32)
    for cx, cy, cz in rng.uniform(-0.4, 0.4, (40, 3)):
        balls = np.maximum(balls, np.clip(1.0 - ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.06 ** 2, 0, 1))
    scenes = {"sphere 0.48": np.clip(1.0 - (rr / 0.5) ** 2, 0, 1).astype(np.float32), "balls40": balls}
    modes = [("1", 1, False), ("4 chain", 4, False), ("4 sum", 4, True), ("8 chain", 8, False), ("8 sum", 8, True)]
    for name, data in scenes.items():
        scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
        r = scene.integrator().renderer

        def frame(k, jsum, scene=scene, r=r):
            skip.JUMP_SUM = jsum
            r.set_options(skip_gaps=k)
            t0 = time.perf_counter()
            img = mi.render(scene, spp=1)
            dr.eval(img)
            dr.sync_thread()
            return time.perf_counter() - t0, np.array(img)

        ref = frame(1, False)[1]
        for _, k, jsum in modes:
            assert np.array_equal(ref, frame(k, jsum)[1])
        times = {m[0]: [] for m in modes}
        for _ in range(args.repeat):
            for label, k, jsum in modes:
                times[label].append(frame(k, jsum)[0])
        base, base_min = statistics.median(times["1"]), min(times["1"])
        for label in times:
            print(f"{name:12s} {label:8s} median x{statistics.median(times[label]) / base:.3f} "
                  f"min x{min(times[label]) / base_min:.3f} ({statistics.median(times[label]):.4f} s)", flush=True)
        with open("/proc/loadavg", encoding="ascii") as fh:
            print("  load", fh.read().strip(), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
