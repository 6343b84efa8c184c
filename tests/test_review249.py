r"""review249: three gaps users met (session 26's closing note, "Found and not mended").

1. ``rcq study -s/--sensor``: ``rcq render``, ``rcq compare`` and ``rcq sweep`` take ``-s INDEX`` (review238,
   review243); ``rcq study`` did not (argparse: "unrecognized arguments: -s 1", exit 2), and a scene of two cameras
   was studied through its first, nothing said of the other. Now ``-s I`` studies sensor I (the scene loaded with it
   alone: :func:`rcq.io.scene.load_scene_with`'s own checks, an index past the last, a sensor inside a shape), the
   section keys hold it where it is not 0 (review243's rule), results.json says ``"sensor"`` and the page names it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rcq import cli
from rcq.analysis import study as st
from rcq.analysis import sweep


# -- 1. rcq study -s/--sensor -------------------------------------------------------------------------------------
@pytest.fixture
def small(monkeypatch):
    """The scene study's settings cut down (two rates, two bits, one warm render each), as test_review180's: the
    tests check which sensor it renders and what it writes and says, not its timings."""
    monkeypatch.setattr(st, "SCENE_RATES", {"quick": [1, 4], "full": [1, 4]})
    monkeypatch.setattr(st, "SCENE_INTERPOLATION_RATES", {"quick": [2], "full": [2]})
    monkeypatch.setattr(st, "SCENE_BITS", {"quick": [6, 16], "full": [6, 16]})
    monkeypatch.setattr(sweep, "WARM_MAX", 1)


def _two_cameras(tmp_path):
    """test_review238's scene (test_review223's): a fog's cube in physical mode under a constant emitter, a camera
    outside it (sensor 0, no id) and a second, ``inside``, in the fog (sensor 1)."""
    from tests.test_review238 import _two_cameras

    return _two_cameras(tmp_path)


def _render(xml, tmp_path, sensor: int, f: float) -> np.ndarray:
    """``rcq render two.xml -s SENSOR -D res=8 --raycast samples_per_voxel=F``: the twin of a study image."""
    from rcq.io.images import read_exr

    out = tmp_path / f"r{sensor}-{f:g}.exr"
    assert cli.main(["render", str(xml), "-s", str(sensor), "-D", "res=8", "--raycast", f"samples_per_voxel={f:g}",
                     "-o", str(out), "-q"]) == 0
    return read_exr(str(out))[..., :3].astype(np.float64)


def test_study_s_studies_the_sensor_it_names(tmp_path, capsys, small):
    """A user's scene has two cameras, the second ``inside`` the fog; they run ``rcq study two.xml -o DIR --quick
    --res 8 -s 1``, as ``rcq render -s 1`` renders it. Before: exit 2 (argparse: "unrecognized arguments"), and
    without -s the study measured the first camera alone, nothing said of the second. Now the study's errors are
    those of sensor 1: post's RMSE at f = 1 and f = 4 against post at f = 64 equals the RMSE of ``rcq render -s 1``'s
    images at those rates against its image at 64 (the twin: three renders through the command line and NumPy,
    to 1e-6 relative), and differs from the study without -s (sensor 0's view: the rmse lists are not equal);
    results.json says ``"sensor": 1``, the page names sensor 1 by its id, ``'inside'``, and the line said names
    it too. The study without -s says the scene has 2 sensors and that its first is studied."""
    xml = _two_cameras(tmp_path)
    out = tmp_path / "s1"
    assert cli.main(["study", str(xml), "-o", str(out), "--quick", "--res", "8", "-s", "1"]) == 0
    text = capsys.readouterr()
    assert "study: sensor 1 of two.xml ('inside', <sensor> 1 of the file, from 0) studied" in text.err + text.out
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert res["sensor"] == 1
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "every image of its sensor 1 (&#x27;inside&#x27;, &lt;sensor&gt; 1 of the file, from 0)" in page, page[:800]
    rmse = res["sections"]["samples"]["numbers"]["rmse"]["post"]
    ref = _render(xml, tmp_path, 1, 64)
    twin = [float(np.sqrt(np.mean((_render(xml, tmp_path, 1, f) - ref) ** 2))) for f in (1, 4)]
    assert min(twin) > 0
    np.testing.assert_allclose(rmse, twin, rtol=1e-6)
    capsys.readouterr()
    first = tmp_path / "s0"
    assert cli.main(["study", str(xml), "-o", str(first), "--quick", "--res", "8"]) == 0
    text = capsys.readouterr()
    assert "study: two.xml has 2 sensors: the study renders its first (sensor 0, the first <sensor> of the file, a " \
           "PerspectiveCamera) alone, as rcq render does without -s; to study another, give -s N (0 to 1)" \
           in text.err + text.out, text
    res0 = json.loads((first / "results.json").read_text(encoding="utf-8"))
    assert "sensor" not in res0 and res0["sections"]["samples"]["numbers"]["rmse"]["post"] != rmse
    assert "every image of its sensor 0 (the first &lt;sensor&gt; of the file, a PerspectiveCamera)" in \
        (first / "index.html").read_text(encoding="utf-8")


def test_study_s_0_keeps_sections_of_a_study_without_s_and_s_1_redoes_them(tmp_path, capsys, small):
    """Sections studied without -s, then ``-s 0`` into the same folder: every section "done before, kept" (sensor 0
    is the first, what no -s studies: review243's rule for a sweep's keys); then ``-s 1``: every section redone,
    the line saying the sensor changed, no section kept."""
    xml = _two_cameras(tmp_path)
    out = tmp_path / "st"
    base = ["study", str(xml), "-o", str(out), "--quick", "--res", "8"]
    assert cli.main(base) == 0
    capsys.readouterr()
    assert cli.main(base + ["-s", "0"]) == 0
    text = capsys.readouterr()
    said = text.out + text.err
    assert said.count("done before, kept") == len(st.SCENE_SECTIONS), said
    assert cli.main(base + ["-s", "1"]) == 0
    text = capsys.readouterr()
    said = text.out + text.err
    assert "done before, kept" not in said, said
    assert said.count("(redone: sensor changed)") == len(st.SCENE_SECTIONS), said


def test_study_s_is_refused_as_render_s_is(tmp_path, capsys):
    """The checks ``rcq render -s`` and ``rcq compare -s`` make, with their words: ``-s 2`` of a scene of 2 sensors
    names the 2 sensors; ``-s -1`` is argparse's; a scene with a sensor inside a shape (an irradiancemeter in a
    rectangle, which Mitsuba orders by the shape's kind) is refused under -s saying what to do; a scan's study (its
    scene has one camera) refuses -s as ``rcq render SCAN -s`` does; the report's study (no SCENE) refuses it,
    saying it is for a scene's study; ``run_study(sensor=1.5)`` from Python is load_scene_with's refusal. Each
    before anything is written into the folder."""
    from rcq.errors import OptionError

    xml = _two_cameras(tmp_path)
    bad = tmp_path / "bad"
    assert cli.main(["study", str(xml), "-o", str(bad), "--quick", "-s", "2"]) == 2
    assert "-s/--sensor 2: the scene has 2 sensors (indices 0 to 1, in declaration order)" in capsys.readouterr().err
    assert cli.main(["study", str(xml), "-o", str(bad), "-s", "-1"]) == 2
    assert "-s/--sensor: must be a sensor index, 0 or more (got '-1')" in capsys.readouterr().err
    shaped = tmp_path / "shaped.xml"
    shaped.write_text(xml.read_text(encoding="utf-8").replace(
        '<emitter type="constant"/>', '<emitter type="constant"/><shape type="rectangle"><sensor type='
        '"irradiancemeter"><film type="hdrfilm"><integer name="width" value="1"/><integer name="height" value="1"/>'
        '</film></sensor></shape>'), encoding="utf-8")
    assert cli.main(["study", str(shaped), "-o", str(bad), "--quick", "-s", "0"]) == 2
    err = capsys.readouterr().err
    assert "-s/--sensor 0: the scene has a <sensor> inside a <shape type='rectangle'>" in err, err
    assert "move that sensor to the scene's top level" in err
    scan = tmp_path / "blob.npy"
    np.save(scan, np.ones((4, 4, 4), np.float32))
    assert cli.main(["render", str(scan), "-o", str(tmp_path / "r.png"), "-s", "1"]) == 2
    said = capsys.readouterr().err
    assert "-s/--sensor picks a sensor of an XML scene; a scan's render has one camera" in said, said
    assert cli.main(["study", str(scan), "-o", str(bad), "--quick", "-s", "1"]) == 2
    assert capsys.readouterr().err == said  # the same words: one function says both
    assert cli.main(["study", "-o", str(bad), "--quick", "-s", "1"]) == 2
    assert "study: -s/--sensor picks the sensor of your scene that its study renders" in capsys.readouterr().err
    with pytest.raises(OptionError, match=r"sensor: an index of the scene's sensors, an integer 0 or more"):
        st.run_study(str(bad), quick=True, scene=str(xml), sensor=1.5, progress=lambda s: None)
    assert not bad.exists()
