"""float64 NumPy twin of :func:`rcq.march.march.march`.

Written as plainly as possible: the same segments (:mod:`rcq.march.segments`,
in float64), the same lookup conventions (:func:`~rcq.volume.grid.lookup_ref`: the
gridvolume's filter and wrap mode),
the same classification (``tf.eval_ref``), compositing with exact
``log1p``/``expm1`` and a running float64 transmittance.
"""

from __future__ import annotations

import numpy as np

from rcq.march import segments
from rcq.march.intervals import unit_box_interval_ref
from rcq.options import RaycastOptions
from rcq.volume.classify import classify_shade_ref, classify_voxels_ref
from rcq.volume.gradient import gradient_ref
from rcq.volume.grid import Grid, lookup_ref


def march_ref(grid: Grid, opts: RaycastOptions, o, d, maxt=np.inf, lights=(), view=(0.0, 0.0, 1.0), source=None):
    """Composite along rays; returns ``(C (N, 3) or None, T (N,))`` in float64.

    Args:
        grid: the volume (data, to_local, voxel length, scale).
        o, d: (N, 3) world-space ray origins and unit directions.
        lights, view: as for :func:`rcq.renderer.make_plan`.
        source: physical mode's single-scattering source ``J(x, wi)`` (float64, (N, 3)), e.g.
            :func:`rcq.march.scatter_ref.source_ref`; None: absorption only.
    """
    data, to_local, voxel_length, scale = grid.stored_data(), grid.to_local, grid.voxel_length, grid.scale
    o = np.asarray(o, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    M = np.asarray(to_local, dtype=np.float64)
    a = o @ M[:3, :3].T + M[:3, 3]
    b = d @ M[:3, :3].T
    hit, t_near, t_far = unit_box_interval_ref(a, b)
    t0 = np.maximum(t_near, 0.0)
    t1 = np.minimum(t_far, maxt)
    active = hit & (t1 > t0)
    dt = voxel_length / opts.samples_per_voxel
    if opts.error_target > 0.0:
        dt = adaptive_step_ref(grid, opts, a, b, np.where(active, t0, 0.0), np.where(active, t1, 0.0), active)
    n = np.where(active, segments.count(np.where(active, t0, 0.0), np.where(active, t1, 0.0), dt, xp=segments.NUMPY),
                 0).astype(np.int64)
    N = o.shape[0]
    C = np.zeros((N, 3))
    T = np.ones(N)
    tau_acc = np.zeros(N)
    tau_stop = -np.log(opts.termination) if opts.termination > 0 else np.inf
    live = n > 0
    rgba = None
    if opts.tf is not None and opts.order == "pre":
        rgba = classify_voxels_ref(grid, opts, lights, view)
    for i in range(int(n.max(initial=0))):
        s, e = segments.bounds(float(i), t0, t1, dt, n, xp=segments.NUMPY)
        length = e - s
        p = a + b * (0.5 * (s + e))[:, None]
        # opacity_correction=false: every sample weighs one voxel length h (one TF opacity), as the kernel's
        weigh = length if opts.opacity_correction else voxel_length
        if opts.tf is None:
            tau = np.maximum(lookup_ref(data, p, grid.wrap, grid.filter), 0.0) * scale * weigh
        else:
            if rgba is None:
                rgb, alpha = _post_ref(grid, opts, p, o + d * (0.5 * (s + e))[:, None], -d, lights)
            else:
                rgb, alpha = goss_or_trilinear_ref(rgba, p, opts.interpolation, grid.wrap, grid.filter)
            # a zero length has no opacity, as the kernel's TAU_MAX * 0 (here inf * 0 was NaN, masked below but
            # warned of: 'invalid value encountered in multiply', review56)
            with np.errstate(divide="ignore", invalid="ignore"):
                tau = np.where(weigh > 0.0, -np.log1p(-alpha) * (weigh / opts.opacity_unit(voxel_length)), 0.0)
            tau = np.where(live, tau, 0.0)
            C += (T * -np.expm1(-tau))[:, None] * rgb
        tau = np.where(live, tau, 0.0)  # rays that are done (or missed) add nothing
        if opts.tf is None and source is not None:
            C += (T * -np.expm1(-tau))[:, None] * source(o + d * (0.5 * (s + e))[:, None], -d)
        T = T * np.exp(-tau)
        tau_acc = tau_acc + tau
        live = live & (i + 1 < n) & (tau_acc < tau_stop)
    return (None if opts.tf is None and source is None else C), T


def adaptive_step_ref(grid: Grid, opts: RaycastOptions, a, b, t0, t1, active, behind: float = 0.0):
    """Each ray's step under ``error_target``, in float64, by a block walk of its own.

    The rule of :func:`rcq.march.skip.occupied_interval` (the block a quarter
    of the shortest voxel crossing past t, left at its nearest exit plane)
    summing the bound of :func:`rcq.march.adaptive.block_rates`, weighted by
    the largest transmittance (:func:`bound_sums_ref`), and solved for the
    step as its docstring says.
    """
    from rcq.march.adaptive import F_MAX

    A, B = bound_sums_ref(grid, opts, a, b, t0, t1, active, behind)
    eps, h = opts.error_target, grid.voxel_length
    with np.errstate(divide="ignore"):
        step = 2.0 * eps / (B + np.sqrt(B * B + 4.0 * eps * A))
    return np.clip(step, h / F_MAX, h / opts.samples_per_voxel)


def bound_sums_ref(grid: Grid, opts: RaycastOptions, a, b, t0, t1, active, behind: float = 0.0):
    """``(A, B)`` per ray: the error bound is ``A l^2 + B l`` at step l (float64 block walk)."""
    N = a.shape[0]
    A, B = np.zeros(N), np.zeros(N)
    for L, w, r in block_terms_ref(grid, opts, a, b, t0, t1, active, behind):
        A += w * (r[:, 0] * L + r[:, 1])
        B += w * (r[:, 2] * L + r[:, 3])
    return A, B


def block_terms_ref(grid: Grid, opts: RaycastOptions, a, b, t0, t1, active, behind: float = 0.0):
    """The float64 block walk of :func:`bound_sums_ref`, one block of each ray at a time: yields
    ``(L, w, r)``, the length each ray runs in its current block, the largest transmittance it can have
    there (0 for a ray that is done, or for a sliver under an eighth of a voxel) and the block's
    :func:`rcq.march.adaptive.block_rates` row, (N,), (N,) and (N, 5) arrays."""
    from rcq.march.adaptive import block_rates
    from rcq.march.skip import BLOCK

    rates = block_rates(grid, opts, behind=behind)  # (BZ, BY, BX, 5): the bound's inputs, like the TF
    res = np.array(grid.resolution, np.float64)
    nb = np.array(rates.shape[2::-1])  # (BX, BY, BZ)
    N = a.shape[0]
    with np.errstate(divide="ignore"):
        inv = np.where(b != 0.0, 1.0 / np.where(b != 0.0, b, 1.0), 0.0)
        nudge = 0.25 / np.max(np.abs(b) * res, axis=1)
    t = t0.copy()
    tau = np.zeros(N)
    live = active & (t < t1)
    while live.any():
        p = a + b * np.minimum(t + nudge, t1)[:, None]
        blk = np.clip(np.floor(np.nan_to_num(p * res / BLOCK, nan=0.0)), 0, nb - 1)
        plane = np.minimum((blk + (b > 0)) * (BLOCK / res), 1.0)
        t_axis = np.where(b != 0.0, (plane - a) * inv, np.inf)
        t_exit = np.maximum(t_axis.min(axis=1), t + nudge)
        L = np.where(live, np.minimum(t_exit, t1) - t, 0.0)
        bx, by, bz = blk.astype(np.int64).T
        r = rates[bz, by, bx]
        w = np.where(live & (L > 0.5 * nudge), np.exp(-tau), 0.0)  # no sliver under an eighth of a voxel
        yield L, w, r
        tau = np.where(live, tau + r[:, 4] * L, tau)
        t = np.where(live, t_exit, t)
        live &= t < t1


def goss_or_trilinear_ref(rgba: np.ndarray, p: np.ndarray, interpolation: str, wrap: str = "clamp",
                          filter: str = "trilinear"):
    """float64 resampling of a pre-classified grid at unit-cube points p (beyond the box as ``wrap``).

    ``trilinear``: each channel interpolated. ``goss``: ``rgba`` holds the
    opacity-weighted colour; colour = sum w a c / sum w a, 0 where sum w a = 0.
    """
    ch = [lookup_ref(rgba[..., j], p, wrap, filter) for j in range(4)]
    alpha = ch[3]
    rgb = np.stack(ch[:3], axis=-1)
    if interpolation == "goss":
        with np.errstate(divide="ignore", invalid="ignore"):
            rgb = np.where(alpha[..., None] > 0, rgb / alpha[..., None], 0.0)
    return rgb, alpha


def _post_ref(grid: Grid, opts: RaycastOptions, p, x, V, lights):
    """float64 resample -> classify -> shade at unit-cube points p (world x)."""
    data = grid.stored_data()
    v = lookup_ref(data, p, grid.wrap, grid.filter)
    g = gradient_ref(data, p, grid.to_local[:3, :3], grid.wrap, grid.filter) if opts.needs_gradient else None
    return classify_shade_ref(grid, opts, v, g, V, x, lights)
