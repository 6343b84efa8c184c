"""review293 (a reader of the session's merged code): a gradient through an `irradiancemeter` raised Mitsuba's raw
``RuntimeError: Endpoint::sample_ray(): not implemented!`` where Mitsuba's `prb` gives it (9.42 on the reader's
scene). An irradiancemeter sits on a shape, which counts as an opaque surface, so the gradient's check whether the
camera sees a surface (:func:`rcq.march.surfaces.seen_by_camera`) always ran, and it called ``sensor.sample_ray``,
which the irradiancemeter does not implement (Mitsuba's own ``sample_rays`` calls ``sample_ray_differential``).
Now that check calls ``sample_ray_differential``; the gradient runs and matches a central difference of the render.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f


def _scene():
    """A 6^3 blob of sigma_t in the cube [-0.8, 0.8]^3 under a constant sky, physical absorption; sensor 0 a
    perspective camera, sensor 1 an irradiancemeter on a 0.6-wide square at z = 1.6 facing the cube."""
    rng = np.random.default_rng(7)
    data = rng.uniform(0.2, 1.0, (6, 6, 6)).astype(np.float32)
    g2w = T().translate([-0.8, -0.8, -0.8]).scale(1.6)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "meter": {"type": "rectangle",
                  "to_world": T().look_at(origin=[0, 0, 1.6], target=[0, 0, 0], up=[0, 1, 0]).scale(0.3),
                  "sensor": {"type": "irradiancemeter",
                             "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}},
                             "sampler": {"type": "independent", "sample_count": 64}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": {"type": "cube", "bsdf": {"type": "null"}, "to_world": g2w,
                         "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0,
                                      "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                                  "to_world": g2w}}},
    })


def _loss(img):
    return dr.sum(img * mi.TensorXf(np.array([[[0.7, -0.3, 1.1]]], np.float32)), axis=None)


@pytest.mark.filterwarnings("ignore")
def test_an_irradiancemeters_gradient_runs_and_matches_a_central_difference():
    scene = _scene()
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, sensor=1, seed=3)  # raised "Endpoint::sample_ray(): not implemented!"
    dr.backward(_loss(img))
    g = np.array(dr.grad(params[key]), np.float64).ravel()
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    # the directional derivative along the gradient itself against a central difference of the render at the same
    # seed (the same 64 samples: the difference is the render's own derivative, no sampling noise between the two)
    d = g / np.linalg.norm(g)
    base = np.array(params[key], np.float64)
    scene2 = _scene()
    p2 = mi.traverse(scene2)
    vals = []
    eps = 1e-2
    for s in (1, -1):
        p2[key] = mi.TensorXf((base + s * eps * d.reshape(base.shape)).astype(np.float32))
        p2.update()
        vals.append(float(np.array(_loss(mi.render(scene2, p2, sensor=1, seed=3))).ravel()[0]))
    fd = (vals[0] - vals[1]) / (2 * eps)
    ad = float(np.dot(g, d))
    # the loss is smooth in the data (exp of a linear depth, no TF, no termination at these depths: the cube's
    # depth <= 1.6 * 1.0 * sqrt(3)), so the central difference's error is O(eps^2) against float32 noise ~1e-6 /
    # eps: 2 % covers both
    assert abs(fd - ad) <= 0.02 * abs(ad), (fd, ad)
