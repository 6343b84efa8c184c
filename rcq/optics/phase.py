r"""Phase functions of single scattering, in Mitsuba's convention.

Isotropic :math:`1/4\pi` and Henyey-Greenstein
:math:`p(\cos\theta) = (1-g^2)/(4\pi(1+g^2+2g\cos\theta)^{3/2})`, with
:math:`\cos\theta = \omega_i\cdot\omega_o` and :math:`\omega_i` pointing back
along the incoming ray (Mitsuba's ``hg``: forward scattering for g > 0).
"""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

INV_4PI = 1.0 / (4.0 * math.pi)


def hg(cos_theta, g: float):
    """Henyey-Greenstein phase function (g = 0: isotropic)."""
    if g == 0.0:
        return INV_4PI + 0.0 * cos_theta
    # g's constants as opaque values (kernel inputs): a new g (params.update()) reuses the compiled kernel;
    # the same float32 constants as literals, the same operations
    one_gg, two_g, k = (opaque(cos_theta, v) for v in (1.0 + g * g, 2.0 * g, (1.0 - g * g) * INV_4PI))
    denom = one_gg + two_g * cos_theta
    return k / (denom * dr.sqrt(denom))


def opaque(like, value: float):
    """``value`` as an opaque Dr.Jit scalar of ``like``'s type (a kernel input, not a literal)."""
    return dr.opaque(type(like), value) if dr.is_array_v(like) else value


def hg_ref(cos_theta, g: float):
    """float64 twin of :func:`hg`."""
    c = np.asarray(cos_theta, dtype=np.float64)
    denom = 1.0 + g * g + 2.0 * g * c
    return (1.0 - g * g) / (4 * np.pi * denom**1.5)
