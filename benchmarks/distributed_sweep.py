"""Sweeps on Dask: per-task overhead against render time, and a 200-render sweep serial, on 1 and on 2 workers.

    .venv/bin/python benchmarks/distributed_sweep.py [--quick] [--out benchmarks/results-distributed.json]

1. Overheads, on a LocalCluster of one worker process on loopback:
   * a no-op task's round trip (submit, schedule, run, result back), one at a time;
   * the scheduler's rate on many no-op tasks submitted at once (per-task overhead when pipelined);
   * the transfer of a result image (16² and 192² RGBA float32) on top of a no-op;
   * on the worker: loading the scene (once per worker) and one sweep task with the scene kept
     (the key, two renders), the work a task does;
   * on the client: writing one result (EXR, PNG, JSON record, atomically).
2. Throughput: the same 200-combination sweep (iso.xml, 16² images, 50 rates x 2 orders x 2
   shadings; each combination rendered twice, cold and warm, as the sweep does) serially, on 1 worker
   and on 2 workers, in this one run, after a warm-up sweep that fills Dr.Jit's kernel cache on disk.

The numbers feed the projection in BENCHMARKS.md ("Past one machine"). The machine is shared: the load
average is recorded before and after each part.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shutil
import sys
import tempfile
import time
import warnings

import numpy as np
from common import add_variant


def _noop(spec):
    return None


def _image(spec):
    return np.zeros((spec["res"], spec["res"], 4), np.float32)


def _load_scene(spec):
    from rcq.io.scene import load_scene_with

    t0 = time.perf_counter()
    load_scene_with(spec["scene"], spec["defs"])
    return time.perf_counter() - t0


def _timed_task(spec):
    from rcq.analysis.sweep import render_combination

    t0 = time.perf_counter()
    out = render_combination(spec)
    return time.perf_counter() - t0, out["first"], out["warm"]


def _load():
    return os.getloadavg()[0]


def overheads(quick: bool) -> dict:
    import mitsuba as mi
    from distributed import Client, LocalCluster

    import rcq.scenes
    from rcq.analysis.distribute import _on_worker
    from rcq.io import images as io

    scene = rcq.scenes.path("iso.xml")
    setup = {"variant": mi.variant(), "threads": None}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.CRITICAL)
    out = {"load_before": _load()}
    with cluster, Client(cluster) as client:
        def one(fn, spec):
            return client.submit(_on_worker, fn, setup, spec, pure=False).result()

        one(_noop, {})  # the worker's first task: variant set
        n = 30 if quick else 100
        t0 = time.perf_counter()
        for _ in range(n):
            one(_noop, {})
        out["noop_round_trip_s"] = (time.perf_counter() - t0) / n
        m = 300 if quick else 1000
        t0 = time.perf_counter()
        futures = [client.submit(_on_worker, _noop, setup, {}, pure=False) for _ in range(m)]
        client.gather(futures)
        out["noop_pipelined_s_per_task"] = (time.perf_counter() - t0) / m
        out["noop_pipelined_tasks"] = m
        del futures
        for res in (16, 192):
            t0 = time.perf_counter()
            for _ in range(n // 2):
                one(_image, {"res": res})
            out[f"image_{res}_round_trip_s"] = (time.perf_counter() - t0) / (n // 2)
            out[f"image_{res}_bytes"] = res * res * 4 * 4
        out["scene_load_on_worker_s"] = [one(_load_scene, {"scene": scene, "defs": {"res": "16"}}) for _ in range(3)]
        spec = {"scene": scene, "sha256": None, "scene_defs": {"res": "16"}, "opts": {"samples_per_voxel": 1.5},
                "spp": 1, "seed": 0, "old_key": None}
        one(_timed_task, spec)  # scene loaded and kernels compiled
        tasks = [one(_timed_task, dict(spec, opts={"samples_per_voxel": 1.0 + 0.25 * k})) for k in range(10)]
        out["task_on_worker_s"] = float(np.median([t[0] for t in tasks]))
        out["render_warm_on_worker_s"] = float(np.median([t[2] for t in tasks]))
        out["render_first_on_worker_s"] = float(np.median([t[1] for t in tasks]))
        t0 = time.perf_counter()
        for _ in range(10):
            one(_timed_task, dict(spec, opts={"samples_per_voxel": 1.25}))
        out["task_round_trip_s"] = (time.perf_counter() - t0) / 10
        # The study's image size (192²): what a task costs when the render is not tiny.
        big = dict(spec, scene_defs={"res": "192"})
        one(_timed_task, big)
        tasks = [one(_timed_task, dict(big, opts={"samples_per_voxel": 1.0 + 0.25 * k})) for k in range(4)]
        out["task_192_on_worker_s"] = float(np.median([t[0] for t in tasks]))
        out["render_192_warm_on_worker_s"] = float(np.median([t[2] for t in tasks]))
    for res in (16, 192):
        img = np.random.default_rng(0).uniform(0, 1, (res, res, 4)).astype(np.float32)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            for k in range(10):
                io.write_exr(os.path.join(tmp, f"{k}.exr"), img)
                io.write_png(os.path.join(tmp, f"{k}.png"), img)
                with io.atomic_path(os.path.join(tmp, f"{k}.json"), ".json") as p, \
                        open(p, "w", encoding="utf-8") as fh:
                    json.dump({"k": k, "key": {"x": "y" * 400}}, fh, indent=2)
            out[f"client_write_{res}_per_result_s"] = (time.perf_counter() - t0) / 10
    out["load_after"] = _load()
    return out


def throughput(quick: bool) -> dict:
    import rcq.scenes
    from rcq.analysis.sweep import run_sweep

    scene = rcq.scenes.path("iso.xml")
    rates = [str(0.5 + 0.25 * i) for i in range(12 if quick else 50)]
    params = [("samples_per_voxel", rates), ("order", ["pre", "post"]), ("shading", ["none", "phong"])]
    n = len(rates) * 4
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        def sweep(label, **kw):
            folder = os.path.join(tmp, label)
            la = _load()
            stamps = []
            t0 = time.perf_counter()
            run_sweep(scene, params, folder, defines={"res": "16"}, spp=1,
                      progress=lambda line: stamps.append(time.perf_counter()), fresh=True, **kw)
            took = time.perf_counter() - t0
            shutil.rmtree(folder)
            # Until the last result is written (checks, cluster start, renders): what workers can speed up;
            # the rest (difference images, tables, the contact sheet) is the client's, the same in every mode.
            renders = stamps[-1] - t0
            print(f"  {label}: {n} renders in {took:.1f} s, of which {renders:.1f} s until the last result "
                  f"({n / renders:.2f} renders/s; load {la:.1f})", flush=True)
            return {"seconds": took, "until_last_result_s": renders, "renders_per_s": n / renders,
                    "first_result_s": stamps[0] - t0, "load_before": la}

        sweep("warm-up (fills the kernel cache on disk)")
        for label, kw in (("serial", {}), ("1 worker", {"workers": 1}), ("2 workers", {"workers": 2}),
                          ("serial again", {}), ("2 workers again", {"workers": 2})):
            runs[label] = sweep(label, **kw)
    return {"renders": n, "image": "16x16, spp 1", "runs": runs}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results-distributed.json"))
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import importlib.metadata

    import dask

    res = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
                      f"(shared with other work)", "python": sys.version.split()[0],
           "dask": dask.__version__, "distributed": importlib.metadata.version("distributed"),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "quick": args.quick}
    print("overheads (1 worker, loopback) ...", flush=True)
    res["overheads"] = overheads(args.quick)
    print(json.dumps(res["overheads"], indent=1), flush=True)
    print("throughput ...", flush=True)
    res["throughput"] = throughput(args.quick)
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump(res, fh, indent=1)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
