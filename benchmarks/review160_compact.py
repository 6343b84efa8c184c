"""review160: TF mode's data gradient with one packet scatter-add per sample into a compacted array, against AD's.

For each case (``mni``: ``grad_cost_scan.py``'s "mni post none: grid data", the MNI scan post-classified by its
linear TF, unshaded; ``mni_noskip``: the same with ``empty_space_skipping`` off; 256^2, 1 spp, the grid data's
gradient), in one process: the forward render, the gradient as it is now (``new``:
``VolumeRenderer.tf_compact_cells = True``: the render marks the bricks its samples lie in, the replay writes each
sample's eight corner shares as one packet into a compacted array, :class:`rcq.march.adjoint.CellSlots`) and twice
the code before (``old`` and ``old2``: ``tf_compact_cells = False``, the replay through Dr.Jit's AD, eight scalar
scatter-adds a sample into the tensor's gradient), alternated ``--repeats`` times after a warm-up, the order rotated
each repeat. Printed and saved: medians (ms), each gradient's ratio to the forward render (of the medians, and paired:
the median of each repeat's gradient over the forward timed beside it), the paired new / old and old2 / old (the A/A
spread), CPU-time ratios, the gradients' largest difference relative to the largest entry, and with ``--kernels``
Dr.Jit's kernel history (medians of the replay's kernel and of all kernels; a separate alternated pass, so the
timings above are not slowed by it).

    python benchmarks/review160_compact.py [--res 256] [--repeats 9] [--cases mni mni_noskip] [--kernels]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows

CASES = ("mni", "mni_noskip")


def load(case: str, res: int):
    import rcq.scenes
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none")
    if case == "mni_noskip":
        scene.integrator().renderer.set_options(empty_space_skipping=False)
    return scene


def data_key(scene):
    import mitsuba as mi

    from rcq.analysis import fit

    return fit.find_key(mi.traverse(scene), "sigma_t.data")


def measure(case: str, res: int, repeats: int, kernels: bool) -> dict:
    import drjit as dr
    import numpy as np

    scene = load(case, res)
    renderer = scene.integrator().renderer
    forward, grad = gradient_timers(scene, [data_key(scene)])

    def gradient(compact: bool):
        def run(arrays=False):
            renderer.tf_compact_cells = compact
            try:
                return grad(arrays=arrays)
            finally:
                renderer.tf_compact_cells = True
        return run

    fns = [("forward", forward), ("new", gradient(True)), ("old", gradient(False)), ("old2", gradient(False))]
    forward()
    g_new, g_old = fns[1][1](arrays=True)[0], fns[2][1](arrays=True)[0]
    g_old2 = fns[3][1](arrays=True)[0]
    scale = float(np.abs(g_old).max())
    out = {"case": case, "max_rel_diff": float(np.abs(g_new - g_old).max()) / scale,
           "max_rel_diff_old_old": float(np.abs(g_old2 - g_old).max()) / scale}
    times = {n: [] for n, _ in fns}
    cpu = {n: [] for n, _ in fns}
    for i in range(repeats):
        for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
    out.update(forward_ms=med["forward"], all=times, all_cpu=cpu)
    for name in ("new", "old", "old2"):
        out[f"{name}_ms"] = med[name]
        out[f"ratio_{name}"] = med[name] / med["forward"]
        out[f"paired_ratio_{name}"] = statistics.median(g / f for g, f in zip(times[name], times["forward"],
                                                                                strict=True))
        out[f"cpu_ratio_{name}"] = statistics.median(cpu[name]) / statistics.median(cpu["forward"])
    for a, b in (("new", "old"), ("new", "old2"), ("old2", "old")):
        out[f"paired_{a}_over_{b}"] = statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))
    if kernels:
        hist = {n: [] for n, _ in fns}
        for i in range(repeats):
            for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
                dr.kernel_history_clear()
                dr.set_flag(dr.JitFlag.KernelHistory, True)
                fn()
                h = dr.kernel_history()
                dr.set_flag(dr.JitFlag.KernelHistory, False)
                hist[name].append([(float(k.get("execution_time", 0.0)), str(k["type"]).split(".")[-1],
                                    int(k.get("operation_count", 0))) for k in h])
        fops = max(hist["forward"][0], key=lambda k: k[0])[2]  # the forward march's kernel: its op count
        for name, rows in hist.items():
            replay = [max((k for k in r if k[1] == "JIT" and k[2] != fops), default=(0.0, "", 0)) for r in rows]
            out[f"kernels_{name}"] = {"replay_ms": statistics.median(k[0] for k in replay), "replay_ops": replay[0][2],
                                      "all_ms": statistics.median(sum(k[0] for k in r) for r in rows),
                                      "count": len(rows[0])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--kernels", action="store_true", help="also Dr.Jit's kernel history (medians)")
    ap.add_argument("--json", default="results-review160-compact.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    rows = []
    for case in args.cases:
        r = measure(case, args.res, args.repeats, args.kernels)
        rows.append(r)
        print(f"{case:10s} forward {r['forward_ms']:.1f} ms; new {r['new_ms']:.1f} ms ({r['ratio_new']:.2f}x, paired "
              f"{r['paired_ratio_new']:.2f}x, CPU {r['cpu_ratio_new']:.2f}x); old {r['old_ms']:.1f} ms "
              f"({r['ratio_old']:.2f}x, paired {r['paired_ratio_old']:.2f}x, CPU {r['cpu_ratio_old']:.2f}x); old2 "
              f"{r['ratio_old2']:.2f}x (paired {r['paired_ratio_old2']:.2f}x); paired new/old "
              f"{r['paired_new_over_old']:.3f}, "
              f"new/old2 {r['paired_new_over_old2']:.3f}, old2/old (A/A) {r['paired_old2_over_old']:.3f}; gradients "
              f"differ by {r['max_rel_diff']:.1e} (old against old: {r['max_rel_diff_old_old']:.1e})", flush=True)
        if args.kernels:
            print(f"{'':10s} kernels: " + "; ".join(
                f"{n} replay {r[f'kernels_{n}']['replay_ms']:.1f} ms ({r[f'kernels_{n}']['replay_ops']} ops), all "
                f"{r[f'kernels_{n}']['all_ms']:.1f}" for n in ("forward", "new", "old", "old2")), flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
