"""review162's cost: ``rcq.io.scene.check_typed_files`` (run in every ``load_scene_with``) against the load itself,
the load with and without it alternated in one process, and ``RaycastOptions.key()`` with a ``volume_tf`` naming a
``.json`` file (now read for its TF) against one giving the TF inline.

    cd benchmarks && python file_rule.py [--variant llvm_ad_rgb] [--rounds 4]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from common import add_variant, git_rev, machine


def median(xs):
    xs = sorted(xs)
    return xs[len(xs) // 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    add_variant(ap)
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args()
    import mitsuba as mi

    mi.set_variant(args.variant)
    import rcq.scenes
    from rcq.io import scene as S
    from rcq.options import RaycastOptions

    print(machine(), git_rev())
    path, defs = rcq.scenes.path("demo.xml"), {"res": "64"}
    check = S.check_typed_files

    def loads(n=15):
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            S.load_scene_with(path, defs)
            out.append(time.perf_counter() - t0)
        return median(out)

    loads(3)
    on, off = [], []
    for _ in range(args.rounds):
        S.check_typed_files = check
        on.append(loads())
        S.check_typed_files = lambda p, d: None
        off.append(loads())
    S.check_typed_files = check
    alone = []
    for _ in range(200):
        t0 = time.perf_counter()
        check(path, defs)
        alone.append(time.perf_counter() - t0)
    print("load_scene_with(demo, res=64), median of 15, per round: with the check",
          ", ".join(f"{x * 1e3:.1f}" for x in on), "ms; without", ", ".join(f"{x * 1e3:.1f}" for x in off), "ms")
    print(f"check_typed_files alone: median {median(alone) * 1e3:.3f} ms of 200")
    with tempfile.TemporaryDirectory() as d:
        os.chdir(d)
        with open("window.json", "w") as fh:
            fh.write('{"type": "window", "lo": 0.3, "hi": 0.6}')
        pts = "0 0 0 0 0; 1 1 1 1 1"
        cases = {"file": RaycastOptions(tf="linear", tf_points=pts, volume_tf='{"box": "window.json"}'),
                 "inline": RaycastOptions(tf="linear", tf_points=pts,
                                          volume_tf='{"box": {"tf": "window", "tf_lo": 0.3, "tf_hi": 0.6}}')}
        for name, o in cases.items():
            t = []
            for _ in range(300):
                t0 = time.perf_counter()
                o.key()
                t.append(time.perf_counter() - t0)
            print(f"key() with volume_tf {name}: median {median(t) * 1e3:.3f} ms of 300")
        os.chdir(os.path.dirname(os.path.abspath(__file__)))


if __name__ == "__main__":
    main()
