"""The throughput frame split into its fixed part and its per-sample part (review219, issue 19).

The throughput scene (256^3, 512^2, post, unshaded, ``throughput.py``'s) rendered at several sampling rates f with
the same rays (the same camera, no jitter), each rate its own scene and cached kernel, alternated frame by frame
in one process (each round starts with the next rate). Per frame: the wall time, and each kernel's own time from
Dr.Jit's kernel history (the march kernel is the one whose IR names ``rcq_march``; the rest are the camera's,
the film's and the set-up's). A least-squares line of the medians over the samples taken (counted in an untimed
frame) gives the fixed part (its intercept: ray set-up, box test, block walk, gap jump, launches, film) and the
per-sample cost (its slope). Beside it, the plain Dr.Jit march (``baseline.py``, 128^3 as ``throughput.py``
times it) at 128 f steps over the same rounds, fitted the same way, and the lookup-only trilinear loop at 256
steps.

    python review219_split.py [--rounds 9] [--fs 1 2 4 8] [--json out.json] [--set rcq.volume.packed.APRON=True]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time

from baseline import lookup_frame, march_frame
from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def _fit(xs, ys):
    """Least-squares ``(intercept, slope)`` of ys over xs."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx
    return my - slope * mx, slope


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--fs", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--probes", action="store_true",
                    help="also the frame at f = 2 with no sample taken (segments.count 0: the fixed part measured, "
                         "not fitted), with skipping off, and both")
    ap.add_argument("--set", nargs="*", default=[], help="module.NAME=True/False switches set before the render")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    for s in args.set:
        name, val = s.split("=")
        mod, attr = name.rsplit(".", 1)
        setattr(importlib.import_module(mod), attr, {"True": True, "False": False}.get(val, val))
    data = sphere_density(args.n)
    scenes = {}
    for f in args.fs:
        integ = {"type": "raycast", "samples_per_voxel": f, "tf": "linear", "tf_points": BENCH_TF,
                 "order": "post", "interpolation": "trilinear", "shading": "none"}
        scenes[f] = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))

    f2 = 2.0 if 2.0 in args.fs else args.fs[0]
    if args.probes:
        integ = {"type": "raycast", "samples_per_voxel": f2, "tf": "linear", "tf_points": BENCH_TF,
                 "order": "post", "interpolation": "trilinear", "shading": "none", "empty_space_skipping": False}
        scenes["noskip"] = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    import rcq.march.segments as segments
    count = segments.count

    def no_samples(t0, t1, dt, offset=0.0, xp=dr):  # (probe) every ray's interval in no segment
        return xp.minimum(count(t0, t1, dt, offset, xp), dr.opaque(mi.Float, 0.0) if xp is dr else 0.0)

    def frame(f, probe=None):
        key = "noskip" if probe in ("noskip", "noskip_noloop") else f
        if probe in ("noloop", "noskip_noloop"):
            segments.count = no_samples
        try:
            img = mi.render(scenes[key], spp=1)
            dr.eval(img)
            dr.sync_thread()
        finally:
            segments.count = count

    samples = {}
    for f in args.fs:
        r = scenes[f].integrator().renderer
        r.count_samples = True
        frame(f)
        samples[f] = float(dr.sum(r.last_steps)[0])
        r.count_samples = False
        frame(f)
    plains, plain_samples = {}, {}
    for f in args.fs:
        plains[f], plain_samples[f] = march_frame(sphere_density(128), args.res, int(round(128 * f)))
        plains[f]()
    from rcq.volume.lookup import DataLookup
    lookup_only, lookup_samples = lookup_frame(DataLookup(sphere_density(args.n), "float32"), args.res, 256)
    lookup_only()

    probes = ["noloop", "noskip", "noskip_noloop"] if args.probes else []
    for pr in probes:
        frame(f2, pr)
    if args.probes:
        r = scenes["noskip"].integrator().renderer
        r.count_samples = True
        frame(f2, "noskip")
        samples["noskip"] = float(dr.sum(r.last_steps)[0])
        r.count_samples = False
    runs = ([("rcq", f) for f in args.fs] + [(pr, f2) for pr in probes] + [("plain", f) for f in args.fs]
            + [("lookup", 0.0)])
    wall = {k: [] for k in runs}
    kern = {k: [] for k in runs}
    march_k = {k: [] for k in runs}
    parts = {k: [] for k in runs}  # per frame: [(kernel size, ops, ms)] in launch order
    for r in range(args.rounds):
        for k in runs[r % len(runs):] + runs[:r % len(runs)]:
            dr.kernel_history()
            with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                t0 = time.perf_counter()
                if k[0] == "rcq":
                    frame(k[1])
                elif k[0] in probes:
                    frame(k[1], k[0])
                elif k[0] == "plain":
                    plains[k[1]]()
                else:
                    lookup_only()
                wall[k].append(time.perf_counter() - t0)
                hist = dr.kernel_history((dr.KernelType.JIT,))
            ms = [h.get("execution_time", 0.0) for h in hist]
            kern[k].append(sum(ms) / 1e3)
            march_k[k].append(max(ms) / 1e3)
            parts[k].append([(int(h.get("size", 0)), int(h.get("operation_count", 0)), h.get("execution_time", 0.0))
                             for h in hist])

    def paired(a, b, t):
        return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

    med = {k: statistics.median(v) for k, v in wall.items()}
    medk = {k: statistics.median(v) for k, v in kern.items()}
    medm = {k: statistics.median(v) for k, v in march_k.items()}
    xs = [samples[f] for f in args.fs]
    fit_wall = _fit(xs, [med[("rcq", f)] for f in args.fs])
    fit_kern = _fit(xs, [medk[("rcq", f)] for f in args.fs])
    fit_march = _fit(xs, [medm[("rcq", f)] for f in args.fs])
    fit_plain = _fit([plain_samples[f] for f in args.fs], [med[("plain", f)] for f in args.fs])
    load = open("/proc/loadavg").read().split()[:3]
    print(f"load {' '.join(load)}, {args.rounds} rounds")
    for f in args.fs:
        k = ("rcq", f)
        others = statistics.median([sum(p[2] for p in fr) - max(p[2] for p in fr) for fr in parts[k]])
        print(f"rcq f={f:g}: {samples[f] / 1e6:6.2f} M samples, frame {med[k] * 1e3:6.1f} ms, kernels "
              f"{medk[k] * 1e3:6.1f} ms (march {medm[k] * 1e3:6.1f}, others {others:5.2f}; "
              f"{len(parts[k][-1])} kernels), {samples[f] / med[k] / 1e6:5.0f} M samples/s; plain march "
              f"{plain_samples[f] / 1e6:6.2f} M samples {med[('plain', f)] * 1e3:6.1f} ms "
              f"{plain_samples[f] / med[('plain', f)] / 1e6:5.0f} M samples/s")
    print("rcq kernels of the last f's last frame (size, ops, ms):", parts[("rcq", args.fs[-1])][-1])
    ns = {"rcq_frame": fit_wall[1] * 1e9, "rcq_kernels": fit_kern[1] * 1e9, "rcq_march_kernel": fit_march[1] * 1e9,
          "plain_march": fit_plain[1] * 1e9,
          "lookup_only": med[("lookup", 0.0)] / lookup_samples * 1e9}
    fixed = {"rcq_frame_ms": fit_wall[0] * 1e3, "rcq_kernels_ms": fit_kern[0] * 1e3,
             "rcq_march_kernel_ms": fit_march[0] * 1e3, "plain_march_ms": fit_plain[0] * 1e3}
    print("fixed part (intercept, ms):", {k: round(v, 2) for k, v in fixed.items()})
    print("per-sample cost (slope, ns a sample):", {k: round(v, 3) for k, v in ns.items()})
    for pr in probes:
        k = (pr, f2)
        print(f"probe {pr} (f={f2:g}): frame {med[k] * 1e3:6.1f} ms, kernels {medk[k] * 1e3:6.1f} ms (march "
              f"{medm[k] * 1e3:6.1f}); over the full frame {paired(k, ('rcq', f2), wall):.3f} (kernels "
              f"{paired(k, ('rcq', f2), kern):.3f}, march {paired(k, ('rcq', f2), march_k):.3f})"
              + (f", {samples['noskip'] / 1e6:.2f} M samples" if pr == "noskip" else ""))
    if args.probes:
        fixed_meas = paired(("noloop", f2), ("rcq", f2), wall)
        per = (1.0 - fixed_meas) * med[("rcq", f2)] / samples[f2]
        plain_ns = med[("plain", f2)] / plain_samples[f2]
        print(f"measured at f={f2:g}: the fixed part (no samples) {fixed_meas:.3f} of the frame; the rest "
              f"{per * 1e9:.2f} ns a sample against the plain march's {plain_ns * 1e9:.2f} (its whole frame): "
              f"ratio {plain_ns / per:.3f} (rcq's per-sample rate over the plain march's)")
    share = fit_wall[0] / med[("rcq", f2)]
    print(f"at f={f2:g}: the fixed part is {share:.3f} of the frame; per-sample slope over the plain march's "
          f"{ns['rcq_frame'] / ns['plain_march']:.3f}; without the fixed part rcq would be "
          f"{ns['plain_march'] / ns['rcq_frame']:.3f} of the plain march's rate (with it "
          f"{(plain_samples[f2] / med[('plain', f2)]) / (samples[f2] / med[('rcq', f2)]):.3f}: "
          "plain over rcq time a sample)")
    save_json(args.json, {"benchmark": "review219_split", "date": time.strftime("%Y-%m-%d %H:%M"),
                          "machine": machine(), "commit": git_rev(), "load": load, "set": args.set,
                          "rounds": args.rounds, "fs": args.fs, "samples": {str(f): v for f, v in samples.items()},
                          "plain_samples": {str(f): plain_samples[f] for f in args.fs},
                          "wall_s": {f"{a}:{b:g}": v for (a, b), v in wall.items()},
                          "kernels_s": {f"{a}:{b:g}": v for (a, b), v in kern.items()},
                          "march_kernel_s": {f"{a}:{b:g}": v for (a, b), v in march_k.items()},
                          "kernel_parts_last": {f"{a}:{b:g}": v[-1] for (a, b), v in parts.items()},
                          "fixed_ms": fixed, "ns_per_sample": ns})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
