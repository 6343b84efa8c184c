"""Every empty gap by default (issue 19, review208): today's default against ``skip_gaps`` 2, 4, 8, the lazy
every-gap walk and ``skip_gaps="auto"``'s choice, samples and time, alternated in one process.

post, unshaded, f = 2, 1 spp, film ``--res``; the scaling table's empty-fraction rows (``scaling.py``: spheres of
radius 0.5, 0.35, 0.2, 0.1 in a 256^3 grid), the 40 sparse balls of ``scaling.py --gaps-only`` and three balls on the
view axis (``gaps_lazy.py``'s; rays cross several gaps), and the MNI scan. Per scene every mode's image is
asserted equal, bit for bit, to skipping off; then ``--repeat`` rounds, each mode once a round (A B C ... A B C
...), medians and minima per mode, ratios against the first mode (today's ``skip_gaps`` 1).

    cd benchmarks && ../.venv/bin/python review208_gaps.py --res 512 --repeat 11 --json results-review208-gaps.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, volume_scene

#: mode -> (skip_gaps, Skipper.every_gap)
MODES = {"1": (1, False), "2": (2, False), "4": (4, False), "8": (8, False), "lazy": (1, True),
         "auto": (0, False)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", default="results-review208-gaps.json")
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=11)
    ap.add_argument("--modes", default="1,2,4,8,lazy,auto", help="comma-separated, the first the baseline: "
                    + ", ".join(MODES))
    ap.add_argument("--only", default="", help="comma-separated scene names (sphere, balls, three, mni)")
    add_variant(ap)
    args = ap.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",")]
    if any(m not in MODES for m in modes):
        ap.error("--modes: " + ", ".join(MODES))

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)

    import rcq.scenes
    from rcq.io.scene import load_scene
    from rcq.march.skip import Skipper

    def set_mode(scene, mode, skip=True):
        k, every = MODES[mode]
        Skipper.every_gap = every
        scene.integrator().renderer.set_options(skip_gaps=k, empty_space_skipping=skip)

    def frame(scene):
        t0 = time.perf_counter()
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        return time.perf_counter() - t0

    rows = []
    estimates = {}

    def gap_rows(name, scene):
        r = scene.integrator().renderer
        r.count_samples = True
        set_mode(scene, modes[0], skip=False)
        off = np.array(mi.render(scene, spp=1))
        out = {}
        for mode in modes:
            set_mode(scene, mode)
            img = np.array(mi.render(scene, spp=1))
            assert np.array_equal(off, img), (name, mode)
            chosen = getattr(r, "last_skip_gaps", None)
            if mode == "auto" and chosen is not None:
                from rcq.march.skip import gap_times
                plan = r.plans(scene)[0]
                m = np.array(scene.sensors()[0].world_transform().matrix, np.float64).reshape(4, 4)
                cam = tuple(np.asarray(plan.grid.to_local, np.float64) @ m[:, 3])[:3]
                est = gap_times(plan.skipper.empty, plan.opts.samples_per_voxel, origin=cam)
                print(f"{name}: auto chose {chosen}; estimated time ratios K = 1..8: "
                      + ", ".join(f"{v:.3f}" for v in est), flush=True)
                estimates[name] = est
            out[mode] = {"msamples": float(dr.sum(r.last_steps)[0]) / 1e6, "t": [], "chosen": chosen}
            frame(scene)  # compiled and warm
        for _ in range(args.repeat):
            for mode in modes:
                set_mode(scene, mode)
                out[mode]["t"].append(frame(scene))
        base = out[modes[0]]
        t_base, t_base_min = statistics.median(base["t"]), min(base["t"])
        for mode in modes:
            o = out[mode]
            sec, fastest = statistics.median(o["t"]), min(o["t"])
            rows.append({"scene": name, "mode": mode, "chosen": o["chosen"], "seconds": sec, "seconds_min": fastest,
                         "times": o["t"], "msamples": o["msamples"], "samples_ratio": o["msamples"] / base["msamples"],
                         "time_ratio": sec / t_base, "time_ratio_min": fastest / t_base_min})
            print(f"{name:12s} {mode:5s} ({o['chosen']}): median {sec:.4f} s, min {fastest:.4f} s, "
                  f"{o['msamples']:.3f} M samples, samples x{o['msamples'] / base['msamples']:.4f}, "
                  f"time x{sec / t_base:.3f} (min x{fastest / t_base_min:.3f})", flush=True)
        with open("/proc/loadavg", encoding="ascii") as fh:
            print("  load", fh.read().strip(), flush=True)
        set_mode(scene, modes[0])

    only = {s for s in args.only.split(",") if s}

    def wanted(name):
        return not only or name in only

    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    c = (np.arange(256, dtype=np.float32) + 0.5) / 256 - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij", sparse=True)
    rr = np.sqrt(x * x + y * y + z * z)
    if wanted("sphere"):
        for radius in (0.5, 0.35, 0.2, 0.1):
            data = np.clip(1.0 - (rr / radius) ** 2, 0, 1).astype(np.float32)
            gap_rows(f"sphere {float(np.mean(data == 0)):.2f}",
                     mi.load_dict(volume_scene(data, res=args.res, integrator=integ)))
    if wanted("balls"):
        rng = np.random.default_rng(4)  # the 40 sparse balls of scaling.py --gaps-only
        balls = np.zeros((256, 256, 256), np.float32)
        for cx, cy, cz in rng.uniform(-0.4, 0.4, (40, 3)):
            d2 = ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.06 ** 2
            balls = np.maximum(balls, np.clip(1.0 - d2, 0, 1))
        gap_rows(f"balls40 {float(np.mean(balls == 0)):.2f}",
                 mi.load_dict(volume_scene(balls, res=args.res, integrator=integ)))
    if wanted("three"):
        view = np.array([2.2, 1.6, 3.4]) / np.linalg.norm([2.2, 1.6, 3.4])  # volume_scene's camera
        three = np.zeros((256, 256, 256), np.float32)
        for s in (-0.4, 0.0, 0.4):
            cx, cy, cz = s * view
            d2 = ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.14 ** 2
            three = np.maximum(three, np.clip(1.0 - d2, 0, 1))
        gap_rows(f"three {float(np.mean(three == 0)):.2f}",
                 mi.load_dict(volume_scene(three, res=args.res, integrator=integ)))
    if wanted("mni"):
        gap_rows("mni", load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), spp="1", f="2", shading="none"))
    with open("/proc/loadavg", encoding="ascii") as fh:
        load = fh.read().strip()
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
                   "commit": git_rev(), "res": args.res, "repeat": args.repeat, "modes": modes, "load_end": load,
                   "rows": rows, "estimates": estimates}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
