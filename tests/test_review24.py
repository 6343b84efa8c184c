r"""The report commands (``rcq compare``, ``rcq sweep``, ...) on scenes written the way Mitsuba users write
them: a ``homogeneous`` medium, no rcq ``<default>`` names, an integrator that is already ``volpath``, a
volume small in the frame, a film that is not square. Each test's docstring says what the user did, what
happened before and what happens now, with the numbers measured."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from rcq import cli
from tests.conftest import no_figures

SLAB = """<scene version="3.0.0">
    <integrator type="{integrator}"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, {distance}" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{width}"/><integer name="height" value="{height}"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1.0, 1.0, 1.0"/></emitter>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="homogeneous" name="interior">
            <rgb name="albedo" value="0, 0, 0"/>
            <rgb name="sigma_t" value="0.5, 0.5, 0.5"/>
        </medium>
    </shape>
</scene>
"""
#: the slab as a scattering medium (albedo 0.5, sigma_t 1): the user's scene of several tests below
SCATTERING_SLAB = SLAB.replace('<rgb name="albedo" value="0, 0, 0"/>', '<float name="albedo" value="0.5"/>').replace(
    '<rgb name="sigma_t" value="0.5, 0.5, 0.5"/>', '<float name="sigma_t" value="1"/>')



def _slab(tmp_path, integrator="volpath", distance=12, width=64, height=48):
    path = tmp_path / "slab.xml"
    path.write_text(SLAB.format(integrator=integrator, distance=distance, width=width, height=height),
                    encoding="utf-8")
    return str(path)



def _strict_json(out):
    """compare.json read strictly (``Infinity``/``NaN`` refused, as JavaScript's JSON.parse does), its raycast
    rows exact (RMSE 0, PSNR null) and its volpath rows' PSNR a number; the record returned."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    res = json.loads((out / "compare.json").read_text(encoding="utf-8"), parse_constant=refuse)
    raycast = [r for r in res["rows"] if r["method"] == "raycast"]
    assert raycast and all(r["rmse"] == 0 and r["psnr_db"] is None for r in raycast)
    assert all(isinstance(r["psnr_db"], float) for r in res["rows"] if r["method"] == "volpath")
    return res

def test_compare_says_how_much_of_the_frame_the_medium_covers(tmp_path, capsys, monkeypatch):
    """A user's scene: an absorbing homogeneous cube (sigma_t 0.5, side 2) 12 units from the camera, a
    constant environment, ``<integrator type="volpath">``, no rcq defaults. ``rcq compare slab.xml
    --quick``. Before: volpath's RMSE at 64 spp was reported as 1.47e-2 and its time to RMSE 1e-3 as 1.2e3
    times raycast's, averaged over the whole 48x48 frame, of which the cube covers 144 pixels (6.2 %):
    the other 94 % are the background, exactly the same in both, error 0, which the report did not say.
    Now the report says the share (144 of 2304 pixels, 6.2 %) and gives RMSE(med), over the medium's pixels
    alone: 5.89e-2 at 64 spp (4x the frame's: 1/sqrt(0.062)), and the time to RMSE 1e-3 over them (ratio
    1.9e4); compare.csv and compare.json carry the same numbers.

    (session 35) And compare.json is strict JSON where raycast matches its reference exactly (the check of
    test_compare_json_is_json_where_raycast_matches_its_reference_exactly below, on this run of the same scene:
    its raycast rows' RMSE 0, PSNR null, not ``Infinity``); and (review68's check, on this run) the scene typed as
    a path relative to the working folder ("slab.xml") is recorded in compare.json by its real, absolute path."""
    out = tmp_path / "out"
    # --res 64: the slab's own 64x48 film (--res keeps the film's aspect ratio since review27; at the default
    # 48, 48x36, the agreement fails at one pixel: see review27's report)
    _slab(tmp_path)
    monkeypatch.chdir(tmp_path)
    no_figures(monkeypatch)
    assert cli.main(["compare", "slab.xml", "-o", str(out), "--quick", "-q", "--res", "64"]) == 0
    text = capsys.readouterr().out
    res = _strict_json(out)
    assert os.path.isabs(res["scene"]) and res["scene"] == os.path.realpath(tmp_path / "slab.xml"), res["scene"]
    cov = res["medium_pixels"]
    assert cov["of"] == 64 * 48 and 0.03 < cov["share"] < 0.12
    assert f"the medium covers {cov['pixels']} of its {cov['of']} pixels" in text
    with open(out / "compare.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for row, r in zip(rows, res["rows"], strict=True):
        assert float(row["rmse_medium"]) == r["rmse_medium"]
        if r["method"] == "volpath":  # the frame's RMSE is the medium's diluted by sqrt(share)
            assert r["rmse"] > 0
            assert abs(r["rmse_medium"] * np.sqrt(cov["share"]) / r["rmse"] - 1) < 1e-6
            assert f"{r['rmse_medium']:.2e}" in text
    assert "time to RMSE 0.001 over the medium's pixels" in text
    assert not res["raycast_monte_carlo"] and "Monte Carlo noise" not in text
    assert res["time_to_rmse_medium"]["0.001"]["ratio"] > 3 * res["time_to_rmse"]["0.001"]["ratio"]


def test_time_to_rmse_extrapolates_from_the_highest_setting_and_raycast_by_its_f():
    """``rcq compare sph.xml --quick --res 32``: a user's scattering homogeneous sphere (albedo 0.8, a point
    light). raycast's rows over the medium's pixels: f = 0.5, 1, 2, 4 took 0.040, 0.034, 0.031, 0.030 s
    (small images: timings are noise) with RMSE 5.64e-3, 5.64e-3, 2.89e-3, 1.00e-3. Before, the time to
    RMSE 1e-3 was extrapolated from the slowest point, f = 0.5, as Monte Carlo: 0.040 * 5.64^2 = 1.27 s,
    and the report said volpath reaches 1e-3 in a fifth of raycast's time (ratio 0.21). The full compare
    measures f = 8 at 0.037 s, RMSE 3.05e-4: raycast is there already at f = 4 to 8. Now raycast's error
    is extrapolated by its f (error ~ f^-1.5 from f = 2, 4: f = 4.0, 0.030 s), volpath's from its highest
    spp as 1/sqrt(spp); the ratio came out 9.4."""
    from rcq.analysis.compare import time_to_reach

    pts = [(0.040, 5.64e-3), (0.034, 5.64e-3), (0.031, 2.89e-3), (0.030, 1.004e-3)]
    s, how = time_to_reach(pts, 1e-3, rates=[0.5, 1, 2, 4], monte_carlo=False)
    assert 0.030 < s < 0.032 and "f^-1.5" in how, (s, how)
    s, how = time_to_reach(pts[:3] + [(0.030, 1.6e-3)], 1e-4, rates=[0.5, 1, 2, 4], monte_carlo=False)
    # error 2.89e-3 -> 1.6e-3 from f = 2 to 4: p = 0.85, f = 4 * 16^(1/0.85) = 104, time 0.030 * 104 / 4
    assert abs(s - 0.030 * 16 ** (1 / (np.log(2.89 / 1.6) / np.log(2)))) < 1e-9, (s, how)
    s, how = time_to_reach(pts[:3] + [(0.030, 3e-3)], 1e-3, rates=[0.5, 1, 2, 4], monte_carlo=False)
    assert s == float("inf") and how.startswith("not reached"), (s, how)
    # volpath: from the highest spp (16: 0.020 s, 2e-3), not the slowest point (spp 4 at 0.025 s, 8e-3)
    s, how = time_to_reach([(0.025, 8e-3), (0.020, 2e-3)], 1e-3, rates=[4, 16])
    assert abs(s - 0.020 * 4) < 1e-12 and "1/sqrt" in how, (s, how)


def test_compare_says_raycasts_rows_are_monte_carlo_with_environment_scattering(tmp_path, capsys, monkeypatch):
    """A user's scene: two homogeneous cubes in an ``envmap``, one absorbing (sigma_t 0.6), one scattering
    (albedo 0.5, sigma_t 1), ``<integrator type="path">``. ``rcq compare two.xml --quick --res 32``.
    raycast's rows (4 spp against raycast f = 64 at 4 spp) then hold the Monte Carlo noise of the
    environment's single scattering (env_samples = 1): f = 2, 4, 16 gave RMSE 1.07e-2, 8.2e-3, 4.8e-3 against
    f = 64; with env_samples = 0 all three are 2.8e-9 (the media are homogeneous: exact). Before, the
    report presented these as raycast's discretisation error, and (after the fix before this one) its
    time to RMSE 1e-3 was extrapolated by f as error ~ f^-0.39: f = 855, 3.3 s. Now it says the rows are
    Monte Carlo noise and extrapolates them as 1/sqrt(time): 2.4 s, volpath 21 s, ratio 8.7. The
    absorption-only slab (no sampled scattering) keeps the f law."""
    xml = SCATTERING_SLAB
    path = tmp_path / "scatter.xml"
    path.write_text(xml.format(integrator="path", distance=6, width=16, height=16), encoding="utf-8")
    out = tmp_path / "out"
    import warnings

    no_figures(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # samples_per_voxel too low for a homogeneous medium's scattering
        # (session 35: --res 8, 16 before: raycast's rows then 1.7e-2 to 2.8e-2, the noise still 17 times the
        # 1e-3 below; 7.4 -> 5.6 s warm at load 8)
        assert cli.main(["compare", str(path), "-o", str(out), "--quick", "-q", "--res", "8"]) == 0
    text = capsys.readouterr().out
    res = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert res["raycast_monte_carlo"] and "raycast's rows hold the Monte Carlo noise" in text
    raycast = [r["rmse"] for r in res["rows"] if r["method"] == "raycast"]
    assert max(raycast) > 1e-3  # the noise: an exact homogeneous absorber alone would give ~1e-9
    for entry in (*res["time_to_rmse"].values(), *res["time_to_rmse_medium"].values()):
        seconds, how = entry["raycast"]
        assert how in ("measured", "interpolated") or "1/sqrt" in how, how


def test_precision_gives_its_mean_errors_over_the_medium_too(tmp_path, capsys, monkeypatch):
    """``rcq precision fog --quick``: the fog tunnel covers 900 of the 64x64 frame's 4096 pixels (22 %).
    Before, every mean error was over the whole frame, the background's zeros included, without saying
    so: thin fog (1e-4) stored in 8 bits linear had a mean error of 0.25 LSB, sqrt 0.10, 16 bits 0.02.
    Now it says the share and gives the means over the medium's pixels too: 1.15, 0.44, 0.08 LSB (in
    sqrt.csv, fig10.csv and precision.json as mean_lsb_medium, and printed)."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    out = tmp_path / "p"
    assert cli.main(["precision", "fog", "-o", str(out), "--quick"]) == 0
    text = capsys.readouterr().out
    res = json.loads((out / "precision.json").read_text(encoding="utf-8"))
    share = res["medium_pixels"]["share"]
    assert 0.15 < share < 0.3 and f"{res['medium_pixels']['pixels']} of its 4096 pixels" in text
    with open(out / "sqrt.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["storage"] for r in rows] == ["linear 8 bits", "sqrt 8 bits", "linear 16 bits"]
    for row, r in zip(rows, res["sqrt"]["rows"], strict=True):
        mean, medium = float(row["mean_lsb"]), float(row["mean_lsb_medium"])
        assert medium == r[3] and medium > 3 * mean
        assert abs(mean - medium * share) < 1e-9 * max(mean, 1e-12) + 1e-12  # the background's error is 0
        assert f"({medium:.2f} medium)" in text
    for s in res["fig12_13"]:
        assert abs(s["mean_lsb"] - s["mean_lsb_medium"] * share) <= 1e-9 + 1e-9 * s["mean_lsb"]


# slow tier (session 35): the default run keeps compare.json strict JSON where raycast is exact (PSNR null) in
# tests/test_review24.py::test_compare_says_how_much_of_the_frame_the_medium_covers (the same scene at --res 64)
@pytest.mark.slow
def test_compare_json_is_json_where_raycast_matches_its_reference_exactly(tmp_path):
    """``rcq compare slab.xml --quick`` on the user's absorbing homogeneous cube: raycast is exact at every
    f, so its rows' PSNR is infinite. Before, compare.json held ``"psnr_db": Infinity`` (4 times), which is
    not JSON: JavaScript's JSON.parse (node) refused the file at line 66, as strict readers do. Now
    non-finite numbers are written as null (the printed table still says inf)."""
    out = tmp_path / "out"
    assert cli.main(["compare", _slab(tmp_path), "-o", str(out), "--quick", "-q", "--res", "24"]) == 0
    _strict_json(out)


def test_compare_checks_the_scenes_own_raycast_options(tmp_path, capsys, monkeypatch):
    """A user's absorb scene whose XML sets ``<integrator type="raycast"><boolean name="opacity_correction"
    value="false"/><float name="samples_per_voxel" value="4"/></integrator>`` (the README's wrong ray caster,
    written into the scene). ``rcq compare mine.xml --quick --res 24``: before, PASS (exit 0): the agreement
    rendered a default raycast at f = 16 and the scene's options were dropped without a word; the same
    options given as ``--raycast`` fail. Now the scene's options are checked, and named: FAIL, exit 1,
    p(pixel) 4.9e-17. A scene that sets only samples_per_voxel = 1 still agrees (p(pixel) 0.52).

    (Session 37: with ``data_format="uint8"`` too, the check of test_compares_speed_rows_render_the_scenes_own_raycast
    (slow) on this run: the speed rows and their reference are the scene's raycast, said so; the reference against
    exact float64 RMSE 0.41 here, where raycast's defaults at f = 64, the rows' before, give 4.1e-8; the volpath
    rows keep the default raycast at f = 16 as their reference.)"""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import shutil

    from tests.conftest import scene_path

    (tmp_path / "data").mkdir()
    shutil.copy(scene_path("data/absorb.vol"), tmp_path / "data" / "absorb.vol")
    text = open(scene_path("absorb.xml"), encoding="utf-8").read()
    own = ('<integrator type="raycast" id="integrator"><boolean name="opacity_correction" value="false"/>'
           '<float name="samples_per_voxel" value="4"/><string name="data_format" value="uint8"/></integrator>')
    assert '<integrator type="$integrator" id="integrator"/>' in text
    (tmp_path / "mine.xml").write_text(text.replace('<integrator type="$integrator" id="integrator"/>', own),
                                       encoding="utf-8")
    out = tmp_path / "out"
    assert cli.main(["compare", str(tmp_path / "mine.xml"), "-o", str(out), "--quick", "--res", "24"]) == 1
    text_out = capsys.readouterr().out
    assert "opacity_correction=False" in text_out and "samples_per_voxel=4.0" in text_out, text_out
    assert "from the scene" in text_out
    res = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert res["scene_raycast_options"] == {"opacity_correction": False, "samples_per_voxel": 4.0,
                                            "data_format": "uint8"}
    assert not res["agreement"]["passed"]
    # the speed rows: the scene's raycast at each f, said so, and their reference the scene's at f = 64
    (rows_line,) = [line for line in text_out.splitlines() if line.startswith("raycast's rows: the scene's options (")]
    assert "data_format='uint8'" in rows_line and "opacity_correction=False" in rows_line, rows_line
    assert res["reference_vs_exact"]["rmse"] > 1e-4  # raycast's defaults at f = 64: 4.1e-8
    volpath = [r for r in res["rows"] if r["method"] == "volpath"]
    assert volpath and all(r["rmse"] > 1e-3 for r in volpath)


TWO_MEDIA = """<scene version="3.0.0">
    <integrator type="volpath"/>
    <sensor type="orthographic">
        <transform name="to_world"><scale value="0.012, 0.012, 1"/>
            <lookat origin="0.5, 0.5, 3" target="0.5, 0.5, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1, 1, 1"/></emitter>
    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world"><scale value="0.01"/><translate x="0.5" y="0.5"/></transform>
        <medium type="homogeneous" name="interior"><float name="albedo" value="0"/>
            <float name="sigma_t" value="50"/></medium>
    </shape>
    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world"><translate x="-3"/></transform>
        <medium type="homogeneous" name="interior"><float name="albedo" value="0"/>
            <float name="sigma_t" value="0.5"/></medium>
    </shape>
</scene>
"""


def test_compare_predicts_volpaths_offsets_for_every_medium(tmp_path, capsys, monkeypatch):
    """A user's scene of two media: a tiny dense cube (half-size 0.01, sigma_t 50), which fills the
    orthographic view, and a unit cube out of view, which Mitsuba lists first. ``rcq compare two.xml
    --quick --res 16``. Before, volpath's offsets were predicted for the first medium alone: image-mean
    bias +0.00e+00 and no warning, where the tiny cube's own prediction is +2.2e-3, 1.4 of the test's
    standard errors. Now the shifts of every medium add up: +2.2e-3 and the WARNING that the scene is small
    enough for volpath's offsets to show."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    from rcq.analysis import offsets
    from rcq.io.scene import load_scene_with

    path = tmp_path / "two.xml"
    path.write_text(TWO_MEDIA, encoding="utf-8")
    import mitsuba as mi

    scene = load_scene_with(str(path), {}, size=16)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    assert len(grids) == 2 and grids[0].shape.bbox().min[0] < -1  # the unit cube first
    image = np.ones((16, 16))
    assert offsets.predicted_offset_bias(scene, grids[0], image).mean() == 0.0
    out = tmp_path / "out"
    cli.main(["compare", str(path), "-o", str(out), "--quick", "-q", "--res", "16"])
    text = capsys.readouterr().out
    res = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert res["offsets"]["predicted_mean"] > 1e-3 and res["offsets"]["warn"]
    assert "WARNING: volpath's ray offsets" in text


def test_compare_refuses_a_view_without_a_medium(tmp_path, capsys):
    """A user's scene whose cube was moved out of the view (``<scale value="0.01"/><translate x="50"
    y="50"/>``, read in order: the cube at (50, 50), not at (0.5, 0.5)). ``rcq compare away.xml --quick
    --res 16``: before, it rendered for 5 s and printed 'PASS: raycast and volpath agree', a test on the
    background alone (the medium covers 0 of the 256 pixels). Now exit 2 before anything is rendered or
    written: 'the camera sees no medium', with what to change."""
    path = tmp_path / "away.xml"
    path.write_text(TWO_MEDIA.replace('<translate x="0.5" y="0.5"/>', '<translate x="50" y="50"/>'),
                    encoding="utf-8")
    out = tmp_path / "out"
    assert cli.main(["compare", str(path), "-o", str(out), "--quick", "-q", "--res", "16"]) == 2
    err = capsys.readouterr().err
    assert "compare: the camera sees no medium" in err and "16x16" in err and "to_world" in err
    assert not out.exists()


def test_a_coloured_homogeneous_extinction_is_refused_with_what_to_write(tmp_path, capsys, monkeypatch):
    """A user's homogeneous medium with ``<rgb name="sigma_t" value="0.3, 0.6, 0.9"/>`` (as Mitsuba's
    examples write it), ``rcq compare``/``rcq render``: before, 'needs one finite 'sigma_t' value (got
    [0.30000001192092896, 0.6000000238418579, 0.8999999761581421]); the ray caster needs a scalar
    extinction', with no word of what to write. Now the values as given (0.3, 0.6, 0.9) and the fix: a
    <float>, or an <rgb> of equal values (with 'scale' above 1)."""
    # review266: physical mode renders a coloured sigma_t one march per channel; its refusal, checked here,
    # is the code with that switch off
    monkeypatch.setattr("rcq.renderer.BY_CHANNEL", False)
    xml = SLAB.replace('<rgb name="sigma_t" value="0.5, 0.5, 0.5"/>', '<rgb name="sigma_t" value="0.3, 0.6, 0.9"/>')
    path = tmp_path / "rgb.xml"
    path.write_text(xml.format(integrator="raycast", distance=12, width=16, height=16), encoding="utf-8")
    assert cli.main(["render", str(path), "-o", str(tmp_path / "x.exr"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "(got [0.3, 0.6, 0.9])" in err and '<float name="sigma_t"' in err and "<rgb> of equal values" in err


def test_sweep_of_raycast_options_on_a_volpath_scene_says_what_to_write(tmp_path, capsys):
    """A user's scene with ``<integrator type="volpath">``: ``rcq sweep slab.xml --param
    samples_per_voxel=1,4 --spp 4``. Before: "sweep: ['samples_per_voxel'] are raycast options but the
    scene's integrator is not raycast", naming neither the integrator nor a fix. Now it names it
    (VolumetricPathIntegrator; since review287 by its XML name, volpath) and says what to add: since review68,
    ``--integrator raycast`` (raycast in place of the scene's integrator, no XML to edit); exit 2, nothing
    written."""
    out = tmp_path / "sw"
    assert cli.main(["sweep", _slab(tmp_path), "--param", "samples_per_voxel=1,4", "-o", str(out),
                     "--spp", "4", "-q"]) == 2
    err = capsys.readouterr().err
    assert "(volpath)" in err and "add --integrator raycast" in err, err
    assert not out.exists()


# slow tier (session 37): the default run keeps the speed rows and their reference rendered with the scene's own
# raycast options (said, and the reference against exact off by more than float32's 4e-8) in
# ::test_compare_checks_the_scenes_own_raycast_options (the same absorb scene, data_format uint8 among its options)
@pytest.mark.slow
def test_compares_speed_rows_render_the_scenes_own_raycast(tmp_path, capsys, monkeypatch):
    """A user's absorb scene whose XML sets ``<string name="data_format" value="uint8"/>`` on its raycast.
    ``rcq compare u8.xml --quick --res 24``. Before, the speed rows and their reference rendered raycast's
    defaults (float32 data): f = 0.5 RMSE 4.3e-5, and 'reference (raycast f=64) against exact float64:
    RMSE 4.1e-08', nothing of the user's uint8 grid. Now the rows are the scene's raycast at each f (f = 0.5
    1.7e-4), said so, and the reference against exact shows what uint8 costs: 7.6e-4. The volpath rows keep
    the default raycast at f = 16 as their reference (the physical integral)."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import shutil

    from tests.conftest import scene_path

    (tmp_path / "data").mkdir()
    shutil.copy(scene_path("data/absorb.vol"), tmp_path / "data" / "absorb.vol")
    text = open(scene_path("absorb.xml"), encoding="utf-8").read()
    own = ('<integrator type="raycast" id="integrator"><string name="data_format" value="uint8"/>'
           '</integrator>')
    (tmp_path / "u8.xml").write_text(text.replace('<integrator type="$integrator" id="integrator"/>', own),
                                     encoding="utf-8")
    out = tmp_path / "out"
    assert cli.main(["compare", str(tmp_path / "u8.xml"), "-o", str(out), "--quick", "--res", "24"]) == 0
    printed = capsys.readouterr().out
    assert "raycast's rows: the scene's options (data_format='uint8')" in printed
    res = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert res["reference_vs_exact"]["rmse"] > 1e-4  # uint8's quantisation, not float32's 4e-8
    volpath = [r for r in res["rows"] if r["method"] == "volpath"]
    assert volpath and all(r["rmse"] > 1e-3 for r in volpath)


def test_fig10_plots_the_mean_over_the_medium(tmp_path, monkeypatch):
    """``rcq precision fog``'s fig10_error_vs_bits.png: its dashed 'mean' curves were the frame's mean, 78 %
    of which is background with error 0 (at 8 bits 0.65 LSB over the frame where the tunnel's own pixels
    have about 3), labelled only 'mean'. Now the curves are the mean over the medium's pixels, labelled
    so (the frame's mean, labelled 'over the frame', where no medium mean is known)."""
    from rcq.analysis import plots

    legends = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, dpi=100: legends.append(
        [t.get_text() for t in fig.axes[0].get_legend().get_texts()]))
    curve = {"bits": [8, 9], "max": [4.0, 2.0], "mean": [0.6, 0.3], "mean_medium": [3.0, 1.5]}
    plots.error_vs_bits_plot({"front_to_back": curve}, str(tmp_path / "a.png"))
    plots.error_vs_bits_plot({"front_to_back": {**curve, "mean_medium": None}}, str(tmp_path / "b.png"))
    assert legends == [["max, front_to_back", "mean over the medium, front_to_back"],
                       ["max, front_to_back", "mean over the frame, front_to_back"]]


def test_sweep_gives_its_mean_difference_over_the_medium_too(tmp_path):
    """``rcq sweep sph.xml --param samples_per_voxel=2,16 --spp 2`` on a user's scattering homogeneous
    sphere (a point light) that covers 31.5 % of its 30x40 crop window: results.csv's mean_abs_diff was
    8.2e-4, over the whole frame, the background's zeros included, without a word. Now results.csv/.json
    also give medium_share (0.315) and mean_abs_diff_medium, 2.6e-3 (the frame's mean over the share)."""
    xml = SCATTERING_SLAB
    path = tmp_path / "s.xml"
    path.write_text(xml.format(integrator="raycast", distance=8, width=24, height=16), encoding="utf-8")
    out = tmp_path / "sw"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # samples_per_voxel too low for a homogeneous medium's scattering
        assert cli.main(["sweep", str(path), "--param", "samples_per_voxel=2,16", "-o", str(out), "-q"]) == 0
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    share = float(rows[1]["medium_share"])
    assert 0.05 < share < 0.5
    mean, medium = float(rows[1]["mean_abs_diff"]), float(rows[1]["mean_abs_diff_medium"])
    assert mean > 0 and abs(mean - medium * share) < 1e-9 * mean  # the background's difference is 0
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert res["records"][1]["mean_abs_diff_medium"] == medium


def test_medium_pixels_of_a_large_film_take_one_ray_a_pixel(tmp_path):
    """The medium's pixels (compare, precision, sweep) were first found with 4 x 4 rays a pixel: a sweep of a
    user's 1920x1080 film would have traced 33 million rays (several GB) before its first render. Now at
    most about 2^22 rays: one a pixel there (measured 0.29 s, 270 MB resident), 4 x 4 up to 512 x 512
    (0.44 s, 318 MB)."""
    import mitsuba as mi

    from rcq.analysis.compare import medium_pixels

    scene = mi.load_file(_slab(tmp_path, integrator="raycast", distance=12.3, width=1920, height=1080))
    mask = medium_pixels(scene)
    assert mask.shape == (1080, 1920) and 0.09 < mask.mean() < 0.13
    # one ray a pixel: 217156 pixels, where 4 x 4 also marks the partly covered edges (219024): the count nearer
    # the first (review269: 4 x 4 of this film, 33 million rays, was 104 of this test's 110 s, loaded; the two
    # counts measured again then, the same)
    assert np.array_equal(mask, medium_pixels(scene, sub=1))
    assert abs(int(mask.sum()) - 217156) < (219024 - 217156) // 2, int(mask.sum())
    small = mi.load_file(_slab(tmp_path, integrator="raycast", width=64, height=48))
    assert medium_pixels(small).sum() == 256  # 4 x 4 rays: every pixel the cube touches (8.3 %)


def test_sweep_gives_its_rmse_against_the_reference_over_the_medium_too(tmp_path, capsys):
    """``rcq sweep s.xml --param samples_per_voxel=1,4 --reference samples_per_voxel=32`` on the user's
    scattering cube (26 % of a 24x16 frame): rmse_vs_reference was over the whole frame only (f = 1:
    1.33e-2, f = 4: 6.4e-3). Now also rmse_vs_reference_medium, over the medium's pixels (2.61e-2 and
    1.25e-2: the frame's over sqrt(0.26)), in results.csv/.json and in the progress line. (Here the reference
    is f = 8, for time.)"""
    xml = SCATTERING_SLAB
    path = tmp_path / "s.xml"
    path.write_text(xml.format(integrator="raycast", distance=8, width=24, height=16), encoding="utf-8")
    out = tmp_path / "sw"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # samples_per_voxel too low for a homogeneous medium's scattering
        # (session 36: the reference at f = 8, not 32: the medium's rmse is the frame's over sqrt(share) whatever
        # the reference; 1.6 s cold before)
        assert cli.main(["sweep", str(path), "--param", "samples_per_voxel=1,4", "--reference",
                         "samples_per_voxel=8", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        share = float(row["medium_share"])
        frame, medium = float(row["rmse_vs_reference"]), float(row["rmse_vs_reference_medium"])
        assert frame > 0 and abs(medium * np.sqrt(share) / frame - 1) < 1e-9
        assert f"({medium:.3g} over the medium's pixels)" in printed
