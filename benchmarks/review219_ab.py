"""One switch's A/B on the throughput frame, alternated in one process (review219, issue 19).

The throughput scene (256^3, 512^2, f = 2, post, unshaded, ``throughput.py``'s; timed as a user renders, the
counter off), three versions alternated frame by frame (each round starts with the next): ``a`` (the code as it
ships), ``a2`` (the same again: the A/A) and ``b`` (the switches of ``--b`` set: ``module.NAME=True/False``). The
grid's lookup is built again for each version with its switches (a layout switch, as review207's apron bricks were).
Paired medians over the rounds of the frame's time and of the march kernel's own (Dr.Jit's kernel history), b
over a and a2 over a; each version's image and per-ray counts compared with a's bit for bit.

``--fresh``: b renders a scene of its own, loaded and first rendered with its switches (for switches read when the
skipper is made, ``rcq.march.skip.Skipper.LEAD_DEEP=0.0``); ``--scene mni``: a bundled scene in place of the
throughput scene (implies ``--fresh``).

    python review219_ab.py --b rcq.renderer.TILES_ALIGNED=False [--rounds 41] [--fresh] [--scene NAME] [--json out.json]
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
        out.append((mod, attr, {"True": True, "False": False}.get(val, float(val) if val[:1].isdigit() else val)))
    return out


def _resolve(path: str):
    """The module or class named by a dotted path (``rcq.march.skip.Skipper``)."""
    parts = path.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for name in parts[k:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(path)


@contextlib.contextmanager
def _switched(sw):
    old = []
    try:
        for mod, attr, val in sw:
            m = _resolve(mod)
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
    ap.add_argument("--scene", default=None, help="a bundled scene (mni, demo, ...) at its own film in place of the "
                    "throughput scene (implies --fresh)")
    ap.add_argument("--fresh", action="store_true",
                    help="b renders its own scene, loaded and first rendered with its switches (switches read when "
                         "the grid's skipper or plans are made: rcq.march.skip.Skipper.LEAD_DEEP)")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    sw = {"a": [], "a2": [], "b": _parse(args.b)}
    data = sphere_density(args.n) if args.scene is None else None
    integ = {"type": "raycast", "samples_per_voxel": args.f, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    def load():
        if args.scene is None:
            return mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
        from rcq.io.scene import load_scene_with
        from rcq.scenes import path
        return load_scene_with(path(args.scene))

    args.fresh = args.fresh or args.scene is not None
    scene = load()
    renderer = scene.integrator().renderer
    scenes = {"a": scene, "a2": scene, "b": scene}
    current = ["a"]
    if args.fresh:
        with _switched(sw["b"]):
            scenes["b"] = load()
            dr.eval(mi.render(scenes["b"], spp=1))

    def frame():
        img = mi.render(scenes[current[0]], spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    frame()
    grid = renderer._grid
    lookups = {}
    for v in ([] if args.fresh else sw):
        with _switched(sw[v]):
            lookups[v] = type(grid.lookup)(np.asarray(grid.data, dtype=np.float32), "float32", wrap=grid.wrap,
                                           filter=grid.filter)

    @contextlib.contextmanager
    def version(v):
        old = grid.lookup
        if not args.fresh:
            grid.lookup = lookups[v]
        current[0] = v
        try:
            with _switched(sw[v]):
                yield
        finally:
            grid.lookup = old
            current[0] = "a"

    images, counts = {}, {}
    for v in sw:
        with version(v):
            rv = scenes[v].integrator().renderer
            rv.count_samples, rv.last_steps = True, None
            images[v] = np.array(frame())
            counts[v] = np.array(rv.last_steps)
            rv.count_samples = False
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

    loadavg = open("/proc/loadavg").read().split()[:3]
    samples = float(counts["a"].sum())
    res = {"benchmark": "review219_ab", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
           "commit": git_rev(), "load": loadavg, "b": args.b, "scene": args.scene, "rounds": args.rounds,
           "samples": samples,
           "times_s": t, "kernel_times_s": kt,
           "b_over_a": paired("b", "a", t), "b_over_a_kernel": paired("b", "a", kt),
           "a2_over_a": paired("a2", "a", t), "a2_over_a_kernel": paired("a2", "a", kt),
           "msamples_per_s": {v: samples / statistics.median(t[v]) / 1e6 for v in names},
           "image_equal": {v: bool(np.array_equal(images[v], images["a"])) for v in names},
           "counts_equal": {v: bool(np.array_equal(counts[v], counts["a"])) for v in names}}
    print(f"load {' '.join(loadavg)}, {args.scene or 'throughput'} scene, {args.rounds} rounds, b: {' '.join(args.b)}")
    rates = ", ".join(f"{v} {x:.0f}" for v, x in res["msamples_per_s"].items())
    print(f"b/a frame {res['b_over_a']:.4f} (kernel {res['b_over_a_kernel']:.4f}); A/A {res['a2_over_a']:.4f} "
          f"(kernel {res['a2_over_a_kernel']:.4f}); M samples/s {rates}; "
          f"images equal {res['image_equal']}, counts equal {res['counts_equal']}")
    save_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
