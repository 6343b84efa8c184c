"""rcq's Mitsuba plugins, registered for every variant that gets set.

Mitsuba keeps one plugin registry per variant, and a Python plugin class
derives from the variant's ``mi.SamplingIntegrator``. So the plugin modules
are imported and registered for the current variant now and again from a
variant callback, as Mitsuba does for its own Python integrators. A module is
executed once per variant: its namespace in each variant is kept, and a
return to a variant puts that namespace back into the module (the same module
object, as a reload would, but with the classes made there before, so an
integrator made before the round trip is still an instance of the module's
class). JIT variants only: the ray caster is a Dr.Jit kernel.
"""

from __future__ import annotations

import importlib

import mitsuba as mi

PLUGINS = {"raycast": ("raycast", "RaycastIntegrator"), "rcq_exact": ("exact", "ExactAbsorptionIntegrator")}
_STATE = {"callback": False}
#: (module name, variant) -> the module's namespace as executed in that variant
_NAMESPACES: dict = {}


def _refuse(name: str):
    """A factory for a variant rcq cannot run in (``scalar_*``): the scene's load fails naming the variant,
    not with Mitsuba's "Plugin ... not found"."""
    def factory(props):
        from rcq.backend import jit_twin, jit_variants_line
        from rcq.errors import BackendError

        raise BackendError(f"{name}: variant {mi.variant()!r} is not a JIT variant; rcq's ray caster is a Dr.Jit "
                           f"kernel and needs llvm_* or cuda_* (e.g. mi.set_variant({jit_twin(mi.variant())!r}); "
                           f"{jit_variants_line()})")
    return factory


def _register_current() -> None:
    variant = mi.variant()
    if variant is None:
        return
    if not variant.startswith(("llvm_", "cuda_")):
        for name in PLUGINS:
            mi.register_integrator(name, _refuse(name))
        return
    for name, (module_name, class_name) in PLUGINS.items():
        module = _module_for(f"{__name__}.{module_name}", variant)
        mi.register_integrator(name, getattr(module, class_name))


def _module_for(full_name: str, variant: str):
    """The plugin module ``full_name`` with its classes derived from ``variant``'s base classes: executed in
    that variant once (imported, or reloaded in place), its namespace kept and put back on a later return
    to the variant (a reload re-executed it, 20 ms of each switch between JIT variants, and made new
    classes: integrators loaded before the round trip were no longer instances of the module's class)."""
    module = importlib.import_module(full_name)
    if module.VARIANT != variant:
        kept = _NAMESPACES.get((full_name, variant))
        if kept is not None:
            module.__dict__.clear()
            module.__dict__.update(kept)
        else:
            module = importlib.reload(module)  # its class must derive from this variant's base class
    _NAMESPACES.setdefault((full_name, module.VARIANT), dict(module.__dict__))
    return module


def _on_variant_change(old: str | None, new: str | None) -> None:
    _register_current()


def register() -> None:
    """Register the plugins now and after every later ``mi.set_variant``."""
    if not _STATE["callback"]:
        mi.detail.add_variant_callback(_on_variant_change)
        _STATE["callback"] = True
    _register_current()
