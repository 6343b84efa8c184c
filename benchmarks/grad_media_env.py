"""review196: the reverse gradient of two scattering media under a sun and a sky, against its code before.

Two media (a ball holding a turned 12x10x9 grid, a turned cube holding a 5x7x6 one; albedo 0.6 and 0.5, a sun, a
constant sky, env_samples=1), both media's sigma_t.data asked: ``integrator.render_backward`` timed with review196's
fixes (the sky's shadow rays through the attached media, an absorbing segment's -dC.R_i) and with their switches off
(``ENV_PLAN_EXIT``, ``ABSORBER_REST``: the code before), alternated in one process, and a forward render of the same
rays; medians of ``--rounds`` after a warm-up.

    python benchmarks/grad_media_env.py [--res 32] [--spp 4] [--rounds 5] [--json results-grad-media-env.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant, git_rev, machine, save_json


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=32)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    a = ap.parse_args()
    import rcq

    rcq.set_variant(a.variant)
    import drjit as dr
    import mitsuba as mi

    import rcq.march.adjoint as adjoint
    import rcq.renderer as renderer

    T = mi.ScalarTransform4f
    rng = np.random.default_rng(196)

    def medium(shape, to_world, albedo, scale):
        data = rng.uniform(0.1, 0.9, shape).astype(np.float32)[..., None]
        return {"type": "heterogeneous", "scale": scale, "albedo": albedo, "phase": {"type": "hg", "g": 0.2},
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data), "to_world": to_world}}

    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "tf": "none", "env_samples": 1, "samples_per_voxel": 1.5},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.2, 0.5, 4.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": a.spp},
                   "film": {"type": "hdrfilm", "width": a.res, "height": a.res, "rfilter": {"type": "box"}}},
        "A": {"type": "sphere", "center": [-0.55, 0, 0], "radius": 0.6, "bsdf": {"type": "null"},
              "interior": medium((9, 10, 12), T().translate([-0.6, 0.05, 0.02]) @ T().rotate([0, 0, 1], 25)
                                 @ T().scale([1.3, 1.2, 1.1]) @ T().translate([-0.5, -0.5, -0.5]), 0.6, 1.8)},
        "B": {"type": "cube", "to_world": T().translate([0.6, 0.05, 0]) @ T().rotate([1, 1, 0], 30) @ T().scale(0.45),
              "bsdf": {"type": "null"},
              "interior": medium((6, 7, 5), T().translate([0.6, 0, 0]) @ T().rotate([0, 1, 0], -20)
                                 @ T().scale([1.1, 1.0, 1.2]) @ T().translate([-0.5, -0.5, -0.5]), 0.5, 2.2)},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}},
        "sun": {"type": "directional", "direction": [-1, -0.3, -0.4],
                "irradiance": {"type": "rgb", "value": [2, 1.8, 1.5]}}})
    params = mi.traverse(scene)
    integrator, sensor = scene.integrator(), scene.sensors()[0]
    keys = [k for k in params.keys() if k.endswith("sigma_t.data")]
    w = mi.TensorXf(np.ones((a.res, a.res, 3), np.float32))

    def forward():
        t = time.perf_counter()
        img = integrator.render(scene, sensor, seed=1, spp=a.spp)
        dr.eval(img)
        dr.sync_thread()
        return time.perf_counter() - t

    def backward(new):
        renderer.ENV_PLAN_EXIT = adjoint.ABSORBER_REST = new
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        t = time.perf_counter()
        integrator.render_backward(scene, params, w, sensor, seed=1, spp=a.spp)
        dr.eval([dr.grad(params[k]) for k in keys])
        dr.sync_thread()
        dt = time.perf_counter() - t
        for k in keys:
            dr.disable_grad(params[k])
        params.update()
        return dt

    forward(), backward(True), backward(False)  # warm-up (compilation)
    times = {"forward": [], "new": [], "before": []}
    for _ in range(a.rounds):
        times["forward"].append(forward())
        times["new"].append(backward(True))
        times["before"].append(backward(False))
    renderer.ENV_PLAN_EXIT = adjoint.ABSORBER_REST = True
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"forward {med['forward']:.3f} s; backward {med['new']:.3f} s ({med['new'] / med['forward']:.2f} forward "
          f"renders), before {med['before']:.3f} s ({med['before'] / med['forward']:.2f}); "
          f"new / before {med['new'] / med['before']:.2f}")
    if a.json:
        save_json(a.json, {"machine": machine(), "rev": git_rev(), "args": vars(a), "times": times, "median": med})


if __name__ == "__main__":
    main()
