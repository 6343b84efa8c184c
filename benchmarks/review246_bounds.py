"""review246: what a cut of the 64-point pre-integrated TF gradient's table adjoint can win (issue 17, goal 3).

The MNI scan (``grad_cost_preintegrated._scene``, 256^2, the TF at ``--points``), the TF's colours and opacities
differentiated (``common.gradient_timers``). In one process, alternated ``--repeats`` times (the arms' order turning
by one each repeat): a forward render, the gradient as shipped (``real``), and gradients **wrong on purpose** that
bound a cut: ``no_walk`` (``tf_adjoint`` finds the used entries, evaluating the replay and its entries' adjoint, then
returns zeros: what the gradient costs if the walk over the entries, its composites and host work were free) and
``no_table_adjoint`` (``PreintegrationTable.tf_gradient`` evaluates the replay's sums and returns zeros: the mask and
compress left out too). Medians and their ratios over the forward render.

``--count``: also the replay's terms (``TableAdjoint.magnitude = "count"``: 1 per bilinear corner of weight > 0 of
each sample whose entry has opacity > 0) and the entries they reach, against the entries the walk takes and their
pieces: what a gradient taken per lookup (each sample's own pieces, not the entries') would walk.

    python benchmarks/review246_bounds.py [--points 64] [--repeats 7] [--count] [--table N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--points", type=int, default=64, help="0: the scan's own 7-point TF")
    ap.add_argument("--count", action="store_true")
    ap.add_argument("--table", type=int, default=0, help="the table's N (preintegration_table; 0: auto, 1024 at 64 "
                    "points, 256 at 7): how the gradient's cost grows with the table, not a setting to ship")
    ap.add_argument("--json", default="results-review246-bounds.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import numpy as np
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.march import adjoint_tf
    from rcq.volume import preintegrate as P

    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    scene = _scene(args.res, args.points)
    if args.table:
        scene.integrator().set_options(preintegration_table=args.table)
    forward, gradient = gradient_timers(scene, fit.tf_keys(scene))
    K = scene.integrator().renderer.plan(scene).opts.tf.points.shape[0]
    orig_adjoint, orig_tg = P.tf_adjoint, P.PreintegrationTable.tf_gradient

    def stub_adjoint(tf, lo, hi, n, length_over_h, g, g_tau=None, *a, **k):
        ent = P._device_entries(P._on_device(g, 4 * n * n, "g"), None if g_tau is None else
                                P._on_device(g_tau, n * n, "g_tau"), n)
        dr.width(ent)
        return np.zeros((K, 3)), np.zeros(K)

    def stub_tg(self, given=None):
        dr.eval(*[x for x in given if x is not None])
        dr.sync_thread()
        return np.zeros((K, 3)), np.zeros(K)

    def set_arm(arm):
        P.tf_adjoint = stub_adjoint if arm == "no_walk" else orig_adjoint
        P.PreintegrationTable.tf_gradient = stub_tg if arm == "no_table_adjoint" else orig_tg

    arms = ["forward", "real", "no_walk", "no_table_adjoint"]
    times = {a: [] for a in arms}
    try:
        for a in arms:  # warm-up
            set_arm(a)
            (forward if a == "forward" else gradient)()
        for r in range(args.repeats):
            for a in arms[r % len(arms):] + arms[:r % len(arms)]:
                set_arm(a)
                t0 = time.perf_counter()
                (forward if a == "forward" else gradient)()
                times[a].append(time.perf_counter() - t0)
        counts = None
        if args.count:
            set_arm("real")
            seen = {}

            def keep(self, given=None):
                seen["g"] = np.array(given[0], np.float64).reshape(-1, 4)
                return orig_tg(self, given)

            P.PreintegrationTable.tf_gradient = keep
            adjoint_tf.TableAdjoint.magnitude = "count"
            gradient()
            adjoint_tf.TableAdjoint.magnitude = None
            terms = seen["g"][:, 0]
            table = scene.integrator().renderer.plan(scene).table
            ent = np.flatnonzero(terms > 0)
            counts = {"corner_terms": float(terms.sum()), "entries_reached": int(ent.size),
                      "whole_intervals_of_entries": P.whole_intervals(table.tf, table.lo, table.hi, table.n, ent),
                      "table_entries": table.n * table.n}
    finally:
        set_arm("real")
        adjoint_tf.TableAdjoint.magnitude = None
    with open("/proc/loadavg") as f:
        load += " -> " + " ".join(f.read().split()[:3])
    med = {a: statistics.median(v) for a, v in times.items()}
    f = med["forward"]
    row = {"points": args.points or 7, "table_n": scene.integrator().renderer.plan(scene).table.n, "load": load,
           "median_s": med, "over_forward": {a: v / f for a, v in med.items()},
           "all_s": times, "counts": counts}
    print(f"mni preintegrated, {row['points']}-point TF, table {row['table_n']} (load {load}): " + ", ".join(
        f"{a} {med[a] * 1e3:.1f} ms ({med[a] / f:.2f}x)" for a in arms))
    if counts:
        print(f"  the replay's corner terms {counts['corner_terms']:.0f} (samples about a quarter of that) reach "
              f"{counts['entries_reached']} of {counts['table_entries']} entries, which cross "
              f"{counts['whole_intervals_of_entries']} whole TF intervals")
    save_rows(args.json, args, [row])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
