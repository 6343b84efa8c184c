"""review48: rcq as a Mitsuba citizen in Python scripts (mi.traverse, params.update, mi.render with params,
dr.backward / dr.forward, mi.set_variant, several scenes and threads)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq

from .conftest import grid_scene

KEY = "cube.interior_medium.sigma_t.data"


def _blob(n: int = 16) -> np.ndarray:
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    return (0.05 + np.exp(-3 * (x ** 2 + y ** 2 + z ** 2))).astype(np.float32)


@pytest.mark.skipif("llvm_ad_spectral" not in mi.variants(), reason="no llvm_ad_spectral in this build")
def test_spectral_absorption_differentiates():
    """A user in ``llvm_ad_spectral`` (physical absorption renders there, as the README and the spectral
    refusal itself say) took Mitsuba's tutorial steps on a 16^3 grid, 16x16 film: ``dr.enable_grad(params[
    'cube.interior_medium.sigma_t.data'])``, ``img = mi.render(scene, params)`` (rendered, mean 0.139), then
    ``dr.backward(loss)``. Before: the backward pass failed with raycast's spectral refusal, "a transfer
    function's colours, single scattering and back-to-front compositing work in RGB ... Physical mode without
    scattering (albedo 0) renders in spectral variants", a scene with none of them (the adjoint converted the
    colour probe that physical mode does not have). Now the gradient comes: reverse mode along a random
    direction -107.9504, forward mode -107.9504, central differences (h = 1e-3) -107.9502."""
    try:
        rcq.set_variant("llvm_ad_spectral")
        rng = np.random.default_rng(0)
        direction = rng.random((16, 16, 16, 1)).astype(np.float32)
        w = mi.TensorXf(rng.random((16, 16, 3)).astype(np.float32))
        base = _blob()[..., None]

        def load(data=base):
            d = grid_scene(data[..., 0], env=0.5, res=(16, 16), scale=2.0,
                           integrator={"type": "raycast", "termination": 0.0})
            scene = mi.load_dict(d)
            return scene, mi.traverse(scene)

        scene, params = load()
        dr.enable_grad(params[KEY])
        params.update()
        img = mi.render(scene, params, spp=1, seed=0)  # Mitsuba's way: rendered before, too
        dr.backward(dr.mean(img, axis=None))
        assert np.isfinite(np.array(dr.grad(params[KEY]))).all()
        assert np.abs(np.array(dr.grad(params[KEY]))).max() > 0

        # the same rays both ways (integrator.render / render_backward / render_forward at one seed)
        scene, params = load()
        dr.enable_grad(params[KEY])
        params.update()
        scene.integrator().render_backward(scene, params, w, 0, seed=3, spp=2)
        rev = float((np.array(dr.grad(params[KEY])) * direction).sum())
        scene, params = load()
        dr.enable_grad(params[KEY])
        params.update()
        dr.set_grad(params[KEY], mi.TensorXf(direction))
        fwd = float((np.array(scene.integrator().render_forward(scene, params, 0, seed=3, spp=2))
                     * np.array(w)).sum())

        def loss(h):
            s, _ = load(base + h * direction)
            return float((np.array(s.integrator().render(s, 0, seed=3, spp=2)) * np.array(w)).sum())

        fd = (loss(1e-3) - loss(-1e-3)) / 2e-3
        assert abs(rev - fwd) <= 1e-4 * abs(fwd), (rev, fwd)
        assert abs(rev - fd) <= 2e-3 * abs(fd), (rev, fd)
    finally:
        rcq.set_variant("llvm_ad_rgb")


def test_another_number_of_tf_points_says_what_to_call():
    """A user fitting a 3-point linear TF (16^3 grid, 8x8 film) gave ``params['integrator.tf_points_value']``,
    ``..._color`` and ``..._alpha`` 4 entries each and called ``params.update()``. The refusal said "give a new
    'tf_points' to change it"; ``params['integrator.tf_points'] = ...`` then raised ``KeyError`` (mi.traverse
    has no such key). Now the message says that mi.traverse changes the points, not their number, and names
    ``scene.integrator().set_options(tf_points=...)`` and ``mi.traverse(scene)`` again; doing that renders the
    4-point TF as a fresh load of it does (max difference 0) and its new arrays take updates."""
    from rcq.errors import OptionError

    pts3, pts4 = "0 0 0 0 0; 0.5 1 0.5 0 0.3; 1 1 1 1 1", "0 0 0 0 0; 0.3 1 0.5 0 0.3; 0.6 0 1 0 0.5; 1 1 1 1 1"

    def load(pts):
        return mi.load_dict(grid_scene(_blob(), env=0.5, res=(8, 8),
                                       integrator={"type": "raycast", "tf": "linear", "tf_points": pts}))

    scene = load(pts3)
    params = mi.traverse(scene)
    assert "integrator.tf_points" not in params
    params["integrator.tf_points_value"] = mi.Float([0, 0.3, 0.6, 1])
    params["integrator.tf_points_color"] = mi.Color3f([0, 1, 0, 1], [0, 0.5, 1, 1], [0, 0, 0, 1])
    params["integrator.tf_points_alpha"] = mi.Float([0, 0.3, 0.5, 1])
    with pytest.raises(OptionError) as info:
        params.update()
    msg = str(info.value)
    assert "must keep the shape (3,)" in msg and "not their number" in msg, msg
    assert "set_options(tf_points=" in msg and "mi.traverse(scene) again" in msg, msg
    assert "give a new 'tf_points'" not in msg
    np.testing.assert_allclose(np.array(params["integrator.tf_points_alpha"]), [0, 0.3, 1], atol=1e-7)
    # what the message says, done
    scene.integrator().set_options(tf_points=pts4)
    params = mi.traverse(scene)
    assert np.abs(np.array(mi.render(scene)) - np.array(mi.render(load(pts4)))).max() == 0
    params["integrator.tf_points_alpha"] = mi.Float([0, 0.2, 0.5, 1])
    params.update()
    np.testing.assert_allclose(scene.integrator().options.tf.points[:, 4], [0, 0.2, 0.5, 1], atol=1e-7)


def test_a_grid_tensor_of_the_wrong_rank_names_the_key_and_the_shape_to_give(monkeypatch):
    """A script assigned ``params['cube.interior_medium.sigma_t.data'] = mi.TensorXf(a)`` with a (16, 16, 16)
    array (no channel axis), caught Mitsuba's "Texture::update_inplace(): tensor dimension must equal texture
    dimension plus one" at ``params.update()`` and rendered on. Before: "'sigma_t' grid has unexpected shape
    (16, 16, 16)" (neither the key nor the shape wanted). Now the SceneError names the key
    'cube.interior_medium.sigma_t.data' and the (Z, Y, X, 1) tensor to give; the channel and empty-grid
    messages name the key too (where the shape has an id; '...sigma_t.data' where it has none)."""
    from rcq.errors import SceneError

    # review266: physical mode renders a grid whose channels differ one march per channel (tests/test_review266.py);
    # the channel message checked below is the code with that switch off
    monkeypatch.setattr("rcq.renderer.BY_CHANNEL", False)

    def cause(e):
        while e.__cause__ is not None:
            e = e.__cause__
        return e

    scene = mi.load_dict(grid_scene(_blob(), env=0.5, res=(8, 8)))
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(_blob())
    with pytest.raises(RuntimeError, match="update_inplace"):  # Mitsuba's own refusal
        params.update()
    with pytest.raises(RuntimeError) as info:
        mi.render(scene)
    err = cause(info.value)
    assert isinstance(err, SceneError), repr(err)
    assert "shape (16, 16, 16)" in str(err) and f"'{KEY}' a (Z, Y, X, 1) tensor" in str(err), str(err)
    # channels that differ (equal ones are read as the one field since review69)
    params[KEY] = mi.TensorXf(np.stack([_blob(), 0.5 * _blob(), _blob()], axis=-1).astype(np.float32))
    params.update()
    with pytest.raises(RuntimeError) as info:
        mi.render(scene)
    assert "3 channels" in str(cause(info.value)) and f"'{KEY}'" in str(cause(info.value))
    params[KEY] = mi.TensorXf(_blob()[..., None])
    params.update()
    assert np.isfinite(np.array(mi.render(scene))).all()


_TF4 = "0 0 0 0 0; 0.3 0.2 0.5 0.9 0.2; 0.6 0.9 0.5 0.1 0.5; 1 1 1 1 1"


# slow tier (session 36): the default run keeps the hide_emitters reverse-mode fault (the sky's adjoint) in
# [integrator.tf_points_alpha-opts0], the one case that failed before; the others were right before the fix
@pytest.mark.parametrize("key, opts", [
    ("integrator.tf_points_alpha", {}),
    pytest.param("integrator.tf_points_color", {}, marks=pytest.mark.slow),
    pytest.param("integrator.tf_points_alpha", {"order": "pre"}, marks=pytest.mark.slow),
    pytest.param("integrator.ambient", {"shading": "phong"}, marks=pytest.mark.slow),
])
def test_hide_emitters_gradient_leaves_the_environment_out(key, opts):
    """``hide_emitters=True`` on a linear-TF raycast (16^3 grid, 12x12 film, a constant sky of 0.5): the image
    leaves the sky out, so more opacity makes it brighter. Before: ``dr.backward`` through the TF's opacities
    gave the gradient of the image *with* the sky (the one-pass adjoint evaluated the environment whatever
    hide_emitters said): along points 1 and 2, -28.60 where forward mode gives +9.2746 and central
    differences of the rendered image +9.2754. Now reverse mode gives +9.2746. The other cases (colours,
    pre-classified opacities, a Phong coefficient) were right before and are kept as checks."""
    def load(points=None, ambient=None):
        integ = {"type": "raycast", "tf": "linear", "tf_points": _TF4, "termination": 0.0, "hide_emitters": True,
                 **opts}
        d = grid_scene(_blob(), env=0.5, res=(12, 12), integrator=integ,
                       sensor={"type": "perspective", "fov": 40,
                               "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                          up=[0, 1, 0]),
                               "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}})
        d["sun"] = {"type": "directional", "direction": [0, -1, -1]}
        scene = mi.load_dict(d)
        return scene, mi.traverse(scene)

    scene, params = load()
    base = np.array(params[key])
    direction = np.zeros_like(base)
    if key.endswith("alpha"):
        direction[1:3] = [0.4, 0.6]
    elif key.endswith("color"):
        direction[:, 1:3] = [[0.3, -0.5], [0.2, 0.4], [0.5, 0.3]]  # channels x points, inside (0, 1)
    else:
        direction[:] = 1.0
    w = np.random.default_rng(0).random((12, 12, 3)).astype(np.float32)
    dr.enable_grad(params[key])
    params.update()
    scene.integrator().render_backward(scene, params, mi.TensorXf(w), 0, seed=1, spp=2)
    rev = float((np.array(dr.grad(params[key])) * direction).sum())

    def as_param(v):
        return mi.Color3f(*v) if key.endswith("color") else mi.Float(v)

    scene, params = load()
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], as_param(direction))
    fwd = float((np.array(scene.integrator().render_forward(scene, params, 0, seed=1, spp=2)) * w).sum())

    def loss(h):
        s, p = load()
        p[key] = as_param(base + h * direction)
        p.update()
        return float((np.array(s.integrator().render(s, 0, seed=1, spp=2)) * w).sum())

    fd = (loss(1e-3) - loss(-1e-3)) / 2e-3
    assert abs(rev - fwd) <= 1e-4 * abs(fwd) + 1e-5, (rev, fwd)
    assert abs(rev - fd) <= 2e-3 * abs(fd) + 1e-3, (rev, fd)


# slow tier (session 36): the default run keeps the physical opacity-AOV gradient with the sky hidden (the case
# that failed in backward_from) in [True]
@pytest.mark.parametrize("hide", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_physical_hide_emitters_opacity_aov_gradient(hide):
    """Physical absorption with ``hide_emitters=True`` and ``opacity_aov=True`` (16^3 grid, 12x12 film): the
    radiance is 0 and only the opacity AOV depends on the grid. This branch's first spectral fix (cd62edc)
    dropped the colour probe there, and ``render_backward`` then failed in Dr.Jit's backward_from ("the
    argument does not depend on the input variable(s)"). Reverse mode now gives 41.4798 along a random
    direction, forward mode 41.4798, central differences 41.4791; with the sky shown, -18.5828 both ways
    (central differences -18.5852)."""
    def load(data=None):
        d = grid_scene(_blob() if data is None else data, env=0.5, res=(12, 12), scale=2.0,
                       integrator={"type": "raycast", "hide_emitters": hide, "opacity_aov": True,
                                   "termination": 0.0})
        scene = mi.load_dict(d)
        return scene, mi.traverse(scene)

    rng = np.random.default_rng(0)
    direction = rng.random((16, 16, 16)).astype(np.float32)
    w = rng.random((12, 12, 4)).astype(np.float32)
    scene, params = load()
    dr.enable_grad(params[KEY])
    params.update()
    scene.integrator().render_backward(scene, params, mi.TensorXf(w), 0, seed=1, spp=1)
    rev = float((np.array(dr.grad(params[KEY]))[..., 0] * direction).sum())
    scene, params = load()
    dr.enable_grad(params[KEY])
    params.update()
    dr.set_grad(params[KEY], mi.TensorXf(direction[..., None]))
    fwd = float((np.array(scene.integrator().render_forward(scene, params, 0, seed=1, spp=1)) * w).sum())

    def loss(h):
        s, _ = load(_blob() + h * direction)
        return float((np.array(s.integrator().render(s, 0, seed=1, spp=1)) * w).sum())

    fd = (loss(1e-3) - loss(-1e-3)) / 2e-3
    assert abs(rev - fwd) <= 1e-4 * abs(fwd), (rev, fwd)
    assert abs(rev - fd) <= 2e-3 * abs(fd), (rev, fd)
    assert (rev > 0) == hide  # more extinction: more opacity (hidden sky), a darker image (shown)
