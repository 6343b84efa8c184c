"""review181: the JIT kernels one-volume scenes launch, by hash, for a render, a reverse derivative (dr.backward
through mi.render) and a forward derivative (dr.forward_to), to compare two versions of rcq/ run from the same
directory (the hashes of a few small kernels differ between two checkouts' directories).

A cube-shaped 6^3 random grid, 8x8, 2 spp: physical mode with a sun (albedo 0.6), TF post-classified, TF
post-classified with Phong and a sun (data and diffuse asked), TF pre-classified. Prints one JSON object: case ->
the list of kernel hashes in launch order.

    python benchmarks/review181_kernel_hashes.py [--variant llvm_ad_rgb] > hashes.json
"""

from __future__ import annotations

import argparse
import json

from common import add_variant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_variant(ap)
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    T = mi.ScalarTransform4f
    tf = {"tf": "linear", "tf_points": "0 0.2 0.5 0.9 0.3; 1 0.9 0.4 0.1 0.8"}
    sun = {"type": "directional", "direction": [0.3, -0.5, -1.0],
           "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
    data = np.random.default_rng(0).uniform(0.1, 0.9, (6, 6, 6)).astype(np.float32)

    def scene(integrator, albedo=0.0, light=False):
        d = {"type": "scene", "integrator": {"type": "raycast", **integrator},
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.7, 1.0]}},
             "sensor": {"type": "orthographic",
                        "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale(
                            [1.2, 1.2, 1]),
                        "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
             "cube": {"type": "cube", "bsdf": {"type": "null"},
                      "interior": {"type": "heterogeneous", "albedo": albedo, "scale": 1.0,
                                   "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                               "to_world": T().translate([-1, -1, -1]).scale(2)}}}}
        if light:
            d["sun"] = sun
        return mi.load_dict(d)

    cases = {
        "physical, sun": (dict(integrator={}, albedo=0.6, light=True), ["cube.interior_medium.sigma_t.data"]),
        "TF post": (dict(integrator=tf), ["cube.interior_medium.sigma_t.data", "integrator.tf_points_alpha"]),
        "TF post, Phong": (dict(integrator={**tf, "shading": "phong"}, light=True),
                           ["cube.interior_medium.sigma_t.data", "integrator.diffuse"]),
        "TF pre": (dict(integrator={**tf, "order": "pre"}), ["cube.interior_medium.sigma_t.data"]),
    }
    out = {}
    for name, (kw, keys) in cases.items():
        for what in ("render", "reverse", "forward"):
            sc = scene(**kw)
            p = mi.traverse(sc)
            dr.eval()
            dr.kernel_history()
            with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                if what == "render":
                    dr.eval(mi.render(sc, spp=2, seed=1))
                else:
                    for k in keys:
                        dr.enable_grad(p[k])
                    p.update()
                    img = mi.render(sc, p, spp=2, seed=1)
                    if what == "reverse":
                        dr.backward(dr.sum(img, axis=None))
                        dr.eval([dr.grad(p[k]) for k in keys])
                    else:
                        for k in keys:
                            dr.set_grad(p[k], 1.0)
                        dr.forward_to(img)
                        dr.eval(dr.grad(img))
                dr.sync_thread()
                hist = dr.kernel_history((dr.KernelType.JIT,))
            out[f"{name}: {what}"] = [f"{k['hash']:032x}" if isinstance(k["hash"], int) else str(k["hash"])
                                      for k in hist]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
