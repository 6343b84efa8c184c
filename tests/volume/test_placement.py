"""The gridvolume's placement, read from its own lookups (rcq.volume.placement).

Each recovered ``to_local`` is compared with the inverse Mitsuba stores for
the ``to_world`` it was given (``T.inverse()``: what its lookups use), in
unit-cube coordinates at the grid's eight corners. The tolerance is what one
float32 lookup can resolve there: 2e-7 plus the rounding of
``u = L p + b`` in float32, :math:`2^{-24} \\sum_i |L_{ai} p_i| + |b_a|`
(6e-5 for the grid 1000 units from the origin, 3e-7 near it).
"""

import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import SceneError
from rcq.io.volfile import HEADER
from rcq.volume.placement import grid_to_local

S = mi.ScalarTransform4f
CORNERS = np.array([[x, y, z, 1.0] for x in (0, 1) for y in (0, 1) for z in (0, 1)])


def _medium(data, to_world, **volume):
    return mi.load_dict({
        "type": "heterogeneous",
        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.asarray(data, np.float32)[..., None]
                                                                 if np.ndim(data) == 3 else data),
                    "to_world": to_world, **volume},
    })


def _mitsuba_to_local(T) -> np.ndarray:
    return np.array(T.inverse().matrix, dtype=np.float64)


def _unit_error(L, L_true):
    """(max |u - u_true| at the grid's corners, the float32 tolerance there)."""
    world = CORNERS @ np.linalg.inv(L_true).T
    err = np.abs(world @ L.T - world @ L_true.T)[:, :3].max()
    tol = 2e-7 + 2.0**-24 * (np.abs(world) @ np.abs(L_true[:3]).T).max()
    return err, tol


def _check(L, L_true):
    assert L.shape == (4, 4) and L.dtype == np.float64
    np.testing.assert_array_equal(L[3], [0, 0, 0, 1])
    err, tol = _unit_error(L, L_true)
    assert err < tol, (err, tol)


TRANSFORMS = {
    "identity": S(),
    "translate_scale": S().translate([0.3, -1.2, 2.0]).scale(1.7),
    "anisotropic": S().scale([0.3, 1.0, 4.0]),
    "rotate_scale": S().translate([0.5, 0, -1]).rotate([0, 0, 1], 30).scale([1, 2, 3]),
    "two_rotations": S().translate([1, 2, 3]).rotate([0.6, 0.8, 0], 71).rotate([0, 0, 1], -20).scale([0.5, 2, 1.3]),
    "shear": S([[1, 0.5, 0.2, 0.1], [0, 1.2, 0.3, 0], [0.1, 0, 0.8, 0.4], [0, 0, 0, 1]]),
    "mirror": S().scale([-1, 1, 1]).translate([0.2, 0, 0]),
    "far": S().translate([1000.0, -1000.0, 1000.0]).scale(2),
    "far_rotated": S().translate([1234.567, -1000.0, 987.65]).rotate([0, 0.6, 0.8], 33).scale([2, 1, 3]),
}


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_recovers_the_given_transform(rng, name):
    T = TRANSFORMS[name]
    med = _medium(rng.uniform(0, 2, (5, 7, 6)), T)
    _check(grid_to_local(mi.traverse(med)), _mitsuba_to_local(T))


@pytest.mark.parametrize("wrap_mode", ["repeat", "mirror"])
def test_wrap_modes(rng, wrap_mode):
    # Inside the grid the wrap mode changes no weight: the probes stay inside.
    T = TRANSFORMS["two_rotations"]
    med = _medium(rng.uniform(0, 2, (4, 3, 2)), T, wrap_mode=wrap_mode)
    _check(grid_to_local(mi.traverse(med)), _mitsuba_to_local(T))


def test_long_axis(rng):
    # 512 voxels along x: the ramp reaches 511, its float32 rounding grows with it.
    T = TRANSFORMS["rotate_scale"]
    med = _medium(rng.uniform(0, 2, (2, 3, 512)), T)
    _check(grid_to_local(mi.traverse(med)), _mitsuba_to_local(T))


def test_three_channels(rng):
    # eval_1 of an RGB grid is the luminance of the interpolated channels: divided by its gain.
    T = TRANSFORMS["shear"]
    med = _medium(mi.TensorXf(rng.uniform(0, 2, (4, 5, 6, 3)).astype(np.float32)), T)
    _check(grid_to_local(mi.traverse(med)), _mitsuba_to_local(T))


def test_scene_key(rng):
    T = TRANSFORMS["rotate_scale"]
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"},
                                                    "interior": {"type": "heterogeneous", "sigma_t": {
                                                        "type": "gridvolume", "to_world": T,
                                                        "data": mi.TensorXf(rng.uniform(size=(3, 4, 5, 1)).astype(
                                                            np.float32))}}}})
    params = mi.traverse(scene)
    _check(grid_to_local(params, "cube.interior_medium.sigma_t.data"), _mitsuba_to_local(T))
    with pytest.raises(SceneError, match="no 'sigma_t.data'"):
        grid_to_local(params)


def _write_vol(path, data, bbox_min, bbox_max):
    z, y, x = data.shape
    with open(path, "wb") as fh:
        fh.write(HEADER.pack(b"VOL", 3, 1, x, y, z, 1, *bbox_min, *bbox_max))
        fh.write(np.ascontiguousarray(data, dtype=np.float32).tobytes())


@pytest.mark.parametrize("use_grid_bbox", [False, True])
def test_vol_file_from_xml(tmp_path, rng, use_grid_bbox):
    lo, hi = (-1.0, -2.0, 0.5), (1.0, 2.0, 3.0)
    path = os.path.join(tmp_path, "grid.vol")
    _write_vol(path, rng.uniform(0, 2, (6, 5, 4)), lo, hi)
    med = mi.load_string(f"""
        <medium version="3.0.0" type="heterogeneous">
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="{path}"/>
                <boolean name="use_grid_bbox" value="{str(use_grid_bbox).lower()}"/>
                <transform name="to_world">
                    <scale x="0.5" y="2" z="1.5"/>
                    <rotate x="0" y="0" z="1" angle="25"/>
                    <translate x="0.25" y="-3" z="7"/>
                </transform>
            </volume>
        </medium>""")
    # XML applies in reading order: scale first, translate last; the parser composes in double.
    T = mi.ScalarTransform4d().translate([0.25, -3, 7]).rotate([0, 0, 1], 25).scale([0.5, 2, 1.5])
    L_true = _mitsuba_to_local(T)
    if use_grid_bbox:
        # grid.cpp: to_local = bbox_transform * to_local, bbox_transform maps the file's box to the unit cube.
        L_true = np.array(S().scale((1 / (np.array(hi) - lo)).tolist()).translate((-np.array(lo)).tolist()).matrix,
                          dtype=np.float64) @ L_true
    _check(grid_to_local(mi.traverse(med)), L_true)


# -- one-voxel axes ---------------------------------------------------------

CUBE = S().translate([-1, -1, -1]).scale(2)  # tests.conftest.grid_scene's placement
ROTATED = S().translate([0.2, -0.1, 0.4]).rotate([0.6, 0.0, 0.8], 40).scale([0.7, 1.3, 2.1])


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 7, 7), (7, 7, 1), (1, 1, 5), (1, 6, 1), (4, 1, 1)])
def test_one_voxel_axes_axis_aligned(rng, shape):
    # The one-voxel axes come from the bounding box; axis-aligned, that box is the grid's.
    T = S().translate([0.5, -2, 3]) @ CUBE @ S().scale([1, 0.5, 1.5])
    med = _medium(rng.uniform(0, 2, shape), T)
    _check(grid_to_local(mi.traverse(med)), _mitsuba_to_local(T))


@pytest.mark.parametrize("shape", [(1, 7, 7), (7, 7, 1), (6, 1, 5)])
def test_one_voxel_axis_rotated(rng, shape):
    # Two axes known: the third is orthogonal to them (a rotation times a scale), its length
    # the one that reproduces the bounding box.
    med = _medium(rng.uniform(0, 2, shape), ROTATED)
    _check(grid_to_local(mi.traverse(med)), _mitsuba_to_local(ROTATED))


def test_one_voxel_axis_mirrored(rng):
    # A one-voxel axis's orientation cannot be seen (nothing varies along it): the recovered
    # transform is the orientation-preserving one, the true one with u_z -> 1 - u_z, the same box
    # and the same lookups.
    T = ROTATED @ S().scale([1, 1, -1])
    L = grid_to_local(mi.traverse(_medium(rng.uniform(0, 2, (1, 6, 5)), T)))
    flip = np.diag([1.0, 1.0, -1.0, 1.0])
    flip[2, 3] = 1.0
    _check(L, flip @ _mitsuba_to_local(T))
    assert np.linalg.det(L[:3, :3]) > 0


def test_rotated_single_voxel_is_its_box(rng):
    # A 1x1x1 grid looks up one value everywhere: it is placed as its bounding box (where Mitsuba's
    # medium lies), not as the rotated cube, which nothing in the API can tell apart.
    med = _medium(rng.uniform(0, 2, (1, 1, 1)), ROTATED)
    box = mi.traverse(med).properties["sigma_t.data"][2].bbox()
    lo, hi = np.array(box.min), np.array(box.max)
    L = grid_to_local(mi.traverse(med))
    world = CORNERS @ np.linalg.inv(L).T
    np.testing.assert_allclose(world[:, :3].min(axis=0), lo, atol=1e-6)
    np.testing.assert_allclose(world[:, :3].max(axis=0), hi, atol=1e-6)
    assert np.abs(L[:3, :3] - np.diag(np.diag(L[:3, :3]))).max() == 0


@pytest.mark.parametrize("shape, T, what", [
    # y leans into x: the one-voxel x column is not orthogonal to the others
    ((7, 7, 1), S([[1, 0, 0, 0], [0.6, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "along x"),
    # one known axis, not along a world axis
    ((1, 1, 5), ROTATED, "along y, z"),
])
def test_one_voxel_axis_undeterminable(rng, shape, T, what):
    with pytest.raises(SceneError, match=f"one voxel {what}.*at least 2 voxels"):
        grid_to_local(mi.traverse(_medium(rng.uniform(0, 2, shape), T)))


def test_unnormalised_rotation_axis(rng):
    # Mitsuba's rotate() neither normalises its axis nor computes an inverse (it stores the
    # transpose): the lookups use that stored inverse, and so does rcq.
    T = S().rotate([1, 2, 0.5], 37).scale([0.6, 1.1, 2.4])
    L_stored = _mitsuba_to_local(T)
    assert np.abs(L_stored - np.linalg.inv(np.array(T.matrix, dtype=np.float64))).max() > 0.1
    _check(grid_to_local(mi.traverse(_medium(rng.uniform(0, 2, (5, 6, 7)), T))), L_stored)
    # With a one-voxel axis the bounding box (from to_world) must complete it, and cannot.
    with pytest.raises(SceneError, match="one voxel along z.*unit-length axis"):
        grid_to_local(mi.traverse(_medium(rng.uniform(0, 2, (1, 6, 7)), T)))


# -- what it leaves behind, and what it refuses ---------------------------------------


def _lookups(vol, n=64):
    it = dr.zeros(mi.Interaction3f, n)
    it.p = mi.Point3f(*np.random.default_rng(0).uniform(-1, 1, (3, n)).astype(np.float32))
    return np.array(vol.eval_1(it))


def test_data_and_grad_state_unchanged(rng):
    med = _medium(rng.uniform(0, 2, (5, 7, 6)), TRANSFORMS["rotate_scale"])
    params = mi.traverse(med)
    vol = params.properties["sigma_t.data"][2]
    before = np.array(params["sigma_t.data"]).view(np.uint32).copy()
    looked = _lookups(vol)
    grid_to_local(params)
    t = params["sigma_t.data"]
    assert not dr.grad_enabled(t)
    np.testing.assert_array_equal(np.array(t).view(np.uint32), before)
    np.testing.assert_array_equal(_lookups(vol), looked)
    assert not dr.grad_enabled(vol.eval_1(dr.zeros(mi.Interaction3f, 4)))
    assert vol.max() == pytest.approx(float(before.view(np.float32).max()), rel=0)


def test_enabled_gradient_kept(rng):
    # A user optimising the grid keeps gradient tracking and the gradient they had.
    med = _medium(rng.uniform(0, 2, (5, 7, 6)), TRANSFORMS["translate_scale"])
    params = mi.traverse(med)
    t = params["sigma_t.data"]
    dr.enable_grad(t)
    params.update()
    g = rng.uniform(size=t.shape).astype(np.float32)
    dr.set_grad(params["sigma_t.data"], mi.TensorXf(g))
    L = grid_to_local(params)
    _check(L, _mitsuba_to_local(TRANSFORMS["translate_scale"]))
    t = params["sigma_t.data"]
    assert dr.grad_enabled(t)
    np.testing.assert_array_equal(np.array(dr.grad(t)), g)


def test_works_with_gradients_suspended(rng):
    # mi.render runs the integrator (and so find_grid) with gradients suspended.
    T = TRANSFORMS["rotate_scale"]
    params = mi.traverse(_medium(rng.uniform(0, 2, (5, 7, 6)), T))
    with dr.suspend_grad():
        L = grid_to_local(params)
    _check(L, _mitsuba_to_local(T))
    assert not dr.grad_enabled(params["sigma_t.data"])


@pytest.mark.parametrize("name", ["rotate_scale", "two_rotations", "shear", "mirror", "far_rotated"])
@pytest.mark.parametrize("shape", [(5, 7, 6), (3, 2, 9)], ids=["5x7x6", "3x2x9"])
def test_nearest_filter_placement(rng, name, shape):
    # Under nearest the ramp comes back as whole voxel indices; the placement is then read from where
    # the index steps (bisected cell faces, fitted), starting from the printed to_local. An axis of two
    # voxels has one inner face: its scale is the printed one (six digits), hence the looser bound there.
    T = TRANSFORMS[name]
    med = _medium(rng.uniform(0, 2, shape), T, filter_type="nearest")
    params = mi.traverse(med)
    L = grid_to_local(params)
    L_true = _mitsuba_to_local(T)
    err, tol = _unit_error(L, L_true)
    assert err < (4.0 if 2 in shape else 1.0) * tol, (err, tol)  # measured: at most 0.21 and 1.02 of tol
    assert not dr.grad_enabled(params["sigma_t.data"])  # restored on the way out


def test_not_a_gridvolume():
    med = mi.load_dict({"type": "heterogeneous", "sigma_t": 1.0})
    with pytest.raises(SceneError, match="is 'sigma_t' a 'gridvolume'"):
        grid_to_local(mi.traverse(med))


@pytest.mark.parametrize("to_world, expected", [
    # translate(-1) scale(2): u = (p + 1) / 2
    (mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2),
     [[0.5, 0, 0, 0.5], [0, 0.5, 0, 0.5], [0, 0, 0.5, 0.5]]),
    # scale (4, 0.25, 1) then translate by (3, -0.5, 0.125): u = ((x - 3) / 4, (y + 0.5) * 4, z - 0.125)
    (mi.ScalarTransform4f().translate([3, -0.5, 0.125]).scale([4, 0.25, 1]),
     [[0.25, 0, 0, -0.75], [0, 4, 0, 2], [0, 0, 1, -0.125]]),
])
def test_short_binary_placements_come_back_exactly(rng, to_world, expected):
    # Written with short binary fractions, the placement is recovered bit for
    # bit, so that samples meant for voxel centres land on them.
    L = grid_to_local(mi.traverse(_medium(rng.uniform(0.1, 1, (5, 6, 7)).astype(np.float32), to_world)))
    assert np.array_equal(L[:3], np.array(expected, dtype=np.float64)), L
