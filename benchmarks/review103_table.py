"""A linear TF's pre-integration table built by the code before review103 (``--before``, a commit: its
``rcq/volume/preintegrate.py``, loaded as a module of its own) and now (one gather and select more a piece:
the intervals opaque throughout), alternated in one process.

Each round builds one table of each TF (``plain``: 4 points, opacities below 1; ``tent``: an isolated control
point of opacity 1) by each version, the versions' order turned each round; printed: each version's median
build time and the median of the rounds' ratios (now / before).

    PYTHONPATH=<tree> python benchmarks/review103_table.py [--n 1024] [--rounds 7] [--before 3676324]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time

from common import add_variant

TFS = {
    "plain": [[0.0, 0.1, 0.2, 0.9, 0.05], [0.35, 0.9, 0.4, 0.1, 0.5], [0.7, 0.3, 0.8, 0.5, 0.25],
              [1.0, 0.95, 0.9, 0.2, 0.9]],
    "tent": [[0.25, 0.3486, 0.2124, 0.8679, 0.0], [0.5, 0.2170, 0.7886, 0.8541, 1.0],
             [1.0, 0.9674, 0.1164, 0.1561, 0.001]],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1024, help="the table's side")
    ap.add_argument("--lam", type=float, default=0.5, help="the step in opacity units")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--before", default="3676324", help="the commit whose builder is the baseline")
    add_variant(ap)
    args = ap.parse_args(argv)

    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr

    from rcq.optics.transfer import LinearTF
    from rcq.volume import preintegrate as now

    root = os.path.dirname(os.path.dirname(os.path.abspath(now.__file__)))
    source = subprocess.run(["git", "-C", root, "show", f"{args.before}:rcq/volume/preintegrate.py"],
                            check=True, capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "preintegrate_before.py")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(source)
        spec = importlib.util.spec_from_file_location("preintegrate_before", path)
        before = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(before)

    versions = {"now": now, "before": before}
    times = {(v, t): [] for v in versions for t in TFS}
    ratios = {t: [] for t in TFS}
    for r in range(args.rounds + 1):  # round 0 compiles and is not counted
        order = list(versions) if r % 2 else list(reversed(versions))
        for name, pts in TFS.items():
            tf = LinearTF(np.array(pts, np.float64))
            got = {}
            for v in order:
                t0 = time.perf_counter()
                table, tau = versions[v].build_tables(tf, 0.0, 1.0, args.n, args.lam)
                dr.eval(table, tau)
                dr.sync_thread()
                got[v] = time.perf_counter() - t0
            if r:
                for v in versions:
                    times[(v, name)].append(got[v])
                ratios[name].append(got["now"] / got["before"])
    print(f"{args.n}^2 entries, {args.lam} opacity units a step, {args.rounds} rounds, variant {args.variant}")
    for name in TFS:
        print(f"{name}: now {statistics.median(times[('now', name)]):.3f} s, before "
              f"{statistics.median(times[('before', name)]):.3f} s, now/before {statistics.median(ratios[name]):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
