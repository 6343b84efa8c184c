"""The rcq command line."""

import os
import subprocess
import sys

import numpy as np

from rcq import cli, io
from rcq.io.scene import load_scene, render
from tests.conftest import scene_path


def test_render_writes_exr_that_reads_back_equal(tmp_path, capsys):
    out = tmp_path / "img.exr"
    rc = cli.main(["render", scene_path("absorb.xml"), "-o", str(out), "-D", "res=20", "--spp", "2"])
    assert rc == 0
    assert "rendered" in capsys.readouterr().out
    got = io.read_exr(str(out))
    expected = render(load_scene(scene_path("absorb.xml"), res=20), spp=2, seed=0)
    np.testing.assert_array_equal(got, expected)
    assert os.path.getsize(tmp_path / "img.png") > 100
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".rcq-")]  # no temp files left


def test_render_errors_are_one_line(tmp_path, capsys):
    rc = cli.main(["render", scene_path("absorb.xml"), "-o", str(tmp_path / "x.exr"),
                   "-D", "integrator=raycast", "--spp", "0"])
    assert rc == 2 and "argument --spp: must be a positive integer" in capsys.readouterr().err
    rc = cli.main(["render", scene_path("layers.xml"), "-o", str(tmp_path / "x.exr"), "-D", "f=0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rcq: error: raycast: 'samples_per_voxel' must lie in [0.5, 64]")
    assert not (tmp_path / "x.exr").exists()


def _run_cli(env_path, cwd):
    """``python -m rcq.cli`` from ``cwd`` (not the checkout: the installed rcq is run)."""
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=env_path)
    return subprocess.run(
        [sys.executable, "-m", "rcq.cli", "render", scene_path("absorb.xml"), "-o", "/tmp/never.exr"],
        capture_output=True, text=True, env=env, cwd=cwd, timeout=120,
    )


def test_missing_libllvm_gives_advice_not_abort(tmp_path):
    proc = _run_cli("/nonexistent/libLLVM.so.19", tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "apt-get install libllvm19" in proc.stderr and "DRJIT_LIBLLVM_PATH" in proc.stderr


def test_old_libllvm_is_refused_before_it_can_abort(tmp_path):
    old = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"
    if not os.path.exists(old):
        old = "/tmp/libLLVM-15.so.1"
        open(old, "wb").close()
    proc = _run_cli(old, tmp_path)
    assert proc.returncode == 2, proc.stderr  # not -6 (SIGABRT)
    assert "libLLVM 15" in proc.stderr and "apt-get install libllvm19" in proc.stderr


def test_render_sets_options_the_xml_does_not_expose_and_threads(tmp_path, capsys, monkeypatch):
    import drjit as dr

    import rcq.io.scene

    out = tmp_path / "f.exr"
    threads = dr.thread_count()
    seen = []
    original = rcq.io.scene.render

    def render_counting_threads(*args, **kwargs):
        seen.append(dr.thread_count())
        return original(*args, **kwargs)

    monkeypatch.setattr(rcq.io.scene, "render", render_counting_threads)
    rc = cli.main(["render", scene_path("absorb.xml"), "-o", str(out), "-D", "res=16", "--spp", "1",
                   "--raycast", "samples_per_voxel=0.5", "--raycast", "termination=0", "-t", "1"])
    # -t 1 for the command's render; the caller's count is back after it (left at 1, a later EXR read in
    # the same process waited for ever: rcq.io.scene._loading_threads)
    assert rc == 0 and seen == [1] and dr.thread_count() == threads
    monkeypatch.undo()
    scene = load_scene(scene_path("absorb.xml"), res=16)
    scene.integrator().set_options(samples_per_voxel=0.5, termination=0.0)
    np.testing.assert_array_equal(io.read_exr(str(out)), render(scene, spp=1, seed=0))
    plain = render(load_scene(scene_path("absorb.xml"), res=16), spp=1, seed=0)
    assert np.abs(io.read_exr(str(out)) - plain).max() > 1e-4  # the option did change the image
    # On a scene whose integrator is not raycast, --raycast is refused in one line.
    rc = cli.main(["render", scene_path("absorb.xml"), "-o", str(out), "-D", "res=8", "-D", "integrator=volpath",
                   "--raycast", "samples_per_voxel=4"])
    err = capsys.readouterr().err
    assert rc == 2 and "--raycast sets options of the raycast integrator" in err and err.count("\n") == 1


def test_mitsuba_messages_keep_their_header_on_one_line():
    text = "[parser.cpp:111] Found unused parameters:\n  - $nosuch=3\n  - $other=4"
    assert cli._friendly(RuntimeError(text)) == "Found unused parameters: - $nosuch=3 - $other=4"


def test_spp_replaces_a_scene_sample_count_of_zero(tmp_path):
    out = tmp_path / "z.exr"
    assert cli.main(["render", scene_path("absorb.xml"), "-o", str(out), "-D", "res=8", "-D", "spp=0"]) == 2
    assert not out.exists()
    assert cli.main(["render", scene_path("absorb.xml"), "-o", str(out), "-D", "res=8", "-D", "spp=0",
                     "--spp", "2"]) == 0
    assert io.read_exr(str(out)).shape[:2] == (8, 8)
