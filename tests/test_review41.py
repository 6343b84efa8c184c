"""Review 41: scenes written as other Mitsuba users write them (Mitsuba's docs and tutorials), raycast swapped in."""

import numpy as np
import pytest

from tests.test_review32 import _film_scene


def _png(path):
    from PIL import Image

    return np.asarray(Image.open(path), dtype=np.int32)


def cheap_compare(monkeypatch, charts: bool = True) -> None:
    """(session 37) compare's timed rows by one warm render each, not :func:`rcq.analysis.sweep.more_warm`'s 3 or
    more, and (``charts``) its two charts, t_image.png and speed_vs_error.png, not drawn (matplotlib's 4.1 of
    test_review41's 6.5 s, session 35): for the tests of a compare's agreement, notes and report, not of its times
    or figures."""
    from rcq.analysis import plots, sweep

    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    if charts:
        monkeypatch.setattr(plots, "t_image_plot", lambda *a, **k: None)
        monkeypatch.setattr(plots, "speed_vs_error_plot", lambda *a, **k: None)


@pytest.mark.parametrize("alpha", [False, True])
def test_render_to_png_of_an_xyz_film_writes_srgb(tmp_path, capsys, alpha):
    """The user's scene has Mitsuba's ``<string name="pixel_format" value="xyz"/>`` film and they render
    straight to a picture: ``rcq render demo_xyz.xml -D res=16 -o out.png`` (or with ``--alpha --raycast
    opacity_aov=true``). Before: the PNG held X, Y, Z as if they were R, G, B (the EXR's PNG beside it was
    converted): off by up to 35/255 in a channel from the rgb film's PNG of the same render (2.8/255 on
    average; 47/255, 1.7 on average, with --alpha). Now converted to sRGB first, as the ``-o out.exr`` path
    and the sweep do: within 1/255 of the rgb film's PNG."""
    from rcq import cli

    extra = ["--alpha", "--raycast", "opacity_aov=true"] if alpha else []
    pngs = {}
    for fmt in ("rgb", "xyz"):
        out = tmp_path / f"{fmt}.png"
        argv = ["render", _film_scene(tmp_path, fmt), "-D", "res=16", "-D", "spp=1", "-o", str(out), "-q", *extra]
        assert cli.main(argv) == 0, capsys.readouterr()
        pngs[fmt] = _png(out)
    assert pngs["rgb"].shape == pngs["xyz"].shape
    d = np.abs(pngs["xyz"] - pngs["rgb"])
    assert pngs["rgb"][..., :3].std() > 5  # a picture, not a flat field
    assert d.max() <= 1, (d.max(), d.mean())


def _two_sensor_scene(tmp_path) -> str:
    """A scene as Mitsuba's docs write one: a top-level medium ``<ref>``'d by a cube, its grid written by
    ``mi.VolumeGrid(...).write()``, two sensors with films of different sizes."""
    import mitsuba as mi

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0
    g = np.exp(-((x - 0.5) ** 2 + (y - 0.45) ** 2 + (z - 0.55) ** 2) / 0.08).astype(np.float32)
    mi.VolumeGrid(g[..., None]).write(str(tmp_path / "smoke.vol"))
    cams = "".join(f"""
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="{o}" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="2"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/>
            <rfilter type="box"/></film>
    </sensor>""" for o, w, h in (("1.5, 1.2, 3.5", 20, 16), ("-3.5, 0.5, 1", 12, 10)))
    (tmp_path / "two.xml").write_text(f"""<scene version="3.0.0">
    <integrator type="raycast"/>
    <medium type="heterogeneous" id="smoke">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="smoke.vol"/>
            <boolean name="accel" value="false"/>
            <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/></transform>
        </volume>
        <float name="albedo" value="0"/>
        <float name="scale" value="4"/>
    </medium>{cams}
    <emitter type="constant"><rgb name="radiance" value="0.8, 0.9, 1.0"/></emitter>
    <shape type="cube">
        <transform name="to_world"><scale value="0.5"/></transform>
        <bsdf type="null"/>
        <ref name="interior" id="smoke"/>
    </shape>
</scene>
""", encoding="utf-8")
    return str(tmp_path / "two.xml")


def test_render_picks_a_sensor_with_s_as_mitsuba_does(tmp_path, capsys):
    """The user's scene has two sensors (Mitsuba's ``mitsuba -s 1 scene.xml`` renders the second). Before:
    ``rcq render two.xml -s 1 -o cam1.exr`` was refused (``unrecognized arguments: -s 1``) and the CLI could
    render only sensor 0. Now ``-s/--sensor INDEX`` renders that sensor: its film's 12x10 pixels, the image
    ``mi.render(scene, sensor=1)`` gives (to float32 rounding); an index past the last sensor is refused naming
    the range, a negative one by argparse, and a scan's render (one camera) refuses the flag."""
    import mitsuba as mi
    import OpenEXR

    from rcq import cli

    path = _two_sensor_scene(tmp_path)
    out = tmp_path / "cam1.exr"
    assert cli.main(["render", path, "-s", "1", "-o", str(out), "-q"]) == 0, capsys.readouterr()
    with OpenEXR.File(str(out)) as f:
        got = np.asarray(f.channels()["RGB"].pixels, np.float32)
    assert got.shape == (10, 12, 3)
    want = np.array(mi.render(mi.load_file(path), sensor=1, seed=0), np.float32)
    assert np.allclose(got, want, atol=1e-6), np.abs(got - want).max()
    assert 0.05 < want.min() < want.max() - 0.1  # the volume is in view
    assert cli.main(["render", path, "-o", str(tmp_path / "cam0.png"), "-q"]) == 0
    assert _png(tmp_path / "cam0.png").shape[:2] == (16, 20)  # the default: sensor 0, as before
    capsys.readouterr()
    assert cli.main(["render", path, "-s", "2", "-o", str(tmp_path / "x.exr")]) == 2
    assert "-s/--sensor 2: the scene has 2 sensors (0 to 1)" in capsys.readouterr().err
    assert cli.main(["render", path, "-s", "-1", "-o", str(tmp_path / "x.exr")]) == 2
    assert "argument -s/--sensor: must be a sensor index, 0 or more (got '-1')" in capsys.readouterr().err
    assert not (tmp_path / "x.exr").exists()
    np.save(tmp_path / "scan.npy", np.ones((4, 4, 4), np.float32))
    assert cli.main(["render", str(tmp_path / "scan.npy"), "-s", "1", "-o", str(tmp_path / "x.png")]) == 2
    assert "-s/--sensor picks a sensor of an XML scene" in capsys.readouterr().err


def test_an_area_emitter_on_the_mediums_shape_is_refused():
    """The user gives the medium's bounding cube an area emitter as well as its ``null`` BSDF (a glowing box
    of smoke, written as Mitsuba's docs attach ``{'type': 'area'}`` to a shape). Before: raycast dropped the
    light silently, no warning: at 24^2 an image of mean 0.0 (no environment) where volpath's is 0.308
    (the entry face's radiance 0.5 over the box's pixels). Now refused, naming the shape and the emitter, as
    a medium shape's non-null BSDF is; the same scene without the emitter renders."""
    import mitsuba as mi

    import rcq
    from rcq.errors import SceneError

    rcq.set_variant("llvm_ad_rgb")
    T = mi.ScalarTransform4f
    g = np.linspace(0.1, 1.0, 8**3, dtype=np.float32).reshape(8, 8, 8, 1)
    cube = {"type": "cube", "bsdf": {"type": "null"},
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 0.5}},
            "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
                         "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g), "accel": False,
                                     "to_world": T().translate(-1).scale(2)}}}
    scene = {"type": "scene", "integrator": {"type": "raycast"}, "glow": cube,
             "sensor": {"type": "perspective", "to_world": T().look_at(origin=[1, 1.5, 4], target=[0, 0, 0],
                                                                      up=[0, 1, 0]),
                        "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}}
    with pytest.raises(Exception) as exc:
        mi.render(mi.load_dict(scene), spp=1)
    err = exc.value
    while err.__cause__ is not None:
        err = err.__cause__
    assert isinstance(err, SceneError)
    assert "the medium's shape 'glow' is an emitter (AreaLight)" in str(err)
    assert "remove the <emitter>" in str(err)
    del cube["emitter"]
    img = np.array(mi.render(mi.load_dict(scene), spp=1))
    assert img.shape == (8, 8, 3) and np.all(img == 0)  # no light in the scene: black, as volpath's


def test_a_mediums_scale_with_a_transfer_function_is_said_to_have_no_effect():
    """The user writes the medium as Mitsuba's volume tutorial does, ``'scale': 4.0`` on the heterogeneous
    medium, and gives raycast a TF (``tf='window'``, lo 0.5, hi 2). Before: the scale was ignored silently:
    the image was that of scale 1 bit for bit (mean 0.0573 at 24^2), where multiplying the grid's data by 4
    gives 0.2246, and nothing said so. Now a warning says the scale has no effect with a TF (which classifies
    the grid's own values) and what to change; scale 1, and physical mode's scale, warn of nothing."""
    import warnings

    import mitsuba as mi

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    T = mi.ScalarTransform4f
    g = np.linspace(0.0, 1.0, 8**3, dtype=np.float32).reshape(8, 8, 8, 1)

    def scene(scale, **integrator):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", **integrator},
            "sensor": {"type": "perspective", "to_world": T().look_at(origin=[1, 1.5, 4], target=[0, 0, 0],
                                                                     up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
            "smoke": {"type": "cube", "bsdf": {"type": "null"},
                      "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
                                   "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g),
                                               "to_world": T().translate(-1).scale(2)}}}})

    tf = {"tf": "window", "tf_lo": 0.5, "tf_hi": 2.0, "tf_alpha": 0.3}
    with pytest.warns(UserWarning, match=r"the medium's scale \(4\) of 'smoke' has no effect with a transfer "
                                         r"function: the TF classifies the grid's own values"):
        scaled = np.array(mi.render(scene(4.0, **tf), spp=1))
    for s, opts in ((1.0, tf), (4.0, {})):
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            img = np.array(mi.render(scene(s, **opts), spp=1))
        assert not [w for w in seen if "no effect with a transfer function" in str(w.message)]
        if opts:
            assert np.array_equal(img, scaled) and img.max() > 0.05  # the scale indeed changes nothing


def test_compare_takes_a_radiancemeter_scene(tmp_path, monkeypatch):
    """A user measures one ray with Mitsuba's ``radiancemeter`` (a 1x1 film, as Mitsuba requires) through an
    absorbing cube and asks ``rcq compare s.xml --quick``. Before: exit 2 with Mitsuba's "This sensor only
    supports films of size 1x1 Pixels!" (compare sets the film to its --res of 48), and with the film kept,
    a reshape error in the medium mask (the sensor's one ray, width 1, for 16 positions). Now the film stays
    1x1 and the one ray's medium mask is that ray's: compare passes, its frame 1x1 with the medium in its
    one pixel (review41's found item; 4 s here)."""
    import json

    from rcq.analysis import sweep
    from rcq.analysis.compare import run_compare

    # (session 35: compare's timed rows by one warm render each, not sweep.more_warm's 3 or more: the agreement and
    # the mask are checked here, not the times; 35 of its 52 renders were those)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    # (session 35: compare's two charts, t_image.png and speed_vs_error.png, not drawn: matplotlib's 4.1 of its
    # 6.5 s in test_review41, measured; its report's numbers are checked here)
    from rcq.analysis import plots

    monkeypatch.setattr(plots, "t_image_plot", lambda *a, **k: None)
    monkeypatch.setattr(plots, "speed_vs_error_plot", lambda *a, **k: None)

    path = tmp_path / "s.xml"
    path.write_text("""<scene version="3.0.0">
  <integrator type="raycast"><string name="tf" value="none"/></integrator>
  <sensor type="radiancemeter">
    <point name="origin" x="0.5" y="0.5" z="-2"/>
    <vector name="direction" x="0" y="0" z="1"/>
    <film type="hdrfilm"><integer name="width" value="1"/><integer name="height" value="1"/></film>
  </sensor>
  <shape type="cube">
    <bsdf type="null"/>
    <medium type="homogeneous" name="interior"><rgb name="sigma_t" value="1"/><rgb name="albedo" value="0"/></medium>
  </shape>
  <emitter type="constant"/>
</scene>""", encoding="utf-8")
    run_compare(str(path), str(tmp_path / "out"), quick=True)
    report = json.load(open(tmp_path / "out" / "compare.json", encoding="utf-8"))
    assert report["agreement"]["passed"] and report["agreement"]["pixels"] == 1, report["agreement"]
    assert report["medium_pixels"] == {"pixels": 1, "of": 1, "share": 1.0, "width": 1, "height": 1}
