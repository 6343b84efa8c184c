"""The ``raycast`` integrator plugin: XML properties in, :class:`~rcq.options.RaycastOptions` out.

No numerics live here: :class:`~rcq.renderer.VolumeRenderer` does the work.
The class is defined for the variant that is active when this module is
imported; :mod:`rcq.plugins` re-imports it after every variant switch (as
Mitsuba does with its own Python integrators), so
``isinstance(integrator, rcq.plugins.raycast.RaycastIntegrator)`` holds for
the current variant.
"""

from __future__ import annotations

import mitsuba as mi

from rcq.options import RaycastOptions, plugin_table
from rcq.renderer import VolumeRenderer

_DOC = r"""
Emission-absorption ray casting through a scene's grid volume (rcq).

The scene's volume is declared as for ``volpath``: a shape with a ``null``
BSDF whose ``interior`` is a ``heterogeneous`` medium with a ``gridvolume``
``sigma_t``. Switching the integrator's type between ``raycast`` and
``volpath`` renders the same scene both ways. Other shapes are not drawn;
the environment emitter is seen through the volume. Bad input (unknown
options, wrong values, NaN/Inf in the grid, malformed TFs, multi-channel
grids, scenes without one heterogeneous medium) is rejected with an error
that names the option or file; see the README's "Limits".

"""


if mi.variant() is None:
    raise ImportError("rcq's plugins derive from the variant's classes: set a variant first, "
                      "e.g. rcq.set_variant('llvm_ad_rgb')")
#: The variant whose base classes this module's classes derive from.
VARIANT = mi.variant()


class RaycastIntegrator(mi.SamplingIntegrator):
    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.renderer = VolumeRenderer(RaycastOptions.parse(props))

    @property
    def options(self) -> RaycastOptions:
        return self.renderer.options

    def set_options(self, **changes) -> None:
        """Change options by their XML names, validated as XML is: ``set_options(samples_per_voxel=8)``."""
        self.renderer.set_options(**changes)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        L, aovs = self.renderer.sample(scene, ray, active, sampler)
        return L, mi.Bool(active), aovs

    def aov_names(self):
        return self.renderer.aov_names()

    def to_string(self):
        return f"RaycastIntegrator[{self.renderer.options}]"


RaycastIntegrator.__doc__ = _DOC + plugin_table()
