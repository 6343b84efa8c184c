"""review232: the pre-integrated TF gradient with the piece's hand-written reverse pass against Dr.Jit's AD of it.

The MNI scan (``grad_cost_preintegrated._scene``: its 7-point TF or that TF resampled at ``--points``, 256^2,
unshaded, f = 1): a forward render, then the gradient with ``rcq.volume.preintegrate.HAND_REVERSE`` off (Dr.Jit's AD
traces the piece's reverse pass in the fused walk kernels, the code before) and on, alternated (the order turning
each repeat) after a warm-up of each, ``--repeats`` times; medians, each arm's ratio over the forward render, their
ratio (wall and the process's CPU seconds, all threads: less moved by other jobs' load), the walk kernels' time and
operation counts (Dr.Jit's kernel history inside ``tf_adjoint``: the kernels over 1000 operations but the replay's,
of 65 536 lanes), and the largest difference of the two arms' gradients over the largest component.

    python benchmarks/review232_ab.py [--points 64] [--repeats 7] [--json results-review232-ab-64.json]
        [--switch HAND_REVERSE]

``--switch``: the module-level switch of ``rcq.volume.preintegrate`` alternated (False against True), by default
``HAND_REVERSE``, or a comma list of them, set together (``HAND_REVERSE,NODE_SERIES``: review232 against the code
before); the other switches as shipped.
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
    ap.add_argument("--points", type=int, default=64, help="the TF's points (0: the scan's own 7)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None)
    ap.add_argument("--switch", default="HAND_REVERSE", help="the rcq.volume.preintegrate switch alternated")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import numpy as np
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.volume import preintegrate as P

    def load():
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])

    load0 = load()
    scene = _scene(args.res, 0 if args.points == 7 else args.points)
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))
    orig = P.tf_adjoint
    walk = []

    def timed(*a, **k):
        dr.sync_thread()
        dr.kernel_history_clear()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        out = orig(*a, **k)
        dr.sync_thread()
        h = [x for x in dr.kernel_history() if x.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        big = [x for x in h if x.get("operation_count", 0) > 1000 and x.get("size", 0) != 65536]
        walk.append((sum(x["execution_time"] for x in big) / 1e3, [x.get("operation_count") for x in big]))
        return out

    names = args.switch.split(",")
    for name in names:
        if not isinstance(getattr(P, name, None), bool):
            raise SystemExit(f"--switch: {name!r} is not a switch (a bool) of rcq.volume.preintegrate")
    shipped = {name: getattr(P, name) for name in names}

    def switch(v):
        for name in names:
            setattr(P, name, v)
    P.tf_adjoint = timed
    arms = {"off": False, "on": True}
    fw, gr, wk, ops, grads = [], {a: [] for a in arms}, {a: [] for a in arms}, {}, {}
    fw_cpu, gr_cpu = [], {a: [] for a in arms}
    try:
        forward()
        for a, v in arms.items():
            switch(v)
            grads[a] = np.concatenate([np.ravel(x) for x in grad(arrays=True)])
        del walk[:]
        for i in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            forward()
            fw.append(time.perf_counter() - t0)
            fw_cpu.append(time.process_time() - c0)
            for a in (list(arms) if i % 2 == 0 else list(arms)[::-1]):
                switch(arms[a])
                t0, c0 = time.perf_counter(), time.process_time()
                grad()
                gr[a].append(time.perf_counter() - t0)
                gr_cpu[a].append(time.process_time() - c0)
                wk[a].append(sum(w[0] for w in walk))
                ops[a] = [o for w in walk for o in w[1]]
                del walk[:]
    finally:
        P.tf_adjoint = orig
        for name, v in shipped.items():
            setattr(P, name, v)
    f, f_cpu = statistics.median(fw), statistics.median(fw_cpu)
    med = {a: statistics.median(gr[a]) for a in arms}
    out = {"switch": args.switch, "points": args.points, "load": load0 + " -> " + load(), "forward_s": f,
           "forward_all": fw, "forward_cpu_s": f_cpu,
           "max_diff_over_max": float(np.abs(grads["on"] - grads["off"]).max() / np.abs(grads["off"]).max())}
    for a in arms:
        c = statistics.median(gr_cpu[a])
        out[a] = {"gradient_s": med[a], "ratio": med[a] / f, "gradient_all": gr[a], "gradient_cpu_s": c,
                  "ratio_cpu": c / f_cpu, "gradient_cpu_all": gr_cpu[a],
                  "walk_kernels_s": statistics.median(wk[a]), "walk_kernels_least_s": min(wk[a]),
                  "walk_kernels_all": wk[a], "walk_operations": ops[a]}
    print(f"{args.points} points, {args.res}^2, load {out['load']}: forward {f * 1e3:.1f} ms ({f_cpu * 1e3:.1f} ms "
          "CPU)")
    for a in arms:
        q = out[a]
        print(f"  {args.switch} {a}: gradient {q['gradient_s'] * 1e3:.1f} ms = {q['ratio']:.2f}x forward (CPU "
              f"{q['gradient_cpu_s'] * 1e3:.1f} ms = {q['ratio_cpu']:.2f}x); walk "
              f"kernels {q['walk_kernels_least_s'] * 1e3:.1f} / {q['walk_kernels_s'] * 1e3:.1f} ms (least / median), "
              f"operations {q['walk_operations']}")
    cpu = out["on"]["gradient_cpu_s"] / out["off"]["gradient_cpu_s"]
    print(f"  on / off: gradient {med['on'] / med['off']:.3f} (CPU {cpu:.3f}), walk kernels "
          f"{out['on']['walk_kernels_s'] / out['off']['walk_kernels_s']:.3f}; gradients' largest difference "
          f"{out['max_diff_over_max']:.2e} of the largest")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
