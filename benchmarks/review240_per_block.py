"""How few samples a step that changes along the ray (per block) needs to meet error_target's targets (issue 19,
review240): an upper bound from exact per-block composites, sample counts, no timing.

rcq's ``error_target`` gives each ray one step; BENCHMARKS "review141" showed that even a per-ray oracle saves only
1.9x to 4.9x over the cheapest uniform f, and named a step per block as what could still beat it. No march of rcq
changes its step along a ray, so this script measures what one could do, in float64 NumPy, on the rays through the
pixel centres of ``error_target.py``'s scenes (demo, MNI, synthetic CT; unshaded, 1 spp):

* **the block-anchored layout**: each ray's chord is cut at the block faces of :mod:`rcq.march.skip`'s walk (the
  rule of :func:`rcq.march.march_ref.block_terms_ref`: the chords tile the ray), and the chord of length L in a
  block is marched at rate f_k by ``n = ceil(L f_k / h)`` midpoint segments of length L / n, composited with
  ``march_ref``'s formulas (``tau = -log1p(-alpha) len / u``, post-classified, the TF's ``eval_ref``). Each
  block's ``(C_b, T_b)`` is kept per rate f_k (``RATES``: 0.125, 0.25, then 0.5 2^(j/4) up to 16, 32 and
  64), so **the colour of any per-block allocation is exact**: the front-to-back composite of its blocks'
  pairs, with the constant background behind (``C + T bg``). The reference is every block at f = 64.
* **counting, in the per-block allocation's favour**: a block whose TF opacity is 0 over its data range costs
  no sample (the skipper's), nor a block behind the point where the reference's transmittance falls under the
  termination threshold; every other block costs its n.

Per target (4, 1, 0.25 LSB, the max over pixels and channels against the reference), samples of:

* **uniform (anchored)**: the cheapest f_k for every block that meets the target;
* **per-ray oracle**: each ray at the cheapest f_k from which every finer f_k meets the target at its pixel
  (review141's robust oracle, in this layout);
* **strict shape x c**: the strict bound's per-block steps (:func:`rcq.march.adaptive.block_rates`' terms with
  the walk's transmittance bound; per ray the Lagrange optimum of ``sum L/l`` under ``sum A l^2 + B l <= eps``,
  not clamped, session 9's ``per_block_steps.block_steps``) times one constant c for the whole image, clamped to
  [h/64, 2h] and rounded to the next finer f_k; c by bisection so that the image meets the target (its shape
  with the best constant: what a calibrated a-priori estimate of that shape could do at best);
* **per-block oracle (Lagrange)**: each ray's blocks at the f_k that minimise ``n_b + lambda E_b(f_k)``, lambda
  per ray by bisection so that ``sum_b E_b <= target``; ``E_b(f)`` is the block's own first-order share of the
  pixel's error against the reference, ``T_before (dC_b + dT_b R_after)`` (R_after the reference's radiance
  from behind the block, the background's included; the largest channel), made monotone (the largest over every
  finer rate: no estimate foresees a dip at one rate). The greedy that coarsens the block with the smallest
  share per sample saved reaches the same points (the Lagrange relaxation is its convex optimum). The exact
  composite's max error is reported beside it; where first order let a pixel exceed the target, lambda is
  raised for those rays until it is met.
* **per-block oracle, any**: the same with the raw shares (a dip counts) and the budget on the exact composite
  error per ray: what no estimate can beat.

Beside them, rcq's own cheapest uniform f (its renders at f = 64 and the bisection of ``error_target.py``,
the march's sample counts with its skipping and termination; rcq's rays are not exactly these).

    python benchmarks/review240_per_block.py [--res 128] [--scenes demo,mni,ct] [--json results-review240-128.json]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from common import add_variant, git_rev, machine, save_json

LSB = 1.0 / 255.0
TARGETS = (4.0, 1.0, 0.25)
RATES = [0.125, 0.25] + [0.5 * 2.0 ** (j / 4.0) for j in range(21)] + [32.0, 64.0]  # 0.125, 0.25, 0.5 .. 16, 32, 64
#: the coarsest rate an allocation may take: rcq's least samples_per_voxel (0.5, a step of 2h), and below it
FLOORS = (0.5, 0.125)
CHUNK = 1 << 21  # samples per NumPy pass


def camera_rays(scene, res: int):
    """(o, d) float64 (res^2, 3): the first sensor's rays through the pixel centres (row-major)."""
    import mitsuba as mi

    y, x = np.mgrid[0:res, 0:res]
    uv = mi.Point2f((x.ravel() + 0.5) / res, (y.ravel() + 0.5) / res)
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, uv, mi.Point2f(0.5, 0.5))
    return np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T


def block_walk(grid, a, b, t0, t1, active):
    """The chords of :func:`rcq.march.march_ref.block_terms_ref`'s walk, densely: ``(t_in, t_out, blk)``, each
    (N, S), blk the flat block index (-1 for no chord). Consecutive chords of a ray tile [t0, t1]."""
    from rcq.march.skip import BLOCK

    res = np.array(grid.resolution, np.float64)
    nb = np.ceil(res / BLOCK).astype(np.int64)  # (BX, BY, BZ)
    with np.errstate(divide="ignore"):
        inv = np.where(b != 0.0, 1.0 / np.where(b != 0.0, b, 1.0), 0.0)
        nudge = 0.25 / np.max(np.abs(b) * res, axis=1)
    t = t0.copy()
    live = active & (t < t1)
    tin, tout, blks = [], [], []
    while live.any():
        p = a + b * np.minimum(t + nudge, t1)[:, None]
        blk = np.clip(np.floor(np.nan_to_num(p * res / BLOCK, nan=0.0)), 0, nb - 1)
        plane = np.minimum((blk + (b > 0)) * (BLOCK / res), 1.0)
        t_axis = np.where(b != 0.0, (plane - a) * inv, np.inf)
        t_exit = np.minimum(np.maximum(t_axis.min(axis=1), t + nudge), t1)
        bi = blk.astype(np.int64)
        flat = (bi[:, 2] * nb[1] + bi[:, 1]) * nb[0] + bi[:, 0]
        tin.append(np.where(live, t, 0.0))
        tout.append(np.where(live, t_exit, 0.0))
        blks.append(np.where(live, flat, -1))
        t = np.where(live, t_exit, t)
        live &= t < t1
    return np.stack(tin, 1), np.stack(tout, 1), np.stack(blks, 1)


def block_max_alpha(grid, opts):
    """Per flat block, the TF's largest opacity over the block's data range (:func:`rcq.march.skip.data_bounds`,
    with block_rates' margin): alpha is linear between the TF's nodes, so the largest of its values at the
    range's ends and at the nodes inside."""
    from rcq.march import adaptive as ad
    from rcq.march.skip import data_bounds

    stored = grid.lookup.stored if grid.lookup is not None else (lambda v: np.asarray(v, np.float64))
    mn, mx = (np.asarray(stored(m), np.float64) for m in data_bounds(grid))
    margin = 5e-7 * np.maximum(np.abs(mx), np.abs(mn)) + 1e-12
    mn, mx = mn - margin, mx + margin
    x, left, right, _, _ = ad._tf_pieces(opts.tf, float(mx.max()))
    col = np.maximum(left[:, 3], right[:, 3])
    out = np.maximum(np.interp(mn, x, col), np.interp(mx, x, col))
    for q in range(len(x)):
        inside = (mn <= x[q]) & (x[q] <= mx)
        out = np.where(inside, np.maximum(out, col[q]), out)
    return out.reshape(-1)


def block_tables(grid, opts, a, b, ray, t_in, t_out, rates):
    """(M, K, 4) float64: per chord (ray index ``ray``, [t_in, t_out]) and rate f_k, the chord's composite
    ``(C_r, C_g, C_b, T)`` with ``n = ceil(L f_k / h)`` midpoint segments; and (M, K) int64 n."""
    from rcq.volume.grid import lookup_ref

    data = grid.stored_data()
    h = grid.voxel_length
    u = opts.opacity_unit(h)
    L = t_out - t_in
    M = L.shape[0]
    out = np.zeros((M, len(rates), 4))
    counts = np.zeros((M, len(rates)), np.int64)
    for k, f in enumerate(rates):
        n = np.maximum(np.ceil(L * f / h * (1.0 - 1e-12)), 1).astype(np.int64)
        counts[:, k] = n
        seg = L / n
        ends = np.cumsum(n)
        starts = ends - n
        lo = 0
        while lo < M:  # chords in chunks of about CHUNK samples
            hi = int(np.searchsorted(ends, starts[lo] + CHUNK, side="right"))
            hi = max(hi, lo + 1)
            nn = n[lo:hi]
            pid = np.repeat(np.arange(lo, hi), nn)
            off = np.repeat(starts[lo:hi] - starts[lo], nn)
            i = np.arange(pid.shape[0]) - off
            t = t_in[pid] + (i + 0.5) * seg[pid]
            r = ray[pid]
            p = a[r] + b[r] * t[:, None]
            v = lookup_ref(data, p, grid.wrap, grid.filter)
            rgb, alpha = opts.tf.eval_ref(v)
            weigh = seg[pid] if opts.opacity_correction else h
            tau = -np.log1p(-np.minimum(alpha, 1.0 - 1e-15)) * (weigh / u)
            cum = np.cumsum(tau)
            first = starts[lo:hi] - starts[lo]
            before = np.repeat(cum[first] - tau[first], nn)  # the cumulative depth before each chord
            Tin = np.exp(-(cum - tau - before))
            w = Tin * -np.expm1(-tau)
            out[lo:hi, k, :3] = np.add.reduceat(w[:, None] * rgb, first, axis=0)
            out[lo:hi, k, 3] = np.exp(-np.add.reduceat(tau, first))
            lo = hi
    return out, counts


def _choose(cost, E, loglam):
    """Per chord the rate minimising ``n + lambda E`` (E in units of 1e-3, about a quarter LSB)."""
    lam = np.exp(loglam)[:, None, None]
    return np.argmin(cost + lam * E * 1e3, axis=2)


def lagrange_levels(cost, E, budget, exact=None, iters: int = 30, return_lambda: bool = False):
    """The per-block oracle's rule: ``cost`` and ``E`` (N rays, S chords, K rates), per chord its samples and
    its share of the error at each rate; per ray the least lambda (bisection on log lambda in [-30, 40]) for
    which the rates minimising ``n + lambda E`` meet ``budget`` (N,): ``sum E <= budget``, or with ``exact``
    (levels -> per-ray error) that error. Returns the (N, S) rates (and log lambda). The equal-marginal
    optimum of the knapsack: the greedy that takes the chord with the most error removed per sample added
    stops at the same points."""
    N = cost.shape[0]
    lo, hi = np.full(N, -30.0), np.full(N, 40.0)  # log lambda; larger: finer
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lv = _choose(cost, E, mid)
        if exact is None:
            good = np.take_along_axis(E, lv[..., None], 2)[..., 0].sum(1) <= budget
        else:
            good = exact(lv) <= budget
        hi, lo = np.where(good, mid, hi), np.where(good, lo, mid)
    lv = _choose(cost, E, hi)
    return (lv, hi) if return_lambda else lv


def composite(tab_sel, slot_ok, bg):
    """Front to back over the slots: (N, S, 4) chosen pairs -> (N, 3) pixel C + T bg."""
    N, S, _ = tab_sel.shape
    C = np.zeros((N, 3))
    T = np.ones(N)
    for s in range(S):
        ok = slot_ok[:, s]
        C += np.where(ok[:, None], T[:, None] * tab_sel[:, s, :3], 0.0)
        T = np.where(ok, T * tab_sel[:, s, 3], T)
    return C + T[:, None] * bg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--scenes", default="demo,mni,ct")
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-rcq", action="store_true", help="skip rcq's own uniform search")
    ap.add_argument("--floors", default=",".join(f"{f:g}" for f in FLOORS), help="the floors to allocate under")
    ap.add_argument("--check", action="store_true",
                    help="also march_ref at f = 64 (rcq's layout, no termination) against the anchored reference")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    from error_target import scenes

    rows = []
    for name, scene in scenes(args.res):
        if name in args.scenes.split(","):
            rows.extend(run_scene(name, scene, args.res, not args.no_rcq, args.check,
                                  tuple(float(f) for f in args.floors.split(","))))
    if args.json:
        save_json(args.json, {"machine": machine(), "rev": git_rev(), "res": args.res, "rates": RATES, "rows": rows})
    return 0


def background(scene) -> np.ndarray:
    """The constant environment's radiance (the scenes' only background)."""
    import mitsuba as mi

    env = scene.environment()
    if env is None:
        return np.zeros(3)
    p = mi.traverse(env)
    key = [k for k in p.keys() if k.endswith("value")][0]
    return np.array(p[key], np.float64).reshape(-1)[:3] * np.ones(3)


def rcq_uniform(scene, targets):
    """rcq's cheapest uniform f per target (error_target.py's bisection against its f = 64 render) and its
    samples (the march's count)."""
    import drjit as dr

    from rcq.io.scene import render

    r = scene.integrator().renderer
    r.count_samples = True

    def shot(f):
        r.set_options(samples_per_voxel=f, error_target=0.0)
        img = np.array(render(scene, seed=1))[..., :3].astype(np.float64)
        return img, float(dr.sum(r.last_steps)[0])

    ref, _ = shot(64.0)
    errs = {}

    def uni(f):
        if f not in errs:
            img, n = shot(f)
            errs[f] = (float(np.abs(img - ref).max()), n)
        return errs[f]

    out = {}
    for eps in targets:
        tgt = eps * LSB
        lo, hi = math.log(0.5), math.log(64.0)
        if uni(0.5)[0] <= tgt:
            hi = lo
        for _ in range(8):
            if hi - lo < 1e-3:
                break
            mid = 0.5 * (lo + hi)
            if uni(round(math.exp(mid), 4))[0] <= tgt:
                hi = mid
            else:
                lo = mid
        f = round(math.exp(hi), 4)
        out[eps] = {"f": f, "max_lsb": uni(f)[0] / LSB, "msamples": uni(f)[1] / 1e6}
    return out


def run_scene(name, scene, res, with_rcq, check=False, floors=FLOORS):
    import sys

    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from per_block_steps import block_steps

    from rcq.march.adaptive import F_MAX, block_rates
    from rcq.march.intervals import unit_box_interval_ref

    t_start = time.perf_counter()
    r = scene.integrator().renderer
    r.set_options(samples_per_voxel=0.5, error_target=0.0)
    grid, opts = r.grid(scene), r.options
    h = grid.voxel_length
    bg = background(scene)
    o, d = camera_rays(scene, res)
    Mx = np.asarray(grid.to_local, np.float64)
    a, b = o @ Mx[:3, :3].T + Mx[:3, 3], d @ Mx[:3, :3].T
    hit, t_near, t_far = unit_box_interval_ref(a, b)
    t0, t1 = np.maximum(t_near, 0.0), t_far
    on = hit & (t1 > t0)
    t0, t1 = np.where(on, t0, 0.0), np.where(on, t1, 0.0)
    tin, tout, blk = block_walk(grid, a, b, t0, t1, on)
    N, S = blk.shape
    amax = block_max_alpha(grid, opts)
    occ = (blk >= 0) & (amax[np.maximum(blk, 0)] > 0.0)  # chords that can see anything
    ri, si = np.nonzero(occ)
    tab, cnt = block_tables(grid, opts, a, b, ri, tin[ri, si], tout[ri, si], RATES)
    K = len(RATES)
    dense = np.zeros((N, S, K, 4), np.float32)  # float32: 6e-8 of a colour, far under 0.25 LSB
    dense[..., 3] = 1.0
    dense[ri, si] = tab
    del tab
    n_dense = np.zeros((N, S, K), np.float32)
    n_dense[ri, si] = cnt
    t_tab = time.perf_counter() - t_start
    # the reference: every block at f = 64; transmittance in front of each slot and radiance behind it
    ref_tab = dense[:, :, K - 1].astype(np.float64)
    T_front = np.ones((N, S))
    T = np.ones(N)
    for s in range(S):
        T_front[:, s] = T
        T = T * np.where(occ[:, s], ref_tab[:, s, 3], 1.0)
    R_after = np.zeros((N, S, 3))
    R = np.broadcast_to(bg, (N, 3)).copy()
    for s in range(S - 1, -1, -1):
        R_after[:, s] = R
        R = np.where(occ[:, s, None], ref_tab[:, s, :3] + ref_tab[:, s, 3:4] * R, R)
    ref = composite(ref_tab, occ, bg)
    if check:
        from rcq.march.march_ref import march_ref

        C64, T64 = march_ref(grid, opts.with_(samples_per_voxel=64.0, termination=0.0), o, d)
        gap = np.abs(C64 + T64[:, None] * bg - ref).max() / LSB
        print(f"{name}: anchored f = 64 against march_ref f = 64: max {gap:.4f} LSB", flush=True)
    # cost: skipped (empty) chords cost nothing; nor those behind the reference's termination point
    live = occ & (T_front >= opts.termination)
    cost = np.where(live[..., None], n_dense, np.float32(0.0))  # (N, S, K)
    # each chord's first-order share of the pixel's error, per rate (largest channel)
    share = np.zeros((N, S, K), np.float32)
    for lo in range(0, N, 4096):  # in pieces of rays: (N, S, K, 3) temporaries at 256^2 are gigabytes
        sl = slice(lo, lo + 4096)
        dC = dense[sl, :, :, :3] - ref_tab[sl, :, None, :3].astype(np.float32)
        dT = dense[sl, :, :, 3] - ref_tab[sl, :, None, 3].astype(np.float32)
        part = np.abs(T_front[sl, :, None, None].astype(np.float32)
                      * (dC + dT[..., None] * R_after[sl, :, None, :].astype(np.float32))).max(-1)
        share[sl] = np.where(occ[sl, :, None], part, np.float32(0.0))
    del dC, dT, part
    envelope = np.flip(np.maximum.accumulate(np.flip(share, 2), 2), 2)  # the largest over every finer rate
    idx_n = np.arange(N)[:, None]
    idx_s = np.arange(S)[None, :]

    out = []
    rcq_u = rcq_uniform(scene, TARGETS) if with_rcq else {}
    L_all = np.where(blk >= 0, tout - tin, 0.0)
    dense_all, cost_all, share_all, envelope_all = dense, cost, share, envelope
    for floor in floors:
        k0 = RATES.index(floor)
        rates_v = RATES[k0:]
        K = len(rates_v)
        dense, cost, share, envelope = (x[:, :, k0:] for x in (dense_all, cost_all, share_all, envelope_all))
        # the continuous count, L f / h a chord (what a layout not cut at the faces takes on average; the errors
        # stay the anchored layout's, whose segments are no longer: in the allocation's favour again)
        cost_c = np.where(live[..., None], (L_all[..., None] * (np.array(rates_v) / h)).astype(np.float32),
                          np.float32(0.0))
        costs = {"n": cost, "cont": cost_c}

        def pick(levels, dense=dense, costs=costs):
            """(N, S) level per chord -> (pixel (N, 3), {count kind: samples})."""
            sel = dense[idx_n, idx_s, levels]
            return composite(sel.astype(np.float64), occ, bg), {
                c: float(arr[idx_n, idx_s, levels].sum(dtype=np.float64)) for c, arr in costs.items()}

        def err_of(img):
            return np.abs(img - ref).max(axis=-1)  # per pixel

        def rmse(img):
            return float(np.sqrt(np.mean((img - ref) ** 2))) / LSB

        # uniform levels (anchored)
        uni = [pick(np.full((N, S), k, np.int64)) for k in range(K)]
        uerr = np.array([err_of(img) for img, _ in uni])  # (K, N)
        # the strict bound's per-block terms along the same chords
        rates_b = block_rates(grid, opts, behind=float(bg.max())).reshape(-1, 5)
        rr = rates_b[np.maximum(blk, 0)]
        L = L_all
        tau_b = np.cumsum(rr[..., 4] * L, axis=1) - rr[..., 4] * L
        w = np.where((blk >= 0) & (L > 0.0), np.exp(-tau_b), 0.0)
        A = w * (rr[..., 0] * L + rr[..., 1])
        B = w * (rr[..., 2] * L + rr[..., 3])
        lmin, lmax = h / F_MAX, h / floor
        steps_of = np.array([h / f for f in rates_v])

        def level_of(step, steps_of=steps_of, K=K):  # the cheapest rate whose step is no longer than ``step``
            return np.clip(np.searchsorted(-steps_of, -step, side="left"), 0, K - 1)

        for eps in TARGETS:
            tgt = eps * LSB
            ku = next((k for k in range(K) if uerr[k].max() <= tgt), K - 1)
            # per-ray oracle (robust)
            ok = uerr <= tgt
            tail = np.flip(np.logical_and.accumulate(np.flip(ok, 0), 0), 0)
            kr = np.where(tail.any(0), np.argmax(tail, 0), K - 1)
            per_ray_img, per_ray_n = pick(np.broadcast_to(kr[:, None], (N, S)))
            # strict shape x c
            with np.errstate(divide="ignore", invalid="ignore"):
                l_strict = block_steps(np.where(A + B > 0, L, 0.0), np.where(A + B > 0, A, 0.0),
                                       np.where(A + B > 0, B, 0.0), tgt, 0.0, np.inf)
            best_c = None
            lo_c, hi_c = -12.0, 12.0  # log c
            for _ in range(30):
                mid = 0.5 * (lo_c + hi_c)
                lv = level_of(np.clip(np.exp(mid) * l_strict, lmin, lmax))
                img, n = pick(lv)
                if err_of(img).max() <= tgt:
                    lo_c, best_c = mid, {"c": math.exp(mid), "max_lsb": float(err_of(img).max()) / LSB,
                                         "rmse_lsb": rmse(img), "msamples": {c: v / 1e6 for c, v in n.items()}}
                else:
                    hi_c = mid
            # per-block oracles (Lagrange on n + lambda E, lambda per ray), for either count
            lag = {}
            for kind, E in (("robust", envelope), ("any", share)):
                for ck, carr in costs.items():
                    exact = None if kind == "robust" else (lambda lv: err_of(pick(lv)[0]))
                    lv, hi_l = lagrange_levels(carr, E, np.full(N, tgt), exact=exact, return_lambda=True)
                    img, n = pick(lv)
                    e = err_of(img)
                    raised = 0
                    # first order let these pixels over: finer for them (lambda x e^2 a round: from the bisection's
                    # least, e^-30, the finest rates are reached within the 60 rounds; e^0.5 a round was not enough)
                    while (e > tgt).any() and raised < 60:
                        hi_l = np.where(e > tgt, hi_l + 2.0, hi_l)
                        lv = _choose(carr, E, hi_l)
                        img, n = pick(lv)
                        e = err_of(img)
                        raised += 1
                    lag[f"{kind}_{ck}"] = {"msamples": n[ck] / 1e6, "max_lsb": float(e.max()) / LSB,
                                           "rmse_lsb": rmse(img), "raised": raised,
                                           "mean_f": float(n["cont"] / max(cost_c[..., 0].sum(dtype=np.float64), 1.0)
                                                           * rates_v[0])}
            un = uni[ku][1]
            row = {"scene": name, "res": res, "floor": floor, "target_lsb": eps,
                   "uniform": {"f": rates_v[ku], "msamples": {c: v / 1e6 for c, v in un.items()},
                               "max_lsb": float(uerr[ku].max()) / LSB, "rmse_lsb": rmse(uni[ku][0])},
                   "per_ray_oracle": {"msamples": {c: v / 1e6 for c, v in per_ray_n.items()},
                                      "max_lsb": float(err_of(per_ray_img).max()) / LSB},
                   "strict_shape": best_c, "per_block": lag, "rcq_uniform": rcq_u.get(eps)}
            out.append(row)
            ru = row["rcq_uniform"]
            for ck in costs:
                u0 = un[ck] / 1e6
                sc = "none" if best_c is None else f"x{u0 / best_c['msamples'][ck]:.2f} (c={best_c['c']:.3g})"
                rb, ra = lag[f"robust_{ck}"], lag[f"any_{ck}"]
                print(f"{name:5s} {res} {eps:5.2f} LSB f>={floor:g} [{ck:4s}]: uniform f={rates_v[ku]:.3g} {u0:.3f} M "
                      f"(max {uerr[ku].max() / LSB:.2f}) | per ray x{u0 / (per_ray_n[ck] / 1e6):.2f} | strict shape "
                      f"{sc}"
                      f" | per block robust x{u0 / rb['msamples']:.2f} (max {rb['max_lsb']:.2f}, rmse "
                      f"{rb['rmse_lsb']:.3f}, mean f {rb['mean_f']:.2f}) any x{u0 / ra['msamples']:.2f}"
                      + ("" if ru is None else f" | rcq uniform f={ru['f']:.3g} {ru['msamples']:.3f} M"), flush=True)
    print(f"{name}: tables {t_tab:.0f} s, all {time.perf_counter() - t_start:.0f} s; chords {len(ri)} of {N * S}",
          flush=True)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
