r"""A user's review of gradients as a Mitsuba user scripts them: the tutorial's optimisation loop
(``mi.traverse``, ``mi.ad.Adam``, ``params.update(opt)``, ``mi.render(scene, params, seed=i)``), forward
mode (``dr.forward_to``), and the sensors, films and options users change between iterations. Each test's
docstring says what the user did, what happened before and what happens now, with the numbers measured
(helpers and tolerances of ``tests/test_review3.py``)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.test_review3 import FD_TOL, PTS, SG, _blob, _fd, _grad, _rel, _scene

GRID = "cube.interior_medium.sigma_t.data"
ALPHA = "integrator.tf_points_alpha"


def _radiancemeter():
    return {"type": "radiancemeter", "origin": [0.1, 0.2, 4.0], "direction": [0.02, -0.03, -1.0],
            "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 4}}


# slow tier (session 35): [integrator0-...data] (physical), [integrator2-...data] (the TF's grid); the default run
# keeps the radiancemeter's gradient against central differences and forward mode in
# [integrator1-integrator.tf_points_alpha] (the rays broadcast to the samples in raycast's _rays, before either
# mode's march)
@pytest.mark.parametrize("integrator, key", [pytest.param({}, GRID, marks=pytest.mark.slow),
                                             ({"tf": "linear", "tf_points": PTS}, ALPHA),
                                             pytest.param({"tf": "linear", "tf_points": PTS}, GRID,
                                                          marks=pytest.mark.slow)])
def test_a_radiancemeters_gradient_is_computed(integrator, key):
    """A user fits a density (or a TF) to point measurements: a ``radiancemeter`` sensor (one pixel, one
    fixed ray), ``mi.render(scene, params, spp=4)``, ``dr.backward``. Every spp above 1 failed in
    ``render_backward`` with Dr.Jit's ``ad_traverse(): gradient propagation encountered variable a9 ("mul")
    with an invalid gradient size (expected=1, actual=4)!`` (``dr.forward_to`` alike): the sensor's rays do
    not depend on the sample, so Mitsuba's ``sample_rays`` gives them width 1, and the adjoint radiance made
    at the ray's width met the 4 samples' splat (Mitsuba's own ``prbvolpath`` fails the same way on this
    sensor). Now the rays are broadcast to the samples: the gradient matches central differences of two
    renders (measured 1.6e-4 to 2.5e-4 of the largest entry, physical mode and TF; FD_TOL 1e-3), and forward
    mode gives the same derivative."""
    d = _scene(_blob(8), integrator, sensor=_radiancemeter())
    w = np.array([[[0.7, -0.4, 1.1]]])
    g = _grad(d, [key], w, spp=4)
    assert np.abs(g).max() > 0
    entries = [int(j) for j in np.argsort(-np.abs(g))[:3]]
    fd = _fd(d, [key], w, entries, spp=4)
    assert _rel(g[entries], fd) < FD_TOL, (g[entries], fd)
    # forward mode along a direction: <dimage, w> = <g, v>
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    v = np.random.default_rng(2).uniform(-1, 1, g.size).astype(np.float32)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], type(params[key])(v.reshape(np.array(params[key]).shape)))
    img = mi.render(scene, params=params, seed=0, seed_grad=SG, spp=4)
    dr.forward_to(img)
    assert abs(float(np.sum(w * np.array(dr.grad(img)))) - float(g @ v)) <= 1e-4 * np.abs(g).sum()
