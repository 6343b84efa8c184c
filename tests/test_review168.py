"""review168: a review of review162 (files named relative to a scene), review166 and review163 (the environment's
noise seeded by (piece, j), medium_box's frame kept on the grid)."""

from __future__ import annotations

import numpy as np
import pytest

from rcq import cli
from rcq.io.images import read_exr

# review156's hand-written raycast scene (a cube of g.vol) and its ramp grid (0.6 x + 0.4 y, 6^3)
from tests.test_review156 import _TF_SCENE, _ramp  # noqa: E402

_WINDOW = '{"type": "window", "lo": 0.3, "hi": 0.6}'
_OTHER = '{"type": "window", "lo": 0.1, "hi": 0.9}'
_POINTS = '<string name="tf_points" value="0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.9"/>'


def _render(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    rc = cli.main(["render", *args, "--spp", "1"])
    said = capsys.readouterr()
    return rc, said.out + said.err


def test_a_raycast_tf_name_in_the_working_folder_is_that_file_where_the_xml_names_a_path_folders(
        tmp_path, capsys, monkeypatch):
    """A scene with ``<path value="tfs"/>`` whose integrator says ``tf="window.json"`` (found by Mitsuba in
    ``project/tfs/``); the user, in ``work/`` with a ``window.json`` of other contents, runs ``rcq render
    ../project/scene.xml --raycast tf=window.json``. The rule (``rcq.io.scene.user_file``): a name typed on the
    command line is the working folder's where it is there and not beside the scene (``project/window.json`` does
    not exist). Before: the typed name was passed on relative, and the options took it as the name the XML gave,
    the file found at the load (``RaycastOptions._files``): ``tfs/window.json`` rendered, without a word, bit for
    bit (max |difference| 0 to the render of its absolute path, 1.0 to the working folder's). Now the working
    folder's file renders: bit for bit its absolute path's, 1.0 from the path folder's (a window 0.3..0.6 against
    0.1..0.9 on a ramp 0..1: some pixel is opaque in one, clear in the other)."""
    project, work = tmp_path / "project", tmp_path / "work"
    (project / "tfs").mkdir(parents=True)
    work.mkdir()
    _ramp(project / "g.vol")
    (project / "tfs" / "window.json").write_text(_WINDOW)
    (work / "window.json").write_text(_OTHER)
    xml = (_TF_SCENE.replace(_POINTS, "").replace('<string name="tf" value="linear"/>',
                                                   '<string name="tf" value="window.json"/>')
           .replace('<scene version="3.0.0">', '<scene version="3.0.0">\n    <path value="tfs"/>'))
    assert 'value="window.json"' in xml and "tf_points" not in xml and '<path value="tfs"/>' in xml
    (project / "scene.xml").write_text(xml)
    monkeypatch.chdir(work)
    for args, out in ((["--raycast", "tf=window.json"], "typed.exr"),
                      (["--raycast", f"tf={work / 'window.json'}"], "work.exr"),
                      (["--raycast", f"tf={project / 'tfs' / 'window.json'}"], "tfs.exr")):
        rc, said = _render(capsys, "../project/scene.xml", *args, "-o", out)
        assert rc == 0, said
    typed, mine, theirs = (read_exr(f)[..., :3] for f in ("typed.exr", "work.exr", "tfs.exr"))
    assert np.abs(mine - theirs).max() > 0.5  # the two files render apart: the test can tell them
    np.testing.assert_array_equal(typed, mine)


@pytest.mark.parametrize("value, said", [(np.float64(2.0), "(got 2.0)"), (np.float32(1.5), "(got 1.5)"),
                                         (np.float64("nan"), "(got nan)"), (2.0, "(got 2.0)"), (2, "(got 2)"),
                                         (np.array([2.0, 0.0, 0.0]), "(got (2.0, 0.0, 0.0))")])
def test_a_numpy_scalar_colour_out_of_range_is_said_by_its_digits(value, said):
    """A user's script sets a TF colour from NumPy arithmetic, ``RaycastOptions(tf="window", tf_color=np.float64(2.0),
    ...)`` (a grey out of [0, 1]). review166 said numbers by their digits, not NumPy 2's reprs, for sequences; a
    NumPy float64 scalar is a Python float too and was shown by its repr: "(got np.float64(2.0))" (NaN: "(got
    np.float64(nan))"), a float32 scalar as a one-tuple "(got (1.5))". Now "(got 2.0)", "(got nan)", "(got 1.5)";
    a Python float, int and a NumPy array are said as before."""
    from rcq.errors import OptionError
    from rcq.options import RaycastOptions

    with pytest.raises(OptionError) as e:
        RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.8, tf_color=value)
    assert "'tf_color' must be one or three" in str(e.value) and said in str(e.value), str(e.value)
    assert "np." not in str(e.value)
