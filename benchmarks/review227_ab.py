"""review227: the physical-mode grid-data gradient over a forward render on ``grad_cost_shaped.py``'s cases, variants
alternated in one process.

Per case (``--cases``, default box sphere cube: a 64^3 absorbing grid, 256^2, 1 spp; ``grad_cost_shaped.scene_dict``),
one scene: the forward render (under ``dr.suspend_grad``) and the gradient of the grid's data
(``common.gradient_timers``) under each variant ``NAME:module.ATTR=VALUE,...`` (module globals set around each call,
``review193_ab.with_settings``; default ``new`` and ``old:rcq.renderer.HOLD_CONSTANT_READS=False``), alternated
``--repeats`` times after a warm-up, the order rotated each repeat. Printed per case: each variant's median of its
repeats' gradient over the forward render timed beside it (wall clock, and CPU time of the process's threads), and
its median over the first variant's (each repeat's pair); with the load average.

    cd benchmarks && python review227_ab.py [--cases box sphere cube] [--repeats 9] [VARIANT ...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="*", default=["new", "old:rcq.renderer.HOLD_CONSTANT_READS=False"])
    ap.add_argument("--cases", nargs="+", default=["box", "sphere", "cube"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--json", default="results-review227-ab.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import review176_ab
    import review193_ab
    from grad_cost_shaped import data_key, scene_dict

    import rcq

    rcq.set_variant(args.variant)
    specs = [review176_ab.parse(s) for s in args.variants]
    rows = []
    for case in args.cases:
        scene = mi.load_dict(scene_dict(case, args.res))
        forward, grad = gradient_timers(scene, [data_key(scene)])
        fns = [("forward", forward)] + [(n, review193_ab.with_settings(grad, s)) for n, s in specs]
        for _, fn in fns:  # warm-up (each variant's kernels compiled, the grid's first gradients)
            fn()
            fn()
        wall = {n: [] for n, _ in fns}
        cpu = {n: [] for n, _ in fns}
        load = [os.getloadavg()[0]]
        for i in range(args.repeats):
            for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
                c0, t0 = time.process_time(), time.perf_counter()
                fn()
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
        load.append(os.getloadavg()[0])
        first = specs[0][0]

        def paired(a, b, d):
            return statistics.median(x / y for x, y in zip(d[a], d[b], strict=True))

        out = {"case": case, "load": load, "forward_ms": statistics.median(wall["forward"]) * 1e3,
               "wall": wall, "cpu": cpu}
        print(f"{case}: forward {out['forward_ms']:.1f} ms (load {load[0]:.1f} .. {load[1]:.1f})", flush=True)
        for name, _ in specs:
            out[name] = {"ms": statistics.median(wall[name]) * 1e3, "over_forward": paired(name, "forward", wall),
                         "cpu_over_forward": paired(name, "forward", cpu), "over_first": paired(name, first, wall),
                         "cpu_over_first": paired(name, first, cpu)}
            r = out[name]
            print(f"  {name:10s} {r['ms']:7.1f} ms  over forward {r['over_forward']:.2f}x "
                  f"(CPU {r['cpu_over_forward']:.2f}x)  over {first} {r['over_first']:.3f} "
                  f"(CPU {r['cpu_over_first']:.3f})", flush=True)
        rows.append(out)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
