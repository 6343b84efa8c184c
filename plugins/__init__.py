"""rcq's Mitsuba plugins, registered for every variant that gets set.

Mitsuba keeps one plugin registry per variant, and a Python plugin class
derives from the variant's ``mi.SamplingIntegrator``. So the plugin modules
are (re-)imported and registered for the current variant now and again
from a variant callback, as Mitsuba does for its own Python integrators.
JIT variants only: the ray caster is a Dr.Jit kernel.
"""

from __future__ import annotations

import importlib

import mitsuba as mi

PLUGINS = {"raycast": ("raycast", "RaycastIntegrator"), "rcq_exact": ("exact", "ExactAbsorptionIntegrator")}
_STATE = {"callback": False}


def _refuse(name: str):
    """A factory for a variant rcq cannot run in (``scalar_*``): the scene's load fails naming the variant,
    not with Mitsuba's "Plugin ... not found"."""
    def factory(props):
        from rcq.errors import BackendError

        raise BackendError(f"{name}: variant {mi.variant()!r} is not a JIT variant; rcq's ray caster is a Dr.Jit "
                           "kernel and needs llvm_* or cuda_* (e.g. mi.set_variant('llvm_ad_rgb'))")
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
        module = importlib.import_module(f"{__name__}.{module_name}")
        if module.VARIANT != variant:
            module = importlib.reload(module)  # its class must derive from this variant's base class
        mi.register_integrator(name, getattr(module, class_name))


def _on_variant_change(old: str | None, new: str | None) -> None:
    _register_current()


def register() -> None:
    """Register the plugins now and after every later ``mi.set_variant``."""
    if not _STATE["callback"]:
        mi.detail.add_variant_callback(_on_variant_change)
        _STATE["callback"] = True
    _register_current()
