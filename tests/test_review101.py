"""review101: an adversarial second look at the last session's merges (review87 to review98).

Each test states what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import numpy as np
import pytest

from rcq.errors import OptionError

mi = pytest.importorskip("mitsuba")
T = mi.ScalarTransform4f


def _speck(scale: float):
    """A user's scene: an orthographic camera (128^2 film, no render: the estimate is numpy) on a box of side 2
    that fills the film, the medium inside a sphere of radius 0.012 at its centre (4 pixels, their centres at
    x, y = +-1/128); the grid (8 x 8 x 128 voxels, sigma_t 1e-4) is dense (1.0) in its front layer where x > 0:
    two of the sphere's pixels' rays are stopped there at once (about 0 null collisions), the two at x < 0 cross
    the box (about 2 x scale, the majorant scale x 1, times the box's length 2, less the thin medium's share)."""
    g = np.full((8, 8, 128), 1e-4, np.float32)  # [z, y, x]
    g[7, :, 64:] = 1.0
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 128, "height": 128, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant"},
        "speck": {"type": "sphere", "radius": 0.012, "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "scale": scale, "albedo": 0.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g[..., None]), "accel": False,
                        "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


def test_compare_decides_a_medium_of_four_pixels_as_every_pixels_estimate():
    """``rcq compare`` on a medium seen in 4 pixels of a 128x128 film whose grid's box fills the film (16,384
    pixels meet the box, more than the 4096 rays the estimate follows): volpath's null collisions along the 4
    pixels' rays are 1478.4, 2e-46, 1478.4, 2e-46 at scale 800 (every pixel's estimate: mean 739.2, between 100 and
    1000: a NOTE that volpath will be slow, no refusal).

    Before: the 4096 rays were shared in proportion to the medium's pixels and the box's others, so the 4
    pixels got 1 ray (round(4096 x 4 / 16384)); its count, 1478.4, was taken as their mean with a standard
    error of 0 (one sample: no pair to estimate it), clear of both thresholds, and compare refused the scene
    ("volpath is expected to make 1.48e+03 null collisions a path"). Now the medium's pixels get half the rays at
    least, all 4 here: the mean is every pixel's (739.2), and compare says the NOTE and goes on."""
    from rcq.analysis.collisions import expected_null_collisions, sampled_null_collisions
    from rcq.analysis.compare import NULL_COLLISIONS_REFUSED, NULL_COLLISIONS_SLOW, dense_medium_check, medium_pixels

    scene = _speck(800.0)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    mask = medium_pixels(scene)
    assert int(mask.sum()) == 4
    full = expected_null_collisions(scene, grids)
    seen = np.sort(full[mask])
    assert seen[1] < 1e-30 and seen[2] == seen[3] > 1400.0, seen  # two stopped (2e-46), two across the box
    ref = float(seen.mean())
    assert NULL_COLLISIONS_SLOW < ref < NULL_COLLISIONS_REFUSED < seen[3]
    est = sampled_null_collisions(scene, grids, mask, thresholds=(NULL_COLLISIONS_SLOW, NULL_COLLISIONS_REFUSED))
    assert est["of"] == 128 * 128 and est["followed"] <= 4096
    assert est["mean"] == pytest.approx(ref, rel=1e-12), est
    notes = []
    out = dense_medium_check(scene, grids, mask, False, notes.append)  # before: OptionError (1.48e+03 a path)
    assert out["mean_per_path"] == pytest.approx(ref, rel=1e-12)
    assert len(notes) == 1 and "739 null collisions a path" in notes[0] and "will be slow" in notes[0], notes


def test_a_medium_of_four_pixels_over_a_threshold_is_still_refused():
    """The same scene at scale 1500 (every pixel's mean 1295.8, over 1000): refused, as every pixel's estimate
    refuses it, the message naming that mean (the fix above does not let a dense one through); before, refused
    too, but saying the one ray's 2.59e+03 (twice every pixel's mean)."""
    from rcq.analysis.collisions import expected_null_collisions
    from rcq.analysis.compare import dense_medium_check, medium_pixels

    scene = _speck(1500.0)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    mask = medium_pixels(scene)
    ref = float(expected_null_collisions(scene, grids)[mask].mean())
    assert 1200.0 < ref < 1400.0, ref
    with pytest.raises(OptionError, match="1.3e[+]03 null collisions a path"):
        dense_medium_check(scene, grids, mask, False, lambda s: None)
