"""Single scattering with one volume: the same kernels as a baseline checkout (several volumes' shadow walk).

Renders one-volume scattering scenes with this checkout and with a baseline
(``--baseline``, e.g. /work/main), each in its own process importing a
snapshot of its tree's ``rcq`` (as benchmarks/volumes.py does), and compares
Dr.Jit's IR hashes of every JIT kernel a frame runs (kernel history): the
grid's box with a directional and a point light; the same with a constant
environment (``env_samples``); a sphere medium inside its grid (shadow rays
through the shape) with both; and a reverse-mode gradient of ``sigma_t.data``
on the box with the environment. The same hashes are the same compiled code.

    python benchmarks/scatter_kernels.py --baseline /work/main [--json results-scatter-kernels.json]

``--cost``: what the several volumes' shadow walk costs, in this checkout
alone: two scattering volumes (a cube shadowing a sphere, a directional
light and a constant sky, 128^2, 4 spp) rendered with the walk through every
volume and with a walk that sees only the sample's own volume (the table of
transitions cut to it: the same loops, no other volume entered), alternated
``--rounds`` times in one process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

from common import ROOT, add_variant, git_rev, machine, save_json
from volumes import _snapshot

CASES = ("box, lights", "box, lights + environment", "sphere, lights + environment", "box, gradient")


def _scene(shape: str, env: bool):
    import mitsuba as mi
    import numpy as np

    T = mi.ScalarTransform4f
    n = 16
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    data = (0.5 + 0.4 * np.sin(5 * x + 3 * y) * np.cos(4 * z)).astype(np.float32)
    medium = {"type": "heterogeneous", "albedo": 0.8, "scale": 2.0, "phase": {"type": "hg", "g": 0.3},
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                          "to_world": T().translate([-1, -1, -1]).scale(2)}}
    body = {"type": "cube"} if shape == "cube" else {"type": "sphere", "radius": 0.9}
    d = {"type": "scene", "integrator": {"type": "raycast", "termination": 0.0},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0.5, -4, 1], target=[0, 0, 0], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": 24, "height": 24},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "vol": {**body, "bsdf": {"type": "null"}, "interior": medium},
         "sun": {"type": "directional", "direction": [1, 0.2, -0.3], "irradiance": {"type": "rgb", "value": 2.0}},
         "lamp": {"type": "point", "position": [1.5, -1.5, 1.5], "intensity": {"type": "rgb", "value": 3.0}}}
    if env:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}}
    return mi.load_dict(d)


def _worker(variant: str) -> int:
    import drjit as dr
    import mitsuba as mi

    import rcq

    rcq.set_variant(variant)
    out = {"rcq": rcq.__file__}
    for case in CASES:
        scene = _scene("sphere" if case.startswith("sphere") else "cube", "environment" in case or "gradient" in case)
        params = mi.traverse(scene)

        def frame(case=case, scene=scene, params=params):
            if case.endswith("gradient"):
                key = "vol.interior_medium.sigma_t.data"
                dr.enable_grad(params[key])
                params.update()
                img = mi.render(scene, params, spp=1, seed=1)
                dr.backward(img)
                dr.eval(dr.grad(params[key]))
            else:
                dr.eval(mi.render(scene, spp=1, seed=1))
            dr.sync_thread()

        frame()  # compile
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()  # empties the history
        frame()
        out[case] = [k["hash"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    print("RESULT " + json.dumps(out))
    return 0


def _cost(rounds: int, variant: str) -> dict:
    import dataclasses
    import time

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    from rcq.march import scatter

    T = mi.ScalarTransform4f
    n = 16
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    data = (0.5 + 0.4 * np.sin(5 * x + 3 * y) * np.cos(4 * z)).astype(np.float32)

    def medium(cx, albedo, g):
        return {"type": "heterogeneous", "albedo": albedo, "scale": 3.0, "phase": {"type": "hg", "g": g},
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                            "to_world": T().translate([cx - 0.5, -0.5, -0.5])}}

    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at(origin=[0.3, -3.6, 0.9], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 128, "height": 128},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "sun": {"type": "directional", "direction": [1, 0.05, -0.1], "irradiance": {"type": "rgb", "value": 3.0}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}},
        "left": {"type": "cube", "to_world": T().translate([-0.6, 0, 0]).scale(0.5), "bsdf": {"type": "null"},
                 "interior": medium(-0.6, 0.7, 0.0)},
        "right": {"type": "sphere", "center": [0.6, 0, 0], "radius": 0.5, "bsdf": {"type": "null"},
                  "interior": medium(0.6, 0.9, 0.4)}})
    original = scatter.make_shadow

    def own_only(grid, dt, exit=None):
        if isinstance(exit, scatter.MediaExit):
            table = tuple((p, i if i == exit.index else -1, o if o == exit.index else -1) for p, i, o in exit.table)
            exit = dataclasses.replace(exit, table=table)
        return original(grid, dt, exit)

    def frame(walk):
        scatter.make_shadow = original if walk == "every volume" else own_only
        try:
            t0 = time.perf_counter()
            img = mi.render(scene, seed=1)
            dr.eval(img)
            dr.sync_thread()
            return time.perf_counter() - t0, float(np.array(img).mean())
        finally:
            scatter.make_shadow = original

    modes = ("every volume", "own volume only")
    for m in modes:
        frame(m)  # compile
    times = {m: [] for m in modes}
    means = {}
    for _ in range(rounds):
        for m in modes:
            t, means[m] = frame(m)
            times[m].append(t)
    ratios = [a / b for a, b in zip(times[modes[0]], times[modes[1]], strict=True)]
    return {"times": times, "image_mean": means, "ratio_per_round": ratios,
            "ratio_median": sorted(ratios)[len(ratios) // 2]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="/work/main", help="the checkout to compare with (e.g. /work/main)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cost", action="store_true", help="time the several volumes' walk instead")
    ap.add_argument("--rounds", type=int, default=5)
    add_variant(ap)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args.variant)
    if args.cost:
        res = _cost(args.rounds, args.variant)
        print(json.dumps(res, indent=1))
        if args.json:
            save_json(args.json, {"machine": machine(), "rev": git_rev(), **res})
        return 0
    tmp = tempfile.mkdtemp(prefix="rcq-scatter-kernels-")
    trees = {"new": _snapshot(ROOT, os.path.join(tmp, "new")), "baseline": _snapshot(args.baseline,
                                                                                   os.path.join(tmp, "baseline"))}
    res = {}
    for name, path in trees.items():
        env = dict(os.environ, PYTHONPATH=path)
        text = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker",
                               "--variant", args.variant], env=env, capture_output=True,
                              text=True, check=True).stdout
        res[name] = json.loads(text.split("RESULT ", 1)[1])
        assert res[name]["rcq"].startswith(path), res[name]["rcq"]
    same = {case: res["new"][case] == res["baseline"][case] for case in CASES}
    for case in CASES:
        print(f"{case:32s} kernels {len(res['new'][case]):2d} / {len(res['baseline'][case]):2d}  same: {same[case]}")
    if args.json:
        save_json(args.json, {"machine": machine(), "rev": git_rev(), "baseline": args.baseline, "same": same,
                              "kernels": {k: {c: v[c] for c in CASES} for k, v in res.items()}})
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
