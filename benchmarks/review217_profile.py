"""review217: the pre-integrated TF gradient's table adjoint alone, on one gradient's captured adjoints, by arm.

For the MNI scan with its 7-point TF or that TF resampled at 64 points (``grad_cost_preintegrated._scene``: unshaded,
f = 1, ``order="preintegrated"``): one gradient is run and the replay's entries' adjoint (``TableAdjoint.grad`` and
``grad_tau``, Dr.Jit arrays) captured; then ``PreintegrationTable.tf_gradient(given=...)`` (what the gradient runs
after its replay: ``tf_adjoint`` and what it is handed) is timed on them, synced before and after, in each arm in an
order turning by one each repeat. An arm is as ``review217_grad.py``'s (``name`` or ``name:module.ATTR=VALUE,...``).
Per arm: the median wall time, Dr.Jit's kernel time in it (kernel history) and the rest (host work, tracing, waits),
the largest kernels, and the stages (``review205_profile.STAGES`` and review217's, each synced) of the first arm.

    python benchmarks/review217_profile.py [--points 64] [--repeats 9] [--arms new old:...] [--json FILE]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time

from common import add_variant, gradient_timers, save_rows
from review205_profile import STAGES as STAGES_205
from review217_grad import DEFAULT_ARMS, parse_arm

STAGES = STAGES_205 + ("_device_entries", "_whole_intervals_device", "_entry_terms", "_walk_fused", "_composites_fused",
                       "_walk_pieces_fused")


def measure(points: int, res: int, repeats: int, arms: list) -> dict:
    import drjit as dr
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.march import adjoint_tf
    from rcq.volume import preintegrate as P

    scene = _scene(res, points)
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))
    forward()
    grad()
    seen = {}
    orig = adjoint_tf.TableAdjoint.gradient

    def capture(self):
        dr.eval(self.grad, self.grad_tau)
        seen["adj"] = self
        return orig(self)

    adjoint_tf.TableAdjoint.gradient = capture
    try:
        grad()
    finally:
        adjoint_tf.TableAdjoint.gradient = orig
    adj = seen["adj"]
    table, given = adj.table, (adj.grad, adj.grad_tau)

    def arm(sets):
        def run():
            saved = []
            for mod, attr, value in sets:
                m = importlib.import_module(mod)
                saved.append((m, attr, getattr(m, attr)))
                setattr(m, attr, value)
            try:
                return table.tf_gradient(given=given)
            finally:
                for m, attr, value in reversed(saved):
                    setattr(m, attr, value)
        return run

    names = [parse_arm(a)[0] for a in arms]
    fns = {parse_arm(a)[0]: arm(parse_arm(a)[1]) for a in arms}
    for n in names:
        fns[n]()
    wall = {n: [] for n in names}
    kern = {n: [] for n in names}
    per = {n: {} for n in names}
    for i in range(repeats):
        k = i % len(names)
        for name in names[k:] + names[:k]:
            dr.sync_thread()
            dr.kernel_history_clear()
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            t0 = time.perf_counter()
            fns[name]()
            dr.sync_thread()
            wall[name].append(time.perf_counter() - t0)
            h = [(x.get("operation_count", 0), x["execution_time"] / 1e3) for x in dr.kernel_history()
                 if x.get("type") == dr.KernelType.JIT]
            dr.set_flag(dr.JitFlag.KernelHistory, False)
            kern[name].append(sum(t for _, t in h))
            by = {}
            for ops, t in h:
                by[ops] = by.get(ops, 0.0) + t
            for ops, t in by.items():
                per[name].setdefault(ops, []).append(t)
    out = {"points": points or 7, "table_n": table.n, "entries_used": None}
    first = names[0]
    for n in names:
        big = sorted(((statistics.median(v), ops) for ops, v in per[n].items()), reverse=True)[:6]
        out[n] = {"wall_s": statistics.median(wall[n]), "kernels_s": statistics.median(kern[n]),
                  "over_first": statistics.median(wall[n]) / statistics.median(wall[first]),
                  "walls": wall[n], "largest_kernels": [{"ops": ops, "s": t} for t, ops in big]}

    # the first arm's stages, each synced (nested calls inside their caller's)
    calls, saved = {}, {}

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
        if hasattr(P, s):
            saved[s] = getattr(P, s)
            setattr(P, s, timed(s, saved[s]))
    times = {}
    try:
        for _ in range(repeats):
            calls.clear()
            fns[first]()
            for s, t in calls.items():
                times.setdefault(s, []).append(t)
    finally:
        for s, fn in saved.items():
            setattr(P, s, fn)
    out["stages_s"] = {s: statistics.median(v) for s, v in times.items()}
    out["entries_used"] = int(dr.width(P._device_entries(given[0], given[1], table.n)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--points", type=int, default=64, help="0: the scan's own 7-point TF")
    ap.add_argument("--arms", nargs="+", default=DEFAULT_ARMS)
    ap.add_argument("--json", default="results-review217-profile.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    r = measure(args.points, args.res, args.repeats, args.arms)
    with open("/proc/loadavg") as f:
        r["load"] = [load, " ".join(f.read().split()[:3])]
    print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']}, {r['entries_used']} entries used (load "
          f"{r['load'][0]} -> {r['load'][1]}): tf_gradient on the captured adjoints")
    for spec in args.arms:
        n = parse_arm(spec)[0]
        q = r[n]
        print(f"  {n}: {q['wall_s'] * 1e3:.1f} ms ({q['over_first']:.3f} of the first arm's), kernels "
              f"{q['kernels_s'] * 1e3:.1f} ms, the rest {(q['wall_s'] - q['kernels_s']) * 1e3:.1f} ms; largest "
              "kernels: " + ", ".join(f"{k['ops']} ops {k['s'] * 1e3:.1f} ms" for k in q["largest_kernels"][:4]))
    print("  stages (first arm, synced): " + ", ".join(f"{s} {t * 1e3:.1f} ms" for s, t in r["stages_s"].items()))
    save_rows(args.json, args, [r])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
