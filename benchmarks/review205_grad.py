"""review205: the pre-integrated TF gradient (grad_cost_preintegrated.py's MNI scenes) with review205's switches and
without, alternated in one process.

For the MNI scan with its own 7-point TF and that TF resampled at 64 points (``grad_cost_preintegrated._scene``:
unshaded, f = 1, ``order="preintegrated"``), in a child process each: the forward render and the gradient of the TF's
colours and opacities (``common.gradient_timers``) with ``rcq.volume.preintegrate.CACHE_COMPOSITES``
and ``FUSED_WALK`` True (``new``), the first alone (``unfused``) and both False (``old``: the code before but for
the aligned uploads, since always on: ``rcq.backend.device_array``), after a warm-up of each, then per repeat the
forward render and the three gradients, in
an order turning by one each repeat. Printed and saved: medians (and every
time), each gradient's ratio to the forward render, the LLVM compiles (``backend_time`` of Dr.Jit's kernel history,
in-memory cache misses and disk loads alike) per gradient, and the two gradients' largest difference over the largest.

    python benchmarks/review205_grad.py [--res 256] [--repeats 9] [--points 0 64] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from common import add_variant, gradient_timers, save_rows


def measure(points: int, res: int, repeats: int) -> dict:
    import drjit as dr
    import numpy as np
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.volume import preintegrate as P

    scene = _scene(res, points)
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))

    def gradient(cache, fused):
        def run(arrays=False):
            P.CACHE_COMPOSITES, P.FUSED_WALK = cache, fused
            if not cache:
                P._COMPOSITES.clear()  # (the code before keeps none)
            try:
                return grad(arrays=arrays)
            finally:
                P.CACHE_COMPOSITES = P.FUSED_WALK = True
        return run

    names = ("new", "unfused", "old")
    fns = {"forward": forward, "new": gradient(True, True), "unfused": gradient(True, False),
           "old": gradient(False, False)}
    forward()
    g = {n: np.concatenate([np.ravel(x) for x in fns[n](arrays=True)]) for n in names}
    for n in names:
        fns[n]()
    times = {n: [] for n in fns}
    compile_s = {n: [] for n in fns}
    for i in range(repeats):
        turn = names[i % 3:] + names[:i % 3]
        for name in ("forward",) + turn:
            dr.sync_thread()
            dr.kernel_history_clear()
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            t0 = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - t0)
            compile_s[name].append(sum(k.get("backend_time", 0.0) for k in dr.kernel_history()) / 1e3)
            dr.set_flag(dr.JitFlag.KernelHistory, False)
    med = {n: statistics.median(v) for n, v in times.items()}
    out = {"points": points or 7, "table_n": scene.integrator().renderer.plan(scene).table.n,
           "forward_s": med["forward"], "times": times, "compile_s": compile_s,
           "max_diff_over_max": float(np.abs(g["new"] - g["old"]).max() / np.abs(g["old"]).max()),
           "max_diff_over_max_unfused": float(np.abs(g["unfused"] - g["old"]).max() / np.abs(g["old"]).max())}
    for n in names:
        out[n] = {"gradient_s": med[n], "ratio": med[n] / med["forward"],
                  "compile_s_median": statistics.median(compile_s[n]), "compile_s_total": sum(compile_s[n])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--points", type=int, nargs="+", default=[0, 64], help="0: the scan's own 7-point TF")
    ap.add_argument("--json", default="results-review205-grad.json")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    if args.child is not None:
        print(json.dumps(measure(args.child, args.res, args.repeats)))
        return 0
    rows = []
    for points in args.points:
        with open("/proc/loadavg") as f:
            load = " ".join(f.read().split()[:3])
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(points), "--res", str(args.res),
               "--repeats", str(args.repeats), "--variant", args.variant]
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        with open("/proc/loadavg") as f:
            r["load"] = [load, " ".join(f.read().split()[:3])]
        rows.append(r)
        print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']} (load {r['load'][0]} -> "
              f"{r['load'][1]}): forward {r['forward_s'] * 1e3:.1f} ms", flush=True)
        for n in ("new", "unfused", "old"):
            q = r[n]
            print(f"  {n}: gradient {q['gradient_s'] * 1e3:.1f} ms = {q['ratio']:.2f}x; LLVM compiles "
                  f"{q['compile_s_total'] * 1e3:.0f} ms over {args.repeats} gradients; every gradient (ms): "
                  + ", ".join(f"{t * 1e3:.0f}" for t in r["times"][n]), flush=True)
        print(f"  largest difference from old: new {r['max_diff_over_max']:.2e}, unfused "
              f"{r['max_diff_over_max_unfused']:.2e} of the largest", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
