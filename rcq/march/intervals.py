"""Where a ray is inside the grid's box: the slab test in the unit-cube frame, and its float64 twin."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def unit_box_interval(a, b):
    """Slab test of the rays ``a + t b`` against the unit cube [0, 1]^3.

    Returns ``(hit, t_near, t_far)``. An axis with ``b_i == 0`` admits every
    t when ``0 <= a_i <= 1`` and none otherwise (Mitsuba 3.9.1's
    ``BoundingBox3f.ray_intersect`` reports hits there for the y and z axes).
    """
    t_near = mi.Float(-dr.inf)
    t_far = mi.Float(dr.inf)
    for i in range(3):
        ai, bi = a[i], b[i]
        flat = bi == 0.0
        inv = dr.rcp(dr.select(flat, 1.0, bi))
        t_a, t_b = -ai * inv, (1.0 - ai) * inv
        inside = (ai >= 0.0) & (ai <= 1.0)
        lo = dr.select(flat, dr.select(inside, -dr.inf, dr.inf), dr.minimum(t_a, t_b))
        hi = dr.select(flat, dr.select(inside, dr.inf, -dr.inf), dr.maximum(t_a, t_b))
        t_near = dr.maximum(t_near, lo)
        t_far = dr.minimum(t_far, hi)
    return t_near <= t_far, t_near, t_far


def local_ray(to_local: np.ndarray, o, d):
    """The rays ``o + t d`` in the unit-cube frame ``(a, b)`` and their box interval ``(hit, t_near, t_far)``.

    t is the same parameter in both frames (the map is affine).
    """
    M = mi.Transform4f(np.asarray(to_local, dtype=np.float32).tolist())
    a = M @ mi.Point3f(o)
    b = M @ mi.Vector3f(d)
    hit, t_near, t_far = unit_box_interval(a, b)
    return a, b, hit, t_near, t_far


def unit_box_interval_ref(a: np.ndarray, b: np.ndarray):
    """float64 twin of :func:`unit_box_interval` for rays (N, 3)."""
    t_near = np.full(a.shape[0], -np.inf)
    t_far = np.full(a.shape[0], np.inf)
    for i in range(3):
        ai, bi = a[:, i], b[:, i]
        flat = bi == 0
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = -ai / bi, (1 - ai) / bi
        inside = (ai >= 0) & (ai <= 1)
        lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
        hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
        t_near, t_far = np.maximum(t_near, lo), np.minimum(t_far, hi)
    return t_near <= t_far, t_near, t_far
