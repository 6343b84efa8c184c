"""Review 52: Mitsuba scene features that other people's XML scenes use (sensors, samplers, filters, films,
variants, boundary BSDFs, lights), tried with raycast and ``rcq compare``."""

import os

import mitsuba as mi
import numpy as np
import pytest


def _absorb_with(tmp_path, old, new, name="s.xml"):
    """The bundled absorb.xml (absorption only, a constant sky) with ``old`` replaced by ``new``, written to
    ``tmp_path`` with its grid's path made absolute."""
    from rcq.scenes import path as scene_path

    src = scene_path("absorb.xml")
    text = open(src, encoding="utf-8").read()
    assert old in text
    vol = os.path.join(os.path.dirname(src), "data", "absorb.vol")
    text = text.replace(old, new).replace('value="data/absorb.vol"', f'value="{vol}"')
    out = tmp_path / name
    out.write_text(text, encoding="utf-8")
    return str(out)


STRATIFIED = ('<sampler type="stratified">\n            <boolean name="jitter" value="$jit"/>'
              '\n            <integer name="seed" value="3"/>')


def test_compare_renders_a_stratified_scene_with_an_independent_sampler(tmp_path, monkeypatch):
    """A user's scene with ``<sampler type="stratified">`` (absorb.xml, 48x48): ``rcq compare s.xml --quick``
    said ``FAIL: raycast and volpath disagree`` (exit 1; p(image mean) = 2.5e-9). The error was volpath's:
    Mitsuba 3.9.1's stratified sampler correlates the dimensions of one sample (adjacent ``next_1d`` draws at
    r = -0.02), and volpath's delta tracking draws one per collision: its image mean (16x16, 8 x 64 spp)
    0.6136 +- 0.0006 under stratified, 0.6068 +- 0.0005 under independent, exact 0.6068. Now compare says it
    replaces the sampler and renders everything with an independent one at the scene's sample count
    (``sample_count`` and ``seed`` kept, the stratified ``jitter`` dropped, its ``-D jit`` not refused as
    unused): the same run says ``agree`` (p(image mean) = 0.52)."""
    from rcq.analysis import compare
    from rcq.errors import RcqError
    from rcq.io.scene import load_scene_with

    path = _absorb_with(tmp_path, '<sampler type="independent">', STRATIFIED)
    plain = load_scene_with(path, {"jit": "false"}, size=16)
    assert plain.sensors()[0].sampler().class_name() == "StratifiedSampler"
    scene = load_scene_with(path, {"jit": "false"}, size=16, independent_sampler=True)
    sampler = scene.sensors()[0].sampler()
    assert sampler.class_name() == "IndependentSampler" and sampler.sample_count() == 4
    assert list(scene.sensors()[0].film().crop_size()) == [16, 16]

    seen, lines = [], []

    class Stop(RcqError):
        pass

    def first_batch(scene, integrator, **kw):  # the agreement's first renders: the sampler they are given
        seen.append(scene.sensors()[0].sampler().class_name())
        raise Stop("stop")

    monkeypatch.setattr(compare, "render_batches", first_batch)
    with pytest.raises(Stop):
        compare.run_compare(path, str(tmp_path / "out"), res=12, quick=True, defines={"jit": "false"},
                            progress=lines.append)
    assert seen == ["IndependentSampler"], seen
    assert any("StratifiedSampler" in line and "independent" in line for line in lines), lines


def test_independent_sampler_keeps_a_scene_without_a_sampler_loadable(tmp_path):
    """The rewrite leaves a sensor without ``<sampler>`` (Mitsuba's default, independent) as it is."""
    from rcq.io.scene import load_scene_with

    path = _absorb_with(tmp_path, '<sampler type="independent">\n            <integer name="sample_count" '
                        'value="$spp"/>\n        </sampler>', "")
    scene = load_scene_with(path, {"spp": "2"}, independent_sampler=True)
    assert scene.sensors()[0].sampler().class_name() == "IndependentSampler"


@pytest.mark.skipif("llvm_ad_spectral" not in mi.variants(), reason="no llvm_ad_spectral in this build")
def test_rcq_exact_renders_the_sky_through_the_volume_in_a_spectral_variant():
    """``rcq compare absorb --variant llvm_ad_spectral --quick --res 24`` reported "reference (raycast f=64)
    against exact float64: RMSE 0.666": ``rcq_exact`` (the exact absorption reference, also usable in a
    user's XML) rendered 0 in every pixel of a spectral variant (the sky evaluated without the ray's
    wavelengths), silently; raycast's image mean there was 0.607 (G), volpath's 0.607. Now rcq_exact
    evaluates the sky at the ray's wavelengths: within 1e-3 of raycast at f = 64 (the same pixel samples),
    as in RGB."""
    import rcq
    import rcq.scenes

    try:
        rcq.set_variant("llvm_ad_spectral")
        out = []
        for integ in ({"type": "raycast", "samples_per_voxel": 64, "termination": 0.0}, {"type": "rcq_exact"}):
            scene = mi.load_file(rcq.scenes.path("absorb.xml"), res="12")
            out.append(np.array(mi.render(scene, integrator=mi.load_dict(integ), spp=4, seed=1), dtype=np.float64))
    finally:
        rcq.set_variant("llvm_ad_rgb")
    rc, ex = out
    assert rc.mean() > 0.3, rc.mean()
    assert np.abs(rc - ex).max() < 1e-3, (rc.mean(), ex.mean(), np.abs(rc - ex).max())


@pytest.mark.parametrize("pixel_format", ["rgb", "xyz"])
def test_render_writes_a_float16_films_exr_in_half(tmp_path, capsys, pixel_format):
    """A user's film says ``<string name="component_format" value="float16"/>`` (half the file, as Mitsuba's
    ``film.write()`` and ``mitsuba`` write it). ``rcq render s.xml -o x.exr`` wrote float32 channels
    whatever the film said (16x16 absorb.xml: RGB float32, mean 0.59101; an xyz film's X, Y, Z float32).
    Now the EXR's channels are float16 (mean 0.59101, within half's rounding). (A ``uint32`` film, written
    here as float32 with a warning, is written as Mitsuba writes it since review59: tests/test_review59.py.)"""
    import OpenEXR

    from rcq import cli

    film = f'<string name="component_format" value="float16"/><string name="pixel_format" value="{pixel_format}"/>'
    path = _absorb_with(tmp_path, '<rfilter type="box"/>', '<rfilter type="box"/>' + film)
    out = tmp_path / "x.exr"
    assert cli.main(["render", path, "-o", str(out), "-D", "res=16", "-q"]) == 0
    channels = OpenEXR.File(str(out)).channels()
    assert set(channels) == ({"RGB"} if pixel_format == "rgb" else {"X", "Y", "Z"}), set(channels)
    for ch in channels.values():
        assert ch.pixels.dtype == np.float16, ch.pixels.dtype
        assert 0.4 < float(ch.pixels.astype(np.float64).mean()) < 0.8


def test_a_near_plane_cutting_the_medium_off_the_films_centre_is_warned_of():
    """A camera outside the cube (at 3.68 from its centre) with ``near_clip=3`` and
    ``principal_point_offset_x=0.4`` (32x32): its near plane starts some rays inside the cube, which then see
    none of that part of the medium (raycast 0.79980, volpath 0.79984, image means; without the clip 0.607).
    raycast said nothing: the check took the rays through the film's centre and four corners only, whose
    origins all lay outside. Now a 9 x 9 grid of the film's rays is checked too, and the warning
    ("near_clip=3 starts some of its rays inside it") comes, as it did without the offset."""
    import warnings

    T = mi.ScalarTransform4f
    grid = np.ones((8, 8, 8, 1), np.float32)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "env": {"type": "constant", "radiance": 1.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40, "near_clip": 3.0, "principal_point_offset_x": 0.4,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mi.render(scene, spp=1)
    said = [str(w.message) for w in caught]
    assert any("near_clip=3 starts some of its rays inside it" in m for m in said), said


def _spot_scene(integrator, spot):
    """A 16^3 Gaussian blob (scale 4, albedo 0.8, isotropic) in a cube on [-1, 1]^3, lit by ``spot`` alone,
    seen from (0.9, 1.1, 3.4) on a 16x16 film."""
    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    return mi.load_dict({
        "type": "scene", "integrator": integrator, "light": spot,
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob), "accel": False,
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}}})


def test_single_scattering_of_a_spot_light_is_volpaths():
    """A user's scene lit by a ``spot`` (outside the cube at (2, 2.5, 1.5), aimed 0.3 off the blob's centre,
    cutoff 30 degrees, beam width 10: the falloff crosses the volume), albedo 0.8, physical mode. raycast
    refused it ("single scattering ... knows 'directional' and 'point' emitters and the environment, not
    SpotLight"). Now the spot is a point light times Mitsuba's falloff (``src/emitters/spot.cpp``): image
    mean (16x16, 16 spp, f = 8) within 1 % and 5 standard errors of volpath at max_depth 2 (measured: raycast
    0.008264 against volpath 0.008294 +- 0.000018 at 4 x 1024 spp, the same -0.36 % as the point light at the
    spot's place, 0.009333 against 0.009367, both the pixel noise of raycast's one 16-spp render at seed 1
    (review250: the same pixel samples for both, 0.22 % over seeds; at 8 x 256 spp raycast's spot gives 0.0082921
    +- 0.0000028, 0.34 % above its seed-1 render, and the point light -0.006 % +- 0.05 % of volpath); the
    default cone 0.00901 against 0.00903; a spot inside the
    medium, the pixels away from the light: 0.0018485 against 0.0018506 +- 0.000013); a spot whose cone
    misses the volume lights nothing (0 exactly), and a spot with a projected texture is refused, naming it."""
    from rcq.errors import SceneError

    T = mi.ScalarTransform4f
    spot = {"type": "spot", "to_world": T().look_at(origin=[2.0, 2.5, 1.5], target=[0.3, 0, 0], up=[0, 1, 0]),
            "cutoff_angle": 30.0, "beam_width": 10.0, "intensity": {"type": "rgb", "value": [10, 10, 10]}}
    rc = np.array(mi.render(_spot_scene({"type": "raycast", "samples_per_voxel": 8, "termination": 0.0}, spot),
                            spp=16, seed=1), np.float64)
    vp_scene = _spot_scene({"type": "volpath", "max_depth": 2}, spot)
    vp = [np.array(mi.render(vp_scene, spp=512, seed=10 + k), np.float64).mean() for k in range(4)]
    mean, se = np.mean(vp), np.std(vp, ddof=1) / 2.0
    assert abs(rc.mean() - mean) < 5 * se, (rc.mean(), mean, se)
    assert abs(rc.mean() - mean) < 0.01 * mean, (rc.mean(), mean, se)

    away = dict(spot, to_world=T().look_at(origin=[2.0, 2.5, 1.5], target=[6, 2.5, 1.5], up=[0, 1, 0]))
    dark = np.array(mi.render(_spot_scene({"type": "raycast"}, away), spp=1))
    assert np.all(dark == 0.0), dark.max()

    textured = dict(spot, texture={"type": "bitmap", "data": mi.TensorXf(np.ones((2, 2, 3), np.float32))})
    with pytest.raises(Exception) as info:
        mi.render(_spot_scene({"type": "raycast"}, textured), spp=1)
    err = info.value.__cause__ or info.value
    assert isinstance(err, SceneError) and "texture" in str(err), repr(err)
