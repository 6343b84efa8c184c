r"""review211: a density fit's iteration (new grid data every step) rebuilds only what depends on the data.

A user fits ``sigma_t.data`` as Mitsuba's volume optimisation tutorial does (``mi.ad.Adam`` on it, 3 views a step,
``params.update(opt)``): each step's data are new, so the renderer rebinds the grid (:func:`rcq.volume.grid._rebound`)
and rebuilds what depends on it. ``benchmarks/review211_fit_step.py`` timed the parts (MNI at 128^2, 3 views, load
9 to 10): an iteration's renders 0.61 s against 0.32 s of the same views with the data held, the excess spent on
the host at the first view after a step. Three of its costs did not need the host:

- :func:`rcq.volume.grid.check_unseen_media` made every medium shape's label for a message it raises only on a bad
  scene; a mesh's label reads ``str(mesh)`` (0.155 s a call on the MNI cube, once per step). Now made for the
  message alone (``LAZY_LABELS``).
- The skip flags' per-block (min, max) (:func:`rcq.march.skip.data_bounds`, :func:`~rcq.march.skip.data_max`) were
  NumPy passes over the whole grid (0.08 s a step on MNI); now three gather kernels on the device over the scene's
  own tensor (``DEVICE_BOUNDS``), the same values bit for bit (min and max are exact).
- Physical mode's majorant check took ``float(g.data.max())``, another host pass, where the grid's reading had
  taken the same float (``rcq.renderer.KEEP_VALUE_RANGE``).

- The renderer's box test (:func:`rcq.march.extent.shape_is_grid_box`) read the cube's vertices at each rebuild,
  a read that waits for the kernels in flight (0.064 s a step at 256^2); now kept where the grid is rebound in the
  same shapes with the same boxes and geometry (``rcq.renderer.KEEP_BOX_PATH``).

Each switch False gives the code before; the images are the same bits either way and the gradients within their
own run-to-run spread's bound (tests below).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.skip as skip
import rcq.renderer as renderer_module
import rcq.volume.grid as grid_module

T = mi.ScalarTransform4f
SWITCHES = ((grid_module, "LAZY_LABELS"), (skip, "DEVICE_BOUNDS"), (renderer_module, "KEEP_VALUE_RANGE"),
            (renderer_module, "KEEP_BOX_PATH"))


def _reference_bound(a: np.ndarray, k: int, wrap: str, op) -> np.ndarray:
    """The block bound by its definition (a twin sharing no code with rcq.march.skip): block b along an axis of
    length L holds voxels [bk, min(bk + k, L)); its trilinear samples read one voxel more each side, clamped to
    [0, L - 1] (``repeat``: voxel -1 is L - 1 and voxel L is 0, at the grid's two ends only; ``mirror`` reads as
    ``clamp`` there), so its bound is ``op`` over the box of those voxels, taken voxel box by voxel box."""
    Z, Y, X = a.shape
    B = [-(-n // k) for n in (Z, Y, X)]
    out = np.empty(B, np.float32)

    def span(b, L, nb):
        lo = b * k - 1 if b > 0 else (L - 1 if wrap == "repeat" else 0)
        hi = (b + 1) * k if b < nb - 1 else (0 if wrap == "repeat" else L - 1)
        return sorted({*range(b * k, min(b * k + k, L)), lo, hi})

    for bz in range(B[0]):
        for by in range(B[1]):
            for bx in range(B[2]):
                box = a[np.ix_(span(bz, Z, B[0]), span(by, Y, B[1]), span(bx, X, B[2]))]
                out[bz, by, bx] = box.min() if op is np.minimum else box.max()
    return out


# slow tier (session 34): repeat and mirror on the 8^3, 3x1x1 and 16^3 grids (6 of 15, about 3 s cold); the
# default run keeps here each wrap against the twin on the ragged (13, 9, 21) and the one-voxel axis of (1, 5, 17),
# and clamp on all five (the 16^3 grid's one nonzero voxel among them)
_SHAPES = [(8, 8, 8), (13, 9, 21), (1, 5, 17), (3, 1, 1), (16, 16, 16)]


@pytest.mark.parametrize("wrap,shape", [
    pytest.param(w, s, id=f"{w}-shape{i}",
                 marks=pytest.mark.slow if w != "clamp" and s not in ((13, 9, 21), (1, 5, 17)) else ())
    for w in ("clamp", "repeat", "mirror") for i, s in enumerate(_SHAPES)])
def test_device_block_bounds_are_the_definitions(shape, wrap):
    """The device's bounds against the definition's twin, bit for bit: random values, a grid of zeros with one 1
    (the only nonzero block stencils those around the voxel), ragged last blocks (13, 9, 21 by blocks of 8 and 3),
    one-voxel axes; blocks of 8 (the skip's), 4, 3 and 1."""
    rng = np.random.default_rng(211)
    a = rng.random(shape).astype(np.float32)
    if shape == (16, 16, 16):
        a[:] = 0.0
        a[5, 3, 9] = 1.0
    for k in (8, 4, 3, 1):
        for op in (np.minimum, np.maximum):
            ref = _reference_bound(a, k, wrap, op)
            got = skip._device_block_bound(mi.Float(a.ravel()), a.shape, k, wrap, op)
            assert got.dtype == np.float32 and got.shape == ref.shape
            assert np.array_equal(got.view(np.uint32), ref.view(np.uint32)), (k, wrap, op)
        # data_bounds' min and max from the same gathers (one pass for both): each the definition's too
        both = skip._device_block_bounds(mi.Float(a.ravel()), a.shape, k, wrap, (np.minimum, np.maximum))
        for got, op in zip(both, (np.minimum, np.maximum), strict=True):
            ref = _reference_bound(a, k, wrap, op)
            assert np.array_equal(got.view(np.uint32), ref.view(np.uint32)), (k, wrap, op, "both")


def _scene(n: int = 16, tf: bool = False, res: int = 24):
    import rcq.scenes.generate as gen

    data = gen.absorb((n, n, n)).astype(np.float32)
    data[:, :, : n // 4] = 0.0  # an empty slab: blocks the skip flags drop
    integrator = {"type": "raycast"}
    if tf:
        integrator.update(tf="linear",
                          tf_points="0 0 0 0 0; 0.2 0.9 0.4 0.1 0.3; 0.5 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9")
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    })


def _fit(tf: bool, steps: int = 3):
    """A user's fit of 3 steps (the data scaled by 0.7 for the start, Adam, clipped at 0): each step's image and
    gradient as NumPy arrays."""
    scene = _scene(tf=tf)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    with dr.suspend_grad():
        target = mi.render(scene, spp=2, seed=99)
    params[key] = type(params[key])(params[key] * 0.7)
    params.update()
    opt = mi.ad.Adam(lr=0.05)
    opt[key] = params[key]
    params.update(opt)
    out = []
    for i in range(steps):
        img = mi.render(scene, params, spp=1, seed=i)
        dr.backward(dr.mean(dr.square(img - target), axis=None))
        out.append((np.array(img), np.array(dr.grad(opt[key]))))
        opt.step()
        opt[key] = dr.maximum(opt[key], 0.0)
        params.update(opt)
    return out


@pytest.mark.parametrize("tf", [False, True], ids=["physical", "tf"])
def test_fit_same_either_way(tf, monkeypatch):
    """A 3-step fit's images and data gradients with the three switches on and off. What each switch changes is
    where an exact value is computed (min, max) or whether a message is made, so the first step's image and
    gradient are the same bits. Later steps are not bit-reproducible even with one setting: the data gradient's
    scatter-adds run on several threads, their float32 sums in any order (measured: two runs with the same switches
    differ by 8e-8 of the gradient's largest value at steps 2 and 3); a sum of m terms reordered moves by at most
    (m - 1) 2^-24 of the sum of their magnitudes, and the 24^2 image's rays give a voxel at most a few hundred
    terms of one sign (absorption: every share of a loss moves the same way along a ray), hence the 1e-4 of the
    largest gradient (and of the image, through Adam's step of that gradient) allowed. The gradient is nonzero
    (the check could fail)."""
    runs = {}
    for on in (True, False):
        for mod, name in SWITCHES:
            monkeypatch.setattr(mod, name, on)
        runs[on] = _fit(tf)
    ia, ib = runs[True][0][0], runs[False][0][0]
    assert np.array_equal(ia.view(np.uint32), ib.view(np.uint32))
    for (ia, ga), (ib, gb) in zip(runs[True], runs[False], strict=True):
        assert np.count_nonzero(ga) > 0
        assert np.max(np.abs(ga - gb)) <= 1e-4 * np.max(np.abs(ga))
        assert np.max(np.abs(ia - ib)) <= 1e-4 * np.max(np.abs(ia))


def test_rebound_grid_bounds_from_the_device(monkeypatch):
    """After a step of the fit, the rebound grid's block bounds come from the device: NumPy's host pass is never
    called (before review211 it was, at each step), and the grid holds the scene's tensor's array."""
    calls = []
    real = skip._block_bound
    monkeypatch.setattr(skip, "_block_bound", lambda *a, **k: calls.append(1) or real(*a, **k))
    _fit(tf=False, steps=2)
    assert calls == []
    monkeypatch.setattr(skip, "DEVICE_BOUNDS", False)
    _fit(tf=False, steps=2)
    assert calls  # (the host pass is what the switch off takes: the counter sees it)


def test_unseen_media_check_makes_no_label(monkeypatch):
    """:func:`check_unseen_media` of a sound scene makes no shape label (before: one per medium shape, at every
    data change; the MNI cube's took 0.155 s); with ``LAZY_LABELS`` False it makes them (the code before)."""
    calls = []
    real = grid_module.shape_label
    monkeypatch.setattr(grid_module, "shape_label", lambda sh: calls.append(sh) or real(sh))
    scene = _scene()
    grids = grid_module.find_grids(scene)
    grid_module.check_unseen_media(scene, grids)
    assert calls == []
    monkeypatch.setattr(grid_module, "LAZY_LABELS", False)
    grid_module.check_unseen_media(scene, grids)
    assert len(calls) == 1


def test_unseen_media_message_still_names_the_shape():
    """The message of a scene it refuses still names the shape (the label made for it): a cube whose exterior is
    a medium that is no shape's interior."""
    from rcq.errors import SceneError

    med = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0}
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
        "fog": med,
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.0},
                 "exterior": {"type": "ref", "id": "fog"}},
    })
    grids = grid_module.find_grids(scene)
    with pytest.raises(SceneError, match=r"the exterior of shape 'cube'"):
        grid_module.check_unseen_media(scene, grids)


def test_fit_step_keeps_the_box_test(monkeypatch):
    """A fit's new data in the same cube keep the renderer's box test (the cube is the grid's box): the test is not
    made again at each step (before review211 it was: its read of the cube's vertices waited for the kernels in
    flight, 0.064 s a step of the MNI fit at 256^2); with ``KEEP_BOX_PATH`` False it is (the code before)."""
    calls = []
    real = renderer_module.shape_is_grid_box
    monkeypatch.setattr(renderer_module, "shape_is_grid_box", lambda *a, **k: calls.append(1) or real(*a, **k))
    _fit(tf=False, steps=3)
    assert len(calls) == 1  # the scene's first grid only
    calls.clear()
    monkeypatch.setattr(renderer_module, "KEEP_BOX_PATH", False)
    _fit(tf=False, steps=3)
    assert len(calls) >= 3


def test_moved_cube_is_tested_again():
    """New data and a cube moved off the grid's box in one update (its ``vertex_positions`` scaled by 0.5 about the
    centre): the box test is made again and fails (the medium is then inside the smaller cube alone), so the image
    changes where the box path would keep the whole grid: the outer ring of the image, seen through the grid's
    corners outside the small cube, becomes the sky alone."""
    scene = _scene()
    params = mi.traverse(scene)
    integ = scene.integrator()
    with dr.suspend_grad():
        mi.render(scene, spp=1, seed=0)
    r = integ.renderer
    assert r._box_path is True
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    vkey = next(k for k in params.keys() if k.endswith("vertex_positions"))
    params[key] = type(params[key])(params[key] * 0.9)
    params[vkey] = type(params[vkey])(params[vkey] * 0.5)
    params.update()
    with dr.suspend_grad():
        mi.render(scene, spp=1, seed=0)
    assert r._box_path is False


def _black_scene():
    """An absorbing medium (albedo 0) under ``hide_emitters`` in a constant sky: nothing emits into the camera,
    the image is 0 whatever the data (the sky is seen only through the medium, and hidden)."""
    data = np.full((8, 8, 8), 0.5, np.float32)
    data[2:5, 3, 1] = 0.0  # zeros and a one among the values: hard inputs
    data[6, 6, 6] = 1.0
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "hide_emitters": True},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
        "env": {"type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    })


def test_forward_mode_of_a_black_image_is_zero(monkeypatch):
    """review209: forward mode on an image that cannot depend on the data (the black scene above) failed with
    Dr.Jit's "the argument does not depend on the input variable(s)" while reverse mode gave 0. Now the tangent is
    0 in every pixel (the image is 0 for any data: its derivative along any tangent is 0), as reverse mode's
    gradient; ``FORWARD_ZERO_IMAGE`` False gives the error (the code before)."""
    import rcq.plugins.raycast as raycast_module

    def forward():
        scene = _black_scene()
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, spp=1)
        assert np.count_nonzero(np.array(img)) == 0
        dr.set_grad(params[key], 1.0)
        dr.forward_to(img)
        return np.array(dr.grad(img))

    tangent = forward()
    assert tangent.shape == (8, 8, 3) and np.count_nonzero(tangent) == 0

    scene = _black_scene()
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=1)
    dr.backward(dr.sum(img, axis=None))
    assert np.count_nonzero(np.array(dr.grad(params[key]))) == 0  # reverse mode's 0, the same answer

    monkeypatch.setattr(raycast_module, "FORWARD_ZERO_IMAGE", False)
    with pytest.raises(RuntimeError, match="does not depend on the input"):
        forward()
