"""Review 64: a Mitsuba user's optimisation loops (the tutorials' ``mi.traverse``, ``mi.ad.Adam``,
``params.update(opt)``, ``mi.render(scene, params, seed=it)``, ``dr.backward``) run through raycast."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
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


PTS = "0 0 0 0 0; 0.2 0.9 0.3 0.1 0.1; 0.5 0.2 0.6 0.9 0.4; 1 1 1 0.2 0.8"


def test_the_tfs_points_can_be_changed_in_number_after_a_fit_step():
    """A TF fit refines its TF mid-way, as the refusal of a longer ``tf_points_color`` says to: "for another
    number call scene.integrator().set_options(tf_points=...), then mi.traverse(scene) again". After one
    ``params.update(opt)`` the TF in force is the object the update built, and ``set_options(tf_points=...)``
    was refused ("'tf_points' given with a transfer-function object as 'tf'; set them on the object"), in
    every fit. Now the new points replace the TF's (a linear TF still); traversed again, the fit goes on with
    7 points: one step compiles no new kernel after the first, and the opacities' gradient matches a central
    difference (measured -409.69 against -409.59, 2 spp, 32^2 film)."""
    scene = mi.load_dict(grid_scene(_blob(16), integrator={"type": "raycast", "tf": "linear", "tf_points": PTS},
                                    res=(16, 16)))
    params = mi.traverse(scene)
    kc, ka = "integrator.tf_points_color", "integrator.tf_points_alpha"
    opt = mi.ad.Adam(lr=0.01)
    opt[kc], opt[ka] = params[kc], params[ka]
    params.update(opt)

    def step(it):
        img = mi.render(scene, params, spp=1, seed=it)
        dr.backward(dr.mean(dr.square(img - 0.3), axis=None))
        opt.step()
        opt[kc], opt[ka] = dr.clip(opt[kc], 0, 1), dr.clip(opt[ka], 0, 1)
        params.update(opt)

    step(0)
    pts = np.array(scene.integrator().options.tf.points)
    v = np.linspace(0, 1, 7)
    finer = np.column_stack([v] + [np.interp(v, pts[:, 0], pts[:, i]) for i in range(1, 5)])
    scene.integrator().set_options(tf_points=finer)
    assert np.allclose(scene.integrator().options.tf.points, finer)
    assert scene.integrator().options.tf.kind == "linear"
    params = mi.traverse(scene)
    opt[kc], opt[ka] = params[kc], params[ka]
    params.update(opt)
    for it in range(1, 3):
        step(it)
    assert np.array(scene.integrator().options.tf.points).shape == (7, 5)
    assert not np.allclose(scene.integrator().options.tf.points[:, 4], finer[:, 4])  # the steps moved them

    x0 = np.array(params[ka])
    d = np.random.default_rng(1).uniform(-1, 1, 7)
    d[(x0 < 0.011) | (x0 > 0.989)] = 0.0
    w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (16, 16, 3)).astype(np.float32))
    dr.enable_grad(params[ka])
    params.update()
    dr.backward(dr.sum(mi.render(scene, params, spp=2, seed=5, seed_grad=77) * w, axis=None))
    g = float(np.array(dr.grad(params[ka])) @ d)
    dr.disable_grad(params[ka])

    def loss(h):
        params[ka] = mi.Float((x0 + h * d).astype(np.float32))
        params.update()
        return float(np.array(dr.sum(mi.render(scene, spp=2, seed=77) * w, axis=None)).ravel()[0])

    fd = (loss(3e-3) - loss(-3e-3)) / 6e-3
    assert abs(g) > 1.0 and abs(g - fd) < 2e-3 * abs(fd), (g, fd)


def test_a_window_tf_keeps_its_traversed_values_when_one_is_set_by_name():
    """The same for a ``window`` TF: ``tf_lo`` moved through ``mi.traverse``, then ``set_options(tf_hi=...)``
    was refused; now it takes the new ``tf_hi`` and keeps the traversed ``tf_lo``."""
    scene = mi.load_dict(grid_scene(_blob(8), integrator={"type": "raycast", "tf": "window", "tf_lo": 0.3,
                                                          "tf_hi": 0.6}))
    params = mi.traverse(scene)
    params["integrator.tf_lo"] = 0.25
    params.update()
    scene.integrator().set_options(tf_hi=0.7)
    tf = scene.integrator().options.tf
    assert (tf.kind, tf.lo, tf.hi) == ("window", np.float32(0.25), 0.7)
    with pytest.raises(OptionError, match="'tf_iso' given but tf='window' does not use it"):
        scene.integrator().set_options(tf_iso=0.5)


def test_a_fit_step_does_not_check_the_camera_again(monkeypatch):
    """The camera-inside check (``_warn_camera_outside``: the sensor's ray origins against each medium's shape)
    ran again at every step of a fit, since its key held the grid key, which new data change: 6 of the step's
    21 kernels and 0.26 s of its 0.34 s (physical mode, 16^3 grid, 32^2 film, median of 15 steps; 0.079 s
    without the check). Its key is now what it reads of the grids (media, boxes, shapes) and the camera's
    pose: 10 steps check once (10 times before), 0.088 s a step; a camera moved is still checked again."""
    import rcq.renderer as renderer

    calls = []
    real = renderer.sensor_ray_origins
    monkeypatch.setattr(renderer, "sensor_ray_origins", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    scene = mi.load_dict(grid_scene(_blob(N), res=(16, 16)))
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.02)
    opt[KEY] = params[KEY]
    params.update(opt)
    for it in range(10):
        img = mi.render(scene, params, spp=1, seed=it)
        dr.backward(dr.mean(dr.square(img - 0.5), axis=None))
        opt.step()
        opt[KEY] = dr.clip(opt[KEY], 0.0, 1.0)
        params.update(opt)
    assert len(calls) == 1, len(calls)
    params["sensor.to_world"] = mi.ScalarTransform4f().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])
    params.update()
    mi.render(scene, spp=1)
    assert len(calls) == 2, len(calls)
