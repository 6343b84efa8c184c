"""rcq sweep: images, differences, tables, contact sheet, progress, resume."""

import csv
import json
import os

import numpy as np

from rcq import cli, io
from tests.conftest import scene_path


def test_sweep_writes_everything_and_resumes(tmp_path, capsys):
    out = tmp_path / "sw"
    # (session 36: 2 x 2 renders at 12^2, not 3 x 2 at 24^2: each rate but the first still has its difference)
    argv = ["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel=1,2", "--param", "order=pre,post",
            "-D", "res=12", "-o", str(out)]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "[1/4]" in printed and "[4/4]" in printed  # progress, one line per render
    rec = json.load(open(out / "results.json", encoding="utf-8"))
    assert len(rec["records"]) == 4
    names = {r["name"] for r in rec["records"]}
    for name in names:
        assert (out / f"{name}.exr").is_file() and (out / f"{name}.png").is_file()
    # Differences between consecutive rates, same order; none for the first rate.
    diffs = [r for r in rec["records"] if r["diff_to"]]
    assert len(diffs) == 2
    for r in diffs:
        a = io.read_exr(str(out / f"{r['name']}.exr"))
        b = io.read_exr(str(out / f"{r['diff_to']}.exr"))
        assert abs(np.abs(a - b).max() - r["max_abs_diff"]) < 1e-6
        assert (out / f"diff_{r['name']}.png").is_file()
    rows = list(csv.DictReader(open(out / "results.csv", encoding="utf-8")))
    assert len(rows) == 4 and {"samples_per_voxel", "order", "seconds", "max_abs_diff"} <= set(rows[0])
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "contact_sheet.png")
    assert img.shape[0] > 200 and img.std() > 0.05  # a picture, not blank
    # Resume: a second run renders nothing again.
    stamp = os.path.getmtime(out / f"{diffs[0]['name']}.exr")
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.count("done before, kept") == 4
    assert os.path.getmtime(out / f"{diffs[0]['name']}.exr") == stamp


def test_sweep_rejects_bad_params(tmp_path, capsys):
    assert cli.main(["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel", "-o", str(tmp_path)]) == 2
    assert "name=v1,v2" in capsys.readouterr().err
    assert cli.main(["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel=100",
                     "-D", "res=8", "-o", str(tmp_path)]) == 2
    assert "'samples_per_voxel' must lie in [0.5, 64]" in capsys.readouterr().err


def test_sweep_errors_against_a_reference(tmp_path, capsys):
    out = tmp_path / "ref"
    argv = ["sweep", scene_path("iso.xml"), "--param", "order=post,preintegrated", "--param", "samples_per_voxel=1",
            "--reference", "samples_per_voxel=32", "--reference", "order=post", "-D", "res=12", "-o", str(out)]
    # (session 35: 12^2, not 24^2; measured there 0.0048 against 0.16)
    assert cli.main(argv) == 0
    rec = {r["config"]["order"]: r for r in json.load(open(out / "results.json", encoding="utf-8"))["records"]}
    assert (out / "reference.exr").is_file()
    assert rec["preintegrated"]["rmse_vs_reference"] < rec["post"]["rmse_vs_reference"]
