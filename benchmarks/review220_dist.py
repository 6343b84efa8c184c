"""Sum review220_kernels.py's per-worker rows of one ``pytest -n`` run: each worker's tests, CPU, kernels built,
first start and last end (the schedule's tail: how long one worker ran alone at the end).

    python benchmarks/review220_dist.py /tmp/r220/lg1.tsv   # reads lg1.tsv.gw0, lg1.tsv.gw1, ...
    python benchmarks/review220_dist.py --files before.tsv after.tsv   # per file: CPU, kernels built, launches
"""

from __future__ import annotations

import csv
import glob
import sys


def summary(prefix: str) -> dict:
    out = {}
    for path in sorted(glob.glob(prefix + ".gw*")):
        rows = list(csv.DictReader(open(path, encoding="utf-8"), delimiter="\t"))
        end = max(float(r["start_s"]) + float(r["wall_s"]) for r in rows)
        out[path.rsplit(".", 1)[1]] = {
            "tests": len(rows), "cpu_s": sum(float(r["cpu_s"]) for r in rows),
            "wall_s": sum(float(r["wall_s"]) for r in rows), "built": sum(int(r["built"]) for r in rows),
            "launches": sum(int(r["launches"]) for r in rows), "end_s": end}
    return out


def per_file(path: str) -> dict:
    out = {}
    for r in csv.DictReader(open(path, encoding="utf-8"), delimiter="\t"):
        f = out.setdefault(r["test"].split("::")[0], [0, 0.0, 0, 0])
        f[0] += 1
        f[1] += float(r["cpu_s"])
        f[2] += int(r["built"])
        f[3] += int(r["launches"])
    return out


def compare(before: str, after: str) -> None:
    a, b = per_file(before), per_file(after)
    print("| file | tests | CPU s before | after | after/before | built before | after | launches before | after |")
    print("|---|---|---|---|---|---|---|---|---|")
    tot = [0.0, 0.0, 0, 0, 0, 0]
    for name in sorted(a, key=lambda k: -a[k][1]):
        if name not in b:
            continue
        x, y = a[name], b[name]
        print(f"| {name} | {x[0]} | {x[1]:.1f} | {y[1]:.1f} | {y[1] / x[1]:.2f} | {x[2]} | {y[2]} | {x[3]} | {y[3]} |")
        for i, v in enumerate((x[1], y[1], x[2], y[2], x[3], y[3])):
            tot[i] += v
    print(f"| all | | {tot[0]:.1f} | {tot[1]:.1f} | {tot[1] / tot[0]:.2f} | {tot[2]} | {tot[3]} | {tot[4]} "
          f"| {tot[5]} |")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--files"]:
        compare(sys.argv[2], sys.argv[3])
        sys.exit(0)
    for prefix in sys.argv[1:]:
        s = summary(prefix)
        tot = {k: sum(w[k] for w in s.values()) for k in ("tests", "cpu_s", "wall_s", "built", "launches")}
        ends = sorted(w["end_s"] for w in s.values())
        print(f"{prefix}: {tot['tests']} tests, CPU {tot['cpu_s']:.1f} s, tests' wall {tot['wall_s']:.1f} s, "
              f"{tot['built']} kernels built, {tot['launches']} launches; workers end at "
              + ", ".join(f"{e:.0f}" for e in ends) + " s")
        for w, v in s.items():
            print(f"    {w}: {v['tests']} tests, CPU {v['cpu_s']:.1f} s, built {v['built']}, ends {v['end_s']:.0f} s")
