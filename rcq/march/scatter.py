r"""Single scattering in physical mode: the light scattered once to the camera.

With albedo :math:`\varpi` and delta lights, the radiance along a camera ray is

.. math::

    L = \int_0^{d} T(0, t)\,\sigma_t(t)\,
        \underbrace{\varpi \sum_l p(\omega_o, \omega_l)\,E_l\,T_l(t)}_{J(t)}\,dt
        + T(0, d)\,L_{env},

where :math:`T_l` is the transmittance from the point to light l (a shadow
march at the camera march's step), :math:`E_l` the light's irradiance
(``directional``) or intensity over the squared distance (``point``), and p the
medium's phase function (:mod:`rcq.optics.phase`) at :math:`\cos\theta =
\omega_i\cdot\omega_l`, :math:`\omega_i` pointing back to the camera. The
source J is treated as constant over a segment, so the compositor's :math:`T_i(1-e^{-\tau_i})J_i` is the segment's exact
contribution for constant J and :math:`\sigma_t`. Light that reaches the
medium from the environment and scatters is not modelled, nor is multiple
scattering.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.march import segments
from rcq.march.intervals import unit_box_interval
from rcq.optics.phase import hg
from rcq.volume.grid import Grid


@dr.syntax
def shadow_transmittance(grid: Grid, x, w, t_max, dt, M, weight=None):
    """exp(-scale * sum sigma * len) from world points x along unit w, up to t_max (``M``: world -> unit cube).

    ``weight`` (``mi.Float``): reverse mode (rcq.march.adjoint): each shadow segment's optical depth is
    recomputed attached and ``weight * tau_k`` back-propagated (the adjoint of T_l = exp(-sum tau_k) for a
    loss whose derivative in T_l is ``-weight / T_l``)."""
    a = M @ mi.Point3f(x)
    b = M @ mi.Vector3f(w)
    hit, t_near, t_far = unit_box_interval(a, b)
    t0 = dr.maximum(t_near, 0.0)
    t1 = dr.minimum(t_far, t_max)
    live = hit & (t1 > t0)
    n = dr.select(live, segments.count(t0, t1, dt), 0.0)
    tau = mi.Float(0.0)
    j = mi.Float(0.0)
    sigma_scale = dr.opaque(mi.Float, grid.scale) if grid.scale_ad is None else grid.scale_ad
    lookup = grid.lookup
    while dr.hint(live, label="rcq_shadow_march"):
        s, e = segments.bounds(j, t0, t1, dt, n)
        if weight is None:
            tau += dr.maximum(lookup.eval(a + b * (0.5 * (s + e)))[0], 0.0) * sigma_scale * (e - s)
        else:
            with dr.resume_grad():
                tau_k = dr.maximum(lookup.eval(a + b * (0.5 * (s + e)))[0], 0.0) * sigma_scale * (e - s)
                if dr.grad_enabled(tau_k):
                    dr.backward_from(weight * tau_k)
            tau += dr.detach(tau_k)
        j += 1.0
        live &= j < n
    return dr.exp(-tau)


def make_source(grid: Grid, lights, albedo: float, g: float, dt):
    """J(x, wi): the single-scattering source at world points x seen from direction wi (``mi.Color3f``)."""
    M = mi.Transform4f(grid.to_local.astype(np.float32).tolist())
    alb = dr.opaque(mi.Float, albedo)

    def source(x, wi):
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

    def backward(x, wi, w_c):
        """Reverse mode: back-propagate ``w_c . J(x, wi)`` through the shadow marches (J detached).

        d(w_c . J)/d tau_k = -(w_c . alb p E_l) T_l for every segment k of light l's shadow ray."""
        for light in lights:
            L, E = light.at(x)
            t_max = dr.norm(mi.Point3f(*light.vector) - x) if light.kind == "point" else mi.Float(dr.inf)
            T_l = shadow_transmittance(grid, x, L, t_max, dt, M)
            coef = -dr.sum(w_c * (hg(dr.dot(wi, L), g) * E * alb)) * T_l
            shadow_transmittance(grid, x, L, t_max, dt, M, weight=coef)

    source.backward = backward
    return source
