"""``skip_gaps`` auto over an orbit after review214 (issue 19): its cost against ``skip_gaps`` 1, and against
review208's auto (``skip.AUTO_SETTLE`` False, ``skip.AUTO_REUSE_ANGLE`` 0), with the JIT kernels per frame.

review212's orbit (benchmarks/review212_orbit.py) with ``--scene lattice`` (its 25 balls: not settled by the flags,
auto estimates per position) or ``--scene ball`` (one ball of radius 0.3 at the centre: settled once per scene).
The four scenes: ``auto`` (review214), ``1``, ``1b`` (A/A), ``auto208`` (review208's code).

A 128^3 grid of 25 balls (radius 0.06 of the box, a 5 x 5 lattice in the x-y plane at z = 0.5), post, linear TF,
f = 2, unshaded, 1 spp, film ``--res``; 36 camera positions on a circle of radius 3.2 (height 0.3) around the
box. Four scenes, each moved to every position: ``auto`` (skip_gaps 0), ``1``, ``1b`` (a second skip_gaps 1
scene: the A/A pair) and ``auto_off`` (skip_gaps 0 with ``skip.AUTO_GAPS`` False: K = 1 without the estimate);
the four in a rotating order at each position (A B C D, B C D A, ...), one warm-up round, ``--rounds`` timed.
Each position's four images are asserted equal bit for bit. The estimate's own time is that spent in
``skip.choose_gap_count`` (wrapped).

    cd benchmarks && ../.venv/bin/python review214_orbit.py --scene ball --res 96 --rounds 3
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scene", choices=("lattice", "ball"), default="ball")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from rcq.march import skip

    n = 128
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    if args.scene == "ball":
        data = np.clip(1 - np.sqrt((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2) / 0.3, 0, 1).astype(np.float32)
    else:
        data = sum(np.clip(1 - np.sqrt((x - cx) ** 2 + (y - cy) ** 2 + (z - 0.5) ** 2) / 0.06, 0, 1)
                   for cx in (0.1, 0.3, 0.5, 0.7, 0.9) for cy in (0.1, 0.3, 0.5, 0.7, 0.9)).astype(np.float32)
    est = [0.0, 0]
    orig = skip.choose_gap_count

    def timed(*a, **k):
        t0 = time.perf_counter()
        out = orig(*a, **k)
        est[0] += time.perf_counter() - t0
        est[1] += 1
        return out

    skip.choose_gap_count = timed

    def scene(k):
        return mi.load_dict(volume_scene(data, res=args.res, env=False, integrator={
            "type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF, "skip_gaps": k}))

    scenes = {"auto": scene(0), "1": scene(1), "1b": scene(1), "auto208": scene(0)}
    kernels = {m: [] for m in scenes}
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    modes = list(scenes)
    times = {m: [] for m in modes}
    est_t, est_n, chosen = [], [], set()
    for rnd in range(args.rounds + 1):
        for i in range(36):
            a = 2 * math.pi * i / 36
            imgs = {}
            for m in modes[i % 4:] + modes[:i % 4]:
                sc = scenes[m]
                p = mi.traverse(sc.sensors()[0])
                key = next(k for k in p.keys() if k.endswith("to_world"))
                p[key] = mi.ScalarTransform4f().look_at(origin=[3.2 * math.cos(a), 0.3, 3.2 * math.sin(a)],
                                                         target=[0, 0, 0], up=[0, 1, 0])
                p.update()
                skip.AUTO_SETTLE = m != "auto208"
                skip.AUTO_REUSE_ANGLE = 0.0 if m == "auto208" else 4.5
                dr.kernel_history()
                if rnd == 1 and m == "auto" and i == 0:
                    est[1] = 0
                e0, n0, t0 = est[0], est[1], time.perf_counter()
                imgs[m] = np.array(mi.render(sc, spp=1))
                dt = time.perf_counter() - t0
                kernels[m].append(sum(1 for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT))
                if rnd > 0:
                    times[m].append(dt)
                    if m == "auto":
                        est_t.append(est[0] - e0)
                        est_n.append(est[1] - n0)
                        chosen.add(sc.integrator().renderer.last_skip_gaps)
            assert all(np.array_equal(imgs["1"], imgs[m]) for m in modes), i
    skip.AUTO_SETTLE, skip.AUTO_REUSE_ANGLE = True, 4.5

    def ratio(a, b):
        return statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))

    share = statistics.median(e / t for e, t in zip(est_t, times["auto"], strict=True))
    print(f"{machine()}, {git_rev()}, scene {args.scene}, res {args.res}, {args.rounds} rounds of 36 positions; "
          f"K chosen {sorted(chosen)}; "
          "the four images equal bit for bit at every position")
    print("median ms/frame: " + ", ".join(f"{m} {statistics.median(t) * 1e3:.1f}" for m, t in times.items()))
    print(f"paired ratios: auto/1 {ratio('auto', '1'):.3f}, 1b/1 (A/A) {ratio('1b', '1'):.3f}, auto208/1 "
          f"{ratio('auto208', '1'):.3f}, auto/auto208 {ratio('auto', 'auto208'):.3f}; estimates "
          f"{sum(est_n)} in {len(times['auto'])} auto frames, median "
          f"{statistics.median(est_t) * 1e3:.2f} ms = {share:.3f} "
          "of the auto frame")
    print("JIT kernels per frame (median): " + ", ".join(f"{m} {statistics.median(k)}" for m, k in kernels.items()))
    with open("/proc/loadavg") as fh:
        print("load", fh.read().strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
