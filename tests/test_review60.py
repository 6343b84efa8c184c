"""Review 60: ``rcq compare`` (raycast against Mitsuba's ``volpath``) on scenes written the way other people
write them: films with Mitsuba's default gaussian filter, sensor media, shapes other than the grid's cube."""

import sys

import mitsuba as mi
import numpy as np

from tests.conftest import compare_verdict

sys.path.insert(0, __file__.rsplit("/", 1)[0])


def _verdict(monkeypatch, path, out, progress, res=16):
    """:func:`tests.conftest.compare_verdict` at res=res (session 37)."""
    return compare_verdict(monkeypatch, path, out, res=res, progress=progress)


def test_compare_under_a_gaussian_film_tests_the_pixels_a_box_filter_leaves(tmp_path, monkeypatch):
    """A user's scene as review 44's (a fog cube, the sensor names its medium, the camera outside the cube at
    z = 6, no ``<rfilter>``: Mitsuba's default gaussian, radius 2); ``rcq compare s.xml --res 24 --quick``.
    volpath renders the samples whose rays miss the cube 0, and the gaussian splats each into the pixels
    within two pixels of it, all of which compare leaves out. Before: 16 of the 576 pixels kept for the
    agreement (4 at z = 7, 100 at z = 4, 256 at z = 3). Now the agreement renders a copy of the film with
    ``<rfilter type="box"/>`` (said in a line and in compare.json's ``agreement_rfilter``), a sample reaches
    its own pixel only: 64 pixels kept (36, 144, 400), and the two renderers still agree. (Session 37: the
    compare stopped at its verdict, :func:`_verdict`; the escapes' count read from their NOTE, the filter from
    its line.)"""
    from test_review44 import _xml

    said = []
    r = _verdict(monkeypatch, _xml(tmp_path, "0,0,6", True), tmp_path / "out", said.append, res=24)
    assert r.pixels == 64 and r.passed, r
    assert [s for s in said if s.startswith(f"NOTE: {576 - 64} of 576 pixels left out of the agreement")], said
    line = next(s for s in said if "box reconstruction filter" in s)
    assert "in place of the scene's gaussian (radius 2 pixels)" in line, line
    assert "speed rows render the scene's own filter" in line, line


def _exterior_scene(integrator, nested=False):
    """review 44's blob in a cube whose ``exterior`` is its own medium ("fog inside and around it"); ``nested``:
    a sphere of radius 0.5 holding it, with the cube's medium as its exterior (Mitsuba's nested media)."""
    from test_review44 import _blob

    T = mi.ScalarTransform4f
    med = {"type": "heterogeneous", "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()),
                                                "to_world": T().translate([-1, -1, -1]).scale(2)},
           "scale": 3.0, "albedo": 0.0}
    shapes = {"box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"},
                      "exterior": {"type": "ref", "id": "med"}}}
    if nested:
        shapes = {"ball": {"type": "sphere", "radius": 0.5, "bsdf": {"type": "null"},
                           "interior": {"type": "ref", "id": "inner"}, "exterior": {"type": "ref", "id": "med"}},
                  "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}}}
    return mi.load_dict({"type": "scene", "integrator": integrator, "med": med, "inner": dict(med, scale=6.0),
                         "env": {"type": "constant", "radiance": 1.0}, **shapes,
                         "sensor": {"type": "perspective", "fov": 50,
                                    "to_world": T().look_at(origin=[0.3, 0.4, 3], target=[0, 0, 0], up=[0, 1, 0]),
                                    "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                             "rfilter": {"type": "box"}}}})


def _said(scene, what):
    import warnings

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        img = np.array(mi.render(scene, spp=4, seed=0), dtype=np.float64)
    return img, [str(w.message) for w in rec if what in str(w.message)]


def test_raycast_says_where_volpaths_rays_end_inside_a_medium():
    """Two scenes whose camera rays are still inside a heterogeneous medium when they pass their last surface,
    where volpath's path ends and it renders 0 (Mitsuba 3.9.1's ``volpath.cpp``: the medium's transmittance to
    infinity over its pdf, 0/0, with ``has_spectral_extinction``, the default) and raycast integrates on to the
    medium's box and shows the environment. (1) A cube named as its medium's ``exterior`` too, the camera
    outside (16x16): volpath image mean 0.028, raycast 0.687. (2) The sensor names the cube's medium, the camera
    outside it at z = 3 (review 44's scene, fov 60): volpath 0 where rays miss the cube. Before: ``rcq render``
    with raycast said nothing in either (only ``rcq compare`` left the pixels out). Now raycast warns, naming
    the shape or the sensor, the medium, volpath's 0 and the line to remove; not for Mitsuba's nested media
    (a sphere whose exterior is the cube's medium, inside the cube: raycast 0.822, volpath 0.823), nor for a
    medium with ``has_spectral_extinction=false`` (volpath shows the environment there too)."""
    from test_review44 import _scene

    img, said = _said(_exterior_scene({"type": "raycast"}), "as its exterior")
    assert len(said) == 1, said
    assert "shape 'box' names the medium 'med' as its exterior (and its interior)" in said[0], said
    assert "renders them 0" in said[0] and '<ref id="med" name="exterior"/>' in said[0], said
    vp = np.array(mi.render(_exterior_scene({"type": "volpath"}), spp=16, seed=1), dtype=np.float64)
    assert vp.mean() < 0.1 < 0.5 < img.mean(), (vp.mean(), img.mean())
    assert not _said(_exterior_scene({"type": "raycast"}, nested=True), "as its exterior")[1]

    origin = (0.0, 0.0, 3.0)
    img, said = _said(_scene({"type": "raycast"}, origin, True), "outside every shape")
    assert len(said) == 1 and "sensor 'sensor' names the heterogeneous medium 'med'" in said[0], said
    assert "renders them 0" in said[0] and '<ref id="med" name="medium"/>' in said[0], said
    assert not _said(_scene({"type": "raycast"}, origin, True, hse=False), "outside every shape")[1]
    assert not _said(_scene({"type": "raycast"}, (0.0, 0.0, 0.2), True), "outside every shape")[1]  # inside


_LIT = """<scene version="3.0.0">
  <integrator type="raycast"/>
  <medium type="heterogeneous" id="fog">
    <volume name="sigma_t" type="gridvolume"><string name="filename" value="g.vol"/>
      <boolean name="use_grid_bbox" value="true"/></volume>
    <float name="scale" value="3"/><rgb name="albedo" value="0.8"/>
  </medium>
  <shape type="cube" id="box"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
  <emitter type="point"><point name="position" x="0.2" y="0.1" z="0.3"/><rgb name="intensity" value="1"/></emitter>
  <sensor type="perspective" id="cam">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0.6,0.8,3.5" target="0,0,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/></film>
  </sensor>
</scene>
"""


def test_a_point_light_inside_the_medium_leaves_the_agreement_able_to_fail(tmp_path):
    """A point light (intensity 1) inside a scattering fog cube (albedo 0.8), ``rcq compare lit.xml --res 16
    --quick``. The test's floor (one volpath sample's largest step in a pixel's mean) took the light's
    irradiance at the volume's box, distance 0 for a light inside (capped at 0.01): 1e4 x the intensity, a floor
    of 1.66 on every pixel, whose values are about 0.012 and volpath's noise 10 % of that. Before: the test
    agreed with max|t| 0.14, and agreed with a raycast 30 % too bright in the top half and 30 % too dark in the
    bottom half (max|t| 0.22, p(pixel) = p(sum t^2) = p(regions) = 1; only an image-mean shift could fail).
    Now the floor is per pixel (:func:`sample_bound_image`: at max_depth 2 the one scattering vertex is on the
    pixel's camera ray, so the light's distance to those rays bounds it): median 1.9e-4, about a third of a
    pixel's noise; the right raycast agrees (max|t| 2.87) and that wrong one fails (p(sum t^2) 1e-79,
    p(regions) 1.3e-6)."""
    from test_review44 import _xml

    from rcq.analysis.batches import render_batches
    from rcq.analysis.compare import _raycast, sample_bound, sample_bound_image
    from rcq.analysis.stats import agreement
    from rcq.io.scene import load_scene_with

    _xml(tmp_path, "0,0,3", False)  # its g.vol
    (tmp_path / "lit.xml").write_text(_LIT)
    scene = load_scene_with(str(tmp_path / "lit.xml"), {}, size=16, box_filter=True)
    probe = _raycast(16.0)
    grids = probe.renderer.grids(scene)
    n = 6 * 64
    old = max(sample_bound(scene, g) for g in grids) / n
    floor = sample_bound_image(scene, grids) / n
    assert old > 1.0 and np.median(floor) < 1e-3, (old, np.median(floor))
    vp = render_batches(scene, mi.load_dict({"type": "volpath", "max_depth": 2}), 6, 64, seed0=10_000)
    rc = render_batches(scene, probe, 4, 32)
    assert agreement(rc, vp, alpha=0.01, floor=floor)[0].passed
    wrong = rc.copy()
    wrong[:, :8] *= 1.3
    wrong[:, 8:] *= 0.7
    before, after = agreement(wrong, vp, alpha=0.01, floor=old)[0], agreement(wrong, vp, alpha=0.01, floor=floor)[0]
    assert before.p_pixel > 0.5 and before.p_region > 0.5, before
    assert not after.passed and min(after.p_pixel, after.p_region) < 1e-3, after


_FLOOR = ('<shape type="rectangle" id="floor"><transform name="to_world"><scale value="4"/>'
          '<rotate x="1" angle="-90"/><translate y="-1.2"/></transform><bsdf type="diffuse"/></shape>\n')


def test_compare_leaves_out_the_pixels_of_a_floor_raycast_does_not_draw(monkeypatch, tmp_path):
    """A user's fog cube (review 44's blob, albedo 0) stands on a diffuse floor (a rectangle at y = -1.2), the
    camera at (0.5, 0.7, 3) looking at the cube (fov 60, 16x16): ``rcq compare fog.xml --res 16 --quick``.
    raycast draws media only (it warns so) and sees the sky through the floor, volpath draws the floor. Before:
    the agreement tested those pixels too and said ``FAIL: raycast and volpath disagree`` (p(regions) 1e-163,
    max|t| 138), blaming raycast for the scene. Now the pixels whose rays meet the floor are left out with a
    NOTE naming it (115 of 256; compare.json's ``undrawn_shapes``) and the 81 others that vary agree
    (max|t| 3.4); with a scattering medium (albedo 0.5) under the sky, which the floor hides from below in
    every pixel, compare refuses before rendering, naming the shape; under a sun it refuses only where the
    floor shadows the medium (:func:`undrawn_shadows`: lit from below, not from above). (review261: raycast's
    shadow rays now stop at the floor as volpath's do, and compare compares the scattering scene,
    tests/test_review261.py; the refusal stays where they do not, ``SHADOW_OCCLUSION`` off, as here.)"""
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    import pytest
    from test_review44 import _xml

    from rcq.analysis.compare import run_compare
    from rcq.errors import OptionError

    text = open(_xml(tmp_path, "0.5,0.7,3", False)).read().replace('<emitter type="constant">',
                                                                   _FLOOR + '  <emitter type="constant">')
    path = tmp_path / "fog.xml"
    path.write_text(text)
    said = []
    # (session 37) stopped at the verdict (_verdict): the floor's pixels read from compare's NOTE, said before it,
    # from which compare.json's undrawn_shapes comes
    r = _verdict(monkeypatch, path, tmp_path / "out", said.append)
    assert r.passed, r
    import re

    notes = [s for s in said if s.startswith("NOTE") and "'floor'" in s and "volpath draws" in s]
    assert len(notes) == 1, said
    n = re.match(r"NOTE: (\d+) of 256 pixels left out of the agreement: their camera rays meet 'floor', ", notes[0])
    assert n and 64 <= int(n.group(1)) <= 192, notes
    path.write_text(text.replace('<rgb name="albedo" value="0"/>', '<rgb name="albedo" value="0.5"/>'))
    from rcq.march import scatter

    with pytest.MonkeyPatch.context() as mp, \
            pytest.raises(OptionError, match=r"'floor' \(Rectangle\).*raycast draws media only.*environment's"):
        mp.setattr(scatter, "SHADOW_OCCLUSION", False)
        run_compare(str(path), str(tmp_path / "out2"), res=16, quick=True, progress=lambda s: None)
    # a sun: refused only where the floor shadows the medium (lit from below), not lit from above
    from rcq.analysis.compare import _raycast, undrawn_shadows
    from rcq.io.scene import load_scene_with

    for down, blocks in ((-1, False), (1, True)):
        sun = (f'<emitter type="directional"><vector name="direction" x="0.3" y="{down}" z="0.2"/>'
               '<rgb name="irradiance" value="2"/></emitter>')
        path.write_text(text.replace('<rgb name="albedo" value="0"/>', '<rgb name="albedo" value="0.5"/>')
                        .replace('<emitter type="constant"><rgb name="radiance" value="1"/></emitter>', sun))
        scene = load_scene_with(str(path), {}, size=16)
        assert undrawn_shadows(scene, _raycast(16.0).renderer.grids(scene)) is blocks, down


def test_compare_refuses_a_medium_without_extinction(tmp_path):
    """A user sets the fog's ``scale`` to 0 to switch it off (review 44's scene, camera outside, no sensor
    medium) and runs ``rcq compare``. Both renderers then show the environment exactly in every pixel. Before:
    compare rendered everything and said ``PASS: raycast and volpath agree`` over 0 tested values (exit 0).
    Now it refuses before rendering (exit 2), naming the shape, the scale and the grid's largest value."""
    import pytest
    from test_review44 import _xml

    from rcq.analysis.compare import run_compare
    from rcq.errors import OptionError

    path = tmp_path / "off.xml"
    path.write_text(open(_xml(tmp_path, "0.5,0.7,3", False)).read().replace(
        '<float name="scale" value="3"/>', '<float name="scale" value="0"/>'))
    with pytest.raises(OptionError, match=r"no medium has any extinction \('box': scale 0, largest sigma_t"):
        run_compare(str(path), str(tmp_path / "out"), res=16, quick=True, progress=lambda s: None)
    assert not (tmp_path / "out" / "compare.json").exists()
