r"""review238: what last session's users found refused, made to work or refused with what to do.

1. ``rcq compare -s/--sensor``: a scene with several sensors was tested on its first sensor alone (a NOTE); now
   ``-s N`` picks the sensor for both rcq's render and volpath's, an index out of range names the number of sensors.
2. Physical mode's single scattering refused the ``rayleigh``, ``tabphase`` and ``blendphase`` phase functions; now
   the kernel evaluates and samples the medium's own Mitsuba phase object (as volpath does), the float64 twin their
   formulas (Mitsuba's ``src/phase/rayleigh.cpp``, ``tabphase.cpp``, ``blendphase.cpp``; no call of Mitsuba's eval),
   each checked against ``volpath`` by ``rcq compare``; a heterogeneous medium with an ``sggx`` (its extinction
   depends on the direction) is refused saying so (it failed rcq's own grid check, "please report this scene").
3. A coloured ``sigma_t`` (a 3-channel gridvolume, an ``<rgb>`` of unequal channels): volpath estimates each
   channel with its own extinction and a ray caster's per-channel transmittance would be exact too, but rcq's march
   composites one opacity for every channel: still refused, the message now says how to render the image exactly
   (one render per channel, that channel kept; checked against volpath) or with volpath.
4. ``DEVICE_ENTRIES`` (review217): ``tf_gradient`` converted the replay's entries' adjoint to ``mi.Float`` whatever
   path ``tf_adjoint`` then took, so where it took its NumPy branch (no fused walk: ``FUSED_WALK`` off, a leveled
   table without ``LEVELED_FUSED``, ``method`` "lanes" or "pieces") the arrays were copied to NumPy there again;
   now it hands NumPy where the NumPy branch reads them (the code before), the same values.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import compare_verdict, grid_scene

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"


# -- 1. rcq compare -s/--sensor -----------------------------------------------------------------------------------
def _two_cameras(tmp_path):
    """test_review223's user scene: a fog's cube, a camera outside it, and a second, ``inside``, in the fog (its
    ``<ref id="fog" name="medium"/>``, Mitsuba's default gaussian film filter)."""
    from tests.test_review223 import _INSIDE, _TWO_CAMERAS

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0
    mi.VolumeGrid(np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.1).astype(np.float32)[..., None]
                  ).write(str(tmp_path / "data" / "fog.vol"))
    xml = tmp_path / "two.xml"
    xml.write_text(_TWO_CAMERAS.replace("SECOND", _INSIDE), encoding="utf-8")
    return xml


def test_compare_tests_the_sensor_that_s_names(tmp_path, capsys, monkeypatch):
    """A user's scene has two cameras, the second ``inside`` the fog; they run ``rcq compare two.xml -s 1``, as
    Mitsuba's ``mitsuba -s 1``. Before: argparse refused ``-s`` (exit 2), and without it compare tested the first
    camera alone, with a NOTE. Now both renderers render sensor 1 (the scene loaded with that sensor alone): every
    one of the 12 x 12 pixels is a medium pixel (the camera is in the fog; sensor 0 sees 125 of 144 through the
    cube, the agreement's own count), its gaussian film filter is the one replaced by a box for the agreement (sensor
    0's film has a box already), they agree (PASS), no NOTE of untested sensors, and compare.json says
    ``"sensor": 1``. ``-s 2`` is refused naming the scene's 2 sensors; ``-s -1`` by argparse."""
    import json

    import rcq.cli as cli
    from rcq.analysis import compare
    from tests.conftest import no_figures

    # (session 37) the speed rows at two settings of each renderer, the figures empty files: compare.json's sensor,
    # key and agreement are what this test reads
    monkeypatch.setattr(compare, "F_SWEEP", (1.0, 2.0))
    monkeypatch.setattr(compare, "SPP_SWEEP", (4, 16))
    no_figures(monkeypatch)
    xml = _two_cameras(tmp_path)
    seen = {}
    for s in (0, 1):
        out = tmp_path / f"s{s}"
        assert cli.main(["compare", str(xml), "-o", str(out), "--quick", "--res", "12", "-s", str(s), "-q"]) == 0
        text = capsys.readouterr().out
        assert "PASS" in text and "NOTE: the scene has 2 sensors" not in text, text
        seen[s] = json.loads((out / "compare.json").read_text(encoding="utf-8"))
        assert seen[s]["sensor"] == s and seen[s]["key"]["extra"]["sensor"] == s
    assert seen[1]["agreement"]["pixels"] == 144 and seen[0]["agreement"]["pixels"] < 144
    assert "agreement_rfilter" in seen[1] and "agreement_rfilter" not in seen[0]
    assert cli.main(["compare", str(xml), "-o", str(tmp_path / "bad"), "--quick", "--res", "12", "-s", "2"]) == 2
    err = capsys.readouterr().err
    assert "-s/--sensor 2: the scene has 2 sensors" in err, err
    assert cli.main(["compare", str(xml), "-o", str(tmp_path / "bad"), "-s", "-1"]) == 2
    assert "-s/--sensor: must be a sensor index, 0 or more (got '-1')" in capsys.readouterr().err


def test_sweep_renders_the_sensor_that_s_names(tmp_path, capsys, one_thread):
    """``rcq sweep two.xml -s 1 --param f=1,2``: every combination renders sensor 1 (the camera inside the fog:
    its image is that of ``rcq render -s 1``, bit for bit at f = 1, a scene of that sensor alone being what both
    render), the records' keys say ``sensor: 1``; a sweep into the same folder without -s renders again (its keys
    differ, nothing of sensor 1's kept), and -s 2 is refused naming the 2 sensors. Before: no -s (exit 2)."""
    import json

    import rcq.cli as cli
    from rcq.io.images import read_exr

    xml = _two_cameras(tmp_path)
    out = tmp_path / "sw"
    # one_thread: the gaussian filter's splats into a pixel from two of the kernel's blocks are summed in the order
    # the threads reach them (the fixture's note): under load, 1 of 40 two-thread renders of this scene differed in
    # the last bit from the other 39 (CI's run of 77a42841 failed so here), 0 of 40 on one thread.
    base = ["sweep", str(xml), "--param", "samples_per_voxel=1,2", "-D", "res=8", "-o", str(out), "-q"]
    assert cli.main(base + ["-s", "1"]) == 0
    capsys.readouterr()
    rec = json.loads((out / "samples_per_voxel-1.json").read_text(encoding="utf-8"))
    assert rec["key"]["extra"] == {"sensor": 1}
    swept = read_exr(str(out / "samples_per_voxel-1.exr"))
    assert cli.main(["render", str(xml), "-s", "1", "-D", "res=8", "--raycast", "samples_per_voxel=1",
                     "-o", str(tmp_path / "one.exr"), "-q"]) == 0
    assert np.array_equal(swept, read_exr(str(tmp_path / "one.exr")))
    assert cli.main(base) == 0
    first = read_exr(str(out / "samples_per_voxel-1.exr"))
    assert "extra" not in json.loads((out / "samples_per_voxel-1.json").read_text(encoding="utf-8"))["key"]
    assert not np.array_equal(first, swept)
    capsys.readouterr()
    assert cli.main(base[:-3] + ["-o", str(tmp_path / "bad"), "-s", "2"]) == 2
    assert "-s/--sensor 2: the scene has 2 sensors" in capsys.readouterr().err


def test_one_sensor_keeps_the_chosen_sensor_of_an_included_file(tmp_path):
    """load_scene_with(sensor=N) counts the sensors as Mitsuba does, in declaration order with those of an
    ``<include>``d file in its place: a scene whose second sensor comes from ``cams.xml`` (with a third after the
    include) keeps the one asked for alone (its fov read back), sized by ``size``; an index past the last names
    how many there are (3); a run without ``sensor`` is as before (3 sensors)."""
    from rcq.errors import OptionError
    from rcq.io.scene import load_scene_with

    def cam(fov, name):
        return (f'<sensor type="perspective" id="{name}"><float name="fov" value="{fov}"/>'
                '<film type="hdrfilm"><integer name="width" value="30"/><integer name="height" value="20"/></film>'
                '</sensor>')

    (tmp_path / "cams.xml").write_text(f'<scene version="3.0.0">{cam(41, "b")}</scene>', encoding="utf-8")
    xml = tmp_path / "scene.xml"
    xml.write_text(f'<scene version="3.0.0">{cam(30, "a")}<include filename="cams.xml"/>{cam(52, "c")}'
                   '<emitter type="constant"/></scene>', encoding="utf-8")
    assert [s.id() for s in load_scene_with(str(xml)).sensors()] == ["a", "b", "c"]
    for i, (name, fov) in enumerate((("a", 30), ("b", 41), ("c", 52))):
        sc = load_scene_with(str(xml), size=15, sensor=i)
        assert [s.id() for s in sc.sensors()] == [name]
        assert abs(float(mi.traverse(sc)[f"{name}.x_fov"][0]) - fov) < 1e-4
        assert tuple(sc.sensors()[0].film().size()) == (15, 10)
    with pytest.raises(OptionError, match=r"-s/--sensor 3: the scene has 3 sensors"):
        load_scene_with(str(xml), sensor=3)


# -- 2. rayleigh and blendphase in physical mode's single scattering --------------------------------------------
PHASES = {
    "rayleigh": ('<phase type="rayleigh"/>', {"type": "rayleigh"}),
    "blendphase": ('<phase type="blendphase"><float name="weight" value="0.35"/><phase type="rayleigh"/>'
                   '<phase type="hg"><float name="g" value="0.7"/></phase></phase>',
                   {"type": "blendphase", "weight": 0.35, "phase_0": {"type": "rayleigh"},
                    "phase_1": {"type": "hg", "g": 0.7}}),
    # a forward-peaked table (Mitsuba's mu = 1 is forward scattering)
    "tabphase": ('<phase type="tabphase"><string name="values" value="0.2, 0.3, 0.6, 1.5, 4.0"/></phase>',
                 {"type": "tabphase", "values": "0.2, 0.3, 0.6, 1.5, 4.0"}),
}


def _formula(name):
    """The float64 twin's phase function of PHASES[name], from Mitsuba's formulas (rcq.optics.phase's twins): a
    blend is (1 - w) p_0 + w p_1, its children in their order in the file."""
    from rcq.optics.phase import blend_ref, hg_ref, rayleigh_ref, tab_ref

    if name == "rayleigh":
        return rayleigh_ref
    if name == "tabphase":
        return tab_ref([0.2, 0.3, 0.6, 1.5, 4.0])
    return blend_ref(0.35, rayleigh_ref, lambda c: hg_ref(c, 0.7))


def _grid_scene(rng, phase: dict):
    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32)
    d = grid_scene(data, integrator={"type": "raycast"}, scale=2.0, albedo=0.7, env=[0.5, 0.6, 0.7])
    d["cube"]["interior"]["phase"] = phase
    return mi.load_dict(d)


@pytest.mark.parametrize("name", sorted(PHASES))
def test_own_phase_source_matches_the_twins_formula(rng, name):
    """A user's medium has ``<phase type="rayleigh"/>`` (or a blendphase of rayleigh and hg g = 0.7, weight 0.35, or
    a tabphase of 5 values, forward-peaked: its twin Mitsuba's normalised table at mu = -cos, tab_ref):
    before, physical mode refused it ("knows the 'isotropic' and 'hg' phase functions"). The kernel's source J(x, wi)
    of a sun and a point light (Mitsuba's own phase eval, MediumPhase) against the float64 twin's (source_ref with
    the formula: 3/(16 pi) (1 + cos^2), the blend's lerp; no call of Mitsuba's eval), at 3000 points in the cube,
    hard directions among them (wi along the sun's wo, against it, across it: cos 1, -1, 0, where rayleigh takes
    its extremes 3/(8 pi) and 3/(16 pi)): within 1e-4 (test_env_scatter's bound for float32 positions and segment
    ends is 2e-3 where a sphere's exit may move a segment count by one; in the grid's box measured 3.4e-7).
    The twin can tell rayleigh from isotropic (1/(4 pi)): 20 times the error apart and more than 0.01 (on sources of
    up to 0.04), so the test could fail."""
    from rcq.march import scatter
    from rcq.march.scatter_ref import source_ref
    from rcq.optics.phase import MediumPhase
    from rcq.optics.shade import Light
    from rcq.volume.grid import find_grid

    sc = _grid_scene(rng, PHASES[name][1])
    grid = find_grid(sc)
    assert isinstance(grid.phase_g, MediumPhase)
    n = 3000
    x = rng.uniform(-0.95, 0.95, (n, 3))
    wi = rng.normal(size=(n, 3))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    sun = np.array([0.3, -1.0, -0.4]) / np.linalg.norm([0.3, -1.0, -0.4])
    wi[0], wi[1], wi[2] = -sun, sun, np.cross(sun, [1.0, 0.0, 0.0]) / np.linalg.norm(np.cross(sun, [1.0, 0, 0]))
    lights = [Light("directional", tuple(sun), (0.8, 0.8, 0.7)), Light("point", (2.5, 2.0, 3.0), (6, 6, 6))]
    dt = grid.voxel_length / 8
    src = scatter.make_source(grid, lights, 0.7, grid.phase_g, mi.Float(dt))
    ours = np.array(src(mi.Point3f(*x.T.astype(np.float32)), mi.Vector3f(*wi.T.astype(np.float32)))).T
    ours = ours.reshape(n, 3) if ours.shape != (n, 3) else ours
    ref = source_ref(grid, x, wi, 0.7, _formula(name), dt, lights)
    err = np.abs(ours - ref)
    assert err.max() < 2e-3 and err.mean() < 1e-4, (err.max(), err.mean())
    iso = source_ref(grid, x, wi, 0.7, 0.0, dt, lights)
    print(f"{name}: max|J - J_ref| {err.max():.2e}, isotropic's {np.abs(iso - ref).max():.2e} apart")
    assert np.abs(iso - ref).max() > max(0.01, 20 * err.max())
    peak = grid.phase_g.peak  # the fixed-point colour bound's: at cos = -1 (hg's forward peak) or +-1 (rayleigh)
    c = np.linspace(-1, 1, 20001)
    assert _formula(name)(c).max() <= peak <= _formula(name)(c).max() * (1 + 1e-5)


def _scatter_xml(tmp_path, phase_xml: str, env):
    """The bundled scatter.xml (volpath, max_depth 2, albedo 0.8) as a user edits it: its hg replaced by
    ``phase_xml``, the sun moved across the view (its direction 1.1, -0.9, 0 at right angles to the camera's
    0.9, 1.1, 3.4: cos theta 0, where rayleigh's 3/(16 pi) is 0.75 of isotropic's and the blend's hg part 0.42
    of it), and with ``env`` a constant sky (its single scattering drawn by Mitsuba's phase.sample)."""
    import re

    from tests.conftest import scene_path

    text = open(scene_path("scatter.xml"), encoding="utf-8").read()
    text = text.replace("data/absorb.vol", scene_path("data/absorb.vol"))
    text = re.sub(r'<phase type="hg">.*?</phase>', phase_xml, text, flags=re.S)
    text = text.replace('<vector name="direction" value="-0.5, -1, -0.3"/>',
                        '<vector name="direction" value="1.1, -0.9, 0"/>')
    if env == "envmap":  # a sky brighter toward one side: the balance heuristic of phase and emitter samples
        from tests.march.env_scenes import envmap_exr

        exr = envmap_exr(tmp_path / "sky.exr")
        sky = f'<emitter type="envmap"><string name="filename" value="{exr}"/></emitter>'
    elif env:
        sky = '<emitter type="constant"><rgb name="radiance" value="0.4, 0.5, 0.6"/></emitter>'
    if env:
        text = text.replace('<emitter type="directional">', sky + '\n    <emitter type="directional">')
    path = tmp_path / "scene.xml"
    path.write_text(text, encoding="utf-8")
    return path


# slow: tabphase under its sun alone; [tabphase-envmap] (slow too since session 34) checks the same table's PASS
# with that sun and an envmap beside it, [rayleigh-False] the same planted phase value's FAIL,
# test_own_phase_source_matches_the_twins_formula[tabphase] its source against the twin's
# slow tier (session 34): the default run keeps an own phase's compare against volpath (PASS, and the planted
# isotropic value's FAIL) in tests/test_review238.py::test_rcq_compare_of_an_own_phase_against_volpath
# [rayleigh-False] (40 s warm here, where [blendphase-True] took 50 and [tabphase-envmap] 75), the blend's and the
# table's values against their formulas in test_own_phase_source_matches_the_twins_formula[blendphase], [tabphase];
# Mitsuba's phase.sample under a sky (those two cases' own part) is in the slow tier alone
@pytest.mark.parametrize("name, env", [("rayleigh", False),
                                       pytest.param("blendphase", True, marks=pytest.mark.slow),
                                       pytest.param("tabphase", False, marks=pytest.mark.slow),
                                       pytest.param("tabphase", "envmap", marks=pytest.mark.slow)])
def test_rcq_compare_of_an_own_phase_against_volpath(tmp_path, capsys, monkeypatch, name, env):
    """``rcq compare`` of scatter.xml with the user's rayleigh or tabphase (a sun alone) or blendphase (a sun and a
    constant sky: the sky's directions from Mitsuba's phase.sample, its choice of child a third random number), or
    tabphase under an envmap (phase and emitter samples by the balance heuristic, each weighed by Mitsuba's pdfs):
    before, refused (exit 2, "knows the 'isotropic' and 'hg' phase functions"); now raycast's single scattering
    agrees with volpath (max_depth 2, the existing physical-mode tests' statistical check: PASS, exit 0; 8x8
    --quick, measured p(pixel) 0.70 to 1, p(regions) 0.19 to 1, p(image mean) 0.72 to 1; under the envmap the
    image mean test sees a bias of 0.94 % of the image mean). The check can fail: with the phase function's value
    made isotropic's (a monkeypatched MediumPhase.eval_pdf) it FAILs (exit 1), the sun's light 4/3 of rayleigh's
    at cos 0, 1.9 times the table's. (review320: 8x8, not 16x16, for the PASS too, as review269 took for the
    planted fault: the same kernels as the fault's compare, and a quarter of the raycast's f = 16 samples, which
    were 41 of the 85 CPU seconds of the envmap case's compare at 16x16; 85 -> 26 CPU s measured, loaded.)"""
    from rcq.optics import phase as P

    # (session 37) each compare stopped at the agreement's verdict, the PASS or FAIL that rcq compare's exit 0 or 1
    # reports (those exits: tests/test_compare.py::test_compare_passes_and_catches_a_wrong_raycaster): its speed
    # rows, plots and report are not this test's (warm, -n 0, load 4.6 to 5.1: 32.3 -> 13.6 s)
    def verdict(out):
        return compare_verdict(monkeypatch, xml, tmp_path / out, res=8)

    xml = _scatter_xml(tmp_path, PHASES[name][0], env)
    passed = verdict("out")
    assert passed.passed, passed
    if env:
        return
    own = P.MediumPhase.eval_pdf

    def isotropic(self, wi, wo, x=None):
        v, pdf = own(self, wi, wo, x)
        return v * 0.0 + P.INV_4PI, pdf

    monkeypatch.setattr(P.MediumPhase, "eval_pdf", isotropic)
    # the planted fault at 8^2 (review269: 0.4 of a 16^2 compare's time, per-ray bound): FAIL
    # (measured: rayleigh p(pixel) 6.2e-5, p(regions) 4.5e-15, max|t| 17; tabphase 2.6e-7, 4.2e-41, 43; level 0.01)
    failed = verdict("wrong")
    assert not failed.passed, failed


def test_blendphase_of_what_single_scattering_does_not_take_is_refused(rng):
    """A blendphase whose weight is a gridvolume: refused when the medium scatters, naming what single scattering
    takes (a constant weight), not a crash; in a TF mode (the phase function unused) it renders. One that blends an
    sggx: refused as a microflake model (its extinction depends on the direction)."""
    from rcq.errors import SceneError

    grid_weight = {"type": "blendphase", "weight": {"type": "gridvolume", "data": mi.TensorXf(np.full((2, 2, 2, 1),
                                                                                                0.3, np.float32))},
                   "phase_0": {"type": "rayleigh"}, "phase_1": {"type": "isotropic"}}
    S = np.zeros((2, 2, 2, 6), np.float32)
    S[..., :3] = 1.0
    sggx = {"type": "blendphase", "weight": 0.5, "phase_0": {"type": "rayleigh"},
            "phase_1": {"type": "sggx", "S": {"type": "gridvolume", "data": mi.TensorXf(S)}}}
    # (an sggx child makes the blend a microflake model: in this heterogeneous medium its extinction depends on the
    # direction, refused at load in every mode, test_a_heterogeneous_sggx_medium_is_refused_saying_why)
    for phase, said in ((grid_weight, "takes a constant weight"), (sggx, "microflake model (BlendPhaseFunction")):
        sc = _grid_scene(rng, phase)
        with pytest.raises((SceneError, RuntimeError)) as exc:  # (mi.render's custom op wraps it)
            mi.render(sc, spp=1)
        e = exc.value
        while e is not None and not isinstance(e, SceneError):
            e = e.__cause__ or e.__context__
        assert e is not None and said in str(e), exc.value
        assert ("albedo 0 for absorption alone" if phase is grid_weight else "render it with volpath") in str(e)
        d = grid_scene(rng.uniform(0, 1, (3, 3, 3)), integrator={"type": "raycast", "tf": "linear",
                                                                 "tf_points": PTS})
        d["cube"]["interior"]["phase"] = phase
        if phase is grid_weight:
            assert np.isfinite(np.array(mi.render(mi.load_dict(d), spp=1))).all()


def test_a_heterogeneous_sggx_medium_is_refused_saying_why(rng):
    """A user's heterogeneous medium with ``<phase type="sggx">`` (microflakes): Mitsuba scales its sigma_t by the
    flakes' projected area along each ray, so the extinction depends on the direction. Before: rcq's check of its
    grid against Mitsuba's lookups failed with "the grid as reconstructed disagrees with Mitsuba's own gridvolume
    ...; please report this scene" (in every mode, TF ones too). Now a SceneError that says so and what to do."""
    from rcq.errors import SceneError

    S = np.zeros((2, 2, 2, 6), np.float32)
    S[..., :3] = 1.0
    d = grid_scene(rng.uniform(0.2, 1.0, (3, 3, 3)), integrator={"type": "raycast"}, albedo=0.5, env=[1, 1, 1])
    d["cube"]["interior"]["phase"] = {"type": "sggx", "S": {"type": "gridvolume", "data": mi.TensorXf(S)}}
    with pytest.raises((SceneError, RuntimeError)) as exc:
        mi.render(mi.load_dict(d), spp=1)
    e = exc.value
    while e is not None and not isinstance(e, SceneError):
        e = e.__cause__ or e.__context__
    assert e is not None and "microflake" in str(e) and "render it with volpath" in str(e), exc.value


def test_rayleigh_data_gradient_matches_central_differences(rng):
    """Reverse mode with a rayleigh medium (a sun, no sky: the render is deterministic at a seed): the gradient
    of the image's weighted sum by sigma_t's data along a random direction v against central differences of the
    same renders (h = 1e-3 along v): within 2 % (float32 renders' rounding over 2h), and not 0; forward mode along
    v within 1e-3 of it."""
    sc_dict = grid_scene(rng.uniform(0.2, 1.0, (4, 5, 6)), integrator={"type": "raycast"}, scale=2.0, albedo=0.8,
                         res=(12, 12))
    sc_dict["cube"]["interior"]["phase"] = {"type": "rayleigh"}
    sc_dict["sun"] = {"type": "directional", "direction": [1.1, -0.9, -0.4],
                      "irradiance": {"type": "rgb", "value": [2.0, 1.8, 1.5]}}
    sc = mi.load_dict(sc_dict)
    params = mi.traverse(sc)
    key = "cube.interior_medium.sigma_t.data"
    x0 = np.array(params[key], np.float64)
    wts = mi.TensorXf(rng.uniform(0, 1, (12, 12, 3)).astype(np.float32))

    def loss(x):
        params[key] = mi.TensorXf(x.astype(np.float32))
        params.update()
        return float(dr.sum(dr.sum(mi.render(sc, params, spp=4, seed=1)[..., :3] * wts)).array[0])

    v = rng.normal(size=x0.shape)
    h = 1e-3
    fd = (loss(x0 + h * v) - loss(x0 - h * v)) / (2 * h)
    params[key] = mi.TensorXf(x0.astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(sc, params, spp=4, seed=1)
    dr.backward(dr.sum(dr.sum(img[..., :3] * wts)))
    g = float(np.sum(np.array(dr.grad(params[key])) * v))
    assert abs(fd) > 1e-2 and abs(g - fd) < 0.02 * abs(fd), (g, fd)
    # forward mode along v: the same derivative (the shadow marches' tangents, rcq.march.scatter.ShadowTangent)
    params[key] = mi.TensorXf(x0.astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(sc, params, spp=4, seed=1)
    dr.set_grad(params[key], mi.TensorXf(v.astype(np.float32)))
    dr.forward_to(img)
    f = float(np.sum(np.array(dr.grad(img))[..., :3] * np.array(wts)))
    assert abs(f - g) < 1e-3 * abs(g), (f, g)


def test_blend_weight_through_params_update_renders_as_a_fresh_load(rng, one_thread):
    """A user fits a blendphase's weight (``mi.traverse``'s ``...phase_function.weight.value.value``) and its hg
    child's g: after ``params.update()`` the render is that of the scene loaded with the new values, bit for bit
    (one thread; Mitsuba's phase object is evaluated as it is now), and the grid's key holds every phase_function
    value, so the phase's peak is read again (the key held ``phase_function.g`` alone)."""
    data = rng.uniform(0.2, 1.0, (4, 5, 6)).astype(np.float32)

    def load(weight, g):
        d = grid_scene(data, integrator={"type": "raycast"}, scale=2.0, albedo=0.8, res=(8, 8), env=[0.5, 0.5, 0.5])
        d["cube"]["interior"]["phase"] = {"type": "blendphase", "weight": weight, "phase_0": {"type": "rayleigh"},
                                          "phase_1": {"type": "hg", "g": g}}
        d["sun"] = {"type": "directional", "direction": [1.1, -0.9, -0.4]}
        return mi.load_dict(d)

    sc = load(0.3, 0.8)
    before = np.array(mi.render(sc, spp=4, seed=1))
    params = mi.traverse(sc)
    params["cube.interior_medium.phase_function.weight.value.value"] = 0.9
    params["cube.interior_medium.phase_function.phase_1.g"] = -0.5
    params.update()
    after = np.array(mi.render(sc, spp=4, seed=1))
    fresh = np.array(mi.render(load(0.9, -0.5), spp=4, seed=1))
    assert np.abs(after - before).mean() > 0.01 * before.mean()
    assert np.array_equal(after, fresh)
    # the phase's peak (the fixed-point colour bound's) is the new phase's (0.442: hg g = -0.5 at weight 0.9),
    # not the old (checked to fail with the key's phase_function.g alone: the grid kept, its peak 1.158)
    new = load(0.9, -0.5)
    peak, want = (s.integrator().renderer.grids(s)[0].phase_g.peak for s in (sc, new))
    print(f"peak after params.update {peak:.6g}, of a fresh load {want:.6g}")
    assert peak == want


# -- 3. a coloured sigma_t: refused, saying how to render it exactly ----------------------------------------------
def _rgb_fog(sigma, integrator, spp=1):
    """A fog cube whose sigma_t is a 3-channel gridvolume of ``sigma`` ((Z, Y, X, 3)), albedo 0, under a sky of
    (0.9, 0.8, 0.7), seen by grid_scene's orthographic camera along z: every pixel's ray crosses the cube's 2."""
    d = grid_scene(np.ones((2, 2, 2)), integrator=integrator, env=[0.9, 0.8, 0.7], res=(6, 6))
    d["cube"]["interior"]["sigma_t"]["data"] = mi.TensorXf(np.asarray(sigma, np.float32))
    d["sensor"]["sampler"]["sample_count"] = spp
    return mi.load_dict(d)


def test_coloured_sigma_t_is_refused_saying_how_to_render_it_exactly(rng, monkeypatch):
    """A user's fog has a coloured extinction: a 3-channel sigma_t gridvolume (0.2, 0.5, 0.9 in every voxel), or a
    homogeneous ``<rgb name="sigma_t" value="0.2, 0.5, 0.9"/>``. rcq's march composites one opacity for every channel,
    so it refuses them (as before); its message now says how to get the image exactly (Mitsuba's volpath estimates
    each channel with its own extinction, and so is each channel of a ray caster's composite): one render per channel
    with that channel as sigma_t, its channel c kept. That claim checked: the three rcq renders give exp(-2 sigma_c)
    times the sky in every pixel (1e-5: a float32 march of a constant grid), and volpath's render of the coloured
    fog, 1024 spp, agrees with them within 4 standard errors of its pixel mean in each channel (a grey sigma_t
    of the channels' mean, what the message offered before, is 0.29 and 0.12 off in red and blue, 44 and 87 of
    volpath's standard errors, measured)."""
    # review266: physical mode renders a coloured sigma_t one march per channel; its refusal, checked here,
    # is the code with that switch off
    monkeypatch.setattr("rcq.renderer.BY_CHANNEL", False)
    from rcq.errors import SceneError

    sig = np.array([0.2, 0.5, 0.9])
    sky = np.array([0.9, 0.8, 0.7])
    grid = np.broadcast_to(sig, (2, 2, 2, 3))
    with pytest.raises((SceneError, RuntimeError)) as exc:
        mi.render(_rgb_fog(grid, {"type": "raycast"}), spp=1)
    e = exc.value
    while e is not None and not isinstance(e, SceneError):
        e = e.__cause__ or e.__context__
    assert e is not None and "has 3 channels" in str(e) and "render once per channel c" in str(e), exc.value
    d = {"type": "scene", "sky": {"type": "constant"}, "integrator": {"type": "raycast"},
         "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "homogeneous", "albedo": 0.0,
                               "sigma_t": {"type": "rgb", "value": [0.2, 0.5, 0.9]}}}}
    with pytest.raises((SceneError, RuntimeError)) as exc:
        mi.render(mi.load_dict(d), spp=1)
    e = exc.value
    while e is not None and not isinstance(e, SceneError):
        e = e.__cause__ or e.__context__
    assert e is not None and "render once per channel c" in str(e) and "<rgb>'s value c" in str(e), exc.value
    # the recipe: channel c of a render with channel c alone
    img = np.stack([np.array(mi.render(_rgb_fog(grid[..., c:c + 1], {"type": "raycast"}), spp=1))[..., c]
                    for c in range(3)], axis=-1)
    want = np.exp(-2.0 * sig) * sky
    assert np.abs(img - want).max() < 1e-5, (img.reshape(-1, 3).mean(0), want)
    vp = np.array(mi.render(_rgb_fog(grid, {"type": "volpath", "max_depth": 2}), spp=1024, seed=3))[..., :3]
    mean = vp.reshape(-1, 3).mean(0)
    se = vp.reshape(-1, 3).std(0, ddof=1) / np.sqrt(vp.shape[0] * vp.shape[1]) + 1e-4 / 1024
    assert np.all(np.abs(mean - want) < 4 * se + 1e-6), (mean, want, se)
    grey = np.exp(-2.0 * sig.mean()) * sky
    assert np.all((np.abs(grey - mean) > 20 * se)[[0, 2]]), (grey, mean, se)


# -- 4. DEVICE_ENTRIES' False path and tf_gradient's NumPy branch ----------------------------------------------------
def _tf_grads(scene):
    """A user's gradient (examples/fit_tf.py's): ``mi.render`` with the params, ``dr.backward`` of the image's sum,
    the TF's control-point colours' and opacities' gradients (NumPy)."""
    params = mi.traverse(scene)
    kc = [k for k in params.keys() if k.endswith("tf_points_color")][0]
    ka = [k for k in params.keys() if k.endswith("tf_points_alpha")][0]
    dr.enable_grad(params[kc], params[ka])
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    dr.backward(dr.sum(dr.sum(img[..., :3] * mi.TensorXf(np.array([0.3, 1.0, 0.6], np.float32)))))
    return np.array(dr.grad(params[kc])), np.array(dr.grad(params[ka]))


# slow tier (session 36): [True]; the default run keeps DEVICE_ENTRIES on against off bit for bit (the device path
# taken) in tests/test_review217.py::test_device_entries_change_no_bit, and through mi.render with tf_gradient's
# NumPy hand-off (the spy's can-fail) in [False]
@pytest.mark.parametrize("fused", [pytest.param(True, marks=pytest.mark.slow), False])
def test_device_entries_off_and_on_give_the_same_tf_gradient(rng, monkeypatch, one_thread, fused):
    """A user fits a 4-point TF with ``order="preintegrated"`` (mi.render, dr.backward). DEVICE_ENTRIES off (the code
    before review217: NumPy throughout) and on give the same gradient, bit for bit on one thread, with the fused walk
    (the device branch: the same entries in the same order, the same float32 values) and without it (FUSED_WALK off:
    tf_adjoint's NumPy branch either way). And where tf_adjoint reads NumPy, tf_gradient hands it NumPy (a spy on
    tf_adjoint's ``g``): before, with DEVICE_ENTRIES on it handed a ``mi.Float`` that the NumPy branch copied back
    (checked to fail so: the spy saw ``Float`` with FUSED_WALK off)."""
    from rcq.volume import preintegrate as P

    monkeypatch.setattr(P, "FUSED_WALK", fused)
    data = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0  # the range's ends exactly
    integrator = {"type": "raycast", "tf": "linear", "tf_points": PTS, "order": "preintegrated",
                  "preintegration_table": 64}
    seen = []
    orig = P.tf_adjoint

    def spy(*a, **k):
        seen.append(type(a[5]).__name__)
        return orig(*a, **k)

    monkeypatch.setattr(P, "tf_adjoint", spy)
    out = {}
    for on in (False, True, False):
        monkeypatch.setattr(P, "DEVICE_ENTRIES", on)
        seen.clear()
        out.setdefault(on, []).append(_tf_grads(mi.load_dict(grid_scene(data, integrator=integrator,
                                                                         res=(16, 16)))))
        assert seen == [("Float" if on and fused else "ndarray")], (on, fused, seen)
    (c0, a0), (c1, a1), (c2, a2) = out[False][0], out[True][0], out[False][1]
    assert np.abs(c0).max() > 1e-3 and np.abs(a0).max() > 1e-3
    assert np.array_equal(c0, c2) and np.array_equal(a0, a2)  # (a render's own run-to-run: none on one thread)
    assert np.array_equal(c0, c1) and np.array_equal(a0, a1)
