"""review287: what the sweep's reference pays for the opacity AOV it now renders with (REFERENCE_SEEN).

The reference is rendered once (untimed: its time is on no chart), so the AOV's cost is only the reference's
wall time; measured here as a ratio, the same scene rendered with and without ``opacity_aov`` in one process,
alternated (A B B A ...), medians of 7.

    PYTHONPATH=. python benchmarks/review287_reference_aov.py [--res 256] [--rounds 7] [--variant V]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
import mitsuba as mi
from common import add_variant

import rcq


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--f", type=float, default=16.0, help="the reference's samples_per_voxel")
    add_variant(ap)
    args = ap.parse_args()
    rcq.set_variant(args.variant)
    from rcq.scenes import path as scene_path

    scene = mi.load_file(scene_path("demo.xml"), res=args.res)
    base = scene.integrator().renderer.options.with_(samples_per_voxel=args.f)
    integ = {on: mi.load_dict({"type": "raycast"}) for on in (False, True)}
    for on, it in integ.items():
        it.renderer.options = base.with_(opacity_aov=on)
        mi.render(scene, integrator=it, seed=0)  # compiled
    times = {False: [], True: []}
    for r in range(args.rounds):
        for on in ((False, True) if r % 2 == 0 else (True, False)):  # (A B B A: neither always second)
            t = time.perf_counter()
            img = mi.render(scene, integrator=integ[on], seed=0)
            dr.eval(img)
            dr.sync_thread()
            times[on].append(time.perf_counter() - t)
    a, b = statistics.median(times[False]), statistics.median(times[True])
    pairs = sorted(y / x for x, y in zip(times[False], times[True], strict=True))
    print(f"demo.xml {args.res}^2, f = {args.f:g}: without the AOV {a:.3f} s, with {b:.3f} s, ratio {b / a:.3f} "
          f"(per-pair {pairs[0]:.3f}-{pairs[-1]:.3f}); load {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    main()
