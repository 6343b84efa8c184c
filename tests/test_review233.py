r"""review233: the pre-integration table's sub-pieces of depth 1/2, and its opacity within an ulp of its depth.

A user ran CI's default suite with random seeds: about 1 seed in 15 of test_review185's hard-TF check failed
(RCQ_SEED=1: 1.003 of its tolerance), the table's 4-point Gauss-Legendre sub-pieces of optical depth 1 erring in
the opacity tangents where 1 - alpha nears 0 (review231). ``PIECE_DEPTH = 1/2`` removed that (entry (255, 205) of
the hard TF: 5.4e-5 -> 2.3e-6 of the row's largest tangent; tests/test_review231.py, now plain tests), but made
test_review117's range derivative of the least and largest voxels 7 times further from the float64 twin
(2.4e-4 and 2.7e-4 of the largest, TOL 2e-4).

Not the quadrature: the table's entries and their range derivatives both came nearer the twin at 1/2 (alpha
2.8e-7 -> 2.0e-7, d/dlo's worst 4.7e-5 -> 1.4e-6 of the largest). The range's share of a voxel's gradient is
:math:`\sum_k W_k\,\partial E_k/\partial lo` plus the lookup's slope times :math:`\partial p/\partial lo \approx
-(n-1)/(hi-lo)`: terms of the entries' derivatives' size that cancel to about 1/n of them, so the slope's share of the
entries' float32 rounding, which the range derivatives (AD of the smooth build) do not carry, is amplified about
290 times. The float64 twin's own entries rounded to float32 (half an ulp) left the least voxel 3e-5 of the largest
off; the build's entries, rounding noise 1.9 ulp rms in alpha (high-passed), +5.4e-5 at PIECE_DEPTH 1 and -1.44e-4
at 1/2, alpha's noise alone -1.54e-4 of it (splitting the table's difference from the twin by channel and by 32 x 32
blocks: a sum of 60 blocks' +-2e-5). Its source: ``one_minus_exp`` forms 1 - e^-tau directly from tau = 1/16
on, 16 ulp off there and several up to ln 2 (the table's alpha was up to 14 ulp from its own float32 depth). The
entries' opacity is now :func:`rcq.volume.preintegrate._opacity_of_depth` (a series below ln 2; 1.46 ulp at most
over [0, 3]): alpha's noise 1.12 ulp rms, the least voxel 2.8e-7 of the largest off, the largest 6.2e-5.

test_review105's two float32 central differences that failed at 1/2 are at their rounding floor: with the table
fixed, moving h from 1e-4 to 1.0001e-4 moved the first one's error from 3.1e-2 to 2.3e-2 (PIECE_DEPTH 1: 8.5e-3 to
1.1e-2); over 16 steps within 25 % of 1e-4 its error has an sd of 1.1e-2 (1) and 1.3e-2 (now), its mean 3.2e-3 and
2.6e-3; the gradient (1.8473e-1) moved by 1e-4 of itself and agrees with the float64 twin within 5e-4 either way.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.volume.preintegrate as P
from rcq.march.march_ref import preintegral_ref
from rcq.optics.opacity import one_minus_exp
from rcq.optics.transfer import LinearTF

#: test_review117's linear TF (no control point inside the data) and data range, a step of 0.5 opacity units
TF2 = np.array([[0, 0.1, 0.2, 0.9, 0.0], [1, 0.95, 0.9, 0.2, 0.9]])
LO, HI, N, LENGTH = 0.05134107545018196, 0.9261142611503601, 256, 0.5


def _ulps(got, ref):
    """|got - ref| in ulps of ref rounded to float32 (ref float64)."""
    return np.abs(got - ref) / np.spacing(np.abs(ref).astype(np.float32)).astype(np.float64)


def test_opacity_of_depth_is_within_an_ulp_and_one_minus_exp_is_not():
    """1 - e^-tau against float64's ``-expm1(-tau)`` (NumPy's, no code shared) of the float32 tau, over [0, 3] and at
    the hard inputs: 0, float32's least normal (not a subnormal: the LLVM backend flushes it to 0, as every
    kernel does), ``one_minus_exp``'s switch 1/16 and its float32
    neighbours, the float32 neighbours of ln 2 (the series' end), 16.6 (where the float32 alpha reaches 1), the
    build's cap 1e30 and inf. Measured 1.46 ulp at most; one_minus_exp 15.7 (at 1/16: 1 - e^-tau there holds
    e^-tau's rounding of 3e-8 against an alpha of 0.06). Its derivative by forward mode: e^-tau within 2e-7
    relatively (the series' derivative is the exponential's series, truncated below 1.4e-8 of it)."""
    f32 = np.float32
    hard = [0.0, np.finfo(f32).tiny, 1.0 / 16.0, np.nextafter(f32(1 / 16), f32(0)),
            np.nextafter(f32(1 / 16), f32(1)), f32(np.log(2.0)), np.nextafter(f32(np.log(2.0)), f32(0)),
            np.nextafter(f32(np.log(2.0)), f32(1)), 1.0, 16.6, 1e30, np.inf]
    t = np.r_[np.linspace(0.0, 3.0, 300001), hard].astype(f32)
    ref = -np.expm1(-t.astype(np.float64))
    got = np.array(P._opacity_of_depth(mi.Float(t)), np.float64)
    old = np.array(one_minus_exp(mi.Float(t)), np.float64)
    assert got[0] == 0.0 and np.all(got[-2:] == 1.0)  # (tau = 0; the cap 1e30 and inf)
    pos = (t > 0) & np.isfinite(t)
    err, err_old = _ulps(got[pos], ref[pos]), _ulps(old[pos], ref[pos])
    print(f"max ulp: _opacity_of_depth {err.max():.2f}, one_minus_exp {err_old.max():.2f}")
    assert err.max() <= 2.0
    assert err_old.max() > 8.0  # what it replaces in the table (not the march's: its own switch is kept there)
    with dr.resume_grad():
        x = mi.Float(t[pos & (t < 20)])
        dr.enable_grad(x)
        dr.set_grad(x, 1.0)
        y = P._opacity_of_depth(x)
        dr.forward_to(y)
        slope = np.array(dr.grad(y), np.float64)
    want = np.exp(-t[pos & (t < 20)].astype(np.float64))
    assert np.max(np.abs(slope - want) / want) < 2e-7


def _highpass_rms(e):
    """The rms of e (n x n) less its 5 x 5 box mean, inside the border: the entries' rounding noise, without their
    smooth quadrature error (whose derivative the range derivatives carry)."""
    from numpy.lib.stride_tricks import sliding_window_view

    box = sliding_window_view(e, (5, 5)).mean(axis=(2, 3))
    return float(np.sqrt(np.mean((e[2:-2, 2:-2] - box) ** 2)))


# slow tier (session 35): [one_minus_exp] (the code before failing both bounds); the default run keeps the table's
# opacity within its bounds in [now]
@pytest.mark.parametrize("exact", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["now", "one_minus_exp"])
def test_the_tables_opacity_is_its_depths_to_an_ulp(exact, monkeypatch):
    """test_review117's table (its TF, data range and step; n = 256): each entry's alpha against ``-expm1(-tau)``
    in float64 of the entry's own float32 depth (max 1.33 ulp; before, one_minus_exp's, 14.3), and its rounding noise
    against the float64 twin (:func:`preintegral_ref`), high-passed: 1.12 ulp rms (before 1.89; the twin's own
    values rounded to float32: 0.28). With ``EXACT_OPACITY = False`` (the code before) both fail: that case asserts
    the failure."""
    monkeypatch.setattr(P, "EXACT_OPACITY", exact)
    tf = LinearTF(TF2)
    table, tau = P.build_tables(tf, LO, HI, N, LENGTH)
    alpha = np.array(table, np.float64)[..., 3]
    t32 = np.array(tau, np.float32).astype(np.float64).reshape(N, N)
    own = _ulps(alpha, -np.expm1(-t32)).max()
    _, s_f, s_b = P._entries(LO, HI, N)
    _, A = preintegral_ref(tf, np.array(s_f, np.float64), np.array(s_b, np.float64), LENGTH)
    A = A.reshape(N, N)
    noise = _highpass_rms((alpha - A) / np.spacing(A.astype(np.float32)).astype(np.float64))
    print(f"exact {exact}: alpha from its own depth {own:.2f} ulp at most; noise against the twin {noise:.2f} rms")
    if exact:
        assert own <= 2.0 and noise <= 1.3
    else:
        assert own > 8.0 and noise > 1.6


# slow tier (session 35): [1.0]; the default run keeps the range share against the twin at the default PIECE_DEPTH in
# [0.5] (where one_minus_exp's opacity failed; at 1 it passed before too)
@pytest.mark.parametrize("depth", [pytest.param(1.0, marks=pytest.mark.slow), 0.5])
def test_the_range_share_of_the_least_and_largest_voxel_holds_at_either_piece_depth(depth, monkeypatch):
    """test_review117's least and largest voxels (its scene, 48 rays and weights, a 256-entry table) against the
    float64 twin's central differences, within its TOL of the largest entry, at PIECE_DEPTH 1 and 1/2: their
    gradient's range share no longer rides on the entries' rounding. Measured (of the largest) 2.8e-7 and 6.2e-5 at
    1/2, 7.9e-5 and 5.8e-5 at 1; with one_minus_exp's opacity (``EXACT_OPACITY = False``) 2.42e-4 and 2.66e-4 at 1/2
    (the failure review231 saw), 3.4e-5 and 1.7e-5 at 1."""
    from tests.test_review117 import DATA, LINEAR, TOL, _rays, _reverse, _scene, _twin_directional

    monkeypatch.setattr(P, "PIECE_DEPTH", depth)
    rng = np.random.default_rng(11)
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (48, 3))
    scene = _scene(DATA, 256, LINEAR)
    g = _reverse(scene, o, d, dL)
    voxels = [np.unravel_index(np.argmin(DATA), DATA.shape), np.unravel_index(np.argmax(DATA), DATA.shape)]
    fd = []
    for v in voxels:
        u = np.zeros(DATA.shape)
        u[v] = 1.0
        fd.append(_twin_directional(scene, DATA, o, d, dL, u))
    got, fd = np.array([g[v] for v in voxels]), np.array(fd)
    scale = np.abs(g).max()
    print(f"PIECE_DEPTH {depth}: gradient {got} twin {fd} error / largest {np.abs(got - fd) / scale}")
    assert scale > 0.5  # (0.715: the largest entry of test_review117's gradient)
    assert np.all(np.abs(got - fd) <= TOL * scale)
