"""Hostile inputs: a clear error naming the problem, a non-zero CLI exit, nothing lost."""

import os
import shutil
import signal
import subprocess
import sys
import time

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli, io
from rcq.errors import SceneError
from rcq.io.volfile import HEADER, check_vol, write_vol
from tests.conftest import grid_scene, scene_path


def _scene_with(tmp_path, data=None, raw=None):
    """A copy of absorb.xml whose grid file is ours."""
    vol = tmp_path / "grid.vol"
    if raw is not None:
        vol.write_bytes(raw)
    else:
        write_vol(str(vol), data)
    xml = open(scene_path("absorb.xml"), encoding="utf-8").read().replace("data/absorb.vol", str(vol))
    path = tmp_path / "s.xml"
    path.write_text(xml, encoding="utf-8")
    return str(path)


def _cli_error(capsys, *args):
    rc = cli.main(["render", *args])
    assert rc == 2
    return capsys.readouterr().err


def test_nan_and_inf_in_the_data_are_rejected(tmp_path, capsys):
    data = np.ones((4, 4, 4), np.float32)
    data[2, 1, 0] = np.inf
    err = _cli_error(capsys, _scene_with(tmp_path, data), "-o", str(tmp_path / "x.exr"))
    assert "NaN/Inf values" in err and "x,y,z=(0, 1, 2)" in err
    assert not (tmp_path / "x.exr").exists()


def test_negative_values_in_physical_mode_warn_and_clamp():
    data = np.full((4, 4, 4), 0.5, np.float32)
    data[0, 0, 0] = -3.0
    scene = mi.load_dict(grid_scene(data, env=[1, 1, 1]))
    from rcq.io.scene import render

    with pytest.warns(UserWarning, match="negative values .* clamps extinction at 0"):
        img = render(scene)
    assert np.all(np.isfinite(img)) and img.max() <= 1.0


def test_truncated_and_lying_vol_files(tmp_path, capsys):
    good = tmp_path / "good.vol"
    write_vol(str(good), np.ones((4, 4, 4), np.float32))
    raw = good.read_bytes()
    for name, blob, words in (("trunc.vol", raw[:-10], "header says 4x4x4x1"),
                              ("short.vol", raw[:20], "shorter than a header"),
                              ("lie.vol", HEADER.pack(b"VOL", 3, 1, 8, 8, 8, 1, 0, 0, 0, 1, 1, 1) + raw[HEADER.size:],
                               "header says 8x8x8x1"),
                              ("junk.vol", b"NOTAVOLFILE" * 10, "not a Mitsuba .vol file")):
        sub = tmp_path / name.replace(".", "_")
        sub.mkdir()
        err = _cli_error(capsys, _scene_with(sub, raw=blob), "-o", str(sub / "x.exr"))
        assert words in err, (name, err)


def test_absurd_grid_is_refused_before_allocating(tmp_path):
    # A header claiming 4096^3 (a 256 GiB float grid): refused from the
    # header alone, with the estimate, before any byte of it is read (review74: 8.5 bytes per voxel, 544 GiB).
    path = tmp_path / "huge.vol"
    path.write_bytes(HEADER.pack(b"VOL", 3, 1, 4096, 4096, 4096, 1, 0, 0, 0, 1, 1, 1))
    with pytest.raises(SceneError, match=r"4096x4096x4096x1 grid needs about 544\.0 GiB.*refusing before allocating"):
        check_vol(str(path), memory=24 * 2**30)


def test_zero_and_negative_image_size(capsys):
    err = _cli_error(capsys, scene_path("absorb.xml"), "-o", "/tmp/never.exr", "-D", "res=0")
    assert "image size must be positive (got 0x0;" in err
    # a negative size (Mitsuba's own error once looped forever in rcq's error reporting, on an exception
    # chained to itself; review74: refused before Mitsuba, naming the -D, for Mitsuba's "[0, 4294967295]")
    err = _cli_error(capsys, scene_path("absorb.xml"), "-o", "/tmp/never.exr", "-D", "res=-3")
    assert "the film's 'width' is -3 (-D res=-3): an image needs a positive number of pixels" in err, err


def test_unknown_raycast_option_in_xml(tmp_path, capsys):
    xml = open(scene_path("layers.xml"), encoding="utf-8").read().replace(
        '<float name="termination" value="0"/>', '<float name="terminaton" value="0"/>')
    path = tmp_path / "l.xml"
    path.write_text(xml, encoding="utf-8")
    shutil.copy(scene_path("data/layers.vol"), tmp_path / "layers.vol")
    path.write_text(xml.replace("data/layers.vol", str(tmp_path / "layers.vol")))
    err = _cli_error(capsys, str(path), "-o", str(tmp_path / "x.exr"))
    assert "unknown option(s) 'terminaton'" in err


def test_image_writes_are_atomic(tmp_path, monkeypatch):
    import OpenEXR

    target = tmp_path / "img.exr"
    io.write_exr(str(target), np.zeros((4, 4, 3)))
    before = target.read_bytes()

    class Boom(Exception):
        pass

    def failing_write(self, path):
        with open(path, "wb") as fh:
            fh.write(b"partial")  # a half-written file...
        raise Boom("disk full")  # ...then the failure

    monkeypatch.setattr(OpenEXR.File, "write", failing_write)
    with pytest.raises(Boom):
        io.write_exr(str(target), np.ones((4, 4, 3)))
    assert target.read_bytes() == before  # the old image is intact
    assert [p.name for p in tmp_path.iterdir()] == ["img.exr"]  # and no temporary is left


def _run_and_kill(argv, marker: str, count: int, cwd, timeout=120):
    """Start ``rcq ARGV`` in ``cwd``, kill it once ``count`` lines containing ``marker`` appeared."""
    proc = subprocess.Popen([sys.executable, "-m", "rcq.cli", *argv], stdout=subprocess.PIPE, text=True,
                            cwd=cwd, env=dict(os.environ))
    seen, t0 = 0, time.time()
    for line in proc.stdout:
        if marker in line:
            seen += 1
            if seen >= count:
                proc.send_signal(signal.SIGKILL)
                break
        if time.time() - t0 > timeout:
            break
    proc.wait()
    return seen


def test_killed_sweep_resumes(tmp_path, capsys):
    """The sweep killed (SIGKILL) in a process of its own after two renders, then resumed here, in-process (as
    test_study.py's resume is), not in a second process: 94 s before and 63 s after, run in that order, 70 s
    and 78 s run in the other (a 2-core machine at a load of 9 to 12: about one process start less)."""
    out = tmp_path / "sw"
    argv = ["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel=1,2,4,8,16,32", "-D", "res=48",
            "-o", str(out)]
    assert _run_and_kill(argv, "] samples_per_voxel", 2, tmp_path) == 2
    done = {p.name for p in out.iterdir() if p.suffix == ".json"}
    assert 2 <= len(done) < 6
    capsys.readouterr()
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.count("done before, kept") >= 2
    assert (out / "results.json").is_file()
