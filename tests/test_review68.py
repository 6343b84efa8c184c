"""Review 68: ``rcq sweep``, ``rcq study``, ``rcq compare`` and their output folders, as users run them."""

import json

import numpy as np
import pytest


def test_sweep_integrator_raycast_on_a_volpath_scene(tmp_path, capsys, monkeypatch):
    """``rcq sweep scatter --param g=0.1,0.5 -D res=16 -o DIR``, then the same with ``--integrator raycast
    --reference samples_per_voxel=4`` into the same folder, then without the flag again.

    Before: ``--integrator`` was not a sweep flag (argparse: unrecognized arguments), and a raycast option on
    scatter.xml was refused ("write <integrator type="raycast"/> in the scene"): the XML had to be edited.
    Now the second sweep renders with raycast (its records' keys hold raycast's options, not volpath's), says
    so in one line, re-renders the first sweep's volpath images ("integrator options changed") rather than
    keeping them, and the third re-renders them again as volpath: images of the two never mix under one key.
    Measured at 16x16: volpath's g=0.1 image mean 0.02343, raycast's 0.02415 (not equal pixels)."""
    from rcq import cli
    from rcq.analysis import sweep
    from rcq.io import images
    from tests.conftest import no_figures

    # (session 37) each setting timed by one warm render, the figures empty files: the sweeps' times and figures
    # are not what this test reads (as tests/test_distributed.py's sweeps)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    no_figures(monkeypatch)
    out = tmp_path / "sw"
    base = ["sweep", "scatter", "--param", "g=0.1,0.5", "-D", "res=16", "-o", str(out)]
    assert cli.main(base + ["-q"]) == 0, capsys.readouterr()
    recs = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    volpath_keys = [r["key"]["integrator"] for r in recs]
    assert all(not k.startswith("{") for k in volpath_keys), volpath_keys  # Mitsuba's description of volpath
    volpath_img = images.read_exr(str(out / "g-0.1.exr"))
    capsys.readouterr()

    assert cli.main(base + ["--integrator", "raycast", "--reference", "samples_per_voxel=4"]) == 0
    said = capsys.readouterr().out
    assert "in place of the scene's integrator, volpath" in said, said
    assert said.count("stored image re-rendered (integrator options changed)") == 2, said
    table = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert table["integrator"] == "raycast"
    raycast_keys = [json.loads(r["key"]["integrator"]) for r in table["records"]]  # raycast's option key
    assert all(k["order"] == "post" and "tf_points" in k for k in raycast_keys), raycast_keys
    assert all(np.isfinite(r["rmse_vs_reference"]) for r in table["records"])
    raycast_img = images.read_exr(str(out / "g-0.1.exr"))
    assert raycast_img.shape == volpath_img.shape and not np.array_equal(raycast_img, volpath_img)
    assert abs(raycast_img.mean() - volpath_img.mean()) < 0.2 * volpath_img.mean()  # the same scene, lit alike

    assert cli.main(base) == 0
    said = capsys.readouterr().out
    assert said.count("stored image re-rendered (integrator options changed)") == 2, said
    again = json.loads((out / "results.json").read_text(encoding="utf-8"))
    # (review74: results.json names the integrator that rendered, here the scene's own, volpath, not replaced)
    assert (again["integrator"], again["integrator_overridden"]) == ("volpath", False)
    assert "scene_integrator" not in again
    assert [r["key"]["integrator"] for r in again["records"]] == volpath_keys


def test_workers_cluster_that_cannot_start_writes_nothing(tmp_path, capsys, monkeypatch):
    """``rcq sweep iso --param f=1,2 -D res=16 -o DIR --workers 1``, ``rcq study -o DIR2 --quick --fresh
    --workers 1`` (DIR2 holding a checkpoint) and ``rcq render blob.npy --orbit 4 -o DIR3/turn.gif --workers 1``
    where Dask's local cluster cannot start (measured with ``DASK_TEMPORARY_DIRECTORY=/proc/nope``; here
    LocalCluster raises what it raised then).

    Before: each failed with "rcq: error: Cluster failed to start: [Errno 2] ..." after writing: the sweep's
    DIR/sweep.json, the study's --fresh had removed every checkpoint in DIR2/.sections/, the orbit left an
    empty DIR3/.turn.gif.frames/. Now the cluster is started before anything is written: exit 2, one line
    naming --workers and that nothing was written, DIR absent, the checkpoint kept, DIR3 empty."""
    import distributed

    from rcq import cli

    sweep_dir, study_dir, orbit_dir = tmp_path / "sw", tmp_path / "st", tmp_path / "orbit"
    (study_dir / ".sections").mkdir(parents=True)
    (study_dir / ".sections" / "fmax-quick.json").write_text("{}", encoding="utf-8")
    orbit_dir.mkdir()
    z, y, x = np.mgrid[0:12, 0:12, 0:12] / 11.0 - 0.5
    np.save(tmp_path / "blob.npy", np.exp(-(x * x + y * y + z * z) / 0.05).astype(np.float32))
    runs = [["sweep", "iso", "--param", "f=1,2", "-D", "res=16", "-o", str(sweep_dir), "--workers", "1"],
            ["study", "-o", str(study_dir), "--quick", "--fresh", "--workers", "1"],
            ["render", str(tmp_path / "blob.npy"), "--orbit", "4", "--res", "12", "-o", str(orbit_dir / "turn.gif"),
             "--workers", "1"]]
    def cannot_start(*args, **kwargs):  # what LocalCluster raised with DASK_TEMPORARY_DIRECTORY=/proc/nope
        raise RuntimeError("Cluster failed to start: [Errno 2] No such file or directory: '/proc/nope'")

    monkeypatch.setattr(distributed, "LocalCluster", cannot_start)
    for argv in runs:
        assert cli.main(argv + ["-q"]) == 2, argv
        err = capsys.readouterr().err
        assert "--workers 1: the local Dask cluster did not start (Cluster failed to start" in err, err
        assert "nothing was written" in err, err
    assert not sweep_dir.exists()
    assert [p.name for p in (study_dir / ".sections").iterdir()] == ["fmax-quick.json"]
    assert list(orbit_dir.iterdir()) == []


# slow tier (session 35): the default run keeps compare.json's scene recorded by its real path (typed relative to
# the working folder) in tests/test_review24.py::test_compare_says_how_much_of_the_frame_the_medium_covers
@pytest.mark.slow
def test_compare_json_records_the_scene_by_its_real_path(tmp_path, monkeypatch, capsys):
    """In a folder holding absorb.xml (and its data/): ``rcq compare absorb.xml --quick --res 8 -o c``.

    Before: compare.json's "scene" was "absorb.xml", the path as typed, which names no file from any other
    folder, while a sweep's results.json records the real path (so did precision.json: "fog.xml"). Now both
    hold the real, absolute path (here /tmp/r68/cmp/absorb.xml and /tmp/r68/cmp/fog.xml, measured), as a
    sweep's does; nothing in rcq reads it back."""
    import os
    import shutil

    import rcq.scenes
    from rcq import cli

    src = rcq.scenes.path("absorb")
    shutil.copy(src, tmp_path / "absorb.xml")
    shutil.copytree(os.path.join(os.path.dirname(src), "data"), tmp_path / "data",
                    ignore=lambda d, names: [n for n in names if not n.startswith("absorb")])
    monkeypatch.chdir(tmp_path)
    assert cli.main(["compare", "absorb.xml", "--quick", "--res", "8", "-o", "c", "-q"]) == 0, capsys.readouterr()
    recorded = json.loads((tmp_path / "c" / "compare.json").read_text(encoding="utf-8"))["scene"]
    assert os.path.isabs(recorded) and recorded == os.path.realpath(tmp_path / "absorb.xml"), recorded
    monkeypatch.chdir(tmp_path / "c")
    assert os.path.isfile(recorded)


def test_sweep_interrupted_after_rerendering_leaves_no_stale_contact_sheet(tmp_path, monkeypatch, capsys):
    """``rcq sweep iso --param f=1,2 -D res=8 -o DIR``, then the same with ``-D res=12``, Ctrl-C while its
    contact sheet is drawn (here: the sheet raises KeyboardInterrupt), then the same command again.

    Before: the second run said "all 2 renders are stored ..., the differences, tables and contact sheet not
    all written" and left the first run's contact_sheet.png (its 8x8 images, file unchanged) beside the new
    12x12 renders (interrupted while rendering, the first run's results.json too). Now the earlier run's
    tables, sheet and differences are removed when the first image is rendered over them: no sheet is left
    to be taken for this run's; the rerun writes it, every render kept."""
    import rcq.analysis.plots as plots
    import rcq.analysis.sweep as sw
    from rcq import cli

    # (session 36: one warm render a setting: what is checked is the files, not the times)
    monkeypatch.setattr(sw, "WARM_MIN", 1)
    monkeypatch.setattr(sw, "WARM_SECONDS", 0.0)
    out = tmp_path / "sw"
    base = ["sweep", "iso", "--param", "f=1,2", "-o", str(out), "-q"]
    assert cli.main(base + ["-D", "res=8"]) == 0, capsys.readouterr()
    assert (out / "contact_sheet.png").is_file()
    drawn = plots.contact_sheet

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "contact_sheet", interrupted)
    assert cli.main(base + ["-D", "res=12"]) == 130
    assert "contact sheet not all written" in capsys.readouterr().err
    assert not (out / "contact_sheet.png").exists()  # before: the res=8 run's
    assert json.loads((out / "f-1.json").read_text(encoding="utf-8"))["key"]["film"] == [12, 12]
    monkeypatch.setattr(plots, "contact_sheet", drawn)
    assert cli.main(base[:-1] + ["-D", "res=12"]) == 0
    said = capsys.readouterr().out
    assert said.count("done before, kept") == 2, said
    assert (out / "contact_sheet.png").is_file() and (out / "diff_f-2.png").is_file()


def test_study_redone_and_interrupted_leaves_no_earlier_page(tmp_path, monkeypatch, capsys):
    """``rcq study -o DIR`` (here two small sections, "one" writing one.png, and "two"), then ``rcq study -o
    DIR --fresh`` interrupted (Ctrl-C) during "two", after "one" has written its figure again.

    Before: the earlier run's index.html and results.json stayed (the page showing "one" measured 1.0) beside
    the new one.png of the run that measured 2.0: a page whose numbers are not its figures'. Now they are
    removed before the first section is redone (the message says the page is written once all are done);
    the rerun keeps "one" and writes the page with 2.0."""
    from rcq.analysis import study as st
    from rcq.errors import Interrupted
    from rcq.io import images

    value = [1.0]

    def one(self):
        images.write_png(str(tmp_path / "study" / "one.png"), np.full((2, 2, 3), value[0] / 4, np.float32))
        self.section("one", "One", "t", [("one.png", "one")], {"x": value[0]})

    def two(self):
        if value[0] == 2.0 and not value[1:]:
            value.append("interrupted once")
            raise KeyboardInterrupt
        self.section("two", "Two", "t", [], {"y": 1.0})

    monkeypatch.setattr(st, "SECTIONS", ("one", "two"))
    monkeypatch.setattr(st, "SECTION_SCENES", {"one": (), "two": ()})
    monkeypatch.setattr(st.Study, "one", one, raising=False)
    monkeypatch.setattr(st.Study, "two", two, raising=False)
    out = tmp_path / "study"
    st.run_study(str(out), quick=True, progress=lambda line: None)
    assert json.loads((out / "results.json").read_text())["sections"]["one"]["numbers"] == {"x": 1.0}
    value[0] = 2.0
    try:
        st.run_study(str(out), quick=True, fresh=True, progress=lambda line: None)
    except Interrupted as exc:
        assert "the page is written once all are done" in str(exc)
    else:
        raise AssertionError("not interrupted")
    assert not (out / "index.html").exists() and not (out / "results.json").exists()  # before: the 1.0 page
    lines = []
    st.run_study(str(out), quick=True, progress=lines.append)
    assert sum("done before, kept" in line for line in lines) == 1, lines
    assert json.loads((out / "results.json").read_text())["sections"]["one"]["numbers"] == {"x": 2.0}
    assert (out / "index.html").is_file()


def test_sweep_of_a_bundled_scene_resumed_after_its_folder_key_changed(tmp_path, capsys, monkeypatch):
    """``rcq sweep iso --param f=1,2 -D res=8 -o DIR``; then rcq changes a bundled scene (any XML, or the
    generator: the scenes' folder ~/.cache/rcq/scenes-<key> is another, iso.xml's content too, here written
    into DIR/sweep.json as such an older run left it); then the same command again.

    Before: refused, exit 2, "'DIR' holds a sweep of .../scenes-aaaaaaaaaaaa/iso.xml, not of
    .../scenes-<key>/iso.xml; choose another folder or pass --fresh" for the scene the user named both times
    (4 such folders were in this machine's cache). Now it is taken as its sweep, said in a line, and each
    image is kept or rendered again by its key, as on any resume. A user's own iso.xml elsewhere is still
    another scene's sweep: refused."""
    # (session 36: one warm render a setting and no contact sheet drawn, as session 35's
    # test_review223.py::test_fresh_keeps_the_users_own_earlier_folder: what is checked is the files and lines)
    from rcq.analysis import plots
    from rcq.analysis import sweep as _sw

    monkeypatch.setattr(_sw, "WARM_MIN", 1)
    monkeypatch.setattr(_sw, "WARM_SECONDS", 0.0)
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    from rcq import cli

    out = tmp_path / "sw"
    argv = ["sweep", "iso", "--param", "f=1,2", "-D", "res=8", "-o", str(out)]
    assert cli.main(argv + ["-q"]) == 0, capsys.readouterr()
    manifest = json.loads((out / "sweep.json").read_text(encoding="utf-8"))
    older = manifest["scene"].replace(manifest["scene"].split("/")[-2], "scenes-aaaaaaaaaaaa")
    (out / "sweep.json").write_text(json.dumps({"scene": older, "scene_sha256": "0" * 64}), encoding="utf-8")
    capsys.readouterr()
    assert cli.main(argv) == 0
    said = capsys.readouterr().out
    assert "holds a sweep of the bundled iso.xml of another rcq" in said and said.count("done before, kept") == 2
    assert json.loads((out / "sweep.json").read_text(encoding="utf-8")) == manifest
    mine = str(tmp_path / "mine" / "iso.xml")
    (out / "sweep.json").write_text(json.dumps({"scene": mine, "scene_sha256": "0" * 64}), encoding="utf-8")
    assert cli.main(argv + ["-q"]) == 2
    assert f"holds a sweep of {mine}, not of" in capsys.readouterr().err


def test_sweep_of_a_volpath_scene_with_D_integrator_raycast_names_the_sweep_flag(tmp_path, capsys):
    """``rcq sweep scatter --param g=0.1,0.5 -D res=8 -D integrator=raycast -o DIR`` with ``rr_depth`` in the
    scene's integrator (review311: its ``max_depth`` is raycast's now, taken: the path tracer's option refused here
    is ``rr_depth``).

    Before: exit 2, "raycast: unknown option(s) 'max_depth' (...: remove it from the raycast integrator, or
    keep the scene's and render with rcq render --integrator raycast)": a render command offered to a user
    sweeping, who now has rcq sweep --integrator raycast. Now the hint names both (the render one as before, for
    test_review61); nothing written."""
    import os

    import rcq.scenes
    from rcq import cli

    xml = open(rcq.scenes.path("scatter.xml"), encoding="utf-8").read()
    xml = xml.replace('<integer name="max_depth" value="$max_depth"/>',
                      '<integer name="max_depth" value="$max_depth"/><integer name="rr_depth" value="5"/>')
    xml = xml.replace('value="data/absorb.vol"',  # (the copy's grid: the bundled one, by its full name)
                      f'value="{os.path.join(os.path.dirname(rcq.scenes.path("scatter.xml")), "data", "absorb.vol")}"')
    scene = tmp_path / "scatter_rr.xml"
    scene.write_text(xml, encoding="utf-8")
    out = tmp_path / "sw"
    argv = ["sweep", str(scene), "--param", "g=0.1,0.5", "-D", "res=8", "-D", "integrator=raycast", "-o", str(out)]
    assert cli.main(argv + ["-q"]) == 2
    err = capsys.readouterr().err
    assert "'rr_depth'" in err, err
    assert "rcq render --integrator raycast (a sweep: rcq sweep --integrator raycast)" in err, err
    assert not out.exists()


def test_sweep_workers_refused_folder_starts_no_cluster(tmp_path, capsys, monkeypatch):
    """``rcq sweep demo --param f=1,2 -D res=8 -o DIR --workers 1`` where DIR holds a sweep of iso.

    The cluster is now started before the folder is claimed (so that one that cannot start writes nothing);
    the folder's refusals are checked before it too: refused in one line, no cluster started (counted here
    by a stand-in LocalCluster: 0 starts), DIR's sweep untouched."""
    import distributed

    from rcq import cli

    out = tmp_path / "sw"
    assert cli.main(["sweep", "iso", "--param", "f=1,2", "-D", "res=8", "-o", str(out), "-q"]) == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    starts = []
    monkeypatch.setattr(distributed, "LocalCluster", lambda *a, **k: starts.append(1) or 1 / 0)
    assert cli.main(["sweep", "demo", "--param", "f=1,2", "-D", "res=8", "-o", str(out), "--workers", "1"]) == 2
    assert "holds a sweep of" in capsys.readouterr().err
    assert starts == [] and {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


def test_orbit_workers_into_a_movie_being_written_starts_no_cluster(tmp_path, capsys, monkeypatch):
    """``rcq render blob.npy --orbit 4 -o DIR/turn.gif --workers 1`` while another orbit writes that movie
    (its frames' folder DIR/.turn.gif.frames locked, here by the test).

    With the cluster started before the frames' folder is made (test above), the refusal "another rcq
    render --orbit is writing" would have come after a cluster's start and stop; it is checked before it:
    refused, no cluster started (a stand-in LocalCluster: 0 starts)."""
    import distributed

    from rcq import cli
    from rcq.io.images import FolderLock

    frames = tmp_path / ".turn.gif.frames"
    frames.mkdir()
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0 - 0.5
    np.save(tmp_path / "blob.npy", np.exp(-(x * x + y * y + z * z) / 0.05).astype(np.float32))
    starts = []
    monkeypatch.setattr(distributed, "LocalCluster", lambda *a, **k: starts.append(1) or 1 / 0)
    other = FolderLock("--orbit")
    other.take(str(frames))
    try:
        argv = ["render", str(tmp_path / "blob.npy"), "--orbit", "4", "--res", "8", "-o", str(tmp_path / "turn.gif"),
                "--workers", "1", "-q"]
        assert cli.main(argv) == 2
    finally:
        other.release()
    assert "another rcq render --orbit is writing" in capsys.readouterr().err and starts == []


def test_study_workers_into_a_folder_being_written_starts_no_cluster(tmp_path, capsys, monkeypatch):
    """``rcq study -o DIR --quick --workers 1`` while another study writes DIR (its lock held, here by the
    test): refused ("another rcq study is writing") before a cluster is started (a stand-in LocalCluster:
    0 starts), as before the cluster was started ahead of the folder (c153810 had it start first)."""
    import distributed

    from rcq import cli
    from rcq.io.images import FolderLock

    out = tmp_path / "st"
    (out / ".sections").mkdir(parents=True)
    starts = []
    monkeypatch.setattr(distributed, "LocalCluster", lambda *a, **k: starts.append(1) or 1 / 0)
    other = FolderLock("study")
    other.take(str(out))
    try:
        assert cli.main(["study", "-o", str(out), "--quick", "--workers", "1", "-q"]) == 2
    finally:
        other.release()
    assert "another rcq study is writing" in capsys.readouterr().err and starts == []


def test_sweep_difference_image_of_a_non_finite_pixel_is_full_scale(tmp_path, monkeypatch):
    """``rcq sweep mine.xml --param samples_per_voxel=1,2 -o out`` where a pixel of every image is Inf (an
    overflowing emission, as test_review31's): the difference there is NaN.

    Before: diff_samples_per_voxel-2.png drew that pixel black (0, 0, 0: NaN cast to uint8), as if the two
    images agreed there, and numpy said "RuntimeWarning: invalid value encountered in subtract" and "... in
    cast" on stderr. Now it is drawn at full scale (255, 255, 255) and no warning is raised (the NaN is
    written as null in results.json and named there, as before)."""
    import warnings

    import rcq.scenes
    from rcq.analysis import sweep

    real = sweep.render

    def with_inf(*args, **kwargs):
        img = np.array(real(*args, **kwargs))
        img[0, 0, :3] = np.inf
        return img

    monkeypatch.setattr(sweep, "render", with_inf)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        sweep.run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1", "2"])], str(out),
                        defines={"res": "16"}, spp=1, progress=lambda line: None)
    import matplotlib.image as mpimg

    diff = np.round(mpimg.imread(str(out / "diff_samples_per_voxel-2.png")) * 255)
    assert tuple(diff[0, 0, :3]) == (255, 255, 255), diff[0, 0]
