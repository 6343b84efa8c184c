"""Review 78: follow-ups to ``rcq compare`` (review73): a way past its dense-medium refusal and a cheaper
volpath, a warning before ``rcq render`` starts volpath on a dense medium, a way to compare the media of a
scene with a backdrop, and its report's lines said once."""

import os
import subprocess
import sys
import time

import pytest

import rcq.scenes
from rcq.errors import OptionError


def _absorb(tmp_path):
    """The bundled absorb.xml copied into tmp_path (its grid by absolute path)."""
    with open(rcq.scenes.path("absorb.xml"), encoding="utf-8") as fh:
        text = fh.read()
    data = os.path.join(os.path.dirname(rcq.scenes.path("absorb.xml")), "data", "absorb.vol")
    path = tmp_path / "absorb.xml"
    path.write_text(text.replace("data/absorb.vol", data), encoding="utf-8")
    return str(path)


def _rcq(args, cwd, timeout=60):
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "rcq", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)
    return proc, time.monotonic() - t0


# ---------------------------------------------------------------------------------------------------------
# 1. compare's dense-medium refusal: a way past it, and a cheaper volpath


def test_dense_refusal_names_its_override_and_the_cheaper_volpath(tmp_path):
    """A user compares absorb.xml at scale 3e4 (``rcq compare absorb.xml -D scale=3e4 --quick --res 8``):
    volpath's expected null collisions are 1.36e3 a path (mean over the medium's pixels), over the limit of
    1000, in compare's 596 paths a pixel. Before: refused, with no flag to run anyway nor one to lower volpath's
    596 paths. Now the refusal names ``--allow-slow-volpath`` and ``--volpath-spp N`` (1: 6 batches of 1 spp,
    the speed rows' 1 and the unlimited-depth render's 2: 9 paths a pixel), and with both the compare runs
    (about 5 s at 8x8) and PASSes, saying it ran on the estimate."""
    scene = _absorb(tmp_path)
    out = tmp_path / "out"
    proc, _ = _rcq(["compare", scene, "-o", str(out), "-D", "scale=3e4", "--quick", "--res", "8"], tmp_path)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    err = proc.stderr
    assert "1.36e+03 null collisions a path" in err, err
    assert "--allow-slow-volpath" in err and "--volpath-spp" in err and "9 paths a pixel" in err, err
    assert not out.exists()
    proc, took = _rcq(["compare", scene, "-o", str(out), "-D", "scale=3e4", "--quick", "--res", "8",
                       "--volpath-spp", "1", "--allow-slow-volpath"], tmp_path)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    text = proc.stdout + proc.stderr
    assert "in compare's 9 paths a pixel" in text and "as --allow-slow-volpath asks" in text, text[-3000:]
    assert "volpath 6 x 1 spp" in text and "volpath  spp=1 " in text, text[-3000:]
    assert "volpath  spp=4 " not in text  # the speed rows' spp stop at --volpath-spp
    assert os.path.isfile(out / "compare.json")


def test_volpath_spp_counts_and_validation(tmp_path):
    """The paths a pixel compare's volpath traces, by hand: --quick's 6 batches x 64 spp + the speed rows' 4 + 16
    + 64 + the unlimited-depth render's 2 x 64 = 596 (as review73 had it); with --volpath-spp 1: 6 + 1 + 2 = 9;
    with 16: 96 + (4 + 16) + 32 = 148; without --quick, 300: 8 x 300 + (4 + 16 + 64 + 256 + 300) + 4 x 300 =
    4240. A --volpath-spp of 0, -3 or 1.5 is a usage error naming the flag (before: "unrecognized arguments");
    run_compare's volpath_spp of 0, True or 2.0 an OptionError naming it, before anything is loaded."""
    from rcq.analysis.compare import run_compare, volpath_paths

    assert volpath_paths(True) == 596
    assert volpath_paths(True, 1) == 9
    assert volpath_paths(True, 16) == 148
    assert volpath_paths(False, 300) == 4240
    for bad in ("0", "-3", "1.5"):
        proc, _ = _rcq(["compare", "absorb", "-o", str(tmp_path / "o"), "--volpath-spp", bad], tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert "--volpath-spp" in proc.stderr and "positive integer" in proc.stderr, proc.stderr
        assert "unrecognized" not in proc.stderr
    for bad in (0, True, 2.0):
        with pytest.raises(OptionError, match=r"volpath_spp \(--volpath-spp\) must be a whole number"):
            run_compare(str(tmp_path / "missing.xml"), str(tmp_path / "o"), volpath_spp=bad)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------------------
# 4. compare's report: each line once


@pytest.mark.parametrize("quiet", [False, True])
def test_compare_says_each_report_line_once(tmp_path, quiet):
    """``rcq compare absorb --quick --res 8`` (about 6 s). Before: the offsets' line, the coverage line
    ("errors: RMSE, max, PSNR and FLIP over the whole 8x8 frame ...") and the volpath rows' reference line came
    twice each, once as progress (stderr) and once under the table (stdout). Now once each; with --quiet (no
    progress) once each, under the table."""
    args = ["compare", "absorb", "-o", str(tmp_path / "o"), "--quick", "--res", "8"] + (["-q"] if quiet else [])
    proc, _ = _rcq(args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout + proc.stderr
    for line in ("volpath's ray offsets at null interfaces", "errors: RMSE, max, PSNR and FLIP over the whole 8x8",
                 "volpath rows' reference: raycast f=16"):
        assert text.count(line) == 1, (line, text)
        if quiet:
            assert line in proc.stdout
    assert text.count("method   setting") == 1
