"""review241: the single-scattering replay's shadow transmittances shared (``rcq.march.scatter.SHARE_REPLAY_T``).

Reverse-mode gradients (``common.gradient_timers``: ``mi.render(scene, params)`` and ``dr.backward`` of the MSE to
black) against a forward render (``mi.render`` under ``dr.suspend_grad``), the switch off (the code before: the
replay walks each shadow ray three times, T for the colour, T again and its adjoint) and on (twice), alternated
round by round in one process (medians of ``--repeats`` after a warm-up). Cases: ``grad_albedo_cost.py``'s blob
under a sun with its constant albedo (albedo + sigma_t.data), its albedo gridvolume (albedo.data + sigma_t.data),
sigma_t.data alone, and sigma_t.data alone under a constant environment (``env_samples`` 1, no sun). Also checks
that both switches give the same gradients (max abs difference printed).

    PYTHONPATH=<checkout> python benchmarks/review241_grad.py [--res 64] [--n 24] [--repeats 5] [--cases a,b]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cases", default="const,grid,sigma,env")
    add_variant(ap)
    args = ap.parse_args(argv)
    import warnings

    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    from common import gradient_timers
    from grad_albedo_cost import scene as make_scene

    import rcq  # noqa: F401 (registers raycast)
    from rcq.march import scatter

    warnings.simplefilter("ignore")
    med = "object.interior_medium."
    sigma = med + "sigma_t.data"

    def env_scene():
        s = make_scene(args.n, args.res, constant=True)
        d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": 1},
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}}}
        for k in ("object", "sensor"):
            d[k] = s.shapes()[0] if k == "object" else s.sensors()[0]
        return mi.load_dict(d)

    builders = {"const": (lambda: make_scene(args.n, args.res, constant=True), [med + "albedo.value.value", sigma]),
                "grid": (lambda: make_scene(args.n, args.res, constant=False), [med + "albedo.data", sigma]),
                "sigma": (lambda: make_scene(args.n, args.res, constant=True), [sigma]),
                "env": (env_scene, [sigma])}
    for name in args.cases.split(","):
        build, keys = builders[name]
        forward, gradient = gradient_timers(build(), keys)

        def grad(on, gradient=gradient):
            scatter.SHARE_REPLAY_T = on
            try:
                return gradient(arrays=True)
            finally:
                scatter.SHARE_REPLAY_T = True

        g0, g1 = grad(False), grad(True)
        forward()
        diff = max(float(np.max(np.abs(a - b))) for a, b in zip(g0, g1, strict=True))
        scale = max(float(np.max(np.abs(a))) for a in g0)
        fns = {"forward": forward, "before": lambda grad=grad: grad(False), "after": lambda grad=grad: grad(True)}
        times = {k: [] for k in fns}
        for _ in range(args.repeats):
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                times[k].append(time.perf_counter() - t0)
        m = {k: statistics.median(v) for k, v in times.items()}
        print(f"{name} {keys}: forward {1e3 * m['forward']:.0f} ms; gradient/forward before "
              f"{m['before'] / m['forward']:.2f}, after {m['after'] / m['forward']:.2f}; after/before "
              f"{m['after'] / m['before']:.3f}; max |g_after - g_before| {diff:.3g} (max |g| {scale:.3g})",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
