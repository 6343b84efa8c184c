"""Twins of :func:`rcq.composite`: float64 without rounding, and fixed point in integers.

:func:`composite_ref` runs the report's loops (sections 3.1, 3.2) literally
in float64. :func:`composite_int_ref` runs them on N-bit integers in
Python's unbounded integers; the fixed-point kernels equal it bit for bit.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError
from rcq.optics.composite.api import check_inputs
from rcq.optics.opacity import neg_log1m, one_minus_exp


def composite_ref(colors, alphas, background=None, *, compositing: str = "front_to_back"):
    """float64 twin of :func:`rcq.composite` in float mode (the report's loops, literally).

    Returns ``(C (rays, 3), A (rays,) or None)`` as :func:`rcq.composite` does.
    """
    c, a, bg = check_inputs(colors, alphas, background, compositing, 0, "nearest")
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


# --------------------------------------------------------------------------
# integer twin (Python ints, unbounded)


def _round_div(x: int, s: int, rounding: str) -> int:
    if rounding == "nearest":
        return (x + (1 << (s - 1))) >> s
    return x >> s
def quantize_int_ref(x: float, bits: int, rounding: str) -> int:
    y = min(max(float(x), 0.0), 1.0) * 2**bits
    return int(math.floor(y + 0.5)) if rounding == "nearest" else int(math.floor(y))


def ftb_step_int_ref(C: list, A: int, c: list, a: int, bits: int, rounding: str):
    one = 1 << bits
    y = one - A
    C = [min(Ck + _round_div(ck * a * y, 2 * bits, rounding), one) for Ck, ck in zip(C, c, strict=True)]
    A = min(A + _round_div(a * y, bits, rounding), one)
    return C, A


def btf_step_int_ref(C: list, c: list, a: int, bits: int, rounding: str):
    one = 1 << bits
    return [min(_round_div(Ck * (one - a) + ck * a, bits, rounding), one) for Ck, ck in zip(C, c, strict=True)]


def composite_int_ref(colors, alphas, background=None, *, compositing: str = "front_to_back",
                      accumulation_bits: int = 8, rounding: str = "nearest"):
    """Integer twin of :func:`rcq.composite` in fixed point (Python ints, exact).

    Inputs are first made float32, as the kernel receives them.
    """
    c, a, bg = check_inputs(colors, alphas, background, compositing, accumulation_bits, rounding)
    bits = int(accumulation_bits)
    if bits == 0:
        raise OptionError("composite_int_ref: accumulation_bits must be 1 to 32")
    c32 = c.astype(np.float32).astype(np.float64)
    a32 = a.astype(np.float32)
    # The kernel turns alpha into tau and back (neg_log1m, one_minus_exp) in
    # float32 before quantizing: reproduce that exactly with the kernels.
    a_used = np.array(one_minus_exp(dr.minimum(neg_log1m(mi.Float(a32.ravel())), 1e6)),
                      dtype=np.float64).reshape(a.shape)
    q = lambda x: quantize_int_ref(x, bits, rounding)  # noqa: E731
    rays, n = a.shape
    C_out = np.zeros((rays, 3))
    A_out = np.zeros(rays)
    one = 1 << bits
    for r in range(rays):
        if compositing == "front_to_back":
            C, A = [0, 0, 0], 0
            for k in range(n):
                C, A = ftb_step_int_ref(C, A, [q(x) for x in c32[r, k]], q(a_used[r, k]), bits, rounding)
            C_out[r] = [x / one for x in C]
            A_out[r] = A / one
        else:
            C = [0, 0, 0] if bg is None else [q(float(np.float32(x))) for x in bg[r]]
            for k in range(n - 1, -1, -1):
                C = btf_step_int_ref(C, [q(x) for x in c32[r, k]], q(a_used[r, k]), bits, rounding)
            C_out[r] = [x / one for x in C]
    if compositing == "front_to_back":
        if bg is not None:
            C_out = C_out + (1.0 - A_out)[:, None] * bg
        return C_out, A_out
    return C_out, None
