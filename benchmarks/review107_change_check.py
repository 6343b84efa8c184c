"""review107: the cost of noting what an image depends on at ``mi.render(scene, params)`` and comparing it at
``dr.backward`` (``plugins/raycast.py``: ``_image_inputs`` / ``_input_changes``), against the same loop with both
made no-ops (the code before review107 in effect), alternated in one process: render + dr.backward of the demo
scene's data gradient at RES^2, 1 spp, N rounds each; prints the medians, their ratio and the direct cost of one
``_image_inputs``.

    PYTHONPATH=. python benchmarks/review107_change_check.py [--variant llvm_ad_rgb] [res] [rounds]
"""

import sys
import time
import warnings

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import rcq.plugins.raycast as rp  # noqa: E402
import rcq.scenes  # noqa: E402
from rcq.io.scene import load_scene_with  # noqa: E402

args = [int(a) for a in sys.argv[1:] if a.isdigit()]
res, rounds = (args + [64, 9])[:2] if len(args) < 2 else args[:2]
warnings.simplefilter("ignore")
scene = load_scene_with(rcq.scenes.path("demo.xml"), {"res": str(res), "spp": "1"})
params = mi.traverse(scene)
key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
dr.enable_grad(params[key])
params.update()
real_inputs, real_changes = rp._image_inputs, rp._input_changes


def step(seed):
    img = mi.render(scene, params, seed=seed)
    dr.backward(dr.mean(img, axis=None))
    dr.eval(dr.grad(params[key]))
    dr.set_grad(params[key], 0)


for s in range(2):  # warm
    step(s)
times = {"on": [], "off": []}
for r in range(rounds):
    for which in ("on", "off"):
        rp._image_inputs = real_inputs if which == "on" else (lambda integrator, scene: {})
        rp._input_changes = real_changes if which == "on" else (lambda integrator, op, scene: [])
        t = time.perf_counter()
        step(100 + r)
        times[which].append(time.perf_counter() - t)
rp._image_inputs, rp._input_changes = real_inputs, real_changes
integ = scene.integrator()
t = time.perf_counter()
for _ in range(20):
    real_inputs(integ, scene)
one = (time.perf_counter() - t) / 20
on, off = np.median(times["on"]), np.median(times["off"])
print(f"{mi.variant()}, demo.xml {res}x{res} 1 spp, render + dr.backward, {rounds} rounds alternated: with the check "
      f"{on * 1e3:.1f} ms, without {off * 1e3:.1f} ms, ratio {on / off:.3f}; one _image_inputs {one * 1e3:.2f} ms")
