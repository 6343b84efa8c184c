"""Two float16 x-neighbours in one 32-bit word (review234, issue 19's "fewer gathers a sample"): the lookup-only loop.

``data_format`` float16 stores the bricked grid (:class:`rcq.volume.packed.PackedLookup`) two halves a word, the
voxels 2w and 2w + 1 of brick order, so a cell's eight corners are eight gathers (one word each, a shift by the
voxel's parity, a decode). A *pair* word instead holds, at every voxel's own index, the voxel's half and its x+1
neighbour's (the next brick's first voxel at a brick's last x): the four x-pairs of a cell are four gathers, decoded
by :func:`rcq.volume.packed.half_to_float` as the float16 lookup decodes them, so the values are the float16
lookup's bit for bit (checked here at 2^18 random points), at 4 bytes a voxel (float16's 2, float32's 4).

Timed in the loop that only looks the data up (``baseline.lookup_frame``'s, 512^2 rays x 256 steps across the
256^3 sphere), alternated frame by frame (each round starts with the next), paired medians over float32's:
``float32`` (bricked, 8 gathers), ``float16`` (bricked, 8 gathers), ``pairs`` (4 gathers), ``rows`` (main's row
lookup, float32: ``throughput.py``'s lookup-only yardstick).

    python review234_pairs.py [--rounds 15] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, git_rev, machine, save_json, sphere_density


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from baseline import _lookup_fn_loop

    from rcq.volume.lookup import DataLookup, trilinear_at
    from rcq.volume.packed import BRICK, PackedLookup, half_to_float

    data = sphere_density(args.n)
    f32 = PackedLookup(data, "float32")
    f16 = PackedLookup(data, "float16")
    rows = DataLookup(data, "float32")

    # the pair words: at brick-order index j, the half of voxel j (low) and of its x+1 neighbour (high)
    size = dr.width(f16.array) * 2
    j = dr.arange(mi.UInt32, size)
    nxt = dr.select((j & (BRICK - 1)) == BRICK - 1, j - (BRICK - 1) + f16.brick_strides[0], j + 1)
    nxt = dr.minimum(nxt, size - 1)  # (beyond the padded grid's last brick: never a cell's x1)

    def half(i):
        return (dr.gather(mi.UInt32, f16.array, i >> 1) >> ((i & 1) << 4)) & 0xFFFF

    pairs = half(j) | (half(nxt) << 16)
    dr.eval(pairs)

    def pair_eval(p):
        w, terms = [], []
        for axis in range(3):
            wa, X = f16._coords(p, axis, (0, 1))
            w.append(wa)
            terms.append({o: f16._term(x, axis) for o, x in X.items()})
        words = {}

        def at(ix, iy, iz):
            if (iy, iz) not in words:
                word = dr.gather(mi.UInt32, pairs, terms[0][0] + terms[1][iy] + terms[2][iz])
                words[iy, iz] = (half_to_float(word, False), half_to_float(word, True))
            return words[iy, iz][ix]

        return [trilinear_at(at, *w)]

    # the same values as the float16 lookup, bit for bit, at random points (and outside the box: the clamp)
    rng = np.random.default_rng(7)
    pts = mi.Point3f(*(mi.Float(rng.uniform(-0.1, 1.1, 1 << 18).astype(np.float32)) for _ in range(3)))
    a, b = np.array(pair_eval(pts)[0]), np.array(f16.eval(pts)[0])
    equal = bool(np.array_equal(a.view(np.uint32), b.view(np.uint32)))
    if not equal:
        raise SystemExit(f"pairs: not the float16 lookup's values ({int((a != b).sum())} of {a.size} differ)")
    idx = dr.arange(mi.UInt32, args.res * args.res)
    o = mi.Point3f((mi.Float(idx % args.res) + 0.5) / args.res, (mi.Float(idx // args.res) + 0.5) / args.res, 0.0)
    d = mi.Vector3f(0.05, 0.03, 1.0)
    steps = 256
    fns = {"float32": f32.eval, "float16": f16.eval, "pairs": pair_eval, "rows": rows.eval}

    def frame(fn):
        def run():
            dr.eval(_lookup_fn_loop(fn, o, d, steps, 1.0 / steps))
            dr.sync_thread()
        return run

    runs = {k: frame(fn) for k, fn in fns.items()}
    irs = {}
    for k, run in runs.items():
        run()
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            run()
            hist = dr.kernel_history((dr.KernelType.JIT,))
        ir = [h.get("ir") for h in hist if h.get("ir") is not None]
        ir = max((x if isinstance(x, str) else x.getvalue() for x in ir), key=len)
        irs[k] = sum("call" in line and "llvm.masked.gather" in line for line in ir.splitlines())
    names = list(runs)
    t = {k: [] for k in names}
    for r in range(args.rounds):
        for k in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            runs[k]()
            t[k].append(time.perf_counter() - t0)
    samples = float(args.res * args.res * steps)
    load = open("/proc/loadavg").read().split()[:3]
    ratio = {k: statistics.median([x / y for x, y in zip(t[k], t["float32"], strict=True)]) for k in names}
    result = {"benchmark": "review234_pairs", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "variant": args.variant, "rounds": args.rounds, "load": load,
              "values_equal_float16": equal, "gather_calls_in_ir": irs, "times_s": t,
              "msamples_per_s": {k: samples / statistics.median(t[k]) / 1e6 for k in names},
              "time_over_float32": ratio}
    print(f"load {' '.join(load)}; pairs equal the float16 lookup bit for bit: {equal}")
    for k in names:
        print(f"{k:8s} time/float32 {ratio[k]:.3f}  {result['msamples_per_s'][k]:.0f} M samples/s  "
              f"gathers in the IR {irs[k]}")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
