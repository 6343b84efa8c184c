"""review178's changes to the pre-integration table's build, against the code before, alternated in one process.

1. ``_piece_end`` keeps u's derivative on an empty piece (one more select per piece, in every build, the primal
   table's too): ``build_table`` timed with the function before and after.
2. ``range_derivatives`` clips the pieces' end opacities with ``clip01`` (the derivative passed) instead of
   ``dr.clip``: timed with ``tie_inside`` forced off (the code before) and on.

A 4-point linear TF over [0, 1] (points at both ends, two of opacity 0), the table at ``--sizes``; medians of
``--repeats`` alternated runs after a warm-up of each, and whether the two builds' tables are the same bits.

    cd benchmarks && ../.venv/bin/python range_derivative_clip.py [--sizes 256,1024] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, git_rev, machine

POINTS = "0 0.1 0.2 0.9 0.0; 0.37 0.9 0.4 0.1 0.6; 0.61 0.5 0.5 0.5 0.0; 1 0.95 0.9 0.2 0.8"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="256,1024")
    ap.add_argument("--repeats", type=int, default=5)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import numpy as np

    from rcq.options import RaycastOptions
    from rcq.volume import preintegrate as P

    tf = RaycastOptions(order="preintegrated", tf="linear", tf_points=POINTS).tf
    new_end, new_build = P._piece_end, P._build_table_linear

    def old_end(u, u_cut, u_brk, u_end):  # before review178
        v = dr.maximum(dr.minimum(dr.minimum(u_cut, u_brk), u_end), u)
        return dr.select(v == u_end, u_end, dr.select(v == u_brk, u_brk, dr.select(v == u_cut, u_cut, u)))

    def old_build(*a, **k):  # range_derivatives before review178: dr.clip
        k["tie_inside"] = False
        return new_build(*a, **k)

    def timed(fn):
        t0 = time.perf_counter()
        out = fn()
        dr.eval(out)
        dr.sync_thread()
        return time.perf_counter() - t0, out

    print(f"{machine()}, {args.variant}, at {git_rev()}")
    try:
        for n in [int(s) for s in args.sizes.split(",")]:
            for what, patch, variants, call in (
                    ("build_table", "_piece_end", (("before", old_end), ("after", new_end)),
                     lambda n=n: P.build_table(tf, 0.0, 1.0, n, 1.0)),
                    ("range_derivatives", "_build_table_linear", (("before", old_build), ("after", new_build)),
                     lambda n=n: P.range_derivatives(tf, 0.0, 1.0, n, 1.0)[0])):
                times, outs = {name: [] for name, _ in variants}, {}
                for rep in range(args.repeats + 1):
                    for name, f in (variants if rep % 2 == 0 else variants[::-1]):
                        setattr(P, patch, f)
                        dt, out = timed(call)
                        outs[name] = np.array(out)
                        if rep:
                            times[name].append(dt)
                m = {k: statistics.median(v) for k, v in times.items()}
                same = np.array_equal(outs["before"], outs["after"])
                print(f"{what} n={n}: before {m['before']:.3f} s, after {m['after']:.3f} s, after/before "
                      f"{m['after'] / m['before']:.3f} (runs {[round(t, 3) for t in times['before']]} / "
                      f"{[round(t, 3) for t in times['after']]}); same bits: {same}", flush=True)
    finally:
        P._piece_end, P._build_table_linear = new_end, new_build
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
