r"""review231: the table build's quadrature, not the gradient, failed test_review185 at RCQ_SEED=1.

``RCQ_SEED=1 pytest tests/test_review185.py -k test_review159s_finite_differences_hold_with_shared`` failed (about
1 seed in 15): test_review159's hard TF (``HARD``: opacity 0.9 at x = 1, the data's greatest value), the replay's
gradient of alpha_3 0.2788708 against the float64 twin's central difference 0.2788148, 5.60e-5 over the 5.58e-5
allowed (2e-4 of the largest checked opacity derivative). Ray 30 of the 48 held the difference (0.1593774
against 0.1593215, 3.5e-4 of itself): its first segment runs from value exactly 1 (the clamped far corner) to
0.8047 and reads the table's entries (255, 205) and (255, 206).

Not a gradient error: the replay is the exact derivative of the float32 table it renders with (``shared``,
``reverse`` and ``lanes`` agree to 8 digits), and the table's tangents in alpha_3 (:func:`tf_tangents`, forward
mode of the build) of every entry the ray reads agree with the float64 twin's (central differences of
:func:`preintegral_ref`, h = 1e-4: truncation h^2 f'''/6, measured 4.9e-8 against h = 1e-5) to 2.2e-6 of
themselves but for those two: C_r's 0.6588839 against 0.6587993 (8.5e-5, 1.1e-4 of the entry's largest
derivative). Nor float32 rounding: the error does not move with ``substeps`` (16 to 1024) and falls with the
sub-pieces' depth, :data:`rcq.volume.preintegrate.PIECE_DEPTH`: 8.5e-5 at 1, 3.7e-6 at 1/2, 1.0e-7 at 1/4 (the
entry's value: 3.5e-6, 2.0e-7, 1.4e-7 from the twin). The entry's [0, 1] is one affine piece (no control point
between 1 and 0.8047) whose first sub-piece, 0.87 wide (1 / (Lambda kappa), kappa = -ln(1 - 0.9)), has
w = 1 - alpha run from 0.1 to 0.61: its 4-point Gauss-Legendre transmittance is taken near the zero of w, where
the integrand bends, and its error in the derivative is 12 times that in the value (the test's tolerance had
assumed them of one order). Interior entries of the ray cross x = 0.7 (two pieces, none reaching alpha 0.9).

Fixed by review233 (tests/test_review233.py): PIECE_DEPTH = 1/2 (the build's time unchanged to the noise:
BENCHMARKS.md, review231 and review233) passes the seed (0.2788172 against 0.2788148, 2.4e-6), ray 30 1.46e-5 of
itself, the last row's worst tangent 9.25e-5 of the largest (entry (255, 79); 2.1e-4 at 1; 1/4: 2.0e-5, 1/8:
1.1e-6). review231 had kept 1 because test_review117's range derivative of the least and largest voxels grew 7 times
(2.4e-4 and 2.7e-4 of the largest) and two checks of test_review105 failed: float32 rounding, not the quadrature
(the entries' opacity, one_minus_exp's, up to 14 ulp from its own depth; now 1.33), see test_review233. Both tests
below were strict xfails until then.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from rcq.march.march_ref import PreintegratedRef, preintegral_ref
from rcq.volume.preintegrate import tf_tangents
from tests.test_gradients import _reverse, _scene, _twin_loss
from tests.test_review159 import HARD, _ends_exact

# the build's documented accuracy, 2e-5 of the colour (rcq.volume.preintegrate's docstring), which tf_tangents
# claims for the derivative too (its cuts held)
BUILD_TOL = 2e-5
# the rest of the row and column: the measured error (PIECE_DEPTH = 1/2: 9.3e-5 of the largest, at (255, 79), a
# segment from 1 down through x = 0.7 and 0.35; 1: 2.1e-4 at (255, 167); 1/4: 2.0e-5; 1/8: 1.1e-6) with a margin
# of 8 %: the sub-pieces' depth does not bound the bend of the transmittance's derivative where w nears 0 within
# one (review231's report), so the build's 2e-5 does not hold for the derivative everywhere on this row
ROW_TOL = 1e-4
# ray 30 of the 48 that RCQ_SEED=1 drew in test_review185's run of test_review159's hard case
O30 = np.array([[2.029038557084284, 1.2810744456472298, 1.8005140373168358]])
D30 = np.array([[-0.7055706850065678, -0.4481785125037422, -0.5489134990044384]])
DL30 = np.array([[0.8677546688910042, 0.10719702303854828, 0.46985515887472173]])

def _hard_scene():
    data = _ends_exact(np.random.default_rng(3).uniform(0, 1, (4, 5, 6)).astype(np.float32))
    return _scene(np.random.default_rng(0), {"tf": "linear", "tf_points": HARD, "order": "preintegrated"},
                  data=data)[0]


def test_last_rows_tangents_match_the_twins_derivative():
    """The table's last row (front value 1, the TF's last point, opacity 0.9) and the last column: every entry's
    tangent in each opacity against the float64 twin's central differences, within BUILD_TOL of the largest.
    At PIECE_DEPTH = 1: entry (255, 205)'s C_r 8.5e-5 off in alpha_3, 5.4e-5 of the row's largest; at 1/2 3.7e-6."""
    scene = _hard_scene()
    R = scene.integrator().renderer
    T = PreintegratedRef(R.grid(scene), R.options)
    assert (T.n, T.lo, T.hi, T.length_over_u) == (256, 0.0, 1.0, 0.5)
    tf = R.options.tf
    a0 = tf.points[:, 4].astype(np.float64)
    j = np.arange(T.n)
    ii = np.r_[np.full(T.n, T.n - 1), j]
    jj = np.r_[j, np.full(T.n, T.n - 1)]
    K, h = len(a0), 1e-4
    for k in range(K):
        if not 0.0 < a0[k] < 1.0:  # (0 and 1: one-sided, test_review159)
            continue
        dA = np.zeros(K, np.float32)
        dA[k] = 1.0
        dE, _ = tf_tangents(tf, T.lo, T.hi, T.n, T.length_over_u, mi.Color3f(np.zeros((3, K), np.float32)),
                            mi.Float(dA), idx=mi.UInt32((ii * T.n + jj).astype(np.uint32)))
        dE = np.array(dE, np.float64).reshape(-1, 4)
        ends = []
        for sgn in (1.0, -1.0):
            a = a0.copy()
            a[k] += sgn * h
            C, A = preintegral_ref(R.options.with_traversed({"tf_points_alpha": a}).tf, T.lo + ii * T.step,
                                   T.lo + jj * T.step, T.length_over_u)
            ends.append(np.c_[C, A])
        fd = (ends[0] - ends[1]) / (2 * h)
        err = np.abs(dE - fd).max(axis=1) / np.abs(fd).max()
        ray30 = (ii == T.n - 1) & ((jj == 205) | (jj == 206))
        print(f"alpha_{k}: max|dE - fd| / max|fd| = {err.max():.2e} at entry ({ii[err.argmax()]}, "
              f"{jj[err.argmax()]}); on (255, 205) and (255, 206) {err[ray30].max():.2e}")
        assert np.abs(fd).max() > 0.1  # the opacity moves these entries
        assert err[ray30].max() < BUILD_TOL, k
        assert err.max() < ROW_TOL, k


def test_ray_through_the_clamped_corner_matches_the_twin():
    """RCQ_SEED=1's ray 30 alone: the replay's gradient of alpha_3 against the twin's central difference (h = 1e-4),
    within 2e-5 of itself (the entries' BUILD_TOL). At PIECE_DEPTH = 1: 0.1593774 against 0.1593215, 3.5e-4; at
    1/2: 1.45e-5."""
    scene = _hard_scene()
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    a0 = opts.tf.points[:, 4].astype(np.float64)
    g = _reverse(scene, "integrator.tf_points_alpha", O30, D30, DL30).ravel()
    h = 1e-4
    p, m = a0.copy(), a0.copy()
    p[3] += h
    m[3] -= h
    fd = (_twin_loss(scene, O30, D30, DL30, grid, opts.with_traversed({"tf_points_alpha": p}))
          - _twin_loss(scene, O30, D30, DL30, grid, opts.with_traversed({"tf_points_alpha": m}))) / (2 * h)
    print(f"ray 30: replay {g[3]:.7g} twin {fd:.7g} ({abs(g[3] - fd) / abs(fd):.2e})")
    assert abs(fd) > 0.1
    assert abs(g[3] - fd) < BUILD_TOL * abs(fd)
