r"""review171: the pre-integration table's adjoint to a linear TF's points by one lane per entry used.

A user differentiates a TF's colours and opacities with ``order="preintegrated"`` (``mi.render(scene, params)``
then ``dr.backward``; ``rcq fit``). Before, :func:`rcq.volume.preintegrate.tf_adjoint` (review159) ran one lane
per (entry used, control point its segment reaches), each lane the entry's whole float32 build: on the MNI scan
a gradient cost 9.4 forward renders with its 7-point TF and 220 to 284 with a 64-point TF (BENCHMARKS.md,
review159). Now (``TF_ADJOINT = "pieces"``, the default) one lane per entry walks its pieces twice (counting,
then recording each piece's ends, the transmittance before it and the colour after it) and one flat pass over the
recorded pieces carries the entry's adjoint to each piece's opacities (forward-mode AD of that piece alone) and
colours (closed form), then to the points through their interpolation weights: the 64-point TF's table adjoint
measured 3.8 to 3.9 times faster, the 7-point one about as fast (0.75 to 1.3 times; BENCHMARKS.md, review171).
review159's lanes stay as the reference (``method="lanes"``), and review159's float64-twin tests
(``tests/test_review159.py``) run through the new one.

The bound: both are the derivative of the same float32 build, summed in other orders (the lanes: a float32
forward tangent through each entry's pieces, then float64 over the lanes; the pieces: each piece's float32
derivative, summed in float64). Each entry's tangent carries float32 rounding of a few ulps per piece (the build's
own accuracy of its derivative: 1e-5 of the largest against tf_tangents, test_review159), so 1e-5 of the
gradient's largest component (at least 1) bounds the difference; measured 3e-7 to 2.6e-6.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

TOL = 1e-5


def _tf(rng, K, hard=False):
    from rcq.optics.transfer import LinearTF

    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0]
    a = rng.uniform(0.0, 0.8, K)
    c = rng.uniform(0.0, 1.0, (K, 3))
    if hard:  # an opacity of 1 and one of 0 inside, a colour of exactly 0 and of 1 at neighbouring points
        a[1], a[2] = 1.0, 0.0
        c[2, 0], c[3, 0], c[1, 1] = 1.0, 1.0, 0.0
    return LinearTF(np.c_[x, c, a])


# slow tier (session 34): [9-24-1.7-False] and [5-32-0.5-True]; the default run keeps the pieces' adjoint against
# review159's lanes on a random TF with and without the hard points (an opacity of 1 and of 0 inside, colours of 0
# and 1 side by side) in [6-16-3.0-True] and [7-40-6.0-False]
@pytest.mark.parametrize("K,n,length,hard", [pytest.param(9, 24, 1.7, False, marks=pytest.mark.slow),
                                             pytest.param(5, 32, 0.5, True, marks=pytest.mark.slow),
                                             (7, 40, 6.0, False), (6, 16, 3.0, True)])
def test_pieces_adjoint_equals_review159s_lanes(rng, K, n, length, hard):
    """tf_adjoint(method="pieces") against method="lanes" (review159's, the reference), every entry's adjoint
    random but a third of them 0 (entries no ray took), the depth's adjoint too: equal within 1e-5 of the largest
    component (module docstring), every point's colour and opacity."""
    from rcq.volume.preintegrate import tf_adjoint

    tf = _tf(rng, K, hard)
    keep = rng.uniform(size=n * n) < 0.67
    g = (rng.normal(size=(n * n, 4)) * keep[:, None]).astype(np.float32).ravel()
    gt = (rng.normal(size=n * n) * keep).astype(np.float32)
    ref_c, ref_a = tf_adjoint(tf, 0.0, 1.0, n, length, mi.Float(g), mi.Float(gt), method="lanes")
    gc, ga = tf_adjoint(tf, 0.0, 1.0, n, length, mi.Float(g), mi.Float(gt), method="pieces")
    scale = max(1.0, np.abs(ref_c).max(), np.abs(ref_a).max())
    assert np.abs(ref_a).max() > 0.1 and np.abs(ref_c).max() > 0.1  # (not a vacuous comparison)
    assert np.abs(gc - ref_c).max() <= TOL * scale
    assert np.abs(ga - ref_a).max() <= TOL * scale


def test_pieces_adjoint_runs_one_lane_per_entry_used(rng, monkeypatch):
    """The lanes the new adjoint walks: the entries whose adjoint is not 0, once each per walk (two walks: count,
    record), not review159's (entry, point) pairs (there 2 to 9 per entry). 100 entries of a 24^2 table, a
    7-point TF."""
    from rcq.volume import preintegrate

    widths = []
    orig = preintegrate._walk_pieces

    def spy(*a, **k):
        widths.append(dr.width(a[6]))
        return orig(*a, **k)

    monkeypatch.setattr(preintegrate, "_walk_pieces", spy)
    n = 24
    g = np.zeros((n * n, 4), np.float32)
    used = rng.choice(n * n, 100, replace=False)
    g[used] = rng.normal(size=(100, 4))
    preintegrate.tf_adjoint(_tf(rng, 7), 0.0, 1.0, n, 1.0, mi.Float(g.ravel()), None, method="pieces")
    assert widths == [100, 100]


def test_no_entry_used_gives_zero_and_a_bad_method_is_refused():
    """An adjoint of 0 everywhere: zeros (no walk). method="fast": ValueError naming the parameter and the two
    allowed."""
    from rcq.volume.preintegrate import tf_adjoint

    tf = _tf(np.random.default_rng(0), 4)
    gc, ga = tf_adjoint(tf, 0.0, 1.0, 8, 1.0, dr.zeros(mi.Float, 8 * 8 * 4), None)
    assert gc.shape == (4, 3) and ga.shape == (4,) and not gc.any() and not ga.any()
    g = dr.full(mi.Float, 1.0, 8 * 8 * 4)
    with pytest.raises(ValueError, match="method must be 'lanes', 'pieces' or 'reverse'"):  # (review175's third)
        tf_adjoint(tf, 0.0, 1.0, 8, 1.0, g, None, method="fast")


# slow tier (session 35): [x0]; the default run keeps pieces whose quarter points read two intervals, at two close
# pairs of points, in [x1]
@pytest.mark.parametrize("x", [pytest.param([0.0, 0.3, 0.3 + 3e-8, 0.6, 1.0], marks=pytest.mark.slow),
                               [0.0, 1 / 3, 1 / 3 + 6e-8, 2 / 3, 2 / 3 + 6e-8, 1.0]])
def test_pieces_whose_quarter_points_read_two_intervals(rng, x):
    """Control points 3e-8 to 6e-8 apart (a float32 ulp or two at 0.3 to 0.67): pieces cut at one break whose
    quarter points round into the neighbouring interval read up to 4 points, which the pieces' third and fourth
    passes take (on those pieces alone: 131 to 1273 of them per pass on these TFs, 64^2 entries, measured).
    Against review159's lanes within 1e-5 of the largest component (measured 1e-8 to 1.3e-7). Those pieces are
    ulp-wide and their share is small: with the third and fourth passes left out the difference was up to 3.2e-7,
    under the bound too, so this checks that the compressed passes run and add nothing wrong, not that they are
    needed."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume.preintegrate import tf_adjoint

    K, n = len(x), 64
    tf = LinearTF(np.c_[np.array(x), rng.uniform(0.0, 1.0, (K, 3)), rng.uniform(0.0, 0.9, K)])
    g = rng.normal(size=n * n * 4).astype(np.float32)
    gt = rng.normal(size=n * n).astype(np.float32)
    ref_c, ref_a = tf_adjoint(tf, 0.0, 1.0, n, 2.0, mi.Float(g), mi.Float(gt), method="lanes")
    gc, ga = tf_adjoint(tf, 0.0, 1.0, n, 2.0, mi.Float(g), mi.Float(gt), method="pieces")
    scale = max(1.0, np.abs(ref_c).max(), np.abs(ref_a).max())
    assert np.abs(gc - ref_c).max() <= TOL * scale
    assert np.abs(ga - ref_a).max() <= TOL * scale
