"""Registration of rcq's Mitsuba plugins, for every variant that gets set.

Mitsuba keeps one plugin registry per variant: a plugin registered while
``llvm_ad_rgb`` is active is unknown to ``cuda_ad_rgb``. So the plugins are
registered for the current variant now and again from a variant callback.
"""

from __future__ import annotations

import mitsuba as mi

_STATE = {"callback": False}


def _register_current() -> None:
    variant = mi.variant()
    if variant is None or not variant.startswith(("llvm_", "cuda_")):
        return  # raycast is a Dr.Jit kernel: JIT variants only
    from rcq.plugins import exact, raycast

    mi.register_integrator("raycast", raycast.create)
    mi.register_integrator("rcq_exact", exact.create)


def _on_variant_change(old: str | None, new: str | None) -> None:
    _register_current()


def register() -> None:
    """Register ``raycast`` now and after every later ``mi.set_variant``."""
    if not _STATE["callback"]:
        mi.detail.add_variant_callback(_on_variant_change)
        _STATE["callback"] = True
    _register_current()
