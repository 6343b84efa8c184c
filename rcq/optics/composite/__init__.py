"""Compositing: the report's accumulation buffer (section 3), in float or fixed point, either order.

Modules:

* :mod:`~rcq.optics.composite.floating`: float32 kernels, front to back
  (compensated optical depth) and back to front (compensated ``C += alpha
  (c - C)``);
* :mod:`~rcq.optics.composite.fixed`: N-bit fixed-point kernels of both
  orders, every product exact, every buffer write rounded;
* :mod:`~rcq.optics.composite.twins`: the float64 twin and the integer twin;
* :mod:`~rcq.optics.composite.api`: :func:`rcq.composite`, the kernels run on
  NumPy sample sequences.

:func:`make` chooses the strategy. A strategy is a plain object (not loop
state) with:

* ``reverse``: whether samples come back to front;
* ``init(n, background)``: the loop state (a Dr.Jit PyTree) for n rays;
* ``step(state, tau, color, alpha=None)``: add a sample of optical depth
  ``tau`` (and colour, None for absorption only). ``alpha`` is the sample's
  opacity where the caller has it (float32 or float64, tau may then be
  None): fixed point codes it to N bits directly, rather than ``1 -
  exp(-tau)``; the float strategies composite tau and ignore it;
* ``uses_alpha``: whether ``step`` uses ``alpha`` (so a caller computes it
  only then);
* ``alive(state)``: the early-termination mask, or None if it never stops;
* ``finish(state)``: ``(C, T)`` as float32; ``C`` includes the background for
  the back-to-front strategies (it starts the buffer), ``T`` is None there;
* ``opacity(state)``: the accumulated opacity A as float32, kept relatively
  precise for thin A (from the compensated optical depth, or the fixed-point
  buffer itself), None back to front; asked only for the opacity AOV, so the
  march's kernel holds it only then;
* fixed point only, ``buffer(state)``: ``([C0, C1, C2], A or None)``, the
  buffer's integers k (values k / 2^N), exactly.
"""

from __future__ import annotations

#: Orders of compositing (report, sections 3.1 and 3.2).
COMPOSITINGS = ("front_to_back", "back_to_front")
#: Roundings of a fixed-point buffer write: half up, or towards zero.
ROUNDINGS = ("nearest", "truncate")

from rcq.errors import OptionError  # noqa: E402
from rcq.optics.composite.fixed import FixedBackToFront, FixedFrontToBack  # noqa: E402
from rcq.optics.composite.floating import FloatBackToFront, FloatFrontToBack  # noqa: E402

__all__ = ["COMPOSITINGS", "ROUNDINGS", "FixedBackToFront", "FixedFrontToBack", "FloatBackToFront",
           "FloatFrontToBack", "make"]


def make(compositing: str, accumulation_bits: int, rounding: str, termination: float, with_color: bool):
    """The strategy for an order, a buffer precision (0: float32) and a rounding.

    ``termination`` > 0 stops front-to-back rays once their opacity reaches
    ``1 - termination``; ``with_color`` False composites opacity only.
    """
    if compositing not in COMPOSITINGS:
        raise OptionError(f"composite: 'compositing' must be one of {COMPOSITINGS} (got {compositing!r})")
    if rounding not in ROUNDINGS:
        raise OptionError(f"composite: 'rounding' must be one of {ROUNDINGS} (got {rounding!r})")
    if accumulation_bits == 0:
        if compositing == "front_to_back":
            return FloatFrontToBack(termination, with_color)
        return FloatBackToFront(with_color)
    if compositing == "front_to_back":
        return FixedFrontToBack(accumulation_bits, rounding, termination, with_color)
    return FixedBackToFront(accumulation_bits, rounding, with_color)
