"""Opacity correction and the accurate log1p/expm1 replacements."""

from decimal import Decimal, getcontext, localcontext

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics import opacity as op

getcontext().prec = 40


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


# --------------------------------------------------------------------------
# float64 versions (fixed-point codes). References: Python's decimal at 40
# digits, exact to far below float64's 2^-53.

EPS = 2.0**-53


def _ulps(got, exact: Decimal) -> float:
    return float(abs(Decimal(float(got)) - exact) / Decimal(float(np.spacing(abs(float(exact))))))


def test_float64_log_and_exp_accuracy_assumed_by_the_derivation(rng):
    # segment_opacity_f64's bound assumes Dr.Jit's float64 log within 1 ulp
    # and exp within 2 ulp (measured here: 0.84 and 1.42).
    F64 = dr.float64_array_t(mi.Float)
    w = np.r_[rng.uniform(0.5, 1, 1500), 1 - 2.0 ** -rng.uniform(1, 52, 1500), rng.uniform(1e-300, 0.5, 500)]
    got = np.array(dr.log(F64(w)))
    assert max(_ulps(g, Decimal(x).ln()) for g, x in zip(got, w, strict=True)) <= 1.0
    t = np.r_[rng.uniform(0, 1, 1500), 2.0 ** -rng.uniform(1, 60, 1000), rng.uniform(1, 700, 1000)]
    got = np.array(dr.exp(F64(-t)))
    assert max(_ulps(g, (-Decimal(x)).exp()) for g, x in zip(got, t, strict=True)) <= 2.0


def _segment_opacity_exact(alpha: float, r: float) -> Decimal:
    """1 - (1 - alpha)^r to 40 digits: 120 digits inside, since 1 - alpha keeps alpha >= 1e-45."""
    a = Decimal(alpha)
    if a == 1:
        return Decimal(1)
    with localcontext() as ctx:
        ctx.prec = 120
        x = 1 - ((1 - a).ln() * Decimal(r)).exp()
    return +x  # rounded to the 40 digits of the module's context


def test_segment_opacity_f64_within_its_bound(rng):
    # Down to the smallest normal float32 (1.2e-38): the backend flushes subnormals to 0.
    alphas = np.r_[_rand_alpha(rng, 300), (10.0 ** rng.uniform(-37.9, -12, 100)).astype(np.float32),
                   np.float32([0.75, 7 / 16, 3 / 256, 1 - 2**-24])].astype(np.float64)
    for r in (1 / 64, 1 / 3, 0.5, 2 / 3, 0.999, 2.0, 64.0, float(rng.uniform(0.01, 4))):
        got = np.array(op.segment_opacity_f64(mi.Float(alphas.astype(np.float32)), r))
        for g, a in zip(got, alphas, strict=True):
            exact = _segment_opacity_exact(a, r)
            if exact == 0:
                assert g == 0
                continue
            # Derived bound: 12.5 eps; stated as 2^-48 = 32 eps.
            assert abs(Decimal(float(g)) - exact) <= Decimal(op.SEGMENT_OPACITY_F64_ERROR) * exact, (a, r, g)


def test_segment_opacity_f64_special_cases():
    a = np.float32([0.0, 3 / 256, 0.5, 1 - 2**-24, 1.0, 1e-30])
    # r = 1: alpha itself, bit for bit (f = 1, whole segments).
    assert np.array_equal(np.array(op.segment_opacity_f64(mi.Float(a), 1.0)), a.astype(np.float64))
    # alpha = 1 is opaque over any positive length; nothing is opaque over no length.
    assert np.array(op.segment_opacity_f64(mi.Float(1.0), 1e-3))[0] == 1.0
    assert np.array(op.segment_opacity_f64(mi.Float(1.0), 0.0))[0] == 0.0
    # Tiny alpha: 1 - (1 - a)^r = r a (1 + O(a)); relative error of order eps, not a float32 one.
    got = np.array(op.segment_opacity_f64(mi.Float(1e-30), 0.25))[0]
    assert abs(got / (0.25 * float(np.float32(1e-30))) - 1) < 4 * EPS


def test_codes_of_corrected_opacities_move_only_at_a_boundary(rng):
    # Q_N of the float64 corrected opacity against Q_N of the exact one: they
    # may differ only where a boundary (k/2^N truncate, (k + 1/2)/2^N nearest)
    # lies within 2^-48 alpha' of alpha', and then by one code.
    from rcq.optics.composite import fixed as fx

    alphas = np.r_[rng.uniform(0, 1, 400), np.float32([0.75, 7 / 16, 1 - 2**-12])].astype(np.float32)
    moved = 0
    for r in (0.5, 0.25, 1 / 3):
        got_alpha = op.segment_opacity_f64(mi.Float(alphas), r)
        exacts = [_segment_opacity_exact(a, r) for a in alphas.astype(np.float64)]  # (once an r: session 35)
        for bits in (8, 16, 24, 32):
            for rounding in ("nearest", "truncate"):
                got = np.array(fx.quantize(got_alpha, bits, rounding), dtype=np.int64)
                for g, a, exact in zip(got, alphas.astype(np.float64), exacts, strict=True):
                    y = exact * 2**bits + (Decimal("0.5") if rounding == "nearest" else 0)
                    want = int(y.to_integral_value(rounding="ROUND_FLOOR"))
                    if g != want:
                        gap = abs(y - want) if g < want else abs(y - g)  # distance to the boundary crossed
                        assert abs(g - want) == 1 and gap <= Decimal(2.0**-48) * exact * 2**bits, (a, r, bits)
                        moved += 1
    # alpha = 3/4 at r = 1/2 is 1/2 exactly; 7/16 gives 1/4: grid values that the
    # float64 result may miss by an ulp. Everything else is far from boundaries.
    assert moved <= 2 * 3 * 4 * 2
