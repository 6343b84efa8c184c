"""Sweeps on Dask (rcq.analysis.distribute): the serial run's results, workers that keep their scenes,
a killed worker, a lost scheduler and a failing task.

Every cluster here is on loopback (127.0.0.1), started and stopped by the test itself.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import signal
import warnings

import numpy as np
import pytest

from rcq import cli, io
from rcq.analysis import distribute
from rcq.analysis.sweep import render_combination, run_sweep
from rcq.errors import RcqError, SceneError
from tests.conftest import scene_path

# 6 rates x 2 shadings (a scene <default>: a new scene at every step) = 12 renders, and a reference.
PARAMS = [("samples_per_voxel", ["0.5", "1", "2", "3", "4", "6"]), ("shading", ["none", "phong"])]
KW = dict(defines={"res": "20"}, spp=1, reference={"samples_per_voxel": "8"})
# the only columns a distributed run may change (kept: whose the times are; review265: the warm renders' spread
# and count, more_warm's by their pace; review276: the warm renders' times, warm_times)
TIMES = {"seconds", "seconds_min", "seconds_max", "warm_renders", "warm_times", "first_s", "kept"}
N = 12
#: the sweeps here time each setting by one warm render (sweep.WARM_MIN 1, WARM_SECONDS 0; the rule: at least 3 of
#: these renders of 0.02 s): what they check (images, records less TIMES, loads, tasks) is not the timing's, and the
#: serial run took 2.6 to 3.2 s so in place of 5.1 to 7.1 (session 35, alternated in one process, load 2 to 4)
FEW_WARM = "from rcq.analysis import sweep; sweep.WARM_MIN = 1; sweep.WARM_SECONDS = 0.0"


def _quiet(line):
    pass


@pytest.fixture(scope="module")
def cluster():
    """Two workers on loopback. No client of the test's own stays open while a sweep runs: the sweep's
    is the only one in the process then (two clients' futures in one process confuse their event loops)."""
    from distributed import LocalCluster

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "port 8787 in use"
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.CRITICAL) as c:
            from distributed import Client

            with Client(c.scheduler_address, set_as_default=False) as client:
                client.run(exec, FEW_WARM)  # (a worker the nanny restarts takes the rule's renders again)
            yield c


def _on_workers(c, fn, **kw):
    from distributed import Client

    with Client(c.scheduler_address, set_as_default=False) as client:
        return client.run(fn, **kw)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    from rcq.analysis import sweep

    out = tmp_path_factory.mktemp("serial")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sweep, "WARM_MIN", 1)
        mp.setattr(sweep, "WARM_SECONDS", 0.0)
        _no_sheet(mp)
        run_sweep(scene_path("iso.xml"), PARAMS, str(out), progress=_quiet, **KW)
    return out


def _no_sheet(mp):
    """The sweep's contact sheet not drawn (session 35: matplotlib, some 0.5 s a sweep; it is not compared)."""
    from rcq.analysis import plots

    mp.setattr(plots, "contact_sheet", lambda *a, **k: None)


def _records(out) -> dict:
    rec = json.load(open(out / "results.json", encoding="utf-8"))["records"]
    return {r["name"]: {k: v for k, v in r.items() if k not in TIMES} for r in rec}


def _rows(out) -> list[dict]:
    rows = list(csv.DictReader(open(out / "results.csv", encoding="utf-8")))
    return [{k: v for k, v in r.items() if k not in TIMES} for r in rows]


def _assert_same_as_serial(out, serial_out):
    names = sorted(_records(serial_out))
    assert len(names) == N
    assert _records(out) == _records(serial_out)  # keys, differences, errors against the reference
    assert _rows(out) == _rows(serial_out)  # the same rows in the same order
    for n in names + ["reference"]:
        a, b = io.read_exr(str(out / f"{n}.exr")), io.read_exr(str(serial_out / f"{n}.exr"))
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a, b)  # bit for bit
    for n in names:
        if (serial_out / f"diff_{n}.png").is_file():
            assert (out / f"diff_{n}.png").read_bytes() == (serial_out / f"diff_{n}.png").read_bytes()
    # Nothing half-written: no temporary file left, every record a whole JSON document.
    assert not [f for f in os.listdir(out) if f.startswith(".rcq-")]
    for n in names:
        json.load(open(out / f"{n}.json", encoding="utf-8"))


def test_the_serial_sweep_is_not_trivial(serial):
    # The comparisons below mean something only if the settings change the pixels.
    imgs = {n: io.read_exr(str(serial / f"{n}.exr")) for n in _records(serial)}
    distinct = {img.tobytes() for img in imgs.values()}
    assert len(distinct) == N and all(img.max() > 0 for img in imgs.values())


# slow tier (session 37): the default run keeps a sweep on two workers equal to the serial run in
# tests/test_distributed.py::test_a_worker_killed_mid_sweep_loses_nothing (the module's cluster, one of them killed),
# and --workers' own local cluster (its workers' threads and kernel cache) in
# tests/test_distributed.py::test_local_workers_share_the_cores_and_the_kernel_cache
@pytest.mark.slow
def test_sweep_on_two_local_workers_equals_the_serial_run(tmp_path, serial, capsys):
    out = tmp_path / "two"
    argv = ["sweep", scene_path("iso.xml"), "-o", str(out), "--spp", "1", "-D", "res=20", "--workers", "2",
            "--reference", "samples_per_voxel=8"] + [a for n, v in PARAMS for a in ("--param", f"{n}={','.join(v)}")]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count(f"/{N}] ") == N  # one progress line per render
    _assert_same_as_serial(out, serial)


# slow tier (session 34): the default run keeps a distributed sweep's equality to the serial run in
# tests/test_distributed.py::test_a_worker_killed_mid_sweep_loses_nothing (session 37: after a kill; the one without
# a kill is in the slow tier since session 37), and a serial rerun keeping what the workers stored in
# tests/test_distributed.py::test_a_lost_scheduler_fails_in_one_line_and_the_rerun_resumes
@pytest.mark.slow
def test_rerun_of_a_distributed_sweep_keeps_everything(tmp_path, serial, cluster, monkeypatch):
    from rcq.analysis import sweep

    monkeypatch.setattr(sweep, "WARM_MIN", 1)  # the workers' rule (FEW_WARM): their times are whole, kept
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    c = cluster
    out = tmp_path / "again"
    lines = []
    run_sweep(scene_path("iso.xml"), PARAMS, str(out), progress=lines.append, scheduler=c.scheduler_address, **KW)
    _assert_same_as_serial(out, serial)
    lines.clear()
    run_sweep(scene_path("iso.xml"), PARAMS, str(out), progress=lines.append, **KW)  # serially
    assert sum("done before, kept" in ln for ln in lines) == N + 1  # the N images and the reference


# slow tier (session 37): the default run keeps a worker's reading a scene once for the many tasks it renders
# (not once a task) in tests/test_distributed.py::test_a_turntable_on_workers_equals_the_serial_one (six frames
# of one scan's scene on two workers: at most one load a worker, and one more per task run twice)
@pytest.mark.slow
def test_workers_keep_their_scenes(tmp_path, cluster, monkeypatch):
    """Each worker loads each scene once and renders many settings of it (the volume is read once per
    worker): at most 2 scenes (2 shadings) per worker, 14 tasks (12 and the reference on 2 workers)."""
    c = cluster
    _no_sheet(monkeypatch)
    before = _on_workers(c, distribute.state)
    run_sweep(scene_path("iso.xml"), PARAMS, str(tmp_path / "w"), progress=_quiet,
              scheduler=c.scheduler_address, **KW)
    after = _on_workers(c, distribute.state)
    assert set(after) == set(before)  # no worker was lost
    loads = {w: after[w]["loads"] - before[w]["loads"] for w in after}
    tasks = {w: after[w]["tasks"] - before[w]["tasks"] for w in after}
    assert sum(tasks.values()) == N + 1
    # 2 shadings: a worker that renders k tasks loads at most min(k, 2) scenes (kept, not reloaded,
    # although consecutive renders alternate between them); loading per task would give 13.
    assert all(loads[w] <= min(tasks[w], 2) for w in after), (loads, tasks)
    assert sum(loads.values()) <= 4


def test_a_worker_killed_mid_sweep_loses_nothing(tmp_path, serial, cluster, monkeypatch):
    from distributed import get_client

    c = cluster
    _no_sheet(monkeypatch)
    out = tmp_path / "killed"
    killed = []

    def kill_a_busy_worker(line):
        if killed or line.startswith("reference "):  # the reference's line comes before the sweep's tasks
            return
        client = get_client()  # the sweep's own
        busy = [w for w, tasks in client.processing().items() if tasks]
        assert busy, "no worker holds a task: the kill would test nothing"
        pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    run_sweep(scene_path("iso.xml"), PARAMS, str(out), progress=kill_a_busy_worker,
              scheduler=c.scheduler_address, **KW)
    assert killed
    _assert_same_as_serial(out, serial)  # every result present once, whole, and the serial run's
    rec = json.load(open(out / "results.json", encoding="utf-8"))["records"]
    assert sorted(r["name"] for r in rec) == sorted(set(r["name"] for r in rec))
    c.wait_for_workers(2, timeout=60)  # the nanny restarted it
    assert killed[0] not in _on_workers(c, os.getpid).values()


def test_a_lost_scheduler_fails_in_one_line_and_the_rerun_resumes(tmp_path, serial, monkeypatch):
    from distributed import LocalCluster

    from rcq.analysis import sweep

    # (session 37) the serial rerun's settings timed by one warm render and no contact sheet, as the serial
    # fixture's (what is compared leaves the times out)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    _no_sheet(monkeypatch)

    out = tmp_path / "lost"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "port 8787 in use"
        # (session 37: one worker, not two: a lost scheduler is the same loss with either, and a worker process
        # fewer to start and stop)
        lc = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.CRITICAL)
    seen = []

    def stop_after_three(line):
        seen.append(line)
        if len(seen) == 3:
            lc.close(timeout=10)

    try:
        with pytest.raises(RcqError, match="lost the Dask scheduler") as info:
            run_sweep(scene_path("iso.xml"), PARAMS, str(out), progress=stop_after_three,
                      scheduler=lc.scheduler_address, **KW)
    finally:
        lc.close(timeout=10)
    assert "\n" not in str(info.value) and "run the command again" in str(info.value)
    lines = []
    run_sweep(scene_path("iso.xml"), PARAMS, str(out), progress=lines.append, **KW)
    kept = sum("done before, kept" in ln for ln in lines)
    assert 3 <= kept < N  # what was stored before the loss is kept, the rest rendered now
    _assert_same_as_serial(out, serial)


def test_a_failing_task_raises_rcqs_own_error(tmp_path, cluster):
    c = cluster
    good = {"scene": scene_path("iso.xml"), "scene_defs": {"res": "8"}, "opts": {}, "spp": 1, "seed": 0,
            "old_key": None}
    bad = dict(good, sha256="0" * 64)  # a worker that reads other bytes than the client did
    with distribute.executor(scheduler=c.scheduler_address) as ex, pytest.raises(SceneError) as info:
        list(ex.run(render_combination, [good, bad, good]))
    msg = str(info.value)
    assert "reads other content in" in msg and "shared file system" in msg and "\n" not in msg
    assert cli._friendly(info.value) == msg  # the CLI prints this one line, no Dask traceback
    frames, tb = [], info.value.__traceback__
    while tb is not None:
        frames.append(tb.tb_frame.f_code.co_filename)
        tb = tb.tb_next
    assert not [f for f in frames if f"{os.sep}distributed{os.sep}" in f], frames  # raised as rcq raised it


def test_flags_are_checked(tmp_path, capsys):
    argv = ["sweep", "iso", "--param", "f=1", "-o", str(tmp_path / "x")]
    assert cli.main(argv + ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert cli.main(argv + ["--workers", "0"]) == 2
    assert cli.main(argv + ["--scheduler", "127.0.0.1:1"]) == 2
    assert "tcp://host:8786" in capsys.readouterr().err
    assert cli.main(["render", "demo", "-o", str(tmp_path / "a.png"), "--workers", "2"]) == 2
    assert "--orbit" in capsys.readouterr().err
    assert distribute.threads_per_worker(2, 16) == 8 and distribute.threads_per_worker(4, 2) == 1


def test_a_turntable_on_workers_equals_the_serial_one(tmp_path, cluster):
    from rcq.scan import prepare, render_orbit
    from tests.scan.test_readers import ANATOMICAL

    c = cluster
    prep = prepare(ANATOMICAL, preset="mr-generic", res=20)
    serial = render_orbit(prep, str(tmp_path / "serial.gif"), 6)
    before = _on_workers(c, distribute.state)
    spread = render_orbit(prep, str(tmp_path / "spread.gif"), 6, scheduler=c.scheduler_address)
    after = _on_workers(c, distribute.state)
    assert len({f.tobytes() for f in serial["images"]}) == 6  # six different views
    for a, b in zip(serial["images"], spread["images"], strict=True):
        np.testing.assert_array_equal(a, b)
    assert (tmp_path / "serial.gif").read_bytes() == (tmp_path / "spread.gif").read_bytes()
    loads = sum(after[w]["loads"] - before[w]["loads"] for w in after)
    tasks = sum(after[w]["tasks"] - before[w]["tasks"] for w in after)
    # every frame ran (Dask may run a task twice: a steal racing its start; seen under load, 7 tasks), and
    # the scan's scene was read once per worker, not once per frame; a task run twice may have read it once
    # more (seen once under load: 7 tasks, 3 loads; and 6 tasks, 3 loads beside another pytest-xdist worker,
    # one worker reading it twice); once per frame would be 6 or more
    assert 6 <= tasks <= 8 and loads <= 3 + (tasks - 6), (tasks, loads)
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".rcq-")]  # its scene folder removed


def test_a_study_section_on_a_worker_equals_the_serial_one(tmp_path, cluster):
    from rcq.analysis.study import Study, run_section

    c = cluster
    here = Study(str(tmp_path / "here"), True, progress=_quiet)
    here.thin_window()
    with distribute.executor(scheduler=c.scheduler_address) as ex:
        (_, there), = ex.run(run_section, [{"name": "thin_window", "quick": True}])
    as_stored = lambda x: json.loads(json.dumps(x, default=float))  # noqa: E731 (what the checkpoint holds)
    assert as_stored(there["section"]) == as_stored(here.results["sections"]["thin_window"])
    assert there["claims"] == here.results["claims"]
    assert set(there["files"]) == {"thin_window.png"}
    assert there["files"]["thin_window.png"] == (tmp_path / "here" / "thin_window.png").read_bytes()


@pytest.mark.slow
def test_the_quick_study_on_two_workers(tmp_path, capsys):
    out = tmp_path / "study"
    assert cli.main(["study", "-o", str(out), "--quick", "--workers", "2"]) == 0
    res = json.load(open(out / "results.json", encoding="utf-8"))
    from rcq.analysis.study import SECTIONS

    assert list(res["sections"]) == list(SECTIONS)
    for sec in res["sections"].values():
        for src, _ in sec["images"]:
            assert (out / src).is_file(), src
    assert cli.main(["study", "-o", str(out), "--quick"]) == 0  # serially: every section kept
    assert capsys.readouterr().out.count("done before, kept") == len(SECTIONS)


def test_local_workers_share_the_cores_and_the_kernel_cache():
    """--workers 2 on this machine: each worker gets cores/2 Dr.Jit threads (not all the cores, which
    two workers would oversubscribe) and the client's kernel cache folder."""
    import drjit as dr

    cores = distribute.cores()
    with distribute.executor(workers=2) as ex:
        seen = [s for _, s in ex.run(distribute.probe, [{}] * 6)]
    assert {s["threads"] for s in seen} == {max(1, cores // 2)}
    assert dr.thread_count() >= cores or cores == 1  # the client's own is untouched
    want = os.environ.get("DRJIT_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".drjit")
    assert {s["cache_dir"] for s in seen} == {want}
    assert {s["pid"] for s in seen} - {os.getpid()}  # other processes rendered
