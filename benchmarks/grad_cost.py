"""Cost of a reverse-mode gradient against a forward render of the same image, in one run.

A 64^3 grid, a 256^2 image, one ray per pixel, f = 2, in physical mode and in
post-classified TF mode (the gradient of sum(w * image) with respect to
sigma_t.data, and in TF mode also the TF's colours and opacities). Timed
alternately in the same process (medians of ``--repeat`` rounds):

* ``forward``: ``mi.render(scene)`` (the primal image);
* ``gradient``: ``mi.render(scene, params)`` + ``dr.backward``: the image and
  its gradient, one optimisation step's rendering work;
* ``backward`` = gradient - forward: ``render_backward`` alone (its own primal
  march and the replay).

    python benchmarks/grad_cost.py [--n 64] [--res 256] [--repeat 5] [--json results-grad-cost.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--f", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", default="results-grad-cost.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    configs = {
        "physical": ({"type": "raycast", "samples_per_voxel": args.f}, ("sigma_t.data",), 0.05),
        "post-tf": ({"type": "raycast", "samples_per_voxel": args.f, "tf": "linear", "tf_points": BENCH_TF},
                    ("sigma_t.data", "tf_points_color", "tf_points_alpha"), 1.0),
    }
    results = {"machine": machine(), "rev": git_rev(), "date": time.strftime("%Y-%m-%d"), "n": args.n,
               "res": args.res, "f": args.f, "configs": {}}
    w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (args.res, args.res, 3)).astype(np.float32))
    for name, (integ, keys, k) in configs.items():
        scene = mi.load_dict(volume_scene(data * k, res=args.res, integrator=integ))
        params = mi.traverse(scene)
        keys = [key for key in params.keys() if key.rsplit(".", 1)[-1] in keys or key.endswith(keys[0])]

        def forward(scene=scene):
            img = mi.render(scene, spp=1)
            dr.eval(img)
            dr.sync_thread()

        def gradient(scene=scene, params=params, keys=keys):
            for key in keys:
                dr.enable_grad(params[key])
            params.update()
            img = mi.render(scene, params=params, spp=1)
            dr.backward(dr.sum(img * w))
            grads = [dr.grad(params[key]) for key in keys]
            dr.eval(grads)
            dr.sync_thread()
            assert all(float(dr.max(dr.abs(dr.ravel(g)))[0]) > 0 for g in grads), "no gradient reached"
            for key in keys:
                dr.disable_grad(params[key])
            params.update()

        forward(), gradient()  # compile both
        tf, tg = [], []
        for _ in range(args.repeat):
            for fn, out in ((forward, tf), (gradient, tg)):
                t0 = time.perf_counter()
                fn()
                out.append(time.perf_counter() - t0)
        row = {"keys": keys, "forward_s": statistics.median(tf), "gradient_s": statistics.median(tg),
               "forward_all": tf, "gradient_all": tg}
        row["gradient_over_forward"] = row["gradient_s"] / row["forward_s"]
        row["backward_over_forward"] = (row["gradient_s"] - row["forward_s"]) / row["forward_s"]
        results["configs"][name] = row
        print(f"{name}: forward {row['forward_s'] * 1e3:.0f} ms, image + gradient {row['gradient_s'] * 1e3:.0f} ms "
              f"({row['gradient_over_forward']:.2f}x), backward alone {row['backward_over_forward']:.2f}x", flush=True)
    save_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
