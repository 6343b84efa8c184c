"""Where the physical-mode data gradient's time goes, kernel by kernel (review305).

The MNI scan with ``tf=none`` (``--res``, 256^2 by default): its gradient's kernels from Dr.Jit's kernel history
(``dr.JitFlag.KernelHistory``, each launch's ``execution_time``) with the replay's scalar flush (``off``: the code
before), the packet of 8 floats a cell (``cells``: :data:`rcq.march.adjoint.PHYSICAL_PAIRS` off) and the packet in
pairs (``on``), alternated ``--repeats`` times after two warm-ups of each (the warm-ups take the arrays' first touch);
per variant the medians of each kernel's time, the kernels named by their kind, operation count and size, and the
gradient's wall time.

    python benchmarks/review305_kernels.py [--res 256] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi

    import rcq
    import rcq.march.adjoint as adjoint

    rcq.set_variant(args.variant)
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res))
    scene.integrator().renderer.set_options(tf="none", shading="none")
    forward, grad = gradient_timers(scene, [fit.find_key(mi.traverse(scene), "sigma_t.data")])
    variants = {"off": (False, True), "cells": (True, False), "on": (True, True)}

    def run(name):
        adjoint.PHYSICAL_PACKED, adjoint.PHYSICAL_PAIRS = variants[name]
        dr.kernel_history()
        t0 = time.perf_counter()
        grad()
        wall = time.perf_counter() - t0
        kernels = {}
        for k in dr.kernel_history():
            label = f"{str(k['type']).split('.')[-1]} {k.get('operation_count') or ''} ops, {k.get('size')}"
            kernels[label] = kernels.get(label, 0.0) + k.get("execution_time", 0.0)
        return wall, kernels

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    forward()
    for _ in range(2):
        for name in variants:
            run(name)
    walls = {n: [] for n in variants}
    kernels = {n: {} for n in variants}
    fwd = []
    for _ in range(args.repeats):
        dr.kernel_history()
        t0 = time.perf_counter()
        forward()
        fwd.append(time.perf_counter() - t0)
        for name in variants:
            wall, ks = run(name)
            walls[name].append(wall)
            for label, t in ks.items():
                kernels[name].setdefault(label, []).append(t)
    adjoint.PHYSICAL_PACKED, adjoint.PHYSICAL_PAIRS = True, True
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(f"forward {statistics.median(fwd):.3f} s; load {load}")
    for name in variants:
        print(f"{name}: gradient {statistics.median(walls[name]):.3f} s")
        for label, ts in kernels[name].items():
            med = statistics.median(ts)
            if med >= 5.0:
                print(f"    {label:40s} {med:8.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
