"""Several volumes: the one-volume box path against a baseline checkout, and what a second volume costs.

The throughput scene (the grid's box = the cube, linear TF) is rendered by
this checkout and by a baseline checkout (``--baseline``, e.g. /work/main),
each in its own process, alternately (``--rounds`` times each), so that the
ratio is of the same machine state. Each process copies nothing: it imports
a snapshot of its tree's ``rcq`` (with ``plugins`` and ``scenes`` placed as
``rcq.plugins`` and ``rcq.scenes``) taken at the start. Then, in this
checkout, the same grid split into two volumes side by side (each half its
own cube and grid, with a gap of one voxel) against the one volume. The
kernels each one-volume frame runs are compared by Dr.Jit's hash of their IR
(kernel history): the same hashes mean the same compiled code, so that any
difference in time is the machine's.

    python benchmarks/volumes.py --baseline /work/main [--n 128] [--res 256] [--frames 4] [--rounds 3]
        [--json results-volumes.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

from common import BENCH_TF, ROOT, add_variant, git_rev, machine, save_json, sphere_density, volume_scene


def _snapshot(tree: str, into: str) -> str:
    """``tree``'s rcq as an importable folder (what the editable install maps)."""
    os.makedirs(into)
    shutil.copytree(os.path.join(tree, "rcq"), os.path.join(into, "rcq"))
    shutil.copytree(os.path.join(tree, "plugins"), os.path.join(into, "rcq", "plugins"))
    shutil.copytree(os.path.join(tree, "scenes"), os.path.join(into, "rcq", "scenes"))
    return into


def _two_volumes(data, res, integ):
    """The grid cut along x into two halves, each its own cube and grid, one voxel apart."""
    import mitsuba as mi

    T = mi.ScalarTransform4f()
    d = volume_scene(data, res=res, integrator=integ)
    cube = d.pop("cube")
    n = data.shape[2]
    h = 2.0 / n
    halves = {"left": (data[:, :, : n // 2], -1.0), "right": (data[:, :, n // 2:], h)}
    for name, (part, x0) in halves.items():
        w = part.shape[2] * h
        vol = json.loads(json.dumps({k: v for k, v in cube.items() if k != "interior"}))
        vol["to_world"] = T.translate([x0 + w / 2 - h / 2, 0, 0]).scale([w / 2, 1, 1])
        med = dict(cube["interior"])
        med["sigma_t"] = {"type": "gridvolume", "data": mi.TensorXf(part.copy()[..., None]),
                          "to_world": T.translate([x0 - h / 2, -1, -1]).scale([w, 2, 2])}
        vol["interior"] = med
        d[name] = vol
    return d


def _worker(args) -> int:
    import time

    import drjit as dr
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}
    scenes = {"one": mi.load_dict(volume_scene(data, res=args.res, integrator=dict(integ)))}
    if args.worker == "both":
        scenes["two"] = mi.load_dict(_two_volumes(data, args.res, dict(integ)))
    out = {"rcq": rcq.__file__}
    for name, scene in scenes.items():
        img = mi.render(scene, spp=1)  # compile
        dr.eval(img)
        times = []
        for _ in range(args.frames):
            t0 = time.perf_counter()
            img = mi.render(scene, spp=1)
            dr.eval(img)
            dr.sync_thread()
            times.append(time.perf_counter() - t0)
        out[name] = times
        # the kernels of one more frame, by Dr.Jit's hash of their IR: the same hash is the same code
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()  # empties the history
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        out[name + "_kernels"] = [k["hash"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    print("RESULT " + json.dumps(out))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default=None, help="the checkout to compare with (e.g. /work/main)")
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    add_variant(ap)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)

    tmp = tempfile.mkdtemp(prefix="rcq-volumes-")
    trees = {"new": _snapshot(ROOT, os.path.join(tmp, "new"))}
    if args.baseline:
        trees["baseline"] = _snapshot(args.baseline, os.path.join(tmp, "baseline"))
    times = {"new": [], "baseline": [], "two": []}
    kernels = {}
    here = os.path.abspath(__file__)
    for _ in range(args.rounds):
        for name, path in trees.items():
            env = dict(os.environ, PYTHONPATH=path)
            cmd = [sys.executable, here, "--worker", "both" if name == "new" else "one", "--n", str(args.n),
                   "--res", str(args.res), "--frames", str(args.frames), "--variant", args.variant]
            text = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
            res = json.loads(text.split("RESULT ", 1)[1])
            assert res["rcq"].startswith(path), res["rcq"]  # the snapshot, not the editable install
            times[name] += res["one"]
            kernels[name] = res["one_kernels"]
            if "two" in res:
                times["two"] += res["two"]
    med = {k: statistics.median(v) for k, v in times.items() if v}
    rows = {"one volume (this checkout)": med["new"], "two volumes, halves (this checkout)": med["two"]}
    if "baseline" in med:
        rows["one volume (baseline)"] = med["baseline"]
    for k, v in rows.items():
        print(f"{k:40s} {v:.3f} s/frame")
    if "baseline" in med:
        print(f"this / baseline, one volume: {med['new'] / med['baseline']:.3f}")
        same = kernels["new"] == kernels["baseline"]
        print(f"one volume: the same kernels as the baseline (Dr.Jit's IR hashes): {same}")
    print(f"two volumes / one: {med['two'] / med['new']:.3f}")
    save_json(args.json, {"machine": machine(), "commit": git_rev(), "n": args.n, "res": args.res,
                          "frames": args.frames, "rounds": args.rounds, "seconds": med, "raw": times,
                          "kernels": kernels})
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
