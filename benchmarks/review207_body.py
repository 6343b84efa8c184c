"""The throughput frame's march loop with one cut at a time (review207, issue 19): counted and timed.

The throughput scene (256^3, f = 2, post, unshaded, ``throughput.py``'s), each version its own cached kernel,
timed as ``throughput.py`` times it (``count_samples`` off, as a user renders; the counts from an untimed frame),
alternated frame by frame in one process (each round starts with the next version), paired medians of the
frame's time and of the march kernel's own (Dr.Jit's kernel history) over ``before``'s; ``same`` is ``now``
again (A/A). Each version's image is compared with ``before``'s bit for bit. ``--dump DIR`` writes each version's
march kernel IR there, to be counted by ``kernel_asm.py`` (LLVM 19 -O3, the march's loop).

* ``before``: every review207 switch off (the code before);
* ``now``: the switches as the code ships them; ``same``: ``now`` again; ``all``: every switch on;
* (``apron``, :data:`rcq.volume.packed.APRON`, bricks stored with their cells' far corners: removed by review219,
  no win in five A/B runs at 1.42 times the memory; ``benchmarks/review219_ab.py`` timed it)
* ``count``: only :data:`rcq.march.march.COUNT_FROM_VISITS` (the samples counted after the loop);
* ``guard``: only :data:`rcq.optics.composite.floating.GUARD_NONZERO` (the compensated sums' guard in the loop
  mask's polarity);
* ``exp``: only :data:`rcq.optics.composite.floating.EXP_NONPOSITIVE` (the exponential without its overflow case);
* ``tiled``: only :data:`rcq.renderer.TILED_COUNT_ASKED` (the tiled march evaluates the counts only where asked);
* ``all_but_X``: every switch but X; ``on_X_Y``: only X and Y.

    python review207_body.py [--rounds 11] [--res 512] [--versions before now same ...] [--dump DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

#: each switch (module, name) and its value in ``now``
SWITCHES = {"count": ("rcq.march.march", "COUNT_FROM_VISITS"),
            "guard": ("rcq.optics.composite.floating", "GUARD_NONZERO"),
            "exp": ("rcq.optics.composite.floating", "EXP_NONPOSITIVE"),
            "tiled": ("rcq.renderer", "TILED_COUNT_ASKED")}
VERSIONS = ["before", "now", "same", "all", *SWITCHES, *(f"all_but_{k}" for k in SWITCHES)]


def _defaults():
    """The switches that are on as the code ships (``now``)."""
    import importlib
    return {key for key, (mod, name) in SWITCHES.items() if getattr(importlib.import_module(mod), name)}


def _switches(on):
    import importlib
    stack = contextlib.ExitStack()
    for key, (mod, name) in SWITCHES.items():
        m = importlib.import_module(mod)
        old = getattr(m, name)
        setattr(m, name, key in on)
        stack.callback(setattr, m, name, old)
    return stack


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--f", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--versions", nargs="+", default=VERSIONS,
                    help=f"of {', '.join(VERSIONS)}, or on_X_Y... (only switches X, Y, ... on)")
    ap.add_argument("--dump", default=None, help="write each version's march kernel IR here")
    ap.add_argument("--count", action="store_true",
                    help="time with count_samples on (the counter in the loop, as review177_loop.py times it)")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": args.f, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    renderer = scene.integrator().renderer
    versions = list(dict.fromkeys(["before", *args.versions]))
    shipped = _defaults()
    ons = {v: (shipped if v in ("now", "same") else set(SWITCHES) if v == "all" else set() if v == "before"
               else set(SWITCHES) - {v[8:]} if v.startswith("all_but_")
               else set(v[3:].split("_")) - {"b16"} if v.startswith("on_") else {v}) for v in versions}
    bad = [v for v in versions if not ons[v] <= set(SWITCHES)]
    if bad:
        ap.error(f"--versions {bad}: no such switch (the switches: {', '.join(SWITCHES)})")

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    import rcq.volume.packed as packed

    @contextlib.contextmanager
    def bricks(v):  # a probe_b16 version: 16^3 bricks
        edge = 16 if "b16" in v else packed.BRICK
        old = packed.BRICK, packed._SHIFT
        packed.BRICK, packed._SHIFT = edge, edge.bit_length() - 1
        try:
            yield
        finally:
            packed.BRICK, packed._SHIFT = old

    frame()  # the grid stored, the renderer's set-up done
    grid = renderer._grid
    lookups = {}  # each version's lookup, made with its switches (the layout is the lookup's)
    for v in versions:
        with _switches(ons[v]), bricks(v):
            lk = type(grid.lookup)(np.asarray(grid.data, dtype=np.float32), "float32", wrap=grid.wrap,
                                   filter=grid.filter)
        lookups[v] = lk

    @contextlib.contextmanager
    def version(v):
        with bricks(v):
            with _version(v):
                yield

    @contextlib.contextmanager
    def _version(v):
        old = grid.lookup
        grid.lookup = lookups[v]
        with _switches(ons[v]):
            try:
                yield
            finally:
                grid.lookup = old

    def grab(path):
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            frame()
            hist = dr.kernel_history((dr.KernelType.JIT,))
        irs = [h.get("ir") for h in hist]
        irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
        irs = [ir for ir in irs if "rcq_march" in ir]
        with open(path, "w") as fh:
            fh.write(max(irs, key=len))

    images, samples, counts = {}, {}, {}
    for v in versions:
        with version(v):
            renderer.count_samples, renderer.last_steps = True, None
            images[v] = np.array(frame())
            counts[v] = np.array(renderer.last_steps)
            samples[v] = float(counts[v].sum())
            # (timed and dumped as a user renders, as throughput.py times it; --count: with the counter)
            renderer.count_samples = args.count
            if args.dump:
                grab(f"{args.dump}/{v}.ll")
    t = {v: [] for v in versions}
    kt = {v: [] for v in versions}
    for r in range(args.rounds):
        for v in versions[r % len(versions):] + versions[:r % len(versions)]:
            with version(v):
                dr.kernel_history()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                    t0 = time.perf_counter()
                    frame()
                    t[v].append(time.perf_counter() - t0)
                    hist = dr.kernel_history((dr.KernelType.JIT,))
                kt[v].append(max(h.get("execution_time", 0.0) for h in hist) / 1e3)

    def paired(a, b, t):
        return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

    load = open("/proc/loadavg").read().split()[:3]
    result = {"benchmark": "review207_body", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "variant": args.variant, "res": args.res, "rounds": args.rounds, "load": load,
              "count_samples_timed": args.count,
              "samples": samples, "times_s": t, "kernel_times_s": kt,
              "msamples_per_s": {v: samples[v] / statistics.median(t[v]) / 1e6 for v in versions},
              "time_over_before": {v: paired(v, "before", t) for v in versions},
              "kernel_time_over_before": {v: paired(v, "before", kt) for v in versions},
              "image_equal_to_before": {v: bool(np.array_equal(images[v], images["before"])) for v in versions},
              "samples_equal_to_before": {v: bool(np.array_equal(counts[v], counts["before"])) for v in versions}}
    print(f"load {' '.join(load)}")
    for v in versions:
        print(f"{v:10s} time/before {result['time_over_before'][v]:.3f} (kernel "
              f"{result['kernel_time_over_before'][v]:.3f})  {result['msamples_per_s'][v]:.0f} M samples/s  "
              f"samples {samples[v] / 1e6:.2f} M  image, counts equal {result['image_equal_to_before'][v]}, "
              f"{result['samples_equal_to_before'][v]}")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
