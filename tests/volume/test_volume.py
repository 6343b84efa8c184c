"""The grid lookup matches gridvolume's conventions exactly."""

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.volume.grid import Grid, find_grid, trilinear_ref
from tests.conftest import grid_scene


def _random_transform(rng):
    axis = rng.normal(size=3)
    # Mitsuba's rotate() takes a unit axis: it neither normalises it nor inverts the result (the
    # transpose is stored as the inverse), and with a one-voxel axis such a grid cannot be placed
    # from its lookups and bounding box (rcq.volume.placement).
    axis /= np.linalg.norm(axis)
    return (
        mi.ScalarTransform4f()
        .translate(rng.uniform(-0.3, 0.3, 3).tolist())
        .rotate(axis.tolist(), float(rng.uniform(0, 180)))
        .scale(rng.uniform(0.4, 1.6, 3).tolist())
    )


def test_texture_matches_twin_and_mitsuba(rng):
    shape = tuple(int(s) for s in rng.integers(1, 9, 3))  # non-cubic, 1-voxel axes included
    while shape.count(1) == 2:  # a rotated line of voxels cannot be placed (rcq.volume.placement)
        shape = tuple(int(s) for s in rng.integers(1, 9, 3))
    data = rng.uniform(0, 3, shape).astype(np.float32)
    scene = mi.load_dict(grid_scene(data, to_world=_random_transform(rng), scale=1.7))
    grid = find_grid(scene)
    assert grid.resolution == shape[::-1]
    # Points over the whole box and beyond it (clamping at the border).
    u = rng.uniform(-0.2, 1.2, (3000, 3))
    ours = np.array(grid.lookup.eval(mi.Point3f(*u.T.astype(np.float32)))[0], dtype=np.float64)
    ref = trilinear_ref(data, u)
    assert np.abs(ours - ref).max() < 1e-5 * 3
    # Mitsuba's own medium at the same (inside) points, in world space.
    inside = np.all((u > 0) & (u < 1), axis=1)
    w = (grid.to_world @ np.c_[u[inside], np.ones(inside.sum())].T).T[:, :3]
    mei = dr.zeros(mi.MediumInteraction3f, int(inside.sum()))
    mei.p = mi.Point3f(*w.T.astype(np.float32))
    sigma_t = np.array(scene.shapes()[0].interior_medium().get_scattering_coefficients(mei)[2])[0]
    # float32 positions: 1e-4 of the data range.
    assert np.abs(sigma_t - 1.7 * ref[inside]).max() < 1e-4 * 3 * 1.7


def test_anisotropic_voxel_length():
    data = np.zeros((4, 2, 8), dtype=np.float32)  # Z=4, Y=2, X=8
    T = mi.ScalarTransform4f().scale([2.0, 1.0, 0.5])
    grid = find_grid(mi.load_dict(grid_scene(data, to_world=T)))
    # World extents 4 x 2 x 1 over 8 x 2 x 4 voxels: edges 0.5, 1, 0.25.
    np.testing.assert_allclose(grid.voxel_size, [0.5, 1.0, 0.25], rtol=1e-6)
    assert abs(grid.voxel_length - 0.25) < 1e-7


def test_grid_dataclass_roundtrip():
    g = Grid(data=np.ones((2, 3, 4), np.float32), to_local=np.eye(4))
    assert g.resolution == (4, 3, 2)
