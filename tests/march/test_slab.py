"""Analytic slabs seen head-on.

A homogeneous slab of thickness d and extinction sigma, emitting colour c
per unit opacity, in front of a background L_bg: the emission-absorption
integral gives

    C = c (1 - e^{-sigma d}) + L_bg e^{-sigma d}.

The ray caster's discrete sum telescopes to the same value for any step
(sum_k T_k alpha_k c = c (1 - prod_k (1 - alpha_k))) provided the step
opacities are corrected for their lengths and the last, shorter segment is
handled: so this holds to float rounding for every f, including 0.5.
"""

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

BG = [0.3, 0.6, 0.9]


def _render(scene_dict):
    return np.array(mi.render(mi.load_dict(scene_dict), spp=1), dtype=np.float64)


@pytest.mark.parametrize("f", [0.5, 1.0, 3.3, 32.0])
def test_emissive_slab_tf(f):
    # Cube [-1, 1]^3, 8^3 voxels: h = 0.25, d = 2 (ray along -z through the
    # whole box). TF: constant colour c, opacity alpha per voxel length, so
    # sigma = -ln(1 - alpha)/h and sigma d = -8 ln(1 - alpha).
    alpha, c = 0.2, np.array([1.0, 0.5, 0.25])
    tf = {"type": "raycast", "samples_per_voxel": f, "termination": 0.0, "tf": "linear",
          "tf_points": f"0 {c[0]} {c[1]} {c[2]} {alpha}; 10 {c[0]} {c[1]} {c[2]} {alpha}"}
    img = _render(grid_scene(np.full((8, 8, 8), 5.0), integrator=tf, env=BG))
    T = (1 - alpha) ** 8
    expected = c * (1 - T) + np.array(BG) * T
    assert np.abs(img - expected).max() < 1e-5


@pytest.mark.parametrize("f", [0.5, 1.7, 32.0])
def test_emissive_slab_tf_anisotropic(f):
    # Grid (X, Y, Z) = (3, 5, 7) on a box 1.2 x 2 x 3: voxel edges 0.4, 0.4,
    # 3/7, so h = 0.4 (the smallest edge) and the slab along z, d = 3 thick,
    # is d/h = 7.5 voxel lengths: T = (1 - alpha)^7.5.
    alpha, c = 0.3, np.array([0.2, 0.9, 0.4])
    tf = {"type": "raycast", "samples_per_voxel": f, "termination": 0.0, "tf": "linear",
          "tf_points": f"0 {c[0]} {c[1]} {c[2]} {alpha}; 10 {c[0]} {c[1]} {c[2]} {alpha}"}
    to_world = mi.ScalarTransform4f().scale([0.6, 1.0, 1.5])
    img = _render(grid_scene(np.full((7, 5, 3), 5.0), integrator=tf, to_world=to_world, env=BG))
    T = (1 - alpha) ** 7.5
    expected = c * (1 - T) + np.array(BG) * T
    assert np.abs(img - expected).max() < 1e-5


@pytest.mark.parametrize("f", [0.5, 2.0, 32.0])
def test_absorbing_slab_physical_anisotropic(f):
    # Non-cubic grid (X, Y, Z) = (3, 5, 7) on a box scaled to 1.2 x 2 x 3:
    # the slab along z is d = 2 * 1.5 = 3 thick. Data 0.5, scale 0.8:
    # sigma = 0.4, T = exp(-1.2). Anisotropic voxels 0.8 x 0.8 x 0.857.
    to_world = mi.ScalarTransform4f().scale([0.6, 1.0, 1.5])
    integ = {"type": "raycast", "samples_per_voxel": f, "termination": 0.0}
    img = _render(grid_scene(np.full((7, 5, 3), 0.5), integrator=integ, to_world=to_world,
                             env=BG, scale=0.8))
    expected = np.array(BG) * np.exp(-0.4 * 3.0)
    assert np.abs(img - expected).max() < 1e-5


def test_empty_volume_shows_background_exactly():
    integ = {"type": "raycast", "samples_per_voxel": 4.0}
    img = _render(grid_scene(np.zeros((4, 4, 4)), integrator=integ, env=BG))
    assert np.all(img == np.array(BG, dtype=np.float32))


def test_early_termination_bounds_the_error():
    # Optical depth 20 in total: with termination at T < 1e-3 the ray stops
    # and drops at most 1e-3 of the background.
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "termination": 1e-3}
    img = _render(grid_scene(np.full((8, 8, 8), 10.0), integrator=integ, env=[1, 1, 1]))
    assert np.all(img >= 0) and np.all(img < 1e-3)


def test_envmap_background_seen_through_volume():
    # An envmap behind a slab of T = exp(-1): each pixel is T times the
    # envmap's radiance in its direction, which Mitsuba's own emitter gives.
    import drjit as dr

    rng = np.random.default_rng(0)
    bitmap = mi.Bitmap(rng.uniform(0.2, 1.0, (16, 32, 3)).astype(np.float32))
    d = grid_scene(np.full((4, 4, 4), 0.5), integrator={"type": "raycast", "termination": 0.0},
                   res=(6, 6))
    d["env"] = {"type": "envmap", "bitmap": bitmap}
    scene = mi.load_dict(d)
    img = np.array(mi.render(scene, spp=1, seed=3), dtype=np.float64)
    # Orthographic camera looking down -z: every ray has direction (0, 0, -1).
    si = dr.zeros(mi.SurfaceInteraction3f, 1)
    si.wi = mi.Vector3f(0, 0, 1)
    L = np.array(scene.environment().eval(si), dtype=np.float64).ravel()
    assert np.abs(img - np.exp(-1.0) * L).max() < 1e-5
