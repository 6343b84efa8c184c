"""review227: the least of N kernel times of a forward render and of a grid-data gradient, kernel by kernel.

``grad_cost_shaped.py``'s case (``box``, ``sphere``, ``cube``: a 64^3 absorbing grid, 256^2, 1 spp, physical mode),
the forward render and the gradient alternated ``--repeats`` times after 3 gradients of warm-up, Dr.Jit's kernel
history of each; per kernel of the usual sequence its least time over the repeats (on a shared machine a kernel's
median is moved by the other jobs: a stalled worker thread holds a small kernel 20 to 30 ms), and their sum. Kernels
of 0.05 ms or more are printed (kind, operations, size).

    cd benchmarks && python review227_least.py box [--repeats 15]
"""

from __future__ import annotations

import argparse

from common import add_variant


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("case", choices=["box", "sphere", "cube", "torus"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=15)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi
    from common import gradient_timers
    from grad_cost_shaped import data_key, scene_dict

    scene = mi.load_dict(scene_dict(args.case, args.res))
    fwd, grad = gradient_timers(scene, [data_key(scene)])
    for _ in range(3):
        grad()
    hist = {"forward": [], "gradient": []}
    for _ in range(args.repeats):
        for name, fn in (("forward", fwd), ("gradient", grad)):
            dr.kernel_history_clear()
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            fn()
            h = dr.kernel_history()
            dr.set_flag(dr.JitFlag.KernelHistory, False)
            hist[name].append([(str(k["type"]).split(".")[-1], int(k.get("operation_count", 0)), int(k.get("size", 0)),
                                float(k.get("execution_time", 0.0))) for k in h])
    for name, runs in hist.items():
        shapes = [tuple(x[:3] for x in r) for r in runs]
        seq = max(set(shapes), key=shapes.count)
        keep = [r for r, s in zip(runs, shapes, strict=True) if s == seq]
        least = [min(r[i][3] for r in keep) for i in range(len(seq))]
        print(f"{args.case} {name}: {len(seq)} kernels ({len(keep)} runs); sum of least times {sum(least):.2f} ms")
        for s, t in zip(seq, least, strict=True):
            if t >= 0.05:
                print(f"    {s[0]:12s} {s[1]:5d} {s[2]:9d} {t:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
