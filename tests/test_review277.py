"""review277: fixes from a Mitsuba user's reading (review270): ``--raycast`` on a raycast nested in ``aov``, a
homogeneous medium's step, the step-loss warning's spam and where it points."""

from __future__ import annotations

import numpy as np
import pytest

from rcq import io
from rcq.cli import main

#: review270's sC_rc.xml: an ``aov`` (depth, normal) around ``$integ``, a homogeneous sphere (sigma_t 1.5, albedo
#: rgb 0.9/0.7/0.5, hg g = 0.4) under a spot light; ``f`` a <default> left out of raycast unless given
AOV_SCENE = """<scene version="3.0.0">
    <default name="integ" value="raycast"/>
    <default name="res" value="16"/>
    <integrator type="aov">
        <string name="aovs" value="dd.y:depth,nn:sh_normal"/>
        <integrator type="$integ" name="main"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/><integer name="height" value="$res"/>
            <string name="pixel_format" value="rgba"/><rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="spot">
        <transform name="to_world"><lookat origin="2, 2, 2" target="0, 0, 0" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="10, 8, 6"/>
        <float name="cutoff_angle" value="20"/>
    </emitter>
    <shape type="sphere">
        <float name="radius" value="0.9"/>
        <bsdf type="null"/>
        <medium type="homogeneous" name="interior">
            <rgb name="albedo" value="0.9, 0.7, 0.5"/>
            <float name="sigma_t" value="1.5"/>
            <phase type="hg"><float name="g" value="0.4"/></phase>
        </medium>
    </shape>
</scene>
"""


def _channels(path) -> list[str]:
    import mitsuba as mi

    b = mi.Bitmap(str(path))
    return [b.struct_()[i].name for i in range(b.channel_count())]


def test_raycast_options_reach_a_raycast_nested_in_aov_and_keep_its_aovs(tmp_path, capsys):
    """A user wrapped raycast in Mitsuba's ``aov`` (depth and normals) and ran ``rcq render sC_rc.xml -D
    integ=raycast --raycast samples_per_voxel=16``: refused "this scene's integrator is aov: add --integrator
    raycast", whose advice rendered raycast alone, the EXR's channels RGBA only (the plain render's: RGBA, dd.y.T,
    nn.X/Y/Z, main.*). Now the nested raycast takes the options and the AOVs are kept; the options have effect:
    f = 2 and f = 16 (set both explicitly) differ by the single-scattering quadrature's loss (19 % at f = 2 on
    this sphere, review270), and the f = 16 render's colour equals that of the same scene with raycast alone
    (not wrapped) at f = 16 (the aov's main.* is its inner integrator's image)."""
    scene = tmp_path / "s.xml"
    scene.write_text(AOV_SCENE)
    out = {}
    for f in (2, 16):
        exr = tmp_path / f"f{f}.exr"
        rc = main(["render", str(scene), "--raycast", f"samples_per_voxel={f}", "-o", str(exr), "--spp", "4"])
        assert rc == 0, capsys.readouterr().err
        names = _channels(exr)
        assert {"dd.y.T", "nn.X", "nn.Y", "nn.Z", "main.R"} <= set(names), names
        out[f] = io.read_exr(str(exr))
    r2, r16 = float(out[2][..., 0].mean()), float(out[16][..., 0].mean())
    assert r16 > 0.0 and r2 < 0.9 * r16, (r2, r16)  # f = 2 loses about 19 % of the scattered light
    plain = tmp_path / "plain.xml"
    plain.write_text(AOV_SCENE.replace('<integrator type="aov">', '<integrator type="$integ" name="main"/><!--')
                     .replace('<integrator type="$integ" name="main"/>\n    </integrator>', '-->', 1))
    exr = tmp_path / "plain.exr"
    assert main(["render", str(plain), "--raycast", "samples_per_voxel=16", "-o", str(exr), "--spp", "4"]) == 0
    np.testing.assert_allclose(io.read_exr(str(exr))[..., :3], out[16][..., :3], rtol=1e-5, atol=1e-7)


def test_raycast_options_on_an_aov_of_volpath_name_what_integrator_raycast_drops(tmp_path, capsys):
    """The advice stays where no raycast is nested (aov around volpath), and says that raycast alone drops the
    AOVs."""
    scene = tmp_path / "s.xml"
    scene.write_text(AOV_SCENE)
    rc = main(["render", str(scene), "-D", "integ=volpath", "--raycast", "samples_per_voxel=16",
               "-o", str(tmp_path / "x.exr")])
    err = capsys.readouterr().err
    assert rc == 2 and "add --integrator raycast" in err and "AOVs are not written" in err, err


def test_sweep_takes_a_raycast_nested_in_aov(tmp_path, capsys, monkeypatch):
    """``rcq sweep sC_rc.xml -D integ=raycast --param samples_per_voxel=2,4`` was refused ("the scene's
    integrator is not raycast (AOVIntegrator)"); now it sweeps the nested raycast (sweep writes the colour alone,
    as of any scene)."""
    # (session 36: one warm render a setting and no contact sheet drawn, as session 35's
    # test_review223.py::test_fresh_keeps_the_users_own_earlier_folder: what is checked is the files and lines)
    from rcq.analysis import plots
    from rcq.analysis import sweep as _sw

    monkeypatch.setattr(_sw, "WARM_MIN", 1)
    monkeypatch.setattr(_sw, "WARM_SECONDS", 0.0)
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    scene = tmp_path / "s.xml"
    scene.write_text(AOV_SCENE)
    rc = main(["sweep", str(scene), "-D", "res=8", "--param", "samples_per_voxel=2,16", "--spp", "2",
               "-o", str(tmp_path / "sw"), "-q"])
    assert rc == 0, capsys.readouterr().err
    a, b = (io.read_exr(str(tmp_path / "sw" / f"samples_per_voxel-{f}.exr")) for f in (2, 16))
    assert float(b[..., 0].mean()) > 0.0 and float(a[..., 0].mean()) < 0.9 * float(b[..., 0].mean())


def _plain(integrator: str) -> str:
    """AOV_SCENE with ``integrator`` (XML) in place of the aov."""
    head, rest = AOV_SCENE.split('    <integrator type="aov">', 1)
    return head + integrator + rest.split("    </integrator>\n", 1)[1]


def _mean_and_warnings(xml: str, tmp_path, spp: int, seeds=(0,)):
    import warnings

    import mitsuba as mi

    path = tmp_path / "plain.xml"
    path.write_text(xml)
    scene = mi.load_file(str(path), res=16)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        means = [np.array(mi.render(scene, spp=spp, seed=s))[..., :3].mean(axis=(0, 1)) for s in seeds]
    said = [str(w.message) for w in caught if "single scattering" in str(w.message)]
    return np.mean(means, axis=0), np.std(means, axis=0, ddof=1) / np.sqrt(len(seeds)) if len(seeds) > 1 else 0, said


@pytest.mark.parametrize("switch", [True, False])
def test_a_homogeneous_medium_at_the_default_rate_matches_volpath(tmp_path, monkeypatch, switch):
    """review270's sphere (sigma_t 1.5, 1.8 across: one voxel of optical depth 2.7; albedo 0.9/0.7/0.5, hg 0.4)
    under a spot light, raycast at its defaults: before, samples_per_voxel=2 took 2 steps of depth 1.35, each losing
    1 - sech(0.675) = 19.1 % of its scattered light, and the image's R was 0.00305 against volpath max_depth=2's
    0.00389 (22 % dark), with a warning. Now (CONSTANT_MEDIUM_RATE) the medium is marched at 16 (13.5 meets 0.5 %:
    2.7 / 0.2004), no warning, R 0.00388 (measured: within 0.3 % of volpath in every channel). The check: each
    channel within 1.5 % of volpath (4 x 512 spp, whose standard error is about 0.2 %) and 4 standard errors; with
    the switch off (the code before) the image is more than 10 % dark and warned of."""
    import rcq.renderer as renderer

    monkeypatch.setattr(renderer, "CONSTANT_MEDIUM_RATE", switch)
    vp, se, _ = _mean_and_warnings(_plain('<integrator type="volpath"><integer name="max_depth" value="2"/>'
                                          '</integrator>\n'), tmp_path, 512, seeds=(1, 2, 3, 4))
    rc, _, said = _mean_and_warnings(_plain('<integrator type="raycast"/>\n'), tmp_path, 16)
    if switch:
        assert said == [], said
        assert np.all(np.abs(rc / vp - 1.0) < 0.015) and np.all(np.abs(rc - vp) < 4 * se + 1e-3 * vp), (rc, vp, se)
    else:
        assert len(said) == 1 and "set samples_per_voxel to 16 or more" in said[0], said
        assert np.all(rc < 0.9 * vp), (rc, vp)


def test_a_given_rate_is_kept_and_warned_of():
    """samples_per_voxel given (2, in the XML or Python) is the rate the medium is marched at, warned of as before
    (the step's loss 19.1 %); an absorbing medium (albedo 0) keeps the default."""
    import warnings

    import mitsuba as mi

    from rcq.renderer import scatter_step_error

    base = {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
            "sun": {"type": "directional", "direction": [0, 0, -1], "irradiance": 1.0}}

    def rate(integrator, albedo=0.9):
        scene = mi.load_dict({**base, "integrator": integrator,
                              "ball": {"type": "sphere", "radius": 0.9, "to_world": mi.ScalarTransform4f().translate(
                                  [0, 0, 4]), "bsdf": {"type": "null"},
                                       "interior": {"type": "homogeneous", "sigma_t": 1.5, "albedo": albedo}}})
        r = scene.integrator().renderer
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            f = r.medium_options(scene, r.grids(scene)[0]).samples_per_voxel
        return f, [str(w.message) for w in caught if "single scattering" in str(w.message)]

    assert rate({"type": "raycast"}) == (16.0, [])  # 2.7 / 0.2004 = 13.5, the next rate users set
    f, said = rate({"type": "raycast", "samples_per_voxel": 2})
    assert f == 2.0 and len(said) == 1 and "loses about 19.1 %" in said[0], said
    assert rate({"type": "raycast"}, albedo=0.0) == (2.0, [])
    assert abs(scatter_step_error(2.7 / 16) - 0.003549) < 1e-6  # what 16 loses: under the 0.5 % target


def _fit_scene(data):
    import mitsuba as mi

    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 2.0,
                              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


@pytest.mark.parametrize("once", [True, False])
def test_a_fits_loop_is_warned_once_per_medium_at_the_users_line(monkeypatch, once):
    """review270's loop (a 16^3 grid, 5 sensors, 8 steps) printed 31 step-loss warnings (~780 characters each) in 40
    renders, each new because its numbers moved with the density, and each pointed into rcq/renderer.py
    (``grids = self.grids(scene)``). Here an 8^3 grid (values 1 to 1.5 in a pattern: not constant) of scale 2 under
    a sky, rendered after each of 5 updates of its data (x 1.0, 1.1, 1.2, 1.3, 2.4): the rate it needs grows with
    the extinction, under 2x over the first four (one warning), 2.4x at the fifth (a second). Each names this
    file, the line of ``mi.render``. STEP_LOSS_ONCE off (the code before): 5 warnings."""
    import warnings

    import mitsuba as mi

    import rcq.renderer as renderer

    monkeypatch.setattr(renderer, "STEP_LOSS_ONCE", once)
    i = np.arange(8, dtype=np.float32)
    base = (1.0 + 0.5 * ((i[:, None, None] + i[None, :, None] + i[None, None, :]) % 3) / 2.0)[..., None]
    scene = _fit_scene(base)
    params = mi.traverse(scene)
    key = "cube.interior_medium.sigma_t.data"
    caught_all = []
    for k in (1.0, 1.1, 1.2, 1.3, 2.4):
        params[key] = mi.TensorXf(base * k)
        params.update()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            mi.render(scene, spp=1)
        caught_all += [w for w in caught if "single scattering" in str(w.message)]
    assert len(caught_all) == (2 if once else 5), [str(w.message)[:60] for w in caught_all]
    assert all(w.filename == __file__ for w in caught_all), {w.filename for w in caught_all}


def test_the_stacklevel_names_the_first_frame_outside_rcq():
    """caller_stacklevel counts the frames from its caller to the first outside rcq, Mitsuba and Dr.Jit: called
    from a test (this file) it is 1, the test's own line."""
    import warnings

    from rcq.errors import caller_stacklevel

    assert caller_stacklevel() == 1
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.warn("here", stacklevel=caller_stacklevel())
    assert caught[0].filename == __file__


def test_the_step_loss_warning_says_where_it_is_an_upper_estimate():
    """The tutorial's cloud (Mitsuba's volume.vol at scale 40) was told "a step loses about 9.5 % of its scattered
    light; set samples_per_voxel to 12" at f = 2, where the measured loss is 0.08 % (sky) and 0.05 % (sun) against
    f = 16 (review270; benchmarks/review277_steploss.py). The estimate (1 - sech(x / 2) of the extinction's
    self-weighted rms) is the loss of an even density; where the density varies the warning now says it is an upper
    estimate, often far above the loss. Here an 8^3 grid of 1 and 1.5 (not constant) is told so; a constant one
    (review132's 3^3 case, f = 2 given) is not."""
    import warnings

    import mitsuba as mi

    i = np.arange(8, dtype=np.float32)
    uneven = (1.0 + 0.5 * ((i[:, None, None] + i[None, :, None] + i[None, None, :]) % 2))[..., None]
    for data, told in ((uneven, True), (np.ones((3, 3, 3, 1), np.float32), False)):
        scene = _fit_scene(data)
        scene.integrator().renderer.set_options(samples_per_voxel=2)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            mi.render(scene, spp=1)
        said = [str(w.message) for w in caught if "single scattering" in str(w.message)]
        assert len(said) == 1, said
        assert ("it is an upper estimate, often far above the loss" in said[0]) == told, said[0]


def test_integrator_raycast_on_prbvolpath_names_the_multiple_scattering_it_drops(tmp_path, capsys):
    """``rcq render --integrator raycast`` of a prbvolpath scene (max_depth -1) said "whose settings
    are not used" alone; it now names max_depth=-1 and the multiple scattering raycast leaves out."""
    scene = tmp_path / "p.xml"
    scene.write_text(_plain('<integrator type="prbvolpath"><integer name="max_depth" value="-1"/></integrator>\n'))
    rc = main(["render", str(scene), "--integrator", "raycast", "-o", str(tmp_path / "x.exr"), "--spp", "1"])
    err = capsys.readouterr().err
    assert rc == 0 and "its max_depth=-1: multiple scattering, which raycast leaves out" in err, err


def test_compare_and_study_read_a_raycast_nested_in_aov(tmp_path):
    """rcq compare took an aov's nested raycast as no raycast: its XML options left out of the agreement (own
    options {}) and a TF on it not refused (volpath has no TF); rcq study said "integrator is aov: studied with
    raycast's defaults". Both now read the nested raycast: its tf refused by compare's check, its
    samples_per_voxel=8 the study's."""
    import mitsuba as mi

    from rcq.analysis.compare import _check_comparable
    from rcq.analysis.study import study_scene
    from rcq.errors import OptionError

    tf = AOV_SCENE.replace('<integrator type="$integ" name="main"/>',
                           '<integrator type="$integ" name="main"><string name="tf" value="window"/>'
                           '<float name="tf_lo" value="0.2"/><float name="tf_hi" value="0.4"/></integrator>')
    path = tmp_path / "tf.xml"
    path.write_text(tf)
    with pytest.raises(OptionError, match="transfer function"):
        _check_comparable(mi.load_file(str(path)))
    f8 = AOV_SCENE.replace('<integrator type="$integ" name="main"/>', '<integrator type="$integ" name="main">'
                           '<float name="samples_per_voxel" value="8"/></integrator>')
    path = tmp_path / "f8.xml"
    path.write_text(f8)
    said = []
    _, options, physical, _ = study_scene(str(path), {}, 8, notice=said.append)
    assert not any("studied with raycast" in s for s in said), said
    assert physical and options.samples_per_voxel == 8.0 and options.given.get("samples_per_voxel") == 8.0, said
