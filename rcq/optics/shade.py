r"""Blinn-Phong shading of classified samples, and delta lights.

Two-sided Blinn-Phong shading (Levoy 1988) of a sample's colour c with the
data gradient g (:mod:`rcq.volume.gradient`): with the unit normal
:math:`n = \pm\nabla v/|\nabla v|` turned towards the viewer :math:`V`,

.. math::

    c' = c \odot \Big(k_a + k_d \sum_i \max(0, n\cdot L_i)\,E_i\Big)
         + k_s \sum_i \max(0, n\cdot H_i)^{s} E_i, \qquad H_i = \frac{L_i + V}{|L_i + V|},

for lights i with unit direction :math:`L_i` towards the light and
irradiance :math:`E_i` (a ``directional`` emitter's irradiance, a ``point``
emitter's intensity over the squared distance, a ``spot``'s times its falloff
with the angle to its axis, Mitsuba's ``src/emitters/spot.cpp``). Where the gradient is zero
there is no normal: only the ambient term remains. A light straight behind
the sample (:math:`L_i = -V`: a backlight shining into the camera) has no
half vector: it adds no highlight (and no diffuse term, since n faces V).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.optics.clamp import max_of


@dataclass(frozen=True)
class Phong:
    """Blinn-Phong coefficients (ranges and defaults: :data:`rcq.options.OPTIONS`)."""

    ambient: float
    diffuse: float
    specular: float
    shininess: float


@dataclass(frozen=True)
class Light:
    """A delta light: ``kind`` 'directional' (``vector``: direction of travel), 'point' (``vector``:
    position) or 'spot' (a point light whose intensity falls off with the angle to its axis, Mitsuba's
    ``spot``: ``spot`` holds the rows of its ``to_world``'s inverse 3x3, then cos(cutoff), the cutoff in
    radians, cos(beam width) and 1 / (cutoff - beam width) in radians), ``color``: irradiance or intensity.
    A point light exactly at a shaded point gives it nothing (its direction is undefined there, its
    irradiance infinite)."""

    kind: str
    vector: tuple
    color: tuple
    spot: tuple = ()
    #: (review290) the scene's attached Dr.Jit value of the colour (its ``irradiance`` / ``intensity``) where a
    #: gradient is asked of it, else None: :meth:`at` adds its derivative (zero in value) and :meth:`unit` gives
    #: what it multiplies, for the reverse mode's adjoint (the light enters the source linearly)
    ad: object = field(default=None, compare=False, repr=False)

    def at(self, x):
        """Dr.Jit: (unit direction towards the light, irradiance) at points x."""
        op = lambda t: dr.opaque(mi.Float, float(t))  # noqa: E731
        E = mi.Color3f(*(op(c) for c in self.color))
        if self.kind == "directional":
            L = -mi.Vector3f(*(op(c) for c in self.vector))
            E = E + 0.0 * x[0]
            if self.ad is not None and dr.grad_enabled(self.ad):
                E = E + self.attached(x)
            return dr.normalize(L), E
        delta = mi.Point3f(*(op(c) for c in self.vector)) - x
        r2 = dr.squared_norm(delta)
        # a point light exactly at x lights it from no direction: nothing (0 * inf would be NaN)
        at = r2 == 0.0
        if self.kind == "spot":  # Mitsuba's falloff_curve (src/emitters/spot.cpp) of the light's local -delta
            m = [op(c) for c in self.spot[:9]]
            cos_cut, cut, cos_beam, inv_tw = (op(c) for c in self.spot[9:13])
            local = [-(m[3 * i] * delta.x + m[3 * i + 1] * delta.y + m[3 * i + 2] * delta.z) for i in range(3)]
            cos_theta = local[2] * dr.rsqrt(local[0] * local[0] + local[1] * local[1] + local[2] * local[2])
            beam = dr.select(cos_theta >= cos_beam, 1.0, (cut - dr.acos(dr.clip(cos_theta, -1.0, 1.0))) * inv_tw)
            E = E * dr.select(at | ~(cos_theta > cos_cut), 0.0, beam)
        L, E = dr.select(at, 0.0, delta * dr.rsqrt(r2)), dr.select(at, 0.0, E / r2)
        if self.ad is not None and dr.grad_enabled(self.ad):  # (suspended: the value alone, the same bits)
            E = E + self.attached(x)
        return L, E

    def unit(self, x):
        """Dr.Jit: what the colour multiplies at points x (detached): the irradiance of a light of colour 1, 1/r^2
        and a spot's falloff, 0 where :meth:`at` gives nothing (review290)."""
        if self.kind == "directional":
            return 0.0 * x[0] + 1.0
        op = lambda t: dr.opaque(mi.Float, float(t))  # noqa: E731
        delta = mi.Point3f(*(op(c) for c in self.vector)) - dr.detach(x)
        r2 = dr.squared_norm(delta)
        f = mi.Float(1.0) + 0.0 * r2
        at = r2 == 0.0
        if self.kind == "spot":
            m = [op(c) for c in self.spot[:9]]
            cos_cut, cut, cos_beam, inv_tw = (op(c) for c in self.spot[9:13])
            local = [-(m[3 * i] * delta.x + m[3 * i + 1] * delta.y + m[3 * i + 2] * delta.z) for i in range(3)]
            cos_theta = local[2] * dr.rsqrt(local[0] * local[0] + local[1] * local[1] + local[2] * local[2])
            beam = dr.select(cos_theta >= cos_beam, 1.0, (cut - dr.acos(dr.clip(cos_theta, -1.0, 1.0))) * inv_tw)
            f = dr.select(at | ~(cos_theta > cos_cut), 0.0, beam)
        return dr.select(at, 0.0, f / r2)

    def attached(self, x):
        """The derivative part of the colour at points x (review290): ``(c - detach(c)) * unit(x)``, zero in value,
        the scene's colour's derivative (``mi.Color3f``; a mono variant's one channel broadcast)."""
        c = self.ad
        if not isinstance(c, mi.Color3f):
            v = c if isinstance(c, mi.Float) else c[0]
            c = mi.Color3f(v, v, v)
        return (c - dr.detach(c)) * self.unit(x)

    def at_ref(self, x):
        x = np.asarray(x, dtype=np.float64)
        E = np.broadcast_to(np.asarray(self.color, dtype=np.float64), x.shape)
        if self.kind == "directional":
            L = -np.asarray(self.vector, dtype=np.float64)
            return np.broadcast_to(L / np.linalg.norm(L), x.shape), E
        delta = np.asarray(self.vector, dtype=np.float64) - x
        r2 = np.sum(delta * delta, axis=-1, keepdims=True)
        at = r2 == 0.0  # a point light exactly at x: nothing, as at()
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.kind == "spot":
                m = np.asarray(self.spot[:9], np.float64).reshape(3, 3)
                cos_cut, cut, cos_beam, inv_tw = self.spot[9:13]
                local = -delta @ m.T
                cos_theta = local[..., 2:3] / np.linalg.norm(local, axis=-1, keepdims=True)
                beam = np.where(cos_theta >= cos_beam, 1.0, (cut - np.arccos(np.clip(cos_theta, -1.0, 1.0))) * inv_tw)
                E = E * np.where(cos_theta > cos_cut, beam, 0.0)
            return np.where(at, 0.0, delta / np.sqrt(r2)), np.where(at, 0.0, E / r2)


def view_vector(view) -> "mi.Vector3f":
    """A fixed view direction (three Python numbers) as opaque kernel inputs, not literals: the
    pre-classified shading's classification kernels are the same for every camera (a turntable, a
    multi-view fit), as the lights' are (:meth:`Light.at`)."""
    return mi.Vector3f(*(dr.opaque(mi.Float, float(c)) for c in view))


def _specular_on(phong) -> bool:
    """Whether the specular term is traced: a Python coefficient > 0, or any Dr.Jit one (a differentiated
    coefficient keeps its term, whose derivative exists at 0 too)."""
    return phong.specular > 0 if isinstance(phong.specular, (int, float)) else True


def blinn_phong(c, g, V, x, lights, phong: Phong):
    """Dr.Jit: shaded colour of ``c`` with gradient g, view direction V, at x.

    The coefficients are Python floats, or ``mi.Float`` values attached to the
    AD graph when a gradient is asked of them (``rcq.renderer``)."""
    m, s = blinn_phong_factors(g, V, x, lights, phong)
    out = c * m
    if s is not None:
        out += s
    return out


def _scaled(g):
    """``(g / k, k)`` with k = max|g_i| (0 where g = 0): |g|^2 of data in units of 1e20 overflows float32
    (and of 1e-20 underflows); the scaled g has components in [-1, 1], one of them +-1."""
    # (rcq.optics.clamp's selects: dr.maximum's bits, the operands are magnitudes, never -0 and never NaN)
    k = max_of(max_of(dr.abs(g[0]), dr.abs(g[1])), dr.abs(g[2]))
    return g * dr.select(k > 0.0, dr.rcp(dr.select(k > 0.0, k, 1.0)), 0.0), k


#: (review316) :math:`|L + V|^2` at or below which L = -V (:func:`_half_vector`): :math:`(2^{-20})^2`. L and V are
#: float32 unit vectors, each normalised by the CPU's ``dr.rsqrt`` (Dr.Jit's FastMath estimate and Newton step:
#: up to 3.6 ulps off a unit length measured on AMD Zen 3), so a light exactly behind the sample leaves
#: :math:`|L + V| = ||L| - |V||` up to about 8 ulps, 2^-21: (0, 0, -1) and a camera direction an ulp long,
#: (0, 0, 1 + 2^-23), gave the half vector V itself and the whole highlight (0.28 off the ambient colour,
#: test_review36's backlight under Intel's AVX2 rounding, review300) where the exact ray gives none. 2^-20
#: is twice that; a light within 1e-6 rad of straight behind takes no highlight (the half vector's limit
#: there depends on the side it is approached from). 0: the exact test of before.
BACKLIGHT_H2 = 2.0**-40


def _half_vector(L, V):
    """Dr.Jit: ``(L + V) / |L + V|``, and 0 where L = -V (a light straight behind the sample, shining into
    the camera: no half vector, so no highlight; to float32's rounding of unit vectors, :data:`BACKLIGHT_H2`),
    where ``dr.normalize`` gives 0 * inf = NaN."""
    H = L + V
    h2 = dr.squared_norm(H)
    lit = h2 > BACKLIGHT_H2
    return dr.select(lit, H * dr.rsqrt(dr.select(lit, h2, 1.0)), 0.0)


def gradient_norm(g):
    """|g| without overflow or underflow of its square (Levoy's TF: a gradient magnitude of 1e20 or 1e-20)."""
    gs, k = _scaled(g)
    return k * dr.sqrt(dr.squared_norm(gs))


def blinn_phong_factors(g, V, x, lights, phong: Phong):
    r"""``(m, s)``: :func:`blinn_phong` is ``c * m + s`` (``s`` None without a specular term), the same
    operations in the same order; the TF's explicit adjoint (:mod:`rcq.march.adjoint_tf`) reads
    :math:`\partial(c\,m + s)/\partial c = m`."""
    # Python coefficients enter as opaque values (kernel inputs, not literals), so that a new value
    # (params.update() between frames, an optimiser's step) reuses the compiled kernel; attached mi.Float
    # ones are kept. An integral shininess stays a literal: Dr.Jit's power is then a chain of multiplies
    # (the default 32: five), exp2(s log2 c) otherwise, measured 10 % of a shaded render (128^2, 64^3)
    op = lambda v: dr.opaque(mi.Float, v) if isinstance(v, (int, float)) else v  # noqa: E731
    ambient, diffuse_k, specular = (op(v) for v in (phong.ambient, phong.diffuse, phong.specular))
    shininess = phong.shininess
    chain = isinstance(shininess, (int, float)) and float(shininess).is_integer()
    if not chain:
        shininess = op(shininess)
    gs, k = _scaled(g)  # g / |g| through g / max|g_i|: data in units of 1e20 (or 1e-20) keep their normals
    has_n = k > 0.0
    g2 = dr.squared_norm(gs)
    n = gs * dr.rsqrt(dr.select(has_n, g2, 1.0))
    n = dr.select(dr.dot(n, V) < 0.0, -n, n)
    diffuse = dr.zeros(mi.Color3f, dr.width(g2))
    spec = dr.zeros(mi.Color3f, dr.width(g2))
    for light in lights:
        L, E = light.at(x)
        diffuse += max_of(dr.dot(n, L), 0.0) * E  # (a finite n . L against +0: dr.maximum's bits)
        if _specular_on(phong):
            H = _half_vector(L, V)
            cos = max_of(dr.dot(n, H), 0.0)
            if chain:
                spec += dr.power(cos, shininess) * E
            else:  # exp2(s log2 cos), its derivative in s, cos^s ln(cos), taken as its limit 0 at cos = 0
                # (Dr.Jit's gives 0 * -inf = NaN there: forward-mode AD returned NaN); the same values
                lit = cos > 0.0
                spec += dr.select(lit, dr.power(dr.select(lit, cos, 1.0), shininess), 0.0) * E
    return ambient + diffuse_k * diffuse, (specular * spec if _specular_on(phong) else None)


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
        norm_h = np.linalg.norm(H, axis=-1, keepdims=True)
        lit = norm_h**2 > BACKLIGHT_H2  # L = -V (to float32's rounding of unit vectors): no highlight
        H = np.where(lit, H / np.where(lit, norm_h, 1.0), 0.0)
        spec += np.maximum(np.sum(n * H, axis=-1, keepdims=True), 0.0) ** phong.shininess * E
    return c * (phong.ambient + phong.diffuse * diffuse) + phong.specular * spec
