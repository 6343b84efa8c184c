"""review290 (review281's finding 5): gradients with respect to the delta lights' colours in single scattering.

A user fitting a sun's irradiance (``sun.irradiance.value``) with raycast in physical mode was refused ("which
raycast does not differentiate"), where prbvolpath derives it. Now a ``directional``'s ``irradiance``, a
``point``'s and a ``spot``'s ``intensity`` are derived in reverse and forward mode through the single-scattering
source (its share of light l is ``alb p_l T_l c_l u_l(x)``, linear in the colour c_l).

Expected values: with no environment (and env_samples=0) the light is the image's only source, so each channel of
the image is ``c_ch * S_ch`` (S independent of c: the march, its samples and the shadow rays do not read the
colour) and d(sum W I)/d c_ch = sum W_ch I_ch / c_ch exactly, at the same seed. Measured before: RuntimeError
(OptionError) for each key; after: the reverse and forward gradients agree with that to 4e-7 relative (float32
sums), e.g. the sun's (1.6143919, 1.2891897, 1.3754852) against (1.61439185, 1.28918942, 1.37548465).
The environment's radiance and the phase function's g stay refused, by name (their gradient would be 0)."""

import numpy as np
import pytest

import rcq  # noqa: F401  (sets the variant)

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")

T = mi.ScalarTransform4f
KEYS = {"directional": "sun.irradiance.value", "point": "lamp.intensity.value", "spot": "lamp.intensity.value"}


def _scene(kind, sky=None, g=0.0, env_samples=0):
    rng = np.random.default_rng(1)
    data = ((0.5 + rng.random((6, 6, 6, 1))) * 1.5).astype(np.float32)
    d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": env_samples, "samples_per_voxel": 4},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0.3, -3.5, 0.8], target=[0, 0, 0], up=[0, 0, 1]),
                    "sampler": {"type": "independent", "sample_count": 1},
                    "film": {"type": "hdrfilm", "width": 12, "height": 10, "rfilter": {"type": "box"}}},
         "vol": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.7, "phase": {"type": "hg", "g": g},
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}}
    if kind == "directional":
        d["sun"] = {"type": "directional", "direction": [-0.3, 0.5, -1.0],
                    "irradiance": {"type": "rgb", "value": [3.0, 2.0, 1.0]}}
    elif kind == "point":
        d["lamp"] = {"type": "point", "position": [1.5, -1.5, 2.0],
                     "intensity": {"type": "rgb", "value": [30.0, 20.0, 10.0]}}
    else:
        d["lamp"] = {"type": "spot", "cutoff_angle": 25, "beam_width": 15,
                     "to_world": T().look_at(origin=[1.5, -1.5, 2.0], target=[0, 0, 0], up=[0, 0, 1]),
                     "intensity": {"type": "rgb", "value": [30.0, 20.0, 10.0]}}
    if sky is not None:
        d["sky"] = {"type": "constant", "radiance": sky}
    return mi.load_dict(d)


W = np.random.default_rng(3).random((10, 12, 3)).astype(np.float32)
W[0, 0] = 0.0  # (a hard input: a pixel of weight 0, one of weight 1)
W[1, 1] = 1.0


def _loss(img):
    return float(np.sum(np.array(img, dtype=np.float64) * W))


# slow tier (session 35): [point] (1.1 s cold); the default run keeps the colour gradient of delta lights in
# [directional] and [spot], and a point light's single scattering gradient in
# tests/test_review126.py::test_albedo_grid_gradient_is_the_central_difference_of_the_render
@pytest.mark.parametrize("kind", ["directional", pytest.param("point", marks=pytest.mark.slow), "spot"])
def test_light_colour_gradient_is_the_linear_one(kind):
    """Reverse and forward mode against sum W_ch I_ch / c_ch (the image is linear in the colour, channel by
    channel); the primal image with the gradient enabled is the one without, bit for bit."""
    sc, key = _scene(kind), KEYS[kind]
    p = mi.traverse(sc)
    img0 = np.array(mi.render(sc, seed=0, spp=2), dtype=np.float64)
    assert img0.max() > 0.01  # (the light reaches the camera)
    c0 = np.array(p[key], dtype=np.float64).ravel()
    want = np.array([np.sum(W[..., ch] * img0[..., ch]) / c0[ch] for ch in range(3)])
    dr.enable_grad(p[key])
    p.update()
    img = mi.render(sc, p, seed=0, spp=2)
    assert np.array_equal(np.array(img), img0.astype(np.float32))
    dr.backward(dr.sum(img * mi.TensorXf(W), axis=None))
    rev = np.array(dr.grad(p[key]), dtype=np.float64).ravel()
    np.testing.assert_allclose(rev, want, rtol=1e-5)
    dr.disable_grad(p[key])
    p.update()
    p = mi.traverse(sc)
    dr.enable_grad(p[key])
    p.update()
    img = mi.render(sc, p, seed=0, spp=2)
    for ch in range(3):
        t = [0.0, 0.0, 0.0]
        t[ch] = 1.0
        dr.set_grad(p[key], mi.Color3f(*t))
        dr.forward_to(img)
        fwd = _loss(dr.grad(img))
        assert fwd == pytest.approx(want[ch], rel=1e-5)
        img = mi.render(sc, p, seed=0, spp=2)


def test_spot_intensity_central_difference():
    """The spot's red intensity against a central difference of the render (float32 images, a linear loss:
    exact but for rounding; h half the value)."""
    sc = _scene("spot")
    key = KEYS["spot"]
    p = mi.traverse(sc)
    c0 = np.array(p[key], dtype=np.float64).ravel()
    out = []
    for s in (1.0, -1.0):
        p[key] = mi.Color3f(float(c0[0] + s * 15.0), float(c0[1]), float(c0[2]))
        p.update()
        out.append(_loss(mi.render(sc, seed=0, spp=2)))
    p[key] = mi.Color3f(*(float(v) for v in c0))
    p.update()
    fd = (out[0] - out[1]) / 30.0
    p = mi.traverse(sc)
    dr.enable_grad(p[key])
    p.update()
    img = mi.render(sc, p, seed=0, spp=2)
    dr.backward(dr.sum(img * mi.TensorXf(W), axis=None))
    assert float(np.array(dr.grad(p[key])).ravel()[0]) == pytest.approx(fd, rel=1e-4)


def test_two_lights_each_its_own():
    """A sun and a point light: each one's gradient is its own share (the other's colour set to 0 leaves the
    image of the first alone: its linear expectation from that image)."""
    img_sun = np.array(mi.render(_scene("directional"), seed=0, spp=1), dtype=np.float64)
    both = mi.load_dict(_scene_dict_both())
    p = mi.traverse(both)
    p["lamp.intensity.value"] = mi.Color3f(0.0, 0.0, 0.0)
    p.update()
    only_sun = np.array(mi.render(both, seed=0, spp=1), dtype=np.float64)
    np.testing.assert_allclose(only_sun, img_sun, rtol=1e-6, atol=1e-7)
    p["lamp.intensity.value"] = mi.Color3f(30.0, 20.0, 10.0)
    p.update()
    want = np.array([np.sum(W[..., ch] * img_sun[..., ch]) / c for ch, c in enumerate((3.0, 2.0, 1.0))])
    p = mi.traverse(both)
    dr.enable_grad(p["sun.irradiance.value"])
    dr.enable_grad(p["lamp.intensity.value"])
    p.update()
    img = mi.render(both, p, seed=0, spp=1)
    dr.backward(dr.sum(img * mi.TensorXf(W), axis=None))
    np.testing.assert_allclose(np.array(dr.grad(p["sun.irradiance.value"]), dtype=np.float64).ravel(), want,
                               rtol=1e-5)
    assert np.all(np.array(dr.grad(p["lamp.intensity.value"])) > 0.0)


def _scene_dict_both():
    rng = np.random.default_rng(1)
    data = ((0.5 + rng.random((6, 6, 6, 1))) * 1.5).astype(np.float32)
    return {"type": "scene", "integrator": {"type": "raycast", "env_samples": 0, "samples_per_voxel": 4},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at(origin=[0.3, -3.5, 0.8], target=[0, 0, 0], up=[0, 0, 1]),
                       "sampler": {"type": "independent", "sample_count": 1},
                       "film": {"type": "hdrfilm", "width": 12, "height": 10, "rfilter": {"type": "box"}}},
            "vol": {"type": "cube", "bsdf": {"type": "null"},
                    "interior": {"type": "heterogeneous", "albedo": 0.7, "phase": {"type": "hg", "g": 0.0},
                                 "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                             "to_world": T().translate([-1, -1, -1]).scale(2)}}},
            "sun": {"type": "directional", "direction": [-0.3, 0.5, -1.0],
                    "irradiance": {"type": "rgb", "value": [3.0, 2.0, 1.0]}},
            "lamp": {"type": "point", "position": [1.5, -1.5, 2.0],
                     "intensity": {"type": "rgb", "value": [30.0, 20.0, 10.0]}}}


@pytest.mark.parametrize("key", ["sky.radiance.value"])
def test_still_refused_by_name(key):
    """The environment's radiance is not derived: refused naming the key (no silent 0)."""
    sc = _scene("directional", sky=0.5, g=0.3, env_samples=1)
    p = mi.traverse(sc)
    dr.enable_grad(p[key])
    p.update()
    with pytest.raises(Exception) as e:
        img = mi.render(sc, p, seed=0, spp=1)
        dr.backward(dr.sum(img, axis=None))
    assert key in str(e.value) + str(e.value.__cause__)


# slow tier (session 36): [directional-0.3] and [spot-0.3]; the default run keeps d loss / d g against a central
# difference in [directional-0.0] (the sun, the isotropic branch) and [point--0.5] (a positional light's direction
# at each sample, as the spot's; g < 0)
@pytest.mark.parametrize("kind,g", [pytest.param("directional", 0.3, marks=pytest.mark.slow),
                                    pytest.param("spot", 0.3, marks=pytest.mark.slow), ("directional", 0.0),
                                    ("point", -0.5)])
def test_phase_g_central_difference(kind, g):
    """d loss / d g of an ``hg`` phase (toward the delta lights) against a central difference of the render at
    h = 0.01 (hg is smooth in g: the difference's O(h^2) error is below 1e-4 relative here); g = 0, the isotropic
    branch of the value (rcq.optics.phase.hg's INV_4PI), still has the derivative 3 cos / (4 pi) per light.
    Before: refused ('phase_function.g' not differentiated); measured after at g = 0.3: the sun's -11.733109
    (reverse), -11.733131 (forward) against -11.733092, the spot's -13.19955 against -13.19904."""
    sc = _scene(kind, g=g)
    key = "vol.interior_medium.phase_function.g"
    p = mi.traverse(sc)
    h, out = 0.01, []
    for s in (1.0, -1.0):
        p[key] = g + s * h
        p.update()
        out.append(_loss(mi.render(sc, seed=0, spp=2)))
    p[key] = g
    p.update()
    fd = (out[0] - out[1]) / (2 * h)
    assert abs(fd) > 0.1
    p = mi.traverse(sc)
    dr.enable_grad(p[key])
    p.update()
    img = mi.render(sc, p, seed=0, spp=2)
    dr.backward(dr.sum(img * mi.TensorXf(W), axis=None))
    assert float(np.array(dr.grad(p[key])).ravel()[0]) == pytest.approx(fd, rel=2e-4)
    p = mi.traverse(sc)
    dr.enable_grad(p[key])
    p.update()
    img = mi.render(sc, p, seed=0, spp=2)
    dr.set_grad(p[key], 1.0)
    dr.forward_to(img)
    assert _loss(dr.grad(img)) == pytest.approx(fd, rel=2e-4)


def test_phase_g_refused_with_the_environment_sampled():
    """g with the environment's directions drawn (env_samples > 0): refused naming the key and why (those
    weights' derivative is not taken: a part of the gradient would be missing silently)."""
    sc = _scene("directional", sky=0.5, g=0.3, env_samples=1)
    p = mi.traverse(sc)
    key = "vol.interior_medium.phase_function.g"
    dr.enable_grad(p[key])
    p.update()
    with pytest.raises(Exception) as e:
        img = mi.render(sc, p, seed=0, spp=1)
        dr.backward(dr.sum(img, axis=None))
    text = str(e.value) + str(e.value.__cause__)
    assert "phase_function.g" in text and "env_samples" in text


def test_environment_refusal_says_why():
    """The constant environment's radiance: the refusal names the key and why (its two paths not derived)."""
    sc = _scene("directional", sky=0.5, env_samples=1)
    p = mi.traverse(sc)
    dr.enable_grad(p["sky.radiance.value"])
    p.update()
    with pytest.raises(Exception) as e:
        mi.render(sc, p, seed=0, spp=1)
    text = str(e.value) + str(e.value.__cause__)
    assert "'sky.radiance.value'" in text and "seen through the medium" in text and "irradiance.value" in text


# slow tier (session 34): the default run keeps the sun's irradiance gradient in
# tests/test_review290.py::test_light_colour_gradient_is_the_linear_one[directional] (reverse and forward against the
# image's exact linearity in the colour); prbvolpath's expectation (8 x 1024 spp) in the slow tier alone
@pytest.mark.slow
def test_sun_gradient_against_prbvolpath_in_expectation():
    """The sun's irradiance gradient against Mitsuba's prbvolpath (max_depth=2: single scattering, the same scene)
    in expectation: prbvolpath's mean of 8 renders at 1024 spp (its standard error about 0.1 %). Measured: raycast
    0.31 to 0.61 % below it per channel (1.63684 against 1.64689 in red), the midpoint rule's step loss its own
    warning bounds (about 1 % at samples_per_voxel 2, a quarter of it at 4); allowed 1.5 %."""
    key = "sun.irradiance.value"
    got = {}
    for name, spp, reps in (("raycast", 64, 1), ("prbvolpath", 1024, 8)):
        gs = []
        for r in range(reps):
            d = _scene_dict_both()
            del d["lamp"]
            if name == "prbvolpath":
                d["integrator"] = {"type": "prbvolpath", "max_depth": 2}
            sc = mi.load_dict(d)
            p = mi.traverse(sc)
            dr.enable_grad(p[key])
            p.update()
            img = mi.render(sc, p, seed=r, spp=spp)
            dr.backward(dr.sum(img * mi.TensorXf(W), axis=None))
            gs.append(np.array(dr.grad(p[key]), dtype=np.float64).ravel())
        got[name] = np.mean(gs, axis=0)
    assert np.all(got["prbvolpath"] > 0.5)
    np.testing.assert_allclose(got["raycast"], got["prbvolpath"], rtol=0.015)


def test_several_media_refuse_a_light_colour():
    """Two media under a sun: several media's gradients take their sigma_t alone, so the sun's irradiance is
    refused naming it (its gradient would have been dropped: 0 silently)."""
    d = _scene_dict_both()
    del d["lamp"]
    data = np.random.default_rng(2).random((4, 4, 4, 1)).astype(np.float32)
    d["vol2"] = {"type": "sphere", "radius": 0.3, "center": [0, 0, 1.6], "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.5,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                          "to_world": T().translate([-0.3, -0.3, 1.3]).scale(0.6)}}}
    sc = mi.load_dict(d)
    p = mi.traverse(sc)
    dr.enable_grad(p["sun.irradiance.value"])
    p.update()
    with pytest.raises(Exception) as e:
        img = mi.render(sc, p, seed=0, spp=1)
        dr.backward(dr.sum(img, axis=None))
    text = str(e.value) + str(e.value.__cause__)
    assert "several volumes" in text and "'sun.irradiance.value'" in text
