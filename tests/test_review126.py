r"""Review 126: gradients of the medium's albedo gridvolume (``albedo.data``) in physical mode with single
scattering, as Mitsuba's volumetric inverse-rendering tutorial optimises it beside ``sigma_t.data``
(``mi.render(scene, params)``, ``dr.backward`` / ``dr.forward``). Before, every albedo gradient was refused
("the albedo stays fixed in raycast's gradients"). Each test's docstring says what the user does, what happened
before and what happens now, with numbers.

The twins are central differences of the render itself (no code shared with the adjoint). Single scattering's
radiance is linear in the albedo: :math:`J = \varpi K`, K (phase function, light, shadow transmittance) and
every transmittance independent of :math:`\varpi` (sigma_t is its own parameter), so a central difference is
exact up to float32 rounding and the gradient does not depend on the albedo's values.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
BOX = T().translate(-1).scale(2.0)
KEY = "object.interior_medium.albedo.data"
SIGMA = "object.interior_medium.sigma_t.data"
EMITTERS = {
    "directional": {"type": "directional", "direction": [0.3, -1, -0.5], "irradiance": 2.0},
    "point": {"type": "point", "position": [0.5, 2.0, 1.5], "intensity": 5.0},
    "spot": {"type": "spot", "cutoff_angle": 40.0, "intensity": 8.0,
             "to_world": T().look_at(origin=[0.5, 2.5, 1.0], target=[0, 0, 0], up=[0, 0, 1])},
    "constant": {"type": "constant", "radiance": 1.0},
    # an 8x4 environment map, brighter overhead (luminance importance sampling: the balance heuristic)
    "envmap": {"type": "envmap", "bitmap": mi.Bitmap(
        np.repeat(np.linspace(2.0, 0.2, 4, dtype=np.float32)[:, None, None], 8, axis=1).repeat(3, axis=2))},
}
ENVIRONMENTS = ("constant", "envmap")


def _sigma() -> np.ndarray:
    return (0.5 + np.random.default_rng(1).random((4, 4, 4, 1))).astype(np.float32)


def _albedo() -> np.ndarray:
    """A 3^3 albedo (sigma_t is 4^3: another resolution) with a voxel of 0 and one of 1."""
    a = np.random.default_rng(2).random((3, 3, 3, 1)).astype(np.float32)
    a[0, 0, 0], a[1, 1, 1] = 0.0, 1.0
    return a


def _scene(albedo: np.ndarray, emitter: str = "directional", env_samples: int = 2, tf=None, albedo_to_world=BOX):
    integrator = {"type": "raycast", "env_samples": env_samples}
    if tf is not None:
        integrator.update(tf=tf, tf_points="0 0.1 0.1 0.1 0.05; 1 0.9 0.9 0.9 0.8")
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "scale": 1.5,
                                "albedo": {"type": "gridvolume", "to_world": albedo_to_world,
                                           "grid": mi.VolumeGrid(albedo)},
                                "sigma_t": {"type": "gridvolume", "to_world": BOX, "grid": mi.VolumeGrid(_sigma())}}},
        "emitter": EMITTERS[emitter],
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0.5, 0.7, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 2}}})


WEIGHTS = np.random.default_rng(3).random((8, 8, 3)).astype(np.float32)
# The differences render the image whose gradient is taken: with delta lights, the rendered image's own rays
# (mi.render(scene, params, seed=SEED_GRAD): the backward replays them from the state the render kept); with an
# environment (Monte Carlo beyond the pixels) Mitsuba's backward renders another image, from seed_grad, given
SEED, SEED_GRAD = 3, 7


def _render(scene, params, env: bool):
    if env:
        return mi.render(scene, params, spp=2, seed=SEED, seed_grad=SEED_GRAD)
    return mi.render(scene, params, spp=2, seed=SEED_GRAD)


def _loss(scene, params) -> float:
    with dr.suspend_grad():
        return float((np.array(mi.render(scene, params, spp=2, seed=SEED_GRAD)) * WEIGHTS).sum())


def _reverse(scene, params, key=KEY, env: bool = False) -> np.ndarray:
    dr.enable_grad(params[key])
    params.update()
    img = _render(scene, params, env)
    dr.backward(dr.sum(img * mi.TensorXf(WEIGHTS), axis=None))
    g = np.array(dr.grad(params[key]))
    dr.disable_grad(params[key])
    params.update()
    return g


def _central(scene, params, idx, h, key=KEY) -> float:
    base = np.array(params[key])
    out = []
    for sign in (1.0, -1.0):
        a = base.copy()
        a[idx] += sign * h
        params[key] = mi.TensorXf(a)
        params.update()
        out.append(_loss(scene, params))
    params[key] = mi.TensorXf(base)
    params.update()
    return (out[0] - out[1]) / (2 * h)


# slow tier (session 35): [spot] and [envmap]; the default run keeps the albedo grid's gradient under delta lights in
# [directional] and [point] (a spot light's colour gradient in
# tests/test_review290.py::test_light_colour_gradient_is_the_linear_one), and under an environment (Mitsuba's
# seed_grad image) in [constant]
@pytest.mark.parametrize("emitter", ["directional", "point", pytest.param("spot", marks=pytest.mark.slow), "constant",
                                     pytest.param("envmap", marks=pytest.mark.slow)])
def test_albedo_grid_gradient_is_the_central_difference_of_the_render(emitter):
    """A user enables gradients on ``albedo.data`` (3^3, beside a 4^3 sigma_t; a voxel of 0 and one of 1),
    renders with ``mi.render(scene, params)`` and calls ``dr.backward`` of a weighted sum of the image, under
    each light single scattering takes (directional, point, spot, a constant environment and an envmap with
    env_samples=2).
    Before: OptionError ("the albedo stays fixed in raycast's gradients"). Now the gradient at the 0 voxel, the 1
    voxel and two others is the central difference of the render (h = 1e-2; measured under the directional
    light 0.005799 against 0.005800 at the 0 voxel, 0.028852 against 0.028843 at the 1 voxel, 0.236942 against
    0.236946), within 1e-3 of the largest of them. With delta lights the backward replays the rendered image's
    own rays from the state its render kept; with the environment, Mitsuba's seed_grad image."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (a difference takes the albedo a little outside [0, 1]: warned)
        scene = _scene(_albedo(), emitter)
        params = mi.traverse(scene)
        g = _reverse(scene, params, env=emitter in ENVIRONMENTS)
        fd = {idx: _central(scene, params, idx, 1e-2) for idx in [(0, 0, 0, 0), (1, 1, 1, 0), (2, 1, 0, 0),
                                                                   (0, 2, 1, 0)]}
    scale = max(abs(v) for v in fd.values())
    assert scale > 1e-3  # the image depends on the albedo
    for idx, v in fd.items():
        assert abs(g[idx] - v) <= 1e-3 * scale + 1e-5, (idx, g[idx], v)


# slow tier (session 36): [constant]; the default run keeps forward mode against reverse and the difference in
# [directional], the albedo's gradient under a constant environment in
# ::test_albedo_grid_gradient_is_the_central_difference_of_the_render
@pytest.mark.parametrize("emitter", ["directional", pytest.param("constant", marks=pytest.mark.slow)])
def test_forward_mode_of_the_albedo_is_the_reverse_and_the_difference_along_a_direction(emitter):
    """A user sets a tangent on ``albedo.data`` (``dr.set_grad`` after ``mi.render(scene, params)``) and calls
    ``dr.forward_to(img)``. Before: refused. Now the weighted sum of the derivative image is the reverse-mode
    gradient dotted with the tangent and the central difference of the render along it (h = 1e-2; measured
    -1.028179 forward, -1.028179 reverse, -1.028186 difference under the directional light), within 1e-3
    relative (forward against reverse 1e-4)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(_albedo(), emitter)
        params = mi.traverse(scene)
        g = _reverse(scene, params, env=emitter in ENVIRONMENTS)
        d = np.random.default_rng(4).standard_normal(g.shape).astype(np.float32)
        dr.enable_grad(params[KEY])
        params.update()
        img = _render(scene, params, emitter in ENVIRONMENTS)
        dr.set_grad(params[KEY], mi.TensorXf(d))
        dr.forward_to(img)
        fwd = float((np.array(dr.grad(img)) * WEIGHTS).sum())
        dr.disable_grad(params[KEY])
        params.update()
        base = np.array(params[KEY])
        out = []
        for sign in (1.0, -1.0):
            params[KEY] = mi.TensorXf(base + sign * 1e-2 * d)
            params.update()
            out.append(_loss(scene, params))
    fd = (out[0] - out[1]) / 2e-2
    rev = float((g * d).sum())
    assert abs(fd) > 1e-2
    assert abs(fwd - rev) <= 1e-4 * abs(fd), (fwd, rev)
    assert abs(fwd - fd) <= 1e-3 * abs(fd), (fwd, fd)


def test_the_tutorials_uniform_three_channel_albedo_beside_sigma_t():
    """The tutorial's start: a uniform albedo grid of 0.6 in three channels, ``sigma_t.data`` and ``albedo.data``
    in one ``mi.ad.Adam``. Before: refused; and a uniform grid was read as the constant 0.6, which had no
    derivative at all. Now both gradients come: the albedo's is the render's central difference in one channel
    of one voxel (h = 5e-3); an Adam step changes the albedo. (review268) This test asserted the three channels'
    gradients equal, each a third of the grey albedo's (channels within 1 % scattered as their mean): an
    optimiser started grey stayed grey. Each channel's light depends on its own channel alone (volpath's), so
    under the coloured weights the channels' gradients differ, and each is its own central difference."""
    a = np.full((3, 3, 3, 3), 0.6, np.float32)
    scene = _scene(a)
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.02)
    for key in (SIGMA, KEY):
        opt[key] = params[key]
    params.update(opt)
    img = _render(scene, params, False)
    dr.backward(dr.sum(img * mi.TensorXf(WEIGHTS), axis=None))
    g = np.array(dr.grad(opt[KEY]))
    gs = np.array(dr.grad(opt[SIGMA]))
    assert np.abs(gs).max() > 0
    assert np.abs(g[..., 0] - g[..., 1]).max() > 1e-4 * np.abs(g).max()  # (the weights' channels differ)
    sigma = np.array(params[SIGMA])
    opt.step()
    params.update(opt)
    assert not np.allclose(np.array(params[KEY]), 0.6)
    params[KEY], params[SIGMA] = mi.TensorXf(a), mi.TensorXf(sigma)  # (the step moved sigma_t too)
    params.update()
    for idx in [(2, 1, 0, 0), (2, 1, 0, 1), (2, 1, 0, 2), (1, 1, 1, 2)]:
        fd = _central(scene, params, idx, 5e-3)
        assert abs(fd) > 1e-3
        assert abs(g[idx] - fd) <= 3e-3 * abs(fd), (idx, g[idx], fd)


def test_an_albedo_of_zero_everywhere_has_the_gradient_of_scattering_begun():
    """A uniform albedo grid of 0 (nothing scatters yet) with gradients enabled. Before: refused, and read as
    the constant 0 (no single scattering at all: gradient 0); and the render keeps no colour in its final
    state (nothing scatters), so a backward from that state would give 0 (measured, the check in
    ``keeps_final`` left out: 0 against 0.2369). Now the gradient is the one-sided difference (L(h) - L(0)) / h
    of the render (0.236942 at voxel (2, 1, 0); a negative albedo everywhere scatters nothing, so a central
    difference halves it: 0.118471) and, the radiance being linear in the albedo, equal to the gradient at a
    uniform 0.6 (to float32 rounding)."""
    zero = np.zeros((3, 3, 3, 1), np.float32)
    scene = _scene(zero)
    params = mi.traverse(scene)
    g0 = _reverse(scene, params)
    l0 = _loss(scene, params)
    idx, h = (2, 1, 0, 0), 1e-2
    a = zero.copy()
    a[idx] = h
    params[KEY] = mi.TensorXf(a)
    params.update()
    one_sided = (_loss(scene, params) - l0) / h
    assert one_sided > 1e-2
    assert abs(g0[idx] - one_sided) <= 1e-3 * one_sided, (g0[idx], one_sided)
    scene6 = _scene(np.full((3, 3, 3, 1), 0.6, np.float32))
    g6 = _reverse(scene6, mi.traverse(scene6))
    np.testing.assert_allclose(g0, g6, rtol=1e-4, atol=1e-6 * np.abs(g6).max())


def test_absorption_alone_says_the_image_does_not_depend_on_the_albedo():
    """A constant environment with env_samples=0 and no delta light: raycast adds no scattered light (absorption
    alone; volpath would scatter the environment), so the image does not depend on the albedo. Gradients on
    ``albedo.data`` and ``sigma_t.data``. Before: refused as a parameter raycast does not differentiate. Now no
    refusal: a warning says the image does not depend on the albedo and its gradient is 0 (the render's
    difference is 0 exactly), and sigma_t's gradient is there."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(_albedo(), "constant", env_samples=0)
    params = mi.traverse(scene)
    dr.enable_grad(params[SIGMA])
    with pytest.warns(UserWarning, match="does not depend on the albedo"):
        g = _reverse(scene, params, env=True)
    assert np.all(g == 0.0)
    assert np.abs(np.array(dr.grad(params[SIGMA]))).max() > 0
    assert _central(scene, params, (2, 1, 0, 0), 1e-2) == 0.0


def test_tf_mode_still_refuses_the_albedo():
    """TF mode takes no albedo: a gradient of ``albedo.data`` there stays refused (an OptionError naming it,
    as before), now saying that physical mode differentiates an albedo gridvolume's data."""
    from rcq.errors import OptionError

    scene = _scene(_albedo(), tf="linear")
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    with pytest.raises(RuntimeError) as info:
        img = mi.render(scene, params, spp=2, seed=SEED)
        dr.backward(dr.sum(img, axis=None))
    cause = info.value.__cause__
    assert isinstance(cause, OptionError), info.value
    assert "stays fixed" in str(cause) and "physical mode" in str(cause), str(cause)


def _backward_kernels(f: float) -> int:
    """The JIT kernels launched by ``dr.backward`` (the adjoint replay) after ``mi.render(scene, params)``, with
    gradients on the albedo grid's data and sigma_t's, at ``samples_per_voxel`` f. (The render's own kernels are
    left out: its load-time checks launch size-1 reads whose number depends on the rate, two more at f = 1 than
    at f = 8 since review132's scattering-step check, which is no per-step state.)"""
    scene = _scene(_albedo())
    params = mi.traverse(scene)
    params["integrator.samples_per_voxel"] = f
    for key in (KEY, SIGMA):
        dr.enable_grad(params[key])
    params.update()
    dr.eval()
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        img = mi.render(scene, params, spp=2, seed=SEED)
        dr.eval(img)
        dr.sync_thread()
        dr.kernel_history()  # the render's: cleared
        dr.backward(dr.sum(img * mi.TensorXf(WEIGHTS), axis=None))
        dr.eval(dr.grad(params[KEY]), dr.grad(params[SIGMA]))
        dr.sync_thread()
        return len(dr.kernel_history((dr.KernelType.JIT,)))


def test_the_albedos_adjoint_replay_does_not_grow_with_the_steps():
    """The albedo's share is back-propagated inside the replay's recorded loop (``dr.backward_from`` per sample,
    as the shadow marches' optical depths are): the reverse-mode gradient launches the same number of kernels
    at 8 times the steps (samples_per_voxel 1 and 8), so no per-step state is kept (its memory is the loop
    state's): measured 24 kernels at both rates (an evaluated loop launches kernels per step)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        counts = [_backward_kernels(f) for f in (1.0, 8.0)]
    assert counts[0] == counts[1], counts


def _gradient_with(integrator, spp: int, seed: int) -> np.ndarray:
    scene = _scene(_albedo())
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(scene, params, integrator=integrator, spp=spp, seed=seed)
    dr.backward(dr.sum(img * mi.TensorXf(WEIGHTS), axis=None))
    return np.array(dr.grad(params[KEY])).ravel()


# slow tier (session 35): the default run keeps the albedo grid's gradient against the render's central difference in
# ::test_albedo_grid_gradient_is_the_central_difference_of_the_render, and a physical gradient against prbvolpath's
# in expectation in tests/test_gradients_prb.py::test_physical_gradient_agrees_with_prbvolpath_in_expectation
@pytest.mark.slow
def test_the_albedo_gradient_is_prbvolpaths_in_expectation():
    """The same loss's albedo gradient from Mitsuba's prbvolpath with ``max_depth=2`` (one scattering event:
    single scattering, as raycast's; ``rr_depth=100``: no Russian roulette) at 4096 spp, against raycast's at
    1024 spp (samples_per_voxel and shadow_samples_per_voxel 8). Before: raycast refused the gradient. Now the
    27 voxels' gradients agree: measured sums 3.3559 (raycast) and 3.3688 / 3.3627 (prbvolpath, seeds 10 and
    11), relative L2 differences 0.0088 / 0.0097 (Monte Carlo noise and raycast's discretisation); the test
    allows 3 % and 1.5 % of the sum (a gradient off by a factor, or missing the shadowed voxels' share, is not)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g_rc = _gradient_with(mi.load_dict({"type": "raycast", "samples_per_voxel": 8,
                                            "shadow_samples_per_voxel": 8}), 1024, 1)
        g_prb = _gradient_with(mi.load_dict({"type": "prbvolpath", "max_depth": 2, "rr_depth": 100}), 4096, 10)
    assert np.linalg.norm(g_rc - g_prb) <= 0.03 * np.linalg.norm(g_prb), (g_rc, g_prb)
    assert abs(g_rc.sum() - g_prb.sum()) <= 0.015 * g_prb.sum(), (g_rc.sum(), g_prb.sum())


def test_an_albedo_grid_placed_apart_from_sigma_t():
    """The albedo gridvolume with a placement of its own (rotated 30 degrees about y, 0.8 of sigma_t's box:
    Mitsuba reads it in its own frame, clamped beyond it). Before: refused. Now its gradient is still the
    render's central difference (h = 1e-2) at three voxels, within 1e-3 of the largest: the derivative follows
    the gridvolume's own lookup."""
    placed = T().rotate([0, 1, 0], 30.0).translate(-0.8).scale(1.6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(_albedo(), albedo_to_world=placed)
        params = mi.traverse(scene)
        g = _reverse(scene, params)
        fd = {idx: _central(scene, params, idx, 1e-2) for idx in [(1, 1, 1, 0), (2, 1, 0, 0), (0, 2, 1, 0)]}
    scale = max(abs(v) for v in fd.values())
    assert scale > 1e-3
    for idx, v in fd.items():
        assert abs(g[idx] - v) <= 1e-3 * scale + 1e-5, (idx, g[idx], v)


def test_several_volumes_refuse_the_albedo_gradient_naming_it():
    """Two volumes, the albedo grid of one with gradients enabled: gradients of several volumes are not
    supported (as sigma_t's); the OptionError names the volume and its 'albedo.data'."""
    from rcq.errors import OptionError

    medium = {"type": "heterogeneous", "scale": 1.5,
              "albedo": {"type": "gridvolume", "to_world": BOX, "grid": mi.VolumeGrid(_albedo())},
              "sigma_t": {"type": "gridvolume", "to_world": BOX, "grid": mi.VolumeGrid(_sigma())}}
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "object": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium},
        "other": {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().translate([3, 0, 0]),
                  "interior": dict(medium, albedo={"type": "gridvolume", "to_world": T().translate([3, 0, 0]) @ BOX,
                                                   "grid": mi.VolumeGrid(_albedo())},
                                   sigma_t={"type": "gridvolume", "to_world": T().translate([3, 0, 0]) @ BOX,
                                            "grid": mi.VolumeGrid(_sigma())})},
        "emitter": EMITTERS["directional"],
        "sensor": {"type": "perspective", "fov": 60,
                   "to_world": T().look_at(target=[1.5, 0, 0], origin=[1.5, 0.7, 6], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "pixel_format": "rgb"}}})
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    with pytest.raises(RuntimeError) as info:
        img = mi.render(scene, params, spp=2, seed=SEED)
        dr.backward(dr.sum(img, axis=None))
    cause = info.value.__cause__
    assert isinstance(cause, OptionError), info.value
    assert "several volumes" in str(cause) and "'albedo.data'" in str(cause), str(cause)


def test_dr_forward_of_the_albedo_while_sigma_t_has_gradients_too():
    """Mitsuba's forward-mode recipe with both of the tutorial's parameters enabled: ``img = mi.render(scene,
    params)``, then ``dr.forward(params[albedo])`` (a tangent of 1 on every albedo voxel) and ``dr.grad(img)``.
    Before: refused. Now the derivative image is the one with the albedo alone enabled (the march attaches the
    parameters that have a tangent), and its weighted sum the reverse-mode gradient's sum."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = _scene(_albedo())
        params = mi.traverse(scene)
        g = _reverse(scene, params)
        out = []
        for keys in ((KEY, SIGMA), (KEY,)):
            for k in keys:
                dr.enable_grad(params[k])
            params.update()
            img = _render(scene, params, False)
            dr.forward(params[KEY])
            out.append(np.array(dr.grad(img)))
            for k in keys:
                dr.disable_grad(params[k])
            params.update()
    np.testing.assert_allclose(out[0], out[1], rtol=1e-5, atol=1e-7)
    total = float((out[0] * WEIGHTS).sum())
    assert abs(total - g.sum()) <= 1e-4 * abs(g.sum()), (total, g.sum())
