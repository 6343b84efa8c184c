"""Per-sample cost of rcq options, as ratios measured in one run.

Renders the throughput scene (256^3, 512^2, f = 2, post, linear TF) with a
baseline option set and with each variant, alternating, several frames each
after a warm-up frame, and reports the median time per sample of each
relative to the baseline's (same process, same machine state).

    python benchmarks/option_cost.py [--n 256] [--res 512] [--frames 4] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, sphere_density, volume_scene

VARIANTS = {
    "float front-to-back (baseline)": {},
    "empty-space skipping off": {"empty_space_skipping": False},
    "fixed 16-bit front-to-back": {"accumulation_bits": 16},
    "fixed 32-bit front-to-back": {"accumulation_bits": 32},
    "float back-to-front": {"compositing": "back_to_front"},
    "fixed 16-bit back-to-front": {"compositing": "back_to_front", "accumulation_bits": 16},
    "phong shading": {"shading": "phong"},
    "pre / Goss": {"order": "pre", "interpolation": "goss"},
    "preintegrated (auto table)": {"order": "preintegrated"},
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    base = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    scenes = {}
    for name, extra in VARIANTS.items():
        scene = mi.load_dict(volume_scene(data, res=args.res, integrator={**base, **extra}))
        scene.integrator().renderer.count_samples = True
        scenes[name] = scene

    def frame(scene):
        t0 = time.perf_counter()
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        return time.perf_counter() - t0

    for scene in scenes.values():  # warm-up: compile every kernel first
        frame(scene)
    times = {name: [] for name in scenes}
    for _ in range(args.frames):  # alternate, so that machine noise hits all alike
        for name, scene in scenes.items():
            times[name].append(frame(scene))
    rows = []
    for name, scene in scenes.items():
        samples = float(dr.sum(scene.integrator().renderer.last_steps)[0])
        sec = statistics.median(times[name])
        rows.append({"option": name, "seconds": sec, "samples": samples, "ns_per_sample": 1e9 * sec / samples})
    base_ns = rows[0]["ns_per_sample"]
    for r in rows:
        r["ratio"] = r["ns_per_sample"] / base_ns
        print(f"{r['option']:32s} {r['seconds']:.3f} s/frame  {r['samples'] / 1e6:6.1f} M samples  "
              f"{r['ns_per_sample']:.2f} ns/sample  x{r['ratio']:.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(),
                       "grid": args.n, "image": args.res, "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
