"""review88: the cost of raycast's camera check (``VolumeRenderer._warn_camera_outside``, run for each new camera
pose) for a camera moving in a medium (a fly-through), alternated in one process: ``before`` (the check as
before review88: no clip check, ``point_inside_shape`` with the point as a literal, which makes a new kernel for
each point), ``clip`` (with the clip check, ``rcq.march.extent.clip_in_medium``, the literal point kept) and
``now`` (the clip check, the point opaque). A unit-extinction cube's medium, the sensor naming it, the camera
moved 0.001 a frame, 60 degree view, 64x64 film, 4 spp; medians of 10 checks and of 5 whole frames per
alternation. Each run takes its own poses (Dr.Jit's kernel cache on disk keeps a kernel that bakes in a pose:
a rerun of the same poses would hide its compilation).

    PYTHONPATH=. python benchmarks/review88_clip_check.py [--variant llvm_ad_rgb] [alternations]
"""

import sys
import time
import warnings

import drjit as dr
import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import mitsuba as mi  # noqa: E402

import rcq.march.extent as E  # noqa: E402
import rcq.renderer as R  # noqa: E402

T = mi.ScalarTransform4f
reps = int(next((a for a in sys.argv[1:] if a.isdigit()), "5"))
warnings.simplefilter("ignore")
scene = mi.load_dict({
    "type": "scene", "integrator": {"type": "raycast"},
    "m": {"type": "heterogeneous", "albedo": 0.0,
          "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((4, 4, 4, 1), np.float32)),
                      "to_world": T().translate([-1, -1, -1]).scale(2)}},
    "sensor": {"type": "perspective", "fov": 60, "near_clip": 0.01, "medium": {"type": "ref", "id": "m"},
               "to_world": T().look_at(origin=[0.2, 0.1, 0.5], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}},
    "env": {"type": "constant", "radiance": 1.0},
    "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "m"}}})
integ, params, sensor = scene.integrator(), mi.traverse(scene), scene.sensors()[0]
real_clip, real_inside = R.clip_in_medium, E.point_inside_shape


def literal_inside(scene, shape, p, box_to_local=None):
    """point_inside_shape as before review88: the point a literal."""
    if box_to_local is not None:
        return real_inside(scene, shape, p, box_to_local)
    lo, hi = np.array(shape.bbox().min, np.float64), np.array(shape.bbox().max, np.float64)
    if np.any(p <= lo) or np.any(p >= hi):
        return False
    ptr = mi.ShapePtr(shape)
    ray = mi.Ray3f(mi.Point3f(*(float(c) for c in p)), dr.normalize(mi.Vector3f(0.5773, 0.5774, 0.5775)))
    for _ in range(256):
        si = scene.ray_intersect(ray)
        if not bool(si.is_valid()[0]):
            return False
        if bool((si.shape == ptr)[0]):
            return bool((dr.dot(si.n, ray.d) > 0.0)[0])
        ray = si.spawn_ray(ray.d)
    return False


MODES = {"before": (lambda scene, sensor: None, literal_inside), "clip": (real_clip, literal_inside),
         "now": (real_clip, real_inside)}
OFFSET = float(np.random.default_rng().uniform(0.0, 0.1))


def pose(i):
    z = 0.5 - OFFSET - 0.001 * i
    params["sensor.to_world"] = T().look_at(origin=[0.2, 0.1, z], target=[0, 0, -1], up=[0, 1, 0])
    params.update()


def frame(i):
    pose(i)
    t0 = time.perf_counter()
    mi.render(scene, spp=4)
    return time.perf_counter() - t0


def check(i):
    pose(i)
    integ.renderer.sensor = sensor
    t0 = time.perf_counter()
    integ.renderer._warn_camera_outside(scene, sensor.get_medium())
    return time.perf_counter() - t0


for i in range(3):
    frame(i)
res = {f"{what} {mode}": [] for mode in MODES for what in ("check", "frame")}
i = 10
for _ in range(reps):
    for mode, (clip, inside) in MODES.items():
        R.clip_in_medium, R.point_inside_shape, E.point_inside_shape = clip, inside, inside
        res["check " + mode].append(float(np.median([check(i + k) for k in range(10)])))
        i += 10
        res["frame " + mode].append(float(np.median([frame(i + k) for k in range(5)])))
        i += 5
R.clip_in_medium, R.point_inside_shape, E.point_inside_shape = real_clip, real_inside, real_inside
for k, v in res.items():
    print(f"{k}: median {np.median(v) * 1e3:.2f} ms (alternations: {', '.join(f'{x * 1e3:.2f}' for x in v)})")
