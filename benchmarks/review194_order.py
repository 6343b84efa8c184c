"""The order of the rays in the march's wavefront: rows (Mitsuba's), pixel tiles, Morton order (review194, issue 19).

The throughput scene (256^3, 512^2, f = 2, post, unshaded, ``throughput.py``'s), rendered alternately, frame by
frame, each round starting with the next version, in one process. Versions:

* ``now``: the render as it is (``VolumeRenderer.tile_lanes`` on: the rays marched in 4 x 4 pixel tiles);
* ``rows``, ``same``: ``tile_lanes`` off (the code before review194: one kernel, Mitsuba's row order), twice
  (A/A).

The probes (``tile_lanes`` off, ``VolumeRenderer.trace`` patched) evaluate the camera rays (one kernel), march them
permuted (lane q marches pixel ``perm[q]``: a gather of each ray's origin, direction, end and time), and gather the
march's results back to pixel order for Mitsuba's splat (a third kernel):

* ``split``: the rays evaluated and the results too, no permutation (what the split alone costs);
* ``tile4x4``: each 16-lane packet a 4 x 4 pixel tile, the tiles in rows (review86's probe; what ``now`` does);
* ``tileWxH_SxS`` (e.g. ``tile4x4_32x32``): 4 x 4 packets in row order inside S x S pixel tiles, the tiles in
  rows;
* ``morton``: the pixels in Z order (every power-of-two square contiguous; a 16-lane packet is a 4 x 4 tile,
  Dr.Jit's 16384-lane blocks 128 x 128 squares).

Reports the frame time, the march kernel's own time and all kernels' time (Dr.Jit's kernel history) over the first
version's, as paired medians, the lane utilisation (samples over 16 x each packet's longest ray) and whether the
image equals the first version's bit for bit. (No hardware counters in this VM: ``perf stat`` says "not
supported" for cycles and cache misses, so only times.)

    python review194_order.py [--rounds 9] [--versions rows same now split morton ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

VERSIONS = ["rows", "same", "now", "split", "tile4x4", "tile4x4_16x16", "tile4x4_32x32", "morton"]


def permutation(version: str, res: int):
    """Lane -> pixel index (row-major) for ``version``, a numpy array of res * res, or None (no permutation)."""
    import numpy as np

    q = np.arange(res * res, dtype=np.int64)
    if version in ("now", "rows", "same"):
        return None
    if version == "split":
        return q
    if version == "morton":
        x = np.zeros_like(q)
        y = np.zeros_like(q)
        for b in range(int(res).bit_length()):
            x |= ((q >> (2 * b)) & 1) << b
            y |= ((q >> (2 * b + 1)) & 1) << b
        return y * res + x
    if version.startswith("tile"):
        spec = version[4:].split("_")
        tx, ty = (int(v) for v in spec[0].split("x"))
        sx, sy = (int(v) for v in spec[1].split("x")) if len(spec) > 1 else (res, ty)
        if tx * ty != 16 or sx % tx or sy % ty or res % sx or res % sy:
            raise SystemExit(f"{version}: packets of 16 lanes that divide the tiles, tiles that divide {res}")
        per_tile = sx * sy
        tile, r = q // per_tile, q % per_tile
        ox, oy = (tile % (res // sx)) * sx, (tile // (res // sx)) * sy
        packet, w = r // 16, r % 16
        px, py = (packet % (sx // tx)) * tx + w % tx, (packet // (sx // tx)) * ty + w // tx
        return (oy + py) * res + ox + px
    raise SystemExit(f"unknown version {version!r}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--versions", nargs="+", default=VERSIONS)
    add_variant(ap)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    res = args.res
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scene = mi.load_dict(volume_scene(sphere_density(args.n), res=res, integrator=integ))
    renderer = scene.integrator().renderer
    perms = {}
    for v in args.versions:
        p = permutation(v, res)
        if p is not None:
            if not np.array_equal(np.sort(p), np.arange(res * res)):
                raise SystemExit(f"{v}: not a permutation")
            inv = np.empty_like(p)
            inv[p] = np.arange(res * res)
            p = (mi.UInt32(p.astype(np.uint32)), mi.UInt32(inv.astype(np.uint32)))
        perms[v] = p
    trace = type(renderer).trace
    state = {"perm": None}

    def g(v, idx):
        return None if v is None else dr.gather(type(v), v, idx)

    def permuted_trace(self, scene, ray, active=True, sampler=None, **kw):
        if state["perm"] is None:
            return trace(self, scene, ray, active, sampler, **kw)
        perm, inv = state["perm"]
        dr.eval(ray.o, ray.d, ray.maxt, ray.time)  # one kernel (gathered one by one: a kernel each)
        ray2 = mi.Ray3f(g(ray.o, perm), g(ray.d, perm), g(ray.maxt, perm), g(ray.time, perm), ray.wavelengths)
        act = g(mi.Bool(active), perm) if dr.width(active) > 1 else active
        out = trace(self, scene, ray2, act, sampler, **kw)
        dr.eval(*[v for v in out if v is not None])  # the march kernel, then the gathers back
        return tuple(g(v, inv) for v in out)

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    type(renderer).trace = permuted_trace
    try:
        renderer.count_samples = True
        images, util = {}, {}
        for v in args.versions:
            state["perm"] = perms[v]
            renderer.tile_lanes = v == "now"
            frame()
            images[v] = np.array(frame())
            steps = np.array(renderer.last_steps)  # (in pixel order)
            p = (perms[v][0].numpy() if perms[v] is not None
                 else permutation("tile4x4", res) if v == "now" else np.arange(res * res))
            packets = steps[p].reshape(-1, 16)
            util[v] = float(steps.sum() / (16 * packets.max(axis=1).sum()))
        renderer.count_samples = False
        for v in args.versions:
            state["perm"] = perms[v]
            renderer.tile_lanes = v == "now"
            frame()
        t, k, tot = ({v: [] for v in args.versions} for _ in range(3))
        for r in range(args.rounds):
            order = args.versions[r % len(args.versions):] + args.versions[:r % len(args.versions)]
            for v in order:
                state["perm"] = perms[v]
                renderer.tile_lanes = v == "now"
                dr.kernel_history()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                    t0 = time.perf_counter()
                    frame()
                    t[v].append(time.perf_counter() - t0)
                    hist = dr.kernel_history()
                k[v].append(max(h["execution_time"] for h in hist) / 1e3)
                tot[v].append(sum(h["execution_time"] for h in hist) / 1e3)
    finally:
        state["perm"] = None
        renderer.tile_lanes = type(renderer).tile_lanes
        type(renderer).trace = trace

    def paired(a, b):
        return statistics.median([x / y for x, y in zip(a, b, strict=True)])

    base = args.versions[0]
    result = {"benchmark": "review194_order", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "grid": args.n, "image": res, "rounds": args.rounds, "versions": {}}
    print(f"{'version':16s} {'frame s':>8s} {'frame/1st':>9s} {'kernel/1st':>10s} {'kernels/1st':>11s} "
          f"{'lanes used':>10s}  image equal")
    for v in args.versions:
        r = {"frame_s": statistics.median(t[v]), "frame_over_first": paired(t[v], t[base]),
             "march_kernel_over_first": paired(k[v], k[base]), "all_kernels_over_first": paired(tot[v], tot[base]),
             "march_kernel_s": statistics.median(k[v]), "utilisation": util[v],
             "image_equal": bool(np.array_equal(images[v], images[base])), "frame_s_all": t[v]}
        result["versions"][v] = r
        print(f"{v:16s} {r['frame_s']:8.4f} {r['frame_over_first']:9.3f} {r['march_kernel_over_first']:10.3f} "
              f"{r['all_kernels_over_first']:11.3f} {r['utilisation']:10.3f}  {r['image_equal']}")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
