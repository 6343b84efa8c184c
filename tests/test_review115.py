"""review115: a -D (or --reference, --raycast) name given twice; -D against --reference in a sweep; the XML
scene render's progress line."""

import os

from rcq import cli
from tests.conftest import scene_path


def test_a_define_given_twice_with_two_values_is_refused(tmp_path, capsys):
    """A user runs ``rcq render fog.xml -D f=2 -D f=8``. Before: the render ran with f=8 (the last value), the
    f=2 dropped without a word. Now it is refused (exit 2, as sweep refuses a --param given twice) naming both
    values, and no image is written. The same for --reference in a sweep. The same value twice (-D res=8 -D
    res=8) loses nothing and still renders."""
    out = tmp_path / "r.exr"
    argv = ["render", scene_path("fog.xml"), "-D", "res=8", "-D", "f=2", "-D", "f=8", "-o", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "'f' given twice" in err and "f=2" in err and "f=8" in err, err
    assert not out.exists()
    argv = ["sweep", scene_path("fog.xml"), "--param", "res=8", "--reference", "f=2", "--reference", "f=3",
            "-o", str(tmp_path / "sw")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "--reference 'f' given twice" in err and "f=2" in err and "f=3" in err, err
    assert not os.path.exists(tmp_path / "sw" / "reference.exr")
    argv = ["render", scene_path("fog.xml"), "-D", "res=8", "-D", "res=8", "-o", str(out), "--quiet"]
    assert cli.main(argv) == 0
    assert out.exists()


def test_sweep_says_a_define_that_the_reference_changes(tmp_path, capsys):
    """A user runs ``rcq sweep fog.xml --param spp=1,2 -D res=8 -D f=2 --reference f=8``. Before: the reference
    rendered at f=8 and the images at f=2, and nothing said that the -D f=2 (read as fixed for every render) did
    not hold for the reference. Now a warning line (said, not refused, as review112 treats -D against --param)
    names -D f=2 and --reference f=8 and says which render takes which; reference.json's defines still say
    f=8 (the reference's own). With --reference f=2 (the same as -D) nothing is said."""
    import json

    out = tmp_path / "sw"
    argv = ["sweep", scene_path("fog.xml"), "--param", "spp=1,2", "-D", "res=8", "-D", "f=2", "--reference", "f=8",
            "-o", str(out)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "-D f=2" in err and "--reference f=8" in err and "the reference renders with f=8" in err, err
    assert "the sweep's images with f=2" in err, err
    with open(out / "reference.json") as fh:
        assert json.load(fh)["key"]["defines"] == {"f": "8", "res": "8"}
    argv = ["sweep", scene_path("fog.xml"), "--param", "spp=1,2", "-D", "res=8", "-D", "f=2", "--reference", "f=2",
            "-o", str(tmp_path / "same")]
    assert cli.main(argv) == 0
    assert "given both by" not in capsys.readouterr().err
