"""rcq compare, and the exact reference it rests on."""

import json

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from rcq.analysis.compare import time_to_reach
from rcq.march.exact import optical_depth_brute, optical_depth_exact
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene, no_figures, scene_path


def test_exact_optical_depth_against_brute_force(rng):
    shape = tuple(int(s) for s in rng.integers(1, 7, 3))
    while shape.count(1) == 2:  # a rotated line of voxels cannot be placed (rcq.volume.placement)
        shape = tuple(int(s) for s in rng.integers(1, 7, 3))
    data = rng.uniform(0, 2, shape).astype(np.float32)
    axis = rng.normal(size=3)  # rotate() needs a unit axis (see tests/volume/test_volume.py)
    T4 = mi.ScalarTransform4f().rotate((axis / np.linalg.norm(axis)).tolist(), float(rng.uniform(0, 90))) \
        .scale(rng.uniform(0.5, 1.5, 3).tolist())
    grid = find_grid(mi.load_dict(grid_scene(data, to_world=T4, scale=1.3)))
    o = rng.normal(size=(100, 3))  # (session 36: 100 rays, not 300: the bound is per ray, deterministic)
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (100, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    exact = optical_depth_exact(grid, o, d)
    brute = optical_depth_brute(grid, o, d, steps=20000)
    # Midpoint rule with 20000 steps over <= 4 units: error <= L dt^2 max|tau''| / 24
    # ~ 4 (2e-4)^2 * (2 * 1.3 * N^2 ~ 100) / 24 ~ 7e-7; the kinks at the
    # voxel-centre planes add O(dt^2) each.
    assert np.abs(exact - brute).max() < 1e-5
    assert exact.max() > 0.1  # the rays do cross the volume


def test_time_to_reach():
    pts = [(1.0, 0.1), (4.0, 0.05), (16.0, 0.025)]
    s, how = time_to_reach(pts, 0.05)
    assert how == "interpolated" and abs(s - 4.0) < 1e-9
    s, how = time_to_reach(pts, 0.0125)  # error ~ 1/sqrt(t): 4x the time per halving
    assert how.startswith("extrapolated") and abs(s - 64.0) < 1e-9


def test_compare_passes_and_catches_a_wrong_raycaster(tmp_path, capsys, monkeypatch):
    # (session 34) absorb.xml as a user writes it, a fixed film and no res default (_without_res): --res reaches
    # its film, as tests/test_compare.py::test_compare_reaches_the_film_of_a_scene_without_res checks (slow tier)
    scene = _without_res(tmp_path / "scene")
    out = tmp_path / "ok"
    assert cli.main(["compare", scene, "-o", str(out), "--quick", "--res", "24"]) == 0
    text = capsys.readouterr().out
    assert "PASS" in text and "time to RMSE 0.001" in text
    assert text.count("agreement raycast (") == 1, text  # the verdict's line once (review125)
    res = json.load(open(out / "compare.json", encoding="utf-8"))
    assert res["agreement"]["passed"]
    assert res["key"]["film"] == [24, 24] and res["key"]["defines"] == {}  # the film set directly
    assert res["key"]["files"]["data/absorb.vol"] != "missing"
    # volpath's offsets are reported, and a unit-size scene is far from the test's resolution
    assert "volpath's ray offsets" in text and "WARNING: volpath's ray offsets" not in text
    assert not res["offsets"]["warn"] and res["offsets"]["z_mean"] < 0.5
    assert res["reference_vs_exact"]["rmse"] < 1e-6
    for name in ("t_image.png", "speed_vs_error.png", "compare.csv"):
        assert (out / name).stat().st_size > 100
    # Deliberately wrong: no opacity correction at f = 4 (every sample gets a
    # whole voxel's opacity: four times the optical depth).
    bad = tmp_path / "bad"
    # (session 37) its speed rows two raycast and two volpath settings, not four and three (as
    # tests/test_review42.py's compares): the rows are the first compare's to check, this one's the FAIL
    from rcq.analysis import compare

    monkeypatch.setattr(compare, "F_SWEEP", (1.0, 2.0))
    monkeypatch.setattr(compare, "SPP_SWEEP", (4, 16))
    no_figures(monkeypatch)  # (its figures empty files: the first compare's are checked above)
    # (session 34) with -q, which keeps the verdict's line (review125: it was left out; the check moved here from
    # tests/test_review125.py::test_compare_quiet_keeps_the_verdicts_line, now in the slow tier)
    rc = cli.main(["compare", scene, "-o", str(bad), "--quick", "--res", "24", "-q",
                   "--raycast", "opacity_correction=false", "--raycast", "samples_per_voxel=4"])
    quiet = capsys.readouterr().out
    assert rc == 1 and "FAIL" in quiet, quiet
    assert quiet.count("agreement raycast (") == 1 and "p(pixel, Sidak)=" in quiet, quiet
    assert "termination=0.0" in quiet and "vs volpath (max_depth=" in quiet
    assert json.load(open(bad / "compare.json", encoding="utf-8"))["agreement"]["p_mean"] < 1e-6


def test_compare_refuses_what_volpath_cannot_render(tmp_path, capsys):
    assert cli.main(["compare", scene_path("demo.xml"), "-o", str(tmp_path), "--quick"]) == 2
    err = capsys.readouterr().err
    assert "volpath has no notion of" in err and "tf='none'" in err


# (review238: rayleigh and tabphase are taken now, by Mitsuba's own eval and sample; an sggx is not)
@pytest.mark.parametrize("kind", ["sggx"])
def test_unsupported_phase_function_is_refused(kind):
    from rcq.errors import SceneError
    from rcq.io.scene import render

    S = np.concatenate([np.ones((2, 2, 2, 3)), np.zeros((2, 2, 2, 3))], axis=3).astype(np.float32)
    phase = {"type": kind, "S": {"type": "gridvolume", "data": mi.TensorXf(S)}}
    # (a homogeneous medium: in a heterogeneous one an sggx's extinction depends on the direction, refused so)

    d = grid_scene(np.ones((4, 4, 4)), albedo=0.5)
    d["cube"]["interior"] = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.5, "phase": phase}
    d["sun"] = {"type": "directional", "direction": [0, 0, -1]}
    with pytest.raises(SceneError, match="'tabphase' and 'blendphase' phase functions, not SGGXPhaseFunction"):
        render(mi.load_dict(d))


def _without_res(folder, size=40):
    """absorb.xml as a user might write it: a fixed film size, no res default, its grid beside it."""
    import os
    import shutil

    text = open(scene_path("absorb.xml"), encoding="utf-8").read()
    text = text.replace('    <default name="res" value="64"/>\n', "").replace("$res", str(size))
    assert "res" not in [line.split('"')[1] for line in text.splitlines() if "<default" in line]
    os.makedirs(folder / "data", exist_ok=True)
    shutil.copy(scene_path("data/absorb.vol"), folder / "data" / "absorb.vol")
    (folder / "fixed.xml").write_text(text, encoding="utf-8")
    return str(folder / "fixed.xml")


# slow tier (session 34): the default run keeps --res reaching the film of a scene without res in
# tests/test_compare.py::test_compare_passes_and_catches_a_wrong_raycaster (the same scene, its compares)
@pytest.mark.slow
def test_compare_reaches_the_film_of_a_scene_without_res(tmp_path, capsys):
    scene = _without_res(tmp_path / "scene")
    out = tmp_path / "cmp"
    rc = cli.main(["compare", scene, "-o", str(out), "--quick", "--res", "16"])
    assert rc == 0, capsys.readouterr().err
    res = json.load(open(out / "compare.json", encoding="utf-8"))
    assert res["key"]["film"] == [16, 16] and res["key"]["defines"] == {}  # the film set directly
    assert res["key"]["files"]["data/absorb.vol"] != "missing"
    assert res["agreement"]["passed"]


# slow tier (session 34): the default run keeps the environment's share reported by compare in
# tests/test_review121.py::test_compare_takes_the_scenes_volpath_hide_emitters (a constant sky and a sun)
@pytest.mark.slow
def test_compare_reports_the_environments_share(tmp_path, capsys):
    """scatter.xml (albedo 0.8, a directional light) under a constant sky of 0.2: the issue's scene. At an
    8 x 8 film (16 x 16 before): the share is a ratio of the image's means over the same framing, which the
    film's size does not change (measured 11.746 % at 16^2, 11.747 % at 8^2; both PASS the agreement), and
    the compare took 45.7 s of CPU at 16^2 against 18.8 s at 8^2 (a loaded 2-core machine)."""
    import os
    import shutil

    text = open(scene_path("scatter.xml"), encoding="utf-8").read()
    text = text.replace("    <shape ", '    <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>\n'
                        "    <shape ", 1)
    os.makedirs(tmp_path / "data", exist_ok=True)
    shutil.copy(scene_path("data/absorb.vol"), tmp_path / "data" / "absorb.vol")
    (tmp_path / "sky.xml").write_text(text, encoding="utf-8")
    out = tmp_path / "cmp"
    rc = cli.main(["compare", str(tmp_path / "sky.xml"), "-o", str(out), "--quick", "--res", "8",
                   "--raycast", "env_samples=2"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    res = json.load(open(out / "compare.json", encoding="utf-8"))
    share = res["environment_scattering"]["share"]
    # without it the image is 2.2e-2 darker on a mean of 0.185 (BENCHMARKS.md): about 12 %
    assert 0.05 < share < 0.25, share
    assert "of the image's light" in printed and "environment's single scattering" in printed
