"""review67: ``rcq compare`` on scenes users write (the agreement test, included films, repeated notes, many
surfaces along a ray)."""

import numpy as np

from rcq.analysis.stats import agreement


def _thin_medium(rng, bias=0.0):
    """The batches of ``rcq compare absorb -D scale=1e-5 --quick --res 16`` as measured: 221 of 256 pixels
    see the medium; volpath (6 x 64 spp) met no collision (0.09 expected), so its batches are the sky's 0.8
    exactly; raycast's (4 x 32 spp) image is 9.1e-7 below it on average, its batches differing by about 1e-8
    (their pixel positions); the floor is compare's, the sample bound 1 over 6 x 64 spp."""
    H = W = 16
    mask = (np.arange(H * W) >= 35).reshape(H, W)  # 221 medium pixels, as compare's
    assert mask.sum() == 221
    vp = np.full((6, H, W), 0.8)
    deficit = np.where(mask, rng.uniform(0.2e-6, 2.1e-6, (H, W)), 0.0)
    rc = 0.8 - deficit + np.where(mask, rng.normal(0, 1e-8, (4, H, W)), 0.0)
    rc = np.where(mask, rc * (1 + bias), rc)
    return rc, vp, np.full((H, W), 1.0 / (6 * 64))


def test_a_very_thin_medium_passes_the_image_mean_and_a_bias_still_fails(rng):
    """``rcq compare absorb -D scale=1e-5 --quick --res 16``: volpath sees almost no collision, so its batches'
    image means do not spread, and the image mean had no floor: DISAGREE at p(image mean) 2.8e-9 with max|t|
    0.002 (scale 1e-7: 6.6e-11), every other test p ~ 1. Now the image mean's standard error has one sample's
    step in it (the per-pixel floors' root mean square over the number of pixels, 1.0e-5 here): the compare
    PASSes, p(image mean) 0.96 (1e-7: 0.99). The test keeps its power: raycast's medium pixels 1 % or 0.2 %
    bright still fail on the image mean (measured on the renders: p 7e-9, 9e-7); on absorb at its own scale the
    median p of 10 groups is 0.758 before and after, and a raycast without opacity correction fails 10 of 10."""
    rc, vp, floor = _thin_medium(rng)
    verdict, _ = agreement(rc, vp, alpha=0.01, floor=floor)
    assert verdict.max_abs_t < 0.01 and verdict.p_pixel > 0.5
    assert verdict.passed and verdict.p_mean > 0.5, verdict
    for bias in (0.01, 0.002):
        rc, vp, floor = _thin_medium(rng, bias)
        verdict, _ = agreement(rc, vp, alpha=0.01, floor=floor)
        assert not verdict.passed and verdict.p_mean < 1e-4, (bias, verdict)


def _included_camera(folder, rfilter=""):
    """A user's scene split in two: ``main.xml`` (a sky, ``<include filename="parts/view.xml"/>``, a
    ``<default name="spp">``) and ``parts/view.xml``, the camera (a fixed 40x30 film, Mitsuba's default
    gaussian filter, a stratified sampler, ``$spp``), and ``parts/cube.xml`` (included by view.xml, found beside
    it as Mitsuba finds it) the cube whose grid ``data/g.vol`` lies beside main.xml (Mitsuba 3.9.1 finds a
    plugin's file from the scene's folder, not the included file's)."""
    from rcq.io.volfile import write_vol

    (folder / "parts").mkdir()
    (folder / "data").mkdir()
    write_vol(str(folder / "data" / "g.vol"), np.full((4, 4, 4), 2.0, np.float32))
    (folder / "parts" / "view.xml").write_text(f"""<scene version="3.0.0">
    <default name="spp" value="64"/>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="stratified"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="30"/>{rfilter}</film>
    </sensor>
    <include filename="cube.xml"/>
</scene>
""", encoding="utf-8")
    (folder / "parts" / "cube.xml").write_text("""<scene version="3.0.0">
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="data/g.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-0.5, -0.5, -0.5"/></transform>
            </volume>
        </medium>
    </shape>
</scene>
""", encoding="utf-8")
    (folder / "main.xml").write_text("""<scene version="3.0.0">
    <default name="spp" value="4"/>
    <integrator type="raycast"/>
    <emitter type="constant"/>
    <include filename="parts/view.xml"/>
</scene>
""", encoding="utf-8")
    return str(folder / "main.xml")


def test_compare_resizes_a_film_in_an_included_file(tmp_path):
    """``rcq compare main.xml --res 16`` where the camera is in ``<include filename="parts/view.xml"/>``
    (compare loads it with ``load_scene_with(size=res, independent_sampler=True)`` and the agreement with
    ``box_filter=True``). Before: "scene 'main.xml' has no <film> in a <sensor> to set the image size of" (its
    --res always applies, default 48), and the agreement's box filter and independent sampler could not be
    given to the included film. Now the include holding the sensor is read in its place, as Mitsuba reads it:
    a 16x12 film (40x30 scaled), a box filter, an independent sampler with the scene's spp 4 (its own default
    of 64 yields to the scene's, as in Mitsuba), and the cube its own include holds."""
    from rcq.io.scene import load_scene_with

    path = _included_camera(tmp_path)
    scene = load_scene_with(path, {}, size=16, independent_sampler=True, box_filter=True)
    sensor = scene.sensors()[0]
    assert list(sensor.film().crop_size()) == [16, 12]
    assert sensor.film().rfilter().class_name() == "BoxFilter"
    assert sensor.sampler().class_name() == "IndependentSampler" and sensor.sampler().sample_count() == 4
    assert any(sh.is_medium_transition() for sh in scene.shapes())
    # -D reaches the included file's $spp, and the film without --res is the included one's own
    scene = load_scene_with(path, {"spp": "16"})
    assert scene.sensors()[0].sampler().sample_count() == 16 and list(scene.sensors()[0].film().crop_size()) == [40, 30]


def test_compare_says_once_that_raycast_draws_media_only(monkeypatch, tmp_path, capsys):
    """``rcq compare floor.xml --quick --res 8``: absorb.xml with a floor (a rectangle, no medium's boundary)
    under the cube. Before: "raycast draws media only: 1 other shape 'floor' ..." 3 times on stderr (the
    agreement's raycast, the rows' raycasts, rcq_exact's "rcq_exact draws media only"; the previous review saw
    4 where the box-filter copy of a gaussian-filtered film adds one); now once, and the NOTE of the pixels left
    out for it still."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: its lines are checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    import shutil

    from rcq import cli
    from tests.conftest import scene_path

    (tmp_path / "data").mkdir()
    shutil.copy(scene_path("data/absorb.vol"), tmp_path / "data" / "absorb.vol")
    text = open(scene_path("absorb.xml"), encoding="utf-8").read().replace("</scene>", """
    <shape type="rectangle" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/><translate y="-1.2"/></transform>
    </shape>
</scene>""")
    (tmp_path / "floor.xml").write_text(text, encoding="utf-8")
    # (session 37: --res 4, was 8, for the default run's time, 4.6 s cold; the floor still in view, its NOTE said)
    assert cli.main(["compare", str(tmp_path / "floor.xml"), "-o", str(tmp_path / "out"), "--quick",
                     "--res", "4"]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("draws media only") == 1, captured.err
    assert "'floor', a shape that is no medium's boundary" in captured.out


def _slabs(n=20, exterior=False, floor=False):
    """n thin slabs (cubes 0.01 thick, 0.05 apart along z) sharing one heterogeneous medium, seen by an
    orthographic 8x8 camera on +z through all of them (2 n surface crossings a ray); ``exterior``: the medium
    is the slabs' exterior too (volpath carries it past the last slab, where the rays meet nothing);
    ``floor``: a rectangle behind them, no medium's boundary."""
    import mitsuba as mi

    d = {"type": "scene", "integrator": {"type": "volpath"},
         "sensor": {"type": "orthographic",
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
                    @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
         "m": {"type": "heterogeneous", "id": "m", "albedo": 0.0,
               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((2, 2, 2, 1), np.float32)),
                           "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}
    for i in range(n):
        d[f"slab{i}"] = {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "m"},
                         "to_world": mi.ScalarTransform4f().translate([0, 0, -0.5 + 0.05 * i]).scale([1, 1, 0.005])}
        if exterior:
            d[f"slab{i}"]["exterior"] = {"type": "ref", "id": "m"}
    if floor:
        d["floor"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, -2]).scale(3)}
    return mi.load_dict(d)


def test_compare_walks_rays_through_many_shapes_of_a_medium():
    """compare's probes of a scene (``medium_pixels``, ``volpath_escapes``, ``undrawn_pixels``) walked each
    camera ray through at most 16 surfaces: through 20 slabs sharing one medium (40 crossings) a floor behind
    them was met by no probe ray (0 of 64 pixels left out: tested, where volpath draws the floor and raycast not),
    nor the rays that leave the slabs' exterior medium into nothing (0 of 64 pixels, volpath's 0 there). Now
    the walk goes on until every ray has left the shapes: 64 of 64 both (with 7 slabs, 14 crossings, it was
    64 before too)."""
    from rcq.analysis.compare import medium_pixels, undrawn_pixels, volpath_escapes

    scene = _slabs(floor=True)
    assert medium_pixels(scene).all()
    pixels, names = undrawn_pixels(scene)
    assert pixels.all() and names == ["floor"], (int(pixels.sum()), names)
    pixels, media = volpath_escapes(_slabs(exterior=True))
    assert pixels.all() and media == ["m"], (int(pixels.sum()), media)


def _spheres(n):
    """n spheres (radius 0.1, 0.3 apart along z) sharing one heterogeneous medium, seen end on by an
    orthographic 8x8 camera (Mitsuba keeps spheres apart; 20 cubes would be merged into one mesh)."""
    import mitsuba as mi

    d = {"type": "scene", "integrator": {"type": "volpath"},
         "sensor": {"type": "orthographic",
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
                    @ mi.ScalarTransform4f().scale([0.1, 0.1, 1]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
         "m": {"type": "heterogeneous", "id": "m", "albedo": 0.0,
               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((2, 2, 2, 1), np.float32)),
                           "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}
    for i in range(n):
        d[f"s{i}"] = {"type": "sphere", "radius": 0.1, "center": [0, 0, -0.6 + 0.3 * i], "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "m"}}
    return mi.load_dict(d)


def test_volpaths_predicted_offsets_count_every_shape_of_the_medium():
    """compare's line "volpath's ray offsets at null interfaces: predicted image-mean bias ..." (offset_check)
    followed one shape of each medium, through at most 32 surfaces. Four spheres sharing a medium, one behind
    the other: -4.92e-5 predicted, as for one sphere (-4.92e-5); now -1.63e-4 (3.3 times). 20 thin slabs (one
    merged mesh, 40 crossings): 14.5 times one slab's before (the walk stopped after 16 slabs), 18.4 now."""
    import mitsuba as mi

    from rcq.analysis.offsets import offset_optical_depth, pixel_rays

    def bias(scene):  # predicted_offset_bias's shift on an image of 1 (its 512 steps a segment: 8 here, a
        o, d, _ = pixel_rays(scene)  # grid of ones is exact at any)
        (grid,) = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
        return float(np.expm1(-offset_optical_depth(scene, grid, o, d, steps=8)).mean())

    one, four = bias(_spheres(1)), bias(_spheres(4))
    assert one < 0 and 2.5 < four / one < 4.5, (one, four)
    one, twenty = bias(_slabs(1)), bias(_slabs(20))
    assert 17 < twenty / one < 21, (one, twenty)
