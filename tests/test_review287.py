"""review287: five small wrong results found in session 29 (the session's readers) and mended here."""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np
import pytest

from rcq import renderer
from tests.conftest import grid_scene, no_figures


def _cheap_sweeps(monkeypatch):
    """The sweeps here timed by one warm render each and drawn as empty figure files (session 37, as
    tests/test_distributed.py's sweeps): what the tests read (records less times, images, files, lines) is not
    the timing's nor the figures'."""
    from rcq.analysis import sweep

    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    no_figures(monkeypatch)

T = mi.ScalarTransform4f

# --- 1. an rgba film's A where the camera meets an opaque floor ---------------------------------------------------

#: the floor: a rectangle (Mitsuba's default diffuse) in the plane z = FLOOR_Z, x in [-3, 0], y in [-3, 3]; the
#: orthographic camera sees x, y in [-2, 2] looking down -z, the medium's cube [-1, 1]^3 in the middle
FLOOR_Z, RES = -2.0, 8


def _floor_scene(integrator: dict, spp: int = 16):
    sensor = {"type": "orthographic",
              "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([2, 2, 1]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "pixel_format": "rgba",
                       "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": spp}}
    # a thin medium: optical depth 0.1 across the cube (sigma_t 0.05 over a length of 2)
    d = grid_scene(np.full((8, 8, 8), 0.05, np.float32), integrator=integrator, sensor=sensor, albedo=0.5)
    d["floor"] = {"type": "rectangle", "to_world": T().translate([-1.5, 0, FLOOR_Z]).scale([1.5, 3, 1])}
    d["light"] = {"type": "directional", "direction": [0, 0, -1], "irradiance": 1.0}
    return mi.load_dict(d)


def _pixel_classes(scene):
    r"""``(floor, medium)`` masks of the RES x RES pixels, from the geometry alone: a pixel centre's ray (the
    orthographic camera's: origin :math:`o`, direction :math:`-z`) meets the floor where its :math:`o_x \in (-3, 0)`
    and :math:`|o_y| < 3` (the rectangle's extent; the plane z = -2 lies behind the cube), and the medium where
    :math:`|o_x|, |o_y| < 1`. No pixel centre lies on an edge (they are at odd multiples of 0.25)."""
    u = (np.arange(RES) + 0.5) / RES
    x, y = np.meshgrid(u, u)
    ray, _ = scene.sensors()[0].sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x.ravel(), y.ravel()),
                                           mi.Point2f(0.5, 0.5))
    o, d = np.array(ray.o), np.array(ray.d)
    assert np.allclose(d, [[0], [0], [-1]], atol=1e-6)
    floor = (o[0] > -3) & (o[0] < 0) & (np.abs(o[1]) < 3)
    medium = (np.abs(o[0]) < 1) & (np.abs(o[1]) < 1)
    return floor.reshape(RES, RES), medium.reshape(RES, RES)


# slow tier (session 36): [False] (the code before's floor at A = 0); the default run keeps A = 1 on the floor, as
# volpath's, and the medium's pixels the same draw under either switch in [True] (it renders the other switch too)
@pytest.mark.parametrize("switch", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_an_rgba_films_alpha_is_one_where_the_camera_meets_an_opaque_floor(monkeypatch, switch):
    """A user rendered a medium above a floor (``surfaces="lit"``, review272's default) on an ``rgba`` film: the floor
    was drawn, but its A was 0 where no medium lay before it and the medium's draw where one did, so that a
    composite over another picture showed the floor transparent. volpath writes A = 1 there (``valid_ray |=
    non_null_bsdf`` at the floor's diffuse BSDF, src/integrators/volpath.cpp 3.9.1). On this 8 x 8 film at 16 spp,
    before: A on the floor 0 without the medium, 0-0.25 behind it (16 draws of 1 - exp(-0.1) = 0.095); now 1, as
    volpath's (rendered here, the twin: its A is 1 on every floor pixel). Pixels of the medium alone keep today's
    draw bit for bit (the sampler's draw is the same); pixels that meet nothing keep 0. ``switch`` False
    (:data:`rcq.renderer.SURFACE_ALPHA`): the code before, its floor without a medium at 0."""
    monkeypatch.setattr(renderer, "SURFACE_ALPHA", switch)
    scene = _floor_scene({"type": "raycast"})
    floor, medium = _pixel_classes(scene)
    assert floor.sum() == 32 and (floor & medium).sum() == 8 and (medium & ~floor).sum() == 8
    A = np.array(mi.render(scene, seed=3))[..., 3]
    ref = np.array(mi.render(_floor_scene({"type": "volpath", "max_depth": 2}), seed=3))[..., 3]
    np.testing.assert_array_equal(ref[floor], 1.0)  # the twin: volpath's A on the floor
    np.testing.assert_array_equal(A[~floor & ~medium], 0.0)
    if switch:
        np.testing.assert_array_equal(A[floor], 1.0)
    else:
        np.testing.assert_array_equal(A[floor & ~medium], 0.0)  # (the code before: what the user saw)
        assert A[floor & medium].max() < 0.5
    monkeypatch.setattr(renderer, "SURFACE_ALPHA", not switch)
    other = np.array(mi.render(_floor_scene({"type": "raycast"}), seed=3))[..., 3]
    # the medium's pixels without a floor: the same draw either way; the floor's: changed only by the switch
    np.testing.assert_array_equal(A[medium & ~floor], other[medium & ~floor])
    assert 0.0 < A[medium & ~floor].mean() < 0.5


# --- 2. the sweep's rmse_vs_reference_medium over the pixels the reference's opacity sees ------------------------


@pytest.mark.parametrize("fmt", ["rgb", "luminance_alpha"])
def test_the_sweeps_medium_rmse_is_over_the_pixels_the_reference_sees(tmp_path, monkeypatch, fmt):
    """``rcq sweep ... --reference samples_per_voxel=16`` judged ``rmse_vs_reference_medium`` over the medium shape's
    silhouette while ``rcq study`` (review279) judged over the silhouette's pixels where the reference's opacity is
    above 0: a sparse grid's box (or a sphere's) counted its empty background, so the two disagreed. In review275's
    small cube scene the silhouette is 64 of the 256 pixels but the grid fills one corner of it, 16 pixels
    (review275's derivation; opacity 0 elsewhere, so the colour there is the sky's exactly at every rate and every
    error lies in the 16): the medium's RMSE is sqrt(256 / 16) = 4 times the frame's. Before it was sqrt(256 / 64)
    = 2 times (the switch off, :data:`rcq.analysis.sweep.REFERENCE_SEEN` False: the code before), now 4, on the first
    run and on a resume that keeps reference.exr (its opacity read back from the EXR: an ``rgb`` film's marked A, a
    ``luminance_alpha`` film's channel named ``opacity``). The reference's colour is the same bits either way; the
    rule is :func:`rcq.analysis.compare.judged_pixels`, the study's."""
    from rcq.analysis import compare, sweep
    from rcq.io import images as io
    from tests.test_review275 import _small_cube_scene

    path = _small_cube_scene(str(tmp_path))
    with open(path, encoding="utf-8") as fh:
        text = fh.read().replace('<rfilter type="box"/>', f'<string name="pixel_format" value="{fmt}"/><rfilter '
                                 'type="box"/>')
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    calls = []
    rule = compare.judged_pixels
    monkeypatch.setattr(compare, "judged_pixels", lambda *a: calls.append(a) or rule(*a))
    _cheap_sweeps(monkeypatch)  # (session 37)
    ratios, colours = {}, {}
    # (session 37) the code before (the switch off) in [rgb] alone: its silhouette's ratio 2 is the film's format's
    # as much as the other's; [luminance_alpha]'s own part is its opacity channel read back on the resume
    switches = (False, True) if fmt == "rgb" else (True,)
    for on in switches:
        monkeypatch.setattr(sweep, "REFERENCE_SEEN", on)
        out = str(tmp_path / f"sw{on}")
        for run in range(2):  # the first run renders the reference, the second keeps it
            res = sweep.run_sweep(path, [("samples_per_voxel", ["1", "2"])], out,
                                  reference={"samples_per_voxel": "16"}, progress=lambda s: None)
            assert all(r["kept"] for r in res.records) == (run == 1)
            for r in res.records:
                assert r["rmse_vs_reference"] > 1e-4 and r["medium_share"] == 0.25  # the premise; the silhouette's
            ratios[on, run] = [r["rmse_vs_reference_medium"] / r["rmse_vs_reference"] for r in res.records]
        colours[on] = io.colour(io.read_exr(os.path.join(out, "reference.exr")))
    np.testing.assert_allclose(ratios[True, 0] + ratios[True, 1], 4.0, rtol=1e-6)
    if fmt == "rgb":
        np.testing.assert_allclose(ratios[False, 0] + ratios[False, 1], 2.0, rtol=1e-6)
        np.testing.assert_array_equal(colours[True], colours[False])
    on_calls = calls[-2:]  # the switch on's two runs (the first run's and the resume's)
    assert len(calls) == 2 * len(switches) and all(seen is not None and seen.sum() == 16 for _, seen in on_calls), \
        calls


# --- 3. the CLI's messages about a raycast nested in an aov name the raycast -------------------------------------


def _aov_scene(tmp_path):
    from tests.test_review277 import AOV_SCENE

    path = tmp_path / "s.xml"
    path.write_text(AOV_SCENE)
    return str(path)


def test_a_sweep_of_a_raycast_in_an_aov_is_told_raycasts_reference(tmp_path, capsys, monkeypatch):
    """review277 made ``rcq sweep sC_rc.xml --param samples_per_voxel=2,4`` sweep the raycast nested in the scene's
    ``aov``, but its closing hint said "run it again with --reference NAME=VALUE, a setting you trust of the scene's
    defaults (its aov has no samples_per_voxel ...)" and results.json's ``integrator`` was "aov": the swept raycast
    has one. Now the hint is raycast's (``--reference samples_per_voxel=64``) and results.json says
    "raycast (in aov)"; the advice works (the sweep with it runs). An aov around volpath is still refused for a
    raycast option, named as the XML says it ("aov, with no raycast in it"; before "AOVIntegrator")."""
    import json

    from rcq.cli import main

    _cheap_sweeps(monkeypatch)  # (session 37)
    scene = _aov_scene(tmp_path)
    args = ["sweep", scene, "-D", "res=8", "--param", "samples_per_voxel=2,4", "--spp", "2"]
    assert main(args + ["-o", str(tmp_path / "sw")]) == 0
    out = capsys.readouterr()
    said = out.out + out.err
    assert "--reference samples_per_voxel=64" in said and "has no samples_per_voxel" not in said, said
    with open(tmp_path / "sw" / "results.json", encoding="utf-8") as fh:
        assert json.load(fh)["integrator"] == "raycast (in aov)"
    assert main(args + ["-o", str(tmp_path / "sw"), "-q", "--reference", "samples_per_voxel=64"]) == 0
    capsys.readouterr()
    assert main(args + ["-o", str(tmp_path / "sw2"), "-D", "integ=volpath"]) == 2
    err = capsys.readouterr().err
    assert "the scene's integrator is not raycast (aov, with no raycast in it)" in err, err


@pytest.mark.parametrize("command", ["render", "sweep"])
def test_integrator_raycast_keeps_a_raycast_nested_in_an_aov(tmp_path, capsys, command):
    """``--integrator raycast`` on the aov scene (raycast nested in it) said "rendering with raycast (its defaults and
    any --raycast options) in place of the scene's integrator, aov, whose settings are not used" and rendered raycast
    alone: the EXR's channels R, G, B, A where the scene's own render has 12 (its AOVs, dd.y.T, main.*, nn.*), and
    the nested raycast's XML options dropped. A scene whose integrator is raycast ignores the flag; so now does one
    whose raycast is in an aov: no such line, the AOVs kept (render), the sweep not ``integrator_overridden``."""
    import json

    import mitsuba as mi

    from rcq.cli import main

    scene = _aov_scene(tmp_path)
    if command == "render":
        rc = main(["render", scene, "-D", "res=8", "--spp", "2", "--integrator", "raycast",
                   "-o", str(tmp_path / "x.exr")])
    else:
        rc = main(["sweep", scene, "-D", "res=8", "--param", "samples_per_voxel=2,4", "--spp", "2", "--integrator",
                   "raycast", "-o", str(tmp_path / "sw")])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "in place of the scene's integrator" not in out.out + out.err, out.err
    if command == "render":
        b = mi.Bitmap(str(tmp_path / "x.exr"))
        names = [b.struct_()[i].name for i in range(b.channel_count())]
        assert len(names) == 12 and {"dd.y.T", "main.R", "nn.X"} <= set(names), names
    else:
        with open(tmp_path / "sw" / "results.json", encoding="utf-8") as fh:
            table = json.load(fh)
        assert (table["integrator"], table["integrator_overridden"]) == ("raycast (in aov)", False)


def test_fit_alpha_and_the_tf_checks_name_a_raycast_nested_in_an_aov(tmp_path, capsys):
    """``rcq fit`` of the aov scene said "the scene has no raycast integrator" (and with --raycast "this scene's
    integrator is AOVIntegrator"); it now says its raycast is nested in the aov, whose gradients are refused, and
    what to do. ``rcq render --raycast opacity_aov=true --alpha`` was told to set the opacity_aov=true it had
    (the aov holds the opacity among its AOVs, not as the fourth channel); now told so. A TF on a raycast in an
    aov had none of the TF checks a raycast scene has (rcq.scan.check.scene_warnings returned []): now the same
    warning as the raycast alone."""
    import mitsuba as mi

    from rcq.cli import main
    from rcq.scan.check import scene_warnings

    scene = _aov_scene(tmp_path)
    target = tmp_path / "t.exr"
    assert main(["render", scene, "-D", "res=8", "--spp", "1", "-o", str(target)]) == 0
    capsys.readouterr()
    for extra in ([], ["--raycast", "samples_per_voxel=4"]):
        assert main(["fit", scene, str(target), "-o", str(tmp_path / "fit"), "--iterations", "1"] + extra) == 2
        err = capsys.readouterr().err
        assert "the scene's raycast is nested in its aov integrator" in err and "no raycast" not in err, err
    assert main(["render", scene, "-D", "res=8", "--raycast", "opacity_aov=true", "--alpha",
                 "-o", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err
    # (review294: --raycast opacity_aov=true on the nested raycast is refused first, before --alpha is read: the
    # aov's channels are fixed at load, and rendering it aborted the interpreter; the --alpha message below is for
    # opacity_aov=true given in the scene, test_review294)
    assert "nested in an aov integrator" in err and "set raycast's opacity_aov=true" not in err, err
    # a grid in CT-like units (0 to 1000) under a TF written for [0, 1]: review279's warning of other units
    data = np.linspace(0, 1000, 8 ** 3, dtype=np.float32).reshape(8, 8, 8)
    ray = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.5 1 1 1 0.5; 1 1 1 1 1"}
    alone = scene_warnings(mi.load_dict(grid_scene(data, integrator=ray)))
    nested = scene_warnings(mi.load_dict(grid_scene(data, integrator={"type": "aov", "aovs": "dd.y:depth",
                                                                      "main": ray})))
    assert len(alone) == 1 and "other units" in alone[0] and nested == alone, (alone, nested)


# --- 4. the difference maps' colour bar says its scale -----------------------------------------------------------


@pytest.mark.parametrize("switch", [True, False])
def test_the_contact_sheets_colour_bar_says_its_linear_scale_and_unit(tmp_path, monkeypatch, switch):
    """A user reading a sweep's contact sheet (and the study's buffer strips) saw a colour bar "|diff| (1/255)",
    0 to 8: whether that scale was linear (or logarithmic, or of the sRGB PNG's steps) was not said, nor that 8 is
    a clip. It is linear in 1/255 of the EXR's linear radiance (README's unit for the sweep's columns): a pixel's
    largest channel difference v is drawn as magma(v / 8), 8 and above the top colour (:func:`_magma8`, checked here
    at 0, 4, 8 and 12). Now the bar says so ("linear scale 0 to 8", "1/255 of linear radiance", top tick "≥8"), and
    its axis is linear from 0 to 8, as the maps are. ``switch`` False (:data:`rcq.analysis.plots.SCALE_LABELLED`):
    the label before."""
    import matplotlib

    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult

    monkeypatch.setattr(plots, "SCALE_LABELLED", switch)
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, dpi=100: figs.append(fig))
    res = SweepResult([("f", ["1", "2"])])
    res.records = [{"config": {"f": v}, "name": f"f-{v}", "seconds": 0.1, "max_abs_diff": 4 / 255} for v in "12"]
    img = np.zeros((8, 8, 3), np.float32)
    plots.contact_sheet(res, {("1",): img, ("2",): img + 4 / 255}, str(tmp_path / "sheet.png"))
    strip_path = str(tmp_path / "strip.png")
    plots.image_strip([img, np.full((8, 8, 3), 4.0)], ["a", "|diff|"], strip_path, scales=[None, (8.0, None)])
    bars = [ax for fig in figs for ax in fig.axes if ax.get_ylabel()]
    assert len(bars) == 2, [ax.get_ylabel() for fig in figs for ax in fig.axes]
    for ax in bars:
        label = ax.get_ylabel()
        ticks = [t.get_text() for t in ax.get_yticklabels()]
        if switch:
            assert "linear scale 0 to 8" in label and "1/255 of\nlinear radiance" in label, label
            assert ticks[-1] == "\u22658" and ticks[0] == "0", ticks
        else:
            assert label in ("|diff| (1/255)", "|diff| (8-bit LSBs)"), label
        assert ax.get_yscale() == "linear" and ax.get_ylim() == (0.0, 8.0), (ax.get_yscale(), ax.get_ylim())
    magma = matplotlib.colormaps["magma"]
    for v, at in ((0.0, 0.0), (4.0, 0.5), (8.0, 1.0), (12.0, 1.0)):  # the maps: linear, clipped at 8
        want = np.array(magma(at, bytes=True)[:3])
        np.testing.assert_array_equal(plots._magma8(np.array([[v]]))[0, 0], want)


# --- 5. earlier/ keeps one copy of each distinct earlier result ---------------------------------------------------


def _results(folder):
    """``{(combination, key digest): [file stems]}`` of the stored images and references in ``folder``."""
    import json

    from rcq.analysis.provenance import digest

    out = {}
    for n in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        if not n.endswith(".json") or n in ("results.json", "sweep.json"):
            continue
        with open(os.path.join(folder, n), encoding="utf-8") as fh:
            rec = json.load(fh)
        if isinstance(rec, dict) and "config" in rec and "key" in rec and os.path.isfile(
                os.path.join(folder, n[:-5] + ".exr")):
            kind = "reference" if n[:-5].split("@")[0] == "reference" else "image"
            cid = (kind,) + tuple(sorted((str(k), str(v)) for k, v in rec["config"].items()))
            out.setdefault((cid, digest(rec["key"])), []).append(n[:-5])
    return out


# slow tier (session 34): [False] (the code before, the duplicates and the loss seen); the default run keeps
# earlier/'s one copy of each result in this test's [True]
@pytest.mark.parametrize("switch", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_earlier_keeps_one_copy_of_each_distinct_result(tmp_path, monkeypatch, switch):
    """A sweep resumed in one folder, alternated with another sweep of other parameters (README: the images of
    combinations a sweep has not are moved into ``earlier/``; a later sweep of them copies them back): A (order x
    samples_per_voxel, a reference), B (samples_per_voxel alone), A with its --param flags swapped, B, then A at
    another -D res and B. Before, earlier/ held each of A's images twice (under both orders' names: the copy back
    leaves earlier/'s copy and the move back brings another; 7 EXRs for 5 results after the fourth sweep, 11 for 7
    with a 4-combination A), and the res=6 run's files overwrote the res=8 run's of the same name there (here its
    reference lost; its images survived only under the other order's names). Now every result the sweeps made (a
    combination and its key: each run's folder read after it) is in earlier/ or the folder at the end, and
    earlier/ holds each once (another key's of the same name as ``NAME@DIGEST``). ``switch`` False
    (:data:`rcq.analysis.sweep.EARLIER_ONCE`): the code before, the duplicates and the loss seen."""
    from rcq.analysis import sweep
    from tests.test_review276 import _scene

    monkeypatch.setattr(sweep, "EARLIER_ONCE", switch)
    _cheap_sweeps(monkeypatch)  # (session 37)
    scene = _scene(tmp_path)
    out = str(tmp_path / "sw")
    A = [("samples_per_voxel", ["1"]), ("order", ["pre", "post"])]
    swapped = [A[1], A[0]]
    B = [("samples_per_voxel", ["1", "2"])]
    ref = {"samples_per_voxel": "4"}
    made = set()
    counts = []
    for params, reference, defines in ((A, ref, {}), (B, None, {}), (swapped, ref, {}), (B, None, {}),
                                       (A, ref, {"res": "6"}), (B, None, {})):
        sweep.run_sweep(scene, params, out, reference=reference, defines=defines, progress=lambda s: None)
        made |= set(_results(out))
        counts.append(sum(len(v) for v in _results(os.path.join(out, "earlier")).values()))
    assert len(made) == 2 * (2 + 1) + 2  # A's 2 images and reference at res 8 and at res 6; B's 2 at res 8
    held = _results(os.path.join(out, "earlier"))
    kept = set(held) | set(_results(out))
    if switch:
        assert counts[3] == 5 and kept == made, (counts, made - kept)  # A's 2 images, its reference, B's 2
        assert all(len(stems) == 1 for stems in held.values()), held
        assert any("@" in s for stems in held.values() for s in stems)  # the res=8 run's, beside the res=6 one's
    else:  # the code before: A's 2 images twice after the fourth sweep (7 for 5), and the res=8 reference lost
        lost = made - kept
        assert counts[3] == 7 and len(lost) == 1 and next(iter(lost))[0][0] == "reference", (counts, lost)
