"""review176: TF mode's data gradient (the MNI scan, review160's compacted packet flush), variants alternated.

``grad_cost_scan.py``'s "mni post none: grid data" (the MNI scan post-classified by its linear TF, unshaded, 256^2,
1 spp, the grid data's gradient through ``mi.render(scene, params)`` + ``dr.backward``), in one process: a forward
render and the gradient under each variant, each variant on its own copy of the scene (its renderer's settings
``ATTR=VALUE`` set on that copy alone, so the caches a setting keys, the marks' bricks, stay warm), alternated
``--repeats`` times after a warm-up (three gradients each: a grid's first goes through AD, its second reads the
marks back), the order rotated each repeat. A variant is ``NAME`` or ``NAME:ATTR=VALUE,ATTR=VALUE`` (values Python
literals; ``module.NAME=VALUE`` a module's global, set around each of the variant's gradients: the forward render is
the first variant's scene with the modules as they are); ``base`` twice (``base`` and ``base2``) gives the A/A spread.
Printed and saved: medians (ms), each gradient's paired ratio to the forward render (the median of each repeat's
gradient over the forward timed beside it), CPU-time ratios, each variant's paired ratio to the first variant's,
the gradients' largest difference relative to the largest entry, and with ``--kernels`` Dr.Jit's kernel history
(a separate alternated pass: each kernel kind's median, ms).

    python benchmarks/review176_ab.py [--res 256] [--repeats 9] [--kernels] base base2 brick2:cell_brick=2
"""

from __future__ import annotations

import argparse
import ast
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def module_settings(settings: dict) -> dict:
    """The settings named ``module.NAME`` (a module global, e.g. ``rcq.march.march.MARK_AHEAD``): set around each of
    the variant's calls (its kernels are traced at each call), not on the renderer."""
    return {k: v for k, v in settings.items() if "." in k}


def with_globals(fn, settings: dict):
    import importlib

    if not settings:
        return fn
    targets = [(importlib.import_module(k.rsplit(".", 1)[0]), k.rsplit(".", 1)[1], v) for k, v in settings.items()]

    def run(*a, **kw):
        before = [(m, n, getattr(m, n)) for m, n, _ in targets]
        for m, n, v in targets:
            setattr(m, n, v)
        try:
            return fn(*a, **kw)
        finally:
            for m, n, v in before:
                setattr(m, n, v)
    return run


def load(res: int, settings: dict):
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none")
    renderer = scene.integrator().renderer
    for k, v in settings.items():
        if "." in k:
            continue
        if not hasattr(renderer, k):
            raise SystemExit(f"review176_ab: the renderer has no setting {k!r}")
        setattr(renderer, k, v)
    return scene, fit.find_key(mi.traverse(scene), "sigma_t.data")


def parse(spec: str):
    name, _, rest = spec.partition(":")
    settings = {}
    for item in filter(None, rest.split(",")):
        k, _, v = item.partition("=")
        settings[k] = ast.literal_eval(v)
    return name, settings


def kernel_rows(fn):
    import drjit as dr

    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    fn()
    h = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    rows = {}
    for k in h:
        t = float(k.get("execution_time", 0.0))
        kind = str(k["type"]).split(".")[-1]
        label = f"{kind} ops={int(k.get('operation_count', 0))} size={int(k.get('size', 0))}"
        rows[label] = rows.get(label, 0.0) + t
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--kernels", action="store_true")
    ap.add_argument("--json", default="results-review176-ab.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    specs = [parse(s) for s in args.variants]
    fns, grads = [], {}
    forward = None
    for name, settings in specs:
        scene, key = load(args.res, settings)
        fwd, grad = gradient_timers(scene, [key])
        grad = with_globals(grad, module_settings(settings))
        forward = forward or fwd
        grad()
        grads[name] = grad(arrays=True)[0]  # (from the grid's second gradient on: the compact flush)
        grad()  # (the third: DeviceSlots, compact_deferred)
        fns.append((name, grad))
    fns.insert(0, ("forward", forward))
    forward()
    ref = grads[specs[0][0]]
    scale = float(np.abs(ref).max())
    times = {n: [] for n, _ in fns}
    cpu = {n: [] for n, _ in fns}
    for i in range(args.repeats):
        for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    out = {"forward_ms": statistics.median(times["forward"]) * 1e3, "all": times, "all_cpu": cpu}
    first = specs[0][0]
    print(f"forward {out['forward_ms']:.1f} ms")
    for name, settings in specs:
        r = {"settings": settings, "ms": statistics.median(times[name]) * 1e3,
             "paired_ratio": statistics.median(g / f for g, f in zip(times[name], times["forward"], strict=True)),
             "cpu_ratio": statistics.median(cpu[name]) / statistics.median(cpu["forward"]),
             "paired_over_first": statistics.median(x / y for x, y in zip(times[name], times[first], strict=True)),
             "max_rel_diff": float(np.abs(grads[name] - ref).max()) / scale}
        out[name] = r
        print(f"{name:12s} {r['ms']:7.1f} ms, paired {r['paired_ratio']:.2f}x (CPU {r['cpu_ratio']:.2f}x), over "
              f"{first} {r['paired_over_first']:.3f}; gradient differs by {r['max_rel_diff']:.1e}", flush=True)
    if args.kernels:
        hist = {n: [] for n, _ in fns}
        for i in range(args.repeats):
            for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
                hist[name].append(kernel_rows(fn))
        for name, rows in hist.items():
            labels = sorted({k for r in rows for k in r}, key=lambda k: -statistics.median(r.get(k, 0.0) for r in rows))
            med = {k: statistics.median(r.get(k, 0.0) for r in rows) for k in labels}
            out[f"kernels_{name}"] = med
            total = statistics.median(sum(r.values()) for r in rows)
            print(f"  kernels {name}: all {total:.1f} ms; " + "; ".join(
                f"{k} {v:.2f}" for k, v in med.items() if v >= 0.5), flush=True)
    save_rows(args.json, args, [out])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
