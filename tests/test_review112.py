"""review112: conflicting sweep flags, a folder in the way of a sweep's file, a 5D NIfTI's refusal."""

import os

import nibabel as nib
import numpy as np
import pytest

from rcq import cli
from rcq.errors import SceneError
from rcq.io.readers import read_scan
from tests.conftest import scene_path


def test_sweep_says_a_define_that_a_param_sweeps(tmp_path, capsys):
    """A user runs ``rcq sweep fog.xml --param f=1,2 -D f=100``. Before: the sweep rendered f=1 and f=2 and
    the -D f=100 was dropped without a word. Now a warning line names both flags with their values and says the
    --param values are used (said, not refused: a script that passes its base ``-D res=...`` to every sweep,
    as tests/test_review20.py does, sweeps res as well)."""
    out = tmp_path / "sw"
    argv = ["sweep", scene_path("fog.xml"), "--param", "f=1,2", "-D", "f=100", "-D", "res=8", "-o", str(out)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "-D f=100" in err and "--param f=1,2" in err and "the -D one is not used" in err, err
    argv = ["sweep", scene_path("fog.xml"), "--param", "f=1,2", "-D", "res=8", "-o", str(tmp_path / "quiet")]
    assert cli.main(argv) == 0
    assert "given both by" not in capsys.readouterr().err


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


def _small_scan(tmp_path) -> str:
    z, y, x = np.mgrid[:12, :12, :12]
    a = (1000 * np.exp(-((x - 6.0) ** 2 + (y - 6.0) ** 2 + (z - 6.0) ** 2) / 8)).astype(np.int16)
    path = str(tmp_path / "blob.nii")
    nib.save(nib.Nifti1Image(a, np.eye(4)), path)
    return path


def test_a_long_scan_render_says_a_line_while_it_works(tmp_path, capsys, monkeypatch):
    """A user renders a large scan into a log (``rcq render big.nii -o v.png 2> log``, stderr not a
    terminal). Before: nothing on stderr until it was done (a 200 MB 512x512x400 scan: 4 s here, more
    with --res/--spp on a busy machine). Now: as rcq's other long work (sweep, study) in a log, a line once
    the render has run LINE_EVERY seconds, naming the scan and what it is doing. Here LINE_EVERY is made
    0.2 s and the render made to take 0.6 s more (rs.render_scan wrapped with a sleep; 1.2 s before session 36: 3
    times LINE_EVERY is still room for the line), so at least one line comes; the image and stdout's line are as
    before."""
    import time

    from rcq import scan as rs
    from rcq.analysis import progress

    path = _small_scan(tmp_path)
    real = rs.render_scan

    def slow(*a, **k):
        time.sleep(0.6)
        return real(*a, **k)

    monkeypatch.setattr(progress, "LINE_EVERY", 0.2)
    monkeypatch.setattr(rs, "render_scan", slow)
    out = str(tmp_path / "v.png")
    assert cli.main(["render", path, "-o", out, "--res", "16"]) == 0
    got = capsys.readouterr()
    lines = [ln for ln in got.err.splitlines() if ln.startswith("rcq: render blob.nii: 0/1 renders, ")]
    assert lines and "compiling the first frame's kernel" in lines[0], got.err
    assert got.out.startswith(f"rendered {path} (") and os.path.isfile(out)


def test_a_quick_scan_render_says_nothing_more(tmp_path, capsys):
    """The same render without the sleep and at rcq's LINE_EVERY (20 s): stderr is empty, as before
    review112 (a quick render's output in tests that read stderr is unchanged); --quiet the same."""
    path = _small_scan(tmp_path)
    for extra in ([], ["--quiet"]):
        assert cli.main(["render", path, "-o", str(tmp_path / "q.png"), "--res", "16"] + extra) == 0
        got = capsys.readouterr()
        assert got.err == "", got.err
        assert got.out.startswith(f"rendered {path} (")
