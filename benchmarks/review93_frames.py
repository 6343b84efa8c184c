"""Forward frames of a medium in a shape that is not its grid's box: the count of pieces and its wait (review93).

The scenes of ``grad_cost_shaped.py`` (a 64^3 absorbing grid turned inside a ``sphere``, a turned and stretched
12-triangle ``cube`` mesh, a torus mesh whose rays through the sides of its hole have two pieces, and the
``box``: a ``cube`` on the grid's own box, the box test), ``--res`` squared, 1 spp, a still camera, each frame
``mi.render(scene, seed=i)`` evaluated and waited for (``dr.sync_thread``), the seed new each frame.

* ``--kernels``: Dr.Jit's kernel history of a frame, after two frames of warm-up, medians per kernel over
  ``--repeats`` frames: the kernels of 4096 lanes or more (the same sequence every frame), those of 0.05 ms or
  more listed, their total and the frame's wall-clock time.
* otherwise: frame times, ``--frames`` frames a round (median), ``--rounds`` rounds; where the renderer has
  ``VolumeRenderer.guess_pieces`` (review93) each round times it on and off (the code before: the count walked
  and read back every frame), alternated, each first in turn. Run the base commit's tree with the same
  arguments to compare processes.

    PYTHONPATH=<tree> python benchmarks/review93_frames.py [--kernels] [--cases sphere cube torus box]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, save_rows
from grad_cost_shaped import SHAPES, scene_dict


def _frame(scene, seed: int) -> None:
    import drjit as dr
    import mitsuba as mi

    with dr.suspend_grad():
        dr.eval(mi.render(scene, seed=seed))
    dr.sync_thread()


def kernels(scene, repeats: int, start: int = 0) -> tuple:
    """``(wall ms, kernels, ms in them, [(ms, kind, size, ops), ...] of those of 0.05 ms or more)``: the kernels
    of 4096 lanes or more, medians over ``repeats`` frames."""
    import drjit as dr

    hist, wall = [], []
    for i in range(repeats):
        dr.kernel_history_clear()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        t0 = time.perf_counter()
        _frame(scene, start + i)
        wall.append(time.perf_counter() - t0)
        h = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        # the kernels of the frame's width or more (the walks, the march, the film's reduction; not the one-value
        # memsets, whose number varies from frame to frame and would misalign the medians)
        hist.append([(float(k.get("execution_time", 0.0)), str(k["type"]).split(".")[-1], int(k.get("size", 0)),
                      int(k.get("operation_count", 0))) for k in h if int(k.get("size", 0)) >= 4096])
    n = min(len(r) for r in hist)
    med = [(statistics.median(r[i][0] for r in hist), *hist[0][i][1:]) for i in range(n)]
    return (statistics.median(wall) * 1e3, statistics.median(len(r) for r in hist),
            statistics.median(sum(k[0] for k in r) for r in hist), [k for k in med if k[0] >= 0.05])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--cases", nargs="+", default=["sphere", "cube", "torus", "box"], choices=SHAPES)
    ap.add_argument("--kernels", action="store_true", help="print the kernel history of a frame")
    ap.add_argument("--repeats", type=int, default=7, help="--kernels: frames whose history is taken")
    ap.add_argument("--frames", type=int, default=7, help="frames a round (their median)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default="results-review93-frames.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    scenes = {c: mi.load_dict(scene_dict(c, args.res)) for c in args.cases}
    has = hasattr(scenes[args.cases[0]].integrator().renderer, "guess_pieces")
    modes = ["guessed", "counted"] if has else ["base"]

    def set_mode(scene, mode):
        if has:
            scene.integrator().renderer.guess_pieces = mode == "guessed"

    for scene in scenes.values():  # warm-up: trace and compile every mode
        for mode in modes:
            set_mode(scene, mode)
            _frame(scene, 0)
            _frame(scene, 1)
    seed = 2
    if args.kernels:
        for c, scene in scenes.items():
            for mode in modes:
                set_mode(scene, mode)
                wall, n, total, big = kernels(scene, args.repeats, seed)
                seed += args.repeats
                print(f"  {c} {mode}: wall {wall:.1f} ms, {n} kernels, {total:.1f} ms in kernels; "
                      + "; ".join(f"{ms:.2f} ms ({kind} {size}, {ops} ops)" for ms, kind, size, ops in big), flush=True)
        return 0
    rows = {f"{c} {m}": [] for c in scenes for m in modes}
    for r in range(args.rounds):
        for c, scene in scenes.items():
            order = modes[r % len(modes):] + modes[:r % len(modes)]
            for mode in order:
                set_mode(scene, mode)
                times = []
                for _ in range(args.frames):
                    t0 = time.perf_counter()
                    _frame(scene, seed)
                    times.append(time.perf_counter() - t0)
                    seed += 1
                rows[f"{c} {mode}"].append(statistics.median(times))
        print(f"round {r}: " + ", ".join(f"{k} {v[-1] * 1e3:.1f}" for k, v in rows.items()), flush=True)
    for k, v in rows.items():
        print(f"{k:16s} " + " ".join(f"{t * 1e3:6.1f}" for t in v) + f"   median {statistics.median(v) * 1e3:.1f} ms")
    save_rows(args.json, args, [{"case": k, "round_medians_s": v} for k, v in rows.items()])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
