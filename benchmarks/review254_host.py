"""review254: the gradient's host side against a forward, review254's switches off and on alternated (issue 17, goal 3).

The cases: ``grad_cost_scan.py``'s "mni post none: grid data" (``--case data``) and ``grad_cost_preintegrated``'s
MNI scan with a 7- or 64-point TF (``--case 7`` / ``--case 64``, the TF's colours and opacities differentiated), at
``--res``. Two arms, the switches ``rcq.optics.transfer.CACHE_OPAQUE`` (False: a ``dr.opaque`` per TF number per call;
True: made once per TF object) and ``rcq.renderer.HOLD_RENDER_GRIDS`` (False: the media traversed at each ``grids``
call of a render; True: once a render) both False (the code before) or both True. After a warm-up: the gradients
compared bit for bit, then ``--repeats``
rounds, the arms' order swapped each round, each a forward render and a gradient (``common.gradient_timers``) with
their wall time, the main thread's CPU time (``time.thread_time``: Python, tracing, and the kernels' work the main
thread takes from Dr.Jit's pool), the number of kernels Dr.Jit launched by type (its kernel history) and of
``mi.traverse`` calls.
Medians; the gradient over the forward of the same arm.

    python benchmarks/review254_host.py [--case data|7|64] [--res 256] [--repeats 9] [--json FILE]
"""

from __future__ import annotations

import argparse
import collections
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def _scene(case: str, res: int):
    if case == "data":
        import grad_cost_scan

        _, make, keys_of = grad_cost_scan.cases(res)[2]
        scene = make()
        return scene, keys_of(scene)
    import grad_cost_preintegrated

    from rcq.analysis import fit

    scene = grad_cost_preintegrated._scene(res, int(case))
    return scene, fit.tf_keys(scene)


def _timed(fn):
    import drjit as dr

    dr.sync_thread()
    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    t0, c0 = time.perf_counter(), time.thread_time()
    fn()
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    kinds = collections.Counter(str(k["type"]).split(".")[-1] for k in dr.kernel_history())
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    return wall, cpu, kinds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="data")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--json", default="results-review254-host.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import mitsuba as mi
    import numpy as np

    import rcq.optics.transfer as transfer
    import rcq.renderer as renderer

    traversals = [0]
    traverse = mi.traverse

    def counted(obj):
        traversals[0] += 1
        return traverse(obj)

    mi.traverse = counted

    def switch(on: bool):
        transfer.CACHE_OPAQUE = renderer.HOLD_RENDER_GRIDS = on

    scene, keys = _scene(args.case, args.res)
    forward, gradient = gradient_timers(scene, keys)
    grads = {}
    for on in (False, True):
        switch(on)
        forward(), gradient(), gradient(), forward()
        grads[on] = gradient(arrays=True)
    same = all(np.array_equal(a, b) for a, b in zip(grads[False], grads[True], strict=True))
    print(f"gradients off and on equal bit for bit: {same}", flush=True)
    runs = {on: {"forward": [], "gradient": []} for on in (False, True)}
    for i in range(args.repeats):
        for on in ((False, True) if i % 2 == 0 else (True, False)):
            switch(on)
            for name, fn in (("forward", forward), ("gradient", gradient)):
                traversals[0] = 0
                runs[on][name].append((*_timed(fn), traversals[0]))
    switch(True)
    rows = []
    for on in (False, True):
        row = {"case": args.case, "switches": on, "bit_equal": same}
        for name in ("forward", "gradient"):
            rs = runs[on][name]
            row[name + "_ms"] = statistics.median(r[0] for r in rs) * 1e3
            row[name + "_cpu_ms"] = statistics.median(r[1] for r in rs) * 1e3
            row[name + "_kernels"] = dict(rs[-1][2])
            row[name + "_traversals"] = rs[-1][3]
            row[name + "_all_ms"] = [r[0] * 1e3 for r in rs]
        row["ratio"] = row["gradient_ms"] / row["forward_ms"]
        rows.append(row)
        print(f"switches {on!s:5}: forward {row['forward_ms']:.1f} ms (main CPU {row['forward_cpu_ms']:.1f}, "
              f"{sum(row['forward_kernels'].values())} kernels), gradient {row['gradient_ms']:.1f} ms (main CPU "
              f"{row['gradient_cpu_ms']:.1f}, {sum(row['gradient_kernels'].values())} kernels): {row['ratio']:.2f}x; "
              f"mi.traverse {row['forward_traversals']} / {row['gradient_traversals']};"
              f" kernels {row['gradient_kernels']}", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
