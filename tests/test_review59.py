"""review59: rcq_exact and a sensor's far_clip; uint32 films; Phong shading with a spot light."""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

T = mi.ScalarTransform4f


def _clipped_camera(kind: str) -> dict:
    cam = {"type": kind, "near_clip": 0.01, "far_clip": 4.6,
           "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
           "sampler": {"type": "independent", "sample_count": 1},
           "to_world": T().look_at(origin=[0, 0, 4.5], target=[0, 0, 0], up=[0, 1, 0])}
    if kind == "perspective":
        cam["fov"] = 20
    else:
        cam["to_world"] = cam["to_world"] @ T().scale([0.5, 0.5, 1])
    return cam


@pytest.mark.parametrize("kind", ["perspective", "orthographic"])
def test_rcq_exact_ends_the_medium_at_far_clip_as_raycast(kind):
    """The user renders a cube-shaped grid (a random 8^3 grid, scale 2, on [-1, 1]^3) seen from z = 4.5 with
    ``far_clip=4.6`` (the clip plane 1.1 inside the medium) with ``raycast`` and with ``rcq_exact``, the
    float64 reference ``rcq compare`` reports raycast against. Before: rcq_exact integrated to the box's far
    face and ignored the ray's maxt (image mean 0.1398 perspective / 0.1438 orthographic against raycast's
    0.3488 / 0.3440; on scenes/absorb.xml with far_clip=3.8: 0.6068 against 0.6361), although its other
    shapes' pieces (medium_intervals) did end at maxt. After: both 0.34875 / 0.34401 (within 1e-6 of
    raycast at samples_per_voxel=64)."""
    cam = _clipped_camera(kind)
    rng = np.random.default_rng(1)
    data = rng.uniform(0, 1, (8, 8, 8)).astype(np.float32)
    ims = {}
    for integ in ({"type": "raycast", "termination": 0.0, "samples_per_voxel": 64}, {"type": "rcq_exact"}):
        d = grid_scene(data, integrator=integ, sensor=cam, env=[1.0, 1.0, 1.0], scale=2.0)
        ims[integ["type"]] = np.array(mi.render(mi.load_dict(d), seed=3))[..., 0]
    assert np.abs(ims["raycast"] - ims["rcq_exact"]).max() < 1e-4, (ims["raycast"].mean(), ims["rcq_exact"].mean())

    # and the clipped optical depth itself: a unit extinction cube, the centre ray 1.1 inside -> exp(-1.1)
    cam = dict(cam, fov=5) if kind == "perspective" else cam
    d = grid_scene(np.ones((4, 4, 4), np.float32), integrator={"type": "rcq_exact"}, sensor=cam,
                   env=[1.0, 1.0, 1.0])
    centre = np.array(mi.render(mi.load_dict(d)))[7:9, 7:9, 0]
    assert np.allclose(centre, math.exp(-1.1), atol=2e-3), centre
