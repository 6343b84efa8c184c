"""Named views and the camera that frames a scan's box.

Directions are in the scan's RAS+ frame (+x right, +y anterior, +z
superior; see :mod:`rcq.io.readers`). ``azimuth`` turns about the
superior axis from the anterior view towards the patient's left;
``elevation`` lifts the camera towards superior. The named views follow the
radiological conventions:

============ ========= ========= ============================================
view         azimuth   elevation the image shows
============ ========= ========= ============================================
anterior     0         0         the face; the patient's right on the left
left         90        0         the left side; anterior on the left
posterior    180       0         the back; the patient's right on the right
right        270       0         the right side; anterior on the right
superior     0         90        the top of the head; anterior up, right on the right
inferior     0         -90       from the feet; anterior up, right on the left
============ ========= ========= ============================================

Superior is up in the image for the four horizontal views.
"""

from __future__ import annotations

import math

import numpy as np

from rcq.errors import OptionError

VIEWS = {
    "anterior": (0.0, 0.0),
    "left": (90.0, 0.0),
    "posterior": (180.0, 0.0),
    "right": (270.0, 0.0),
    "superior": (0.0, 90.0),
    "inferior": (0.0, -90.0),
}


def view_angles(view: str | None = None, azimuth: float | None = None,
                elevation: float | None = None) -> tuple[float, float]:
    """(azimuth, elevation) in degrees from a named view, overridden by explicit angles."""
    if view is None:
        az, el = 0.0, 0.0
    elif view in VIEWS:
        az, el = VIEWS[view]
    else:
        raise OptionError(f"'view' must be one of {', '.join(VIEWS)} (got {view!r})")
    az = az if azimuth is None else float(azimuth)
    el = el if elevation is None else float(elevation)
    if not math.isfinite(az):  # (review80: an infinite azimuth was refused as "'elevation' must lie in ...")
        raise OptionError(f"'azimuth' (--azimuth) must be a finite number of degrees (got {az})")
    if not (math.isfinite(el) and -90.0 <= el <= 90.0):
        raise OptionError(f"'elevation' (--elevation) must be a finite number of degrees in [-90, 90] (got {el})")
    return az, el


def _frame(azimuth: float, elevation: float):
    a, e = math.radians(azimuth), math.radians(elevation)
    horizontal = np.array([-math.sin(a), math.cos(a), 0.0])  # anterior at 0, left at 90 degrees
    d = math.cos(e) * horizontal + np.array([0.0, 0.0, math.sin(e)])
    # Looking along the superior axis, anterior (the horizontal direction of
    # azimuth 0) is up in the image, from above and from below alike.
    up = horizontal if abs(elevation) > 89.0 else np.array([0.0, 0.0, 1.0])
    return d, up


def distance(corners: np.ndarray, azimuth: float, elevation: float, fov: float = 30.0,
             margin: float = 1.08) -> float:
    """The distance from the box's centre at which every corner lies inside a square image of ``fov``
    degrees, times ``margin``: for each corner at depth z towards the camera and lateral offsets x, y,
    ``d >= z + max(|x|, |y|) / tan(fov / 2)``."""
    corners = np.asarray(corners, dtype=np.float64)
    target = 0.5 * (corners.min(0) + corners.max(0))
    d, up = _frame(azimuth, elevation)
    right = np.cross(d, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, d)
    rel = corners - target
    z, x, y = rel @ d, rel @ right, rel @ true_up
    t = math.tan(math.radians(fov) / 2.0)
    return margin * float(np.max(z + np.maximum(np.abs(x), np.abs(y)) / t))


def camera(corners: np.ndarray, azimuth: float, elevation: float, fov: float = 30.0,
           dist: float | None = None):
    """(origin, target, up) of a camera that frames the box ``corners`` (N, 3) from the given angles.

    The camera looks at the box's centre from ``dist``, by default
    :func:`distance` (the box fills the image, with a small margin).
    """
    corners = np.asarray(corners, dtype=np.float64)
    target = 0.5 * (corners.min(0) + corners.max(0))
    d, up = _frame(azimuth, elevation)
    if dist is None:
        dist = distance(corners, azimuth, elevation, fov)
    return target + dist * d, target, up
