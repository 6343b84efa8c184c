r"""review82 (issue 17): the TF's colours and opacities, where their gradient takes two passes, replay the
rendered rays from the state the forward render kept (no primal march).

review71 kept each ray's final state for ``mi.render``'s gradient, but not for the post-classified TF's
arrays: the gradient plan evaluates the TF by :meth:`LinearTF.eval_arrays` from the traversed float32
arrays, the forward render by :meth:`LinearTF.eval` from the options' points (another formula: up to 1 ulp
apart per sample). Where their one pass cannot run (the opacities of a TF above ``TFAdjoint.MASKED_ROWS`` =
64 points, ``tf_one_pass`` off, the absolute adjoint) the backward pass marched its primal again: 3 marches.
Now the forward render of such an image marches the gradient plan itself (detached): the kept state is the
backward primal's bits, and 2 marches give today's gradient bit for bit (one thread). The image rendered
with the TF gradient differs from today's by float rounding (2 ulp of a value at most, 5.96e-8, on this
test's float32 points; 1.6e-6 on values up to 0.84 with points given to 6 digits); an image rendered with
no gradient is the same code as before. On the 256^2 MNI scan with a 128-point TF the gradient went from
3.05-3.13 forward renders to 2.22-2.29 (BENCHMARKS.md, "review82").
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.test_review71 import SEED, _counted, _direct, _equal, _params, _scene, _through_mi_render, _weights

K = 70  # above TFAdjoint.MASKED_ROWS: the opacities' gradient takes two passes


def _pts(k=K):
    """k points on [0, 1], every entry a multiple of 1/4096 (float32 numbers, so that params.update(), which
    applies the traversed float32 values, leaves the options' points as they are)."""
    rng = np.random.default_rng(2)
    pts = np.round(np.column_stack([np.arange(k) / (k - 1), rng.uniform(0.0, 1.0, (k, 4))]) * 4096) / 4096
    return "; ".join(" ".join(repr(float(v)) for v in row) for row in pts)


CASES = [
    ("unshaded", {"tf": "linear", "tf_points": _pts()}, {}),
    ("Phong, jitter, a sun", {"tf": "linear", "tf_points": _pts(), "shading": "phong", "jitter": True},
     {"light": True}),
]


def _off(scene):
    scene.integrator().renderer.tf_final_plan = False  # the code before: the ordinary forward render
    return scene


# slow tier (session 35): [opacities-Phong, jitter, a sun] and [colours+opacities-unshaded]; the default run keeps each
# case and each set of keys once, in [colours+opacities-Phong, jitter, a sun] and [opacities-unshaded]
_KINDS = {"colours+opacities": ["color", "alpha"], "opacities": ["alpha"]}


@pytest.mark.parametrize("kinds,name,integrator,kw", [
    pytest.param(_KINDS[k], *c, id=f"{k}-{c[0]}",
                 marks=() if (k == "opacities") == (c[0] == "unshaded") else pytest.mark.slow)
    for k in _KINDS for c in CASES])
def test_a_tf_above_64_points_replays_from_the_kept_state(one_thread, name, integrator, kw, kinds):
    """``img = mi.render(scene, params, seed=5)``, ``dr.backward(sum(w * img))`` with gradients on the opacities
    of a 70-point TF: before, 3 marches (the render, the backward's primal, the replay; asserted with the
    switch off); now 2, and the gradient equal bit for bit to the one before and to ``render_backward(...,
    seed=5)`` (today's code, its own primal march). Can fail: a kept state of other bits than the primal's
    moves the colour still to come (R = C - C_i) and so every entry."""
    scene = _scene(integrator, **kw)
    n = _counted(scene)
    got = _through_mi_render(scene, kinds, _weights(), seed=SEED)
    assert n[0] == 2
    before = _off(_scene(integrator, **kw))
    n_before = _counted(before)
    want = _through_mi_render(before, kinds, _weights(), seed=SEED)
    assert n_before[0] == 3
    assert max(float(np.abs(x).max()) for x in want) > 1e-2
    assert _equal(got, want)
    assert _equal(got, _direct(_scene(integrator, **kw), kinds, _weights(), SEED))


def test_the_image_with_the_tf_gradient_moves_by_rounding_and_without_it_not_at_all(one_thread):
    """The image of ``mi.render(scene, params, seed=5)`` with the 70-point TF's opacities differentiated is
    now the gradient plan's march (the TF by ``eval_arrays``): not the same bits as before (44 of 240 values
    moved here, measured) but each within 2 ulp of its value before (at most 5.96e-8, 1 ulp of the largest
    value 0.84;
    with points given to 6 digits, not float32 numbers, the two formulas' slopes part more: 1.6e-6 there,
    27 ulp of 0.84, measured). A scene with no gradient enabled renders as before (the gradient plan not
    built: counted), bit for bit, and so does the switch off with the gradient."""
    integrator = CASES[0][1]
    scene, before = _scene(integrator), _off(_scene(integrator))
    R = scene.integrator().renderer
    built = [0]
    plan = R.gradient_plan

    def counting(*a, **k):
        built[0] += 1
        return plan(*a, **k)

    R.gradient_plan = counting
    plain = np.array(mi.render(scene, seed=SEED))
    assert built[0] == 0 and np.array_equal(plain, np.array(mi.render(before, seed=SEED)))
    img = np.array(mi.render(scene, _params(scene, ["alpha"]), seed=SEED))
    assert built[0] == 1
    img_before = np.array(mi.render(before, _params(before, ["alpha"]), seed=SEED))
    assert np.array_equal(img_before, plain)
    d = np.abs(img - img_before)
    # 4 ulp since review146's float64 piece ends (VolumeRenderer.exact_pieces), traced: both marches take the same
    # pieces (exact on against off moves each image by 386 ulp, the two images by the same), and the two TF
    # formulas' rounding, 2 ulp at most on the old sample positions, reaches 3 ulp on the new ones (4 at values
    # under 0.5: 1.19e-7, measured). The 2 was the largest measured, not a derived bound; another formula is 27 ulp
    assert d.max() > 0 and (d <= 4 * np.spacing(np.maximum(np.abs(img), np.abs(img_before)))).all(), d.max()


def test_up_to_64_points_the_one_pass_and_the_forward_render_stay(one_thread):
    """At 64 points (``TFAdjoint.MASKED_ROWS``) the opacities' one pass runs as before (no state kept,
    ``keeps_final`` false, the forward render not the gradient plan): 2 marches, the gradient equal to
    ``render_backward(..., seed=5)``."""
    integrator = {"tf": "linear", "tf_points": _pts(64)}
    scene = _scene(integrator)
    R = scene.integrator().renderer
    _params(scene, ["alpha"])
    assert not R.keeps_final(scene)
    scene = _scene(integrator)
    n = _counted(scene)
    got = _through_mi_render(scene, ["alpha"], _weights(), seed=SEED)
    assert n[0] == 2
    assert _equal(got, _direct(_scene(integrator), ["alpha"], _weights(), SEED))
    scene = _scene({"tf": "linear", "tf_points": _pts()})
    _params(scene, ["alpha"])
    assert scene.integrator().renderer.keeps_final(scene)
    dr.eval()


# slow tier (session 36): 1.0 s cold; the default run keeps the two passes replaying from the kept state (2 marches,
# bit for bit the code before and render_backward) where the one pass does not apply, above 64 points, in
# ::test_a_tf_above_64_points_replays_from_the_kept_state
@pytest.mark.slow
def test_the_one_pass_off_keeps_the_state_too(one_thread):
    """``renderer.tf_one_pass = False`` (two passes by choice) on review71's 4-point TF, colours and
    opacities: before, 3 marches (asserted with the switch off); now 2, the gradient equal bit for bit to
    the one before and to ``render_backward(..., seed=5)``."""
    from tests.test_review71 import TF

    def make(on=True):
        scene = _scene(TF)
        scene.integrator().renderer.tf_one_pass = False
        return scene if on else _off(scene)

    scene, before = make(), make(False)
    n, n_before = _counted(scene), _counted(before)
    got = _through_mi_render(scene, ["color", "alpha"], _weights(), seed=SEED)
    want = _through_mi_render(before, ["color", "alpha"], _weights(), seed=SEED)
    assert (n[0], n_before[0]) == (2, 3)
    assert _equal(got, want) and _equal(got, _direct(make(), ["color", "alpha"], _weights(), SEED))
