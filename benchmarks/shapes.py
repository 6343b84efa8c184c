"""What the medium's shape costs: the throughput scene held by a cube (the grid's box), a sphere and a torus mesh.

The cube on the grid's box takes the box path (no ray tracing); other shapes
find each ray's pieces inside the shape with Mitsuba's ray intersection
(two walks: one counts the pieces, one keeps them). All three render in one
process, alternately, so that the ratios are of the same machine state.

    python benchmarks/shapes.py [--n 256] [--res 512] [--frames 4] [--json results-shapes.json]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi

    import rcq
    from rcq.scenes import generate

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    folder = tempfile.mkdtemp(prefix="rcq-shapes-")
    shapes = {"cube (grid box)": {"type": "cube"},
              "sphere around the box (r = 1.8: the same medium as the cube)": {"type": "sphere", "radius": 1.8},
              "sphere in the box (r = 1)": {"type": "sphere", "radius": 1.0},
              "torus mesh (27,648 triangles)": {"type": "obj",
                                                "filename": generate.torus_obj(os.path.join(folder, "torus.obj"),
                                                                                    R=0.65, r=0.3, n=96, m=48,
                                                                                    axis="y")}}
    scenes = {}
    for name, shape in shapes.items():
        d = volume_scene(data, res=args.res, integrator=dict(integ))
        d["cube"].update({k: v for k, v in shape.items()})
        if shape["type"] != "cube":
            d["cube"].pop("to_world", None)
        scenes[name] = mi.load_dict(d)

    def frame(scene):
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()

    import time

    times = {name: [] for name in scenes}
    for scene in scenes.values():
        frame(scene)  # compile
    for _ in range(args.frames):
        for name, scene in scenes.items():
            t0 = time.perf_counter()
            frame(scene)
            times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["cube (grid box)"])
    rows = [{"shape": name, "seconds": statistics.median(t), "ratio": statistics.median(t) / base}
            for name, t in times.items()]
    for r in rows:
        print(f"{r['shape']:62s} {r['seconds']:.3f} s/frame  x{r['ratio']:.2f}")
    save_json(args.json, {"machine": machine(), "commit": git_rev(), "n": args.n, "res": args.res, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
