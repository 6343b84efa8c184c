"""Review 75: float front-to-back compositing with one exponential per sample (T carried in the state).

Before, each sample formed T = e^-tau from the compensated sum and, besides, 1 - e^-tau_k for its own
opacity (the series where tau_k < 1/16 and an exponential, both evaluated and one selected): two
exponentials per sample. Now T_{k+1} = e^-tau of the new sum is carried, and the sample's weight is
T_k - T_{k+1} from tau_k = 1/16 on (the series below): one exponential. The error is checked here against
float64, the bit-for-bit property the empty-space skipping relies on still holds, and the march's
kernel holds one exponential per sample.
"""

import re

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.composite.floating import FrontToBack, ftb_step
from rcq.optics.opacity import neg_log1m

#: Dr.Jit's float32 exp (Cephes, include/drjit/math.h) rounds x / ln 2 down with ``floor`` and scales by
#: 2^n through ``fptosi``: one float-to-integer conversion per exponential in the IR (its literals are
#: shared between exponentials, its two floors of the same value are not: two per exponential)
FPTOSI = re.compile(r"= fptosi <\d+ x float>")
FLOOR = re.compile(r"= call <\d+ x float> @llvm\.floor")


def _f64(alphas32, colors):
    """Exact compositing of float32 opacities: tau_k = -log1p(-a_k), T_k = exp(-sum_{j<k} tau_j),
    C = sum_k T_k (1 - e^{-tau_k}) c_k (float64)."""
    a = alphas32.astype(np.float64)
    with np.errstate(divide="ignore"):
        tau = np.minimum(-np.log1p(-a), 1e6)
    cum = np.cumsum(tau, axis=1)
    w = np.exp(-(cum - tau)) * -np.expm1(-tau)
    return np.einsum("rk,rkc->rc", w, colors.astype(np.float64)), np.exp(-cum[:, -1])


@dr.syntax
def _composite(A, Cs, rays, n):
    acc = FrontToBack.zeros(rays, True)
    ray = dr.arange(mi.UInt32, rays)
    k = mi.UInt32(0)
    while k < n:
        idx = ray * n + k
        c = mi.Color3f(dr.gather(mi.Float, Cs[0], idx), dr.gather(mi.Float, Cs[1], idx),
                       dr.gather(mi.Float, Cs[2], idx))
        acc = ftb_step(acc, neg_log1m(dr.gather(mi.Float, A, idx)), c)
        k += 1
    return acc


def _run(alphas, colors):
    rays, n = alphas.shape
    acc = _composite(mi.Float(alphas.astype(np.float32).ravel()),
                     [mi.Float(colors[..., j].astype(np.float32).ravel()) for j in range(3)], rays, n)
    return acc


def _errors(alphas, colors):
    a32, c32 = alphas.astype(np.float32), colors.astype(np.float32)
    acc = _run(a32, c32)
    C, T = np.array(acc.C, np.float64).T, np.array(acc.transmittance(), np.float64)
    C_ref, T_ref = _f64(a32, c32)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(C_ref > 1e-30, np.abs(C - C_ref) / C_ref, 0.0)
    # T's float32 error: the compensated sum tau holds about one rounding of itself (2^-24 tau relatively),
    # which e^-tau turns into T * 2^-24 tau; the exponential and the conversion add about one ulp of T
    # (2^-24 T). The measured largest ratio to T_ref (1 + tau_ref) 2^-24, over 160 seeds of these cases, is
    # 1.67 (an absolute bound of 1e-8 failed at T ~ 0.1, 2.6 ulp, in 3 of 40 seeds: CI's stop 33)
    tau_ref = -np.log(np.maximum(T_ref, 1e-300))
    t_ratio = np.abs(T - T_ref) / (T_ref * (1.0 + tau_ref) * 2.0**-24 + 1e-37)
    return np.abs(C - C_ref).max(), rel.max(), t_ratio.max()


def test_one_exponential_per_sample():
    """A user renders any TF scene front to back in float: each sample's compositing step used to evaluate
    two float32 exponentials (T = e^-tau, and 1 - e^-tau_k); the kernel of one step now holds one (the march
    kernel of the throughput benchmark: 358 IR operations in its loop body before, 331 now). Counted in the
    step's own kernel: 2 conversions and 4 floors before (measured on the code before), 1 and 2 now."""
    n = 64
    acc = FrontToBack(dr.opaque(mi.Float, 0.3, n), dr.opaque(mi.Float, 0.0, n), mi.Color3f(dr.opaque(mi.Float, 0.1, n)),
                      mi.Color3f(dr.opaque(mi.Float, 0.0, n)), dr.opaque(mi.Float, 0.74, n))
    # review300: what an earlier test left pending (scheduled variables, side effects) joins the next evaluation's
    # kernel: after test_review175's plain-build tests in one process (pytest-xdist's order) the step's kernel read
    # 15 conversions, not 1. Evaluated first, so that the kernel counted is the step's alone.
    dr.eval()
    dr.sync_thread()
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        out = ftb_step(acc, dr.opaque(mi.Float, 0.2, n) + dr.arange(mi.Float, n) * 1e-3, mi.Color3f(0.5, 0.6, 0.7))
        dr.eval(out)
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    ir = "".join(h["ir"] if isinstance(h["ir"], str) else h["ir"].getvalue() for h in hist)
    assert len(FPTOSI.findall(ir)) == 1
    assert len(FLOOR.findall(ir)) == 2


def test_error_against_float64_on_hard_sequences(rng):
    """Sequences of 64 rays against exact float64 compositing of the same float32 opacities: around the
    switch (tau_k = 1/16 +- 5 %, 300 samples, where T_k - T_{k+1} is used at its smallest opacity, 0.06),
    moderate (0.06 to 0.3), near-opaque (1 - 1e-7 to 0.9, one opacity 1), mixed fog and moderate, and the
    test suite's random ones (1e-12 to 1, a tenth 0). Largest colour error, measured: before 1.1e-7
    absolute, 2.1e-7 relative; now 1.8e-7 and 3.3e-7 (the switch case), float32 rounding either way; the
    bounds below leave a factor 2 to 3; the transmittance is bounded in its own float32 rounding, 4 (1 + tau) 2^-24
    T relatively (derivation in _errors; measured up to 1.67 of it)."""
    rays = 64
    cases = {
        "switch": (1 - np.exp(-1 / 16)) * (1 + rng.uniform(-0.05, 0.05, (rays, 300))),
        "moderate": rng.uniform(0.06, 0.3, (rays, 100)),
        "near-opaque": 1.0 - 10.0 ** rng.uniform(-7, -1, (rays, 50)),
        "mixed": np.where(rng.uniform(size=(rays, 400)) < 0.5, 10.0 ** rng.uniform(-9, -3, (rays, 400)),
                          rng.uniform(0.06, 0.5, (rays, 400))),
        "random": np.where(rng.uniform(size=(rays, 200)) < 0.1, 0.0, 10.0 ** rng.uniform(-12, -0.01, (rays, 200))),
    }
    cases["near-opaque"][0, 3] = 1.0
    for name, a in cases.items():
        c_abs, c_rel, t_ulps = _errors(a, rng.uniform(size=a.shape + (3,)))
        assert c_abs < 5e-7 and c_rel < 1e-6, (name, c_abs, c_rel)
        assert t_ulps < 4.0, (name, t_ulps)


def test_fog_keeps_its_precision():
    """A million samples of opacity 1e-9 to 1e-7 (tau_k far below 1/16: the series, where T_k - T_{k+1}
    would cancel to 0 at 1e-9): colour and transmittance within 2e-7 relatively of float64, as before
    (measured 1.0e-7 and 4.7e-8, the same bits as before: the series path computes what it did).
    Session 36: a quarter million samples (1.1 s cold at a million); a plain float32 sum of n terms would be off
    by up to n 2^-24 relatively, 1.5e-2 at n = 250000, far beyond the bound: the compensated sums are still seen."""
    n = 250_000
    a = np.array([1e-9, 1e-7, 3e-9, 2e-8])[:, None] * np.ones((1, n))
    colors = np.random.default_rng(3).uniform(0.2, 1.0, (4, n, 3))
    a32, c32 = a.astype(np.float32), colors.astype(np.float32)
    acc = _run(a32, c32)
    C, T = np.array(acc.C, np.float64).T, np.array(acc.transmittance(), np.float64)
    C_ref, T_ref = _f64(a32, c32)
    assert np.all(np.abs(C - C_ref) / C_ref < 2e-7), np.abs(C - C_ref) / C_ref
    assert np.all(np.abs(T - T_ref) / T_ref < 2e-7)


def test_empty_samples_change_no_bit(rng):
    """Empty-space skipping leaves out samples of opacity 0 and must give the image of a march that takes
    them: the same 120 samples per ray with and without 80 zeros put among them (after opaque samples and
    colour channels of 0 too) end in the same bits of tau, its compensation, C, C's compensation and the
    carried T (the four sums now share one zero test, tau_k == 0, and T is e^-tau of unchanged bits)."""
    rays, n, extra = 32, 120, 80
    a = np.where(rng.uniform(size=(rays, n)) < 0.3, rng.uniform(0.06, 0.9, (rays, n)),
                 10.0 ** rng.uniform(-9, -2, (rays, n)))
    a[0, 10] = 1.0
    c = rng.uniform(size=(rays, n, 3))
    c[:, ::7, 1] = 0.0
    a_z = np.zeros((rays, n + extra))
    c_z = rng.uniform(size=(rays, n + extra, 3))
    for r in range(rays):
        keep = np.sort(rng.choice(n + extra, n, replace=False))
        a_z[r, keep], c_z[r, keep] = a[r], c[r]
    s1, s2 = _run(a, c), _run(a_z, c_z)
    for f in ("tau", "tau_err", "C", "C_err", "T"):
        x, y = np.array(getattr(s1, f)), np.array(getattr(s2, f))
        assert np.array_equal(x.view(np.uint32), y.view(np.uint32)), f


def test_absorption_step_in_a_colour_state_updates_t():
    """Several volumes share one compositing state: an absorbing volume's samples (no colour) step a state
    that carries T. The first version of this change returned that state without T, and the march's loop
    refused it ("the type of state variable 'acc.T' changed ... to 'NoneType'",
    tests/march/test_volumes_scatter.py); now T is e^-tau of the new sum and the colour is left as it was."""
    acc = FrontToBack.zeros(4, True)
    acc = ftb_step(acc, mi.Float([0.1, 0.5, 1e-9, 3.0]), mi.Color3f(0.2, 0.4, 0.6))
    out = ftb_step(acc, mi.Float([0.7, 0.0, 2e-9, 0.01]))
    assert np.array_equal(np.array(out.T), np.array(dr.exp(-out.tau)))
    assert np.array_equal(np.array(out.C), np.array(acc.C))
    assert not np.array_equal(np.array(out.T)[[0, 3]], np.array(acc.T)[[0, 3]])
