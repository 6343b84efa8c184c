"""review112: conflicting sweep flags, a folder in the way of a sweep's file, a 5D NIfTI's refusal."""

import os

import nibabel as nib
import numpy as np
import pytest

from rcq import cli
from rcq.errors import SceneError
from rcq.io.readers import read_scan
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


def test_a_5d_nifti_is_called_5d_with_its_shape(tmp_path):
    """A user reads a NIfTI of shape (6, 5, 4, 1, 3) (nibabel's x, y, z then sizes 1 and 3 in its 4th and
    5th axes, as a vector-valued file stores them). Before: refused as "is 4D (3 volumes of (6, 5, 4): a time
    series, ...)", its real rank and its shape not said. Now: "is 5D, of shape (6, 5, 4, 1, 3)" with the 3
    volumes (1 x 3 = 3) and the sizes (1, 3) of its axes beyond the third. A plain 4D file (6, 5, 4, 2) is
    still called 4D. --volume 1 still reads [..., 0, 1]."""
    a = np.arange(6 * 5 * 4 * 3, dtype=np.float32).reshape(6, 5, 4, 1, 3)
    five = str(tmp_path / "five.nii")
    nib.save(nib.Nifti1Image(a, np.eye(4)), five)
    with pytest.raises(SceneError) as err:
        read_scan(five)
    msg = str(err.value)
    assert "is 5D, of shape (6, 5, 4, 1, 3)" in msg and "3 volumes of (6, 5, 4)" in msg, msg
    assert "sizes (1, 3)" in msg and "4D" not in msg, msg
    # the volume --volume 1 picks is [..., 0, 1] (rcq holds (z, y, x)): unchanged by the message
    assert np.array_equal(read_scan(five, volume=1).data, a[..., 0, 1].transpose(2, 1, 0))
    four = str(tmp_path / "four.nii")
    nib.save(nib.Nifti1Image(np.zeros((6, 5, 4, 2), np.float32), np.eye(4)), four)
    with pytest.raises(SceneError, match=r"is 4D \(2 volumes of \(6, 5, 4\)"):
        read_scan(four)
