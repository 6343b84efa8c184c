r"""review261: four wrong results found in session 27 and not mended (its closing note, "Found and not mended").

1. A sky and a lamp: raycast's shadow rays crossed the lamp's rectangle (and every other opaque shape).
2. ``accumulation_bits``' colour bound left area lights out.
3. An environment of radiance 0 was sampled as a lit one.
4. An ``rgba`` film's PNG dropped its alpha.
"""

from __future__ import annotations

import numpy as np
import pytest

from rcq import cli

# -- 1. a sky and a lamp: shadow rays stop at opaque surfaces --------------------------------------------------------
_SKY = {"sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}}


def _means(lamps: dict, n: int, volpath: bool = True, **raycast):
    """Image means of raycast (``n`` renders of 16 spp, f = 8, no early termination) and volpath at max_depth 2
    (single scattering; ``n`` renders of 512 spp) of test_review249's blob scene with ``lamps``: (raycast's mean,
    volpath's, the standard error of their difference); ``volpath`` False: raycast's mean alone (session 34)."""
    import mitsuba as mi

    from tests.test_review249 import _lamp_scene

    rc_scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 8, "termination": 0.0, **raycast}, lamps)
    rc = [np.array(mi.render(rc_scene, spp=16, seed=20 + k), np.float64).mean() for k in range(n)]
    if not volpath:
        return np.mean(rc)
    vp_scene = _lamp_scene({"type": "volpath", "max_depth": 2}, lamps)
    vp = [np.array(mi.render(vp_scene, spp=512, seed=10 + k), np.float64).mean() for k in range(n)]
    return np.mean(rc), np.mean(vp), float(np.hypot(np.std(rc, ddof=1), np.std(vp, ddof=1)) / np.sqrt(n))


def test_a_sky_and_a_lamp_shadow_rays_stop_at_the_lamps_rectangle(monkeypatch):
    """A user's scattering blob (test_review249's, albedo 0.8) under a ``constant`` sky of radiance 0.5 and
    test_review249's lamp, a 1.4 x 1.4 ``rectangle`` with an ``area`` emitter (Mitsuba's default diffuse BSDF) above
    it, raycast against volpath at max_depth 2. volpath's shadow rays toward the sky stop at the rectangle
    (``sample_emitter`` weighs them by ``eval_null_transmission``, 0 for a diffuse BSDF); raycast's crossed it.
    Before (``SHADOW_OCCLUSION`` False, run here too): raycast 0.443950 against volpath 0.442918 (+0.233 %, 9.1
    standard errors, 8 x 16 against 8 x 512 spp; session 37: 4 x 16 spp, 0.443924, 8.8 standard errors). Now:
    0.442914 (-0.001 %, z -0.04): within 4 standard errors and 0.1 %; the code before is more than 5 standard errors
    off (the test's power)."""
    from rcq.march import scatter
    from tests.test_review249 import _rect

    lamps = dict(_rect(90), **_SKY)
    rc, vp, se = _means(lamps, 8)
    assert abs(rc - vp) < 4 * se and abs(rc / vp - 1) < 1e-3, (rc, vp, se)
    monkeypatch.setattr(scatter, "SHADOW_OCCLUSION", False)
    # (the same volpath mean and se: volpath's renders not redone. Session 37: the code before's mean of 4 raycast
    # renders, was 8 (they were a third of the test's 12.3 s cold): a render's sd 1.3e-4 makes the mean's 6.5e-5, so
    # before - vp has sd 1.23e-4 (volpath's se 1.05e-4 beside it) against 1.14e-4 at 8: the offset of 1.03e-3 is
    # still 3.7 of those above the 5 se (5.7e-4) asserted, where it was 4.0)
    before = _means(lamps, 4, volpath=False)
    print("raycast", rc, "volpath", vp, "se", se, "before", before)
    assert (before - vp) > 5 * se, (before, vp, se)


def test_a_scene_of_media_alone_takes_no_ray_test(monkeypatch):
    """The cost: a scene whose only surface is the medium's box (null BSDF), under a sky and a point light, has no
    occluders (``scattering(scene).occluders`` None), no visibility walk is built (``shadow_visibility`` not
    called) and its image is the same bits with ``SHADOW_OCCLUSION`` on and off. A null-BSDF shape carrying an area
    light (invisible to volpath's shadow rays too, ``eval_null_transmission`` 1) is no occluder either; the lamp's
    diffuse rectangle is one, named."""
    import mitsuba as mi

    from rcq.march import scatter
    from tests.test_review249 import _lamp_scene, _rect

    called = []
    real = scatter.shadow_visibility
    monkeypatch.setattr(scatter, "shadow_visibility", lambda *a: called.append(1) or real(*a))
    point = {"pt": {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}}
    scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 4}, dict(point, **_SKY))
    images = []
    for on in (True, False):
        monkeypatch.setattr(scatter, "SHADOW_OCCLUSION", on)
        images.append(np.array(mi.render(scene, spp=4, seed=1)))
        assert scene.integrator().renderer.scattering(scene).occluders is None
    assert not called and np.array_equal(images[0], images[1])
    monkeypatch.setattr(scatter, "SHADOW_OCCLUSION", True)
    ghost = _rect(90)
    ghost["lamp"]["bsdf"] = {"type": "null"}
    assert scatter.occluders(_lamp_scene({"type": "raycast"}, ghost)) is None
    occ = scatter.occluders(_lamp_scene({"type": "raycast"}, _rect(90)))
    assert occ is not None and occ.names == ("'lamp' (Rectangle)",)
    mi.render(_lamp_scene({"type": "raycast", "samples_per_voxel": 4}, dict(_rect(90), **_SKY)), spp=1)
    assert called  # (the lamp's scene walks its shadow rays through the scene)


@pytest.mark.parametrize("way", ["occluder scene", "walk, preliminary", "walk, ray_intersect"])
def test_shadow_visibility_is_volpaths_walk_on_hard_inputs(monkeypatch, way):
    """:func:`rcq.march.scatter.shadow_visibility` on rays whose answers are known: the lamp's rectangle (y = 3,
    |x|, |z| <= 0.7, diffuse) and a null-BSDF cube on [-1, 1]^3 in front of it. From the origin straight up: 0 (it
    meets the cube's face, which passes, then the lamp); up to the lamp's own point (t_max 3): 1 (the ray ends
    t_max ShadowEpsilon short of it, as volpath's); up to t_max 2.9: 1; to the side (x = 0.71 at y = 3, past the
    lamp's edge 0.7): 1; straight down: 1; from above the lamp (y = 4) downwards, its back: 0 (a rectangle stops
    rays on both sides). Each of the three ways: one ``ray_test`` of the opaque surfaces' own scene
    (``OCCLUDER_SCENE``), the walk through the whole scene by preliminary hits or by ``ray_intersect`` and
    ``spawn_ray`` (volpath's calls)."""
    import drjit as dr
    import mitsuba as mi

    from rcq.march import scatter
    from rcq.march.scatter import occluders, shadow_visibility

    monkeypatch.setattr(scatter, "OCCLUDER_SCENE", way == "occluder scene")
    monkeypatch.setattr(scatter, "PRELIMINARY_VISIBILITY", way != "walk, ray_intersect")

    T = mi.ScalarTransform4f
    scene = mi.load_dict({"type": "scene", "lamp": {
        "type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90).scale(0.7),
        "emitter": {"type": "area", "radiance": 1.0}}, "cube": {"type": "cube", "bsdf": {"type": "null"}}})
    occ = occluders(scene)
    assert (occ.alone is not None) is (way == "occluder scene")
    o = [(0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 4, 0)]
    d = [(0, 1, 0), (0, 1, 0), (0, 1, 0), (0.71, 3, 0), (0, -1, 0), (0, -1, 0)]
    t = [dr.inf, 3.0, 2.9, dr.inf, dr.inf, dr.inf]
    d = [np.array(v, np.float64) / np.linalg.norm(v) for v in d]
    x = mi.Point3f(*(mi.Float([float(p[i]) for p in o]) for i in range(3)))
    w = mi.Vector3f(*(mi.Float([float(v[i]) for v in d]) for i in range(3)))
    seen = np.array(shadow_visibility(occ, x, w, mi.Float(t)))
    assert seen.tolist() == [0.0, 1.0, 1.0, 1.0, 1.0, 0.0], seen


def test_a_shape_that_passes_part_of_the_light_is_refused():
    """A shape whose BSDF has a null lobe beside others (a ``mask`` of opacity 0.5 over a diffuse BSDF; a
    ``thindielectric`` of eta 1.5, which volpath's shadow rays cross weighed by 1 - R, 0.92 at normal incidence)
    near a scattering medium: volpath weighs its shadow rays there by a spectrum that raycast's grey shadow
    transmittance cannot hold. Refused, naming the shape and what to write; an index-matched thindielectric (eta
    1: weight 1) is no occluder and renders."""
    import mitsuba as mi

    from rcq.errors import SceneError
    from tests.test_review249 import _lamp_scene

    point = {"pt": {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}}
    for bsdf in ({"type": "mask", "opacity": 0.5, "b": {"type": "diffuse"}},
                 {"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.0}):
        veil = {"veil": {"type": "sphere", "center": [2.5, 0, 0], "radius": 0.3, "bsdf": bsdf}}
        scene = _lamp_scene({"type": "raycast"}, dict(point, **veil))
        with pytest.raises(Exception) as info:  # (mi.render wraps it: its cause is ours)
            mi.render(scene, spp=1)
        inner = info.value
        while inner.__cause__ is not None:
            inner = inner.__cause__
        assert isinstance(inner, SceneError), inner
        assert "the shape 'veil' (Sphere)" in str(inner) and "lets part of the light through" in str(inner)
        assert '<bsdf type="null"/>' in str(inner)
    matched = {"veil": {"type": "sphere", "center": [2.5, 0, 0], "radius": 0.3,
                        "bsdf": {"type": "thindielectric", "int_ior": 1.33, "ext_ior": 1.33}}}
    scene = _lamp_scene({"type": "raycast"}, dict(point, **matched))
    assert np.array(mi.render(scene, spp=1)).max() > 0


def test_the_gradient_through_an_occluded_shadow_is_the_central_difference():
    """Reverse mode where an opaque rectangle (1 x 1 at y = 1.5, between the blob and a point light at (0, 3, 0))
    shadows part of the medium: the adjoint's weight holds the visibility (0 where the shade stops the ray), so the
    derivative of the image mean along sigma_t.data's own direction is the central difference at e = +-0.01 of the
    same realization, within 1e-3 relative (a derivative that took the shadowed rays as lit would differ by their
    share), in reverse mode and in forward mode (its shadow marches detached, the tangent written out, times the
    same visibility). The shade darkens the image (the test sees it). Session 36: 1 spp, not 2: reverse and
    forward measured 3.0e-5 to 3.6e-5 off the difference at seeds 4, 6 and 8, 27 times inside the bound."""
    import drjit as dr
    import mitsuba as mi

    from rcq.analysis import fit
    from tests.test_review249 import _lamp_scene

    T = mi.ScalarTransform4f
    point = {"pt": {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}}
    shade = {"shade": {"type": "rectangle", "to_world": T().translate([0.4, 1.5, 0]).rotate([1, 0, 0], 90).scale(0.5)}}
    scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 4, "termination": 0.0}, dict(point, **shade))
    bare = _lamp_scene({"type": "raycast", "samples_per_voxel": 4, "termination": 0.0}, point)
    assert np.array(mi.render(scene, spp=1)).mean() < 0.9 * np.array(mi.render(bare, spp=1)).mean()
    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    d0 = mi.TensorXf(params[key])

    def loss(e: float) -> float:
        params[key] = d0 * (1.0 + e)
        params.update()
        return float(np.array(mi.render(scene, params, spp=1, seed=4), np.float64).mean())

    fd = (loss(0.01) - loss(-0.01)) / 0.02
    params[key] = mi.TensorXf(d0)
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.mean(mi.render(scene, params, spp=1, seed=3, seed_grad=4), axis=None))
    ad = float((np.array(dr.grad(params[key]), np.float64) * np.array(d0, np.float64)).sum())
    assert fd != 0 and abs(ad / fd - 1.0) < 1e-3, (ad, fd)
    # forward mode: the tangent d0 (the same direction), its image's mean (measured 3.9e-5 off the difference)
    params[key] = mi.TensorXf(d0)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], d0)
    img = mi.render(scene, params, spp=1, seed=4)
    dr.forward_to(img)
    tangent = float(np.array(dr.grad(img), np.float64).mean())
    assert abs(tangent / fd - 1.0) < 1e-3, (tangent, fd)


def test_the_occluder_scene_follows_a_moved_shade():
    """The opaque surfaces' own scene (``OCCLUDER_SCENE``) is built from the shapes themselves and kept while their
    geometry is: a ``params.update`` of the shade's ``to_world`` (moved 100 units aside, where it shadows nothing)
    makes another, and the image is then the unshaded scene's, the same bits (each shadow transmittance times a
    visibility of 1); moved back, the shadowed image again, the same bits as the first."""
    import mitsuba as mi

    from tests.test_review249 import _lamp_scene

    T = mi.ScalarTransform4f
    point = {"pt": {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}}
    at = T().translate([0.4, 1.5, 0]).rotate([1, 0, 0], 90).scale(0.5)
    scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 4}, dict(point, shade={"type": "rectangle",
                                                                                       "to_world": at}))
    bare = np.array(mi.render(_lamp_scene({"type": "raycast", "samples_per_voxel": 4}, point), spp=2, seed=5))
    shaded = np.array(mi.render(scene, spp=2, seed=5))
    assert shaded.mean() < 0.9 * bare.mean()
    params = mi.traverse(scene)
    params["shade.to_world"] = T().translate([100, 1.5, 0]).rotate([1, 0, 0], 90).scale(0.5)
    params.update()
    assert np.array_equal(np.array(mi.render(scene, spp=2, seed=5)), bare)
    params["shade.to_world"] = at
    params.update()
    assert np.array_equal(np.array(mi.render(scene, spp=2, seed=5)), shaded)


# slow tier (session 34): the default run keeps raycast's shadow rays stopping at the lamp's rectangle under the sky
# (raycast against volpath, and the code before off) in
# tests/test_review261.py::test_a_sky_and_a_lamp_shadow_rays_stop_at_the_lamps_rectangle, and compare's PASS where
# an opaque shape it does not draw shadows a scattering medium under the sky (refused before) in
# tests/test_review261.py::test_rcq_compare_of_a_scattering_fog_on_a_floor_under_the_sky
@pytest.mark.slow
def test_rcq_compare_of_a_sky_and_a_lamp(tmp_path, capsys, monkeypatch):
    """``rcq compare skylamp.xml --quick --res 16``: test_review249's lamp.xml (volpath, max_depth 2) with a
    ``constant`` sky of radiance 0.5. Before (``SHADOW_OCCLUSION`` False, run here too): refused, exit 2 ("they also
    block light that volpath scatters (the environment's ...)": raycast's shadow rays crossed the lamp). Now PASS
    (measured max|t| 2.94, p(image mean) 0.22): the lamp's pixels (none here: it is out of view) are left out,
    its shadow is cast by both."""
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    import json

    import mitsuba as mi

    from rcq.march import scatter
    from tests.test_review249 import _LAMP_XML

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    mi.VolumeGrid(np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]).write(
        str(tmp_path / "data" / "blob.vol"))
    xml = tmp_path / "skylamp.xml"
    sky = '<emitter type="constant"><rgb name="radiance" value="0.5, 0.5, 0.5"/></emitter>\n    '
    xml.write_text(_LAMP_XML.replace('<shape type="rectangle" id="lamp">', sky + '<shape type="rectangle" id="lamp">'),
                   encoding="utf-8")
    base = ["compare", str(xml), "--quick", "--res", "16", "-q"]
    assert cli.main(base + ["-o", str(tmp_path / "ok")]) == 0
    assert "PASS: raycast and volpath agree" in capsys.readouterr().out
    report = json.loads((tmp_path / "ok" / "compare.json").read_text(encoding="utf-8"))
    assert report["agreement"]["max_abs_t"] < 5.0, report["agreement"]
    monkeypatch.setattr(scatter, "SHADOW_OCCLUSION", False)
    assert cli.main(base + ["-o", str(tmp_path / "before")]) == 2
    assert "also block light that volpath scatters" in capsys.readouterr().err


# -- 4. an rgba film's PNG ------------------------------------------------------------------------------------------
_RGBA_XML = """<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <string name="pixel_format" value="{fmt}"/><rfilter type="box"/></film>
    </sensor>
    <emitter type="point"><point name="position" x="0" y="3" z="0"/><rgb name="intensity" value="9, 9, 9"/></emitter>
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0.8"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform></volume>
        </medium>
    </shape>
</scene>
"""


def _rgba_scene(tmp_path, fmt: str = "rgba"):
    """A Mitsuba user's scene file: a 16^3 Gaussian blob (peak 2) in a cube, scattering (albedo 0.8) the light of a
    point light above it, no environment (so the film's alpha is each sample's draw of meeting the medium, between 0
    and 1), its film ``pixel_format`` ``fmt``, 16 spp."""
    from rcq.io.volfile import write_vol

    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    write_vol(str(tmp_path / "blob.vol"), (2.0 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08)).astype(np.float32))
    xml = tmp_path / f"{fmt}.xml"
    xml.write_text(_RGBA_XML.format(fmt=fmt), encoding="utf-8")
    return xml


@pytest.mark.parametrize("switch", [True, False])
def test_an_rgba_films_png_keeps_its_alpha(tmp_path, capsys, monkeypatch, switch):
    """``rcq render rgba.xml -o out.exr`` (and ``-o out.png``) of a film with ``pixel_format="rgba"``. Before
    (``FILM_ALPHA_PNG`` False, run here too): the EXR's A ran from 0 to 0.9375, the PNG's alpha was 255 in every
    pixel (written as RGB). Now the PNG is RGBA, its alpha round(255 A) of the EXR's A in every pixel, its colour
    un-premultiplied: Mitsuba's film develops premultiplied colour (``src/core/bitmap.cpp``: "By default assume alpha
    to be premultiplied (since that's how we render)") and reads a PNG's as straight (``read_png``:
    ``premultiplied_alpha`` false), so the twin is Mitsuba's own ``Bitmap.convert(RGBA, UInt8, srgb, Unpremultiply)``
    of the EXR's pixels: within 1 LSB (its rounding of sRGB and of alpha is its own: measured 1 apart in a few
    pixels). A ``luminance_alpha`` film's PNG is grey with its alpha."""
    import mitsuba as mi
    from PIL import Image

    from rcq.io.images import read_exr

    monkeypatch.setattr(cli, "FILM_ALPHA_PNG", switch)
    xml = _rgba_scene(tmp_path)
    assert cli.main(["render", str(xml), "-o", str(tmp_path / "out.exr"), "-q"]) == 0
    exr = read_exr(str(tmp_path / "out.exr")).astype(np.float32)
    assert exr.shape == (16, 16, 4)
    A = exr[..., 3]
    assert A.min() == 0.0 and 0.5 < A.max() < 1.0 and ((A > 0) & (A < 1)).sum() > 20  # hard inputs: 0, fractions
    beside = np.array(Image.open(tmp_path / "out.png"))
    assert cli.main(["render", str(xml), "-o", str(tmp_path / "direct.png"), "-q"]) == 0
    direct = Image.open(tmp_path / "direct.png")
    if not switch:  # the code before: the alpha dropped
        assert beside[..., 3].min() == 255 and direct.mode == "RGB"
        return
    assert direct.mode == "RGBA"
    # (the two renders are the same seed's: the same pixels)
    assert np.array_equal(np.array(direct), beside)
    assert np.array_equal(beside[..., 3], np.round(np.clip(A, 0.0, 1.0) * 255.0).astype(np.uint8))
    twin = np.array(mi.Bitmap(exr, mi.Bitmap.PixelFormat.RGBA).convert(
        mi.Bitmap.PixelFormat.RGBA, mi.Struct.Type.UInt8, True, mi.Bitmap.AlphaTransform.Unpremultiply))
    assert np.abs(twin.astype(int) - beside.astype(int)).max() <= 1
    lum = _rgba_scene(tmp_path, "luminance_alpha")
    assert cli.main(["render", str(lum), "-o", str(tmp_path / "lum.png"), "-q"]) == 0
    grey = np.array(Image.open(tmp_path / "lum.png"))
    assert grey.shape == (16, 16, 4) and np.array_equal(grey[..., 0], grey[..., 2])
    assert np.array_equal(grey[..., 3], beside[..., 3])  # the same draws of alpha (the same sampler)


def test_rcq_compare_of_a_scattering_fog_on_a_floor_under_the_sky(monkeypatch, tmp_path):
    """test_review60's fog cube on a diffuse floor (a rectangle at y = -1.2) under the sky, its medium scattering
    (albedo 0.5): ``rcq compare fog.xml --res 12 --quick``. Before: refused ("they also block light that volpath
    scatters (the environment's, from some directions)": raycast saw the sky through the floor from below). Now
    raycast's shadow rays stop at the floor as volpath's do: the agreement runs on the pixels that do not see the
    floor and passes (measured at --res 16: max|t| 3.98 over 81 pixels, the floor's 115 left out with a NOTE;
    session 37, at --res 12 for the default run's time, 10.2 s cold at 16: max|t| 4.54 over 43 pixels, p(image
    mean) 0.82, the floor's 72 left out)."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the agreement is checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    from rcq.analysis.compare import run_compare
    from tests.test_review44 import _xml
    from tests.test_review60 import _FLOOR

    text = open(_xml(tmp_path, "0.5,0.7,3", False)).read().replace('<emitter type="constant">',
                                                                   _FLOOR + '  <emitter type="constant">')
    path = tmp_path / "fog.xml"
    path.write_text(text.replace('<rgb name="albedo" value="0"/>', '<rgb name="albedo" value="0.5"/>'))
    r = run_compare(str(path), str(tmp_path / "out"), res=12, quick=True, progress=lambda s: None)
    assert r["agreement"]["passed"], r["agreement"]
    assert r["undrawn_shapes"]["shapes"] == ["floor"] and r["agreement"]["pixels"] > 40


# -- 2. accumulation_bits' colour bound and area lights -------------------------------------------------------------
def test_fixed_points_colour_range_holds_an_area_lights_samples(monkeypatch):
    r"""A user's scattering blob (test_review249's: 16^3, scale 4, albedo 0.8, isotropic, samples_per_voxel 1,
    termination 0) lit by test_review249's lamp alone, a 1.4 x 1.4 rectangle at y = 3 of radiance (500, 400, 300),
    rendered with ``accumulation_bits`` 20 against float (accumulation_bits 0), the same seed (1 spp since session
    36: the bound is per pixel and derived, not statistical; the errors below were measured at 4).

    Before (``AREA_BOUND`` False, run here too): the colour bound left area lights out (0), the buffer held [0, 1]
    (headroom 0) and every sample's colour above 1 was clipped: the image mean 73.6 % dark at 8, 12, 16 and 20
    bits, a pixel 4.95 off. Now the bound holds the lamp's samples: a sample's weight is ``sample_direction``'s
    :math:`L A \cos\theta_e / r^2 \le L A / r^2` (uniform by area), times the phase function (at most 1/4pi) and the
    albedo: B = 0.8 x 500 x 1.96 / (4 pi 2^2) = 15.6 (r = 2, the box's top y = 1 to the lamp's y = 3), headroom
    ceil(log2 B) = 4 (the twin computes it from these numbers); measured max errors 0.064, 2.5e-3, 1.7e-4 and 1.1e-5
    at 8, 12, 16 and 20 bits.

    The derived bound at N bits (front to back, n samples a ray, each colour c_k <= B): the colour's code is off by
    at most 2^-(N+1), the opacity's too, each product's rounding another 2^-(N+1), and the accumulated opacity A_k by
    at most k 2^-N (two roundings a step before it), so a ray's colour sum :math:`\sum c_k \alpha_k (1 - A_k)` is off
    by at most :math:`2^{-(N+1)}(1 + nB + n) + 2^{-N} B\,n(n+1)/2`, plus float32's own rounding of the reference (a
    few ulps of values below 6: 1e-5). n <= 3.464 / 0.125 + 2 (the cube's diagonal over the step, its two partial
    ends) = 29.7, so n <= 29: 6.7e-3 at 20 bits, which every pixel keeps and the code before misses by far."""
    import warnings

    import mitsuba as mi

    from rcq import renderer
    from rcq.optics.composite.fixed import headroom_for
    from tests.test_review249 import _lamp_scene

    T = mi.ScalarTransform4f
    lamp = {"lamp": {"type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90).scale(0.7),
                     "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [500, 400, 300]}}}}

    def render(bits):
        scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 1, "termination": 0.0,
                             "accumulation_bits": bits}, lamp)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # (the coarse step's and the undrawn lamp's)
            img = np.array(mi.render(scene, spp=1, seed=7), np.float64)  # (session 36: 1 spp, 4 before)
        return img, scene

    ref, _ = render(0)
    assert ref.max() > 5.0  # samples far above 1
    B = 0.8 * 500.0 * 1.96 / (4.0 * np.pi * 2.0 ** 2)
    N, n = 20, 29
    bound = 2.0 ** -(N + 1) * (1 + n * B + n) + 2.0 ** -N * B * n * (n + 1) / 2 + 1e-5
    assert 6.5e-3 < bound < 7e-3
    for on in (True, False):
        monkeypatch.setattr(renderer, "AREA_BOUND", on)
        fixed, scene = render(N)
        headroom = scene.integrator().renderer.plans(scene)[0].compositor.headroom
        err = np.abs(fixed - ref).max()
        if on:
            assert headroom == headroom_for(B) == 4
            assert err < bound, err
        else:
            assert headroom == 0 and err > 100 * bound and (fixed - ref).mean() < -0.5 * ref.mean()


# -- 3. an environment of radiance 0 --------------------------------------------------------------------------------
def _blob_scene(integrator: dict, extra: dict, albedo: float = 0.8):
    """test_review249's blob (16^3 Gaussian, scale 4, isotropic, ``albedo``) in a cube on [-1, 1]^3, seen from (0.9,
    1.1, 3.4) on a 16x16 film (box filter), with the emitters (and shapes) of ``extra``."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    return mi.load_dict({
        "type": "scene", "integrator": integrator, **extra,
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": albedo, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob), "accel": False,
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}}})


_POINT = {"pt": {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}}


def _black_skies():
    import mitsuba as mi

    return {"constant 0": {"type": "constant", "radiance": {"type": "rgb", "value": [0, 0, 0]}},
            "envmap of zeros": {"type": "envmap", "bitmap": mi.Bitmap(np.zeros((8, 16, 3), np.float32))},
            "envmap of scale 0": {"type": "envmap", "scale": 0.0,
                                  "bitmap": mi.Bitmap(np.full((8, 16, 3), 0.5, np.float32))}}


# slow tier (session 36): [envmap of zeros], [envmap of scale 0] (0.4 s cold each); the default run keeps the same
# image and no direction drawn in [constant 0], which also checks both envmaps are taken as black (no render)
@pytest.mark.parametrize("sky", ["constant 0", pytest.param("envmap of zeros", marks=pytest.mark.slow),
                                 pytest.param("envmap of scale 0", marks=pytest.mark.slow)])
def test_a_black_environment_is_not_sampled_and_renders_the_same_image(monkeypatch, sky):
    """A user's scattering blob under a point light, with an environment of radiance 0 (a ``constant`` of radiance
    0, an ``envmap`` of zeros, or of scale 0), ``env_samples`` 1. Before (``BLACK_ENVIRONMENT`` False): each march
    sample drew a direction of it and walked its shadow ray, for a weight of 0 (benchmarks/review261_black_env.py:
    a frame 2.5 times as long, 215.8 ms against 87.8 at 64^2, 4 spp, load 1.3). Now it takes the path of a scene
    without one: ``scattering(scene).environment`` False, no direction drawn (``env_draw`` not called), and the
    image the same bits as before (each direction added 0 exactly). A sky of radiance (0, 0, 1e-30) is not black:
    sampled. In an absorbing medium (albedo 0) with no other light, raycast says every pixel is 0, as it does for a
    hidden environment (review253's message), and volpath renders 0 too."""
    import mitsuba as mi

    from rcq import renderer

    scene = _blob_scene({"type": "raycast", "samples_per_voxel": 4, "termination": 0.0},
                        dict(_POINT, sky=_black_skies()[sky]))
    drawn = []
    real = renderer.env_draw
    monkeypatch.setattr(renderer, "env_draw", lambda *a, **k: drawn.append(1) or real(*a, **k))
    images = {}
    for on in (False, True):
        monkeypatch.setattr(renderer, "BLACK_ENVIRONMENT", on)
        images[on] = np.array(mi.render(scene, spp=4, seed=3))
        assert scene.integrator().renderer.scattering(scene).environment is (not on)
        assert bool(drawn) is (not on)
        drawn.clear()
    assert images[True].max() > 0.01  # the point light's scattered light
    assert np.array_equal(images[True], images[False])
    dim = _blob_scene({"type": "raycast"}, dict(_POINT, sky={"type": "constant",
                                                             "radiance": {"type": "rgb", "value": [0, 0, 1e-30]}}))
    dim.integrator().renderer.grids(dim)
    assert dim.integrator().renderer.scattering(dim).environment is True
    if sky == "constant 0":  # (session 36) the envmaps' blackness seen without their renders
        for other in ("envmap of zeros", "envmap of scale 0"):
            black = _blob_scene({"type": "raycast"}, dict(_POINT, sky=_black_skies()[other]))
            black.integrator().renderer.grids(black)
            assert black.integrator().renderer.scattering(black).environment is False, other


def test_an_absorbing_medium_under_a_black_environment_is_said_black():
    """An absorbing blob (albedo 0) under a ``constant`` environment of radiance 0 and nothing else: every pixel is 0
    (volpath's too). Before: nothing said (an environment, hidden or not, returned no message unless hidden). Now
    raycast says it, naming the radiance 0, as review253 says it of a hidden one; the same scene with radiance 1 says
    nothing and is not black."""
    import warnings

    import mitsuba as mi

    for value, black in ((0.0, True), (1.0, False)):
        scene = _blob_scene({"type": "raycast"}, {"sky": {"type": "constant", "radiance": {"type": "rgb",
                                                                                          "value": [value] * 3}}},
                            albedo=0.0)
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            img = np.array(mi.render(scene, spp=1))
        said = [str(w.message) for w in got if "every pixel's colour is 0" in str(w.message)]
        assert bool(img.max() == 0.0) is black
        assert len(said) == int(black), said
        if black:
            assert "the environment's radiance is 0" in said[0]
    vp = _blob_scene({"type": "volpath", "max_depth": 2}, {"sky": {"type": "constant", "radiance": 0.0}}, albedo=0.0)
    assert np.array(mi.render(vp, spp=4)).max() == 0.0
