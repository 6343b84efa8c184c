r"""The post-classified TF's explicit adjoint in one pass (rcq.march.adjoint_tf, "One pass").

The one pass's gradients are held against the replay through Dr.Jit's AD to the derived bound of
``tests/test_gradients_tf_explicit.py`` (every post-classified case there runs in one pass and in two).
Here: that it is one march (not a primal march and a replay), that it falls back to two passes where its
per-ray rows would not fit, what its hard rays are, and that leaving out the ray's final state's share Q
(:math:`w_\tau = P_i - Q`) is detected.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.adjoint_tf import TFAdjoint
from tests.conftest import grid_scene
from tests.test_gradients_tf_explicit import EPS, KEYS, _case, _data, _render_grad

_SLOW = pytest.mark.slow


# slow tier (session 36): [phong hard points], [jitter], [K=64] (0.3-0.4 s cold each); the default run keeps one
# march for the post-classified TF and two for the pre-classified in [post hard points] and [pre]
@pytest.mark.parametrize("name", ["post hard points", pytest.param("phong hard points", marks=_SLOW),
                                  pytest.param("jitter", marks=_SLOW), pytest.param("K=64", marks=_SLOW), "pre"])
def test_one_pass_is_one_march(name):
    """Post-classified: one march (R.trace called once) in one pass, two (primal, replay) otherwise; the
    pre-classified TF keeps two (its partials are per cell, not per TF point)."""
    integrator, light, seed = _case(name)
    data = _data(np.random.default_rng(2))
    one, two = [], []
    _render_grad(integrator, data, True, light=light, jitter_seed=seed, count=one)
    _render_grad(integrator, data, True, light=light, jitter_seed=seed, one_pass=False, count=two)
    assert len(two) == 2
    assert len(one) == (2 if name == "pre" else 1)


def test_rows_too_large_fall_back_to_two_passes(monkeypatch):
    """Above ``tf_one_pass_bytes`` of per-ray rows (16 bytes per ray and TF point) the backward pass runs
    two marches, and its gradient is the two-pass one (the same code; to 1e-6 of the largest entry, as the
    scatter-adds' order may vary from run to run)."""
    assert TFAdjoint.rows_bytes(7, 65536) == 16 * 7 * 65536
    integrator, light, seed = _case("post hard points")
    data = _data(np.random.default_rng(2))
    monkeypatch.setattr("rcq.renderer.VolumeRenderer.tf_one_pass_bytes", 16 * 6 * 60 - 1)  # K = 6, 60 rays
    fell, two = [], []
    g_fell, _ = _render_grad(integrator, data, True, count=fell)
    g_two, _ = _render_grad(integrator, data, True, one_pass=False, count=two)
    assert len(fell) == 2
    for a, b in zip(g_fell, g_two, strict=True):
        assert np.abs(a - b).max() <= 1e-6 * np.abs(b).max()
    monkeypatch.setattr("rcq.renderer.VolumeRenderer.tf_one_pass_bytes", 16 * 6 * 60)
    fits = []
    _render_grad(integrator, data, True, count=fits)
    assert len(fits) == 1


def test_the_hard_rays_are_there():
    """The near-opaque case's rays reach a transmittance below float32's smallest normal (1.2e-38), where
    the one pass's :math:`P_i - Q` is the difference of two nearly equal float64 sums; the fog case's stay
    within 2 % of 1 (tests/test_gradients_tf_explicit.py checks both against AD)."""
    data = _data(np.random.default_rng(2))
    for name, check in (("near-opaque, no termination", lambda T: T.min() < 1.2e-38),
                        ("fog-thin", lambda T: T.min() > 0.98)):
        integrator, _, _ = _case(name)
        d = grid_scene(data, integrator={"type": "raycast", **integrator}, res=(12, 10), scale=2.0)
        scene = mi.load_dict(d)
        rng = np.random.default_rng(5)
        o = rng.normal(size=(60, 3))
        o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
        dd = rng.uniform(-0.6, 0.6, (60, 3)) - o
        dd /= np.linalg.norm(dd, axis=1, keepdims=True)
        ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*dd.T.astype(np.float32)))
        with dr.suspend_grad():
            T = np.array(scene.integrator().renderer.trace(scene, ray, mi.Bool(True))[1], dtype=np.float64)
        assert check(T), (name, T.min())


@pytest.mark.parametrize("name", ["post hard points", "near-opaque, no termination", "K=64 phong"])
def test_leaving_out_the_final_state_is_detected(name):
    """Without Q (``tf_one_pass_drop_q``) the opacities' gradient moves far beyond the bound (by more than
    1e-2 of its largest entry), and the colours' does not move (their weight w_c is known as the march
    goes: the same terms, summed by scatter-adds whose order may vary from run to run, hence 1e-6 of the
    largest entry)."""
    integrator, light, seed = _case(name)
    data = _data(np.random.default_rng(2))
    good, n = _render_grad(integrator, data, True, light=light, jitter_seed=seed)
    wrong, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed, drop_q=True)
    assert n > 100 and KEYS[1].endswith("alpha")
    assert np.abs(wrong[0] - good[0]).max() <= 1e-6 * np.abs(good[0]).max()
    assert np.abs(wrong[1] - good[1]).max() > 1e-2 * np.abs(good[1]).max()


# slow tier (session 36): [phong hard points], [K=64] (0.5, 0.6 s cold); the default run keeps the colours' one
# pass without rows in [post hard points]
@pytest.mark.parametrize("name", ["post hard points", pytest.param("phong hard points", marks=pytest.mark.slow),
                                  pytest.param("K=64", marks=pytest.mark.slow)])
def test_the_colours_alone_take_one_pass_without_rows(name, monkeypatch):
    """With only the colours asked the one pass needs no rows (the colours' weight w_c is known as the march
    goes): one march even where the rows would not fit, none allocated, and the colours' gradient within the
    bound of tests/test_gradients_tf_explicit.py of the AD replay's (and that of the two keys asked together);
    a colour partial left out is detected."""
    integrator, light, seed = _case(name)
    data = _data(np.random.default_rng(2))
    keys = (KEYS[0],)
    ad, n = _render_grad(integrator, data, False, keys=keys, light=light, jitter_seed=seed)
    mag, _ = _render_grad(integrator, data, True, keys=keys, light=light, jitter_seed=seed, absolute=True)
    monkeypatch.setattr("rcq.renderer.VolumeRenderer.tf_one_pass_bytes", 0)  # rows would not fit
    made = []
    original = TFAdjoint.wrap

    def spy(self, acc):
        out = original(self, acc)
        made.append(getattr(self, "rows", None))
        return out

    monkeypatch.setattr(TFAdjoint, "wrap", spy)
    count = []
    ex, _ = _render_grad(integrator, data, True, keys=keys, light=light, jitter_seed=seed, count=count)
    assert len(count) == 1 and made == [None]
    err = np.abs(ex[0] - ad[0])
    assert np.abs(ad[0]).max() > 1e-3 and np.all(err <= (10 + 2 * n) * EPS * mag[0] + 1e-30), err.max()
    wrong, _ = _render_grad(integrator, data, True, keys=keys, light=light, jitter_seed=seed, drop=4)
    assert np.abs(wrong[0] - ad[0]).max() > 1e-2 * np.abs(ad[0]).max()


# slow tier (session 36): [post hard points], [jitter], [K=64 phong] (0.4-0.5 s cold each); the default run keeps
# the masked rows bit for bit, NaN-filled rows unread, in [near-opaque, no termination] (the hard rays' case)
@pytest.mark.parametrize("name", [pytest.param("post hard points", marks=_SLOW), "near-opaque, no termination",
                                  pytest.param("jitter", marks=_SLOW), pytest.param("K=64 phong", marks=_SLOW)])
def test_masked_rows_are_the_zeroed_rows_and_unwritten_rows_are_never_read(name, monkeypatch):
    """From ``TFAdjoint.MASKED_FROM`` to ``MASKED_ROWS`` points (here from 1) the rows are not zeroed: a ray
    stores a row where its mask says it writes it first and adds after, and the sum over rays reads only the
    rows the ray wrote. So the opacities' gradient is the zeroed rows' bit for bit (the same adds in the same
    order; an unwritten row added 0 - Q 0 = 0 there), and stays so with every row filled with NaN before the
    march (nothing unwritten is read); the same NaN rows under the zeroed path (which adds to what the rows
    hold) give NaN, so the fill is seen. The colours' entries go by scatter-adds whose order may vary: 1e-6 of
    the largest."""
    integrator, light, seed = _case(name)
    data = _data(np.random.default_rng(2))
    monkeypatch.setattr(TFAdjoint, "MASKED_FROM", 1)  # the mask for every K up to MASKED_ROWS
    masked, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed)
    nan_rows = lambda self, F64, size: dr.full(F64, float("nan"), size)  # noqa: E731
    with monkeypatch.context() as m:
        m.setattr(TFAdjoint, "_new_rows", nan_rows)
        masked_nan, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed)
        m.setattr(TFAdjoint, "MASKED_FROM", 65)
        zeroed_nan, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed)
    monkeypatch.setattr(TFAdjoint, "MASKED_FROM", 65)  # zeroed rows, one pass
    zeroed, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed)
    assert np.abs(zeroed[1]).max() > 1e-3 and np.all(np.isfinite(masked[1]))
    np.testing.assert_array_equal(masked[1], zeroed[1])
    np.testing.assert_array_equal(masked_nan[1], masked[1])
    assert np.isnan(zeroed_nan[1]).any()
    for g in (masked[0], masked_nan[0]):
        assert np.abs(g - zeroed[0]).max() <= 1e-6 * np.abs(zeroed[0]).max()


def test_more_than_64_points_take_two_passes():
    """The opacities' one pass stops at ``TFAdjoint.MASKED_ROWS`` = 64 points: beyond, its rows would be
    zeroed and summed (16 bytes per ray and point), which cost more than the primal march (BENCHMARKS.md,
    "Rows without zeroing": at 128 and 256 points two passes are the faster). 64 points: one march; 65: two;
    65 with the colours alone: one (no rows)."""
    from tests.test_gradients_tf_explicit import _points

    data = _data(np.random.default_rng(2))
    for K, keys, marches in ((64, KEYS, 1), (65, KEYS, 2), (65, (KEYS[0],), 1)):
        integrator = {"tf": "linear", "tf_points": _points(K, np.random.default_rng(11))}
        count = []
        _render_grad(integrator, data, True, keys=keys, count=count)
        assert len(count) == marches, (K, keys)
