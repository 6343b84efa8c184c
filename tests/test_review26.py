"""Review 26: long work (sweeps, studies, turntables, resumed runs) on a user's own scenes and folders."""

from __future__ import annotations

import math


def test_time_to_rmse_interpolates_between_neighbouring_settings_not_neighbouring_times():
    """``rcq compare`` on a small user scene: raycast's rows f = 0.5, 1, 2, 4 timed 0.0021, 0.0035, 0.0019,
    0.0030 s (small images: the timings are noise) with RMSE 4.3e-5, 2.9e-5, 4.3e-6, 8.3e-7. Before, the
    points were sorted by seconds and the time to RMSE 3.5e-5 interpolated between f = 0.5 and f = 4, which
    are neighbours only in time: 0.00214 s "interpolated", more than f = 2's 0.0019 s, measured below the
    target. Now the points go in the order of f (as the speed against error chart draws them): between
    f = 0.5 and f = 1, 0.00274 s, capped by the least measured time that reaches the target: 0.0019 s,
    "measured". Times that rise with f (0.0019, 0.0024, 0.0030, 0.0042): 1e-5 between f = 1 and 2, 0.00272 s,
    as before. f = 1 timed after f = 2 (0.0019, 0.0031, 0.0030, 0.0042): before, 1e-5 was interpolated
    between f = 0.5 and f = 2, 0.00254 s; now between f = 1 and 2 (0.00305), capped at f = 2's 0.0030 s."""
    from rcq.analysis.compare import time_to_reach

    errors = [4.3e-5, 2.9e-5, 4.3e-6, 8.3e-7]
    rates = [0.5, 1, 2, 4]
    noisy = list(zip([0.0021, 0.0035, 0.0019, 0.0030], errors, strict=True))
    s, how = time_to_reach(noisy, 3.5e-5, rates=rates, monte_carlo=False)
    assert (s, how) == (0.0019, "measured"), (s, how)
    rising = list(zip([0.0019, 0.0024, 0.0030, 0.0042], errors, strict=True))
    s, how = time_to_reach(rising, 1e-5, rates=rates, monte_carlo=False)
    w = math.log(1e-5 / 2.9e-5) / math.log(4.3e-6 / 2.9e-5)  # between f = 1 and f = 2, the curve's crossing
    assert how == "interpolated" and abs(s - 0.0024 * (0.0030 / 0.0024) ** w) < 1e-12, (s, how)
    # a time-sorted order that differs from the rates' (f = 2 timed before f = 1): still f = 1 to f = 2
    swapped = list(zip([0.0019, 0.0031, 0.0030, 0.0042], errors, strict=True))
    s, how = time_to_reach(swapped, 1e-5, rates=rates, monte_carlo=False)
    assert how == "measured" and s == 0.0030, (s, how)  # interpolation 0.00305 is above f = 2's measured 0.0030


def _strict(text: str):
    """JSON as RFC 8259 has it (Python's reader takes Infinity and NaN; JavaScript's JSON.parse does not)."""
    import json

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_study_results_are_strict_json_and_a_resumed_study_reads_its_own_values(tmp_path, monkeypatch):
    """``rcq study -o out`` where a section measures a time to an error never reached (volpath's
    ``time_to_rmse`` gives inf, its ratio inf/inf = NaN; a PSNR of an exact image is inf), interrupted and
    run again. Before: results.json held ``Infinity`` and ``NaN`` (3 of them here; node's JSON.parse and
    every strict reader refuse the file), and the checkpoint of each section too. Now both are strict JSON:
    each such number null, the section's ``non_finite`` naming it (``numbers/never/raycast/0``:
    "Infinity") and a top-level note; the resumed study keeps the section and writes the same file."""
    import numpy as np

    from rcq.analysis import study as st

    def measured(self):
        self.section("measured", "A section that never reaches its target", "t", [],
                     {"never": {"raycast": [float("inf"), "not reached"], "ratio": float("nan")},
                      "psnr_db": [np.float32("inf"), 31.5], "drop": -np.inf, "count": np.int64(3)})
        self.claim("says", "measured", "yes")

    def plain(self):
        self.section("plain", "A finite section", "t", [], {"x": [1.0, 2.0]})

    monkeypatch.setattr(st, "SECTIONS", ("measured", "plain"))
    monkeypatch.setattr(st, "SECTION_SCENES", {"measured": (), "plain": ()})
    monkeypatch.setattr(st.Study, "measured", measured, raising=False)
    monkeypatch.setattr(st.Study, "plain", plain, raising=False)
    out = tmp_path / "study"
    lines = []
    st.run_study(str(out), quick=True, progress=lines.append)
    first = _strict((out / "results.json").read_text())
    numbers = first["sections"]["measured"]["numbers"]
    assert numbers["never"] == {"raycast": [None, "not reached"], "ratio": None}
    assert numbers["psnr_db"] == [None, 31.5] and numbers["drop"] is None and numbers["count"] == 3
    assert first["sections"]["measured"]["non_finite"] == {
        "numbers/never/raycast/0": "Infinity", "numbers/never/ratio": "NaN", "numbers/psnr_db/0": "Infinity",
        "numbers/drop": "-Infinity"}
    assert "non_finite" not in first["sections"]["plain"] and "null" in first["note"]
    for ckpt in (out / ".sections").iterdir():
        _strict(ckpt.read_text())
    assert "Infinity" not in (out / "index.html").read_text()
    lines.clear()
    st.run_study(str(out), quick=True, progress=lines.append)  # resumed: both kept
    assert sum("done before, kept" in line for line in lines) == 2, lines
    again = _strict((out / "results.json").read_text())
    assert again["sections"] == first["sections"] and again["claims"] == first["claims"]


def test_sweep_loads_its_scene_once(tmp_path, monkeypatch):
    """``rcq sweep iso --param samples_per_voxel=1,2 -D res=16 --spp 1 -o out``: the scene was loaded once
    to check every combination and once more to render them (the MNI scan's scene 0.16 s each here; a
    user's 512^3 volume, seconds of reading and uploading it twice). Now the scenes checked are the ones
    rendered: 1 load for an option sweep (before 2); a sweep of 3 values of a default, 4 loads (before 6:
    the first two scenes stay loaded from the check, the third is loaded again). The images are those of
    a fresh load (the sweep's bit-for-bit check against workers is test_distributed's)."""
    import rcq.scenes
    from rcq.analysis import sweep

    calls = []
    real = sweep.load_scene_with

    def counting(path, defs, *a, **k):
        calls.append(dict(defs))
        return real(path, defs, *a, **k)

    monkeypatch.setattr(sweep, "load_scene_with", counting)
    scene = rcq.scenes.path("iso.xml")
    res = sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"])], str(tmp_path / "a"),
                          defines={"res": "16"}, spp=1, progress=lambda line: None)
    assert len(calls) == 1, calls
    assert [r["kept"] for r in res.records] == [False, False]
    calls.clear()
    sweep.run_sweep(scene, [("f", ["1", "2", "4"])], str(tmp_path / "b"), defines={"res": "16"}, spp=1,
                    progress=lambda line: None)
    assert len(calls) == 4, calls


def _exrs(folder):
    return sorted(p.name for p in folder.glob("*.exr"))


def test_a_resumed_sweep_knows_its_images_whatever_the_order_of_param_and_sets_an_earlier_sweeps_aside(tmp_path):
    """A user's sweep ``rcq sweep iso --param samples_per_voxel=1,2 --param order=pre,post -D res=16 --spp 1
    -o out`` (4 images), run again with the flags the other way round (``--param order=pre,post --param
    samples_per_voxel=1,2``): before, none of the 4 was recognised (other file names): all 4 rendered again
    and the folder held 8 EXRs, the first run's 4 beside this one's. Now the 4 are renamed and kept, the
    folder holds 4. Then ``--param samples_per_voxel=1,4 --param order=post``: before, the 3 images of
    combinations it does not have (and their records, PNGs, difference images) stayed in ``out`` beside its
    2, with an earlier difference image, where they could be taken for its own; now they are moved to
    ``out/earlier/`` (said in a line), ``out`` holds this sweep's 2 images, its tables and nothing else of
    the earlier sweep; ``--fresh`` removes ``earlier/`` with the rest."""
    import rcq.scenes
    from rcq.analysis.sweep import run_sweep

    scene, out, lines = rcq.scenes.path("iso.xml"), tmp_path / "out", []
    kw = {"defines": {"res": "16"}, "spp": 1, "progress": lines.append}
    run_sweep(scene, [("samples_per_voxel", ["1", "2"]), ("order", ["pre", "post"])], str(out), **kw)
    assert len(_exrs(out)) == 4
    res = run_sweep(scene, [("order", ["pre", "post"]), ("samples_per_voxel", ["1", "2"])], str(out), **kw)
    assert [r["kept"] for r in res.records] == [True] * 4
    assert _exrs(out) == sorted(f"order-{o}_samples_per_voxel-{f}.exr" for o in ("pre", "post") for f in "12")
    lines.clear()
    res = run_sweep(scene, [("samples_per_voxel", ["1", "4"]), ("order", ["post"])], str(out), **kw)
    assert [r["kept"] for r in res.records] == [True, False]
    assert _exrs(out) == ["samples_per_voxel-1_order-post.exr", "samples_per_voxel-4_order-post.exr"]
    assert sorted(p.name for p in out.glob("diff_*")) == ["diff_samples_per_voxel-4_order-post.png"]
    assert len(_exrs(out / "earlier")) == 3 and any("moved to" in line and "earlier" in line for line in lines)
    kept = {p.name for p in out.iterdir()}
    assert {n for n in kept if n.endswith(".json")} == {"sweep.json", "results.json",
                                                       "samples_per_voxel-1_order-post.json",
                                                       "samples_per_voxel-4_order-post.json"}
    run_sweep(scene, [("samples_per_voxel", ["1"])], str(out), fresh=True, **kw)
    assert not (out / "earlier").exists() and _exrs(out) == ["samples_per_voxel-1.exr"]


def _anatomical():
    import importlib.util
    import os

    return os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                        "anatomical.nii")


def _count_alive_frames(monkeypatch):
    """``rcq.scan.render._turn`` wrapped: before each frame's render, how many earlier frames are alive."""
    import weakref

    import rcq.scan.render as rs

    alive, counts = set(), []
    real_turn = rs._turn

    def turn(*a, **k):
        counts.append(len(alive))
        frame, took = real_turn(*a, **k)
        alive.add(id(frame))
        weakref.finalize(frame, alive.discard, id(frame))
        return frame, took

    monkeypatch.setattr(rs, "_turn", turn)
    return counts


def test_a_gif_turntable_writes_its_frames_as_they_come(tmp_path, monkeypatch):
    """``rcq render anatomical.nii -o turn.gif --orbit 12 --res 16``: a GIF's frames were all kept until the
    end and then stacked into one more copy (an MP4's went to ffmpeg as they came). Measured with
    tracemalloc, 128^2 frames: 48 frames peaked at 5.3 MB, 192 at 19.4 MB (growing with the frames); now
    2.0 and 2.3 MB. The decoded frames are the same (48 compared), 40 ms each, looping for ever (loop 0).
    Here: at most one frame alive when the next is rendered (before: all the earlier ones, 11)."""
    import imageio.v3 as iio
    import numpy as np
    from PIL import Image

    from rcq import cli

    counts = _count_alive_frames(monkeypatch)
    out = tmp_path / "turn.gif"
    assert cli.main(["render", _anatomical(), "--orbit", "12", "--res", "16", "-q", "-o", str(out)]) == 0
    assert len(counts) == 12 and max(counts) <= 1, counts
    movie = iio.imread(str(out))
    assert movie.shape[:3] == (12, 16, 16) and np.abs(movie[0].astype(int) - movie[3]).mean() > 1
    with Image.open(out) as im:
        assert (im.n_frames, im.info.get("duration"), im.info.get("loop")) == (12, 40, 0)


def test_an_orbits_frames_that_come_before_their_turn_wait_on_disk_not_in_memory(tmp_path, monkeypatch):
    """``rcq render anatomical.nii -o turn.mp4 --orbit 8 --workers 2`` where the first frame comes back last
    (its worker compiled the kernel, or was slow): the frames that came before it were held in memory until
    it came, every one of them in the worst case (here 7 of 8 alive when frame 0 is rendered). Each frame is
    stored in ``.turn.mp4.frames/`` as it comes anyway: now one that comes early waits there and is read
    back in its turn: at most one frame alive. (The cluster is this process with the frames in reverse
    order; the movie is the same as a serial orbit's.)"""
    import contextlib

    import imageio.v3 as iio
    import numpy as np

    from rcq.analysis import distribute
    from rcq.scan import prepare, render_orbit

    class Reversed:
        def run(self, fn, specs, starting=None):
            specs = list(specs)
            for i in reversed(range(len(specs))):
                yield i, fn(specs[i])

    monkeypatch.setattr(distribute, "executor", lambda *a, **k: contextlib.nullcontext(Reversed()))
    counts = _count_alive_frames(monkeypatch)
    prep = prepare(_anatomical(), res=16)
    res = render_orbit(prep, str(tmp_path / "spread.mp4"), 8, workers=2, keep_frames=False)
    assert res["kept"] == 0 and len(counts) == 8 and max(counts) <= 1, counts
    monkeypatch.undo()
    render_orbit(prep, str(tmp_path / "serial.mp4"), 8, keep_frames=False)
    spread = iio.imread(str(tmp_path / "spread.mp4"), plugin="FFMPEG")
    serial = iio.imread(str(tmp_path / "serial.mp4"), plugin="FFMPEG")
    assert spread.shape[0] == 8 and np.array_equal(spread, serial)


def test_a_full_disk_says_what_is_stored_and_that_the_rerun_resumes(tmp_path, monkeypatch, capsys):
    """``rcq sweep iso --param samples_per_voxel=1,2,4,8,16,32 -D res=64 -o full/sweep`` on a disk that fills
    up (a 300 KB tmpfs, measured): before, ``rcq: error: Failed to write pixel data to image file
    ".../.rcq-ieuqrn2r.exr". No space left on device.`` (OpenEXR's words, naming rcq's temporary file, and
    nothing of what was kept), and ``[Errno 28] No space left on device`` from a turntable's frames. Now
    ``rcq: error: sweep: no space left on the device of 'full/sweep': 4 of 6 renders stored (nothing half
    written); free some space and run the same command again to resume``, and the same for ``--orbit``'s
    frames (5 of 40 there) and the study's sections; the rerun keeps them. Here the writes fail as they did."""
    import errno
    import os

    import rcq.scan.render as rs
    import rcq.scenes
    from rcq import cli
    from rcq.io import images

    real_exr, calls = images.write_exr, []

    def exr_fills_the_disk(path, img, *a, **k):
        calls.append(path)
        if len(calls) == 3:
            raise RuntimeError(f'Failed to write pixel data to image file "{os.path.dirname(path)}/.rcq-ieuq.exr". '
                               "No space left on device.")
        return real_exr(path, img, *a, **k)

    monkeypatch.setattr(images, "write_exr", exr_fills_the_disk)
    out = tmp_path / "sweep"
    args = ["sweep", rcq.scenes.path("iso.xml"), "--param", "samples_per_voxel=1,2,4", "-D", "res=16", "--spp", "1",
            "-q", "-o", str(out)]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcq: error: sweep: no space left on the device of") and "2 of 3 renders stored" in err, err
    assert "run the same command again" in err and not [n for n in os.listdir(out) if n.startswith(".rcq-")]
    monkeypatch.setattr(images, "write_exr", real_exr)
    assert cli.main(args[:-2] + ["-o", str(out)]) == 0

    real_put, puts = rs.FrameStore.put, []

    def put_fills_the_disk(self, k, frame, took):
        puts.append(k)
        if len(puts) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_put(self, k, frame, took)

    monkeypatch.setattr(rs.FrameStore, "put", put_fills_the_disk)
    turn = ["render", _anatomical(), "--orbit", "4", "--res", "16", "-q", "-o", str(tmp_path / "turn.gif")]
    assert cli.main(turn) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcq: error: --orbit: no space left") and "2 of 4 frames stored" in err, err
    monkeypatch.setattr(rs.FrameStore, "put", real_put)
    assert cli.main(turn[:-1] + [str(tmp_path / "turn.gif")]) == 0
    assert "2 frames kept from an earlier run" in capsys.readouterr().out


def test_progress_lines_reach_a_log_file_as_they_are_said_while_a_bar_is_drawn(tmp_path, monkeypatch):
    """``rcq sweep iso --param f=1,2,4,8 -o out > sweep.log`` from a terminal (stderr a terminal: the bar is
    drawn there, and the lines go through tqdm's write to the log), then ``tail -f sweep.log`` in another:
    tqdm's write does not flush and a file's stdout is block-buffered, so the log stayed empty until 8 KB of
    lines or the end of the sweep (measured: 0 bytes after the first line was said; now the line)."""
    import sys

    from rcq.analysis import progress

    log = tmp_path / "sweep.log"
    with open(log, "w", encoding="utf-8") as fh:  # buffered, as Python opens a redirected stdout
        monkeypatch.setattr(sys, "stdout", fh)
        monkeypatch.setattr(progress, "_enabled", True)
        progress.say("[1/4] f-1: 0.021 s (first 0.126 s); 1 s elapsed, about 3 s left")
        assert log.read_text() == "[1/4] f-1: 0.021 s (first 0.126 s); 1 s elapsed, about 3 s left\n"


def test_sigterm_stops_a_sweep_as_ctrl_c_does(tmp_path, capsys, monkeypatch):
    """``rcq sweep iso --param samples_per_voxel=... -o out`` in a batch job whose time limit is reached (Slurm
    sends SIGTERM, as ``kill`` does): before, the process died at once (exit -15), without a word of what was
    stored, and a render being written left its temporary ``.rcq-*.exr`` in the folder. Now it stops as Ctrl-C does:
    ``rcq: terminated: N of 12 renders stored in out ...: run the same command again to resume``, exit 143
    (128 + 15), no temporary file left; the rerun keeps what was stored. (Session 37: the rerun in this process,
    ``cli.main``, as test_hostile.py's resumes are, not in a second one: what it keeps is the property, not its
    process; 3.9 s cold with both.)"""
    import os
    import signal
    import subprocess
    import sys

    import rcq.scenes

    values = ",".join(f"{0.5 + i / 8:g}" for i in range(12))
    cmd = [sys.executable, "-m", "rcq", "sweep", rcq.scenes.path("iso.xml"), "--param",
           f"samples_per_voxel={values}", "-D", "res=16", "--spp", "1", "-o", str(tmp_path / "out")]
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = p.stdout.readline()
    while first and not first.startswith("["):  # a slow machine's "checking the 12 combinations ..." line first
        first = p.stdout.readline()
    assert first.startswith("[1/12]"), (first, p.stderr.read() if p.poll() is not None else "")
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, (p.returncode, err)
    assert err.startswith("rcq: terminated: ") and "of 12 renders stored" in err and "resume" in err, err
    left = os.listdir(tmp_path / "out")
    assert not [n for n in left if n.startswith(".rcq-")], left
    stored = sum(n.endswith(".json") and n.startswith("samples_per_voxel-") for n in left)
    from rcq import cli
    from rcq.analysis import sweep

    monkeypatch.setattr(sweep, "WARM_MAX", 1)  # (the rerun's renders timed by one warm render each: what it keeps)
    capsys.readouterr()
    assert cli.main(cmd[3:]) == 0
    assert capsys.readouterr().out.count("done before, kept") == stored >= 1


def test_a_resumed_sweeps_time_left_is_at_the_pace_of_its_renders_not_of_its_kept_images(tmp_path, monkeypatch):
    """``rcq sweep iso --param samples_per_voxel=1,2 -o out``, then the same with ``=1,2,4,8``: the first two
    are kept (instantly), the last two rendered. Before, the time left was the elapsed time over every line
    so far, kept ones included: after [3/4] (one render, two kept) it counted 3 done, 1 to go (a resumed
    sweep of 100 kept said "about 10 s left" after its first render of 10 s, with 100 to go: 1000 s), and a
    kept line before any render said "about 0 s left". Now the pace is this run's renders: after [3/4]
    1 rendered, 1 to go; kept lines before any render give no estimate."""
    import rcq.scenes
    from rcq.analysis import sweep

    scene, out, lines = rcq.scenes.path("iso.xml"), str(tmp_path / "out"), []
    kw = {"defines": {"res": "16"}, "spp": 1, "progress": lines.append}
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"])], out, **kw)
    calls, real = [], sweep.cost_time_left  # (review174: the time left by each job's cost)

    def recording(times, costs, left_costs):
        calls.append((len(times), len(times) + len(left_costs)))  # (renders done, of those and the rest)
        return real(times, costs, left_costs)

    monkeypatch.setattr(sweep, "cost_time_left", recording)
    lines.clear()
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2", "4", "8"])], out, **kw)
    assert calls == [(0, 3), (0, 2), (1, 2), (2, 2)], calls
    said = [line for line in lines if line.startswith("[")]
    assert "left" not in said[0] and "left" not in said[1], said


def test_a_sweep_into_a_study_folder_is_refused_as_a_study_and_fresh_does_not_remove_its_results(tmp_path):
    """``rcq study -o out`` and then ``rcq sweep iso --param samples_per_voxel=1,2 -o out`` (one folder for a
    project's runs): before, the sweep said ``'out' holds a sweep of (an unrecorded scene) ...; choose another
    folder or pass --fresh to replace it``, and with ``--fresh`` it removed the study's results.json and
    wrote its images among the study's figures. Now: ``sweep: 'out' holds an rcq study (its .sections/ and
    results.json), not a sweep ...; choose another folder``, with or without ``--fresh``, nothing touched (as
    the study refuses a sweep's folder)."""
    import json

    import pytest

    import rcq.scenes
    from rcq.analysis.sweep import run_sweep
    from rcq.errors import OptionError

    out = tmp_path / "out"
    (out / ".sections").mkdir(parents=True)
    (out / "results.json").write_text(json.dumps({"quick": True, "sections": {}, "claims": []}))
    for fresh in (False, True):
        with pytest.raises(OptionError, match="holds an rcq study") as err:
            run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1", "2"])], str(out),
                      defines={"res": "16"}, spp=1, fresh=fresh, progress=lambda line: None)
        assert "choose another folder" in str(err.value)
        assert sorted(p.name for p in out.iterdir()) == [".sections", "results.json"]


def test_a_full_disk_as_the_turntable_is_finished_says_its_frames_are_kept(tmp_path, monkeypatch, capsys):
    """``rcq render anatomical.nii --orbit 4 -o turn.gif`` whose disk fills as the movie is finished (its last
    bytes written, the file closed): before, ``rcq: error: [Errno 28] No space left on device``, nothing of
    the 4 frames stored in ``.turn.gif.frames/``. Now: ``--orbit: no space left on the device of '...' writing
    turn.gif: 4 of 4 frames are stored in ...; free some space and run the same command again to write it``;
    the rerun renders none."""
    import errno

    import rcq.scan.render as rs
    from rcq import cli

    real_close = rs.GifStream.close

    def close_fills_the_disk(self):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(rs.GifStream, "close", close_fills_the_disk)
    turn = ["render", _anatomical(), "--orbit", "4", "--res", "16", "-q", "-o", str(tmp_path / "turn.gif")]
    assert cli.main(turn) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcq: error: --orbit: no space left") and "4 of 4 frames are stored" in err, err
    assert not (tmp_path / "turn.gif").exists()
    monkeypatch.setattr(rs.GifStream, "close", real_close)
    assert cli.main(turn) == 0 and "4 frames kept from an earlier run" in capsys.readouterr().out


def test_a_scene_edited_during_its_sweep_stops_the_sweep_instead_of_mixing_two_scenes(tmp_path):
    """A user's long ``rcq sweep mine.xml --param samples_per_voxel=1,2,4 -o out`` while they edit
    ``mine.xml`` for the next experiment (here: the TF window moved after the first render). Before, the
    renders after the edit were of the edited scene (the loaded scene is kept by the file's size and time,
    so it was loaded again), beside those of the earlier one in one table and contact sheet, without a
    word. Now the sweep stops: ``'mine.xml' changed while the command ran ...: run the command again to
    resume``; the rerun keeps nothing of the earlier content (its keys differ) and renders all 3 again."""
    import os

    import pytest

    import rcq.scenes
    from rcq.analysis.sweep import run_sweep
    from rcq.errors import SceneError

    bundled = rcq.scenes.path("iso.xml")
    data = os.path.join(os.path.dirname(bundled), "data", "iso.vol")
    text = open(bundled, encoding="utf-8").read().replace('value="data/iso.vol"', f'value="{data}"')
    mine = tmp_path / "mine.xml"
    mine.write_text(text)
    out, edited = tmp_path / "out", []

    def edit_after_the_first(line):
        if line.startswith("[1/3]") and not edited:
            mine.write_text(text.replace('name="lo" value="49.5"', 'name="lo" value="40.5"'))
            edited.append(line)

    params = [("samples_per_voxel", ["1", "2", "4"])]
    with pytest.raises(SceneError, match="changed while the command ran"):
        run_sweep(str(mine), params, str(out), defines={"res": "16"}, spp=1, progress=edit_after_the_first)
    lines = []
    res = run_sweep(str(mine), params, str(out), defines={"res": "16"}, spp=1, progress=lines.append)
    assert [r["kept"] for r in res.records] == [False] * 3, lines


def test_setting_an_earlier_sweep_aside_cut_short_leaves_nothing_behind_on_the_next_run(tmp_path, monkeypatch):
    """A narrower sweep into a folder of a wider one, interrupted (Ctrl-C) while the earlier images are moved
    into ``earlier/``: had a record gone first, its image would stay in ``out`` with no record, which no run
    attributes to a sweep (an EXR among this sweep's, for ever). The images go first, the record last: the
    next run finds the record and moves the rest; ``out`` holds this sweep's image alone."""
    import os

    import pytest

    import rcq.scenes
    from rcq.analysis import sweep

    scene, out = rcq.scenes.path("iso.xml"), tmp_path / "out"
    kw = {"defines": {"res": "16"}, "spp": 1, "progress": lambda line: None}
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"])], str(out), **kw)
    real, moves = os.replace, []

    def cut(a, b):
        if ".rcq-" not in os.path.basename(a):  # a move, not an atomic write's rename
            moves.append(a)
            if len(moves) == 2:
                raise KeyboardInterrupt
        return real(a, b)

    monkeypatch.setattr(sweep.os, "replace", cut)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(scene, [("samples_per_voxel", ["1"])], str(out), **kw)
    monkeypatch.setattr(sweep.os, "replace", real)
    sweep.run_sweep(scene, [("samples_per_voxel", ["1"])], str(out), **kw)
    assert sorted(p.name for p in out.iterdir() if p.suffix in (".exr", ".png") and p.name != "contact_sheet.png") \
        == ["samples_per_voxel-1.exr", "samples_per_voxel-1.png"]
    assert sorted(p.name for p in (out / "earlier").iterdir() if "samples_per_voxel-2" in p.name) == [
        "diff_samples_per_voxel-2.png", "samples_per_voxel-2.exr", "samples_per_voxel-2.json",
        "samples_per_voxel-2.png"]


def test_a_compare_that_stops_leaves_no_bar_open_to_silence_the_next(tmp_path, monkeypatch):
    """In a notebook: ``run_compare(absorb, ...)`` interrupted (Ctrl-C) after its bar opened, then a sweep.
    Before, the compare's bar stayed counted as open (it was closed only at the compare's end), and a bar
    opened while another is open stays silent: every later bar of the session drew nothing (a likely cause
    of tests/test_progress.py failing after other tests in one process, seen once, not traced). Now the bar
    is closed on the way out: none open, the next bar draws."""
    import pytest

    import rcq.scenes
    from rcq.analysis import compare, progress

    def stopped(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(compare, "render_batches", stopped)
    monkeypatch.setattr(progress, "_enabled", True)
    with pytest.raises(KeyboardInterrupt):
        compare.run_compare(rcq.scenes.path("absorb.xml"), str(tmp_path / "c"), res=8, quick=True,
                            progress=lambda line: None)
    assert progress._open == 0
    with progress.bar(2, "next") as b:
        assert not b._tqdm.disable
