"""review205: where the pre-integrated TF gradient's time goes (grad_cost_preintegrated.py's MNI scenes).

For the MNI scan with its own 7-point TF or that TF resampled at 64 points (``grad_cost_preintegrated._scene``:
unshaded, f = 1, ``order="preintegrated"``), in one process: the forward render and the gradient of the TF's colours
and opacities (``common.gradient_timers``), then, per gradient, (1) Dr.Jit's kernel history (each kernel's operation
count and time, summed by kind: the render's march, the replay, ``tf_adjoint``'s kernels) and the host's time outside
kernels, and (2) the stages of ``rcq.volume.preintegrate.tf_adjoint`` (each function below timed with
``dr.sync_thread()`` before and after it: its kernels and its host work; what it leaves unevaluated runs in its
caller's time), medians of ``--repeats``.

    python benchmarks/review205_profile.py [--res 256] [--repeats 5] [--points 64] [--old] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows

#: the functions of rcq.volume.preintegrate timed as stages of tf_adjoint (nested calls are inside their caller's)
STAGES = ("whole_intervals", "_shared_composites", "_interval_composites", "_composites_finite", "_walk_shared",
          "_shared_block", "_fused_block", "_fused_fallback", "_walk_composites", "_carry_pieces", "_piece_bound",
          "_pieces_block")


def measure(points: int, res: int, repeats: int) -> dict:
    import drjit as dr
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.volume import preintegrate as P

    scene = _scene(res, points)
    forward, gradient = gradient_timers(scene, fit.tf_keys(scene))
    forward()
    gradient()
    forward()
    gradient()
    out = {"points": points or 7, "table_n": scene.integrator().renderer.plan(scene).table.n}

    # (1) kernels: the forward render's, then the gradient's
    def history(fn):
        dr.sync_thread()
        dr.kernel_history_clear()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
        h = [(k.get("operation_count", 0), k["execution_time"]) for k in dr.kernel_history()
             if k.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        return wall, h

    fw, gr = [], []
    for _ in range(repeats):
        fw.append(history(forward))
        gr.append(history(gradient))
    f_wall = statistics.median(w for w, _ in fw)
    f_kern = statistics.median(sum(t for _, t in h) for _, h in fw) / 1e3
    g_wall = statistics.median(w for w, _ in gr)
    g_kern = statistics.median(sum(t for _, t in h) for _, h in gr) / 1e3
    per = {}
    for _, h in gr:
        seen = {}
        for ops, t in h:
            seen[ops] = seen.get(ops, 0.0) + t / 1e3
        for ops, t in seen.items():
            per.setdefault(ops, []).append(t)
    big = sorted(((statistics.median(v), ops, len(v)) for ops, v in per.items()), reverse=True)
    out.update(forward_s=f_wall, forward_kernels_s=f_kern, gradient_s=g_wall, gradient_kernels_s=g_kern,
               ratio=g_wall / f_wall, kernels_in_gradient=sum(len(h) for _, h in gr) / repeats,
               largest_kernels=[{"ops": ops, "s": t, "seen_in": n} for t, ops, n in big[:12]])

    # (2) tf_adjoint's stages, each synced
    times = {s: [] for s in STAGES}
    times["tf_adjoint"] = []
    times["tf_gradient"] = []
    orig = {}
    calls = {}

    def timed(name, fn):
        def wrapper(*a, **k):
            dr.sync_thread()
            t0 = time.perf_counter()
            r = fn(*a, **k)
            dr.sync_thread()
            calls[name] = calls.get(name, 0.0) + time.perf_counter() - t0
            return r
        return wrapper

    for s in STAGES + ("tf_adjoint",):
        orig[s] = getattr(P, s)
        setattr(P, s, timed(s, orig[s]))
    orig_tg = P.PreintegrationTable.tf_gradient
    P.PreintegrationTable.tf_gradient = timed("tf_gradient", orig_tg)
    try:
        for _ in range(repeats):
            calls.clear()
            gradient()
            for s in times:
                times[s].append(calls.get(s, 0.0))
    finally:
        for s, fn in orig.items():
            setattr(P, s, fn)
        P.PreintegrationTable.tf_gradient = orig_tg
    out["stages_s"] = {s: statistics.median(v) for s, v in times.items() if max(v) > 0}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=64, help="0: the scan's own 7-point TF")
    ap.add_argument("--json", default="results-review205-profile.json")
    ap.add_argument("--old", action="store_true", help="review205's switches off (the code before)")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    if args.old:
        from rcq.volume import preintegrate as P

        P.CACHE_COMPOSITES = P.FUSED_WALK = False
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    r = measure(args.points, args.res, args.repeats)
    r["load"] = load
    print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']} (load {' '.join(load)}): forward "
          f"{r['forward_s'] * 1e3:.1f} ms (kernels {r['forward_kernels_s'] * 1e3:.1f} ms), gradient "
          f"{r['gradient_s'] * 1e3:.1f} ms = {r['ratio']:.2f}x (kernels {r['gradient_kernels_s'] * 1e3:.1f} ms in "
          f"{r['kernels_in_gradient']:.0f}; the rest host and waits)")
    for k in r["largest_kernels"]:
        print(f"  kernel of {k['ops']} ops: {k['s'] * 1e3:.1f} ms")
    print("  stages (synced): " + ", ".join(f"{s} {t * 1e3:.1f} ms" for s, t in r["stages_s"].items()))
    save_rows(args.json, args, [r])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
