"""Early ray termination: time and error against the threshold, in one run.

The throughput scene (256^3, 512^2, f = 2, post, unshaded), rendered with
``termination`` from 0 (off) to 3e-2; every setting is compiled first, then
all are timed alternately (median of 5 frames). The error is against the
render without termination (same rays, same float32 arithmetic), so it is
the termination's error alone. Its bound: stopping at a remaining
transmittance T leaves out at most T times the largest colour behind (1
here), i.e. 255 T LSB of an 8-bit image.

    python benchmarks/termination.py [--json results-termination.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

THRESHOLDS = (0.0, 1e-4, 1e-3, 3e-3, 255 / 32767, 1e-2, 3e-2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--json", default="results-termination.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(256)
    scenes = {}
    for thr in THRESHOLDS:
        integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
                 "termination": thr}
        d = volume_scene(data, res=512, integrator=integ, env=False)
        d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
        scene = mi.load_dict(d)
        scene.integrator().renderer.count_samples = True
        scenes[thr] = scene

    def frame(scene):
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    images, samples = {}, {}
    for thr, scene in scenes.items():  # compile each, keep its image
        images[thr] = np.array(frame(scene), dtype=np.float64)
        samples[thr] = float(dr.sum(scene.integrator().renderer.last_steps)[0])
    times = {thr: [] for thr in THRESHOLDS}
    for _ in range(args.frames):
        for thr, scene in scenes.items():
            t0 = time.perf_counter()
            frame(scene)
            times[thr].append(time.perf_counter() - t0)
    rows = []
    base = statistics.median(times[0.0])
    for thr in THRESHOLDS:
        err = np.abs(images[thr] - images[0.0])
        med = statistics.median(times[thr])
        rows.append({"termination": thr, "frame_s": med, "samples": samples[thr], "speedup_vs_off": base / med,
                     "max_abs_error": float(err.max()), "max_lsb8": float(err.max() * 255),
                     "bound_lsb8": 255 * thr, "rmse": float(np.sqrt(np.mean(err ** 2)))})
        r = rows[-1]
        print(f"termination {thr:.2e}: {med:.3f} s/frame ({r['speedup_vs_off']:.2f}x off), "
              f"{samples[thr] / 1e6:.1f} M samples, max error {r['max_lsb8']:.3f} LSB (bound {255 * thr:.3f}), "
              f"RMSE {r['rmse']:.1e}", flush=True)
    save_json(args.json, {"benchmark": "termination", "date": time.strftime("%Y-%m-%d"), "machine": machine(),
                          "commit": git_rev(), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
