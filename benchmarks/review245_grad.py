"""review245: the shadow walks' adjoint by packed corner sums (``rcq.march.adjoint.SHADOW_SHARES``).

Reverse-mode gradients (``common.gradient_timers``: ``mi.render(scene, params)`` and ``dr.backward`` of the MSE to
black) against a forward render (``mi.render`` under ``dr.suspend_grad``), the switch off (the code before: each
shadow segment's depth back-propagated by Dr.Jit's AD, 8 scatter-adds a lookup) and on (the corner shares written
as one packet into a cell-major array, summed once after the replay), alternated round by round in one process
(medians of ``--repeats`` after a warm-up). review241_grad.py's cases: ``grad_albedo_cost.py``'s blob under a sun
with its constant albedo (albedo + sigma_t.data), its albedo gridvolume (albedo.data + sigma_t.data), sigma_t.data
alone, and sigma_t.data alone under a constant environment (``env_samples`` 1, no sun). Prints the largest
difference between the two switches' gradients. ``--split``: also the kernel history (each kernel's ms and
operations) of one forward and one gradient with the switch off and on, and of the gradient with the shadow walks'
adjoint detached (``_segment_tau``'s weight dropped), as review241_split.py prints it.

    PYTHONPATH=<checkout> python benchmarks/review245_grad.py [--res 64] [--n 24] [--repeats 5] [--cases a,b] [--split]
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
    ap.add_argument("--split", action="store_true")
    add_variant(ap)
    args = ap.parse_args(argv)
    import warnings

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    from common import gradient_timers
    from grad_albedo_cost import scene as make_scene

    import rcq  # noqa: F401 (registers raycast)
    from rcq.march import adjoint, scatter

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

    def history(label, fn):
        fn()
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            fn()
            ks = dr.kernel_history((dr.KernelType.JIT,))
        big = [k for k in ks if k.get("execution_time", 0.0) > 1.0]
        total = sum(k.get("execution_time", 0.0) for k in ks)
        print(f"  {label}: {len(ks)} kernels, {total:.0f} ms; those over 1 ms: "
              + ", ".join(f"{k['execution_time']:.0f} ms ({k.get('operation_count', 0)} ops)" for k in big),
              flush=True)

    builders = {"const": (lambda: make_scene(args.n, args.res, constant=True), [med + "albedo.value.value", sigma]),
                "grid": (lambda: make_scene(args.n, args.res, constant=False), [med + "albedo.data", sigma]),
                "sigma": (lambda: make_scene(args.n, args.res, constant=True), [sigma]),
                "env": (env_scene, [sigma])}
    for name in args.cases.split(","):
        build, keys = builders[name]
        forward, gradient = gradient_timers(build(), keys)

        def grad(on, gradient=gradient, arrays=False):
            adjoint.SHADOW_SHARES = on
            try:
                return gradient(arrays=arrays)
            finally:
                adjoint.SHADOW_SHARES = True

        g0, g1 = grad(False, arrays=True), grad(True, arrays=True)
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
        if args.split:
            history("forward", forward)
            for on in (False, True, False, True):
                history(f"gradient, SHADOW_SHARES={on}", lambda on=on, grad=grad: grad(on))
            real = scatter._segment_tau

            def no_adjoint(lookup, a, b, s, e, sigma_scale, weight=None, tangent=None, real=real):
                return real(lookup, a, b, s, e, sigma_scale, None, tangent)

            scatter._segment_tau = no_adjoint
            try:
                history("gradient, the shadow walks' adjoint detached", lambda grad=grad: grad(True))
            finally:
                scatter._segment_tau = real
            history("forward", forward)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
