"""rcq study --quick: every section, table row and image; figures drawn from results.json."""

import json
import os
import re

import matplotlib.image as mpimg
import numpy as np

from rcq import cli
from rcq.analysis import plots
from rcq.analysis.study import SECTIONS
from tests.test_precision_study import check_precision_results


def test_quick_study(tmp_path, capsys):
    """The quick study, killed (SIGKILL, as a batch system's hard limit does) after three sections and resumed:
    the resumed run keeps the three and its page, numbers and figures are checked below. (The killed run and
    the resume were a test of their own in test_hostile.py, which ran the whole quick study a second time.)"""
    from tests.test_hostile import _run_and_kill

    out = tmp_path / "study"
    argv = ["study", "-o", str(out), "--quick"]
    # the progress line of each finished section ends "[k/N]", N the number of sections
    assert _run_and_kill(argv, f"/{len(SECTIONS)}]", 3, tmp_path, timeout=170) == 3
    assert not (out / "index.html").exists()
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count("done before, kept") >= 3
    assert f"[{len(SECTIONS)}/{len(SECTIONS)}]" in printed  # progress, one line per experiment
    res = json.load(open(out / "results.json", encoding="utf-8"))
    page = open(out / "index.html", encoding="utf-8").read()
    # Every section, every claim row.
    assert list(res["sections"]) == list(SECTIONS)
    for key, sec in res["sections"].items():
        assert f"id='{key}'" in page
        for src, _ in sec["images"]:
            path = out / src
            assert path.is_file(), src
            img = mpimg.imread(path)
            assert img.std() > 0.02, f"{src} is blank"
    rows = re.findall(r"<tr class='claim'>", page)
    assert len(rows) == len(res["claims"]) >= 10
    for c in res["claims"]:
        assert c["report"].replace("'", "&#x27;") in page
        assert c["agree"] != "no", c
    # Report's topics all present.
    topics = " ".join(c["report"] for c in res["claims"])
    for words in ("f_max", "half the window width", "flickers", "16 buffer bits", "14 buffer bits",
                  "fog needs at least 12 bits", "Goss"):
        assert words in topics, words
    # The figures are drawn from the stored numbers: redraw two from
    # results.json alone and compare pixels with the written files.
    fl = res["sections"]["view"]["numbers"]["flicker"]
    plots.flicker_plot(fl, str(tmp_path / "flicker_again.png"))
    pi = res["sections"]["preintegration"]["numbers"]
    plots.rate_error_plot(pi["rates"], pi["rmse"], str(tmp_path / "pi_again.png"), seconds=pi["seconds"])
    plots.error_target_plot(res["sections"]["error_target"]["numbers"], str(tmp_path / "et_again.png"))
    for again, orig in (("flicker_again.png", "flicker.png"), ("pi_again.png", "preintegration.png"),
                        ("et_again.png", "error_target.png")):
        np.testing.assert_array_equal(mpimg.imread(tmp_path / again), mpimg.imread(out / orig))
    curves = res["sections"]["precision"]["numbers"]["fig10"]["curves"]
    plots.error_vs_bits_plot(curves, str(tmp_path / "fig10_again.png"))
    np.testing.assert_array_equal(mpimg.imread(tmp_path / "fig10_again.png"),
                                  mpimg.imread(out / "precision" / "fig10_error_vs_bits.png"))
    assert os.path.getsize(out / "index.html") > 2000
    # The precision section is run_precision on fog.xml, quick: its files and numbers (review317: checked here,
    # where tests/test_precision_study.py ran the same a second time)
    check_precision_results(out / "precision")

    # A rerun keeps every section (same keys) and the header still says how long they took.
    assert cli.main(["study", "-o", str(out), "--quick"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("done before, kept") == len(SECTIONS)
    again = json.load(open(out / "results.json", encoding="utf-8"))
    assert abs(again["seconds"] - sum(res["section_seconds"].values())) < 1e-6 and again["seconds"] > 5
    assert re.search(r"computed in [1-9]\d* s", open(out / "index.html", encoding="utf-8").read())
    # A checkpoint made by another rcq (its key differs) is redone, and the line says why.
    ckpt = out / ".sections" / "thin_window-quick.json"
    saved = json.load(open(ckpt, encoding="utf-8"))
    saved["key"]["rcq"] = "0.0.0-other"
    saved["section"]["numbers"]["pre_max"] = 123.0
    json.dump(saved, open(ckpt, "w", encoding="utf-8"))
    assert cli.main(["study", "-o", str(out), "--quick"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("done before, kept") == len(SECTIONS) - 1 and "redone: rcq changed" in printed
    res = json.load(open(out / "results.json", encoding="utf-8"))
    assert res["sections"]["thin_window"]["numbers"]["pre_max"] == 0.0
