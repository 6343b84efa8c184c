r"""review203 (issue 17, goal 3): a reverse-mode gradient's render and replay march in review194's 4 x 4 tiles.

A user differentiates an image (``mi.render(scene, params)``, ``dr.backward``): the MNI scan's grid data in TF mode
cost 3.42 to 3.74 forward renders (session 23, idle), the forward render marching its rays in review194's tiles and
the gradient's render (the primal that keeps its state and marks bricks) and its replay in Mitsuba's rows. Now
(:data:`rcq.renderer.TILE_GRADIENT`) both march in the tiles (LLVM, where the forward's render tiles): the kept
state stays in the tiles' order (``final["lanes"]``, its ``T``), the replay gathers its rays, jitter and the adjoint
radiance (``dC``, ``dT``, one per lane of Mitsuba's wavefront) by the same permutation.

Each ray's march reads no other lane, so every term a ray adds to a gradient is the same bits in either order; only
the order of the additions into cells (a voxel's, a TF point's) that several rays share changes. Any summation
tree of n terms is within :math:`\gamma_{n-1} \sum |t_j|` of the exact sum (:math:`\gamma_m = m u / (1 - m u)`,
u = 2^-24; Higham, *Accuracy and Stability of Numerical Algorithms*, sec. 4.2); both gradients are such trees over
the same terms (followed by the same corner sums and padding fold, a few levels more: review150's
:math:`2\gamma_{n+2} A`), so per entry :math:`|g_{tiles} - g_{rows}| \le 2\gamma_{n+2} A`, A the terms' magnitudes'
sum and n their number, read from the replay itself (``Replay.term_magnitude``: it writes :math:`|t|` and 1 in place
of t; the TF's explicit adjoint's ``tf_explicit_absolute``, its terms' magnitudes, with n the wavefront's samples).
The image is the same bits. On one thread (``one_thread``: on two, the threads' own order of a scatter-add, and
Mitsuba's splats through a gaussian, differ between two runs of one order).

Central differences on a small case then show the permutation is the right one: the adjoint radiance left in
Mitsuba's order (not gathered) gives another gradient, which they reject.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as R
from rcq.march.adjoint import Replay
from tests.conftest import grid_scene

U = 2.0**-24
DATA = "cube.interior_medium.sigma_t.data"
COLOR, ALPHA = "integrator.tf_points_color", "integrator.tf_points_alpha"
_TF = "0 0 0 0 0; 0.5 1 0.5 0 0.4; 1.5 0.2 0.9 0.3 0.7; 3 0 0.5 1 0.9"


def _sensor(res=(20, 13), spp=1, filt="box", crop=None):
    film = {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": filt}}
    if crop:
        film.update(crop_offset_x=crop[0], crop_offset_y=crop[1], crop_width=crop[2], crop_height=crop[3])
    return {"type": "perspective", "fov": 40, "film": film, "sampler": {"type": "independent", "sample_count": spp},
            "to_world": mi.ScalarTransform4f().look_at(origin=[1.4, 1.1, 3.2], target=[0, 0, 0], up=[0, 1, 0])}


def _make(seed, options=None, sensor=None, shape=(11, 14, 12)):
    """A function that loads the same scene afresh (a new renderer: no state of an earlier gradient): a grid with
    exact zeros, a TF control point's value exactly (0.5) and an empty slab (gaps to skip), a sky and a sun."""
    rng = np.random.default_rng(seed)
    data = rng.uniform(0.0, 3.0, shape).astype(np.float32)
    data[rng.uniform(size=data.shape) < 0.15] = 0.0
    data[rng.uniform(size=data.shape) < 0.1] = 0.5
    data[:, :, :3] = 0.0
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TF, **(options or {})}
    if integ["tf"] == "none":
        del integ["tf_points"]

    def make():
        d = grid_scene(data, integrator=integ, sensor=sensor or _sensor(), env=[0.3, 0.4, 0.5],
                       scale=1.0 if integ["tf"] != "none" else 0.8)
        d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6]}
        return mi.load_dict(d)

    return make


def _gradient(monkeypatch, make, keys, tiles: bool, magnitude=None, absolute=False, renderer_attrs=None,
              weights_seed=7, **render_kw):
    """(image, [gradient of each key], rays of each tiled march) of a fresh scene's ``mi.render(scene, params)`` and
    ``dr.backward`` of sum(w * image), w uniform in [0.2, 1] (the adjoint radiance differs from ray to ray), with
    :data:`rcq.renderer.TILE_GRADIENT` ``tiles`` and the forward's tiles from 1 ray on."""
    scene = make()
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(R, "TILE_GRADIENT", tiles)
    monkeypatch.setattr(R, "TILE_GRADIENT_SPP", 64)  # (2 by default: its own test)
    monkeypatch.setattr(Replay, "term_magnitude", magnitude)
    monkeypatch.setattr(renderer, "tf_explicit_absolute", absolute)
    for k, v in (renderer_attrs or {}).items():
        monkeypatch.setattr(renderer, k, v)
    calls = []
    tiled = R.VolumeRenderer._march_tiled

    def counted(*args, **kw):
        calls.append(dr.width(args[2].o))
        return tiled(*args, **kw)

    monkeypatch.setattr(R.VolumeRenderer, "_march_tiled", staticmethod(counted))
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    for _ in range(2 if keys == [DATA] and renderer.options.tf is not None else 1):
        # (TF mode's data gradient: a grid's first goes through AD, its second on by the compact flush, the MNI
        # scan's from then on; the first is dropped, its kernels counted not)
        for k in keys:
            dr.set_grad(params[k], 0)
        calls.clear()
        img = mi.render(scene, params, seed=3, **render_kw)
        w = np.random.default_rng(weights_seed).uniform(0.2, 1.0, np.array(img).shape).astype(np.float32)
        dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
        grads = [np.array(dr.grad(params[k]), np.float64).ravel() for k in keys]
    monkeypatch.setattr(R.VolumeRenderer, "_march_tiled", staticmethod(tiled))
    return np.array(img), grads, calls


def _gamma(m):
    m = np.asarray(m, np.float64)
    assert np.all(m * U < 0.01)
    return m * U / (1.0 - m * U)


# (options, sensor, mi.render's keywords, rays a march takes, renderer attributes)
_DATA_CASES = {
    "TF mode (post, unshaded): the compact flush": ({}, None, {}, 260, {}),
    "TF mode, jitter, 3 spp through a gaussian": ({"jitter": True}, _sensor(spp=3, filt="gaussian"), {}, 780, {}),
    "TF mode, a 23 x 17 crop of 40 x 30": ({}, _sensor(res=(40, 30), crop=(7, 5, 23, 17)), {}, 391, {}),
    "TF mode, mi.render(spp=2) of a 4-spp sampler": ({}, _sensor(spp=4), {"spp": 2}, 520, {}),
    "TF mode, an opacity AOV (its adjoint in dT)": ({"opacity_aov": True}, None, {}, 260, {}),
    "physical absorption": ({"tf": "none"}, None, {}, 260, {"packed_cells": True}),
    "physical absorption, jitter, 2 spp": ({"tf": "none", "jitter": True}, _sensor(spp=2), {}, 520,
                                           {"packed_cells": True}),
}


# slow tier (session 34): [physical absorption, jitter, 2 spp]; the default run keeps physical absorption's cells in
# [physical absorption] and jitter with several spp in [TF mode, jitter, 3 spp through a gaussian]
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c == "physical absorption, jitter, 2 spp"
                                  else c for c in _DATA_CASES])
def test_data_gradient_tiled_is_rows_within_the_sums_rounding(monkeypatch, one_thread, case):
    """The grid data's gradient (TF mode by the compact flush, as the MNI scan's; physical absorption by cells, the
    box case of grad_cost_shaped.py), with jitter and 3 spp, a crop window, fewer spp than the sampler's, an opacity
    AOV (the tiled state's opacity gathered back to the image, its adjoint added to dT in Mitsuba's order): the image
    of rows bit for bit, the gradient within the module's bound voxel by voxel (a bound under 1e-5 of the largest
    entry, a gradient over 100 voxels), and the render and the replay each one tiled march of the wavefront's rays
    (the forward render's one alone before review203: rows 0 calls, the gradient's render keeping its state)."""
    options, sensor, kw, rays, attrs = _DATA_CASES[case]
    make = _make(203, options, sensor)
    img_t, (g_t,), calls_t = _gradient(monkeypatch, make, [DATA], True, renderer_attrs=attrs, **kw)
    img_r, (g_r,), calls_r = _gradient(monkeypatch, make, [DATA], False, renderer_attrs=attrs, **kw)
    (A,) = _gradient(monkeypatch, make, [DATA], False, magnitude="abs", renderer_attrs=attrs, **kw)[1]
    (n,) = _gradient(monkeypatch, make, [DATA], False, magnitude="count", renderer_attrs=attrs, **kw)[1]
    assert calls_t == [rays, rays] and calls_r == []
    np.testing.assert_array_equal(img_t, img_r)
    top = np.abs(g_r).max()
    assert top > 1e-3 and np.count_nonzero(g_r) > 100
    bound = 2.0 * _gamma(n + 2.0) * A * (1.0 + 1e-6)
    assert bound.max() < 1e-4 * top
    # (the replay wrote the terms' magnitudes and counts: the compact flush or the packet of cells ran, not AD's
    # scatter-adds; physical absorption's terms all have dL's sign, -dL T L_env s l w: A is |g| there)
    assert np.all(A >= np.abs(g_r) * (1.0 - 1e-6)) and np.all(n == np.round(n)) and n.max() > 8
    err = np.abs(g_t - g_r)
    assert np.all(err <= bound), (err.max(), (err - bound).max())


def test_samples_per_pass_tiles_each_pass_of_the_gradient(monkeypatch, one_thread):
    """``samples_per_pass`` (20 x 13 at 4 spp in passes of 2; physical absorption by cells, the packet flush): the
    backward pass takes no pass's state and marches its own primal of all the samples (1040 rays) and replays it, both
    tiled; each pass of the forward render (which keeps its state, unused) a tiled march of its own (520 rays). In
    rows none tiled. The image bit for bit, the gradient within the bound. (TF mode's data gradient takes AD's
    replay here, the passes keeping no marks for the compact flush: its scatter-adds have no magnitudes to bound.)"""
    attrs = {"packed_cells": True}
    make = _make(204, {"samples_per_pass": 2, "tf": "none"}, _sensor(spp=4))
    img_t, (g_t,), calls_t = _gradient(monkeypatch, make, [DATA], True, renderer_attrs=attrs)
    img_r, (g_r,), calls_r = _gradient(monkeypatch, make, [DATA], False, renderer_attrs=attrs)
    (A,) = _gradient(monkeypatch, make, [DATA], False, magnitude="abs", renderer_attrs=attrs)[1]
    (n,) = _gradient(monkeypatch, make, [DATA], False, magnitude="count", renderer_attrs=attrs)[1]
    assert calls_r == [] and sorted(calls_t) == [520, 520, 1040, 1040]
    np.testing.assert_array_equal(img_t, img_r)
    assert np.abs(g_r).max() > 1e-3 and np.all(n == np.round(n)) and n.max() > 8
    assert np.all(np.abs(g_t - g_r) <= 2.0 * _gamma(n + 2.0) * A * (1.0 + 1e-6))


TF_OPTIONS = [{}, {"shading": "phong"}, {"jitter": True}]
#: slow tier (session 34): the default run keeps both adjoints (the one pass, the two passes) and each option once:
#: [True-options0] (unshaded), [False-options1] (Phong), [True-options2] (jitter); the other three in -m slow
TF_DEFAULT = {(True, 0), (False, 1), (True, 2)}


@pytest.mark.parametrize("one_pass, options", [
    pytest.param(one_pass, options, id=f"{one_pass}-options{k}",
                 marks=[] if (one_pass, k) in TF_DEFAULT else [pytest.mark.slow])
    for one_pass in (True, False) for k, options in enumerate(TF_OPTIONS)])
def test_tf_gradient_tiled_is_rows_within_the_sums_rounding(monkeypatch, one_thread, options, one_pass):
    """The TF's colours and opacities (post-classified, unshaded and Phong, jitter; the one pass of the explicit
    adjoint, tiled as the forward render is, and the two passes, whose render keeps its state): the image bit for bit,
    each of the 4 x 4 entries within :math:`2\\gamma_{n+2} S`, S the terms' magnitudes (the explicit adjoint's
    absolute run, two passes) and n the wavefront's samples (each flush holds one sample or more). Before
    review203 the backward pass's march took rows (the forward render's alone tiled: 1 call). The one pass's terms are
    each ray's own sums over its samples, whose magnitudes S bounds (the triangle inequality)."""
    attrs = {"tf_one_pass": one_pass, "count_samples": True}
    make = _make(205, options, _sensor(spp=2))
    img_t, g_t, calls_t = _gradient(monkeypatch, make, [COLOR, ALPHA], True, renderer_attrs=attrs)
    img_r, g_r, calls_r = _gradient(monkeypatch, make, [COLOR, ALPHA], False, renderer_attrs=attrs)
    scene = make()
    renderer = scene.integrator().renderer
    renderer.count_samples = True
    mi.render(scene, seed=3)
    n = float(np.sum(np.array(renderer.last_steps)))
    S = _gradient(monkeypatch, make, [COLOR, ALPHA], False, absolute=True, renderer_attrs={"tf_one_pass": False})[1]
    assert calls_t == [520, 520] and calls_r == ([520] if one_pass else [])
    np.testing.assert_array_equal(img_t, img_r)
    for key, a, b, s in zip((COLOR, ALPHA), g_t, g_r, S, strict=True):
        assert np.abs(b).max() > 1e-2, key
        assert np.all(s >= np.abs(b) * (1.0 - 1e-4)), key
        bound = 2.0 * _gamma(n + 2.0) * s * (1.0 + 1e-4)
        assert np.all(np.abs(a - b) <= bound), (key, np.abs(a - b).max(), bound.max())


def _loss_at(make, data, w):
    """sum(w * image) of ``make()``'s scene with the grid's data replaced by ``data`` (a forward render)."""
    scene = make()
    params = mi.traverse(scene)
    params[DATA] = mi.TensorXf(data.astype(np.float32).reshape(np.array(params[DATA]).shape))
    params.update()
    with dr.suspend_grad():
        img = np.array(mi.render(scene, seed=3), np.float64)
    return float(np.sum(img * w))


def _unpermuted_replay(tiles, plan, ray, active, bg, jitter, outside, count=True, keep=None, replay=None):
    """:meth:`rcq.renderer.VolumeRenderer._march_tiled` with the permutation broken on purpose in the replay: its rays
    and kept state in the tiles' order, its adjoint radiance (``dC``, ``dT``) left in Mitsuba's (each ray replayed with
    another pixel's dL)."""
    if replay is None:
        return _TILED(tiles, plan, ray, active, bg, jitter, outside, count=count, keep=keep, replay=replay)
    from rcq.march.march import march

    perm = tiles[0]

    def take(v):
        return v if v is None or dr.width(v) == 1 else dr.gather(type(v), v, perm)

    return march(plan, take(ray.o), take(ray.d), take(ray.maxt), take(active), background=take(bg),
                 jitter=take(jitter), outside=outside, replay=replay)


_TILED = R.VolumeRenderer._march_tiled


# slow tier (session 35): [True] (the permutation broken on purpose, 2.0 s cold); the default run keeps the tiled
# gradient against central differences in [False], and the tiled gradient against the rows' voxel by voxel (which an
# unpermuted replay fails) in ::test_data_gradient_tiled_is_rows_within_the_sums_rounding
@pytest.mark.parametrize("broken", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_tiled_gradient_against_central_differences(monkeypatch, broken):
    """The tiled data gradient (TF mode: a grid's first through AD, its second by the compact flush; 16 x 12, a
    7 x 8 x 6 grid) against central differences of the loss sum(w * image), w uniform in [-1, 1] per pixel and
    channel, at the eight voxels of the largest gradient and eight others (away from the loss's kinks): within 2 % of
    the largest entry plus 5 % of each. With the permutation broken on purpose (``broken``: the replay's adjoint
    radiance left in Mitsuba's order, :func:`_unpermuted_replay`) the same check fails."""
    make = _make(206, {}, _sensor(res=(16, 12)), shape=(7, 8, 6))
    scene = make()
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(R, "TILE_GRADIENT", True)
    calls = []

    def counted(*args, **kw):
        calls.append(kw.get("replay") is not None)
        return (_unpermuted_replay if broken else _TILED)(*args, **kw)

    monkeypatch.setattr(R.VolumeRenderer, "_march_tiled", staticmethod(counted))
    params = mi.traverse(scene)
    data = np.array(params[DATA], np.float64).ravel()
    dr.enable_grad(params[DATA])
    params.update()
    w = np.random.default_rng(8).uniform(-1.0, 1.0, np.array(mi.render(scene, seed=3)).shape)
    grads = []
    for _ in range(2):  # the grid's first gradient (through AD), its second (the compact flush)
        dr.set_grad(params[DATA], 0)
        img = mi.render(scene, params, seed=3)
        dr.backward(dr.sum(img * mi.TensorXf(w.astype(np.float32)), axis=None))
        grads.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
    monkeypatch.undo()
    assert calls == [False, False, True, False, True]  # (the forward render, then each render and its replay)
    g = grads[1]
    top = np.abs(g).max()
    assert top > 1e-2
    h = 2e-3
    # voxels where the loss is smooth within h: not at 0 (max(v, 0), and the skip blocks an empty voxel's change
    # turns on) nor at the TF's points (0.5, 1.5: their kinks), where differences take one side's slope and the other's
    smooth = np.flatnonzero((data > 0.05) & (np.min(np.abs(data[:, None] - [0.5, 1.5, 3.0]), axis=1) > 2 * h))
    pick = list(smooth[np.argsort(-np.abs(g[smooth]))[:8]]) + list(np.random.default_rng(3).choice(smooth, 8))
    errs = []
    for i in pick:
        up, down = data.copy(), data.copy()
        up[i] += h
        down[i] -= h
        fd = (_loss_at(make, up, w) - _loss_at(make, down, w)) / (2 * h)
        errs.append([abs(gk[i] - fd) - (0.02 * top + 0.05 * abs(fd)) for gk in grads])
    errs = np.max(errs, axis=0)
    print("largest excess over the tolerance (AD, compact flush)", errs, "top", top)
    if broken:
        assert np.all(errs > 0.0), errs
    else:
        assert np.all(errs <= 0.0), errs


def test_switch_turned_off_between_render_and_backward(monkeypatch, one_thread):
    """A render kept its state in tiles, then ``TILE_GRADIENT`` is turned off before ``dr.backward``: the replay
    follows the order the state is in (tiled: 2 tiled marches), not the switch, and the gradient is the rows' within
    the bound (replayed in rows against a tiled state, it would pair each ray's state with another's: the can-fail of
    test_data_gradient_tiled_is_rows_within_the_sums_rounding)."""
    make = _make(207, {"tf": "none"})
    attrs = {"packed_cells": True}
    scene = make()
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(renderer, "packed_cells", True)
    monkeypatch.setattr(R, "TILE_GRADIENT", True)
    calls = []
    monkeypatch.setattr(R.VolumeRenderer, "_march_tiled",
                        staticmethod(lambda *a, **k: calls.append(1) or _TILED(*a, **k)))
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=3)
    w = np.random.default_rng(7).uniform(0.2, 1.0, np.array(img).shape).astype(np.float32)
    monkeypatch.setattr(R, "TILE_GRADIENT", False)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    g_t = np.array(dr.grad(params[DATA]), np.float64).ravel()
    monkeypatch.undo()
    assert calls == [1, 1]
    g_r = _gradient(monkeypatch, make, [DATA], False, renderer_attrs=attrs)[1][0]
    (A,) = _gradient(monkeypatch, make, [DATA], False, magnitude="abs", renderer_attrs=attrs)[1]
    (n,) = _gradient(monkeypatch, make, [DATA], False, magnitude="count", renderer_attrs=attrs)[1]
    assert np.abs(g_r).max() > 1e-3
    assert np.all(np.abs(g_t - g_r) <= 2.0 * _gamma(n + 2.0) * A * (1.0 + 1e-6))


# slow tier (session 35): 1 and 4 spp (4 the heaviest, 0.5 to 0.7 s cold each); the default run keeps tiles at the
# bound in [options0-2-True] and [options1-2-True], rows above it in [options0-3-False] and [options1-3-False]
@pytest.mark.parametrize("spp, tiled", [pytest.param(1, True, marks=pytest.mark.slow), (2, True), (3, False),
                                        pytest.param(4, False, marks=pytest.mark.slow)])
@pytest.mark.parametrize("options", [{}, {"tf": "none"}])
def test_gradient_tiles_up_to_two_samples_a_pixel(monkeypatch, spp, tiled, options):
    """At the default ``TILE_GRADIENT_SPP`` (2: at 4 samples a pixel the tiled gradients measured 1.03 to 1.04 of the
    rows' time) a gradient of 1 or 2 spp marches its render and replay in tiles, of 3 or 4 in rows (TF mode and
    physical absorption); the plain forward render tiles at every spp (review194). Can fail: with the bound raised,
    3 and 4 spp tile too (the other tests of this file raise it)."""
    scene = _make(208, options, _sensor(spp=spp))()
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    calls = []
    monkeypatch.setattr(R.VolumeRenderer, "_march_tiled",
                        staticmethod(lambda *a, **k: calls.append(k.get("replay") is not None) or _TILED(*a, **k)))
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    with dr.suspend_grad():
        mi.render(scene, seed=3)  # (the plain forward render: tiled)
    img = mi.render(scene, params, seed=3)
    dr.backward(dr.sum(img, axis=None))
    assert np.abs(np.array(dr.grad(params[DATA]))).max() > 0
    # (the plain render, then the gradient's render keeping its state and its replay)
    assert calls == ([False, False, True] if tiled else [False])
