r"""review83: a second look at review71 / review75 / review82 (the kept final state of ``mi.render``'s
gradient, the front-to-back weight :math:`T_k - T_{k+1}`).

``mi.render(scene, params, spp=N)`` with N other than the sensor's sampler count: Mitsuba's render sets the
sampler's count to N (``SamplingIntegrator::render``, ``ADIntegrator.prepare``), so the kept state's key, read
before the render with the old count, never matched at ``dr.backward``: the primal was marched again (3
marches, not 2), silently, for every ``mi.render(..., spp=...)`` (the way Mitsuba's tutorials call it).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.test_review71 import SEED, TF, _counted, _direct, _equal, _grads, _params, _scene, _weights


@pytest.mark.parametrize("spp", [3, 1])
def test_mi_render_s_own_spp_keeps_the_state(one_thread, spp):
    """The sensor's sampler takes 2 samples a pixel; ``img = mi.render(scene, params, seed=5, spp=3)`` (or 1),
    ``dr.backward``: before, 3 marches (the key held sample count 2, the render had set it to 3); now 2 (the
    render, the replay from its kept state), and the gradient equals render_backward at seed 5 with that spp
    bit for bit (as before: the same rays either way)."""
    scene = _scene(TF)
    assert scene.sensors()[0].sampler().sample_count() == 2
    n = _counted(scene)
    params = _params(scene, ["data"])
    img = mi.render(scene, params, seed=SEED, spp=spp)
    dr.backward(dr.sum(img * _weights(), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 2
    want = _direct(_scene(TF), ["data"], _weights(), SEED, spp=spp)
    assert max(float(np.abs(x).max()) for x in want) > 1e-3
    assert _equal(got, want)


def test_two_renders_of_other_spp_then_one_backward(one_thread):
    """``a = mi.render(..., seed=5, spp=1)``, ``b = mi.render(..., seed=6, spp=3)``, one ``dr.backward`` of both:
    each op's rays (the second render left the sampler at 3) come from its own kept state: 4 marches (6
    before), the gradient the sum of render_backward at (5, 1 spp) and (6, 3 spp) to 1e-6 of its largest."""
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])
    a = mi.render(scene, params, seed=SEED, spp=1)
    b = mi.render(scene, params, seed=6, spp=3)
    dr.backward(dr.sum(a * _weights(seed=1), axis=None) + dr.sum(b * _weights(seed=2), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 4
    s2 = _scene(TF)
    want = [x + y for x, y in zip(_direct(s2, ["data"], _weights(seed=1), SEED, spp=1),
                                  _direct(s2, ["data"], _weights(seed=2), 6, spp=3), strict=True)]
    rel = max(float(np.abs(x - y).max() / np.abs(y).max()) for x, y in zip(got, want, strict=True))
    assert rel <= 1e-6


def test_the_sampler_s_count_changed_after_a_render_without_spp_marches_again(one_thread):
    """``mi.render(scene, params, seed=5)`` (the sampler's 2), then ``sampler.set_sample_count(3)``, then
    ``dr.backward``: the backward's rays are 3 a pixel (spp 0 takes the sampler's), the kept 2-a-pixel state
    is not used: 3 marches, the gradient render_backward's at seed 5 after the change, bit for bit."""
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])
    img = mi.render(scene, params, seed=SEED)
    scene.sensors()[0].sampler().set_sample_count(3)
    dr.backward(dr.sum(img * _weights(), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 3
    s2 = _scene(TF)
    s2.sensors()[0].sampler().set_sample_count(3)
    assert _equal(got, _direct(s2, ["data"], _weights(), SEED))
