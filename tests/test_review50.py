"""review50: what the rcq command prints (false warnings, silent CI logs, coloured logs, error hints)."""

import os

import numpy as np

from rcq.optics import transfer
from rcq.scan.check import tf_warnings


def _torus_like(n=32):
    # iso.xml's kind of data: a density falling off linearly from a core, 0..100
    z, y, x = np.mgrid[:n, :n, :n] / (n - 1) * 2 - 1
    r = np.sqrt(x**2 + y**2 + z**2)
    return np.clip(100 * (1 - r / 0.8), 0, 100).astype(np.float32)


def test_iso_window_inside_the_data_range_gives_no_units_warning():
    """``rcq render scenes/iso.xml`` (window TF [49.5, 50.5] on a 0..100 density) warned "only 0.31% of the
    voxels lie between the TF's first and last points; the TF may be written for other units": the units check
    fired on any narrow TF. Now it asks also that an end value of the TF have opacity over >= 1 % of the voxels
    (what makes a [0, 1] TF on Hounsfield units a white block); a window or hat transparent beyond its points is
    an iso-surface TF and gets no such warning. A [0, 1] TF ending opaque on HU data still gets it."""
    data = _torus_like()
    window = transfer.WindowTF(lo=49.5, hi=50.5, color=(1, 0.85, 0.6), alpha=0.9)
    hat = transfer.LinearTF([[49, 1, 1, 1, 0], [50, 1, 1, 1, 0.9], [51, 1, 1, 1, 0]])
    for tf in (window, hat):
        inside = np.mean((data >= 49) & (data <= 51))
        assert inside < 0.01  # the case the old check fired on
        assert not any("other units" in w for w in tf_warnings(data, tf)), tf
    # the case the check is for: a TF for data scaled to [0, 1], opaque above 1, on Hounsfield units
    rng = np.random.default_rng(1)
    hu = rng.uniform(-1000, 1200, (16, 16, 16))
    unit_tf = transfer.LinearTF([[0, 0, 0, 0, 0], [0.7, 1, 0.9, 0.8, 0.3], [1.0, 1, 1, 1, 0.9]])
    assert any("other units" in w for w in tf_warnings(hu, unit_tf))


def test_a_log_gets_plain_progress_lines(monkeypatch, capsys):
    """``rcq study --quick > log 2>&1`` (CI): a section ran 100-150 s with no line, since only a terminal's bar
    showed progress (before: nothing on stderr for the whole section). Now, with stderr not a terminal and no
    ``--quiet``, the outermost bar says a plain line (no carriage return) at most every LINE_EVERY (20) s as it
    steps; a nested bar says nothing; ``lines=False`` (``--quiet``) keeps it silent. Fake clock: 6 steps 9 s
    apart give lines at 27 s and 54 s."""
    from rcq.analysis import progress

    now = [0.0]
    monkeypatch.setattr(progress, "_clock", lambda: now[0])
    try:
        progress.configure(False, lines=True)
        with progress.bar(None, "[3/9] reference") as b, progress.bar(4, "compare") as inner:
            for _ in range(6):
                now[0] += 9.0
                b.update()
                inner.update()
        err = capsys.readouterr().err
        assert err.splitlines() == ["rcq: [3/9] reference: 3 renders, 27 s", "rcq: [3/9] reference: 6 renders, 54 s"]
        assert "\r" not in err
        progress.configure(False, lines=False)
        with progress.bar(6, "sweep") as b:
            for _ in range(6):
                now[0] += 30.0
                b.update()
        assert capsys.readouterr().err == ""
    finally:
        progress.configure(False)


def test_mitsuba_warnings_are_plain_in_a_pipe(tmp_path):
    """``rcq render demo --variant llvm_ad_mono -o m.png | cat`` (a CI log): Mitsuba's StreamAppender coloured
    its warning even into the pipe (before: ``\\x1b[31m... WARN [HDRFilm] Monochrome mode enabled ...\\x1b[0m``).
    Now the CLI swaps it, where stdout is not a terminal, for an appender that writes the same line plain."""
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "rcq", "render", "demo", "-D", "res=16", "--variant", "llvm_ad_mono",
                          "-o", str(tmp_path / "m.png")], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    said = run.stdout + run.stderr
    assert "Monochrome mode enabled" in said, said
    assert "\x1b[" not in said, repr(said)
    assert (tmp_path / "m.png").exists()


def test_a_file_named_earlier_in_a_sweep_folder_says_to_move_it(tmp_path, capsys):
    """``rcq sweep iso --param samples_per_voxel=1,2 -o sw`` then, with a file ``sw/earlier`` in the folder,
    ``--param samples_per_voxel=4``: the sweep sets the first run's images aside into ``sw/earlier/`` and
    stopped with "cannot make the output folder 'sw/earlier': a file of that name ... is in the way; give -o
    another path" (another -o loses the folder's images). Now the error says what that folder is for and to
    move or rename the file; nothing is moved."""
    from rcq import cli
    from tests.conftest import scene_path

    out = tmp_path / "sw"
    base = ["sweep", scene_path("iso.xml"), "-D", "res=16", "-o", str(out), "--param"]
    assert cli.main(base + ["samples_per_voxel=1"]) == 0
    (out / "earlier").write_text("mine", encoding="utf-8")
    capsys.readouterr()
    assert cli.main(base + ["samples_per_voxel=2"]) != 0
    err = capsys.readouterr().err
    assert "earlier" in err and "move or rename" in err, err
    assert "give -o another path" not in err, err
    assert (out / "earlier").read_text(encoding="utf-8") == "mine"


def test_a_finished_sweep_in_a_read_only_folder_says_why_it_writes(tmp_path, capsys, monkeypatch):
    """A finished ``rcq sweep iso --param samples_per_voxel=1 -o sw`` run again with ``sw`` read-only: it failed
    at writing ``sweep.json`` ("cannot write 'sweep.json' into ...: Permission denied"), though that file was
    unchanged. Now sweep.json is not written again when its record is the same, and a folder it cannot write in
    is refused before anything, saying that every run writes its tables, differences and contact sheet and what
    to do instead. (Faked by ``os.access``: the tests may run as root.)"""
    from rcq import cli
    from tests.conftest import scene_path

    out = tmp_path / "sw"
    argv = ["sweep", scene_path("iso.xml"), "-D", "res=16", "-o", str(out), "--param", "samples_per_voxel=1"]
    assert cli.main(argv) == 0
    stamp = os.stat(out / "sweep.json").st_mtime_ns
    assert cli.main(argv) == 0
    assert os.stat(out / "sweep.json").st_mtime_ns == stamp  # unchanged: not written again
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, **k: False if os.path.realpath(p) == os.path.realpath(out)
                        else real(p, m, **k))
    capsys.readouterr()
    assert cli.main(argv) != 0
    err = capsys.readouterr().err
    assert "cannot write into" in err and "on every run" in err and "results.json as it stands" in err, err
