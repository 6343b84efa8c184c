"""Which pass the post-classified TF opacity gradient should take, by the TF's number of points (issue 17).

The MNI152 scan at 256^2, post-classified, unshaded, its TF resampled to K points (``fit.resample_tf``);
for each K, in one process: the forward render and the gradient of the TF's colours and opacities
(:func:`common.gradient_timers`) in two passes (a primal march, then the replay), in one pass with zeroed
rows, and in one pass with the mask of written rows (``TFAdjoint.MASKED_FROM`` .. ``MASKED_ROWS``; K <= 64),
alternated ``--repeats`` times after a warm-up of each; medians and ratios to the forward render, and what the
renderer chooses (its defaults). Chooses the thresholds ``MASKED_FROM`` and ``MASKED_ROWS``.

    python benchmarks/grad_rows_by_points.py [--res 256] [--repeats 5] [--ks 7,16,32,48,64,128,256]
        [--json results-rows-by-points.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ks", default="7,16,32,48,64,128,256")
    ap.add_argument("--json", default="results-rows-by-points.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.march.adjoint_tf import TFAdjoint

    defaults = (TFAdjoint.MASKED_FROM, TFAdjoint.MASKED_ROWS)
    rows = []
    for K in (int(k) for k in args.ks.split(",")):
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading="none")
        integ = scene.integrator()
        pts = fit.resample_tf(integ.options.tf.points, K)
        integ.set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in pts))
        R = integ.renderer
        forward, gradient = gradient_timers(scene, fit.tf_keys(scene))
        modes = {"two passes": (False, None), "one pass, zeroed rows": (True, (10**6, 10**6)),
                 "renderer's choice": (True, defaults)}
        if K <= defaults[1]:
            modes["one pass, masked rows"] = (True, (1, defaults[1]))

        def run(mode, modes=modes, R=R, gradient=gradient):
            one_pass, masked = modes[mode]
            R.tf_one_pass = one_pass
            if masked is not None:
                TFAdjoint.MASKED_FROM, TFAdjoint.MASKED_ROWS = masked
            try:
                gradient()
            finally:
                TFAdjoint.MASKED_FROM, TFAdjoint.MASKED_ROWS = defaults

        forward()
        for m in modes:  # warm-up: trace and compile each
            run(m)
        times = {"forward": [], **{m: [] for m in modes}}
        for _ in range(args.repeats):
            for m in times:
                t0 = time.perf_counter()
                forward() if m == "forward" else run(m)
                times[m].append(time.perf_counter() - t0)
        f = statistics.median(times["forward"])
        row = {"K": K, "forward_s": f, **{f"ratio {m}": statistics.median(t) / f for m, t in times.items()
                                          if m != "forward"}, "all": times}
        rows.append(row)
        print(f"K={K:4d} forward {f:.4f} s; " + "; ".join(f"{m} {row['ratio ' + m]:.2f}x" for m in modes),
              flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
