"""Progress bars: drawn (tqdm, on stderr) where enabled, absent on a pipe and under --quiet."""

from rcq import cli
from rcq.analysis import progress
from rcq.analysis.sweep import parse_param, run_sweep
from tests.conftest import scene_path


def test_sweep_draws_a_bar_per_render_when_enabled(tmp_path, capsys):
    progress.configure(True)
    try:
        run_sweep(scene_path("iso.xml"), [parse_param("samples_per_voxel=1,2,4")], str(tmp_path / "sw"),
                  defines={"res": "8"}, progress=progress.say)
    finally:
        progress.configure(False)
    captured = capsys.readouterr()
    assert "sweep" in captured.err and "3/3" in captured.err  # the bar, with its count
    assert "[3/3]" in captured.out  # the lines, on stdout, not torn by the bar


def test_counting_bar_steps_per_render(capsys):
    from rcq.io.scene import load_scene, render

    scene = load_scene(scene_path("absorb.xml"), res="4", spp="1")
    progress.configure(True)
    try:
        with progress.counting("section") as bar:
            for _ in range(3):
                render(scene)
            assert bar.n == 3
            with progress.bar(5, "inner") as inner:  # a bar inside a bar stays silent
                inner.update(5)
    finally:
        progress.configure(False)
    err = capsys.readouterr().err
    assert "section" in err and "inner" not in err


def test_no_bar_on_a_pipe_and_quiet_prints_only_the_summary(tmp_path, capsys):
    argv = ["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel=1,2", "-D", "res=8", "-o",
            str(tmp_path / "sw")]
    assert cli.main(argv) == 0  # stderr is captured here: not a terminal
    captured = capsys.readouterr()
    assert captured.err == "" and "[2/2]" in captured.out
    assert cli.main(argv + ["-q", "--fresh"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out.strip().splitlines() == [
        f"2 renders -> {tmp_path / 'sw'}/results.json, results.csv, contact_sheet.png"]


def test_a_terminal_gets_a_bar(tmp_path, monkeypatch):
    """stderr on a pseudo-terminal (of no reported size, as in CI): the bar is drawn there. (Since session 35 the
    command in this process, its sys.stderr the terminal's file, read by a thread: the CLI asks sys.stderr.isatty()
    and the bar writes to sys.stderr, the same calls as in a process of its own; one interpreter start fewer.)"""
    import io
    import os
    import pty
    import sys
    import threading

    master, slave = pty.openpty()
    term = io.TextIOWrapper(io.FileIO(slave, "w"), write_through=True)
    chunks = []

    def read():
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # the terminal's other end closed
                break
            if not chunk:
                break
            chunks.append(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    argv = ["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel=1,2,4", "-D", "res=64", "-o",
            str(tmp_path / "sw")]
    with monkeypatch.context() as m:
        m.setattr(sys, "stderr", term)
        try:
            rc = cli.main(argv)
        finally:
            progress.configure(False)
    term.close()
    reader.join(timeout=30)
    os.close(master)
    assert rc == 0
    text = b"".join(chunks).decode(errors="replace")
    # the bar carries the sweep's own time left (review174: by the renders' expected costs), not tqdm's rate
    assert "sweep:" in text and "/3 [" in text and "s left" in text, text
