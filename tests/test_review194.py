"""review194: a render's camera rays marched in 4 x 4 pixel tiles (issue 19, throughput).

Mitsuba's wavefront puts 16 pixels of one row in a 16-lane packet, and a packet's loop runs until its longest ray
is done: in the throughput view (256^3, 512^2) 10.8 % of the lane-iterations were idle (utilisation 0.892). With
:attr:`rcq.renderer.VolumeRenderer.tile_lanes` (on; LLVM, renders of at least ``tile_lanes_min`` rays that keep no
state, the box test without per-ray inputs of the plan's own) the rays are evaluated, gathered into 4 x 4 tiles
(:func:`rcq.renderer._tile_lanes`; utilisation 0.950), marched, and the results gathered back: the march kernel
0.94 of its time (BENCHMARKS.md, "review194"), and every pixel the same bits, since no ray's march reads another
lane.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from tests.conftest import grid_scene

_TF = "0 0 0 0 0; 0.5 1 0.5 0 0.4; 3 0 0.5 1 0.9"


def test_tile_lanes_packets_are_4x4_tiles_at_one_sample():
    """The permutation's packets, worked out by hand for a 16 x 8 film at 2 samples a pixel (Mitsuba's lane of
    pixel (x, y), sample s: (y 16 + x) 2 + s): packet k is tile k // 2 (4 tiles a row: x from 4 (t % 4), y from
    4 (t // 4)) at sample k % 2, its 16 pixels in rows inside the tile. Before review194 there was no such order
    (lane q marched Mitsuba's lane q: packet k the pixels 8k .. 8k + 7 of one row, both samples)."""
    from rcq.renderer import _tile_lanes

    perm = _tile_lanes(16, 8, 2)
    assert sorted(perm.tolist()) == list(range(16 * 8 * 2))
    for k in range(16):
        t, s = k // 2, k % 2
        want = [((4 * (t // 4) + j) * 16 + 4 * (t % 4) + i) * 2 + s for j in range(4) for i in range(4)]
        assert perm[16 * k:16 * k + 16].tolist() == want


@pytest.mark.parametrize("size", [(10, 7, 3), (1, 1, 1), (5, 4, 1), (4, 9, 2)])
def test_tile_lanes_is_a_permutation_where_tiles_are_cut(size):
    """Films whose sides are not multiples of 4 (10 x 7 at 3 samples, one pixel, 5 x 4, 4 x 9): every lane of the
    wavefront is taken once, and the first packet holds the first tile's pixels (x < 4, y < 4, as far as the film
    goes) at sample 0 before any other tile's."""
    from rcq.renderer import _tile_lanes

    w, h, spp = size
    perm = _tile_lanes(w, h, spp)
    assert sorted(perm.tolist()) == list(range(w * h * spp))
    first = [(y * w + x) * spp for y in range(min(h, 4)) for x in range(min(w, 4))]
    assert perm[:len(first)].tolist() == first


def _scene(rng, options, res=(20, 13), spp=1, filt="box", albedo=0.0):
    data = rng.uniform(0.0, 3.0, (11, 14, 12)).astype(np.float32)
    data[rng.uniform(size=data.shape) < 0.15] = 0.0
    data[rng.uniform(size=data.shape) < 0.1] = 0.5  # (a TF control point exactly)
    data[:, :, :4] = 0.0  # an empty slab: gaps to skip
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TF, **options}
    if integ["tf"] == "none":
        del integ["tf_points"]
    sensor = {"type": "perspective", "fov": 40,
              "to_world": mi.ScalarTransform4f().look_at(origin=[1.4, 1.1, 3.2], target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": filt}},
              "sampler": {"type": "independent", "sample_count": spp}}
    d = grid_scene(data, integrator=integ, sensor=sensor, albedo=albedo, env=[0.3, 0.4, 0.5])
    d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6]}
    return mi.load_dict(d)


def _render(scene, monkeypatch, tiles: bool):
    """(image, per-ray sample counts, how many marches were tiled) of one render, tiles on (from 1 ray) or off."""
    from rcq.renderer import VolumeRenderer

    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes", tiles)
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    calls = []
    tiled = VolumeRenderer._march_tiled

    def counted(*args, **kw):
        calls.append(1)
        return tiled(*args, **kw)

    monkeypatch.setattr(VolumeRenderer, "_march_tiled", staticmethod(counted))
    renderer.count_samples = True
    img = render(scene)
    steps = np.array(renderer.last_steps)
    renderer.count_samples = False
    monkeypatch.setattr(VolumeRenderer, "_march_tiled", staticmethod(tiled))
    return img, steps, len(calls)


# slow tier (session 35): [options3-kw3] (fixed point), [options4-kw4] (skipping off), [options5-kw5]
# (error_target), [options7-kw7] (opacity_unit_distance, termination); the default run keeps the tiled march's
# bits and sample counts in the eight others here (tiles cut at the film's edge, 3 samples through a gaussian,
# jitter, back to front, uint8, physical, Phong, pre, pre-integrated: the tiles are the rays' order, not an option's)
@pytest.mark.parametrize("options,kw", [
    ({}, {}),
    ({}, {"spp": 3, "filt": "gaussian"}),
    ({"compositing": "back_to_front", "jitter": True}, {}),
    pytest.param({"accumulation_bits": 12}, {}, marks=pytest.mark.slow),
    pytest.param({"empty_space_skipping": False}, {"res": (16, 16)}, marks=pytest.mark.slow),
    pytest.param({"error_target": 1.0 / 255.0, "samples_per_voxel": 0.5}, {}, marks=pytest.mark.slow),
    ({"data_format": "uint8", "jitter": True}, {"spp": 2}),
    pytest.param({"opacity_unit_distance": 0.3, "termination": 0.05}, {}, marks=pytest.mark.slow),
    ({"tf": "none"}, {}),
    ({"shading": "phong"}, {}),
    ({"order": "pre"}, {}),
    ({"order": "preintegrated"}, {}),
])
def test_tiled_march_changes_no_pixel_and_no_sample(rng, monkeypatch, one_thread, options, kw):
    """A user renders (perspective view, 20 x 13 pixels: tiles cut at the film's edge; 3 samples a pixel through a
    gaussian filter; jitter, which draws from the sampler before the march; fixed point; pre-classified,
    pre-integrated, Phong, physical absorption); the rays marched in tiles give the image and every ray's sample
    count of Mitsuba's order bit for bit. Before review194 the march took Mitsuba's order only (no tiled march ran:
    0 calls); now one tiled march runs per render. On one thread (``one_thread``): on two, the gaussian filter's
    splats of 3 samples a pixel differ by an ulp between two renders of either order (review202: 71 to 134 values
    in some seeds), which a bit-for-bit comparison must not see."""
    scene = _scene(rng, options, **kw)
    tiled, tiled_steps, n = _render(scene, monkeypatch, True)
    rows, rows_steps, n_rows = _render(scene, monkeypatch, False)
    assert (n, n_rows) == (1, 0)
    assert np.abs(rows).max() > 0 and rows_steps.sum() > 0
    np.testing.assert_array_equal(tiled, rows)
    np.testing.assert_array_equal(tiled_steps, rows_steps)


@pytest.mark.parametrize("case", ["scattering", "opacity_aov", "few_rays", "many_rays"])
def test_rays_stay_in_mitsubas_order_where_tiles_do_not_apply(rng, monkeypatch, case):
    """Single scattering (its plan has a source: shadow marches from each sample, the environment's draws per
    ray), an opacity AOV (the march keeps its compositing state), a render below ``tile_lanes_min`` rays (260 of
    65536) and one above ``tile_lanes_max`` (here set to 259, for the memory the evaluated rays would take) march
    in Mitsuba's order: no tiled march runs, the image is the one with tiles off."""
    options = {"tf": "none"} if case == "scattering" else ({"opacity_aov": True} if case == "opacity_aov" else {})
    scene = _scene(rng, options, albedo=0.7 if case == "scattering" else 0.0)
    renderer = scene.integrator().renderer
    if case in ("few_rays", "many_rays"):
        from rcq.renderer import VolumeRenderer

        if case == "many_rays":
            monkeypatch.setattr(renderer, "tile_lanes_min", 1)
            monkeypatch.setattr(renderer, "tile_lanes_max", 20 * 13 - 1)
        calls = []
        tiled = VolumeRenderer._march_tiled
        monkeypatch.setattr(VolumeRenderer, "_march_tiled",
                            staticmethod(lambda *a, **k: calls.append(1) or tiled(*a, **k)))
        assert renderer.tile_lanes and not renderer.tile_lanes_min <= 20 * 13 <= renderer.tile_lanes_max
        img = render(scene)
        assert calls == []
        monkeypatch.setattr(renderer, "tile_lanes", False)
        np.testing.assert_array_equal(render(scene), img)
        return
    img, _, n = _render(scene, monkeypatch, True)
    rows, _, _ = _render(scene, monkeypatch, False)
    assert n == 0
    np.testing.assert_array_equal(img, rows)


def test_gradient_render_marches_in_mitsubas_order(rng, monkeypatch):
    """A user differentiates the image by the grid (mi.render(scene, params), dr.backward) with
    ``rcq.renderer.TILE_GRADIENT`` off (review203's switch; on, the gradient's render and replay tile too:
    tests/test_review203.py): the forward render keeps its final state for the backward pass, so its rays are not
    tiled (no tiled march runs), and the image and gradient are the ones with tiles off: the image bit for bit, the
    gradient to the spread of its scatter-adds (two threads add in an order of their own: two runs with the same
    code differ by up to 6e-8 of 0.08 here)."""
    scene = _scene(rng, {})
    renderer = scene.integrator().renderer
    import rcq.renderer
    from rcq.renderer import VolumeRenderer

    monkeypatch.setattr(rcq.renderer, "TILE_GRADIENT", False)

    calls = []
    tiled = VolumeRenderer._march_tiled
    monkeypatch.setattr(VolumeRenderer, "_march_tiled",
                        staticmethod(lambda *a, **k: calls.append(1) or tiled(*a, **k)))
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    grads, images = [], []
    for on in (True, False):
        monkeypatch.setattr(renderer, "tile_lanes", on)
        params = mi.traverse(scene)
        key = "cube.interior_medium.sigma_t.data"
        dr.enable_grad(params[key])
        img = mi.render(scene, params)
        images.append(np.array(img))
        dr.backward(dr.sum(img * img))
        grads.append(np.array(dr.grad(params[key])))
        dr.disable_grad(params[key])
    assert calls == []
    top = np.abs(grads[1]).max()
    assert top > 0
    np.testing.assert_array_equal(images[0], images[1])
    np.testing.assert_allclose(grads[0], grads[1], rtol=0, atol=1e-5 * top)


# slow tier (session 36): [integrator.tf_points_alpha]; the default run keeps the tiled tangent image bit for bit
# in [cube.interior_medium.sigma_t.data] (the gathers carry a tangent both ways the same for any parameter)
@pytest.mark.parametrize("key", ["cube.interior_medium.sigma_t.data",
                                 pytest.param("integrator.tf_points_alpha", marks=pytest.mark.slow)])
def test_forward_mode_tangent_is_the_same_with_tiles(rng, monkeypatch, key):
    """A user takes a forward-mode derivative of the image (``dr.set_grad`` on the grid's data or the TF's
    opacities, ``mi.render(scene, params)``, ``dr.forward_to(img)``): the derivative's march keeps no state, so it
    is tiled (from 1 ray here), the gathers carrying the tangents both ways, and the tangent image is the one with
    tiles off bit for bit, and not zero. Before review194 there were no tiles (no tiled march ran)."""
    from rcq.renderer import VolumeRenderer

    scene = _scene(rng, {})
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    calls = []
    tiled = VolumeRenderer._march_tiled
    monkeypatch.setattr(VolumeRenderer, "_march_tiled",
                        staticmethod(lambda *a, **k: calls.append(1) or tiled(*a, **k)))
    out, runs = [], []
    for on in (True, False):
        monkeypatch.setattr(renderer, "tile_lanes", on)
        calls.clear()
        params = mi.traverse(scene)
        dr.enable_grad(params[key])
        params.update()
        tangent = np.random.default_rng(194).normal(size=np.array(params[key]).shape).astype(np.float32)
        dr.set_grad(params[key], type(params[key])(tangent))
        img = mi.render(scene, params=params, seed=4)
        dr.forward_to(img)
        out.append(np.array(dr.grad(img)))
        runs.append(len(calls))
        dr.disable_grad(params[key])
    assert runs[0] >= 1 and runs[1] == 0
    assert np.abs(out[1]).max() > 1e-3
    np.testing.assert_array_equal(out[0], out[1])
