"""review246: ``rcq.march.adjoint_tf.COMPACT_TABLE`` off and on, alternated (issue 17, goal 3).

The MNI scan (``grad_cost_preintegrated._scene``, 256^2, the TF at ``--points``), the TF's colours and opacities
differentiated (``common.gradient_timers``): a forward render, then the gradient with the switch off (the code
before: the replay sums the entries' adjoint into all n^2 entries) and on (the render marks the cells it reads, the
replay sums into their tiles' entries alone), their order turning each repeat, each with Dr.Jit's kernel history:
the wall time, the main thread's CPU time and the process's (all threads: the steadier figure under load), the
primal's and the replay's kernels (the first two over 1000 operations of one lane per ray), ``Expand``'s copies
cleared and summed (Memset and BlockReduce of at least 2^20 bytes or elements, before the table adjoint's walk),
every kernel's time; medians, ratios, and the gradients' largest difference over the largest component (0 on one
thread: ``--threads 1``).

    python benchmarks/review246_compact.py [--points 64] [--repeats 11] [--threads N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def _parts(h, rays: int) -> dict:
    import drjit as dr

    out = {"primal": 0.0, "replay": 0.0, "expand": 0.0, "kernels": 0.0}
    big = 0
    for k in h:
        t, kind, size = k["execution_time"] / 1e3, k.get("type"), k.get("size") or 0
        out["kernels"] += t
        if kind == dr.KernelType.JIT and (k.get("operation_count") or 0) > 1000:
            if size == rays and big < 2:
                out["primal" if big == 0 else "replay"] += t
            big += 1
        elif kind in (dr.KernelType.Memset, dr.KernelType.BlockReduce) and size >= 1 << 20 and big <= 2:
            out["expand"] += t
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--points", type=int, default=64, help="0: the scan's own 7-point TF")
    ap.add_argument("--threads", type=int, default=0, help="Dr.Jit's threads (0: as it starts)")
    ap.add_argument("--json", default="results-review246-compact.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import numpy as np
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.march import adjoint_tf as AT

    if args.threads:
        dr.set_thread_count(args.threads)
    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    scene = _scene(args.res, args.points)
    forward, gradient = gradient_timers(scene, fit.tf_keys(scene))
    rays = args.res * args.res
    arms = ("off", "on")
    out = {a: [] for a in arms + ("forward",)}
    grads = {}
    try:
        for a in arms:
            AT.COMPACT_TABLE = a == "on"
            gradient()
            grads[a] = np.concatenate([np.ravel(g) for g in gradient(arrays=True)])
        for r in range(args.repeats):
            for a in ("forward",) + (arms if r % 2 == 0 else arms[::-1]):
                AT.COMPACT_TABLE = a == "on"
                dr.sync_thread()
                dr.kernel_history_clear()
                dr.set_flag(dr.JitFlag.KernelHistory, True)
                t0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
                (forward if a == "forward" else gradient)()
                wall, cpu, proc = time.perf_counter() - t0, time.thread_time() - c0, time.process_time() - p0
                h = dr.kernel_history()
                dr.set_flag(dr.JitFlag.KernelHistory, False)
                out[a].append({"wall": wall, "cpu": cpu, "process_cpu": proc, **_parts(h, rays)})
    finally:
        AT.COMPACT_TABLE = False  # (as shipped)
    with open("/proc/loadavg") as f:
        load += " -> " + " ".join(f.read().split()[:3])
    med = {a: {k: statistics.median(x[k] for x in v) for k in v[0]} for a, v in out.items()}
    diff = float(np.abs(grads["on"] - grads["off"]).max() / np.abs(grads["off"]).max())
    f = med["forward"]["wall"]
    pairs = sorted(on["wall"] / off["wall"] for on, off in zip(out["on"], out["off"], strict=True))
    print(f"mni preintegrated, {args.points or 7}-point TF (load {load}), medians of {args.repeats}: forward "
          f"{f * 1e3:.1f} ms; gradients' largest difference {diff:.2e} of the largest; on / off by repeat "
          + ", ".join(f"{x:.3f}" for x in pairs))
    for a in arms:
        m = med[a]
        print(f"  {a:3s} gradient {m['wall'] * 1e3:6.1f} ms = {m['wall'] / f:.2f}x "
              f"({m['wall'] / med['off']['wall']:.3f} of off; main CPU {m['cpu'] * 1e3:.1f} ms, all threads' CPU "
              f"{m['process_cpu'] * 1e3:.1f} ms = {m['process_cpu'] / med['forward']['process_cpu']:.2f} forwards', "
              f"{m['process_cpu'] / med['off']['process_cpu']:.3f} of off), primal "
              f"{m['primal'] * 1e3:.1f}, replay {m['replay'] * 1e3:.1f}, Expand's copies {m['expand'] * 1e3:.1f}, "
              f"all kernels {m['kernels'] * 1e3:.1f} ms ({m['kernels'] / med['off']['kernels']:.3f})")
    save_rows(args.json, args, [{"points": args.points or 7, "load": load, "median_s": med, "all_s": out,
                                 "max_diff_over_max": diff}])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
