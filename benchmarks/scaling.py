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

from common import BENCH_TF, add_variant, git_rev, machine, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", default="results-scaling.json")
    ap.add_argument("--max-grid", type=int, default=512)
    ap.add_argument("--gaps-only", action="store_true",
                    help="only the empty-space rows: per-sample jumps against the walk's longest gap alone, "
                         "the spheres, the demo and the MNI scan")
    ap.add_argument("--res", type=int, default=512, help="film size of the --gaps-only rows")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)

    from rcq.march.skip import Skipper

    def frame(scene):
        t0 = time.perf_counter()
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        return time.perf_counter() - t0

    def time_frame(data, res, f, skip=True):
        integ = {"type": "raycast", "samples_per_voxel": float(f), "tf": "linear", "tf_points": BENCH_TF,
                 "empty_space_skipping": skip}
        scene = mi.load_dict(volume_scene(data, res=res, integrator=integ))
        r = scene.integrator().renderer
        r.count_samples = True
        frame(scene)
        sec = statistics.median(frame(scene) for _ in range(3))
        return sec, float(dr.sum(r.last_steps)[0]) / 1e6

    rows = []

    def gap_rows(name, scene, repeat=5):
        """Per-sample jumps (Skipper.per_sample) against the walk's longest gap alone, alternated,
        the same image bit for bit."""
        r = scene.integrator().renderer
        r.count_samples = True
        out = {}
        for per_sample in (False, True):
            Skipper.per_sample = per_sample
            img = np.array(mi.render(scene, spp=1))
            out[per_sample] = {"img": img, "msamples": float(dr.sum(r.last_steps)[0]) / 1e6, "t": []}
            frame(scene)
        assert np.array_equal(out[False]["img"], out[True]["img"]), name
        for _ in range(repeat):
            for per_sample in (False, True):
                Skipper.per_sample = per_sample
                out[per_sample]["t"].append(frame(scene))
        Skipper.per_sample = True
        for per_sample, label in ((False, "longest gap"), (True, "every gap")):
            o = out[per_sample]
            sec = statistics.median(o["t"])
            rows.append({"vary": f"gaps: {label}", "value": name, "seconds": sec, "msamples": o["msamples"]})
            print(f"{name:12s} {label:12s}: {sec:.3f} s, {o['msamples']:.2f} M samples", flush=True)

    if args.gaps_only:
        import rcq.scenes
        from rcq.io.scene import load_scene

        c = (np.arange(256, dtype=np.float32) + 0.5) / 256 - 0.5
        z, y, x = np.meshgrid(c, c, c, indexing="ij", sparse=True)
        rr = np.sqrt(x * x + y * y + z * z)
        for radius in (0.5, 0.35, 0.2, 0.1):
            data = np.clip(1.0 - (rr / radius) ** 2, 0, 1).astype(np.float32)
            integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
            gap_rows(f"empty {float(np.mean(data == 0)):.2f}",
                     mi.load_dict(volume_scene(data, res=args.res, integrator=integ)))
        # sparse balls: many empty gaps inside each ray's occupied span
        rng = np.random.default_rng(4)
        balls = np.zeros((256, 256, 256), np.float32)
        for cx, cy, cz in rng.uniform(-0.4, 0.4, (40, 3)):
            d2 = ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.06 ** 2
            balls = np.maximum(balls, np.clip(1.0 - d2, 0, 1))
        integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
        gap_rows(f"40 balls {float(np.mean(balls == 0)):.2f}",
                 mi.load_dict(volume_scene(balls, res=args.res, integrator=integ)))
        for name in ("demo", "mni"):
            gap_rows(name, load_scene(rcq.scenes.path(f"{name}.xml"), res=str(args.res), spp="1", f="2",
                                      shading="none"))
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "rows": rows,
                       "res": args.res}, fh, indent=2)
        return 0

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
