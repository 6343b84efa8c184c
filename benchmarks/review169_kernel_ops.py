"""review169: the march kernel's size (Dr.Jit's ops count of the largest kernel a render launches) for scenes
without a mesh, with review161's lost crossings (rcq.march.extent.LOST_CROSSINGS) off and on, in one process.

    PYTHONPATH=. .venv/bin/python benchmarks/review169_kernel_ops.py [--variant llvm_ad_rgb]

The child renders with Dr.Jit's log at Info (each kernel's ``ops=``, written by Dr.Jit's C code to the process's
output, so the parent reads it from the child's)."""

import re
import subprocess
import sys

from common import variant_from_argv

VARIANT = variant_from_argv()

if "--child" in sys.argv:
    import rcq

    rcq.set_variant(VARIANT)
    import drjit as dr  # noqa: E402
    import mitsuba as mi  # noqa: E402
    import numpy as np  # noqa: E402

    from rcq.march import extent  # noqa: E402

    T = mi.ScalarTransform4f
    TF = {"tf": "linear", "tf_points": "0 1 1 1 0.3; 1 1 1 1 0.3"}

    def scene(shape, integ):
        g = mi.VolumeGrid(np.full((8, 8, 8, 1), 0.5, np.float32))
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", **integ},
            "sensor": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                       "sampler": {"type": "independent", "sample_count": 1},
                       "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
            "s": {"type": shape, "bsdf": {"type": "null"}, "interior": {
                "type": "heterogeneous", "sigma_t": {"type": "gridvolume", "grid": g,
                                                     "to_world": T().translate([-1, -1, -1]).scale(2)}}}})

    for lost in (False, True):
        extent.LOST_CROSSINGS = lost
        for name, shape, integ in [("sphere tf", "sphere", TF), ("sphere physical", "sphere", {}),
                                   ("cube tf", "cube", TF)]:
            sc = scene(shape, integ)
            print(f"=== LOST_CROSSINGS={lost} {name}", flush=True)
            dr.set_log_level(dr.LogLevel.Info)
            dr.eval(mi.render(sc, spp=1))
            dr.set_log_level(dr.LogLevel.Warn)
            print("=== end", flush=True)
    sys.exit(0)

out = subprocess.run([sys.executable, __file__, "--child", "--variant", VARIANT], stdout=subprocess.PIPE,
                     stderr=subprocess.STDOUT, text=True, check=True)
name, ops = None, []
for line in out.stdout.splitlines():
    if line.startswith("=== end"):
        print(f"{name}: largest kernel ops={max(ops, default=0)}")
    elif line.startswith("=== "):
        name, ops = line[4:], []
    elif (m := re.search(r"ops=(\d+)", line)) is not None:
        ops.append(int(m.group(1)))
