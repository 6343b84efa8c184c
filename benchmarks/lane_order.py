"""Which rays share a SIMD packet: the march's lanes in tiles, and Dr.Jit's LLVM vector width (review86).

The throughput benchmark's scene (256^3, 512^2, f = 2, post, unshaded), rendered alternately, frame by frame:

* ``--tile WxH``: the camera rays permuted (gathered) so that each 16-lane packet marches a W x H tile of
  pixels instead of 16 pixels of one row, the results gathered back to Mitsuba's order; reports the frame
  time, the march kernel's own time and all kernels' time (Dr.Jit's kernel history), each over the row
  order's (paired medians), and the lane utilisation of both orders (samples taken over 16 x the packet's
  longest ray, from the per-ray sample counts);
* ``--widths 16,32``: Dr.Jit's LLVM vector width (``jit_llvm_set_target``, a process-wide setting of
  Dr.Jit's C++ core, called through ctypes), frame time over the first width's.

    python benchmarks/lane_order.py [--tile 4x4] [--widths 16,8,32] [--rounds 9] [--json out.json]
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import os
import statistics
import time

from common import BENCH_TF, git_rev, machine, save_json, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--tile", default="4x4", help="W x H pixels per 16-lane packet ('' : skip)")
    ap.add_argument("--widths", default="", help="LLVM vector widths to compare, e.g. 16,8,32 ('' : skip)")
    ap.add_argument("--variant", default="llvm_ad_rgb")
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
    result = {"benchmark": "lane_order", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "grid": args.n, "image": res}

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    def paired(a, b):
        return statistics.median([x / y for x, y in zip(a, b, strict=True)])

    if args.tile:
        tx, ty = (int(x) for x in args.tile.lower().split("x"))
        if tx * ty != 16 or res % tx or res % ty:
            raise SystemExit(f"--tile {args.tile!r}: W x H must be 16 lanes and divide --res {res}")
        q = np.arange(res * res)
        tile, w = q // 16, q % 16
        perm_np = (((tile // (res // tx)) * ty + w // tx) * res + (tile % (res // tx)) * tx + w % tx)
        inv_np = np.empty_like(perm_np)
        inv_np[perm_np] = np.arange(res * res)
        perm, inv = mi.UInt32(perm_np.astype(np.uint32)), mi.UInt32(inv_np.astype(np.uint32))
        trace = type(renderer).trace
        state = {"tiled": False}

        def g(v, idx):
            return None if v is None else dr.gather(type(v), v, idx)

        def tiled_trace(self, scene, ray, active=True, sampler=None, **kw):
            if not state["tiled"]:
                return trace(self, scene, ray, active, sampler, **kw)
            ray2 = mi.Ray3f(g(ray.o, perm), g(ray.d, perm), g(ray.maxt, perm), g(ray.time, perm), ray.wavelengths)
            act = g(mi.Bool(active), perm) if dr.width(active) > 1 else active
            out = trace(self, scene, ray2, act, sampler, **kw)
            dr.eval(*[v for v in out if v is not None])  # one march kernel, then the gathers back
            return tuple(g(v, inv) for v in out)

        type(renderer).trace = tiled_trace
        renderer.count_samples = True
        images, util = {}, {}
        for on in (False, True):
            state["tiled"] = on
            frame()
            images[on] = np.array(frame())
        steps = np.array(renderer.last_steps).reshape(res, res)  # (back in pixel order)
        for name, (wx, wy) in (("row", (16, 1)), ("tile", (tx, ty))):
            b = steps.reshape(res // wy, wy, res // wx, wx).transpose(0, 2, 1, 3).reshape(-1, 16)
            util[name] = float(steps.sum() / (16 * b.max(axis=1).sum()))
        t, k, tot = ({False: [], True: []} for _ in range(3))
        for _ in range(args.rounds):
            for on in (False, True):
                state["tiled"] = on
                dr.kernel_history()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                    t0 = time.perf_counter()
                    frame()
                    t[on].append(time.perf_counter() - t0)
                    hist = dr.kernel_history()
                k[on].append(max(h["execution_time"] for h in hist))
                tot[on].append(sum(h["execution_time"] for h in hist))
        state["tiled"] = False
        type(renderer).trace = trace
        result["tile"] = {"tile": [tx, ty], "utilisation": util, "frame_time_over_row": paired(t[True], t[False]),
                          "march_kernel_over_row": paired(k[True], k[False]),
                          "all_kernels_over_row": paired(tot[True], tot[False]),
                          "image_equal": bool(np.array_equal(images[True], images[False]))}
        r = result["tile"]
        print(f"tiles {tx}x{ty}: lane utilisation {util['row']:.3f} (rows) -> {util['tile']:.3f}; time / rows' "
              f"(paired median of {args.rounds}): frame {r['frame_time_over_row']:.3f}, march kernel "
              f"{r['march_kernel_over_row']:.3f}, all kernels {r['all_kernels_over_row']:.3f}; image equal: "
              f"{r['image_equal']}")

    if args.widths:
        widths = [int(w) for w in args.widths.split(",")]
        lib = ctypes.CDLL(glob.glob(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))[0])
        get_w, get_cpu, get_feat = (getattr(lib, s) for s in (
            "_Z21jit_llvm_vector_widthv", "_Z19jit_llvm_target_cpuv", "_Z24jit_llvm_target_featuresv"))
        get_w.restype, get_cpu.restype, get_feat.restype = ctypes.c_uint32, ctypes.c_char_p, ctypes.c_char_p
        set_target = lib._Z19jit_llvm_set_targetPKcS0_j
        set_target.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
        cpu, feat, w0 = get_cpu(), get_feat(), get_w()
        images, t = {}, {w: [] for w in widths}
        for w in widths:
            set_target(cpu, feat, w)
            frame()
            images[w] = np.array(frame())
        for _ in range(args.rounds):
            for w in widths:
                set_target(cpu, feat, w)
                t0 = time.perf_counter()
                frame()
                t[w].append(time.perf_counter() - t0)
        set_target(cpu, feat, w0)
        result["widths"] = {str(w): {"frame_time_over_first": paired(t[w], t[widths[0]]),
                                     "image_max_diff": float(np.abs(images[w] - images[widths[0]]).max())}
                            for w in widths}
        print("vector width: frame time / width " + str(widths[0]) + "'s: " + ", ".join(
            f"{w} {result['widths'][str(w)]['frame_time_over_first']:.3f} (image max diff "
            f"{result['widths'][str(w)]['image_max_diff']:.2g})" for w in widths))
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
