"""review231: the linear TF's table build at PIECE_DEPTH 1 (the value before), 1/2 (now), 1/4 and 1/8.

``rcq.volume.preintegrate.build_tables`` of PTS (tests/test_gradients) and test_review159's hard TF over [0, 1],
tables 256 and 1024, a step of 0.5 opacity units; the depths alternated in one process (``--repeats`` rounds),
each build synced; medians, as ratios to PIECE_DEPTH = 1.

    cd benchmarks && python review231_piece_depth.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
HARD = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 1; 0.7 0.3 0.8 0.5 0; 1 0.95 0.9 0.2 0.9"
DEPTHS = (1.0, 0.5, 0.25, 0.125)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    add_variant(ap)
    args = ap.parse_args(argv)
    import drjit as dr

    import rcq

    rcq.set_variant(args.variant)
    import rcq.volume.preintegrate as P
    from rcq.optics.transfer import LinearTF

    keep = P.PIECE_DEPTH
    try:
        for name, text in (("PTS", PTS), ("HARD", HARD)):
            tf = LinearTF(np.array([[float(x) for x in p.split()] for p in text.split(";")]))
            for n in (256, 1024):
                t = {pd: [] for pd in DEPTHS}
                for _ in range(args.repeats + 1):  # the first round warms each kernel up, and is dropped
                    for pd in DEPTHS:
                        P.PIECE_DEPTH = pd
                        t0 = time.perf_counter()
                        table, tau = P.build_tables(tf, 0.0, 1.0, n, 0.5)
                        dr.eval(table.array, tau)
                        dr.sync_thread()
                        t[pd].append(time.perf_counter() - t0)
                base = statistics.median(t[1.0][1:])
                ratios = ", ".join(f"{pd:g}: {statistics.median(t[pd][1:]) / base:.2f}" for pd in DEPTHS)
                print(f"{name} n={n}: PIECE_DEPTH 1 {base * 1e3:.1f} ms; ratios {ratios}")
    finally:
        P.PIECE_DEPTH = keep
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
