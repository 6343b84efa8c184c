"""Physical mode against Mitsuba's volpath, statistically.

With albedo 0 and an environment emitter, volpath estimates (unbiased)
L = L_env * T along each pixel's rays; raycast's physical mode computes the
same T by quadrature. At f = 8 the midpoint rule's error (O(dt^2) on a
smooth field) is far below volpath's noise, so the two must agree; with the
grid shifted by half a voxel they must not.
"""

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.stats import agreement
from rcq.io.scene import load_scene
from tests.conftest import scene_path

RES = 24


@pytest.fixture(scope="module")
def volpath_batches():
    scene = load_scene(scene_path("absorb.xml"), res=RES, integrator="volpath")
    return render_batches(scene, scene.integrator(), batches=8, spp=128, seed0=1000)


def _raycast(shift_voxels=0.0):
    scene = load_scene(scene_path("absorb.xml"), res=RES)
    integ = mi.load_dict({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0})
    if shift_voxels:
        grid = integ.renderer.grid(scene)
        nx = grid.resolution[0]
        shift = np.eye(4)
        shift[0, 3] = shift_voxels / nx
        grid.to_local = shift @ grid.to_local
    return render_batches(scene, integ, batches=4, spp=64, seed0=0)


# volpath's samples are L_env (escaped) or 0 (absorbed), L_env <= 1: one
# sample moves a pixel mean of 8 x 128 samples by at most 1/1024.
FLOOR = 1.0 / (8 * 128)


def test_physical_mode_agrees_with_volpath(volpath_batches):
    verdict, t_img = agreement(_raycast(), volpath_batches, alpha=0.001, floor=FLOOR)
    print(verdict)
    assert verdict.passed, str(verdict)
    assert t_img.shape == (RES, RES)


def test_half_voxel_shift_is_detected(volpath_batches):
    verdict, _ = agreement(_raycast(shift_voxels=0.5), volpath_batches, alpha=0.001, floor=FLOOR)
    print(verdict)
    assert not verdict.passed, str(verdict)
