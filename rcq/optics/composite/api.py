"""Compositing of given sample sequences: :func:`rcq.composite`, the precision-study API.

:func:`composite` runs the ray caster's own compositing strategies
(:func:`rcq.optics.composite.make`) on NumPy arrays, so that a precision
study and the integrator share one implementation. Its twins are in
:mod:`rcq.optics.composite.twins`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError
from rcq.optics.composite import COMPOSITINGS, ROUNDINGS, make
from rcq.optics.opacity import neg_log1m


def check_inputs(colors, alphas, background, compositing, accumulation_bits, rounding):
    """Validate :func:`composite`'s arguments; returns float64 ``(colors, alphas, background)``."""
    if compositing not in COMPOSITINGS:
        raise OptionError(f"composite: 'compositing' must be one of {COMPOSITINGS} (got {compositing!r})")
    if rounding not in ROUNDINGS:
        raise OptionError(f"composite: 'rounding' must be one of {ROUNDINGS} (got {rounding!r})")
    if not (isinstance(accumulation_bits, (int, np.integer)) and 0 <= accumulation_bits <= 32):
        raise OptionError(f"composite: 'accumulation_bits' must be an integer from 0 to 32 (got {accumulation_bits!r})")
    a = np.asarray(alphas, dtype=np.float64)
    if a.ndim != 2:
        raise OptionError(f"composite: 'alphas' must be (rays, samples) (got shape {a.shape})")
    c = np.zeros(a.shape + (3,)) if colors is None else np.asarray(colors, dtype=np.float64)
    if c.shape != a.shape + (3,):
        raise OptionError(f"composite: 'colors' must be (rays, samples, 3) = {a.shape + (3,)} (got {c.shape})")
    for name, arr in (("alphas", a), ("colors", c)):
        if not np.all(np.isfinite(arr)) or arr.min(initial=0) < 0 or arr.max(initial=0) > 1:
            raise OptionError(f"composite: '{name}' must be finite and in [0, 1]")
    bg = None
    if background is not None:
        bg = np.broadcast_to(np.asarray(background, dtype=np.float64), (a.shape[0], 3))
        if not np.all(np.isfinite(bg)) or bg.min() < 0:
            raise OptionError("composite: 'background' must be finite and >= 0")
    return c, a, bg


@dr.syntax
def _run(comp, C_flat, A_flat, n_rays: int, n_samples: int, bg):
    """The compositing loop over given samples; returns the final loop state."""
    acc = comp.init(n_rays, bg)
    reverse = comp.reverse
    ray = dr.arange(mi.UInt32, n_rays)
    i = mi.UInt32(0)
    while i < n_samples:
        k = (n_samples - 1 - i) if reverse else i
        idx = ray * n_samples + k
        alpha = dr.gather(mi.Float, A_flat, idx)
        color = mi.Color3f(*(dr.gather(mi.Float, C_flat, idx * 3 + j) for j in range(3)))
        acc = comp.step(acc, neg_log1m(alpha), color)
        i += 1
    return acc


def composite(colors, alphas, background=None, *, compositing: str = "front_to_back",
              accumulation_bits: int = 0, rounding: str = "nearest"):
    """Composite sample sequences as the ray caster does.

    Args:
        colors: (rays, samples, 3) in [0, 1], or None (absorption only).
        alphas: (rays, samples) opacities in [0, 1], already corrected for
            the step, front sample first.
        background: (3,) or (rays, 3) radiance behind the samples, or None.
        compositing: ``"front_to_back"`` or ``"back_to_front"``.
        accumulation_bits: 0 (float32, fog-safe) or 1 to 32 (fixed point).
        rounding: ``"nearest"`` or ``"truncate"`` (fixed point).

    Returns:
        ``(C, A)``: the colour (rays, 3), including the background (behind
        the accumulated opacity), and the accumulated opacity A (rays,) for
        front to back (None back to front, which keeps no A).
    """
    c, a, bg = check_inputs(colors, alphas, background, compositing, accumulation_bits, rounding)
    rays, n = a.shape
    comp = make(compositing, int(accumulation_bits), rounding, 0.0, True)
    bg_dr = None
    if bg is not None and comp.reverse:
        bg_dr = mi.Color3f(*(mi.Float(bg[:, j].astype(np.float32)) for j in range(3)))
    acc = _run(comp, mi.Float(c.astype(np.float32).ravel()), mi.Float(a.astype(np.float32).ravel()),
               rays, n, bg_dr)
    if accumulation_bits:
        # Read the integer buffer itself: k / 2^N is exact in float64.
        scale = 1.0 / float(2**accumulation_bits)
        Ck, Ak = comp.buffer(acc)
        C = np.stack([np.array(x, dtype=np.uint64) for x in Ck], -1) * scale
        T = None if Ak is None else 1.0 - np.array(Ak, dtype=np.uint64) * scale
    else:
        Cd, Td = comp.finish(acc)
        C = np.array(Cd, dtype=np.float64).T
        T = None if Td is None else np.array(Td, dtype=np.float64)
    if T is None:
        return C, None
    if bg is not None:
        C = C + T[:, None] * bg
    return C, 1.0 - T
