"""Review 39: long runs in the command line (sweep, study, orbit, fit): Ctrl-C, start-up, shared folders,
leftovers, Dask workers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import rcq.scenes


def _popen(args, tmp_path, setup: str = "", **kw):
    """``rcq ARGS`` in a process of its own; ``setup``: Python run before (a module's constant set)."""
    code = f"import sys\n{setup}\nfrom rcq.cli import main\nraise SystemExit(main())"
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_second_ctrl_c_after_the_interrupted_line_still_exits_130(tmp_path):
    """``rcq sweep iso --param res=16,...,115 -o out``; Ctrl-C while it checks the 100 combinations, and again
    as it says ``rcq: interrupted``. Before: exit -2 (killed by SIGINT): Python puts SIGINT back to its default
    as it shuts down, and the shutdown took 0.2 to 0.5 s (``python -m rcq sweep``, the second Ctrl-C 0.05 s
    after the first: -2 in 19 of 20 runs, this and the cause below). Now 130 (20 of 20), the one line said and
    no traceback."""
    values = ",".join(str(16 + i) for i in range(100))
    p = _popen(["sweep", rcq.scenes.path("iso.xml"), "--param", f"res={values}", "--spp", "1", "-o",
                str(tmp_path / "out")], tmp_path,
               "import rcq.analysis.sweep as s; s.CHECK_SAID_S = 0")  # said at once, not after 5 s
    try:
        line = p.stdout.readline()
        assert line.startswith("checking the 100 combinations"), line
        p.send_signal(signal.SIGINT)
        said = p.stderr.readline()
        p.send_signal(signal.SIGINT)  # the second Ctrl-C, at once
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert said == "rcq: interrupted\n", said + err
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err, err
    assert not (tmp_path / "out").exists()  # stopped in the check: nothing written


def test_ctrl_c_caught_inside_a_string_exec_does_not_kill_python_m_rcq(tmp_path):
    """``python -m rcq sweep ...``, Ctrl-C once, landing while an import exec's a string (SciPy's
    ``exec("from numpy import *")``, imported during a sweep's check): CPython notes the KeyboardInterrupt as
    unhandled although rcq catches it, and under ``-m`` exits by killing itself with SIGINT. Before: the line
    ``rcq: interrupted`` said, then exit -2 (2 of 16 single Ctrl-C's at random moments of a sweep's check);
    now 130. The command here (``rcq scenes``) raises the KeyboardInterrupt inside a string ``exec``, as that
    Ctrl-C did."""
    (tmp_path / "go.py").write_text(
        "import rcq.cli\n"
        "def interrupted(args):\n"
        "    exec('raise KeyboardInterrupt')  # as a Ctrl-C inside an import's exec\n"
        "rcq.cli.cmd_scenes = interrupted\n"
        "import runpy\n"
        "runpy.run_module('rcq', run_name='__main__')\n", encoding="utf-8")
    p = subprocess.run([sys.executable, "-m", "go", "scenes", "-o", str(tmp_path / "s")], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert p.stderr == "rcq: interrupted\n", p.stderr
    assert p.returncode == 130, (p.returncode, p.stderr)


def test_a_refusal_by_a_shared_folder_names_the_run_that_holds_it(tmp_path, monkeypatch):
    """``rcq study -o out`` and, as it starts (its folder's lock taken, nothing written yet: the study's
    checks), ``rcq sweep iso --param ... -o out``: before, the sweep's refusal said ``sweep: another rcq
    sweep is writing into 'out'`` (its own kind; no sweep ran). Now ``sweep: another rcq study is writing
    into 'out' (process N; ...`` with the study's process id; a study refused by a sweep's lock (of this
    process) names the sweep. (The study here waits once its lock is taken.)"""
    import pytest

    from rcq.analysis import study as st
    from rcq.analysis.sweep import run_sweep
    from rcq.errors import RcqError
    from rcq.io.images import FolderLock

    out = tmp_path / "out"
    wait = ("import time, rcq.io.images as im\n"
            "take = im.FolderLock.take\n"
            "def taken(self, folder):\n"
            "    take(self, folder); print('taken', flush=True); time.sleep(60)\n"
            "im.FolderLock.take = taken")
    p = _popen(["study", "-o", str(out), "--quick"], tmp_path, wait)
    try:
        assert p.stdout.readline() == "taken\n", p.communicate()[1] if p.poll() is not None else ""
        with pytest.raises(RcqError, match=rf"sweep: another rcq study is writing into '.*out' \(process {p.pid};"):
            run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1", "2"])], str(out),
                      defines={"res": "8"}, spp=1, progress=lambda line: None)
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
    assert not (out / "samples_per_voxel-1.exr").exists()

    monkeypatch.setattr(st, "SECTIONS", ())
    other = tmp_path / "other"
    other.mkdir()
    held = FolderLock("sweep")
    held.take(str(other))
    try:
        with pytest.raises(RcqError, match=rf"study: another rcq sweep is writing into '.*other' \(process "
                                           rf"{os.getpid()};"):
            st.run_study(str(other), quick=True, progress=lambda line: None)
    finally:
        held.release()


def test_a_sweep_hashes_each_data_file_once_and_says_so_when_large(tmp_path, monkeypatch):
    """``rcq sweep iso --param samples_per_voxel=1,2 -o out`` (the volume 1 GB, say): before, the volume was
    hashed 3 times, once at the start (without a word: 1 to 4.5 s a GB, measured 4.5 here under load) and once
    in each render's key. Now once, with ``hashing the files the scenes load (1, ... GB) ...`` said before
    where they reach DIGEST_SAID_BYTES (256 MB; 1 byte here). A file edited after it was hashed is hashed
    again (its ctime moved), as before."""
    from rcq.analysis import provenance, sweep

    hashed = []
    real = provenance._hash_file
    monkeypatch.setattr(provenance, "_DIGESTS", {})
    monkeypatch.setattr(provenance, "_hash_file", lambda path: hashed.append(os.path.basename(path)) or real(path))
    monkeypatch.setattr(sweep, "DIGEST_SAID_BYTES", 1)
    said = []
    # (session 36: two values, not three; before, 3 hashes of the volume, now 1)
    sweep.run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1", "2"])], str(tmp_path / "out"),
                    defines={"res": "16"}, spp=1, progress=said.append)
    vols = [h for h in hashed if h.endswith(".vol")]
    assert len(vols) == 1, hashed
    first = said.index(next(s for s in said if s.startswith("hashing the files the scenes load (1, ")))
    assert first < said.index(next(s for s in said if s.startswith("[1/2]"))), said

    f = tmp_path / "grid.bin"
    f.write_bytes(b"a" * 1000)
    # older than RECENT_NS: its digest is kept (session 36: RECENT_NS 20 ms here and 0.1 s of sleep, not 1 s and
    # 1.1 s; 0.1 s is many ticks of the kernel's coarse file-time clock, so the edit below moves the ctime)
    monkeypatch.setattr(provenance, "RECENT_NS", 20_000_000)
    time.sleep(0.1)
    before = provenance.file_digest(str(f))
    assert provenance.file_digest(str(f)) == before and hashed.count("grid.bin") == 1
    with open(f, "r+b") as fh:  # the same size, its content edited in place
        fh.write(b"b")
    assert provenance.file_digest(str(f)) != before and hashed.count("grid.bin") == 2


def test_temporary_files_named_the_old_way_go_once_a_day_old(tmp_path):
    """A folder holding what an rcq of before review31 left when killed (``.rcq-k3j9x_2a.exr``, a staged
    ``.rcq-staged-0qz8h1mw/``, a scan's ``rcq-scan-...`` volume folder in /tmp): before, never removed (no
    process id in the name: 3 of 3 left after the next run's write). Now removed by the next write once a
    day old; a fresh one (a running old rcq's) and names not rcq's are left."""
    from rcq.io import images

    old = [tmp_path / ".rcq-k3j9x_2a.exr", tmp_path / ".rcq-staged-0qz8h1mw", tmp_path / "rcq-scan-a1b2c3d4"]
    old[0].write_bytes(b"half an EXR")
    for d in old[1:]:
        d.mkdir()
        (d / "x.exr").write_bytes(b"x")
    fresh, other = tmp_path / ".rcq-fresh123.json", tmp_path / ".rcq-notes.txt"
    fresh.write_text("{")
    other.write_text("mine")
    two_days = time.time() - 2 * 86400
    for p in old:
        os.utime(p, (two_days, two_days))
    with images.atomic_path(str(tmp_path / "a.json"), ".json") as tmp, open(tmp, "w") as fh:
        fh.write("{}")
    assert not any(p.exists() for p in old)
    assert fresh.exists() and other.exists() and (tmp_path / "a.json").exists()


def test_an_interrupted_orbit_says_where_its_frames_are_and_how_to_discard_them(tmp_path, monkeypatch, capsys):
    """``rcq render anatomical.nii --orbit 6 -o turn.gif``, Ctrl-C after 3 frames, then ``rcq render ...
    --orbit 6 -o spin.gif`` (another name): before, the interrupt said the frames' folder and to rerun, not how
    to discard them, and the second orbit said nothing of ``.turn.gif.frames/`` (3 frames) left beside it.
    Now the interrupt adds ``or remove that folder to discard them``, and the second orbit says ``an
    interrupted orbit's 3 frames (... MB) are in .../.turn.gif.frames: its command (-o .../turn.gif) resumes
    it; remove that folder to discard them``."""
    import importlib.util

    import rcq.scan.render as rs
    from rcq import cli

    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    real_turn, calls = rs._turn, []

    def turn(*a, **k):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real_turn(*a, **k)

    monkeypatch.setattr(rs, "_turn", turn)
    assert cli.main(["render", anatomical, "--orbit", "6", "--res", "16", "-o", str(tmp_path / "turn.gif")]) == 130
    err = capsys.readouterr().err
    assert "frames stored in" in err and "or remove that folder to discard them" in err, err
    calls[:] = [0] * 10
    assert cli.main(["render", anatomical, "--orbit", "2", "--res", "16", "-o", str(tmp_path / "spin.gif")]) == 0
    out = capsys.readouterr().out
    assert ("an interrupted orbit's 3 frames (" in out and f"are in {tmp_path / '.turn.gif.frames'}: its command "
            f"(-o {tmp_path / 'turn.gif'}) resumes it; remove that folder to discard them" in out), out
    assert "spin.gif.frames" not in out


def test_an_interrupted_local_cluster_kills_its_busy_worker_at_once(tmp_path):
    """``rcq sweep ... --workers 1``, Ctrl-C while the worker renders: before, Dask's Nanny asked the busy
    worker to stop and waited for 0.8 of its 5 s close timeout before killing it (the command ended 3.7 to
    4.6 s after Ctrl-C, measured; its task ran on meanwhile). Now the worker is killed at once (SIGKILL; its
    Nanny told not to start another): the stop takes 0.1 s and the command ends 1.6 to 2.5 s after Ctrl-C
    (its interpreter's exit, mostly). Here a task that writes a file 2 s after it starts never writes it."""
    from rcq.analysis import distribute

    started, finished = tmp_path / "started", tmp_path / "finished"
    task = (f"import pathlib, time\npathlib.Path({str(started)!r}).write_text('')\ntime.sleep(2)\n"
            f"pathlib.Path({str(finished)!r}).write_text('')")
    try:
        with distribute.executor(1) as ex:
            ex.client.submit(exec, task, pure=False)
            deadline = time.time() + 60
            while not started.exists() and time.time() < deadline:
                time.sleep(0.05)
            assert started.exists()
            t0 = time.time()
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    time.sleep(max(0.0, t0 + 2.5 - time.time()))
    assert not finished.exists()
