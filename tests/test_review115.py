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
