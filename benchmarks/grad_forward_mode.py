"""Forward-mode gradients (``dr.forward_to`` through ``mi.render``): the symbolic loop against the evaluated one.

``render_forward`` runs the march as a symbolic loop (one kernel, as the primal render:
``RaycastIntegrator.forward_loop_mode = None``); before, an evaluated loop (a kernel per step, its
memory growing with the steps: ``"evaluated"``). For each case (the MNI scan's TF colours and
opacities, its grid data, the bundled ``absorb`` scene's grid), in one process, alternated
``--repeats`` times after a warm-up of each: the forward render, the reverse-mode gradient
(``benchmarks/common.gradient_timers``), and forward mode both ways (the tangent: 1 on every
differentiated entry, set before ``mi.render``, then ``dr.forward_to(image)``); medians, and the two
forward-mode images' largest difference (they are one derivative: it must be float32 rounding).

    python benchmarks/grad_forward_mode.py [--res 128] [--repeats 3] [--json results-grad-forward-mode.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def forward_mode(scene, keys, mode, seed: int = 1):
    """``run() -> tangent image (NumPy)``: forward mode with the march's loop in ``mode``, the gradients of
    ``keys`` enabled (a scene of its own: :func:`gradient_timers` enables them on its own traversal)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    integrator = scene.integrator()
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()

    def run():
        type(integrator).forward_loop_mode = mode
        for k in keys:
            dr.set_grad(params[k], 1.0)
        img = mi.render(scene, params, seed=seed)
        dr.forward_to(img)
        out = np.array(dr.grad(img))
        for k in keys:
            dr.set_grad(params[k], 0.0)
        return out

    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default="results-grad-forward-mode.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from grad_cost_scan import cases

    rows = []
    for name, make, keys_of in cases(args.res):
        if "phong" in name:
            continue
        scene, scene_fm = make(), make()
        keys = keys_of(scene)
        forward, gradient = gradient_timers(scene, keys)
        keys_fm = keys_of(scene_fm)
        sym, ev = forward_mode(scene_fm, keys_fm, None), forward_mode(scene_fm, keys_fm, "evaluated")
        a, b = sym(), ev()  # warm-up: trace and compile
        gradient()
        forward()
        times = {"forward": [], "reverse": [], "forward mode, symbolic": [], "forward mode, evaluated": []}
        for _ in range(args.repeats):
            for label, fn in (("forward", forward), ("reverse", gradient), ("forward mode, symbolic", sym),
                              ("forward mode, evaluated", ev)):
                t0 = time.perf_counter()
                fn()
                times[label].append(time.perf_counter() - t0)
        med = {k: statistics.median(v) for k, v in times.items()}
        scale = float(np.abs(b).max())
        row = {"case": name, **{k + " s": v for k, v in med.items()},
               "symbolic / forward": med["forward mode, symbolic"] / med["forward"],
               "evaluated / symbolic": med["forward mode, evaluated"] / med["forward mode, symbolic"],
               "symbolic / reverse": med["forward mode, symbolic"] / med["reverse"],
               "max |evaluated|": scale,
               "max |symbolic - evaluated| / max |evaluated|": float(np.abs(a - b).max()) / max(scale, 1e-30)}
        rows.append(row)
        print(f"{name}: forward {med['forward']:.3f} s, reverse {med['reverse']:.3f} s, forward mode "
              f"symbolic {med['forward mode, symbolic']:.3f} s, evaluated {med['forward mode, evaluated']:.3f} s "
              f"({row['evaluated / symbolic']:.1f}x); images differ by "
              f"{row['max |symbolic - evaluated| / max |evaluated|']:.2e} of their largest entry ({scale:.3g})",
              flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
