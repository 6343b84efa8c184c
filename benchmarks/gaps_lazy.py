"""Every empty gap, lazily (issue 19): the lazy gap walk against the longest gap alone and the per-sample jump.

Ways to skip the empty space inside each ray's occupied span, alternated in one process on the same
scene: ``longest`` (today: the walk's longest gap), ``per-sample`` (``Skipper.per_sample``: a block lookup
at every sample), ``lazy`` (``Skipper.every_gap``: every gap, each found by a block walk as the march
reaches it) and ``K longest`` (the ``skip_gaps`` option: the walk keeps the K longest gaps, the march jumps
them by K compares per sample). post, unshaded, f = 2, 1 spp, the scaling table's empty-fraction spheres, 40 sparse
balls, three balls along the view (several gaps per ray), the demo and the MNI scan; median and
minimum of ``--repeat`` frames per mode, the modes alternated frame by frame (on a loaded machine the
minimum is the steadier figure). The three images are asserted equal
bit for bit.

    cd benchmarks && python gaps_lazy.py --res 512 --repeat 11 --json results-gaps-lazy.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, volume_scene

MODES = {"longest": {}, "per-sample": {"per_sample": True}, "lazy": {"every_gap": True},
         "2 longest": {"gap_count": 2}, "3 longest": {"gap_count": 3}, "4 longest": {"gap_count": 4}}
DEFAULT_MODES = "longest,per-sample,lazy,2 longest,4 longest"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", default="results-gaps-lazy.json")
    ap.add_argument("--res", type=int, default=512, help="film size (the scaling table's)")
    ap.add_argument("--repeat", type=int, default=5, help="frames per mode (alternated)")
    ap.add_argument("--modes", default=DEFAULT_MODES, help="comma-separated modes (the first is the baseline): "
                    + ", ".join(MODES))
    ap.add_argument("--only", default="", help="comma-separated scene names to run (default: all)")
    add_variant(ap)
    args = ap.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",")]
    if modes[0] != "longest" or any(m not in MODES for m in modes):
        ap.error(f"--modes: a comma-separated list of {', '.join(MODES)}, beginning with 'longest'")

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)

    import rcq.scenes
    from rcq.io.scene import load_scene
    from rcq.march.skip import Skipper

    def set_mode(mode, scene=None):
        Skipper.per_sample = MODES[mode].get("per_sample", False)
        Skipper.every_gap = MODES[mode].get("every_gap", False)
        if scene is not None:
            scene.integrator().renderer.set_options(skip_gaps=MODES[mode].get("gap_count", 1))

    def frame(scene):
        t0 = time.perf_counter()
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        return time.perf_counter() - t0

    rows = []

    def gap_rows(name, scene):
        r = scene.integrator().renderer
        r.count_samples = True
        out = {}
        for mode in modes:
            set_mode(mode, scene)
            img = np.array(mi.render(scene, spp=1))
            out[mode] = {"img": img, "msamples": float(dr.sum(r.last_steps)[0]) / 1e6, "t": []}
            frame(scene)  # the kernel compiled and warm
        for mode in modes:
            assert np.array_equal(out["longest"]["img"], out[mode]["img"]), (name, mode)
        for _ in range(args.repeat):
            for mode in modes:
                set_mode(mode, scene)
                out[mode]["t"].append(frame(scene))
        base = out["longest"]
        t_base, t_base_min = statistics.median(base["t"]), min(base["t"])
        for mode in modes:
            o = out[mode]
            sec, fastest = statistics.median(o["t"]), min(o["t"])
            rows.append({"scene": name, "mode": mode, "seconds": sec, "seconds_min": fastest, "times": o["t"],
                         "msamples": o["msamples"], "samples_ratio": o["msamples"] / base["msamples"],
                         "time_ratio": sec / t_base, "time_ratio_min": fastest / t_base_min})
            print(f"{name:14s} {mode:10s}: median {sec:.3f} s, min {fastest:.3f} s, {o['msamples']:.3f} M samples, "
                  f"samples x{o['msamples'] / base['msamples']:.3f}, time x{sec / t_base:.3f} "
                  f"(min x{fastest / t_base_min:.3f})", flush=True)
        set_mode("longest", scene)

    only = {s for s in args.only.split(",") if s}

    def wanted(name):
        return not only or name.split()[0] in only

    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    c = (np.arange(256, dtype=np.float32) + 0.5) / 256 - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij", sparse=True)
    rr = np.sqrt(x * x + y * y + z * z)
    if wanted("sphere"):
        for radius in (0.5, 0.35, 0.2, 0.1):
            data = np.clip(1.0 - (rr / radius) ** 2, 0, 1).astype(np.float32)
            gap_rows(f"sphere {float(np.mean(data == 0)):.2f}", mi.load_dict(volume_scene(data, res=args.res,
                                                                                          integrator=integ)))
    if wanted("balls"):
        rng = np.random.default_rng(4)  # the 40 sparse balls of scaling.py --gaps-only
        balls = np.zeros((256, 256, 256), np.float32)
        for cx, cy, cz in rng.uniform(-0.4, 0.4, (40, 3)):
            d2 = ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.06 ** 2
            balls = np.maximum(balls, np.clip(1.0 - d2, 0, 1))
        gap_rows(f"balls40 {float(np.mean(balls == 0)):.2f}",
                 mi.load_dict(volume_scene(balls, res=args.res, integrator=integ)))
    if wanted("three"):
        # three balls on the line from the camera (volume_scene's, at [2.2, 1.6, 3.4]) to the centre:
        # the rays through them cross two interior gaps
        view = np.array([2.2, 1.6, 3.4]) / np.linalg.norm([2.2, 1.6, 3.4])
        three = np.zeros((256, 256, 256), np.float32)
        for s in (-0.4, 0.0, 0.4):  # grid coordinates: the world's [-1, 1]^3 is [-0.5, 0.5]^3 here
            cx, cy, cz = s * view
            d2 = ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.14 ** 2
            three = np.maximum(three, np.clip(1.0 - d2, 0, 1))
        gap_rows(f"three {float(np.mean(three == 0)):.2f}",
                 mi.load_dict(volume_scene(three, res=args.res, integrator=integ)))
    for name in ("demo", "mni"):
        if wanted(name):
            gap_rows(name, load_scene(rcq.scenes.path(f"{name}.xml"), res=str(args.res), spp="1", f="2",
                                      shading="none"))
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
                   "commit": git_rev(), "res": args.res, "repeat": args.repeat, "modes": modes, "rows": rows},
                  fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
