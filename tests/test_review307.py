"""review307: opaque surfaces (raycast's default ``surfaces="lit"``) in the variants and scenes a Mitsuba power user
brought (review299): black in ``llvm_ad_spectral``, too dark with the camera inside a medium's shape whose sensor
names no ``medium``, a crash in the polarized variants.

Each test names what the user did, what happened before the fix and what happens now.
"""

from __future__ import annotations

import warnings

import mitsuba as mi
import numpy as np
import pytest

import rcq

T = mi.ScalarTransform4f


def _cube(sigma: np.ndarray, box: float = 0.5, to_world=None) -> dict:
    """A cube (half-side ``box``) with a null BSDF holding an absorbing heterogeneous medium whose grid fills it."""
    return {"type": "cube", "bsdf": {"type": "null"}, "to_world": to_world or T().scale(box),
            "interior": {"type": "heterogeneous", "albedo": 0.0,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(sigma[..., None]),
                                     "to_world": T().scale(box) @ T().translate([-1, -1, -1]) @ T().scale(2)}}}


def _floor_scene(integrator: dict, floor_bsdf: dict, res: int = 16, sky: bool = True, emitter=None) -> dict:
    """review299's f1: an 8^3 absorbing grid in a cube of side 1, a floor (y = -0.6, 4 x 4) below it, a constant
    sky of radiance 1, the camera at z = 3 looking at the cube's centre."""
    d = np.random.default_rng(0).uniform(0, 1, (8, 8, 8)).astype(np.float32)
    floor = {"type": "rectangle", "bsdf": floor_bsdf,
             "to_world": T().translate([0, -0.6, 0]) @ T().rotate([1, 0, 0], -90) @ T().scale(2)}
    if emitter is not None:
        floor["emitter"] = emitter
    sd = {"type": "scene", "integrator": integrator,
          "sensor": {"type": "perspective", "fov": 40,
                     "to_world": T().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                     "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
          "floor": floor, "v": _cube(d)}
    if sky:
        sd["sky"] = {"type": "constant", "radiance": 1.0}
    return sd


def _render(sd: dict, spp: int, seeds=(0,)) -> np.ndarray:
    scene = mi.load_dict(sd)
    return np.mean([np.array(mi.render(scene, spp=spp, seed=s)) for s in seeds], axis=0)


#: the floor rows of the 16 x 16 film of :func:`_floor_scene` (the floor below the cube's shadow: rows 14-15)
FLOOR_ROWS = slice(14, 16)


@pytest.mark.skipif("llvm_ad_spectral" not in mi.variants(), reason="no llvm_ad_spectral in this build")
def test_an_opaque_floor_in_the_spectral_variant_is_lit_as_volpaths():
    """The user renders review299's f1 (a red diffuse floor, reflectance (0.9, 0.2, 0.1), under a constant sky beside
    an absorbing grid) in ``llvm_ad_spectral``. Before: every opaque surface black, no warning (the floor pixel
    (30, 16) of a 32^2 film 0/0/0, volpath's 0.870/0.195/0.099): the camera ray's surface interaction was rebuilt
    from a ray without its wavelengths, and the floor's BSDF and the sky its shadow rays meet were evaluated at 0 nm.
    Now (:data:`rcq.march.surfaces.SURFACE_WAVELENGTHS`) the floor rows' mean is volpath's (max_depth 2: the direct
    light, no medium scatters) within 3 % in each channel (raycast 1024 samples a pixel, volpath 4 x 256 over 32
    pixels; their standard errors some 0.5 %). An emissive floor (an area emitter of radiance (0.5, 0.3, 0.2), no
    sky: its light is its own radiance, none reaches it) likewise; it was black too."""
    from rcq.march import surfaces

    try:
        rcq.set_variant("llvm_ad_spectral")
        red = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.9, 0.2, 0.1]}}
        rc = _render(_floor_scene({"type": "raycast"}, red), 1024)[FLOOR_ROWS].mean((0, 1))
        vp = _render(_floor_scene({"type": "volpath", "max_depth": 2}, red), 256, range(4))[FLOOR_ROWS].mean((0, 1))
        assert vp.min() > 0.05 and np.all(np.abs(rc / vp - 1) < 0.03), (rc, vp)
        lamp = {"type": "area", "radiance": {"type": "rgb", "value": [0.5, 0.3, 0.2]}}
        grey = {"type": "diffuse"}
        rc_e = _render(_floor_scene({"type": "raycast"}, grey, sky=False, emitter=lamp), 256)[FLOOR_ROWS].mean((0, 1))
        vp_e = _render(_floor_scene({"type": "volpath", "max_depth": 2}, grey, sky=False, emitter=lamp), 256,
                       range(2))[FLOOR_ROWS].mean((0, 1))
        assert vp_e.min() > 0.1 and np.all(np.abs(rc_e / vp_e - 1) < 0.03), (rc_e, vp_e)
        with pytest.MonkeyPatch.context() as mp:  # the code before: black
            mp.setattr(surfaces, "SURFACE_WAVELENGTHS", False)
            before = _render(_floor_scene({"type": "raycast"}, red), 16)[FLOOR_ROWS]
        assert np.abs(before).max() < 1e-6, np.abs(before).max()
    finally:
        rcq.set_variant("llvm_ad_rgb")


def test_the_rgb_kernels_take_no_wavelength_nor_intensity():
    """In ``llvm_ad_rgb`` (no wavelengths, no Mueller matrices) the two switches of this review change nothing:
    review299's f1 floor scene renders the same bits with SURFACE_WAVELENGTHS and SURFACE_INTENSITY on and off."""
    from rcq.march import surfaces

    red = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.9, 0.2, 0.1]}}
    out = []
    for on in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(surfaces, "SURFACE_WAVELENGTHS", on)
            mp.setattr(surfaces, "SURFACE_INTENSITY", on)
            out.append(_render(_floor_scene({"type": "raycast"}, red, res=8), 4))
    assert out[0][FLOOR_ROWS.start // 2:].min() > 0.05 and np.array_equal(out[0], out[1])


# slow tier (session 36): [llvm_ad_spectral_polarized] (0.7 s cold); the default run keeps a polarized variant's
# floor as its unpolarized twin's in [llvm_ad_mono_polarized]
@pytest.mark.parametrize("variant", ["llvm_ad_mono_polarized",
                                     pytest.param("llvm_ad_spectral_polarized", marks=pytest.mark.slow)])
def test_an_opaque_floor_renders_in_a_polarized_variant_as_in_its_unpolarized_twin(variant):
    """The user renders review299's f3 (a diffuse floor, reflectance 0.5, under a constant sky beside an absorbing
    grid) in a polarized variant. Before: RuntimeError from nanobind, ``ray_intersect(): incompatible function
    arguments`` (the BSDF sample's weight a Mueller matrix, its ``dr.max(...) > 0`` no mask); README says polarized
    variants render as their unpolarized twins. Now (:data:`rcq.march.surfaces.SURFACE_INTENSITY`) it renders,
    and the floor rows' mean is the twin's (``llvm_ad_mono``, ``llvm_ad_spectral``) within 2 % (256 samples a
    pixel each: the twin's and the variant's rays are drawn alike, the values their intensities)."""
    if variant not in mi.variants():
        pytest.skip(f"no {variant} in this build")
    twin = variant.replace("_polarized", "")
    grey = {"type": "diffuse"}
    try:
        means = []
        for v in (variant, twin):
            rcq.set_variant(v)
            img = _render(_floor_scene({"type": "raycast"}, grey), 256)
            assert np.all(np.isfinite(img)), v
            means.append(img[FLOOR_ROWS].mean())
        assert means[1] > 0.2 and abs(means[0] / means[1] - 1) < 0.02, means
    finally:
        rcq.set_variant("llvm_ad_rgb")


def _fog_room(integrator: dict, ref: bool) -> dict:
    """review299's f2: homogeneous fog (sigma_t 0.5, absorbing) in a sphere of radius 2, the camera at z = 1 inside
    it, a diffuse ball (radius 0.3, reflectance 0.5) at the centre, a constant sky of radiance 1; the sensor names
    the fog as its medium where ``ref``."""
    sd = {"type": "scene", "integrator": integrator,
          "sensor": {"type": "perspective", "fov": 40,
                     "to_world": T().look_at(origin=[0, 0, 1], target=[0, 0, 0], up=[0, 1, 0]),
                     "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
          "sky": {"type": "constant", "radiance": 1.0},
          "fog": {"type": "homogeneous", "id": "fog", "sigma_t": 0.5, "albedo": 0.0},
          "room": {"type": "sphere", "radius": 2.0, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}},
          "ball": {"type": "sphere", "radius": 0.3, "bsdf": {"type": "diffuse"}}}
    if ref:
        sd["sensor"]["medium"] = {"type": "ref", "id": "fog"}
    return sd


def test_a_ball_inside_a_fog_sphere_whose_camera_names_no_medium_is_lit_unattenuated():
    r"""The user puts the camera inside a fog sphere (review299's f2) and forgets the sensor's ``medium`` ref. volpath
    then starts the camera rays in no medium and sees none of the fog (raycast warns of it and does the same); the
    ball's shadow rays start in the camera ray's medium (none) too and leave through the null sphere into its
    exterior (none): the ball, diffuse 0.5 under a sky of 1 that nothing occludes, has radiance
    :math:`0.5 \cdot \frac{1}{\pi}\int_{H^2} \cos\theta\, d\omega = 0.5`. Before: 0.210 at the centre pixel
    (volpath 0.505): the shadow walk's start, none, was "mended" at its first crossing, leaving the sphere, as if the
    ray had been inside the fog from 0 (a mend for surface points within a spawn offset of a boundary), each shadow
    ray attenuated by e^(-0.5 l), l ~ 1.7. Now (:attr:`rcq.renderer.VolumeRenderer.CAMERA_UNNAMED_SHADOWS`: a camera
    inside a shape whose medium its sensor does not name, the start not mended) the centre 4 x 4 pixels' mean is
    0.5 within 0.03 (256 samples a pixel); the switch off gives under 0.3. With the ref (the camera in the fog) the
    review283 walk is unchanged: the centre is far darker (volpath 0.149).

    Session 35: 256 samples a pixel (1024 before), the others 64 (256): the centre's mean over seeds 0 to 3 measured
    0.5012, 0.4985, 0.4957, 0.5040 at 64 (a spread of some 0.0035), 0.4995 to 0.5009 at 1024, so some 0.0018 at
    256: the bound 0.03 is over 15 of it; the switch off's 0.21 and the named ref's 0.149 lie 0.09 and 0.05 from
    theirs, over 10 times the spread at 64."""
    from rcq.renderer import VolumeRenderer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (raycast's warning of the camera in the room unnamed)
        now = _render(_fog_room({"type": "raycast"}, False), 256)[6:10, 6:10, 0].mean()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(VolumeRenderer, "CAMERA_UNNAMED_SHADOWS", False)
            before = _render(_fog_room({"type": "raycast"}, False), 64)[6:10, 6:10, 0].mean()
        named = _render(_fog_room({"type": "raycast"}, True), 64)[6:10, 6:10, 0].mean()
    assert abs(now - 0.5) < 0.03, now
    assert before < 0.3, before
    assert named < 0.2, named


def test_a_floor_in_a_cube_room_whose_camera_names_no_medium_is_lit_unattenuated():
    r"""review299's t42 in brief: a heterogeneous cube room (side 4, its grid's box: raycast's box path; sigma_t a
    constant 1 grid) holding the camera (at (0, 0.3, 1.5), its sensor naming no medium) and a diffuse floor
    (reflectance 0.5, y = -0.6) under a constant sky of 1. As in the fog sphere, volpath's camera and shadow rays
    start in no medium and leave into none: the floor's radiance is 0.5 (the sky's whole upper hemisphere, nothing
    occludes it). Before: the box's shadow march attenuated every shadow ray inside the box (t42's floor pixel 0.099
    for volpath's 0.816, its image mean 0.313 for 0.833); now
    (:attr:`rcq.renderer.VolumeRenderer.CAMERA_UNNAMED_SHADOWS`) the review283 walk from the camera ray's medium at
    the floor: the bottom rows' mean 0.5 within 0.03 (256 samples a pixel), the switch off under 0.3 (64).

    Session 36: 256 and 64 samples a pixel (1024 and 256 before): the mean over seeds 0 to 3 measured 0.4999,
    0.5026, 0.5022, 0.4983 at 256 (0.4941 to 0.4995 at 64), so a spread of some 0.002: the bound 0.03 is over 10
    of it; the switch off measured 0.0373 to 0.0381 at 64, 0.26 below its bound."""
    from rcq.renderer import VolumeRenderer

    sigma = np.ones((4, 4, 4), dtype=np.float32)
    sd = {"type": "scene", "integrator": {"type": "raycast"},
          "sensor": {"type": "perspective", "fov": 40,
                     "to_world": T().look_at(origin=[0, 0.3, 1.5], target=[0, -0.6, 0], up=[0, 1, 0]),
                     "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
          "sky": {"type": "constant", "radiance": 1.0},
          "floor": {"type": "rectangle", "bsdf": {"type": "diffuse"},
                    "to_world": T().translate([0, -0.6, 0]) @ T().rotate([1, 0, 0], -90) @ T().scale(1.5)},
          "v": _cube(sigma, box=2.0)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        now = _render(sd, 256)[12:16, 4:12, 0].mean()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(VolumeRenderer, "CAMERA_UNNAMED_SHADOWS", False)
            before = _render(sd, 64)[12:16, 4:12, 0].mean()
    assert abs(now - 0.5) < 0.03, now
    assert before < 0.3, before
