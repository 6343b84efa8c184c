"""The ``rcq_exact`` integrator plugin: the exact absorption-only reference.

No options. It renders ``L_env * exp(-tau)`` per camera ray, with the
optical depth tau integrated exactly (float64) through the gridvolume's
trilinear interpolant (:mod:`rcq.march.exact`): no sampling error along the
ray, the same pixel sampling as any other integrator given the same sampler
and seed. Only for absorption-only scenes (emission is not modelled); other
shapes are not drawn.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError
from rcq.march.exact import optical_depth_exact
from rcq.volume.grid import find_grid

if mi.variant() is None:
    raise ImportError("rcq's plugins derive from the variant's classes: set a variant first, "
                      "e.g. rcq.set_variant('llvm_ad_rgb')")
#: The variant whose base classes this module's classes derive from.
VARIANT = mi.variant()


class ExactAbsorptionIntegrator(mi.SamplingIntegrator):
    __doc__ = __doc__

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        given = list(props.keys())
        if given:
            raise OptionError(f"rcq_exact: takes no options (got {', '.join(map(repr, given))})")
        self._grid = None

    def sample(self, scene, sampler, ray, medium=None, active=True):
        if self._grid is None:
            self._grid = find_grid(scene)
            if self._grid.wrap != "clamp" or self._grid.filter != "trilinear":
                raise OptionError(f"rcq_exact integrates a clamped trilinear gridvolume; this one's wrap_mode "
                                  f"is {self._grid.wrap!r}, its filter_type {self._grid.filter!r}")
        o = np.array(ray.o, dtype=np.float64).T
        d = np.array(ray.d, dtype=np.float64).T
        T = mi.Float(np.exp(-optical_depth_exact(self._grid, o, d)).astype(np.float32))
        L = dr.zeros(mi.Spectrum, dr.width(ray.d))
        env = scene.environment()
        if env is not None:
            si = dr.zeros(mi.SurfaceInteraction3f, dr.width(ray.d))
            si.wi = -ray.d
            si.t = dr.inf
            L = T * env.eval(si, active)
        return L, mi.Bool(active), []

    def aov_names(self):
        return []

    def to_string(self):
        return "ExactAbsorptionIntegrator[]"
