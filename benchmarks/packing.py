"""Which packing of the grid makes the trilinear lookup cheapest: lookup-only loops, alternating, one run.

Every layout reads the same padded grid (rcq.volume.lookup's conventions,
clamp mode) at the same points as today's DataLookup (eight 32-bit gathers)
and must return the same values bit for bit (checked here before timing):

* ``f32 x8``: today's float32 lookup, one gather per corner;
* ``f32 pair A2``: a record per voxel holding (v[x], v[x+1]), read by a
  2-wide packet gather (``dr.gather(Array2f, ...)``): four per lookup;
* ``f32 pair u64``: the same record read as one UInt64 and split by bits;
* ``f32 quad A4``: (v[x,y], v[x+1,y], v[x,y+1], v[x+1,y+1]), 4-wide packet: two per lookup;
* ``f16 x8``: today's float16 (two halves per word, one word per corner, decoded by bits);
* ``f16 pair u32``: (h[x], h[x+1]) in one 32-bit word per voxel, decoded by bits: four gathers;
* ``f16 pair A2h``: the same as a 2-wide Float16 packet, converted by a cast;
* ``f16 quad A4h``: the 2x2 (x, y) quad of halves as a 4-wide Float16 packet: two gathers;
* ``f16 quad u64``: the quad as one UInt64, decoded by bits: two gathers;
* ``u8 x8``: today's uint8 (four per word, one word per corner);
* ``u8 quad u32``: the 2x2 (x, y) quad of codes in one 32-bit word: two gathers;
* ``u8 cube u64``: the 2x2x2 cell in one UInt64: one gather;
* ``f32 bricks``, ``f16 bricks``, ``u8 bricks``: today's storage and eight
  gathers, the grid in 8^3 bricks (:class:`rcq.volume.packed.PackedLookup`);
* where the time goes (different images, marked so): ``f32 nearest``, one
  gather per sample (the nearest voxel), and ``no memory``, an analytic
  field in place of the lookup.

Each layout is timed twice: in the loop that only looks up (rays nearly
along z, ``--dir``), and in the march itself (the throughput benchmark's
scene, post, unshaded, f = 2, at ``--march-res``), the layout swapped in
for the grid's lookup; kernel times from Dr.Jit's kernel history.

    python benchmarks/packing.py [--n 256] [--res 512] [--steps 256] [--rounds 5] [--variant cuda_ad_rgb]
                                 [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import machine, save_json, sphere_density


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--steps", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--only", default="", help="comma-separated layout names (default: all)")
    ap.add_argument("--dir", default="0.05,0.03,1.0", help="the rays' direction (o in the z = 0 face)")
    ap.add_argument("--march-res", type=int, default=256, help="image size of the march timing (0: none)")
    ap.add_argument("--variant", default="llvm_ad_rgb", help="Mitsuba variant (llvm_ad_rgb, cuda_ad_rgb)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import importlib

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    jit = importlib.import_module(mi.Float.__module__)  # the variant's array types: drjit.llvm.ad, drjit.cuda.ad
    from rcq.volume.lookup import PAD, DataLookup, _cell, _lerp, padded_strides
    from rcq.volume.packed import PackedLookup, half_to_float

    data = sphere_density(args.n)
    res3 = data.shape[::-1]
    S = padded_strides(res3)
    sy, sz = S[1], S[2]
    P32 = np.pad(data, PAD, mode="edge").ravel()
    N = P32.size

    def shifted(a, k):
        out = np.empty_like(a)
        out[:N - k] = a[k:]
        out[N - k:] = a[-1]
        return out

    def tri(c000, c100, c010, c110, c001, c101, c011, c111, w):
        fx, fy, fz = w
        return _lerp(_lerp(_lerp(c000, c100, fx), _lerp(c010, c110, fx), fy),
                     _lerp(_lerp(c001, c101, fx), _lerp(c011, c111, fx), fy), fz)

    def half(bits):
        normal = dr.reinterpret_array(mi.Float, ((bits & 0x7FFF) << 13) + (112 << 23))
        sub = mi.Float(bits & 0x3FF) * (2.0 ** -24)
        mag = dr.select((bits & 0x7C00) == 0, sub, normal)
        return dr.select((bits & 0x8000) != 0, -mag, mag)

    def half_lo(w):
        return half_to_float(w, False)

    def half_hi(w):
        return half_to_float(w, True)

    A2f, A4f = mi.Vector2f, mi.Vector4f
    A2h, A4h, F16 = jit.Array2f16, jit.Array4f16, jit.Float16

    layouts = {}

    def reg(name, fmt, make):
        layouts[name] = (fmt, make)

    reg("f32 x8", "float32", lambda: DataLookup(data, "float32").eval)
    reg("f16 x8", "float16", lambda: DataLookup(data, "float16").eval)
    reg("u8 x8", "uint8", lambda: DataLookup(data, "uint8").eval)
    for fmt, short in (("float32", "f32"), ("float16", "f16"), ("uint8", "u8")):
        reg(f"{short} bricks", fmt, lambda fmt=fmt: PackedLookup(data, fmt).eval)

    def nearest():
        lut = DataLookup(data, "float32")

        def ev(p):
            base, _ = _cell(p, res3, S)
            return [dr.gather(mi.Float, lut.array, base)]
        return ev
    reg("f32 nearest", "float32", nearest)

    def analytic():
        """No memory at all: sphere_density's shape without its ripples (where the time goes)."""
        def ev(p):
            x, y, z = p[0] - 0.5, p[1] - 0.5, p[2] - 0.5
            return [dr.maximum(1.0 - (x * x + y * y + z * z) * (1.0 / 0.42**2), 0.0)]
        return ev
    reg("no memory", "float32", analytic)

    def f32_pair_a2():
        arr = mi.Float(np.stack([P32, shifted(P32, 1)], -1).ravel())

        def ev(p):
            b, w = _cell(p, res3, S)
            r = [dr.gather(A2f, arr, b + o) for o in (0, sy, sz, sz + sy)]
            return [tri(r[0][0], r[0][1], r[1][0], r[1][1], r[2][0], r[2][1], r[3][0], r[3][1], w)]
        return ev
    reg("f32 pair A2", "float32", f32_pair_a2)

    def f32_pair_u64():
        arr = mi.UInt64(np.stack([P32, shifted(P32, 1)], -1).ravel().view(np.uint64))

        def ev(p):
            b, w = _cell(p, res3, S)
            r = []
            for o in (0, sy, sz, sz + sy):
                q = dr.gather(mi.UInt64, arr, b + o)
                r.append((dr.reinterpret_array(mi.Float, mi.UInt32(q)),
                          dr.reinterpret_array(mi.Float, mi.UInt32(q >> 32))))
            return [tri(r[0][0], r[0][1], r[1][0], r[1][1], r[2][0], r[2][1], r[3][0], r[3][1], w)]
        return ev
    reg("f32 pair u64", "float32", f32_pair_u64)

    def f32_quad_a4():
        arr = mi.Float(np.stack([P32, shifted(P32, 1), shifted(P32, sy), shifted(P32, sy + 1)], -1).ravel())

        def ev(p):
            b, w = _cell(p, res3, S)
            q0, q1 = dr.gather(A4f, arr, b), dr.gather(A4f, arr, b + sz)
            return [tri(q0[0], q0[1], q0[2], q0[3], q1[0], q1[1], q1[2], q1[3], w)]
        return ev
    reg("f32 quad A4", "float32", f32_quad_a4)

    H = P32.astype(np.float16)

    def f16_pair_u32():
        arr = mi.UInt32(np.stack([H, shifted(H, 1)], -1).ravel().view(np.uint32))

        def ev(p):
            b, w = _cell(p, res3, S)
            r = []
            for o in (0, sy, sz, sz + sy):
                q = dr.gather(mi.UInt32, arr, b + o)
                r.append((half(q & 0xFFFF), half(q >> 16)))
            return [tri(r[0][0], r[0][1], r[1][0], r[1][1], r[2][0], r[2][1], r[3][0], r[3][1], w)]
        return ev
    reg("f16 pair u32", "float16", f16_pair_u32)

    def f16_pair_u32f():
        arr = mi.UInt32(np.stack([H, shifted(H, 1)], -1).ravel().view(np.uint32))

        def ev(p):
            b, w = _cell(p, res3, S)
            r = []
            for o in (0, sy, sz, sz + sy):
                q = dr.gather(mi.UInt32, arr, b + o)
                r.append((half_lo(q), half_hi(q)))
            return [tri(r[0][0], r[0][1], r[1][0], r[1][1], r[2][0], r[2][1], r[3][0], r[3][1], w)]
        return ev
    reg("f16 pair u32f", "float16", f16_pair_u32f)

    def f16_pair_a2h():
        arr = F16(np.stack([H, shifted(H, 1)], -1).ravel())

        def ev(p):
            b, w = _cell(p, res3, S)
            r = []
            for o in (0, sy, sz, sz + sy):
                q = dr.gather(A2h, arr, b + o)
                r.append((mi.Float(q[0]), mi.Float(q[1])))
            return [tri(r[0][0], r[0][1], r[1][0], r[1][1], r[2][0], r[2][1], r[3][0], r[3][1], w)]
        return ev
    reg("f16 pair A2h", "float16", f16_pair_a2h)

    Hq = np.stack([H, shifted(H, 1), shifted(H, sy), shifted(H, sy + 1)], -1).ravel()

    def f16_quad_a4h():
        arr = F16(Hq)

        def ev(p):
            b, w = _cell(p, res3, S)
            q0, q1 = dr.gather(A4h, arr, b), dr.gather(A4h, arr, b + sz)
            c = [mi.Float(q0[k]) for k in range(4)] + [mi.Float(q1[k]) for k in range(4)]
            return [tri(*c, w)]
        return ev
    reg("f16 quad A4h", "float16", f16_quad_a4h)

    def f16_quad_u64():
        arr = mi.UInt64(Hq.view(np.uint64))

        def ev(p):
            b, w = _cell(p, res3, S)
            c = []
            for o in (0, sz):
                q = dr.gather(mi.UInt64, arr, b + o)
                lo, hi = mi.UInt32(q), mi.UInt32(q >> 32)
                c += [half(lo & 0xFFFF), half(lo >> 16), half(hi & 0xFFFF), half(hi >> 16)]
            return [tri(*c, w)]
        return ev
    reg("f16 quad u64", "float16", f16_quad_u64)

    def f16_quad_u64f():
        arr = mi.UInt64(Hq.view(np.uint64))

        def ev(p):
            b, w = _cell(p, res3, S)
            c = []
            for o in (0, sz):
                q = dr.gather(mi.UInt64, arr, b + o)
                lo, hi = mi.UInt32(q), mi.UInt32(q >> 32)
                c += [half_lo(lo), half_hi(lo), half_lo(hi), half_hi(hi)]
            return [tri(*c, w)]
        return ev
    reg("f16 quad u64f", "float16", f16_quad_u64f)

    ref8 = DataLookup(data, "uint8")
    lo, step = ref8.lo, ref8.step
    Q = ref8._encode(np.pad(data, PAD, mode="edge")).ravel()

    def dec(code):
        return dr.fma(mi.Float(code), step, lo)

    def u8_quad_u32():
        arr = mi.UInt32(np.stack([Q, shifted(Q, 1), shifted(Q, sy), shifted(Q, sy + 1)], -1).ravel().view(np.uint32))

        def ev(p):
            b, w = _cell(p, res3, S)
            c = []
            for o in (0, sz):
                q = dr.gather(mi.UInt32, arr, b + o)
                c += [dec(q & 0xFF), dec((q >> 8) & 0xFF), dec((q >> 16) & 0xFF), dec(q >> 24)]
            return [tri(*c, w)]
        return ev
    reg("u8 quad u32", "uint8", u8_quad_u32)

    def u8_cube_u64():
        cube = np.stack([shifted(Q, k) for k in (0, 1, sy, sy + 1, sz, sz + 1, sz + sy, sz + sy + 1)], -1)
        arr = mi.UInt64(cube.ravel().view(np.uint64))

        def ev(p):
            b, w = _cell(p, res3, S)
            q = dr.gather(mi.UInt64, arr, b)
            lo32, hi32 = mi.UInt32(q), mi.UInt32(q >> 32)
            c = [dec((lo32 >> (8 * k)) & 0xFF) for k in range(4)] + [dec((hi32 >> (8 * k)) & 0xFF) for k in range(4)]
            return [tri(*c, w)]
        return ev
    reg("u8 cube u64", "uint8", u8_cube_u64)

    from baseline import _lookup_fn_loop

    only = [s.strip() for s in args.only.split(",") if s.strip()]
    names = [n for n in layouts if not only or n in only]
    idx = dr.arange(mi.UInt32, args.res * args.res)
    o = mi.Point3f((mi.Float(idx % args.res) + 0.5) / args.res, (mi.Float(idx // args.res) + 0.5) / args.res, 0.0)
    d = mi.Vector3f(*[float(c) for c in args.dir.split(",")])
    # The exactness check: random points incl. beyond the box, every layout against today's same format.
    rng = np.random.default_rng(1)
    u = rng.uniform(-0.2, 1.2, size=(3, 1 << 16)).astype(np.float32)
    u[:, :4096] = ((rng.integers(-2, args.n + 2, size=(3, 4096)) + 0.5) / args.n).astype(np.float32)
    pts = mi.Point3f(*[mi.Float(x) for x in u])
    fns, ref = {}, {}
    for name in names:
        fmt, make = layouts[name]
        fns[name] = make()
        got = np.array(fns[name](pts)[0])
        if fmt not in ref:
            ref[fmt] = np.array(DataLookup(data, fmt).eval(pts)[0])
        same = np.array_equal(got, ref[fmt])
        if name in ("f32 nearest", "no memory"):
            print(f"{name:14s} (not a lookup of the grid: where the time goes)")
            continue
        print(f"{name:14s} equal to today's {fmt}: {same}" + ("" if same else
              f" (max diff {np.abs(got - ref[fmt]).max():.3g})"))

    def frame(fn):
        dr.eval(_lookup_fn_loop(fn, o, d, args.steps, 1.0 / args.steps))
        dr.sync_thread()

    # The march: the throughput benchmark's scene, one per format, each layout swapped in for the lookup.
    from common import BENCH_TF, volume_scene

    scenes = {}
    if args.march_res:
        for fmt in sorted({layouts[nm][0] for nm in names}):
            integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
                     "data_format": fmt}
            scene = mi.load_dict(volume_scene(data, res=args.march_res, integrator=integ))
            mi.render(scene, spp=1)
            grid = scene.integrator().renderer._grid
            scenes[fmt] = (scene, grid, grid.lookup)

    class Swapped:
        """The grid's own lookup with ``eval`` replaced by a layout's."""

        def __init__(self, lookup, fn):
            self._lookup, self.eval = lookup, fn

        def __getattr__(self, name):
            return getattr(self._lookup, name)

    def march(name):
        fmt = layouts[name][0]
        scene, grid, own = scenes[fmt]
        grid.lookup = Swapped(own, fns[name])
        try:
            dr.kernel_history()
            img = mi.render(scene, spp=1)
            dr.eval(img)
            dr.sync_thread()
            return max(k.get("execution_time", 0.0) for k in dr.kernel_history()) / 1e3, np.array(img)
        finally:
            grid.lookup = own

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    times = {n: [] for n in names}
    mtimes = {n: [] for n in names}
    images = {}
    for name in names:
        frame(fns[name])
        if scenes:
            _, images[name] = march(name)
    for r in range(args.rounds):
        for name in (names if r % 2 == 0 else names[::-1]):
            t0 = time.perf_counter()
            frame(fns[name])
            times[name].append(time.perf_counter() - t0)
            if scenes:
                mtimes[name].append(march(name)[0])
    samples = args.res * args.res * args.steps
    result = {"benchmark": "packing", "date": time.strftime("%Y-%m-%d"), "machine": machine(),
              "variant": mi.variant(),
              "grid": args.n, "image": args.res, "steps": args.steps, "dir": args.dir,
              "march_image": args.march_res, "layouts": {}}
    first = {}
    for name in names:
        fmt = layouts[name][0]
        base = first.setdefault(fmt, name)  # today's layout of the format comes first

        def paired(t, base=base, name=name):
            return statistics.median([a / b for a, b in zip(t[name], t[base], strict=True)])

        med = statistics.median(times[name])
        entry = {"format": fmt, "lookup_loop_s": times[name], "lookup_loop_msamples_per_s": samples / med / 1e6,
                 "lookup_loop_time_vs_today": paired(times)}
        line = (f"{name:14s} lookup loop {samples / med / 1e6:6.0f} M samples/s, time / today's {fmt} "
                f"{entry['lookup_loop_time_vs_today']:.3f}")
        if scenes:
            entry.update({"march_kernel_s": mtimes[name], "march_time_vs_today": paired(mtimes),
                          "march_image_equal_to_today": bool(np.array_equal(images[name], images[base]))})
            line += (f"; march kernel {1e3 * statistics.median(mtimes[name]):6.1f} ms, time / today's "
                     f"{entry['march_time_vs_today']:.3f} (image equal: {entry['march_image_equal_to_today']})")
        result["layouts"][name] = entry
        print(line)
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
