"""review94: ``rcq compare``'s estimate of volpath's null collisions follows a stratified sample of at most 4096
camera rays, not every pixel's (13 s of numpy at 512x512 on absorb.xml before anything rendered, 42 s on a loaded
machine), and follows every ray where the sample's mean lies near a threshold it decides by.

The reference in each test is :func:`rcq.analysis.collisions.expected_null_collisions`, the code compare ran
before (every pixel centre's ray; its integral itself is checked against an analytic count in test_review73).
"""

from __future__ import annotations

import numpy as np
import pytest

import rcq.scenes
from rcq.errors import OptionError

mi = pytest.importorskip("mitsuba")
T = mi.ScalarTransform4f


def _absorb(res, scale="6"):
    from rcq.io.scene import load_scene_with

    return load_scene_with(rcq.scenes.path("absorb.xml"), {"res": str(res), "scale": scale})


def _user(res, scale=50.0):
    """A user's scene: a sphere of null BSDF holding a 48^3 grid (a Gaussian blob on 10 % noise), the grid's box
    rotated 30 degrees about (1, 1, 0), so the box's corners outside the sphere are seen too."""
    rng = np.random.default_rng(1)
    z, y, x = np.mgrid[0:48, 0:48, 0:48] / 47.0
    g = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.05) + 0.1 * rng.random((48, 48, 48))
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.5, 1.0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant"},
        "ball": {"type": "sphere", "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "scale": scale, "albedo": 0.6,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g.astype(np.float32)[..., None]), "accel": False,
                        "to_world": T().rotate([1, 1, 0], 30).translate([-1, -1, -1]).scale(2)}}}})


def _parts(scene):
    from rcq.analysis.compare import medium_pixels

    return mi.load_dict({"type": "raycast"}).renderer.grids(scene), medium_pixels(scene)


def test_compare_follows_at_most_4096_rays_at_128_squared(monkeypatch):
    """``rcq compare absorb.xml -D res=128``: before, the estimate followed each of the 13,282 pixels' rays that
    meet the medium's box (or lie in its mask) through 167 steps (0.6 to 1.4 s; 2.4 to 6.6 s at 256^2, 27 to 72 s
    at 512^2, on this loaded machine); now at most 4096, in proportion to the medium's pixels and the box's
    others, and the mean it decides by is within 1 % and 4 of its standard errors of every pixel's (6.4637
    against 6.4651, se 0.017)."""
    from rcq.analysis import collisions
    from rcq.analysis.compare import dense_medium_check

    scene = _absorb(128)
    grids, mask = _parts(scene)
    full = collisions.expected_null_collisions(scene, grids)
    followed = []
    real = collisions.null_collisions_in  # (review107: the rays' pieces in the medium's shape, not its box chord)
    monkeypatch.setattr(collisions, "null_collisions_in",
                        lambda g, o, d, pieces, steps=None: (followed.append(o.shape[0]),
                                                             real(g, o, d, pieces, steps))[1])
    out = dense_medium_check(scene, grids, mask, False, lambda s: None)
    assert sum(followed) <= collisions.SAMPLE_RAYS, followed
    assert out["rays_followed"] == sum(followed)
    ref = float(full[mask].mean())
    assert abs(out["mean_per_path"] - ref) <= max(4 * out["mean_standard_error"], 1e-9) + 1e-3 * ref
    assert out["mean_per_path"] == pytest.approx(ref, rel=0.01)
    assert out["max_per_path"] <= float(full.max()) + 1e-9


# slow tier (session 36): the default run keeps the sample within its tolerance of every pixel's estimate in
# [user, scale 2000] (the largest error of the four, rays absorbed early), and on absorb.xml (128^2) in
# ::test_compare_follows_at_most_4096_rays_at_128_squared
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  for n in ("absorb.xml", "fog.xml", "user sphere, rotated grid")]
                         + ["user, scale 2000"])
def test_the_sampled_estimate_is_within_its_tolerance_of_every_pixels(name):
    """The stratified sample (512 of the 64x64 film's rays here, as 4096 of a 181^2 film's or more) against every
    pixel's estimate: its mean over the medium's pixels within 4 of its stated standard errors and within 5 %,
    its film sum within 5 %, its peak no more than the full peak, and the standard error it states neither 0 nor
    over 5 % of the mean (it measures something). Every pixel's mean against the sample's (its se): absorb.xml
    6.389 / 6.347 (0.094), fog.xml (a dense block in a tunnel) 169.92 / 169.93 (0.059), a sphere of a rotated
    grid 16.08 / 15.91 (0.22), the same at scale 2000 (most rays absorbed early) 22.60 / 21.98 (0.60) (since
    review107 the counts follow the sphere, not the grid's box: 14.73 / 14.69 (0.21) and 21.53 / 21.04 (0.50)). At
    compare's 4096 rays BENCHMARKS.md's review94 measured 0.35 % at most from 128^2 to 512^2."""
    from rcq.analysis.collisions import expected_null_collisions, sampled_null_collisions
    from rcq.io.scene import load_scene_with

    if name == "absorb.xml":
        scene = _absorb(64)
    elif name == "fog.xml":
        scene = load_scene_with(rcq.scenes.path("fog.xml"), {"res": "64"})
    else:
        scene = _user(64, 2000.0 if "2000" in name else 50.0)
    grids, mask = _parts(scene)
    full = expected_null_collisions(scene, grids)
    ref = float(full[mask].mean())
    est = sampled_null_collisions(scene, grids, mask, rays=512)
    assert not est["exact"] and est["followed"] <= 512
    assert abs(est["mean"] - ref) <= 4 * est["se"], (est, ref)
    assert est["mean"] == pytest.approx(ref, rel=0.05)
    assert est["sum"] == pytest.approx(float(full.sum()), rel=0.05)
    assert est["peak"] <= float(full.max()) + 1e-9
    assert 0 < est["se"] < 0.05 * est["mean"], est


def test_the_stated_standard_error_over_estimates_the_spread_over_seeds():
    """The collapsed-strata standard error is an over-estimate: over 16 seeds of 256 rays on the rotated-grid
    sphere (48x48, 2053 pixels meeting the box), the means' spread (their standard deviation, 0.278) is below
    the mean stated error (0.336), and every seed's mean lies within 4 of its own errors of every pixel's (15.94;
    at most 0.52, 1.4 errors, away). An error divided by n in place of its root (16 times smaller) would fail.
    """
    from rcq.analysis.collisions import expected_null_collisions, sampled_null_collisions

    scene = _user(48)
    grids, mask = _parts(scene)
    ref = float(expected_null_collisions(scene, grids)[mask].mean())
    runs = [sampled_null_collisions(scene, grids, mask, rays=256, seed=s) for s in range(16)]
    means = np.array([r["mean"] for r in runs])
    ses = np.array([r["se"] for r in runs])
    assert np.all(np.abs(means - ref) <= 4 * ses), (means, ses, ref)
    assert means.std(ddof=1) < ses.mean(), (means.std(ddof=1), ses.mean())


def test_near_a_threshold_or_on_a_small_film_every_ray_is_followed():
    """Where the sample's interval (4 standard errors and 10 % of the threshold) holds a threshold, the estimate
    is every pixel's, bit for bit: absorb.xml at 80x80 (mean 6.47) against a threshold 5 % above its mean, or 9 %
    below; and a film of no more pixels than the rays (48x48, compare's own) is followed whole. A threshold far
    from it (100, 1000: compare's), the sample decides (1024 rays of 5,210)."""
    from rcq.analysis.collisions import expected_null_collisions, sampled_null_collisions

    scene = _absorb(80)
    grids, mask = _parts(scene)
    full = expected_null_collisions(scene, grids)
    ref = float(full[mask].mean())
    for t in (1.05 * ref, 0.91 * ref):
        near = sampled_null_collisions(scene, grids, mask, thresholds=(100.0, t), rays=1024)
        assert near["exact"] and near["mean"] == ref and near["sum"] == float(full.sum()), (t, near)
    far = sampled_null_collisions(scene, grids, mask, thresholds=(100.0, 1000.0), rays=1024)
    assert not far["exact"] and far["followed"] <= 1024
    small = _absorb(48)
    g, m = _parts(small)
    whole = sampled_null_collisions(small, g, m, thresholds=(100.0, 1000.0))
    assert whole["exact"] and whole["mean"] == float(expected_null_collisions(small, g)[m].mean())


# slow tier (session 35): [6-pass]; the default run keeps compare's decision by every pixel's mean in [1000-warn] and
# [3e4-refuse], and absorb.xml's mean (6.46: no refusal) in ::test_compare_follows_at_most_4096_rays_at_128_squared
@pytest.mark.parametrize("scale, decision", [pytest.param("6", "pass", marks=pytest.mark.slow), ("1000", "warn"),
                                             ("3e4", "refuse")])
def test_compares_decisions_at_80_squared_are_every_pixels(scale, decision):
    """compare's refuse / warn / pass on absorb.xml at 80x80 (6400 pixels, 5210 meeting the box: sampled, 4096
    rays) as every pixel's mean decides it (6.44: pass; 258.6: a NOTE; 1606: refused, and with
    --allow-slow-volpath a NOTE)."""
    from rcq.analysis.collisions import expected_null_collisions
    from rcq.analysis.compare import NULL_COLLISIONS_REFUSED, NULL_COLLISIONS_SLOW, dense_medium_check

    scene = _absorb(80, scale)
    grids, mask = _parts(scene)
    ref = float(expected_null_collisions(scene, grids)[mask].mean())
    want = "refuse" if ref > NULL_COLLISIONS_REFUSED else "warn" if ref > NULL_COLLISIONS_SLOW else "pass"
    assert want == decision, ref
    notes = []
    if decision == "refuse":
        with pytest.raises(OptionError, match="camera rays followed, a stratified sample of the 5210 that meet"):
            dense_medium_check(scene, grids, mask, False, notes.append)
        dense_medium_check(scene, grids, mask, False, notes.append, allow=True)
        assert len(notes) == 1 and "--allow-slow-volpath asks" in notes[0]
        return
    out = dense_medium_check(scene, grids, mask, False, notes.append)
    assert out["rays_followed"] <= 4096
    assert len(notes) == (1 if decision == "warn" else 0), notes
