r"""Statistical agreement of two renderers from independent batches.

Each renderer gives B independent images (batches) of the same scene. Per
pixel and channel, Welch's statistic

.. math::

    t = \frac{\bar x_a - \bar x_b}{\sqrt{s_a^2/B_a + s_b^2/B_b}}

follows Student's t with the Welch-Satterthwaite degrees of freedom under the
hypothesis that both have the same expectation. Three tests, each at level
``alpha``:

* **per pixel**: the smallest two-sided p-value, Šidák-corrected for the
  number of pixels tested, :math:`p = 1 - (1 - p_{min})^N` (a local bias);
* **sum of squares**: :math:`\sum t^2` against its null mean and variance
  (each :math:`t^2 \sim F(1, \nu)`), a normal approximation over many
  pixels (a broad, small bias that no single pixel shows);
* **regions**: each tile of 2x2, 4x4 and 8x8 grids over the image (:data:`REGION_GRIDS`, 84 tiles), its
  summed difference over the square root of its summed per-pixel standard errors squared (pixels are
  independent under a box filter; a wider one correlates them, allowed for by ``rho``), against
  Student's t with the Satterthwaite degrees of freedom of that sum, Šidák-corrected for the tiles (a
  bias in part of the image: a tile of P pixels sees a bias :math:`\sqrt{P}` times better than one pixel
  does, with the sign kept);
* **image mean**: the mean over the image of each batch, a t-test on those
  (a global bias), with the floor of one sample's step in that mean (:func:`image_mean_floor`).

Channels are averaged first (a pixel's channels are strongly correlated,
often exactly proportional, which would make the sum of squares count one
pixel three times). Pixels where both sides are constant over their batches are compared
exactly and skipped when equal (within 1e-6), with a ``floor`` too.

**Each channel** (review266). The channels' mean alone is blind to an error that moves light between
channels: under a white light a coloured albedo whose channels are swapped swaps the image's channels and
leaves each pixel's mean of them (review262's two volumes: the same p-values). Where the channels differ
somewhere (in a batch of either side), the per-pixel test and the image mean are taken per channel as
well: the per-pixel test over all :math:`N = \sum_c N_c` (channel, pixel) values tested,
:math:`p = 1 - (1 - p_{min})^N` with :math:`p_{min}` the smallest over every channel's pixels (the Šidák
correction of the pixels, over the channels' values too), and the image mean of each channel, the smallest
of the :math:`C` two-sided p-values corrected as :math:`1 - (1 - p_{min})^C`. The Šidák bound holds for
dependent tests too: for jointly normal statistics of any correlation (a pixel's channels, strongly
correlated), :math:`P(\bigcap_i |Z_i| \le c_i) \ge \prod_i P(|Z_i| \le c_i)` (Šidák 1967), so the level
stays at most ``alpha``, conservative where the channels are correlated (measured on correlated coloured
stacks, tests/test_review266.py: 0.035 per pixel and 0.048 for the image means at level 0.05). The sum of
squares and the region test stay on the channels' mean (the reason above). The verdict names the worst
channel (the smallest of its per-pixel and image-mean p-values). Grey images (every channel equal in every
batch of both sides within :data:`GREY_CHANNELS`: a grey medium under white light, an xyz film's grey, one
channel) take the channels' mean alone as before, their verdict the same bits, their cost one comparison of
the channels more.

``floor``: a Monte Carlo estimator whose samples take few values (volpath
with albedo 0 returns ``L_env`` or 0 per sample) shows a sample variance of 0
in a pixel where the rare outcome never happened, although its true variance
is not 0; t would then be unbounded. ``floor`` is the smallest step one
sample can make in the reference's mean (e.g. ``L_max / total spp``); its
square is added to every standard error squared.

**A bias in part of the image: the region test** (review42). On scattering scenes the sample bound
(albedo, phase maximum, the lights) is loose: :math:`f^2` came to 15 % of each pixel's :math:`\hat v` at
compare's 8 x 256 spp and about 60 % at --quick's 6 x 64 (scatter.xml), and Σt² to about 60 % of its null
mean on unbiased groups, so a 2 % bias on a quarter of the image passed the per-pixel and sum-of-squares
tests in every group; only the image mean saw a quarter of it. Neither test could see it without the
floor either: volpath's noise is 4.6 % of a pixel there, so the bias moves Σt² by about half its null
standard deviation. A tighter floor, :math:`se^2 = \max(\hat v, f^2)` (still :math:`\ge \hat v`, so
:math:`|t| \le` Welch's), was tried and left: on binomial volpath samples (albedo 0: each sample 0 or the
sky; 6 batches) its sum of t² failed 1.3 % to 2 % of agreeing groups at level 1 % (a pixel's mean and
spread are then dependent and Welch's t has heavy tails), and on ``absorb --quick`` its per-pixel p fell
from 0.246 to 0.0496. The tiles keep the sign and gain :math:`\sqrt{P}` in signal to noise over one pixel;
their standard error is the summed per-pixel one (the floor added, as conservative as the pixels'), their
degrees of freedom the Satterthwaite ones of that sum. Measured on scatter.xml at 32x32 (200 groups,
8 x 256 spp volpath and 4 x 32 raycast drawn from 96 and 32 batches; raycast's top-left quarter of the
medium made 1 % / 2 % bright): groups failed 3.5 % / 6 % / 43.5 % before (the image mean), 3.5 % / 24.5 % /
100 % now (the region test's own false alarms 0 of 200). At --quick's 6 x 64 spp the 2 % one fails 3.5 %
(3 % before): volpath's noise there (9 % of a pixel) is too large for
any of the tests. On the binomial model of tests/test_review32.py the region test failed 4 of 550 agreeing
groups at level 1 %.

**Degrees of freedom with a floor.** The Welch-Satterthwaite degrees of freedom are those of the *estimated*
part :math:`\hat v = s_a^2/B_a + s_b^2/B_b` alone,
:math:`\nu = \hat v^2 / (\frac{(s_a^2/B_a)^2}{B_a-1} + \frac{(s_b^2/B_b)^2}{B_b-1})`, at least
:math:`\min(B_a, B_b) - 1`. Since :math:`|t| = |\Delta| / \sqrt{\max(\hat v, f^2)} \le |\Delta| / \sqrt{\hat v}`
and the right side is Welch's statistic, :math:`P(|t| > x) \le P(|t_\nu| > x)`: the floor makes the test
conservative, never liberal. Counting :math:`f^2` in the plug-in formula's numerator, as the test did
before, gave a pixel whose few batches *happened* to agree closely (its :math:`\hat v` far below the
true variance, so :math:`f^2` dominated) many degrees of freedom, i.e. a thin t tail, exactly where the
spread was least known. Measured on a 48x36 absorbing slab (volpath 6 x 64 spp, raycast 4 x 32, groups
drawn from 120 volpath and 40 raycast batches): the per-pixel test failed 17.5 % of agreeing groups
(level 1 %), 30 % at 6 x 16 spp; with the estimated part's degrees of freedom 0.3 % and 0 %, while a
1 % bias of the medium's pixels still fails 99 % of groups (image mean) and a 2 % one all.

**The degrees of freedom in the tail** (review291). Satterthwaite's :math:`\nu` is a plug-in of the two
estimated variances. Where one side's variance dominates in truth (volpath's 6 batches against raycast's 4:
volpath's binomial noise, raycast's only its pixel positions), :math:`t` follows Student's t with that side's
:math:`B - 1` degrees of freedom; but the pixels in the far tail, which the Šidák correction over thousands of
values reads (a per-value level near 1e-6), are those whose dominant side's estimate came out small by chance,
near the other's, where the plug-in gives up to :math:`B_a + B_b - 2`, a thinner tail than the truth's.
review282's side.xml pixel (row 26, col 29): volpath's six batches 55, 55, 55, 55, 54, 55 of 64 samples
unabsorbed (its variance estimate 0.017 of its expectation), raycast's 4 batches' about half of it: :math:`\nu`
7.99, max|t| 12.85, p(pixel) 0.00269 over 2088 values, a FAIL of a correct raycast (16384 spp: 0.8063 against
0.8054). The degrees of freedom are now at most :math:`B_k - 1` of the side :math:`k` whose estimated variance
is the larger (:data:`DOMINANT_DOF`, :func:`pixel_dof`): exact where that side dominates in truth, fewer where
the two are alike (conservative: 3 for 6 where both sides' 4 batches are alike, tests/test_review106.py). The
per-pixel test alone takes them: the sum of t^2, the tiles and the image mean read the bulk of many pixels (or one
mean of them), where a pixel's chance plug-in averages out, and keep Satterthwaite's.
Measured on normal stacks (24x24, raycast 4 batches of sd 0.003, volpath 6 of sd 0.02, 600
groups), the per-pixel test at the level 0.0025: 10 false FAILs before (1.7 %, 7 times its level), 0 now; on
the groups resampled from the two rendered scenes below (400 each): 1 and 0 before, 0 and 0 now. Its power
against a raycast 5 % dark in a quarter of those stacks: 36 of 50 groups before, 7 now (the region and image
mean tests FAIL all 50).

**The verdict's level** (review291). The verdict FAILs where any of its four tests does. Each held to
``alpha``, its false-FAIL rate is :math:`P(\min_k p_k \le \alpha) \le \sum_k P(p_k \le \alpha) \le 4\alpha`
(Bonferroni, whatever the tests' dependence); README's 0.3 % was one test's. Now each test is held to
``alpha / 4`` (:data:`FAMILY_LEVEL`): the verdict's rate at most ``alpha`` where each test holds its level.
Resampled from 72 volpath (64 spp)
and 24 raycast (32 spp) batches of two correct scenes (review282's two absorbing spheres side by side, and an
absorbing sphere holding its edge grid; 48x48, 2000 groups of 6 and 4 batches each), the tests at 1 % failed
before: per pixel 0.20 % / 0.10 %, sum of t^2 0 / 0, regions 0.60 % / 0.45 %, image mean 0.45 % / 0.20 %, the
verdict 1.25 % / 0.70 %; now (the per-pixel degrees of freedom above, each test at 0.0025) per pixel 0 / 0, the
verdict 0.35 % / 0.20 %. On the normal stacks above (600 groups, seeds 0-3) the verdict failed 21 to 30 before,
3 to 7 now (0.5 % to 1.2 %: its sum of t^2 the largest share, its normal approximation thinner in the upper
tail than a sum of F(1, 5) terms: it holds its own level only roughly).
review282's 29 --quick runs had 2 FAILs (6.9 %; 95 % interval 0.8 % to 23 %).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

#: (review291) Welch's degrees of freedom at most those of the side whose estimated variance is the larger (the
#: module's docstring, "The degrees of freedom in the tail"). False: Satterthwaite's plug-in alone (before)
DOMINANT_DOF = True
#: (review291) The verdict's four tests (per pixel, sum of t^2, regions, image mean) at ``alpha / TESTS`` each
#: (Bonferroni): the verdict's false-FAIL rate at most ``alpha``. False: each at ``alpha`` (before review291), the
#: verdict's rate up to ``TESTS * alpha``
FAMILY_LEVEL = True
TESTS = 4


def each_test_level(alpha: float) -> float:
    """The level each of the verdict's tests is held to (:data:`FAMILY_LEVEL`; the module's docstring)."""
    return alpha / TESTS if FAMILY_LEVEL else alpha


@dataclass
class Agreement:
    passed: bool
    p_pixel: float  # Šidák-corrected min p over pixels
    p_sumsq: float
    p_mean: float
    max_abs_t: float
    pixels: int
    alpha: float
    p_region: float = 1.0  # Šidák-corrected min p over the tiles of REGION_GRIDS
    #: (review266) the channel of the smallest per-pixel or image-mean p where the channels were tested each
    #: (they differ somewhere); -1: grey images, tested by the channels' mean alone
    worst_channel: int = -1
    #: per channel where tested each: (its per-pixel p, Šidák over its own pixels; its image mean's p)
    channel_p: tuple = ()

    def to_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        verdict = "agree" if self.passed else "DISAGREE"
        return (
            f"{verdict}: p(pixel, Sidak)={self.p_pixel:.3g}, p(sum t^2)={self.p_sumsq:.3g}, "
            f"p(regions, Sidak)={self.p_region:.3g}, p(image mean)={self.p_mean:.3g}, "
            f"max|t|={self.max_abs_t:.2f} over {self.pixels} values "
            f"(level {self.alpha}" + (f": each test at {each_test_level(self.alpha):.3g})" if FAMILY_LEVEL else ")")
            + ("" if self.worst_channel < 0 else
               f"; each channel tested, worst {('RGBA'[c] if (c := self.worst_channel) < 4 else c)}"
               f" (p pixel {self.channel_p[self.worst_channel][0]:.3g}, "
               f"image mean {self.channel_p[self.worst_channel][1]:.3g})")
        )


def welch_t(a: np.ndarray, b: np.ndarray, floor: float = 0.0):
    """Per-element Welch t and degrees of freedom of batch stacks (B, ...)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    na, nb = a.shape[0], b.shape[0]
    va = a.var(axis=0, ddof=1) / na
    vb = b.var(axis=0, ddof=1) / nb
    se2 = va + vb + floor**2
    diff = a.mean(axis=0) - b.mean(axis=0)
    est = va + vb  # the estimated part of se2: the floor is a constant, known, and brings no degrees of freedom
    with np.errstate(divide="ignore", invalid="ignore"):
        t = diff / np.sqrt(se2)
        dof = np.maximum(est**2 / (va**2 / (na - 1) + vb**2 / (nb - 1)), min(na, nb) - 1)
    dof = np.where(est > 0, dof, min(na, nb) - 1)
    return t, dof, diff, se2


def pixel_dof(a: np.ndarray, b: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """(review291) The per-pixel test's degrees of freedom: Welch's ``dof`` (:func:`welch_t`) at most the B - 1 of
    the side whose estimated variance is the larger (:data:`DOMINANT_DOF`; the module's docstring, "The degrees of
    freedom in the tail"). The sum of t^2, the tiles and the image mean keep Satterthwaite's: they read the bulk
    of many pixels' t (or one mean of many pixels), where a pixel's chance plug-in averages out."""
    if not DOMINANT_DOF:
        return dof
    na, nb = a.shape[0], b.shape[0]
    va = np.asarray(a, dtype=np.float64).var(axis=0, ddof=1) / na
    vb = np.asarray(b, dtype=np.float64).var(axis=0, ddof=1) / nb
    return np.minimum(dof, np.where(va >= vb, na - 1, nb - 1))


#: The region test's tilings: the image cut into n x n tiles for each n (84 tiles)
REGION_GRIDS = (2, 4, 8)


def filter_correlation(rho) -> tuple:
    """``rho`` (the correlation of neighbouring pixels' noise at offsets 0, 1, 2, ... along one axis, 1 at
    0; None: independent pixels) as :func:`agreement` takes it."""
    return (1.0,) if rho is None else tuple(float(r) for r in rho)


def _tile_inflation(rho: tuple, ny: int, nx: int) -> float:
    """How much larger the variance of a ny x nx tile's summed noise is than the sum of its pixels'
    variances, for a separable stationary correlation ``rho`` (a film's reconstruction filter: the noise of
    pixels i and j is correlated by the filter's autocorrelation at i - j)."""
    def axis(n):
        return rho[0] + 2.0 * sum(r * max(0.0, 1.0 - d / n) for d, r in enumerate(rho) if d > 0)
    return max(1.0, axis(ny) * axis(nx))


def _t_sf(x, df):
    """Student's t survival function, ``scipy.stats.t.sf(x, df)`` for df > 0 (the tests here clip df to [1, 1e6]):
    the function scipy.stats evaluates there itself (``t_gen._sf``: ``scipy.special.stdtr(df, -x)``; its
    ``rv_continuous.sf`` adds 0 beyond +inf, 1 at -inf and nan for nan, which stdtr gives too), the same bits
    (tests/test_review110.py), without importing scipy.stats: 1.0 to 2.4 s of import under load, where
    scipy.special takes 0.1 to 0.3 s (review110; review106 had moved that import into the functions)."""
    from scipy import special

    return special.stdtr(np.asarray(df, dtype=np.float64), -np.asarray(x, dtype=np.float64))


def _norm_sf(z):
    """The standard normal survival function, ``scipy.stats.norm.sf(z)``: scipy.stats' own ``_norm_sf``,
    ``scipy.special.ndtr(-z)`` (see :func:`_t_sf`)."""
    from scipy import special

    return special.ndtr(-np.asarray(z, dtype=np.float64))


def region_test(diff: np.ndarray, se2: np.ndarray, dof: np.ndarray, use: np.ndarray, rho=None) -> float:
    """The region test's p-value: for each tile of :data:`REGION_GRIDS` over the (H, W) image, the tile's
    summed difference over its pixels in ``use`` against the summed per-pixel variances (pixels are
    independent: each sample lands in one pixel), :math:`z = \\sum \\Delta_i / \\sqrt{\\sum se_i^2}`,
    referred to Student's t with the Satterthwaite degrees of freedom of that sum; the smallest two-sided
    p over all tiles, Šidák-corrected for their number (conservative: the tiles of the grids nest).
    ``rho``: the pixels' noise correlation along an axis (:func:`filter_correlation`; a box filter's pixels
    are independent): each tile's variance is inflated by :func:`_tile_inflation` (Mitsuba's default
    gaussian: 2.3 for a 3x3 tile, 3.1 in the limit)."""
    rho = filter_correlation(rho)
    H, W = diff.shape[-2:]
    d = np.where(use, diff, 0.0)
    v = np.where(use, se2, 0.0)
    nu = np.clip(np.where(use, dof, 1.0), 1.0, 1e6)
    w = np.where(use, v * v / nu, 0.0)  # Satterthwaite: (sum v)^2 / sum (v^2 / nu)

    ps = []
    for n in REGION_GRIDS:
        ys = np.array_split(np.arange(H), min(n, H))
        xs = np.array_split(np.arange(W), min(n, W))
        for yy in ys:
            for xx in xs:
                sl = np.ix_(yy, xx)
                V = float(v[sl].sum()) * _tile_inflation(rho, len(yy), len(xx))
                if V <= 0:
                    continue
                ps.append(2.0 * _t_sf(abs(float(d[sl].sum())) / math.sqrt(V),
                                      max(V * V / max(float(w[sl].sum()), 1e-300), 1.0)))
    if not ps:
        return 1.0
    p_min = min(ps)
    return float(-np.expm1(len(ps) * np.log1p(-p_min))) if p_min < 1 else 1.0


def image_mean_floor(floor, use: np.ndarray) -> float:
    r"""The image mean's floor: one sample's step in the mean over the image's :math:`N` pixels, the
    root-mean-square of the per-pixel floors :math:`f_i` over the tested pixels (``use``) over :math:`N`,
    :math:`f_{mean} = \sqrt{\overline{f_i^2}} / N`.

    A pixel's floor :math:`f_i` is the step one sample makes in its mean (the rare outcome that its batches may
    not have shown); the same sample moves the image's mean by :math:`f_i / N`, the image's batch means alike.
    Without it the image mean had no floor at all: in a very thin medium (absorb.xml at scale 1e-5, --quick
    --res 16: 0.09 collisions expected among volpath's 6 x 64 x 256 samples) volpath's batches showed none,
    their image means no spread, and raycast's tiny deterministic difference (an image mean 7.3e-7 below the
    sky's 0.8) failed the image mean at p 2.8e-9 with max|t| 0.004 (1e-7: p 6.6e-11), although no test
    could see a difference below one sample's step. With it, one step is :math:`f_{mean} = 1.0\times10^{-5}`
    there: p 0.96 (1e-7: 0.99), while raycast's image made 1 % or 0.2 % bright in the medium's pixels still
    fails (p 7e-9, 9e-7). On a normal scene it changes nothing measurable: the image mean's variance is about
    :math:`\sum_i se_i^2 / N^2 \ge \sum_i f_i^2 / N^2`, N times :math:`f_{mean}^2` (absorb.xml at its scale 6,
    16x16, 10 groups: the median p of the image mean 0.758 before and after, a raycast without opacity correction
    at f = 4 failing 10 of 10, a 1 % bias 10 of 10; at scale 1e-3, where volpath sees some 15 collisions in all,
    the median p 0.41 -> 0.51 and that wrong raycast still fails 10 of 10). As the pixels' floor it makes the
    test conservative (:math:`|t|` at most Welch's), never liberal."""
    f = np.broadcast_to(np.asarray(floor, dtype=np.float64), use.shape)
    n = use.size
    if n == 0 or not use.any():
        return 0.0
    return float(math.sqrt(float(np.mean(f[use] ** 2))) / n)


def _sidak(p_min: float, n: int) -> float:
    """The Šidák-corrected p of the smallest of ``n`` p-values: :math:`1 - (1 - p_{min})^n`."""
    return float(-np.expm1(n * np.log1p(-p_min))) if p_min < 1 else 1.0


#: (review266) the spread of a pixel's channels, relative to the largest magnitude of the stack, within which its
#: images are grey (tested by the channels' mean alone): an xyz film's grey converted to sRGB differs in its last
#: float32 digits (about 1e-7 of the value), a coloured scene by far more
GREY_CHANNELS = 1e-5


def _grey(x: np.ndarray) -> bool:
    """Whether every channel of the (B, H, W, C) stack ``x`` is its first within :data:`GREY_CHANNELS`."""
    return bool(np.all(np.abs(x - x[..., :1]) <= GREY_CHANNELS * float(np.max(np.abs(x), initial=0.0))))


def _exact(a: np.ndarray, b: np.ndarray, diff: np.ndarray, se2: np.ndarray):
    """``(use, mismatch)``: the values tested (not exactly equal on both sides, nor of standard error 0) and
    whether an exact one differs (see :func:`agreement`)."""
    constant = (np.ptp(a, axis=0) == 0) & (np.ptp(b, axis=0) == 0)
    equal = constant & (np.abs(diff) <= 1e-6)
    exact = equal | (se2 == 0)
    return ~exact, bool(np.any(exact & ~equal))


def _image_mean_p(a: np.ndarray, b: np.ndarray, floor, use: np.ndarray) -> float:
    """The two-sided p of the image mean's t-test: the batches' means over the image (see :func:`agreement`)."""
    ma = np.asarray(a, dtype=np.float64).reshape(a.shape[0], -1).mean(axis=1)
    mb = np.asarray(b, dtype=np.float64).reshape(b.shape[0], -1).mean(axis=1)
    tm, dofm, _, se2m = welch_t(ma, mb, image_mean_floor(floor, use))
    return 1.0 if se2m == 0 else float(2.0 * _t_sf(abs(float(tm)), max(float(dofm), 1.0)))


def _channels(a: np.ndarray, b: np.ndarray, floor, alpha: float, mean: Agreement, mismatch: bool):
    """The verdict and t image of (B, H, W, C) stacks whose channels differ: the sum of squares and the region
    test of the channels' mean (``mean``, ``mismatch``: its verdict and exact mismatch), the per-pixel test and
    the image mean over each channel (the module's docstring); the t image the worst channel's."""
    C = a.shape[-1]
    n_all, p_min_all, max_t = 0, 1.0, mean.max_abs_t
    per, t_imgs = [], []
    for c in range(C):
        ac, bc = a[..., c], b[..., c]
        t, dof, diff, se2 = welch_t(ac, bc, floor)
        use, mism = _exact(ac, bc, diff, se2)
        mismatch |= mism
        n = int(use.sum())
        t_imgs.append(np.where(use, t, 0.0))
        if n == 0:
            per.append((1.0, 1.0))
            continue
        p_min = float((2.0 * _t_sf(np.abs(t[use]), np.clip(pixel_dof(ac, bc, dof)[use], 1.0, 1e6))).min())
        n_all, p_min_all = n_all + n, min(p_min_all, p_min)
        max_t = max(max_t, float(np.abs(t[use]).max()))
        per.append((_sidak(p_min, n), _image_mean_p(ac, bc, floor, use)))
    p_pixel = _sidak(p_min_all, n_all) if n_all else 1.0
    p_mean = _sidak(min(q[1] for q in per), C)
    worst = int(np.argmin([min(q) for q in per]))
    passed = (not mismatch) and min(p_pixel, mean.p_sumsq, p_mean, mean.p_region) > each_test_level(alpha)
    verdict = Agreement(passed, p_pixel, mean.p_sumsq, p_mean, max_t, mean.pixels, alpha, mean.p_region, worst,
                        tuple(per))
    return verdict, t_imgs[worst]


def agreement(
    a: np.ndarray, b: np.ndarray, alpha: float = 0.01, floor: float = 0.0, rho=None
) -> tuple[Agreement, np.ndarray]:
    """Do batch stacks ``a`` and ``b`` (B, H, W[, C]) share their expectation?

    ``rho``: the correlation of neighbouring pixels' noise along an axis (offsets 0, 1, ...), which a film's
    reconstruction filter wider than a box puts there (each sample splats into several pixels); the region
    test's tile variances and the sum of t^2's variance are inflated by it. None: independent pixels.

    Images whose channels differ somewhere are tested per channel too (the module's docstring, review266).

    Returns the verdict and the t image (H, W) (0 where both are exact): of the channels' mean, or where the
    channels were tested each, of the worst channel.
    """
    if a.shape[0] < 2 or b.shape[0] < 2:
        raise ValueError("agreement: each side needs at least 2 batches")
    colour = a.ndim == 4 and a.shape[-1] > 1 and not (_grey(a) and _grey(b))
    a_c, b_c = (a, b) if colour else (None, None)
    if a.ndim == 4:
        a, b = a.mean(axis=-1), b.mean(axis=-1)
    t, dof, diff, se2 = welch_t(a, b, floor)
    # Both sides the same in every batch (the background both render exactly): equal means carry no
    # information and are skipped, floor or not (with a floor their t would be 0, counted as a pixel of
    # the null: a larger Šidák N and a sum of t^2 short of its null mean); unequal ones are a mismatch
    # without a floor, and tested with it.
    use, mismatch_exact = _exact(a, b, diff, se2)
    n = int(use.sum())
    t_img = np.where(use, t, 0.0)
    if n == 0:
        verdict = Agreement(not mismatch_exact, 1.0, 1.0, 1.0, 0.0, 0, alpha, 1.0)
        return (verdict, t_img) if not colour else _channels(a_c, b_c, floor, alpha, verdict, mismatch_exact)
    tt, nu = t[use], np.clip(dof[use], 1.0, 1e6)
    p = 2.0 * _t_sf(np.abs(tt), np.clip(pixel_dof(a, b, dof)[use], 1.0, 1e6))
    p_pixel = _sidak(float(p.min()), n)
    # sum of t^2: E[F(1,nu)] = nu/(nu-2), Var = 2 nu^2 (nu-1) / ((nu-2)^2 (nu-4)).
    nu_c = np.maximum(nu, 4.5)
    mean = nu_c / (nu_c - 2)
    var = 2 * nu_c**2 * (nu_c - 1) / ((nu_c - 2) ** 2 * (nu_c - 4))
    # correlated pixels (a wide filter): Var(sum t^2) = 2 sum_ij rho_ij^2, each pixel's row summed
    rho = filter_correlation(rho)
    tau = max(1.0, (rho[0] ** 2 + 2.0 * sum(r * r for r in rho[1:])) ** 2)
    z = (np.sum(tt**2) - mean.sum()) / np.sqrt(var.sum() * tau)
    p_sumsq = float(_norm_sf(z))
    p_region = region_test(diff, se2, dof, use, rho)
    p_mean = _image_mean_p(a, b, floor, use)
    passed = (not mismatch_exact) and min(p_pixel, p_sumsq, p_mean, p_region) > each_test_level(alpha)
    verdict = Agreement(passed, p_pixel, p_sumsq, p_mean, float(np.abs(tt).max()), n, alpha, p_region)
    return (verdict, t_img) if not colour else _channels(a_c, b_c, floor, alpha, verdict, mismatch_exact)


#: (review291) :func:`floor_power`'s thresholds: the sum of t^2 this far below its null (its p above it) and the
#: floor this large a share of the pixels' standard errors squared (their median)
POWERLESS_SUMSQ_P = 0.99
POWERLESS_FLOOR_SHARE = 0.5


def floor_power(a: np.ndarray, b: np.ndarray, floor, verdict: Agreement) -> dict | None:
    r"""(review291) Where the per-pixel test (and the region test, whose tiles sum the same standard errors) could
    not have failed: a dict of what it could still see, else None.

    A pixel's :math:`se^2 = \hat v + f^2` holds the floor :math:`f` (one sample's step of the sample bound, loose
    where the bound is: a bright envmap patch, review282: max|t| 1.01 over 2304 pixels, p(sum t^2) = 1). Under
    the null, :math:`E[t^2] \approx \frac{\nu}{\nu-2}\,v/(v + f^2)`: where :math:`f^2` dominates, every
    :math:`t^2` is small and :math:`\sum t^2` falls far below its null mean, so its p is near 1. The per-pixel
    test fails only where :math:`|\Delta| > c\,se \ge c f`, :math:`c` the Šidák critical :math:`|t|` of the
    pixels (level ``alpha`` over N values, at the median degrees of freedom): the smallest relative bias it can
    see is about :math:`c\,se_i / |\bar x_i|` (its median over the tested pixels, ``pixel_bias``). Said where
    p(sum t^2) > :data:`POWERLESS_SUMSQ_P` and the floor's median share of :math:`se^2` is at least
    :data:`POWERLESS_FLOOR_SHARE`. The image mean's floor is :func:`image_mean_floor`, N times smaller than the
    pixels' root-mean-square floor, under its batches' spread: the image mean keeps its power, ``mean_bias`` the
    smallest relative bias it sees (:math:`c_m\,se_m/|\bar m|`, :math:`c_m` its two-sided critical t)."""
    from scipy import special

    if verdict.pixels == 0 or verdict.p_sumsq <= POWERLESS_SUMSQ_P:
        return None
    if a.ndim == 4:
        a, b = a.mean(axis=-1), b.mean(axis=-1)
    t, dof, diff, se2 = welch_t(a, b, floor)
    use, _ = _exact(a, b, diff, se2)
    f2 = np.broadcast_to(np.asarray(floor, dtype=np.float64) ** 2, se2.shape)
    share = float(np.median(f2[use] / se2[use]))
    if share < POWERLESS_FLOOR_SHARE:
        return None
    n = int(use.sum())
    nu = float(np.median(np.clip(pixel_dof(a, b, dof)[use], 1.0, 1e6)))
    q = -float(np.expm1(np.log1p(-verdict.alpha) / n))  # Šidák's level for each of the n values
    c = -float(special.stdtrit(nu, q / 2.0))
    m = np.abs(0.5 * (a.mean(axis=0) + b.mean(axis=0)))[use]
    pixel_bias = float(np.median(c * np.sqrt(se2[use]) / np.maximum(m, 1e-30)))
    ma = np.asarray(a, dtype=np.float64).reshape(a.shape[0], -1).mean(axis=1)
    mb = np.asarray(b, dtype=np.float64).reshape(b.shape[0], -1).mean(axis=1)
    _, dofm, _, se2m = welch_t(ma, mb, image_mean_floor(floor, use))
    cm = float(-special.stdtrit(max(float(dofm), 1.0), verdict.alpha / 2.0))
    mean_bias = float(cm * math.sqrt(float(se2m)) / max(abs(0.5 * (ma.mean() + mb.mean())), 1e-30))
    return {"floor_share": share, "pixel_bias": pixel_bias, "mean_bias": mean_bias, "critical_t": c}
