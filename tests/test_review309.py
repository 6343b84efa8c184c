"""review309: a drawn surface's own parameters got a gradient of 0, silently (review304's TF-mode surface gradients).

A user differentiates a scene with a diffuse floor (or an area lamp) in view in a TF mode, with respect to the
floor's reflectance or the lamp's radiance. Since review304 raycast differentiates the TF and the grid with surfaces
in view, their light taken as a constant (detached) behind the medium; but plugins/raycast.py's refusal of
parameters raycast does not differentiate counted every shape without a medium as undrawn (their keys skipped: a
shape raycast does not draw changes nothing), so the floor's reflectance took 0 where the render's central
difference is +98.65, the lamp's radiance 0 where it is +34.62 (review309's script, 16^2, seed 2), and forward mode
of the lamp's radiance raised Dr.Jit's "argument does not depend on the input variable(s)". Now such keys are
refused with the OptionError that names what raycast differentiates; with ``surfaces="none"`` (the surfaces not
drawn) their gradient is 0, which is right there, and is not refused.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from tests.test_review304 import PTS, _scene

INTEGRATOR = {"tf": "linear", "tf_points": PTS}
CASES = [("floor", "floor.bsdf.reflectance.value"), ("lamp", "panel.emitter.radiance.value")]


def _backward(scene, key):
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=2)
    dr.backward(dr.sum(img, axis=None))
    return np.asarray(dr.grad(params[key]), dtype=np.float64)


def _forward(scene, key):
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], mi.Color3f(1.0, 1.0, 1.0))
    img = mi.render(scene, params, seed=2)
    dr.forward_to(img)
    return np.asarray(dr.grad(img), dtype=np.float64)


def _central(scene, key, h=0.01):
    """The render's central difference of sum(image) along (1, 1, 1) of ``key`` (the same seed)."""
    params = mi.traverse(scene)
    r0 = np.array(params[key], dtype=np.float64).ravel()

    def loss(r):
        params[key] = mi.Color3f(*[float(x) for x in r])
        params.update()
        return float(np.sum(np.asarray(mi.render(scene, seed=2), dtype=np.float64)))

    out = (loss(r0 + h) - loss(r0 - h)) / (2 * h)
    params[key] = mi.Color3f(*[float(x) for x in r0])
    params.update()
    return out


def _refusal(fn, *args):
    """The OptionError ``fn`` raised (Mitsuba's render op wraps it in a RuntimeError: its cause)."""
    with pytest.raises(Exception) as info:
        fn(*args)
    err = info.value
    while not isinstance(err, OptionError) and err.__cause__ is not None:
        err = err.__cause__
    assert isinstance(err, OptionError), repr(info.value)
    return str(err)


@pytest.mark.parametrize("kind, key", CASES)
def test_a_drawn_surfaces_parameter_is_refused_not_zero(kind, key):
    """The surface's key has a large derivative (the render's own central difference: no 0 could be right), and
    reverse and forward mode are refused naming the key; before: reverse 0.0, forward Dr.Jit's error (lamp)."""
    scene = _scene(INTEGRATOR, kind)
    assert abs(_central(scene, key)) > 10.0
    assert key in _refusal(_backward, _scene(INTEGRATOR, kind), key)
    assert key in _refusal(_forward, _scene(INTEGRATOR, kind), key)


@pytest.mark.parametrize("kind, key", CASES)
def test_with_surfaces_none_the_gradient_is_zero_as_the_image_is_unmoved(kind, key):
    """surfaces="none": the surface is not drawn, the image does not depend on it (central difference 0 exactly),
    and its gradient is 0, not refused."""
    scene = _scene({**INTEGRATOR, "surfaces": "none"}, kind)
    assert _central(scene, key) == 0.0
    g = _backward(_scene({**INTEGRATOR, "surfaces": "none"}, kind), key)
    assert np.all(g == 0.0)


def test_the_tf_gradient_with_the_floor_is_still_taken():
    """The TF's opacities beside the floor (review304's case) are not refused by the check."""
    scene = _scene(INTEGRATOR, "floor")
    params = mi.traverse(scene)
    key = "integrator.tf_points_alpha"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=2)
    dr.backward(dr.sum(img, axis=None))
    assert np.abs(np.asarray(dr.grad(params[key]))).max() > 0.0
