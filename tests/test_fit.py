"""rcq fit and the fitting experiments: a TF recovered from images it rendered, the errors, tiny runs.

Gradients come from raycast's adjoint replay (mi.render(scene, params) +
dr.backward); their correctness is tested against finite differences
elsewhere (tests/test_gradients.py). Here: that the loop built on them
finds what made the targets.
"""

import json
import os
import runpy
import sys

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from rcq.analysis import fit
from rcq.io.images import read_exr, write_exr
from rcq.io.scene import load_scene
from rcq.optics import transfer
from rcq.scenes import path as scene_path
from tests.conftest import no_figures

BENCH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
RES = ["-D", "res=24"]


def _demo_truth():
    return np.array(load_scene(scene_path("demo.xml"), res=24).integrator().options.tf.points)


def _errors(points):
    """TF errors of ``points`` and of the flat start against the demo's TF, where the data are."""
    truth = _demo_truth()
    params = mi.traverse(load_scene(scene_path("demo.xml"), res=8))
    data = np.array(params[fit.find_key(params, "sigma_t.data")])
    start = truth.copy()
    start[:, 1:4], start[:, 4] = 0.5, 0.05
    return fit.tf_error(start, truth, data), fit.tf_error(points, truth, data)


def _recovered(loss, points) -> bool:
    """The test's criteria. From the flat start (grey 0.5, opacity 0.05), 60 Adam steps bring the image MSE
    down by more than 100x (measured on 2026-12-14: 390x; with the adjoint's colour-to-come dropped, 29x),
    and where the data are (the histogram weights) the fitted TF is 3x closer to the truth than the start
    (measured: opacity error 0.011; with the broken adjoint 0.106)."""
    e0, e1 = _errors(points)
    return (loss[0] / loss[-1] > 100 and e1["alpha_hist"] < e0["alpha_hist"] / 3
            and e1["color_hist"] < e0["color_hist"] / 3)


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fit")
    out = folder / "target.exr"
    assert cli.main(["render", "demo", "-o", str(out), *RES, "--spp", "4", "-q"]) == 0
    return folder, out


def test_fit_recovers_the_tf_it_rendered(target, capsys):
    folder, tgt = target
    out = folder / "out"
    rc = cli.main(["fit", "demo", str(tgt), "-o", str(out), *RES, "--iterations", "60", "--lr", "0.05",
                   "--spp", "4", "-q"])
    assert rc == 0, capsys.readouterr().err
    log = json.loads((out / "fit.json").read_text(encoding="utf-8"))
    fitted = transfer.load(str(out / "tf.json"))  # the file reads back as a TF rcq renders
    np.testing.assert_array_equal(fitted.points[:, 0], _demo_truth()[:, 0])  # the control points' values stay
    assert _recovered(log["loss"], fitted.points), _errors(fitted.points)
    for name in ("loss.png", "tf.png", "before_0.png", "after_0.png", "target_0.png"):
        assert (out / name).stat().st_size > 0


# slow tier (session 34): the default run keeps the dropped colour-to-come detected in
# tests/test_gradients.py::test_the_colour_to_come_is_needed (against central differences)
@pytest.mark.slow
def test_a_wrong_gradient_fails_the_criteria(target):
    """The same fit with raycast's adjoint missing the colour still to come (the grad tests' switch):
    the criteria above see it."""
    from rcq.plugins.raycast import RaycastIntegrator

    scene = load_scene(scene_path("demo.xml"), res=24)
    targets = [read_exr(str(target[1]))]
    RaycastIntegrator._drop_rest = True
    try:
        res, points = fit.fit_tf(scene, targets, iterations=60, lr=0.05, spp=4)
    finally:
        RaycastIntegrator._drop_rest = False
    assert not _recovered(res.loss, points)


def test_fitting_only_colour_leaves_the_opacities_as_the_scene_has_them(target):
    folder, tgt = target
    out = folder / "colour"
    assert cli.main(["fit", "demo", str(tgt), "-o", str(out), *RES, "--iterations", "3", "--fit", "color",
                     "--start", "0.5,0.05", "-q"]) == 0
    pts = transfer.load(str(out / "tf.json")).points
    np.testing.assert_allclose(pts[:, 4], _demo_truth()[:, 4], atol=1e-7)
    assert not np.allclose(pts[:, 1:4], _demo_truth()[:, 1:4], atol=0.01)  # the colours did move (from grey)


@pytest.mark.parametrize("args, message", [
    (["demo", "missing.exr"], "target image 'missing.exr' does not exist"),
    (["demo", "{small}"], "is 8x8 pixels but the film is 24x24"),
    (["demo", "{tgt}", "{tgt}"], "2 target image(s) for 1 sensor(s)"),
    (["demo", "{tgt}", "--fit", ""], "nothing to fit"),
    (["demo", "{tgt}", "--fit", "color,beta"], "cannot fit 'beta'; these can be fitted: color, alpha"),
    (["absorb", "{tgt}"], "raycast in physical mode (no TF)"),
    (["demo", "{tgt}", "--lr", "-1"], "the learning rate (--lr) must be a finite number > 0"),
    (["demo", "{tgt}", "--poses", "nowhere.json"], "--poses file 'nowhere.json' does not exist"),
    (["demo", "{tgt}", "--start", "1,2,3"], "--start must be 'flat', 'scene' or COLOR,OPACITY (two numbers"),
    # raycast's own refusal, from inside mi.render's differentiable operation, still one line
    # (order=preintegrated was this row's case until review159 made its TF gradients work)
    (["demo", "{tgt}", "--raycast", "accumulation_bits=8"], "fixed-point compositing rounds every step"),
])
def test_bad_input_is_one_clear_line(target, tmp_path, capsys, args, message):
    folder, tgt = target
    small = tmp_path / "small.exr"
    write_exr(str(small), np.zeros((8, 8, 3), np.float32))
    args = [a.format(tgt=tgt, small=small) for a in args]
    rc = cli.main(["fit", *args, "-o", str(tmp_path / "out"), *RES, "--iterations", "1", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and message in err, err


def test_poses_give_the_views(target, tmp_path, monkeypatch):
    """A pose file with the scene's own camera fits as the scene's sensor does (same first image)."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    folder, tgt = target
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps([{"origin": [2.6, 1.6, 3.2], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 32}]),
                     encoding="utf-8")
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    for out, extra in ((out_a, []), (out_b, ["--poses", str(poses)])):
        assert cli.main(["fit", "demo", str(tgt), "-o", str(out), *RES, "--iterations", "2", "-q", *extra]) == 0
    a, b = (json.loads((o / "fit.json").read_text(encoding="utf-8"))["loss"] for o in (out_a, out_b))
    np.testing.assert_allclose(a, b, rtol=1e-4)


def test_png_targets_are_taken_as_srgb(tmp_path):
    """A PNG's 8-bit sRGB codes come back as linear radiance (to within the 8-bit step)."""
    from rcq.io.images import write_png

    img = np.linspace(0, 1, 24 * 24 * 3, dtype=np.float32).reshape(24, 24, 3)
    write_png(str(tmp_path / "t.png"), img)
    sensor = load_scene(scene_path("demo.xml"), res=24).sensors()[0]
    back = fit.read_targets([str(tmp_path / "t.png")], [sensor])[0]
    # sRGB's steepest step in linear units is at the top: (1 - (254.5/255 -> linear)) ~ 0.004.
    assert np.max(np.abs(back - img)) < 0.005


def test_tf_error_hard_cases():
    t = np.array([[0, 0, 0, 0, 0], [1, 1, 1, 1, 1.0]])
    assert fit.tf_error(t, t) == {"alpha": 0.0, "color": 0.0}
    # Opacity off by 0.5 everywhere, colour 1: premultiplied colour off by 0.5 too.
    f = t.copy()
    f[:, 4] = np.clip(t[:, 4] + 0.5, 0, 1)
    f[0, 1:4] = 1.0
    e = fit.tf_error(f, t, n=2)  # at v = 0: alpha 0.5 vs 0, colour 1*0.5 vs 0; at v = 1: 1 vs 1
    assert e["alpha"] == pytest.approx(np.sqrt(0.25 / 2)) and e["color"] == pytest.approx(np.sqrt(0.25 / 2))
    # A colour under zero opacity is invisible: it costs nothing (opacity 0 over all of [0, 0.5]).
    t3 = np.array([[0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [1, 1, 1, 1, 1.0]])
    g = t3.copy()
    g[0, 1:4] = 0.7
    assert fit.tf_error(g, t3)["color"] == 0.0
    g[1, 1:4] = 0.7  # ... but not where the opacity rises from it (between 0.5 and 1)
    assert fit.tf_error(g, t3)["color"] > 0.01


def _bench(name, *args):
    sys.path.insert(0, BENCH)
    try:
        sys.argv = [name, *args]
        with pytest.raises(SystemExit) as exc:
            runpy.run_path(os.path.join(BENCH, name), run_name="__main__")
        assert exc.value.code == 0
    finally:
        sys.path.remove(BENCH)


def test_experiments_run_at_a_tiny_size(tmp_path):
    """(session 34) The TF reconstruction experiment (19 s of the three's 150 s, a loaded 2-core machine); the
    density tomography and the gradient cost scan in the slow tier, the test below."""
    j = tmp_path / "r.json"
    _bench("tf_reconstruction.py", "--res", "12", "--views", "2", "--iterations", "3", "--entries", "8",
           "--eval-every", "2", "--json", str(j), "--figure", str(tmp_path / "t.png"))
    r = json.loads(j.read_text(encoding="utf-8"))
    assert len(r["loss"]) == 3 and len(r["flip"]) == 2 and len(r["tf_error"]) == 2


# slow tier (session 34; 47 and 84 s of a loaded machine against tf_reconstruction's 19): the default run keeps an
# experiment's script run end to end in tests/test_fit.py::test_experiments_run_at_a_tiny_size (tf_reconstruction.py)
@pytest.mark.slow
def test_the_tomography_and_cost_scan_experiments_run_at_a_tiny_size(tmp_path):
    j = tmp_path / "r.json"
    _bench("density_tomography.py", "--iterations", "4", "--res", "12", "--grid", "16", "--target-spp", "4",
           "--prb-spp", "1", "--rounds", "1", "--json", str(j), "--figure", str(tmp_path / "d.png"))
    result = json.loads(j.read_text(encoding="utf-8"))
    rows = {r["integrator"]: r for r in result["rows"]}
    assert set(rows) == {"raycast", "prbvolpath"} and result["alternated"]["raycast"] > 0
    assert rows["raycast"]["loss"][-1] < rows["raycast"]["loss"][0]
    _bench("grad_cost_scan.py", "--res", "12", "--repeats", "1", "--json", str(j))
    assert all(row["ratio"] > 0 for row in json.loads(j.read_text(encoding="utf-8"))["rows"])


def _lum_scene(tmp_path, pixel_format):
    """The demo scene (8x8) with its film's ``pixel_format`` set as a Mitsuba user writes it."""
    text = open(scene_path("demo.xml"), encoding="utf-8").read()
    assert text.count("<film type=\"hdrfilm\">") == 1
    text = text.replace('<film type="hdrfilm">',
                        f'<film type="hdrfilm"><string name="pixel_format" value="{pixel_format}"/>')
    p = tmp_path / f"demo_{pixel_format}.xml"
    p.write_text(text, encoding="utf-8")
    import shutil
    shutil.copytree(os.path.join(os.path.dirname(scene_path("demo.xml")), "data"), tmp_path / "data",
                    dirs_exist_ok=True)
    return load_scene(str(p), res=8)


# slow tier (session 36): [luminance-grey]; the default run keeps the luminance film's fit in Y in [luminance-rgb]
# and the grey target's in [rgb-grey]
@pytest.mark.parametrize("film, target", [("luminance", "rgb"), ("rgb", "grey"),
                                          pytest.param("luminance", "grey", marks=pytest.mark.slow)])
def test_a_grey_target_or_film_is_fitted_on_the_luminance(tmp_path, film, target):
    """A user fits a scene whose film has ``pixel_format="luminance"``, or fits an RGB film to a grey
    target (a ``Y`` EXR, as Mitsuba's luminance film writes). Before: the luminance film's one channel
    was compared with each of the target's R, G and B (broadcast: a first loss of 0.0994 on the random
    target here, where the luminances' mean squared difference is 0.0852), and a one-channel target was
    refused ("expected an RGB image"). Now both sides are compared in Y, :math:`0.212671 R + 0.715160 G
    + 0.072169 B` (Mitsuba's ``mi.luminance``): the first iteration's loss is the mean squared
    difference of the luminances, computed here in float64 from a plain render at the fit's first seed
    (seed 0, spp 1, no parameter changed yet)."""
    rgb_target = np.random.default_rng(5).uniform(0.0, 0.6, (8, 8, 3)).astype(np.float32)
    w = np.array([0.212671, 0.715160, 0.072169])
    y_target = rgb_target.astype(np.float64) @ w
    scene = _lum_scene(tmp_path, film)
    # (review302: a fit renders at termination 0 where the scene gives none: given here, the plain render is its)
    scene.integrator().set_options(termination=0.0)
    img = np.array(mi.render(scene, spp=1, seed=0), dtype=np.float64)
    y_render = img[..., 0] if img.shape[2] < 3 else img[..., :3] @ w
    given = rgb_target if target == "rgb" else y_target.astype(np.float32)[..., None]
    res, _ = fit.fit_tf(scene, [given], iterations=1, spp=1, start=None)
    expected = np.mean((y_render - y_target) ** 2)
    assert abs(res.loss[0] - expected) <= 1e-5 * expected + 1e-9, (res.loss[0], expected)
    assert res.initial_images[0].shape[2] == (1 if film == "luminance" else 3)  # the film's own channels shown


def test_an_xyz_film_is_refused_by_the_fit(tmp_path):
    """A user fits a scene whose film has ``pixel_format="xyz"``. Before, the render's X, Y, Z were compared
    with the target's R, G, B. Now the fit refuses, naming the film's pixel_format and what to set."""
    scene = _lum_scene(tmp_path, "xyz")
    with pytest.raises(fit.OptionError, match='pixel_format="xyz".*rgb or luminance'):
        fit.fit_tf(scene, [np.zeros((8, 8, 3), np.float32)], iterations=1)
