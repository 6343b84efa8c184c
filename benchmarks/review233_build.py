"""review233: the linear TF's table build and the 64-point TF gradient, before (PIECE_DEPTH 1, one_minus_exp's
opacity) and now (PIECE_DEPTH 1/2, ``_opacity_of_depth``: ``EXACT_OPACITY``), alternated in one process.

* ``build_tables`` of review231's tables (PTS of tests/test_gradients and test_review159's hard TF over [0, 1],
  n = 256 and 1024, a step of 0.5 opacity units), each build synced; ``--repeats`` rounds after a warm-up round;
* the MNI scan's gradient of its TF resampled at 64 points (``grad_cost_preintegrated.py``'s case: unshaded,
  ``mi.render`` with the TF's colours and opacities differentiated, ``dr.backward`` of the image's mean squared
  error), one scene per configuration (its table built under it and cached, as a fit's step with an unchanged
  range reuses it), the two alternated.

Medians, and the ratio now / before (of wall time, and of the process's CPU seconds, all threads: less moved by other
jobs' load).

    cd benchmarks && python review233_build.py [--repeats 7] [--res 256]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant, gradient_timers

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
HARD = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 1; 0.7 0.3 0.8 0.5 0; 1 0.95 0.9 0.2 0.9"
#: (PIECE_DEPTH, EXACT_OPACITY)
CONFIGS = {"before": (1.0, False), "now": (0.5, True)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--no-gradient", action="store_true")
    add_variant(ap)
    args = ap.parse_args(argv)
    import drjit as dr

    import rcq

    rcq.set_variant(args.variant)
    import rcq.volume.preintegrate as P
    from rcq.optics.transfer import LinearTF

    keep = P.PIECE_DEPTH, P.EXACT_OPACITY

    def use(name):
        P.PIECE_DEPTH, P.EXACT_OPACITY = CONFIGS[name]

    try:
        for label, text in (("PTS", PTS), ("HARD", HARD)):
            tf = LinearTF(np.array([[float(x) for x in p.split()] for p in text.split(";")]))
            for n in (256, 1024):
                t = {c: [] for c in CONFIGS}
                cpu = {c: [] for c in CONFIGS}
                for _ in range(args.repeats + 1):  # the first round warms each kernel up, and is dropped
                    for c in CONFIGS:
                        use(c)
                        t0, c0 = time.perf_counter(), time.process_time()
                        table, tau = P.build_tables(tf, 0.0, 1.0, n, 0.5)
                        dr.eval(table.array, tau)
                        dr.sync_thread()
                        t[c].append(time.perf_counter() - t0)
                        cpu[c].append(time.process_time() - c0)
                b, w = statistics.median(t["before"][1:]), statistics.median(t["now"][1:])
                bc, wc = statistics.median(cpu["before"][1:]), statistics.median(cpu["now"][1:])
                print(f"build {label} n={n}: before {b * 1e3:.1f} ms, now {w * 1e3:.1f} ms, ratio {w / b:.3f} "
                      f"(CPU seconds, all threads: ratio {wc / bc:.3f})", flush=True)
        if not args.no_gradient:
            from grad_cost_preintegrated import _scene

            from rcq.analysis import fit

            timers = {}
            for c in CONFIGS:
                use(c)
                scene = _scene(args.res, 64)
                timers[c] = gradient_timers(scene, fit.tf_keys(scene))[1]
                timers[c]()  # warm-up: the table built under this configuration, the kernels compiled
                timers[c]()
            t = {c: [] for c in CONFIGS}
            cpu = {c: [] for c in CONFIGS}
            for _ in range(args.repeats):
                for c in CONFIGS:
                    use(c)
                    t0, c0 = time.perf_counter(), time.process_time()
                    timers[c]()
                    t[c].append(time.perf_counter() - t0)
                    cpu[c].append(time.process_time() - c0)
            b, w = statistics.median(t["before"]), statistics.median(t["now"])
            bc, wc = statistics.median(cpu["before"]), statistics.median(cpu["now"])
            print(f"64-point MNI gradient (res {args.res}): before {b:.3f} s, now {w:.3f} s, ratio {w / b:.3f} "
                  f"(CPU seconds: ratio {wc / bc:.3f})")
    finally:
        P.PIECE_DEPTH, P.EXACT_OPACITY = keep
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
