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
    ap.add_argument("--iterations", action="store_true",
                    help="count each version's block-walk iterations a 16-ray packet (a counter in the walk's step) "
                         "and exit")
    ap.add_argument("--asm", default=None, help="write each version's march kernel IR and assembly into this folder "
                    "and count its loops' instructions (kernel_asm.py, LLVM 19), and exit")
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

    if args.iterations:
        return _iterations(args, frame, skip, mi, dr, np)
    if args.asm:
        return _asm(args, frame, dr)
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


def _iterations(args, frame, skip, mi, dr, np) -> int:
    """Each version's walk iterations a packet of 16 lanes (the kernel's lanes in order: review194's tiles): a counter
    added to by the walk's step at every call (inside the loop, on the loop's live lanes); the split walk calls it
    twice an iteration and twice before its loop, so its count is (calls - 2) / 2."""
    original = skip.Skipper.for_ray
    box = {}

    def counted(self, a, b, macro=False):
        step = original(self, a, b, macro)
        w = dr.width(a[0])
        calls, lane = dr.zeros(mi.Float, w), dr.arange(mi.UInt32, w)
        box["calls"] = calls

        def step_counted(p):
            dr.scatter_add(calls, 1.0, lane)
            return step(p)
        return step_counted

    skip.Skipper.for_ray = counted
    out = {}
    try:
        for v in args.versions:
            dr.eval(frame(v))
            n = np.array(box["calls"])
            if SWITCHES[v].get("SPLIT_WALK"):
                n = (n - 2.0) / 2.0
            packets = n.reshape(-1, 16).max(axis=1)
            out[v] = {"lane_iterations": float(n.sum()), "packet_iterations": float(packets.sum()),
                      "per_packet": float(packets.mean()), "lane_use": float(n.sum() / (16.0 * packets.sum()))}
            print(f"{v:10s} walk iterations: {out[v]['per_packet']:.2f} a packet ({out[v]['packet_iterations']:.0f} "
                  f"in all, lanes busy {out[v]['lane_use']:.3f}), {out[v]['lane_iterations'] / n.size:.2f} a ray")
    finally:
        skip.Skipper.for_ray = original
    save_json(args.json, {"benchmark": "review235_walk --iterations", "date": time.strftime("%Y-%m-%d %H:%M"),
                          "commit": git_rev(), "macro": skip.MACRO, "iterations": out})
    return 0


def _asm(args, frame, dr) -> int:
    """Each version's march kernel (the frame's largest) as LLVM IR and x86 assembly (LLVM 19 at -O3,
    ``kernel_asm.compile_ir``), and its single-block loops' instruction counts: the block walk's, then the
    march's."""
    import os

    import kernel_asm

    os.makedirs(args.asm, exist_ok=True)
    out = {}
    for v in args.versions:
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            frame(v)
            hist = dr.kernel_history((dr.KernelType.JIT,))
        ir = max(hist, key=lambda h: h.get("operation_count", 0))["ir"]
        ir = ir if isinstance(ir, str) else ir.getvalue()
        src = os.path.join(args.asm, f"{v}.ll")
        with open(src, "w") as fh:
            fh.write(ir)
        kernel_asm.compile_ir("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", src, src[:-3] + ".s")
        loops = [kernel_asm.counts(b) for b in kernel_asm.single_block_loops(open(src[:-3] + ".s").read(), 10)]
        out[v] = loops
        print(f"{v:10s} loops (instructions, stack references, gathers): "
              + "; ".join(f"{c['instructions']}, {c['stack_refs']}, {c['gathers']}" for c in loops))
    save_json(args.json, {"benchmark": "review235_walk --asm", "date": time.strftime("%Y-%m-%d %H:%M"),
                          "commit": git_rev(), "loops": out})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
