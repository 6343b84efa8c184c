r"""Exact references for absorption-only scenes, in float64.

Along a ray :math:`u(t) = a + t\,b` (unit-cube coordinates), the
``gridvolume`` interpolant is trilinear between the planes of voxel centres
:math:`u_k = (i + \tfrac12)/N_k` and constant in each axis beyond the first
and last centre (clamping). Between consecutive crossings of those planes it
is a product of three affine functions of t, a cubic; two-point
Gauss-Legendre quadrature integrates cubics exactly. So

.. math::

    \tau = s \int_{t_0}^{t_1} \sigma_t(u(t))\,dt
         = s \sum_j \frac{\ell_j}{2}\big(\sigma(t_j^-) + \sigma(t_j^+)\big),
    \qquad t_j^\pm = m_j \pm \frac{\ell_j}{2\sqrt3},

over the pieces j (midpoint :math:`m_j`, length :math:`\ell_j`), is exact up
to float64 rounding: no sampling error at all. (Dr.Jit's
``drjit.dda.integrate`` computes the same integral, but over an
interpolant whose values sit at grid *points*; gridvolume's sit at cell
*centres*, with clamping, so the planes here are shifted by half a voxel and
the clamped border pieces are added.)
"""

from __future__ import annotations

import numpy as np

from rcq.march.intervals import unit_box_interval_ref
from rcq.volume.grid import Grid, trilinear_ref

_G = 1.0 / np.sqrt(3.0)


def _rays(o, d):
    """``o``, ``d`` as float64 (N, 3) arrays of one length: a camera whose rays share one origin or one
    direction (an orthographic one: Dr.Jit keeps ``ray.d`` as one value) gives a (1, 3) array for it."""
    return np.broadcast_arrays(np.atleast_2d(np.asarray(o, dtype=np.float64)),
                               np.atleast_2d(np.asarray(d, dtype=np.float64)))


def _local_interval(grid: Grid, o, d, maxt):
    """Rays in the unit-cube frame and their [t0, t1] in the box (t0 = t1 on a miss)."""
    o, d = _rays(o, d)
    M = grid.to_local
    a = o @ M[:3, :3].T + M[:3, 3]
    b = d @ M[:3, :3].T
    hit, tn, tf = unit_box_interval_ref(a, b)
    t0 = np.where(hit, np.maximum(tn, 0.0), 0.0)
    t1 = np.maximum(np.where(hit, np.minimum(tf, maxt), 0.0), t0)
    return a, b, t0, t1


def optical_depth_exact(grid: Grid, o: np.ndarray, d: np.ndarray, maxt=np.inf) -> np.ndarray:
    """tau = scale * integral of sigma_t along rays o + t d (N, 3), world units, float64, over the grid's box."""
    a, b, t0, t1 = _local_interval(grid, o, d, maxt)
    return _integrate(grid, a, b, t0, t1)


def optical_depth_exact_between(grid: Grid, o: np.ndarray, d: np.ndarray, t0: np.ndarray,
                                t1: np.ndarray) -> np.ndarray:
    """tau = scale * integral of sigma_t along rays o + t d from t0 to t1 (N,; nothing where t1 <= t0 or
    either is not finite), float64: the pieces of a medium whose shape is not the grid's box. The world
    ray's t is the unit-cube frame's (``to_local`` is affine), and beyond the box the clamped interpolant
    is constant along the axes it clamps, so the same breaks at the centre planes keep every piece a
    cubic: still exact."""
    o, d = _rays(o, d)
    M = grid.to_local
    a = o @ M[:3, :3].T + M[:3, 3]
    b = d @ M[:3, :3].T
    t0 = np.asarray(t0, dtype=np.float64)
    t1 = np.asarray(t1, dtype=np.float64)
    ok = np.isfinite(t0) & np.isfinite(t1) & (t1 > t0)
    t0 = np.where(ok, t0, 0.0)
    return _integrate(grid, a, b, t0, np.where(ok, t1, 0.0))


#: rays x crossings integrated at a time: each ray's breaks (X + Y + Z + 2 of them) make float64 arrays of
#: that many points (and three coordinates each) in the trilinear lookup, so all rays at once took memory
#: in proportion to rays x resolution (a 48^2 image of 4 spp on a 256^3 grid peaked at 1.8 GiB). 32 Ki since
#: review110 (256 Ki before): the lookup's temporaries stay in cache, 1.0 to 1.8 s against 2.6 to 3.3 s for
#: absorb.xml's 48^2 x 4 rays under load, the same bits (each ray's sum its own)
_CHUNK_POINTS = 1 << 15


def _integrate(grid: Grid, a, b, t0, t1) -> np.ndarray:
    """The sum of Gauss-Legendre pairs between the centre-plane crossings (module docstring), a chunk of
    rays at a time (:data:`_CHUNK_POINTS`; each ray's sum is its own, so the chunks change no bit)."""
    data = grid.data  # trilinear_ref reads the corners in float64: no float64 copy of the grid (1 GiB at 512^3)
    per_ray = 2 + int(sum(grid.resolution))
    step = max(1, _CHUNK_POINTS // per_ray)
    n = a.shape[0]
    if n <= step:
        return grid.scale * _integrate_rays(grid, data, a, b, t0, t1)
    tau = np.empty(n)
    for s in range(0, n, step):
        e = s + step
        tau[s:e] = _integrate_rays(grid, data, a[s:e], b[s:e], t0[s:e], t1[s:e])
    return grid.scale * tau


def _integrate_rays(grid: Grid, data, a, b, t0, t1) -> np.ndarray:
    """:func:`_integrate` of these rays, without the scale."""
    breaks = [t0[:, None], t1[:, None]]
    for k, n in enumerate(grid.resolution):
        centres = (np.arange(n) + 0.5) / n
        with np.errstate(divide="ignore", invalid="ignore"):
            tk = (centres[None, :] - a[:, k : k + 1]) / b[:, k : k + 1]
        tk = np.where(np.isfinite(tk), tk, t0[:, None])
        breaks.append(np.clip(tk, t0[:, None], t1[:, None]))
    t = np.sort(np.concatenate(breaks, axis=1), axis=1)
    length = np.diff(t, axis=1)
    mid = 0.5 * (t[:, 1:] + t[:, :-1])
    tau = np.zeros(a.shape[0])
    for sign in (-1.0, 1.0):
        tg = mid + sign * _G * 0.5 * length
        p = a[:, None, :] + tg[..., None] * b[:, None, :]
        sigma = np.maximum(trilinear_ref(data, p), 0.0)
        tau += np.sum(0.5 * length * sigma, axis=1)
    return tau


def optical_depth_brute(grid: Grid, o, d, steps: int = 20000, maxt=np.inf) -> np.ndarray:
    """Midpoint rule with many steps: the brute-force check of the exact one."""
    a, b, t0, t1 = _local_interval(grid, o, d, maxt)
    tau = np.zeros(a.shape[0])
    dt = (t1 - t0) / steps
    data = grid.data  # trilinear_ref reads the corners in float64: no float64 copy of the grid (1 GiB at 512^3)
    for s in range(0, steps, 1000):
        ts = t0[:, None] + (np.arange(s, min(s + 1000, steps))[None, :] + 0.5) * dt[:, None]
        p = a[:, None, :] + ts[..., None] * b[:, None, :]
        tau += np.sum(np.maximum(trilinear_ref(data, p), 0.0), axis=1) * dt
    return grid.scale * tau
