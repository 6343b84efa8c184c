r"""The data gradient for shading and 2D TFs.

Central differences of the trilinear field one voxel to either
side along each grid axis, :math:`\partial v/\partial u_k = (v(u + e_k/N_k) -
v(u - e_k/N_k))\,N_k/2` in unit-cube coordinates u, carried to world space by
the transpose of the world-to-unit-cube matrix A: :math:`\nabla_x v =
A^T \nabla_u v`. At a voxel centre the two lookups are the neighbouring voxel
values (clamped at the border), so the pre-classified gradient is the
classic grid central difference and both orders use one definition.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from rcq.volume.grid import lookup_ref


def gradient(tex, p, resolution, A, with_value: bool = False):
    """World-space gradient of the texture's first channel at unit-cube points p.

    ``resolution`` is (X, Y, Z); ``A`` the 3x3 world-to-unit-cube matrix
    (rows), as nested Python floats. A lookup with ``eval_gradient``
    (:class:`rcq.volume.lookup.DataLookup`) gives value and differences from
    one shared stencil; any other texture is looked up six times. With
    ``with_value``: ``(value, gradient)``.
    """
    if hasattr(tex, "eval_gradient"):
        v, du = tex.eval_gradient(p)
    else:
        v, du = None, []
        for k in range(3):
            off = [0.0, 0.0, 0.0]
            off[k] = 1.0 / resolution[k]
            e = mi.Vector3f(*off)
            du.append((tex.eval(p + e)[0] - tex.eval(p - e)[0]) * (0.5 * resolution[k]))
        if with_value:
            v = tex.eval(p)[0]
    g = world_gradient(du, A)
    return (v, g) if with_value else g


def world_gradient(du, A):
    """The world gradient :math:`A^T \nabla_u` of the unit-cube differences ``du`` (``A`` as in
    :func:`gradient`)."""
    return mi.Vector3f(*(sum(A[k][j] * du[k] for k in range(3)) for j in range(3)))


def gradient_ref(data, u, A, wrap: str = "clamp", filter: str = "trilinear"):
    """float64 twin of :func:`gradient` (``data`` (Z, Y, X), ``u`` (..., 3)), the lookups with the
    gridvolume's ``wrap`` and ``filter`` (nearest: differences of the neighbouring voxels)."""
    Z, Y, X = data.shape
    res = (X, Y, Z)
    u = np.asarray(u, dtype=np.float64)
    du = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0 / res[k]
        du.append((lookup_ref(data, u + e, wrap, filter) - lookup_ref(data, u - e, wrap, filter)) * 0.5 * res[k])
    du = np.stack(du, axis=-1)
    return du @ np.asarray(A, dtype=np.float64)
