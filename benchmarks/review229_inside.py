"""review229: ``tf_adjoint`` inside the 64-point pre-integrated TF gradient, by Dr.Jit's kernel history.

The MNI scan, its TF resampled at 64 points (``grad_cost_preintegrated._scene``, 256^2, table 1024); ``--repeats``
gradients, each one's ``rcq.volume.preintegrate.tf_adjoint`` call timed as ``grad_cost_preintegrated.py`` times it
(synced before and after) with the kernel history on: its wall time, its kernels' time, the main thread's CPU time in
it (host work: tracing, NumPy), and its largest kernels (execution ms, operations, lanes). The replay's kernel (65 536
lanes, the rays) shows among them: the replay's adjoint of the table is lazy, so ``dr.sync_thread`` before the call
does not run it and ``tf_adjoint``'s first evaluation does; ``grad_cost_preintegrated.py``'s "tf_adjoint" time holds it.

    python benchmarks/review229_inside.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.volume import preintegrate as P

    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    scene = _scene(args.res, 64)
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))
    forward()
    grad()
    orig = P.tf_adjoint
    rec = []

    def timed(*a, **k):
        dr.sync_thread()
        dr.kernel_history_clear()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        t0, c0 = time.perf_counter(), time.thread_time()
        out = orig(*a, **k)
        c1 = time.thread_time()
        dr.sync_thread()
        t1 = time.perf_counter()
        h = [x for x in dr.kernel_history() if x.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        big = sorted(((x["execution_time"], x.get("operation_count"), x.get("size")) for x in h), reverse=True)[:4]
        rec.append((t1 - t0, sum(x["execution_time"] for x in h) / 1e3, c1 - c0, big))
        return out

    P.tf_adjoint = timed
    try:
        for _ in range(args.repeats):
            grad()
    finally:
        P.tf_adjoint = orig
    with open("/proc/loadavg") as f:
        load += " -> " + " ".join(f.read().split()[:3])
    print(f"64 points, tf_adjoint inside the gradient (load {load}):")
    for wall, kern, cpu, big in rec:
        print(f"  wall {wall * 1e3:.1f} ms, kernels {kern * 1e3:.1f} ms, main thread CPU {cpu * 1e3:.1f} ms; largest "
              + ", ".join(f"{t:.1f} ms ({o} ops, {s} lanes)" for t, o, s in big))
    print("  medians: wall %.1f ms, kernels %.1f ms, main thread CPU %.1f ms"
          % tuple(statistics.median(r[j] for r in rec) * 1e3 for j in range(3)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
