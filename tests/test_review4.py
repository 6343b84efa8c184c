r"""A user's review (fourth): scenes, scans and command lines as an outside user brings them.

Each test reproduces a bug found by trying rcq as a Mitsuba user would (the tutorials' scenes with the
integrator switched to ``raycast``, several sensors, other variants, one's own scans and folders), and
says in its comment what it failed with before the fix.
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest
from mitsuba import ScalarTransform4f as T

SIGMA, R = 0.7, 1.0


def _film(res=8):
    return {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}


def _ball_scene(integrator="raycast", inside_first=False):
    """A homogeneous absorbing ball (radius R, sigma_t SIGMA) under a unit sky; two sensors: one far
    outside looking away from the ball, one at the ball's centre whose ``medium`` is the ball's."""
    out = {"type": "perspective", "fov": 30, "film": _film(),
           "to_world": T().look_at(origin=[0, 0, 6], target=[0, 0, 12], up=[0, 1, 0])}
    # near_clip: Mitsuba's camera rays start at near_clip / cos(theta) (perspective.cpp), here 1e-6 of R
    inside = {"type": "perspective", "fov": 60, "film": _film(), "medium": {"type": "ref", "id": "med"},
              "near_clip": 1e-6, "to_world": T().look_at(origin=[0, 0, 0], target=[0.3, -0.2, -1], up=[0, 1, 0])}
    sensors = {"s0": inside, "s1": out} if inside_first else {"s0": out, "s1": inside}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator}, **sensors,
        "med": {"type": "homogeneous", "sigma_t": SIGMA, "albedo": 0.0},
        "ball": {"type": "sphere", "radius": R, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}})


def test_the_rendered_sensors_medium_starts_the_ray_inside_not_the_first_sensors():
    # Before: the camera's medium was read from scene.sensors()[0] whatever sensor mi.render was given, so
    # mi.render(scene, sensor=1) from inside the ball rendered 1.0 (no medium at all) where volpath renders
    # exp(-0.7) = 0.497 (max |diff| 0.503; a 16^3 grid in a sphere: mean 1.0 against volpath's 0.298).
    # Every camera ray from the centre crosses the radius R of the homogeneous ball: T = exp(-SIGMA R) exactly.
    expected = math.exp(-SIGMA * R)
    scene = _ball_scene()
    inside = np.array(mi.render(scene, sensor=1, spp=1))
    assert np.abs(inside - expected).max() < 2e-5
    by_object = np.array(mi.render(scene, sensor=scene.sensors()[1], spp=1))
    assert np.abs(by_object - expected).max() < 2e-5
    # the outside sensor sees the sky alone, before and after the inside render
    assert np.abs(np.array(mi.render(scene, sensor=0, spp=1)) - 1.0).max() < 1e-6
    # the same with the inside sensor first: the outside one must not start inside
    first = _ball_scene(inside_first=True)
    assert np.abs(np.array(mi.render(first, sensor=1, spp=1)) - 1.0).max() < 1e-6
    assert np.abs(np.array(mi.render(first, sensor=0, spp=1)) - expected).max() < 2e-5


@pytest.mark.xfail(strict=True, reason="not fixed: Mitsuba's sample() is not told which sensor renders; "
                   "overriding render() to note it breaks Ctrl-C (tests/test_cli_errors.py's interrupt row)")
def test_the_pre_classified_shading_takes_the_rendered_sensors_direction():
    # order="pre" with Phong shades the RGBA grid for scene.sensors()[0]'s direction whatever sensor is
    # rendered: mi.render(scene, sensor=1) differs from the same camera rendered as the only sensor (the
    # specular highlight of the other view; max |diff| 0.675 here). Not fixed (see the mark): the lead decides.
    n = 12
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    data = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.06).astype(np.float32)[..., None]

    def cam(origin):
        return {"type": "perspective", "fov": 35, "film": _film(16),
                "to_world": T().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])}

    def scene(sensors):
        return mi.load_dict({
            "type": "scene", **sensors,
            "integrator": {"type": "raycast", "order": "pre", "shading": "phong", "specular": 0.8,
                           "shininess": 8.0, "tf": "linear", "tf_points": "0 0 0 0 0; 0.3 1 0.5 0.2 0.2; 1 1 1 1 0.9"},
            "sun": {"type": "directional", "direction": [0.2, -0.4, -1.0]},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "heterogeneous", "albedo": 0.0,
                                  "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                              "to_world": T().translate(-1).scale(2)}}}})

    a, b = [0.0, 0.5, 4.0], [3.5, 1.0, -1.5]
    two = scene({"s0": cam(a), "s1": cam(b)})
    alone = np.array(mi.render(scene({"s0": cam(b)}), spp=1))
    assert np.abs(alone).max() > 0.05  # something is drawn
    assert np.abs(np.array(mi.render(two, sensor=1, spp=1)) - alone).max() < 1e-6
    # and back to the first sensor: its own direction again
    first = np.array(mi.render(scene({"s0": cam(a)}), spp=1))
    assert np.abs(np.array(mi.render(two, sensor=0, spp=1)) - first).max() < 1e-6


def _cause(exc):
    """The innermost exception (mi.render wraps an integrator's error in Dr.Jit's custom-op error)."""
    while exc.__cause__ is not None or exc.__context__ is not None:
        exc = exc.__cause__ or exc.__context__
    return exc


@pytest.mark.skipif("llvm_ad_spectral" not in mi.variants(), reason="no llvm_ad_spectral in this build")
def test_spectral_variants_render_physical_absorption_and_refuse_rgb_colours():
    # Before: in llvm_ad_spectral the sky was evaluated at wavelength 0 (a zeroed interaction's), so physical
    # absorption rendered exactly 0 everywhere (volpath 0.737 on the absorb scene), silently; a TF scene
    # failed with "TypeError: mitsuba.Spectrum.__init__(): Input has the wrong size (expected 4 elements,
    # got 3)", and rcq render said only "drjit.custom(...): error while performing a custom differentiable
    # operation. (see above)" with nothing above.
    import rcq

    try:
        rcq.set_variant("llvm_ad_spectral")
        scene = _ball_scene()
        sky = np.array(mi.render(scene, sensor=0, spp=64))
        inside = np.array(mi.render(scene, sensor=1, spp=64))
        # a white sky's spectral estimate is about 1 (wavelengths drawn per sample: noise of a few %);
        # through the ball every ray keeps exp(-SIGMA R) of it
        assert abs(sky.mean() - 1.0) < 0.05
        assert abs(inside.mean() / sky.mean() - math.exp(-SIGMA * R)) < 0.02
        tf = mi.load_dict({"type": "scene", "integrator": {"type": "raycast", "tf": "window", "tf_lo": 0.1,
                                                            "tf_hi": 0.9},
                           "cam": {"type": "perspective", "film": _film(4),
                                   "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
                           "ball": {"type": "sphere", "bsdf": {"type": "null"},
                                    "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}}})
        with pytest.raises(Exception) as info:
            mi.render(tf, spp=1)
        from rcq.errors import OptionError

        inner = _cause(info.value)
        assert isinstance(inner, OptionError) and "llvm_ad_spectral" in str(inner) and "llvm_ad_rgb" in str(inner)
    finally:
        rcq.set_variant("llvm_ad_rgb")


def test_the_cli_says_the_cause_of_an_error_raised_inside_mi_render():
    # Before: rcq's one line was Dr.Jit's wrapper, "drjit.custom(<mitsuba.python.util._RenderOp>): error while
    # performing a custom differentiable operation. (see above)", for any error that is not rcq's own.
    from rcq import cli

    try:
        try:
            raise TypeError("Input has the wrong size (expected 4 elements, got 3).")
        except TypeError as inner:
            raise RuntimeError("drjit.custom(<mitsuba.python.util._RenderOp>): error while performing a custom "
                               "differentiable operation. (see above).") from inner
    except RuntimeError as exc:
        line = cli._friendly(exc)
    assert line == "Input has the wrong size (expected 4 elements, got 3)."
