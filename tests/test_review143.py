r"""Review 143: gradients of a constant albedo, the refusal of several volumes, and forward mode's memory with
single scattering (issue 17). Each test's docstring says what the user does, what happened before and what
happens now, with numbers.

**The constant albedo** (``<float name="albedo">``, ``<rgb name="albedo">``, a ``constvolume``; ``mi.traverse``
gives ``medium.albedo.value.value``), which Mitsuba's volumetric tutorials optimise. Single scattering's radiance is
linear in the albedo :math:`\varpi`: :math:`J = \varpi K`, with K (phase function, lights, shadow transmittance)
and every transmittance independent of :math:`\varpi` (sigma_t is its own parameter). The loss
:math:`\mathcal{L}(\varpi) = \sum_p w_p I_p(\varpi)` is therefore :math:`\mathcal{L}_0 + \varpi\,\mathcal{L}'`
exactly, and its central difference :math:`(\mathcal{L}(\varpi + h) - \mathcal{L}(\varpi - h)) / 2h` is the
derivative for any h (no truncation error), up to the rounding of the two renders.

**Tolerance of a central difference.** The losses are summed in float64 from the float32 images, so what is left
is the images' own float32 rounding: a pixel is a sum over the march's samples (at most a few hundred here) of
products of a handful of rounded factors, each rounded by at most :math:`2^{-24}` relative, and its compensated
compositing adds no error growing with the number of samples. Bounding each pixel's relative error by
:math:`\delta = 2^{-24} \cdot 256 \approx 1.5\times10^{-5}` (256 rounded operations in a row, far more than a
sample's chain), the difference is off by at most :math:`\delta (|\mathcal{L}_+| + |\mathcal{L}_-|) / 2h`, and the
reverse-mode gradient, a float32 sum of the same products, by :math:`\delta\,|g|`. The tests allow that sum.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError

T = mi.ScalarTransform4f
BOX = T().translate(-1).scale(2.0)
MEDIUM = "object.interior_medium"
ALBEDO = f"{MEDIUM}.albedo.value.value"
SIGMA = f"{MEDIUM}.sigma_t.data"
DELTA = 2.0 ** -24 * 256  # the pixels' relative float32 error bound (module docstring)
SEED, SEED_GRAD = 3, 7
LIGHTS = {
    "directional": {"type": "directional", "direction": [0.3, -1, -0.5], "irradiance": 2.0},
    "point": {"type": "point", "position": [0.5, 2.0, 1.5], "intensity": 5.0},
    "constant": {"type": "constant", "radiance": 1.0},
}
#: the forms of a constant albedo of 0.6 (each traversed as ``albedo.value.value``: a Float, or a Color3f)
ALBEDOS = {
    "float": 0.6,
    "rgb": {"type": "rgb", "value": [0.6, 0.6, 0.6]},
    "constvolume": {"type": "constvolume", "value": {"type": "rgb", "value": [0.6, 0.6, 0.6]}},
}
W = np.random.default_rng(3).random((8, 8, 3))  # the loss's weights (float64)


def _sigma(zeros: bool = False) -> np.ndarray:
    s = (0.5 + np.random.default_rng(1).random((4, 4, 4, 1))).astype(np.float32)
    if zeros:
        s[:, :, :2] = 0.0  # an empty half: samples there have sigma_t exactly 0
    return s


def _scene(albedo=0.6, light: str = "directional", shape: str = "cube", zeros: bool = False, **integrator):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "env_samples": 2, **integrator},
        "object": {"type": shape, "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "scale": 1.5, "albedo": albedo,
                                "sigma_t": {"type": "gridvolume", "to_world": BOX,
                                            "grid": mi.VolumeGrid(_sigma(zeros))}}},
        "light": LIGHTS[light],
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0.5, 0.7, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 2}}})


def _image(scene, params, light: str):
    """The image whose gradient is taken. With an environment the directions it scatters are Monte Carlo beyond
    the pixels, and Mitsuba's backward renders the image of ``seed_grad`` (as review126's tests say)."""
    if light == "constant":
        return mi.render(scene, params, spp=2, seed=SEED, seed_grad=SEED_GRAD)
    return mi.render(scene, params, spp=2, seed=SEED_GRAD)


def _loss(scene, params) -> float:
    """The weighted sum, in float64, of the float32 image of seed SEED_GRAD (no gradient)."""
    with dr.suspend_grad():
        return float((np.array(mi.render(scene, params, spp=2, seed=SEED_GRAD), dtype=np.float64) * W).sum())


def _reverse(scene, params, key: str, light: str) -> np.ndarray:
    dr.enable_grad(params[key])
    params.update()
    img = _image(scene, params, light)
    dr.backward(dr.sum(img * mi.TensorXf(W.astype(np.float32)), axis=None))
    g = np.array(dr.grad(params[key]), dtype=np.float64)
    dr.disable_grad(params[key])
    params.update()
    return g


def _central(scene, params, key: str, direction: np.ndarray, h: float) -> tuple[float, float]:
    """The central difference of the loss along ``direction`` (the value's shape) and its rounding bound."""
    base = np.array(params[key], dtype=np.float64)
    out = []
    for sign in (1.0, -1.0):
        params[key] = type(params[key])(*(base + sign * h * direction).astype(np.float32).reshape(-1, 1)) \
            if base.ndim == 2 else type(params[key])((base + sign * h * direction).astype(np.float32))
        params.update()
        out.append(_loss(scene, params))
    params[key] = type(params[key])(*base.astype(np.float32).reshape(-1, 1)) if base.ndim == 2 \
        else type(params[key])(base.astype(np.float32))
    params.update()
    return (out[0] - out[1]) / (2 * h), DELTA * (abs(out[0]) + abs(out[1])) / (2 * h)


#: (session 35) the default run's cases: each form once and each light once, [directional-cube-float],
#: [point-sphere-rgb] (a channel's own derivative, shadow rays walking the sphere) and [constant-cube-constvolume]
_KEPT_143 = {("float", "directional"), ("rgb", "point"), ("constvolume", "constant")}


# slow tier (session 35): the default run keeps each form of the albedo and each light once in
# [directional-cube-float], [point-sphere-rgb] and [constant-cube-constvolume]; the others are their combinations
@pytest.mark.parametrize("light,shape,form", [
    pytest.param(light, shape, form, id=f"{light}-{shape}-{form}",
                 marks=() if (form, light) in _KEPT_143 else pytest.mark.slow)
    for light, shape in [("directional", "cube"), ("point", "sphere"), ("constant", "cube")] for form in ALBEDOS])
def test_a_constant_albedos_gradient_is_the_central_difference_of_the_render(form, light, shape):
    """A user enables gradients on a constant albedo of 0.6 (``<float>``, ``<rgb>`` of three equal channels, a
    ``constvolume`` of an ``<rgb>``), traversed as ``object.interior_medium.albedo.value.value``, renders with
    ``mi.render(scene, params)`` and calls ``dr.backward`` of a weighted sum of the image: under a directional
    light (the medium in its grid's box), a point light (the medium in a sphere: shadow rays walk its shape) and a
    constant environment (env_samples=2).
    Before: OptionError ("... stays fixed in raycast's gradients"). Now the gradient is the render's central
    difference (h = 0.1, exact for a loss linear in the albedo: the module docstring), within the float32
    rounding bound derived there (1e-4 of the gradient here); measured under the directional light 3.265827 (a
    float albedo) against the difference 3.265829, under the point light 0.9089846 against 0.9089851, under the
    environment 16.41032 against 16.41033. The difference is taken along (1, 1, 1) against the sum of the three
    channels, and (review268) along each channel alone against that channel's: the three took a third each before
    (the mean's derivative, spread evenly: an optimiser started grey stayed grey), as this test asserted; each
    channel's light depends on its own channel alone (volpath's), their derivatives differ with the light's and
    the weights' colour."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (the scattering-step notice of a 4^3 grid at f = 2)
        scene = _scene(ALBEDOS[form], light, shape)
        params = mi.traverse(scene)
        assert ALBEDO in params.keys()
        g = _reverse(scene, params, ALBEDO, light)
        direction = np.ones_like(np.array(params[ALBEDO], dtype=np.float64))
        fd, bound = _central(scene, params, ALBEDO, direction, 0.1)
    total = float((g * direction).sum())
    assert abs(fd) > 0.1  # the image depends on the albedo
    assert abs(total - fd) <= bound + DELTA * abs(total), (total, fd, bound)
    if form != "float":  # (review268) each channel's own derivative
        for c in range(3):
            one = np.zeros_like(direction)
            one.reshape(-1)[c] = 1.0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fd_c, bound_c = _central(scene, params, ALBEDO, one, 0.1)
            g_c = float(g.ravel()[c])
            assert abs(g_c - fd_c) <= bound_c + DELTA * abs(g_c), (c, g_c, fd_c, bound_c)


@pytest.mark.parametrize("light", ["directional", "constant"])
def test_a_constant_albedos_forward_mode_is_its_reverse_mode(light):
    """A user sets a tangent on the constant albedo (an ``<rgb>``: a tangent per channel, (0.3, -1.2, 0.7)) after
    ``mi.render(scene, params)`` and calls ``dr.forward_to(img)``. Before: refused. Now the weighted sum of the
    derivative image is the reverse-mode gradient dotted with the tangent (both float32 sums of the same products:
    within 1e-5 of the sum of magnitudes; measured -0.2177219 against -0.2177219, 2e-8 apart, under the
    directional light, 1.8e-8 under the environment)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(ALBEDOS["rgb"], light)
        params = mi.traverse(scene)
        g = _reverse(scene, params, ALBEDO, light)
        tangent = np.array([[0.3, -1.2, 0.7]], dtype=np.float32)
        dr.enable_grad(params[ALBEDO])
        params.update()
        img = _image(scene, params, light)
        dr.set_grad(params[ALBEDO], mi.Color3f(*tangent.reshape(-1, 1)))
        dr.forward_to(img)
        fwd = float((np.array(dr.grad(img), dtype=np.float64) * W).sum())
        dr.disable_grad(params[ALBEDO])
        params.update()
    rev = float((g.ravel() * tangent.ravel()).sum())
    assert abs(rev) > 0.1
    assert abs(fwd - rev) <= 1e-5 * float(np.abs(g.ravel() * tangent.ravel()).sum()), (fwd, rev)


def _gradient_with(integrator, spp: int, seed: int) -> float:
    scene = _scene(0.6)
    params = mi.traverse(scene)
    dr.enable_grad(params[ALBEDO])
    params.update()
    img = mi.render(scene, params, integrator=integrator, spp=spp, seed=seed)
    dr.backward(dr.sum(img * mi.TensorXf(W.astype(np.float32)), axis=None))
    return float(np.array(dr.grad(params[ALBEDO])).ravel()[0])


def test_a_constant_albedos_gradient_is_prbvolpaths_in_expectation():
    """The same loss's constant-albedo gradient from Mitsuba's prbvolpath with ``max_depth=2`` (one scattering
    event: single scattering, as raycast's; ``rr_depth=100``: no Russian roulette) at 2048 spp, against raycast's
    at 256 spp with ``samples_per_voxel`` and ``shadow_samples_per_voxel`` 8 (its discretisation small; at the
    default f = 2 raycast's gradient is 3.2658, 3 % lower, the quadrature loss the scattering-step warning names).
    Before: raycast refused the gradient. Now they agree: measured 3.36932 (raycast) against 3.37256 and 3.37027
    (prbvolpath, seeds 10 and 11: their spread, 0.07 %, is the Monte Carlo noise), 0.1 % apart; the test allows
    0.5 % (a gradient missing a factor, the shadowed samples' share or two thirds of an <rgb>'s is not within it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g_rc = _gradient_with(mi.load_dict({"type": "raycast", "samples_per_voxel": 8,
                                            "shadow_samples_per_voxel": 8}), 256, 1)
        g_prb = _gradient_with(mi.load_dict({"type": "prbvolpath", "max_depth": 2, "rr_depth": 100}), 2048, 10)
    assert g_prb > 1.0
    assert abs(g_rc - g_prb) <= 0.005 * g_prb, (g_rc, g_prb)


def test_an_albedo_of_zero_has_the_gradient_of_scattering_begun():
    """A constant albedo of 0 (nothing scatters yet: the forward render adds no colour) with gradients enabled.
    Before: refused. Now its gradient is the one-sided difference (L(h) - L(0)) / h of the render (h = 0.05; the
    radiance is linear in the albedo, so it is exact to rounding: measured 3.2658274 against 3.2658283), and equal
    to the gradient at 0.6 (3.2658274: the derivative does not depend on the albedo's value)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(0.0)
        params = mi.traverse(scene)
        g0 = float(_reverse(scene, params, ALBEDO, "directional").ravel()[0])
        l0 = _loss(scene, params)
        params[ALBEDO] = mi.Float(0.05)
        params.update()
        one_sided = (_loss(scene, params) - l0) / 0.05
        scene6 = _scene(0.6)
        g6 = float(_reverse(scene6, mi.traverse(scene6), ALBEDO, "directional").ravel()[0])
    assert one_sided > 0.1
    bound = DELTA * (abs(l0) + abs(l0 + 0.05 * one_sided)) / 0.05 + DELTA * abs(g0)  # the module docstring's
    assert abs(g0 - one_sided) <= bound, (g0, one_sided, bound)
    assert abs(g0 - g6) <= 1e-5 * abs(g6), (g0, g6)


def test_tf_mode_still_refuses_a_constant_albedo():
    """TF mode takes no albedo: a gradient of ``albedo.value.value`` there stays refused (an OptionError naming
    it, as before), and says that physical mode differentiates a constant albedo's value."""
    scene = _scene(0.6, tf="linear", tf_points="0 0.1 0.1 0.1 0.05; 1 0.9 0.9 0.9 0.8")
    params = mi.traverse(scene)
    dr.enable_grad(params[ALBEDO])
    params.update()
    with pytest.raises(RuntimeError) as info:
        img = mi.render(scene, params, spp=2, seed=SEED)
        dr.backward(dr.sum(img, axis=None))
    cause = info.value.__cause__
    assert isinstance(cause, OptionError), info.value
    assert ALBEDO in str(cause) and "a constant albedo's value in physical mode" in str(cause), str(cause)


def _two_volumes(albedo):
    other = T().translate([3, 0, 0])
    medium = {"type": "heterogeneous", "scale": 1.5, "albedo": albedo,
              "sigma_t": {"type": "gridvolume", "to_world": BOX, "grid": mi.VolumeGrid(_sigma())}}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "object": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium},
        "other": {"type": "cube", "bsdf": {"type": "null"}, "to_world": other,
                  "interior": dict(medium, sigma_t={"type": "gridvolume", "to_world": other @ BOX,
                                                    "grid": mi.VolumeGrid(_sigma())})},
        "light": LIGHTS["directional"],
        "sensor": {"type": "perspective", "fov": 60,
                   "to_world": T().look_at(target=[1.5, 0, 0], origin=[1.5, 0.7, 6], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "pixel_format": "rgb"}}})


@pytest.mark.parametrize("key", [ALBEDO, SIGMA])
def test_several_volumes_say_what_is_supported_and_what_to_do(key):
    """Two volumes, each a constant albedo, gradients enabled on one's albedo (or its sigma_t). Gradients of
    several volumes are not supported (each volume's shadow rays cross the other's, whose reverse mode the walk
    has not). Before: "gradients of a scene with several volumes are not supported (...): render one volume per
    scene for gradients (the others in a scene of their own), or disable the gradients", which said neither what
    raycast does differentiate nor what a scene of its own leaves out. Now the OptionError names the parameter and
    both volumes, says that one medium (in one shape or several, review167) is differentiated (its sigma_t.data,
    albedo.data or albedo.value.value, the TF and Phong arrays), and what to do: one medium per scene (losing what
    the others shadow or scatter), one gridvolume, or Mitsuba's prbvolpath; or disable the gradients. (Since
    review188 the sigma_t.data of several scattering media is differentiated in reverse mode: its forward mode,
    dr.forward_to, is refused so.)"""
    scene = _two_volumes(0.6)
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(Exception) as info:  # (mi.render's RuntimeError, its cause the OptionError; or dr.forward_to's)
        img = mi.render(scene, params, spp=2, seed=SEED)
        if key == SIGMA:
            dr.forward_to(img)
    cause = info.value
    while cause.__cause__ is not None:
        cause = cause.__cause__
    assert isinstance(cause, OptionError), info.value
    said = str(cause)
    assert "several volumes" in said and repr(key.rsplit(".interior_medium.", 1)[1]) in said, said
    assert "'object'" in said and "'other'" in said, said
    for what in ("one medium (in one shape or several shapes)", "sigma_t.data", "albedo.data", "albedo.value.value",
                 "one medium per scene", "left out of its image", "one gridvolume", "prbvolpath",
                 "dr.disable_grad"):
        assert what in said, (what, said)


# -- forward mode with single scattering: the symbolic loop ----------------------------------------------------

def _forward(scene, tangents: dict, evaluated: bool, light: str = "directional") -> np.ndarray:
    """The derivative image of ``dr.forward_to`` after ``mi.render(scene, params)`` with ``tangents`` set;
    ``evaluated``: the code before review143 (the shadow marches attached, the march an evaluated loop)."""
    integrator = scene.integrator()
    integrator.forward_nested_evaluated = evaluated
    try:
        params = mi.traverse(scene)
        for k in tangents:
            dr.enable_grad(params[k])
        params.update()
        img = _image(scene, params, light)
        for k, t in tangents.items():
            dr.set_grad(params[k], type(params[k])(t))
        dr.forward_to(img)
        out = np.array(dr.grad(img), dtype=np.float64)
        for k in tangents:
            dr.disable_grad(params[k])
        params.update()
        return out
    finally:
        integrator.forward_nested_evaluated = False


# slow tier (session 37): [point-sphere-False] (2.3 s cold); the default run keeps sigma_t's forward mode under a
# point light in a sphere (shadow rays walking the shape) in
# tests/test_review143.py::test_forward_mode_of_sigma_t_is_the_central_difference_along_the_tangent
@pytest.mark.parametrize("light,shape,zeros", [("directional", "cube", False), ("directional", "cube", True),
                                               pytest.param("point", "sphere", False, marks=pytest.mark.slow),
                                               ("constant", "sphere", True)])
def test_forward_mode_of_sigma_t_under_single_scattering_is_the_evaluated_loops_and_the_reverse(light, shape,
                                                                                                 zeros):
    """A user sets a tangent (random, seed 5) on ``sigma_t.data`` of a scattering medium (albedo 0.6) and calls
    ``dr.forward_to(img)``: the shadow marches depend on sigma_t. Before: the march ran as an evaluated loop (a
    kernel per step; Dr.Jit cannot differentiate forward a symbolic loop holding a loop that reads an attached
    value), its memory growing with the steps. Now the shadow marches read detached values and carry their
    derivative written out (``ShadowTangent``: T' = -T tau', the data's tangent read by the same lookup, 0 where
    the sample's sigma_t is not above 0, as Dr.Jit's derivative of ``maximum``), in the symbolic loop. The
    derivative image is the old evaluated loop's (Dr.Jit's AD through the attached shadow march, code shared with
    neither) to float32 rounding (1e-5 of its largest pixel; measured equal bit for bit in all four), and its
    weighted sum the reverse
    mode's gradient dotted with the tangent (within 1e-4 of the sum of magnitudes; measured 3e-9 to 1.3e-7), under
    a directional light in
    the grid's box, with an empty half of exact zeros, a point light in a sphere (shadow rays walk the shape) and
    a constant environment (its directions' shadow marches)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(0.6, light, shape, zeros)
        params = mi.traverse(scene)
        t = np.random.default_rng(5).standard_normal(dr.shape(params[SIGMA])).astype(np.float32)
        new = _forward(scene, {SIGMA: t}, False, light)
        old = _forward(scene, {SIGMA: t}, True, light)
        g = _reverse(scene, params, SIGMA, light)
    assert np.abs(old).max() > 1e-3
    assert np.abs(new - old).max() <= 1e-5 * np.abs(old).max(), np.abs(new - old).max()
    fwd, rev = float((new * W).sum()), float((g * t).sum())
    assert abs(fwd - rev) <= 1e-4 * float(np.abs(g * t).sum()), (fwd, rev)


def test_forward_mode_of_sigma_t_is_the_central_difference_along_the_tangent():
    """The same forward-mode derivative (sigma_t.data, a point light, the medium in a sphere) against the render's
    central differences along the tangent (of norm 7.6, on data of 0.5 to 1.5). The loss is smooth in sigma_t
    (exponentials of optical depths): a central difference D(h) is off by c h^2 + O(h^4), measured 4.1 %, 1.0 %,
    0.25 % at h = 0.2, 0.1, 0.05 (a factor 4 a halving), so Richardson's (4 D(h/2) - D(h)) / 3 of h = 0.1 leaves
    O(h^4): measured -0.0140530 against the forward mode's -0.0140529. The test allows 1e-3 relative (the h^4
    remainder, a small fraction of the h^2 term's 0.25 %) plus the rounding bound of the module docstring carried
    through the extrapolation ((4 b(h/2) + b(h)) / 3, 1.8 % here: it is a bound, the measured rounding is far
    smaller)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(0.6, "point", "sphere")
        params = mi.traverse(scene)
        t = np.random.default_rng(5).standard_normal(dr.shape(params[SIGMA])).astype(np.float32)
        fwd = float((_forward(scene, {SIGMA: t}, False, "point") * W).sum())
        d1, b1 = _central(scene, params, SIGMA, t.astype(np.float64), 0.1)
        d2, b2 = _central(scene, params, SIGMA, t.astype(np.float64), 0.05)
    fd, bound = (4 * d2 - d1) / 3, (4 * b2 + b1) / 3
    assert abs(fd) > 1e-3
    assert abs(fwd - fd) <= 1e-3 * abs(fd) + bound, (fwd, fd, bound)


def test_forward_mode_of_the_albedo_and_sigma_t_together():
    """Tangents on both the constant albedo and sigma_t.data (the tutorial's pair): the derivative image is the
    sum of the two derivative images alone (forward mode is linear in the tangents; to float32 rounding, 1e-5 of
    the largest pixel), each taken in the symbolic loop."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(0.6)
        params = mi.traverse(scene)
        t = np.random.default_rng(5).standard_normal(dr.shape(params[SIGMA])).astype(np.float32)
        both = _forward(scene, {SIGMA: t, ALBEDO: 1.0}, False)
        alone = _forward(scene, {SIGMA: t}, False) + _forward(scene, {ALBEDO: 1.0}, False)
    assert np.abs(both).max() > 1e-3
    assert np.abs(both - alone).max() <= 1e-5 * np.abs(both).max()


CHILD = textwrap.dedent(r"""
    import json, sys, warnings
    import numpy as np
    import drjit as dr, mitsuba as mi
    import rcq
    rcq.set_variant("llvm_ad_rgb")
    warnings.simplefilter("ignore")
    f, evaluated = float(sys.argv[1]), sys.argv[2] == "1"
    T = mi.ScalarTransform4f
    box = T().translate(-1).scale(2.0)
    n = 16
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1) - 0.5
    sigma = (0.2 + 2.0 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.05)).astype(np.float32)[..., None]
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": f, "termination": 0.0},
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "albedo": 0.6,
                                "sigma_t": {"type": "gridvolume", "to_world": box, "grid": mi.VolumeGrid(sigma)}}},
        "sun": {"type": "directional", "direction": [0.3, -1, -0.5], "irradiance": 2.0},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0.5, 0.7, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 1}}})
    scene.integrator().forward_nested_evaluated = evaluated
    params = mi.traverse(scene)
    key = "object.interior_medium.sigma_t.data"
    dr.eval(mi.render(scene, spp=1)); dr.sync_thread()
    def status(name):
        with open("/proc/self/status") as fh:
            return int([line for line in fh if line.startswith(name)][0].split()[1]) / 1024
    before = status("VmRSS")
    with open("/proc/self/clear_refs", "w") as fh:  # the peak (VmHWM) reset to the resident set
        fh.write("5")
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=1)
    dr.set_grad(params[key], dr.full(mi.TensorXf, 1.0, dr.shape(params[key])))
    dr.forward_to(img)
    g = np.array(dr.grad(img))
    print(json.dumps({"added": status("VmHWM") - before, "l1": float(np.abs(g).sum())}))
""")


def _added_memory(f: float, evaluated: bool) -> dict:
    """The peak memory the derivative adds, in a child process of its own, the second of two: the first fills
    Dr.Jit's kernel cache on disk (LLVM's memory for a kernel it compiles, 17 MiB measured, would count)."""
    for _ in range(2):
        with tempfile.TemporaryDirectory() as cwd:  # outside the checkout (conftest's rule for children)
            out = subprocess.run([sys.executable, "-c", CHILD, str(f), "1" if evaluated else "0"], cwd=cwd,
                                 capture_output=True, text=True, timeout=600, env=dict(os.environ))
        assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _forward_launches(f: float, evaluated: bool) -> tuple[int, np.ndarray]:
    """The JIT kernels ``dr.forward_to`` launches (tangent 1 on sigma_t.data, the directional light, f samples a
    voxel, no early termination) and the derivative image, ``evaluated`` as in :func:`_forward`."""
    scene = _scene(0.6, samples_per_voxel=f, termination=0.0)
    integrator = scene.integrator()
    integrator.forward_nested_evaluated = evaluated
    try:
        params = mi.traverse(scene)
        dr.enable_grad(params[SIGMA])
        params.update()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            img = _image(scene, params, "directional")
            dr.set_grad(params[SIGMA], dr.full(mi.TensorXf, 1.0, dr.shape(params[SIGMA])))
            dr.kernel_history()  # (reading it clears it: the render's left out)
            dr.forward_to(img)
            g = np.array(dr.grad(img), dtype=np.float64)
            launched = len(dr.kernel_history((dr.KernelType.JIT,)))
        dr.disable_grad(params[SIGMA])
        params.update()
        return launched, g
    finally:
        integrator.forward_nested_evaluated = False


def test_forward_modes_march_launches_no_kernel_a_step():
    """(session 34: the default run's part of the peak-memory test below, which takes 68 s of child processes
    compiling cold) The cause of the memory's growth: an evaluated loop launches a kernel a step and keeps each
    step's AD graph. ``dr.forward_to`` of the derivative (tangent 1 on sigma_t.data, single scattering under a
    directional light) launches as many kernels at samples_per_voxel 4 as at 1 (the march one symbolic loop),
    where the evaluated loop of before (``forward_nested_evaluated``) launches more at 4 than at 1 by at least the
    extra steps of a ray across the 4-voxel grid (3 x 4 = 12; the test's power); the derivatives agree to 1e-5."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (one, _), (four, g) = _forward_launches(1.0, False), _forward_launches(4.0, False)
        (old_one, _), (old_four, g_old) = _forward_launches(1.0, True), _forward_launches(4.0, True)
    print(f"kernels launched by forward_to: f = 1 {one}, f = 4 {four}; evaluated {old_one}, {old_four}")
    assert four == one, (one, four)
    assert old_four >= old_one + 12, (old_one, old_four)
    assert np.abs(g).max() > 1e-3
    assert np.abs(g - g_old).max() <= 1e-5 * np.abs(g_old).max(), np.abs(g - g_old).max()


# slow tier (session 34): the default run keeps the march's launching no kernel a step in forward mode (the cause of
# the growth) in tests/test_review143.py::test_forward_modes_march_launches_no_kernel_a_step
@pytest.mark.slow
@pytest.mark.skipif(not os.access("/proc/self/clear_refs", os.W_OK), reason="the peak is reset through Linux's "
                    "/proc/self/clear_refs")
def test_forward_modes_peak_memory_does_not_grow_with_the_steps():
    """A user takes the forward-mode derivative (``dr.forward_to``) of a scattering medium's image (a 16^3 blob
    under a directional light, 32^2 rays, tangent 1 on sigma_t.data) at samples_per_voxel 1 and 16 (16 times the
    camera and shadow steps). Before (``forward_nested_evaluated``, kept as the comparison): the march was an
    evaluated loop whose AD graph is kept for every step, the peak memory the derivative adds grew with the steps
    (measured 3.9 MiB at f = 1, 81.9 MiB at f = 16). Now the march is one symbolic loop: measured 0.18 MiB at
    both. The test allows f = 16 to add at most 8 MiB more than f = 1 (room for the allocator's own granularity
    and a larger kernel), and checks that the evaluated loop does exceed that margin at f = 16 (the measurement
    can fail). The two derivatives agree to 1e-5."""
    one, sixteen = _added_memory(1.0, False), _added_memory(16.0, False)
    old = _added_memory(16.0, True)
    assert sixteen["added"] <= one["added"] + 8.0, (one, sixteen)
    assert old["added"] > one["added"] + 8.0, (one, old)  # the measurement sees an evaluated loop's growth
    assert abs(sixteen["l1"] - old["l1"]) <= 1e-5 * old["l1"], (sixteen, old)


def _filtered_scene(**integrator):
    """The directional-light scene seen through Mitsuba's default reconstruction filter (a gaussian, wider than a
    pixel), an RGBA film (its alpha channel) and, with ``opacity_aov``, an AOV."""
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", **integrator},
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "scale": 1.5, "albedo": 0.6,
                                "sigma_t": {"type": "gridvolume", "to_world": BOX, "grid": mi.VolumeGrid(_sigma())}}},
        "light": LIGHTS["directional"],
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0.5, 0.7, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 10, "pixel_format": "rgba"},
                   "sampler": {"type": "independent", "sample_count": 2}}})


def _forward_kernels(scene, tangents: dict, splat_tangent: bool) -> tuple[np.ndarray, int]:
    """The derivative image and the number of JIT kernels over the rays (12 x 10 pixels x 2 spp: the marches)
    that ``dr.forward_to`` launches, with ``forward_splat_tangent`` as given."""
    integrator = scene.integrator()
    integrator.forward_splat_tangent = splat_tangent
    try:
        params = mi.traverse(scene)
        for k in tangents:
            dr.enable_grad(params[k])
        params.update()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            img = mi.render(scene, params, spp=2, seed=SEED)
            for k, t in tangents.items():
                dr.set_grad(params[k], type(params[k])(t))
            dr.kernel_history()  # (reading it clears it: the render's left out)
            dr.forward_to(img)
            out = np.array(dr.grad(img), dtype=np.float64)
            marches = sum(1 for k in dr.kernel_history((dr.KernelType.JIT,)) if k.get("size") == 12 * 10 * 2)
        for k in tangents:
            dr.disable_grad(params[k])
        params.update()
        return out, marches
    finally:
        integrator.forward_splat_tangent = True


# slow tier (session 34): [False]; the default run keeps the one march through the wide filter and the image's
# derivative in this test's [True] (the same assertions, and the AOV's derivative besides)
@pytest.mark.parametrize("aov", [pytest.param(False, marks=pytest.mark.slow), True])
def test_forward_mode_through_a_wide_filter_marches_once(aov):
    """A user's film keeps Mitsuba's default reconstruction filter (a gaussian, 4x4 pixels' footprint), an RGBA
    film, and (``opacity_aov``) an AOV; tangents on sigma_t.data and the constant albedo, ``dr.forward_to(img)``.
    Before: the image was splatted with its AD graph and differentiated: the forward derivative of the splat's
    scatters launched a kernel per footprint cell, each marching the rays again (measured 17 marches here; at
    32^2 rays of a 24^3 blob 766 ms of kernels against 115 ms now: BENCHMARKS.md, review143). Now the rays'
    derivative is taken in one kernel and splatted as an image (the splat is linear in the radiance, its filter
    weights the image's): the derivative image is the one before (float32 sums of the same terms in other orders:
    within 1e-5 of its largest value, measured 2e-7; its alpha channel 0 in both; the AOV's derivative there), and
    ``dr.forward_to`` launches at most 2 kernels over the rays (the derivative's march and the rays' weights;
    measured 2) where before it launched one at least for each of the footprint's 16 cells (measured 17)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _filtered_scene(opacity_aov=aov)
        params = mi.traverse(scene)
        tangents = {SIGMA: np.random.default_rng(5).standard_normal(dr.shape(params[SIGMA])).astype(np.float32),
                    ALBEDO: 0.5}
        new, k_new = _forward_kernels(scene, tangents, True)
        old, k_old = _forward_kernels(scene, tangents, False)
    assert new.shape == old.shape == (10, 12, 5 if aov else 4), new.shape
    assert np.abs(old[..., :3]).max() > 1e-3
    assert np.all(old[..., 3] == 0.0) and np.all(new[..., 3] == 0.0)  # the alpha channel's derivative
    if aov:
        assert np.abs(old[..., 4]).max() > 1e-4  # the opacity AOV depends on sigma_t
    assert np.abs(new - old).max() <= 1e-5 * np.abs(old).max(), np.abs(new - old).max()
    assert k_new <= 2 and k_old >= 16, (k_new, k_old)


def _scale_tangent(scene, shadow_tangent: bool) -> np.ndarray:
    """The forward-mode derivative of 64 rays' radiance along the medium's scale (tangent 1), through the
    renderer's gradient plan (Mitsuba 3.9.1 traverses ``scale`` as a Python float: the plan's own input, as
    ``tests/test_gradients_skip.py`` takes it). ``shadow_tangent``: the shadow marches' derivative written out
    in the symbolic loop; else Dr.Jit's AD through the attached shadow marches in an evaluated loop (the code
    before review143)."""
    R = scene.integrator().renderer
    rng = np.random.default_rng(8)
    o = np.tile([0.5, 0.7, 4.0], (64, 1)) + rng.normal(0, 0.05, (64, 3))
    d = rng.uniform(-0.3, 0.3, (64, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    with dr.resume_grad():
        scale = mi.Float(1.5)
        dr.enable_grad(scale)
        dr.set_grad(scale, 1.0)
        inputs = {"scale": scale}
        plan = R.gradient_plan(scene, inputs, tangents={"scale": mi.Float(1.0)} if shadow_tangent else None)
        assert plan.nested_loops is not shadow_tangent
        plan.loop_mode = None if shadow_tangent else "evaluated"
        L, _ = R.sample(scene, ray, mi.Bool(True), None, plan=plan)
        dr.forward_to(L)
        return np.array(dr.grad(L), dtype=np.float64)


def test_the_scales_tangent_in_the_shadow_marches():
    """The plan's own ``scale`` input (the renderer's API: a Python float in Mitsuba 3.9.1's traversal) with a
    tangent, under single scattering: the shadow marches' tau' includes max(sigma_t, 0) s' l (``ShadowTangent
    .d_scale``). Its derivative of 64 rays' radiance in the symbolic loop is Dr.Jit's AD through the attached
    shadow marches in the evaluated loop (the code before, sharing none of the written-out tangent), to float32
    rounding (1e-5 of the largest; measured equal bit for bit)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(0.6, "point", "sphere")
        new, old = _scale_tangent(scene, True), _scale_tangent(scene, False)
    assert np.abs(old).max() > 1e-3
    assert np.abs(new - old).max() <= 1e-5 * np.abs(old).max(), np.abs(new - old).max()
