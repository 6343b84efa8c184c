"""review162: a user's files found where the user put them, by one rule in every command.

A relative file name typed on the command line with a scene (``--raycast tf=``, a ``volume_tf``'s file names,
``rcq sweep``'s ``--param``/``--reference``, a ``-D`` the scene uses as a file name) is looked for in the working
folder and beside the scene (``rcq.io.scene.user_file``); a name written in the scene's XML is found as Mitsuba
finds it (``mi.load_file`` prepends the scene's folder to its file resolver while it loads,
``src/core/python/parser.cpp``; the resolver's own folder is the working folder, ``src/core/fresolver.cpp``).

Each test works as a user from another working folder (``cd work && rcq render ../project/scene.xml ...``) and
names what happened before the fix and what happens now.
"""

from __future__ import annotations

import json

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from rcq.io.images import read_exr

# review156's hand-written raycast scene (a cube of g.vol, a linear TF) and its ramp grid (0.6 x + 0.4 y, 6^3)
from tests.test_review156 import _TF_SCENE, _ramp  # noqa: E402

_WINDOW = '{"type": "window", "lo": 0.3, "hi": 0.6}'
_OTHER = '{"type": "window", "lo": 0.1, "hi": 0.9}'
_LINEAR_POINTS = '<string name="tf_points" value="0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.9"/>'


def _project(tmp_path, monkeypatch):
    """``project/`` (scene.xml, g.vol, window.json) and ``work/``, the working folder; returns both."""
    project, work = tmp_path / "project", tmp_path / "work"
    project.mkdir()
    work.mkdir()
    _ramp(project / "g.vol")
    (project / "window.json").write_text(_WINDOW)
    (project / "scene.xml").write_text(_TF_SCENE.replace('<shape type="cube">', '<shape type="cube" id="box">'))
    monkeypatch.chdir(work)
    return project, work


def _render(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    rc = cli.main(["render", *args, "--spp", "1"])
    said = capsys.readouterr()
    return rc, said.out + said.err


def test_render_raycast_tf_file_beside_the_scene_is_found_as_a_sweeps_is(tmp_path, capsys, monkeypatch):
    """``cd work && rcq render ../project/scene.xml --raycast tf=window.json -o w.exr``, ``window.json`` beside the
    scene only. Before: refused (exit 2), "transfer-function file 'tf' = 'window.json' does not exist in the folders
    Mitsuba's file resolver searches now and the working folder": ``rcq sweep --param tf=window.json`` found it
    there (review156), ``--raycast`` did not. Now exit 0, the line "taken from beside the scene: <path>" said, and
    the image is bit for bit the one the file's absolute path renders (and differs from the scene's own linear TF
    by more than 0.05). A ``window.json`` of other contents in the working folder too: refused (exit 2) naming
    both files; of the same bytes: the working folder's, nothing said. A name in neither: refused naming both
    folders."""
    project, work = _project(tmp_path, monkeypatch)
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", "tf=window.json", "-o", "w.exr")
    assert rc == 0, said
    assert (f"--raycast tf=window.json: no 'window.json' in the working folder; taken from beside the scene: "
            f"{project / 'window.json'}") in said, said
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", f"tf={project / 'window.json'}", "-o", "abs.exr")
    assert rc == 0, said
    np.testing.assert_array_equal(read_exr("w.exr"), read_exr("abs.exr"))
    assert _render(capsys, "../project/scene.xml", "-o", "own.exr")[0] == 0
    assert np.abs(read_exr("w.exr")[..., :3] - read_exr("own.exr")[..., :3]).max() > 0.05
    (work / "window.json").write_text(_OTHER)
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", "tf=window.json", "-o", "two.exr")
    assert rc == 2, said
    assert (f"--raycast tf=window.json names two different files: {str(work / 'window.json')!r} in the working "
            f"folder and {str(project / 'window.json')!r} beside the scene") in said, said
    (work / "window.json").write_text(_WINDOW)
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", "tf=window.json", "-o", "same.exr")
    assert rc == 0 and "beside the scene" not in said, said
    np.testing.assert_array_equal(read_exr("same.exr"), read_exr("w.exr"))
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", "tf=nosuch.json", "-o", "none.exr")
    assert rc == 2, said
    assert (f"--raycast tf=nosuch.json: no TF file 'nosuch.json' in the working folder "
            f"({str(work / 'nosuch.json')!r}) nor beside the scene ({str(project / 'nosuch.json')!r})") in said, said


def test_fit_raycast_tf_file_beside_the_scene_is_found(tmp_path, capsys, monkeypatch):
    """``cd work && rcq fit ../project/scene.xml target.exr --raycast tf=start.json --start scene --iterations 1``,
    ``start.json`` (a linear TF) beside the scene. Before: refused (exit 2), "'start.json' does not exist in the
    folders Mitsuba's file resolver searches now and the working folder". Now exit 0, the line "taken from beside
    the scene" said, and the fit's first loss is 0 (to the printed 3 digits): the target is a render of that very
    TF, so the fit started from the file beside the scene, not another TF."""
    project, _ = _project(tmp_path, monkeypatch)
    (project / "start.json").write_text(json.dumps(
        {"type": "linear", "points": [[0, 0, 0, 0, 0], [0.5, 0.2, 0.9, 0.4, 0.5], [1, 1, 1, 1, 0.9]]}))
    # (review302: the fit renders at termination 0 where the scene gives none; the target too, so that it is the
    # fit's first image: at 1e-3 the first loss was 9.06e-9)
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", f"tf={project / 'start.json'}", "--raycast",
                       "termination=0", "-o", "target.exr")
    assert rc == 0, said
    capsys.readouterr()
    rc = cli.main(["fit", "../project/scene.xml", "target.exr", "--raycast", "tf=start.json", "--start", "scene",
                   "--iterations", "1", "-o", "fitted"])
    said = capsys.readouterr()
    assert rc == 0, said.err
    text = said.out + said.err
    assert "--raycast tf=start.json: no 'start.json' in the working folder; taken from beside the scene" in text
    assert "loss 0 ->" in text, text


def test_an_xml_tf_file_beside_the_scene_survives_a_raycast_option(tmp_path, capsys, monkeypatch):
    """The scene's own XML says ``tf="window.json"`` (beside it, where Mitsuba's resolver finds it while the scene
    loads). ``cd work && rcq render ../project/w.xml`` renders; with any option besides, ``--raycast
    samples_per_voxel=4`` (or ``rcq sweep --param samples_per_voxel=1,4``, or ``set_options`` in Python after the
    load). Before: refused (exit 2), "'window.json' does not exist in the folders Mitsuba's file resolver searches
    now and the working folder": the options' copy looked for the file again after the load, from the working
    folder alone. Now exit 0, and the image is bit for bit the one rendered from the project folder itself (where
    the working folder holds the file); the sweep renders both values; in Python ``set_options`` takes it."""
    project, work = _project(tmp_path, monkeypatch)
    xml = _TF_SCENE.replace('<string name="tf" value="linear"/>', '<string name="tf" value="window.json"/>')
    (project / "w.xml").write_text(xml.replace(_LINEAR_POINTS, ""))
    rc, said = _render(capsys, "../project/w.xml", "--raycast", "samples_per_voxel=4", "-o", "w4.exr")
    assert rc == 0, said
    monkeypatch.chdir(project)
    assert _render(capsys, "w.xml", "--raycast", "samples_per_voxel=4", "-o", str(work / "here.exr"))[0] == 0
    monkeypatch.chdir(work)
    np.testing.assert_array_equal(read_exr("w4.exr"), read_exr("here.exr"))
    capsys.readouterr()
    assert cli.main(["sweep", "../project/w.xml", "--param", "samples_per_voxel=1,4", "--spp", "1", "-o",
                     "sw"]) == 0, capsys.readouterr().err
    np.testing.assert_array_equal(read_exr("sw/samples_per_voxel-4.exr")[..., :3], read_exr("w4.exr")[..., :3])
    scene = mi.load_file(str(project / "w.xml"))
    scene.integrator().set_options(samples_per_voxel=4)
    assert scene.integrator().renderer.options.tf.kind == "window"


def test_a_volume_tf_file_beside_the_scene_is_found_from_the_xml_the_command_line_and_a_sweep(
        tmp_path, capsys, monkeypatch):
    """A volume's own TF file, ``volume_tf`` ``{"box": "window.json"}``, beside the scene, from ``work/``: in the
    scene's XML (``rcq render ../project/v.xml``), on the command line (``--raycast volume_tf=...``) and swept
    (``rcq sweep --param volume_tf=...``). Before: all three refused (exit 2), "'window.json' does not exist in the
    folders Mitsuba's file resolver searches now and the working folder" (the XML's too: the file was first looked
    for at the render, after the load had taken the scene's folder off the resolver; the command line's and the
    sweep's from the working folder alone). Now each exits 0, its image bit for bit the one ``--raycast
    tf=<absolute path>`` renders (the one volume given that TF); the command line's and sweep's say the file was
    taken from beside the scene, and a ``window.json`` of other contents in the working folder is refused naming
    both files."""
    project, work = _project(tmp_path, monkeypatch)
    table = '{"box": "window.json"}'
    xml = (project / "scene.xml").read_text().replace(
        '<integrator type="raycast">', f"<integrator type=\"raycast\">\n<string name=\"volume_tf\" value='{table}'/>")
    (project / "v.xml").write_text(xml)
    assert _render(capsys, "../project/scene.xml", "--raycast", f"tf={project / 'window.json'}", "-o",
                   "want.exr")[0] == 0
    want = read_exr("want.exr")
    rc, said = _render(capsys, "../project/v.xml", "-o", "xml.exr")
    assert rc == 0, said
    np.testing.assert_array_equal(read_exr("xml.exr"), want)
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", f"volume_tf={table}", "-o", "cli.exr")
    assert rc == 0, said
    assert "--raycast volume_tf 'box': window.json: no 'window.json' in the working folder; taken from beside the " \
           f"scene: {project / 'window.json'}" in said, said
    np.testing.assert_array_equal(read_exr("cli.exr"), want)
    capsys.readouterr()
    rc = cli.main(["sweep", "../project/scene.xml", "--param", f"volume_tf={table}", "--spp", "1", "-o", "sw"])
    said = capsys.readouterr()
    assert rc == 0, said.err
    assert "sweep: --param volume_tf 'box': window.json: no 'window.json' in the working folder; taken from beside " \
           "the scene" in said.out + said.err, said
    with open("sw/results.json", encoding="utf-8") as fh:
        stem = json.load(fh)["records"][0]["name"]  # (the sweep's file name of that JSON value)
    np.testing.assert_array_equal(read_exr(f"sw/{stem}.exr")[..., :3], want[..., :3])
    (work / "window.json").write_text(_OTHER)
    rc, said = _render(capsys, "../project/scene.xml", "--raycast", f"volume_tf={table}", "-o", "two.exr")
    assert rc == 2, said
    assert (f"--raycast volume_tf 'box': window.json names two different files: {str(work / 'window.json')!r} in "
            f"the working folder and {str(project / 'window.json')!r} beside the scene") in said, said


@pytest.mark.parametrize("flag", ["--raycast", "--param"])
def test_the_rule_is_one_function_for_every_flag(tmp_path, monkeypatch, flag):
    """The rule itself, on the hard cases, through ``rcq.io.scene.user_tf_files``: a name in the working folder
    becomes its absolute path (review168: kept as typed, the options took it for the file the scene's XML found by
    that name; a sweep's key is the file's contents, unchanged), one beside the scene only becomes its absolute
    path, an absolute name is kept, a built-in kind (``linear``) is no file, a ``volume_tf`` entry given as options
    (``{"tf": "window.json", ...}``) keeps its other options, and a ``volume_tf`` that is no JSON object is left for
    the options to refuse (not refused here as a file)."""
    from rcq.io.scene import user_tf_files

    project, work = _project(tmp_path, monkeypatch)
    scene = str(project / "scene.xml")
    said = []
    assert user_tf_files({"tf": "window.json"}, scene, flag, said.append) == {"tf": str(project / "window.json")}
    assert len(said) == 1 and said[0].startswith(f"{flag} tf=window.json: no 'window.json'"), said
    (work / "mine.json").write_text(_OTHER)
    assert user_tf_files({"tf": "mine.json"}, scene, flag) == {"tf": str(work / "mine.json")}
    assert user_tf_files({"tf": str(work / "x.json")}, scene, flag) == {"tf": str(work / "x.json")}
    assert user_tf_files({"tf": "linear", "tf_points": "0 0 0 0 0"}, scene, flag) == {"tf": "linear",
                                                                                     "tf_points": "0 0 0 0 0"}
    got = user_tf_files({"volume_tf": '{"box": {"tf": "window.json", "tf_lo": 0.2}, "b": "mine.json"}'}, scene, flag)
    assert json.loads(got["volume_tf"]) == {"box": {"tf": str(project / "window.json"), "tf_lo": 0.2},
                                            "b": str(work / "mine.json")}
    assert user_tf_files({"volume_tf": "[1, 2]"}, scene, flag) == {"volume_tf": "[1, 2]"}


def test_a_grid_named_by_d_is_found_by_the_same_rule(tmp_path, capsys, monkeypatch):
    """The scene names its grid ``filename="$vol"`` (``<default name="vol" value="g.vol"/>``), and the user, in
    ``work/``, gives ``-D vol=NAME``. Mitsuba looks beside the scene first, then in the working folder. A name
    found in one of them renders (exit 0; the working folder's ``mine.vol`` as review61 has it). Before: a
    ``g.vol`` of other contents in the working folder too (the last voxel's byte changed) rendered the one
    beside the scene without a word, where the user typed the name in the working folder; now refused (exit 2)
    naming both files, as ``--raycast tf=`` and ``--param tf=`` refuse such a name; the same bytes in both render
    (exit 0). A name found in neither: before, "volume file '<project>/nosuch.vol' does not exist", the scene's
    folder alone; now both folders are named. ``rcq sweep --param vol=g.vol`` is refused alike. The scene's own
    default (no ``-D``) is Mitsuba's to find: beside the scene first, rendered (exit 0) though the working
    folder's ``g.vol`` differs."""
    project, work = _project(tmp_path, monkeypatch)
    xml = _TF_SCENE.replace('<scene version="3.0.0">', '<scene version="3.0.0">\n<default name="vol" value="g.vol"/>')
    (project / "d.xml").write_text(xml.replace('<string name="filename" value="g.vol"/>',
                                               '<string name="filename" value="$vol"/>'))
    raw = bytearray((project / "g.vol").read_bytes())
    (work / "mine.vol").write_bytes(bytes(raw))
    assert _render(capsys, "../project/d.xml", "-D", "vol=mine.vol", "-o", "mine.exr")[0] == 0
    (work / "g.vol").write_bytes(bytes(raw))
    assert _render(capsys, "../project/d.xml", "-D", "vol=g.vol", "-o", "same.exr")[0] == 0
    raw[-1] ^= 1
    (work / "g.vol").write_bytes(bytes(raw))
    rc, said = _render(capsys, "../project/d.xml", "-D", "vol=g.vol", "-o", "two.exr")
    assert rc == 2, said
    assert (f"-D vol=g.vol names two different files: {str(work / 'g.vol')!r} in the working folder and "
            f"{str(project / 'g.vol')!r} beside the scene") in said, said
    capsys.readouterr()
    assert cli.main(["sweep", "../project/d.xml", "--param", "vol=g.vol", "--spp", "1", "-o", "sw"]) == 2
    assert "-D vol=g.vol names two different files" in capsys.readouterr().err
    rc, said = _render(capsys, "../project/d.xml", "-o", "own.exr")
    assert rc == 0, said
    np.testing.assert_array_equal(read_exr("own.exr"), read_exr("same.exr"))
    rc, said = _render(capsys, "../project/d.xml", "-D", "vol=nosuch.vol", "-o", "none.exr")
    assert rc == 2, said
    assert (f"volume file 'nosuch.vol' does not exist beside the scene ({str(project / 'nosuch.vol')!r}) nor in "
            f"the working folder ({str(work / 'nosuch.vol')!r})") in said, said


def test_a_sweep_rerun_after_a_volume_tf_file_was_edited_renders_again(tmp_path, capsys, monkeypatch):
    """A sweep of a scene whose XML gives ``volume_tf`` ``{"box": "window.json"}`` (run from the project folder,
    where the file was found before too), then ``window.json`` edited (lo 0.3 -> 0.1, hi 0.6 -> 0.9) and the sweep
    rerun. Before: the stored image kept, bit for bit the old TF's (the options' key held the JSON text, not the
    file's contents, and the file is no ``filename`` of the scene's digests). Now re-rendered: the image differs
    from the first by more than 0.05 and is bit for bit a fresh sweep's."""
    project, _ = _project(tmp_path, monkeypatch)
    xml = (project / "scene.xml").read_text().replace(
        '<integrator type="raycast">', "<integrator type=\"raycast\">\n<string name=\"volume_tf\" "
                                       "value='{\"box\": \"window.json\"}'/>")
    (project / "v.xml").write_text(xml)
    monkeypatch.chdir(project)
    args = ["sweep", "v.xml", "--param", "samples_per_voxel=1,2", "--spp", "1", "-q"]
    assert cli.main([*args, "-o", "sw"]) == 0, capsys.readouterr().err
    first = read_exr("sw/samples_per_voxel-1.exr")
    (project / "window.json").write_text(_OTHER)
    assert cli.main([*args, "-o", "sw"]) == 0, capsys.readouterr().err
    again = read_exr("sw/samples_per_voxel-1.exr")
    assert np.abs(again[..., :3] - first[..., :3]).max() > 0.05
    assert cli.main([*args, "-o", "fresh"]) == 0, capsys.readouterr().err
    np.testing.assert_array_equal(again, read_exr("fresh/samples_per_voxel-1.exr"))


def test_a_scans_preset_and_tf_file_beside_the_scan_are_found_by_the_same_rule(tmp_path, capsys, monkeypatch):
    """``cd work && rcq render ../project/scan.npy --preset window.json`` (and ``--raycast tf=window.json``, and
    ``rcq scene ../project/scan.npy --preset window.json -o s/scene.xml``), ``window.json`` beside the scan. Before:
    refused (exit 2), "preset file 'window.json' does not exist" (the working folder alone, not said), and the
    ``--raycast`` one "'window.json' does not exist in the folders Mitsuba's file resolver searches now", while a
    scene's ``--raycast tf=`` is found beside the scene. Now each exits 0 saying "taken from beside the scan", the
    preset's image bit for bit the one its absolute path renders and other than the ``auto`` preset's; a name in
    neither folder is refused naming both; a bundled name (``ct-bone``) and ``window:W,L`` are no file."""
    project, work = _project(tmp_path, monkeypatch)
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0
    np.save(project / "scan.npy", (x * 0.6 + y * 0.4).astype(np.float32))
    scan = ["render", "../project/scan.npy", "--res", "8"]
    capsys.readouterr()
    assert cli.main([*scan, "--preset", "window.json", "-o", "p.exr"]) == 0, capsys.readouterr().err
    said = capsys.readouterr()
    assert (f"--preset window.json: no 'window.json' in the working folder; taken from beside the scan: "
            f"{project / 'window.json'}") in said.out + said.err, said
    assert cli.main([*scan, "--preset", str(project / "window.json"), "-o", "abs.exr"]) == 0
    np.testing.assert_array_equal(read_exr("p.exr"), read_exr("abs.exr"))
    assert cli.main([*scan, "-o", "auto.exr"]) == 0
    assert np.abs(read_exr("p.exr")[..., :3] - read_exr("auto.exr")[..., :3]).max() > 0.05
    capsys.readouterr()
    assert cli.main([*scan, "--raycast", "tf=window.json", "-o", "t.exr"]) == 0, capsys.readouterr().err
    assert "--raycast tf=window.json: no 'window.json' in the working folder; taken from beside the scan" in \
        capsys.readouterr().out
    assert cli.main(["scene", "../project/scan.npy", "--preset", "window.json", "-o", "s/scene.xml"]) == 0
    assert cli.main([*scan, "--preset", "nosuch.json", "-o", "n.exr"]) == 2
    err = capsys.readouterr().err
    assert (f"--preset nosuch.json: no preset file 'nosuch.json' in the working folder ({str(work / 'nosuch.json')!r})"
            f" nor beside the scan ({str(project / 'nosuch.json')!r})") in err, err
    assert cli.main([*scan, "--preset", "window:0.4,0.5", "-o", "w.exr"]) == 0, capsys.readouterr().err
    assert "beside the scan" not in capsys.readouterr().out


def test_a_volume_tf_files_key_is_its_contents_and_a_worker_gets_its_absolute_path(tmp_path, monkeypatch):
    """The options' key (what a sweep's stored render is kept by) of ``volume_tf`` ``{"box": "window.json"}``:
    before, the JSON text, so the name relative or absolute gave two keys and an edit of the file none; now the
    file's TF: the relative and the absolute name give one key, an edit of the file (lo 0.3 -> 0.1) another. And
    ``rcq.analysis.distribute.portable`` (the options a Dask worker in another folder is given) made the ``tf``'s
    working-folder name absolute but left a ``volume_tf``'s as typed, which a worker elsewhere would not find;
    now both are absolute, an entry's other options kept, an absolute or missing name left as it is."""
    from rcq.analysis.distribute import portable
    from rcq.options import RaycastOptions

    monkeypatch.chdir(tmp_path)
    (tmp_path / "window.json").write_text(_WINDOW)
    rel = RaycastOptions(tf="linear", tf_points="0 0 0 0 0; 1 1 1 1 1", volume_tf='{"box": "window.json"}')
    absolute = RaycastOptions(tf="linear", tf_points="0 0 0 0 0; 1 1 1 1 1",
                              volume_tf=json.dumps({"box": str(tmp_path / "window.json")}))
    assert rel.key() == absolute.key()
    before = rel.key()
    (tmp_path / "window.json").write_text(_OTHER)
    assert RaycastOptions(tf="linear", tf_points="0 0 0 0 0; 1 1 1 1 1",
                          volume_tf='{"box": "window.json"}').key() != before
    got = portable({"volume_tf": json.dumps({"box": {"tf": "window.json", "tf_lo": 0.2}, "b": "window.json",
                                             "c": "nosuch.json", "d": str(tmp_path / "x.json")})})
    assert json.loads(got["volume_tf"]) == {"box": {"tf": str(tmp_path / "window.json"), "tf_lo": 0.2},
                                            "b": str(tmp_path / "window.json"), "c": "nosuch.json",
                                            "d": str(tmp_path / "x.json")}


def test_a_tf_file_named_by_d_in_both_folders_is_refused(tmp_path, capsys, monkeypatch):
    """The scene says ``tf="$t"`` (``<default name="t" value="window.json"/>``), ``window.json`` beside it, and the
    user, in ``work/`` holding a ``window.json`` of other contents (lo 0.1, hi 0.9), gives ``-D t=window.json``.
    Before: the one beside the scene rendered without a word (Mitsuba's resolver looks there first), where
    ``--raycast tf=window.json`` is refused for the same two files; now refused alike (exit 2) naming both. The same
    bytes in the working folder render (exit 0), as does the scene's own default without a ``-D`` (Mitsuba's to
    find: beside the scene), bit for bit the image of ``--raycast tf=<absolute path>``."""
    project, work = _project(tmp_path, monkeypatch)
    xml = _TF_SCENE.replace('<scene version="3.0.0">',
                            '<scene version="3.0.0">\n<default name="t" value="window.json"/>')
    (project / "t.xml").write_text(xml.replace('<string name="tf" value="linear"/>', '<string name="tf" value="$t"/>')
                                   .replace(_LINEAR_POINTS, ""))
    (work / "window.json").write_text(_OTHER)
    rc, said = _render(capsys, "../project/t.xml", "-D", "t=window.json", "-o", "two.exr")
    assert rc == 2, said
    assert (f"-D t=window.json names two different files: {str(work / 'window.json')!r} in the working folder and "
            f"{str(project / 'window.json')!r} beside the scene") in said, said
    rc, said = _render(capsys, "../project/t.xml", "-o", "own.exr")
    assert rc == 0, said
    (work / "window.json").write_text(_WINDOW)
    assert _render(capsys, "../project/t.xml", "-D", "t=window.json", "-o", "same.exr")[0] == 0
    assert _render(capsys, "../project/scene.xml", "--raycast", f"tf={project / 'window.json'}", "-o",
                   "want.exr")[0] == 0
    np.testing.assert_array_equal(read_exr("own.exr"), read_exr("want.exr"))
    np.testing.assert_array_equal(read_exr("same.exr"), read_exr("want.exr"))
