"""volpath's ray offsets at null interfaces (rcq.analysis.offsets): the formula, and the residual it predicts.

Two checks: (1) Mitsuba's spawn_ray moves a ray's origin by exactly
(1 + max|p|) * 1500 * 2^-24 along the normal, at every scale; (2) scaling a
whole scene from S = 1 to S = 0.01 leaves raycast's image unchanged while
volpath's image moves, by the amount the offsets predict (an oblique
orthographic view of a heterogeneous grid in its cube: about -6.7e-4). The
second can fail: with no offset the prediction is 0, which the measured
shift (over 4 standard errors) rules out.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import offsets
from rcq.analysis.batches import render_batches
from rcq.volume.grid import find_grid

T = mi.ScalarTransform4f


@pytest.mark.parametrize("S", [0.01, 1.0, 100.0])
def test_spawn_ray_offset_is_mitsubas_ray_epsilon(S):
    sc = mi.load_dict({"type": "scene", "cube": {"type": "cube", "to_world": T().scale(S), "bsdf": {"type": "null"}}})
    o = np.array([[2.2, 1.7, 2.9], [0.3, -4.0, 0.2], [0.0, 0.0, 3.0]]) * S
    d = np.array([[0.1, 0.05, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]) * S - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    si = sc.ray_intersect(mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32))))
    r = si.spawn_ray(mi.Vector3f(*d.T.astype(np.float32)))
    p = np.array(si.p, np.float64).T
    n = np.array(si.n, np.float64).T
    shift = np.array(r.o, np.float64).T - p
    # Entering (d.n < 0): the origin moves into the medium, along -n, by epsilon(p).
    np.testing.assert_allclose(np.sum(shift * -n, axis=1), offsets.offset_epsilon(p), rtol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(np.cross(shift, n), axis=1), 0.0, atol=1e-6 * S)
    assert offsets.RAY_EPSILON == pytest.approx(8.9407e-5, rel=1e-4)


def _data(n=24, seed=4):
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    v = 0.6 + 0.4 * np.sin(5 * x + 3 * y) * np.cos(4 * z) + 0.1 * rng.uniform(size=(n, n, n))
    return np.clip(v, 0.05, None).astype(np.float32)


def _scene(integrator, S):
    """An oblique orthographic view of a grid in its cube (half-size S), white sky; sigma_t scaled by 1/S
    (the same optical depths at every S)."""
    look = T().look_at(origin=[2.2 * S, 1.7 * S, 2.9 * S], target=[0, 0, 0], up=[0, 0, 1])
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "orthographic", "to_world": look @ T().scale([0.9 * S, 0.9 * S, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "cube": {"type": "cube", "to_world": T().scale(S), "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0 / S,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                                          "to_world": T().scale(S).translate([-1, -1, -1]).scale(2)}}}})


def test_volpath_residual_grows_as_the_scene_shrinks_as_predicted():
    """(Session 34: with test_compare_warns_on_a_small_scene_only's checks, slow, on the same volpath batches:
    4 x 1024 spp from seed 1 at each S, the volpath renders being most of either test's time.)"""
    B = 4
    vp, rc, pred, verdicts = {}, {}, {}, {}
    for S in (1.0, 0.01):
        s = _scene({"type": "volpath", "max_depth": 1}, S)
        batches = render_batches(s, s.integrator(), batches=B, spp=1024, seed0=1)
        vp[S] = batches[..., 0]  # same seeds at both S
        r = _scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, S)
        rc[S] = np.array(mi.render(r, spp=4, seed=0))[..., 0]
        pred[S] = offsets.predicted_offset_bias(s, find_grid(s), rc[S]).mean()
        verdicts[S] = offsets.offset_check(s, find_grid(s), render_batches(r, r.integrator(), batches=4, spp=16,
                                                                           seed0=0), batches, floor=1.0 / 4096)
    _check_warnings(verdicts)
    # raycast is scale-invariant (no offsets): the same image to float32 rounding
    assert np.abs(rc[0.01] - rc[1.0]).max() < 1e-5
    # volpath's shift between the scales, with its standard error over the paired batches
    shift = vp[0.01].reshape(B, -1).mean(1) - vp[1.0].reshape(B, -1).mean(1)
    obs, se = shift.mean(), shift.std(ddof=1) / np.sqrt(B)
    predicted = pred[0.01] - pred[1.0]
    print(f"observed {obs:.3e} +- {se:.1e}, predicted {predicted:.3e}; predicted at S=1 {pred[1.0]:.2e}")
    assert abs(obs) > 4 * se  # the residual is real at S = 0.01 (no offsets: 0, ruled out)
    assert abs(obs - predicted) < 3 * se + 0.15 * abs(predicted)  # and the offsets account for it
    assert abs(pred[1.0]) < 0.05 * abs(pred[0.01])  # at unit size it is 20 times smaller
    dr.sync_thread()


# slow tier (session 34): the default run keeps compare's warning on a small scene alone in
# tests/test_volpath_offsets.py::test_volpath_residual_grows_as_the_scene_shrinks_as_predicted (the same renders and
# checks, _check_warnings, on its volpath batches)
@pytest.mark.slow
def test_compare_warns_on_a_small_scene_only():
    # rcq compare's check: the predicted bias against the test's standard errors (4 x 1024 spp here)
    verdicts = {}
    for S in (1.0, 0.01):
        s = _scene({"type": "volpath", "max_depth": 1}, S)
        vp = render_batches(s, s.integrator(), batches=4, spp=1024, seed0=1)
        r = _scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, S)
        rc = render_batches(r, r.integrator(), batches=4, spp=16, seed0=0)
        verdicts[S] = offsets.offset_check(s, find_grid(s), rc, vp, floor=1.0 / 4096)
    _check_warnings(verdicts)


def _check_warnings(verdicts):
    print(verdicts)
    # at S = 0.01 the bias (-6.7e-4) is about one standard error of this test's image mean (~7e-4) and
    # several in the pixels near the edges; at S = 1 it is 50 times smaller
    assert verdicts[0.01]["warn"] and verdicts[0.01]["z_pixel_max"] > 1.0
    assert not verdicts[1.0]["warn"] and verdicts[1.0]["z_pixel_max"] < 0.5
    assert verdicts[0.01]["z_mean"] > 20 * verdicts[1.0]["z_mean"]
    assert offsets.describe(verdicts[0.01]).startswith("WARNING")
    assert not offsets.describe(verdicts[1.0]).startswith("WARNING")
