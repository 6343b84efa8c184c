"""review225: variants of the data gradient alternated in one process, walls and Dr.Jit's kernel times (least of N).

``review176_ab.py``'s MNI grid-data case (TF mode) or ``--case box`` (``review193_ab.py``'s box, physical mode); a
variant is ``NAME`` or ``NAME:SETTING=VALUE,...`` (a module global or class attribute by its dotted name, set around
the variant's gradients). After a warm-up (four gradients each), ``--repeats`` rounds, the order rotated each round:
the forward render and each variant's gradient, wall times; then as many rounds with Dr.Jit's kernel history: per
call the summed kernel time and the replay's (the last JIT kernel of the rays' width with more than 300 operations;
the forward's: its largest). Printed: medians and least of each, each gradient over the forward timed beside it
(paired medians), each variant over the first (paired), ``/proc/loadavg`` before and after.

    cd benchmarks && python review225_ab.py [--case mni|box] [--repeats 15] [--threads N] [--json FILE] \
        new old:M.NAME=False
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def kernels(fn, width):
    """``(all kernels ms, the march's kernel ms)`` of one call of ``fn`` (Dr.Jit's kernel history)."""
    import drjit as dr

    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        hist = dr.kernel_history()
    total = sum(float(k.get("execution_time", 0.0)) for k in hist)
    rays = [float(k.get("execution_time", 0.0)) for k in hist
            if str(k["type"]).endswith("JIT") and int(k.get("size", 0)) == width
            and int(k.get("operation_count", 0)) > 300]
    return total, rays[-1] if rays else float("nan")


def _load() -> str:
    with open("/proc/loadavg") as fh:
        return " ".join(fh.read().split()[:3])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--case", choices=("mni", "box"), default="mni")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", default="results-review225-ab.json")
    ap.add_argument("--threads", type=int, default=None, help="Dr.Jit's worker threads (default: its own)")
    add_variant(ap)
    args = ap.parse_args(argv)

    import review176_ab
    import review193_ab

    import rcq

    rcq.set_variant(args.variant)
    if args.threads:
        import drjit as dr

        dr.set_thread_count(args.threads)
    load = review193_ab.load_box if args.case == "box" else review176_ab.load
    fns, forward = [], None
    for spec in args.variants:
        name, settings = review176_ab.parse(spec)
        scene, key = load(args.res, settings)
        fwd, grad = gradient_timers(scene, [key])
        grad = review193_ab.with_settings(grad, review176_ab.module_settings(settings))
        forward = forward or fwd
        for _ in range(4):  # (the grid's first through AD, its second reads the marks back, the third compiles)
            grad()
        fns.append((name, grad))
    forward()
    width = args.res * args.res
    order = [("forward", forward)] + fns
    load_before = _load()
    walls = {n: [] for n, _ in order}
    for i in range(args.repeats):
        for name, fn in order[i % len(order):] + order[:i % len(order)]:
            t0 = time.perf_counter()
            fn()
            walls[name].append((time.perf_counter() - t0) * 1e3)
    ks = {n: [] for n, _ in order}
    for i in range(args.repeats):
        for name, fn in order[i % len(order):] + order[:i % len(order)]:
            ks[name].append(kernels(fn, width))
    load_after = _load()
    first = fns[0][0]
    out = {"load_before": load_before, "load_after": load_after, "walls": walls, "kernels": ks}
    print(f"{args.case}: load {load_before} -> {load_after}; {args.repeats} rounds")
    for name, _ in order:
        w, k = walls[name], ks[name]
        row = {"wall_median": statistics.median(w), "wall_least": min(w),
               "kernels_median": statistics.median(t for t, _ in k), "kernels_least": min(t for t, _ in k),
               "march_median": statistics.median(m for _, m in k), "march_least": min(m for _, m in k)}
        if name != "forward":
            row["over_forward_paired"] = statistics.median(a / b for a, b in zip(w, walls["forward"], strict=True))
            row["kernels_over_forward_paired"] = statistics.median(
                a[0] / b[0] for a, b in zip(k, ks["forward"], strict=True))
            row["over_first_paired"] = statistics.median(a / b for a, b in zip(w, walls[first], strict=True))
            row["kernels_over_first_paired"] = statistics.median(
                a[0] / b[0] for a, b in zip(k, ks[first], strict=True))
            row["march_over_first_paired"] = statistics.median(
                a[1] / b[1] for a, b in zip(k, ks[first], strict=True))
            row["march_least_over_forward_least"] = row["march_least"] / min(m for _, m in ks["forward"])
        out[name] = row
        print(f"{name:10s} wall {row['wall_median']:7.1f} (least {row['wall_least']:6.1f}) ms; kernels "
              f"{row['kernels_median']:6.1f} (least {row['kernels_least']:6.1f}); march kernel "
              f"{row['march_median']:6.1f}"
              f" (least {row['march_least']:6.1f})" + ("" if name == "forward" else
              f"; over the forward {row['over_forward_paired']:.2f}x (kernels {row['kernels_over_forward_paired']:.2f}x"
              f"), over {first}: wall {row['over_first_paired']:.3f}, kernels {row['kernels_over_first_paired']:.3f}, "
              f"replay {row['march_over_first_paired']:.3f}; replay least / forward least "
              f"{row['march_least_over_forward_least']:.2f}"), flush=True)
    save_rows(args.json, args, [out])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
