"""review192: the pre-integrated TF gradient (grad_cost_preintegrated.py's MNI scenes) now, against the code before.

For the MNI scan with its own 7-point TF and that TF resampled at 64 points (``grad_cost_preintegrated._scene``:
unshaded, f = 1, ``order="preintegrated"``), in one process each: the forward render and the gradient of the TF's
colours and opacities (``common.gradient_timers``) as it is now (``new``), as before review192 (``old``:
``VolumeRenderer.tf_final_preintegrated = False``, the backward pass marching its primal; ``table_explicit =
False``, the entries' adjoint by AD; ``rcq.renderer.TF_CHECK_KEPT = False``, the arrays read back in the backward
pass; review192's ``rcq.march.march.REPLAY_FRONT_ALWAYS = True``, the front value's lookup marched for nothing, is no
longer there: review222 took the switch out, so ``old`` keeps the lookup out) and the code before again
(``old2``: the A/A pair), alternated ``--repeats`` times after a warm-up, each first in turn. Printed and saved:
medians of the wall-clock times and of the process's CPU time (all its threads: less sensitive to other jobs on a
shared machine), each gradient's ratio to the forward render, and the gradients' largest difference over the
largest (the scatter-adds' order on two threads). ``--kernels``: also Dr.Jit's kernel history, the median of each
large kernel (by its operation count) over the forward render's march.

    python benchmarks/review192_grad.py [--res 256] [--repeats 7] [--points 0 64] [--kernels] [--json FILE]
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

OLD = {"tf_final_preintegrated": False, "table_explicit": False, "TF_CHECK_KEPT": False}


def measure(points: int, res: int, repeats: int, kernels: bool) -> dict:
    import drjit as dr
    import numpy as np
    from grad_cost_preintegrated import _scene

    import rcq.renderer as renderer_mod
    from rcq.analysis import fit

    scene = _scene(res, points)
    R = scene.integrator().renderer
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))
    now = {"tf_final_preintegrated": R.tf_final_preintegrated, "table_explicit": R.table_explicit,
           "TF_CHECK_KEPT": renderer_mod.TF_CHECK_KEPT}

    def gradient(flags):
        def run(arrays=False):
            R.tf_final_preintegrated, R.table_explicit = flags["tf_final_preintegrated"], flags["table_explicit"]
            renderer_mod.TF_CHECK_KEPT = flags["TF_CHECK_KEPT"]
            try:
                return grad(arrays=arrays)
            finally:
                R.tf_final_preintegrated, R.table_explicit = now["tf_final_preintegrated"], now["table_explicit"]
                renderer_mod.TF_CHECK_KEPT = now["TF_CHECK_KEPT"]
        return run

    fns = [("forward", forward), ("new", gradient(now)), ("old", gradient(OLD)), ("old2", gradient(OLD))]
    forward()
    g = {n: np.concatenate([np.ravel(x) for x in fn(arrays=True)]) for n, fn in fns[1:]}
    for _, fn in fns[1:]:
        fn()
    times = {n: [] for n, _ in fns}
    cpu = {n: [] for n, _ in fns}
    hist = {n: [] for n, _ in fns}
    for i in range(repeats):
        for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
            if kernels:
                dr.kernel_history_clear()
                dr.set_flag(dr.JitFlag.KernelHistory, True)
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            if kernels:
                hist[name].append([(k["operation_count"], k["execution_time"]) for k in dr.kernel_history()
                                   if k.get("operation_count") and k["execution_time"] > 0.3])
                dr.set_flag(dr.JitFlag.KernelHistory, False)
    med = {n: statistics.median(v) for n, v in times.items()}
    cmed = {n: statistics.median(v) for n, v in cpu.items()}
    out = {"points": points or 7, "table_n": R.plan(scene).table.n, "forward_s": med["forward"],
           "forward_cpu_s": cmed["forward"], "times": times, "cpu": cpu}
    for n in ("new", "old", "old2"):
        out[n] = {"gradient_s": med[n], "ratio": med[n] / med["forward"], "cpu_s": cmed[n],
                  "cpu_ratio": cmed[n] / cmed["forward"],
                  "max_diff_over_max_vs_old": float(np.abs(g[n] - g["old"]).max() / np.abs(g["old"]).max())}
    if kernels:
        march = statistics.median(max(t for _, t in h) for h in hist["forward"])
        out["forward_march_kernel_ms"] = march
        for n in ("new", "old", "old2"):
            per = {}
            for h in hist[n]:
                for ops, t in h:
                    per.setdefault(ops, []).append(t)
            out[n]["kernels_over_march"] = {str(o): statistics.median(t) / march for o, t in per.items()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--points", type=int, nargs="+", default=[0, 64], help="0: the scan's own 7-point TF")
    ap.add_argument("--kernels", action="store_true")
    ap.add_argument("--json", default="results-review192-grad.json")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    if args.child is not None:
        print(json.dumps(measure(args.child, args.res, args.repeats, args.kernels)))
        return 0
    rows = []
    for points in args.points:  # a child each (its peak memory and Dr.Jit's caches its own)
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(points), "--res", str(args.res),
               "--repeats", str(args.repeats), "--variant", args.variant] + (["--kernels"] if args.kernels else [])
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        rows.append(r)
        print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']}: forward {r['forward_s'] * 1e3:.1f} ms "
              f"(CPU {r['forward_cpu_s'] * 1e3:.1f} ms)", flush=True)
        for n in ("new", "old", "old2"):
            q = r[n]
            line = (f"  {n}: gradient {q['gradient_s'] * 1e3:.1f} ms = {q['ratio']:.2f}x, CPU "
                    f"{q['cpu_s'] * 1e3:.1f} ms = {q['cpu_ratio']:.2f}x; largest difference from old "
                    f"{q['max_diff_over_max_vs_old']:.2e}")
            if "kernels_over_march" in q:
                line += "; kernels / march: " + ", ".join(f"{o} ops {v:.2f}"
                                                           for o, v in q["kernels_over_march"].items())
            print(line, flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
