"""One switch's A/B on the throughput frame, alternated in one process (review219, issue 19).

The throughput scene (256^3, 512^2, f = 2, post, unshaded, ``throughput.py``'s; timed as a user renders, the
counter off), three versions alternated frame by frame (each round starts with the next): ``a`` (the code as it
ships), ``a2`` (the same again: the A/A) and ``b`` (the switches of ``--b`` set: ``module.NAME=True/False``). The
grid's lookup is built again for each version with its switches (:data:`rcq.volume.packed.APRON` is a layout).
Paired medians over the rounds of the frame's time and of the march kernel's own (Dr.Jit's kernel history), b
over a and a2 over a; each version's image and per-ray counts compared with a's bit for bit.

    python review219_ab.py --b rcq.volume.packed.APRON=True [--rounds 41] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def _parse(pairs):
    out = []
    for s in pairs:
        name, val = s.split("=")
        mod, attr = name.rsplit(".", 1)
        out.append((mod, attr, {"True": True, "False": False}.get(val, val)))
    return out


@contextlib.contextmanager
def _switched(sw):
    old = []
    try:
        for mod, attr, val in sw:
            m = importlib.import_module(mod)
            old.append((m, attr, getattr(m, attr)))
            setattr(m, attr, val)
        yield
    finally:
        for m, attr, val in reversed(old):
            setattr(m, attr, val)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--b", nargs="+", required=True, help="module.NAME=value switches of version b")
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--f", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=41)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    sw = {"a": [], "a2": [], "b": _parse(args.b)}
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": args.f, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    renderer = scene.integrator().renderer

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    frame()
    grid = renderer._grid
    lookups = {}
    for v in sw:
        with _switched(sw[v]):
            lookups[v] = type(grid.lookup)(np.asarray(grid.data, dtype=np.float32), "float32", wrap=grid.wrap,
                                           filter=grid.filter)

    @contextlib.contextmanager
    def version(v):
        old = grid.lookup
        grid.lookup = lookups[v]
        try:
            with _switched(sw[v]):
                yield
        finally:
            grid.lookup = old

    images, counts = {}, {}
    for v in sw:
        with version(v):
            renderer.count_samples, renderer.last_steps = True, None
            images[v] = np.array(frame())
            counts[v] = np.array(renderer.last_steps)
            renderer.count_samples = False
            frame()
    names = list(sw)
    t = {v: [] for v in names}
    kt = {v: [] for v in names}
    for r in range(args.rounds):
        for v in names[r % 3:] + names[:r % 3]:
            with version(v):
                dr.kernel_history()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                    t0 = time.perf_counter()
                    frame()
                    t[v].append(time.perf_counter() - t0)
                    hist = dr.kernel_history((dr.KernelType.JIT,))
                kt[v].append(max(h.get("execution_time", 0.0) for h in hist) / 1e3)

    def paired(x, y, d):
        return statistics.median([p / q for p, q in zip(d[x], d[y], strict=True)])

    load = open("/proc/loadavg").read().split()[:3]
    samples = float(counts["a"].sum())
    res = {"benchmark": "review219_ab", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
           "commit": git_rev(), "load": load, "b": args.b, "rounds": args.rounds, "samples": samples,
           "times_s": t, "kernel_times_s": kt,
           "b_over_a": paired("b", "a", t), "b_over_a_kernel": paired("b", "a", kt),
           "a2_over_a": paired("a2", "a", t), "a2_over_a_kernel": paired("a2", "a", kt),
           "msamples_per_s": {v: samples / statistics.median(t[v]) / 1e6 for v in names},
           "image_equal": {v: bool(np.array_equal(images[v], images["a"])) for v in names},
           "counts_equal": {v: bool(np.array_equal(counts[v], counts["a"])) for v in names}}
    print(f"load {' '.join(load)}, {args.rounds} rounds, b: {' '.join(args.b)}")
    rates = ", ".join(f"{v} {x:.0f}" for v, x in res["msamples_per_s"].items())
    print(f"b/a frame {res['b_over_a']:.4f} (kernel {res['b_over_a_kernel']:.4f}); A/A {res['a2_over_a']:.4f} "
          f"(kernel {res['a2_over_a_kernel']:.4f}); M samples/s {rates}; "
          f"images equal {res['image_equal']}, counts equal {res['counts_equal']}")
    save_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
