"""The shaped medium's derivatives with the attached lookup's padded array evaluated when it is made (review98)
or left lazy (the code before: the march's first gather evaluated it during the march's trace, and with it the
shape walk's scheduled count, a kernel of its own), alternated in one process.

The steps of ``review97_derivatives.py`` (``forward``: ``dr.forward_to`` through ``mi.render``; ``backward``:
``primal_rays = False``), ``--res`` squared, 1 spp, on the scenes of ``grad_cost_shaped.py``. Each round times
``--steps`` derivatives (their median) of each case, kind and mode (``now``: ``DataLookup.evaluate_padding`` on;
``lazy``: off), the modes' order turned each round; printed: each mode's median of the round medians and the
median of the rounds' own ratios (now / lazy: the least moved by a shared machine's drift).

    PYTHONPATH=<tree> python benchmarks/review98_padding.py [--cases cube sphere torus] [--res 256] [--rounds 5]
"""

from __future__ import annotations

import argparse
import statistics

from common import add_variant, save_rows
from grad_cost_shaped import SHAPES, scene_dict
from review97_derivatives import _step


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--cases", nargs="+", default=["cube"], choices=SHAPES)
    ap.add_argument("--kinds", nargs="+", default=["forward", "backward"], choices=["forward", "backward"])
    ap.add_argument("--steps", type=int, default=5, help="derivatives a round (their median)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default="results-review98-padding.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import mitsuba as mi

    import rcq
    from rcq.volume.lookup import DataLookup

    rcq.set_variant(args.variant)
    scenes = {c: mi.load_dict(scene_dict(c, args.res)) for c in args.cases}
    modes = ["now", "lazy"]
    for scene in scenes.values():  # warm-up: trace and compile every mode
        for kind in args.kinds:
            for mode in modes:
                DataLookup.evaluate_padding = mode == "now"
                _step(scene, kind, 0)
                _step(scene, kind, 1)
    seed = 2
    rows = {f"{c} {k} {m}": [] for c in scenes for k in args.kinds for m in modes}
    for r in range(args.rounds):
        for c, scene in scenes.items():
            for kind in args.kinds:
                for mode in modes[r % 2:] + modes[:r % 2]:
                    DataLookup.evaluate_padding = mode == "now"
                    times = []
                    for _ in range(args.steps):
                        times.append(_step(scene, kind, seed))
                        seed += 1
                    rows[f"{c} {kind} {mode}"].append(statistics.median(times))
        print(f"round {r}: " + ", ".join(f"{k} {v[-1] * 1e3:.1f}" for k, v in rows.items()), flush=True)
    DataLookup.evaluate_padding = True
    for c in scenes:
        for kind in args.kinds:
            now, lazy = rows[f"{c} {kind} now"], rows[f"{c} {kind} lazy"]
            ratio = statistics.median(a / b for a, b in zip(now, lazy, strict=True))
            print(f"{c:6s} {kind:8s} now {statistics.median(now) * 1e3:6.1f} ms  lazy "
                  f"{statistics.median(lazy) * 1e3:6.1f} ms  now/lazy (median of rounds) {ratio:.3f}")
    save_rows(args.json, args, [{"case": k, "round_medians_s": v} for k, v in rows.items()])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
