r"""Minimum, maximum and clip as one compare and one select: the same values as Dr.Jit's for every non-NaN input.

Dr.Jit 1.5's LLVM backend emits ``dr.minimum`` and ``dr.maximum`` as LLVM's ``llvm.minimum`` /
``llvm.maximum``, the IEEE 754-2019 operations: a NaN in either argument gives NaN, and :math:`-0 < +0`.
x86 has no such instruction, so each lowers to ``vminps`` / ``vmaxps`` plus a NaN test and a masked move,
and, where neither argument is a constant, a sign test and two blends first: 3 to 6 instructions instead of
one. The march's loop holds 22 of them per sample (clips of the TF's four channels, the optical depth's
guards, the segment bounds, the lookup's clamp) and the block walk 11 per block (BENCHMARKS.md,
"review140").

Here :math:`\max(x, b)` is ``select(x > b, x, b)`` and :math:`\min(x, b)` is ``select(x < b, x, b)``,
which LLVM lowers to a single ``vmaxps`` / ``vminps`` (x86's own rule: the second operand unless the
comparison holds) and CUDA to a compare and a select. They are ``dr.maximum`` / ``dr.minimum`` bit for bit
unless

* x or b is NaN: then b (``dr.maximum`` / ``dr.minimum`` give NaN on the LLVM backend; CUDA's
  ``max.f32``, what Dr.Jit emits there, gives the non-NaN operand, b where x is NaN), or
* x and b are zeros of opposite sign in one order: :math:`\max(+0, -0)` here is -0 (``dr.maximum``: +0),
  :math:`\min(-0, +0)` here is +0 (``dr.minimum``: -0). The other order is equal, as is every pair of
  zeros of one sign: :math:`\max(\pm 0, +0) = +0` and :math:`\min(\pm 0, -0) = -0`, so a bound of +0 for
  the maximum (-0 for the minimum) is exact for every non-NaN x.

:func:`clip_of` (the TF's and the optical depth's clips to [0, 1]) keeps a NaN, at one more select per
bound. Each caller says why neither case arises where it uses :func:`max_of` / :func:`min_of` (rcq
refuses grids and TFs holding NaN or Inf: the march's values are finite). Where x or the bound is attached
to Dr.Jit's AD graph, Dr.Jit's own operation is used, so that every derivative, ties included, is what it
was.

:data:`SELECT` False restores Dr.Jit's operations everywhere (the A/B benchmark and
``tests/test_review140.py`` compare the two kernels' images bit for bit).
"""

from __future__ import annotations

import drjit as dr

#: the select forms (False: dr.minimum / dr.maximum, as before review140)
SELECT = True


def _plain(x, b) -> bool:
    return not SELECT or dr.grad_enabled(x) or dr.grad_enabled(b)


def max_of(x, b):
    """:math:`\\max(x, b)`, ``dr.maximum(x, b)`` bit for bit for non-NaN x and b except
    ``(x, b) = (+0, -0)`` (see the module docstring); ``x`` a Dr.Jit array."""
    if _plain(x, b):
        return dr.maximum(x, b)
    return dr.select(x > b, x, b)


def min_of(x, b):
    """:math:`\\min(x, b)`, ``dr.minimum(x, b)`` bit for bit for non-NaN x and b except
    ``(x, b) = (-0, +0)`` (see the module docstring); ``x`` a Dr.Jit array."""
    if _plain(x, b):
        return dr.minimum(x, b)
    return dr.select(x < b, x, b)


def clip_of(x, lo, hi):
    """``dr.clip(x, lo, hi)`` (the maximum, then the minimum) bit for bit for every x, NaN included (a NaN
    stays NaN: ``tf.eval`` of NaN is NaN, tests/test_review17.py), for constant bounds lo < hi with lo not
    -0 and hi not +0: two compares and two selects, ``select(x <= lo, lo, select(x >= hi, hi, x))`` (where
    x equals a bound, the bound: the same value, and for lo = +0 the +0 that ``dr.maximum(-0, +0)``
    gives)."""
    if _plain(x, lo) or dr.grad_enabled(hi):
        return dr.clip(x, lo, hi)
    return dr.select(x <= lo, lo, dr.select(x >= hi, hi, x))


#: (review289) physical mode's extinction :math:`\max(v, 0)\,s` differentiated in the data from above where the
#: value is exactly 0: :math:`\partial\tau/\partial v = s\,\ell\,[v \ge 0]` (:func:`density_slope`,
#: :func:`density`), the derivative of ``prbvolpath``'s :math:`\sigma_t = s\,v` (no clamp) wherever the data are not
#: negative, and the gradient marches visit the skip blocks whose data are all 0 (:func:`rcq.march.skip.empty_blocks`,
#: "Gradients"). False: :math:`[v > 0]`, the clamped side, and those blocks skipped (the code before: a density at 0
#: got no gradient, a fit clipping at 0 stuck there; review281 measured 4.3 % of the gradient over the MNI scan's
#: zero voxels missing, 27 standard errors of prbvolpath's)
DENSITY_SLOPE_AT_ZERO = True


def density_slope(v):
    """The mask of :math:`\\partial \\max(v, 0) / \\partial v`: ``v >= 0`` (the derivative from above at v = 0,
    :data:`DENSITY_SLOPE_AT_ZERO`), or ``v > 0`` (the switch off: the clamped side)."""
    return v >= 0.0 if DENSITY_SLOPE_AT_ZERO else v > 0.0


def density(v):
    """:math:`\\max(v, 0)` (physical mode's clamped datum): :func:`max_of` where ``v`` is detached (its bits);
    attached, with :data:`DENSITY_SLOPE_AT_ZERO`, ``select(v >= 0, v, 0)``, whose derivative is :math:`[v \\ge 0]`
    (Dr.Jit's ``maximum`` passes a tie's derivative to the bound). The values are the same but a zero's sign (v = -0
    gives -0 here, +0 there), which no optical depth's sum or exponential tells apart."""
    if DENSITY_SLOPE_AT_ZERO and dr.grad_enabled(v):
        return dr.select(v >= 0.0, v, 0.0)
    return max_of(v, 0.0)
