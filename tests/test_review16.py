r"""A researcher's review of the numbers rcq's reports write (sweep, compare, precision, bits, study),
each checked against an independent computation from the images and files written. Each test's
docstring says what the user did, what happened before and what happens now, with the numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats


def _welch_sumsq(a: np.ndarray, b: np.ndarray, floor: float):
    """Welch t per value of (B, N) stacks with ``floor``^2 added to each standard error squared, the
    Welch-Satterthwaite degrees of freedom of the estimated variances (the floor, a constant, brings none;
    at least min(B) - 1; the per-pixel p's at most the B - 1 of the side whose estimated variance is the larger,
    review291), and the sum-of-t^2 test's one-sided
    p-value against sum E[F(1, nu)] with Var F(1, nu) (nu at least 4.5), as the stats module states."""
    na, nb = len(a), len(b)
    va, vb = a.var(0, ddof=1) / na, b.var(0, ddof=1) / nb
    se2 = va + vb + floor**2
    t = (a.mean(0) - b.mean(0)) / np.sqrt(se2)
    nu = np.maximum((va + vb) ** 2 / (va**2 / (na - 1) + vb**2 / (nb - 1)), min(na, nb) - 1)
    # (review291) the per-pixel p at most the degrees of freedom of the side whose estimate is the larger
    nu_pixel = np.minimum(nu, np.where(va >= vb, na - 1, nb - 1))
    p_min = float((2 * stats.t.sf(np.abs(t), nu_pixel)).min())
    nu = np.maximum(nu, 4.5)
    z = (np.sum(t**2) - np.sum(nu / (nu - 2))) / np.sqrt(np.sum(2 * nu**2 * (nu - 1) / ((nu - 2) ** 2 * (nu - 4))))
    return t, 1 - (1 - p_min) ** t.size, float(stats.norm.sf(z))


def test_the_agreement_test_skips_background_both_render_exactly(capsys):
    """``rcq compare scatter`` (no environment: raycast and volpath both render exactly 0 beside the volume)
    tests with a floor, ``sample_bound / (B spp)``, added to every standard error. The pixels both sides
    render the same in every batch were, against the stats module's word ("compared exactly and skipped
    when equal"), tested as t = 0: on ``scatter`` at 16x16, 33 of 256 pixels, on a view that is 90 %
    background 90 % of the Sidak N and of the sum of t^2's null mean. Here (synthetic batches as compare
    makes them: 4 raycast, 6 volpath; floor 1e-3) 100 volume pixels carry a bias of +-0.03 (alternating,
    so the image mean does not see it; volpath's per-batch noise 0.05) beside 900 pixels of exact
    background 0.25: before, "agree" with p(sum t^2) = 1 and p(pixel) = 0.64 over 1000 values; now those
    900 are skipped: the 100 are tested alone, "DISAGREE" with p(sum t^2) = 1.5e-10 and p(pixel) = 0.099
    (0.278 since review291's per-pixel degrees of freedom),
    both equal to the test recomputed here on the 100 values alone."""
    from rcq.analysis.stats import agreement

    rng = np.random.default_rng(1)
    n_vol, n_bg, floor = 100, 900, 1e-3
    bias = 0.03 * np.where(np.arange(n_vol) % 2, 1.0, -1.0)
    a, b = np.full((4, n_vol + n_bg), 0.25), np.full((6, n_vol + n_bg), 0.25)
    a[:, :n_vol] = 0.5 + bias + 0.03 * rng.standard_normal((4, n_vol))
    b[:, :n_vol] = 0.5 + 0.05 * rng.standard_normal((6, n_vol))
    verdict, t_img = agreement(a[:, None, :], b[:, None, :], alpha=0.01, floor=floor)
    t, p_pixel, p_sumsq = _welch_sumsq(a[:, :n_vol], b[:, :n_vol], floor)
    assert p_sumsq < 1e-6 and np.mean(a[:, :n_vol]) - np.mean(b[:, :n_vol]) < 0.01
    assert verdict.pixels == n_vol, verdict
    assert np.isclose(verdict.p_sumsq, p_sumsq, rtol=1e-6, atol=0), (verdict, p_sumsq)
    assert np.isclose(verdict.p_pixel, p_pixel, rtol=1e-6), (verdict, p_pixel)
    assert np.isclose(verdict.max_abs_t, np.abs(t).max(), rtol=1e-12)
    assert not verdict.passed
    assert np.all(t_img[0, n_vol:] == 0)
    # Without a floor the background is compared exactly, as before: equal passes, unequal fails.
    ok, _ = agreement(a[:, None, :], b[:, None, :] * 1.0, alpha=0.01, floor=0.0)
    assert ok.pixels == n_vol
    b[:, n_vol:] = 0.25 + 1e-3
    assert not agreement(a[:, None, :], b[:, None, :], alpha=0.01, floor=0.0)[0].passed
    assert agreement(a[:, None, :], b[:, None, :], alpha=0.01, floor=floor)[0].pixels == n_vol + n_bg


def test_precision_quick_says_the_bits_where_the_error_falls_within_1_lsb(tmp_path, capsys, monkeypatch):
    """``rcq precision fog --quick`` printed ``{"front_to_back": 16, "back_to_front": 16} -> first buffer
    bits with max error <= 1 LSB``, and ``rcq study --quick`` turned it into "within 1 LSB from 16 bits ...
    agree: yes" with the report's 16: the quick run rendered the buffers at 8, 12, 16, 20 and 24 bits
    only, so 16 was the first *tested* count, while the full run of the same scene, rate and film finds
    13 (front to back, max 0.846 LSB at 13 bits) and 14 (back to front; 1.70 at 13, 0.846 at 14), "yes
    (sooner)". Now every count from 8 to 24 is rendered in both modes (34 images of 64x64) and the count
    is the one from which the maximum error stays within 1 LSB, recomputed here from fig10.csv: 13 and 14."""
    import csv
    import json

    from rcq import cli
    from rcq.scenes import path as scene_path
    from tests.conftest import no_figures

    no_figures(monkeypatch)  # (session 37: its figures empty files; its CSV, JSON and line are what is read)
    out = tmp_path / "p"
    assert cli.main(["precision", scene_path("fog.xml"), "-o", str(out), "--quick", "-q"]) == 0
    rows = list(csv.DictReader(open(out / "fig10.csv", encoding="utf-8")))
    res = json.load(open(out / "precision.json", encoding="utf-8"))
    expect = {}
    for comp in ("front_to_back", "back_to_front"):
        bits = [int(r["bits"]) for r in rows if r["compositing"] == comp]
        mx = [float(r["max_lsb"]) for r in rows if r["compositing"] == comp]
        assert bits == list(range(8, 25)), bits
        expect[comp] = next(b for k, b in enumerate(bits) if max(mx[k:]) <= 1.0)
    assert expect == {"front_to_back": 13, "back_to_front": 14}, expect
    assert res["fig10"]["max_within_1_lsb_from_bits"] == expect
    assert json.dumps(expect) in capsys.readouterr().out


def test_a_full_study_kept_after_a_quick_one_shows_its_own_figures(tmp_path, monkeypatch):
    """A user runs ``rcq study -o out`` (full: 192x192), then ``rcq study -o out --quick`` into the same
    folder (48x48), then the full study again. The checkpoints are kept per mode, the figures are not
    (``selfocc.png`` is the one name in both): before, the third run kept the full section ("done before,
    kept") and wrote a page saying "Full run, images 192²" over the quick run's figure (its bytes equal
    to the quick one's, not the first run's). Now a checkpoint holds the SHA-256 of the files its page
    shows; a kept section whose figures were replaced is redone ("its figures were replaced"), and the
    figure is again the full run's, byte for byte (the renders are deterministic). Checked on the
    self-occlusion section alone (monkeypatched), the same code path as the ten sections; its films made 40
    (full) and 24 (quick) pixels wide in place of 192 and 48 (session 34: the same checkpoints and page, at
    about a tenth of the full run's pixels; the two figures still differ, which the test asserts first)."""
    import hashlib

    import mitsuba as mi

    import rcq
    from rcq.analysis import study

    rcq.set_variant(mi.variant() or "llvm_ad_rgb")
    monkeypatch.setattr(study, "SECTIONS", ("selfocc",))
    init = study.Study.__init__

    def small(self, out_dir, quick, *args, **kwargs):
        init(self, out_dir, quick, *args, **kwargs)
        self.res = 24 if quick else 40
        self.results["res"] = self.res

    monkeypatch.setattr(study.Study, "__init__", small)
    out, lines = str(tmp_path / "s"), []

    def fig():
        return hashlib.sha256((tmp_path / "s" / "selfocc.png").read_bytes()).hexdigest()

    study.run_study(out, quick=False, progress=lines.append)
    full = fig()
    study.run_study(out, quick=True, progress=lines.append)
    quick = fig()
    assert quick != full
    lines.clear()
    res = study.run_study(out, quick=False, progress=lines.append)
    assert not res["quick"] and res["res"] == 40
    assert fig() == full, lines
    assert "figures were replaced" in " ".join(lines), lines
    lines.clear()
    study.run_study(out, quick=False, progress=lines.append)  # unchanged since: kept
    assert "done before, kept" in " ".join(lines) and fig() == full, lines


def test_a_resumed_sweep_marks_the_times_of_an_earlier_run(tmp_path, capsys):
    """A user sweeps ``iso`` over f = 1, 2 (8x8), then again over f = 1, 2, 4 into the same folder to add
    a rate. Before, results.json and results.csv listed the three renders alike: the times of f = 1 and 2
    were the first run's (read back from their records, measured perhaps under other load or threads),
    with nothing in the tables (only a progress line, "done before, kept") to tell them from the one
    render timed now, and the contact sheet captioned them as fresh. Now each record has ``kept``: true
    for f = 1 and 2, whose seconds equal the first run's to the digit, false for f = 4; the CSV has the
    column, and the contact sheet says "(earlier run)" beside a kept time."""
    import csv
    import json

    from rcq import cli

    out = tmp_path / "sw"
    base = ["sweep", "iso", "-D", "res=8", "-o", str(out), "-q", "--param"]
    assert cli.main(base + ["samples_per_voxel=1,2"]) == 0
    first = {r["name"]: r for r in json.load(open(out / "results.json", encoding="utf-8"))["records"]}
    assert all(r["kept"] is False for r in first.values())
    assert cli.main(base + ["samples_per_voxel=1,2,4"]) == 0
    recs = {r["name"]: r for r in json.load(open(out / "results.json", encoding="utf-8"))["records"]}
    rows = {r["samples_per_voxel"]: r for r in csv.DictReader(open(out / "results.csv", encoding="utf-8"))}
    for name, f in (("samples_per_voxel-1", "1"), ("samples_per_voxel-2", "2")):
        assert recs[name]["kept"] is True and recs[name]["seconds"] == first[name]["seconds"], recs[name]
        assert rows[f]["kept"] == "True" and float(rows[f]["seconds"]) == first[name]["seconds"]
    assert recs["samples_per_voxel-4"]["kept"] is False and rows["4"]["kept"] == "False"
    # the per-image record on disk is what that render wrote (no 'kept' of its own)
    assert "kept" not in json.load(open(out / "samples_per_voxel-4.json", encoding="utf-8"))


@pytest.fixture(scope="module")
def error_target_section(tmp_path_factory):
    """``rcq study --quick``'s section "an error target instead of a rate" (``Study.error_target``), run once
    for the two tests below (review318: each ran it, 20 to 22 s apiece at load ~18): each scene's loading
    moves ``time.perf_counter`` on by 1000 s (see the first test), and each figure's lines are kept as
    ``savefig`` is called (the second). Neither patch changes what the other reads: the clock moves the
    times, not the errors the lines are drawn at. -> (the section's results, the lines of each figure)."""
    import time

    import matplotlib.figure

    from rcq.analysis import study

    real, clock, ahead, drawn = study.load_scene, time.perf_counter, [0.0], []
    real_savefig = matplotlib.figure.Figure.savefig

    def slow(*args, **kwargs):
        ahead[0] += 1000.0
        return real(*args, **kwargs)

    def capture(fig, *args, **kwargs):
        drawn.append([(list(line.get_xdata()), line.get_label()) for ax in fig.axes for line in ax.get_lines()])
        return real_savefig(fig, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(time, "perf_counter", lambda: clock() + ahead[0])
        mp.setattr(study, "load_scene", slow)
        mp.setattr(matplotlib.figure.Figure, "savefig", capture)
        s = study.Study(str(tmp_path_factory.mktemp("st")), quick=True, progress=lambda line: None)
        s.error_target()
    return s.results["sections"]["error_target"], drawn


def test_the_studys_error_target_chart_times_frames_not_scene_loading(error_target_section):
    """``rcq study --quick``'s section "an error target instead of a rate" plots "seconds per frame"
    against the max error, uniform f against error_target. Each point's time ran from before the scene
    was loaded to after its first render: on this machine 0.24 to 0.27 s at every f from 0.5 to 8 (the
    scene's loading, 0.05 to 0.16 s, and tracing and compiling, about 0.08 s), where a frame takes 0.004
    s at f = 0.5 and 0.021 s at f = 8: the chart's uniform curve was flat, its times the overhead. Now the
    scene is loaded and rendered once before the timer, the frame timed is the second render (the chart
    and caption say "warm"; the first renders' times are kept in the numbers' first_s). Checked by making
    each scene's loading take 0.5 s longer: before, every point's time was over 0.5 s; now none is, and
    the errors stay those of the renders (the largest below 0.25 LSB for the target 0.25).
    The loading's extra time is the clock's, not a sleep: each load moves ``time.perf_counter`` on by
    1000 s (still monotonic), so a frame timed with its loading reads over 1000 s and a warm frame far
    less, however loaded the machine (a real 0.5 s sleep against a 0.5 s limit failed once at 0.518 s
    under a load of 10 to 15, review40). (The section's run: the error_target_section fixture's.)"""
    section, _ = error_target_section
    nums = section["numbers"]
    seconds = [t for _, t in nums["uniform"] + nums["adaptive"]]
    assert max(seconds) < 1000.0, seconds
    assert len(nums["first_s"]["uniform"]) == len(nums["rates"]) and len(nums["first_s"]["adaptive"]) == 3
    assert all(e <= t for (e, _), t in zip(nums["adaptive"], nums["targets_lsb"], strict=True))
    assert "warm" in section["images"][0][1]


def test_the_error_target_chart_draws_each_error_where_it_is(error_target_section):
    """The same chart drew every error as max(error, 1e-3) LSB: error_target's three points (quick run:
    8.4e-4, 2.1e-4 and 4.9e-5 LSB for the targets 4, 1 and 0.25) all sat at 1e-3, on one vertical line,
    the axis labelled "max error against f = 64 (LSB)". Now each point's x is its error as stored in the
    section's numbers (read here from the drawn lines); a zero error would sit a decade below the least.
    (The section's run and its figures' lines: the error_target_section fixture's.)"""
    section, drawn = error_target_section
    nums = section["numbers"]
    lines = dict((label, xs) for xs, label in drawn[-1])
    assert lines["uniform f"] == [e for e, _ in nums["uniform"]]
    assert lines["error_target"] == [e for e, _ in nums["adaptive"]], (lines, nums["adaptive"])
    assert min(e for e, _ in nums["adaptive"]) < 1e-3  # what the old clamp hid


def test_compare_on_a_luminance_alpha_film_measures_the_luminance(tmp_path):
    """``rcq compare`` on the absorb scene with ``<string name="pixel_format" value="luminance_alpha"/>``
    in its film (Y and Mitsuba's alpha, 1 wherever a ray was traced): its errors took ``[..., :3]``, Y
    *and* alpha, whose error is 0: volpath at 4 spp against raycast at f = 16 (16x16, seed 0) reported
    RMSE 0.0862 and PSNR 21.3 dB (the peak alpha's 1), where Y alone gives 0.122 and 16.6 dB (the RMSE
    sqrt(2) too small); the batches of the agreement test and the multiple-scattering means carried the
    alpha as well. Now compare's metrics, its batches and precision's images take the colour channels as
    sweep does (rcq.io.images.colour: Y of a one- or two-channel film), recomputed here from mi.render."""
    import math

    import mitsuba as mi

    import rcq
    import rcq.scenes
    from rcq.analysis.batches import render_batches
    from rcq.analysis.compare import metrics

    rcq.set_variant(mi.variant() or "llvm_ad_rgb")
    src = open(rcq.scenes.path("absorb.xml"), encoding="utf-8").read()
    xml = src.replace('<film type="hdrfilm">',
                      '<film type="hdrfilm"><string name="pixel_format" value="luminance_alpha"/>')
    assert xml != src
    path = tmp_path / "absorb.xml"  # beside the bundled one's data (its grid by an absolute path)
    path.write_text(xml.replace('value="data/absorb.vol', f'value="{rcq.scenes.path("data/absorb.vol")}'),
                    encoding="utf-8")
    scene = mi.load_file(str(path), res="16")
    vp = mi.load_dict({"type": "volpath", "max_depth": -1})
    rc = mi.load_dict({"type": "raycast", "samples_per_voxel": 16.0, "termination": 0.0})
    img = np.array(mi.render(scene, integrator=vp, spp=4, seed=0), np.float64)
    ref = np.array(mi.render(scene, integrator=rc, spp=4, seed=0), np.float64)
    assert img.shape[2] == 2 and np.all(img[..., 1] == 1) and np.all(ref[..., 1] == 1)
    d = img[..., 0] - ref[..., 0]
    rmse = math.sqrt(np.mean(d * d))
    m = metrics(img, ref)
    assert np.isclose(m["rmse"], rmse, rtol=1e-12), (m, rmse)
    assert np.isclose(m["psnr_db"], 10 * math.log10(ref[..., 0].max() ** 2 / rmse**2), rtol=1e-12)
    assert np.isclose(m["max_abs"], np.abs(d).max(), rtol=1e-12)
    batches = render_batches(scene, vp, batches=2, spp=4, seed0=0)
    assert batches.shape[-1] == 1 and np.array_equal(batches[0, ..., 0], img[..., 0])


def test_a_sweeps_warm_time_is_a_median_of_several_quick_renders(monkeypatch):
    """A user sweeps at 16^2, where one warm render takes a few milliseconds: its single time was mostly noise
    (review16 measured f = 4 faster than f = 0.5). Now quick renders are repeated, up to 5, until they took
    0.2 s in all, and the median is the warm time; one render of 1/3 s or more is timed once, as before (0.2 s
    until review165, which times three where the first of them takes under 1/3 s).
    Here the clock is the test's: renders of 10 ms with one outlier of 90 ms give the median 10 ms, not the
    outlier; renders of 0.4 s are rendered once after the first."""
    from rcq.analysis import sweep

    clock = {"t": 0.0}
    durations = []
    calls = []

    def fake_render(scene, spp=None, seed=0):
        calls.append(seed)
        clock["t"] += durations.pop(0)
        return np.zeros((2, 2, 3), np.float32)

    monkeypatch.setattr(sweep, "render", fake_render)
    monkeypatch.setattr(sweep.time, "perf_counter", lambda: clock["t"])
    durations[:] = [1.0, 0.090, 0.010, 0.010, 0.010, 0.010, 99.0]  # first, then five warm (0.13 s < 0.2)
    _, first, warm = sweep._render_twice(None, 1, 0)
    assert len(calls) == 6 and first == 1.0 and abs(warm - 0.010) < 1e-12
    calls.clear()
    durations[:] = [1.0, 0.4, 99.0]  # (review165: at least 3 warm renders where the first takes under 1/3 s)
    _, first, warm = sweep._render_twice(None, 1, 0)
    assert len(calls) == 2 and abs(warm - 0.4) < 1e-12
