r"""Review 32: a researcher checks the numbers of rcq's reports (``rcq compare``, ``rcq sweep``, ``rcq fit``)
against an independent computation, on their own scenes and target images. Each test's docstring says what
the user did, what happened before and what happens now, with the numbers."""

from __future__ import annotations

import numpy as np

from rcq.analysis import stats


def _absorbing_stacks(rng, *, B=6, spp=64, H=36, W=48, bias=0.0):
    """Batch stacks as ``rcq compare`` makes them for an absorbing medium (albedo 0) in a constant
    environment: volpath's samples are 0 or 1 (a path absorbed or not), so a batch's pixel is
    Binomial(spp, T) / spp; raycast's is T (times 1 + ``bias``) with a small pixel-footprint noise."""
    yy, xx = np.mgrid[0:H, 0:W]
    T = 0.05 + 0.9 * (0.5 + 0.5 * np.sin(xx / 7.0) * np.cos(yy / 5.0))  # transmittance 0.05 .. 0.95
    vp = rng.binomial(spp, T, size=(B, H, W)) / spp
    rc = (T * (1.0 + bias))[None] + 1e-4 * rng.standard_normal((4, H, W))
    return rc, vp


def test_compare_per_pixel_test_holds_its_level_with_few_batches():
    """``rcq compare --quick`` on the user's 48x36 slab (volpath 6 x 64 spp against raycast 4 x 32) said
    ``FAIL: raycast and volpath disagree`` at one pixel (p(pixel, Sidak) = 0.0082), while 8 x 256 spp agreed.

    Cause: the floor's square (a known constant added to each standard error squared) was counted in the
    Welch-Satterthwaite degrees of freedom, so a pixel whose 6 batches happened to lie close together (its
    sample variance far below the true one, the floor dominating) got ~14 degrees of freedom instead of 5:
    the thinnest t tail exactly where the spread was least known. Before: on real renders of such a slab
    (groups drawn from 120 volpath and 40 raycast batches) 17.5 % of agreeing groups failed the per-pixel
    test at level 1 %; on this binomial model 17.3 % at 6 batches, 7.3 % at 8. After (the estimated part's
    degrees of freedom, derived in :mod:`rcq.analysis.stats`): 0.3 % on the renders, 0 % here; a 1 % bias
    of every pixel still fails 100 % of the seeds here (99 % on the renders), a 2 % bias 100 %."""
    fails = {0.0: [], 0.01: [], 0.02: []}
    for bias in fails:
        for seed in range(150 if bias == 0.0 else 40):
            B = 6 if seed % 2 == 0 else 8
            rc, vp = _absorbing_stacks(np.random.default_rng(seed), B=B, bias=bias)
            verdict, _ = stats.agreement(rc, vp, alpha=0.01, floor=1.0 / (B * 64))
            fails[bias].append((verdict.p_pixel <= 0.01, not verdict.passed))
    pixel0, any0 = np.mean(fails[0.0], axis=0)
    assert pixel0 <= 0.02, f"the per-pixel test failed {pixel0:.1%} of agreeing stacks (level 1 %)"
    assert any0 <= 0.05, f"the three tests failed {any0:.1%} of agreeing stacks (each at level 1 %)"
    for bias in (0.01, 0.02):
        caught = np.mean(fails[bias], axis=0)[1]
        assert caught >= 0.95, f"a {bias:.0%} bias passed {1 - caught:.0%} of the seeds"


def test_welch_degrees_of_freedom_ignore_the_floor():
    """The degrees of freedom are the estimated variances' alone: a floor far above the spread leaves
    them at Welch's value (here B - 1 = 5 with one side exact), where before it raised them towards 1e6."""
    rng = np.random.default_rng(3)
    a = np.full((4, 1, 3), 0.5)  # exact side
    b = 0.5 + 1e-4 * rng.standard_normal((6, 1, 3))
    _, dof, _, _ = stats.welch_t(a, b, floor=1e-2)
    assert np.allclose(dof, 5.0), dof
    _, dof0, _, _ = stats.welch_t(a, b, floor=0.0)
    assert np.allclose(dof, dof0)

