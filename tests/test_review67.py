"""review67: ``rcq compare`` on scenes users write (the agreement test, included films, repeated notes, many
surfaces along a ray)."""

import numpy as np

from rcq.analysis.stats import agreement


def _thin_medium(rng, bias=0.0):
    """The batches of ``rcq compare absorb -D scale=1e-5 --quick --res 16`` as measured: 221 of 256 pixels
    see the medium; volpath (6 x 64 spp) met no collision (0.09 expected), so its batches are the sky's 0.8
    exactly; raycast's (4 x 32 spp) image is 9.1e-7 below it on average, its batches differing by about 1e-8
    (their pixel positions); the floor is compare's, the sample bound 1 over 6 x 64 spp."""
    H = W = 16
    mask = (np.arange(H * W) >= 35).reshape(H, W)  # 221 medium pixels, as compare's
    assert mask.sum() == 221
    vp = np.full((6, H, W), 0.8)
    deficit = np.where(mask, rng.uniform(0.2e-6, 2.1e-6, (H, W)), 0.0)
    rc = 0.8 - deficit + np.where(mask, rng.normal(0, 1e-8, (4, H, W)), 0.0)
    rc = np.where(mask, rc * (1 + bias), rc)
    return rc, vp, np.full((H, W), 1.0 / (6 * 64))


def test_a_very_thin_medium_passes_the_image_mean_and_a_bias_still_fails(rng):
    """``rcq compare absorb -D scale=1e-5 --quick --res 16``: volpath sees almost no collision, so its batches'
    image means do not spread, and the image mean had no floor: DISAGREE at p(image mean) 2.8e-9 with max|t|
    0.002 (scale 1e-7: 6.6e-11), every other test p ~ 1. Now the image mean's standard error has one sample's
    step in it (the per-pixel floors' root mean square over the number of pixels, 1.0e-5 here): the compare
    PASSes, p(image mean) 0.96 (1e-7: 0.99). The test keeps its power: raycast's medium pixels 1 % or 0.2 %
    bright still fail on the image mean (measured on the renders: p 7e-9, 9e-7); on absorb at its own scale the
    median p of 10 groups is 0.758 before and after, and a raycast without opacity correction fails 10 of 10."""
    rc, vp, floor = _thin_medium(rng)
    verdict, _ = agreement(rc, vp, alpha=0.01, floor=floor)
    assert verdict.max_abs_t < 0.01 and verdict.p_pixel > 0.5
    assert verdict.passed and verdict.p_mean > 0.5, verdict
    for bias in (0.01, 0.002):
        rc, vp, floor = _thin_medium(rng, bias)
        verdict, _ = agreement(rc, vp, alpha=0.01, floor=floor)
        assert not verdict.passed and verdict.p_mean < 1e-4, (bias, verdict)
