r"""review113: two images ``mi.render`` rendered from the same parameters, derived by two separate
``dr.forward_to`` calls.

The user's steps: ``dr.enable_grad(params[key])``, ``params.update()``, ``dr.set_grad(params[key], u)``,
``img0 = mi.render(scene, params, sensor=0)``, ``img1 = mi.render(scene, params, sensor=1)``, then
``dr.forward_to(img0)`` and, separately, ``dr.forward_to(img1)``. Dr.Jit's first ``dr.forward_to``
(``ADFlag.Default``, which holds ``ClearInput``) clears the parameters' tangents once it has run, so the render
op of img1, called by the second ``dr.forward_to``, finds them 0. Before: raycast returned a derivative of 0 in
every pixel for img1, silently (the scene below: sum -233.88 when both are derived by one
``dr.forward_to(img0, img1)``, 0.0 by the second call). Mitsuba's own ``direct`` raises there, at the first
``dr.forward_to(img0)`` already (Dr.Jit's "tried to forward-propagate derivatives across edge a1 -> a7, which
lies outside of the current dr.isolate_grad() scope": its ``render_forward`` calls ``dr.forward_to(result_img)``
inside the render op's ``forward``, which Dr.Jit runs isolated, and that traversal meets the parameter's edge
into img1's render op), and ``prb`` too, also at the first call ("dr.while_loop(): encountered an
exception"). raycast reads the parameters' tangents (``dr.grad``)
instead of traversing from them, so img0's derivative is right.
Now raycast raises an RcqError that says to derive both in one ``dr.forward_to(img0, img1)`` (or to set the
tangents again, or ``flags=dr.ADFlag.ClearNone``), and each of those remedies gives img1 the derivative it gets
in one call.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import RcqError
from tests.conftest import grid_scene

T = mi.ScalarTransform4f
KEY = "sigma_t.data"
DATA = np.random.default_rng(1).uniform(0, 1, (6, 7, 8)).astype(np.float32)


def _persp(origin):
    return {"type": "perspective", "fov": 40,
            "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}


def _scene():
    d = grid_scene(DATA, env=[0.5, 0.7, 1.0], scale=2.0, sensor=_persp((0.6, 0.8, 4.0)),
                   to_world=T().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    d["second"] = _persp((-3.0, 1.0, 2.5))
    return mi.load_dict(d)


@pytest.fixture(scope="module")
def scene():
    return _scene()


def _attach(scene, upstream=False, tangent=True):
    """params[KEY] attached (or the exp of an attached log, ``upstream``), its tangent the ones where
    ``tangent``; returns (params, the variable the tangent is on, the tangent)."""
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith(KEY))
    x0 = np.array(params[key], dtype=np.float32)
    u = np.ones_like(x0)
    if upstream:
        x = mi.TensorXf(np.log(x0))
        dr.enable_grad(x)
        params[key] = dr.exp(x)
        u = x0 * 0 + 1 / x0  # d exp(log x) = x d log x: the same direction ones of the parameter
    else:
        params[key] = mi.TensorXf(x0)
        x = params[key]
        dr.enable_grad(x)
    params.update()
    if tangent:
        dr.set_grad(x, mi.TensorXf(u.astype(np.float32)))
    return params, x, u


def _render_both(scene, params):
    return [mi.render(scene, params, sensor=v, seed=1 + v) for v in (0, 1)]


def _together(scene, upstream=False):
    params, _, _ = _attach(scene, upstream)
    imgs = _render_both(scene, params)
    dr.forward_to(*imgs)
    return [np.array(dr.grad(im), dtype=np.float64) for im in imgs]


@pytest.mark.parametrize("upstream", [False, True], ids=["param", "exp-of-variable"])
def test_second_forward_to_is_refused_not_zero(scene, upstream):
    """``dr.forward_to(img0)`` then ``dr.forward_to(img1)``: before, img1's derivative was 0.0 in every pixel
    (against sum -233.88 in one call); now an RcqError naming ``dr.forward_to(img0, img1)``. img0's derivative,
    taken first, is the one it gets in one call (to 1e-6), and with x upstream of the parameter
    (``params[key] = dr.exp(log_x)``, the tangent on log_x) the same refusal."""
    both = _together(scene, upstream)
    assert np.abs(both[1]).sum() > 1.0  # what img1's derivative is: not 0
    params, _, _ = _attach(scene, upstream)
    img0, img1 = _render_both(scene, params)
    dr.forward_to(img0)
    d0 = np.array(dr.grad(img0), dtype=np.float64)
    assert np.abs(d0 - both[0]).max() <= 1e-6 * np.abs(both[0]).max()
    with pytest.raises(RcqError, match=r"dr\.forward_to\(img0, img1\)") as info:
        dr.forward_to(img1)
    assert "cleared the parameters' tangents" in str(info.value)


def test_the_remedies_the_error_names_give_img1_its_derivative(scene):
    """Each remedy the error names: ``dr.set_grad(params[key], u)`` again between the two ``dr.forward_to``
    calls, or ``flags=dr.ADFlag.ClearNone`` on the first; img1's derivative then equals the one it gets in
    ``dr.forward_to(img0, img1)`` (to 1e-6; both are the same march of the same rays). (That the error's advice
    holds: this passes without the fix too.)"""
    both = _together(scene)
    params, x, u = _attach(scene)
    img0, img1 = _render_both(scene, params)
    dr.forward_to(img0)
    dr.set_grad(x, mi.TensorXf(u))
    dr.forward_to(img1)
    d1 = np.array(dr.grad(img1), dtype=np.float64)
    assert np.abs(d1 - both[1]).max() <= 1e-6 * np.abs(both[1]).max()

    params, x, u = _attach(scene)
    img0, img1 = _render_both(scene, params)
    dr.forward_to(img0, flags=dr.ADFlag.ClearNone)
    dr.forward_to(img1)
    d1 = np.array(dr.grad(img1), dtype=np.float64)
    assert np.abs(d1 - both[1]).max() <= 1e-6 * np.abs(both[1]).max()


def test_no_refusal_where_no_tangent_was_set_or_the_image_came_after(scene):
    """Not refused: (a) gradients enabled but no tangent set (``render_forward``'s documented zero image): both
    separate ``dr.forward_to`` calls give 0 in every pixel, as Mitsuba's docstring says; (b) an optimisation
    loop's order, img1 rendered after the first ``dr.forward_to`` with the tangent set again: img1's
    derivative equals the one-call value (to 1e-6); (c) ``dr.forward(x)`` over both images: each the one-call
    value. (Guards against a false refusal: they pass without the fix too.)"""
    both = _together(scene)
    params, _, _ = _attach(scene, tangent=False)
    img0, img1 = _render_both(scene, params)
    for im in (img0, img1):
        dr.forward_to(im)
        assert np.abs(np.array(dr.grad(im))).max() == 0.0

    params, x, u = _attach(scene)
    img0 = mi.render(scene, params, sensor=0, seed=1)
    dr.forward_to(img0)
    dr.set_grad(x, mi.TensorXf(u))
    img1 = mi.render(scene, params, sensor=1, seed=2)
    dr.forward_to(img1)
    d1 = np.array(dr.grad(img1), dtype=np.float64)
    assert np.abs(d1 - both[1]).max() <= 1e-6 * np.abs(both[1]).max()

    params, x, u = _attach(scene, tangent=False)
    imgs = _render_both(scene, params)
    dr.forward(x)  # tangent ones, the same u
    for im, b in zip(imgs, both, strict=True):
        d = np.array(dr.grad(im), dtype=np.float64)
        assert np.abs(d - b).max() <= 1e-6 * np.abs(b).max()


def test_mitsuba_direct_raises_there_too():
    """The convention: Mitsuba's ``direct`` on a diffuse cube in a constant light (16x16, two sensors), the
    tangent ones on its reflectance: one ``dr.forward_to(img0, img1)`` derives both (each sum > 100, measured
    563 and 565), and a separate ``dr.forward_to(img0)`` raises Dr.Jit's isolate_grad error already, since
    ``direct``'s own ``dr.forward_to(result_img)`` inside the isolated render op meets the edge from the
    reflectance into img1's render op; no silent 0 from Mitsuba either way."""
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "direct"},
        "s0": _persp((0.6, 0.8, 4.0)), "s1": _persp((-3.0, 1.0, 2.5)),
        "light": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "cube": {"type": "cube",
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}}}})
    params = mi.traverse(scene)
    key = "cube.bsdf.reflectance.value"
    x0 = np.array(params[key], dtype=np.float32)

    def attach():
        params[key] = mi.Color3f(x0)
        dr.enable_grad(params[key])
        params.update()
        dr.set_grad(params[key], mi.Color3f(np.ones_like(x0)))
        return _render_both(scene, params)

    imgs = attach()
    dr.forward_to(*imgs)
    assert all(float(np.sum(np.array(dr.grad(im)))) > 100.0 for im in imgs)
    img0, img1 = attach()
    with pytest.raises(RuntimeError, match="isolate_grad"):
        dr.forward_to(img0)  # the first already: img1's render op hangs on the reflectance too
