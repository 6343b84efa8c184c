"""What a forward render costs beside a gradient's (review301), each call waited for (``dr.sync_thread()``).

In one process, after two gradients (a grid's second takes review160's compacted flush and its marks), alternated
``--repeats`` times: the plain forward render (``benchmarks/common.py``'s ``forward()``: ``mi.render(scene)`` under
``dr.suspend_grad``), the gradient's own render (``mi.render(scene, params)``, no backward), the gradient (that and
``dr.backward``), and ``rcq fit``'s final render (``rcq.analysis.fit.render_views(..., params=params)``) with
``fit.PLAIN_VIEWS`` on (the plain kernel) and off (the code before: the state kept, the bricks marked); medians,
each over the forward render, and each one's march kernel (ops, outputs).

    PYTHONPATH=.. python review301_forward.py [--res 256] [--repeats 7] [--only TEXT]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
import mitsuba as mi
from common import add_variant, gradient_timers

import rcq


def cases(res: int):
    from review290_light_gradient import scene as sun_scene

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    mni = rcq.scenes.path("mni.xml")
    data = lambda s: [fit.find_key(mi.traverse(s), "sigma_t.data")]  # noqa: E731
    return [("mni post none: grid data", lambda: load_scene(mni, res=str(res), shading="none"), data),
            ("review290 sun ball: irradiance (64^2)", lambda: sun_scene(64), lambda s: ["sun.irradiance.value"])]


def march(fn):
    """(ops, outputs) of the largest kernel ``fn()`` launches."""
    dr.eval()
    dr.sync_thread()
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.eval()
        dr.sync_thread()
    ks = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    k = max(ks, key=lambda k: k["operation_count"])
    return k["operation_count"], k["output_count"]


def measure(scene, keys, repeats: int) -> dict:
    from rcq.analysis import fit

    forward, gradient = gradient_timers(scene, keys)
    params = mi.traverse(scene)
    sensors = [scene.sensors()[0]]

    def primal():
        dr.eval(mi.render(scene, params, seed=1))
        dr.sync_thread()

    def views(plain):
        def run():
            fit.PLAIN_VIEWS = plain
            try:
                fit.render_views(scene, sensors, seed=1, params=params)
            finally:
                fit.PLAIN_VIEWS = True
        return run

    runs = {"forward": forward, "primal": primal, "gradient": gradient, "fit_final_new": views(True),
            "fit_final_old": views(False)}
    for _ in range(2):  # (a grid's first gradient goes through AD, its second compiles the compacted flush)
        for f in runs.values():
            f()
    kernels = {k: march(f) for k, f in runs.items() if k != "gradient"}
    times = {k: [] for k in runs}
    for _ in range(repeats):
        for k, f in runs.items():
            dr.sync_thread()
            t0 = time.perf_counter()
            f()
            dr.sync_thread()
            times[k].append(time.perf_counter() - t0)
    return {"times": times, "kernels": kernels}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--only", default=None)
    add_variant(ap)
    args = ap.parse_args()
    rcq.set_variant(args.variant)
    for name, make, keys_of in cases(args.res):
        if args.only and args.only not in name:
            continue
        scene = make()
        r = measure(scene, keys_of(scene), args.repeats)
        with open("/proc/loadavg") as fh:
            load = " ".join(fh.read().split()[:3])
        t = r["times"]
        print(f"{name} (load {load})")
        for k, v in t.items():
            ratios = [a / b for a, b in zip(v, t["forward"], strict=True)]
            ops = r["kernels"].get(k)
            print(f"  {k:14s} median {statistics.median(v) * 1e3:8.1f} ms, over forward {statistics.median(ratios):.2f}"
                  f" ({min(ratios):.2f}-{max(ratios):.2f})" + (f", march {ops[0]} ops {ops[1]} outputs" if ops else ""))
        old, new = t["fit_final_old"], t["fit_final_new"]
        paired = statistics.median([a / b for a, b in zip(new, old, strict=True)])
        print(f"  fit final new/old paired median {paired:.3f}", flush=True)


if __name__ == "__main__":
    main()
