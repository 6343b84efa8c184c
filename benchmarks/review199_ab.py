"""review199: the host's work per TF-mode data gradient (the MNI scan), the code before alternated in one process.

``review176_ab.py``'s case (``grad_cost_scan.py``'s "mni post none: grid data": the MNI scan post-classified by its
linear TF, unshaded, the grid data's gradient through ``mi.render(scene, params)`` + ``dr.backward``), each variant on
its own copy of the scene (``NAME:ATTR=VALUE,...`` as ``review193_ab.py`` reads them: a renderer attribute, or a
``module[.Class].NAME`` set around each of the variant's gradients), warmed up by three gradients, then alternated
``--repeats`` times with a forward render (the first variant's scene), the order rotated each repeat. Printed and
saved: each one's median wall time (ms), the median over repeats of its wall time over the first variant's timed beside
it, and the main thread's CPU time (``time.thread_time``: the host's Python and tracing, and what kernel work that
thread takes while it waits) over the first variant's.

``--tf-change``: before each of its timed gradients a variant's scene gets a new TF (the opacity of the TF's point at
0.7 set to 0.3 and 0.31 in turn, ``integrator.tf_points_alpha`` + ``params.update()``; a TF edited between the data's
gradients): the forward render is then timed on the first variant's scene as that TF left it.

    cd benchmarks && python review199_ab.py --repeats 15 new old:OLD new2 old2:OLD [--tf-change]
    (OLD = compact_opaque=True,rcq.volume.grid.KEEP_PLACEMENT=False)
"""

from __future__ import annotations

import argparse
import statistics
import time

import review176_ab
import review193_ab
from common import add_variant, gradient_timers, save_rows

ALPHAS = (0.3, 0.31)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--tf-change", action="store_true")
    ap.add_argument("--json", default="results-review199-ab.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    specs = [review176_ab.parse(s) for s in args.variants]
    fns, forward = [], None
    for name, settings in specs:
        scene, key = review176_ab.load(args.res, settings)
        fwd, grad = gradient_timers(scene, [key])
        grad = review193_ab.with_settings(grad, review176_ab.module_settings(settings))
        if args.tf_change:
            params = mi.traverse(scene)
            alpha = np.array(params["integrator.tf_points_alpha"])
            turn = {"i": 0}

            def grad(grad=grad, params=params, alpha=alpha, turn=turn):
                a = alpha.copy()
                a[4] = ALPHAS[turn["i"] % 2]
                turn["i"] += 1
                params["integrator.tf_points_alpha"] = mi.Float(a)
                params.update()
                return grad()

        forward = forward or fwd
        for _ in range(3):  # (a grid's first gradient through AD, its second reads the marks back)
            grad()
        fns.append((name, grad))
    fns.insert(0, ("forward", forward))
    forward()
    wall = {n: [] for n, _ in fns}
    main_cpu = {n: [] for n, _ in fns}
    for i in range(args.repeats):
        for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
            c0, t0 = time.thread_time(), time.perf_counter()
            fn()
            dr.sync_thread()
            wall[name].append(time.perf_counter() - t0)
            main_cpu[name].append(time.thread_time() - c0)
    first = specs[0][0]
    out = {"forward_ms": statistics.median(wall["forward"]) * 1e3, "wall": wall, "main_cpu": main_cpu,
           "tf_change": args.tf_change}
    print(f"forward {out['forward_ms']:.1f} ms (main thread CPU {statistics.median(main_cpu['forward']) * 1e3:.1f})")
    for name, settings in specs:
        r = {"settings": settings, "ms": statistics.median(wall[name]) * 1e3,
             "main_cpu_ms": statistics.median(main_cpu[name]) * 1e3,
             "over_forward": statistics.median(g / f for g, f in zip(wall[name], wall["forward"], strict=True)),
             "over_first": statistics.median(x / y for x, y in zip(wall[name], wall[first], strict=True)),
             "cpu_over_first": statistics.median(x / y for x, y in zip(main_cpu[name], main_cpu[first], strict=True))}
        out[name] = r
        print(f"{name:8s} {r['ms']:7.1f} ms, over forward {r['over_forward']:.2f}x, "
              f"over {first} {r['over_first']:.3f}; main thread CPU {r['main_cpu_ms']:.1f} ms, "
              f"over {first} {r['cpu_over_first']:.3f}", flush=True)
    save_rows(args.json, args, [out])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
