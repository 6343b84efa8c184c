r"""Bits needed for corrected opacities (report, section 3.3), derived.

With f samples per voxel, a voxel opacity :math:`\alpha` becomes the sample
opacity :math:`\alpha' = 1 - (1-\alpha)^{1/f}`. Held with b fractional bits
under a quantizer :math:`Q_b` (``truncate``: :math:`\lfloor x 2^b\rfloor/2^b`;
``nearest``: :math:`\lfloor x 2^b + \tfrac12\rfloor/2^b`):

**Supersampling** (f > 1), :math:`\alpha = \varepsilon` small: the sample must
not vanish, :math:`Q_b(\alpha') > 0`.

* truncate: :math:`\alpha' 2^b \ge 1 \iff b \ge -\log_2\alpha'`, so
  :math:`b = \lceil -\log_2(1 - (1-\varepsilon)^{1/f}) \rceil`: the report's
  formula (it writes the absolute value of the logarithm);
* nearest: :math:`\alpha' 2^b \ge \tfrac12`, one bit fewer:
  :math:`b = \lceil -\log_2\alpha' \rceil - 1`.

**Subsampling** (f < 1), :math:`\alpha = 1 - \varepsilon`: the sample must not
become opaque. Its transmittance is :math:`1 - \alpha' = \varepsilon^{1/f}`.

* truncate (the report's model: the transmittance, truncated, must keep at
  least one LSB, :math:`\varepsilon^{1/f} 2^b \ge 1`):
  :math:`b = \lceil -\tfrac1f \log_2 \varepsilon \rceil`. The report prints
  :math:`\lceil \tfrac1f \log_2\varepsilon \rceil`, which is negative: the
  absolute value is missing, and its intermediate expression
  :math:`1 - \sqrt[f]{1 - [1 - (1 - \varepsilon)]}` garbles
  :math:`1 - \sqrt[f]{\varepsilon}`, which is :math:`\alpha'`, not the
  quantity that must stay representable;
* nearest (:math:`Q_b(\alpha') < 1 \iff \varepsilon^{1/f} 2^b > \tfrac12`):
  :math:`b = \lfloor -\tfrac1f \log_2\varepsilon \rfloor`.

For f = 1 both reduce to the bits that hold :math:`\varepsilon` itself. All
functions are checked against a brute-force search over b in the tests.
"""

from __future__ import annotations

import math
import numbers

from rcq.errors import OptionError


def _is_number(x) -> bool:
    """A real number, Python's or NumPy's (``np.float32(0.01)``, ``np.int64(4)``), not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)  # (NumPy's bool_ is no numbers.Real)


def check(epsilon: float, f: float) -> None:
    """Raise OptionError unless 0 < epsilon < 1 and f > 0."""
    if not (_is_number(epsilon) and 0 < epsilon < 1):
        raise OptionError(f"bits: 'epsilon' must lie in (0, 1) (got {epsilon!r})")
    if not (_is_number(f) and math.isfinite(f) and f > 0):
        raise OptionError(f"bits: 'samples_per_voxel' must be a finite number > 0 (got {f!r})")


def corrected_opacity(alpha: float, f: float) -> float:
    """alpha' = 1 - (1 - alpha)^(1/f) in float64, accurate for small alpha; alpha itself at f = 1."""
    if f == 1:
        return float(alpha)
    return -math.expm1(math.log1p(-alpha) / f)


def transmittance_of_near_opaque(epsilon: float, f: float) -> float:
    """1 - alpha' for a voxel opacity 1 - epsilon: epsilon^(1/f) (one correctly rounded ``pow``: exact where
    the power is a float64, e.g. 0.5^2)."""
    return float(epsilon) ** (1.0 / f)


def _beyond_float64(epsilon, f, what: str) -> OptionError:
    return OptionError(f"bits: {what} of epsilon = {epsilon!r} at samples_per_voxel = {f!r} is below float64's "
                       "smallest value (5e-324): it needs more than 1074 bits; give a larger 'epsilon' or a "
                       "'samples_per_voxel' nearer 1")


def _check_rounding(rounding: str) -> None:
    if rounding not in ("truncate", "nearest"):
        raise OptionError(f"bits: 'rounding' must be 'truncate' or 'nearest' (got {rounding!r})")


def bits_supersampling(epsilon: float, f: float, rounding: str = "truncate") -> int:
    r"""Bits for the corrected opacity of a voxel opacity epsilon to stay nonzero.

    The smallest b with :math:`Q_b(\alpha') > 0` for the float64 :math:`\alpha'`, exactly: with
    :math:`\alpha' = m\,2^e`, :math:`m \in [1/2, 1)` (``frexp``), :math:`\alpha' 2^b \ge 1 \iff
    b \ge 1 - e` (truncate) and :math:`\alpha' 2^b \ge 1/2 \iff b \ge -e` (nearest): the module's
    :math:`\lceil -\log_2\alpha' \rceil` (minus 1), without ``log2``'s rounding, which makes an
    :math:`\alpha'` one ulp below a power of two that power.
    """
    check(epsilon, f)
    _check_rounding(rounding)
    a = corrected_opacity(epsilon, f)
    if a == 0.0:
        raise _beyond_float64(epsilon, f, "the corrected opacity alpha'")
    e = math.frexp(a)[1]
    # truncate: at least 1 (Q_0 of an alpha' below 1 is 0), also where alpha' rounds to 1
    return max(1 - e, 1) if rounding == "truncate" else max(-e, 0)


def bits_subsampling(epsilon: float, f: float, rounding: str = "truncate") -> int:
    r"""Bits for the corrected opacity of a voxel opacity 1 - epsilon to stay below 1.

    The smallest b with :math:`t\,2^b \ge 1` (truncate) or :math:`> 1/2` (nearest) for the transmittance
    :math:`t = \varepsilon^{1/f}` in float64, exactly from :math:`t = m\,2^e` (``frexp``): 1 - e, and for
    nearest -e (1 - e where t is a power of two): the module's :math:`\lceil -\log_2 t \rceil` and
    :math:`\lfloor -\log_2 t \rfloor`, without ``log2``'s rounding.
    """
    check(epsilon, f)
    _check_rounding(rounding)
    t = transmittance_of_near_opaque(epsilon, f)
    if t == 0.0:
        raise _beyond_float64(epsilon, f, "the transmittance epsilon^(1/f)")
    m, e = math.frexp(t)
    if rounding == "truncate":  # at least 1 (t < 1 truncates to 0 with 0 bits), also where t rounds to 1
        return max(1 - e, 1)
    return max(1 - e if m == 0.5 else -e, 0)


# --------------------------------------------------------------------------
# brute force (the twin)


def _q(x: float, b: int, rounding: str) -> int:
    y = math.ldexp(x, b)  # exact scaling by 2^b
    k = math.floor(y)
    # half up from the exact fraction: y + 0.5 rounds up where y lies within half an ulp below a tie
    return k + 1 if rounding == "nearest" and y - k >= 0.5 else k


def bits_supersampling_brute(epsilon: float, f: float, rounding: str = "truncate", b_max: int = 1100) -> int:
    a = corrected_opacity(epsilon, f)
    # alpha' < 1 exactly (float64 may round it to 1): truncated with 0 bits it is 0
    for b in range(1 if rounding == "truncate" else 0, b_max + 1):
        if _q(a, b, rounding) > 0:
            return b
    raise ValueError("no bit count up to b_max")


def bits_subsampling_brute(epsilon: float, f: float, rounding: str = "truncate", b_max: int = 1100) -> int:
    t = transmittance_of_near_opaque(epsilon, f)
    for b in range(1 if rounding == "truncate" else 0, b_max + 1):  # t < 1 exactly, as alpha' above
        y = math.ldexp(t, b)
        ok = y >= 1.0 if rounding == "truncate" else y > 0.5
        if ok:
            return b
    raise ValueError("no bit count up to b_max")
