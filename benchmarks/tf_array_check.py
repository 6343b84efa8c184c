"""The cost of the gradients' check that the TF arrays asked hold the image's TF (review7), against none.

A 64-point TF's colours and opacities at ``--res`` (64^3 blob), ``mi.render`` + ``dr.backward``, with
``rcq.renderer._check_tf_arrays`` and with it replaced by a no-op, alternated ``--repeats`` times in one
process (medians and their ratio).

    python benchmarks/tf_array_check.py [--res 128] [--repeats 7]
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq
    import rcq.renderer as renderer

    rcq.set_variant()
    from common import sphere_density, volume_scene

    pts = "; ".join(f"{x:.6f} {0.2 + 0.6 * x:.3f} 0.4 {0.9 - 0.5 * x:.3f} {0.05 + 0.6 * x:.6f}"
                    for x in np.linspace(0, 1, 64))
    scene = mi.load_dict(volume_scene(sphere_density(64), res=args.res,
                                      integrator={"type": "raycast", "tf": "linear", "tf_points": pts}))
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith((".tf_points_alpha", ".tf_points_color"))]
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    real = renderer._check_tf_arrays

    def step():
        img = mi.render(scene, params, seed=0, seed_grad=3)
        dr.backward(dr.sum(img))
        dr.eval(dr.grad(params[keys[0]]))
        dr.sync_thread()

    times = {"check": [], "none": []}
    for _ in range(args.repeats):
        for name in times:
            renderer._check_tf_arrays = real if name == "check" else (lambda opts, inputs: None)
            step()
            t0 = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - t0)
    renderer._check_tf_arrays = real
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"with the check {1e3 * med['check']:.1f} ms, without {1e3 * med['none']:.1f} ms, "
          f"ratio {med['check'] / med['none']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
