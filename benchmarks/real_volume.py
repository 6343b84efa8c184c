"""The real scan (MNI152 T1, 197 x 233 x 189, from nilearn's wheel) at 512^2.

Seconds per frame and M samples/s for post, pre/Goss and preintegrated,
unshaded and shaded, f = 2, after a warm-up frame (scenes/mni.xml, its T1
preset).

    python benchmarks/real_volume.py [--res 512] [--json results-real-volume.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from common import add_variant, git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--json", default="results-real-volume.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr

    import rcq

    rcq.set_variant(args.variant)
    import rcq.scenes
    from rcq.io.scene import load_scene, render

    mni = rcq.scenes.path("mni.xml")  # its grid is made on first use
    rows = []
    for order, interp in (("post", "trilinear"), ("pre", "goss"), ("preintegrated", "trilinear")):
        for shading in ("none", "phong"):
            if order == "preintegrated" and shading == "phong":
                continue
            scene = load_scene(mni, order=order, shading=shading,
                               res=str(args.res), f="2")
            r = scene.integrator().renderer
            r.set_options(interpolation=interp)
            r.count_samples = True
            t0 = time.perf_counter()
            render(scene)
            first = time.perf_counter() - t0
            times = []
            for _ in range(args.frames):
                t0 = time.perf_counter()
                render(scene)
                times.append(time.perf_counter() - t0)
            sec = statistics.median(times)
            samples = float(dr.sum(r.last_steps)[0])
            rows.append({"order": order, "interpolation": interp, "shading": shading, "first_s": first,
                         "seconds": sec, "msamples": samples / 1e6, "msamples_per_s": samples / sec / 1e6})
            print(f"{order:14s} {interp:9s} {shading:5s} first {first:.2f} s, {sec:.3f} s/frame, "
                  f"{samples / 1e6:.1f} M samples, {samples / sec / 1e6:.0f} M samples/s")
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(),
                   "res": args.res, "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
