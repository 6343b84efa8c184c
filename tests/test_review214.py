"""review214: ``skip_gaps`` auto (the default since review208) cost every orbit frame an estimate and a kernel.

A user orbiting a scene (36 camera positions) with the default ``skip_gaps`` auto paid, at every new position, a
host estimate of about 1 ms (576 rays through the block flags, :func:`rcq.march.skip.choose_gap_count`) and one
more size-1 JIT kernel (the camera's matrix read back) against ``skip_gaps=1``: paired frame ratios auto / 1 of
1.065 at 96^2 and 1.105 at 256^2 (BENCHMARKS.md, "review212"), on scenes where auto picks K = 1 anyway. Now
(BENCHMARKS.md, "review214") a scene whose flags settle K = 1 for every camera (:func:`rcq.march.skip.
settled_by_flags`, once per scene) takes no estimate and reads no camera; elsewhere the camera's position is read
entry by entry (copies of memory, no kernel) and a K is kept for a camera within 4.5 degrees of one estimated.
A ball's orbit: auto / 1 0.991 (A/A 0.948), review208's auto / 1 1.114; JIT kernels a frame 3 = skip_gaps 1's
(review208's code: 4).

Can-fail: with ``AUTO_SETTLE`` False and ``AUTO_REUSE_ANGLE`` 0 (review208's code) the orbit frame has one JIT
kernel more than skip_gaps 1's, and a camera 3 degrees away takes a second estimate; both are asserted below.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from rcq.march import skip
from tests.conftest import grid_scene

TF = "0 0 0 0 0; 0.1 0.2 0.4 0.9 0.05; 1 1 0.8 0.3 0.3"


def _columns():
    """review208's hand-made flags: walls of non-empty blocks at x = 0, 5, 7, 12, 15 (gaps of 4, 1, 4, 2 blocks)."""
    empty = np.ones((16, 16, 16), bool)  # (z, y, x)
    empty[:, :, [0, 5, 7, 12, 15]] = False
    return empty


def test_flags_that_settle_k1():
    # one box of non-empty blocks: a line meets a box in one segment (convex), so no line has an interior gap at
    # all and K > 1 saves nothing along any direction
    box = np.ones((16, 16, 16), bool)
    box[4:12, 3:9, 5:14] = False
    assert skip.settled_by_flags(box)
    # no non-empty block, or no empty one: nothing to jump
    assert skip.settled_by_flags(np.ones((8, 8, 8), bool))
    assert skip.settled_by_flags(np.zeros((8, 8, 8), bool))
    # two boxes along x, 6 blocks apart: a line through both has one gap, the longest: K = 1 takes it
    two = np.ones((16, 16, 16), bool)
    two[4:12, 4:12, 0:3] = False
    two[4:12, 4:12, 9:12] = False
    assert skip.settled_by_flags(two)
    # review208's walls: along x each line crosses four gaps; K = 4 saves (8 - 4) / (16 - 4) = 1/3 of K = 1's
    # samples (test_review208's derivation), far above half the margin
    assert not skip.settled_by_flags(_columns())


def test_many_gaps_still_get_k_above_1(monkeypatch):
    # the walls seen along x: review208's choice, 4, is kept with the settle test and the reuse on
    s = skip.Skipper(_columns(), (128, 128, 128))
    assert not s.settled(2.0)
    assert s.gap_count(0, (-50.0, 0.5, 0.5), 2.0) == 4
    assert s.gap_count(0, (0.5, -50.0, 0.5), 2.0) == 1  # along y: no interior gap


def _rotated(angle_deg, r=50.0):
    a = math.radians(angle_deg)
    return (0.5 - r * math.cos(a), 0.5 + r * math.sin(a), 0.5)


@pytest.mark.parametrize("reuse", [True, False])
def test_a_k_is_kept_within_the_reuse_angle(monkeypatch, reuse):
    calls = []
    orig = skip.choose_gap_count
    monkeypatch.setattr(skip, "choose_gap_count", lambda *a, **k: calls.append(1) or orig(*a, **k))
    if not reuse:
        monkeypatch.setattr(skip, "AUTO_REUSE_ANGLE", 0.0)
    s = skip.Skipper(_columns(), (128, 128, 128))
    assert s.gap_count(0, _rotated(0.0), 2.0) == 4
    assert len(calls) == 1
    # 3 degrees on (less than 4.5): the same K, and with the reuse no new estimate
    assert s.gap_count(0, _rotated(3.0), 2.0) == 4
    assert len(calls) == (1 if reuse else 2)
    # 10 degrees from both: a new estimate either way
    s.gap_count(0, _rotated(13.0), 2.0)
    assert len(calls) == (2 if reuse else 3)
    # the same direction, twice as far: a new estimate (the distance is outside 10 %)
    s.gap_count(0, _rotated(0.0, 100.0), 2.0)
    assert len(calls) == (3 if reuse else 4)


def _ball(n=64):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.clip(1 - np.sqrt((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2) / 0.3, 0, 1).astype(np.float32)


def _orbit_frames(scene, n=4):
    """Renders n orbit positions (10 degrees apart); the images and each frame's JIT kernels."""
    sensor = scene.sensors()[0]
    imgs, kernels = [], []
    for i in range(n):
        a = math.radians(10.0 * i)
        p = mi.traverse(sensor)
        p["to_world"] = mi.ScalarTransform4f().look_at(origin=[3.2 * math.cos(a), 0.3, 3.2 * math.sin(a)],
                                                       target=[0, 0, 0], up=[0, 1, 0])
        p.update()
        dr.eval()
        dr.kernel_history()
        imgs.append(np.array(render(scene, seed=3)))
        kernels.append(sum(1 for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT))
    return imgs, kernels


@pytest.mark.parametrize("new", [True, False])
def test_an_orbit_frame_costs_the_kernels_of_skip_gaps_1(monkeypatch, new):
    if not new:  # review208's code
        monkeypatch.setattr(skip, "AUTO_SETTLE", False)
        monkeypatch.setattr(skip, "AUTO_REUSE_ANGLE", 0.0)
    sensor = {"type": "perspective", "fov": 30,
              "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": TF}
    auto = mi.load_dict(grid_scene(_ball(), sensor=dict(sensor), integrator=dict(integ)))
    one = mi.load_dict(grid_scene(_ball(), sensor=dict(sensor), integrator=dict(integ, skip_gaps=1)))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        _orbit_frames(auto, 1), _orbit_frames(one, 1)  # warm-up: the kernels compiled, the caches built
        imgs_a, k_a = _orbit_frames(auto)
        imgs_1, k_1 = _orbit_frames(one)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert auto.integrator().renderer.last_skip_gaps == 1
    for a, b in zip(imgs_a, imgs_1, strict=True):
        assert np.array_equal(a, b)  # auto picks 1: bit for bit skip_gaps 1's image
    if new:
        assert k_a == k_1, (k_a, k_1)
    else:  # review208: the camera's matrix read back by one more kernel a frame
        assert [a - b for a, b in zip(k_a, k_1, strict=True)] == [1] * len(k_a), (k_a, k_1)


def test_the_flags_are_asked_at_a_second_view_only(monkeypatch):
    # a fixed camera (a TF being edited: new flags, a new Skipper, at each edit) pays one estimate, not the settle
    # test's 13 view-less ones; the second camera position asks the flags, and from then on no estimate is made
    calls, settles = [], []
    orig, orig_settle = skip.choose_gap_count, skip.settled_by_flags
    monkeypatch.setattr(skip, "choose_gap_count", lambda *a, **k: calls.append(1) or orig(*a, **k))
    monkeypatch.setattr(skip, "settled_by_flags", lambda *a, **k: settles.append(1) or orig_settle(*a, **k))
    box = np.ones((16, 16, 16), bool)
    box[4:12, 3:9, 5:14] = False
    s = skip.Skipper(box, (128, 128, 128))
    assert s.gap_count(0, _rotated(0.0), 2.0) == 1
    assert s.gap_count(0, _rotated(0.0), 2.0) == 1
    assert (len(calls), len(settles)) == (1, 0)
    assert not s.settled(2.0, compute=False)  # not known yet: the renderer reads the camera
    for angle in (10.0, 20.0, 30.0):
        assert s.gap_count(0, _rotated(angle), 2.0) == 1
    assert (len(calls), len(settles)) == (1, 1)
    assert s.settled(2.0, compute=False)
