"""Review 90: a sweep over two axes one of whose combinations cannot be rendered (``order=post`` with
``interpolation=goss``) renders the others and says which it skipped and why."""

import csv
import json
import shutil

import pytest

from rcq import cli
from tests.conftest import no_figures

SWEEP = ["sweep", "demo", "--param", "order=post,pre", "--param", "interpolation=trilinear,goss",
         "-D", "res=8", "--spp", "1"]
SKIPPED = "order-post_interpolation-goss"
RENDERED = ["order-post_interpolation-trilinear", "order-pre_interpolation-trilinear", "order-pre_interpolation-goss"]
WHY = "interpolation='goss' needs order='pre'"


def _run(args, capsys):
    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _records(out):
    table = json.loads((out / "results.json").read_text("utf-8"))
    return table, {r["name"]: r for r in table["records"]}


@pytest.fixture
def sheet_texts(monkeypatch):
    """The titles the contact sheet writes (matplotlib's Figure.text, recorded)."""
    from matplotlib.figure import Figure

    said = []
    real = Figure.text

    def text(self, x, y, s, *a, **kw):
        said.append(s)
        return real(self, x, y, s, *a, **kw)

    monkeypatch.setattr(Figure, "text", text)
    return said


def test_the_valid_combinations_render_and_the_invalid_one_is_skipped(tmp_path, capsys, sheet_texts):
    """``rcq sweep demo --param order=post,pre --param interpolation=trilinear,goss -o DIR -D res=8``: the
    report's two axes at once.

    Before: exit 2 and nothing written: "sweep: --param order=post --param interpolation=goss:
    interpolation='goss' needs order='pre' ...", the 3 valid combinations of 4 unrendered. Now: exit 0, the 3
    rendered ([1/3] .. [3/3]), the fourth said skipped with its reason in a progress line, in results.json
    (its record's ``skipped``, the table's ``skipped``), in results.csv's ``skipped`` column and on its cell of
    the contact sheet; no image of it. The first parameter (order) is differenced: pre/trilinear against
    post/trilinear (a difference, diff_to set), pre/goss has no difference (its previous value, post/goss,
    has no image): ``diff_to`` null, ``diff`` saying so, no diff_ PNG, "vs post: skipped" on the sheet."""
    out = tmp_path / "sw"
    rc, said, err = _run(SWEEP + ["-o", str(out)], capsys)
    assert rc == 0, err
    assert f"skipped {SKIPPED} (order=post, interpolation=goss): {WHY}" in said, said
    assert "[3/3] order-pre_interpolation-goss" in said and "[4/" not in said, said
    assert f"3 renders (1 combination skipped: {SKIPPED}; why in results.json)" in said, said
    for name in RENDERED:
        assert (out / f"{name}.exr").is_file() and (out / f"{name}.png").is_file()
    assert not list(out.glob(f"*{SKIPPED}*")), sorted(p.name for p in out.iterdir())
    table, recs = _records(out)
    assert list(table["skipped"]) == [SKIPPED] and table["skipped"][SKIPPED].startswith(WHY)
    assert len(table["records"]) == 4 and recs[SKIPPED]["skipped"].startswith(WHY)
    assert "seconds" not in recs[SKIPPED] and "key" not in recs[SKIPPED]
    assert recs["order-pre_interpolation-trilinear"]["diff_to"] == "order-post_interpolation-trilinear"
    assert recs["order-pre_interpolation-trilinear"]["max_abs_diff"] > 0
    goss = recs["order-pre_interpolation-goss"]
    assert goss["diff_to"] is None and "max_abs_diff" not in goss and goss["seconds"] > 0
    assert goss["diff"] == f"no difference: the previous value, order=post ({SKIPPED}), was skipped (no image)"
    assert (out / "diff_order-pre_interpolation-trilinear.png").is_file()
    assert not (out / "diff_order-pre_interpolation-goss.png").is_file()
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        rows = {(r["order"], r["interpolation"]): r for r in csv.DictReader(fh)}
    assert len(rows) == 4 and rows[("post", "goss")]["skipped"].startswith(WHY)
    assert rows[("post", "goss")]["seconds"] == "" and rows[("pre", "goss")]["skipped"] == ""
    assert (out / "contact_sheet.png").is_file()
    assert any(t.startswith("order=post\ninterpolation=goss\nskipped:") for t in sheet_texts), sheet_texts
    assert "vs post: skipped" in sheet_texts and "vs post: max" in " ".join(sheet_texts), sheet_texts


def test_a_resumed_sweep_skips_it_again_and_sets_aside_an_image_under_its_name(tmp_path, capsys, monkeypatch):
    """The same sweep run again, then with a stale image and record under the skipped combination's name
    (left by an earlier run: a copy of post/trilinear's), then with ``--fresh``.

    Before: each run refused (exit 2), as the first. Now: the rerun keeps the 3 images ("done before, kept"
    3 times, nothing rendered) and skips the fourth again, not taking it for missing; the stale files under
    its name are moved into earlier/ (not this sweep's: its combination renders nothing) and the tables
    still name it skipped; ``--fresh`` renders the 3 again (no "kept"), removes earlier/, and skips it."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    out = tmp_path / "sw"
    assert _run(SWEEP + ["-o", str(out)], capsys)[0] == 0
    rc, said, err = _run(SWEEP + ["-o", str(out)], capsys)
    assert rc == 0, err
    assert said.count("done before, kept") == 3 and f"skipped {SKIPPED}" in said and "re-rendered" not in said, said
    table, recs = _records(out)
    assert all(recs[n]["kept"] is True for n in RENDERED) and "kept" not in recs[SKIPPED]
    assert list(table["skipped"]) == [SKIPPED]

    src = "order-post_interpolation-trilinear"
    for ext in (".exr", ".png"):
        shutil.copy(out / f"{src}{ext}", out / f"{SKIPPED}{ext}")
    rec = json.loads((out / f"{src}.json").read_text("utf-8"))
    rec.update(config={"order": "post", "interpolation": "goss"}, name=SKIPPED)
    (out / f"{SKIPPED}.json").write_text(json.dumps(rec), "utf-8")
    rc, said, err = _run(SWEEP + ["-o", str(out)], capsys)
    assert rc == 0, err
    assert said.count("done before, kept") == 3 and "moved to" in said, said
    assert sorted(p.name for p in (out / "earlier").iterdir()) == sorted(f"{SKIPPED}{e}" for e in
                                                                        (".exr", ".png", ".json"))
    assert not list(out.glob(f"{SKIPPED}*"))
    table, recs = _records(out)
    assert recs[SKIPPED].get("skipped", "").startswith(WHY) and "seconds" not in recs[SKIPPED]

    rc, said, err = _run(SWEEP + ["-o", str(out), "--fresh"], capsys)
    assert rc == 0, err
    assert "done before, kept" not in said and said.count(" s (first ") == 3 and f"skipped {SKIPPED}" in said, said
    assert not (out / "earlier").exists() and not list(out.glob(f"*{SKIPPED}*"))
    table, recs = _records(out)
    assert all(recs[n]["kept"] is False for n in RENDERED) and list(table["skipped"]) == [SKIPPED]


@pytest.mark.parametrize("extra, said", [
    # the invalid combination as the reference: its errors would be against no image
    (["--reference", "order=post", "--reference", "interpolation=goss"],
     "sweep: --reference order=post --reference interpolation=goss: interpolation='goss' needs order='pre'"),
    # no combination renders: the error as before
    (["--param", "order=post", "--param", "interpolation=goss"],
     "sweep: --param order=post --param interpolation=goss: interpolation='goss' needs order='pre'"),
    # a bad value in one combination of several that render: refused as before, before anything is written
    (["--param", "order=post,pre", "--param", "samples_per_voxel=0.1,1"],
     "sweep: --param order=post --param samples_per_voxel=0.1: 'samples_per_voxel' must lie in [0.5, 64]"),
    # a value that no combination can use (order is post in every one): refused, not half the sweep skipped
    (["--param", "interpolation=trilinear,goss", "--param", "f=1,2"],
     "no combination of this sweep can use --param interpolation=goss"),
])
def test_what_still_refuses_the_whole_sweep(tmp_path, capsys, extra, said):
    """Where skipping would hide a mistake, the sweep is refused with nothing written (exit 2).

    Before, the first was refused by the same combination as a --param ("sweep: --param order=post --param
    interpolation=goss: ..."); now as the --reference, adding that a reference must render. The second and
    third, before and now alike (the error of the first combination that fails). The fourth,
    ``interpolation=trilinear,goss`` on demo's ``order=post`` swept with ``f=1,2``, would skip 2 of 4
    combinations (every goss one): refused, as before, now naming goss as usable by no combination. The
    reference's case sweeps the first test's two axes."""
    out = tmp_path / "sw"
    base = ["sweep", "demo", "-D", "res=8", "--spp", "1", "-o", str(out)]
    if extra[0] == "--reference":
        base += SWEEP[2:6]
    rc, _, err = _run(base + extra, capsys)
    assert rc == 2 and said in err, err
    assert not out.exists()


def test_no_effect_needs_two_rendered_values_to_compare():
    """:func:`rcq.analysis.sweep.no_effect` on made-up digests of a 2 x 2 sweep of a (1, 2) and b (x, y)
    whose (2, x) and (1, y) were skipped: (1, x) and (2, y) rendered, no two images differ in one parameter
    only. Before: both a and b named as having no effect, "its 2 values gave the same image, bit for bit",
    from rows of one image each (nothing compared). Now: neither. With (2, x) rendered as (1, x)'s image,
    a is named (that row compares its two values), b not (no row of b has two images)."""
    from rcq.analysis.sweep import no_effect

    params = [("a", ["1", "2"]), ("b", ["x", "y"])]
    assert no_effect(params, {("1", "x"): "P", ("2", "y"): "Q"}) == {}
    assert list(no_effect(params, {("1", "x"): "P", ("2", "x"): "P", ("2", "y"): "Q"})) == ["a"]


def test_on_dask_workers_the_same_three_render_and_the_fourth_is_skipped(tmp_path, capsys, monkeypatch):
    """The first test's sweep with ``--workers 2`` (a local Dask cluster: results come back as they finish,
    by their task's index, which now counts the rendered combinations only).

    Before: refused as serially. Now: the same 3 images, bit for bit, as the serial run's, each under its own
    combination's name, and the same skipped one."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    serial, dask = tmp_path / "serial", tmp_path / "dask"
    assert _run(SWEEP + ["-o", str(serial), "-q"], capsys)[0] == 0
    rc, _, err = _run(SWEEP + ["-o", str(dask), "-q", "--workers", "2"], capsys)
    assert rc == 0, err
    for name in RENDERED:
        assert (serial / f"{name}.exr").read_bytes() == (dask / f"{name}.exr").read_bytes(), name
    a, b = _records(serial)[1], _records(dask)[1]
    assert a[SKIPPED] == b[SKIPPED] and "skipped" in a[SKIPPED]
    assert all(a[n]["key"] == b[n]["key"] and a[n].get("max_abs_diff") == b[n].get("max_abs_diff") for n in RENDERED)


# ---------------------------------------------------------------------------------------------------------
# 2. rcq compare --media-only: shapes of included files and of shape groups


def _included_scene(tmp_path, version="3.0.0"):
    """A homogeneous cube's medium (conftest's scene: a sky, a camera on +z) with three shapes rcq does not
    draw: a rectangle 'backdrop' in parts/back.xml (<include>d by the scene, of scene ``version``), a disk
    'floor' in parts/floor.xml (included by back.xml, found beside it as Mitsuba finds it), and an instance
    'wall' of a shape group holding a diffuse rectangle."""
    from tests.conftest import homogeneous_cube_xml

    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "back.xml").write_text(f"""<scene version="{version}">
    <shape type="rectangle" id="backdrop">
        <transform name="to_world"><scale value="5"/><translate value="0, 0, -2"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <include filename="floor.xml"/>
</scene>""", encoding="utf-8")
    (tmp_path / "parts" / "floor.xml").write_text("""<scene version="3.0.0">
    <shape type="disk" id="floor">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/><translate value="0, -1.5, 0"/>
        </transform>
    </shape>
</scene>""", encoding="utf-8")
    shapes = """
    <include filename="parts/back.xml"/>
    <shape type="shapegroup" id="group"><shape type="rectangle" id="w"><bsdf type="diffuse"/></shape></shape>
    <shape type="instance" id="wall"><ref id="group"/>
        <transform name="to_world"><translate value="0, 0, -3"/></transform>
    </shape>"""
    homogeneous_cube_xml(tmp_path / "scene.xml", shapes=shapes)
    return str(tmp_path / "scene.xml")


def test_media_only_leaves_out_shapes_of_included_files_and_instances(tmp_path, capsys, monkeypatch):
    """``rcq compare scene.xml --media-only --quick --res 8`` on :func:`_included_scene`.

    Before: exit 2, "--media-only left in 3 shape(s) that are no medium's boundary ('backdrop' (Rectangle),
    'floor' (Disk), 'wall' (Instance)): they are not top-level <shape>s of the scene file (an included file or
    a shape group); remove them from a copy of the scene". Now: the included files holding shapes are inlined
    (as Mitsuba reads them: floor.xml found beside back.xml) and their shapes left out, the instance and its
    group too: the media-only scene has the cube alone (1 shape, every one a medium's boundary), and the
    compare runs (exit 0 or 1: its verdict), saying it left the 3 out by name."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    from rcq.io.scene import load_scene_with
    from rcq.volume.grid import undrawn_shapes

    scene = _included_scene(tmp_path)
    full = load_scene_with(scene, size=8)
    assert undrawn_shapes(full) == ["'backdrop' (Rectangle)", "'floor' (Disk)", "'wall' (Instance)"]
    kept = load_scene_with(scene, size=8, media_only=True)
    assert len(kept.shapes()) == 1 and kept.shapes()[0].is_medium_transition() and undrawn_shapes(kept) == []
    rc, out, err = _run(["compare", scene, "-o", str(tmp_path / "out"), "--quick", "--res", "8", "--media-only"],
                        capsys)
    assert rc in (0, 1), err
    assert "leave out 3 shape(s)" in out + err and "'floor' (Disk)" in out + err, out + err
    report = json.loads((tmp_path / "out" / "compare.json").read_text("utf-8"))
    assert report["media_only"] == {"dropped": ["'backdrop' (Rectangle)", "'floor' (Disk)", "'wall' (Instance)"]}


def test_media_only_names_an_included_file_of_another_version_and_what_to_do(tmp_path, capsys):
    """The same scene whose parts/back.xml is ``<scene version="0.6.0">`` (Mitsuba reads its names by that
    version, upgrading those of a file below 2.0.0; inlined into the 3.0.0 scene they would be read as 3.0.0's,
    so rcq leaves it as it is; review182: a 2.x file is read as a 3.x one, and inlined, so this is 0.6.0, was
    2.0.0).

    Before: "they are not top-level <shape>s of the scene file (an included file or a shape group); remove them
    from a copy of the scene". Now: exit 2 before rendering, naming the file, its version and the scene's, and
    the two ways out (the scene's version, or a copy without those shapes included in its place); the left
    shapes are the two of back.xml (the floor.xml it includes is not reached), the instance no longer."""
    scene = _included_scene(tmp_path, version="0.6.0")
    rc, _, err = _run(["compare", scene, "-o", str(tmp_path / "out"), "--quick", "--res", "8", "--media-only"],
                      capsys)
    assert rc == 2, err
    assert "left in 2 shape(s) that are no medium's boundary ('backdrop' (Rectangle), 'floor' (Disk))" in err, err
    assert "they are in 'parts/back.xml' (<scene version=\"0.6.0\">, the scene's is 3.0.0)" in err, err
    assert "give that file the scene's version" in err and "include the copy" in err, err
    assert not (tmp_path / "out").exists()


def test_media_only_xml_inlines_a_file_included_twice_and_drops_instances(tmp_path):
    """:func:`rcq.io.scene._media_only` by hand: a scene including part.xml twice (a null-BSDF sphere, kept,
    and a diffuse rectangle, dropped, each time: Mitsuba loads both copies), a shape group referenced by an
    instance, and a nested shape group in an instance. Kept: the two spheres; dropped: both rectangles, both
    instances and the group. A file including itself stays an <include> (Mitsuba refuses its recursion)."""
    import xml.etree.ElementTree as ET

    from rcq.io.scene import _media_only

    (tmp_path / "part.xml").write_text("""<scene version="3.0.0">
    <shape type="sphere"><bsdf type="null"/></shape><shape type="rectangle"><bsdf type="diffuse"/></shape>
</scene>""", encoding="utf-8")
    (tmp_path / "loop.xml").write_text('<scene version="3.0.0"><include filename="loop.xml"/>'
                                       '<shape type="rectangle"/></scene>', encoding="utf-8")
    text = """<scene version="3.0.0"><include filename="part.xml"/><include filename="part.xml"/>
    <shape type="shapegroup" id="g"><shape type="sphere"/></shape>
    <shape type="instance" id="i1"><ref id="g"/></shape>
    <shape type="instance" id="i2"><shape type="shapegroup"><shape type="sphere"/></shape></shape>
    </scene>"""
    root = ET.fromstring(_media_only(text, str(tmp_path / "scene.xml")))
    assert [(el.tag, el.get("type")) for el in root] == [("shape", "sphere"), ("shape", "sphere")]
    looped = ET.fromstring(_media_only('<scene version="3.0.0"><include filename="loop.xml"/></scene>',
                                       str(tmp_path / "scene.xml")))
    assert [el.tag for el in looped] == ["include"]
