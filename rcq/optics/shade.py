r"""Gradients and Blinn-Phong shading of classified samples.

Gradient: central differences of the trilinear field one voxel to either
side along each grid axis, :math:`\partial v/\partial u_k = (v(u + e_k/N_k) -
v(u - e_k/N_k))\,N_k/2` in unit-cube coordinates u, carried to world space by
the transpose of the world-to-unit-cube matrix A: :math:`\nabla_x v =
A^T \nabla_u v`. At a voxel centre the two lookups are the neighbouring voxel
values (clamped at the border), so the pre-classified gradient is the
classic grid central difference and both orders use one definition.

Shading (two-sided Blinn-Phong, Levoy 1988): with the unit normal
:math:`n = \pm\nabla v/|\nabla v|` turned towards the viewer :math:`V`,

.. math::

    c' = c \odot \Big(k_a + k_d \sum_i \max(0, n\cdot L_i)\,E_i\Big)
         + k_s \sum_i \max(0, n\cdot H_i)^{s} E_i, \qquad H_i = \frac{L_i + V}{|L_i + V|},

for lights i with unit direction :math:`L_i` towards the light and
irradiance :math:`E_i` (a ``directional`` emitter's irradiance, a ``point``
emitter's intensity over the squared distance). Where the gradient is zero
there is no normal: only the ambient term remains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError


@dataclass(frozen=True)
class Phong:
    """Blinn-Phong coefficients (ambient, diffuse, specular, shininess)."""

    ambient: float = 0.2
    diffuse: float = 0.7
    specular: float = 0.3
    shininess: float = 32.0

    def __post_init__(self):
        for name in ("ambient", "diffuse", "specular"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and 0 <= val <= 10):
                raise OptionError(f"raycast: '{name}' must lie in [0, 10] (got {val!r})")
        if not (math.isfinite(self.shininess) and 1 <= self.shininess <= 1e4):
            raise OptionError(f"raycast: 'shininess' must lie in [1, 10000] (got {self.shininess!r})")


@dataclass(frozen=True)
class Light:
    """A delta light: ``kind`` 'directional' (``vector``: direction of travel)
    or 'point' (``vector``: position), ``color``: irradiance or intensity."""

    kind: str
    vector: tuple
    color: tuple

    def at(self, x):
        """Dr.Jit: (unit direction towards the light, irradiance) at points x."""
        op = lambda t: dr.opaque(mi.Float, float(t))  # noqa: E731
        E = mi.Color3f(*(op(c) for c in self.color))
        if self.kind == "directional":
            L = -mi.Vector3f(*(op(c) for c in self.vector))
            return dr.normalize(L), E + 0.0 * x[0]
        delta = mi.Point3f(*(op(c) for c in self.vector)) - x
        r2 = dr.squared_norm(delta)
        return delta * dr.rsqrt(r2), E / r2

    def at_ref(self, x):
        x = np.asarray(x, dtype=np.float64)
        E = np.broadcast_to(np.asarray(self.color, dtype=np.float64), x.shape)
        if self.kind == "directional":
            L = -np.asarray(self.vector, dtype=np.float64)
            return np.broadcast_to(L / np.linalg.norm(L), x.shape), E
        delta = np.asarray(self.vector, dtype=np.float64) - x
        r2 = np.sum(delta * delta, axis=-1, keepdims=True)
        return delta / np.sqrt(r2), E / r2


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
    # grad_x = A^T grad_u
    g = mi.Vector3f(*(sum(A[k][j] * du[k] for k in range(3)) for j in range(3)))
    return (v, g) if with_value else g


def gradient_ref(data, u, A):
    """float64 twin of :func:`gradient` (``data`` (Z, Y, X), ``u`` (..., 3))."""
    from rcq.volume.grid import trilinear_ref

    Z, Y, X = data.shape
    res = (X, Y, Z)
    u = np.asarray(u, dtype=np.float64)
    du = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0 / res[k]
        du.append((trilinear_ref(data, u + e) - trilinear_ref(data, u - e)) * 0.5 * res[k])
    du = np.stack(du, axis=-1)
    return du @ np.asarray(A, dtype=np.float64)


def blinn_phong(c, g, V, x, lights, phong: Phong):
    """Dr.Jit: shaded colour of ``c`` with gradient g, view direction V, at x."""
    g2 = dr.squared_norm(g)
    has_n = g2 > 0.0
    n = g * dr.select(has_n, dr.rsqrt(dr.select(has_n, g2, 1.0)), 0.0)
    n = dr.select(dr.dot(n, V) < 0.0, -n, n)
    diffuse = dr.zeros(mi.Color3f, dr.width(g2))
    spec = dr.zeros(mi.Color3f, dr.width(g2))
    for light in lights:
        L, E = light.at(x)
        diffuse += dr.maximum(dr.dot(n, L), 0.0) * E
        if phong.specular > 0:
            H = dr.normalize(L + V)
            spec += dr.power(dr.maximum(dr.dot(n, H), 0.0), phong.shininess) * E
    out = c * (phong.ambient + phong.diffuse * diffuse)
    if phong.specular > 0:
        out += phong.specular * spec
    return out


def blinn_phong_ref(c, g, V, x, lights, phong: Phong):
    """float64 twin of :func:`blinn_phong`; arrays (..., 3)."""
    c, g, V, x = (np.asarray(a, dtype=np.float64) for a in (c, g, V, x))
    V = np.broadcast_to(V, g.shape)
    norm = np.linalg.norm(g, axis=-1, keepdims=True)
    n = np.where(norm > 0, g / np.where(norm > 0, norm, 1.0), 0.0)
    n = np.where(np.sum(n * V, axis=-1, keepdims=True) < 0, -n, n)
    diffuse = np.zeros_like(g)
    spec = np.zeros_like(g)
    for light in lights:
        L, E = light.at_ref(x)
        diffuse += np.maximum(np.sum(n * L, axis=-1, keepdims=True), 0.0) * E
        H = L + V
        H = H / np.linalg.norm(H, axis=-1, keepdims=True)
        spec += np.maximum(np.sum(n * H, axis=-1, keepdims=True), 0.0) ** phong.shininess * E
    return c * (phong.ambient + phong.diffuse * diffuse) + phong.specular * spec
