"""review200: the cost of the alpha-channel check in reverse mode (``plugins/raycast.py``'s WARN_ALPHA_GRADIENT: a
read-back of the image adjoint's A channel, films with alpha only), alternated with it off in one process: a 32^3
random grid, linear TF, an rgba film of 128^2 at 4 spp, the data's gradient of a weighted sum of all four channels.

    python benchmarks/review200_alpha_check.py [--variant llvm_ad_rgb] [--pairs 8] [--aa]
"""

import argparse
import platform
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
from common import add_variant

ap = argparse.ArgumentParser()
add_variant(ap)
ap.add_argument("--pairs", type=int, default=8)
ap.add_argument("--aa", action="store_true", help="A/A: the check on in both halves (the spread of the method)")
args = ap.parse_args()
warnings.simplefilter("ignore")
mi.set_variant(args.variant)
import rcq.plugins.raycast as rc  # noqa: E402

T = mi.ScalarTransform4f
data = np.random.default_rng(1).uniform(0, 1, (32, 32, 32, 1)).astype(np.float32)
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.8"},
    "sensor": {"type": "orthographic",
               "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([0.5, 0.5, 1]),
               "film": {"type": "hdrfilm", "width": 128, "height": 128, "rfilter": {"type": "box"},
                        "pixel_format": "rgba"},
               "sampler": {"type": "independent", "sample_count": 4}},
    "cube": {"type": "cube", "bsdf": {"type": "null"},
             "interior": {"type": "heterogeneous", "albedo": 0.0,
                          "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                      "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
params = mi.traverse(scene)
key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
dr.enable_grad(params[key])
params.update()
w = mi.TensorXf(np.random.default_rng(2).uniform(0, 1, (128, 128, 4)).astype(np.float32))


def step():
    img = mi.render(scene, params=params, spp=4, seed=1)
    dr.backward(dr.sum(img * w))
    dr.eval(dr.grad(params[key]))
    dr.sync_thread()
    dr.set_grad(params[key], 0)


for _ in range(2):
    step()
t = {True: [], False: []}
for i in range(2 * args.pairs):
    flag = i % 2 == 0
    rc.WARN_ALPHA_GRADIENT = flag or args.aa
    t0 = time.perf_counter()
    step()
    t[flag].append(time.perf_counter() - t0)
m = {k: float(np.median(v)) for k, v in t.items()}
print(f"{platform.machine()} {args.variant}: median s, check {m[True]:.4f}, no check {m[False]:.4f}, "
      f"ratio {m[True] / m[False]:.3f}")
print("check   ", [round(x, 3) for x in t[True]])
print("no check", [round(x, 3) for x in t[False]])
