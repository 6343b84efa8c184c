"""review252: a large grid's shadow adjoint keeps its packed corner array (``rcq.march.adjoint.SHADOW_PACKED_BUDGET``).

Reverse-mode gradients of sigma_t.data (``common.gradient_timers``: ``mi.render(scene, params)`` and ``dr.backward``
of the MSE to black) against a forward render, on ``grad_albedo_cost.py``'s blob under a sun (constant albedo 0.6)
at ``--n`` voxels a side, the switch None (the code before: past ``PACKED_BUDGET`` the shadow shares go by eight
scalar scatter-adds a segment) and as shipped (or ``--budget`` bytes), alternated round by round in one process
(medians of ``--repeats`` after a warm-up of each). Prints the largest difference between the two gradients and the
packed array's size (8 floats a padded voxel, one copy per thread) and the process's peak RSS.

    PYTHONPATH=<checkout> python benchmarks/review252_grad.py [--n 128] [--res 64] [--repeats 3] [--budget BYTES]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

from common import add_variant


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=int, default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    import warnings

    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    from common import gradient_timers
    from grad_albedo_cost import scene as make_scene

    import rcq  # noqa: F401 (registers raycast)
    from rcq.march import adjoint

    warnings.simplefilter("ignore")
    shipped = adjoint.SHADOW_PACKED_BUDGET if args.budget is None else args.budget
    forward, gradient = gradient_timers(make_scene(args.n, args.res, constant=True),
                                        ["object.interior_medium.sigma_t.data"])

    def grad(budget, arrays=False):
        adjoint.SHADOW_PACKED_BUDGET = budget
        try:
            return gradient(arrays=arrays)
        finally:
            adjoint.SHADOW_PACKED_BUDGET = shipped

    g0, g1 = grad(None, True), grad(shipped, True)
    forward()
    mb = 32 * (args.n + 2) ** 3 * adjoint.expand_copies() / 1e6
    print(f"n {args.n}: packed array {mb:.0f} MB ({adjoint.expand_copies()} copies), budget {shipped}; "
          f"max |g_after - g_before| {float(np.max(np.abs(g0[0] - g1[0]))):.3g} (max |g| "
          f"{float(np.max(np.abs(g0[0]))):.3g})", flush=True)
    fns = {"forward": forward, "before": lambda: grad(None), "after": lambda: grad(shipped)}
    times = {k: [] for k in fns}
    for _ in range(args.repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    m = {k: statistics.median(v) for k, v in times.items()}
    print(f"n {args.n}: forward {1e3 * m['forward']:.0f} ms; gradient/forward before {m['before'] / m['forward']:.2f}, "
          f"after {m['after'] / m['forward']:.2f}; after/before {m['after'] / m['before']:.3f}; the process's peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
