"""The throughput frame's fixed part, switch by switch, alternated in one process (review235, issue 19).

The throughput scene (256^3, 512^2, f = 2, post, unshaded, ``throughput.py``'s; timed as a user renders, the counter
off) rendered by versions that differ only in module-level switches (``--versions``: ``before``, every switch of
review235 off, the code before; ``before2``, the same again: the A/A; ``split``, :data:`rcq.march.skip.SPLIT_WALK`;
``idle``, :data:`rcq.march.march.FIRST_READ_IDLE`; ``shipped``, both; ``macro`` and ``macro2``,
:data:`rcq.march.skip.MACRO_WALK` with macro cells of 4^3 and 2^3 blocks), alternated frame by frame (each round
starts with the next). Each version also without samples (``--noloop``: ``segments.count`` forced to 0, review219's
probe: the march kernel is then its set-up, its block walk and its first read-ahead). The switches are read when the
march is traced, so every version is the same scene's render, each its own kernel (cached after its first frame).
Paired medians over the rounds of the frame's time and of the march kernel's own (Dr.Jit's kernel history), each
version over ``before``; each version's image and per-ray sample counts compared with ``before``'s bit for bit.

    python review235_walk.py [--rounds 21] [--versions before before2 split idle shipped macro macro2]
                             [--noloop] [--macro 4] [--scene mni] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

#: each version's switches; every review235 switch not named is off (the code before)
SWITCHES = {"before": {}, "before2": {}, "macro": {"MACRO_WALK": True}, "idle": {"FIRST_READ_IDLE": True},
            "split": {"SPLIT_WALK": True}, "shipped": {"SPLIT_WALK": True, "FIRST_READ_IDLE": True},
            "macro2": {"MACRO_WALK": True, "MACRO": 2}}
NAMES = ("MACRO_WALK", "FIRST_READ_IDLE", "SPLIT_WALK", "MACRO")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=21)
    ap.add_argument("--versions", nargs="+", default=["before", "before2", "split", "idle", "shipped"],
                    choices=sorted(SWITCHES))
    ap.add_argument("--noloop", action="store_true", help="also each version with no sample taken")
    ap.add_argument("--macro", type=int, default=None, help="rcq.march.skip.MACRO (the macro cell's side in blocks)")
    ap.add_argument("--scene", default=None, help="a bundled scene (mni, demo, ...) in place of the throughput scene")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    import rcq.march.march as march
    import rcq.march.segments as segments
    import rcq.march.skip as skip

    if args.macro is not None:
        skip.MACRO = args.macro
    if args.scene is None:
        integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
                 "order": "post", "interpolation": "trilinear", "shading": "none"}
        scene = mi.load_dict(volume_scene(sphere_density(256), res=512, integrator=integ))
    else:
        from rcq.io.scene import load_scene_with
        from rcq.scenes import path
        scene = load_scene_with(path(args.scene))
    renderer = scene.integrator().renderer
    count = segments.count

    def no_samples(t0, t1, dt, offset=0.0, xp=dr):  # (review219's probe) every ray's interval in no segment
        return xp.minimum(count(t0, t1, dt, offset, xp), dr.opaque(mi.Float, 0.0) if xp is dr else 0.0)

    def module(k):
        return march if k == "FIRST_READ_IDLE" else skip

    def frame(version, noloop=False):
        old = {k: getattr(module(k), k) for k in NAMES}
        for k in old:
            setattr(module(k), k, SWITCHES[version].get(k, old[k] if k == "MACRO" else False))
        if noloop:
            segments.count = no_samples
        try:
            img = mi.render(scene, spp=1)
            dr.eval(img)
            dr.sync_thread()
            return img
        finally:
            segments.count = count
            for k, v in old.items():
                setattr(module(k), k, v)

    images, counts = {}, {}
    for v in args.versions:
        renderer.count_samples, renderer.last_steps = True, None
        images[v] = np.array(frame(v))
        counts[v] = np.array(renderer.last_steps)
        renderer.count_samples = False
        frame(v)
        if args.noloop:
            frame(v, True)
    runs = [(v, False) for v in args.versions] + ([(v, True) for v in args.versions] if args.noloop else [])
    t = {r: [] for r in runs}
    kt = {r: [] for r in runs}
    for rnd in range(args.rounds):
        for r in runs[rnd % len(runs):] + runs[:rnd % len(runs)]:
            dr.kernel_history()
            with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                t0 = time.perf_counter()
                frame(*r)
                t[r].append(time.perf_counter() - t0)
                hist = dr.kernel_history((dr.KernelType.JIT,))
            kt[r].append(max(h.get("execution_time", 0.0) for h in hist) / 1e3)

    def paired(x, y, d):
        return statistics.median([p / q for p, q in zip(d[x], d[y], strict=True)])

    load = open("/proc/loadavg").read().split()[:3]
    samples = float(counts[args.versions[0]].sum())
    base = args.versions[0]
    out = {"benchmark": "review235_walk", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
           "commit": git_rev(), "load": load, "scene": args.scene or "throughput", "macro": skip.MACRO,
           "rounds": args.rounds, "samples": {v: float(c.sum()) for v, c in counts.items()},
           "times_s": {f"{v}{':noloop' if n else ''}": x for (v, n), x in t.items()},
           "kernel_times_s": {f"{v}{':noloop' if n else ''}": x for (v, n), x in kt.items()},
           "image_equal": {v: bool(np.array_equal(images[v], images[base])) for v in args.versions},
           "counts_equal": {v: bool(np.array_equal(counts[v], counts[base])) for v in args.versions},
           "over_before": {}}
    print(f"load {' '.join(load)}, {out['scene']} scene, {args.rounds} rounds, MACRO {skip.MACRO}, "
          f"{samples / 1e6:.2f} M samples")
    for r in runs:
        key = f"{r[0]}{':noloop' if r[1] else ''}"
        ref = (base, r[1])
        fr, kr = paired(r, ref, t), paired(r, ref, kt)
        out["over_before"][key] = {"frame": fr, "kernel": kr}
        print(f"{key:16s} frame {statistics.median(t[r]) * 1e3:7.2f} ms ({samples / statistics.median(t[r]) / 1e6:5.0f}"
              f" M samples/s), march kernel {statistics.median(kt[r]) * 1e3:7.2f} ms; over {base}: frame {fr:.4f}, "
              f"kernel {kr:.4f}")
    print(f"images equal {out['image_equal']}, counts equal {out['counts_equal']}")
    save_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
