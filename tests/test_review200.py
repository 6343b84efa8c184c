r"""review200: issue 17's first point, what ``mi.traverse(integrator)`` changes between frames, checked by a user.

- **An alpha film's A channel in a loss** (``pixel_format="rgba"``): A is Mitsuba's, drawn by volpath's rule
  (each sample counts with the opacity 1 - T as probability), which has no derivative. Before, a loss on A got a
  gradient of exactly 0 silently (the data's largest |gradient| 0.0 on the scene below); now ``dr.backward`` warns,
  naming ``opacity_aov``, whose channel (1 - T) is differentiable (its gradient nonzero on the same scene).
- **samples_per_voxel in reverse mode**: a gradient at a second and third rate compiles no new kernel where the
  rates take the same flush of the replay (the replay picks it from the samples it expects: README, "mi.traverse");
  no rate is a literal of the backward kernels (measured on the scenes below and on review196's two media: 2, 3,
  4, 6 and 6.5 samples a voxel, the same kernel hashes). The kernels a user saw compile at the second and third
  gradient are the compacted flush's warm-up over a grid's first three gradients, at any one rate too.
- **A voxel on a TF control point**, ``order="pre"``: its data gradient takes the right-hand slope, as the README
  now says (central differences average both sides).
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

PTS = "0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.8"


def _data():
    return np.random.default_rng(5).uniform(0, 1, (8, 8, 8)).astype(np.float32)


def _hashes(fn) -> set:
    """The hashes of the JIT kernels ``fn`` launches (Dr.Jit's kernel history)."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        return {h["hash"] for h in dr.kernel_history((dr.KernelType.JIT,))}


def _grad_of_data(scene, params, key, channel=None):
    """The data's gradient of the image's sum (of ``channel`` alone where given)."""
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=2, seed=1)
    dr.backward(dr.sum(img if channel is None else img[:, :, channel]))
    g = np.array(dr.grad(params[key]), np.float64)
    dr.disable_grad(params[key])
    params.update()
    return g


# -- the A channel -------------------------------------------------------------------------------------------------
def _alpha_scene(**integrator):
    d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": PTS, **integrator}, res=(8, 8))
    d["sensor"]["film"]["pixel_format"] = "rgba"
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    return scene, params, next(k for k in params.keys() if k.endswith("sigma_t.data"))


def test_a_loss_on_the_alpha_channel_warns_naming_opacity_aov():
    """The user's loss is the mean of the rgba image's A: its gradient is 0 (A is stochastic, no derivative), and
    now the backward pass says so, naming opacity_aov. Before: the same 0, no word."""
    scene, params, key = _alpha_scene()
    with pytest.warns(UserWarning, match=r"A channel.*derivative is 0.*opacity_aov=true"):
        g = _grad_of_data(scene, params, key, channel=3)
    assert np.abs(g).max() == 0.0  # (what the warning says)


def test_a_loss_on_the_colour_of_an_rgba_film_does_not_warn():
    scene, params, key = _alpha_scene()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = _grad_of_data(scene, params, key, channel=1)
    assert np.abs(g).max() > 0.0


def test_the_warning_is_what_the_test_sees(monkeypatch):
    """With the code before (``WARN_ALPHA_GRADIENT = False``) the loss on A passes without a word."""
    import rcq.plugins.raycast as raycast_module  # (the module the registered plugin runs, as of this variant)

    monkeypatch.setattr(raycast_module, "WARN_ALPHA_GRADIENT", False)
    scene, params, key = _alpha_scene()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = _grad_of_data(scene, params, key, channel=3)
    assert np.abs(g).max() == 0.0


def test_the_opacity_aov_the_warning_names_has_a_gradient():
    """What the warning advises: opacity_aov's channel (after R, G, B, A) is 1 - T, and its gradient is not 0."""
    scene, params, key = _alpha_scene(opacity_aov=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = _grad_of_data(scene, params, key, channel=4)
    assert np.abs(g).max() > 1e-3


# -- samples_per_voxel in reverse mode ------------------------------------------------------------------------------
# slow tier (session 36): [integrator1-rates1] (pre); the default run keeps the rate an opaque input of the
# gradient's kernels in TF mode in [integrator0-rates0] (post) and in physical mode in [integrator2-rates2]
@pytest.mark.parametrize("integrator, rates", [
    ({"tf": "linear", "tf_points": PTS}, (3.0, 5.0, 8.0)),  # post: the compacted flush at each (README; at 2.0
    # and spp=2 the read-back's array, of another size: measured, 8 kernels at 2 against 11 from 3 to 16 on)
    pytest.param({"tf": "linear", "tf_points": PTS, "order": "pre"}, (2.0, 3.0, 5.0), marks=pytest.mark.slow),
    ({"tf": "none"}, (3.0, 5.0, 8.0)),  # physical absorption (likewise: 9 kernels at 2, 11 from 3 on)
])
def test_a_gradient_at_a_second_and_third_rate_compiles_no_new_kernel(integrator, rates):
    """The user changes samples_per_voxel through params.update() between gradients of the data: the second and
    third rate's gradient launches the kernels of the first (the same hashes, so none traced anew: the rate is an
    opaque kernel input, not a literal). Can fail: a rate written into a kernel gives it another hash. The kernels
    new at the second and third gradient of a grid that the user saw are the flush's warm-up (below), which a rate
    changed there seemed to cause: the same at one rate throughout."""
    scene = mi.load_dict(grid_scene(_data(), integrator={"type": "raycast", **integrator}, res=(16, 16),
                                    env=[0.1, 0.1, 0.1]))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))

    def at(rate):
        params["integrator.samples_per_voxel"] = rate
        params.update()
        return _hashes(lambda: _grad_of_data(scene, params, key))

    # (a grid's first gradients warm the compacted flush up: the first has no marks of the bricks the rays reach,
    # the second reads them back and sizes its array by them, from the third on the slots are formed on the
    # device in an array of the kept capacity, a sixteenth more: each of another array size, which Dr.Jit writes
    # into the kernel, so each its own kernels at any one rate, measured 15, 8 and 11 at 3.0)
    at(rates[0])
    at(rates[0])
    first = at(rates[0])
    assert at(rates[1]) == first
    assert at(rates[2]) == first


# -- a voxel on a control point, order="pre" ------------------------------------------------------------------------
def test_a_voxel_on_a_control_point_takes_the_right_hand_slope():
    """Every voxel 0.5, the middle point of the TF (opacity slope 0.6 below, 1.0 above; colour slopes 2/1/0.4
    below, 0/1/1.6 above): the data's gradient of the image's sum (all voxels moved together) equals the one-sided
    difference from above (measured 62.345 against 62.334 at h = 1e-3, 59.757 from below, 61.045 central), as the
    README says. The two sides differ by 4 %, so the check tells them apart (tolerance 0.5 %: the forward
    difference's truncation, h times the curvature, 1e-4 relative here)."""
    data = np.full((4, 4, 4), 0.5, np.float32)
    scene = mi.load_dict(grid_scene(data, integrator={"type": "raycast", "order": "pre", "tf": "linear",
                                                      "tf_points": PTS}, res=(4, 4), env=[0.1, 0.1, 0.1]))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))

    def loss(x):
        params[key] = mi.TensorXf(x[..., None])
        params.update()
        return float(np.sum(np.array(mi.render(scene, spp=1, seed=0), np.float64)))

    h = 1e-3
    l0 = loss(data)
    right, left = (loss(data + h) - l0) / h, (l0 - loss(data - h)) / h
    params[key] = mi.TensorXf(data[..., None])
    params.update()
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.sum(mi.render(scene, params=params, spp=1, seed=0)))
    g = float(np.sum(np.array(dr.grad(params[key]), np.float64)))
    assert abs(right - left) > 0.03 * abs(right), (right, left)
    assert abs(g - right) <= 5e-3 * abs(right), (g, right, left)
