"""What a step per block would save under error_target's bound (issue 19): sample counts, no timing.

``error_target`` gives each ray one step, the root of its summed bound ``A l^2 + B l = eps``
(:mod:`rcq.march.adaptive`). The issue asks for a step per block. This counts, on the rays of
``error_target.py``'s scenes (pixel centres, unshaded, ``samples_per_voxel = 0.5``, so l in [h/64,
2h]), the samples over the blocks with a nonzero bound of

* **per ray** (today): ``sum_b L_b / l`` with the ray's own l;
* **per block, optimal**: the steps ``l_b`` that minimise ``sum_b L_b / l_b`` under the same bound,
  ``sum_b (A_b l_b^2 + B_b l_b) <= eps``, with A_b, B_b the block's terms (``block_rates`` times its
  length and its largest transmittance, :func:`rcq.march.march_ref.block_terms_ref`) and the same
  clamp. Lagrange: ``L_b / l_b^2 = lambda (2 A_b l_b + B_b)``, a cubic in l_b with one positive root
  (Newton from above), lambda by bisection on log lambda per ray so that the sum meets eps (where
  even the finest clamp cannot, both schedules sit at h/64). No schedule with a step per block can take
  fewer samples under this bound, so the ratio is the most a per-block step could save, before its
  own costs (a block walk inside the march, a segment layout anchored at each block face).

Beside them, the cheapest uniform f measured by ``error_target.py`` (its JSON, same film size), as
``f * sum_b L_b / h``: what the uniform rate takes on the same blocks.

    python benchmarks/per_block_steps.py [--res 128] [--uniform results-error-target-s8.json]
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
from common import add_variant, git_rev, machine, save_json

LSB = 1.0 / 255.0


def camera_rays(scene, res: int):
    """(o, d) float64 (res^2, 3): the first sensor's rays through the pixel centres."""
    import mitsuba as mi

    y, x = np.mgrid[0:res, 0:res]
    uv = mi.Point2f((x.ravel() + 0.5) / res, (y.ravel() + 0.5) / res)
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, uv, mi.Point2f(0.5, 0.5))
    return np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T


def block_steps(L, A, B, eps, lmin, lmax, iters: int = 60):
    """Per ray (rows), the per-block steps minimising sum L / l under sum (A l^2 + B l) <= eps."""
    occ = A + B > 0.0

    def steps(lam):
        lam = lam[:, None]
        a2, b1 = 2.0 * lam * A, lam * B
        # the positive root of a2 l^3 + b1 l^2 - L = 0, from above (the cubic is convex for l > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            l = np.where(a2 > 0, np.cbrt(L / np.where(a2 > 0, a2, 1.0)), np.sqrt(L / np.where(b1 > 0, b1, 1.0)))
            for _ in range(8):
                f = a2 * l ** 3 + b1 * l ** 2 - L
                df = 3.0 * a2 * l ** 2 + 2.0 * b1 * l
                l = np.where(df > 0, l - f / np.where(df > 0, df, 1.0), l)
        return np.where(occ, np.clip(np.nan_to_num(l, nan=lmax, posinf=lmax), lmin, lmax), lmax)

    def spent(l):
        return np.where(occ, A * l ** 2 + B * l, 0.0).sum(1)

    lo, hi = np.full(L.shape[0], -60.0), np.full(L.shape[0], 60.0)  # log lambda
    for _ in range(iters):  # spent() falls as lambda grows
        mid = 0.5 * (lo + hi)
        ok = spent(steps(np.exp(mid))) <= eps
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
    return steps(np.exp(hi))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--uniform", default="results-error-target-s8.json")
    ap.add_argument("--json", default="results-per-block-steps.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    from error_target import scenes

    from rcq.march.adaptive import F_MAX
    from rcq.march.intervals import unit_box_interval_ref
    from rcq.march.march_ref import block_terms_ref

    here = os.path.dirname(os.path.abspath(__file__))
    uniform = {}
    path = os.path.join(here, args.uniform)
    if os.path.exists(path):
        src = json.load(open(path))
        if src.get("res") == args.res:
            uniform = {(r["scene"], r["target_lsb"]): r["uniform"]["f"] for r in src["rows"]}
    rows = []
    for name, scene in scenes(args.res):
        r = scene.integrator().renderer
        r.set_options(samples_per_voxel=0.5)
        grid, opts = r.grid(scene), r.options
        o, d = camera_rays(scene, args.res)
        M = np.asarray(grid.to_local, np.float64)
        a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
        hit, t_near, t_far = unit_box_interval_ref(a, b)
        t0, t1 = np.maximum(t_near, 0.0), t_far
        on = hit & (t1 > t0)
        t0, t1 = np.where(on, t0, 0.0), np.where(on, t1, 0.0)
        terms = list(block_terms_ref(grid, opts.with_(error_target=1e-3), a, b, t0, t1, on))
        L = np.stack([t[0] for t in terms], 1)
        w = np.stack([t[1] for t in terms], 1)
        A = np.stack([t[1] * (t[2][:, 0] * t[0] + t[2][:, 1]) for t in terms], 1)
        B = np.stack([t[1] * (t[2][:, 2] * t[0] + t[2][:, 3]) for t in terms], 1)
        occ = (A + B > 0.0) & (w > 0.0)
        h = grid.voxel_length
        lmin, lmax = h / F_MAX, h / 0.5
        length = np.where(occ, L, 0.0).sum(1)
        for lsb in (4.0, 1.0, 0.25):
            eps = lsb * LSB
            At, Bt = A.sum(1), B.sum(1)
            with np.errstate(divide="ignore", invalid="ignore"):
                l_ray = np.clip(2.0 * eps / (Bt + np.sqrt(Bt * Bt + 4.0 * eps * At)), lmin, lmax)
            per_ray = float((length / l_ray).sum())
            l_blk = block_steps(np.where(occ, L, 0.0), np.where(occ, A, 0.0), np.where(occ, B, 0.0), eps, lmin, lmax)
            per_block = float(np.where(occ, L / l_blk, 0.0).sum())
            f_uni = uniform.get((name, lsb))
            row = {"scene": name, "target_lsb": lsb, "msamples_per_ray": per_ray / 1e6,
                   "msamples_per_block": per_block / 1e6, "saving": per_ray / per_block,
                   "rays_at_finest": float(np.mean(l_ray[length > 0] <= lmin * (1 + 1e-9))),
                   "uniform_f": f_uni,
                   "msamples_uniform": None if f_uni is None else f_uni * float(length.sum()) / h / 1e6}
            rows.append(row)
            uni = "" if f_uni is None else (f" | uniform f={f_uni:g}: {row['msamples_uniform']:.2f} M, per block / "
                                            f"uniform {per_block / 1e6 / row['msamples_uniform']:.1f}x")
            print(f"{name:5s} {lsb:5.2f} LSB: per ray {per_ray / 1e6:.2f} M, per block {per_block / 1e6:.2f} M "
                  f"(saves {row['saving']:.2f}x), rays at h/64 {row['rays_at_finest']:.2f}{uni}", flush=True)
    save_json(os.path.join(here, args.json), {"machine": machine(), "rev": git_rev(), "res": args.res,
                                              "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
