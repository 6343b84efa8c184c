"""Throughput of the raycast integrator.

256^3 float32 volume, 512x512 image, f = 2, unshaded, post-classified with a
piecewise-linear TF, one sample per pixel. Reports the first frame (with
kernel compilation) separately, then seconds per frame (median of the
later frames) and millions of samples per second (samples actually taken,
counted by the kernel itself).

    python benchmarks/throughput.py [--n 256] [--res 512] [--f 2] [--frames 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from baseline import lookup_ceiling
from baseline import run as run_baseline
from common import BENCH_TF, git_rev, machine, save_json, sphere_density, timed, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256, help="grid size n^3")
    ap.add_argument("--res", type=int, default=512, help="image size res^2")
    ap.add_argument("--f", type=float, default=2.0, help="samples per voxel")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--order", default="post", choices=["post", "pre"])
    ap.add_argument("--interpolation", default="trilinear", choices=["trilinear", "goss"])
    ap.add_argument("--shading", default="none", choices=["none", "phong"])
    ap.add_argument("--compositing", default="front_to_back", choices=["front_to_back", "back_to_front"])
    ap.add_argument("--bits", type=int, default=0, help="accumulation buffer bits (0: float)")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": args.f, "tf": "linear", "tf_points": BENCH_TF,
             "order": args.order, "interpolation": args.interpolation, "shading": args.shading,
             "compositing": args.compositing, "accumulation_bits": args.bits}
    scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    renderer = scene.integrator().renderer
    renderer.count_samples = True

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    first, times = timed(frame, args.frames)
    samples = float(dr.sum(renderer.last_steps)[0])
    per_frame = statistics.median(times)
    base_s, base_samples = run_baseline(sphere_density(128), args.res, 256)
    base_rate = base_samples / base_s / 1e6
    ceiling = lookup_ceiling(sphere_density(args.n), args.res, 256)
    result = {
        "benchmark": "throughput",
        "date": time.strftime("%Y-%m-%d"),
        "machine": machine(),
        "variant": args.variant,
        "threads": dr.thread_count() if hasattr(dr, "thread_count") else None,
        "commit": git_rev(),
        "grid": args.n,
        "image": args.res,
        "f": args.f,
        "order": args.order,
        "interpolation": args.interpolation,
        "shading": args.shading,
        "compositing": args.compositing,
        "accumulation_bits": args.bits,
        "first_frame_s": first,
        "frame_s": per_frame,
        "frame_s_all": times,
        "samples": samples,
        "msamples_per_s": samples / per_frame / 1e6,
        "mean_image": float(np.mean(np.array(frame()))),
        "baseline_msamples_per_s": base_rate,
        "rate_vs_baseline": samples / per_frame / 1e6 / base_rate,
        "lookup_only_msamples_per_s": ceiling,
    }
    print(f"{args.order}/{args.interpolation}/{args.shading}/{args.compositing}/{args.bits} bits, "
          f"{args.n}^3 grid, {args.res}^2 image, f={args.f}: "
          f"first frame {first:.3f} s (with compilation), "
          f"then {per_frame:.3f} s/frame, {samples / 1e6:.1f} M samples, "
          f"{result['msamples_per_s']:.0f} M samples/s; plain Dr.Jit march (128^3, 256 steps) "
          f"{base_rate:.0f} M samples/s in the same run: ratio {result['rate_vs_baseline']:.2f}; loops that only "
          f"look the data up: trilinear {ceiling['trilinear']:.0f}, nearest {ceiling['nearest']:.0f} M samples/s")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
