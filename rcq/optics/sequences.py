"""Compositing of given sample sequences: the public precision-study API.

:func:`composite` runs the ray caster's own compositing kernels
(:mod:`rcq.optics.compositors`) on NumPy arrays, so that a precision study
and the integrator share one implementation. Twins:
:func:`composite_ref` (float64, no rounding) and :func:`composite_int_ref`
(fixed point in Python's unbounded integers; the kernel equals it bit for
bit).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError
from rcq.optics import fixedpoint as fx
from rcq.optics.compositors import COMPOSITINGS, make
from rcq.optics.opacity import neg_log1m


def _check(colors, alphas, background, compositing, accumulation_bits, rounding):
    if compositing not in COMPOSITINGS:
        raise OptionError(f"composite: 'compositing' must be one of {COMPOSITINGS} (got {compositing!r})")
    if rounding not in fx.ROUNDINGS:
        raise OptionError(f"composite: 'rounding' must be one of {fx.ROUNDINGS} (got {rounding!r})")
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
    c, a, bg = _check(colors, alphas, background, compositing, accumulation_bits, rounding)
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
        C = np.stack([np.array(getattr(acc, f"C{j}"), dtype=np.uint64) for j in range(3)], -1) * scale
        T = None if comp.reverse else 1.0 - np.array(acc.A, dtype=np.uint64) * scale
    else:
        Cd, Td = comp.finish(acc)
        C = np.array(Cd, dtype=np.float64).T
        T = None if Td is None else np.array(Td, dtype=np.float64)
    if T is None:
        return C, None
    if bg is not None:
        C = C + T[:, None] * bg
    return C, 1.0 - T


def composite_ref(colors, alphas, background=None, *, compositing: str = "front_to_back"):
    """float64 twin of :func:`composite` in float mode (the report's loops, literally)."""
    c, a, bg = _check(colors, alphas, background, compositing, 0, "nearest")
    rays, n = a.shape
    if compositing == "front_to_back":
        C, A = np.zeros((rays, 3)), np.zeros(rays)
        for k in range(n):
            C += (a[:, k] * (1 - A))[:, None] * c[:, k]
            A += a[:, k] * (1 - A)
        if bg is not None:
            C += (1 - A)[:, None] * bg
        return C, A
    C = np.zeros((rays, 3)) if bg is None else bg.copy()
    for k in range(n - 1, -1, -1):
        C = C * (1 - a[:, k])[:, None] + c[:, k] * a[:, k][:, None]
    return C, None


def composite_int_ref(colors, alphas, background=None, *, compositing: str = "front_to_back",
                      accumulation_bits: int = 8, rounding: str = "nearest"):
    """Integer twin of :func:`composite` in fixed point (Python ints, exact).

    Inputs are first made float32, as the kernel receives them.
    """
    c, a, bg = _check(colors, alphas, background, compositing, accumulation_bits, rounding)
    bits = int(accumulation_bits)
    if bits == 0:
        raise OptionError("composite_int_ref: accumulation_bits must be 1 to 32")
    c32 = c.astype(np.float32).astype(np.float64)
    a32 = a.astype(np.float32)
    # The kernel turns alpha into tau and back (neg_log1m, one_minus_exp) in
    # float32 before quantizing: reproduce that exactly with the kernels.
    from rcq.optics.opacity import one_minus_exp

    a_used = np.array(one_minus_exp(dr.minimum(neg_log1m(mi.Float(a32.ravel())), 1e6)),
                      dtype=np.float64).reshape(a.shape)
    q = lambda x: fx.quantize_int_ref(x, bits, rounding)  # noqa: E731
    rays, n = a.shape
    C_out = np.zeros((rays, 3))
    A_out = np.zeros(rays)
    one = 1 << bits
    for r in range(rays):
        if compositing == "front_to_back":
            C, A = [0, 0, 0], 0
            for k in range(n):
                C, A = fx.ftb_step_int_ref(C, A, [q(x) for x in c32[r, k]], q(a_used[r, k]), bits, rounding)
            C_out[r] = [x / one for x in C]
            A_out[r] = A / one
        else:
            C = [0, 0, 0] if bg is None else [q(float(np.float32(x))) for x in bg[r]]
            for k in range(n - 1, -1, -1):
                C = fx.btf_step_int_ref(C, [q(x) for x in c32[r, k]], q(a_used[r, k]), bits, rounding)
            C_out[r] = [x / one for x in C]
    if compositing == "front_to_back":
        if bg is not None:
            C_out = C_out + (1.0 - A_out)[:, None] * bg
        return C_out, A_out
    return C_out, None
