"""The study's re-timing of every passing setting (review292, :data:`rcq.analysis.study.RETIME_ALL` and
``FEWEST_TIED``) against review265's three quickest: the samples section's wall time and its answers, the two
alternated in one process (A B A B ..., each round starting with the next), each run a fresh
:class:`rcq.analysis.study.Study` of the same scene (the kernels cached after the first).

    PYTHONPATH=.. python review292_retime.py [--scene demo.xml] [--res 24] [--rounds 5] [--variant V]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

from common import add_variant, git_rev, machine


def one(scene: str, res: int, on: bool, folder: str) -> tuple[float, dict]:
    from rcq.analysis import study as st

    st.RETIME_ALL = st.FEWEST_TIED = on
    s = st.Study(folder, True, progress=lambda *a, **k: None, scene=scene, res=res)
    s.strip = lambda name, images, titles, **k: name  # (the strip's PNG is not what is timed)
    t0 = time.perf_counter()
    s.samples()
    took = time.perf_counter() - t0
    best = s.results["sections"]["samples"]["numbers"]["fastest_within_lsb"]
    return took, {t: None if b is None else (b["order"], b["f"], b.get("retimed_count", len(b.get("retimed", {}))),
                                            b.get("passing_count"), len(b.get("tied", [])))
                  for t, b in best.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="demo.xml", help="a bundled scene's name, or a path")
    p.add_argument("--res", type=int, default=24)
    p.add_argument("--rounds", type=int, default=5)
    add_variant(p)
    a = p.parse_args()
    import rcq
    import rcq.scenes

    rcq.set_variant(a.variant)
    scene = a.scene if os.path.isfile(a.scene) else rcq.scenes.path(a.scene)
    print(f"{machine()}; rev {git_rev()}; {a.scene} at {a.res} px; load {open('/proc/loadavg').read().split()[:3]}")
    times = {True: [], False: []}
    with tempfile.TemporaryDirectory() as tmp:
        one(scene, a.res, True, os.path.join(tmp, "warm"))  # kernels compiled and cached
        for r in range(a.rounds):
            for on in ((True, False) if r % 2 == 0 else (False, True)):
                took, best = one(scene, a.res, on, os.path.join(tmp, f"{r}{on}"))
                times[on].append(took)
                print(f"round {r} {'all passing' if on else 'three quickest'}: {took:.2f} s; (order, f, retimed, "
                      f"passing, tied) {best}", flush=True)
    ratio = [x / y for x, y in zip(times[True], times[False], strict=True)]
    print(f"samples section: all passing {statistics.median(times[True]):.2f} s, three quickest "
          f"{statistics.median(times[False]):.2f} s; paired ratio median {statistics.median(ratio):.3f} "
          f"(range {min(ratio):.3f} to {max(ratio):.3f}); load {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    main()
