"""Independent batches of renders, the input of :mod:`rcq.analysis.stats`."""

from __future__ import annotations

import numpy as np

from rcq.io.images import colour
from rcq.io.scene import render


def render_batches(scene, integrator, batches: int, spp: int, seed0: int = 0, tick=None) -> np.ndarray:
    """(batches, H, W, C) float64, the colour channels (:func:`rcq.io.images.colour`: R, G, B, or Y of a
    luminance film; a film's alpha left out): ``batches`` renders with seeds seed0, seed0+1, ...;
    ``tick()`` after each (a progress bar's step)."""
    out = []
    for k in range(batches):
        out.append(render(scene, integrator=integrator, spp=spp, seed=seed0 + k))
        if tick is not None:
            tick()
    return colour(np.stack(out).astype(np.float64))
