"""review181: the derivatives of two media that review181 added (the TF's arrays, forward mode, Phong shading,
order='pre') against the forward render of the same scene, in one process.

Each case (two media, each a 48x32x32 grid over the box [-1.5, 1.5] x [-1, 1]^2, two balls of radius 0.5 inside it,
an orthographic camera, 64^2, 1 spp; physical absorption, a post- or pre-classified linear TF, or that TF shaded by
Phong with a sun): ``--repeats`` pairs of a forward render (no gradient enabled) and ``mi.render`` + the derivative
(``dr.backward`` of the image's sum, or ``dr.forward_to`` with a tangent of 1 on every asked input), the first
pair left out. Printed: the medians (ms) and their ratio, as a Markdown table row.

    python benchmarks/review181_grad.py [--variant llvm_ad_rgb] [--res 64] [--repeats 6]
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
    ap.add_argument("--leaf-ab", action="store_true",
                    help="instead: review167's data reverse mode with VolumeRenderer.media_padded_leaf on and off, "
                         "alternated (the fold after the replay against the padding gather's adjoint inside it)")
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    T = mi.ScalarTransform4f
    tf = {"tf": "linear", "tf_points": "0 0.2 0.5 0.9 0.3; 1 0.9 0.4 0.1 0.8"}
    grids = [np.random.default_rng(s).uniform(0.1, 0.9, (32, 32, 48)).astype(np.float32) for s in (0, 1)]

    def scene(integrator, two_media, dict_only=False):
        def medium(data, **extra):
            return {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0, **extra,
                    "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                "to_world": T().translate([-1.5, -1, -1]).scale([3, 2, 2])}}
        d = {"type": "scene", "integrator": {"type": "raycast", **integrator},
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.7, 1.0]}},
             "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0],
                                                                       up=[0, 1, 0]) @ T().scale([1.5, 1, 1]),
                        "film": {"type": "hdrfilm", "width": args.res, "height": args.res}}}
        if not two_media:
            d["med"] = medium(grids[0], id="med")
        for i, c in enumerate([(-0.7, 0.0, 0.0), (0.7, 0.1, 0.0)]):
            d[f"s{i}"] = {"type": "sphere", "center": list(c), "radius": 0.5, "bsdf": {"type": "null"},
                          "interior": medium(grids[i]) if two_media else {"type": "ref", "id": "med"}}
        return d if dict_only else mi.load_dict(d)

    def scene_with_sun(integrator):
        d = scene(integrator, True, dict_only=True)
        d["sun"] = sun
        return mi.load_dict(d)

    sun = {"type": "directional", "direction": [0.3, -0.5, -1.0],
           "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
    data = ["s0.interior_medium.sigma_t.data", "s1.interior_medium.sigma_t.data"]
    arrays = ["integrator.tf_points_color", "integrator.tf_points_alpha"]
    phong = {**tf, "shading": "phong"}
    cases = (("TF post, TF arrays, reverse", tf, arrays, "reverse"),
             ("TF post, TF arrays + data, reverse", tf, arrays + data, "reverse"),
             ("physical, data, forward", {}, data, "forward"),
             ("TF post, data, forward", tf, data, "forward"),
             ("TF post, TF arrays, forward", tf, arrays, "forward"),
             ("Phong, data, reverse", phong, data, "reverse"),
             ("Phong, data + diffuse, reverse", phong, data + ["integrator.diffuse"], "reverse"),
             ("Phong, data, forward", phong, data, "forward"),
             ("TF pre, data, reverse", {**tf, "order": "pre"}, data, "reverse"),
             ("TF pre, TF arrays, reverse", {**tf, "order": "pre"}, arrays, "reverse"),
             ("TF pre, data, forward", {**tf, "order": "pre"}, data, "forward"),
             ("(review167's) TF post, data, reverse", tf, data, "reverse"))
    if args.leaf_ab:
        from rcq.renderer import VolumeRenderer
        for name, integrator in (("physical", {}), ("TF post", tf)):
            sc = scene(integrator, True)
            p = mi.traverse(sc)
            times = {True: [], False: []}
            for k in data:
                dr.enable_grad(p[k])
            p.update()
            for r in range(args.repeats):
                for leaf in (True, False):
                    VolumeRenderer.media_padded_leaf = leaf
                    t0 = time.perf_counter()
                    dr.backward(dr.sum(mi.render(sc, p, spp=1, seed=r), axis=None))
                    dr.eval([dr.grad(p[k]) for k in data])
                    dr.sync_thread()
                    times[leaf].append(time.perf_counter() - t0)
                    for k in data:
                        dr.set_grad(p[k], 0)
            a, b = statistics.median(times[True][1:]), statistics.median(times[False][1:])
            print(f"| two media, {name}, data reverse | {a * 1e3:.1f} | {b * 1e3:.1f} | {a / b:.2f} |", flush=True)
        VolumeRenderer.media_padded_leaf = True
        return
    for name, integrator, keys, mode in cases:
        sc = scene(integrator, True)
        if integrator.get("shading") == "phong":
            sc = scene_with_sun(integrator)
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
            img = mi.render(sc, p, spp=1, seed=r)
            if mode == "reverse":
                dr.backward(dr.sum(img, axis=None))
                dr.eval([dr.grad(p[k]) for k in keys])
            else:
                for k in keys:
                    dr.set_grad(p[k], 1.0)
                dr.forward_to(img)
                dr.eval(dr.grad(img))
            dr.sync_thread()
            bw.append(time.perf_counter() - t0)
            for k in keys:
                dr.set_grad(p[k], 0)
        a, b = statistics.median(fw[1:]), statistics.median(bw[1:])
        print(f"| {name} | {a * 1e3:.1f} | {b * 1e3:.1f} | {b / a:.2f} |", flush=True)

if __name__ == "__main__":
    main()
