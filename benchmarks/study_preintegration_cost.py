"""review104: the study's pre-integration section before (one render a rate, its error) and after (each rate's
frame timed as a sweep times it, warm renders up to 0.2 s, and the two-panel figure), alternated in one
process, at the quick study's 48^2 and the full study's 192^2.

    python study_preintegration_cost.py [--variant llvm_ad_rgb] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
from common import add_variant

import rcq


def before(study) -> None:
    """The section's renders as they were before review104 (no timing, no figure)."""
    from rcq.analysis import study as st

    ref = st._img("iso.xml", f=64, res=study.res)
    for order in ("post", "preintegrated"):
        for f in (0.5, 1, 2, 4, 8):
            float(np.sqrt(np.mean((st._img("iso.xml", order=order, f=f, res=study.res) - ref) ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser()
    add_variant(ap)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    rcq.set_variant(args.variant)
    from rcq.analysis.study import Study

    with tempfile.TemporaryDirectory() as tmp:
        for res in (48, 192):
            took = {"before": [], "after": []}
            for _ in range(args.repeats):
                for kind in ("before", "after"):
                    study = Study(os.path.join(tmp, kind), quick=True, progress=lambda line: None)
                    study.res = res
                    t = time.perf_counter()
                    before(study) if kind == "before" else study.preintegration()
                    took[kind].append(time.perf_counter() - t)
            print(f"{res}^2: " + ", ".join(f"{k} {' '.join(f'{v:.2f}' for v in vs)} s" for k, vs in took.items()))


if __name__ == "__main__":
    main()
