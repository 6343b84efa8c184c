"""review163: the environment's single scattering with each march sample's random numbers named by (piece, j) (the
new :func:`rcq.march.scatter.sample_rng`) against a hash of its world point's bits (the code before, ``point_rng``,
copied here), and ``medium_box`` with its box frame kept on the grid and its float64 slab test on the diagonal (new)
against the frame built and the full 4x4 product traced at every call (the code before, copied here); the forward
render's time, alternated in one process.

    python benchmarks/review163_ab.py [--what seed|box|rng] [--shape sphere|cube|homogeneous] [--rounds 10]
        [--frames 3] [--res 64] [--spp 1] [--env-samples 1] [--calls 300] [--lanes 8388608] [--json out.json]
        [--variant llvm_ad_rgb]

The scene: tests/test_review163.py's blob (16^3, scale 3, albedo 0.8, HG 0.3) in its grid's ``cube`` (the box path)
or a ``sphere`` of radius 0.875 (the shape walk: ``medium_box`` at the camera's pieces and at every shadow march), or
(``homogeneous``) a homogeneous sphere of sigma_t 2 (its box its shape's, read through ``shape_bbox`` at every call
before), lit by a sun and a constant sky (the environment's single scattering, ``env_samples`` directions a sample).
Both settings' kernels are compiled by a first frame each; then each round renders ``--frames`` frames of each
setting, their order alternated from round to round; each setting's median a round, the paired ratio new / old per
round, its median and range, and the main thread's CPU time a frame (``time.thread_time``: the trace's Python, where
``medium_box``'s set-up runs). ``--what box`` also times ``medium_box`` alone (``--calls`` calls of each, alternated,
on a ray of width 1000, traced and not evaluated). ``--what rng`` times the seeding alone: ``--lanes`` PCG32s seeded
each way and two numbers drawn from each, one kernel a setting, alternated ``--rounds`` times (the kernel's time a
lane, its loads of the points and seeds included).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import add_variant, machine  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    add_variant(ap)
    ap.add_argument("--what", choices=("seed", "box", "rng"), default="seed")
    ap.add_argument("--shape", choices=("sphere", "cube", "homogeneous"), default="sphere")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--env-samples", type=int, default=1)
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--lanes", type=int, default=1 << 23)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import rcq

    rcq.set_variant(args.variant)
    import warnings

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq.renderer
    from rcq.march import extent, scatter
    from rcq.march.intervals import local_ray, local_ray64
    from rcq.volume.grid import shape_bbox

    warnings.simplefilter("ignore")
    N, R = 16, 0.55
    c = -1 + 2 * (np.arange(N) + 0.5) / N
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    data = np.maximum(0.0, 1.0 - (x * x + y * y + z * z) / R ** 2).astype(np.float32)
    T = mi.ScalarTransform4f
    medium = {"type": "heterogeneous", "albedo": 0.8, "scale": 3.0, "phase": {"type": "hg", "g": 0.3},
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                          "to_world": T().translate([-1, -1, -1]).scale(2)}}
    if args.shape == "homogeneous":
        medium = {"type": "homogeneous", "albedo": 0.8, "sigma_t": 2.0, "phase": {"type": "hg", "g": 0.3}}
    body = {"type": "cube"} if args.shape == "cube" else {"type": "sphere", "radius": 0.875}
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "env_samples": args.env_samples},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[1.25, 1.5, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": args.res, "height": args.res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": args.spp}},
        "medium_shape": {**body, "bsdf": {"type": "null"}, "interior": medium},
        "sun": {"type": "directional", "direction": [-0.5, -1, -0.3],
                "irradiance": {"type": "rgb", "value": [3.0, 2.8, 2.5]}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}})

    # -- the code before, copied ------------------------------------------------------------------------------
    def point_rng(seed, x):
        bits = [dr.reinterpret_array(mi.UInt32, mi.Float(c)) for c in (x.x, x.y, x.z)]
        h = bits[0] * 0x9E3779B1 ^ bits[1] * 0x85EBCA77 ^ bits[2] * 0xC2B2AE3D
        h ^= h >> 16
        h *= 0x7FEB352D
        h ^= h >> 15
        h *= 0x846CA68B
        h ^= h >> 16
        return mi.PCG32(dr.width(h), mi.UInt64(h), seed)

    def old_env_draw(env, g, k, seed, active):
        sampled = scatter.samples_directions(env)

        def draw(x, wi, sample=None):
            rng = point_rng(seed, x)
            return scatter.env_directions(env, wi, x, g, lambda: mi.Point2f(rng.next_float32(), rng.next_float32()),
                                          k, active, sampled)

        return draw

    def old_box_interval(lo, hi, ray, exact=False):
        to_local = np.eye(4)
        to_local[:3, :3] = np.diag(1.0 / np.maximum(hi - lo, 1e-30))
        to_local[:3, 3] = -lo * np.diag(to_local)[:3]
        if exact:
            _, _, t_in, t_out = local_ray64(to_local, ray.o, ray.d)
        else:
            _, _, _, t_in, t_out = local_ray(to_local, ray.o, ray.d)
        return t_in, t_out

    def old_medium_box(medium, shapes, ray, exact=False, grid=None):
        if not medium.is_homogeneous() or not shapes:
            box = None
            if not medium.is_homogeneous():
                mine = grid is not None and grid.medium is not None and grid.medium.ptr == medium.ptr
                box = extent.grid_aabb(grid) if mine else extent.medium_aabb(medium)
            if box is None:
                hit, t_in, t_out = medium.intersect_aabb(ray)
                return dr.select(hit, t_in, dr.inf), dr.select(hit, t_out, -dr.inf)
            return old_box_interval(*box, ray, exact)
        lo = np.min([np.array(shape_bbox(sh).min, np.float64) for sh in shapes], axis=0)
        hi = np.max([np.array(shape_bbox(sh).max, np.float64) for sh in shapes], axis=0)
        if exact:
            lo, hi = extent._widened(lo, hi)
        return old_box_interval(lo, hi, ray, exact)

    if args.what == "rng":
        n = args.lanes
        j = dr.arange(mi.Float, n)
        x = mi.Point3f(j * 1e-3, j * 2e-3, 0.5)
        seed = mi.UInt64(dr.arange(mi.UInt32, n)) * 0x9E3779B97F4A7C15
        dr.eval(j, x, seed)

        def seeded(which):
            rng = point_rng(seed, x) if which == "old" else scatter.sample_rng(seed, (0, j))
            u = rng.next_float32() + rng.next_float32()
            t0 = time.perf_counter()
            dr.eval(u)
            dr.sync_thread()
            return time.perf_counter() - t0

        for w in ("old", "new", "old", "new"):  # compiled
            seeded(w)
        per = {"old": [], "new": []}
        for r in range(args.rounds):
            for w in (("old", "new") if r % 2 == 0 else ("new", "old")):
                per[w].append(seeded(w))
        s = {w: statistics.median(per[w]) for w in per}
        print(f"rng seeding, {n} lanes: old {s['old'] * 1e3:.1f} ms ({s['old'] / n * 1e9:.2f} ns a lane), new "
              f"{s['new'] * 1e3:.1f} ms ({s['new'] / n * 1e9:.2f} ns a lane)", flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"machine": machine(), "args": vars(args), "summary": s, "times": per}, f, indent=1)
        return

    new = {"seed": (rcq.renderer, "env_draw", scatter.env_draw),
           "box": (extent, "medium_box", extent.medium_box)}[args.what]
    old_fn = old_env_draw if args.what == "seed" else old_medium_box

    def use(which):
        mod, name, fn = new
        f = fn if which == "new" else old_fn
        setattr(mod, name, f)
        if args.what == "box":
            scatter.medium_box = f

    def frame(which):
        use(which)
        t0, c0 = time.perf_counter(), time.thread_time()
        img = mi.render(scene, seed=1)
        dr.eval(img)
        dr.sync_thread()
        return np.array(img), time.perf_counter() - t0, time.thread_time() - c0

    imgs = {w: frame(w)[0] for w in ("old", "new")}  # both kernels compiled
    box_path = scene.integrator().renderer._box_path
    times = {"old": [], "new": []}
    cpu = {"old": [], "new": []}
    ratios = []
    for r in range(args.rounds):
        med = {}
        for w in (("old", "new") if r % 2 == 0 else ("new", "old")):
            ts, cs = [], []
            for _ in range(args.frames):
                _, t, c = frame(w)
                ts.append(t)
                cs.append(c)
            med[w] = statistics.median(ts)
            times[w].append(med[w])
            cpu[w].append(statistics.median(cs))
        ratios.append(med["new"] / med["old"])
    use("new")
    s = {"old_s": statistics.median(times["old"]), "new_s": statistics.median(times["new"]),
         "old_cpu_s": statistics.median(cpu["old"]), "new_cpu_s": statistics.median(cpu["new"]),
         "cpu_ratio_median": statistics.median([n / o for n, o in zip(cpu["new"], cpu["old"], strict=True)]),
         "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
         "ratios": ratios, "box_path": box_path, "mean_old": float(imgs["old"].mean()),
         "mean_new": float(imgs["new"].mean()), "image_max_diff": float(np.abs(imgs["new"] - imgs["old"]).max())}
    if args.what == "box":
        R_ = scene.integrator().renderer
        g = R_.grids(scene)[0]
        ray = mi.Ray3f(mi.Point3f(dr.arange(mi.Float, 1000) * 1e-3, 0.1, 3.0), mi.Vector3f(0.1, 0.2, -1.0))
        per = {"old": [], "new": []}
        for r in range(args.rounds):
            for w in (("old", "new") if r % 2 == 0 else ("new", "old")):
                f = old_medium_box if w == "old" else new[2]
                t0 = time.perf_counter()
                for _ in range(args.calls):
                    f(g.medium, g.shapes, ray, True, g)
                per[w].append((time.perf_counter() - t0) / args.calls)
        s["call_old_us"] = statistics.median(per["old"]) * 1e6
        s["call_new_us"] = statistics.median(per["new"]) * 1e6
        s["call_ratio_median"] = statistics.median([n / o for n, o in zip(per["new"], per["old"], strict=True)])
    print(f"{args.what} {args.shape} {args.res}^2 {args.spp} spp: old {s['old_s'] * 1e3:8.2f} ms  new "
          f"{s['new_s'] * 1e3:8.2f} ms  ratio x{s['ratio_median']:.3f} ({s['ratio_min']:.3f}-{s['ratio_max']:.3f})"
          f"  main CPU {s['old_cpu_s'] * 1e3:.2f} / {s['new_cpu_s'] * 1e3:.2f} ms (x{s['cpu_ratio_median']:.3f})"
          f"  means {s['mean_old']:.5f} / {s['mean_new']:.5f}, max diff {s['image_max_diff']:.2g}"
          + (f"  medium_box a call {s['call_old_us']:.1f} / {s['call_new_us']:.1f} us (x{s['call_ratio_median']:.3f})"
             if args.what == "box" else ""), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine(), "args": vars(args), "summary": s}, f, indent=1)


if __name__ == "__main__":
    main()
