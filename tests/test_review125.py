"""review125: the README read top to bottom by a new user, every command run (see the branch's report)."""

import json

import pytest

from rcq import cli
from rcq.analysis import distribute, study


class _InlineExecutor:
    """A stand-in for a Dask cluster: each task run in this process, one after another (what matters here is
    only that the sections go through the --workers path, whose times are summed)."""

    def __init__(self, workers=None, scheduler=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def close(self, exc=None):
        pass

    def run(self, fn, specs):
        for i, spec in enumerate(specs):
            yield i, fn(spec)


def _section_taking(seconds):
    """run_section's stand-in: a section with no figures that says it took ``seconds`` on its worker."""
    def run_section(spec):
        return {"section": {"title": spec["name"], "text": "", "images": [], "numbers": {}},
                "claims": [], "seconds": seconds, "files": {}}
    return run_section


def test_study_on_workers_does_not_say_sections_were_kept_when_none_were(tmp_path, monkeypatch, capsys):
    """``rcq study -o out/study2 --quick --workers 2`` into a fresh folder (the README's "Past one process"):
    its sections run side by side, so their times summed exceed the run's wall time. Measured in review125
    under load: the last line said "12 claims, 0 not reproduced; 94 s" for a run of 58 s by the clock, and
    index.html "computed in 94 s (this run 56 s; sections finished before were kept)", though no section had
    been kept (the folder was new). Now both say the sections ran side by side on Dask workers, with this run's
    seconds, and results.json records ``kept_sections`` (none) and ``side_by_side``. Here each of the 10
    sections says it took 10 s on its (stand-in) worker, so their sum is 100 s in a run of well under 1 s;
    a rerun keeps every section and says so, naming how many."""
    monkeypatch.setattr(distribute, "Started", _InlineExecutor)
    monkeypatch.setattr(study, "run_section", _section_taking(10.0))
    out = tmp_path / "study"
    assert cli.main(["study", "-o", str(out), "--quick", "--workers", "2", "-q"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    page = (out / "index.html").read_text(encoding="utf-8")
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    n = len(study.SECTIONS)
    for said in (last, page):
        assert "kept" not in said, said
        assert "side by side on Dask workers" in said
    assert f"{10 * n} s of the sections' time (this run " in last
    assert res["seconds"] == pytest.approx(10.0 * n) and res["this_run_seconds"] < 10
    assert res["kept_sections"] == [] and res["side_by_side"] is True
    # the same command again: every section kept (its checkpoint's 10 s), none run
    assert cli.main(["study", "-o", str(out), "--quick", "--workers", "2", "-q"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert res["kept_sections"] == list(study.SECTIONS) and res["side_by_side"] is False
    assert f"{n} sections finished before kept" in last and "side by side" not in last


def test_study_time_said_for_a_serial_run_and_an_old_results_json():
    """The page's time for the other cases: a serial fresh run whose wall time is its sections' (54 s, as the
    README's quick study printed "54 s") says that alone; one whose page and loading took 2 s more than its
    sections says the run's 56 s (before: "54 s (this run 56 s; sections finished before were kept)", none
    kept); a results.json written before review125 (no ``kept_sections``) keeps its old reading."""
    assert study.time_said({"seconds": 54.2, "this_run_seconds": 54.5, "kept_sections": [],
                            "side_by_side": False}) == "54 s"
    assert study.time_said({"seconds": 54.2, "this_run_seconds": 56.3, "kept_sections": [],
                            "side_by_side": False}) == "56 s"
    assert study.time_said({"seconds": 94.0, "this_run_seconds": 10.0}) == \
        "94 s of the sections' time (this run 10 s: sections finished before were kept)"
    assert study.time_said({"seconds": 94.0, "this_run_seconds": 10.0, "kept_sections": ["fit"],
                            "side_by_side": True}) == \
        ("94 s of the sections' time (this run 10 s: 1 section finished before kept, counted at the time it "
         "took then; the sections ran side by side on Dask workers, each counted whole)")


def test_sweep_quiet_still_says_its_findings(tmp_path, capsys):
    """``rcq sweep ... -q``: the README says -q "turns bars and per-step lines off"; a parameter whose values
    all gave the same image "is said in a `note:` line", a swept volpath scene with ``--integrator raycast``
    says that raycast renders in its place, and an earlier sweep's files moved into ``earlier/`` are "said in
    a line". Before review125, -q silenced all three (they went through the progress lines): a scripted
    ``rcq sweep iso --param f=1,2 --param termination=0.001,0.0010001 -D res=8 -q`` printed only
    "4 renders -> ...", the finding left in results.json alone. Now they are printed under -q too, while the
    per-render lines ("[1/4] ...") stay off."""
    out = tmp_path / "sweep"
    assert cli.main(["sweep", "iso", "--param", "f=1,2", "--param", "termination=0.001,0.0010001",
                     "-D", "res=4", "-o", str(out), "-q"]) == 0  # (session 35: 4^2, not 8^2, each sweep)
    printed = capsys.readouterr().out
    assert "note: --param termination: its 2 values gave the same image" in printed, printed
    assert "[1/4]" not in printed
    assert "termination" in json.loads((out / "results.json").read_text(encoding="utf-8"))["no_effect"]
    # another sweep into the same folder: the first's images and tables go to earlier/, said so
    assert cli.main(["sweep", "iso", "--param", "f=4", "-D", "res=4", "-o", str(out), "-q"]) == 0
    printed = capsys.readouterr().out
    assert "an earlier sweep's files in" in printed and "moved to" in printed, printed
    assert (out / "earlier").is_dir()
    # a volpath scene swept with raycast in place of its integrator
    assert cli.main(["sweep", "scatter", "--integrator", "raycast", "--param", "samples_per_voxel=1,2",
                     "-D", "res=4", "-o", str(tmp_path / "sc"), "-q"]) == 0
    printed = capsys.readouterr().out
    assert "--integrator raycast: rendering with raycast" in printed and "volpath" in printed, printed


def test_readme_bits_example_prints_the_bits_derived_by_hand(capsys):
    """The README's ``rcq bits --epsilon 0.00390625 --samples-per-voxel 4`` (no test ran it as written). By
    hand, with eps = 2^-8 and f = 4 samples per voxel, the corrected opacity is alpha' = 1 - (1 - eps)^(1/f):
    - the faintest, eps: alpha' = 1 - (1 - 2^-8)^(1/4) = 9.77996e-4, just above 2^-10 = 9.765625e-4 and below
      2^-9, so truncation keeps it nonzero from 10 bits (alpha' >= 2^-N) and rounding to nearest from 9
      (alpha' >= 2^-(N+1), half an LSB);
    - the densest, 1 - eps: alpha' = 1 - eps^(1/4) = 1 - 2^-2, its transmittance t = 0.25 exactly, which the
      module keeps (rcq.optics.precision.bits_subsampling): truncation needs t 2^N >= 1, N = 2, and nearest
      t 2^N > 1/2, N = 2 as well (with N = 1, t 2^N = 1/2 is a tie: alpha' = 0.75 rounds half up to 1).
    Each number below is those, printed as the README's command prints them, exit status 0."""
    assert cli.main(["bits", "--epsilon", "0.00390625", "--samples-per-voxel", "4"]) == 0
    out = capsys.readouterr().out
    faint = 1 - (1 - 2.0 ** -8) ** 0.25
    assert 2.0 ** -10 <= faint < 2.0 ** -9 and f"{faint:.6g}" == "0.000977996"
    assert "epsilon = 0.00390625, f = 4 samples per voxel" in out
    assert ("truncate: opacity 0.00390625 -> alpha' = 0.000977996 stays nonzero with 10 bits; opacity "
            "1 - 0.00390625 -> alpha' = 1 - 0.25 stays below 1 with 2 bits") in out
    assert ("nearest : opacity 0.00390625 -> alpha' = 0.000977996 stays nonzero with 9 bits; opacity "
            "1 - 0.00390625 -> alpha' = 1 - 0.25 stays below 1 with 2 bits") in out
    assert "supersampling: the report's rule (truncation) needs 10 bits" in out


def test_study_fit_section_counts_its_renders_for_the_log_line(tmp_path, monkeypatch):
    """``rcq study -o out/studyfull > full.log 2> full.err`` (stderr a log): a section still running after 20 s
    gets a line saying how many renders it has done. Measured in review125 under load, the fit section said
    "rcq: [10/10] fit: 0 renders, 20 s (working on the next)" and "... 0 renders, 40 s ..." while it fitted (its
    renders go through mi.render with the traversed parameters, which rcq.io.scene.render's hooks did not see).
    Now the section counts its renders as the others do: the quick study's fit renders 2 views' targets, then
    both views in each of its 30 iterations, 2 + 30 x 2 = 62 (before: 0). (Session 37: the section asks fit_tf for
    its 30 iterations, asserted, and is given 3, for the default run's time, 3.1 s cold: 2 + 3 x 2 = 8 renders, each
    iteration counted as before.)"""
    from rcq.analysis import fit
    from rcq.io import scene as scene_io

    asked, real = [], fit.fit_tf

    def three(*a, iterations, **k):
        asked.append(iterations)
        return real(*a, iterations=3, **k)

    monkeypatch.setattr(fit, "fit_tf", three)
    calls = []
    hook = lambda: calls.append(1)  # noqa: E731 (what a section's bar steps by: rcq.analysis.progress.counting)
    scene_io.RENDER_HOOKS.append(hook)
    try:
        study.Study(str(tmp_path), quick=True, progress=lambda line: None).fit()
    finally:
        scene_io.RENDER_HOOKS.remove(hook)
    assert asked == [30]
    assert sum(calls) == 2 + 3 * 2


# slow tier (session 34): the default run keeps the verdict's line under -q, and once without it, in
# tests/test_compare.py::test_compare_passes_and_catches_a_wrong_raycaster
@pytest.mark.slow
def test_compare_quiet_keeps_the_verdicts_line(tmp_path, capsys):
    """``rcq compare absorb -o DIR --quick --res 16 -q``: -q turns off progress lines, and since review78 the
    report's notes (the offsets, the coverage, the volpath rows' reference) are printed with the table instead.
    The agreement's own line was not among them: before review125 -q printed "PASS: raycast and volpath agree"
    without the line that says what was tested and how ("agreement raycast (samples_per_voxel=16.0,
    termination=0.0) vs volpath (max_depth=-1, ...): agree: p(pixel, Sidak)=..., max|t|=... over N values"),
    nor the NOTEs of pixels left out or the share of multiple scattering. Now those lines (the run's
    ``findings``, also in compare.json) come with the notes under -q, and once without it."""
    out = tmp_path / "cmp"
    argv = ["compare", "absorb", "-o", str(out), "--quick", "--res", "16"]
    assert cli.main(argv + ["-q"]) == 0
    quiet = capsys.readouterr().out
    assert quiet.count("agreement raycast (") == 1 and "agree: p(pixel, Sidak)=" in quiet, quiet
    assert "termination=0.0" in quiet and "vs volpath (max_depth=" in quiet
    saved = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert any(line.startswith("agreement raycast (") for line in saved["findings"])
    assert cli.main(argv) == 0
    loud = capsys.readouterr().out
    assert loud.count("agreement raycast (") == 1, loud
