"""review105: the cost of render_forward setting the parameters' tangents again after its dr.forward_to.

Run once per checkout, alternating the checkouts (the code before and after), each process timing the same
forward derivative (``dr.set_grad``, ``mi.render``, ``dr.forward_to``, evaluated) of a 64^2 view of a 32^3
grid in physical mode and under a post-classified linear TF's opacities:

    for i in 1 2 3; do for tree in OLD NEW; do
        PYTHONPATH=$tree python benchmarks/review105_forward_tangents.py; done; done

Prints one line: the median of 7 warm derivatives (after 2 to compile) per case, in ms.
"""

from __future__ import annotations

import statistics
import sys
import time

sys.path.insert(0, __import__("os").path.dirname(__file__))
from common import variant_from_argv  # noqa: E402

import rcq  # noqa: E402

rcq.set_variant(variant_from_argv())

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

T = mi.ScalarTransform4f
PTS = "0 0 0 0 0; 0.35 0.9 0.4 0.1 0.3; 1 0.95 0.9 0.2 0.6"


def scene(integ):
    data = np.random.default_rng(1).uniform(0, 1, (32, 32, 32)).astype(np.float32)
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", **integ},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.6, 0.8, 4.0], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


def median_ms(sc, suffix):
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith(suffix))
    times = []
    for i in range(9):
        dr.enable_grad(params[key])
        params.update()
        dr.set_grad(params[key], 1.0)
        t0 = time.perf_counter()
        img = mi.render(sc, params, seed=i)
        dr.forward_to(img)
        dr.eval(dr.grad(img))
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
        dr.disable_grad(params[key])
    return 1e3 * statistics.median(times[2:])


cases = {"physical data": ({}, "sigma_t.data"), "post TF alpha": ({"tf": "linear", "tf_points": PTS},
                                                                  "tf_points_alpha")}
print(rcq.__file__.split("/rcq/")[0], " ".join(f"{name}: {median_ms(scene(i), k):.1f} ms"
                                                for name, (i, k) in cases.items()))
