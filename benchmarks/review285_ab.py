"""review285: the gradient / forward ratio with the rays' dL read from the image's adjoint (``SPLAT_ADJOINT_DIRECT``)
and without (AD's splat, the code before), alternated in one process.

``grad_cost_scan.py``'s cases (the MNI scan post-classified by its linear TF, unshaded, 256^2, 1 spp: the grid data;
the TF's colours and opacities; ``--cases`` also ``absorb``, the bundled absorbing scene's grid data). Per case, in one
process: the forward render and four gradient arms, ``on``, ``off``, ``on2``, ``off2`` (each on its own copy of the
scene, the switch set around each of its calls: its kernels are traced at each call), after a warm-up of three
gradients each (a grid's first goes through AD, its second reads the marks back, the third forms the device slots),
alternated ``--repeats`` times, the order rotated each repeat. Printed and saved: each arm's median wall time, its
paired ratio to the forward render timed beside it (the median of each repeat's gradient over that repeat's
forward), its CPU-time ratio, and its paired ratio to ``on`` (``on2``: the A/A spread), with the load average before
and after.

    cd benchmarks && python review285_ab.py [--res 256] [--repeats 11] [--cases data,tf] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows

ARMS = (("on", True), ("off", False), ("on2", True), ("off2", False))


def load_avg() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def case_scene(case: str, res: int):
    """(scene, keys) of ``case``: ``data`` (the MNI scan's grid data), ``tf`` (its TF's colours and opacities),
    ``absorb`` (the absorbing scene's grid data)."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    if case == "absorb":
        scene = load_scene(rcq.scenes.path("absorb.xml"), res=str(res))
    else:
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none")
    keys = fit.tf_keys(scene) if case == "tf" else [fit.find_key(mi.traverse(scene), "sigma_t.data")]
    return scene, keys


def switched(fn, on: bool):
    import rcq.renderer as R

    def run(*a, **kw):
        before = R.SPLAT_ADJOINT_DIRECT
        R.SPLAT_ADJOINT_DIRECT = on
        try:
            return fn(*a, **kw)
        finally:
            R.SPLAT_ADJOINT_DIRECT = before
    return run


def measure(case: str, res: int, repeats: int) -> dict:
    fns, forward = [], None
    for name, on in ARMS:
        scene, keys = case_scene(case, res)
        fwd, grad = gradient_timers(scene, keys)
        grad = switched(grad, on)
        forward = forward or fwd
        for _ in range(3):
            grad()
        fns.append((name, grad))
    fns.insert(0, ("forward", forward))
    forward()
    times = {n: [] for n, _ in fns}
    cpu = {n: [] for n, _ in fns}
    before = load_avg()
    for i in range(repeats):
        for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    out = {"case": case, "load_before": before, "load_after": load_avg(),
           "forward_ms": statistics.median(times["forward"]) * 1e3, "all": times, "all_cpu": cpu}
    print(f"{case}: forward {out['forward_ms']:.1f} ms (load {before} -> {out['load_after']})")
    for name, _ in ARMS:
        r = {"ms": statistics.median(times[name]) * 1e3,
             "paired_ratio": statistics.median(g / f for g, f in zip(times[name], times["forward"], strict=True)),
             "cpu_ratio": statistics.median(cpu[name]) / statistics.median(cpu["forward"]),
             "over_on": statistics.median(x / y for x, y in zip(times[name], times["on"], strict=True)),
             "cpu_over_on": statistics.median(cpu[name]) / statistics.median(cpu["on"])}
        out[name] = r
        print(f"  {name:5s} {r['ms']:7.1f} ms, paired {r['paired_ratio']:.2f}x the forward (CPU {r['cpu_ratio']:.2f}x),"
              f" over on {r['over_on']:.3f} (CPU {r['cpu_over_on']:.3f})", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--cases", default="data,tf")
    ap.add_argument("--json", default="results-review285-ab.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    rows = [measure(c, args.res, args.repeats) for c in args.cases.split(",")]
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
