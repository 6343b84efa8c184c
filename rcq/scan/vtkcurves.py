"""VTK's colour and opacity curves (``vtkColorTransferFunction``, ``vtkPiecewiseFunction``) as rcq's linear TF.

ParaView and 3D Slicer store a TF as VTK's nodes: ``x``, a value (an RGB colour, an opacity), and for the
segment to the next node a *midpoint* (the fraction of the segment where the curve is halfway) and a
*sharpness* (0: linear; up to 1: a step at the midpoint, through Hermite curves). ParaView's colours are
interpolated in a *colour space*: RGB, HSV, CIE L*a*b*, ProLab, Moreland's diverging (Msh), Step or
Lab/CIEDE2000 (the shortest path by the CIEDE2000 colour difference through VTK's 17^3 grid of colours).

rcq's TF is piecewise linear in RGB and opacity. A segment VTK draws as a straight line there (RGB or an
opacity, sharpness 0) becomes exactly the line (with a knee at a midpoint other than 0.5). Any other segment
is evaluated here as VTK evaluates it (``vtkColorTransferFunction::GetTable``, ``vtkPiecewiseFunction::
GetTable`` and ``vtkMath``'s colour conversions, VTK 9) on a dense grid (:data:`DENSE` values a segment),
and joined linearly through as few of those values as keep every one of them within :data:`TOLERANCE` of
VTK's (greedily, the worst first). The grid is :data:`DENSE` values evenly spaced in the segment and as many
in the curve's own parameter (so a midpoint near an end or a sharpness near 1, where the curve is steep, is
sampled as densely). Where VTK's curve jumps (a step; a Diverging end that is nearly grey takes the other
end's hue, so the curve leaves the node's colour at once) rcq's jumps over a millionth of the segment.
Measured against VTK 9.7.2 (tests/test_review28.py and the same on random maps): Cool to Warm (Diverging)
within 0.00185 with 35 points; 60 random maps of 3 nodes in each colour space and 60 random opacity curves
(midpoints 0 to 1, sharpness 0 to 1) on 30001 values each within 1/510 but for at most 3 of the 1.8 million
values a space, each within a millionth of a segment of a jump; up to 94 points a map. Lab/CIEDE2000 (40
random maps of 3 nodes, midpoints and sharpness random) within 0.0039 of VTK's 8-bit colours on 30001
values each (but at a node itself, where VTK's colour is already the grid's: rcq's from a millionth of the
segment on), up to 64 points a map; VTK's path found in about 0.3 s a segment.
"""

from __future__ import annotations

import functools

import numpy as np

from rcq.errors import OptionError

#: the largest difference from VTK's curve allowed (a colour channel or an opacity; 1/510: half an 8-bit step)
TOLERANCE = 1.0 / 510.0
#: VTK's values evaluated per segment, among which the knots are chosen
DENSE = 2048
#: the colour spaces read, as ParaView names them (``ColorSpace``; the XML's ``space``)
SPACES = ("RGB", "HSV", "Lab", "Diverging", "Step", "Prolab", "Lab/CIEDE2000")

# vtkMath's constants (D65, 2 degree observer), as VTK writes them
_REF = np.array([0.9505, 1.000, 1.089])
_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_TO_RGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
_Q = np.array([[75.54, 486.66, 167.39, 0], [617.72, -595.45, -22.27, 0], [48.34, 194.94, -243.28, 0],
               [0.7554, 3.8666, 1.6739, 1]])
_QI = np.array([[0.00137063282117354, 0.00138738203138321, 0.000816068851107095, 0],
                [0.00137063282117354, -0.000243154854293407, 0.000965329194924993, 0],
                [0.00137063282117354, 8.08345942991924e-05, -0.00317481896776885, 0],
                [-0.00862936717882646, -0.000243154854293407, 0.000965329194924994, 1]])


def _rgb_to_xyz(rgb):
    lin = np.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    return lin @ _TO_XYZ.T


def _xyz_to_rgb(xyz):
    rgb = xyz @ _TO_RGB.T
    rgb = np.where(rgb > 0.0031308, 1.055 * np.abs(rgb) ** (1 / 2.4) - 0.055, 12.92 * rgb)
    top = rgb.max(axis=-1, keepdims=True)
    rgb = np.where(top > 1.0, rgb / np.where(top > 1.0, top, 1.0), rgb)  # vtkMath's clip: scaled into gamut
    return np.maximum(rgb, 0.0)


def _rgb_to_lab(rgb):
    v = _rgb_to_xyz(rgb) / _REF
    f = np.where(v > 0.008856, np.cbrt(v), 7.787 * v + 16.0 / 116.0)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def _lab_to_rgb(lab):
    y = (lab[..., 0] + 16) / 116
    f = np.stack([lab[..., 1] / 500 + y, y, y - lab[..., 2] / 200], -1)
    v = np.where(f**3 > 0.008856, f**3, (f - 16.0 / 116.0) / 7.787)
    return _xyz_to_rgb(v * _REF)


def _rgb_to_prolab(rgb):
    v = _rgb_to_xyz(rgb) / _REF
    h = np.concatenate([v, np.ones(v.shape[:-1] + (1,))], -1) @ _Q.T
    return h[..., :3] / h[..., 3:]


def _prolab_to_rgb(lab):
    h = np.concatenate([lab, np.ones(lab.shape[:-1] + (1,))], -1) @ _QI.T
    return _xyz_to_rgb(h[..., :3] / h[..., 3:] * _REF)


def _rgb_to_hsv(rgb):
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    cmax, cmin = rgb.max(-1), rgb.min(-1)
    s = np.where(cmax > 0, (cmax - cmin) / np.where(cmax > 0, cmax, 1), 0.0)
    d = np.where(cmax > cmin, cmax - cmin, 1.0)
    h = np.where(r == cmax, (g - b) / d / 6, np.where(g == cmax, 1 / 3 + (b - r) / d / 6, 2 / 3 + (r - g) / d / 6))
    h = np.where(h < 0, h + 1, h)
    return np.stack([np.where(s > 0, h, 0.0), s, cmax], -1)


def _hsv_to_rgb(hsv):
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    one, zero = np.ones_like(h), np.zeros_like(h)
    conds = [(h > 1 / 6) & (h <= 1 / 3), (h > 1 / 3) & (h <= 0.5), (h > 0.5) & (h <= 2 / 3),
             (h > 2 / 3) & (h <= 5 / 6), (h > 5 / 6) & (h <= 1.0)]
    r = np.select(conds, [(1 / 3 - h) * 6, zero, zero, (h - 2 / 3) * 6, one], one)
    g = np.select(conds, [one, one, (2 / 3 - h) * 6, zero, zero], h * 6)
    b = np.select(conds, [zero, (h - 1 / 3) * 6, one, one, (1 - h) * 6], zero)
    rgb = np.stack([r, g, b], -1)
    return (s[..., None] * rgb + (1 - s[..., None])) * v[..., None]


def _signed_angle_diff(a1: float, a2: float) -> float:
    """VTK 9's vtkColorTransferFunctionSignedAngleDiff, as written (a difference above pi is turned into
    2 pi minus it, keeping its sign positive)."""
    d = a1 - a2
    if d >= 0.0:
        while d >= 2 * np.pi:
            d -= 2 * np.pi
        if d > np.pi:
            d = 2 * np.pi - d
    else:
        while d <= -2 * np.pi:
            d += 2 * np.pi
        if d < -np.pi:
            d = d + 2 * np.pi
    return d


def _diverging(s, rgb1, rgb2):
    """Moreland's diverging interpolation (VTK's vtkColorTransferFunctionInterpolateDiverging), for s an array."""
    def msh(rgb):
        lab = _rgb_to_lab(rgb)
        m = float(np.sqrt(np.sum(lab**2)))
        sat = float(np.arccos(lab[0] / m)) if m > 0.001 else 0.0
        hue = float(np.arctan2(lab[2], lab[1])) if sat > 0.001 else 0.0
        return np.array([m, sat, hue])

    def adjust(m, unsat):
        if m[0] >= unsat - 0.1:
            return m[2]
        spin = m[1] * np.sqrt(unsat**2 - m[0] ** 2) / (m[0] * np.sin(m[1]))
        return m[2] + spin if m[2] > -0.3 * np.pi else m[2] - spin

    m1, m2 = msh(np.asarray(rgb1, float)), msh(np.asarray(rgb2, float))
    diff = abs(_signed_angle_diff(m1[2], m2[2]))
    s = np.asarray(s, float)
    out = np.empty(s.shape + (3,))
    if m1[1] > 0.05 and m2[1] > 0.05 and diff > 0.33 * np.pi:  # two saturated ends: white between them
        mid = max(m1[0], m2[0], 88.0)
        white = np.array([mid, 0.0, 0.0])
        lo = s < 0.5
        out[lo] = _diverging_run(2 * s[lo], m1, white.copy(), adjust)
        out[~lo] = _diverging_run(2 * s[~lo] - 1, white.copy(), m2, adjust)
        return out
    return _diverging_run(s, m1, m2, adjust)


def _diverging_run(s, m1, m2, adjust):
    m1, m2 = m1.copy(), m2.copy()
    if m1[1] < 0.05 and m2[1] > 0.05:
        m1[2] = adjust(m2, m1[0])
    elif m2[1] < 0.05 and m1[1] > 0.05:
        m2[2] = adjust(m1, m2[0])
    m = (1 - s)[:, None] * m1 + s[:, None] * m2
    m[:, 2] = m1[2] + s * _signed_angle_diff(m2[2], m1[2])  # VTK 9: the hue by its signed difference
    lab = np.stack([m[:, 0] * np.cos(m[:, 1]), m[:, 0] * np.sin(m[:, 1]) * np.cos(m[:, 2]),
                    m[:, 0] * np.sin(m[:, 1]) * np.sin(m[:, 2])], -1)
    return _lab_to_rgb(lab)


# VTK's Lab/CIEDE2000 (vtkCIEDE2000.cxx: Zeyen et al., "Color Interpolation for Non-Euclidean Color Spaces",
# 2018): the shortest path, by the CIEDE2000 colour difference, between the segment's ends snapped to a
# 17^3 grid of RGB, through the grid's 26-neighbours (Dijkstra from the second colour, VTK's order of visits
# and ties), followed in L*a*b* between the path's colours at their fractions of its length. VTK then rounds
# the colour to 8 bits (it evaluates the path's own colour function by MapValue); rcq follows the curve before
# that rounding (a staircase of 8-bit steps would take hundreds of points a segment), so its colours lie
# within TOLERANCE of that curve and within 1/255 + TOLERANCE of VTK's rounded ones
_GRID = 17


def _delta_e2000(lab1, lab2):
    """vtkCIEDE2000's GetCIEDeltaE2000 (k_L = k_C = k_H = 1), for arrays of L*a*b* rows."""
    pi = np.pi
    c1, c2 = np.hypot(lab1[..., 1], lab1[..., 2]), np.hypot(lab2[..., 1], lab2[..., 2])
    bar_c = 0.5 * (c1 + c2)
    g = 0.5 * (1.0 - np.sqrt(bar_c**7.0 / (bar_c**7.0 + 25.0**7.0)))
    a1, a2 = (1.0 + g) * lab1[..., 1], (1.0 + g) * lab2[..., 1]
    cp1, cp2 = np.sqrt(a1 * a1 + lab1[..., 2] ** 2), np.sqrt(a2 * a2 + lab2[..., 2] ** 2)

    def hue(b, a):
        h = np.arctan2(b, a)
        h = np.where(h < 0.0, h + 2.0 * pi, h)
        return np.where((b == 0.0) & (a == 0.0), 0.0, h)

    h1, h2 = hue(lab1[..., 2], a1), hue(lab2[..., 2], a2)
    dl, dc, prod = lab2[..., 0] - lab1[..., 0], cp2 - cp1, cp1 * cp2
    dh = h2 - h1
    dh = np.where(dh < -pi, dh + 2.0 * pi, np.where(dh > pi, dh - 2.0 * pi, dh))
    dh = np.where(prod == 0.0, 0.0, dh)
    d_h = 2.0 * np.sqrt(prod) * np.sin(0.5 * dh)
    bar_l, bar_cp, hsum = 0.5 * (lab1[..., 0] + lab2[..., 0]), 0.5 * (cp1 + cp2), h1 + h2
    bar_h = np.where(np.abs(h1 - h2) <= pi, 0.5 * hsum,
                     np.where(hsum < 2.0 * pi, 0.5 * (hsum + 2.0 * pi), 0.5 * (hsum - 2.0 * pi)))
    bar_h = np.where(prod == 0.0, hsum, bar_h)
    t = (1.0 - 0.17 * np.cos(bar_h - pi * 30.0 / 180.0) + 0.24 * np.cos(2.0 * bar_h)
         + 0.32 * np.cos(3.0 * bar_h + pi * 6.0 / 180.0) - 0.20 * np.cos(4.0 * bar_h - pi * 63.0 / 180.0))
    theta = (pi * 30.0 / 180.0) * np.exp(-(((bar_h - pi * 275.0 / 180.0) / (pi * 25.0 / 180.0)) ** 2.0))
    r_c = 2.0 * np.sqrt(bar_cp**7.0 / (bar_cp**7.0 + 25.0**7.0))
    s_l = 1.0 + 0.015 * (bar_l - 50.0) ** 2.0 / np.sqrt(20.0 + (bar_l - 50.0) ** 2.0)
    s_c, s_h = 1.0 + 0.045 * bar_cp, 1.0 + 0.015 * bar_cp * t
    r_t = -np.sin(2.0 * theta) * r_c
    with np.errstate(invalid="ignore"):
        return np.sqrt((dl / s_l) ** 2.0 + (dc / s_c) ** 2.0 + (d_h / s_h) ** 2.0 + r_t * (dc / s_c) * (d_h / s_h))


_EDGES: tuple | None = None


def _edges():
    """Each grid colour's neighbours (index, -1 beyond the grid) and CIEDE2000 distances, in VTK's order of
    visits (z, then y, then x, each from -1 to +1)."""
    global _EDGES
    if _EDGES is None:
        k, j, i = np.meshgrid(*(np.arange(_GRID),) * 3, indexing="ij")
        pos = np.stack([i.ravel(), j.ravel(), k.ravel()], -1)  # index = i + 17 (j + 17 k)
        lab = _rgb_to_lab(pos / (_GRID - 1.0))
        steps = (-1, 0, 1)
        offsets = [(dx, dy, dz) for dz in steps for dy in steps for dx in steps if (dx, dy, dz) != (0, 0, 0)]
        nbr = np.full((len(pos), len(offsets)), -1, dtype=np.int64)
        w = np.full((len(pos), len(offsets)), np.inf)
        for c, off in enumerate(offsets):
            q = pos + np.array(off)
            ok = np.all((q >= 0) & (q < _GRID), axis=1)
            idx = q[ok] @ np.array([1, _GRID, _GRID * _GRID])
            nbr[ok, c] = idx
            w[ok, c] = _delta_e2000(lab[ok], lab[idx])
        _EDGES = (pos, nbr.tolist(), w.tolist(), [tuple(int(v) for v in p) for p in pos])
    return _EDGES


def _ciede_path(rgb1, rgb2):
    """VTK's colour path from rgb1 to rgb2 (both snapped to the grid): its colours and fractions of its length."""
    snap = [np.floor(np.asarray(c, float) * (_GRID - 1) + 0.5).astype(int) for c in (rgb1, rgb2)]
    return _grid_path(*(int(p[0] + _GRID * (p[1] + _GRID * p[2])) for p in snap))


@functools.lru_cache(maxsize=256)
def _grid_path(i1: int, i2: int):
    """The shortest path between grid colours i1 and i2, as vtkCIEDE2000's GetColorPath finds it."""
    import heapq

    pos, nbr, w, tup = _edges()  # tup: the positions as VTK's set orders its ties (x, y, z)
    dist = [np.inf] * len(pos)
    pred = [-1] * len(pos)
    dist[i2] = 0.0
    front = [(0.0, tup[i2], i2)]
    while front:
        d, _, cur = heapq.heappop(front)
        if d > dist[cur]:
            continue  # an entry VTK's set would have replaced
        for n, dw in zip(nbr[cur], w[cur], strict=True):
            if n >= 0:
                nd = d + dw
                if nd < dist[n]:
                    dist[n], pred[n] = nd, cur
                    heapq.heappush(front, (nd, tup[n], n))
    total = dist[i1]
    chain, cur = [i1], i1
    while cur != i2:
        cur = pred[cur]
        chain.append(cur)
    colours = pos[chain] / (_GRID - 1.0)
    fractions = np.array([(total - dist[c]) / total if total > 0 else 0.0 for c in chain])
    return colours, fractions


def _ciede_colour(t, rgb1, rgb2, rounded: bool = False):
    """vtkColorTransferFunctionInterpolateLABCIEDE2000 at fractions t of the path (``rounded``: to VTK's 8
    bits, as VTK returns it)."""
    colours, fractions = _ciede_path(rgb1, rgb2)
    t = np.asarray(t, float)
    if len(colours) == 1:
        out = np.broadcast_to(colours[0], t.shape + (3,)).copy()
    else:  # the path's colour function: linear in L*a*b* between its colours (VTK's Lab space), clamped
        lab = _rgb_to_lab(colours)
        k = np.clip(np.searchsorted(fractions, t, side="right") - 1, 0, len(fractions) - 2)
        f0, f1 = fractions[k], fractions[k + 1]
        u = np.clip((t - f0) / (f1 - f0), 0.0, 1.0)[:, None]
        out = _lab_to_rgb((1 - u) * lab[k] + u * lab[k + 1])
    return np.floor(out * 255.0 + 0.5) / 255.0 if rounded else out  # MapValue's 8 bits


def _shape(s, mid, sharp, steps: bool = True):
    """VTK's position on a segment after its midpoint (linear) and, for a sharpness in [0.01, 0.99], its
    compression towards a step; and the Hermite weights (h1 + h2, h3 + h4 times the slope) of that curve.
    ``steps``: a sharpness above 0.99 is a step (vtkColorTransferFunction's override; vtkPiecewiseFunction
    has none: its curve goes on steepening up to sharpness 1)."""
    mid = min(max(mid, 0.00001), 0.99999)
    s = np.where(s < mid, 0.5 * s / mid, 0.5 + 0.5 * (s - mid) / (1.0 - mid))
    if sharp < 0.01 or (steps and sharp > 0.99):
        return s, None
    e = 1.0 + 10 * sharp
    s = np.where(s < 0.5, 0.5 * np.abs(2 * s) ** e, np.where(s > 0.5, 1.0 - 0.5 * np.abs(2 * (1 - s)) ** e, s))
    ss, sss = s * s, s * s * s
    return s, (2 * sss - 3 * ss + 1, -2 * sss + 3 * ss, sss - 2 * ss + s + sss - ss)


def _interp(y1, y2, s, sharp, herm):
    """VTK's value between y1 and y2 (vectors, in the space interpolated) at shaped positions s."""
    if herm is None and sharp > 0.99:
        return np.where((s < 0.5)[:, None], y1, y2)
    if herm is None:
        return (1 - s)[:, None] * y1 + s[:, None] * y2
    h1, h2, h34 = herm
    t = (1.0 - sharp) * (y2 - y1)
    return h1[:, None] * y1 + h2[:, None] * y2 + h34[:, None] * t


def color_segment(s, rgb1, rgb2, mid: float, sharp: float, space: str, hsv_wrap: bool = True):
    """``vtkColorTransferFunction``'s colour at fractions ``s`` (0 to 1) of the segment from node colour
    ``rgb1`` (its midpoint and sharpness) to ``rgb2``."""
    rgb1, rgb2 = np.asarray(rgb1, float), np.asarray(rgb2, float)
    if space == "Step":  # VTK 9: the second node's colour past the first
        return np.where((np.asarray(s) > 0)[:, None], rgb2, rgb1)
    s, herm = _shape(np.asarray(s, float), mid, sharp)
    if space == "Diverging":
        out = _diverging(s, rgb1, rgb2) if sharp <= 0.99 else _interp(rgb1, rgb2, s, sharp, herm)
    elif space == "RGB":
        out = _interp(rgb1, rgb2, s, sharp, herm)
    elif space == "HSV":
        if sharp > 0.99:
            out = _interp(rgb1, rgb2, s, sharp, herm)
        else:
            h1, h2 = _rgb_to_hsv(rgb1), _rgb_to_hsv(rgb2)
            if hsv_wrap and abs(h1[0] - h2[0]) > 0.5:
                (h1 if h1[0] > h2[0] else h2)[0] -= 1.0
            hsv = _interp(h1, h2, s, sharp, herm)
            hsv[:, 0] = np.where(hsv[:, 0] < 0, hsv[:, 0] + 1, hsv[:, 0])
            out = _hsv_to_rgb(hsv)
    elif space == "Lab/CIEDE2000":
        if sharp > 0.99:
            out = _interp(rgb1, rgb2, s, sharp, herm)
        else:  # VTK applies the Hermite shape to the position along the path (h2 + (1 - sharpness)(h3 + h4))
            out = _ciede_colour(s if herm is None else herm[1] + (1.0 - sharp) * herm[2], rgb1, rgb2)
    elif space in ("Lab", "Prolab"):
        to, back = (_rgb_to_lab, _lab_to_rgb) if space == "Lab" else (_rgb_to_prolab, _prolab_to_rgb)
        out = _interp(rgb1, rgb2, s, sharp, herm) if sharp > 0.99 else back(_interp(to(rgb1), to(rgb2), s, sharp,
                                                                                          herm))
    else:
        raise OptionError(f"colour space {space!r}: rcq reads {', '.join(SPACES)}")
    if herm is not None:
        out = np.clip(out, 0.0, 1.0)
    return out


def opacity_segment(s, y1: float, y2: float, mid: float, sharp: float):
    """``vtkPiecewiseFunction``'s value at fractions ``s`` of the segment from ``y1`` to ``y2``."""
    s, herm = _shape(np.asarray(s, float), mid, sharp, steps=False)
    out = _interp(np.array([y1]), np.array([y2]), s, sharp, herm)[:, 0]
    if herm is not None:  # VTK keeps a curved segment within its ends' values
        out = np.clip(out, min(y1, y2), max(y1, y2))
    return out


def _linear_in_rgb(space: str, sharp: float, rgb1, rgb2) -> bool:
    if sharp >= 0.01:
        return False
    if space == "Lab/CIEDE2000":  # VTK snaps even equal ends to its grid
        return False
    if space == "RGB" or np.array_equal(rgb1, rgb2):
        return True
    return False


def _thin(xs: np.ndarray, ys: np.ndarray, tol: float) -> np.ndarray:
    """Indices into xs (both ends kept) whose piecewise-linear join is within ``tol`` of every ys row."""
    keep = [0, len(xs) - 1]
    while True:
        idx = np.array(sorted(keep))
        approx = np.stack([np.interp(xs, xs[idx], ys[idx, j]) for j in range(ys.shape[1])], -1)
        err = np.abs(approx - ys).max(axis=1)
        worst = int(np.argmax(err))
        if err[worst] <= tol or worst in keep:
            return idx
        keep.append(worst)


def _grid(mid: float, sharp: float, steps: bool) -> np.ndarray:
    """Fractions of a segment to evaluate VTK's curve at: evenly spaced, and as many again evenly spaced in
    the curve's own parameter (after the midpoint and the sharpness's compression, where the curve is smooth),
    so that the steep parts a midpoint near an end or a high sharpness make are sampled as densely."""
    w = np.linspace(0.0, 1.0, DENSE + 1)
    u = w
    if 0.01 <= sharp and (sharp <= 0.99 or not steps):  # the inverse of _shape's compression
        e = 1.0 + 10 * sharp
        u = np.where(w < 0.5, 0.5 * (2 * w) ** (1 / e), 1.0 - 0.5 * (2 * (1 - w)) ** (1 / e))
    m = min(max(mid, 0.00001), 0.99999)
    s = np.where(u < 0.5, 2 * u * m, m + (u - 0.5) * 2 * (1 - m))
    return np.unique(np.clip(np.concatenate([np.linspace(0.0, 1.0, DENSE + 1), s]), 0.0, 1.0))


def _beside(x: float, x1: float, x2: float, side: int) -> float:
    """A value just beside ``x`` (``side`` +1: above, -1: below) for a jump of VTK's curve on [x1, x2]: a
    millionth of the segment away, and at least two float32 steps (the kernel's), so that the jump survives
    float32 and a rescaling of the TF's values."""
    step = max(1e-6 * (x2 - x1), 2 * float(np.spacing(np.float32(max(abs(x), 1e-30)))))
    return float(x + side * step)


def _check_log(nodes: np.ndarray, log: bool) -> bool:
    """Whether to follow a log scale: VTK's colour function does only where its first value is above 0."""
    return bool(log) and len(nodes) > 1 and nodes[0, 0] > 0


def _sampled(nodes: np.ndarray, width: int, segment, straight, tol: float, steps: bool = True,
             log: bool = False) -> np.ndarray:
    """Rows (x, values...) joining ``nodes`` (x, values..., midpoint, sharpness) as VTK draws them; ``log``:
    a segment's fraction s is that of log10(x) (VTK's log scale: ParaView's UseLogScale)."""
    rows = [nodes[0, :width]]
    for i in range(len(nodes) - 1):
        x1, x2 = nodes[i, 0], nodes[i + 1, 0]
        y1, y2 = nodes[i, 1:width], nodes[i + 1, 1:width]
        mid, sharp = float(nodes[i, width]), float(nodes[i, width + 1])

        def xat(s, x1=x1, x2=x2):
            if log:
                return 10.0 ** (np.log10(x1) + np.asarray(s) * (np.log10(x2) - np.log10(x1)))
            return x1 + np.asarray(s) * (x2 - x1)

        if sharp <= 0.99 and straight(sharp, y1, y2) and (not log or np.array_equal(y1, y2)):
            if mid != 0.5:  # a line in RGB (or opacity): exact, with its midpoint's knee
                rows.append(np.concatenate([[x1 + mid * (x2 - x1)], 0.5 * (y1 + y2)]))
        elif steps and sharp > 0.99:
            m = min(max(mid, 0.00001), 0.99999)
            xm = float(xat(m))  # a step at the midpoint: as steep as float32 allows
            below = _beside(xm, x1, x2, -1)
            if x1 < below < xm:
                rows.append(np.concatenate([[below], y1]))
            rows.append(np.concatenate([[xm], y2]))
            if not xm < x2:
                rows.pop()
        else:
            s = _grid(mid, sharp, steps)
            ys = segment(s, y1, y2, mid, sharp)
            # VTK's x for a fraction s is x1 + s (x2 - x1) (on a log scale, in log10 x); its ends the nodes
            xs = xat(s)
            xs[0], xs[-1] = x1, x2
            ys[0], ys[-1] = segment(np.array([0.0, 1.0]), y1, y2, mid, sharp)
            idx = _thin(xs, ys, tol)
            # VTK's curve need not start or end at its nodes' values (Diverging gives a nearly grey end the hue
            # of the other): it jumps there, at the node, and so does rcq's, within one float32 step
            up, down = _beside(x1, x1, x2, 1), _beside(x2, x1, x2, -1)
            if np.abs(ys[0] - y1).max() > tol / 2 and x1 < up < down:
                rows.append(np.concatenate([[up], ys[0]]))
            rows.extend(np.column_stack([xs[idx[1:-1]], ys[idx[1:-1]]]))
            if np.abs(ys[-1] - y2).max() > tol / 2 and up < down < x2:
                rows.append(np.concatenate([[down], ys[-1]]))
        rows.append(nodes[i + 1, :width])
    return np.array(rows)


def color_rows(nodes, space: str = "RGB", hsv_wrap: bool = True, tol: float = TOLERANCE,
               log: bool = False) -> np.ndarray:
    """``vtkColorTransferFunction`` nodes (rows x, r, g, b, midpoint, sharpness; x increasing) as rcq's
    colour rows (x, r, g, b), piecewise linear within ``tol`` of VTK's curve; ``log``: VTK's log10 scale
    (followed where the first value is above 0, as VTK does)."""
    nodes = np.asarray(nodes, dtype=np.float64).reshape(-1, 6)
    log = _check_log(nodes, log)
    if space not in SPACES:
        raise OptionError(f"colour space {space!r}: rcq reads {', '.join(map(repr, SPACES))}")
    if space == "Step":  # VTK 9's Step: the colour of the node above, from just past the node below on
        rows = [nodes[0, :4]]
        for i in range(1, len(nodes)):
            if nodes[i - 1, 5] > 0.99:  # a sharpness above 0.99 overrides it: a step at the midpoint
                rows.extend(_sampled(nodes[i - 1:i + 1], 4, None, None, tol, log=log)[1:])
                continue
            above = _beside(nodes[i - 1, 0], nodes[i - 1, 0], nodes[i, 0], 1)
            if above < nodes[i, 0]:
                rows.append(np.concatenate([[above], nodes[i, 1:4]]))
            rows.append(nodes[i, :4])
        return np.array(rows)

    def segment(s, y1, y2, mid, sharp):
        return color_segment(s, y1, y2, mid, sharp, space, hsv_wrap)

    return _sampled(nodes, 4, segment, lambda sharp, y1, y2: _linear_in_rgb(space, sharp, y1, y2), tol, log=log)


def opacity_rows(nodes, tol: float = TOLERANCE, log: bool = False) -> np.ndarray:
    """``vtkPiecewiseFunction`` nodes (rows x, y, midpoint, sharpness) as rcq's opacity rows (x, y); ``log``:
    its log10 scale (VTK's UseLogScale), which needs every value above 0."""
    nodes = np.asarray(nodes, dtype=np.float64).reshape(-1, 4)
    if log and len(nodes) > 1 and not nodes[0, 0] > 0:
        raise OptionError(f"a log scale needs values above 0 (the first is {nodes[0, 0]:g}); VTK's opacity "
                          "function takes the log of each value")

    def segment(s, y1, y2, mid, sharp):
        return opacity_segment(s, float(y1[0]), float(y2[0]), mid, sharp)[:, None]

    return _sampled(nodes, 2, segment, lambda sharp, y1, y2: sharp < 0.01 or np.array_equal(y1, y2), tol,
                    steps=False, log=bool(log) and len(nodes) > 1)
