r"""review306: what the scene study's three sections cost with review306's changes and without (their switches:
study.BITS_TERMINATION_OFF, OWN_CONVERGENCE, INTERPOLATION_MEDIUM), alternated in one process (A B A B ...),
each round a fresh :class:`rcq.analysis.study.Study` of the researcher's CT phantom before a background of 5
(tests/test_review306.py's ``_phantom``), quick, 48 px: each section's seconds and the three's sum, medians and
the after/before ratio of the sums.

    PYTHONPATH=. python benchmarks/review306_study_cost.py [--variant llvm_ad_rgb] [--rounds 5]

Run it from the checkout's root (it takes the scene from tests/test_review306.py).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import add_variant  # noqa: E402

SWITCHES = ("BITS_TERMINATION_OFF", "OWN_CONVERGENCE", "INTERPOLATION_MEDIUM")
SECTIONS = ("samples", "interpolation", "bits")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_variant(ap)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    import rcq

    rcq.set_variant(args.variant)
    sys.path.insert(0, os.getcwd())
    from rcq.analysis import study as st
    from tests.test_review306 import _phantom

    tmp = tempfile.mkdtemp(prefix="review306-")
    scene = _phantom(tmp)
    times: dict = {m: {s: [] for s in SECTIONS} for m in ("before", "after")}
    for r in range(args.rounds + 1):  # (round 0 compiles every kernel, untimed)
        for mode in ("before", "after"):
            for name in SWITCHES:
                setattr(st, name, mode == "after")
            s = st.Study(os.path.join(tmp, f"{mode}{r}"), True, progress=lambda *a, **k: None, scene=scene,
                         res=48)
            for sec in SECTIONS:
                t0 = time.perf_counter()
                getattr(s, sec)()
                if r:
                    times[mode][sec].append(time.perf_counter() - t0)
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    med = {m: {s: statistics.median(v) for s, v in d.items()} for m, d in times.items()}
    sums = {m: [sum(times[m][s][k] for s in SECTIONS) for k in range(args.rounds)] for m in times}
    for m in ("before", "after"):
        print(f"{m}: " + ", ".join(f"{s} {med[m][s]:.2f} s" for s in SECTIONS)
              + f"; sum median {statistics.median(sums[m]):.2f} s")
    ratios = [a / b for a, b in zip(sums["after"], sums["before"], strict=True)]
    print(f"after / before, per round: {', '.join(f'{x:.3f}' for x in ratios)}; median {statistics.median(ratios):.3f}")
    print("load", " ".join(load))


if __name__ == "__main__":
    main()
