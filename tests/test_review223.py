"""Review 223: the open world, part 1: scenes, scans and the command line as other people write them (a user's
project folder that already holds things, Mitsuba scenes written from Mitsuba's own docs)."""

import numpy as np
import pytest

import rcq.cli as cli
from tests.conftest import no_figures

# ---------------------------------------------------------------------------------------------------------
# 1. a sweep into a project folder that already holds the user's own earlier/


def test_fresh_keeps_the_users_own_earlier_folder(tmp_path, capsys, monkeypatch):
    """A user sweeps into the project folder that holds their scene and a folder of their own renders named
    ``earlier/`` (``earlier/keep.txt``, ``earlier/old_render.exr``), sweeps again with other parameters (rcq
    sets the first sweep's images aside in that ``earlier/``), then sweeps again with ``--fresh``. Before:
    ``--fresh`` removed ``earlier/`` whole (``shutil.rmtree``), the user's two files with it, though the same
    flag leaves the user's own files beside the sweep's in the folder itself. Now it removes the files earlier
    sweeps set there (records, images, tables, differences: 10 of the 12) and keeps the user's two, said in a
    line; an ``earlier/`` holding sweeps' files alone still goes whole."""
    from rcq.analysis import sweep as sw

    # (session 35: each setting timed by one warm render, not the rule's 3 or more of these 8^2 renders: what is
    # checked here is the files and the lines, not the times)
    monkeypatch.setattr(sw, "WARM_MIN", 1)
    monkeypatch.setattr(sw, "WARM_SECONDS", 0.0)
    from rcq.analysis import plots

    # (and no contact sheet drawn: matplotlib's 3.1 of the test's 8.7 s, measured; the files checked are the renders',
    # records' and tables')
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    out = tmp_path / "project"
    mine = out / "earlier"
    mine.mkdir(parents=True)
    (mine / "keep.txt").write_text("my notes\n", encoding="utf-8")
    (mine / "old_render.exr").write_bytes(b"not rcq's")
    (out / "notes.txt").write_text("beside\n", encoding="utf-8")

    def sweep(*args):
        assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(out), *args]) == 0
        return capsys.readouterr().out

    sweep("--param", "samples_per_voxel=1,2")
    said = sweep("--param", "termination=0,0.1")
    assert "moved to" in said, said
    moved = {p.name for p in mine.iterdir()} - {"keep.txt", "old_render.exr"}
    assert {"samples_per_voxel-1.exr", "samples_per_voxel-1.json", "samples_per_voxel-2.exr",
            "results.json"} <= moved, moved
    said = sweep("--param", "samples_per_voxel=1,2", "--fresh")
    assert {p.name for p in mine.iterdir()} == {"keep.txt", "old_render.exr"}
    assert (mine / "keep.txt").read_text(encoding="utf-8") == "my notes\n"
    assert (mine / "old_render.exr").read_bytes() == b"not rcq's"
    assert (out / "notes.txt").read_text(encoding="utf-8") == "beside\n"
    assert "keeps 2 entries that no sweep set there (keep.txt, old_render.exr)" in said, said
    assert said.count("s elapsed") == 2  # --fresh rendered both again

    # an earlier/ of sweeps' files alone goes whole, as before
    other = tmp_path / "other"
    for param in ("samples_per_voxel=1,2", "termination=0,0.1"):
        assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(other), "--param", param]) == 0
    assert (other / "earlier" / "samples_per_voxel-1.exr").is_file()
    assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(other), "--param", "termination=0,0.1",
                     "--fresh"]) == 0
    assert not (other / "earlier").exists()
    assert "no sweep set there" not in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------------------
# 2. a cylinder capped by disks the user turned by hand


_CYLINDER = """<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
    <emitter type="constant"/>
    <medium type="heterogeneous" id="m">
        <float name="albedo" value="0"/>
        <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/>
            <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform></volume>
    </medium>
    <shape type="cylinder" id="cyl"><float name="radius" value="0.7"/>
        <point name="p0" value="0, -0.8, 0"/><point name="p1" value="0, 0.8, 0"/>
        <bsdf type="null"/><ref id="m" name="interior"/></shape>
    <shape type="disk"><transform name="to_world"><scale value="0.7"/><rotate x="1" angle="TOP"/>
        <translate value="0, 0.8, 0"/></transform><bsdf type="null"/><ref id="m" name="interior"/></shape>
    <shape type="disk"><transform name="to_world"><scale value="0.7"/><rotate x="1" angle="BOTTOM"/>
        <translate value="0, -0.8, 0"/></transform><bsdf type="null"/><ref id="m" name="interior"/></shape>
</scene>
"""


@pytest.mark.parametrize("top, bottom, rims", [
    (90, -90, ["p0 (0, -0.8, 0)", "p1 (0, 0.8, 0)"]),  # both turned in
    (90, 90, ["p1 (0, 0.8, 0)"]),                     # the top one alone
])
def test_a_cylinder_with_caps_rotated_by_hand_names_each_cap_facing_in(tmp_path, capsys, top, bottom, rims):
    """A user caps a y-axis ``cylinder`` (p0 at y = -0.8, p1 at y = 0.8) with two ``disk`` shapes turned
    onto the rims by ``<rotate x="1" angle=.../>``, as Mitsuba's docs place a disk, and turns them the wrong
    way. A disk faces its local +z, which ``rotate x 90`` takes to -y (y cos - z sin, with z = 1: -1): at the
    top rim that faces into the cylinder, and ``rotate x -90`` (+y) at the bottom one does too. Before, the
    error named one cap, as 'Disk', on no rim, and advised "flip_normals=true on the disk at p0, none at p1",
    which for the top cap facing in is the wrong way round. Now it names every cap facing in by its rim (p0 or
    p1 and its centre) and gives each the same remedy, with what a disk's facing is; the right turns (-90 at
    the top, 90 at the bottom) render."""
    import mitsuba as mi

    mi.VolumeGrid(np.full((4, 4, 4, 1), 0.5, np.float32)).write(str(tmp_path / "blob.vol"))
    xml = tmp_path / "tube.xml"
    xml.write_text(_CYLINDER.replace("TOP", str(top)).replace("BOTTOM", str(bottom)), encoding="utf-8")
    assert cli.main(["render", str(xml), "-o", str(tmp_path / "x.exr"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "face" in err and "into the cylinder" in err and "'cyl'" in err, err
    for rim in rims:
        assert f"{rim}" in err, err
    assert len(rims) == 2 or "p0 (0, -0.8, 0)" not in err, err
    assert "none at p1" not in err and "flip_normals=true on that disk" in err, err
    xml.write_text(_CYLINDER.replace("TOP", "-90").replace("BOTTOM", "90"), encoding="utf-8")
    assert cli.main(["render", str(xml), "-o", str(tmp_path / "x.exr"), "-q"]) == 0


# ---------------------------------------------------------------------------------------------------------
# 3. compare on a scene of two cameras


_TWO_CAMERAS = """<scene version="3.0.0">
    <default name="res" value="12"/>
    <integrator type="raycast"/>
    <medium type="heterogeneous" id="fog">
        <float name="albedo" value="0"/> <float name="scale" value="2"/>
        <volume type="gridvolume" name="sigma_t"><string name="filename" value="data/fog.vol"/>
            <boolean name="accel" value="false"/>
            <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform></volume>
    </medium>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
            <rfilter type="box"/></film>
    </sensor>
    SECOND
    <emitter type="constant"/>
    <shape type="cube"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
</scene>
"""
_INSIDE = """<sensor type="perspective" id="inside"><float name="fov" value="70"/>
        <transform name="to_world"><lookat origin="0.2, 0.1, 0.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <ref id="fog" name="medium"/>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/></film>
    </sensor>"""


# slow tier (session 34): [one camera] (the control: the same scene without its second camera, no NOTE); the default
# run keeps the NOTE of the two cameras, printed under -q and in compare.json's findings, in [two cameras]
@pytest.mark.parametrize("cameras", [pytest.param(2, id="two cameras"),
                                     pytest.param(1, id="one camera", marks=pytest.mark.slow)])
def test_compare_of_a_scene_with_two_cameras_says_which_it_tests(tmp_path, capsys, cameras, monkeypatch):
    """A user's volpath scene has two cameras, the first outside the fog's cube and a second, ``inside``,
    in it (``<ref id="fog" name="medium"/>``), and runs ``rcq compare`` on it. compare renders the first sensor
    only (it has no ``-s``), and before it said nothing of the second: the PASS read as the scene's. Now a NOTE
    says how many sensors there are and which one was tested (printed under ``-q`` too, and in compare.json's
    findings); a scene of one camera gets no such NOTE."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import json

    import mitsuba as mi

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0
    mi.VolumeGrid(np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.1).astype(np.float32)[..., None]
                  ).write(str(tmp_path / "data" / "fog.vol"))
    for second, said in ((_INSIDE, True),) if cameras == 2 else (("", False),):
        xml = tmp_path / "two.xml"
        xml.write_text(_TWO_CAMERAS.replace("SECOND", second), encoding="utf-8")
        out = tmp_path / ("two" if said else "one")
        assert cli.main(["compare", str(xml), "-o", str(out), "--quick", "--res", "12", "-q"]) == 0
        text = capsys.readouterr().out
        findings = json.loads((out / "compare.json").read_text(encoding="utf-8"))["findings"]
        note = "NOTE: the scene has 2 sensors: compare renders and tests its first (sensor 0"
        assert (note in text) == said and any(note in f for f in findings) == said, (text, findings)
        assert "PASS" in text, text


# ---------------------------------------------------------------------------------------------------------
# 4. compare on a scene that renders black


_SUN_ONLY = _TWO_CAMERAS.replace("SECOND", "").replace(
    '<emitter type="constant"/>',
    '<emitter type="directional"><vector name="direction" value="-0.3, -1, -0.5"/>'
    '<rgb name="irradiance" value="3"/></emitter>')


# slow tier (session 34): [0-True-0-True], the fog under a sky compared (PASS); the default run keeps both refusals,
# the fog scattering the sun compared (PASS; kept as the cheapest rcq compare of single scattering against volpath
# among the compares that session 34 moved, 4.7 cold s) and the sky's scene not taken for black by the same check
# (rcq.renderer.dark_scene_message) in ::test_render_of_a_scene_bound_to_be_black_says_why
@pytest.mark.parametrize("albedo, sky, code, early", [
    ("0", False, 2, True),     # absorbs only, lit by a sun alone: black in both renderers
    ("0", False, 2, False),    # the same, its check before the renders switched off: the check after them
    pytest.param("0", True, 0, True, marks=pytest.mark.slow),     # a sky behind it: the transmittance is tested
    ("0.8", False, 0, True),   # scattering the sun: its single scattering is tested
])
def test_compare_of_a_scene_that_renders_black_refuses_to_pass(tmp_path, capsys, monkeypatch, albedo, sky, code,
                                                               early):
    """A user compares an absorbing fog (albedo 0) lit by a directional light alone, no environment. A
    directional light is never seen directly and an absorbing medium sends none of it to the camera, so both
    renderers' images are exactly 0 in every pixel and batch. Before, compare said "agree: ... max|t|=0.00 over
    0 values" and PASS, exit 0: a verdict on nothing (any raycast would pass). Now it refuses (exit 2) before
    rendering, saying that every pixel's colour is 0 and why (no environment, no scattering) and what gives it
    something to test; and an agreement that tested no value is refused after the renders too (``early``
    False: the check before them switched off, as for a scene it does not foresee), saying that both images
    are 0. The same fog under a sky, or scattering the sun (albedo 0.8), is tested as before and agrees."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import mitsuba as mi

    import rcq.analysis.compare as compare

    if not early:
        monkeypatch.setattr(compare, "dark_scene_message", lambda scene, grids: None)

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0
    mi.VolumeGrid(np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.1).astype(np.float32)[..., None]
                  ).write(str(tmp_path / "data" / "fog.vol"))
    text = _SUN_ONLY.replace('<float name="albedo" value="0"/>', f'<float name="albedo" value="{albedo}"/>')
    if sky:
        text = text.replace("<shape", '<emitter type="constant"/>\n    <shape')
    xml = tmp_path / "sun.xml"
    xml.write_text(text, encoding="utf-8")
    assert cli.main(["compare", str(xml), "-o", str(tmp_path / "out"), "--quick", "--res", "12", "-q"]) == code
    got = capsys.readouterr()
    if code == 2:
        said = "compare: every pixel's colour is 0" if early else \
            "compare: nothing to test: both images are 0 in all 144 pixels"
        assert said in got.err and "PASS on nothing" in got.err or not early, got.err
        assert said in got.err and "no environment emitter" in got.err and "albedo 0" in got.err, got.err
        assert "PASS" not in got.out and got.err.count("every pixel's colour is 0") <= 1, (got.out, got.err)
    else:
        assert "PASS: raycast and volpath agree" in got.out and "nothing to test" not in got.err, (got.out, got.err)


_AREA = ('<shape type="rectangle"><transform name="to_world"><translate value="0, 0, -2"/></transform>'
         '<emitter type="area"/></shape>\n    <shape')


@pytest.mark.parametrize("albedo, extra, dark", [
    ("0", "", True),                                    # absorbs only, a sun alone: black
    ("0", '<emitter type="constant"/>\n    <shape', False),  # a sky behind it
    ("0.8", "", False),                                 # it scatters the sun
    ("0", _AREA, False),                                # an area light behind it, seen through it
])
def test_render_of_a_scene_bound_to_be_black_says_why(monkeypatch, tmp_path, capsys, albedo, extra, dark):
    """The user of the test above renders the scene with ``rcq render``: before, a black image and nothing
    said (the image is right: volpath's is black too). Now raycast warns, once, that every pixel's colour is
    0 and why (a directional light is never seen directly; an absorbing medium sends none of it to the camera),
    naming what shows the medium. Not said where the image can hold light: under a sky, with scattering, or
    with an area light (a rectangle behind the fog: volpath sees it through the fog; raycast, which draws
    media only, warns of that shape instead and renders black here); the black image is checked to be black,
    and the sky's and the sun's not, so that the warning's claim is the image's."""
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    import mitsuba as mi

    from rcq.io import images as io

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0
    mi.VolumeGrid(np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.1).astype(np.float32)[..., None]
                  ).write(str(tmp_path / "data" / "fog.vol"))
    text = _SUN_ONLY.replace('<float name="albedo" value="0"/>', f'<float name="albedo" value="{albedo}"/>')
    if extra:
        text = text.replace("<shape", extra, 1)
    xml = tmp_path / "sun.xml"
    xml.write_text(text, encoding="utf-8")
    assert cli.main(["render", str(xml), "-o", str(tmp_path / "x.exr"), "-q"]) == 0
    err = capsys.readouterr().err
    img = io.read_exr(str(tmp_path / "x.exr"))
    assert ("every pixel's colour is 0" in err) == dark, err
    if extra != _AREA:
        assert (float(np.abs(img[..., :3]).max()) == 0.0) == dark, float(np.abs(img[..., :3]).max())
    else:
        assert "draws media only" in err, err
    if dark:
        assert err.count("every pixel's colour is 0") == 1 and "DirectionalEmitter" in err, err


# ---------------------------------------------------------------------------------------------------------
# 5. an RGB extinction grid in one of two media


_TWO_MEDIA = """<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
    <emitter type="constant"/>
    <shape type="cube"><transform name="to_world"><scale value="0.4"/><translate value="-0.6, 0, 0"/></transform>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="grey.vol"/>
                <transform name="to_world"><scale value="0.8"/><translate value="-1, -0.4, -0.4"/></transform>
            </volume></medium></shape>
    <shape type="sphere"><float name="radius" value="0.4"/><point name="center" value="0.6, 0, 0"/>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="rgb.vol"/>
                <transform name="to_world"><scale value="0.8"/><translate value="0.2, -0.4, -0.4"/></transform>
            </volume></medium></shape>
</scene>
"""


def test_an_rgb_extinction_grid_of_two_media_is_named_by_its_shape(tmp_path, capsys, monkeypatch):
    """A user's scene holds two media without ids, a cube's (one channel) and a sphere's, whose grid they wrote
    from an RGB array of three different channels (a coloured smoke, as volpath renders it). raycast needs one
    channel and refuses it; before, the error said "the 'sigma_t' grid has 3 channels" and named it only by
    mi.traverse's key, 'object_<address>.interior_medium.sigma_t.data' (an XML element of no name, a number
    that changes each run): which of the two? Now it names the element, ``<shape type="sphere">``, and keeps
    the key for Python (said so); the cube's grid is not named."""
    # review266: physical mode renders a coloured sigma_t one march per channel; its refusal, checked here,
    # is the code with that switch off
    monkeypatch.setattr("rcq.renderer.BY_CHANNEL", False)
    import mitsuba as mi

    z, y, x = np.mgrid[0:4, 0:4, 0:4] / 3.0
    grey = (0.5 + 0.5 * x).astype(np.float32)
    mi.VolumeGrid(grey[..., None]).write(str(tmp_path / "grey.vol"))
    mi.VolumeGrid(np.stack([grey, 0.5 * grey, 2.0 * grey], -1)).write(str(tmp_path / "rgb.vol"))
    xml = tmp_path / "two.xml"
    xml.write_text(_TWO_MEDIA, encoding="utf-8")
    assert cli.main(["render", str(xml), "-o", str(tmp_path / "x.exr"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "the 'sigma_t' grid of <shape type=\"sphere\"> has 3 channels" in err, err
    assert "cube" not in err and "(from Python) give mi.traverse's" in err, err


def test_run_compare_keeps_its_warnings_once(monkeypatch, tmp_path):
    """review223's ``_sensor_label`` was inserted between review195's ``@warnings_once()`` and ``run_compare``, so
    the decorator moved onto the label and a Python caller of ``run_compare`` got each repeated warning again
    (``rcq compare`` hid it: the CLI wraps every command in ``warnings_once``). The comparison itself is replaced
    by one that warns the same text three times: ``run_compare`` must show it once (before the fix: three times)."""
    import warnings

    import rcq.analysis.compare as C

    def fake(*args, **kwargs):
        for _ in range(3):
            warnings.warn("the same text", UserWarning, stacklevel=1)
        return {}

    monkeypatch.setattr(C, "_compare", fake)
    shown = []
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        monkeypatch.setattr(warnings, "showwarning", lambda m, *a, **k: shown.append(str(m)))
        C.run_compare("unused.xml", str(tmp_path / "out"))
    assert shown == ["the same text"], shown
    assert C._sensor_label.__name__ == "_sensor_label" and not hasattr(C._sensor_label, "__wrapped__")


def test_fresh_keeps_a_users_files_named_like_an_option(tmp_path, capsys, monkeypatch):
    """session 25's reader: ``--fresh`` took any image in ``earlier/`` whose name starts with an option's name
    and a '-' for a sweep's (a pattern of ``option-anything``): the user's ``earlier/tf-notes.png`` and
    ``earlier/shading-draft.png`` were removed with the sweeps' files. Now only images named as a combination
    that the earlier sweeps' records or tables name go: here also an image whose record was lost (a render cut
    short between its image and its record: ``samples_per_voxel-2.exr`` without its .json, named by the moved
    results.json's params)."""
    # (session 36: one warm render a setting and no contact sheet drawn, as session 35's
    # test_review223.py::test_fresh_keeps_the_users_own_earlier_folder: what is checked is the files and lines)
    from rcq.analysis import plots
    from rcq.analysis import sweep as _sw

    monkeypatch.setattr(_sw, "WARM_MIN", 1)
    monkeypatch.setattr(_sw, "WARM_SECONDS", 0.0)
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    out = tmp_path / "project"
    mine = out / "earlier"
    mine.mkdir(parents=True)
    for name in ("tf-notes.png", "shading-draft.png"):
        (mine / name).write_bytes(b"the user's")

    def sweep(*args):
        assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(out), *args]) == 0
        return capsys.readouterr().out

    sweep("--param", "samples_per_voxel=1,2")
    sweep("--param", "termination=0,0.1")
    assert (mine / "samples_per_voxel-2.json").is_file() and (mine / "results.json").is_file()
    (mine / "samples_per_voxel-2.json").unlink()  # the record lost: its image is named by the table alone
    said = sweep("--param", "samples_per_voxel=1,2", "--fresh")
    assert {p.name for p in mine.iterdir()} == {"tf-notes.png", "shading-draft.png"}, said
    assert all((mine / n).read_bytes() == b"the user's" for n in ("tf-notes.png", "shading-draft.png"))


def test_fresh_and_tidy_judge_a_sweeps_files_by_their_contents(tmp_path, capsys, monkeypatch):
    """session 25's second reader: ``--fresh`` still removed ``earlier/``'s results.csv, results.json and
    reference.png by their names (a user's own ``patient,dose`` table and notes went with the folder), and a
    sweep moved a user's ``tf-notes.png`` and ``shading-draft.png`` from the folder itself into ``earlier/`` as
    "image files of renders cut short before their records" (one pattern of any option's name, then anything).
    Now a sweep's files are told by what they hold (records, a sweep's results.json and results.csv header, a
    reference.json record) and a record-less image by the orders of parameter names the folder's records and
    tables hold: the user's five files stay where they are, byte for byte."""
    # (session 36: one warm render a setting and no contact sheet drawn, as session 35's
    # test_review223.py::test_fresh_keeps_the_users_own_earlier_folder: what is checked is the files and lines)
    from rcq.analysis import plots
    from rcq.analysis import sweep as _sw

    monkeypatch.setattr(_sw, "WARM_MIN", 1)
    monkeypatch.setattr(_sw, "WARM_SECONDS", 0.0)
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    out = tmp_path / "project"
    mine = out / "earlier"
    mine.mkdir(parents=True)
    theirs = {mine / "results.csv": b"patient,dose\n1,2\n", mine / "results.json": b'{"mine": 1}',
              mine / "reference.png": b"my reference photo", out / "tf-notes.png": b"notes",
              out / "shading-draft.png": b"draft"}
    for path, data in theirs.items():
        path.write_bytes(data)

    def sweep(*args):
        assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(out), *args]) == 0
        return capsys.readouterr().out

    said = sweep("--param", "samples_per_voxel=1,2")
    assert "cut short" not in said, said
    assert all(path.read_bytes() == data for path, data in theirs.items())
    said = sweep("--param", "samples_per_voxel=1,2", "--fresh")
    assert all(path.read_bytes() == data for path, data in theirs.items()), said
    assert {p.name for p in mine.iterdir()} == {"results.csv", "results.json", "reference.png"}
