"""review232: the table adjoint's own cost, without the replay, in CPU seconds, review232's switches off and on.

The MNI scan (``grad_cost_preintegrated._scene``, 256^2, its TF resampled at ``--points``, 0: its own 7): one
gradient captures ``rcq.volume.preintegrate.tf_adjoint``'s arguments (the replay's adjoint of the table, evaluated);
then that call alone, ``--repeats`` times, the switches (``--switch``, a comma list, set together) off and on
alternated (the order turning each repeat): its wall time and the process's CPU seconds (all threads; the main
thread's apart: tracing and host work, and its share of the kernels), medians. Without the replay's kernel, which a
gradient's ``tf_adjoint`` call runs lazily (review229).

    python benchmarks/review232_own.py [--points 64] [--repeats 9] [--switch HAND_REVERSE,NODE_SERIES]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from common import add_variant, gradient_timers


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--switch", default="HAND_REVERSE,NODE_SERIES")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import numpy as np
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.volume import preintegrate as P

    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    names = args.switch.split(",")
    shipped = {name: getattr(P, name) for name in names}
    scene = _scene(args.res, 0 if args.points == 7 else args.points)
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))
    orig = P.tf_adjoint
    calls = []

    def keep(*a, **k):
        dr.eval([v for v in a if isinstance(v, dr.ArrayBase)], [v for v in k.get("totals") or () if v is not None])
        calls.append((a, k))
        return orig(*a, **k)

    P.tf_adjoint = keep
    try:
        grad()
    finally:
        P.tf_adjoint = orig
    rows = {"off": [], "on": []}
    outs = {}
    try:
        for i in range(args.repeats + 1):
            for arm in (("off", "on") if i % 2 == 0 else ("on", "off")):
                for name in names:
                    setattr(P, name, arm == "on")
                dr.sync_thread()
                t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
                out = [orig(*a, **k) for a, k in calls]
                dr.sync_thread()
                row = (time.perf_counter() - t0, time.process_time() - c0, time.thread_time() - m0)
                if i:  # (the first round warms both up)
                    rows[arm].append(row)
                outs[arm] = out
    finally:
        for name, v in shipped.items():
            setattr(P, name, v)
    med = {arm: [statistics.median(r[j] for r in rows[arm]) for j in range(3)] for arm in rows}
    a = np.concatenate([np.ravel(x) for o in outs["on"] for x in o])
    b = np.concatenate([np.ravel(x) for o in outs["off"] for x in o])
    with open("/proc/loadavg") as f:
        load += " -> " + " ".join(f.read().split()[:3])
    print(f"{args.points} points, tf_adjoint alone ({len(calls)} call(s) a gradient), load {load}:")
    for arm in rows:
        w, c, m = med[arm]
        print(f"  {args.switch} {arm}: wall {w * 1e3:.1f} ms, CPU {c * 1e3:.1f} ms (main thread {m * 1e3:.1f} ms)")
    print(f"  on / off: wall {med['on'][0] / med['off'][0]:.3f}, CPU {med['on'][1] / med['off'][1]:.3f}; largest "
          f"difference {np.abs(a - b).max() / np.abs(b).max():.2e} of the largest")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"points": args.points, "switch": args.switch, "load": load, "rows": rows, "medians": med}, fh,
                      indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
