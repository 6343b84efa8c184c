"""review110: what `rcq compare` and `rcq render` pay besides their renders, two trees alternated.

Each round runs every case once from each tree (``--tree NAME=PATH``, the first the baseline; their order
rotated round by round), each in a fresh Python (``PYTHONPATH=<tree>``, cwd a scratch folder,
``PYTHONDONTWRITEBYTECODE`` taken out of the children's environment as a user runs them: modules from their
.pyc). Cases: the CLI commands (wall time), and a child that times the pieces review106 named in one process
(the offsets check, the null-collision estimate, the TF warnings, the agreement test's first call with its
imports, the exact reference) and saves their arrays. The last round's arrays and the compare reports are
compared with the baseline's: bit for bit (the arrays, the offsets' and agreement's numbers) and line for line
(rcq compare's report with its times taken out).

    python review110_ab.py --tree base=/tmp/base --tree new=/work/wt/review110 --rounds 4 [--variant llvm_ad_rgb]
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

CLI = {
    "compare absorb --quick": ["-m", "rcq", "compare", "absorb", "--quick", "-o", "{out}/cmp"],
    "render demo 64²": ["-m", "rcq", "render", "demo", "-o", "{out}/small.exr", "-D", "res=64"],
    "render demo": ["-m", "rcq", "render", "demo", "-o", "{out}/demo.exr"],
}

PIECES = r"""
import json, sys, time
t_start = time.perf_counter()
import numpy as np
import mitsuba as mi
from rcq.backend import set_variant
set_variant(sys.argv[2])
import rcq.renderer
from rcq.scenes import path
from rcq.volume.grid import find_grid
out, times = {}, {}
sc = mi.load_file(path("absorb"), res=48)
g = find_grid(sc)
from rcq.analysis.offsets import offset_optical_depth, pixel_rays
o, d, _ = pixel_rays(sc)
t = time.perf_counter(); out["dtau"] = offset_optical_depth(sc, g, o, d)
times["offsets check"] = time.perf_counter() - t
from rcq.analysis.collisions import expected_null_collisions
t = time.perf_counter(); out["nnull"] = expected_null_collisions(sc, [g])
times["null collisions"] = time.perf_counter() - t
from rcq.march.exact import optical_depth_exact
sh = np.broadcast_shapes(o.shape, d.shape)
oo, dd = np.repeat(np.broadcast_to(o, sh), 4, 0), np.repeat(np.broadcast_to(d, sh), 4, 0)
t = time.perf_counter(); out["exact"] = optical_depth_exact(g, oo, dd)
times["exact reference"] = time.perf_counter() - t
rng = np.random.default_rng(0)
a, b = rng.normal(0.5, 0.1, (6, 48, 48)), rng.normal(0.5, 0.1, (16, 48, 48))
t = time.perf_counter()
from rcq.analysis.stats import agreement
res, timg = agreement(a, b, floor=1e-4)
times["agreement, first call with its imports"] = time.perf_counter() - t
out["agreement"] = np.array([res.p_pixel, res.p_sumsq, res.p_mean, res.p_region, res.max_abs_t])
out["t_image"] = timg
demo = mi.load_file(path("demo"))
from rcq.scan.check import scene_warnings
t = time.perf_counter(); w = scene_warnings(demo); times["TF warnings demo 128^3"] = time.perf_counter() - t
np.savez(sys.argv[1], **out)
print(json.dumps({"times": times, "warnings": w}))
"""


def _env(tree, variant):
    env = dict(os.environ, PYTHONPATH=tree, RCQ_VARIANT=variant)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as a user runs it: the trees' modules from their .pyc
    return env


def run_cli(tree, args, out, variant):
    argv = [a.format(out=out) for a in args] + ["--variant", variant]
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, *argv], capture_output=True, text=True, env=_env(tree, variant), cwd=out)
    wall = time.perf_counter() - t
    if proc.returncode not in (0, 1) or (proc.returncode and "compare" not in argv):
        raise SystemExit(f"{tree}: {argv}: {proc.stderr}")
    return wall, proc.stdout


def run_pieces(tree, out, variant):
    npz = os.path.join(out, "pieces.npz")
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", PIECES, npz, variant], capture_output=True, text=True,
                          env=_env(tree, variant), cwd=out)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: pieces: {proc.stderr}")
    return wall, json.loads(proc.stdout.strip().splitlines()[-1])


def _report(text):
    """rcq compare's report without its times: the lines that say seconds left out, and the speed rows' two time
    columns (first render, warm render: the fields after the method and its setting)."""
    out = []
    for ln in text.splitlines():
        if re.search(r"[0-9] ?s\b|time|extrapolated|measured", ln):
            continue
        f = ln.split()
        if len(f) > 4 and f[0] in ("raycast", "volpath") and re.fullmatch(r"(f|spp)=\S+", f[1]):
            ln = " ".join(f[:2] + f[4:])
        out.append(ln)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tree", action="append", required=True, help="NAME=PATH (the first: the baseline)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--json", default="results-review110-ab.json")
    add_variant(ap)
    a = ap.parse_args()
    trees = dict(t.split("=", 1) for t in a.tree)
    names = list(trees)
    outs = {k: tempfile.mkdtemp(prefix=f"r110-{k}-") for k in trees}
    cases = [*CLI, "pieces (one process)"]
    res = {c: {k: [] for k in trees} for c in cases}
    pieces = {k: [] for k in trees}
    stdout = {}
    for k in trees:  # a round not counted: each tree's .pyc written, Dr.Jit's kernel cache filled
        for args in CLI.values():
            run_cli(trees[k], args, outs[k], a.variant)
        run_pieces(trees[k], outs[k], a.variant)
    for r in range(a.rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for case in cases:
            for k in order:
                if case in CLI:
                    wall, text = run_cli(trees[k], CLI[case], outs[k], a.variant)
                    stdout[(case, k)] = text
                else:
                    wall, got = run_pieces(trees[k], outs[k], a.variant)
                    pieces[k].append(got)
                res[case][k].append(wall)
        print(f"round {r + 1}/{a.rounds} done {time.strftime('%H:%M:%S')}", file=sys.stderr)
    base = names[0]
    rows = []
    for case in cases:
        row = {"case": case}
        line = f"{case:28s}"
        for k in names:
            ratios = [y / x for x, y in zip(res[case][base], res[case][k], strict=True)]
            row[k] = {"wall_s": statistics.median(res[case][k]), "ratio_median": statistics.median(ratios),
                      "ratio_range": [min(ratios), max(ratios)]}
            line += f"  {k} {row[k]['wall_s']:.3f} s"
            if k != base:
                line += f" (x{row[k]['ratio_median']:.3f}, {min(ratios):.3f}-{max(ratios):.3f})"
        rows.append(row)
        print(line)
    piece_rows = {}
    for p in pieces[base][0]["times"]:
        vals = {k: [g["times"][p] for g in pieces[k]] for k in names}
        ratios = {k: statistics.median([y / x for x, y in zip(vals[base], vals[k], strict=True)]) for k in names}
        piece_rows[p] = {k: {"median_s": statistics.median(vals[k]), "range_s": [min(vals[k]), max(vals[k])],
                             "ratio_median": ratios[k]} for k in names}
        print(f"  {p:40s} " + "  ".join(f"{k} {piece_rows[p][k]['median_s']:.3f} s (x{ratios[k]:.3f})"
                                         for k in names))
    import numpy as np

    sys.path.insert(0, trees[names[-1]])
    from rcq.io.images import read_exr

    same = {}
    ref = np.load(os.path.join(outs[base], "pieces.npz"))
    for k in names[1:]:
        new = np.load(os.path.join(outs[k], "pieces.npz"))
        for f in ref.files:
            same[f"{k} {f} bits"] = bool(np.array_equal(ref[f], new[f]))
        same[f"{k} TF warnings"] = pieces[k][-1]["warnings"] == pieces[base][-1]["warnings"]
        for name in ("demo.exr", "small.exr"):
            pb, pn = (os.path.join(outs[t], name) for t in (base, k))
            same[f"{k} {name} pixels"] = bool(np.array_equal(read_exr(pb), read_exr(pn)))
        jb, jn = (json.load(open(os.path.join(outs[t], "cmp", "compare.json"))) for t in (base, k))
        for key in ("offsets", "agreement", "volpath_null_collisions", "reference_vs_exact", "medium_pixels"):
            same[f"{k} compare.json {key}"] = jb.get(key) == jn.get(key)
        rows_b, rows_n = ([{f: v for f, v in row.items() if f not in ("seconds", "compile_s")} for row in j["rows"]]
                          for j in (jb, jn))
        same[f"{k} compare.json rows (FLIP, RMSE, ...; times left out)"] = rows_b == rows_n
        rb, rn = (_report(stdout[("compare absorb --quick", t)]) for t in (base, k))
        rb, rn = ([ln.replace(outs[t], "OUT") for ln in r] for t, r in ((base, rb), (k, rn)))
        same[f"{k} compare report lines without times"] = rb == rn
        if rb != rn:
            same[f"{k} report diff"] = [x for x in zip(rb, rn, strict=False) if x[0] != x[1]][:5]
    print("equal:", json.dumps(same))
    with open(a.json, "w") as fh:
        json.dump({"rows": rows, "pieces": piece_rows, "equal": same, "raw": res, "variant": a.variant,
                   "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, fh, indent=1)


if __name__ == "__main__":
    main()
