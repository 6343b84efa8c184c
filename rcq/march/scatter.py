r"""Single scattering in physical mode: the light scattered once to the camera.

With albedo :math:`\varpi` and delta lights, the radiance along a camera ray is

.. math::

    L = \int_0^{d} T(0, t)\,\sigma_t(t)\,
        \underbrace{\varpi \sum_l p(\omega_o, \omega_l)\,E_l\,T_l(t)}_{J(t)}\,dt
        + T(0, d)\,L_{env},

where :math:`T_l` is the transmittance from the point to light l (a shadow
march at the camera march's step), :math:`E_l` the light's irradiance
(``directional``) or intensity over the squared distance (``point``), and p the
medium's phase function: isotropic :math:`1/4\pi` or Henyey-Greenstein
:math:`(1-g^2)/(4\pi(1+g^2+2g\cos\theta)^{3/2})`, :math:`\cos\theta =
\omega_i\cdot\omega_l` with :math:`\omega_i` pointing back to the camera
(Mitsuba's convention). The source J is treated as constant over a segment,
so the compositor's :math:`T_i(1-e^{-\tau_i})J_i` is the segment's exact
contribution for constant J and :math:`\sigma_t`. Light that reaches the
medium from the environment and scatters is not modelled, nor is multiple
scattering.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.volume.grid import Grid

INV_4PI = 1.0 / (4.0 * math.pi)


def hg(cos_theta, g: float):
    """Henyey-Greenstein phase function (Mitsuba's sign convention, see above)."""
    if g == 0.0:
        return INV_4PI + 0.0 * cos_theta
    denom = 1.0 + g * g + 2.0 * g * cos_theta
    return (1.0 - g * g) * INV_4PI / (denom * dr.sqrt(denom))


def hg_ref(cos_theta, g: float):
    c = np.asarray(cos_theta, dtype=np.float64)
    denom = 1.0 + g * g + 2.0 * g * c
    return (1.0 - g * g) / (4 * np.pi * denom**1.5)


@dr.syntax
def shadow_transmittance(grid: Grid, x, w, t_max, dt, M):
    """exp(-scale * sum sigma * len) from world points x along unit w, up to t_max."""
    from rcq.march.march import unit_box_interval

    a = M @ mi.Point3f(x)
    b = M @ mi.Vector3f(w)
    hit, t_near, t_far = unit_box_interval(a, b)
    t0 = dr.maximum(t_near, 0.0)
    t1 = dr.minimum(t_far, t_max)
    live = hit & (t1 > t0)
    n = dr.select(live, dr.ceil((t1 - t0) / dt), 0.0)
    tau = mi.Float(0.0)
    k = mi.Float(0.0)
    sigma_scale = dr.opaque(mi.Float, grid.scale)
    tex = grid.texture
    while live:
        s = dr.fma(k, dt, t0)
        e = dr.select(k + 1.0 >= n, t1, dr.minimum(dr.fma(k + 1.0, dt, t0), t1))
        p = a + b * (0.5 * (s + e))
        tau += dr.maximum(tex.eval(p)[0], 0.0) * sigma_scale * (e - s)
        k += 1.0
        live &= k < n
    return dr.exp(-tau)


def make_source(grid: Grid, lights, albedo: float, g: float, dt, d):
    """J(x): the single-scattering source at world points x (``mi.Color3f``)."""
    M = mi.Transform4f(grid.to_local.astype(np.float32).tolist())
    wi = -mi.Vector3f(d)
    alb = dr.opaque(mi.Float, albedo)

    def source(x):
        J = dr.zeros(mi.Color3f, dr.width(x))
        for light in lights:
            L, E = light.at(x)
            if light.kind == "point":
                t_max = dr.norm(mi.Point3f(*light.vector) - x)
            else:
                t_max = mi.Float(dr.inf)
            T_l = shadow_transmittance(grid, x, L, t_max, dt, M)
            J += hg(dr.dot(wi, L), g) * T_l * E
        return J * alb

    return source
