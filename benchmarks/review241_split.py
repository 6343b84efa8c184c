"""review241: the kernel history's split of a single-scattering gradient (``rcq.march.scatter.SHARE_REPLAY_T``).

One forward render and one reverse-mode gradient of ``grad_albedo_cost.py``'s blob under a sun (constant albedo
0.6, sigma_t.data asked), the switch off and on, each after a warm-up, with Dr.Jit's kernel history: each JIT
kernel's execution time (ms) and size (operations) printed in launch order; the gradient's kernels are the
backward's primal (the largest kernel with ``rcq_march`` before the replay) and the replay (the last large one).
Also, to split the replay: the gradient of the albedo alone (the replay's colour walks, no shadow adjoint's
scatter-adds) and of sigma_t.data with ``shadow_adjoint`` off (the camera rays' data adjoint only: the source's
backward a no-op), both with the switch on.

    PYTHONPATH=<checkout> python benchmarks/review241_split.py [--res 64] [--n 24]
"""

from __future__ import annotations

import argparse

from common import add_variant


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--n", type=int, default=24)
    add_variant(ap)
    args = ap.parse_args(argv)
    import warnings

    import drjit as dr
    import mitsuba as mi

    mi.set_variant(args.variant)
    from common import gradient_timers
    from grad_albedo_cost import scene as make_scene

    import rcq  # noqa: F401 (registers raycast)
    from rcq.march import scatter

    warnings.simplefilter("ignore")
    med = "object.interior_medium."

    def history(label, fn):
        fn()
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            fn()
            ks = dr.kernel_history((dr.KernelType.JIT,))
        big = [k for k in ks if k.get("execution_time", 0.0) > 1.0]
        total = sum(k.get("execution_time", 0.0) for k in ks)
        print(f"{label}: {len(ks)} kernels, {total:.0f} ms; those over 1 ms: "
              + ", ".join(f"{k['execution_time']:.0f} ms ({k.get('operation_count', 0)} ops)" for k in big),
              flush=True)

    forward, gradient = gradient_timers(make_scene(args.n, args.res, constant=True), [med + "sigma_t.data"])
    _, g_albedo = gradient_timers(make_scene(args.n, args.res, constant=True), [med + "albedo.value.value"])
    history("forward", forward)
    for on in (False, True, False, True):
        scatter.SHARE_REPLAY_T = on
        history(f"sigma_t.data gradient, SHARE_REPLAY_T={on}", gradient)
    scatter.SHARE_REPLAY_T = True
    history("albedo gradient (no shadow adjoint's scatters)", g_albedo)
    real = scatter._segment_tau

    def no_adjoint(lookup, a, b, s, e, sigma_scale, weight=None, tangent=None):
        return real(lookup, a, b, s, e, sigma_scale, None, tangent)

    scatter._segment_tau = no_adjoint
    try:
        history("sigma_t.data gradient, the shadow walks' adjoint detached", gradient)
    finally:
        scatter._segment_tau = real
    history("forward", forward)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
