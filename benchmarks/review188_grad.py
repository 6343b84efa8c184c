"""review188: the reverse-mode derivative of two scattering media's data against the forward render of the same
scene, in one process; and the same derivative of one medium in the same two balls (review167's path) for scale.

Each case (a 48x32x32 grid per medium over the box [-1.5, 1.5] x [-1, 1]^2, two balls of radius 0.5 inside it along
x, albedo 0.6, HG g = 0.3, a sun from +x so that shadow rays cross both balls, env_samples=0, an orthographic
camera, 64^2, 1 spp): ``--repeats`` pairs of a forward render (no gradient enabled) and ``mi.render`` +
``dr.backward`` of the image's sum, the first pair left out. Printed: the medians (ms) and their ratio, as a
Markdown table row.

    python benchmarks/review188_grad.py [--variant llvm_ad_rgb] [--res 64] [--repeats 6]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_variant(ap)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=6)
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    T = mi.ScalarTransform4f
    grids = [np.random.default_rng(s).uniform(0.1, 0.9, (32, 32, 48)).astype(np.float32) for s in (0, 1)]

    def scene(two_media):
        def medium(data, **extra):
            return {"type": "heterogeneous", "albedo": 0.6, "scale": 2.0, "phase": {"type": "hg", "g": 0.3}, **extra,
                    "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                "to_world": T().translate([-1.5, -1, -1]).scale([3, 2, 2])}}
        d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": 0},
             "sun": {"type": "directional", "direction": [-1.0, -0.15, 0.1],
                     "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}},
             "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                                       up=[0, 1, 0]) @ T().scale([1.5, 1, 1]),
                        "film": {"type": "hdrfilm", "width": args.res, "height": args.res}}}
        if not two_media:
            d["med"] = medium(grids[0], id="med")
        for i, c in enumerate([(-0.7, 0.0, 0.0), (0.7, 0.1, 0.0)]):
            d[f"s{i}"] = {"type": "sphere", "center": list(c), "radius": 0.5, "bsdf": {"type": "null"},
                          "interior": medium(grids[i]) if two_media else {"type": "ref", "id": "med"}}
        return mi.load_dict(d)

    cases = (("two media, both media's data", True, ["s0.interior_medium.sigma_t.data",
                                                      "s1.interior_medium.sigma_t.data"]),
             ("two media, one medium's data", True, ["s1.interior_medium.sigma_t.data"]),
             ("(review167's) one medium in both balls, its data", False, ["med.sigma_t.data"]))
    for name, two, keys in cases:
        sc = scene(two)
        p = mi.traverse(sc)
        fw, bw = [], []
        for r in range(args.repeats):
            for k in keys:
                dr.disable_grad(p[k])
            p.update()
            t0 = time.perf_counter()
            dr.eval(mi.render(sc, p, spp=1, seed=r))
            dr.sync_thread()
            fw.append(time.perf_counter() - t0)
            for k in keys:
                dr.enable_grad(p[k])
            p.update()
            t0 = time.perf_counter()
            dr.backward(dr.sum(mi.render(sc, p, spp=1, seed=r), axis=None))
            dr.eval([dr.grad(p[k]) for k in keys])
            dr.sync_thread()
            bw.append(time.perf_counter() - t0)
            for k in keys:
                dr.set_grad(p[k], 0)
        a, b = statistics.median(fw[1:]), statistics.median(bw[1:])
        print(f"| {name} | {a * 1e3:.1f} | {b * 1e3:.1f} | {b / a:.2f} |", flush=True)


if __name__ == "__main__":
    main()
