"""How the cost of a frame scales: image size, grid size, f, empty space.

post, unshaded, linear TF, the sphere-like density of the throughput
benchmark, 1 spp, median of 3 frames after a warm-up frame, empty-space
skipping on (and off, for the empty-fraction rows).

    python benchmarks/scaling.py [--json results-scaling.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from common import BENCH_TF, git_rev, machine, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", default="results-scaling.json")
    ap.add_argument("--max-grid", type=int, default=512)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant("llvm_ad_rgb")

    def time_frame(data, res, f, skip=True):
        integ = {"type": "raycast", "samples_per_voxel": float(f), "tf": "linear", "tf_points": BENCH_TF,
                 "empty_space_skipping": skip}
        scene = mi.load_dict(volume_scene(data, res=res, integrator=integ))
        r = scene.integrator().renderer
        r.count_samples = True

        def frame():
            t0 = time.perf_counter()
            dr.eval(mi.render(scene, spp=1))
            dr.sync_thread()
            return time.perf_counter() - t0

        frame()
        sec = statistics.median(frame() for _ in range(3))
        return sec, float(dr.sum(r.last_steps)[0]) / 1e6

    rows = []

    def row(kind, value, data, res, f, skip=True):
        sec, ms = time_frame(data, res, f, skip)
        rows.append({"vary": kind, "value": value, "seconds": sec, "msamples": ms})
        print(f"{kind:14s} {value!s:>10s}: {sec:.3f} s, {ms:.1f} M samples, {ms / sec:.0f} M samples/s")

    d256 = sphere_density(256)
    for res in (256, 512, 1024):
        row("image", f"{res}^2", d256, res, 2)
    for n in (64, 128, 256, 512):
        if n <= args.max_grid:
            row("grid", f"{n}^3", sphere_density(n), 512, 2)
    for f in (0.5, 1, 2, 4, 8):
        row("f", f, d256, 512, f)
    c = (np.arange(256, dtype=np.float32) + 0.5) / 256 - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij", sparse=True)
    r = np.sqrt(x * x + y * y + z * z)
    for radius in (0.5, 0.35, 0.2, 0.1):
        data = np.clip(1.0 - (r / radius) ** 2, 0, 1).astype(np.float32)
        empty = float(np.mean(data == 0))
        for skip in (True, False):
            row("empty" + ("" if skip else " (no skip)"), f"{empty:.2f}", data, 512, 2, skip)
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "rows": rows}, fh,
                  indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
