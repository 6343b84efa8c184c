"""Review 64: a Mitsuba user's optimisation loops (the tutorials' ``mi.traverse``, ``mi.ad.Adam``,
``params.update(opt)``, ``mi.render(scene, params, seed=it)``, ``dr.backward``) run through raycast."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from tests.conftest import grid_scene

KEY = "cube.interior_medium.sigma_t.data"


def _arrays_of_size(n: int) -> int:
    """How many live Dr.Jit variables hold ``n`` entries (``dr.whos``: ID, backend, type, status, refs,
    size, ...)."""
    count = 0
    for line in dr.whos(True).splitlines():
        cols = line.split()
        if cols and cols[0].isdigit():
            sizes = [c for c in cols[4:] if c.isdigit()]
            if len(sizes) >= 2 and int(sizes[1]) == n:
                count += 1
    return count


def _blob(n: int) -> np.ndarray:
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1) - 0.5
    return (0.2 + 0.6 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.05)).astype(np.float32)


N = 15  # a grid of 15^3 = 3375 entries: no film or other array of the scene has that size


def test_a_fit_keeps_no_old_grid_alive():
    """The tutorial's loop (Adam on the grid's ``sigma_t.data``, ``dr.clip`` after each step,
    ``params.update(opt)``), 20 iterations on a 15^3 grid, 16^2 film. Each step makes a new data array; the
    camera-inside check (``VolumeRenderer._warn_camera_outside``) kept its key of the grid, whose HeldArray
    holds the data array, for up to 256 iterations: every old grid stayed alive. Measured (128^3 grid, 32^2
    film, 50 iterations): RSS 310 -> 470 -> 686 MB at iterations 5, 25, 50 (8 MiB a step; prbvolpath 238 ->
    246), and here 4 -> 23 arrays of the grid's size alive over 20 steps (one more a step). Now 285 -> 285 ->
    288 MB, and 4 alive at every step."""
    scene = mi.load_dict(grid_scene(_blob(N), res=(16, 16)))
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.02)
    opt[KEY] = params[KEY]
    params.update(opt)
    alive = []
    for it in range(20):
        img = mi.render(scene, params, spp=1, seed=it)
        dr.backward(dr.mean(dr.square(img - 0.5), axis=None))
        opt.step()
        opt[KEY] = dr.clip(opt[KEY], 0.0, 1.0)
        params.update(opt)
        del img
        dr.sync_thread()
        alive.append(_arrays_of_size(N ** 3))
    assert alive[-1] <= alive[4] + 1, alive  # before: one more a step
    assert alive[-1] < 10, alive


def test_rcq_exact_keeps_no_old_grid_alive():
    """``rcq_exact`` (the exact reference), new data assigned 20 times through ``mi.traverse``: its check of
    the rays' origins kept a key per grid in an unbounded set, each holding that grid's data array (20 alive
    after 20 assignments: 43 arrays of its size alive, for ever). Now the set is emptied when new grids are
    read: 1 alive at every step."""
    scene = mi.load_dict(grid_scene(_blob(N), integrator={"type": "rcq_exact"}, res=(8, 8)))
    params = mi.traverse(scene)
    alive = []
    for it in range(20):
        params[KEY] = mi.TensorXf((_blob(N) * (1.0 - 0.01 * it))[..., None])
        params.update()
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        alive.append(_arrays_of_size(N ** 3))
    assert alive[-1] <= alive[4] + 1, alive
    assert alive[-1] < 10, alive
