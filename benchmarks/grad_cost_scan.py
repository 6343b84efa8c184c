"""What a reverse-mode gradient costs against a forward render, on the real scan and the fit's parameters.

``grad_cost.py`` measures the synthetic 64^3 cases; this measures the
cases ``rcq fit`` and the experiments differentiate: the MNI152 scan with
only the TF's colours and opacities, or its grid data, and the bundled
``absorb`` scene's grid.

For each case (a scene, the parameters differentiated), in one process:
the forward render (``mi.render`` under ``dr.suspend_grad``), and the gradient
(``mi.render(scene, params)`` then ``dr.backward`` of the image's mean
squared error to a target: the primal render plus the adjoint replay),
alternated ``--repeats`` times after a warm-up of each (kernels traced);
medians and their ratio. Target (issue 17): gradient / forward <= 3.

    python benchmarks/grad_cost_scan.py [--res 256] [--repeats 5] [--json results-grad-cost-scan.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
from common import git_rev, machine


def cases(res: int):
    """(name, scene, keys) of the cases measured."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    out = []
    mni = rcq.scenes.path("mni.xml")
    for shading in ("none", "phong"):
        scene = load_scene(mni, res=str(res), shading=shading)
        out.append((f"mni post {shading}: TF colours+opacities", scene, fit.tf_keys(scene)))
    scene = load_scene(mni, res=str(res), shading="none")
    out.append(("mni post none: grid data", scene, [fit.find_key(mi.traverse(scene), "sigma_t.data")]))
    scene = load_scene(rcq.scenes.path("absorb.xml"), res=str(res))
    out.append(("absorb physical: grid data", scene, [fit.find_key(mi.traverse(scene), "sigma_t.data")]))
    return out


def measure(scene, keys, repeats: int) -> dict:
    import drjit as dr
    import mitsuba as mi

    params = mi.traverse(scene)
    target = mi.TensorXf(np.zeros(np.array(mi.render(scene)).shape, np.float32))

    for k in keys:
        dr.enable_grad(params[k])
    params.update()

    def forward():
        with dr.suspend_grad():
            img = mi.render(scene, seed=1)
            dr.eval(img)
        dr.sync_thread()

    def gradient():
        img = mi.render(scene, params, seed=1)
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        dr.eval([dr.grad(params[k]) for k in keys])
        dr.sync_thread()
        for k in keys:
            dr.set_grad(params[k], 0)

    forward()
    gradient()  # warm-up: trace and compile both
    fw, gr = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        forward()
        fw.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        gradient()
        gr.append(time.perf_counter() - t0)
    f, g = statistics.median(fw), statistics.median(gr)
    return {"forward_s": f, "gradient_s": g, "ratio": g / f, "forward_all": fw, "gradient_all": gr}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-grad-cost-scan.json")
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    rows = []
    for name, scene, keys in cases(args.res):
        r = measure(scene, keys, args.repeats)
        r["case"] = name
        rows.append(r)
        print(f"{name:40s} forward {r['forward_s']:.3f} s, gradient {r['gradient_s']:.3f} s: {r['ratio']:.2f}x")
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "args": vars(args),
                   "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
