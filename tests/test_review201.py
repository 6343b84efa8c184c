r"""review201: forward mode of the TF's opacities through mi.render against reverse mode, a tolerance derived
from float32 rounding of the table's tangents.

``test_review159::test_forward_mode_through_mi_render_agrees_with_reverse_mode[hard]`` (the TF with an opacity-1
control point at x = 0.35) held <w, J v> (forward, the entries' tangents from :func:`tf_tangents`) and <J^T w, v>
(reverse, :func:`tf_adjoint`) to 1e-5 of sum |g v|; RCQ_SEED=2467277160 drew 0.99239065 against 0.99237019, 2.05e-5
off for a tolerance of 1.43e-5 (review190). Both sides are float32 builds of the same tangents: near the opacity-1
point the entries' depth tangents by an opacity reach 652 (table rows 91 to 93 of 256) and their rounding cancels
down to O(1) entry tangents. Measured (review201, 20 draws of (w, v) each of seeds 1 and 2): forward against
reverse up to 8.2e-6 of sum |g v| with the build along the whole direction; with the opacities' tangents built
one point at a time and summed in float64 (review201's attempt, not kept) up to 1.08e-5, and that forward agreed
with tf_adjoint's ``"lanes"`` reverse (the same per-point lanes) to 1e-7 while the three reverse methods
(``auto``, ``lanes``, ``pieces``) differed among themselves by up to 1.07e-5 of sum |g v|: the spread is each
side's float32 rounding inside a point's own build, not the sum over points, and float64 sums outside the build
cannot remove it. So the check's tolerance is that rounding's scale (:func:`tangent_rounding_bound`).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.volume.preintegrate as P
from tests.test_gradients import _scene
from tests.test_review159 import HARD

U32 = 2.0 ** -24  # float32's unit roundoff


def capture_adjoints(monkeypatch):
    """A list that collects :func:`tf_adjoint`'s arguments (one call per table; error_target's levels: several)
    while the replay carries the entries' adjoint to the points."""
    calls = []
    orig = P.tf_adjoint

    def spy(tf, lo, hi, n, length, g, g_tau=None, substeps=64, color=None, alpha=None, **kw):
        calls.append((tf, lo, hi, n, length, np.array(g, np.float64).reshape(-1, 4),
                      None if g_tau is None else np.array(g_tau, np.float64), substeps, color, alpha))
        return orig(tf, lo, hi, n, length, g, g_tau, substeps, color=color, alpha=alpha, **kw)

    monkeypatch.setattr(P, "tf_adjoint", spy)
    return calls


def per_point_tangents(call):
    """``[(dE (n n, 4), d_tau (n n,)) per point]`` (float64 NumPy): :func:`tf_tangents` along each point's opacity
    alone, for the table of a captured :func:`tf_adjoint` call."""
    tf, lo, hi, n, length, _, _, substeps, color, alpha = call
    K = tf.points.shape[0]
    z = mi.Color3f(*np.zeros((3, K), np.float32))
    out = []
    for p in range(K):
        dE, dT = P.tf_tangents(tf, lo, hi, n, length, z, mi.Float(np.eye(K, dtype=np.float32)[p]), substeps,
                               color=color, alpha=alpha)
        out.append((np.array(dE, np.float64).reshape(-1, 4), np.array(dT, np.float64)))
    return out


def tangent_rounding_bound(calls, v, tangents=None):
    r"""The tolerance of <w, J v> against <J^T w, v> along the opacities' tangent ``v``, from the tables' entries:

    .. math:: B = u \sum_e \Big(\sum_{ch} |a_{e,ch}| + |a_{\tau,e}|\Big)\, M_e, \qquad
              M_e = \sum_p |v_p| \Big(\sum_{ch} |\partial_{\alpha_p} E_{e,ch}| + |\partial_{\alpha_p} \tau_e|\Big)

    with :math:`u = 2^{-24}`, :math:`a_e` the replay's adjoint of entry e (the loss's derivative by its colour and
    opacity, and by its optical depth: what ``tf_adjoint`` is given) and :math:`M_e` the magnitude of the entry's
    tangents, point by point (``tf_tangents`` along each point's opacity). Derivation: both sides are the exact
    :math:`\sum_e a_e \cdot E'_e(v)` but for the float32 rounding of the entries' tangents in their builds (forward:
    one build along v; reverse: the pieces' or lanes' builds point by point); the lookups and the sums over pixels
    are the same on both sides (and reverse's sum over points is float64). Each build's tangent arithmetic rounds
    its partial sums, at most of the size of the entry's depth tangent and colour tangents (the largest terms,
    652 near the opacity-1 point), so each rounding is at most u/2 of :math:`M_e`, both sides together u. An
    entry's tangent carries a few tens of such roundings (its pieces), but they and the entries' ~2000 (the segments
    the rays read) are of either sign and independent, so their sum grows as a root-sum-square, a few percent of
    the linear sum of the entries' worst cases: B (one u M_e per entry) is above it by a margin of about 10.
    Measured with the HARD TF: forward against reverse 0.004 to 0.08 of B in 20 draws of (w, v) (B 2e-5 to 3.5e-4,
    6 to 30 times the former 1e-5 sum |g v|). It still fails for a real error: dropping one entry's tangents
    changes the sum by :math:`|a_e \cdot E'_e|`, above B for over half of the entries read (the largest, 1e3 B;
    :func:`test_the_bound_catches_one_entry_dropped`). ``tangents``: :func:`per_point_tangents` of each call (None:
    made here)."""
    v = np.abs(np.asarray(v, np.float64))
    total = 0.0
    for k, call in enumerate(calls):
        G, Gt = call[5], call[6]
        per = per_point_tangents(call) if tangents is None else tangents[k]
        M = sum(v[p] * (np.abs(dE).sum(axis=1) + np.abs(dT)) for p, (dE, dT) in enumerate(per))
        A = np.abs(G).sum(axis=1) + (0.0 if Gt is None else np.abs(Gt))
        total += U32 * float(np.sum(A * M))
    return total


def _alpha_forward_reverse(w, v, monkeypatch, integrator, tangents_patch=None, reverse=True):
    """(forward <w, J v>, reverse <J^T w, v>, sum |g v|, the captured tf_adjoint calls) for the TF's opacities
    through mi.render of test_review159's scene (seed 4). ``reverse`` False: the forward alone (None, None, [] for
    the others)."""
    key = "integrator.tf_points_alpha"
    calls = capture_adjoints(monkeypatch)
    g = None
    if reverse:
        scene, _ = _scene(np.random.default_rng(3), integrator)
        params = mi.traverse(scene)
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params=params, seed=4)
        dr.backward(dr.sum(img * mi.TensorXf(w)))
        g = np.array(dr.grad(params[key]), dtype=np.float64)
    if tangents_patch is not None:
        monkeypatch.setattr(P, "tf_tangents", tangents_patch)
    scene, _ = _scene(np.random.default_rng(3), integrator)
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], mi.Float(v))
    img = mi.render(scene, params=params, seed=4)
    dr.forward_to(img)
    fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))
    if g is None:
        return fwd, None, None, calls
    return fwd, float(np.sum(g * v)), float(np.sum(np.abs(g * v))), calls


HARD_CASE = {"tf": "linear", "tf_points": HARD, "order": "preintegrated"}


def _seed_draws(seed):
    """test_review159's (w, v) for the opacities under RCQ_SEED=seed (the colours' draws first)."""
    rng = np.random.default_rng(seed)
    rng.uniform(0, 1, (8, 8, 3))
    rng.normal(size=12)
    return rng.uniform(0, 1, (8, 8, 3)).astype(np.float32), rng.normal(size=4).astype(np.float32)


# slow tier (session 34): the default run keeps this seed's forward and reverse within B, and beyond the former
# 1e-5 sum |g v|, in tests/test_review201.py::test_the_bound_catches_one_entry_dropped (the same draws and renders)
@pytest.mark.slow
def test_the_seed_that_failed_is_within_the_rounding_bound(monkeypatch):
    """A user checks forward against reverse mode for a TF with an opacity-1 point (test_review159's HARD TF), with
    RCQ_SEED=2467277160's (w, v). Before: 0.99239065 against 0.99237019 (the reverse of that seed as then drawn),
    2.05e-5, failed the 1e-5 sum |g v| = 1.43e-5. Now: held to the float32 bound B of its entries' tangents
    (:func:`tangent_rounding_bound`, about 1e-4 here): the difference is some 0.1 of B."""
    w, v = _seed_draws(2467277160)
    fwd, rev, s, calls = _alpha_forward_reverse(w, v, monkeypatch, HARD_CASE)
    B = tangent_rounding_bound(calls, v)
    print(f"forward {fwd:.8g} reverse {rev:.8g} diff {abs(fwd - rev):.3g} 1e-5 s {1e-5 * s:.3g} B {B:.3g}")
    assert len(calls) == 1 and abs(rev) > 1e-3
    assert abs(fwd - rev) > 1e-5 * s  # (the draw that failed the former tolerance)
    assert abs(fwd - rev) < B


def test_the_bound_catches_one_entry_dropped(monkeypatch):
    """The bound still finds a real error: the forward with one entry's tangents set to 0 (the entry of the
    median |a_e . E'_e| among those above B, a modest one: half of the entries read are above B) differs from
    reverse by more than B, while the intact forward is within it. (Session 34: with the checks of
    test_the_seed_that_failed_is_within_the_rounding_bound, slow, on the same renders: RCQ_SEED=2467277160's
    (w, v) failed the former 1e-5 sum |g v| and is within B.)"""
    w, v = _seed_draws(2467277160)
    # (session 37) the forward's tangents kept as its build made them, for the planted drop below to take in place
    # of a second build of the same (4 of the test's 26 s, profiled); and that drop's forward run alone, its reverse
    # the same renders as this one's
    built, orig = [], P.tf_tangents

    def kept(*a, **k):
        dE, dT = orig(*a, **k)
        built.append((np.array(dE, np.float32), np.array(dT, np.float32)))
        return dE, dT

    fwd, rev, s, calls = _alpha_forward_reverse(w, v, monkeypatch, HARD_CASE, tangents_patch=kept)
    monkeypatch.setattr(P, "tf_tangents", orig)
    assert len(calls) == 1 and abs(rev) > 1e-3 and len(built) == 1
    assert abs(fwd - rev) > 1e-5 * s  # (the draw that failed the former tolerance)
    per = [per_point_tangents(c) for c in calls]
    B = tangent_rounding_bound(calls, v, per)
    G, Gt = calls[0][5], calls[0][6]
    dEv = sum(v[p] * dE for p, (dE, _) in enumerate(per[0]))
    dTv = sum(v[p] * dT for p, (_, dT) in enumerate(per[0]))
    c = (G * dEv).sum(axis=1) + (0.0 if Gt is None else Gt * dTv)
    above = np.flatnonzero(np.abs(c) > B)
    read = np.count_nonzero(np.abs(G).sum(axis=1) + (0.0 if Gt is None else np.abs(Gt)))
    print(f"B {B:.3g}: {above.size} of {read} entries read contribute above it; the largest {np.abs(c).max():.3g}")
    assert above.size > read // 3
    drop = above[np.argsort(np.abs(c[above]))[above.size // 2]]

    def dropped(*a, **k):
        dE, dT = (x.copy() for x in built[0])  # (orig(*a, **k)'s values: the same TF, table and direction)
        dE[4 * drop:4 * drop + 4], dT[drop] = 0.0, 0.0
        return mi.Float(dE), mi.Float(dT)

    bad, _, _, _ = _alpha_forward_reverse(w, v, monkeypatch, HARD_CASE, tangents_patch=dropped, reverse=False)
    print(f"entry {divmod(int(drop), calls[0][3])} dropped (|a . E'| {abs(c[drop]):.3g}): forward {bad:.8g} "
          f"against {rev:.8g}")
    assert abs(fwd - rev) < B
    assert abs(bad - rev) > B
