"""review106: the wall time of rcq's commands against their render time, two trees alternated.

Each round runs every case once from each tree (``--tree NAME=PATH``, two or more, the first the
baseline; their order rotated round by round), each in a fresh Python (``PYTHONPATH=<tree>``, cwd a scratch
folder), and records the wall time and, for ``render``, the time rcq prints for the render itself. The
outputs of the last round are compared with the baseline's, byte for byte (EXR) and pixel for pixel (PNG;
the sweep's contact sheet prints each render's time, so it is left out).

    python review106_cli.py --tree base=/tmp/base --tree new=/work/wt/review106 --rounds 5 [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

from common import add_variant

CASES = {
    "import rcq": ["-c", "import rcq"],
    "rcq --help": ["-m", "rcq", "--help"],
    "render demo": ["-m", "rcq", "render", "demo", "-o", "{out}/demo.exr"],
    "render demo 64²": ["-m", "rcq", "render", "demo", "-o", "{out}/small.exr", "-D", "res=64"],
    "sweep iso 128², 8 combinations": ["-m", "rcq", "sweep", "iso", "-D", "res=128", "--param",
                                       "samples_per_voxel=0.5,1,2,4", "--param", "order=pre,post", "-o",
                                       "{out}/sw", "-q", "--fresh"],
}


def run_case(tree, args, out, variant):
    env = dict(os.environ, PYTHONPATH=tree, RCQ_VARIANT=variant)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as a user runs it: the trees' modules from their .pyc
    argv = [a.format(out=out) for a in args]
    if argv[:2] == ["-m", "rcq"] and argv[2] != "--help":
        argv += ["--variant", variant]
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, *argv], capture_output=True, text=True, env=env, cwd=out)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: {argv}: {proc.stderr}")
    m = re.search(r" in ([0-9.]+) s ->", proc.stdout)
    return wall, float(m.group(1)) if m else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tree", action="append", required=True, help="NAME=PATH (the first: the baseline)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default="results-review106-cli.json")
    add_variant(ap)
    a = ap.parse_args()
    trees = dict(t.split("=", 1) for t in a.tree)
    names = list(trees)
    outs = {k: tempfile.mkdtemp(prefix=f"r106-{k}-") for k in trees}
    res = {c: {k: [] for k in trees} for c in CASES}
    for k in trees:  # a round not counted: each tree's .pyc written, Dr.Jit's kernel cache filled
        for args in CASES.values():
            run_case(trees[k], args, outs[k], a.variant)
    for r in range(a.rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for case, args in CASES.items():
            for k in order:
                res[case][k].append(run_case(trees[k], args, outs[k], a.variant))
        print(f"round {r + 1}/{a.rounds} done", file=sys.stderr)
    rows = []
    base = names[0]
    for case in CASES:
        walls = {k: [w for w, _ in res[case][k]] for k in names}
        renders = {k: [x for _, x in res[case][k] if x is not None] for k in names}
        row = {"case": case}
        line = f"{case:34s}"
        for k in names:
            ratios = [y / x for x, y in zip(walls[base], walls[k], strict=True)]
            row[k] = {"wall_s": statistics.median(walls[k]), "ratio_median": statistics.median(ratios),
                      "ratio_range": [min(ratios), max(ratios)],
                      "render_s": statistics.median(renders[k]) if renders[k] else None}
            line += f"  {k} {row[k]['wall_s']:.3f} s"
            if k != base:
                line += f" (x{row[k]['ratio_median']:.3f}, {min(ratios):.3f}-{max(ratios):.3f})"
            if renders[k]:
                line += f" [render {row[k]['render_s']:.3f}]"
        rows.append(row)
        print(line)
    import numpy as np

    sys.path.insert(0, trees[names[-1]])
    from PIL import Image

    from rcq.io.images import read_exr

    same = {}
    for k in names[1:]:
        for name in ("demo.exr", "small.exr"):
            pb, pn = (os.path.join(outs[t], name) for t in (base, k))
            same[f"{k} {name} bytes"] = open(pb, "rb").read() == open(pn, "rb").read()
            same[f"{k} {name} pixels"] = bool(np.array_equal(read_exr(pb), read_exr(pn)))
        pngs = ["demo.png", "small.png"] + [os.path.join("sw", f) for f in sorted(os.listdir(
            os.path.join(outs[k], "sw"))) if f.endswith(".png") and f != "contact_sheet.png"]
        same[f"{k} {len(pngs)} PNGs pixels"] = all(
            np.array_equal(*(np.asarray(Image.open(os.path.join(outs[t], n))) for t in (base, k))) for n in pngs)
    print("equal:", json.dumps(same))
    with open(a.json, "w") as fh:
        json.dump({"rows": rows, "equal": same, "raw": res, "variant": a.variant,
                   "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, fh, indent=1)


if __name__ == "__main__":
    main()
