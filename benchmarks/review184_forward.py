"""review184: the preview render (``mi.render(scene)`` under ``dr.suspend_grad``) after a grid's gradients, the code
before (every render with the scene's gradients enabled kept its state and marked the bricks) against now (a render
that cannot be differentiated traces the plain forward kernel), alternated in one process.

The case: grad_cost_scan.py's "mni post none: grid data" (the MNI scan, post-classified by its linear TF, unshaded,
1 spp). Three gradients first (the compacted flush from the second on), then ``--repeats`` rounds of ``new``,
``old``, ``new2``, ``old2`` forward renders (``benchmarks/common.py``'s ``forward()``), the code before restored by
making ``plugins/raycast.py``'s ``_differentiable`` answer True; the march kernel's op count for each. Prints the
medians (ms) and their ratios to ``old``. ``--gradient``: the gradient each mode's preview is followed by, timed
instead (each mode's step a preview and a gradient).

    python benchmarks/review184_forward.py [--res 256] [--repeats 15] [--gradient] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_variant(ap)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--gradient", action="store_true",
                    help="time the gradient that follows each mode's preview instead of the preview")
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    raycast = __import__("rcq.plugins.raycast", fromlist=["_differentiable"])
    real = raycast._differentiable
    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading="none")
    key = fit.find_key(mi.traverse(scene), "sigma_t.data")
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory), dr.suspend_grad():  # no gradient enabled yet
        dr.eval(mi.render(scene, seed=1))
    plain = max(k["operation_count"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT)
    forward, gradient = gradient_timers(scene, [key])
    for _ in range(3):
        gradient()
    modes = {"new": real, "old": lambda op: True, "new2": real, "old2": lambda op: True}
    ops = {}
    for name, fn in modes.items():  # warm-up: each traced and compiled; its march kernel's op count
        raycast._differentiable = fn
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            forward()
        ops[name] = max(k["operation_count"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT)
    times = {n: [] for n in modes}
    for _ in range(args.repeats):
        for name, fn in modes.items():
            raycast._differentiable = fn
            if args.gradient:
                forward()
                t0 = time.perf_counter()
                gradient()
            else:
                t0 = time.perf_counter()
                forward()
            times[name].append(time.perf_counter() - t0)
    raycast._differentiable = real
    med = {n: statistics.median(v) * 1e3 for n, v in times.items()}
    for n in modes:
        print(f"{n:5s} {med[n]:7.2f} ms  over old {med[n] / med['old']:.3f}  march kernel {ops[n]} ops")
    print(f"the render before any gradient was enabled: march kernel {plain} ops")
    pairs = [a / b for a, b in zip(times["new"], times["old"], strict=True)]
    both = statistics.median(times["new"] + times["new2"]) / statistics.median(times["old"] + times["old2"])
    print(f"paired new/old median {statistics.median(pairs):.3f}; new and new2 over old and old2 {both:.3f}; "
          f"A/A old2/old {med['old2'] / med['old']:.3f}, new2/new {med['new2'] / med['new']:.3f}")


if __name__ == "__main__":
    main()
