"""review121: scenes written as Mitsuba users write them (a medium declared by id and referenced with
``<ref name="interior" id=.../>``, a volpath integrator with its own settings), given to ``rcq compare``.

Raycast agreed with volpath on every scene tried (the report lists them with their numbers); what was wrong was
compare's handling of the scene's own volpath settings:

- a volpath with ``hide_emitters=true`` was compared as if it showed the sky (both renderers drew it);
- with ``hide_emitters`` on raycast (its XML or ``--raycast``) volpath's speed rows hid the sky but were measured
  against a raycast reference that showed it: RMSE 0.85 at every spp;
- an absorbing medium with the emitters hidden renders 0 in every pixel in both, and compare PASSED on that;
- a volpath of ``max_depth=1`` (no scattered light in the scene's own image) was tested at max_depth 2 without
  a word.
"""

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.compare import max_depth_note, run_compare, scene_path_tracer_settings
from rcq.errors import OptionError, SceneError
from rcq.io.scene import integrator_name, load_scene, render
from tests.conftest import no_figures, scene_path


def _user_scene(tmp_path, integrator: str, albedo: float = 0.8,
                phase: str = '<phase type="hg"><float name="g" value="0.3"/></phase>') -> str:
    """A Mitsuba user's scene: the bundled absorb.vol as sigma_t of a medium declared at the top level with an
    id and referenced by the cube, under a constant sky and a sun, the integrator as given."""
    vol = scene_path("data/absorb.vol")
    path = tmp_path / "smoke.xml"
    path.write_text(f"""<scene version="3.0.0">
    {integrator}
    <sensor type="perspective">
        <string name="fov_axis" value="smaller"/>
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
    <emitter type="directional"><vector name="direction" value="-0.5, -1, -0.3"/>
        <rgb name="irradiance" value="3"/></emitter>
    <medium type="heterogeneous" id="smoke">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="{vol}"/>
            <boolean name="accel" value="false"/>
            <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
        </volume>
        <float name="albedo" value="{albedo}"/>
        {phase}
        <float name="scale" value="6"/>
    </medium>
    <shape type="cube"><bsdf type="null"/><ref name="interior" id="smoke"/></shape>
</scene>
""")
    return str(path)


VOLPATH_HIDE = ('<integrator type="volpath"><integer name="max_depth" value="2"/>'
                '<boolean name="hide_emitters" value="true"/></integrator>')


def test_compare_takes_the_scenes_volpath_hide_emitters(tmp_path, monkeypatch):
    """A user's scene has ``<integrator type="volpath">`` with ``hide_emitters=true`` (the sky left out of the
    image, as Mitsuba's docs show it) and they run ``rcq compare`` on it. Before: compare built its raycast from
    raycast's defaults and its volpath with raycast's hide_emitters, false, so both drew the sky the scene hides,
    without a word: raycast's image mean in the report 0.864 against the scene's own volpath image's 0.130
    (this scene, 16x16). Now the scene's hide_emitters is carried to both renderers, said in a line, and the
    report's image mean is the scene's own (0.126; within 15 %: the scene's volpath at 64 spp)."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    path = _user_scene(tmp_path, VOLPATH_HIDE)
    lines = []
    # res 8 (16 before review210, the test 29 s -> 7 s on a loaded machine): the image mean is over the same
    # framing at any film size (a square film, fov_axis smaller); at 8^2 mean 0.1254 against the scene's own
    # 0.1297 (-3.3 %, the bound 15 %), the agreement passed, as at 16^2 (0.126)
    # volpath_spp 16 (64 before session 34): the agreement's batches are 6 x 16 spp, its t statistic takes their
    # own spread, so its false-failure rate is the same; the sky the scene hides is carried or not whatever the spp
    result = run_compare(path, str(tmp_path / "out"), res=8, quick=True, progress=lines.append, volpath_spp=16)
    assert any("hides the emitters seen directly (hide_emitters=true)" in line for line in lines), lines
    assert result["scene_raycast_options"] == {"hide_emitters": True}
    assert result["agreement"]["passed"], result["agreement"]
    scene = load_scene(path)
    own = render(scene, spp=64, seed=3)[..., :3].mean()  # the scene's own image: volpath, the sky hidden
    mean = result["environment_scattering"]["mean_with"]  # compare's raycast image, its mean
    assert own < 0.3 and abs(mean / own - 1) < 0.15, (mean, own)
    # (session 34) volpath's speed rows are measured against compare's raycast, which hides the sky as the scene
    # does: their RMSE below 0.3 and falling with spp. Against a reference that showed the sky it would be at least
    # the means' difference, 0.864 - 0.130 = 0.73 (the --raycast hide_emitters case of
    # test_volpath_rows_are_measured_against_a_reference_that_hides_the_emitters_too, now in the slow tier)
    rows = [r for r in result["rows"] if r["method"] == "volpath"]
    assert rows and all(r["rmse"] < 0.3 for r in rows), [(r["setting"], r["rmse"]) for r in rows]
    assert rows[-1]["rmse"] < rows[0]["rmse"]
    # (session 34) the sky's single scattering's share of the image, reported (as
    # tests/test_compare.py::test_compare_reports_the_environments_share checks, now in the slow tier): the sky is
    # hidden from the camera, not from the medium, and lights it from every side (radiance 1, against the sun's
    # irradiance 3 from one): measured 0.866 at 8^2; 0 with the sky's term left out
    share = result["environment_scattering"]["share"]
    assert 0.6 < share < 0.98, share
    assert any("environment's single scattering" in line and "of the image's light" in line for line in lines), lines


def test_an_explicit_raycast_hide_emitters_false_wins_over_the_scenes():
    """``--raycast hide_emitters=false`` on such a scene keeps the sky (the user's flag is the last word); a
    volpath that shows the sky, and a raycast scene (its options are its XML's), carry nothing."""
    hide = mi.load_dict({"type": "volpath", "hide_emitters": True})
    assert scene_path_tracer_settings(hide, {"hide_emitters": False}) is None
    assert scene_path_tracer_settings(mi.load_dict({"type": "volpath"}), None) is None
    assert scene_path_tracer_settings(mi.load_dict({"type": "raycast", "hide_emitters": True}), None) is None
    own, line = scene_path_tracer_settings(mi.load_dict({"type": "volpathmis", "hide_emitters": True}), None)
    assert own == {"hide_emitters": True} and "scene's volpathmis hides" in line


# slow tier (session 34): the default run keeps volpath's rows measured against a reference that hides the emitters
# in tests/test_review121.py::test_compare_takes_the_scenes_volpath_hide_emitters (the scene's own hide_emitters)
@pytest.mark.slow
def test_volpath_rows_are_measured_against_a_reference_that_hides_the_emitters_too(tmp_path):
    """``rcq compare`` of a raycast scene with ``--raycast hide_emitters=true``. Before: volpath's speed rows
    rendered with the sky hidden (volpath took raycast's hide_emitters) but their reference was raycast's
    defaults, the sky shown: RMSE 0.85 at every spp (0.847 at 4, 0.845 at 64 on a 32x24 view), volpath's time to
    an RMSE of 0.01 extrapolated to 760 s, 2.7e4 times raycast's. Now the reference hides them too: volpath's
    RMSE falls with spp (0.034 at 4, 0.0095 at 64 there; on this 16x16 scene 0.12 at 4 and 0.032 at 64, before
    0.82 and more), each row below 0.3 here."""
    path = _user_scene(tmp_path, '<integrator type="raycast"/>')
    # res 8 (16 before review210, 27 s -> 8 s loaded): a pixel's noise is its spp's, not the film's size; at 8^2
    # the rows' RMSE 0.108, 0.062, 0.028 at 4, 16, 64 spp (16^2: 0.12 at 4, 0.032 at 64), the bound 0.3
    # volpath_spp 16 (session 34; 64 before): the rows at 4 and 16 spp (RMSE 0.108 and 0.062 at 8^2 before, and
    # falling), against 0.82 and more with the reference that showed the sky
    result = run_compare(path, str(tmp_path / "out"), res=8, quick=True, progress=lambda line: None,
                         raycast_options={"hide_emitters": True}, volpath_spp=16)
    rows = [r for r in result["rows"] if r["method"] == "volpath"]
    assert rows and all(r["rmse"] < 0.3 for r in rows), [(r["setting"], r["rmse"]) for r in rows]
    assert rows[-1]["rmse"] < rows[0]["rmse"]  # Monte Carlo noise, falling with spp


def test_an_absorbing_medium_with_the_emitters_hidden_is_refused(tmp_path):
    """The same scene with albedo 0 and ``hide_emitters=true`` (on volpath, or ``--raycast``): the sky seen
    through the medium is the only light an absorbing medium shows, so both renderers draw 0 in every pixel.
    Before: compare rendered it all and said ``PASS: raycast and volpath agree`` (on zeros; its volpath rows'
    RMSE 0.66, measured against a reference that showed the sky). Now it is refused before rendering, naming
    hide_emitters, where it came from, and what to change."""
    with pytest.raises(OptionError, match=r"hide_emitters=true \(from the scene's volpath\) with media that only "
                                          r"absorb \(albedo 0\).*PASS on nothing"):
        run_compare(_user_scene(tmp_path, VOLPATH_HIDE, albedo=0.0), str(tmp_path / "a"), res=16, quick=True,
                    progress=lambda line: None)
    with pytest.raises(OptionError, match=r"hide_emitters=true \(from --raycast\)"):
        run_compare(_user_scene(tmp_path, '<integrator type="volpath"/>', albedo=0.0), str(tmp_path / "b"),
                    res=16, quick=True, progress=lambda line: None, raycast_options={"hide_emitters": True})


def test_a_volpath_of_max_depth_1_is_said_to_leave_the_scattering_out(tmp_path, monkeypatch):
    """``rcq compare scatter -D max_depth=1``: the scene's volpath stops before the first scattering, so its own
    image holds no scattered light (its medium pixels' mean 17.7 % below raycast's on a user's scene with a
    constant sky), while compare tests raycast's single scattering against volpath at max_depth 2. Before: not
    a word (the agreement line says max_depth=2). Now a NOTE says so; none at max_depth 2 or -1, nor for
    absorption only."""
    from rcq.analysis import compare

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop

    lines = []
    # res 8 (16 before review210): the NOTE is decided from the scene's integrator, not from any image; (session 34)
    # it is said before the agreement's first render, which is stopped here (the whole compare before, 16 s cold)
    monkeypatch.setattr(compare, "render_batches", stop)
    with pytest.raises(Stop):
        run_compare(scene_path("scatter.xml"), str(tmp_path / "out"), res=8, quick=True, progress=lines.append,
                    defines={"max_depth": "1"})
    assert any(line.startswith("NOTE: the scene's volpath has max_depth=1") for line in lines), lines


def test_max_depth_note_says_when_the_scenes_volpath_leaves_the_scattering_out():
    """The NOTE of the test above, of max_depth_note alone: said for max_depth 0 and 1, of volpath, volpathmis and
    prbvolpath; none at 2 or -1, nor for absorption only."""
    assert "volpath has max_depth=1" in max_depth_note(mi.load_dict({"type": "volpath", "max_depth": 1}), True)
    for depth in (2, -1):
        assert max_depth_note(mi.load_dict({"type": "volpath", "max_depth": depth}), True) is None
    assert max_depth_note(mi.load_dict({"type": "volpath", "max_depth": 1}), False) is None
    assert "max_depth=0: its own image holds nothing" in max_depth_note(
        mi.load_dict({"type": "volpathmis", "max_depth": 0}), True)
    assert "prbvolpath has max_depth=1" in max_depth_note(mi.load_dict({"type": "prbvolpath", "max_depth": 1}), True)


def test_volpathmis_and_prbvolpath_are_named_so():
    """Mitsuba 3.9.1's volpathmis prints itself ``VolumetricMisPathIntegrator[...]`` (its class
    ``VolpathMisIntegratorImpl``), prbvolpath ``PRBVolpathIntegrator[...]``; rcq's table had
    ``VolumetricMISPathIntegrator`` and no prbvolpath, so messages (``rcq render``'s warnings about such a
    scene) named them ``VolumetricMisPathIntegrator`` and ``PRBVolpathIntegrator``. Now by their XML names."""
    assert integrator_name(mi.load_dict({"type": "volpathmis"})) == "volpathmis"
    assert integrator_name(mi.load_dict({"type": "prbvolpath"})) == "prbvolpath"
    assert integrator_name(mi.load_dict({"type": "volpath"})) == "volpath"


def test_a_phase_function_raycast_does_not_scatter_is_refused_naming_the_medium_and_the_remedy(tmp_path):
    """A user's atmosphere: the medium ``smoke`` (declared by id, referenced by an unnamed cube) with
    ``<phase type="rayleigh"/>``, rendered by raycast. Before: ``single scattering knows the 'isotropic' and
    'hg' phase functions, not RayleighPhaseFunction``: Mitsuba's class name, no medium, nothing to write
    instead. Now the XML type, the medium's id, and the three ways on (hg, isotropic, albedo 0); albedo 0
    renders (no scattering, no phase function read). (review238: rayleigh scatters now, by Mitsuba's own eval and
    sample, as tabphase; an sggx, in a homogeneous medium here, is the phase function refused: in a heterogeneous one
    its extinction depends on the direction, refused as such, test_review238.)"""
    import re

    S = np.zeros((2, 2, 2, 6), np.float32)
    S[..., :3] = 1.0
    mi.VolumeGrid(S).write(str(tmp_path / "S.vol"))
    tab = (f'<phase type="sggx"><volume type="gridvolume" name="S"><string name="filename" '
           f'value="{tmp_path / "S.vol"}"/></volume></phase>')

    def _user_scene(tmp_path, integrator, **kw):  # the medium homogeneous: its sigma_t one value
        path = globals()["_user_scene"](tmp_path, integrator, **kw)
        text = re.sub(r'<medium type="heterogeneous" id="smoke">\s*<volume name="sigma_t".*?</volume>',
                      '<medium type="heterogeneous" id="smoke"><float name="sigma_t" value="1.5"/>',
                      open(path, encoding="utf-8").read(), flags=re.S)
        open(path, "w", encoding="utf-8").write(text.replace('type="heterogeneous" id="smoke"',
                                                              'type="homogeneous" id="smoke"'))
        return path

    path = _user_scene(tmp_path, '<integrator type="raycast"/>', phase=tab)
    with pytest.raises(SceneError, match=r"not SGGXPhaseFunction \(<phase type=\"sggx\">, of the medium "
                                         r"'smoke'\): give it <phase type=\"hg\">.*isotropic.*or albedo 0"):
        render(load_scene(path), spp=1)
    path = _user_scene(tmp_path, '<integrator type="raycast"/>', albedo=0.0, phase=tab)
    assert np.isfinite(render(load_scene(path), spp=1)).all()
