"""review173: the walk's kernel for scenes of spheres, capped cylinders or meshes alone, with every scene carrying
all of review161's lost crossings (rcq.march.extent.LOST_BY_SCENE = False, the code before) and with each scene's shapes
deciding which (True), in one process: the largest kernel's ops (Dr.Jit's log), whether the two images are the same
bits, and the forward render's wall time, the two settings alternated.

    PYTHONPATH=. .venv/bin/python benchmarks/review173_kernel_ops.py [--variant llvm_ad_rgb] [--reps 7]

The child renders with Dr.Jit's log at Info (each kernel's ``ops=``, written by Dr.Jit's C code to the process's
output, so the parent reads it from the child's)."""

import re
import statistics
import subprocess
import sys
import time

from common import variant_from_argv

VARIANT = variant_from_argv()
REPS = int(sys.argv[sys.argv.index("--reps") + 1]) if "--reps" in sys.argv else 7

if "--child" in sys.argv:
    import rcq

    rcq.set_variant(VARIANT)
    import drjit as dr  # noqa: E402
    import mitsuba as mi  # noqa: E402
    import numpy as np  # noqa: E402

    from rcq.march import extent  # noqa: E402

    T = mi.ScalarTransform4f
    TF = {"tf": "linear", "tf_points": "0 1 1 1 0.3; 1 1 1 1 0.3"}
    TURN = T().rotate([1, 2, 3], 30.0).scale(0.9)

    def scene(shapes, integ, size=8):
        g = mi.VolumeGrid(np.full((8, 8, 8, 1), 0.5, np.float32))
        fog = {"type": "heterogeneous", "id": "fog", "sigma_t": {
            "type": "gridvolume", "grid": g, "to_world": T().translate([-1, -1, -1]).scale(2)}}
        eye = T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])
        d = {"type": "scene", "integrator": {"type": "raycast", **integ}, "fog": fog,
             "sensor": {"type": "perspective", "to_world": eye,
                        "sampler": {"type": "independent", "sample_count": 1},
                        "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"}}}}
        for i, sh in enumerate(shapes):
            d[f"s{i}"] = {"bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}, **sh}
        return mi.load_dict(d)

    tube = T().rotate([1, 0, 0], 60.0) @ T().translate([0, 0, -0.8]) @ T().scale([0.7, 0.7, 1.6])
    caps = [{"type": "disk", "to_world": tube @ T().translate([0, 0, 1])},
            {"type": "disk", "to_world": tube, "flip_normals": True}]
    CASES = [("sphere tf", [{"type": "sphere"}], TF), ("sphere physical", [{"type": "sphere"}], {}),
             ("two spheres tf", [{"type": "sphere", "radius": 0.5, "center": [-0.4, 0, 0]},
                                 {"type": "sphere", "radius": 0.5, "center": [0.5, 0.1, 0]}], TF),
             ("capped tube tf", [{"type": "cylinder", "to_world": tube}] + caps, TF),
             ("turned cube mesh tf", [{"type": "cube", "to_world": TURN}], TF),
             ("turned cube mesh physical", [{"type": "cube", "to_world": TURN}], {})]
    for name, shapes, integ in CASES:
        imgs = {}
        for by_scene in (False, True):
            extent.LOST_BY_SCENE = by_scene
            sc = scene(shapes, integ)
            print(f"=== {name}: LOST_BY_SCENE={by_scene}", flush=True)
            dr.set_log_level(dr.LogLevel.Info)
            dr.eval(mi.render(sc, spp=1))
            dr.set_log_level(dr.LogLevel.Warn)
            print("=== end", flush=True)
            big = scene(shapes, integ, size=160)
            imgs[by_scene] = (big, np.array(mi.render(big, spp=2)))
        same = imgs[False][1].tobytes() == imgs[True][1].tobytes()
        times = {False: [], True: []}
        for _ in range(REPS):
            for by_scene in (False, True):
                extent.LOST_BY_SCENE = by_scene
                t0 = time.perf_counter()
                dr.eval(mi.render(imgs[by_scene][0], spp=2))
                times[by_scene].append(time.perf_counter() - t0)
        print(f"=== times {name}: same bits {same}; "
              + " ".join(f"{b}:" + ",".join(f"{x * 1e3:.1f}" for x in times[b]) for b in (False, True)), flush=True)
    sys.exit(0)

out = subprocess.run([sys.executable, __file__, "--child", "--variant", VARIANT, "--reps", str(REPS)],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, check=True)
name, ops = None, []
for line in out.stdout.splitlines():
    if line.startswith("=== times "):
        head, rest = line[10:].split("; ")
        t = {k: [float(x) for x in v.split(",")] for k, v in (p.split(":") for p in rest.split())}
        a, b = statistics.median(t["False"]), statistics.median(t["True"])
        print(f"{head}; render 160x160 spp 2, median of {REPS} alternated: before {a:.1f} ms, after {b:.1f} ms "
              f"(after/before {b / a:.3f})")
    elif line.startswith("=== end"):
        print(f"{name}: largest kernel ops={max(ops, default=0)}")
    elif line.startswith("=== "):
        name, ops = line[4:], []
    elif (m := re.search(r"ops=(\d+)", line)) is not None:
        ops.append(int(m.group(1)))
