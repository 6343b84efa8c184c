"""Set-up costs outside the march (session 13): the pre-integration table of a thin window, and a sweep's
contact sheet. Each is timed against the way it was done before, alternated in one process.

1. ``order="preintegrated"`` on the iso scene's window (lo 49.5, hi 50.5 over the torus's values, the
   table at its auto resolution): the table build leaving out the sub-segments that cannot reach the TF's
   opacity, against the loop taking all M = 64 of every entry (``_substeps_to_take`` patched to the whole
   range). The two tables are compared bit for bit.
2. The contact sheet of a sweep of 16 values x 8 combinations (6 x 6 images): one picture of the cells
   against the figure of one matplotlib axes (and colour bar) per cell, the ``contact_sheet`` of an older
   checkout given with ``--old`` (e.g. ``git worktree add --detach /tmp/old 38ee77b``).

    cd benchmarks && python setup_costs.py [--old /tmp/old] [--rounds 3] [--json results-setup-costs.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys
import time

from common import add_variant, git_rev, machine, save_json


def _old_plots(checkout: str):
    """The ``rcq.analysis.plots`` module of another checkout, loaded beside today's rcq."""
    path = os.path.join(checkout, "rcq", "analysis", "plots.py")
    spec = importlib.util.spec_from_file_location("old_plots", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--old", default=None, help="an older checkout whose contact_sheet is timed beside today's")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_file
    from rcq.volume import preintegrate as P

    result = {"date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(), "commit": git_rev(),
              "args": vars(args), "load_before": os.getloadavg()}

    # 1. the iso scene's table
    scene = load_scene(scene_file("iso.xml"), res="8", order="preintegrated")
    mi.render(scene)
    renderer = scene.integrator().renderer
    grid, opts = renderer._grid, renderer.options
    lo, hi = float(grid.data.min()), float(grid.data.max())
    n = P.auto_resolution(opts.tf, lo, hi)
    every = lambda tf, a, b, m: (mi.UInt32(0), m)  # noqa: E731
    skipping = P._substeps_to_take

    def build(which):
        P._substeps_to_take = every if which == "every" else skipping
        try:
            t0 = time.perf_counter()
            t = P.build_table(opts.tf, lo, hi, n, 1.0)
            dr.eval(t)
            dr.sync_thread()
            return time.perf_counter() - t0, np.array(t)
        finally:
            P._substeps_to_take = skipping

    build("every"), build("skip")  # compile both
    times = {"every": [], "skip": []}
    equal = True
    for _ in range(args.rounds):
        te, a = build("every")
        ts, b = build("skip")
        times["every"].append(te)
        times["skip"].append(ts)
        equal &= bool(np.array_equal(a.view(np.uint32), b.view(np.uint32)))
    result["table"] = {"resolution": n, "range": [lo, hi], "every_s": times["every"], "skip_s": times["skip"],
                       "median_every_s": statistics.median(times["every"]),
                       "median_skip_s": statistics.median(times["skip"]),
                       "speedup": statistics.median(e / s for e, s in zip(times["every"], times["skip"], strict=True)),
                       "equal_bits": equal}
    print(f"pre-integration table {n}^2 (iso window): every sub-segment {result['table']['median_every_s']:.3f} s, "
          f"skipping {result['table']['median_skip_s']:.3f} s (x{result['table']['speedup']:.1f}), "
          f"same bits: {equal}")

    # 2. the contact sheet
    fs = [str(0.5 + 0.5 * i) for i in range(16)]
    rows = [f"o{i}" for i in range(8)]
    sweep = SweepResult([("f", fs), ("order", rows)])
    rng = np.random.default_rng(1)
    images = {}
    for f in fs:
        for o in rows:
            sweep.records.append({"config": {"f": f, "order": o}, "seconds": 0.01})
            images[(f, o)] = rng.uniform(0, 1, (6, 6, 3)).astype(np.float32)
    sheets = {"today": plots}
    if args.old:
        sheets["old"] = _old_plots(args.old)
    out = os.path.join(os.environ.get("TMPDIR", "/tmp"), "rcq_setup_costs_sheet.png")
    sheet_times = {k: [] for k in sheets}
    for _ in range(args.rounds):
        for k, mod in sheets.items():
            t0 = time.perf_counter()
            mod.contact_sheet(sweep, images, out)
            sheet_times[k].append(time.perf_counter() - t0)
    result["contact_sheet"] = {k: {"s": v, "median_s": statistics.median(v)} for k, v in sheet_times.items()}
    line = ", ".join(f"{k} {statistics.median(v):.2f} s" for k, v in sheet_times.items())
    print(f"contact sheet 16 x 8 cells: {line}")
    result["load_after"] = os.getloadavg()
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
