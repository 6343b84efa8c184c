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


# -- (review238) a medium's own Mitsuba phase function -----------------------------------------------------------
#: the Mitsuba phase functions single scattering evaluates and samples through the medium's own object
#: (:class:`MediumPhase`), each checked against volpath by ``rcq compare`` (tests/test_review238.py); ``isotropic`` and
#: ``hg`` keep their formulas above (:func:`hg`, the same bits as before). A ``blendphase`` of these, its ``weight`` a
#: constant, is one too (:func:`medium_phase`). ``tabphase``: Mitsuba's table of values over the cosine, linear
#: between its points, normalised (:func:`tab_ref`).
OWN_PHASES = ("RayleighPhaseFunction", "TabulatedPhaseFunction", "BlendPhaseFunction")


def _grey(value):
    """A phase function's value (Mitsuba's Spectrum; a Mueller matrix in a polarized variant: its intensity) as
    one ``mi.Float``: Mitsuba's phase functions are grey (the same value in every channel)."""
    import mitsuba as mi

    if mi.is_polarized:
        value = mi.unpolarized_spectrum(value)
    return value[0] if dr.depth_v(value) > 1 else value


class MediumPhase:
    r"""(review238) A medium's phase function evaluated and sampled by Mitsuba itself, as volpath does
    (``phase.eval_pdf`` at a scattering point toward a light, ``phase.sample`` for the next direction): Mitsuba's
    ``rayleigh`` (:math:`\frac{3}{16\pi}(1+\cos^2\theta)`, ``src/phase/rayleigh.cpp``), ``tabphase``
    (:func:`tab_ref`) and ``blendphase``
    (:math:`(1-w)\,p_0 + w\,p_1`, ``src/phase/blendphase.cpp``, its children any of these or ``hg``,
    ``isotropic``). ``wi`` points back along the camera ray (Mitsuba's ``mi.wi``), ``wo`` toward the light: its
    :math:`\cos\theta = \omega_i\cdot\omega_o`, as :func:`hg`'s. The float64 twin computes these from their formulas
    (:func:`rayleigh_ref`, :func:`tab_ref`, :func:`blend_ref`), not by this. ``peak``: the largest value over the
    sphere (the fixed-point colour bound's)."""

    def __init__(self, phase, name: str, peak: float):
        self.phase, self.name, self.peak = phase, name, float(peak)

    def _interaction(self, wi, x):
        import mitsuba as mi

        width = dr.width(wi)
        mei = dr.zeros(mi.MediumInteraction3f, width)
        mei.wi = mi.Vector3f(wi)
        mei.sh_frame = mi.Frame3f(mei.wi)
        if x is not None:
            mei.p = mi.Point3f(x)
        return mei

    def eval_pdf(self, wi, wo, x=None):
        """``(value, pdf)`` (``mi.Float``) of the phase function at the points ``x`` (world) from ``wi`` toward
        ``wo``."""
        import mitsuba as mi

        value, pdf = self.phase.eval_pdf(mi.PhaseFunctionContext(None), self._interaction(wi, x), mi.Vector3f(wo),
                                         True)
        return _grey(value), pdf

    def eval(self, wi, wo, x=None):
        return self.eval_pdf(wi, wo, x)[0]

    def sample(self, wi, sample1, sample2, x=None):
        """``(wo, weight, pdf)``: Mitsuba's ``phase.sample`` (``sample1``: ``mi.Float``, the component's choice of a
        blend; ``sample2``: ``mi.Point2f``), ``weight`` the value over the pdf (1 where it samples exactly)."""
        import mitsuba as mi

        wo, w, pdf = self.phase.sample(mi.PhaseFunctionContext(None), self._interaction(wi, x), mi.Float(sample1),
                                       mi.Point2f(sample2), True)
        return wo, _grey(w), pdf

    def __repr__(self):
        return f"MediumPhase({self.name})"


#: the phase functions a ``blendphase`` may blend (its children, nested blends too), by Mitsuba's class names
BLENDABLE = ("IsotropicPhaseFunction", "HGPhaseFunction", "RayleighPhaseFunction", "TabulatedPhaseFunction",
             "BlendPhase")


def phase_peak(g) -> float:
    """The phase function's largest value over the sphere: Henyey-Greenstein's of g (a number; None or 0:
    isotropic), at the scattering angle it favours (cos theta = -sign(g) in this convention), (1 - g^2) /
    (4 pi (1 - |g|)^3) = (1 + |g|) / (4 pi (1 - |g|)^2), infinite at |g| >= 1; or a medium's own phase function's
    (:class:`MediumPhase`'s ``peak``). (review243: ``rcq.analysis.compare`` and ``rcq.renderer.colour_bound`` had
    a copy each, the first dividing by 0 at |g| = 1.)"""
    if isinstance(g, MediumPhase):
        return g.peak
    g = abs(float(g or 0.0))
    return (1.0 + g) / (4.0 * math.pi * (1.0 - g) ** 2) if g < 1.0 else float("inf")


def medium_phase(phase) -> tuple[MediumPhase | None, str | None]:
    """``(MediumPhase, None)`` for a medium's ``rayleigh``, ``tabphase`` or ``blendphase`` (:data:`OWN_PHASES`), else
    ``(None, why)``: why a blend is not taken (a child single scattering has not been checked with, or a
    ``weight`` that is not a constant: what to write instead), None for any other phase function. Its peak: the
    largest of its values at cos theta -1 and 1, at every tabphase's points and at 4097 cos theta in [-1, 1], times
    1 + 1e-6: exact, as hg and rayleigh are convex in cos theta and a tabphase linear between its points, so their
    blend is convex between the points and takes its largest at one of them or an end."""
    import re

    import mitsuba as mi

    name = phase.class_name()
    if name not in OWN_PHASES:
        return None, None
    if name == "BlendPhaseFunction":
        text = str(phase)
        children = re.findall(r"nested_phase\[\d\] = (\w+)\[", text)
        other = sorted({c for c in children if c not in BLENDABLE})
        if other:
            return None, (f"a blendphase of {', '.join(other)}: single scattering blends 'isotropic', 'hg', "
                          "'rayleigh', 'tabphase' and blendphases of them")
        weights = set(re.findall(r"weight = (\w+)\[", text))
        sizes = [int(n) for n in re.findall(r"TabulatedPhaseFunction\[\s*distr = \w+\[\s*size = (\d+)", text)]
        if weights - {"ConstVolume"}:
            return None, ("a blendphase whose weight is a volume that varies (a gridvolume): single scattering "
                          "takes a constant weight (<float name=\"weight\" value=\"...\"/>)")
    else:
        found = re.findall(r"size = (\d+)", str(phase))[:1] if name == "TabulatedPhaseFunction" else []
        sizes = [int(n) for n in found]
    own = MediumPhase(phase, name, 0.0)
    c = np.unique(np.concatenate([np.linspace(-1.0, 1.0, 4097)] + [np.linspace(-1.0, 1.0, n) for n in sizes]))
    wo = mi.Vector3f(np.sqrt(np.maximum(1.0 - c * c, 0.0)), np.zeros_like(c), c)
    wi = dr.zeros(mi.Vector3f, c.size)
    wi.z = 1.0
    own.peak = float(np.max(np.asarray(own.eval(wi, wo, dr.zeros(mi.Point3f, c.size))))) * (1.0 + 1e-6)
    return own, None


def rayleigh_ref(cos_theta):
    r"""float64 twin of Mitsuba's ``rayleigh``: :math:`\frac{3}{16\pi}(1+\cos^2\theta)` (normalised: its integral
    over the sphere, :math:`2\pi\int_{-1}^{1}\frac{3}{16\pi}(1+\mu^2)\,d\mu = \frac{3}{8}\cdot\frac{8}{3} = 1`)."""
    c = np.asarray(cos_theta, dtype=np.float64)
    return 3.0 / (16.0 * np.pi) * (1.0 + c * c)


def blend_ref(weight: float, p0, p1):
    """float64 twin of Mitsuba's ``blendphase`` of a constant ``weight`` (clamped to [0, 1], as its
    ``eval_weight``): ``cos -> (1 - w) p0(cos) + w p1(cos)``, ``p0``, ``p1`` the children's twins (functions of
    cos theta)."""
    w = min(max(float(weight), 0.0), 1.0)
    return lambda c: (1.0 - w) * p0(c) + w * p1(c)


def tab_ref(values):
    r"""float64 twin of Mitsuba's ``tabphase`` (``src/phase/tabphase.cpp``): its ``values`` at n points evenly
    spaced over :math:`\mu \in [-1, 1]`, linear between them, divided by their integral over :math:`\mu` (the
    trapezoids') and by :math:`2\pi`, at :math:`\mu = -\omega_i\cdot\omega_o` (Mitsuba's ``eval`` takes
    ``-dot(wo, mi.wi)``: :math:`\mu = 1` is forward scattering, ``wo`` along the ray)."""
    v = np.asarray(values, dtype=np.float64)
    x = np.linspace(-1.0, 1.0, v.size)
    integral = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(x)))
    return lambda c: np.interp(-np.asarray(c, dtype=np.float64), x, v) / integral / (2.0 * np.pi)


def phase_ref(cos_theta, g):
    """The float64 phase function of ``g``: Henyey-Greenstein's of that g (a number), or ``g`` itself (a function
    of cos theta, :func:`rayleigh_ref`, :func:`blend_ref`)."""
    return g(cos_theta) if callable(g) else hg_ref(cos_theta, g)
