"""review20: long work (sweeps, studies, orbits) run for minutes to hours on a user's own scenes and folders."""

from __future__ import annotations

import json
import weakref

import numpy as np
import pytest

from rcq import cli


def _full_size_images_held(monkeypatch, shape_of):
    """Count the full-size images (arrays of ``shape_of``'s (H, W)) alive whenever a sweep renders, reads an
    image back or draws its contact sheet; returns the list of counts (one per such moment)."""
    import rcq.analysis.plots as plots
    import rcq.analysis.sweep as sweep
    import rcq.io.images as images

    alive, counts = set(), []

    def track(arr):
        if isinstance(arr, np.ndarray) and arr.shape[:2] == shape_of:
            alive.add(id(arr))
            weakref.finalize(arr, alive.discard, id(arr))
        return arr

    def counted(fn):
        def wrapper(*a, **k):
            counts.append(len(alive))
            return track(fn(*a, **k))
        return wrapper

    monkeypatch.setattr(sweep, "render", counted(sweep.render))
    monkeypatch.setattr(images, "read_exr", counted(images.read_exr))
    monkeypatch.setattr(plots, "contact_sheet", counted(plots.contact_sheet))
    return counts


def test_a_sweep_of_many_values_holds_a_bounded_number_of_full_size_images(tmp_path, monkeypatch):
    """`rcq sweep iso --param f=0.5,0.75,... -D res=1024 -o DIR`: every image was kept in memory until the
    contact sheet at the end, so peak memory grew with the number of values. Measured peak RSS
    (/usr/bin/time -v, 1024^2 film): before 412 MB (4 values), 756 MB (16), 1182 MB (32); after
    352-387 MB, 357-363 MB, 369-412 MB (two runs each; the sheet's canvas grows with the columns).
    Each image is now written when made and read back one row of the sheet at a time (its previous
    column kept for the difference), the sheet drawn from thumbnails: the number of full-size images
    alive at any moment does not grow with the values (here 10 values, at most 3 alive; before: 11 at
    the contact sheet, the 10 and the reference). The records are those of before (all but the times)."""
    counts = _full_size_images_held(monkeypatch, (20, 20))
    values = ",".join(str(0.5 + 0.5 * i) for i in range(10))
    out = tmp_path / "sw"
    assert cli.main(["sweep", "iso", "--param", f"f={values}", "--reference", "f=8", "-D", "res=20", "-q",
                     "-o", str(out)]) == 0
    assert len(counts) >= 20 and max(counts) <= 3, counts
    records = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    assert len(records) == 10 and all("rmse_vs_reference" in r for r in records)
    assert all(r["max_abs_diff"] >= 0 for r in records[1:]) and records[0]["diff_to"] is None
    # A resumed run (every image kept, read back from the folder) holds no more.
    counts.clear()
    assert cli.main(["sweep", "iso", "--param", f"f={values}", "--reference", "f=8", "-D", "res=20", "-q",
                     "-o", str(out)]) == 0
    assert max(counts) <= 3, counts
    again = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    keep = ("rmse_vs_reference", "max_abs_diff", "mean_abs_diff", "pixels_over_1_255", "diff_to")
    assert [{k: r.get(k) for k in keep} for r in again] == [{k: r.get(k) for k in keep} for r in records]


def test_the_contact_sheet_of_a_large_image_is_drawn_from_thumbnails():
    """The sheet's pictures of a 1000 x 600 image: at most 256 px on a side (a cell is 234 px at 90 dpi), the
    average of the full image's sRGB (a flat image stays that colour); a difference map's thumbnail keeps
    the colours matplotlib drew from the full map."""
    from rcq.analysis import plots
    from rcq.io import images as io

    img = np.full((600, 1000, 3), 0.25, np.float32)
    t = plots.thumbnail(img)
    assert t.dtype == np.uint8 and max(t.shape[:2]) <= 256 and t.shape[2] == 3
    assert np.all(t == io.srgb8(img[:1, :1])[0, 0])
    small = np.random.default_rng(0).uniform(0, 1, (24, 30, 3)).astype(np.float32)
    assert np.array_equal(plots.thumbnail(small), io.srgb8(small))  # small images: unchanged
    d = plots.diff_thumbnail(np.full((600, 1000, 3), 8 / 255))
    assert d.shape[2] == 3 and max(d.shape[:2]) <= 256
    top = np.array(plots._plt().get_cmap("magma")(1.0, bytes=True)[:3])
    assert np.all(np.abs(d.astype(int) - top) <= 1)


def test_the_contact_sheet_of_very_many_values_shows_an_evenly_spaced_choice(tmp_path, monkeypatch):
    """`rcq sweep iso --param f=0.5,0.6,...(290 values) -D res=4`: the contact sheet had one column per value,
    67860 x 468 px, drawn in 25 s with 560 MB more memory (peak RSS 758 MB, for 4 x 4 px images); a grid of
    many values by many grew the same way in both directions. Now at most 16 columns and 8 rows of images,
    evenly spaced, the first and last among them, the sheet saying which are shown: 3744 x 468 px, 1.5 s,
    24 MB more (peak RSS 221 MB). Each difference panel is against the previous value swept (the record's),
    not the previous column shown. (Session 35: the sheet drawn with at most 4 columns and 2 rows, the caps
    patched, 8 cells of the 40 x 10 instead of 128: drawing them was this test's time; the caps themselves, 16
    and 8, checked through plots.sheet_cells, which draws nothing.)"""
    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult

    drawn = {}

    def keep(fig, path, dpi=100):  # (review318: the sheet drawn, not written: its 3744 px wide PNG was most of
        # this test's time; every sweep test of the suite writes its sheet through plots._save)
        drawn["axes"] = len([a for a in fig.axes if a.get_label() != "<colorbar>"])
        drawn["texts"] = [t.get_text() for t in fig.findobj(plots._plt().Text)]
        drawn["overflow"] = plots.overflowing_text(fig)
        plots._plt().close(fig)

    monkeypatch.setattr(plots, "_save", keep)
    fs = [str(0.5 + 0.5 * i) for i in range(40)]
    orders = [f"o{i}" for i in range(10)]
    result = SweepResult([("f", fs), ("order", orders)])
    rng = np.random.default_rng(1)
    images = {}
    for f in fs:
        for o in orders:
            result.records.append({"config": {"f": f, "order": o}, "seconds": 0.01})
            images[(f, o)] = rng.uniform(0, 1, (6, 6, 3)).astype(np.float32)
    shown, rows = plots.sheet_cells(result.params)
    assert len(shown) == 16 and len(rows) == 8 and shown[0] == "0.5" and shown[-1] == "20.0"
    monkeypatch.setattr(plots, "SHEET_COLUMNS", 4)
    monkeypatch.setattr(plots, "SHEET_ROWS", 2)
    plots.contact_sheet(result, images, str(tmp_path / "sheet.png"))
    # the cells drawn, by their titles (one picture of the sheet since session 13, not an axes per cell):
    # 4 x 2 images and their differences to the value before, none for the first value (before: 40 x 10)
    assert sum(t.startswith("f=") for t in drawn["texts"]) == 4 * 2
    assert sum(t.startswith("vs ") for t in drawn["texts"]) == 3 * 2
    assert drawn["overflow"] == []
    text = " ".join(drawn["texts"]).replace("\n", " ")
    assert "4 of the 40 values of f" in text and "2 of the 10 combinations of order" in text
    assert "f=0.5" in text and "f=20.0" in text  # the first and last values are among those shown
    assert "vs 19.5:" in text  # the last value's difference: to the value swept before it


def test_an_orbit_encodes_each_frame_as_it_comes(tmp_path, monkeypatch):
    """`rcq render SCAN --orbit 96 --res 768 -o turn.mp4`: every frame was kept, then stacked into one array
    for the encoder, so memory grew with the frames: peak RSS (/usr/bin/time -v, nibabel's anatomical.nii)
    before 351 MB (8 frames), 429 MB (32), 650 MB (96); after 322 MB for each. The movie's bytes are those
    of before (32 frames compared). Here: at most one frame alive when the next is rendered (before: all)."""
    import importlib.util
    import os

    import imageio.v3 as iio


    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    from tests.test_review26 import _count_alive_frames

    counts = _count_alive_frames(monkeypatch)  # before each frame's render, how many earlier frames are alive
    out = tmp_path / "turn.mp4"
    assert cli.main(["render", anatomical, "--orbit", "12", "--res", "16", "-q", "-o", str(out)]) == 0
    assert len(counts) == 12 and max(counts) <= 1, counts
    movie = iio.imread(str(out))
    assert movie.shape[:3] == (12, 16, 16)
    assert np.abs(movie[0].astype(int) - movie[3]).mean() > 1  # the view turns


def test_a_sweeps_last_phase_says_what_it_does_and_ctrl_c_there_says_what_is_kept(tmp_path, monkeypatch, capsys):
    """After `[32/32]` of `rcq sweep iso --param f=<32 values> -D res=1024`, the differences, tables and
    contact sheet took 12 s without a word (measured on a resumed run; a few hundred values: minutes), and
    Ctrl-C there said only `rcq: interrupted`. Now a line says the images are being read back (and a bar
    counts them on a terminal), and Ctrl-C there says every render is stored and a rerun writes the rest;
    the rerun keeps every render and writes the tables."""
    import rcq.analysis.plots as plots

    out = tmp_path / "sw"
    argv = ["sweep", "iso", "--param", "f=1,2,3", "-D", "res=8", "-o", str(out)]

    def ctrl_c(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "contact_sheet", ctrl_c)
    assert cli.main(argv) == 130
    said = capsys.readouterr()
    lines = said.out.splitlines()
    assert lines[-1].startswith("differences, tables and contact sheet: reading the 3 images back"), lines
    assert "rcq: interrupted: all 3 renders are stored in" in said.err and "run the same command again" in said.err
    assert "Traceback" not in said.err and not (out / "contact_sheet.png").exists()
    monkeypatch.undo()
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.count("done before, kept") == 3
    assert (out / "contact_sheet.png").is_file() and (out / "results.csv").is_file()


def test_a_sweep_refuses_the_same_number_twice_and_a_range_before_rendering(tmp_path, capsys):
    """`rcq sweep iso --param f=1,1.0 -o DIR` (or res=8,08, samples_per_voxel=1,1.0) rendered the same image
    twice under two names (its difference: 0); `--param f=1:4` or `f=0.5..2` failed with Mitsuba's `could
    not parse floating point value "1:4"` at line 13 of the scene. Both are now refused by name before any
    file is written (exit 2; before: exit 0 with 11 files, and exit 2)."""
    cases = {"f=1,1.0": "gives 1 and 1.0, the same number", "res=8,08": "gives 8 and 08, the same number",
             "samples_per_voxel=2,2.0": "gives 2 and 2.0, the same number",
             "f=1:4": "value '1:4' looks like a range", "f=0.5..2": "value '0.5..2' looks like a range"}
    for k, (param, said) in enumerate(cases.items()):
        out = tmp_path / f"sw{k}"
        assert cli.main(["sweep", "iso", "--param", param, "-D", "res=8", "-q", "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"sweep: --param '{param.split('=')[0]}' {said}" in err, err
        assert not out.exists()
    # Different numbers, negative ones and strings with dashes stay allowed where the parameter takes them.
    # (session 36: lo=-1,49.5 alone, not times f=0.5,1,2: different numbers and a negative one, a third of the renders)
    assert cli.main(["sweep", "iso", "--param", "lo=-1,49.5", "-D", "res=8", "-q", "-o", str(tmp_path / "ok")]) == 0


def test_a_sweeps_file_names_are_short_enough_and_never_shared(tmp_path, capsys):
    """`rcq sweep iso --param f=0.5000...(260 zeros)1,2`: the first render done, the sweep failed with
    `File name too long: '.../.rcq-iw5lk7eo.exr'` (rcq's temporary file named, exit 2). Now a file name
    stem longer than 200 bytes is cut and ends in 12 hex digits of the whole: the sweep runs and resumes.
    `--param label=a/b,a-b` on a scene whose default `label` takes both (an emitter's id) stored both as
    `label-a-b.exr` and `.json`, the second over the first (results.json: two records of one name; a rerun
    renders one again each time). Now refused before any render, naming both values."""
    from rcq.analysis.sweep import config_name
    from tests.conftest import homogeneous_cube_xml

    long = "0.5" + "0" * 260 + "1"
    out = tmp_path / "long"
    argv = ["sweep", "iso", "--param", f"f={long},2", "-D", "res=8", "-o", str(out)]
    assert cli.main(argv) == 0
    stem = config_name({"f": long})
    assert len(("diff_" + stem + ".png").encode()) <= 255 and (out / f"{stem}.exr").is_file()
    assert stem.startswith("f-0.5000") and stem != config_name({"f": long + "1"})
    capsys.readouterr()
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.count("done before, kept") == 2
    xml = tmp_path / "labelled.xml"
    homogeneous_cube_xml(xml)
    text = xml.read_text(encoding="utf-8").replace('<emitter type="constant"/>',
                                                   '<emitter type="constant" id="$label"/>')
    xml.write_text(text.replace('<scene version="3.0.0">', '<scene version="3.0.0"><default name="label" value="x"/>'),
                   encoding="utf-8")
    shared = tmp_path / "shared"
    assert cli.main(["sweep", str(xml), "--param", "label=a/b,a-b", "-q", "-o", str(shared)]) == 2
    err = capsys.readouterr().err
    assert "{'label': 'a/b'} and {'label': 'a-b'} would both be stored as 'label-a-b'.exr" in err, err
    assert not shared.exists()


# slow tier (session 35): the real fit's log (4.1 s cold: two fits, their plots); the default run keeps a line each
# tenth in test_review174::test_a_fits_lines_say_the_time_left_at_the_pace_after_its_first_iteration
# (the fit a fake's, on a fake clock) and none under -q in ::test_a_quiet_fit_says_no_line (the same fake)
@pytest.mark.slow
def test_a_fit_says_how_far_it_is_in_a_log(tmp_path, capsys):
    """`rcq fit demo target.exr --iterations 500 -o DIR > fit.log`: the only progress was a tqdm bar, drawn on
    a terminal alone, so a log (nohup, a pipe, a batch job) had nothing until the summary at the end (before:
    0 lines for 20 iterations). Now a line each tenth of the iterations (and at least every 30 s): 10 lines
    `[k/20] loss L; S s elapsed`, none with -q (review318: the -q run 2 iterations into its own folder, not
    20: without -q 2 iterations print [1/2] and [2/2]; session 35: 8 x 8 pixels, not 12 x 12, the same lines).
    """
    tgt = tmp_path / "target.exr"
    assert cli.main(["render", "demo", "-D", "res=8", "--spp", "2", "-q", "-o", str(tgt)]) == 0
    capsys.readouterr()
    argv = ["fit", "demo", str(tgt), "-D", "res=8", "--iterations", "20", "-o", str(tmp_path / "fit")]
    assert cli.main(argv) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert [ln.split("]")[0] + "]" for ln in lines] == [f"[{k}/20]" for k in range(2, 21, 2)], lines
    assert all(" loss " in ln and ln.endswith("s left") for ln in lines[:-1]) and lines[-1].endswith("s elapsed")
    quiet = ["fit", "demo", str(tgt), "-D", "res=8", "--iterations", "2", "-o", str(tmp_path / "quiet")]
    assert cli.main(quiet + ["-q"]) == 0
    assert not [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]


def test_a_quiet_fit_says_no_line(tmp_path, capsys, monkeypatch):
    """The -q half of the test above without a real fit (session 35): ``rcq fit demo target.exr --iterations 20
    -q`` prints none of the ``[k/20]`` lines, where the same command without -q prints the ten (the fit a fake's
    that calls progress each iteration, as tests/test_review174.py's; its result what the summary reads)."""
    import types

    from rcq.analysis import fit

    def run_fit(path, targets, output, *, iterations, progress, **kw):
        for i in range(iterations):
            progress(1.0 / (i + 1))
        res = types.SimpleNamespace(keys=["tf.values"], seconds_per_iteration=lambda: 1.0, loss=[1.0, 0.05],
                                    psnr_db=[10.0, 30.0])
        return {"result": res, "tf": str(tmp_path / "tf.json"), "loss": str(tmp_path / "loss.png")}

    monkeypatch.setattr(fit, "run_fit", run_fit)
    target = tmp_path / "target.exr"
    target.write_bytes(b"")  # not read: the fit is the fake's
    argv = ["fit", "demo", str(target), "--iterations", "20", "-o", str(tmp_path / "fit")]
    assert cli.main(argv) == 0
    assert len([ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]) == 10
    assert cli.main(argv + ["-q"]) == 0
    assert not [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]


def test_an_interrupted_orbit_keeps_its_frames_and_resumes(tmp_path, monkeypatch, capsys):
    """`rcq render SCAN --orbit 60 --res 384 -o turn.mp4`, Ctrl-C at frame 55: every frame was lost (exit 130,
    nothing on disk; the rerun renders all 60). Now each frame is stored as it is made (lossless PNG,
    18 ms at 768^2, in `.turn.mp4.frames/` beside the movie, with the key of what made it); Ctrl-C says how
    many are stored, the rerun renders only the rest (measured: 55 of 60 kept) and its movie's bytes equal
    an uninterrupted run's; the store goes once the movie is written. A rerun with other settings (here
    another --res) renders every frame again and says why. (session 36: an orbit of 4 frames, Ctrl-C at the third,
    not of 8 at the sixth: the same store, resume and key, half the frames rendered)"""
    import importlib.util
    import os

    import rcq.scan.render as rs

    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    real_turn, calls = rs._turn, []

    def turn(*a, **k):
        calls.append(1)
        if stop_at is not None and len(calls) == stop_at:
            raise KeyboardInterrupt
        return real_turn(*a, **k)

    monkeypatch.setattr(rs, "_turn", turn)
    out = tmp_path / "turn.mp4"
    argv = ["render", anatomical, "--orbit", "4", "--res", "16", "-o", str(out)]
    stop_at = 3
    assert cli.main(argv) == 130
    err = capsys.readouterr().err
    assert "rcq: interrupted: 2 of 4 frames stored in" in err and "run the same command again" in err, err
    assert not out.exists() and len(list((tmp_path / ".turn.mp4.frames").glob("frame_*.png"))) == 2
    stop_at, calls[:] = None, []
    assert cli.main(argv) == 0
    said = capsys.readouterr().out
    assert len(calls) == 2 and "2 of 4 frames done before, kept" in said and "2 frames kept" in said, said
    assert out.is_file() and not (tmp_path / ".turn.mp4.frames").exists()
    whole = tmp_path / "whole.mp4"
    assert cli.main(["render", anatomical, "--orbit", "4", "--res", "16", "-q", "-o", str(whole)]) == 0
    assert out.read_bytes() == whole.read_bytes()
    # Stored frames of other settings are not mixed in.
    stop_at, calls[:] = 2, []
    assert cli.main(argv) == 130
    capsys.readouterr()
    stop_at, calls[:] = None, []
    assert cli.main(["render", anatomical, "--orbit", "4", "--res", "18", "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert len(calls) == 4 and "are of another render" in said and "changed): rendered again" in said, said


def test_a_sweeps_and_an_orbits_lines_say_how_long_the_rest_will_take(tmp_path, capsys):
    """A sweep's `[k/N] ...; S s elapsed` and an orbit's `frame k/n: ... in T s` said how many were done,
    not how long the rest would take (a sweep of hundreds of values: hours). Now each line but the last ends
    in `about ... left` (the pace so far: 10 s for 1 of 3 -> 20 s; minutes past 2 min, hours past 2 h)."""
    import importlib.util
    import os

    from rcq.analysis.sweep import time_left

    assert time_left(10, 1, 3) == ", about 20 s left" and time_left(60, 1, 4) == ", about 3 min left"
    assert time_left(3600, 1, 4) == ", about 3.0 h left" and time_left(5, 3, 3) == ""
    assert cli.main(["sweep", "iso", "--param", "f=1,2,3", "-D", "res=8", "-o", str(tmp_path / "sw")]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert len(lines) == 3 and all(" left" in ln for ln in lines[:2]) and " left" not in lines[2], lines
    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    assert cli.main(["render", anatomical, "--orbit", "3", "--res", "16", "-o", str(tmp_path / "t.mp4")]) == 0
    frames = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("frame ")]
    assert len(frames) == 3 and all(" left" in ln for ln in frames[:2]) and " left" not in frames[2], frames


def test_a_resumed_sweep_renders_again_a_stored_image_it_cannot_read_and_restores_a_removed_png(tmp_path, capsys):
    """A sweep's folder with `f-2.exr` cut to 100 bytes (a copy broken off, a disk's fault) and `f-1.png`
    removed: the rerun kept both, then failed at the end with `Unable to open '.../f-2.exr' for read`
    (exit 2, no tables), every rerun alike, and `f-1.png` stayed missing. Now the rerun renders f-2 again
    (saying why), writes f-1.png again from its EXR, and finishes (exit 0); f-1 and f-3 are kept."""
    out = tmp_path / "sw"
    argv = ["sweep", "iso", "--param", "f=1,2,3", "-D", "res=8", "-o", str(out)]
    assert cli.main(argv + ["-q"]) == 0
    (out / "f-1.png").unlink()
    (out / "f-2.exr").write_bytes((out / "f-2.exr").read_bytes()[:100])
    capsys.readouterr()
    assert cli.main(argv) == 0
    said = capsys.readouterr().out
    assert "[2/3] f-2: stored image unreadable (" in said and "rendered again" in said, said
    assert said.count("done before, kept") == 2
    assert (out / "f-1.png").is_file() and (out / "results.csv").is_file()
    from rcq.io import images as io

    assert io.read_exr(str(out / "f-2.exr")).shape[:2] == (8, 8)


def test_a_sweep_whose_check_takes_long_says_so(tmp_path, capsys, monkeypatch):
    """`rcq sweep mni --param f=<100 values>`: every combination is loaded and checked before anything is
    written, one scene load per value of a scene default (0.25 s each for mni: 25 s for 100 values, a large
    scan minutes), and nothing was said meanwhile. Now, once the check has taken 5 s, a line:
    `checking the N combinations before writing anything: the scene loaded k of M times in S s ...`
    (here the 5 s made 0: the line comes at the first combination; a quick check says nothing). (review318: 4
    values, not 10: two sweeps and their contact sheets, 27.7 s at load ~18; session 35: 2 values, the line
    the same at the first combination.)"""
    import rcq.analysis.sweep as sweep

    vals = ",".join(str(0.5 + 0.25 * i) for i in range(2))
    argv = ["sweep", "iso", "--param", f"f={vals}", "-D", "res=4", "-o", str(tmp_path / "a")]
    monkeypatch.setattr(sweep, "CHECK_SAID_S", 0.0)
    assert cli.main(argv) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("checking the 2 combinations before writing anything: the scene loaded 0 of 2 "
                            "times in "), first
    monkeypatch.undo()
    assert cli.main(argv + ["--fresh"]) == 0
    assert capsys.readouterr().out.splitlines()[0].startswith("[1/2]")


def test_a_resumed_sweep_renders_again_a_stored_reference_it_cannot_read(tmp_path, capsys):
    """`rcq sweep iso --param f=1,2 --reference f=8 -o DIR` with `reference.exr` cut to 100 bytes: the rerun
    failed at once with OpenEXR's `Unable to open '.../reference.exr' for read` (exit 2), every rerun alike.
    Now the reference is rendered again, the line says why, and the sweep finishes with its errors. (Session 35:
    4 x 4 pixels, not 8 x 8.)"""
    out = tmp_path / "sw"
    argv = ["sweep", "iso", "--param", "f=1,2", "--reference", "f=8", "-D", "res=4", "-o", str(out)]
    assert cli.main(argv + ["-q"]) == 0
    (out / "reference.exr").write_bytes((out / "reference.exr").read_bytes()[:100])
    capsys.readouterr()
    assert cli.main(argv) == 0
    said = capsys.readouterr().out
    assert "reference f-8: " in said and "(stored reference unreadable (" in said and "rendered again)" in said
    records = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    assert all(r["rmse_vs_reference"] > 0 for r in records)


def test_a_resumed_orbit_renders_again_a_stored_frame_cut_short(tmp_path, monkeypatch, capsys):
    """An interrupted orbit's store with `frame_00002.png` cut to 60 bytes (a disk's fault, a copy broken
    off): the resume kept it and failed when encoding it, `rcq: error: image file is truncated` (exit 2),
    every rerun alike. Now a frame whose PNG does not verify is rendered again with those not stored (here
    3 of 6 stored, 1 broken: 4 rendered, exit 0)."""
    import importlib.util
    import os

    import rcq.scan.render as rs

    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    real_turn, calls, stop = rs._turn, [], [4]

    def turn(*a, **k):
        calls.append(1)
        if stop[0] and len(calls) == stop[0]:
            raise KeyboardInterrupt
        return real_turn(*a, **k)

    monkeypatch.setattr(rs, "_turn", turn)
    out = tmp_path / "turn.gif"
    argv = ["render", anatomical, "--orbit", "6", "--res", "16", "-o", str(out)]
    assert cli.main(argv) == 130
    png = tmp_path / ".turn.gif.frames" / "frame_00002.png"
    png.write_bytes(png.read_bytes()[:60])
    stop[0], calls[:] = 0, []
    capsys.readouterr()
    assert cli.main(argv) == 0
    assert len(calls) == 4 and "2 of 6 frames done before, kept" in capsys.readouterr().out
    import imageio.v3 as iio

    assert iio.imread(str(out)).shape[0] == 6


def test_an_orbits_frame_store_writes_its_key_once_not_a_table_per_frame(tmp_path, monkeypatch):
    """`rcq render SCAN --orbit 1440 --res 8 -o turn.mp4`: the frame store (cd14316) rewrote one table of
    every frame's time with the whole key (all 1440 cameras) after each frame: 55.7 s for the orbit. Now the
    key is written once (key.json) and each frame's time rides in its own PNG's text chunk: 8.4 s, the same
    movie bytes (the orbit with no store at all, 72caf5b: 22.6 s measured in a busier minute of this shared
    2-core machine; the store's own cost is one PNG per frame, 18 ms at 768^2). Here: one JSON written for 8
    frames (before: 8)."""
    import importlib.util
    import os

    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    real_dump, dumps = json.dump, []

    def dump(obj, fh, *a, **k):
        dumps.append(getattr(fh, "name", ""))
        return real_dump(obj, fh, *a, **k)

    monkeypatch.setattr(json, "dump", dump)
    assert cli.main(["render", anatomical, "--orbit", "8", "--res", "8", "-q", "-o", str(tmp_path / "t.mp4")]) == 0
    assert len(dumps) == 1, dumps
