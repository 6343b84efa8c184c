r"""The pre-classified TF gradient marches the forward render's classified grid where it may.

``VolumeRenderer._classified_for_gradient``: with only the TF's colours or opacities asked,
pre-classified trilinear and unshaded, the classification's adjoint is written out from the voxels'
values (:func:`rcq.march.adjoint_tf.classification_adjoint`), so the primal and the replay need only the
classified values, and the forward render's (cached, detached) serve instead of a classification
afresh with the TF attached. The two classified grids hold the same function of the same voxels by two
formulas (the forward's ``LinearTF.eval`` by slopes, the attached ``eval_arrays`` by weights), equal to
a few float32 roundings each; so the gradients agree to the tolerance of
``tests/test_gradients_tf_explicit.py`` (a few roundings per term, (10 + 2n) eps of the terms'
magnitudes), here taken as 1e-5 of the largest entry over some hundred samples per ray (measured:
about 1e-6). The classification is not rebuilt (counted), and where the traversed arrays do not hold
the options' values (an assignment without ``params.update()``) the gradient classifies afresh.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as renderer_module
from tests.conftest import grid_scene
from tests.test_gradients import SUN
from tests.test_gradients_tf_explicit import PTS_HARD, _data

KEYS = ("integrator.tf_points_color", "integrator.tf_points_alpha")


def _scene(reuse: bool, **extra):
    rng = np.random.default_rng(11)
    d = grid_scene(_data(rng, (10, 11, 12)), res=(16, 14), env=[0.5, 0.7, 1.0],
                   integrator={"type": "raycast", "tf": "linear", "tf_points": PTS_HARD, "order": "pre", **extra})
    if extra.get("shading") == "phong":
        d["sun"] = SUN
    scene = mi.load_dict(d)
    scene.integrator().renderer.reuse_classified = reuse
    params = mi.traverse(scene)
    for k in KEYS:
        dr.enable_grad(params[k])
    params.update()
    return scene, params


def _gradient(scene, params, w):
    img = mi.render(scene, params, seed=1, seed_grad=5)
    dr.backward(dr.sum(img * w))
    g = np.concatenate([np.array(dr.grad(params[k]), dtype=np.float64).ravel() for k in KEYS])
    for k in KEYS:
        dr.set_grad(params[k], 0)
    return g


def _count_calls(monkeypatch, name: str) -> list:
    """A list that grows by one at each call of ``rcq.renderer.<name>``."""
    calls = []
    original = getattr(renderer_module, name)

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(renderer_module, name, counted)
    return calls


@pytest.fixture
def count_classifications(monkeypatch):
    return _count_calls(monkeypatch, "classified_lookup")


# slow tier (session 35): [termination, jitter] and [no skipping]; the default run keeps the forward's classification
# serving the gradient, not rebuilt, in [plain] and (shaded) in [phong]
@pytest.mark.parametrize("extra", [{}, pytest.param({"termination": 0.2, "jitter": True}, marks=pytest.mark.slow),
                                   pytest.param({"empty_space_skipping": False}, marks=pytest.mark.slow),
                                   {"shading": "phong"}],
                         ids=["plain", "termination, jitter", "no skipping", "phong"])
def test_the_forward_classification_gives_the_same_gradient_and_is_not_rebuilt(extra, count_classifications):
    w = mi.TensorXf(np.random.default_rng(2).uniform(-1, 1, (14, 16, 3)).astype(np.float32))
    s_new, p_new = _scene(True, **extra)
    s_old, p_old = _scene(False, **extra)
    g_old = _gradient(s_old, p_old, w)
    count_classifications.clear()
    g_new = _gradient(s_new, p_new, w)
    # the forward render classified once (its cache), the gradient did not classify again
    assert len(count_classifications) == 1
    count_classifications.clear()
    _gradient(s_old, p_old, w)
    assert len(count_classifications) == 1  # afresh: the forward's entry is cached, the gradient's is not
    assert np.abs(g_old).max() > 0
    assert np.abs(g_new - g_old).max() <= 1e-5 * np.abs(g_old).max()


def test_arrays_that_differ_from_the_options_are_classified_afresh():
    """An assignment not applied by params.update(): the options (and the forward's classification)
    hold the old TF, the arrays the new, whose values the gradient must use: no reuse. Before the
    assignment the same scene reuses (so the refusal is the arrays' doing)."""
    scene, params = _scene(True)
    R = scene.integrator().renderer
    with dr.suspend_grad():
        mi.render(scene)  # the forward's classification of the TF in force
    with dr.resume_grad():
        assert R._classified_for_gradient(scene, R.gradient_inputs(scene)) is not None
    alpha = np.array(params["integrator.tf_points_alpha"])
    params["integrator.tf_points_alpha"] = mi.Float(np.clip(alpha * 0.5 + 0.1, 0, 1).astype(np.float32))
    dr.enable_grad(params["integrator.tf_points_alpha"])
    with dr.resume_grad():
        assert R._classified_for_gradient(scene, R.gradient_inputs(scene)) is None
    params.update()  # applied: the options hold the arrays' values again
    with dr.resume_grad():
        assert R._classified_for_gradient(scene, R.gradient_inputs(scene)) is not None


def test_shaded_goss_and_data_gradients_classify_afresh(monkeypatch):
    """Where the classification's adjoint goes through AD (Phong's, with the adjoint at the flush off:
    ``pre_direct``; Goss's division) or the data are asked too, the attached classification is needed: no
    reuse. Phong with the adjoint at the flush (the default) reuses the forward's."""
    scene, _ = _scene(True, shading="phong")
    R = scene.integrator().renderer
    with dr.resume_grad():
        assert R._classified_for_gradient(scene, R.gradient_inputs(scene)) is not None
    monkeypatch.setattr(renderer_module.VolumeRenderer, "pre_direct", False)
    for extra in ({"shading": "phong"}, {"interpolation": "goss"}):
        scene, _ = _scene(True, **extra)
        R = scene.integrator().renderer
        with dr.resume_grad():
            assert R._classified_for_gradient(scene, R.gradient_inputs(scene)) is None
    scene, params = _scene(True)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    R = scene.integrator().renderer
    with dr.resume_grad():
        assert R._classified_for_gradient(scene, R.gradient_inputs(scene)) is None


def test_the_forward_skip_flags_serve_the_gradient_and_are_not_rebuilt(monkeypatch):
    """Reusing the forward's classified grid, the gradient takes the forward's empty-block flags too (the
    pre-classified gradient's rule is the forward's, rcq.march.skip "Gradients"): empty_blocks runs for the
    first render only, not per gradient (it reads the classified grid's opacities back to the host: 0.1 s
    per gradient on MNI at 256^2 before). Classified afresh (reuse off), the gradient takes the forward's
    flags too (in TF modes the gradient's rule is the forward's; tests/test_gradients_skip.py checks that
    the flags give the gradient without skipping), and its gradient is the reused one's."""
    calls = _count_calls(monkeypatch, "empty_blocks")
    w = mi.TensorXf(np.random.default_rng(2).uniform(-1, 1, (14, 16, 3)).astype(np.float32))
    scene, params = _scene(True)
    assert scene.integrator().renderer.plan(scene).skipper is not None  # the scene skips
    calls.clear()
    g = [_gradient(scene, params, w) for _ in range(3)]
    assert calls == []
    assert all(np.array_equal(g[0], gi) or np.abs(g[0] - gi).max() <= 1e-6 * np.abs(g[0]).max() for gi in g)
    old, p_old = _scene(False)
    old.integrator().renderer.plan(old)
    calls.clear()
    g_old = _gradient(old, p_old, w)
    assert calls == []
    assert np.abs(g_old - g[0]).max() <= 1e-5 * np.abs(g[0]).max()


# slow tier (session 35): [unshaded]; the default run keeps the voxels' segments kept over three gradients at one TF
# and computed again at a new one in [phong] (the unshaded march and the shading's gradient besides) and [goss]
@pytest.mark.parametrize("extra", [pytest.param({}, marks=pytest.mark.slow), {"shading": "phong"},
                                   {"interpolation": "goss"}], ids=["unshaded", "phong", "goss"])
def test_the_voxels_segments_serve_every_gradient_at_one_tf(monkeypatch, extra):
    """The flush's per-voxel TF segments (``voxel_segments``: a pass over every padded voxel) are kept while
    the voxels, the TF and the classified grid stay the same (several views' gradients at one TF): one pass
    for three gradients, the same gradients as computed afresh; a new TF (``params.update()``) computes them
    again, and so does every gradient where the forward's classified grid is not reused (the traversed arrays
    are then not checked against the options' TF)."""
    calls = _count_calls(monkeypatch, "voxel_segments")
    w = mi.TensorXf(np.random.default_rng(3).uniform(-1, 1, (14, 16, 3)).astype(np.float32))
    scene, params = _scene(True, **extra)
    g = [_gradient(scene, params, w) for _ in range(3)]
    assert len(calls) == 1
    fresh, p_fresh = _scene(False, **extra)
    g_fresh = _gradient(fresh, p_fresh, w)
    assert len(calls) == 2
    for gi in g:
        assert np.abs(gi - g_fresh).max() <= 1e-5 * np.abs(g_fresh).max()
    _gradient(fresh, p_fresh, w)
    assert len(calls) == 3  # not reused, not kept
    params[KEYS[1]] = params[KEYS[1]] * 0.5
    params.update()
    g_new = _gradient(scene, params, w)
    assert len(calls) == 4
    other, p_other = _scene(True, **extra)
    p_other[KEYS[1]] = p_other[KEYS[1]] * 0.5
    p_other.update()
    g_other = _gradient(other, p_other, w)
    assert np.abs(g_new - g_other).max() <= 1e-5 * np.abs(g_other).max()
    assert np.abs(g_new - g[0]).max() > 1e-3 * np.abs(g[0]).max()
