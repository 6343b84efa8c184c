"""Error of float front-to-back compositing against float64 on hard sequences, and of the march against its
float64 twin (``march_ref``): the error table of BENCHMARKS.md's review75 section. Run with the code under
test first on ``PYTHONPATH`` (a worktree of older code the same way); prints JSON.

    cd benchmarks && python ftb_error.py > out.json
"""

from __future__ import annotations

import json
import os
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
from common import variant_from_argv  # noqa: E402

mi.set_variant(variant_from_argv())
from rcq.optics.composite.floating import FrontToBack, ftb_step  # noqa: E402 (needs the variant)
from rcq.optics.opacity import neg_log1m  # noqa: E402

#: the march's TF: the throughput benchmark's (common.BENCH_TF)
TF_POINTS = [[0, 0, 0, 0, 0], [0.15, 0.2, 0.3, 0.8, 0.02], [0.5, 0.9, 0.6, 0.3, 0.1], [0.9, 1, 1, 0.9, 0.5],
             [1, 1, 1, 1, 0.7]]


def f64_ref(alphas32, colors):
    """Exact: tau_k = -log1p(-a_k), T_k = exp(-sum_{j<k} tau_j), C = sum_k T_k (1 - e^{-tau_k}) c_k."""
    a = alphas32.astype(np.float64)
    with np.errstate(divide="ignore"):
        tau = np.minimum(-np.log1p(-a), 1e6)
    cum = np.cumsum(tau, axis=1)
    w = np.exp(-(cum - tau)) * -np.expm1(-tau)
    return np.einsum("rk,rkc->rc", w, colors), np.exp(-cum[:, -1])


@dr.syntax
def run(A, Cs, rays, n):
    """The compositing of ``rays`` sequences of n samples (opacities A, colours Cs, ray-major)."""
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


def main() -> int:
    def case(alphas, colors):
        rays, n = alphas.shape
        a32, c32 = alphas.astype(np.float32), colors.astype(np.float32)
        acc = run(mi.Float(a32.ravel()), [mi.Float(c32[..., j].ravel()) for j in range(3)], rays, n)
        T = np.array(acc.transmittance(), dtype=np.float64)
        C = np.array(acc.C, dtype=np.float64).T
        C_ref, T_ref = f64_ref(a32, c32.astype(np.float64))
        eC, eT = np.abs(C - C_ref), np.abs(T - T_ref)
        with np.errstate(divide="ignore", invalid="ignore"):
            rC = np.where(C_ref > 1e-30, eC / C_ref, 0.0)
            rT = np.where(T_ref > 1e-30, eT / T_ref, 0.0)
        return {"C_abs": float(eC.max()), "C_rel": float(rC.max()), "T_abs": float(eT.max()), "T_rel": float(rT.max())}

    rng = np.random.default_rng(7)
    out = {}
    n = 1_000_000  # fog: the colour varies, so that the sum does not telescope trivially
    fog = np.array([1e-9, 1e-7, 3e-9, 2e-8])[:, None] * np.ones((1, n))
    out["fog 1e6 x 1e-9..1e-7"] = case(fog, rng.uniform(0.2, 1, (4, n, 3)))
    rays = 64

    def colours(n):
        return rng.uniform(size=(rays, n, 3))

    rnd = 10.0 ** rng.uniform(-12, -0.01, (rays, 200))
    rnd = np.where(rng.uniform(size=(rays, 200)) < 0.1, 0.0, rnd)
    out["random 1e-12..1 (test's)"] = case(rnd, colours(200))
    near = 1.0 - 10.0 ** rng.uniform(-7, -1, (rays, 50))
    near[0, 3] = 1.0
    out["near-opaque 0.9..1-1e-7"] = case(near, colours(50))
    # around the switch tau = 1/16: alpha = 1 - exp(-1/16) = 0.0606
    out["switch 1/16 +-5%"] = case((1 - np.exp(-1 / 16)) * (1 + rng.uniform(-0.05, 0.05, (rays, 300))), colours(300))
    out["moderate 0.06..0.3 x 100"] = case(rng.uniform(0.06, 0.3, (rays, 100)), colours(100))
    out["thin 1e-3 x 5000"] = case(1e-3 * rng.uniform(0.5, 1.5, (rays, 5000)), colours(5000))
    mix = np.where(rng.uniform(size=(rays, 400)) < 0.5, 10.0 ** rng.uniform(-9, -3, (rays, 400)),
                   rng.uniform(0.06, 0.5, (rays, 400)))
    out["mixed fog / moderate"] = case(mix, colours(400))

    # the march against its float64 twin (tests/march/test_march_twin.py's set-up)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout's tests/
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.optics.transfer import LinearTF
    from rcq.options import RaycastOptions
    from rcq.renderer import make_plan
    from rcq.volume.grid import find_grid
    from tests.conftest import grid_scene
    from tests.march.test_march_twin import _random_rays

    grid = find_grid(mi.load_dict(grid_scene(rng.uniform(0, 1, (8, 8, 8)).astype(np.float32))))
    tf = LinearTF(np.array(TF_POINTS, dtype=np.float64))
    o, d = _random_rays(rng, 4000, grid)
    for name, kw in [("march f=2", dict(samples_per_voxel=2.0, termination=0.0)),
                     ("march f=2 termination 0.05", dict(samples_per_voxel=2.0, termination=0.05)),
                     ("march f=0.5 (thick)", dict(samples_per_voxel=0.5, termination=0.0))]:
        opts = RaycastOptions(tf=tf, **kw)
        C, T, _ = march(make_plan(grid, opts, (), (0, 0.6, 0.8)), mi.Point3f(*o.T.astype(np.float32)),
                        mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
        C, T = np.array(C, dtype=np.float64).T, np.array(T, dtype=np.float64)
        C_ref, T_ref = march_ref(grid, opts, o, d)
        e = np.abs(C - C_ref).max(axis=1)
        out[name] = {"C_abs": float(e.max()), "C_abs_q99": float(np.quantile(e, 0.99)),
                     "C_abs_median": float(np.median(e)), "T_abs": float(np.abs(T - T_ref).max()),
                     "T_abs_median": float(np.median(np.abs(T - T_ref)))}
    json.dump(out, sys.stdout, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
