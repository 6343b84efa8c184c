"""The cost of a sample (review234, issue 19): the throughput loop against the plain march's and the lookup-only loop's,
counted in instructions, and the TF's control points as literals timed against opaque ones.

The throughput scene (256^3, f = 2, post, unshaded, 512^2, ``throughput.py``'s). ``--dump DIR`` writes the LLVM IR of
rcq's march kernel for each version, of the plain Dr.Jit march (``baseline.py``, 128^3, 256 steps), of the lookup-only
trilinear loop (main's row lookup, ``throughput.py``'s yardstick) and of the same loop over the bricked lookup; then
``kernel_asm.py DIR/*.ll`` counts each loop's x86 (LLVM 19 -O3). Versions:

* ``opaque``: as shipped (:data:`rcq.volume.classify.LITERAL_TF` off); ``same``: ``opaque`` again (A/A);
* ``literal``: the TF's control points as kernel literals (the same bits);
* probes, with ``--probes`` (their images differ, so do their sample counts: timed per sample, the frame's time over
  its samples against ``opaque``'s, which holds the frame's fixed part, about a fifth, too): ``notf``, the TF's
  segment search replaced by a line (colour (v, v/2, v/4), opacity v/10): what the select chain costs; ``nolog``,
  the optical depth ``alpha * r`` instead of ``-ln(1 - alpha) r``: what the logarithm costs.

Timed as ``throughput.py`` times a frame (``count_samples`` off), alternated frame by frame in one process (each round
starts with the next version), paired medians over ``opaque``'s; each version's image and per-ray counts are compared
with ``opaque``'s bit for bit.

    python review234_body.py [--rounds 21] [--versions opaque same literal] [--dump DIR] [--probes] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

VERSIONS = ["opaque", "same", "literal"]
PROBES = ["notf", "nolog"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--f", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=21)
    ap.add_argument("--versions", nargs="+", default=VERSIONS, choices=VERSIONS)
    ap.add_argument("--dump", default=None, help="write each kernel's LLVM IR here (for kernel_asm.py)")
    ap.add_argument("--probes", action="store_true", help="also count and time the probes (notf, nolog)")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    import rcq.march.march as march
    import rcq.optics.transfer as transfer
    import rcq.volume.classify as classify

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

    @contextlib.contextmanager
    def patched(obj, name, value):
        old = getattr(obj, name)
        setattr(obj, name, value)
        try:
            yield
        finally:
            setattr(obj, name, old)

    def version(v):
        if v == "literal":
            return patched(classify, "LITERAL_TF", True)
        if v == "notf":
            return patched(transfer.LinearTF, "eval", lambda self, x, finite=False, literal=False: (
                mi.Color3f(x, 0.5 * x, 0.25 * x), 0.1 * x))
        if v == "nolog":
            return patched(march, "neg_log1m", lambda a, clipped=False: a)
        return patched(classify, "LITERAL_TF", False)

    def grab(fn, path, key=None):
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            fn()
            hist = dr.kernel_history((dr.KernelType.JIT,))
        irs = [h.get("ir") for h in hist]
        irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
        irs = [ir for ir in irs if key is None or key in ir]
        with open(path, "w") as fh:
            fh.write(max(irs, key=len))

    versions = list(dict.fromkeys(["opaque", *args.versions, *(PROBES if args.probes else [])]))
    images, counts, samples = {}, {}, {}
    for v in versions:
        with version(v):
            renderer.count_samples, renderer.last_steps = True, None
            images[v] = np.array(frame())
            counts[v] = np.array(renderer.last_steps)
            samples[v] = float(counts[v].sum())
            renderer.count_samples = False
            if args.dump:
                grab(frame, f"{args.dump}/rcq_{v}.ll", "rcq_march")
    if args.dump:
        from baseline import lookup_frame, march_frame

        from rcq.volume.lookup import DataLookup
        from rcq.volume.packed import PackedLookup

        for name, fn in (("plain_march", march_frame(sphere_density(128), args.res, 256)[0]),
                         ("lookup_only", lookup_frame(DataLookup(sphere_density(args.n), "float32"), args.res, 256)[0]),
                         ("lookup_only_bricked", lookup_frame(PackedLookup(sphere_density(args.n), "float32"),
                                                              args.res, 256)[0])):
            fn()
            grab(fn, f"{args.dump}/{name}.ll")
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
    result = {"benchmark": "review234_body", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "variant": args.variant, "res": args.res, "rounds": args.rounds, "load": load,
              "samples": samples, "times_s": t, "kernel_times_s": kt,
              "msamples_per_s": {v: samples[v] / statistics.median(t[v]) / 1e6 for v in versions},
              "time_over_opaque": {v: paired(v, "opaque", t) for v in versions},
              "kernel_time_over_opaque": {v: paired(v, "opaque", kt) for v in versions},
              "time_per_sample_over_opaque": {v: paired(v, "opaque", t) * samples["opaque"] / samples[v]
                                              for v in versions},
              "image_equal_to_opaque": {v: bool(np.array_equal(images[v], images["opaque"])) for v in images},
              "samples_equal_to_opaque": {v: bool(np.array_equal(counts[v], counts["opaque"])) for v in counts}}
    print(f"load {' '.join(load)}")
    for v in versions:
        print(f"{v:8s} time/opaque {result['time_over_opaque'][v]:.3f} (per sample "
              f"{result['time_per_sample_over_opaque'][v]:.3f}; kernel "
              f"{result['kernel_time_over_opaque'][v]:.3f})  {result['msamples_per_s'][v]:.0f} M samples/s  "
              f"samples {samples[v] / 1e6:.2f} M  image, counts equal {result['image_equal_to_opaque'][v]}, "
              f"{result['samples_equal_to_opaque'][v]}")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
