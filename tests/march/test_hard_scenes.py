"""Hard scenes: each compared with the exact (float64) reference or an analytic value.

The exact reference ``rcq_exact`` sees the same camera rays (same sampler,
seed and spp) and integrates the optical depth through the interpolant
exactly, so the only difference left is raycast's midpoint quadrature at
f = 16 (error O(dt^2)) and float32 rounding.
"""

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

BG = [0.9, 0.7, 0.5]


def _pair(d, spp=2, f=16.0):
    d = dict(d)
    d["integrator"] = {"type": "raycast", "samples_per_voxel": f, "termination": 0.0}
    scene = mi.load_dict(d)
    rc = np.array(mi.render(scene, spp=spp, seed=3), dtype=np.float64)
    ex = np.array(mi.render(scene, integrator=mi.load_dict({"type": "rcq_exact"}), spp=spp, seed=3),
                  dtype=np.float64)
    assert np.all(np.isfinite(rc))
    return rc, ex


def _smooth(shape, rng):
    z, y, x = (np.linspace(0, 1, n)[..., None, None] for n in shape)
    return (1.0 + np.sin(3 * x.reshape(1, 1, -1) + 2 * y.reshape(1, -1, 1) + z.reshape(-1, 1, 1))
            * 0.5 + 0.2 * rng.uniform(size=shape)).astype(np.float32)


def _persp(origin, target, up=(0, 1, 0), res=16, fov=60):
    return {"type": "perspective", "fov": fov,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=list(up)),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}


def test_camera_inside_the_volume(rng):
    # the sensor names the medium (volpath's rule: a sensor without one starts outside every medium and sees
    # none of the cube from inside it; tests/test_review44.py)
    d = grid_scene(_smooth((8, 8, 8), rng), env=BG, sensor=_persp((0.1, 0.2, -0.3), (0, 0, 1)))
    d = {"med": d["cube"].pop("interior"), **d}
    d["cube"]["interior"] = {"type": "ref", "id": "med"}
    d["sensor"]["medium"] = {"type": "ref", "id": "med"}
    rc, ex = _pair(d)
    assert np.abs(rc - ex).max() < 1e-4
    assert rc.min() < 0.9 * min(BG)  # the medium is seen


@pytest.mark.parametrize("origin", [(3, 3, 3), (3, 0, 1e-7), (3, 1.0, 0.0)])
def test_grazing_edges_and_corners(rng, origin):
    # Looking at a corner, along a face, along an edge: many rays cross the
    # box on chords of nearly zero length or touch it.
    target = (1.0, 1.0, 1.0) if origin == (3, 3, 3) else (0.0, 1.0, 0.0)
    d = grid_scene(_smooth((6, 6, 6), rng), env=BG, sensor=_persp(origin, target, up=(0, 0, 1), fov=40))
    rc, ex = _pair(d)
    assert np.abs(rc - ex).max() < 1e-3
    assert np.abs(rc - ex).mean() < 1e-5


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 7, 7), (7, 7, 1), (1, 1, 5)])
def test_degenerate_grids(rng, shape):
    data = rng.uniform(0.2, 1.5, shape).astype(np.float32)
    # Midpoint rule against the exact integral: along a ray the interpolant
    # is smooth within cells and kinks at voxel-centre planes, where a
    # segment errs by at most dt^2/8 times the slope's jump (<= 2 * 1.3 / h_v
    # per unit length for these values): 2.6 h_v / (8 f^2) per kink. With
    # h_v = 2/7 and f = 16 that is 3.6e-4 per kink, and one seed in CI gave
    # 1.2e-4 in radiance; f = 64 divides the bound by 16 (2.3e-5 per kink).
    rc, ex = _pair(grid_scene(data, env=BG, sensor=_persp((0.4, 0.5, 3.5), (0, 0, 0), fov=45)), f=64.0)
    assert np.abs(rc - ex).max() < 1e-4


def test_anisotropic_voxels_and_rotated_scaled_box(rng):
    # A unit axis: Mitsuba 3.9.1 does not normalise rotate()'s, and with |axis| != 1 its matrix is no
    # rotation and the inverse it stores (the transpose) not its inverse. Voxels 1 x 1 x 4.
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    T = mi.ScalarTransform4f().rotate(axis.tolist(), 37).scale([0.6, 0.6, 2.4])
    d = grid_scene(_smooth((6, 6, 6), rng), to_world=T, env=BG, sensor=_persp((2.5, 3.0, 3.5), (0, 0, 0), fov=55))
    rc, ex = _pair(d)
    assert np.abs(rc - ex).max() < 1e-4


@pytest.mark.parametrize("alpha, f", [(1 - 1e-7, 0.5), (1e-9, 64.0), (1e-12, 64.0), (1.0, 64.0)])
def test_extreme_opacities(alpha, f):
    # TF slab of 8 voxel lengths, head-on: T = (1 - alpha)^8, C = c (1 - T) + L_bg T.
    a32 = float(np.float32(alpha))
    integ = {"type": "raycast", "samples_per_voxel": f, "termination": 0.0, "tf": "linear",
             "tf_points": f"0 1 0.5 0.25 {a32!r}; 10 1 0.5 0.25 {a32!r}"}
    img = np.array(mi.render(mi.load_dict(grid_scene(np.full((8, 8, 8), 5.0), integrator=integ, env=BG)), spp=1),
                   dtype=np.float64)
    T = np.exp(8 * np.log1p(-a32)) if a32 < 1 else 0.0
    expected = np.array([1, 0.5, 0.25]) * (1 - T) + np.array(BG) * T
    assert np.all(np.isfinite(img))
    # alpha = 1 - 1e-7: T = 1e-56, the slab is opaque; 1e-9 and 1e-12: T ~ 1 - 8e-9,
    # the background shows and the emitted c (1 - T) is 8e-9 * c: relative 1e-5.
    assert np.abs(img - expected).max() < 1e-6 + 1e-5 * np.abs(expected - np.array(BG)).max()


def test_optical_depth_1e4_per_step():
    # Physical mode, sigma * dt = 1e4 per step (h = 0.25, f = 1): T = 0 exactly, no NaN.
    integ = {"type": "raycast", "samples_per_voxel": 1.0, "termination": 0.0}
    img = np.array(mi.render(mi.load_dict(grid_scene(np.full((8, 8, 8), 4e4), integrator=integ, env=BG)), spp=1))
    assert np.all(img == 0.0)


def test_512_cubed_grid(rng):
    n = 512
    x = np.linspace(0, 1, n, dtype=np.float32)
    # one (Y, X) plane repeated along z, made in one allocation of the grid (the product with np.ones and the
    # sum made three 512 MiB arrays, a third of the test's time on a loaded machine)
    plane = 0.5 + (0.5 * np.sin(6 * x))[None, :] * np.cos(4 * x)[:, None]
    data = np.ascontiguousarray(np.broadcast_to(plane, (n, n, n)))
    assert data.dtype == np.float32
    d = grid_scene(data, env=BG, sensor=_persp((1.5, 2.0, 3.0), (0, 0, 0), res=8, fov=40))
    rc, ex = _pair(d, spp=1, f=2.0)
    # At f = 2 on a smooth 512^3 field the midpoint rule is already exact to 1e-5.
    assert np.abs(rc - ex).max() < 1e-4


@pytest.mark.parametrize("order", ["post", "pre", "preintegrated"])
def test_float16_data_texture(rng, order):
    # float16 rounds the data to 11 significant bits (relative 4.9e-4): on a
    # smooth TF the image moves by about that much, never more than 1e-2.
    data = _smooth((16, 16, 16), rng) / 2.2
    integ = {"type": "raycast", "order": order, "samples_per_voxel": 2.0, "tf": "linear",
             "tf_points": "0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.8"}
    scene = mi.load_dict(grid_scene(data, integrator=integ, env=BG, sensor=_persp((2, 2, 3), (0, 0, 0))))
    full = np.array(mi.render(scene, spp=1, seed=1))
    scene.integrator().set_options(data_format="float16")
    half = np.array(mi.render(scene, spp=1, seed=1))
    assert scene.integrator().renderer.grid(scene).data_format == "float16"
    assert 0 < np.abs(full - half).max() < 1e-2
