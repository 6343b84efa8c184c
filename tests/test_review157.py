r"""review157: media far from the origin, what was still float32 after review146 and review152.

A user places a scan where its header puts it (its grid's ``to_world`` translated by s (1, -0.7, 0.4), s = 1e3 or
1e4, the camera and the sun with it) and renders it as a scattering medium in its grid's box (a ``cube`` whose
``to_world`` is the grid's: the renderer's box path, no shape walk). review152 formed the shadow rays' unit-cube
origin in float64 for a medium in a shape (``rcq.march.scatter._shadow_frame``); the grid's box march
(:func:`rcq.march.scatter.shadow_transmittance`) kept ``M @ x`` in float32, which cancels numbers of the
translation's size: for a grid whose side is not a power of two (2.6 here) its unit coordinates near 1e4 / 2.6 were
rounded to float32's ulp there, 2.4e-4 of the box (6e-4 world units). The twin is
:func:`rcq.march.scatter_ref.shadow_transmittance_ref` (the unit frame and the slab test in float64 from the
float32 points, the same segments marched in float64). Numbers measured on llvm_ad_rgb.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.scatter_ref import shadow_transmittance_ref
from tests.test_review146 import DIRECTION, T, _data

HALF = 1.3  # the grid's box [-1.3, 1.3]^3 + s: its side 2.6, not a power of two (M's scale 1 / 2.6 rounds)


def _box_scene(s, half=HALF, albedo=0.8):
    """review152's grid of blobs (scale 2, albedo 0.8, physical mode) in its grid's box of side 2 ``half`` about
    s DIRECTION (the ``cube``'s ``to_world`` is the grid's), a sun along (-1, -0.3, -0.2) of irradiance 3."""
    shift = DIRECTION * s
    box = T().translate(shift.tolist()).scale(half)
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "cube": {"type": "cube", "to_world": box, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": albedo, "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                                          "to_world": box @ T().translate([-1, -1, -1]).scale(2)}}},
        "sun": {"type": "directional", "direction": [-1.0, -0.3, -0.2], "irradiance": 3.0},
        "sensor": {"type": "perspective", "fov": 30.0, "to_world": T().look_at(
            origin=(shift + [0.4, 1.0, 5.2]).tolist(), target=shift.tolist(), up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}})


def _shadow(scene, x32, w32):
    """The renderer's shadow transmittance (its scattering's exit and switch, its shadow step) from the points."""
    from rcq.march import scatter

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mi.render(scene, spp=1)  # the renderer's set-up, as a user's first render does it
    R = scene.integrator().renderer
    assert R._box_path
    g = R.grids(scene)[0]
    sc = R.scattering(scene, g)
    assert sc.exit is None
    o = R.options
    dt = g.voxel_length / min(o.shadow_samples_per_voxel, o.samples_per_voxel)
    shadow = scatter.make_shadow(g, mi.Float(dt), sc.exit, sc.exact)
    T_ = shadow(mi.Point3f(*x32.T), mi.Vector3f(*w32.T), mi.Float(dr.inf))
    return np.array(T_, np.float64), g, dt


# slow tier (session 36): s = 0 and 1e3 (0.1 to 0.2 s cold each); the default run keeps the box path's shadow
# rays against the twin at 1e4, where float32 before was furthest off (3.1e-4), in [10000.0]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4])
def test_shadow_rays_through_the_grids_box_far_from_the_origin(s):
    r"""1000 shadow rays from points of the grid's box (within 1.2 of its centre along each axis), random directions,
    marched by the renderer's own shadow march (:func:`rcq.march.scatter.make_shadow` of its grid, the box path's
    ``exit`` None) against the twin (T from 0.011 to 0.89). Before (``M @ x`` in float32,
    ``VolumeRenderer.exact_shadows = False``): max |T - T_twin| 1.9e-7 at the origin, 1.8e-5 at 1e3, 3.1e-4 at 1e4;
    now 1.9e-7, 1.5e-7, 2.0e-7. Bound 1e-6, review152's for the same march (the optical depth a float32 sum of at
    most 2.6 sqrt(3) / dt = 97 segments: 2^-24 (97 + 8) relative on tau if every rounding went one way, |dT| <= T
    tau 6.3e-6 <= e^-1 6.3e-6 = 2.3e-6; random roundings give about a tenth of that, 2e-7 measured)."""
    rng = np.random.default_rng(1)
    shift = DIRECTION * s
    x32 = (shift + rng.uniform(-1.2, 1.2, (1000, 3))).astype(np.float32)
    w = rng.normal(size=(1000, 3))
    w32 = (w / np.linalg.norm(w, axis=1, keepdims=True)).astype(np.float32)
    got, grid, dt = _shadow(_box_scene(s), x32, w32)
    ref = shadow_transmittance_ref(grid, x32.astype(np.float64), w32.astype(np.float64), np.inf, dt)
    assert ref.min() < 0.3 and ref.max() > 0.7
    err = np.abs(got - ref).max()
    assert err <= 1e-6, err


def _homogeneous_ball(s, radius=0.6, half=0.03, res=12):
    """A homogeneous medium (sigma_t 1, albedo 0) in a sphere of ``radius`` about (s, s, s), a constant sky of 1,
    an orthographic view along -z of the film [-half, half]^2 about the centre: every ray passes within
    ``half`` sqrt(2) of the axis through the sphere's poles."""
    c = [s, s, s]
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "orthographic",
                   "to_world": T().translate(c).scale([half, half, 1.0]).look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                                up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant"},
        "ball": {"type": "sphere", "center": c, "radius": radius, "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "albedo": 0.0, "sigma_t": 1.0}}})


@pytest.mark.parametrize("s", [0.0, 1e3, 1e4])
def test_a_homogeneous_sphere_far_from_the_origin_keeps_its_poles(s):
    r"""A user renders a homogeneous medium (sigma_t 1) in a sphere of radius 0.6 placed at (s, s, s), seen along
    -z through its poles (12 x 12 pixel centres within 0.03 of the axis). rcq bounds a homogeneous medium by its
    shapes' box (:func:`rcq.march.extent.medium_box`), Mitsuba's float32 ``bbox()``: ``m_center + m_radius``
    rounded to float32, 10000.6 to 10000.599609 (float32's ulp there 9.8e-4), 3.9e-4 inside the pole, and the walk's
    float64 pieces (review146) were clipped to it. Before: T of the rays through the poles exp(-(chord - 7.8e-4)),
    the largest relative error against exp(-chord) 7.9e-8 at the origin, 2.8e-5 at 1e3 (4 rays of 144 over 1e-5),
    7.5e-4 at 1e4 (52 of 144); now the box is widened by two float32 ulps of its coordinates: 7.9e-8, 8.6e-8,
    7.8e-8. The twin: each float32 ray's chord of the ball (the float32 centre and radius Mitsuba holds) by the
    float64 quadratic (:func:`tests.test_review146._sphere_piece`). Bound 1e-6 (float32's T of a constant medium
    over a chord of 1.2: its optical depth and exp, a few 2^-24 = 6e-8 relative)."""
    from tests import test_review146 as r146

    scene = _homogeneous_ball(s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mi.render(scene, spp=1)  # the renderer's set-up, as a user's first render does it
    R = scene.integrator().renderer
    assert not R._box_path
    ray = r146._rays(scene)
    _, Tr, _, _ = R.trace(scene, ray)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    o, d = np.broadcast_arrays(o, d)
    M = np.array(mi.traverse(scene.shapes()[0])["to_world"].matrix, np.float32).reshape(4, 4)
    r = float(np.linalg.norm(M[:3, 0].astype(np.float64)))
    t0, t1 = r146._sphere_piece(o, d, M[:3, 3].astype(np.float64), r)
    ref = np.exp(-(t1 - t0))
    assert np.all(t1 - t0 > 1.19)
    rel = np.abs(np.array(Tr, np.float64) / ref - 1.0).max()
    assert rel <= 1e-6, rel
