"""review112: conflicting sweep flags, a folder in the way of a sweep's file, a 5D NIfTI's refusal."""

import os

from rcq import cli
from tests.conftest import scene_path


def test_sweep_refuses_a_define_that_a_param_sweeps(tmp_path, capsys):
    """A user runs ``rcq sweep fog.xml --param f=1,2 -D f=100``. Before: the sweep rendered f=1 and f=2 and
    the -D f=100 was dropped without a word (as ``--param`` given twice is refused, a name both fixed and
    swept now is too). Now: exit 2, before any file is written, a line naming both flags with their values."""
    out = tmp_path / "sw"
    argv = ["sweep", scene_path("fog.xml"), "--param", "f=1,2", "-D", "f=100", "-D", "res=8", "-o", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "-D f=100" in err and "--param f=1,2" in err, err
    assert not out.exists()  # refused before the folder is claimed


def test_sweep_refuses_a_folder_in_the_way_without_offering_fresh(tmp_path, capsys):
    """A user sweeps into a folder holding a *folder* named contact_sheet.png (no sweep.json). Before: refused
    with "pass --fresh to take it over"; with --fresh the sweep wrote sweep.json, then failed with "a folder of
    that name is in the way" (--fresh removes a sweep's files, not folders). Now: both runs are refused at once
    naming contact_sheet.png/ as a folder, saying --fresh does not remove it, and nothing is written."""
    out = tmp_path / "sw"
    (out / "contact_sheet.png").mkdir(parents=True)
    for extra in ([], ["--fresh"]):
        argv = ["sweep", scene_path("fog.xml"), "--param", "f=1,2", "-D", "res=8", "-o", str(out)] + extra
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "contact_sheet.png/" in err and "not folders" in err, err
        assert "pass --fresh" not in err, err
        assert sorted(os.listdir(out)) == ["contact_sheet.png"]  # no sweep.json left behind
