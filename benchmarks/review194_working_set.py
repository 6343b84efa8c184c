"""Is the march bound by its lookups' cache misses? The same render on smaller grids at the same samples (review194).

The throughput scene (512^2, post, unshaded, the sphere density) on grids of n^3 with f = 512 / n samples per
voxel (``--grids 256,64``), or n and f given (``--grids 256:2,256:8,64:8,64:2``): at n f = 512 every grid takes
the same samples per ray with the same TF and sphere (sampled at n^3), and only the working set changes: the
256^3 float32 grid is 64 MiB, 64^3 1 MiB (a core's 2 MiB L2 holds it), 32^3 128 KiB; f apart from n says how
often a ray reaches new voxels (new cache lines). Beside each, the plain Dr.Jit march (``baseline.march_frame``)
and the lookup-only trilinear loop (``baseline.lookup_frame``) on the same grid and steps, all alternated frame by
frame in one process (each round starting with the next case). rcq's empty-space skipping is off unless
``--skipping`` (with it the coarser grids skip less: another mix of loop work). Reports ns per sample (samples
counted by the kernel in an untimed frame) and each over the first case's, as paired medians.

    python review194_working_set.py [--grids 256,128,64,32] [--rounds 9] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grids", default="256,128,64,32", help="n of each grid, or n:f (f its samples per voxel)")
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=512, help="n f, the samples across the grid")
    ap.add_argument("--skipping", action="store_true", help="rcq's empty-space skipping on (off: every grid takes "
                    "the same samples; on, coarser grids skip less)")
    add_variant(ap)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    from baseline import lookup_frame, march_frame

    import rcq
    from rcq.volume.lookup import DataLookup

    rcq.set_variant(args.variant)
    grids = [(int(g.split(":")[0]), float(g.split(":")[1]) if ":" in g else args.steps / int(g))
             for g in args.grids.split(",")]
    cases, samples = {}, {}
    for n, f in grids:
        steps = int(round(n * f))
        n = f"{n}" if steps == args.steps else f"{n}:{f:g}"
        data = sphere_density(int(n.split(":")[0]))
        integ = {"type": "raycast", "samples_per_voxel": f, "tf": "linear", "tf_points": BENCH_TF,
                 "order": "post", "interpolation": "trilinear", "shading": "none",
                 "empty_space_skipping": args.skipping}
        scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
        renderer = scene.integrator().renderer

        def frame(scene=scene):
            img = mi.render(scene, spp=1)
            dr.eval(img)
            dr.sync_thread()

        renderer.count_samples = True
        frame()
        samples[f"rcq {n}"] = float(dr.sum(renderer.last_steps)[0])
        renderer.count_samples = False
        cases[f"rcq {n}"] = frame
        cases[f"plain {n}"], samples[f"plain {n}"] = march_frame(data, args.res, steps)
        cases[f"lookup {n}"], samples[f"lookup {n}"] = lookup_frame(DataLookup(data, "float32"), args.res, steps)
    for fn in cases.values():
        fn()
    names = list(cases)
    t = {k: [] for k in names}
    for r in range(args.rounds):
        for k in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            cases[k]()
            t[k].append(time.perf_counter() - t0)
    result = {"benchmark": "review194_working_set", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "image": args.res, "steps": args.steps, "rounds": args.rounds, "cases": {}}
    print(f"{'case':12s} {'M samples':>9s} {'ns/sample':>9s} {'per sample / first':>18s}")
    for k in names:
        kind = k.split()[0]
        first = names[0].replace("rcq", kind)
        per = [x / samples[k] for x in t[k]]
        per0 = [x / samples[first] for x in t[first]]
        r = {"samples": samples[k], "ns_per_sample": statistics.median(per) * 1e9,
             "over_first_grid": statistics.median([a / b for a, b in zip(per, per0, strict=True)]), "times_s": t[k]}
        result["cases"][k] = r
        print(f"{k:12s} {samples[k] / 1e6:9.1f} {r['ns_per_sample']:9.3f} {r['over_first_grid']:18.3f}")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
