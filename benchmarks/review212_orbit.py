"""``skip_gaps`` auto over an orbit (issue 19, review212): does auto estimate K again at each camera position, and
what does that cost against the frame?

A 128^3 grid of 25 balls (radius 0.06 of the box, a 5 x 5 lattice in the x-y plane at z = 0.5), post, linear TF,
f = 2, unshaded, 1 spp, film ``--res``; 36 camera positions on a circle of radius 3.2 (height 0.3) around the
box. Four scenes, each moved to every position: ``auto`` (skip_gaps 0), ``1``, ``1b`` (a second skip_gaps 1
scene: the A/A pair) and ``auto_off`` (skip_gaps 0 with ``skip.AUTO_GAPS`` False: K = 1 without the estimate);
the four in a rotating order at each position (A B C D, B C D A, ...), one warm-up round, ``--rounds`` timed.
Each position's four images are asserted equal bit for bit. The estimate's own time is that spent in
``skip.choose_gap_count`` (wrapped).

    cd benchmarks && ../.venv/bin/python review212_orbit.py --res 96 --rounds 3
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
    add_variant(ap)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from rcq.march import skip

    n = 128
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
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

    scenes = {"auto": scene(0), "1": scene(1), "1b": scene(1), "auto_off": scene(0)}
    modes = list(scenes)
    times = {m: [] for m in modes}
    est_t, chosen = [], set()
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
                skip.AUTO_GAPS = m != "auto_off"
                if rnd == 1 and m == "auto" and i == 0:
                    est[1] = 0
                e0, t0 = est[0], time.perf_counter()
                imgs[m] = np.array(mi.render(sc, spp=1))
                dt = time.perf_counter() - t0
                if rnd > 0:
                    times[m].append(dt)
                    if m == "auto":
                        est_t.append(est[0] - e0)
                        chosen.add(sc.integrator().renderer.last_skip_gaps)
            assert all(np.array_equal(imgs["1"], imgs[m]) for m in modes), i
    skip.AUTO_GAPS = True

    def ratio(a, b):
        return statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))

    share = statistics.median(e / t for e, t in zip(est_t, times["auto"], strict=True))
    print(f"{machine()}, {git_rev()}, res {args.res}, {args.rounds} rounds of 36 positions; K chosen {sorted(chosen)}; "
          "the four images equal bit for bit at every position")
    print("median ms/frame: " + ", ".join(f"{m} {statistics.median(t) * 1e3:.1f}" for m, t in times.items()))
    print(f"paired ratios: auto/1 {ratio('auto', '1'):.3f}, 1b/1 (A/A) {ratio('1b', '1'):.3f}, auto_off/1 "
          f"{ratio('auto_off', '1'):.3f}, auto/auto_off {ratio('auto', 'auto_off'):.3f}; estimates "
          f"{est[1]} in {len(times['auto'])} auto frames, median "
          f"{statistics.median(est_t) * 1e3:.2f} ms = {share:.3f} "
          "of the auto frame")
    with open("/proc/loadavg") as fh:
        print("load", fh.read().strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
