r"""review104: a researcher's run of the rcq commands into folders that already hold things.

Each test is one step of that walk, its docstring what happened before the fix and what happens now.
"""

from __future__ import annotations

import os

import pytest

from rcq import cli


def _target(tmp_path, capsys) -> str:
    target = str(tmp_path / "target.exr")
    assert cli.main(["render", "demo", "-D", "res=8", "-o", target]) == 0
    capsys.readouterr()
    return target


def test_fit_into_a_folder_whose_tf_json_is_a_folder_is_refused_before_fitting(tmp_path, capsys):
    """``rcq fit demo target.exr -o ff`` where ``ff/tf.json`` is a folder (an earlier tool's output, a mistake).

    Before: the fit ran all its iterations (``[1/3] ... [3/3] loss 0.05`` on stderr), then stopped with
    ``rcq: error: Is a directory: 'ff/tf.json'`` (exit 2): the work lost, and nothing said what to do. Now it is
    refused before the first iteration, naming the file and what to do (remove it or give -o another name), and
    the fit writes none of its files there."""
    target = _target(tmp_path, capsys)
    out = tmp_path / "ff"
    (out / "tf.json").mkdir(parents=True)
    rc = cli.main(["fit", "demo", target, "-D", "res=8", "-o", str(out), "--iterations", "3", "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "tf.json" in err and "a folder of that name is in the way" in err and "-o another" in err, err
    assert "Is a directory" not in err
    assert sorted(os.listdir(out)) == ["tf.json"]  # no before_0.png, target_0.png, loss.png: refused first


def test_fit_refuses_a_folder_where_a_view_image_goes(tmp_path, capsys):
    """``ff/after_0.png`` a folder: the fit's own per-view image. Before: the iterations ran and the write failed
    (``Is a directory``); now refused first, naming ``after_0.png``."""
    target = _target(tmp_path, capsys)
    out = tmp_path / "ff"
    (out / "after_0.png").mkdir(parents=True)
    rc = cli.main(["fit", "demo", target, "-D", "res=8", "-o", str(out), "--iterations", "2", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "after_0.png" in err and "in the way" in err, err
    assert sorted(os.listdir(out)) == ["after_0.png"]


def test_study_into_a_folder_whose_index_html_is_a_folder_says_what_to_do(tmp_path, capsys):
    """``rcq study -o site --quick`` where ``site/index.html`` is a folder.

    Before: ``rcq: error: Is a directory: 'site/index.html'`` (Python's words; the study removes an earlier
    page before its first section and hit the folder), and ``site/.sections/`` was made. Now refused before the
    folder is touched, saying that a folder is in the way of the page and what to do."""
    out = tmp_path / "site"
    (out / "index.html").mkdir(parents=True)
    rc = cli.main(["study", "-o", str(out), "--quick", "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "index.html" in err and "a folder of that name is in the way" in err and "-o another" in err, err
    assert sorted(os.listdir(out)) == ["index.html"]  # no .sections/


@pytest.mark.parametrize("name", ["compare", "precision"])
def test_study_refuses_a_file_where_its_subfolder_goes_before_any_section(tmp_path, capsys, name):
    """``site/compare`` (or ``site/precision``) a file where the study writes its volpath check's (its
    precision section's) tables and figures. Before: the eight sections ahead of it ran (about 30 s of the
    quick study), then ``cannot make the output folder``; now refused before the first section."""
    out = tmp_path / "site"
    out.mkdir()
    (out / name).write_text("mine")
    rc = cli.main(["study", "-o", str(out), "--quick", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and repr(str(out / name)) in err and "in the way" in err, err
    assert sorted(os.listdir(out)) == [name]
    assert (out / name).read_text() == "mine"


def test_compare_refuses_a_folder_where_its_table_goes_before_rendering(tmp_path, capsys):
    """``rcq compare absorb -o cmp --quick --res 8`` where ``cmp/compare.csv`` is a folder.

    Before: the agreement check and the speed rows all rendered (5.4 s at --res 24 --quick, minutes at the
    default 48), then ``cannot write 'cmp/compare.csv': a folder of that name is in the way``. Now the same line
    comes before anything is rendered: nothing on stdout (no ``agreement:`` line)."""
    out = tmp_path / "cmp"
    (out / "compare.csv").mkdir(parents=True)
    rc = cli.main(["compare", "absorb", "-o", str(out), "--quick", "--res", "8"])
    cap = capsys.readouterr()
    assert rc == 2 and "compare.csv" in cap.err and "in the way" in cap.err, cap.err
    assert "agreement" not in cap.out, cap.out
    assert sorted(os.listdir(out)) == ["compare.csv"]




def test_a_sweep_with_a_reference_draws_its_speed_against_error(tmp_path, capsys, monkeypatch):
    """``rcq sweep demo --param f=0.5,1 --param order=pre,post --reference f=16 -o sw``: a researcher choosing
    a rate wants each setting's time against its error.

    Before: the folder held the images, results.csv/json (``seconds``, ``rmse_vs_reference``,
    ``rmse_vs_reference_medium``) and the contact sheet, whose titles give the time alone: no figure of speed
    against error (``rcq compare`` and the study draw one). Now ``sweep_speed_vs_error.png`` (not compare's
    ``speed_vs_error.png``, which a sweep into a compare's folder would overwrite): one curve per
    combination of the other parameters (here ``order=pre``, ``order=post``), each point a record's seconds
    (x) and RMSE against the reference over the medium's pixels (y), named by its value of the first
    parameter; the points drawn are results.json's numbers (checked here by catching the plot's calls), its axes
    labelled with their units; the final line names the file. A sweep without --reference draws none, and a
    rerun of the folder without it moves the earlier figure into earlier/ with the tables."""
    import json

    import matplotlib.axes

    drawn = []
    real = matplotlib.axes.Axes.loglog

    def spy(self, *args, **kwargs):
        drawn.append((list(args[0]), list(args[1]), kwargs.get("label")))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "loglog", spy)
    out = tmp_path / "sw"
    # (review319: two rates, not three: two points a curve still name theirs; 4 renders and the reference, not 6)
    rc = cli.main(["sweep", "demo", "--param", "f=0.5,1", "--param", "order=pre,post", "--reference", "f=16",
                   "-D", "res=12", "-o", str(out), "-q"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "sweep_speed_vs_error.png" in cap.out
    assert (out / "sweep_speed_vs_error.png").stat().st_size > 1000
    res = json.loads((out / "results.json").read_text())
    curves = {label: (xs, ys) for xs, ys, label in drawn}
    assert set(curves) == {"order=pre", "order=post"}, curves
    for order in ("pre", "post"):
        recs = [r for r in res["records"] if r["config"]["order"] == order]
        xs, ys = curves[f"order={order}"]
        assert xs == [r["seconds"] for r in recs]
        assert ys == [r["rmse_vs_reference_medium"] for r in recs]
        assert len(xs) == 2 and all(y > 0 for y in ys)  # f <= 1 against f = 16: none is the reference's image
    from PIL import Image

    assert Image.open(out / "sweep_speed_vs_error.png").size[0] >= 500

    # without --reference: no figure, and the earlier one goes into earlier/ with the tables it belonged to
    drawn.clear()
    rc = cli.main(["sweep", "demo", "--param", "f=0.5,1", "--param", "order=pre,post", "-D", "res=12",
                   "-o", str(out), "-q"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    # (the line of the files moved into earlier/ names it since review265; the line of what was written does not)
    assert not drawn and "sweep_speed_vs_error.png" not in cap.out.strip().splitlines()[-1]
    assert not (out / "sweep_speed_vs_error.png").exists()
    assert (out / "earlier" / "sweep_speed_vs_error.png").exists()


def test_the_sweeps_speed_against_error_labels_its_axes_with_units(tmp_path):
    """The figure's axes (drawn from records as a sweep holds them, two settings of one curve and a
    skipped combination's record, which has no time and is left out): x in seconds, y the RMSE against the
    reference, saying over which pixels; the points named ``f=1``, ``f=2``. A record whose RMSE is 0 (the
    reference's own setting swept) is drawn at a decade below the least nonzero one, the only place a log axis
    has, and its name says ``= reference``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult

    recs = [{"config": {"f": "1", "order": "pre"}, "seconds": 0.02, "rmse_vs_reference": 0.01,
             "rmse_vs_reference_medium": 0.02},
            {"config": {"f": "2", "order": "pre"}, "seconds": 0.04, "rmse_vs_reference": 0.0,
             "rmse_vs_reference_medium": 0.0},
            {"config": {"f": "1", "order": "post"}, "skipped": "cannot be combined"},
            {"config": {"f": "2", "order": "post"}, "seconds": 0.05, "rmse_vs_reference": 0.004,
             "rmse_vs_reference_medium": 0.005}]
    result = SweepResult(params=[("f", ["1", "2"]), ("order", ["pre", "post"])], records=recs,
                         reference={"f": "16"})
    kept = {}
    real_close = plt.close

    def keep(fig=None):
        kept["fig"] = fig

    plt.close = keep
    try:
        plots.sweep_speed_vs_error_plot(result, str(tmp_path / "s.png"))
    finally:
        plt.close = real_close
    ax = kept["fig"].axes[0]
    assert "seconds" in ax.get_xlabel()
    assert "RMSE" in ax.get_ylabel() and "medium" in ax.get_ylabel() and "f=16" in ax.get_ylabel()
    lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
    assert set(lines) == {"order=pre", "order=post"}
    assert list(lines["order=pre"].get_ydata()) == [0.02, pytest.approx(0.0005)]  # 0: a decade below 0.005
    assert list(lines["order=post"].get_xdata()) == [0.05]  # the skipped one left out
    names = sorted(t.get_text() for t in ax.texts)
    assert names == ["f=1", "f=2", "f=2 (= reference)"], names
    assert plots.overflowing_text(kept["fig"]) == []  # every title, label and name inside the canvas
    real_close(kept["fig"])


def test_the_studys_preintegration_section_reports_speed_against_error(tmp_path, monkeypatch):
    """``rcq study``'s pre-integration section: pre-integrated classification is a quality option whose cost
    (a table, a lookup a sample) a researcher weighs against post at a higher rate.

    Before: ``preintegration.png`` and results.json gave the RMSE at each rate alone (quick study: post 0.216
    at f = 0.5 down to 0.023 at f = 8, preintegrated 0.006 to 0.0026), no time: whether pre-integration at
    f = 0.5 is quicker than post at f = 8 could not be read. Now each rate's frame is timed (the median of warm
    renders, as a sweep times them; the first, with compiling and the table, in ``first_s``), results.json's
    numbers hold ``seconds`` per order, and the figure has a second panel, RMSE against seconds per frame, whose
    points are those numbers (caught at the plot's calls), named by their rates."""
    import json

    import matplotlib.axes

    from rcq.analysis.study import Study

    drawn = []
    real = matplotlib.axes.Axes.loglog

    def spy(self, *args, **kwargs):
        drawn.append((self.get_xlabel(), list(args[0]), list(args[1]), kwargs.get("label")))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "loglog", spy)
    study = Study(str(tmp_path), quick=True, progress=lambda line: None)
    study.res = 16  # the section's code at a smaller film: the same renders, quicker
    study.preintegration()
    nums = json.loads(json.dumps(study.results["sections"]["preintegration"]["numbers"]))
    rates = nums["rates"]
    for order in ("post", "preintegrated"):
        assert len(nums["seconds"][order]) == len(rates) == len(nums["first_s"][order]) == len(nums["rmse"][order])
        assert all(s > 0 for s in nums["seconds"][order])
    # the second panel's curves: x the seconds, y the RMSE (the first panel is drawn before its x label is set)
    by_time = {label: (xs, ys) for _, xs, ys, label in drawn if xs != rates}
    assert set(by_time) == {"post", "preintegrated"}, drawn
    for order, (xs, ys) in by_time.items():
        assert xs == nums["seconds"][order] and ys == nums["rmse"][order]
    caption = study.results["sections"]["preintegration"]["images"][0][1]
    assert "seconds per frame" in caption


def test_the_rate_error_plot_with_seconds_has_a_time_axis_in_seconds(tmp_path):
    """The figure itself: with ``seconds`` two panels, the second's x axis in seconds, its points named
    ``f=0.5`` ... by rate; without, one panel as before (test_figures draws it so)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rcq.analysis import plots

    kept = {}
    real_close = plt.close
    plt.close = lambda fig=None: kept.__setitem__("fig", fig)
    try:
        plots.rate_error_plot([0.5, 1], {"post": [0.2, 0.1], "preintegrated": [0.006, 0.004]},
                              str(tmp_path / "a.png"), seconds={"post": [0.01, 0.02], "preintegrated": [0.03, 0.05]})
        two = kept["fig"]
        plots.rate_error_plot([0.5, 1], {"post": [0.2, 0.1]}, str(tmp_path / "b.png"))
        one = kept["fig"]
    finally:
        plt.close = real_close
    assert len(one.axes) == 1 and len(two.axes) == 2
    left, right = two.axes
    assert left.get_xlabel() == "samples per voxel f"
    assert "seconds" in right.get_xlabel() and "RMSE" in right.get_ylabel()
    assert sorted(t.get_text() for t in right.texts) == ["f=0.5", "f=0.5", "f=1", "f=1"]
    post = next(ln for ln in right.get_lines() if ln.get_label() == "post")
    assert list(post.get_xdata()) == [0.01, 0.02] and list(post.get_ydata()) == [0.2, 0.1]
    assert plots.overflowing_text(two) == []
    real_close(one)
    real_close(two)


def test_fits_loss_figure_says_which_curve_is_psnr_and_which_flip(tmp_path):
    """``rcq fit ... -o fitout`` writes ``loss.png``; its right panel draws PSNR (left axis, dB) and the mean FLIP
    (right axis, every tenth iteration) in one box.

    Before: the two curves (blue, red) had no legend and both axes' labels and ticks were black: which curve
    rose (PSNR, 18.3 -> 28.7 dB over 20 iterations on a scan's scene) and which fell (FLIP) could be told only
    by guessing. Now each axis's label and ticks take its curve's colour and a legend names both."""
    import matplotlib
    import matplotlib.colors as mcolors

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rcq.analysis import fit

    res = fit.FitResult(keys=["k"], loss=[0.01, 0.005, 0.002], psnr_db=[20.0, 23.0, 27.0],
                        flip=[(0, 0.4), (2, 0.1)])
    kept = {}
    real_close = plt.close
    plt.close = lambda fig=None: kept.__setitem__("fig", fig)
    try:
        fit.loss_plot(res, str(tmp_path / "loss.png"))
    finally:
        plt.close = real_close
    fig = kept["fig"]
    psnr_ax = fig.axes[1]
    flip_ax = next(a for a in fig.axes[2:] if a.get_lines())
    (psnr,), (flip,) = psnr_ax.get_lines(), flip_ax.get_lines()
    assert list(psnr.get_ydata()) == [20.0, 23.0, 27.0] and list(flip.get_ydata()) == [0.4, 0.1]
    same = lambda a, b: mcolors.to_rgba(a) == mcolors.to_rgba(b)  # noqa: E731
    assert same(psnr_ax.yaxis.label.get_color(), psnr.get_color())
    assert same(flip_ax.yaxis.label.get_color(), flip.get_color())
    assert not same(psnr.get_color(), flip.get_color())
    legends = [a.get_legend() for a in fig.axes if a.get_legend() is not None]
    texts = [t.get_text() for lg in legends for t in lg.get_texts()]
    assert any("PSNR" in t for t in texts) and any("FLIP" in t for t in texts), texts
    from rcq.analysis.plots import overflowing_text

    assert overflowing_text(fig) == []
    real_close(fig)


def test_the_error_target_figure_names_each_point(tmp_path):
    """The study's ``error_target.png``: time per frame against max error, uniform f against error_target.

    Before: eight unnamed points (five rates, three targets); which rate or target each was could be read only
    from results.json's lists. Now the figure is drawn from the section's numbers by
    ``plots.error_target_plot`` (the study calls it, so results.json redraws it), each uniform point named
    ``f=0.5`` ..., each error_target point by its target, ``4 LSB`` ...; the points are the numbers' (error,
    seconds) pairs, a zero error at a decade below the least nonzero one as before."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rcq.analysis import plots

    nums = {"rates": [0.5, 1, 2], "uniform": [[9.2, 0.008], [1.8, 0.012], [0.0, 0.016]],
            "targets_lsb": [4.0, 0.25], "adaptive": [[0.0008, 0.049], [0.00005, 0.09]]}
    kept = {}
    real_close = plt.close
    plt.close = lambda fig=None: kept.__setitem__("fig", fig)
    try:
        plots.error_target_plot(nums, str(tmp_path / "e.png"))
    finally:
        plt.close = real_close
    ax = kept["fig"].axes[0]
    assert "LSB" in ax.get_xlabel() and "seconds" in ax.get_ylabel()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert list(lines["uniform f"].get_xdata()) == [9.2, 1.8, pytest.approx(5e-6)]  # 0: 5e-5 / 10
    assert list(lines["uniform f"].get_ydata()) == [0.008, 0.012, 0.016]
    assert list(lines["error_target"].get_xdata()) == [0.0008, 0.00005]
    assert sorted(t.get_text() for t in ax.texts) == sorted(["f=0.5", "f=1", "f=2", "4 LSB", "0.25 LSB"])
    assert plots.overflowing_text(kept["fig"]) == []
    real_close(kept["fig"])


@pytest.mark.parametrize("command", ["render", "scene"])
def test_a_npy_scan_without_spacing_says_the_spacing_it_took(tmp_path, capsys, command):
    """``rcq render scan.npy -o ct.png`` (and ``rcq scene scan.npy -o ct.xml``): a .npy holds voxels and no
    geometry, so the voxels are 1 mm cubes unless --spacing says otherwise.

    Before: the line said ``rendered scan.npy (ct-bone, azimuth 0, elevation 0) at 8x8 in 0.07 s -> ct.png``,
    and a scan of 0.8 x 1 x 2.5 mm voxels came out squashed 2.5 times along z without a word. Now the line says
    the 1 mm taken and the flag to give it; with ``--spacing 0.8,1,2.5`` the line says nothing of it."""
    import numpy as np

    vol = np.zeros((6, 5, 4), np.float32)
    vol[2:4, 2:4, 1:3] = 1000.0
    np.save(tmp_path / "scan.npy", vol)
    out = str(tmp_path / ("ct.png" if command == "render" else "ct.xml"))
    base = [command, str(tmp_path / "scan.npy"), "-o", out, "--res", "8"]
    assert cli.main(base) == 0
    said = capsys.readouterr().out
    assert "1 mm" in said and "--spacing" in said and ".npy" in said, said
    assert cli.main(base + ["--spacing", "0.8,1,2.5"]) == 0
    said = capsys.readouterr().out
    assert "--spacing" not in said and "1 mm" not in said, said


def test_help_says_what_the_flags_do(capsys):
    """``rcq sweep --help`` and ``rcq render --help`` against what the commands do.

    Before: sweep's ``--reference`` said "every render's error against it", not the figure it now draws; render's
    ``--spp`` said "(default: the scene's)", but a scan has no scene file and renders at 1 spp (rcq.scan.prepare's
    default; ``rcq scene --spp`` said "default 1"). Now both say so."""
    import re

    def helped(*argv):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args([*argv, "--help"])
        return re.sub(r"\s+", " ", capsys.readouterr().out)

    assert "sweep_speed_vs_error.png" in helped("sweep")
    text = helped("render")
    spp = text[text.index("--spp SPP samples"):][:120]
    assert "scan" in spp and "1" in spp, spp
    import inspect

    from rcq.scan import render as scan_render

    assert inspect.signature(scan_render.prepare).parameters["spp"].default == 1


def test_precision_refuses_a_folder_where_its_table_goes_before_rendering(tmp_path, capsys):
    """``rcq precision fog -o pr --quick`` where ``pr/fig10.csv`` is a folder.

    Before: every render of figs. 10-13 and the square-root encoding ran (13 s, four result lines on stdout),
    then ``cannot write 'pr/fig10.csv': a folder of that name is in the way``. Now that line comes first,
    nothing rendered (no ``fig. 10`` line)."""
    out = tmp_path / "pr"
    (out / "fig10.csv").mkdir(parents=True)
    rc = cli.main(["precision", "fog", "-o", str(out), "--quick"])
    cap = capsys.readouterr()
    assert rc == 2 and "fig10.csv" in cap.err and "in the way" in cap.err, cap.err
    assert "fig. 10" not in cap.out, cap.out
    assert sorted(os.listdir(out)) == ["fig10.csv"]


def test_the_output_lists_name_what_the_commands_write(tmp_path):
    """The names checked up front are the files the commands write: compare's and precision's OUTPUTS are the
    names their code passes to ``put`` (read from the source, so that a file added later is not missed)."""
    import inspect
    import re

    from rcq.analysis import compare, precision_study

    for mod in (compare, precision_study):
        put = set(re.findall(r'put\("([^"]+)"\)', inspect.getsource(mod)))
        assert put == set(mod.OUTPUTS), (mod.__name__, put)


def test_compares_speed_against_error_names_its_references(tmp_path, capsys, monkeypatch):
    """``rcq compare absorb -o cmp --quick --res 8``: ``speed_vs_error.png`` draws raycast's rows and volpath's
    against "the reference".

    Before: the figure's only word on it was its y label, "RMSE against the reference (whole frame)"; which
    reference was said in the progress lines alone (raycast at f = 64 with the scene's options for raycast's
    rows, raycast's defaults at f = 16 for volpath's), not in the figure a reader keeps. Now the figure's title
    names both, with the f values compare.json's ``volpath_reference`` holds."""
    import json

    from rcq.analysis import plots

    seen = {}
    real = plots.speed_vs_error_plot

    def spy(rows, path, **kwargs):
        seen.update(kwargs)
        kept = {}
        import matplotlib.pyplot as plt

        real_close = plt.close
        plt.close = lambda fig=None: kept.__setitem__("fig", fig)
        try:
            real(rows, path, **kwargs)
        finally:
            plt.close = real_close
        seen["title"] = kept["fig"].axes[0].get_title()
        seen["overflow"] = plots.overflowing_text(kept["fig"])
        real_close(kept["fig"])

    monkeypatch.setattr(plots, "speed_vs_error_plot", spy)
    out = tmp_path / "cmp"
    rc = cli.main(["compare", "absorb", "-o", str(out), "--quick", "--res", "8", "-q"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "compare.json").read_text())
    f_ref = res["volpath_reference"]["f"]
    assert "raycast f=64" in seen["title"] and f"raycast f={f_ref:g}" in seen["title"], seen
    assert "volpath" in seen["title"]
    assert seen["overflow"] == []


def test_a_contact_sheet_with_a_reference_gives_each_cells_error_beside_its_time(tmp_path, monkeypatch):
    """``rcq sweep ... --reference f=16``: the contact sheet's cell titles.

    Before: ``f=0.5 / order=pre / 0.003 s``: the time alone, the error against the reference in results.csv.
    Now the RMSE over the medium's pixels (the frame's where a record has none) follows the time:
    ``0.003 s, RMSE 0.0298``, and a line at the top says against what (``RMSE: against the reference f=16``)
    and over which pixels; a sheet without a reference is as before."""
    import numpy as np

    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult

    drawn = {}
    real_save = plots._save

    def keep(fig, path, dpi=100):
        drawn["texts"] = [t.get_text() for t in fig.findobj(plots._plt().Text)]
        drawn["overflow"] = plots.overflowing_text(fig)
        real_save(fig, path, dpi)

    monkeypatch.setattr(plots, "_save", keep)
    images = {(f,): np.full((6, 6, 3), 0.1 * k, np.float32) for k, f in enumerate(("0.5", "1"), 1)}
    with_ref = SweepResult([("f", ["0.5", "1"])], reference={"f": "16"}, records=[
        {"config": {"f": "0.5"}, "seconds": 0.003, "rmse_vs_reference": 0.0228, "rmse_vs_reference_medium": 0.0298},
        {"config": {"f": "1"}, "seconds": 0.011, "rmse_vs_reference": 0.0203}])
    plots.contact_sheet(with_ref, images, str(tmp_path / "a.png"))
    text = " ".join(drawn["texts"]).replace("\n", " ")
    assert "0.003 s, RMSE 0.0298" in text and "0.011 s, RMSE 0.0203" in text, text
    assert "RMSE: against the reference f=16" in text, text  # the sheet says against what, over which pixels
    assert drawn["overflow"] == []
    without = SweepResult([("f", ["0.5", "1"])], records=[{"config": {"f": f}, "seconds": 0.01} for f in ("0.5", "1")])
    plots.contact_sheet(without, images, str(tmp_path / "b.png"))
    assert "RMSE" not in " ".join(drawn["texts"])


# (session 37: the first two at -D res=8, the film's size the check does not read: loading demo at its default
# film took 4.5 s of their 2.8 and 1.8 cold (0.7 s at 8^2); the third keeps the default film)
@pytest.mark.parametrize("flags, named", [
    (["--param", "f=0.5,100", "-D", "res=8"], "--param f=100 -D res=8"),
    (["--param", "f=0.5,1", "--reference", "f=100", "-D", "res=8"], "--reference f=100 -D res=8"),
    (["--param", "spp=1,2", "-D", "f=100"], "--param spp=1 -D f=100"),  # the -D that may be the cause named too
])
def test_a_swept_default_out_of_range_is_named_by_its_flag(tmp_path, capsys, flags, named):
    """``rcq sweep demo --param f=0.5,100`` (or ``--reference f=100``): ``f`` is the scene's ``<default>`` that
    its XML passes to raycast's samples_per_voxel.

    Before: ``rcq: error: raycast: 'samples_per_voxel' must lie in [0.5, 64] (got 100.0)``: neither the flag
    nor the value given (``f=100``) named, as review74 had done for options given by name
    (``--param samples_per_voxel=100`` says ``sweep: --param samples_per_voxel=100: ...``). Now the flag and the
    value lead the line (with the -D values the scene was loaded with), the range after it; nothing written."""
    out = tmp_path / "sw"
    rc = cli.main(["sweep", "demo", *flags, "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith(f"rcq: error: sweep: {named}: ") and "must lie in [0.5, 64] (got 100.0)" in err, err
    assert not out.exists()


@pytest.mark.parametrize("command", ["render", "fit"])
def test_a_default_out_of_raycasts_range_names_the_d_that_filled_it(tmp_path, capsys, command):
    """``rcq render demo -D f=100 -o x.png`` (or ``rcq fit demo target.exr -D f=100 ...``): demo's XML passes
    ``$f`` to raycast's samples_per_voxel.

    Before: ``rcq: error: raycast: 'samples_per_voxel' must lie in [0.5, 64] (got 100.0)``: nothing on the line
    was what the user typed. Now it ends ``(the scene loaded with -D f=100)``; a bad value that no -D gave is
    said as before (``--raycast samples_per_voxel=100`` names its flag first, review80)."""
    args = {"render": ["render", "demo", "-D", "f=100", "-o", str(tmp_path / "x.png")],
            "fit": ["fit", "demo", str(tmp_path / "nosuch.exr"), "-D", "f=100", "-o", str(tmp_path / "fit")]}
    if command == "fit":
        args["fit"][2] = _target(tmp_path, capsys)
    rc = cli.main(args[command])
    err = capsys.readouterr().err
    assert rc == 2 and "must lie in [0.5, 64] (got 100.0)" in err, err
    assert err.rstrip().endswith("(the scene loaded with -D f=100)"), err
    rc = cli.main(["render", "demo", "--raycast", "samples_per_voxel=100", "-o", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rcq: error: --raycast samples_per_voxel=100: ") and "-D" not in err, err


def test_a_sweep_into_a_compare_folder_leaves_compares_figure_alone(tmp_path, capsys):
    """``rcq compare absorb -o out`` then ``rcq sweep absorb ... -o out`` (with and without --reference): the
    compare's files are not the sweep's.

    With the sweep's figure named ``speed_vs_error.png`` (this review's first version) the sweep with a reference
    wrote its figure over compare's, beside compare.json, without a word, and a sweep without one moved compare's
    into ``earlier/``. The sweep's figure is ``sweep_speed_vs_error.png``: compare's ``speed_vs_error.png``
    keeps its bytes through both sweeps."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "speed_vs_error.png").write_bytes(b"compare's figure")
    (out / "compare.json").write_text("{}")
    for ref in (["--reference", "samples_per_voxel=8"], []):
        rc = cli.main(["sweep", "absorb", "--param", "samples_per_voxel=1,2", *ref, "-D", "res=8", "-o", str(out),
                       "-q"])
        assert rc == 0, capsys.readouterr().err
        assert (out / "speed_vs_error.png").read_bytes() == b"compare's figure"
    assert not (out / "earlier" / "speed_vs_error.png").exists()
    assert (out / "earlier" / "sweep_speed_vs_error.png").exists()  # the sweep's own, moved by the second sweep


def test_a_name_both_swept_and_in_the_reference_is_named_once(tmp_path, capsys):
    """``rcq sweep absorb --param f=1,2 --reference f=8`` (absorb has no default ``f``). Before:
    ``sweep: 'f', 'f' is neither a raycast option nor a default of 'absorb.xml'``; now ``'f'`` once."""
    rc = cli.main(["sweep", "absorb", "--param", "f=1,2", "--reference", "f=8", "-D", "res=8",
                   "-o", str(tmp_path / "sw")])
    err = capsys.readouterr().err
    assert rc == 2 and "sweep: 'f' is neither a raycast option nor a default of 'absorb.xml'" in err, err


def test_a_time_axis_within_one_decade_still_has_labels(tmp_path):
    """The new figures' time axes (log): seconds 0.022 to 0.041 lie between two powers of ten. With the minor
    labels switched off (this review's first version of the pre-integration panel) such an axis had no label at
    all; with matplotlib's own, a span under a decade labelled every minor tick (``3x10^-3`` over ``4x10^-3``).
    Now plain numbers at 1, 2 and 5 of each decade, and at every tick of a view under 0.8 of a decade: here
    ``0.03`` and ``0.04``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rcq.analysis import plots

    kept = {}
    real_close = plt.close
    plt.close = lambda fig=None: kept.__setitem__("fig", fig)
    try:
        plots.rate_error_plot([0.5, 1], {"post": [0.2, 0.1]}, str(tmp_path / "a.png"),
                              seconds={"post": [0.022, 0.041]})
    finally:
        plt.close = real_close
    fig = kept["fig"]
    fig.canvas.draw()
    axis = fig.axes[1].xaxis
    lo, hi = sorted(axis.get_view_interval())
    shown = [t.get_text() for t in axis.get_ticklabels(minor=True) + axis.get_ticklabels()
             if t.get_text() and lo <= t.get_position()[0] <= hi]
    assert "0.03" in shown and "0.04" in shown, shown
    assert not any("10^" in t or "times" in t for t in shown), shown
    assert plots.overflowing_text(fig) == []
    real_close(fig)
