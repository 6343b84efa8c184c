"""What a reverse-mode gradient costs against a forward render, on the real scan and the fit's parameters.

``grad_cost.py`` measures the synthetic 64^3 cases; this measures the
cases ``rcq fit`` and the experiments differentiate: the MNI152 scan with
only the TF's colours and opacities, or its grid data, and the bundled
``absorb`` scene's grid.

For each case (a scene, the parameters differentiated), in one process:
the forward render (``mi.render`` under ``dr.suspend_grad``), and the gradient
(``mi.render(scene, params)`` then ``dr.backward`` of the image's mean
squared error to a target: the primal render plus the adjoint replay),
alternated ``--repeats`` times after a warm-up of each (kernels traced; two gradients, see measure);
medians and their ratio. Target (issue 17): gradient / forward <= 3.

    python benchmarks/grad_cost_scan.py [--res 256] [--repeats 5] [--json results-grad-cost-scan.json] [--only TEXT]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def cases(res: int):
    """(name, scene, keys) of the cases measured."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    out = []
    mni = rcq.scenes.path("mni.xml")
    for shading in ("none", "phong"):
        out.append((f"mni post {shading}: TF colours+opacities",
                    lambda s=shading: load_scene(mni, res=str(res), shading=s), fit.tf_keys))
    data = lambda scene: [fit.find_key(mi.traverse(scene), "sigma_t.data")]  # noqa: E731
    out.append(("mni post none: grid data", lambda: load_scene(mni, res=str(res), shading="none"), data))
    out.append(("absorb physical: grid data", lambda: load_scene(rcq.scenes.path("absorb.xml"), res=str(res)), data))
    return out


def measure(make, keys_of, repeats: int) -> dict:
    """Forward, gradient, and the gradient with ``empty_space_skipping=false`` (a second copy of the scene:
    what gradients cost before they kept skipping), alternated."""
    fns = [_timers(make(), keys_of, skipping) for skipping in (True, False)]
    forward, gradient = fns[0]
    _, gradient_noskip = fns[1]
    forward()
    # warm-up: trace and compile both; twice, since a grid's first gradient runs on AD and its second traces and
    # compiles review160's compact flush, which every later gradient takes (review184: a forward render no longer
    # counts as the grid's first, so one warm-up left that compile in the first timed gradient)
    for _ in range(2):
        gradient()
        gradient_noskip()
    fw, gr, gn = [], [], []
    for _ in range(repeats):
        for fn, out in ((forward, fw), (gradient, gr), (gradient_noskip, gn)):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    f, g, n = statistics.median(fw), statistics.median(gr), statistics.median(gn)
    return {"forward_s": f, "gradient_s": g, "ratio": g / f, "gradient_noskip_s": n, "ratio_noskip": n / f,
            "forward_all": fw, "gradient_all": gr, "gradient_noskip_all": gn}


def _timers(scene, keys_of, skipping: bool):
    if not skipping:
        scene.integrator().renderer.set_options(empty_space_skipping=False)
    return gradient_timers(scene, keys_of(scene))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-grad-cost-scan.json")
    ap.add_argument("--only", default=None, help="measure only the cases whose name contains this text")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    rows = []
    for name, make, keys_of in cases(args.res):
        if args.only and args.only not in name:
            continue
        r = measure(make, keys_of, args.repeats)
        r["case"] = name
        rows.append(r)
        print(f"{name:40s} forward {r['forward_s']:.3f} s, gradient {r['gradient_s']:.3f} s: {r['ratio']:.2f}x; "
              f"without skipping {r['gradient_noskip_s']:.3f} s: {r['ratio_noskip']:.2f}x", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
