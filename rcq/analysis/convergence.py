"""Sampling-rate convergence (f_max), coverage masks and view flicker.

* :func:`f_max`: the report's f_max, measured as the smallest rate in a
  doubling sequence past which doubling f changes no pixel of the 8-bit sRGB
  output by more than 1/255.
* :func:`coverage`: where the volume is visible at all (opacity > 0).
* :func:`flicker`: the camera orbits the scene in steps (10 degrees by
  default); at each view the *shown fraction* is the coverage of the render
  at rate f divided by the coverage of a converged render of the same order
  (rate ``f_ref``). A structure thinner than the sample spacing is hit from
  some directions and missed from others, so its shown fraction jumps from
  view to view; flicker is the standard deviation of the shown fraction over
  the views (0: the same share of the structure is seen from every view).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mitsuba as mi
import numpy as np

from rcq.io import images as io
from rcq.io.scene import load_scene, render

DOUBLING = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)


def _render_f(scene, f: float, spp=None, seed=0):
    scene.integrator().set_options(samples_per_voxel=float(f))
    return render(scene, spp=spp, seed=seed)


@dataclass
class FMax:
    order: str
    f_max: float | None  # None: not reached within the rates tried
    rates: list
    max_change_255: list  # max 8-bit change from rate k to rate k+1

    def to_dict(self):
        return asdict(self)


def f_max(scene_path: str, *, rates=DOUBLING, spp=None, **defaults) -> FMax:
    """Measure f_max of a raycast scene (see the module docstring)."""
    scene = load_scene(scene_path, **{k: str(v) for k, v in defaults.items()})
    imgs = [io.srgb8(_render_f(scene, f, spp)).astype(np.int32) for f in rates]
    changes = [int(np.abs(b - a).max()) for a, b in zip(imgs, imgs[1:], strict=False)]
    found = None
    for k in range(len(changes)):
        if all(c <= 1 for c in changes[k:]):
            found = float(rates[k])
            break
    return FMax(scene.integrator().options.order, found, list(rates), changes)


def coverage(scene, f: float, spp=None, seed=0) -> np.ndarray:
    """Where the volume is visible at all: its opacity 1 - T > 0 (the opacity AOV)."""
    renderer = scene.integrator().renderer
    saved = renderer.options
    try:
        # front to back: the opacity it keeps is the same in either order, and back to front keeps none (refused
        # with opacity_aov since review179)
        renderer.set_options(opacity_aov=True, compositing="front_to_back", samples_per_voxel=float(f))
        return render(scene, spp=spp, seed=seed)[..., 3] > 0.0
    finally:
        renderer.options = saved


def orbit(scene, degrees: float, base=None):
    """Turn the first sensor about the world y axis through the origin.

    ``base`` is the sensor's original ``to_world`` (returned by the first
    call, which reads it); angles are absolute, not cumulative.
    """
    params = mi.traverse(scene.sensors()[0])
    if base is None:
        base = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    rot = np.array(mi.ScalarTransform4f().rotate([0, 1, 0], degrees).matrix, dtype=np.float64)
    params["to_world"] = mi.ScalarTransform4f((rot @ base).tolist())
    params.update()
    return base


@dataclass
class Flicker:
    order: str
    f: float
    f_ref: float
    angles: list
    shown_fraction: list
    flicker: float

    def to_dict(self):
        return asdict(self)


ANGLES = tuple(range(0, 91, 10))


def flicker(scene_path: str, *, f: float, f_ref: float = 32.0, angles=ANGLES,
            spp=None, **defaults) -> Flicker:
    """Measure view flicker (see the module docstring)."""
    scene = load_scene(scene_path, **{k: str(v) for k, v in defaults.items()})
    shown = []
    base = None
    for a in angles:
        base = orbit(scene, float(a), base)
        cov = coverage(scene, f, spp).sum()
        ref = coverage(scene, f_ref, spp).sum()
        shown.append(float(cov / ref) if ref else 0.0)
    return Flicker(scene.integrator().options.order, f, f_ref, list(angles), shown, float(np.std(shown)))
