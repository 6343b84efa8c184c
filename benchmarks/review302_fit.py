"""review302: the README's ``rcq fit`` example at its defaults, the fit at termination 0 (``fit.UNCUT_FIT`` True,
after) against the scene's termination 1e-3 (False, before), alternated in one process (A B A B ...).

    PYTHONPATH=. python benchmarks/review302_fit.py [res] [iterations] [rounds] [target_termination]

The README's commands: ``rcq render demo -D res=64 -o target.exr`` (the scene's spp, 4), then ``rcq fit demo
target.exr -D res=64 -o out/fit --iterations 100`` (``fit.run_fit`` here, the function the command calls). Each
fit reports its median seconds per iteration (the first, which compiles, left out), its last iteration's loss, the
loss of the TF it wrote (``best_loss``, at the final images' seed and 1 spp) and that TF's RMS error against the
demo's own TF (premultiplied colour and opacity, weighed by the data's histogram: ``fit.tf_error``), and whether
review288's termination warning came. Prints one JSON line per fit and the medians per arm. ``target_termination``
(default 1e-3, the README's target, rendered at raycast's default): the termination the target is rendered at; 0
gives an uncut target (an image of the medium as a renderer without the cut, or a photograph, shows it).
"""
import json
import os
import sys
import tempfile
import warnings

import numpy as np

import rcq

rcq.set_variant()

import mitsuba as mi  # noqa: E402

from rcq.analysis import fit  # noqa: E402
from rcq.io.images import write_exr  # noqa: E402
from rcq.io.scene import load_scene  # noqa: E402
from rcq.scenes import path as scene_path  # noqa: E402


def main():
    res = int(sys.argv[1]) if len(sys.argv) > 1 else 64
    iterations = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 5
    target_termination = float(sys.argv[4]) if len(sys.argv) > 4 else 1e-3
    demo = scene_path("demo.xml")
    scene = load_scene(demo, res=str(res))
    truth = np.array(scene.integrator().options.tf.points)
    params = mi.traverse(scene)
    data = np.array(params[fit.find_key(params, "sigma_t.data")])
    tmp = tempfile.mkdtemp(prefix="review302_")
    target = os.path.join(tmp, "target.exr")
    if target_termination != 1e-3:
        scene.integrator().set_options(termination=target_termination)
    write_exr(target, np.array(mi.render(scene), dtype=np.float32))  # (rcq render's: the scene's spp and seed 0)
    rows = {True: [], False: []}
    for i in range(2 * rounds):
        uncut = i % 2 == 0
        fit.UNCUT_FIT = uncut
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = fit.run_fit(demo, [target], os.path.join(tmp, f"fit{i}"), defines={"res": str(res)},
                              iterations=iterations)
        r = out["result"]
        err = fit.tf_error(out["points"], truth, data)
        row = {"uncut": uncut, "s_per_it": r.seconds_per_iteration(), "loss_last_it": r.loss[-1],
               "best_loss": r.best[1], "best_step": r.best[0], "alpha_hist": err["alpha_hist"],
               "color_hist": err["color_hist"],
               "warned": any("a gradient with termination" in str(w.message) for w in caught)}
        rows[uncut].append(row)
        print(json.dumps(row), flush=True)
    med = {k: {m: float(np.median([r[m] for r in v])) for m in ("s_per_it", "loss_last_it", "best_loss",
                                                                 "alpha_hist", "color_hist")}
           for k, v in rows.items()}
    ratios = [a["s_per_it"] / b["s_per_it"] for a, b in zip(rows[True], rows[False], strict=True)]
    print(json.dumps({"res": res, "iterations": iterations, "rounds": rounds, "target_termination": target_termination,
                      "after (termination 0)": med[True],
                      "before (1e-3)": med[False], "s_per_it ratio after/before, per round": ratios,
                      "median ratio": float(np.median(ratios)),
                      "warned": {"after": [r["warned"] for r in rows[True]],
                                 "before": [r["warned"] for r in rows[False]]}}))


if __name__ == "__main__":
    main()
