"""Build time of pre-integration tables, and their error against the float64 twin (review72).

Each case is built in a fresh process per tree (``--trees``: checkouts whose ``rcq`` is put first on the
path, e.g. a ``git archive`` of an older commit and this one), the trees alternated, ``--rounds`` times; a
process builds the table twice and reports both (the second warm). The TFs are the tests': the 4-point
``PLAIN`` and the steep ``STEEP`` ramp of ``tests/test_review66.py``. ``--errors`` adds, per tree, every
entry of a 32^2 table against ``preintegral_ref`` (max |C - C_ref|, max |alpha - A_ref|).

    cd benchmarks && python preintegration_tables.py --trees /tmp/base .. [--sizes 512 2048] [--errors]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from common import add_variant

CHILD = r"""
import json, sys, time
import mitsuba as mi
mi.set_variant({variant!r})
import drjit as dr, numpy as np
from rcq.optics.transfer import LinearTF
from rcq.volume.preintegrate import build_table
PLAIN = np.array([[0, 0, 0, 0, 0], [0.3, 1, 0.5, 0, 0.2], [0.6, 0.2, 1, 0.3, 0.6], [1, 0, 0, 1, 0.9]], float)
STEEP = np.array([[0, 1, 0, 0, 0], [0.5, 1, 0, 0, 0], [0.5 + 1e-6, 0, 1, 0, 0.9], [1, 0, 1, 0, 0.9]], float)
tf, n, lam = LinearTF(PLAIN if {tf!r} == "plain" else STEEP), {n}, {lam}
if {errors}:
    from rcq.march.march_ref import preintegral_ref
    T = np.array(build_table(tf, 0.0, 1.0, n, lam), np.float64).reshape(-1, 4)
    v = np.arange(n) / (n - 1)
    C, A = preintegral_ref(tf, np.repeat(v, n), np.tile(v, n), lam)
    print(json.dumps({{"C": float(np.abs(T[:, :3] - C).max()), "alpha": float(np.abs(T[:, 3] - A).max())}}))
else:
    ts = []
    for _ in range(2):
        t0 = time.perf_counter()
        t = build_table(tf, 0.0, 1.0, n, lam)
        dr.eval(t)
        dr.sync_thread()
        ts.append(time.perf_counter() - t0)
    print(json.dumps({{"first": ts[0], "warm": ts[1]}}))
"""


def run(tree: str, **kw) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    out = subprocess.run([sys.executable, "-c", CHILD.format(**kw)], env=env, capture_output=True, text=True,
                         check=True, cwd="/")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", nargs="+", default=[".."])
    ap.add_argument("--sizes", nargs="+", type=int, default=[512, 2048])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--errors", action="store_true")
    add_variant(ap)
    a = ap.parse_args()
    cases = [("plain", 1.0), ("steep", 2.0), ("plain", 6.25e4)]
    for tf, lam in cases:
        if a.errors:
            for tree in a.trees:
                print(json.dumps({"tree": tree, "tf": tf, "lam": lam, "n": 32,
                                  **run(tree, tf=tf, n=32, lam=lam, errors=True, variant=a.variant)}), flush=True)
        for n in a.sizes:
            for r in range(a.rounds):
                for tree in a.trees:
                    print(json.dumps({"tree": tree, "round": r, "tf": tf, "lam": lam, "n": n,
                                      **run(tree, tf=tf, n=n, lam=lam, errors=False,
                                            variant=a.variant)}), flush=True)


if __name__ == "__main__":
    main()
