"""Twins of :func:`rcq.composite`: float64 without rounding, and fixed point on exact rationals.

:func:`composite_ref` runs the report's loops (sections 3.1, 3.2) literally
in float64: the reference for the float kernels. :func:`composite_int_ref`
runs them as the report's fixed-point hardware does (section 3: values
:math:`k/2^N`, inputs rounded to N bits, exact products, each buffer write
rounded), on :class:`fractions.Fraction` values and written independently of
the kernels: the fixed-point kernels equal it bit for bit.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from rcq.errors import OptionError
from rcq.optics.composite import COMPOSITINGS, ROUNDINGS
from rcq.optics.composite.api import check_inputs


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
# integer twin: the report's arithmetic on exact rationals


def code(x, bits: int, rounding: str, top: int = 1) -> int:
    """The N-bit code of a value x, clamped to [0, top]: floor(x 2^N), or floor(x 2^N + 1/2) for nearest.

    x is anything :class:`~fractions.Fraction` takes exactly: int, float,
    Fraction, ``"3/256"``; a NumPy float is read through ``float`` (exact).
    """
    return _to_grid(min(max(_exact(x), Fraction(0)), Fraction(top)), bits, rounding)


def _exact(x) -> Fraction:
    if isinstance(x, (Fraction, int, str)):
        return Fraction(x)
    return Fraction(float(x))


def _to_grid(x: Fraction, bits: int, rounding: str) -> int:
    y = x * 2**bits
    return math.floor(y + Fraction(1, 2)) if rounding == "nearest" else math.floor(y)


def _write(x: Fraction, bits: int, rounding: str, top: int = 1) -> Fraction:
    """One buffer write: x >= 0 rounded to N bits, saturated at ``top``."""
    return min(Fraction(_to_grid(x, bits, rounding), 2**bits), Fraction(top))


def composite_int_ref(colors, alphas, background=None, *, compositing: str = "front_to_back",
                      accumulation_bits: int = 8, rounding: str = "nearest", headroom: int | None = None):
    r"""Integer twin of :func:`rcq.composite` in fixed point: the report's section 3 on exact rationals.

    Every value is a :class:`~fractions.Fraction` :math:`k/2^N`. Each input
    (colour, opacity, back-to-front background) is coded from its exact
    value, :math:`Q_N(x)/2^N` with :func:`code`; products are exact; each
    write to the buffer is rounded to N bits and saturates at 1:

    .. math::

        \text{front to back:}\quad C \leftarrow \min(C + R(c\,\alpha\,(1-A)), 1),\quad
        A \leftarrow \min(A + R(\alpha\,(1-A)), 1); \qquad
        \text{back to front:}\quad C \leftarrow \min(R(C\,(1-\alpha) + c\,\alpha), 1).

    It shares no code with the kernels (neither their quantizer nor their
    128-bit products).

    Args:
        colors: rays x samples x 3 nested sequences (or an array), or None
            (colour 0); entries anything :func:`code` takes.
        alphas: rays x samples opacities, front sample first.
        background: 3 or rays x 3 values, or None. Back to front it starts
            the buffer (coded, clamped to 1); front to back it is added after
            the buffer as :func:`rcq.composite` adds it, in float64:
            ``C + (1 - A) * background``.

        headroom: m, the colour buffer's integer bits: colours (and the
            back-to-front background) are coded clamped to :math:`2^m`
            and the colour buffer saturates there, the opacity at 1 (the
            renderer's shaded colours above 1: ``FixedFrontToBack``). None:
            as :func:`rcq.composite` takes it, the fewest that hold the
            colours and, back to front, the background (the smallest m >= 0
            with :math:`2^m` at least their largest channel).

    Returns:
        ``(C (rays, 3), A (rays,) or None)`` as float64 arrays of the
        buffer's values (exact: :math:`k/2^N` with N <= 32).
    """
    if compositing not in COMPOSITINGS:
        raise OptionError(f"composite_int_ref: 'compositing' must be one of {COMPOSITINGS} (got {compositing!r})")
    if rounding not in ROUNDINGS:
        raise OptionError(f"composite_int_ref: 'rounding' must be one of {ROUNDINGS} (got {rounding!r})")
    # as check_inputs: True is 1 to Python (a 1-bit buffer), and int(8.7) would be 8 bits without a word
    if (isinstance(accumulation_bits, (bool, np.bool_))
            or not (isinstance(accumulation_bits, (int, np.integer)) and 1 <= accumulation_bits <= 32)):
        raise OptionError(f"composite_int_ref: 'accumulation_bits' must be an integer from 1 to 32 "
                          f"(got {accumulation_bits!r})")
    bits = int(accumulation_bits)
    q = lambda x: Fraction(code(x, bits, rounding), 2**bits)  # noqa: E731
    qc = lambda x: Fraction(code(x, bits, rounding, top), 2**bits)  # noqa: E731
    R = lambda x: _write(x, bits, rounding)  # noqa: E731
    Rc = lambda x: _write(x, bits, rounding, top)  # noqa: E731
    rays = len(alphas)
    if background is not None and np.ndim(background) == 1:
        background = [background] * rays
    if headroom is None:
        headroom = 0
        largest = max((_exact(x) for row in (colors if colors is not None else []) for s in row for x in s),
                      default=0)
        if compositing == "back_to_front" and background is not None:
            largest = max(largest, max(_exact(x) for row in background for x in row))
        while 2**headroom < largest:
            headroom += 1
    top = 2 ** int(headroom)
    C_out = np.zeros((rays, 3))
    A_out = np.zeros(rays)
    for r in range(rays):
        a_seq = [q(x) for x in alphas[r]]
        n = len(a_seq)
        c_seq = [[Fraction(0)] * 3] * n if colors is None else [[qc(x) for x in colors[r][k]] for k in range(n)]
        if compositing == "front_to_back":
            C, A = [Fraction(0)] * 3, Fraction(0)
            for c, a in zip(c_seq, a_seq, strict=True):
                C = [min(Cj + Rc(cj * a * (1 - A)), Fraction(top)) for Cj, cj in zip(C, c, strict=True)]
                A = min(A + R(a * (1 - A)), Fraction(1))
            A_out[r] = float(A)
        else:
            C = [Fraction(0)] * 3 if background is None else [qc(x) for x in background[r]]
            for c, a in zip(reversed(c_seq), reversed(a_seq), strict=True):
                C = [Rc(Cj * (1 - a) + cj * a) for Cj, cj in zip(C, c, strict=True)]
        C_out[r] = [float(x) for x in C]
    if compositing == "back_to_front":
        return C_out, None
    if background is not None:
        bg = np.array([[float(_exact(x)) for x in row] for row in background])
        C_out = C_out + (1.0 - A_out)[:, None] * bg
    return C_out, A_out
