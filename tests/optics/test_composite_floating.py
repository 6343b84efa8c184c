"""Float compositing kernels (rcq.optics.composite.floating): fog, and the float64 twin."""

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.composite.floating import FrontToBack, ftb_step
from rcq.optics.composite.twins import composite_ref
from rcq.optics.opacity import neg_log1m


@dr.syntax
def _composite_constant(n_samples, alpha, color, lanes=4):
    acc = FrontToBack.zeros(lanes, True)
    tau_k = neg_log1m(mi.Float(alpha))
    c = mi.Color3f(*color)
    i = mi.UInt32(0)
    while i < n_samples:
        acc = ftb_step(acc, tau_k, c)
        i += 1
    return acc


@dr.syntax
def _composite_gathered(A, C0, C1, C2, rays, n):
    """Ray r's samples k = 0 .. n - 1 read at r n + k, composited front to back in one recorded loop."""
    acc = FrontToBack.zeros(rays, True)
    ray = dr.arange(mi.UInt32, rays)
    k = mi.UInt32(0)
    while k < n:
        idx = ray * n + k
        a = dr.gather(mi.Float, A, idx)
        c = mi.Color3f(dr.gather(mi.Float, C0, idx), dr.gather(mi.Float, C1, idx), dr.gather(mi.Float, C2, idx))
        acc = ftb_step(acc, neg_log1m(a), c)
        k += 1
    return acc


def test_fog_transmittance_and_colour_survive():
    # 1e6 samples of opacity 1e-9: T = (1 - 1e-9)^1e6 = exp(1e6 * log1p(-1e-9))
    # = 0.99900049983..., and with constant colour c the composited colour is
    # c * (1 - T) (telescoping sum of T_k alpha c).
    n, alpha, color = 1_000_000, 1e-9, (1.0, 0.5, 0.25)
    acc = _composite_constant(n, alpha, color)
    T_exact = np.exp(n * np.log1p(-alpha))
    T = np.array(acc.transmittance())
    assert np.all(np.abs(T - T_exact) / T_exact < 1e-6), T
    C = np.array(acc.C)
    C_exact = np.array(color)[:, None] * (1.0 - T_exact)
    assert np.all(np.abs(C - C_exact) / C_exact < 1e-6), C
    # The naive float32 product stays at exactly 1: this is the failure avoided.
    assert np.float32(1.0) - np.float32(alpha) == np.float32(1.0)


def test_random_sequences_match_twin(rng):
    rays, n = 64, 200
    # Opacities from 0 and 1e-12 up to 1, colours in [0, 1].
    alphas = np.where(rng.uniform(size=(rays, n)) < 0.1, 0.0, 10.0 ** rng.uniform(-12, -0.01, (rays, n)))
    alphas[0, 5] = 1.0
    colors = rng.uniform(size=(rays, n, 3))
    bg = rng.uniform(size=3)
    alphas32 = alphas.astype(np.float32)
    A = mi.Float(alphas32.ravel())
    Cs = [mi.Float(colors[..., j].astype(np.float32).ravel()) for j in range(3)]
    # review317: one recorded loop (the same ftb_step a sample, in float32). The loop unrolled in Python, four
    # kernels of 50 samples each, took 164 s of a 2-core machine at a load of about 20 to trace and build.
    acc = _composite_gathered(A, *Cs, rays, n)
    T = np.array(acc.transmittance(), dtype=np.float64)
    C = np.array(acc.C, dtype=np.float64).T + T[:, None] * bg
    C_ref, A_ref = composite_ref(colors, alphas32.astype(np.float64), bg)
    T_ref = 1.0 - A_ref
    # float32 per-sample rounding (a few ulps) accumulated over at most a
    # few effective samples, compensated: 1e-5 absolute is generous.
    assert np.abs(T - T_ref).max() < 1e-5
    assert np.abs(C - C_ref).max() < 1e-5
    assert T[0] == 0.0  # an opaque sample stops all light
