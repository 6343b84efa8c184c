"""review202: review194's tiled march (:attr:`rcq.renderer.VolumeRenderer.tile_lanes`, on by default on LLVM) tried
as a user would, each image against tiles off bit for bit: odd and cut films, crops, spp from the sampler and from
``mi.render``, seeds, filters, cameras, a second sensor, passes, sweeps that edit the scene between renders, and
the thresholds. All gave the same bits; the permutation's build (:func:`rcq.renderer._tile_lanes`, a render's first
at each film size and spp) was the one thing to fix: at 2 M rays (``tile_lanes_max``) a stable argsort of int64
keys, 0.50-0.56 s cold and 112 MiB of numpy memory, now the padded film's lanes in tile order, 0.03 s and 18 MiB.
Found, not changed: a scan's scene (``rcq render``, ``--orbit``) has ``opacity_aov=true`` and never tiles; tiling it
measured slower (test_orbit_frames).
"""

from __future__ import annotations

import tracemalloc

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

_TF = "0 0 0 0 0; 0.5 1 0.5 0 0.4; 3 0 0.5 1 0.9"


def _argsort_twin(width, height, spp, tile=4):
    """The order review194 defined, by its keys (an independent twin): lane = (y width + x) spp + s, sorted by
    (tile row, tile column, sample, row in the tile, column in the tile)."""
    lane = np.arange(width * height * spp, dtype=np.int64)
    pixel, s = lane // spp, lane % spp
    x, y = pixel % width, pixel // width
    tiles_x = -(-width // tile)
    key = (((y // tile) * tiles_x + x // tile) * spp + s) * (tile * tile) + (y % tile) * tile + x % tile
    return np.argsort(key, kind="stable")


@pytest.mark.parametrize("size", [(1, 1, 1), (1, 300, 1), (300, 1, 1), (5, 4, 1), (10, 7, 3), (4, 9, 2),
                                  (3, 3, 5), (17, 11, 16), (255, 256, 1), (513, 257, 1)])
def test_tile_lanes_built_without_a_sort_is_the_sorted_order(size):
    """Films of one column or one row, sides not multiples of 4, one pixel, 16 spp: the permutation built from the
    padded film's lanes is the sorted order of review194's keys lane for lane, in uint32 (what ``mi.UInt32``
    takes). Before review202 it was that sort itself, int64 (converted before each upload); now uint32."""
    from rcq.renderer import _tile_lanes

    perm = _tile_lanes(*size)
    assert perm.dtype == np.uint32
    np.testing.assert_array_equal(perm, _argsort_twin(*size))


def test_tile_lanes_memory_at_the_largest_tiled_render():
    """A user renders 2048 x 1024 at 1 spp (2 M rays, ``tile_lanes_max``: the largest render that tiles). The
    first render builds the permutation: before review202 the argsort of int64 keys held 112 MiB of numpy arrays
    at its peak (56 bytes a ray: lane, pixel, sample, x, y, key and the sort's result, 8 bytes each); now 18 MiB
    (9 bytes a ray: the padded film's uint32 lanes, their bool mask and the uint32 result). Bound: 12 bytes a
    ray."""
    from rcq.renderer import _tile_lanes

    n = 2048 * 1024
    tracemalloc.start()
    try:
        perm = _tile_lanes(2048, 1024, 1)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert perm.size == n and perm[0] == 0 and perm[1] == 1 and perm[4] == 2048
    assert peak < 12 * n, peak / 2**20


def _sensor(res, spp=1, filt="box", kind="perspective", crop=None, up=(0, 1, 0)):
    film = {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": filt}}
    if crop:
        film.update(crop_offset_x=crop[0], crop_offset_y=crop[1], crop_width=crop[2], crop_height=crop[3])
    s = {"type": kind, "film": film, "sampler": {"type": "independent", "sample_count": spp},
         "to_world": mi.ScalarTransform4f().look_at(origin=[1.4, 1.1, 3.2], target=[0, 0, 0], up=list(up))}
    if kind != "orthographic":
        s["fov"] = 40
    if kind == "thinlens":
        s.update(aperture_radius=0.05, focus_distance=3.5)
    return s


def _scene(rng, sensor, options=None, more_sensors=()):
    data = rng.uniform(0.0, 3.0, (6, 7, 5)).astype(np.float32)
    data[0, 0, 0] = 0.5  # (a TF control point exactly)
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TF, **(options or {})}
    if integ["tf"] == "none":
        del integ["tf_points"]
    d = grid_scene(data, integrator=integ, sensor=sensor, env=[0.3, 0.4, 0.5])
    d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6]}
    for i, s in enumerate(more_sensors):
        d[f"sensor{i + 1}"] = s
    return mi.load_dict(d)


def _both(scene, monkeypatch, minimum=1, **kw):
    """(tiled image, rays of each tiled march, image with tiles off) of ``mi.render(scene, **kw)``."""
    from rcq.renderer import VolumeRenderer

    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", minimum)
    calls = []
    tiled = VolumeRenderer._march_tiled

    def counted(*args, **k):
        calls.append(dr.width(args[2].o))
        return tiled(*args, **k)

    monkeypatch.setattr(VolumeRenderer, "_march_tiled", staticmethod(counted))
    images = []
    for on in (True, False):
        monkeypatch.setattr(renderer, "tile_lanes", on)
        images.append(np.array(mi.render(scene, **kw)))
    monkeypatch.setattr(VolumeRenderer, "_march_tiled", staticmethod(tiled))
    assert np.abs(images[1]).max() > 0.1
    return images[0], calls, images[1]


# slow tier (session 36): [sensor1-...] (300 x 1: 1 x 300's transpose), [sensor4-...] and [sensor5-...] (mi.render's
# own spp, seed), [sensor7-...] (orthographic); the default run keeps the tiled image equal to the rows' bit for bit
# in [sensor0-options0-kw0-300] (a film one pixel high), [sensor2-options2-kw2-105] and [sensor3-options3-kw3-561]
# (3 spp through a gaussian, a crop window) and [sensor6-options6-kw6-630] (a thinlens with jitter, spp and seed given)
_SLOW202 = pytest.mark.slow


@pytest.mark.parametrize("sensor,options,kw,rays", [
    (_sensor((1, 300)), {}, {}, 300),
    pytest.param(_sensor((300, 1)), {}, {}, 300, marks=_SLOW202),
    (_sensor((7, 5), spp=3, filt="gaussian"), {}, {}, 105),
    (_sensor((37, 23), crop=(5, 3, 17, 11), spp=3, filt="gaussian"), {}, {}, 17 * 11 * 3),
    pytest.param(_sensor((21, 10), spp=4), {}, {"spp": 1}, 210, marks=_SLOW202),
    pytest.param(_sensor((21, 10)), {}, {"spp": 16, "seed": 5}, 21 * 10 * 16, marks=_SLOW202),
    (_sensor((21, 10), kind="thinlens", up=(0.3, 1, 0.2)), {"jitter": True}, {"spp": 3, "seed": 9}, 630),
    pytest.param(_sensor((21, 10), kind="orthographic"), {}, {}, 210, marks=_SLOW202),
])
def test_tiled_images_are_the_rows_images(rng, monkeypatch, one_thread, sensor, options, kw, rays):
    """A user renders a 1 x 300 or a 300 x 1 film, 7 x 5 at 3 spp through a gaussian, a 17 x 11 crop of a 37 x 23
    film, ``mi.render(spp=1)`` of a 4-spp sampler, ``spp=16, seed=5``, a rotated thinlens camera with jitter,
    an orthographic one: one tiled march of the film's crop times its spp, and the image of tiles off bit for bit.
    Passed before review202 too (the review found no mismatch)."""
    scene = _scene(rng, sensor, options)
    tiled, calls, rows = _both(scene, monkeypatch, **kw)
    assert calls == [rays]
    np.testing.assert_array_equal(tiled, rows)


def test_passes_tile_each_pass(rng, monkeypatch, one_thread):
    """A user renders 12 x 10 at 4 spp in passes of 2 (``samples_per_pass``, deprecated by Mitsuba): each pass
    is one tiled march of 240 rays, the image that of tiles off bit for bit on one thread (the ``one_thread``
    fixture, as every comparison here: on two, Mitsuba's splats add in the threads' order, and tiles off against
    tiles off differed already, by 1 ulp in 71 to 97 of 360 values, in 5 of 12 seeds of 8 renders; review202).
    Passed before review202 too."""
    scene = _scene(rng, _sensor((12, 10), spp=4), {"samples_per_pass": 2})
    tiled, calls, rows = _both(scene, monkeypatch)
    assert calls == [240, 240]
    np.testing.assert_array_equal(tiled, rows)


def test_second_sensor_tiles_its_own_film(rng, monkeypatch, one_thread):
    """A user renders the second of two sensors (``mi.render(scene, sensor=1)``: 8 x 8 first, a 32 x 32 film's
    9 x 7 crop at 2 spp second): the tiles are the second film's (126 rays, the permutation keyed (9, 7, 2)), the
    image that of tiles off. Passed before review202 too."""
    scene = _scene(rng, _sensor((8, 8)), more_sensors=[_sensor((32, 32), crop=(3, 3, 9, 7), spp=2)])
    tiled, calls, rows = _both(scene, monkeypatch, sensor=1)
    assert calls == [126] and list(scene.integrator().renderer._lane_tiles)[-1] == (9, 7, 2)
    np.testing.assert_array_equal(tiled, rows)


def test_sweep_edits_between_renders(rng, monkeypatch, one_thread):
    """A user sweeps (as rcq.analysis.sweep does: ``mi.traverse``, edit, ``update``, render) the samples per voxel,
    the grid's data, the TF's alpha, jitter, the camera and the film's size and crop, two scenes side by side,
    tiles on and off: each render's image the same bits, each tiled once, the permutation rebuilt for each film
    size (33 x 9, 20 x 36, then a 9 x 10 crop of it). Passed before review202 too."""
    seed = int(rng.integers(1 << 20))
    on = _scene(np.random.default_rng(seed), _sensor((30, 17), spp=2))
    off = _scene(np.random.default_rng(seed), _sensor((30, 17), spp=2))
    monkeypatch.setattr(on.integrator().renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(off.integrator().renderer, "tile_lanes", False)
    p_on, p_off = mi.traverse(on), mi.traverse(off)
    look = mi.ScalarTransform4f().look_at(origin=[-2, 1.5, 2.5], target=[0, 0, 0], up=[0, 1, 0])
    edits = [("integrator.samples_per_voxel", lambda v: 0.6),
             ("cube.interior_medium.sigma_t.data", lambda v: mi.TensorXf(np.asarray(v) * 0.5)),
             ("integrator.tf_points_alpha", lambda v: type(v)(np.asarray(v) * 0.7)),
             ("integrator.jitter", lambda v: True),
             ("sensor.to_world", lambda v: look),
             ("sensor.film.size", lambda v: mi.ScalarVector2u(33, 9)),
             ("sensor.film.size", lambda v: mi.ScalarVector2u(20, 36)),
             ("sensor.film.crop_size", lambda v: mi.ScalarVector2u(9, 10))]
    for key, edit in edits:
        for p in (p_on, p_off):
            p[key] = edit(p[key])
            if key == "sensor.film.crop_size":
                p["sensor.film.crop_offset"] = mi.ScalarPoint2u(4, 5)
            p.update()
        a, b = np.array(mi.render(on, seed=3)), np.array(mi.render(off, seed=3))
        assert np.abs(b).max() > 0.1
        np.testing.assert_array_equal(a, b, err_msg=key)
    assert list(on.integrator().renderer._lane_tiles)[-1] == (9, 10, 2)


@pytest.mark.parametrize("res,spp,tiled", [((256, 256), 1, True), ((255, 256), 1, False),
                                           ((128, 128), 4, True), ((127, 128), 4, False)])
def test_tile_threshold(rng, monkeypatch, one_thread, res, spp, tiled):
    """A user renders just at and just under ``tile_lanes_min`` (64 Ki rays: 256 x 256 at 1 spp, 128 x 128 at 4;
    255 x 256 and 127 x 128 one column short): the first tiled, the second not, both the image of tiles off.
    Passed before review202 too (2048 x 1024 tiled, 2049 x 1024 not, measured outside the tests: BENCHMARKS.md)."""
    scene = _scene(rng, _sensor(res, spp=spp))
    a, calls, b = _both(scene, monkeypatch, minimum=65536)
    assert calls == ([res[0] * res[1] * spp] if tiled else [])
    np.testing.assert_array_equal(a, b)


def test_orbit_frames(rng, monkeypatch, tmp_path, one_thread):
    """A user renders a turntable (``rcq render scan -o turn.gif --orbit 3``, here :func:`rcq.scan.render_orbit`
    of a 16^3 scan, tiles allowed from 1 ray): no frame tiles (the scan's scene has ``opacity_aov=true``, whose
    kept compositing state the tiles leave in Mitsuba's order) and the 8-bit frames are those of tiles off. Tiling
    it was tried (review202: the opacity gathered back with the colour) and measured slower, the throughput frame
    with the AOV 1.015-1.087 of its time in rows in five paired runs (BENCHMARKS.md, "review202"), so it stays
    so; the same before review202."""
    from rcq.io.readers import Scan
    from rcq.renderer import VolumeRenderer
    from rcq.scan import render as R

    scan = Scan(data=rng.uniform(0.0, 1000.0, (16, 16, 16)).astype(np.float32), spacing=np.array([0.7, 0.7, 1.0]),
                origin=np.zeros(3), direction=np.eye(3), source="ct", format="npy")
    prep = R.prepare(scan, res=16, warn=lambda line: None)
    monkeypatch.setattr(VolumeRenderer, "tile_lanes_min", 1)
    calls = []
    tiled = VolumeRenderer._march_tiled

    def counted(*args, **k):
        calls.append(dr.width(args[2].o))
        return tiled(*args, **k)

    monkeypatch.setattr(VolumeRenderer, "_march_tiled", staticmethod(counted))
    frames = {}
    for on in (True, False):
        monkeypatch.setattr(VolumeRenderer, "tile_lanes", on)
        frames[on] = R.render_orbit(prep, str(tmp_path / f"turn{on}.gif"), 3, keep_frames=True)["images"]
    assert calls == [] and len(frames[False]) == 3 and all(f.std() > 0 for f in frames[False])
    for a, b in zip(frames[True], frames[False], strict=True):
        np.testing.assert_array_equal(a, b)

