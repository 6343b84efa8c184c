"""Opacity correction and the accurate log1p/expm1 replacements."""

import mitsuba as mi
import numpy as np

from rcq.optics import opacity as op


def _rand_alpha(rng, n):
    """Opacities spread over 1e-12 .. 1 - 1e-7, log-uniform in a and in 1 - a."""
    small = 10.0 ** rng.uniform(-12, -0.3, n)
    near_one = 1.0 - 10.0 ** rng.uniform(-7, -0.3, n)
    a = np.concatenate([small, near_one, [0.0, 1e-9, 1.0 - 1e-7, 0.0625, 0.5]])
    return a.astype(np.float32)


def test_neg_log1m_matches_float64_twin(rng):
    a = _rand_alpha(rng, 4000)
    got = np.array(op.neg_log1m(mi.Float(a)), dtype=np.float64)
    ref = op.neg_log1m_ref(a.astype(np.float64))  # same float32 inputs, in float64
    nz = ref > 0
    rel = np.abs(got[nz] - ref[nz]) / ref[nz]
    # Bound from the docstring: 5e-7 at the switch-over (1 - a rounding),
    # plus a few float32 ulps (6e-8 each) of log and the polynomial.
    assert rel.max() < 8e-7, rel.max()
    assert np.all(got[~nz] == 0)


def test_one_minus_exp_matches_float64_twin(rng):
    tau = np.concatenate([10.0 ** rng.uniform(-14, 2, 4000), [0.0, 0.0625, 1e-9, 40.0]]).astype(np.float32)
    got = np.array(op.one_minus_exp(mi.Float(tau)), dtype=np.float64)
    ref = op.one_minus_exp_ref(tau.astype(np.float64))
    nz = ref > 0
    rel = np.abs(got[nz] - ref[nz]) / ref[nz]
    # exp(-tau) <= 0.94 above the switch-over: 6e-8 absolute -> 1e-6 relative.
    assert rel.max() < 1.2e-6, rel.max()


def test_correct_opacity_against_twin_at_extremes(rng):
    f = np.array([0.5, 1.0, 2.0, 3.7, 32.0, 64.0], dtype=np.float32)
    a = _rand_alpha(rng, 500)
    A, F = np.meshgrid(a, f)
    got = np.array(op.correct_opacity(mi.Float(A.ravel()), mi.Float(F.ravel())), dtype=np.float64)
    ref = op.correct_opacity_ref(A.ravel().astype(np.float64), F.ravel().astype(np.float64))
    # Relative error of alpha' where it is small, of 1 - alpha' where it is
    # near 1 (there float32 alpha' itself is 1 within an ulp: compare optical depths).
    small = ref < 0.5
    rel = np.abs(got[small] - ref[small]) / np.maximum(ref[small], 1e-300)
    assert rel.max() < 2e-6, rel.max()
    tau_got = np.array(op.neg_log1m(mi.Float(A.ravel())) / mi.Float(F.ravel()), dtype=np.float64)
    tau_ref = op.neg_log1m_ref(A.ravel().astype(np.float64)) / F.ravel()
    big = ref >= 0.5
    assert np.max(np.abs(tau_got[big] - tau_ref[big]) / tau_ref[big]) < 1e-6


def test_named_extremes():
    # alpha = 1e-9 at f = 64: alpha' = 1 - (1 - 1e-9)^(1/64) = 1.5625e-11 (first order).
    a = op.correct_opacity(mi.Float(1e-9), 64.0)
    assert abs(a[0] - 1.5625e-11) / 1.5625e-11 < 1e-6
    # The naive formula fails here: float32(1 - 1e-9) == 1, so it gives 0.
    assert float(1.0 - (1.0 - np.float32(1e-9)) ** np.float32(1 / 64)) == 0.0
    # alpha = 1 - 1e-7 at f = 0.5: 1 - alpha' = (1e-7)^2 = 1e-14, carried as
    # an optical depth of -2 ln(1e-7) = 32.236 (float32(1 - 1e-7) is 1 - 1.192e-7).
    a32 = np.float32(1 - 1e-7)
    tau = op.neg_log1m(mi.Float(a32)) / 0.5
    expected = -2.0 * np.log(1.0 - np.float64(a32))
    assert abs(tau[0] - expected) / expected < 1e-6


def test_f_steps_compose_to_one_voxel(rng):
    """f steps of alpha' let through exactly what one step of alpha does.

    (1 - alpha')^f = ((1 - alpha)^(1/f))^f = 1 - alpha; checked in optical
    depth: f * tau(alpha') = tau(alpha).
    """
    a = _rand_alpha(rng, 2000)
    for f in (0.5, 2.0, 5.0, 64.0):
        ap = op.correct_opacity(mi.Float(a), f)
        tau_one = np.array(op.neg_log1m(mi.Float(a)), dtype=np.float64)
        tau_f = f * np.array(op.neg_log1m(ap), dtype=np.float64)
        # Where alpha' is near 1, float32 alpha' itself is coarse (1 - alpha'
        # has an absolute error of 6e-8): the march never forms it there and
        # carries optical depths instead. So compare where alpha' <= 1/2.
        ok = (tau_one > 1e-30) & (tau_one / f < np.log(2.0))
        rel = np.abs(tau_f[ok] - tau_one[ok]) / tau_one[ok]
        assert rel.max() < 5e-6, (f, rel.max())
