"""Session 14: a sensor's ``far_clip`` as volpath takes it, on every path of the medium's extent.

Mitsuba 3.9.1's ``volpath`` (``src/integrators/volpath.cpp``) intersects the camera ray with its ``maxt``
(a perspective or orthographic sensor's ``far_clip``, less its ``near_clip``) up to its first surface; every
ray it spawns there (``si.spawn_ray``) has ``maxt = inf``. So a far clip that lies inside a volume seen
from outside cuts nothing: the ray enters at the volume's face, which lies before the clip, and the whole
volume attenuates. raycast and rcq_exact clipped every medium at ``maxt`` (the box test, the shape walk and
the several-media walk alike): a unit extinction cube seen through its centre with the clip 1.1 inside it
gave exp(-1.1) = 0.333 against volpath's exp(-2) = 0.135 (``tests/test_review7.py``, an xfail until now).
A camera that starts inside the medium is still cut at ``maxt``: its first segment is the one in the
medium (volpath's homogeneous media: the free flight sampled over ``[0, min(maxt, si.t)]``).
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

T = mi.ScalarTransform4f


def _camera(origin, far_clip, *, res=8, fov=4.0, medium=None):
    cam = {"type": "perspective", "fov": fov, "near_clip": 0.01, "far_clip": far_clip,
           "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
           "sampler": {"type": "independent", "sample_count": 1},
           "to_world": T().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])}
    if medium is not None:
        cam["medium"] = medium
    return cam


def _centre(scene_dict, integrator, spp=1):
    d = dict(scene_dict, integrator=integrator)
    img = np.array(mi.render(mi.load_dict(d), spp=spp, seed=2))[..., 0]
    h, w = img.shape
    return img, float(img[h // 2 - 1:h // 2 + 1, w // 2 - 1:w // 2 + 1].mean())


RAYCAST = {"type": "raycast", "termination": 0.0, "samples_per_voxel": 8}


def _sphere_scene(far_clip):
    """A unit sphere holding a unit-extinction grid medium (the grid on [-1, 1]^3), seen from z = 3.66."""
    d = grid_scene(np.ones((4, 4, 4), np.float32), sensor=_camera([0, 0, 3.66], far_clip, res=8, fov=30),
                   env=[1.0, 1.0, 1.0])
    medium = d["cube"]["interior"]
    del d["cube"]
    d["ball"] = {"type": "sphere", "radius": 1.0, "bsdf": {"type": "null"}, "interior": medium}
    return d


@pytest.mark.parametrize("integrator", [RAYCAST, {"type": "rcq_exact"}], ids=["raycast", "rcq_exact"])
def test_a_far_clip_inside_a_box_seen_from_outside_cuts_nothing(integrator):
    """The box path (the medium's shape is the grid's cube): from z = 4.5, far_clip 4.6 (1.1 inside the cube),
    the centre rays cross the whole chord of 2: exp(-2) = 0.13534 (before: exp(-1.1) = 0.33287); the same
    as with far_clip 100. A far_clip before the cube's face (3.4 < 3.5) still leaves the cube unseen (1.0:
    the environment, as volpath's ray that escapes before its first surface)."""
    base = grid_scene(np.ones((4, 4, 4), np.float32), sensor=_camera([0, 0, 4.5], 4.6), env=[1.0, 1.0, 1.0])
    _, cut = _centre(base, integrator)
    assert abs(cut - math.exp(-2.0)) < 1e-4, cut
    far = dict(base, sensor=_camera([0, 0, 4.5], 100.0))
    img_cut, _ = _centre(base, integrator)
    img_far, _ = _centre(far, integrator)
    assert np.abs(img_cut - img_far).max() < 1e-6
    short = dict(base, sensor=_camera([0, 0, 4.5], 3.4))
    _, none = _centre(short, integrator)
    assert none == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("integrator", [RAYCAST, {"type": "rcq_exact"}], ids=["raycast", "rcq_exact"])
def test_a_camera_inside_the_medium_is_still_cut_at_far_clip(integrator):
    """A camera at z = 0.5 inside the unit-extinction cube, its sensor in the medium, far_clip 1.0: its first
    segment lies in the medium and ends at maxt (the exit face at distance 1.5 is beyond it): exp(-1.0) =
    0.36788 on the centre rays (the near_clip 0.01 moves the rays' origins, and maxt is far - near: the
    medium from 0.01 to 1.0, exp(-0.99) = 0.37158)."""
    d = grid_scene(np.ones((4, 4, 4), np.float32), env=[1.0, 1.0, 1.0])
    d["sensor"] = _camera([0, 0, 0.5], 1.0, medium={"type": "ref", "id": "m"})
    d["cube"]["interior"]["id"] = "m"
    # the sensor names the medium by reference: a dict scene keeps it as a top-level object with that id
    d["m"] = d["cube"].pop("interior")
    d["cube"]["interior"] = {"type": "ref", "id": "m"}
    _, c = _centre(d, integrator)
    assert abs(c - math.exp(-0.99)) < 2e-3, c


def test_a_far_clip_inside_a_sphere_seen_from_outside_is_volpaths():
    """The shape walk (a sphere holding the medium, ``medium_intervals``): the README's case, a sphere cut at
    far_clip 3.6 from a camera 3.66 from its centre. Before: raycast's image was the clipped one (0.25 from
    its far_clip = 100 image in the middle pixels), volpath's the unclipped one. Now raycast's image equals
    its far_clip = 100 image (1e-6) and volpath's mean within 5 sigma (16 x 16 x 64 paths; measured 0.39246
    against volpath's 0.39362, sigma 0.0022)."""
    img_cut, _ = _centre(_sphere_scene(3.6), RAYCAST)
    img_far, _ = _centre(_sphere_scene(100.0), RAYCAST)
    assert np.abs(img_cut - img_far).max() < 1e-6
    assert img_far.min() < 0.5  # the sphere attenuates the middle rays by much
    d = _sphere_scene(3.6)
    d["sensor"]["film"].update(width=16, height=16)
    vol = np.array(mi.render(mi.load_dict(dict(d, integrator={"type": "volpath", "max_depth": -1})),
                             spp=64, seed=5))[..., 0]
    ray = np.array(mi.render(mi.load_dict(dict(d, integrator=RAYCAST)), spp=4, seed=5))[..., 0]
    sigma = vol.std() / math.sqrt(vol.size * 64)  # at most the pixel-to-pixel spread, per path
    assert abs(vol.mean() - ray.mean()) < 5 * max(sigma, 1e-3), (vol.mean(), ray.mean())


def test_a_far_clip_inside_the_first_of_two_volumes_cuts_neither():
    """The several-media walk (``media_pieces``): two unit-extinction cubes on the z axis, [-1, 1] and [-4, -2]
    (each its own grid), seen from z = 4.5 with far_clip 4.6 (1.1 inside the first). Both chords are
    crossed: exp(-4) = 0.01832 on the centre rays (before: exp(-1.1) = 0.33287, the second cube beyond the
    clip unseen)."""
    d = grid_scene(np.ones((4, 4, 4), np.float32), sensor=_camera([0, 0, 4.5], 4.6), env=[1.0, 1.0, 1.0],
                   integrator=RAYCAST)
    second = grid_scene(np.ones((4, 4, 4), np.float32), to_world=T().translate([0, 0, -3]))["cube"]
    d["cube2"] = second
    _, c = _centre(d, RAYCAST)
    assert abs(c - math.exp(-4.0)) < 1e-4, c
    _, e = _centre(d, {"type": "rcq_exact"})
    assert abs(e - math.exp(-4.0)) < 1e-4, e


@pytest.mark.parametrize("length", [0.25, 1.0, 10.0])
def test_a_windows_table_takes_one_uniform_cut_and_equals_the_64_cut_table(length, monkeypatch):
    """The pre-integration table of a window TF (review66: exact per affine piece between the uniform cuts and
    the window's ends) is built with one uniform cut (``piece_cuts``): a window's opacity and colour are
    constant on each piece, where its closed forms are exact. Against the 64-cut table, entry by entry: within
    1e-6 (measured 2.4e-7 to 5.4e-7; float32 rounding of the sums); a linear TF keeps its 64 cuts (one gave
    1.3e-3 against the float64 twin)."""
    from rcq.optics.transfer import LinearTF, WindowTF
    from rcq.volume import preintegrate as P

    tf = WindowTF(4.0, 4.8, color=(1, 0.5, 0.25), alpha=0.7, outside_color=(0.2, 0.2, 0.2))
    assert P.piece_cuts(tf) == 1
    assert P.piece_cuts(LinearTF([[0, 0, 0, 0, 0], [1, 1, 1, 1, 0.5]])) == 64
    one = np.array(P.build_table(tf, 0.0, 10.0, 129, length))
    monkeypatch.setattr(P, "piece_cuts", lambda tf, substeps=64: substeps)
    many = np.array(P.build_table(tf, 0.0, 10.0, 129, length))
    assert one[..., 3].max() > 0.2 and np.abs(one - many).max() < 1e-6  # 1 - 0.3^0.25 = 0.26 at the shortest
