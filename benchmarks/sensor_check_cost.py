"""review95's sensor-changed check against one optimisation iteration, in one process.

``mi.render(scene, params)`` notes its sensor's traversed values (``_held_values(mi.traverse(sensor))``) and its
derivative compares them (``_sensor_changes``): both timed alone (timeit, best of ``--repeats``), and one
iteration (render + ``dr.backward`` of the data gradient) of a ``--res``² view of a random 16³ grid; the ratio of
the check to the iteration.

    python benchmarks/sensor_check_cost.py [--res 10] [--repeats 5] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import timeit

from common import add_variant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    add_variant(ap)
    args = ap.parse_args()
    import mitsuba as mi

    mi.set_variant(args.variant)
    import drjit as dr
    import numpy as np

    import rcq.plugins  # noqa: F401 - registers raycast
    from rcq.plugins import raycast as R

    T = mi.ScalarTransform4f
    data = np.random.default_rng(1).uniform(0, 1, (16, 16, 16, 1)).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=[-1.5, 0.4, 4], target=[0, 0, 0],
                                                                          up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": args.res, "height": args.res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 2}},
        "env": {"type": "constant", "radiance": 1.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
    key = "cube.interior_medium.sigma_t.data"
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    cam = scene.sensors()[0]

    class Op:
        sensor = cam
        _rcq_view = R._held_values(mi.traverse(cam))

    n = 1000
    note = min(timeit.repeat(lambda: R._held_values(mi.traverse(cam)), number=n, repeat=args.repeats)) / n
    compare = min(timeit.repeat(lambda: R._sensor_changes(Op), number=n, repeat=args.repeats)) / n

    def iteration():
        img = mi.render(scene, params)
        dr.backward(dr.sum(img, axis=None))
        dr.eval(dr.grad(params[key]))

    iteration()
    it = min(timeit.repeat(iteration, number=10, repeat=args.repeats)) / 10
    print(f"{args.variant} {args.res}x{args.res} 2 spp: note {note * 1e6:.1f} us, compare {compare * 1e6:.1f} us, "
          f"render+backward {it * 1e3:.2f} ms, check / iteration {(note + compare) / it:.4f}")


if __name__ == "__main__":
    main()
