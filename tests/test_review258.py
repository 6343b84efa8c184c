"""review258: the throughput frame's film written directly (issue 19, the frame's fixed part).

A user renders the throughput benchmark's scene (``benchmarks/throughput.py``: one sample a pixel, a box-filtered
512 x 512 film). Mitsuba's render puts every sample into the film's image block by ``ImageBlock.put``, a
scatter-add, and Dr.Jit's LLVM backend takes a block of up to 2^20 entries (512 x 512 x 4 channels is exactly that)
in its ``Expand`` mode: a copy of the block a thread, cleared by a memset of 8 MiB every frame, summed after the
splat by a block reduction of 2^20 entries; 0.85 and 0.6 ms of a 71 ms frame at idle, 2 % of it, for pixels that
each receive one sample (BENCHMARKS.md, "review258"). ``rcq.renderer.FILM_DIRECT`` (on) renders such a frame by
:func:`rcq.renderer.render_film_direct`, Mitsuba's render statement for statement but for the block, written by
plain scatters (each pixel's lane its own entries, ``0 + v`` as the sum of the cleared block and the one sample
gives it): no memset, no reduction, the splat kernel 0.79 against 0.85 to 1.2 ms. The image must be Mitsuba's bit
for bit (the sampler's draws, the camera's rays, the channels, the crop window's offsets), checked here against the
switch off (Mitsuba's render itself) on the benchmark's scene at a small size and on scenes written as users write
them; where it does not apply (another filter, several samples a pixel) Mitsuba renders as before.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as R

BENCH_TF = "0 0 0 0 0; 0.15 0.2 0.3 0.8 0.02; 0.5 0.9 0.6 0.3 0.1; 0.9 1 1 0.9 0.5; 1 1 1 1 0.7"


def _sphere_density(n: int):
    """benchmarks/common.py's sphere_density, written again (the benchmark's volume at a small size)."""
    c = (np.arange(n, dtype=np.float32) + 0.5) / n - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    ripple = 0.08 * np.sin(40 * x) * np.sin(40 * y) * np.sin(40 * z)
    return np.clip(1.0 - (r / 0.42) ** 2 + ripple, 0.0, 1.0).astype(np.float32)


def _bench_scene(n=40, res=64, film=None, integrator=None, spp=1):
    """throughput.py's scene (benchmarks/common.py's volume_scene) at n^3 and res^2: a perspective camera, a sun,
    a constant environment, the grid in [-1, 1]^3."""
    T = mi.ScalarTransform4f()
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
                       **(integrator or {})},
        "sensor": {
            "type": "perspective", "fov": 32,
            "to_world": T.look_at(origin=[2.2, 1.6, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
            "film": film or {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "cube": {
            "type": "cube", "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous", "albedo": 0.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_sphere_density(n)[..., None]),
                            "to_world": T.translate([-1, -1, -1]).scale(2)},
            },
        },
        "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.1, 0.12]}},
    })


def _user_scene(rng, film, spp=1, integrator=None):
    """A scene as users write them: a sphere-shaped medium (a ``sphere`` shape holding the grid, its box rotated
    by 30 degrees about a tilted axis), random blobs, a perspective camera, an environment, ``film`` and ``spp``."""
    T = mi.ScalarTransform4f()
    data = rng.uniform(0.0, 1.0, (21, 17, 19)).astype(np.float32)
    data[::3] = 0.0  # (empty slabs: blocks the walk skips, exact zeros)
    data[5, 5, 5], data[10, 8, 9] = 1.0, 1.0
    rot = T.rotate([0.3, 1.0, 0.2], 30.0)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "samples_per_voxel": 1.5, "tf": "linear", "tf_points": BENCH_TF,
                       **(integrator or {})},
        "sensor": {
            "type": "perspective", "fov": 40,
            "to_world": T.look_at(origin=[0.4, 0.9, 3.6], target=[0, 0, 0], up=[0, 1, 0]),
            "film": film,
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "ball": {
            "type": "sphere", "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous", "albedo": 0.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                            "to_world": rot @ T.translate([-1, -1, -1]).scale(2)},
            },
        },
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.25, 0.3]}},
    })


def _render(scene, direct: bool, monkeypatch, seed=0, spp=0):
    """The image (as float32 bits) with FILM_DIRECT ``direct``, and how often render_film_direct ran."""
    calls = []
    real = R.render_film_direct

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(R, "FILM_DIRECT", direct)
    monkeypatch.setattr(R, "render_film_direct", counted)
    img = np.array(mi.render(scene, seed=seed, spp=spp), dtype=np.float32)
    return img.view(np.uint32), len(calls)


#: The float32 unit roundoff, 2^-24.
U = 2.0 ** -24


def summed_in_another_order(terms: int) -> float:
    """review315: the relative difference two renders of one scene may show at a pixel that sums ``terms`` samples
    (``ImageBlock.put``'s scatter-add: on LLVM, Dr.Jit's Expand mode, a copy of the block per thread summed after,
    the order in which the threads took the kernel's blocks, which varies run to run: session 31's CI, 40 of
    1440 elements 1 or 2 ulps apart, a gaussian filter). Each of a pixel's channels and its weight is a sum of
    ``terms`` nonnegative float32 terms (radiance of a sky and a TF's colours, times transmittance; the gaussian's
    and the tent's weights are clamped at 0), the terms bit for bit the same in both renders (the same samples);
    a sum of n such terms in any order is within (n-1)u of the exact one (u = 2^-24, to first order), so two
    orders are within 2(n-1)u of each other; the film's develop divides a channel by the weight, each of the two
    2(n-1)u apart, the division rounding by u in each: 4(n-1)u + 2u. One term (a box filter, one sample a pixel):
    0, the bits (``0 + v`` is v, whatever the order of the zeros of the other threads' copies)."""
    return (4 * (terms - 1) + 2) * U if terms > 1 else 0.0


def _same_both_ways(scene, monkeypatch, direct_expected: bool, seed=0, spp=0, terms=1):
    """Mitsuba's render (FILM_DIRECT off) and the render with it on: the direct path ran as expected, and the two
    images are the same, bit for bit where each pixel sums one sample (``terms``), else within
    :func:`summed_in_another_order` of each pixel's magnitude."""
    before, n0 = _render(scene, False, monkeypatch, seed, spp)
    after, n1 = _render(scene, True, monkeypatch, seed, spp)
    assert n0 == 0 and n1 == int(direct_expected)
    assert before.shape == after.shape
    if terms == 1:
        np.testing.assert_array_equal(after, before)  # (the bits: +0 and -0 differ here)
    else:
        a, b = after.view(np.float32), before.view(np.float32)
        assert np.all(a >= 0) and np.all(b >= 0)  # (the premise of the bound: nonnegative terms)
        np.testing.assert_allclose(a, b, rtol=summed_in_another_order(terms), atol=0)
    return before


def test_benchmark_scene_bit_for_bit(monkeypatch):
    """The throughput scene at 40^3 and 64^2 (and 256^2: 65536 rays, where the march tiles its lanes as at 512^2),
    seeds 7 and 0: the direct film's image is Mitsuba's bit for bit, and the direct path ran. Not a black image: its
    pixels differ (the ball on the environment). (Session 36: one seed a size, 2 renders of 4: 256^2 at seed 7 was
    the dearest; each seed and each size still once.)"""
    for res, seeds in ((64, (7,)), (256, (0,))):
        scene = _bench_scene(res=res)
        for seed in seeds:
            img = _same_both_ways(scene, monkeypatch, True, seed=seed)
            assert len(np.unique(img)) > 100


def test_user_scene_box_and_crop_window(rng, monkeypatch):
    """A sphere-shaped medium in a rotated grid, a box filter, on a 40 x 30 film and on a crop window of it
    (offset 7, 5; 21 x 13): the block's offset and the camera's sample positions are the crop's, as in Mitsuba's
    render; both bit for bit, also through an ``rgba`` film (its A channel: the sample's valid mask, 5 channels a
    pixel, written channel by channel) and the opacity AOV (an ``aov`` channel more)."""
    box = {"type": "box"}
    films = [
        {"type": "hdrfilm", "width": 40, "height": 30, "rfilter": box},
        {"type": "hdrfilm", "width": 40, "height": 30, "rfilter": box, "crop_offset_x": 7, "crop_offset_y": 5,
         "crop_width": 21, "crop_height": 13},
        {"type": "hdrfilm", "width": 40, "height": 30, "rfilter": box, "pixel_format": "rgba"},
    ]
    for film in films:
        img = _same_both_ways(_user_scene(rng, film), monkeypatch, True)
        assert len(np.unique(img)) > 20
        if "crop_width" in film:
            assert img.shape[:2] == (13, 21)
    img = _same_both_ways(_user_scene(rng, films[1], integrator={"opacity_aov": True}), monkeypatch, True)
    assert img.shape == (13, 21, 4)


def test_other_filters_and_several_samples_stay_mitsubas(rng, monkeypatch):
    """A gaussian filter (Mitsuba's default: a sample reaches its neighbours), a tent, and spp 4 or 3 (several samples
    a pixel, summed in the block) are rendered by Mitsuba's render as before (the direct path does not run), the
    same image; ``mi.render(spp=1)`` on a scene whose sampler takes 4 does run it.

    review315: a pixel of these sums several samples, in an order the threads race for, so the two images are
    compared within :func:`summed_in_another_order` of the terms a pixel sums, not bit for bit (session 31's CI:
    1 or 2 ulps at 40 of 1440 elements; ``RCQ_TEST_THREADS=16``: failed the bit comparison in 2 of 3 runs here).
    A sample at x reaches the pixels whose centre lies within the filter's radius r of it, a pixel the samples of
    the pixels that cross (c - r, c + r): a gaussian (r = 2) 5 x 5 of them, a tent (r = 1) 3 x 3, a box spp. A
    bound of 98 u (5.8e-6, the gaussian's 25) is far below what a wrong image shows: the same scene box-filtered
    gives a median pixel 0.02 off the gaussian's (0.01 off the tent's), up to 1.2, three of four pixels over the
    bound; the spp-4 scene rendered at spp 1, 0.02 (review315, seeds 1 to 3)."""
    for rfilter, reach in (("gaussian", 5 * 5), ("tent", 3 * 3)):
        film = {"type": "hdrfilm", "width": 24, "height": 20, "rfilter": {"type": rfilter}}
        _same_both_ways(_user_scene(rng, film), monkeypatch, False, terms=reach)
    film = {"type": "hdrfilm", "width": 24, "height": 20, "rfilter": {"type": "box"}}
    for spp in (4, 3):
        _same_both_ways(_user_scene(rng, film, spp=spp, integrator={"jitter": True}), monkeypatch, False, terms=spp)
    _same_both_ways(_user_scene(rng, film, spp=4, integrator={"jitter": True}), monkeypatch, True, spp=1)


def test_planted_fault_a_dropped_lane_is_seen(rng, monkeypatch):
    """The check above catches a lane the film misses: with the last pixel's scatter masked off (its entries keep
    what the block's memory held), the image differs from Mitsuba's, at that pixel only.

    What uninitialised memory holds depends on the allocator: session 32 found that at ``RCQ_TEST_THREADS=1`` the
    block reused memory that held this very image's pixels, so the dropped lane went unseen. The block's memory is
    therefore made known here: ``dr.empty`` of a Float gives NaN while the fault is planted (a value no render
    writes; NaN != NaN, so the missed pixel differs whatever its true value)."""
    film = {"type": "hdrfilm", "width": 24, "height": 20, "rfilter": {"type": "box"}}
    scene = _user_scene(rng, film)
    before, _ = _render(scene, False, monkeypatch)
    real_scatter, real_empty = dr.scatter, dr.empty

    def dropping(target, value, index, active=True, **k):
        return real_scatter(target, value, index, active & (index < dr.width(index) - 1), **k)

    def poisoned(dtype, shape=1):
        return dr.full(dtype, float("nan"), shape) if dtype is mi.Float else real_empty(dtype, shape)

    monkeypatch.setattr(R.dr, "scatter", dropping)
    monkeypatch.setattr(R.dr, "empty", poisoned)
    after, n = _render(scene, True, monkeypatch)
    monkeypatch.setattr(R.dr, "scatter", real_scatter)
    monkeypatch.setattr(R.dr, "empty", real_empty)
    assert n == 1
    differs = np.any(after != before, axis=-1)
    assert differs[-1, -1] and differs.sum() == 1
    with pytest.raises(AssertionError):
        np.testing.assert_array_equal(after, before)


def test_switch_off_is_mitsubas_render(monkeypatch):
    """FILM_DIRECT False: the film_direct_applies test says no and the plugin calls Mitsuba's render (the code
    before); True: yes for the benchmark's film, no for a gaussian one."""
    scene = _bench_scene(res=16)
    sensor = scene.sensors()[0]
    monkeypatch.setattr(R, "FILM_DIRECT", False)
    assert not R.film_direct_applies(sensor, 1)
    monkeypatch.setattr(R, "FILM_DIRECT", True)
    assert R.film_direct_applies(sensor, 1) and R.film_direct_applies(sensor, 0)
    assert not R.film_direct_applies(sensor, 2)
    gauss = _bench_scene(res=16, film={"type": "hdrfilm", "width": 16, "height": 16})
    assert not R.film_direct_applies(gauss.sensors()[0], 1)


@pytest.mark.parametrize("sensor", ["thinlens", "orthographic", "radiancemeter", "batch"])
def test_other_sensors_bit_for_bit(rng, monkeypatch, sensor):
    """The camera is the sensor's own (``sample_ray_differential``, drawn in Mitsuba's order): a thin lens (an aperture
    sample drawn), an orthographic camera, a radiancemeter (one ray, a 1 x 1 film) and a batch of two perspective
    cameras side by side on one film render Mitsuba's image bit for bit through the direct film."""
    T = mi.ScalarTransform4f()
    box = {"type": "box"}
    look = T.look_at(origin=[0.4, 0.9, 3.6], target=[0, 0, 0], up=[0, 1, 0])
    sensors = {
        "thinlens": {"type": "thinlens", "fov": 40, "aperture_radius": 0.05, "focus_distance": 3.5, "to_world": look,
                     "film": {"type": "hdrfilm", "width": 20, "height": 16, "rfilter": box}},
        "orthographic": {"type": "orthographic", "to_world": look @ T.scale([0.8, 0.8, 1]),
                         "film": {"type": "hdrfilm", "width": 20, "height": 16, "rfilter": box}},
        "radiancemeter": {"type": "radiancemeter", "origin": [0.4, 0.9, 3.6], "direction": [-0.1, -0.25, -1.0],
                          "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": box}},
        "batch": {"type": "batch", "film": {"type": "hdrfilm", "width": 32, "height": 12, "rfilter": box},
                  "a": {"type": "perspective", "fov": 40, "to_world": look},
                  "b": {"type": "perspective", "fov": 40,
                        "to_world": T.look_at(origin=[-3.0, 0.5, 1.5], target=[0, 0, 0], up=[0, 1, 0])}},
    }
    scene = _user_scene(rng, {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": box})
    other = mi.load_dict({**sensors[sensor], "sampler": {"type": "independent", "sample_count": 1}})
    monkeypatch.setattr(R, "FILM_DIRECT", False)
    before = np.array(mi.render(scene, sensor=other), dtype=np.float32).view(np.uint32)
    monkeypatch.setattr(R, "FILM_DIRECT", True)
    assert R.film_direct_applies(other, 0)
    after = np.array(mi.render(scene, sensor=other), dtype=np.float32).view(np.uint32)
    np.testing.assert_array_equal(after, before)
    assert np.any(after != np.float32(0).view(np.uint32))


# slow tier (session 36): [multijitter] and [orthogonal]; the default run keeps a sampler's own draws on the direct
# film bit for bit in [stratified], and one that takes more samples than asked (Mitsuba's render) in [ldsampler]
@pytest.mark.parametrize("sampler", ["stratified", pytest.param("multijitter", marks=pytest.mark.slow), "ldsampler",
                                     pytest.param("orthogonal", marks=pytest.mark.slow)])
def test_other_samplers_and_luminance_bit_for_bit(rng, monkeypatch, sampler):
    """The sampler's own draws (seeded and drawn as Mitsuba's render does): stratified and multi-jittered samplers at
    one sample a pixel, on a luminance film (``pixel_format`` ``luminance``: the develop's own conversion of the
    block), with jitter on (a draw more a ray); the low-discrepancy and orthogonal-array samplers take more samples
    than the 1 asked (their own rounding) and stay Mitsuba's render, the same image."""
    film = {"type": "hdrfilm", "width": 18, "height": 14, "rfilter": {"type": "box"}, "pixel_format": "luminance"}
    scene = _user_scene(rng, film, integrator={"jitter": True})
    d = {"type": "perspective", "fov": 40, "film": film,
         "to_world": mi.ScalarTransform4f().look_at(origin=[0.4, 0.9, 3.6], target=[0, 0, 0], up=[0, 1, 0]),
         "sampler": {"type": sampler, "sample_count": 1}}
    cam = mi.load_dict(d)
    monkeypatch.setattr(R, "FILM_DIRECT", False)
    before = np.array(mi.render(scene, sensor=cam, seed=3), dtype=np.float32).view(np.uint32)
    monkeypatch.setattr(R, "FILM_DIRECT", True)
    # (ldsampler and orthogonal round the count up: 1 asked, more taken, so several samples a pixel: Mitsuba's render)
    count = cam.sampler().sample_count()
    assert R.film_direct_applies(cam, 0) == (count == 1)
    assert count == 1 or sampler in ("ldsampler", "orthogonal")
    after = np.array(mi.render(scene, sensor=cam, seed=3), dtype=np.float32).view(np.uint32)
    assert after.shape == before.shape == (14, 18, 1)
    np.testing.assert_array_equal(after, before)
