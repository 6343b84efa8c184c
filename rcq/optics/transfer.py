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
  "alpha": 1, "outside_color": [0, 0, 0]}``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError


def _check_unit(name: str, values) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    shown = arr.tolist() if arr.ndim else float(arr)  # a list, not a NumPy repr cut over lines
    if not np.all(np.isfinite(arr)):
        raise OptionError(f"transfer function: '{name}' must be finite (got {shown})")
    if np.any(arr < 0) or np.any(arr > 1):
        raise OptionError(f"transfer function: '{name}' must lie in [0, 1] (got {shown})")
    return arr


def _color3(name: str, value) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,):
        raise OptionError(f"transfer function: '{name}' must be one or three numbers (got {value!r})")
    return _check_unit(name, arr)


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
            raise OptionError(f"transfer function: 'points' must be numbers: {exc}") from None
        if pts.ndim != 2 or pts.shape[1] != 5 or pts.shape[0] < 1:
            raise OptionError(
                "transfer function: 'points' must be rows of 5 numbers (value r g b alpha), "
                f"got shape {pts.shape}"
            )
        if not np.all(np.isfinite(pts[:, 0])):
            raise OptionError("transfer function: control-point values must be finite")
        if np.any(np.diff(pts[:, 0]) <= 0):
            raise OptionError(
                "transfer function: control-point values must be strictly increasing "
                f"(got {pts[:, 0].tolist()})"
            )
        for i, row in enumerate(pts):
            for j, name in enumerate(("r", "g", "b", "alpha"), 1):
                x = row[j]
                if not (math.isfinite(x) and 0.0 <= x <= 1.0):
                    what = "be finite" if not math.isfinite(x) else "lie in [0, 1]"
                    raise OptionError(f"transfer function: control point {i + 1} (value {row[0]:g}): "
                                      f"{name} must {what} (got {x:g})")
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)

    def max_alpha_over(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Largest opacity the TF takes on each value interval [lo, hi] (element-wise arrays)."""
        x, a = self.points[:, 0], self.points[:, 4]
        out = np.maximum(np.interp(lo, x, a), np.interp(hi, x, a))
        for xk, ak in zip(x, a, strict=True):
            out = np.where((lo <= xk) & (xk <= hi), np.maximum(out, ak), out)
        return out

    # -- kernel ------------------------------------------------------------
    def eval(self, v):
        """Dr.Jit: colour (``mi.Color3f``) and opacity (``mi.Float``) at ``v``."""
        pts = self.points
        K = pts.shape[0]
        op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
        if K == 1:
            c = mi.Color3f(op(pts[0, 1]), op(pts[0, 2]), op(pts[0, 3]))
            return c + 0.0 * v, op(pts[0, 4]) + 0.0 * v
        slopes = np.diff(pts[:, 1:], axis=0) / np.diff(pts[:, 0])[:, None]
        slopes = np.vstack([slopes, np.zeros((1, 4))])  # constant past the last point
        X = [op(x) for x in pts[:, 0]]
        Cs = [[op(c) for c in row] for row in pts[:, 1:]]
        S = [[op(c) for c in row] for row in slopes]
        # Select, per sample, the segment [x_k, x_k+1) it falls into; below
        # the first point the first value holds, above the last the last.
        x_sel, c_sel, s_sel = X[0], list(Cs[0]), [mi.Float(0.0)] * 4
        for k in range(K):
            m = v >= X[k]
            x_sel = dr.select(m, X[k], x_sel)
            for j in range(4):
                c_sel[j] = dr.select(m, Cs[k][j], c_sel[j])
                s_sel[j] = dr.select(m, S[k][j], s_sel[j])
        dv = v - x_sel
        out = [dr.fma(s_sel[j], dv, c_sel[j]) for j in range(4)]
        # Rounding can push a steep segment a hair past its end values.
        out = [dr.clip(o, 0.0, 1.0) for o in out]
        return mi.Color3f(out[0], out[1], out[2]), out[3]

    # -- float64 twin -----------------------------------------------------
    def eval_ref(self, v):
        """NumPy float64: ``(rgb (..., 3), alpha (...))`` at values ``v``."""
        v = np.asarray(v, dtype=np.float64)
        x = self.points[:, 0]
        rgb = np.stack([np.interp(v, x, self.points[:, j]) for j in (1, 2, 3)], axis=-1)
        return rgb, np.interp(v, x, self.points[:, 4])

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
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise OptionError(f"transfer function: window '{name}' must be a finite number (got {val!r})")
        if not self.lo <= self.hi:
            raise OptionError(f"transfer function: window needs lo <= hi (got lo={self.lo}, hi={self.hi})")
        object.__setattr__(self, "color", tuple(_color3("color", self.color)))
        object.__setattr__(self, "outside_color", tuple(_color3("outside_color", self.outside_color)))
        object.__setattr__(self, "alpha", float(_check_unit("alpha", self.alpha)))
        object.__setattr__(self, "lo", float(self.lo))
        object.__setattr__(self, "hi", float(self.hi))

    def max_alpha_over(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return np.where((hi >= self.lo) & (lo <= self.hi), self.alpha, 0.0)

    def eval(self, v):
        op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
        inside = (v >= op(self.lo)) & (v <= op(self.hi))
        c = [dr.select(inside, op(a), op(b)) for a, b in zip(self.color, self.outside_color, strict=True)]
        return mi.Color3f(*c), dr.select(inside, op(self.alpha), 0.0)

    def eval_ref(self, v):
        v = np.asarray(v, dtype=np.float64)
        # The kernel compares against float32 bounds; so does the twin.
        lo, hi = float(np.float32(self.lo)), float(np.float32(self.hi))
        inside = (v >= lo) & (v <= hi)
        rgb = np.where(inside[..., None], np.array(self.color), np.array(self.outside_color))
        return rgb, np.where(inside, self.alpha, 0.0)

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
        if not (isinstance(self.iso, (int, float)) and math.isfinite(self.iso)):
            raise OptionError(f"transfer function: levoy 'iso' must be a finite number (got {self.iso!r})")
        if not (isinstance(self.radius, (int, float)) and math.isfinite(self.radius) and self.radius > 0):
            raise OptionError(f"transfer function: levoy 'radius' must be > 0 voxels (got {self.radius!r})")
        object.__setattr__(self, "color", tuple(_color3("color", self.color)))
        object.__setattr__(self, "alpha", float(_check_unit("alpha", self.alpha)))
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
        v, gmag = np.asarray(v, dtype=np.float64), np.asarray(gmag, dtype=np.float64)
        dist = np.abs(v - np.float32(self.iso))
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
            raise OptionError(
                f"transfer function: 'tf_points' row {row!r} must have 5 numbers (value r g b alpha)"
            )
        try:
            out.append([float(p) for p in parts])
        except ValueError:
            raise OptionError(f"transfer function: 'tf_points' row {row!r} holds a non-number") from None
    return np.array(out)


def from_json(obj: dict) -> TransferFunction:
    """A TF from its JSON form (see the module docstring)."""
    if not isinstance(obj, dict) or "type" not in obj:
        raise OptionError("transfer function JSON must be an object with a 'type' of 'linear' or 'window'")
    kind = obj["type"]
    try:
        if kind == "linear":
            return LinearTF(obj["points"])
        if kind == "window":
            kw = {k: obj[k] for k in ("color", "alpha", "outside_color") if k in obj}
            return WindowTF(obj["lo"], obj["hi"], **kw)
        if kind == "levoy":
            kw = {k: obj[k] for k in ("radius", "color", "alpha") if k in obj}
            return LevoyTF(obj["iso"], **kw)
    except KeyError as exc:
        raise OptionError(f"transfer function JSON of type {kind!r} lacks the key {exc}") from None
    raise OptionError(
        f"transfer function 'type' must be one of 'linear', 'window', 'levoy' (got {kind!r})"
    )


def load(path: str) -> TransferFunction:
    """Read a TF from a JSON file."""
    if not os.path.isfile(path):
        raise OptionError(f"transfer-function file 'tf' = {path!r} does not exist")
    try:
        with open(path) as fh:
            obj = json.load(fh)
    except json.JSONDecodeError as exc:
        raise OptionError(f"transfer-function file {path!r} is not valid JSON: {exc}") from None
    return from_json(obj)
