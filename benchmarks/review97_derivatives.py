"""A forward-mode derivative and a backward pass that marches its primal again, on a shaped medium (review97).

The scenes of ``grad_cost_shaped.py`` (default the turned, stretched 12-triangle ``cube`` mesh around a turned
64^3 absorbing grid), ``--res`` squared, 1 spp. Each timed step starts with ``mi.render(scene, params, seed=i)``
(the grid's data differentiable; its image evaluated), then:

* ``forward``: a tangent (a fixed random field) set on the data, ``dr.forward_to(image)``, the derivative
  evaluated (raycast's ``render_forward``);
* ``backward``: ``integrator.primal_rays = False`` (Mitsuba's way: the backward pass marches its primal
  again), ``dr.backward`` of the image's weighted sum, the data's gradient evaluated (``render_backward``
  without kept pieces).

``--kernels``: instead, the kernels of one step of each (the render's and the derivative's, 4096 lanes or
more: their times and sizes). Otherwise times the derivative alone (from after the image is evaluated to its
result, waited for): ``--steps`` a round (median), ``--rounds`` rounds; where the renderer has
``VolumeRenderer.guess_pieces`` each round also times it off (the pieces counted first), alternated, each first
in turn. Run the base commit's tree with the
same arguments, alternated with this one, to compare processes.

    PYTHONPATH=<tree> python benchmarks/review97_derivatives.py [--cases cube] [--res 256] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, save_rows
from grad_cost_shaped import SHAPES, data_key, scene_dict


def _step(scene, kind: str, seed: int) -> float:
    """Seconds of the derivative ``kind`` (forward, backward) after an evaluated ``mi.render(scene, params)``."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    key = data_key(scene)
    params = mi.traverse(scene)
    params.keep([key])
    dr.enable_grad(params[key])
    params.update()
    scene.integrator().primal_rays = kind != "backward"
    img = mi.render(scene, params, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    if kind == "forward":
        t = mi.TensorXf(np.random.default_rng(2).uniform(-1, 1, params[key].shape).astype(np.float32))
        dr.eval(t)
        t0 = time.perf_counter()
        dr.set_grad(params[key], t)
        dr.forward_to(img)
        dr.eval(dr.grad(img))
    else:
        w = dr.full(mi.TensorXf, 1.0 / dr.width(img.array), img.shape)
        dr.eval(w)
        t0 = time.perf_counter()
        dr.backward(dr.sum(img * w, axis=None))
        dr.eval(dr.grad(params[key]))
    dr.sync_thread()
    took = time.perf_counter() - t0
    dr.disable_grad(params[key])
    return took


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--cases", nargs="+", default=["cube"], choices=SHAPES)
    ap.add_argument("--kinds", nargs="+", default=["forward", "backward"], choices=["forward", "backward"])
    ap.add_argument("--steps", type=int, default=5, help="derivatives a round (their median)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--kernels", action="store_true",
                    help="instead: each derivative's kernels of 4096 lanes or more (Dr.Jit's history), one step")
    ap.add_argument("--json", default="results-review97-derivatives.json")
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
        for kind in args.kinds:
            for mode in modes:
                set_mode(scene, mode)
                _step(scene, kind, 0)
                _step(scene, kind, 1)
    seed = 2
    if args.kernels:
        import drjit as dr

        for c, scene in scenes.items():
            for kind in args.kinds:
                for mode in modes:
                    set_mode(scene, mode)
                    dr.kernel_history_clear()
                    dr.set_flag(dr.JitFlag.KernelHistory, True)
                    _step(scene, kind, seed)
                    h = dr.kernel_history()
                    dr.set_flag(dr.JitFlag.KernelHistory, False)
                    seed += 1
                    big = [k for k in h if int(k.get("size", 0)) >= 4096]
                    print(f"  {c} {kind} {mode} (with the render before it): " + "; ".join(
                        f"{float(k.get('execution_time', 0.0)):.2f} ms ({int(k['size'])}, "
                        f"{int(k.get('operation_count', 0))} ops)" for k in big), flush=True)
        return 0
    rows = {f"{c} {k} {m}": [] for c in scenes for k in args.kinds for m in modes}
    for r in range(args.rounds):
        for c, scene in scenes.items():
            for kind in args.kinds:
                for mode in modes[r % len(modes):] + modes[:r % len(modes)]:
                    set_mode(scene, mode)
                    times = []
                    for _ in range(args.steps):
                        times.append(_step(scene, kind, seed))
                        seed += 1
                    rows[f"{c} {kind} {mode}"].append(statistics.median(times))
        print(f"round {r}: " + ", ".join(f"{k} {v[-1] * 1e3:.1f}" for k, v in rows.items()), flush=True)
    for k, v in rows.items():
        print(f"{k:24s} " + " ".join(f"{t * 1e3:6.1f}" for t in v) + f"   median {statistics.median(v) * 1e3:.1f} ms")
    save_rows(args.json, args, [{"case": k, "round_medians_s": v} for k, v in rows.items()])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
