"""review106: what a user pays in one process besides the march kernel.

Measured, in this order, in one process: ``mi.load_file`` of each bundled scene (first and second load); the
demo's first frame against its warm frames (512², 4 spp); a ``params.update()`` of a TF point, then of
``samples_per_voxel``, each followed by renders; for every frame the JIT kernels launched and how each was
had (compiled now, read from Dr.Jit's disk cache, or reused in memory) from Dr.Jit's kernel history, and the
frame's wall time against its kernels' execution time; a cProfile of warm frames (the Python functions that
cost most besides waiting for the kernel); a 256³ NIfTI (written here, int16) prepared as ``rcq render
scan.nii.gz`` does and rendered at 512² (first and warm frames).

    python review106_costs.py [--frames 5] [--variant llvm_ad_rgb] [--json results-review106-costs.json]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import sys
import tempfile
import time

from common import add_variant


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--json", default="results-review106-costs.json")
    add_variant(ap)
    a = ap.parse_args()
    t0 = time.perf_counter()
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq
    import rcq.scenes

    rcq.set_variant(a.variant)
    out = {"import_and_variant_s": time.perf_counter() - t0, "variant": a.variant,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    loads = {}
    for name in ("demo", "iso", "fog", "layers", "selfocc", "absorb", "scatter", "mni"):
        times = []
        for _ in range(2):
            t = time.perf_counter()
            try:
                mi.load_file(rcq.scenes.path(name + ".xml"))
            except Exception as exc:  # noqa: BLE001 - mni needs nilearn's data: said, not measured
                times = repr(exc)[:80]
                break
            times.append(time.perf_counter() - t)
        loads[name] = times
    out["load_file_s"] = loads
    print("load_file (first, second):", {k: [round(x, 4) for x in v] if isinstance(v, list) else v
                                         for k, v in loads.items()})

    dr.set_flag(dr.JitFlag.KernelHistory, True)

    def frame(scene, **kw):
        dr.kernel_history()  # cleared
        t = time.perf_counter()
        img = np.array(mi.render(scene, **kw))
        wall = time.perf_counter() - t
        jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
        return img, {"wall_s": wall, "kernels": len(jit),
                     "compiled": sum(1 for k in jit if not k["cache_hit"]),
                     "from_disk": sum(1 for k in jit if k["cache_hit"] and k["cache_disk"]),
                     "reused": sum(1 for k in jit if k["cache_hit"] and not k["cache_disk"]),
                     "kernel_s": sum(k["execution_time"] for k in jit) / 1e3,
                     "hashes": sorted(k["hash"] for k in jit)}

    def show(label, f):
        print(f"{label:28s} wall {f['wall_s']:.3f} s  kernels {f['kernels']} (compiled {f['compiled']}, "
              f"disk {f['from_disk']}, reused {f['reused']})  kernel time {f['kernel_s']:.3f} s  "
              f"outside {f['wall_s'] - f['kernel_s']:.3f} s")

    t = time.perf_counter()
    scene = mi.load_file(rcq.scenes.path("demo.xml"))
    out["demo_load_s"] = time.perf_counter() - t
    frames = []
    for i in range(1 + a.frames):
        img, f = frame(scene)
        frames.append(f)
        show("demo frame %d" % i, f)
    warm = frames[1:]
    out["demo_first"] = frames[0]
    out["demo_warm_median_s"] = statistics.median(f["wall_s"] for f in warm)
    out["demo_warm_outside_median_s"] = statistics.median(f["wall_s"] - f["kernel_s"] for f in warm)
    params = mi.traverse(scene)
    alpha = np.array(params["integrator.tf_points_alpha"])
    alpha[2] = 0.25
    params["integrator.tf_points_alpha"] = mi.Float(alpha)
    t = time.perf_counter()
    params.update()
    out["tf_update_s"] = time.perf_counter() - t
    tf = []
    for i in range(2):
        _, f = frame(scene)
        tf.append(f)
        show("after TF update %d" % i, f)
    params["integrator.samples_per_voxel"] = 4.0
    t = time.perf_counter()
    params.update()
    out["spv_update_s"] = time.perf_counter() - t
    spv = []
    for i in range(2):
        _, f = frame(scene)
        spv.append(f)
        show("after f=4 update %d" % i, f)
    out["tf_frames"], out["spv_frames"] = tf, spv
    out["same_kernels_after_updates"] = all(f["hashes"] == warm[0]["hashes"] for f in tf + spv)
    print("the same kernel hashes after both updates as before them:", out["same_kernels_after_updates"])

    pr = cProfile.Profile()
    pr.enable()
    for _ in range(a.frames):
        frame(scene)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(12)
    out["warm_profile"] = s.getvalue()
    print(s.getvalue())

    import nibabel as nib

    from rcq.scan import render as scan_render
    from rcq.scan.scene import load_scene

    tmp = tempfile.mkdtemp(prefix="r106-")
    z, y, x = np.mgrid[-1:1:256j, -1:1:256j, -1:1:256j]
    r2 = x * x + y * y + z * z
    vol = (1000 * np.exp(-4 * r2) * (1 + 0.3 * np.sin(12 * x))).astype(np.int16)
    path = os.path.join(tmp, "vol256.nii.gz")
    nib.save(nib.Nifti1Image(vol, np.diag([0.8, 0.8, 0.8, 1])), path)
    t = time.perf_counter()
    prep = scan_render.prepare(path, res=512)
    out["nifti_prepare_s"] = time.perf_counter() - t
    t = time.perf_counter()
    sc = load_scene(prep.scan, prep.tf, prep.settings)
    out["nifti_load_scene_s"] = time.perf_counter() - t
    nf = []
    for i in range(3):
        _, f = frame(sc)
        nf.append(f)
        show("NIfTI 256³ at 512² %d" % i, f)
    out["nifti_frames"] = nf
    print(f"NIfTI prepare (read, preset) {out['nifti_prepare_s']:.3f} s, scene {out['nifti_load_scene_s']:.3f} s")
    with open(a.json, "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    sys.exit(main())
