"""Transfer functions: data value -> colour (RGB) and opacity per voxel length.

Two kinds, both exact in the kernel (no lookup table, so a steep transfer
function is evaluated as steeply as it is written):

* :class:`LinearTF`: piecewise-linear control points ``(value, r, g, b,
  alpha)``, strictly increasing in value, constant beyond the ends.
* :class:`WindowTF`: the report's rectangular classifier: ``color, alpha`` for
  ``lo <= value <= hi``, ``outside_color`` with opacity 0 elsewhere.
* :class:`LevoyTF`: a 2D TF of value and gradient magnitude, Levoy's (1988)
  iso-value contour opacity.

Opacity is the opacity of one voxel length; the ray caster corrects it for
the step (see :mod:`rcq.optics.opacity`). Colours and opacities lie in
[0, 1]. The kernel's parameters are opaque Dr.Jit values, so that editing a
TF (same kind, same number of points) reuses the compiled kernel.

Text forms, used by the XML plugin and the CLI:

* points: ``"v r g b a; v r g b a; ..."`` (commas or spaces between numbers);
* a JSON file: ``{"type": "linear", "points": [[v, r, g, b, a], ...]}`` or
  ``{"type": "window", "lo": 69.2, "hi": 70.8, "color": [1, 1, 1],
  "alpha": 1, "outside_color": [0, 0, 0]}``;
* the forms of VTK, ParaView and 3D Slicer, built as a :class:`LinearTF`:
  a colour transfer function and a separate opacity curve
  (``{"type": "color_opacity", "color": [[v, r, g, b], ...], "opacity":
  [[v, a], ...]}``, :func:`color_opacity_tf`), a colour map by name
  (matplotlib's) over a value range with an opacity curve
  (``{"type": "colormap", "colormap": "bone", "range": [lo, hi],
  "opacity": [[v, a], ...]}``, :func:`colormap_tf`), and a window/level
  ramp (``{"type": "window_level", "window": 400, "level": 40, "alpha":
  0.5}``, :func:`window_level_tf`).
"""

from __future__ import annotations

import json
import math
import numbers
import os
import weakref
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.backend import device_array
from rcq.errors import OptionError, decimal_float, read_json, shown
from rcq.optics.clamp import clip_of


def _is_number(x) -> bool:
    """A real number, Python's or NumPy's (``np.float32(0.5)``: a float32 volume's ``min()``), not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)  # (NumPy's bool_ is no numbers.Real)


def _as_kernel_sees(v) -> np.ndarray:
    """float64 NumPy array of the values ``v`` rounded to float32, as the kernel reads them (the twins of the
    TFs that compare a value with a bound: beyond float32's range, +-inf)."""
    with np.errstate(over="ignore"):
        return np.asarray(v, dtype=np.float64).astype(np.float32).astype(np.float64)


def _f32(x) -> float:
    """``x`` rounded to float32, as the kernel reads it: beyond float32's range +-inf, without NumPy's "overflow
    encountered in cast" RuntimeWarning (s37f: a window of 1e300 warned at each build and render)."""
    with np.errstate(over="ignore"):
        return float(np.float32(x))


def _holds_bool(values) -> bool:
    if isinstance(values, (bool, np.bool_)):
        return True
    if isinstance(values, np.ndarray):
        return values.dtype == bool or (values.dtype == object and any(map(_holds_bool, values.ravel())))
    return isinstance(values, (list, tuple)) and any(map(_holds_bool, values))


def _numbers(name: str, values, what: str) -> np.ndarray:
    """``values`` as a float64 array, or an OptionError naming ``name`` and ``what`` it takes where they are not
    numbers (s37f: a JSON TF's ``"alpha": "a"`` or ``"color": {"r": 1}`` raised NumPy's raw ValueError or
    TypeError, the file not named; a JSON ``true`` was read as 1, a colour of ``true`` as white)."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or _holds_bool(values):
        raise OptionError(f"transfer function: '{name}' must be {what} (got {values!r})")
    return arr


def _unit(name: str, value) -> float:
    """One number in [0, 1] (a TF's ``alpha``)."""
    arr = _numbers(name, value, "a number in [0, 1]")
    if arr.size != 1:
        raise OptionError(f"transfer function: '{name}' must be a number in [0, 1] (got {value!r})")
    return float(_check_unit(name, arr.ravel()[0]))


def _check_unit(name: str, values) -> np.ndarray:
    arr = _numbers(name, values, "numbers in [0, 1]")
    shown = arr.tolist() if arr.ndim else float(arr)  # a list, not a NumPy repr cut over lines
    if not np.all(np.isfinite(arr)):
        raise OptionError(f"transfer function: '{name}' must be finite (got {shown})")
    if np.any(arr < 0) or np.any(arr > 1):
        raise OptionError(f"transfer function: '{name}' must lie in [0, 1] (got {shown})")
    return arr


def _color3(name: str, value) -> np.ndarray:
    arr = np.atleast_1d(_numbers(name, value, "one or three numbers in [0, 1]"))
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,):
        raise OptionError(f"transfer function: '{name}' must be one or three numbers (got {value!r})")
    return _check_unit(name, arr)


#: from this many control points on, a sample's TF segment is found by a binary search over the points'
#: values (log2 K gathers from a table of K entries) instead of a chain of K comparisons and nine selects
#: (:meth:`LinearTF.eval_with_slopes`); the same segment, so the same bits (BENCHMARKS.md, "Many-point TFs":
#: the search 0.74x the chain's time at 32 points, 1.27x at 16)
SEARCH_FROM = 32
#: the same for :meth:`LinearTF.lookup_arrays` (the adjoint's), whose chain is a comparison and an add per
#: point: the search 0.71x its time at 256 points, 1.16x at 128
COUNT_SEARCH_FROM = 256


def _count_at_most(v, X, K: int):
    """Dr.Jit: how many of the K sorted float32 values ``X`` (an array) are <= v, by a bitwise binary
    search (``X[j] <= v`` holds on a prefix of X): 0 below the first and for NaN, K from the last on."""
    n = mi.UInt32(0)
    step = 1 << (K.bit_length() - 1)  # the largest power of two <= K
    while step:
        cand = n + step
        ok = (cand <= K) & (dr.gather(mi.Float, X, dr.minimum(cand, K) - 1) <= v)
        n = dr.select(ok, cand, n)
        step >>= 1
    return n


#: (review286) a linear TF's chain (:meth:`LinearTF.eval_with_slopes`, opaque points) gives its numbers that are equal
#: in float32 (their bits: 0 and -0 apart) one opaque value, not one each: the same values in the same operations, so
#: the same bits. LLVM then folds a select between equal values and keeps fewer loop invariants: the throughput
#: scene's TF holds 21 distinct values among its 45 numbers (0, 1, 2 and 0.9 repeat): its frame 0.93 to 0.99 of the
#: time with the switch off in seven alternated runs at load 8 to 18 (resolved beyond the A/A's 0.98 to 1.04 in three),
#: its CPU time 0.93 to 0.96 (A/A 0.98 to 1.01; ``kernel_tf="literal"``, which folds the same way and takes no
#: registers, 0.85 to 0.93); on a TF of 39 distinct numbers nothing resolved (BENCHMARKS.md, "review286"). Its cost:
#: the march kernel depends on which of the TF's numbers are equal, so a TF edit that makes two of them equal or
#: unequal compiles again, where off keeps one kernel per number of points (``tests/march/test_kernel_reuse.py``,
#: issue 17's reuse); which is why it is off. False: every number its own opaque value (the code before)
SHARE_EQUAL_NUMBERS = False


def _shared(make):
    """``make`` (a float to a Dr.Jit value) memoized by the float32 bits of its argument
    (:data:`SHARE_EQUAL_NUMBERS`): equal numbers one variable, 0 and -0 two."""
    seen: dict = {}

    def op(x):
        key = np.float32(x).tobytes()
        if key not in seen:
            seen[key] = make(x)
        return seen[key]

    return op


#: the kernel's opaque copies of a :class:`LinearTF`'s numbers (its values, colours, opacities and slopes) made once
#: per TF object and variant and reused by every later :meth:`LinearTF.eval_with_slopes` (False: made again at every
#: call, the code before: one ``dr.opaque`` per number, each a one-element buffer and its memset, 126 a frame for the
#: MNI scan's 7 points, 252 a grid-data gradient, 89 % of the Memset kernels in Dr.Jit's history; review254). The
#: same variables' values, so the same kernel and the same bits. A TF is immutable (frozen, its points read-only):
#: an edit (``params.update()``) makes a new object, which misses the cache.
CACHE_OPAQUE = True
_OPAQUE: dict = {}  # (id(tf), mi.Float) -> (X, Cs, S) or (X, table); dropped when the TF is collected


def _opaque_of(tf, kind: str, build):
    """``build()`` for ``tf`` in the current variant, made once (:data:`CACHE_OPAQUE`); ``kind`` names what
    ``build`` makes (``"search"``: the searched table, ``"chain"``: the chain's numbers, ``"chain-shared"``: those of
    :data:`SHARE_EQUAL_NUMBERS`), so that one TF evaluated
    both ways (a ``SEARCH_FROM`` changed between renders, as tests/optics/test_transfer_search.py does) is given
    each its own (before: the chain's numbers handed to the search, "too many values to unpack")."""
    if not CACHE_OPAQUE:
        return build()
    key = (id(tf), kind, mi.Float)
    hit = _OPAQUE.get(key)
    if hit is not None and hit[0] is tf.points:  # (the points object too: a reused id of a collected TF misses)
        return hit[1]
    out = build()
    if hit is None:
        weakref.finalize(tf, _drop_opaque, id(tf))
    _OPAQUE[key] = (tf.points, out)
    return out


def _drop_opaque(ident: int) -> None:
    for key in [k for k in _OPAQUE if k[0] == ident]:
        _OPAQUE.pop(key, None)


#: float32's largest value and its smallest normal (the CPU backend flushes smaller magnitudes to 0)
_F32_MAX, _F32_TINY = float(np.finfo(np.float32).max), float(np.finfo(np.float32).tiny)


class PointError(OptionError):
    """A linear TF's control point that :class:`LinearTF` refuses, with where it is: ``row`` (from 0), ``column``
    of the point's row (0 its value, 1 to 3 its r, g, b, 4 its alpha) and ``reason``: ``'finite'``,
    ``'increasing'`` (its value not above the point before's) or ``'range'`` (a colour or opacity outside [0, 1]).
    A caller that assigned some columns (``mi.traverse``'s ``tf_points_*`` keys) names its key by these, not by
    the message's words."""

    def __init__(self, message: str, *, row: int | None = None, column: int | None = None,
                 reason: str | None = None):
        super().__init__(message)
        self.row, self.column, self.reason = row, column, reason


def _check_float32_segments(pts: np.ndarray) -> None:
    """OptionError where the kernel's float32 cannot evaluate a segment: values further apart than
    float32's range (``v - x_k`` overflows: NaN), or a colour or opacity slope below its smallest normal
    (flushed to 0: the segment would be flat)."""
    for k in range(pts.shape[0] - 1):
        (x0, x1), width = pts[k:k + 2, 0], pts[k + 1, 0] - pts[k, 0]
        where = f"transfer function: control points {k + 1} and {k + 2} (values {x0:g}, {x1:g})"
        if width > _F32_MAX:
            raise OptionError(f"{where} lie {width:g} apart, beyond float32's range ({_F32_MAX:.4g}): the "
                              "kernel's differences overflow (NaN); rescale the data (and the TF's values)")
        slopes = np.abs(pts[k + 1, 1:] - pts[k, 1:]) / width
        if np.any((slopes > 0) & (slopes < _F32_TINY)):
            raise OptionError(f"{where}: a colour or opacity changes by {float(slopes[slopes > 0].min()):.3g} "
                              f"per unit value, below float32's smallest normal ({_F32_TINY:.3g}), which the "
                              "backend flushes to 0 (the segment would be flat); rescale the data (and the "
                              "TF's values)")


def check_float32_distinct(values, name: str) -> None:
    """OptionError naming ``name`` and the two points where increasing float64 ``values`` round to the
    same float32 value: the kernel compares samples with the float32 positions, so it would jump from the
    first point's segment to the second's there (a value equal to the first point takes the second's
    colour), which the user writing two distinct values did not mean (measured at v = 1 of points 1 and
    1.00000001: (0.0006, 0.9998, 0.0003) where the float64 ramp between them gives (0.957, 0.301, 0.215)).
    Refused where a user writes the values (``tf_points``, a TF file, ``integrator.tf_points_value``), as
    equal values are: a :class:`LinearTF` built in code keeps such a tie as the kernel's jump
    (``lookup_arrays`` guards its zero span; :meth:`LinearTF.eval_ref` jumps there too)."""
    x = np.asarray(values, dtype=np.float64)
    with np.errstate(over="ignore"):
        f = x.astype(np.float32)
    same = np.flatnonzero((np.diff(f) <= 0) & (np.diff(x) > 0))  # (equal or decreasing: the caller's check)
    if same.size:
        k = int(same[0])
        step = float(np.spacing(np.float32(abs(f[k]))))
        raise OptionError(
            f"transfer function: control points {k + 1} and {k + 2} of {name} (values {float(x[k])!r} and "
            f"{float(x[k + 1])!r}) round to the same float32 value {float(f[k])!r}, which is what the kernel "
            f"compares samples with: values must be strictly increasing in float32 (at least {step:.3g} apart "
            "there); merge the two points or move one")


def flushed_opacities(tf, ratio: float) -> list[tuple[str, float, float]]:
    """``(where, alpha, tau)`` of the TF's positive opacities (a linear TF's control points, a window's or a
    Levoy TF's ``alpha``) that the float32 kernel turns into exactly 0 on a whole step of ``ratio`` opacity
    units (the step over ``opacity_unit_distance``, 1/f by default): the opacity itself below float32's
    smallest normal (1.18e-38), or its step's optical depth ``tau = -ln(1 - alpha) * ratio`` below it. The
    kernel computes with subnormal numbers flushed to 0 (measured: a constant opacity 1.18e-38 rendered
    9.4e-38 across 8 voxels at f = 1 and 0 at f = 4; the largest subnormal 0 at both), so the medium renders
    as 0 where the TF takes such an opacity, off the exact image by less than 1.2e-38 a step. Other TF kinds
    (differentiated arrays): none."""
    if tf.kind == "linear":
        rows = [(f"control point {i + 1} (value {row[0]:g})", float(row[4])) for i, row in enumerate(tf.points)]
    elif tf.kind in ("window", "levoy"):
        rows = [(f"{tf.kind} 'alpha'", float(tf.alpha))]
    else:
        return []
    out = []
    for where, a in rows:
        tau = -math.log1p(-a) * ratio if 0.0 < a < 1.0 else math.inf
        if 0.0 < a and (a < _F32_TINY or tau < _F32_TINY):
            out.append((where, a, tau))
    return out


def segment_interpolants(X, K: int, k, v, color, alpha):
    """``(k, k1, t, raw_c, raw_a)`` of :meth:`LinearTF.lookup_arrays` once the segment ``k`` of ``v`` is known:
    ``k1 = min(k + 1, K - 1)``, the weight t clamped to [0, 1] (0 on a segment of width 0) and the unclipped
    interpolants of the point arrays ``color`` and ``alpha``. One function for every way of finding k (the count
    here, the walk's known segment in :func:`rcq.volume.preintegrate._lookup_near`), so that they give the same
    bits."""
    k1 = dr.minimum(k + 1, K - 1)
    x0, x1 = dr.gather(mi.Float, X, k), dr.gather(mi.Float, X, k1)
    span = x1 - x0
    t = dr.select(span > 0.0, dr.clip((v - x0) / dr.select(span > 0.0, span, 1.0), 0.0, 1.0), 0.0)
    c0, c1 = dr.gather(mi.Color3f, color, k), dr.gather(mi.Color3f, color, k1)
    a0, a1 = dr.gather(mi.Float, alpha, k), dr.gather(mi.Float, alpha, k1)
    return k, k1, t, dr.fma(t, c1 - c0, c0), dr.fma(t, a1 - a0, a0)


@dataclass(frozen=True)
class LinearTF:
    """Piecewise-linear transfer function through control points.

    Args:
        points: array-like of shape (K, 5), K >= 1, rows ``(value, r, g, b,
            alpha)`` with strictly increasing, finite values and colours and
            opacities in [0, 1].
    """

    points: np.ndarray = field(repr=False)
    kind = "linear"
    needs_gradient = False

    def __post_init__(self):
        try:
            pts = np.array(self.points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            rows = self.points if isinstance(self.points, (list, tuple)) else None
            for i, row in enumerate(rows or ()):  # a row of another length, or a string in one: named (was NumPy's
                # "setting an array element with a sequence. The requested array has an inhomogeneous shape ...")
                try:
                    vals = np.array(row, dtype=np.float64)
                except (TypeError, ValueError):
                    raise OptionError(f"transfer function: 'points' row {i + 1} ({row!r}) must be 5 numbers (value "
                                      "r g b alpha)") from None
                if vals.shape != (5,):
                    raise OptionError(f"transfer function: 'points' row {i + 1} ({row!r}) has {vals.size} numbers; "
                                      "each row is 5: value r g b alpha") from None
            raise OptionError(f"transfer function: 'points' must be numbers: {exc}") from None
        if pts.ndim != 2 or pts.shape[1] != 5 or pts.shape[0] < 1:
            raise OptionError(
                "transfer function: 'points' must be rows of 5 numbers (value r g b alpha), "
                f"got shape {pts.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(pts[:, 0]))
        if bad.size:  # the row named, as the colour and opacity checks below name theirs
            i = int(bad[0])
            raise PointError(f"transfer function: control point {i + 1}: its value must be finite "
                             f"(got {pts[i, 0]:g}); control-point values must be finite", row=i, column=0,
                             reason="finite")
        down = np.flatnonzero(np.diff(pts[:, 0]) <= 0)
        if down.size:
            k = int(down[0])
            raise PointError(
                f"transfer function: control point {k + 2} (value {pts[k + 1, 0]:g}) is not above control point "
                f"{k + 1} (value {pts[k, 0]:g}): control-point values must be strictly increasing "
                f"(got {pts[:, 0].tolist()})", row=k + 1, column=0, reason="increasing"
            )
        _check_float32_segments(pts)
        for i, row in enumerate(pts):
            for j, name in enumerate(("r", "g", "b", "alpha"), 1):
                x = row[j]
                if not (math.isfinite(x) and 0.0 <= x <= 1.0):
                    finite = math.isfinite(x)
                    what = "lie in [0, 1]" if finite else "be finite"
                    shown = f"{x:g}"
                    if finite and 0.0 <= float(shown) <= 1.0:  # an optimiser's 1.0000033 showed as 1
                        shown = repr(float(x))
                    raise PointError(f"transfer function: control point {i + 1} (value {row[0]:g}): "
                                     f"{name} must {what} (got {shown})", row=i, column=j,
                                     reason="range" if finite else "finite")
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)

    def max_alpha_over(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Largest opacity the TF takes on each value interval [lo, hi] (element-wise arrays)."""
        x, a = self.points[:, 0], self.points[:, 4]
        out = np.maximum(np.interp(lo, x, a), np.interp(hi, x, a))
        for xk, ak in zip(x, a, strict=True):
            out = np.where((lo <= xk) & (xk <= hi), np.maximum(out, ak), out)
        return out

    def opacity_support(self) -> tuple[float, float]:
        """``(lo, hi)``: :meth:`eval`'s opacity is exactly 0 at every float32 v < lo and v >= hi (the
        pre-integration table skips its sub-segments there). Below the control point before the first
        with a nonzero opacity, the segment selected has opacity 0 at both ends (slope 0); from the point
        after the last such one on, too; the kernel compares v with the points' float32 values. ``(inf,
        -inf)`` where every opacity is 0; -inf / inf where the end point's opacity holds beyond it."""
        a = self.points[:, 4]
        nz = np.flatnonzero(a > 0.0)
        if nz.size == 0:
            return math.inf, -math.inf
        x = self.points[:, 0].astype(np.float32).astype(np.float64)
        lo = -math.inf if nz[0] == 0 else float(x[nz[0] - 1])
        hi = math.inf if nz[-1] == len(a) - 1 else float(x[nz[-1] + 1])
        return lo, hi

    # -- kernel ------------------------------------------------------------
    def eval(self, v, finite: bool = False, literal: bool = False):
        """Dr.Jit: colour (``mi.Color3f``) and opacity (``mi.Float``) at ``v``; ``finite``: the caller's word that
        v is never infinite (a finite grid's lookup), which drops the guard for v = +-inf (:meth:`_finish`).
        ``literal``: the control points enter the kernel as literals, not opaque values (review234: the same
        float32 values in the same operations, so the same bits; a kernel per TF instead of one per number of
        points, see :data:`rcq.volume.classify.LITERAL_TF`)."""
        return self.eval_with_slopes(v, finite, literal)[:2]

    def eval_with_slopes(self, v, finite: bool = False, literal: bool = False):
        r"""Dr.Jit: ``(colour, opacity, dcolour/dv, dopacity/dv)`` at ``v``; colour and opacity are
        :meth:`eval`'s, bit for bit (it is this with the slopes dropped).

        On the segment :math:`[x_k, x_{k+1})` that v falls into, each channel is
        :math:`\mathrm{clip}(c_k + s_k (v - x_k), 0, 1)` with the segment's slope :math:`s_k`
        (0 below the first point and from the last on), so its derivative is :math:`s_k` where the line
        lies strictly inside (0, 1) and 0 where it is clipped, at the bounds included: the derivative
        Dr.Jit's AD takes of the same expression (``clip`` is ``maximum(minimum(x, 1), 0)``, whose ties pass
        the gradient to the bound). At a control point the segment to its right is taken, as the
        selection does; a TF of one point is constant (slopes 0). ``literal``: as :meth:`eval`'s."""
        pts = self.points
        K = pts.shape[0]
        op = (lambda x: mi.Float(float(x))) if literal else (lambda x: dr.opaque(mi.Float, float(x)))  # noqa: E731
        if K == 1:
            c = mi.Color3f(op(pts[0, 1]), op(pts[0, 2]), op(pts[0, 3]))
            zero = mi.Float(0.0)
            return c + 0.0 * v, op(pts[0, 4]) + 0.0 * v, mi.Color3f(zero, zero, zero), zero
        slopes = np.diff(pts[:, 1:], axis=0) / np.diff(pts[:, 0])[:, None]
        slopes = np.vstack([slopes, np.zeros((1, 4))])  # constant past the last point
        if K >= SEARCH_FROM:  # the segment k of the chain below (the last with v >= x_k), searched
            # (K, 8): c, s; gathered four at a time, so from aligned memory (rcq.backend.device_array)
            X, table = _opaque_of(self, "search", lambda: (
                mi.Float(pts[:, 0].astype(np.float32)),
                device_array(mi.Float, np.hstack([pts[:, 1:], slopes]).astype(np.float32).ravel())))
            n = _count_at_most(v, X, K)
            k = dr.maximum(n, 1) - 1
            x_sel = dr.gather(mi.Float, X, k)
            c_sel = dr.gather(mi.Vector4f, table, 2 * k)
            s_sel = dr.select(n == 0, 0.0, dr.gather(mi.Vector4f, table, 2 * k + 1))  # below the first: flat
            c_sel, s_sel = [c_sel[j] for j in range(4)], [s_sel[j] for j in range(4)]
            return self._finish(v, x_sel, c_sel, s_sel, finite)
        share = SHARE_EQUAL_NUMBERS and not literal  # (literals that are equal are one constant already)

        def numbers():
            mk = _shared(op) if share else op
            return ([mk(x) for x in pts[:, 0]], [[mk(c) for c in row] for row in pts[:, 1:]],
                    [[mk(c) for c in row] for row in slopes])

        X, Cs, S = numbers() if literal else _opaque_of(self, "chain-shared" if share else "chain", numbers)
        # Select, per sample, the segment [x_k, x_k+1) it falls into; below
        # the first point the first value holds, above the last the last.
        x_sel, c_sel, s_sel = X[0], list(Cs[0]), [mi.Float(0.0)] * 4
        for k in range(K):
            m = v >= X[k]
            x_sel = dr.select(m, X[k], x_sel)
            for j in range(4):
                c_sel[j] = dr.select(m, Cs[k][j], c_sel[j])
                s_sel[j] = dr.select(m, S[k][j], s_sel[j])
        return self._finish(v, x_sel, c_sel, s_sel, finite)

    @staticmethod
    def _finish(v, x_sel, c_sel, s_sel, finite: bool = False):
        """The segment's line at v, clipped, and its slopes where it is not clipped. ``finite``: v is never
        +-inf, so the guard below selects v - x_sel on every lane and is left out (the same bits; review177)."""
        # v = +-inf lies beyond the ends, where every slope is 0: 0 * inf would be NaN, not the end value
        dv = v - x_sel if finite else dr.select(dr.isinf(v), 0.0, v - x_sel)
        raw = [dr.fma(s_sel[j], dv, c_sel[j]) for j in range(4)]
        # Rounding can push a steep segment a hair past its end values. (clip_of: dr.clip's bits for every
        # non-NaN value, rcq.optics.clamp; raw is finite for finite v, and v = +-inf gives the end values)
        out = [clip_of(o, 0.0, 1.0) for o in raw]
        d = [dr.select((o > 0.0) & (o < 1.0), s_sel[j], 0.0) for j, o in enumerate(raw)]
        return mi.Color3f(out[0], out[1], out[2]), out[3], mi.Color3f(d[0], d[1], d[2]), d[3]

    def eval_arrays(self, v, color, alpha):
        r"""Dr.Jit, differentiable in the control points' colours and opacities.

        ``color`` (``mi.Color3f``, K entries) and ``alpha`` (``mi.Float``, K)
        replace the points' columns and stay attached to the AD graph: the
        sample's segment k (``x_k <= v < x_{k+1}``, counted against the
        positions, which are not differentiated) is found by comparisons, its
        end values gathered and interpolated,
        :math:`c = c_k + (c_{k+1} - c_k)\,t`, :math:`t = (v - x_k)/(x_{k+1} -
        x_k)` clamped to [0, 1] (the first value below the first point, the last
        above the last). The gather's adjoint scatter-adds
        :math:`\partial c/\partial c_k = 1 - t`, :math:`\partial c/\partial
        c_{k+1} = t`. Equal to :meth:`eval` up to float32 rounding (a
        different but equivalent formula): a replay uses this form in both
        of its passes.
        """
        *_, raw_c, raw_a = self.lookup_arrays(v, color, alpha)
        return dr.clip(raw_c, 0.0, 1.0), dr.clip(raw_a, 0.0, 1.0)

    def lookup_arrays(self, v, color, alpha):
        """:meth:`eval_arrays` before its clips: ``(k, k1, t, raw_c, raw_a)``, the segment's end indices
        ``k1 = min(k + 1, K - 1)``, the weight t and the unclipped interpolants (the explicit adjoint,
        :mod:`rcq.march.adjoint_tf`, reads them; the same arithmetic, so the same bits)."""
        pts = self.points
        K = pts.shape[0]
        X = mi.Float(pts[:, 0].astype(np.float32))
        if K >= COUNT_SEARCH_FROM:  # the count below, searched (v >= x_0 for every k > 0)
            k = dr.maximum(_count_at_most(v, X, K), 1) - 1
        else:
            k = mi.UInt32(0)
            for j in range(1, K):
                k += dr.select(v >= dr.opaque(mi.Float, float(pts[j, 0])), mi.UInt32(1), mi.UInt32(0))
        return segment_interpolants(X, K, k, v, color, alpha)

    # -- float64 twin -----------------------------------------------------
    def eval_ref(self, v):
        """NumPy float64: ``(rgb (..., 3), alpha (...))`` at values ``v``. Where consecutive positions of a TF
        built in code round to one float32 value (which the kernel compares with), both take that value: the
        TF jumps there to the later point's segment (a value at the tie takes it), as the kernel's does (the
        float64 ramp between them, one float64 ulp wide, gave red at v = 1 of points 1 and
        1.0000000000000002 where the kernel gave green). Other positions stay float64."""
        v = np.asarray(v, dtype=np.float64)
        x = self.points[:, 0]
        with np.errstate(over="ignore"):
            x32 = x.astype(np.float32)
        tie = np.diff(x32) == 0
        if not tie.any():
            rgb = np.stack([np.interp(v, x, self.points[:, j]) for j in (1, 2, 3)], axis=-1)
            return rgb, np.interp(v, x, self.points[:, 4])
        x = x.copy()
        at = np.r_[tie, False] | np.r_[False, tie]
        x[at] = x32[at]
        y = self.points[:, 1:]
        K = x.size
        k = np.searchsorted(x, v, side="right") - 1  # the last point at or below v: -1 below the first
        j = np.clip(k, 0, K - 2)
        mid = (k >= 0) & (k < K - 1)  # x_k <= v < x_(k+1): a segment of positive width
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(mid, (v - x[j]) / (x[j + 1] - x[j]), 0.0)
        out = np.where(mid[..., None], y[j] + t[..., None] * (y[j + 1] - y[j]), y[np.clip(k, 0, K - 1)])
        out = np.where(np.isnan(v)[..., None], np.nan, out)
        return out[..., :3], out[..., 3]

    def alpha_ref(self, v):
        """:meth:`eval_ref`'s opacities alone, the same values, without its colours (three more
        interpolations and a (..., 3) float64 array: 1.6 of the 2.0 s that the checks of a 256^3 scan's
        TF took, which read opacities only)."""
        x = self.points[:, 0]
        with np.errstate(over="ignore"):
            tie = np.diff(x.astype(np.float32)) == 0
        if tie.any():
            return self.eval_ref(v)[1]
        return np.interp(np.asarray(v, dtype=np.float64), x, self.points[:, 4])

    def to_json(self) -> dict:
        return {"type": "linear", "points": self.points.tolist()}


@dataclass(frozen=True)
class WindowTF:
    """The rectangular window classifier of the report (section 2.1).

    ``color`` and ``alpha`` for ``lo <= v <= hi``; ``outside_color`` and
    opacity 0 elsewhere.
    """

    lo: float
    hi: float
    color: tuple = (1.0, 1.0, 1.0)
    alpha: float = 1.0
    outside_color: tuple = (0.0, 0.0, 0.0)
    kind = "window"
    needs_gradient = False

    def __post_init__(self):
        for name in ("lo", "hi"):
            val = getattr(self, name)
            if not _is_number(val) or not math.isfinite(val):
                raise OptionError(f"transfer function: window '{name}' must be a finite number (got {val!r})")
        # or equal in float32, as the kernel compares them (a traversed end is float32, an XML one float64:
        # 0.6 and 0.6 differ)
        same = _f32(self.lo) == _f32(self.hi)
        if not (self.lo <= self.hi or same):
            raise OptionError(f"transfer function: window needs lo <= hi (got lo={shown(self.lo)}, "
                              f"hi={shown(self.hi)}): give the integrator's 'tf_lo' at most its 'tf_hi' (a JSON "
                              "TF's 'lo' and 'hi')")
        object.__setattr__(self, "color", tuple(_color3("color", self.color)))
        object.__setattr__(self, "outside_color", tuple(_color3("outside_color", self.outside_color)))
        object.__setattr__(self, "alpha", _unit("alpha", self.alpha))
        object.__setattr__(self, "lo", float(self.lo))
        object.__setattr__(self, "hi", float(self.hi))

    def max_alpha_over(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return np.where((hi >= self.lo) & (lo <= self.hi), self.alpha, 0.0)

    def opacity_support(self) -> tuple[float, float]:
        """``(lo, hi)``: :meth:`eval`'s opacity is exactly 0 at every float32 v < lo and v > hi (as
        :meth:`LinearTF.opacity_support`, the kernel comparing with the ends' float32 values; a window of
        opacity 0 has none)."""
        if self.alpha <= 0.0:
            return math.inf, -math.inf
        return _f32(self.lo), _f32(self.hi)

    def eval(self, v):
        op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
        inside = (v >= op(self.lo)) & (v <= op(self.hi))
        c = [dr.select(inside, op(a), op(b)) for a, b in zip(self.color, self.outside_color, strict=True)]
        return mi.Color3f(*c), dr.select(inside, op(self.alpha), 0.0)

    def eval_ref(self, v):
        # The kernel compares float32 values against float32 bounds; so does the twin: a value given in
        # float64 is compared as the kernel sees it, so v = lo or hi lies inside (0.1 is below float32(0.1)).
        v = _as_kernel_sees(v)
        lo, hi = _f32(self.lo), _f32(self.hi)
        inside = (v >= lo) & (v <= hi)
        rgb = np.where(inside[..., None], np.array(self.color), np.array(self.outside_color))
        return rgb, np.where(inside, self.alpha, 0.0)

    def alpha_ref(self, v):
        """:meth:`eval_ref`'s opacities alone (the same values), without its colours."""
        v = _as_kernel_sees(v)
        lo, hi = _f32(self.lo), _f32(self.hi)
        return np.where((v >= lo) & (v <= hi), self.alpha, 0.0)

    def to_json(self) -> dict:
        return {"type": "window", "lo": self.lo, "hi": self.hi, "color": list(self.color),
                "alpha": self.alpha, "outside_color": list(self.outside_color)}


@dataclass(frozen=True)
class LevoyTF:
    """Levoy's (1988) iso-value contour classifier, a 2D TF of value and gradient.

    .. math::

        \\alpha(v, |g|) = \\alpha_v \\max\\Big(0,\\ 1 - \\frac{|v - v_{iso}|}{r\\,|g|}\\Big),

    with :math:`|g|` the gradient magnitude per voxel length h (so r is a
    thickness in voxels): a shell of constant thickness around the iso-surface
    whatever the local slope. Where :math:`|g| = 0`, opacity
    :math:`\\alpha_v` exactly at the iso-value and 0 elsewhere. Colour
    constant.
    """

    iso: float
    radius: float = 1.0
    color: tuple = (1.0, 1.0, 1.0)
    alpha: float = 1.0
    kind = "levoy"
    needs_gradient = True

    def __post_init__(self):
        if not (_is_number(self.iso) and math.isfinite(self.iso)):
            raise OptionError(f"transfer function: levoy 'iso' must be a finite number (got {self.iso!r}): the "
                              "integrator's 'tf_iso' (a JSON TF's 'iso')")
        if not (_is_number(self.radius) and math.isfinite(self.radius) and self.radius > 0):
            raise OptionError(f"transfer function: levoy 'radius' must be > 0 voxels (got {self.radius!r}): the "
                              "integrator's 'tf_radius' (a JSON TF's 'radius')")
        object.__setattr__(self, "color", tuple(_color3("color", self.color)))
        object.__setattr__(self, "alpha", _unit("alpha", self.alpha))
        object.__setattr__(self, "iso", float(self.iso))
        object.__setattr__(self, "radius", float(self.radius))

    def max_alpha_over(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return np.full(np.shape(lo), self.alpha)

    def eval(self, v, gmag):
        op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
        dist = dr.abs(v - op(self.iso))
        width = op(self.radius) * gmag
        frac = dr.select(width > 0.0, 1.0 - dist / dr.select(width > 0.0, width, 1.0),
                         dr.select(dist == 0.0, 1.0, 0.0))
        a = op(self.alpha) * dr.clip(frac, 0.0, 1.0)
        return mi.Color3f(*(op(c) for c in self.color)) + 0.0 * v, a

    def eval_ref(self, v, gmag):
        # v as the kernel sees it (float32), against the float32 iso: v = iso is at distance 0
        v, gmag = _as_kernel_sees(v), np.asarray(gmag, dtype=np.float64)
        dist = np.abs(v - _f32(self.iso))
        width = self.radius * gmag
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(width > 0, 1.0 - dist / width, np.where(dist == 0, 1.0, 0.0))
        a = self.alpha * np.clip(frac, 0.0, 1.0)
        return np.broadcast_to(np.array(self.color), a.shape + (3,)), a

    def to_json(self) -> dict:
        return {"type": "levoy", "iso": self.iso, "radius": self.radius, "color": list(self.color),
                "alpha": self.alpha}


TransferFunction = LinearTF | WindowTF | LevoyTF
TF_CLASSES = (LinearTF, WindowTF, LevoyTF)


def parse_points(text: str) -> np.ndarray:
    """Parse ``"v r g b a; v r g b a; ..."`` into a (K, 5) array."""
    rows = [r.strip() for r in str(text).replace("\n", ";").split(";") if r.strip()]
    if not rows:
        raise OptionError("transfer function: 'tf_points' is empty; expected 'v r g b a; v r g b a; ...'")
    out = []
    for row in rows:
        parts = row.replace(",", " ").replace(":", " ").split()
        if len(parts) != 5:
            # several rows run together (review153: "0 0 0 0 0, 1 1 1 1 1", commas between the rows as in
            # Mitsuba's vectors): the rows are separated by ';'
            rows_hint = (f" ({len(parts)} numbers: separate the control points with ';', 'v r g b a; v r g b a')"
                         if len(parts) > 5 and len(parts) % 5 == 0 and ";" not in str(text) else "")
            raise OptionError(
                f"transfer function: 'tf_points' row {row!r} must have 5 numbers (value r g b alpha){rows_hint}"
            )
        try:
            # (s37f: a number as Mitsuba's XML reads one; float() also read "1_0" as 10 and "１" as 1)
            out.append([decimal_float(p) for p in parts])
        except ValueError:
            raise OptionError(f"transfer function: 'tf_points' row {row!r} holds a non-number") from None
    return np.array(out)


def _curve(name: str, rows, width: int) -> np.ndarray:
    """Rows ``(value, c1, ...)`` of ``width`` numbers, values strictly increasing, sorted as given."""
    try:
        arr = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"transfer function: '{name}' must be rows of {width} numbers (got {rows!r})") from None
    if arr.ndim != 2 or arr.shape[1] != width or arr.shape[0] < 1:
        raise OptionError(f"transfer function: '{name}' must be rows of {width} numbers (got shape {arr.shape})")
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        i = int(bad[0])
        raise OptionError(f"transfer function: '{name}' must be finite (row {i + 1}: {arr[i].tolist()})")
    down = np.flatnonzero(np.diff(arr[:, 0]) <= 0)
    if down.size:
        k = int(down[0])
        raise OptionError(f"transfer function: the values of '{name}' must be strictly increasing (row {k + 2}, "
                          f"value {arr[k + 1, 0]:g}, is not above row {k + 1}, value {arr[k, 0]:g}; got "
                          f"{arr[:, 0].tolist()})")
    check_float32_distinct(arr[:, 0], f"'{name}'")
    out = np.flatnonzero(np.any((arr[:, 1:] < 0) | (arr[:, 1:] > 1), axis=1))
    if out.size:  # the row as written (was "'the colours or opacities of 'opacity'' must lie in [0, 1]", all rows)
        i = int(out[0])
        what = "colour" if width == 4 else "opacity" if width == 2 else "values"
        raise OptionError(f"transfer function: '{name}' row {i + 1} (value {arr[i, 0]:g}): its {what} must lie in "
                          f"[0, 1] (got {', '.join(f'{v:g}' for v in arr[i, 1:])})")
    return arr


def color_opacity_tf(color, opacity) -> LinearTF:
    """A colour curve and a separate opacity curve (VTK's ``vtkColorTransferFunction`` and
    ``vtkPiecewiseFunction``, as ParaView and 3D Slicer store them) as one :class:`LinearTF`.

    Args:
        color: rows ``(value, r, g, b)``, values strictly increasing.
        opacity: rows ``(value, alpha)``, values strictly increasing.

    Both are piecewise linear and constant beyond their ends; the result has
    a control point at every value of either curve, so it equals both
    exactly (the product form of a 1D RGBA TF).
    """
    c = _curve("color", color, 4)
    o = _curve("opacity", opacity, 2)
    xs = np.union1d(c[:, 0], o[:, 0])
    # a colour point and an opacity point apart in float64 but one float32 value (a percentile preset on a
    # constant scan) would be two points the kernel cannot tell apart, refused where the TF is read back
    # (a scene's tf_points): such a group becomes one point at its float32 value, both curves taken there
    with np.errstate(over="ignore"):
        f32 = xs.astype(np.float32)
    if np.any(np.diff(f32) <= 0):
        groups = np.concatenate([[0], np.flatnonzero(np.diff(f32) > 0) + 1])
        sizes = np.diff(np.append(groups, len(xs)))
        xs = np.where(sizes > 1, f32[groups].astype(np.float64), xs[groups])
    rgb = [np.interp(xs, c[:, 0], c[:, j]) for j in (1, 2, 3)]
    return LinearTF(np.column_stack([xs, *rgb, np.interp(xs, o[:, 0], o[:, 1])]))


def _colormap_knots(cmap, tolerance: float, max_knots: int) -> np.ndarray:
    """Positions t in [0, 1] where a piecewise-linear curve through the map is within ``tolerance``
    of it everywhere (checked on the map's own table), greedily inserting the worst point."""
    n = max(int(getattr(cmap, "N", 256)), 2)
    t = np.linspace(0.0, 1.0, 4 * n + 1)
    ref = np.asarray(cmap(t), dtype=np.float64)[:, :3]
    knots = [0, len(t) - 1]
    while len(knots) < max_knots:
        idx = np.array(sorted(knots))
        approx = np.stack([np.interp(t, t[idx], ref[idx, j]) for j in range(3)], axis=-1)
        err = np.abs(approx - ref).max(axis=1)
        worst = int(np.argmax(err))
        if err[worst] <= tolerance:
            break
        knots.append(worst)
    return t[np.array(sorted(knots))]


def colormap_tf(colormap: str, range, opacity, samples: int = 33, tolerance: float = 2 / 255) -> LinearTF:
    """A matplotlib colour map by name spread over ``range = (lo, hi)``, with an opacity curve.

    The map is joined linearly between at most ``samples`` of its colours,
    chosen where they bring the curve within ``tolerance`` of the map (the
    kernel evaluates a piecewise-linear TF exactly, at a cost that grows with
    its points): ``gray`` needs 2, ``bone`` 4, ``viridis`` 17 (within 2.6 of
    255 of matplotlib's own lookup); maps with many kinks (``jet``,
    ``inferno``) stop at ``samples`` with up to about 4.5 of 255.

    Args:
        colormap: a matplotlib colour map name (``gray``, ``bone``, ``viridis``, ...).
        range: (lo, hi), data values where the map starts and ends.
        opacity: rows ``(value, alpha)`` in data values.
    """
    import matplotlib

    try:
        cmap = matplotlib.colormaps[colormap]
    except (KeyError, TypeError):
        raise OptionError(f"transfer function: 'colormap' must be a matplotlib colour map name "
                          f"(e.g. gray, bone, viridis, inferno; got {colormap!r})") from None
    try:
        lo, hi = (float(v) for v in range)
    except (TypeError, ValueError):
        raise OptionError(f"transfer function: 'range' must be two numbers lo, hi (got {range!r})") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise OptionError(f"transfer function: colour map 'range' needs finite lo < hi (got {range!r})")
    if isinstance(samples, bool) or not (isinstance(samples, numbers.Integral) and 2 <= samples <= 256):
        raise OptionError(f"transfer function: 'samples' must be an integer from 2 to 256 (got {samples!r})")
    samples = int(samples)
    t = _colormap_knots(cmap, tolerance, samples)
    rgb = np.clip(np.asarray(cmap(t), dtype=np.float64)[:, :3], 0.0, 1.0)
    xs = lo + t * (hi - lo)
    xs[0], xs[-1] = lo, hi  # exactly: lo + (hi - lo) can miss hi by an ulp (a point beside an opacity point at hi)
    # A range a few float32 steps wide (a percentile preset on a constant scan: its ends one float32 step apart)
    # leaves the map's inner knots on the same float32 values as their neighbours, which the colour curve
    # refuses: an inner knot is kept only where its float32 value is its own (no colour is lost that the
    # kernel's float32 comparisons could show; the ends are kept)
    with np.errstate(over="ignore"):
        f32 = xs.astype(np.float32)
    keep = [0]
    for i in np.arange(1, len(xs) - 1):  # (``range`` is this function's argument)
        if f32[keep[-1]] < f32[i] < f32[-1]:
            keep.append(i)
    keep.append(len(xs) - 1)
    xs, rgb = xs[keep], rgb[keep]
    return color_opacity_tf(np.column_stack([xs, rgb]), opacity)


def window_level_tf(window: float, level: float, alpha: float = 1.0, color=(1.0, 1.0, 1.0),
                    colormap: str | None = None) -> LinearTF:
    """The window/level ramp of radiology viewers as a TF.

    Opacity rises linearly from 0 at ``level - window/2`` to ``alpha`` at
    ``level + window/2`` and stays there; the colour is ``color``, or
    ``colormap`` spread over the window (dark to bright, as a grey-scale
    window shows it).
    """
    for name, val in (("window", window), ("level", level)):
        if not _is_number(val) or not math.isfinite(val):
            raise OptionError(f"transfer function: '{name}' must be a finite number (got {val!r})")
    if window <= 0:
        raise OptionError(f"transfer function: 'window' must be > 0 (got {window!r})")
    window, level = float(window), float(level)
    lo, hi = level - window / 2.0, level + window / 2.0
    a = _unit("alpha", alpha)
    opacity = [[lo, 0.0], [hi, a]]
    if colormap is not None:
        return colormap_tf(colormap, (lo, hi), opacity)
    rgb = _color3("color", color)
    return color_opacity_tf([[lo, *rgb]], opacity)


#: the keys of each JSON TF type besides ``type`` (a key not here is refused, as an unknown XML option is)
_JSON_KEYS = {"linear": ("points",), "window": ("lo", "hi", "color", "alpha", "outside_color"),
              "levoy": ("iso", "radius", "color", "alpha"), "color_opacity": ("color", "opacity"),
              "colormap": ("colormap", "range", "opacity", "samples"),
              "window_level": ("window", "level", "alpha", "color", "colormap")}
#: keys kept as notes in any TF (JSON has no comments)
_JSON_NOTES = ("name", "description", "source", "comment")
#: a preset's keys beside its TF (rcq.scan.presets.PRESET_KEYS less the notes, 'units' and 'tf'): one inside a TF
#: object is said to belong in the preset wrapper (review265: "opacity_unit_distance" inside a TF was refused as
#: an unknown key, with no word of where it goes)
PRESET_ONLY_KEYS = ("shading", "opacity_unit_distance", "opacity_unit_voxels", "opacity_unit_paraview", "log_scale")


def _quoted(names) -> str:
    return ", ".join(map(repr, names))


def untyped_hint(obj) -> str:
    """What a JSON value that is no TF object is short of, where it holds a linear TF's rows: a bare list of
    5-number rows, or an object with ``points`` and no ``type`` (review89: said as "must be an object with a
    'type' of ..." and "a preset needs a 'tf'", the rows not seen); else ``""``."""
    rows = obj.get("points") if isinstance(obj, dict) and "type" not in obj else obj if isinstance(obj, list) else None
    if isinstance(rows, str) or (isinstance(rows, list) and rows and all(isinstance(r, list) for r in rows)):
        return ("; it holds a linear TF's control points without its type: write {\"type\": \"linear\", \"points\": "
                "[[value, r, g, b, alpha], ...]}")
    return ""


def from_json(obj: dict) -> TransferFunction:
    """A TF from its JSON form (see the module docstring)."""
    kinds = "'linear', 'window', 'levoy', 'color_opacity', 'colormap', 'window_level'"
    if isinstance(obj, dict) and "type" not in obj and "tf" in obj:  # a preset file (rcq/scan/presets/*.json)
        units = obj.get("units", "data")
        raise OptionError("transfer function JSON: this is a preset (a TF under 'tf', with 'units'), which rcq render "
                          "--preset takes for a scan; a scene's 'tf' takes a TF object itself, in data units: "
                          + ("save the preset's 'tf' object as a file of its own" if units == "data" else
                             f"this preset's values are {units}s of a scan's voxels, so render the scan with --preset "
                             "or write its scene with rcq scene --preset"))
    if (isinstance(obj, list) and obj and all(isinstance(p, dict) for p in obj)) or (
            isinstance(obj, dict) and ("RGBPoints" in obj or "volumeProperties" in obj)):
        raise OptionError("transfer function JSON: this is a ParaView colour-map preset or a 3D Slicer volume "
                          "property, which rcq render --preset reads for a scan (with its shading); for a scene, "
                          "write one with it: rcq scene SCAN --preset FILE -o scene.xml")
    if not isinstance(obj, dict) or "type" not in obj:
        raise OptionError(f"transfer function JSON must be an object with a 'type' of {kinds}{untyped_hint(obj)}")
    kind = obj["type"]
    takes = _JSON_KEYS.get(kind) if isinstance(kind, str) else None
    stray = sorted(set(obj) - set(takes) - {"type"} - set(_JSON_NOTES)) if takes is not None else []
    if "units" in stray:
        raise OptionError(f"transfer function JSON of type {kind!r}: 'units' is a preset's key (rcq render "
                          "--preset resolves percentiles against the data); a scene's TF is in data units")
    if stray:
        wrapper = [k for k in stray if k in PRESET_ONLY_KEYS]
        hint = "" if not wrapper else (
            f"; {_quoted(wrapper)} {'is a key' if len(wrapper) == 1 else 'are keys'} of a preset, beside its TF, not "
            f"of the TF: write the preset {{\"tf\": {{\"type\": \"{kind}\", ...}}, "
            + ", ".join(f'"{k}": {json.dumps(obj[k])}' for k in wrapper) + "} (rcq render --preset takes it for a "
            "scan; a scene's raycast takes " + ("opacity_unit_distance as an option of its own" if
                                                "opacity_unit_distance" in wrapper else "its shading options") + ")")
        raise OptionError(f"transfer function JSON of type {kind!r}: unknown key(s) {', '.join(map(repr, stray))}; "
                          f"it takes {', '.join(map(repr, takes))} (and notes: {', '.join(map(repr, _JSON_NOTES))})"
                          + hint)
    try:
        if kind == "color_opacity":
            return color_opacity_tf(obj["color"], obj["opacity"])
        if kind == "colormap":
            kw = {"samples": obj["samples"]} if "samples" in obj else {}
            return colormap_tf(obj["colormap"], obj["range"], obj["opacity"], **kw)
        if kind == "window_level":
            kw = {k: obj[k] for k in ("alpha", "color", "colormap") if k in obj}
            return window_level_tf(obj["window"], obj["level"], **kw)
        if kind == "linear":
            pts = obj["points"]
            if isinstance(pts, str):  # the inline form, "v r g b a; v r g b a" (tf_points' own): its rows
                pts = parse_points(pts).tolist()
            try:
                x = np.asarray(pts, dtype=np.float64)[:, 0] if np.ndim(pts) == 2 else None
            except (TypeError, ValueError, IndexError):
                x = None
            if x is not None:
                check_float32_distinct(x, "'points'")
            return LinearTF(pts)
        if kind == "window":
            kw = {k: obj[k] for k in ("color", "alpha", "outside_color") if k in obj}
            return WindowTF(obj["lo"], obj["hi"], **kw)
        if kind == "levoy":
            kw = {k: obj[k] for k in ("radius", "color", "alpha") if k in obj}
            return LevoyTF(obj["iso"], **kw)
    except KeyError as exc:
        raise OptionError(f"transfer function JSON of type {kind!r} lacks the key {exc}") from None
    raise OptionError(f"transfer function 'type' must be one of {kinds} (got {kind!r})")


#: a table of control points a user writes from a spreadsheet or a script: no TF format rcq (or VTK, ParaView,
#: Slicer) reads, said as such with the forms that are (was "is not valid JSON: Expecting value: line 1 column 1")
TABLE_SUFFIXES = (".csv", ".tsv", ".txt")


def table_hint(path: str, what: str, inline: str = 'tf=linear with tf_points="value r g b alpha; ..."') -> str:
    """The refusal of a table of control points (``tf.csv``) as a TF file, ``what`` the parameter, ``inline``
    how to give its rows instead."""
    return (f"{what} {path!r} is a table ({os.path.splitext(path)[1]}), which rcq does not read as a transfer "
            "function: write its rows as a JSON TF, {\"type\": \"linear\", \"points\": [[value, r, g, b, alpha], "
            "...]} (or a color_opacity, colormap or window_level one, README 'Your own data'), or give them inline: "
            + inline)


def load(path: str) -> TransferFunction:
    """Read a TF from a JSON file."""
    if path.lower().endswith(TABLE_SUFFIXES):
        raise OptionError(table_hint(path, "transfer-function file 'tf' ="))
    if path.lower().endswith(".vp"):
        raise OptionError(f"transfer-function file 'tf' = {path!r} is a 3D Slicer volume property (.vp), which rcq "
                          "render --preset reads for a scan; for a scene, write one with it: rcq scene SCAN "
                          "--preset FILE -o scene.xml")
    try:  # the file named, as --preset's errors name it (review265: `--raycast tf=cols.json` said "transfer
        # function: 'points' row 2 ... has 4 numbers", which file left to guess)
        return from_json(read_json(path, "transfer-function file 'tf' ="))
    except OptionError as exc:
        if str(exc).startswith("transfer-function file"):  # read_json's own, the file named already
            raise
        raise OptionError(f"transfer-function file 'tf' = {path!r}: {exc}") from None
