"""review302: ``rcq fit`` at its defaults renders its gradients uncut (termination 0), and a fog TF is not told it
was written for other units."""
import os
import warnings

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import fit
from rcq.io.images import write_exr
from rcq.io.scene import load_scene
from rcq.optics import transfer
from rcq.scan import check
from rcq.scenes import path as scene_path

CUT = "a gradient with termination="


def _demo_target(res=8):
    """The demo's own image (spp 4) as a fit's target: any image of the film's size would do."""
    scene = load_scene(scene_path("demo.xml"), res=str(res))
    return np.array(mi.render(scene, spp=4, seed=3), dtype=np.float32)


def _fit(scene, target, iterations=2):
    """fit_tf from the flat start, the warnings it gave (their texts) and the scene's termination after it."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res, points = fit.fit_tf(scene, [target], iterations=iterations)
    opts = scene.integrator().options
    return res, points, [str(w.message) for w in caught], opts


def _demo_xml(tmp_path, termination=None):
    """The bundled demo, its data by absolute path, with ``<float name="termination" .../>`` where given."""
    src = scene_path("demo.xml")
    text = open(src, encoding="utf-8").read().replace('value="data/', f'value="{os.path.dirname(src)}/data/')
    if termination is not None:
        anchor = '<integrator type="$integrator" id="integrator">'
        assert text.count(anchor) == 1
        text = text.replace(anchor, f'{anchor}\n<float name="termination" value="{termination}"/>')
    out = tmp_path / ("demo.xml" if termination is None else "demo_t.xml")
    out.write_text(text, encoding="utf-8")
    return str(out)


def test_a_fit_at_the_defaults_renders_uncut_and_does_not_warn(monkeypatch, one_thread):
    """The README's ``rcq fit demo target.exr -D res=64 -o out/fit`` (here ``fit.fit_tf`` on the demo at 8^2, 2
    iterations from the flat start) printed review288's "a gradient with termination=0.001 ... termination=0 gives
    the gradient of the uncut image", which the user could act on only by knowing the option. Now a scene given no
    termination is fitted at 0: no warning, and every loss and fitted point bit for bit those of the same fit of a
    scene given ``termination=0`` itself (the twin: set_options, which the fit leaves as it is); after the fit the
    scene's termination is raycast's default again, and not a given one. The fit at the scene's 1e-3 differs (its
    first loss 0.15225 against 0.15226 at 16^2: rays do terminate here) and warns. Before (UNCUT_FIT False): the
    default fit was the 1e-3 one, warning included.

    review315: on one thread (``one_thread``): a fit's gradient is a scatter-add over the rays' samples, whose
    order on several threads is the order the threads took the kernel's blocks; two 1e-3 fits of this scene
    differed in their points (losses bit for bit) in 1 of 6 runs under ``RCQ_TEST_THREADS=16`` here, CI's 2
    threads failed the default-against-0 comparison (session 31). One thread runs each kernel as one block, in
    one order every run, so the comparisons stay bit for bit. No tolerance on the points is derived from the
    number of terms: Adam's first step is lr g / (|g| + 3.2e-7) (Mitsuba's eps 1e-8 over sqrt(1 - 0.999)), so a
    point whose gradient terms cancel to near 0 moves by up to 2 lr on the gradient's last rounding, a bound
    that needs the terms' magnitudes, which the fit does not give. What the comparisons must still see: the cut
    fit is off the uncut one by 1.4e-5 in its first loss (0.150938 against 0.150952 at 8^2) and by up to 0.022
    in a point (median 2.1e-4 of the 24 colours and opacities that differ)."""
    target = _demo_target()
    default = load_scene(scene_path("demo.xml"), res="8")
    assert "termination" not in default.integrator().options.given
    taken = mi.traverse(default)  # a SceneParameters taken before the fit
    res, points, said, opts = _fit(default, target)
    assert not [m for m in said if CUT in m], said
    assert opts.termination == 1e-3 and "termination" not in opts.given
    assert np.float32(taken["integrator.termination"][0]) == np.float32(1e-3)  # (shows the default, not the fit's 0)
    zero = load_scene(scene_path("demo.xml"), res="8")
    zero.integrator().set_options(termination=0.0)
    res0, points0, said0, opts0 = _fit(zero, target)
    assert res.loss == res0.loss and np.array_equal(points, points0), (res.loss, res0.loss)
    assert opts0.termination == 0.0 and "termination" in opts0.given  # (a given 0 stays the scene's)
    cut = load_scene(scene_path("demo.xml"), res="8")
    cut.integrator().set_options(termination=1e-3)
    res1, points1, said1, opts1 = _fit(cut, target)
    assert res1.loss[0] != res.loss[0], (res1.loss, res.loss)  # the cut changes this scene's image
    assert len([m for m in said1 if "a gradient with termination=0.001" in m]) == 1, said1
    assert opts1.given["termination"] == 1e-3
    # the code before: the default fit at 1e-3, warning of it
    monkeypatch.setattr(fit, "UNCUT_FIT", False)
    before = load_scene(scene_path("demo.xml"), res="8")
    resb, pointsb, saidb, _ = _fit(before, target)
    assert resb.loss == res1.loss and np.array_equal(pointsb, points1)
    assert [m for m in saidb if CUT in m], saidb


def test_the_gradient_within_a_fit_is_the_uncut_ones():
    """review281's CT (a bone cylinder behind soft tissue, its TF's bone opacity 0.9 per voxel), given no
    termination (``mi.load_dict`` without the key): the TF points' opacity gradient within a fit's renders
    (``fit.uncut_renders``) is bit for bit the one of the same scene given ``termination: 0.0`` in its dict, and
    the one at 1e-3 outside, which alone warns, is more than 20 % off it on the bone's two points (28 % and 55 %
    here at 16^2; review281: +45 % and +21 % at its size). The scene's termination is back at the default, not
    given, after it."""
    from tests.test_review288 import _alpha_gradient, _tf_scene, _weights

    res = 16
    W = _weights(res)
    scene = _tf_scene(res=res)
    assert "termination" not in scene.integrator().options.given
    with fit.uncut_renders(scene) as t:
        assert t == 0.0
        g, said = _alpha_gradient(scene, W)
    assert not [m for m in said if CUT in m], said
    assert scene.integrator().options.termination == 1e-3 and "termination" not in scene.integrator().options.given
    g0, _ = _alpha_gradient(_tf_scene(res=res, termination=0.0), W)
    assert np.array_equal(g, g0), (g, g0)
    g1, said1 = _alpha_gradient(scene, W)  # outside: the default's cut
    assert [m for m in said1 if CUT in m], said1
    for k in (4, 5):  # the bone's points, 700 and 1500 HU (at 16^2: -0.00100 and 0.00164 cut, -0.00139 and 0.00106)
        assert abs(g1[k] - g0[k]) > 0.2 * abs(g0[k]), (k, g1, g0)
    # a scene given 1e-3 in its dict keeps it within the fit's renders
    given = _tf_scene(res=res, termination=1e-3)
    with fit.uncut_renders(given) as t:
        assert t == pytest.approx(1e-3)
        g2, said2 = _alpha_gradient(given, W)
    assert [m for m in said2 if CUT in m] and np.array_equal(g2, g1), (g2, g1)


def test_a_termination_the_scene_or_the_command_gives_is_kept_and_warned(tmp_path, capsys, monkeypatch):
    """How "given" is told: the XML's ``<float name="termination" value="0.001"/>`` and ``rcq fit --raycast
    termination=0.001`` are options given (``RaycastOptions.given``), so the fit keeps them and warns once; the
    same command without them renders uncut and warns nothing (before: every one of them warned); ``fit.json``
    says the termination each fit rendered at (0, 1e-3)."""
    from rcq.cli import main

    # (session 35: the fit's two charts, loss.png and tf.png, not drawn: matplotlib took 1.2 to 1.5 s of each fit's
    # 1.8 here, measured, and what is checked is tf.json, fit.json and the warnings)
    monkeypatch.setattr(fit, "loss_plot", lambda *a, **k: None)
    monkeypatch.setattr(fit, "tf_plot", lambda *a, **k: None)
    target = tmp_path / "t.exr"
    write_exr(str(target), _demo_target())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit.run_fit(_demo_xml(tmp_path, termination="0.001"), [str(target)], str(tmp_path / "a"),
                    defines={"res": "8"}, iterations=1)
    assert len([w for w in caught if "a gradient with termination=0.001" in str(w.message)]) == 1, caught
    # (session 35: run_fit without it, unwarned, is test_a_fit_at_the_defaults_renders_uncut_and_does_not_warn's;
    # the command without it below)
    capsys.readouterr()
    assert main(["fit", "demo", str(target), "-D", "res=8", "-o", str(tmp_path / "c"), "--iterations", "1",
                 "--raycast", "termination=0.001", "-q"]) == 0
    err = capsys.readouterr().err
    assert err.count("rcq: warning: raycast: a gradient with termination=0.001") == 1, err
    assert main(["fit", "demo", str(target), "-D", "res=8", "-o", str(tmp_path / "d"), "--iterations", "1",
                 "-q"]) == 0
    err = capsys.readouterr().err
    assert CUT not in err, err
    import json

    assert json.loads((tmp_path / "d" / "fit.json").read_text(encoding="utf-8"))["termination"] == 0.0
    assert json.loads((tmp_path / "c" / "fit.json").read_text(encoding="utf-8"))["termination"] == pytest.approx(1e-3)


def test_fit_help_says_the_termination():
    """``rcq fit --help`` says the fit's renders are uncut unless a termination is given."""
    from rcq.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    text = " ".join(sub.choices["fit"].format_help().split())
    assert "termination=0" in text and "--raycast termination=" in text, text


def test_without_puts_an_option_back_at_its_default():
    """``RaycastOptions.without``: the option back at its default and no longer given, the others as they were
    (a TF object from params.update() kept)."""
    from rcq.options import RaycastOptions

    o = RaycastOptions(termination=0.0, samples_per_voxel=4.0, tf="linear", tf_points="0 0 0 0 0; 1 1 1 1 0.5")
    w = o.without("termination")
    assert w.termination == 1e-3 and "termination" not in w.given
    assert w.samples_per_voxel == 4.0 and np.array_equal(w.tf.points, o.tf.points) and set(w.given) == set(o.given) - {
        "termination"}
    t = o.with_traversed({"tf_points_alpha": np.array([0.1, 0.2])}).without("termination")
    assert isinstance(t.given["tf"], transfer.LinearTF) and np.allclose(t.tf.points[:, 4], [0.1, 0.2])


# -- 2. a fog and other units ----------------------------------------------------------------------------------
def _units(said):
    return [w for w in said if "written for other units" in w]


def _data(lo, hi):
    d = np.random.default_rng(2).uniform(lo, hi, (16, 16, 16)).astype(np.float32)
    d[0, 0, 0], d[-1, -1, -1] = lo, hi
    return d


@pytest.mark.parametrize("points", [
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.004",                          # scenes/fog.xml's fog, two points
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.004; 2 0.4 0.4 0.45 0.004",    # three
    "0 1 1 1 1; 1 1 1 1 1",                                                 # opaque everywhere (exact: no bound)
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.00401",                        # nearly: flat by review297's bound
])
def test_a_fog_on_data_beyond_its_points_is_not_told_other_units(monkeypatch, points):
    """review297's note: a TF constant on purpose (the same colour and opacity at every point: a fog) on data
    beyond its points (its points 0 and 1, the data in [100, 1000]) warned "no voxel lies between the TF's first
    and last points; the TF may be written for other units", though a constant TF classifies every value alike
    in any unit. Now no such warning (nor any other, but an opaque one's faces). The third is opaque everywhere:
    review297's bound has nothing to say there (opacity 1), the points' exact equality does. The fourth's opacity
    moves by 1e-5: its pixel bound dsigma / sigma_min = (-ln(1 - 0.00401) + ln(1 - 0.004)) / -ln(1 - 0.004) =
    2.50e-3 is under one 8-bit step, 1/255 = 3.92e-3. Before
    (FLAT_TF_ANY_UNITS False): warned, each."""
    tf = transfer.LinearTF(transfer.parse_points(points))
    d = _data(100.0, 1000.0)
    said = check.tf_warnings(d, tf)
    assert _units(said) == [], said
    assert all("grid's faces" in w for w in said), said
    monkeypatch.setattr(check, "FLAT_TF_ANY_UNITS", False)
    assert len(_units(check.tf_warnings(d, tf))) == 1


@pytest.mark.parametrize("points", [
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.5",      # the opacity ramps
    "0 0.4 0.4 0.45 0.004; 1 0.9 0.4 0.45 0.004",    # the colour alone does (red 0.4 -> 0.9)
    "0 0 0 0 0; 1 0.4 0.4 0.45 0.004",               # transparent to fog (fog.xml's first two points)
])
def test_a_tf_that_is_not_constant_on_data_beyond_its_points_still_warns(points):
    """The twin: the same data under TFs that are not constant (by their opacity, by their colour alone: a
    colour spread of 0.5, over 1/255; fog.xml's ramp from transparent) still warn "written for other units"."""
    tf = transfer.LinearTF(transfer.parse_points(points))
    assert not check._flat_everywhere(tf)
    assert len(_units(check.tf_warnings(_data(100.0, 1000.0), tf))) == 1


def test_flat_everywhere_at_hard_inputs():
    """The predicate alone: a one-point TF is flat; a window (transparent outside) is not, even of opacity 0
    inside; a red of 0 and 1/255 exactly over a point pair of one opacity is not flat (review297's bound is
    strict: dc < 1/255, and the extinction term is 0), 0 and 1/512 is."""
    one = transfer.LinearTF(transfer.parse_points("5 0.2 0.3 0.4 0.5"))
    assert check._flat_everywhere(one)
    w = transfer.WindowTF(lo=0.0, hi=1.0, alpha=0.5, color=(1.0, 1.0, 1.0), outside_color=(0.0, 0.0, 0.0))
    assert not check._flat_everywhere(w)
    step = transfer.LinearTF(np.array([[0, 0, 0.5, 0.5, 0.1], [1, 1 / 255, 0.5, 0.5, 0.1]], np.float64))
    assert not check._flat_everywhere(step)
    half = transfer.LinearTF(np.array([[0, 0, 0.5, 0.5, 0.1], [1, 1 / 512, 0.5, 0.5, 0.1]], np.float64))
    assert check._flat_everywhere(half)


def test_a_fog_scene_with_data_beyond_its_points_renders_unwarned(tmp_path, capsys):
    """End to end: ``rcq render`` of a scene whose grid holds [100, 1000] under a two-point fog TF prints no
    "other units" warning; the same scene with the fog ramping from transparent does."""
    from rcq.cli import main
    from rcq.io.volfile import write_vol

    write_vol(str(tmp_path / "d.vol"), _data(100.0, 1000.0))
    xml = """<scene version="3.0.0">
    <default name="tfp" value="0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.004"/>
    <integrator type="raycast"><string name="tf" value="linear"/><string name="tf_points" value="$tfp"/></integrator>
    <sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/>
    </transform><film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film></sensor>
    <shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
    <volume type="gridvolume" name="sigma_t"><string name="filename" value="d.vol"/></volume></medium></shape>
</scene>"""
    (tmp_path / "s.xml").write_text(xml, encoding="utf-8")
    capsys.readouterr()
    assert main(["render", str(tmp_path / "s.xml"), "-o", str(tmp_path / "a.exr"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "other units" not in err, err
    assert main(["render", str(tmp_path / "s.xml"), "-D", "tfp=0 0 0 0 0; 1 0.4 0.4 0.45 0.004",
                 "-o", str(tmp_path / "b.exr"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "other units" in err, err
