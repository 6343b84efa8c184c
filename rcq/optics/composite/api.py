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

from rcq.errors import BackendError, OptionError
from rcq.optics.composite import COMPOSITINGS, ROUNDINGS, make
from rcq.optics.opacity import neg_log1m


def check_inputs(colors, alphas, background, compositing, accumulation_bits, rounding):
    """Validate :func:`composite`'s arguments; returns float64 ``(colors, alphas, background)``."""
    if compositing not in COMPOSITINGS:
        raise OptionError(f"composite: 'compositing' must be one of {COMPOSITINGS} (got {compositing!r})")
    if rounding not in ROUNDINGS:
        raise OptionError(f"composite: 'rounding' must be one of {ROUNDINGS} (got {rounding!r})")
    if (isinstance(accumulation_bits, (bool, np.bool_))  # True is 1 to Python: a 1-bit buffer, not "fixed point on"
            or not (isinstance(accumulation_bits, (int, np.integer)) and 0 <= accumulation_bits <= 32)):
        raise OptionError(f"composite: 'accumulation_bits' must be an integer from 0 to 32 (got {accumulation_bits!r})")
    a = np.asarray(alphas, dtype=np.float64)
    if a.ndim != 2:
        raise OptionError(f"composite: 'alphas' must be (rays, samples) (got shape {a.shape})")
    if a.shape[0] == 0 or a.shape[1] == 0:  # (Dr.Jit's loop has no state to carry for zero lanes)
        raise OptionError(f"composite: 'alphas' needs at least one ray and one sample (got shape {a.shape})")
    if a.size * 3 >= 2**32:  # the kernel gathers colour channel ray * samples * 3 + ...: a 32-bit index
        raise OptionError(f"composite: at most {(2**32 - 1) // 3} samples in one call (got {a.shape[0]} rays x "
                          f"{a.shape[1]} samples = {a.size}; 32-bit gather indices): composite the rays in batches")
    c = np.zeros(a.shape + (3,)) if colors is None else np.asarray(colors, dtype=np.float64)
    if c.shape != a.shape + (3,):
        raise OptionError(f"composite: 'colors' must be (rays, samples, 3) = {a.shape + (3,)} (got {c.shape})")
    if not np.all(np.isfinite(a)) or a.min(initial=0) < 0 or a.max(initial=0) > 1:
        raise OptionError("composite: 'alphas' must be finite and in [0, 1]")
    # colours above 1 are a shaded sample's, as the integrator's (fixed point: integer bits, see composite)
    if not np.all(np.isfinite(c)) or c.min(initial=0) < 0:
        raise OptionError("composite: 'colors' must be finite and >= 0")
    bg = None
    if background is not None:
        b = np.asarray(background, dtype=np.float64)
        try:
            bg = np.broadcast_to(b, (a.shape[0], 3))
        except ValueError:
            raise OptionError(f"composite: 'background' must be (3,) or (rays, 3) = {(a.shape[0], 3)} "
                              f"(got shape {b.shape})") from None
        if not np.all(np.isfinite(bg)) or bg.min() < 0:
            raise OptionError("composite: 'background' must be finite and >= 0")
    return c, a, bg


def _ensure_variant() -> None:
    """Select the default JIT variant when none is set; refuse a scalar one."""
    from rcq import backend

    variant = mi.variant()
    if variant is None:
        backend.set_variant()  # llvm_ad_rgb (or $RCQ_VARIANT), with clear errors
    elif not variant.startswith(backend.SUPPORTED_PREFIXES):
        raise BackendError(f"composite: needs a JIT variant (llvm_* or cuda_*), not {variant!r}; "
                           f"call rcq.set_variant('{backend.DEFAULT_VARIANT}')")


#: (review213) the loop's sample count as an opaque value: one kernel for every count (the tests' and a user's
#: sequences of 1 to 1024 samples built one each). False: a literal (the code before).
OPAQUE_SAMPLES = True


@dr.syntax
def _run(comp, C_flat, A_flat, n_rays: int, n_samples: int, bg, fixed: bool):
    """The compositing loop over given samples; returns the final loop state.

    Fixed point reads float64 samples and hands the strategy the opacity
    itself; float reads float32 and hands it the optical depth.
    """
    acc = comp.init(n_rays, bg)
    reverse = comp.reverse
    ray = dr.arange(mi.UInt32, n_rays)
    if OPAQUE_SAMPLES:
        n_samples = dr.opaque(mi.UInt32, n_samples)
    F = type(A_flat)
    i = mi.UInt32(0)
    while i < n_samples:
        k = (n_samples - 1 - i) if reverse else i
        idx = ray * n_samples + k
        alpha = dr.gather(F, A_flat, idx)
        rgb = [dr.gather(F, C_flat, idx * 3 + j) for j in range(3)]
        if fixed:
            acc = comp.step(acc, None, rgb, alpha=alpha)
        else:
            acc = comp.step(acc, neg_log1m(alpha), mi.Color3f(*rgb))
        i += 1
    return acc


def composite(colors, alphas, background=None, *, compositing: str = "front_to_back",
              accumulation_bits: int = 0, rounding: str = "nearest"):
    """Composite sample sequences as the ray caster does.

    Float mode (``accumulation_bits=0``) runs the float32 kernels on the
    inputs rounded to float32. Fixed point codes each colour and opacity to
    N bits from its float64 value exactly (``Q_N`` of
    :mod:`rcq.optics.composite.fixed`): a value on the grid :math:`k/2^N`
    gets code k, a tie :math:`(k+1/2)/2^N` code k + 1 (nearest, half up) or
    k (truncate). The kernels need a JIT variant: with none set, the default
    (``llvm_ad_rgb``, or ``$RCQ_VARIANT``) is selected.

    Args:
        colors: (rays, samples, 3), finite and >= 0 (above 1: a shaded
            sample's), or None (absorption only).
        alphas: (rays, samples) opacities in [0, 1], already corrected for
            the step, front sample first.
        background: (3,) or (rays, 3) radiance behind the samples, or None.
        compositing: ``"front_to_back"`` or ``"back_to_front"``.
        accumulation_bits: 0 (float32, fog-safe) or 1 to 32 (fixed point).
        rounding: ``"nearest"`` or ``"truncate"`` (fixed point).

    Returns:
        ``(C, A)``: the colour (rays, 3), including the background (behind
        the accumulated opacity), and the accumulated opacity A (rays,) for
        front to back (None back to front, which keeps no A). In float mode
        A and the background's weight 1 - A are formed in float64 from the
        kernel's compensated optical depth tau, as ``-expm1(-tau)`` and
        ``exp(-tau)``: thin fog keeps its relative precision in A too
        (``1 - T`` of a float32 T would lose it). In fixed
        point, C and A are the buffer's values :math:`k/2^N`, exact in
        float64; front to back, the background is added in float64,
        ``C + (1 - A) * background``; back to front, it starts the buffer.
        The colour buffer gets the integer bits the brightest colour needs
        (and back to front the background), as the integer twin's
        ``headroom=None`` and the integrator's: up to 2^24; beyond, refused.
    """
    c, a, bg = check_inputs(colors, alphas, background, compositing, accumulation_bits, rounding)
    _ensure_variant()
    rays, n = a.shape
    fixed = bool(accumulation_bits)
    comp = make(compositing, int(accumulation_bits), rounding, 0.0, True)
    if fixed:
        # the colour buffer's integer bits hold the brightest colour, as the integrator's (colours above 1 were
        # refused here though raycast accepts them); back to front the buffer starts from the background too
        from rcq.optics.composite.fixed import MAX_HEADROOM, headroom_for

        top_c = float(c.max(initial=0.0))
        top_b = float(bg.max()) if comp.reverse and bg is not None else 0.0
        if max(top_c, top_b) > 2.0**MAX_HEADROOM:
            what, fix = (("'colors' reach", "") if top_c >= top_b else
                         ("'background' reaches", " (back to front it starts the buffer): use "
                          "compositing='front_to_back' (the background added after the buffer, in float64) or"))
            raise OptionError(f"composite: {what} {max(top_c, top_b):g}, beyond the fixed-point buffer's largest "
                              f"range 2^{MAX_HEADROOM}{fix or ': use'} accumulation_bits=0")
        comp.headroom = headroom_for(max(top_c, top_b))
    F, dtype = (dr.float64_array_t(mi.Float), np.float64) if fixed else (mi.Float, np.float32)
    bg_dr = None
    if bg is not None and comp.reverse:
        bg_dr = [F(bg[:, j].astype(dtype)) for j in range(3)]
        bg_dr = tuple(bg_dr) if fixed else mi.Color3f(*bg_dr)
    acc = _run(comp, F(c.astype(dtype).ravel()), F(a.astype(dtype).ravel()), rays, n, bg_dr, fixed)
    if fixed:
        # Read the integer buffer itself: k / 2^N is exact in float64.
        scale = 1.0 / float(2**accumulation_bits)
        Ck, Ak = comp.buffer(acc)
        C = np.stack([np.array(x, dtype=np.uint64) for x in Ck], -1) * scale
        T = None if Ak is None else 1.0 - np.array(Ak, dtype=np.uint64) * scale
    else:
        Cd, Td = comp.finish(acc)
        C = np.array(Cd, dtype=np.float64).T
        if Td is None:
            T = None
        else:
            # A from the kernel's compensated optical depth in float64, not 1 - T: the float32 T of an
            # opacity of 1e-9 is exactly 1, and 1 - T would give A = 0 beside C = 1e-9.
            tau = np.array(acc.tau, dtype=np.float64) - np.array(acc.tau_err, dtype=np.float64)
            T, A = np.exp(-tau), -np.expm1(-tau)
    if T is None:
        return C, None
    if bg is not None:
        C = C + T[:, None] * bg
    return C, (A if not fixed else 1.0 - T)
