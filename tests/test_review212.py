"""review212: this session's changes tried as a user would (issues 17 and 19): ``skip_gaps`` written as the README's
word for 0, and as a flag of its own.

What a user did, what went wrong, before and after:

- ``rcq render scene.xml -o out.exr --raycast skip_gaps=auto`` (the README's table: "0 (auto) or 1 to 8"; the
  review208 notes write ``skip_gaps="auto"``): before, ``'skip_gaps' must be an integer (got 'auto')``, not how to
  write auto; after, ``'skip_gaps' must be an integer; auto is written 0 (got 'auto': skip_gaps=0)``. The same for
  ``preintegration_table=auto``, ``accumulation_bits=float`` and ``error_target=uniform`` (each option's word for
  its 0). ``<string name="skip_gaps" value="auto"/>`` in XML goes the same way; ``<integer ... value="auto"/>`` is
  refused by Mitsuba's own parser before rcq sees it ("could not parse integer value").
- ``rcq render scene.xml -o out.exr --skip-gaps 2`` (a flag, as ``--spp`` is one): before, ``unrecognized
  arguments: --skip-gaps 2 (see rcq --help)``; after, the line goes on ``; raycast options are given as --raycast
  NAME=VALUE: --raycast skip_gaps=2``. Also ``--skip-gaps=3`` and ``rcq study`` (whose hint adds that an XML
  scene's study takes its options from the XML: ``rcq study scene.xml --raycast skip_gaps=2`` is refused); a flag
  naming no option (``--samples-per-voxel-x``) keeps argparse's line alone.

Checked to fail without the fix: with rcq/options.py's and rcq/cli.py's hunks reverted (git diff main), the
``auto`` and ``--skip-gaps`` tests fail on their messages.
"""

import contextlib
import io

import pytest

from rcq import cli
from rcq.errors import OptionError
from rcq.options import OPTIONS, coerce
from tests.conftest import scene_path

_BY_NAME = {o.name: o for o in OPTIONS}


@pytest.mark.parametrize("name, word", [("skip_gaps", "auto"), ("preintegration_table", "auto"),
                                        ("accumulation_bits", "float"), ("error_target", "uniform"),
                                        ("skip_gaps", " AUTO ")])
def test_word_for_zero_says_write_zero(name, word):
    opt = _BY_NAME[name]
    with pytest.raises(OptionError) as e:
        coerce(opt, word)
    msg = str(e.value)
    assert f"'{name}' must be" in msg and f"{opt.zero} is written 0" in msg and f"{name}=0" in msg, msg
    assert coerce(opt, "0") == 0  # and 0 itself is taken: the word's value


def test_other_words_keep_the_plain_message():
    """A word that is not the option's 0 ("eight") is told only that it must be an integer."""
    with pytest.raises(OptionError, match=r"'skip_gaps' must be an integer \(got 'eight'\)"):
        coerce(_BY_NAME["skip_gaps"], "eight")


def _cli_error(argv) -> str:
    """The one line ``rcq`` prints for a usage or option error, its exit status 2."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    assert rc == 2, err.getvalue()
    assert err.getvalue().count("\n") == 1, err.getvalue()
    return err.getvalue()


@pytest.mark.parametrize("flag, value", [(["--skip-gaps", "2"], "2"), (["--skip-gaps=3"], "3")])
def test_render_flag_spelling_an_option_points_to_raycast(tmp_path, flag, value):
    msg = _cli_error(["render", scene_path("demo.xml"), "-o", str(tmp_path / "x.exr"), *flag])
    assert "unrecognized arguments: --skip-gaps" in msg
    assert f"raycast options are given as --raycast NAME=VALUE: --raycast skip_gaps={value}" in msg, msg


def test_study_flag_spelling_an_option_points_to_raycast(tmp_path):
    msg = _cli_error(["study", "demo", "-o", str(tmp_path), "--quick", "--skip-gaps", "2"])
    assert "--raycast skip_gaps=2" in msg, msg
    # an XML scene's study refuses --raycast ("flags of a scan's study"): the hint says where its options go
    assert "an XML scene's study takes them from its XML" in msg, msg
    # without a scene, study's optional SCENE takes the 2: the flag is left alone, the hint says VALUE
    msg = _cli_error(["study", "-o", str(tmp_path), "--quick", "--skip-gaps", "2"])
    assert "--raycast skip_gaps=VALUE" in msg, msg


def test_unknown_flag_naming_no_option_gets_no_hint(tmp_path):
    msg = _cli_error(["render", scene_path("demo.xml"), "-o", str(tmp_path / "x.exr"), "--samples-per-voxel-x", "2"])
    assert "unrecognized arguments: --samples-per-voxel-x 2" in msg and "--raycast" not in msg, msg


def test_cli_raycast_auto_said(tmp_path):
    """As the user ran it: ``rcq render demo.xml --raycast skip_gaps=auto``."""
    msg = _cli_error(["render", scene_path("demo.xml"), "-o", str(tmp_path / "x.exr"), "-D", "res=8",
                      "--raycast", "skip_gaps=auto"])
    assert "auto is written 0" in msg and "skip_gaps=0" in msg, msg
