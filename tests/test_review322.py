"""review322: a user's scenes, written the way Mitsuba's documentation writes them.

A heterogeneous medium in a ``sphere`` whose gridvolume has its own turned, non-uniformly scaled ``to_world``, and
an absorbing one in a turned, scaled ``cube``, agreed with volpath and their gradients with central differences
(BENCHMARKS.md, "review322"). One bad input was not said clearly: a gridvolume ``to_world`` with a scale of 0 along
an axis that a rotation turns off the world axes (its bounding box is then not flat, so the flat-box check passed
it). Mitsuba's inverse of it is NaN and every lookup reads the first voxel, which the placement reader took for a
nearest-filtered grid whose planes it could not find: "the gridvolume's nearest lookups along x do not step where
its printed transform says (is its 'to_world' affine?); please report this scene". volpath renders NaN there.
Now a SceneError names the axis and says that the ``to_world`` is singular and what to give instead.

Checked to fail without the fix (rcq/volume/placement.py, ``_fit_axis``'s constant-ramp test removed): the
singular cases fail on the message (they said "please report this scene"); the two guards pass either way.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq
from rcq.errors import SceneError
from rcq.volume.placement import grid_to_local

T = mi.ScalarTransform4f
AXIS = [0.5**0.5, 0.5**0.5, 0.0]  # a unit axis: Mitsuba's rotate() does not normalise its axis (README)


def _scene(data, grid_to_world, filter_type="trilinear", integrator=None):
    """A sphere holding a heterogeneous medium whose gridvolume has its own to_world (from the unit cube)."""
    return mi.load_dict({
        "type": "scene",
        "integrator": integrator or {"type": "raycast", "tf": "none"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.3, 0.5, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": 8, "height": 6, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant", "radiance": 1.0},
        "ball": {"type": "sphere", "radius": 0.9, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "filter_type": filter_type,
                                          "to_world": grid_to_world @ T().translate([-0.5, -0.5, -0.5])}}},
    })


def _render_error(scene) -> SceneError:
    with pytest.raises(RuntimeError) as info:
        mi.render(scene)
    cause = info.value.__cause__
    assert isinstance(cause, SceneError), repr(info.value)
    return cause


@pytest.mark.parametrize("zero_axis", [0, 1, 2])
def test_a_turned_grid_with_a_zero_scale_is_refused_as_singular(rng, zero_axis):
    """A scale of 0 along x, y or z, then a turn about (1, 1, 0) by 30 degrees (the box is not flat): refused,
    naming the transform as singular and what to give, not "please report this scene"."""
    rcq.set_variant("llvm_ad_rgb")
    data = rng.uniform(0.1, 1.0, (5, 6, 7)).astype(np.float32)
    s = [1.6, 1.2, 1.4]
    s[zero_axis] = 0.0
    scene = _scene(data, T().rotate(AXIS, 30) @ T().scale(s))
    params = mi.traverse(scene)
    box = np.array(params.properties[next(k for k in params.keys() if k.endswith("sigma_t.data"))][2].bbox().extents())
    assert np.all(box > 0)  # (the flat-box check does not see it)
    msg = str(_render_error(scene))
    assert "singular" in msg and "'to_world'" in msg and "nonzero extent along every axis" in msg, msg
    assert "please report" not in msg, msg


def test_a_one_slice_grid_given_a_zero_thickness_is_refused_as_singular(rng):
    """One slice (1 x 6 x 7 voxels) with its thickness written as a scale of 0, turned: the same message, named
    at the first axis of several voxels."""
    rcq.set_variant("llvm_ad_rgb")
    data = rng.uniform(0.1, 1.0, (1, 6, 7)).astype(np.float32)
    scene = _scene(data, T().rotate(AXIS, 30) @ T().scale([1.6, 1.2, 0.0]))
    msg = str(_render_error(scene))
    assert "singular" in msg and "along its x axis (7 voxels)" in msg, msg


def test_volpath_renders_nan_on_that_scene(rng):
    """What the message says of volpath (Mitsuba 3.9.1): its image of the singular grid holds NaN, so refusing
    the scene loses no picture volpath would draw."""
    rcq.set_variant("llvm_ad_rgb")
    data = rng.uniform(0.1, 1.0, (5, 6, 7)).astype(np.float32)
    scene = _scene(data, T().rotate(AXIS, 30) @ T().scale([1.6, 0.0, 1.4]),
                   integrator={"type": "volpath", "max_depth": -1})
    img = np.array(mi.render(scene, spp=4))
    assert np.isnan(img).any()


@pytest.mark.parametrize("filter_type,shape,thin", [("trilinear", (5, 6, 7), 1e-3), ("nearest", (2, 2, 2), 0.5)])
def test_thin_and_two_voxel_nearest_grids_still_read(rng, filter_type, shape, thin):
    """Guards of the new test (pass with and without it): a turned grid 1e-3 thick along z (trilinear) and a
    2 x 2 x 2 nearest grid (its ramp only 0 and 1, both sides of the middle plane) are read, their to_local
    within 1e-4 (relative to its largest entry) of the inverse of the to_world given."""
    rcq.set_variant("llvm_ad_rgb")
    data = rng.uniform(0.1, 1.0, shape).astype(np.float32)
    to_world = T().rotate(AXIS, 30) @ T().scale([1.6, 1.2, thin]) @ T().translate([-0.5, -0.5, -0.5])
    scene = _scene(data, T().rotate(AXIS, 30) @ T().scale([1.6, 1.2, thin]), filter_type)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    got = grid_to_local(params, key)
    want = np.linalg.inv(np.array(to_world.matrix, dtype=np.float64))
    assert np.abs(got - want).max() <= 1e-4 * np.abs(want).max(), (got, want)
    assert np.isfinite(np.array(mi.render(scene))).all()
    dr.eval()


def _cube(scale, integrator):
    """A turned, scaled cube holding an absorbing medium (its gridvolume on the same box) under a unit sky."""
    box = T().rotate([0, 1, 0], 30) @ T().scale([0.8, 0.6, 0.7])
    data = np.full((4, 5, 6, 1), 0.5, np.float32)
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1.5, 4], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 16},
                   "film": {"type": "hdrfilm", "width": 16, "height": 12, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant", "radiance": 1.0},
        "box": {"type": "cube", "to_world": box, "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
                             "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                         "to_world": box @ T().translate([-1, -1, -1]) @ T().scale(2)}}},
    })


def test_a_negative_scale_warns_with_what_volpath_does_and_what_is_allowed():
    """A negative medium scale (a typo, "-3"): raycast clamps the extinction at 0 (transparent: the unit sky in
    every pixel, review4) and warns; the warning now says what volpath renders, black, and what a scale may be
    (review322: it said neither). The volpath claim is checked here: the pixels inside the cube's silhouette
    average below 0.02 at scale -0.5 and -3 alike (measured 0.0036 and 0.0045 at seeds 3 and 2, the same at
    both scales; a few pixels by the edges up to 0.25; at scale +3 they are 0.05 to 0.41), where raycast's are
    1. Fails without the fix on the warning's text."""
    rcq.set_variant("llvm_ad_rgb")
    with pytest.warns(UserWarning, match=r"scale is negative \(-3\).*volpath renders such a medium black"
                                         r".*give one of 0 or more"):
        img = np.array(mi.render(_cube(-3.0, {"type": "raycast", "tf": "none"}), spp=4))
    assert np.all(img == 1.0)
    # the pixels inside the silhouette: at scale 1e3 below 0.01 (raycast's early termination leaves about its
    # 0.001), each of their rays crossing 0.01 or more of the medium (optical depth 5 or more); a pixel on the
    # edge holds rays that miss or graze it
    inside = np.array(mi.render(_cube(1e3, {"type": "raycast", "tf": "none"}), spp=16))[..., 0] < 0.01
    assert 0.1 < inside.mean() < 0.9
    for s in (-0.5, -3.0):
        vp = np.array(mi.render(_cube(s, {"type": "volpath", "max_depth": -1}), spp=16, seed=2))
        assert vp[inside].mean() < 0.02, (s, vp[inside].mean())


@pytest.mark.parametrize("channels", [2, 4, 6])
def test_a_sigma_t_vol_of_an_unsupported_channel_count_is_refused_in_one_line(tmp_path, channels):
    """A .vol written by ``mi.VolumeGrid`` from a (Z, Y, X, C) array of C = 2, 4 or 6 equal channels (a grey
    field kept as several, as a 3-channel one is taken): Mitsuba loads it and volpath refuses it at its lookup.
    raycast said Mitsuba's words, the grid's dump over many lines ending "was changed to have 2 channels, only
    volumes with 1, 3 or 6 channels are supported!" (6: "was queried for a spectrum, but has a number of channels
    which is not 1 or 3"); now one SceneError naming the count, what is taken and what to write. Fails without
    the fix on the message (RuntimeError, no SceneError)."""
    rcq.set_variant("llvm_ad_rgb")
    path = tmp_path / "c.vol"
    mi.VolumeGrid(np.full((4, 5, 6, channels), 0.5, np.float32)).write(str(path))

    def scene(integrator):
        d = {"type": "scene", "integrator": integrator,
             "sensor": {"type": "perspective", "fov": 40,
                        "to_world": T().look_at(origin=[0, 0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                        "film": {"type": "hdrfilm", "width": 8, "height": 6, "rfilter": {"type": "box"}}},
             "sky": {"type": "constant"},
             "ball": {"type": "sphere", "bsdf": {"type": "null"},
                      "interior": {"type": "heterogeneous", "albedo": 0.0,
                                   "sigma_t": {"type": "gridvolume", "filename": str(path),
                                               "to_world": T().translate([-1, -1, -1]) @ T().scale(2)}}}}
        return mi.load_dict(d)

    msg = str(_render_error(scene({"type": "raycast", "tf": "none"})))
    assert f"has {channels} channels" in msg and "1 or 3 channels" in msg and "(Z, Y, X, 1)" in msg, msg
    assert "\n" not in msg and len(msg) < 400, msg
    with pytest.raises(RuntimeError):  # what the message says of volpath
        mi.render(scene({"type": "volpath"}), spp=1)
