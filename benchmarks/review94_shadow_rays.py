"""review94: how much compare's null-collision estimate (camera rays only) leaves out on scatter.xml's single
scattering (max_depth=2, albedo 0.8, one directional light): the lookups volpath's shadow ray makes by ratio
tracking from a real collision toward the light (majorant x the chord of the medium's box that way, Mitsuba's
volpath.cpp ``evaluate_direct_light``: a tentative collision every 1/majorant, none ending the ray), weighted by
the collision's probability in each half-voxel step and the albedo; float64, every 4th of a 64x64 film's medium
pixels. Prints the camera rays' mean, the shadow rays' and their ratio at each scale. An upper figure for the
shadow part: float32 transmittance that underflows to 0 ends a real shadow ray sooner.

    PYTHONPATH=. python benchmarks/review94_shadow_rays.py [--variant llvm_ad_rgb]
"""

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import mitsuba as mi  # noqa: E402

import rcq.scenes  # noqa: E402
from rcq.analysis.collisions import box_chords, majorant, null_collisions_along  # noqa: E402
from rcq.analysis.compare import medium_pixels  # noqa: E402
from rcq.analysis.offsets import _sigma_world, pixel_rays  # noqa: E402
from rcq.io.scene import load_scene_with  # noqa: E402

to_light = -np.array([-0.5, -1, -0.3]) / np.linalg.norm([-0.5, -1, -0.3])  # scatter.xml's emitter
for scale in ["6", "100", "1000", "3e4"]:
    sc = load_scene_with(rcq.scenes.path("scatter.xml"), {"res": "64", "scale": scale})
    g = mi.load_dict({"type": "raycast"}).renderer.grids(sc)[0]
    mask = medium_pixels(sc).ravel()
    o, d, _ = pixel_rays(sc)
    o, d = (np.array(a) for a in np.broadcast_arrays(o, d))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pick = np.flatnonzero(mask)[::4]
    o, d = o[pick], d[pick]
    mu = majorant(g)
    t0, t1 = box_chords(g, o, d)
    steps = 167  # the estimate's: half a voxel along the 48^3 box's diagonal
    h = (t1 - t0) / steps
    tau, shadow = np.zeros(len(o)), np.zeros(len(o))
    for k in range(steps):
        p = o + d * (t0 + (k + .5) * h)[:, None]
        s = np.minimum(_sigma_world(g, p), mu)
        real = np.exp(-tau) * -np.expm1(-s * h)  # a real collision in this step
        a, b = box_chords(g, p, np.broadcast_to(to_light, p.shape))
        shadow += 0.8 * real * mu * np.maximum(b - a, 0.0)
        tau += s * h
    cam = null_collisions_along(g, o, d)
    print(f"scale {scale}: camera {cam.mean():.4g} shadow {shadow.mean():.4g} ratio {shadow.mean() / cam.mean():.3g}",
          flush=True)
