"""The exact compositing's pieces (review247, issue 19): what each costs in instructions and time, and what error it
guards, with the TF's points as parameters or literals (``kernel_tf``).

Versions (each a set of module switches, test-only but for ``literal``; ``--versions`` picks):

* ``exact``: as shipped; ``same``: ``exact`` again (A/A); ``literal``: ``kernel_tf="literal"`` (the same bits);
* ``naive_log``: :data:`rcq.optics.opacity.LOG1M_SERIES` off, the step's depth :math:`-\\ln(1 - a)\\,r` without the
  series for thin opacities;
* ``plain_depth``: :data:`rcq.optics.composite.floating.COMPENSATED_DEPTH` off, the depth summed without Kahan's
  compensation;
* ``plain_color``: ``COMPENSATED_COLOR`` off, the colours so summed;
* ``naive_weight``: ``WEIGHT_SERIES`` off, the weight :math:`T_k - T_{k+1}` for thin samples too;
* ``stripped``: the four together; ``stripped_literal``: and the literal TF;
* ``nolog`` (a probe, not a method: its image is another): the depth :math:`\\alpha r` (review234's): what the
  logarithm costs at all.

``--time``: the throughput scene (256^3, 512^2, f = 2, post, unshaded), each version's frame alternated in one process
(each round starts with the next version), paired medians over ``exact``; the lookup-only loop and the plain Dr.Jit
march (``baseline.py``) in the same rounds, for issue 19's ratios. ``--dump DIR``: each version's march kernel's LLVM
IR (``kernel_asm.py DIR/*.ll`` counts the loops). ``--error``: each version's march (:func:`rcq.march.march.march`)
against its float64 twin (:func:`rcq.march.march_ref.march_ref`) on the hard cases below and the throughput scene's
pixel rays: the largest |C - C_ref| and |T - T_ref| and, in fog, the relative error of the opacity 1 - T.

    PYTHONPATH=.. python review247_pieces.py [--time] [--rounds 11] [--dump DIR] [--error] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

SWITCHES = {
    "exact": {}, "same": {}, "literal": {"literal": True},
    "naive_log": {"LOG1M_SERIES": False},
    "plain_depth": {"COMPENSATED_DEPTH": False},
    "plain_color": {"COMPENSATED_COLOR": False},
    "naive_weight": {"WEIGHT_SERIES": False},
    "stripped": {"LOG1M_SERIES": False, "COMPENSATED_DEPTH": False, "COMPENSATED_COLOR": False,
                 "WEIGHT_SERIES": False},
    "stripped_literal": {"LOG1M_SERIES": False, "COMPENSATED_DEPTH": False, "COMPENSATED_COLOR": False,
                         "WEIGHT_SERIES": False, "literal": True},
    "nolog": {"nolog": True},
}
VERSIONS = list(SWITCHES)


@contextlib.contextmanager
def version(v):
    """The module switches of version ``v`` set, restored after."""
    import rcq.march.march as march
    import rcq.optics.composite.floating as floating
    import rcq.optics.opacity as opacity
    import rcq.volume.classify as classify

    where = {"LOG1M_SERIES": opacity, "COMPENSATED_DEPTH": floating, "COMPENSATED_COLOR": floating,
             "WEIGHT_SERIES": floating, "literal": classify, "nolog": march}
    saved = []
    for k, val in SWITCHES[v].items():
        mod = where[k]
        name = {"literal": "LITERAL_TF", "nolog": "neg_log1m"}.get(k, k)
        saved.append((mod, name, getattr(mod, name)))
        setattr(mod, name, (lambda a, clipped=False: a) if k == "nolog" else val)
    try:
        yield
    finally:
        for mod, name, old in reversed(saved):
            setattr(mod, name, old)


def _grid(data):
    """A Grid of ``data`` (Z, Y, X) over world [-1, 1]^3 (test_review72's)."""
    import numpy as np

    from rcq.volume.grid import Grid

    M = np.eye(4)
    M[:3, :3] *= 0.5
    M[:3, 3] = 0.5
    grid = Grid(data=np.asarray(data, np.float32), to_local=M)
    grid.store()
    return grid


def _axis_rays(rng, n):
    """Rays along +z through random (x, y) in [-0.9, 0.9]^2: a chord of 2 world units, the grid's N voxels."""
    import numpy as np

    xy = rng.uniform(-0.9, 0.9, (n, 2))
    o = np.column_stack([xy, np.full(n, -3.0)])
    d = np.tile([0.0, 0.0, 1.0], (n, 1))
    return o, d


def hard_cases(rng):
    """(name, grid, options, o, d) of the hard cases."""

    from rcq.options import RaycastOptions

    out = []
    # fog: 1e-6 an opacity a sample over 160 * 64 = 10240 samples (alpha per voxel 1 - (1 - 1e-6)^64), colours
    # varying with the value
    a_h = 1.0 - (1.0 - 1e-6) ** 64
    fog = RaycastOptions(tf="linear", tf_points=f"0 1 0 0 {a_h!r}; 1 0 0.5 1 {a_h!r}", samples_per_voxel=64.0,
                         termination=0.0)
    out.append(("fog 1e-6 x 10240, f = 64", _grid(rng.uniform(0.2, 0.8, (160, 160, 160))), fog,
                *_axis_rays(rng, 1024)))
    # near-opaque: opacities 0.9999 to 1 - 1e-6 a voxel, f = 2 (and f = 64, where a sample's is 1 - (1-a)^(1/64))
    dense = "0 1 0.2 0 0.9999; 0.5 0.2 1 0.3 0.999999; 1 0 0.3 1 0.99999"
    for f in (2.0, 64.0):
        out.append((f"near-opaque, f = {f:g}", _grid(rng.uniform(0.0, 1.0, (32, 32, 32))),
                    RaycastOptions(tf="linear", tf_points=dense, samples_per_voxel=f, termination=0.0),
                    *_axis_rays(rng, 2048)))
    # f = 64 through random data with the benchmark's TF (2048 samples), no termination
    out.append(("random, bench TF, f = 64", _grid(rng.uniform(0.0, 1.0, (32, 32, 32))),
                RaycastOptions(tf="linear", tf_points=BENCH_TF, samples_per_voxel=64.0, termination=0.0),
                *_axis_rays(rng, 2048)))
    # steps 8 opacity units long: f = 1/2 with opacities given per h/4 (f's range stops at 1/2; r = l/u = 8)
    out.append(("random, steps of 8 opacity units (f = 1/2, u = h/4)", _grid(rng.uniform(0.0, 1.0, (32, 32, 32))),
                RaycastOptions(tf="linear", tf_points="0 0 0 0 0; 0.5 1 0.5 0 0.01; 1 0 0.5 1 0.05",
                               samples_per_voxel=0.5, opacity_unit_distance=2.0 / 32 / 4, termination=0.0),
                *_axis_rays(rng, 2048)))
    return out


def errors(versions, rng, throughput_n=256, throughput_rays=4096):
    """Each version's largest errors against the float64 twin on the hard cases and the throughput scene."""
    import mitsuba as mi
    import numpy as np

    from rcq.analysis.offsets import pixel_rays
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.options import RaycastOptions
    from rcq.renderer import make_plan

    cases = hard_cases(rng)
    data = sphere_density(throughput_n)
    scene = mi.load_dict(volume_scene(data, res=512))
    o, d, _ = pixel_rays(scene)
    pick = rng.choice(len(o), throughput_rays, replace=False)
    # the throughput scene's grid: world [-1, 1]^3, as volume_scene places it
    cases.append((f"throughput scene ({throughput_n}^3, f = 2, {throughput_rays} pixel rays)", _grid(data),
                  RaycastOptions(tf="linear", tf_points=BENCH_TF, samples_per_voxel=2.0), o[pick], d[pick]))
    out = {}
    for name, grid, opts, o_, d_ in cases:
        t0 = time.perf_counter()
        C_ref, T_ref = march_ref(grid, opts, o_, d_)
        row = {"twin_s": time.perf_counter() - t0, "T_ref_range": [float(T_ref.min()), float(T_ref.max())],
               "C_ref_max": float(C_ref.max())}
        for v in versions:
            if v == "same":
                continue
            opts_v = opts.with_(kernel_tf="literal") if SWITCHES[v].get("literal") else opts
            with version(v):
                C, T, _ = march(make_plan(grid, opts_v), mi.Point3f(*o_.T.astype(np.float32)),
                                mi.Vector3f(*d_.T.astype(np.float32)), mi.Float(np.inf), True)
                C, T = np.array(C, np.float64).T, np.array(T, np.float64)
            A, A_ref = 1.0 - T, 1.0 - T_ref
            lit = A_ref > 1e-3  # (the relative error where the float32 T resolves it)
            row[v] = {"C": float(np.abs(C - C_ref).max()), "T": float(np.abs(T - T_ref).max()),
                      "A_rel": float((np.abs(A - A_ref)[lit] / A_ref[lit]).max()) if np.any(lit) else 0.0}
        out[name] = row
        print(name, f"(twin {row['twin_s']:.1f} s; T_ref {row['T_ref_range'][0]:.3g} to {row['T_ref_range'][1]:.3g})")
        for v in versions:
            if v in row:
                print(f"  {v:16s} max|C-C_ref| {row[v]['C']:.3g}  max|T-T_ref| {row[v]['T']:.3g}  "
                      f"max rel (1-T) {row[v]['A_rel']:.3g}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--versions", nargs="+", default=VERSIONS, choices=VERSIONS)
    ap.add_argument("--time", action="store_true", help="time the throughput frame, alternated")
    ap.add_argument("--dump", default=None, help="write each march kernel's LLVM IR here (for kernel_asm.py)")
    ap.add_argument("--error", action="store_true", help="errors against the float64 twin")
    ap.add_argument("--seed", type=int, default=247)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    versions = list(dict.fromkeys(["exact", *args.versions]))
    load = [open("/proc/loadavg").read().split()[:3]]
    result = {"benchmark": "review247_pieces", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "variant": args.variant, "versions": versions}
    if args.error:
        result["errors"] = errors(versions, np.random.default_rng(args.seed))
    if args.time or args.dump:
        data = sphere_density(args.n)
        integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
                 "order": "post", "interpolation": "trilinear", "shading": "none"}
        scenes = {k: mi.load_dict(volume_scene(data, res=args.res, integrator={**integ, "kernel_tf": k}))
                  for k in ("parameter", "literal")}

        def scene_of(v):
            return scenes["literal" if SWITCHES[v].get("literal") else "parameter"]

        def frame(v):
            with version(v):
                img = mi.render(scene_of(v), spp=1)
                dr.eval(img)
                dr.sync_thread()
            return img

        images, samples = {}, {}
        for v in versions:
            r = scene_of(v).integrator().renderer
            r.count_samples = True
            images[v] = np.array(frame(v))
            samples[v] = float(dr.sum(r.last_steps)[0])
            r.count_samples = False
        result["samples"] = samples
        result["image_equal_to_exact"] = {v: bool(np.array_equal(images[v], images["exact"])) for v in versions}
        result["image_max_diff_to_exact"] = {v: float(np.abs(images[v] - images["exact"]).max()) for v in versions}
        if args.dump:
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

            for v in versions:
                grab(lambda v=v: frame(v), f"{args.dump}/rcq_{v}.ll", "rcq_march")
        if args.time:
            from baseline import lookup_frame, march_frame

            from rcq.volume.lookup import DataLookup

            lookup_only, lookup_samples = lookup_frame(DataLookup(sphere_density(args.n), "float32"), args.res, 256)
            plain, base_samples = march_frame(sphere_density(128), args.res, 256)
            lookup_only()
            plain()
            runs = {v: (lambda v=v: frame(v)) for v in versions}
            runs["lookup_only"], runs["plain_march"] = lookup_only, plain
            names = list(runs)
            t = {k: [] for k in names}
            for r in range(args.rounds):
                for k in names[r % len(names):] + names[:r % len(names)]:
                    t0 = time.perf_counter()
                    runs[k]()
                    t[k].append(time.perf_counter() - t0)
                load.append(open("/proc/loadavg").read().split()[:3])

            def paired(a, b):
                return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

            result["times_s"] = t
            result["msamples_per_s"] = {v: samples[v] / statistics.median(t[v]) / 1e6 for v in versions}
            result["time_over_exact"] = {v: paired(v, "exact") for v in versions}
            result["time_per_sample_over_exact"] = {v: paired(v, "exact") * samples["exact"] / samples[v]
                                                    for v in versions}
            result["vs_lookup_only"] = {v: paired("lookup_only", v) * samples[v] / lookup_samples for v in versions}
            result["vs_plain_march"] = {v: paired("plain_march", v) * samples[v] / base_samples for v in versions}
            result["lookup_only_msamples_per_s"] = lookup_samples / statistics.median(t["lookup_only"]) / 1e6
            result["plain_march_msamples_per_s"] = base_samples / statistics.median(t["plain_march"]) / 1e6
            print(f"lookup-only {result['lookup_only_msamples_per_s']:.0f} M/s, plain march "
                  f"{result['plain_march_msamples_per_s']:.0f} M/s")
            for v in versions:
                print(f"{v:16s} time/exact {result['time_over_exact'][v]:.3f} (per sample "
                      f"{result['time_per_sample_over_exact'][v]:.3f})  {result['msamples_per_s'][v]:.0f} M/s  "
                      f"/lookup-only {result['vs_lookup_only'][v]:.2f}  /plain march {result['vs_plain_march'][v]:.2f}"
                      f"  samples {samples[v] / 1e6:.2f} M  image max diff {result['image_max_diff_to_exact'][v]:.2g}")
    result["load"] = load
    print("load", load[0], "->", load[-1])
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
