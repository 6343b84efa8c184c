"""review113: the cost of raycast's check for cleared tangents in ``render_forward``
(``plugins/raycast.py`` ``_refuse_cleared_tangents``: reads the tangents' Dr.Jit state, no kernel).

One ``mi.render`` then ``dr.forward_to(img)`` and the derivative evaluated, timed with the check and with it
replaced by a no-op, alternated in one process (the order turned each round)::

    PYTHONPATH=. python benchmarks/review113_forward_check.py --grid 128 --res 64 --rounds 12
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=128, help="the grid's side (voxels)")
    ap.add_argument("--res", type=int, default=64, help="the image's side (pixels)")
    ap.add_argument("--rounds", type=int, default=12)
    add_variant(ap)
    args = ap.parse_args()

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    import rcq.plugins  # noqa: F401  (registers raycast)

    raycast = __import__("rcq.plugins.raycast", fromlist=["_refuse_cleared_tangents"])
    T = mi.ScalarTransform4f
    n = args.grid
    data = np.random.default_rng(1).uniform(0, 1, (n, n, n)).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.6, 0.8, 4.0], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": args.res, "height": args.res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.7, 1.0]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    x0 = np.array(params[key])
    check = raycast._refuse_cleared_tangents

    def once() -> float:
        params[key] = mi.TensorXf(x0)
        dr.enable_grad(params[key])
        params.update()
        dr.set_grad(params[key], mi.TensorXf(np.ones_like(x0)))
        img = mi.render(scene, params, seed=1)
        dr.eval(img)
        dr.sync_thread()
        t = time.perf_counter()
        dr.forward_to(img)
        g = dr.grad(img)
        dr.eval(g)
        dr.sync_thread()
        return time.perf_counter() - t

    ways = {"check": check, "none": lambda op, tangents: None}
    for f in ways.values():  # warm: the kernels compiled
        raycast._refuse_cleared_tangents = f
        once()
    times = {k: [] for k in ways}
    for r in range(args.rounds):
        for name in (("check", "none") if r % 2 else ("none", "check")):
            raycast._refuse_cleared_tangents = ways[name]
            times[name].append(once())
    raycast._refuse_cleared_tangents = check
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{args.variant} grid {n}^3 image {args.res}^2, {args.rounds} rounds: check {med['check']:.4f} s, "
          f"none {med['none']:.4f} s, check / none {med['check'] / med['none']:.3f}")


if __name__ == "__main__":
    main()
