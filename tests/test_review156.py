"""review156: three leftovers of review153's new-user audit (a ``<path>`` folder that does not exist, a sweep's TF
file beside the scene, an older ``mi.traverse`` after the TF's number of points changed).

Each test names what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from tests.conftest import no_figures

# review153's hand-written scene (its {path} a <path> element, {vol} the grid's file) and its uniform grid writer
from tests.test_review153 import _SCENE, _grid  # noqa: E402


@pytest.mark.parametrize("beside", [False, True])
def test_a_path_element_of_a_folder_not_made_yet_is_named_with_where_it_was_looked_for(
        tmp_path, capsys, monkeypatch, beside):
    """A user's scene says ``<path value="grids"/>`` (as Mitsuba's documentation shows) before the folder
    ``grids/`` is made, and they run ``rcq render ../project/scene.xml`` from another folder. ``mi.load_file``
    refuses it, ``<path>: folder "grids" not found``. Before: rcq said ``volume file '.../project/blob.vol' does not
    exist`` (its own check of the grids, a file named beside the scene, nothing on the folder), or, with a
    ``blob.vol`` beside the scene (``beside``), Mitsuba's message alone. Now both refuse (exit 2) naming the
    element, both places it was looked for (beside the scene and from the working folder) and what to do; made
    (the grid moved in), the scene renders (exit 0)."""
    project, work = tmp_path / "project", tmp_path / "work"
    project.mkdir()
    work.mkdir()
    if beside:
        _grid(project / "blob.vol", 0.5)
    (project / "scene.xml").write_text(_SCENE.format(path='<path value="grids"/>', vol="blob.vol"))
    monkeypatch.chdir(work)
    capsys.readouterr()
    assert cli.main(["render", "../project/scene.xml", "-o", "x.exr", "--spp", "1"]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "volume file" not in err and "not found" not in err, err
    assert (f"its <path value=\"grids\"/> names a folder that does not exist (looked for beside the scene as "
            f"{str(project / 'grids')!r} and from the working folder as {str(work / 'grids')!r})") in err, err
    assert "make the folder" in err and "remove the <path> element" in err, err
    with pytest.raises(RuntimeError, match='folder "grids" not found'):  # Mitsuba's own refusal of the scene
        mi.load_file(str(project / "scene.xml"))
    (project / "grids").mkdir()
    _grid(project / "grids" / "blob.vol", 0.5)
    assert cli.main(["render", "../project/scene.xml", "-o", "x.exr", "--spp", "1"]) == 0, capsys.readouterr().err


def test_a_path_element_mitsuba_finds_in_its_own_folders_is_not_refused(tmp_path):
    """``<path value="data"/>`` with no ``data/`` beside the scene or in the working folder: Mitsuba's resolver
    finds its own ``data`` folder (beside its Python package) and loads the scene, so rcq's check does not
    refuse it either: the grid beside the scene renders through ``rcq.io.scene.load_scene_with``."""
    from rcq.io.scene import load_scene_with

    own = [str(f) for f in mi.file_resolver() if os.path.isdir(os.path.join(str(f), "data"))]
    if not own:
        pytest.skip("no folder of Mitsuba's resolver holds a data/ folder here")
    _grid(tmp_path / "blob.vol", 0.5)
    (tmp_path / "scene.xml").write_text(_SCENE.format(path='<path value="data"/>', vol="blob.vol"))
    mi.load_file(str(tmp_path / "scene.xml"))  # Mitsuba loads it
    img = np.array(mi.render(load_scene_with(str(tmp_path / "scene.xml")), spp=1))
    assert abs(float(img[4, 4, 0]) - np.exp(-1.0)) < 0.05, img[4, 4]



def test_a_grid_found_nowhere_names_the_path_folders_searched_and_mitsubas_own_data_folder(tmp_path, capsys):
    """A user's scene says ``<path value="grids"/>`` (made, empty) and names ``blob.vol``, which is in neither
    ``grids/`` nor beside the scene. Before: ``volume file '.../blob.vol' does not exist``, a file beside the scene
    named alone. Now the refusal (exit 2) keeps those words and adds that ``blob.vol`` is in none of the ``<path>``
    folders, naming ``grids/``. With ``<path value="data"/>`` and no ``data/`` anywhere of the user's, Mitsuba takes
    its own ``data/`` (beside its Python package: loads, then finds no grid); the refusal names that folder as
    Mitsuba's own and says to make ``data`` beside the scene."""
    (tmp_path / "grids").mkdir()
    scene = tmp_path / "scene.xml"
    scene.write_text(_SCENE.format(path='<path value="grids"/>', vol="blob.vol"))
    capsys.readouterr()
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr"), "--spp", "1"]) == 2
    err = capsys.readouterr().err
    assert (f"volume file {str(tmp_path / 'blob.vol')!r} does not exist, and 'blob.vol' is in none of the folders "
            f"the scene's <path> elements name ({str(tmp_path / 'grids')!r})") in err, err
    own = os.path.join(os.path.dirname(os.path.abspath(mi.__file__)), "data")
    if not os.path.isdir(own) or os.path.isdir("data"):
        return  # (no data/ in Mitsuba's package here, or one in the working folder, which Mitsuba would take)
    scene.write_text(_SCENE.format(path='<path value="data"/>', vol="blob.vol"))
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr"), "--spp", "1"]) == 2
    err = capsys.readouterr().err
    assert f"({own!r}); {own!r} is Mitsuba's own folder" in err and "make 'data' beside the scene" in err, err


_TF_SCENE = """<scene version="3.0.0">
    <integrator type="raycast">
        <string name="tf" value="linear"/>
        <string name="tf_points" value="0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.9"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm">
            <integer name="width" value="8"/> <integer name="height" value="8"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="g.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>
"""


def _ramp(path) -> None:
    """A 6^3 grid rising from 0 to 1 along x and y (0.6 x + 0.4 y): every TF value range is seen."""
    z, y, x = np.mgrid[0:6, 0:6, 0:6] / 5.0
    mi.VolumeGrid((x * 0.6 + y * 0.4).astype(np.float32)[..., None]).write(str(path))


def test_an_older_traversal_of_a_tf_with_another_number_of_points_is_refused_naming_the_key(tmp_path):
    """A user traverses the scene (``p = mi.traverse(scene)``: a linear TF of 3 points, ``tf_points_alpha`` of
    width 3), gives the TF 4 points (``set_options(tf_points=...)``), traverses again (``q``: width 4), then assigns
    3 alphas through the first ``p`` and calls ``p.update()``. Before: nothing, no error, the image that of the 4
    points bit for bit (the second traversal published new arrays, and p's were no longer the integrator's). Now
    an OptionError names the key, says the TF's number of points changed (4 now) and to traverse again, and p's
    array holds its 3 alphas again (0, 0.3, 0.9 in float32: a later ``q.update()`` is not refused for it); its
    ``tf_points_color`` (an ``mi.Color3f``, (3, 3) in NumPy) alike; an assignment through ``q`` still renders
    (another image). A fit that refines its TF and traverses again (test_review64) is not refused."""
    from rcq.errors import OptionError

    _ramp(tmp_path / "g.vol")
    (tmp_path / "scene.xml").write_text(_TF_SCENE)
    scene = mi.load_file(str(tmp_path / "scene.xml"))
    p = mi.traverse(scene)
    key = next(k for k in p.keys() if k.endswith("tf_points_alpha"))
    assert dr_width(p[key]) == 3
    scene.integrator().set_options(tf="linear", tf_points="0 0 0 0 0; 0.3 1 0.5 0.2 0.3; 0.6 1 0.5 0.2 0.3; "
                                                         "1 1 1 1 0.9")
    q = mi.traverse(scene)
    assert dr_width(q[key]) == 4
    four = np.array(mi.render(scene, spp=1, seed=0))
    p[key] = mi.Float([0.0, 0.05, 0.1])
    with pytest.raises(OptionError, match=r"'tf_points_alpha' belongs to a mi.traverse taken before set_options "
                                          r"changed the TF's number of points \(4 now\); call mi.traverse"):
        p.update()
    np.testing.assert_array_equal(np.array(p[key]), np.float32([0.0, 0.3, 0.9]))  # p holds its own again
    colour = key.replace("alpha", "color")  # an mi.Color3f of 3 entries, (3, K) as NumPy reads it
    p[colour] = mi.Color3f(np.float32([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    with pytest.raises(OptionError, match=r"'tf_points_color' belongs to a mi.traverse taken before set_options"):
        p.update()
    np.testing.assert_array_equal(np.array(p[colour]), np.float32([[0, 1, 1], [0, 0.5, 1], [0, 0.2, 1]]))
    np.testing.assert_array_equal(np.array(mi.render(scene, spp=1, seed=0)), four)
    q[key] = mi.Float([0.0, 0.05, 0.05, 0.1])
    q.update()
    assert np.abs(np.array(mi.render(scene, spp=1, seed=0)) - four).max() > 0.05


def dr_width(x) -> int:
    import drjit as dr

    return dr.width(x)


def test_a_sweeps_tf_file_beside_the_scene_is_taken_and_said_and_one_in_both_folders_refused(tmp_path, capsys,
                                                                                               monkeypatch):
    """A user keeps ``window.json`` beside their scene (its XML could name it as ``tf="window.json"``) and sweeps it
    from another working folder: ``rcq sweep ../project/scene.xml --param tf=linear,window.json``. Before: refused
    (exit 2), "'window.json' does not exist in the folders Mitsuba's file resolver searches now and the working
    folder": a --param name was looked for from the working folder only. Now, with no ``window.json`` in the working
    folder, the one beside the scene is taken and said (a line naming its path), exit 0 (``--reference tf=window.json``
    too: its RMSE against that image is 0, against the linear TF's 0.59 here): its image is the one a
    sweep given that file's absolute path renders, bit for bit, and differs from the linear TF's. A ``window.json``
    of other contents in the working folder too makes the name ambiguous: refused (exit 2) naming both files; of the
    same contents, the working folder's is taken without a word. A name in neither folder is refused naming both
    places it was looked for."""
    no_figures(monkeypatch)
    from rcq.io.images import read_exr

    project, work = tmp_path / "project", tmp_path / "work"
    project.mkdir()
    work.mkdir()
    _ramp(project / "g.vol")
    window = '{"type": "window", "lo": 0.3, "hi": 0.6}'
    (project / "window.json").write_text(window)
    (project / "scene.xml").write_text(_TF_SCENE)
    monkeypatch.chdir(work)
    capsys.readouterr()
    rc = cli.main(["sweep", "../project/scene.xml", "--param", "tf=linear,window.json", "--reference",
                   "tf=window.json", "--spp", "1", "-o", "out"])
    said = capsys.readouterr()
    assert rc == 0, said.err
    assert (f"sweep: --param tf=window.json: no 'window.json' in the working folder; taken from beside the scene: "
            f"{project / 'window.json'}") in said.out + said.err, said
    got = read_exr("out/tf-window.json.exr")
    import json

    with open("out/results.json", encoding="utf-8") as fh:
        errors = {r["name"]: r["rmse_vs_reference"] for r in json.load(fh)["records"]}
    assert errors["tf-window.json"] == 0 and errors["tf-linear"] > 0.05, errors  # --reference took the same file
    assert cli.main(["sweep", "../project/scene.xml", "--param", f"tf=linear,{project / 'window.json'}", "--spp",
                     "1", "-o", "abs"]) == 0
    want = read_exr(os.path.join("abs", f"tf-{str(project / 'window.json').replace('/', '-')}.exr"))
    np.testing.assert_array_equal(got, want)
    assert np.abs(got[..., :3] - read_exr("out/tf-linear.exr")[..., :3]).max() > 0.05
    (work / "window.json").write_text('{"type": "window", "lo": 0.1, "hi": 0.9}')
    capsys.readouterr()
    assert cli.main(["sweep", "../project/scene.xml", "--param", "tf=linear,window.json", "--spp", "1", "-o",
                     "two"]) == 2
    err = capsys.readouterr().err
    assert (f"--param tf=window.json names two different files: {str(work / 'window.json')!r} in the working folder "
            f"and {str(project / 'window.json')!r} beside the scene") in err, err
    (work / "window.json").write_text(window)
    assert cli.main(["sweep", "../project/scene.xml", "--param", "tf=linear,window.json", "--spp", "1", "-o",
                     "same"]) == 0
    said = capsys.readouterr()
    assert "beside the scene" not in said.out + said.err, said
    np.testing.assert_array_equal(read_exr("same/tf-window.json.exr"), got)
    assert cli.main(["sweep", "../project/scene.xml", "--param", "tf=linear,nosuch.json", "--spp", "1", "-o",
                     "none"]) == 2
    err = capsys.readouterr().err
    assert (f"no TF file 'nosuch.json' in the working folder ({str(work / 'nosuch.json')!r}) nor beside the scene "
            f"({str(project / 'nosuch.json')!r})") in err, err
