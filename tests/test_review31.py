"""Review 31: long work (sweeps, studies, turntables, resumed and interrupted runs) on a user's own scenes
and folders."""

from __future__ import annotations

import json
import os

import pytest


def _strict(text: str):
    """JSON as RFC 8259 has it (Python's reader takes Infinity and NaN; JavaScript's JSON.parse does not)."""

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_a_sweeps_results_json_is_strict_json_when_an_image_has_an_inf_pixel(tmp_path, monkeypatch):
    """``rcq sweep mine.xml --param samples_per_voxel=1,2 -o out`` where a pixel of every image is Inf (an
    overflowing emission): the difference image of the two is NaN there. Before: results.json held
    ``"max_abs_diff": NaN`` and ``"mean_abs_diff": NaN`` (2 values; JSON.parse and every strict reader refuse
    the file). Now it is strict JSON: each such value null, ``non_finite`` naming it
    (``records/1/max_abs_diff``: "NaN") and a note, as the study's results.json (review26)."""
    import numpy as np

    import rcq.scenes
    from rcq.analysis import sweep

    real = sweep.render

    def with_inf(*args, **kwargs):
        img = np.array(real(*args, **kwargs))
        img[0, 0, 0] = np.inf
        return img

    monkeypatch.setattr(sweep, "render", with_inf)
    out = tmp_path / "out"
    sweep.run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1", "2"])], str(out),
                    defines={"res": "16"}, spp=1, progress=lambda line: None)
    table = _strict((out / "results.json").read_text())
    second = table["records"][1]
    assert second["max_abs_diff"] is None and second["mean_abs_diff"] is None, second
    assert table["non_finite"]["records/1/max_abs_diff"] == "NaN", table["non_finite"]
    assert "null" in table["note"]
    assert table["records"][0]["seconds"] > 0  # the finite values as they were


def test_a_fits_json_is_strict_json_when_it_matches_its_target_exactly(tmp_path):
    """``rcq fit demo target.exr -o out`` with the target rendered from the scene's own TF: the first
    iteration's images equal the target, PSNR Infinity. Before: fit.json held ``"psnr_db": [Infinity, ...]``
    (not JSON: JSON.parse refuses it). Now that value is null and ``non_finite`` names it
    (``psnr_db/0``: "Infinity"); the finite values are as they were."""
    import numpy as np

    from rcq.analysis.fit import FitResult, write_outputs

    img = np.full((4, 4, 3), 0.5, np.float32)
    res = FitResult(keys=["k"], loss=[0.0, 1e-6], psnr_db=[float("inf"), 60.0], seconds=[0.5, 0.1],
                    initial_images=[img], final_images=[img])
    out = write_outputs(res, str(tmp_path / "out"))
    table = _strict(open(out["json"], encoding="utf-8").read())
    assert table["psnr_db"] == [None, 60.0] and table["non_finite"] == {"psnr_db/0": "Infinity"}, table
    assert table["loss"] == [0.0, 1e-6] and table["iterations"] == 2


def _own_iso(tmp_path):
    """The bundled iso scene as a user's own: ``mine.xml`` and its volume ``mine.vol`` in ``tmp_path``."""
    import shutil

    import rcq.scenes

    bundled = rcq.scenes.path("iso.xml")
    shutil.copy(os.path.join(os.path.dirname(bundled), "data", "iso.vol"), tmp_path / "mine.vol")
    text = open(bundled, encoding="utf-8").read().replace('value="data/iso.vol"', 'value="mine.vol"')
    assert "mine.vol" in text
    (tmp_path / "mine.xml").write_text(text)
    return tmp_path / "mine.xml", tmp_path / "mine.vol"


def test_a_volume_edited_during_its_sweep_stops_the_sweep_as_an_edited_xml_does(tmp_path):
    """A user's ``rcq sweep mine.xml --param samples_per_voxel=1,2,4 -o out`` while they rewrite ``mine.vol``
    (the volume the XML loads: here every value scaled by 0.9 after the first render). Before, only an edit
    of the XML stopped the sweep: the renders after the volume's edit were of the new data (3 records, the
    first's key with the old volume's digest, the others' with the new one's) in one table and contact
    sheet, without a word. Now the sweep stops before writing the first render of the new data:
    ``'mine.vol' (a file 'mine.xml' loads) changed while the command ran ...``, 1 of 3 stored; the rerun
    renders all 3 again (their keys are of the new volume)."""
    import numpy as np

    from rcq.analysis.sweep import run_sweep
    from rcq.errors import SceneError

    mine, vol = _own_iso(tmp_path)
    raw = vol.read_bytes()
    out, edited = tmp_path / "out", []

    def edit_after_the_first(line):
        if line.startswith("[1/3]") and not edited:
            head = 48  # the .vol header: the float32 values follow
            values = np.frombuffer(raw[head:], np.float32) * np.float32(0.9)
            vol.write_bytes(raw[:head] + values.tobytes())
            edited.append(line)

    params = [("samples_per_voxel", ["1", "2", "4"])]
    with pytest.raises(SceneError, match="'mine.vol' .*changed while the command ran"):
        run_sweep(str(mine), params, str(out), defines={"res": "16"}, spp=1, progress=edit_after_the_first)
    assert edited and len([n for n in os.listdir(out) if n.startswith("samples_per_voxel-") and
                           n.endswith(".json")]) == 1
    res = run_sweep(str(mine), params, str(out), defines={"res": "16"}, spp=1, progress=lambda line: None)
    assert [r["kept"] for r in res.records] == [False] * 3
    assert len({r["key"]["files"]["mine.vol"] for r in res.records}) == 1


def test_a_killed_runs_temporary_files_are_removed_by_the_next_run_but_not_a_running_ones(tmp_path):
    """``rcq sweep ... -o out`` killed (SIGKILL, a power cut, the OOM killer) while writing an image, and
    ``rcq compare ... -o out`` killed while staging its outputs: before, the temporary ``.rcq-*.exr`` file
    and the ``.rcq-staged-*/`` folder stayed in ``out`` for good (2 entries here, every rerun leaving them,
    one more per kill), and a sweep into that folder was refused ("holds a sweep of (an unrecorded scene)",
    as if the temporary EXR were a sweep's image). Now the next run's first write into the folder removes
    those whose process (on this machine) no longer runs: 0 left; the temporary file of a process still
    writing there (a second run into the same folder) is left alone."""
    import signal
    import subprocess
    import sys

    import rcq.scenes
    from rcq.analysis.sweep import run_sweep

    out = tmp_path / "out"
    out.mkdir()
    killed = ("import os, signal, sys\nfrom rcq.io.images import atomic_path, staged\n"
              "with atomic_path(os.path.join(sys.argv[1], 'a.exr'), '.exr') as tmp:\n"
              "    open(tmp, 'wb').write(b'half an image')\n"
              "    with staged(sys.argv[1]) as put:\n"
              "        open(put('compare.csv'), 'w').write('half a table')\n"
              "        os.kill(os.getpid(), signal.SIGKILL)\n")
    p = subprocess.run([sys.executable, "-c", killed, str(out)], cwd=tmp_path, capture_output=True, text=True)
    assert p.returncode == -signal.SIGKILL, p.stderr
    left = sorted(n for n in os.listdir(out) if n.startswith(".rcq-"))
    assert len(left) == 2, left
    running = ("import os, sys, time\nfrom rcq.io.images import atomic_path\n"
               "with atomic_path(os.path.join(sys.argv[1], 'b.exr'), '.exr') as tmp:\n"
               "    print(os.path.basename(tmp), flush=True)\n"
               "    time.sleep(120)\n")
    live = subprocess.Popen([sys.executable, "-c", running, str(out)], cwd=tmp_path, stdout=subprocess.PIPE,
                            text=True)
    try:
        theirs = live.stdout.readline().strip()
        assert theirs.startswith(".rcq-") and (out / theirs).exists()
        run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1"])], str(out), defines={"res": "8"},
                  spp=1, progress=lambda line: None)
        assert sorted(n for n in os.listdir(out) if n.startswith(".rcq-")) == [theirs]
    finally:
        live.kill()
        live.wait()


def test_an_orbits_time_left_is_at_the_pace_of_the_frames_after_the_first(tmp_path, monkeypatch):
    """``rcq render anatomical.nii -o turn.mp4 --orbit 12``: the first frame loads the scene and compiles the
    kernel, the others reuse it. Measured at 128^2: frame 1 at 1.11 s said "about 12 s left", frame 6 "about
    1 s left"; the other 11 took 0.44 s in all. The pace counted the first frame's compilation in every
    frame. Now frame 1's estimate is said to be an upper bound ("at most about"), and from frame 2 on the
    pace is that of the frames since the first. Here on a clock of the test's: a first frame of 60 s, then
    1 s each: before, frame 2 said "about 5 min left" (61 s over 2 frames, times 10); now "about 10 s"."""
    import numpy as np

    from rcq.scan import prepare
    from rcq.scan import render as scan_render

    clock = [0.0]

    def turn(scene, params, look, spp):
        clock[0] += 60.0 if clock[0] == 0 else 1.0
        return np.zeros((16, 16, 3), np.uint8), 60.0 if clock[0] == 60 else 1.0

    monkeypatch.setattr(scan_render, "_turn", turn)
    monkeypatch.setattr(scan_render, "time", type("Clock", (), {"perf_counter": staticmethod(lambda: clock[0])}))
    lines = []
    prep = prepare(_anatomical(), res=16)
    scan_render.render_orbit(prep, str(tmp_path / "turn.mp4"), 12, progress=lines.append, keep_frames=False)
    frames = [line for line in lines if line.startswith("frame ")]
    assert frames[0].endswith("at most about 11 min left"), frames[0]
    assert frames[1].endswith("about 10 s left") and frames[6].endswith("about 5 s left"), frames


def _anatomical():
    import importlib.util

    return os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                        "anatomical.nii")


def test_ctrl_c_in_a_terminal_stops_a_sweep_on_workers_with_rcqs_lines_alone(tmp_path):
    """``rcq sweep iso --param samples_per_voxel=... -o out --workers 1`` stopped by Ctrl-C in its terminal
    (SIGINT to the whole process group: the Dask worker too). Before: after the interrupt the command waited
    3.6 to 4.9 s without a word (measured: Dask stops a busy worker within 0.8 of its 5 s timeout, then kills
    it), and stderr held the worker's 30-line ``KeyboardInterrupt`` traceback above rcq's line. Now the
    workers leave Ctrl-C to the command (they ignore SIGINT; the command stops them), and stderr says what
    it waits for: ``rcq: stopping the Dask worker (a render under way is stopped within about 5 s) ...``,
    then ``rcq: interrupted: ...`` (exit 130), no traceback."""
    import signal
    import subprocess
    import sys

    import rcq.scenes

    values = ",".join(f"{1 + i / 8:g}" for i in range(40))
    cmd = [sys.executable, "-m", "rcq", "sweep", rcq.scenes.path("iso.xml"), "--param", f"samples_per_voxel={values}",
           "-D", "res=16", "--spp", "1", "-o", str(tmp_path / "out"), "--workers", "1"]
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        first = p.stdout.readline()
        while first and not first.startswith("["):  # a slow machine's "checking the 40 combinations ..." first
            first = p.stdout.readline()
        assert first.startswith("[1/40]"), (first, p.stderr.read() if p.poll() is not None else "")
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, (p.returncode, err)
    lines = err.splitlines()
    assert "Traceback" not in err and len(lines) == 2, err
    assert lines[0].startswith("rcq: stopping the Dask worker (") and lines[1].startswith("rcq: interrupted: "), err


def test_a_read_only_output_folder_is_refused_before_the_work_by_its_own_name(tmp_path, monkeypatch):
    """``rcq compare absorb -o /mnt/ro/cmp`` and ``rcq precision fog -o /mnt/ro/prec`` on a read-only file
    system (measured on a tmpfs remounted read-only): before, each worked its whole run (12.7 and 14.5 s
    here) and then failed with ``Read-only file system: 'rofs/cmp'``; ``rcq sweep ... -o /mnt/ro/sw`` (an
    earlier sweep's folder) and ``rcq render --orbit`` failed at once but named rcq's temporary file
    (``'/mnt/ro/sw/.rcq-22904-5bce98-xujx5tu3.json'``). Now the compare is refused before its work, and a
    write that cannot start names the output and its folder: ``cannot write 'sweep.json' into '/mnt/ro/sw':
    Read-only file system; give -o a folder you can write to``. (The read-only folder is simulated here:
    its access check and the temporary file's creation fail as on the read-only mount.)"""
    import errno
    import tempfile

    from rcq.analysis import compare
    from rcq.errors import RcqError
    from rcq.io import images

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if str(p) == str(ro) else real_access(p, mode, **k))
    worked = []
    monkeypatch.setattr(compare, "_compare", lambda *a, **k: worked.append(1))
    with pytest.raises(RcqError, match=r"cannot write into '.*/ro/cmp': .*give -o a folder you can write to"):
        compare.run_compare("absorb.xml", str(ro / "cmp"), progress=lambda line: None)
    assert not worked and not os.listdir(ro)

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", os.path.join(kwargs["dir"], ".rcq-x.json"))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(RcqError) as err:
        with images.atomic_path(str(ro / "sw" / "sweep.json"), ".json"):
            pass
    assert str(err.value).startswith(f"cannot write 'sweep.json' into {str(ro / 'sw')!r}: Read-only file system")
    assert ".rcq-" not in str(err.value)


def test_a_second_sweep_into_a_folder_a_sweep_is_writing_is_refused(tmp_path):
    """``rcq sweep iso --param samples_per_voxel=4,...,12 -o two`` (9 renders, 72 s at 256^2) and, while it
    runs, ``rcq sweep iso --param samples_per_voxel=0.5,1 -o two`` in another terminal. Before: the second
    moved the first's 4 images done so far into ``two/earlier/`` (an earlier sweep's, as it took them) and
    finished; the first rendered on and failed at its end, ``rcq: error: image file
    'two/samples_per_voxel-4.exr' does not exist`` (exit 2, its tables never written). Now the second is
    refused at once (``sweep: another rcq sweep is writing into 'two' ...; wait for it to end, or choose
    another folder``), nothing of the first's moved, and the first finishes. (Here the second starts from
    the first's progress line, in this process.)"""
    import rcq.scenes
    from rcq.analysis.sweep import run_sweep
    from rcq.errors import RcqError

    iso, out, second = rcq.scenes.path("iso.xml"), tmp_path / "two", []

    def start_the_second(line):
        if line.startswith("[1/3]"):
            with pytest.raises(RcqError, match=r"sweep: another rcq sweep is writing into '.*two'") as err:
                run_sweep(iso, [("samples_per_voxel", ["0.5", "1"])], str(out), defines={"res": "8"}, spp=1,
                          progress=lambda line: None)
            second.append(str(err.value))

    res = run_sweep(iso, [("samples_per_voxel", ["2", "3", "4"])], str(out), defines={"res": "8"}, spp=1,
                    progress=start_the_second)
    assert second and len(res.records) == 3 and not (out / "earlier").exists()
    assert (out / "results.json").is_file()
    again = run_sweep(iso, [("samples_per_voxel", ["0.5", "1"])], str(out), defines={"res": "8"}, spp=1,
                      progress=lambda line: None)  # once the first has ended: taken, as before
    assert len(again.records) == 2


def test_a_sweep_of_a_relative_scene_path_runs_on_workers_in_another_working_folder(tmp_path, monkeypatch):
    """``cd ~/project && rcq sweep mine.xml --param samples_per_voxel=1,2 -o out --scheduler tcp://...``
    where the cluster's workers (dask-jobqueue's Slurm jobs) run in another working folder: before, each task
    named ``mine.xml`` as given, relative, and the first task failed the sweep: ``rcq: error: scene file
    'mine.xml' does not exist`` (a file the user sees in the folder they ran it from). Now the tasks name the
    scene by its absolute path (the same files, on a shared file system) and the sweep runs. A worker that
    cannot read a scene file said "worker on HOST cannot read 'mine.xml' than the client"; now "cannot read
    'mine.xml' (in its working folder '...'; ...)". (The workers are this process, each task run from
    another folder.)"""
    import contextlib

    from rcq.analysis import distribute
    from rcq.analysis.sweep import run_sweep

    _own_iso(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    class Elsewhere:  # a cluster whose worker runs each task in its own working folder
        def run(self, fn, specs, starting=None):
            for i, spec in enumerate(specs):
                here = os.getcwd()
                os.chdir(elsewhere)
                try:
                    distribute.STATE["setup"] = {"variant": None}  # a worker's (set by its first task)
                    result = fn(spec)
                finally:
                    distribute.STATE["setup"] = None
                    os.chdir(here)
                yield i, result

    monkeypatch.setattr(distribute, "executor", lambda *a, **k: contextlib.nullcontext(Elsewhere()))
    monkeypatch.chdir(tmp_path)
    res = run_sweep("mine.xml", [("samples_per_voxel", ["1", "2"])], "out", defines={"res": "8"}, spp=1,
                    progress=lambda line: None, workers=1)
    assert [r["kept"] for r in res.records] == [False, False]
    assert (tmp_path / "out" / "samples_per_voxel-2.exr").is_file()
    from rcq.errors import SceneError

    os.chdir(elsewhere)
    try:
        with pytest.raises(SceneError) as err:
            distribute.STATE["setup"] = {"variant": None}
            distribute.check_file("mine.xml", "0" * 64)
    finally:
        distribute.STATE["setup"] = None
        os.chdir(tmp_path)
    assert "cannot read 'mine.xml' (in its working folder" in str(err.value) and "than" not in str(err.value)


def test_a_second_orbit_into_a_movie_an_orbit_is_writing_is_refused(tmp_path):
    """``rcq render anatomical.nii --orbit 120 --res 512 -o turn.mp4`` (90 s) and, while it runs, the same with
    ``--elevation 40`` into the same ``turn.mp4``. Before: the second emptied the first's frame store
    ("stored frames ... are of another render: rendered again") as the first rendered into it, both
    finished (exit 0) saying they wrote ``turn.mp4``, and the movie was the first's (it finished last): the
    second's 120 frames lost. Now the second is refused at once (``--orbit: another rcq render --orbit is
    writing 'turn.mp4' ...``); once the first ends, it runs. (The first is stood for by its store's lock.)"""
    from rcq.errors import RcqError
    from rcq.io.images import FolderLock
    from rcq.scan import prepare, render_orbit

    prep = prepare(_anatomical(), res=16)
    out = tmp_path / "turn.gif"
    store = tmp_path / ".turn.gif.frames"
    store.mkdir()
    first = FolderLock("--orbit")
    first.take(str(store))
    try:
        with pytest.raises(RcqError, match=r"--orbit: another rcq render --orbit is writing '.*turn.gif'"):
            render_orbit(prep, str(out), 4)
    finally:
        first.release()
    assert not out.exists()
    res = render_orbit(prep, str(out), 4)
    assert res["frames"] == 4 and out.is_file() and not store.exists()


def test_a_second_study_into_a_folder_a_study_is_writing_is_refused(tmp_path, monkeypatch):
    """``rcq study -o out`` (37 s; an hour with a larger ``--res``) and, while it runs, ``rcq study -o out
    --quick`` or ``--fresh`` into the same folder: before (as the code reads; here: it ran), the second ran
    beside the first, its figures (the
    same names in both modes) over the first's and ``--fresh`` removing the first's checkpoints as it wrote
    them. Now the second is refused at once: ``study: another rcq study is writing into 'out' ...``. (The
    sections are two small ones of the test's; the first is stood for by the folder's lock.)"""
    from rcq.analysis import study as st
    from rcq.errors import RcqError
    from rcq.io.images import FolderLock

    def plain(self):
        self.section("plain", "A small section", "t", [], {"x": [1.0, 2.0]})

    monkeypatch.setattr(st, "SECTIONS", ("plain",))
    monkeypatch.setattr(st, "SECTION_SCENES", {"plain": ()})
    monkeypatch.setattr(st.Study, "plain", plain, raising=False)
    out = tmp_path / "out"
    out.mkdir()
    first = FolderLock("study")
    first.take(str(out))
    try:
        with pytest.raises(RcqError, match=r"study: another rcq study is writing into '.*out'"):
            st.run_study(str(out), quick=True, fresh=True, progress=lambda line: None)
    finally:
        first.release()
    assert not (out / ".sections").exists() and not (out / "results.json").exists()
    res = st.run_study(str(out), quick=True, progress=lambda line: None)
    assert "plain" in res["sections"] and (out / "results.json").is_file()


def test_a_sweep_resumes_after_its_projects_folder_is_moved(tmp_path):
    """``cd proj && rcq sweep mine.xml --param samples_per_voxel=1,2 -o out``, then the project folder renamed
    (or copied to a cluster's file system under another path) and ``rcq sweep mine.xml --param
    samples_per_voxel=1,2,4 -o out`` there. Before: refused, ``sweep: 'out' holds a sweep of
    /tmp/r31/proj/iso.xml, not of /tmp/r31/proj2/iso.xml; choose another folder or pass --fresh``: the only
    remedy rendered all again. Now a folder whose sweep is of a scene file of the same name and content is
    taken as this one's (said in a line): the 2 stored renders kept, 1 rendered. Another scene is refused as
    before."""
    import shutil

    import rcq.scenes
    from rcq.analysis.sweep import run_sweep
    from rcq.errors import OptionError

    proj = tmp_path / "proj"
    proj.mkdir()
    mine, _ = _own_iso(proj)
    run_sweep(str(mine), [("samples_per_voxel", ["1", "2"])], str(proj / "out"), defines={"res": "8"}, spp=1,
              progress=lambda line: None)
    moved = tmp_path / "moved"
    shutil.move(str(proj), str(moved))
    lines = []
    res = run_sweep(str(moved / "mine.xml"), [("samples_per_voxel", ["1", "2", "4"])], str(moved / "out"),
                    defines={"res": "8"}, spp=1, progress=lines.append)
    assert [r["kept"] for r in res.records] == [True, True, False], lines
    assert any("the same content as" in line for line in lines), lines
    with pytest.raises(OptionError, match="holds a sweep of"):
        run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1"])], str(moved / "out"),
                  defines={"res": "8"}, spp=1, progress=lambda line: None)


def test_a_killed_scan_renders_volume_copy_is_removed_from_the_temporary_folder_by_the_next(tmp_path, monkeypatch):
    """``rcq render ct.nii.gz -o ct.png`` or ``rcq render ct.nii.gz -o turn.mp4 --orbit 720`` (an hour)
    killed (SIGKILL, the OOM killer): the scan's scene and its whole volume as float32 (512 MB for a 512^3
    scan) stayed in the system's temporary folder (``/tmp/rcq-scan-*/``, ``/tmp/.rcq-orbit-*/``), one more per
    kill. Now they are named as rcq's own temporary files and the next scan render or orbit removes those of
    processes that no longer run. (review70: a scan's render and a serial orbit write no scene any more, so a
    killed one leaves nothing; the folder an orbit on workers writes beside its movie is left by the killed
    process here, and removed by the next such folder's making.)"""
    import signal
    import subprocess
    import sys

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    killed = ("import os, signal, sys\nimport rcq\nrcq.set_variant('llvm_ad_rgb')\nimport rcq.io.scene\n"
              "from rcq.scan import prepare, render_scan\nfrom rcq.scan.render import _scene_folder, write\n"
              "rcq.io.scene.render = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)  # killed as it renders\n"
              "prep = prepare(sys.argv[1], res=16)\n"
              "folder = _scene_folder(os.getcwd())  # an orbit on workers' (beside its movie)\n"
              "write(prep, os.path.join(folder.name, 'scene.xml'))\n"
              "render_scan(prep)\n")
    p = subprocess.run([sys.executable, "-c", killed, _anatomical()], cwd=tmp_path,
                       env=dict(os.environ, TMPDIR=str(tmp)), capture_output=True, text=True)
    assert p.returncode == -signal.SIGKILL, p.stderr
    assert os.listdir(tmp) == [], os.listdir(tmp)  # the killed render left nothing
    left = [f for f in os.listdir(tmp_path) if f != "tmp"]
    assert len(left) == 1, left
    from rcq.scan.render import _scene_folder

    with _scene_folder(str(tmp_path)) as mine:
        assert [f for f in os.listdir(tmp_path) if f != "tmp"] == [os.path.basename(mine)]


def test_an_interrupted_orbit_resumed_from_another_folder_keeps_its_frames(tmp_path, monkeypatch):
    """``rcq render ct.nii --orbit 24 -o turn.mp4`` interrupted after 4 frames, resumed from a subfolder as
    ``rcq render ../ct.nii --orbit 24 -o ../turn.mp4`` (a batch script that starts elsewhere). Before: "stored
    frames ... are of another render (scene file changed): rendered again", all 24 rendered again: the
    written scene's comment names the scan as given, and the frames' key held the XML's digest, comment
    and all. Now the key leaves the comments out: the 4 frames are kept (the volume's content and every
    setting are still in the key)."""
    import shutil

    from rcq.errors import Interrupted
    from rcq.scan import prepare
    from rcq.scan.render import render_orbit

    shutil.copy(_anatomical(), tmp_path / "ct.nii")
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path)

    def stop_after_two(line):
        if line.startswith("frame 2/"):
            raise KeyboardInterrupt

    with pytest.raises(Interrupted):
        render_orbit(prepare("ct.nii", res=16), "turn.gif", 6, progress=stop_after_two)
    monkeypatch.chdir(tmp_path / "sub")
    lines = []
    res = render_orbit(prepare("../ct.nii", res=16), "../turn.gif", 6, progress=lines.append)
    assert res["kept"] == 2, lines
