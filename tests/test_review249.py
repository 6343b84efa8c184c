r"""review249: three gaps users met (session 26's closing note, "Found and not mended").

1. ``rcq study -s/--sensor``: ``rcq render``, ``rcq compare`` and ``rcq sweep`` take ``-s INDEX`` (review238,
   review243); ``rcq study`` did not (argparse: "unrecognized arguments: -s 1", exit 2), and a scene of two cameras
   was studied through its first, nothing said of the other. Now ``-s I`` studies sensor I (the scene loaded with it
   alone: :func:`rcq.io.scene.load_scene_with`'s own checks, an index past the last, a sensor inside a shape), the
   section keys hold it where it is not 0 (review243's rule), results.json says ``"sensor"`` and the page names it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rcq import cli
from rcq.analysis import study as st
from rcq.analysis import sweep


# -- 1. rcq study -s/--sensor -------------------------------------------------------------------------------------
@pytest.fixture
def small(monkeypatch):
    """The scene study's settings cut down (two rates, two bits, one warm render each), as test_review180's: the
    tests check which sensor it renders and what it writes and says, not its timings."""
    monkeypatch.setattr(st, "SCENE_RATES", {"quick": [1, 4], "full": [1, 4]})
    monkeypatch.setattr(st, "SCENE_INTERPOLATION_RATES", {"quick": [2], "full": [2]})
    monkeypatch.setattr(st, "SCENE_BITS", {"quick": [6, 16], "full": [6, 16]})
    monkeypatch.setattr(sweep, "WARM_MAX", 1)
    # (session 37, as test_review180's small since session 35: no re-timing of the passing settings in turn,
    # rcq.analysis.study.RETIME's five rounds of each; no test here reads the times)
    monkeypatch.setattr(st, "RETIME", False)


def _two_cameras(tmp_path):
    """test_review238's scene (test_review223's): a fog's cube in physical mode under a constant emitter, a camera
    outside it (sensor 0, no id) and a second, ``inside``, in the fog (sensor 1)."""
    from tests.test_review238 import _two_cameras

    return _two_cameras(tmp_path)


def _render(xml, tmp_path, sensor: int, f: float) -> np.ndarray:
    """``rcq render two.xml -s SENSOR -D res=8 --raycast samples_per_voxel=F``: the twin of a study image."""
    from rcq.io.images import read_exr

    out = tmp_path / f"r{sensor}-{f:g}.exr"
    assert cli.main(["render", str(xml), "-s", str(sensor), "-D", "res=8", "--raycast", f"samples_per_voxel={f:g}",
                     "-o", str(out), "-q"]) == 0
    return read_exr(str(out))[..., :3].astype(np.float64)


def test_study_s_studies_the_sensor_it_names(tmp_path, capsys, small):
    """A user's scene has two cameras, the second ``inside`` the fog; they run ``rcq study two.xml -o DIR --quick
    --res 8 -s 1``, as ``rcq render -s 1`` renders it. Before: exit 2 (argparse: "unrecognized arguments"), and
    without -s the study measured the first camera alone, nothing said of the second. Now the study's errors are
    those of sensor 1: post's RMSE at f = 1 and f = 4 against post at f = 64 equals the RMSE of ``rcq render -s 1``'s
    images at those rates against its image at 64 (the twin: three renders through the command line and NumPy,
    to 1e-7), and differs from the study without -s (sensor 0's view: by over 1e-5);
    results.json says ``"sensor": 1``, the page names sensor 1 by its id, ``'inside'``, and the line said names
    it too. (The study without -s: the next test's.)"""
    xml = _two_cameras(tmp_path)
    out = tmp_path / "s1"
    assert cli.main(["study", str(xml), "-o", str(out), "--quick", "--res", "8", "-s", "1"]) == 0
    text = capsys.readouterr()
    assert "study: sensor 1 of two.xml ('inside', <sensor> 1 of the file, from 0) studied" in text.err + text.out
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert res["sensor"] == 1
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "every image of its sensor 1 (&#x27;inside&#x27;, &lt;sensor&gt; 1 of the file, from 0)" in page, page[:800]
    rmse = res["sections"]["samples"]["numbers"]["rmse"]["post"]
    ref = _render(xml, tmp_path, 1, 64)
    twin = [float(np.sqrt(np.mean((_render(xml, tmp_path, 1, f) - ref) ** 2))) for f in (1, 4)]
    assert min(twin) > 0
    # (to 1e-7: the renders' float32 rounding, under 6e-8 of values below 1 in a pixel, moves an RMSE by no more;
    # measured 8e-9 apart in one run of three, the same bits in the others)
    np.testing.assert_allclose(rmse, twin, rtol=0, atol=1e-7)
    # (session 37: the study without -s, its line, its page and its errors differing from sensor 1's, are checked in
    # tests/test_review249.py::test_study_s_0_keeps_sections_of_a_study_without_s_and_s_1_redoes_them's first study,
    # which ran the same command; was a study of its own here, 3.2 s cold in all)


def test_study_s_0_keeps_sections_of_a_study_without_s_and_s_1_redoes_them(tmp_path, capsys, small, monkeypatch):
    """Sections studied without -s, then ``-s 0`` into the same folder: every section "done before, kept" (sensor 0
    is the first, what no -s studies: review243's rule for a sweep's keys); then ``-s 1``: every section redone,
    the line saying the sensor changed, no section kept. Since session 35 one rate and one bit count a section (what
    is kept or redone is the section, whatever its settings).

    The first study, without -s (session 37, from the test above): it says the scene has 2 sensors and that its
    first is studied, its results.json holds no ``sensor``, its page names sensor 0, and its post RMSE at f = 1
    differs from the ``-s 1`` study's (sensor 1's, the twin's in the test above) by over 1e-5."""
    monkeypatch.setattr(st, "SCENE_RATES", {"quick": [1], "full": [1]})
    monkeypatch.setattr(st, "SCENE_BITS", {"quick": [16], "full": [16]})
    xml = _two_cameras(tmp_path)
    out = tmp_path / "st"
    base = ["study", str(xml), "-o", str(out), "--quick", "--res", "8"]
    assert cli.main(base) == 0
    text = capsys.readouterr()
    assert "study: two.xml has 2 sensors: the study renders its first (sensor 0, the first <sensor> of the file, a " \
           "PerspectiveCamera) alone, as rcq render does without -s; to study another, give -s N (0 to 1)" \
           in text.err + text.out, text
    res0 = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert "sensor" not in res0
    assert "every image of its sensor 0 (the first &lt;sensor&gt; of the file, a PerspectiveCamera)" in \
        (out / "index.html").read_text(encoding="utf-8")
    assert cli.main(base + ["-s", "0"]) == 0
    text = capsys.readouterr()
    said = text.out + text.err
    assert said.count("done before, kept") == len(st.SCENE_SECTIONS), said
    assert cli.main(base + ["-s", "1"]) == 0
    text = capsys.readouterr()
    said = text.out + text.err
    assert "done before, kept" not in said, said
    assert said.count("(redone: sensor changed)") == len(st.SCENE_SECTIONS), said
    res1 = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert res1["sensor"] == 1
    assert abs(res0["sections"]["samples"]["numbers"]["rmse"]["post"][0]
               - res1["sections"]["samples"]["numbers"]["rmse"]["post"][0]) > 1e-5, (res0, res1)


def test_study_s_is_refused_as_render_s_is(tmp_path, capsys):
    """The checks ``rcq render -s`` and ``rcq compare -s`` make, with their words: ``-s 2`` of a scene of 2 sensors
    names the 2 sensors; ``-s -1`` is argparse's; a scene with a sensor inside a shape (an irradiancemeter in a
    rectangle, which Mitsuba orders by the shape's kind) is refused under -s saying what to do; a scan's study (its
    scene has one camera) refuses -s as ``rcq render SCAN -s`` does; the report's study (no SCENE) refuses it,
    saying it is for a scene's study; ``run_study(sensor=1.5)`` from Python is load_scene_with's refusal. Each
    before anything is written into the folder."""
    from rcq.errors import OptionError

    xml = _two_cameras(tmp_path)
    bad = tmp_path / "bad"
    assert cli.main(["study", str(xml), "-o", str(bad), "--quick", "-s", "2"]) == 2
    assert "-s/--sensor 2: the scene has 2 sensors (indices 0 to 1, in declaration order)" in capsys.readouterr().err
    assert cli.main(["study", str(xml), "-o", str(bad), "-s", "-1"]) == 2
    assert "-s/--sensor: must be a sensor index, 0 or more (got '-1')" in capsys.readouterr().err
    shaped = tmp_path / "shaped.xml"
    shaped.write_text(xml.read_text(encoding="utf-8").replace(
        '<emitter type="constant"/>', '<emitter type="constant"/><shape type="rectangle"><sensor type='
        '"irradiancemeter"><film type="hdrfilm"><integer name="width" value="1"/><integer name="height" value="1"/>'
        '</film></sensor></shape>'), encoding="utf-8")
    assert cli.main(["study", str(shaped), "-o", str(bad), "--quick", "-s", "0"]) == 2
    err = capsys.readouterr().err
    assert "-s/--sensor 0: the scene has a <sensor> inside a <shape type='rectangle'>" in err, err
    assert "move that sensor to the scene's top level" in err
    scan = tmp_path / "blob.npy"
    np.save(scan, np.ones((4, 4, 4), np.float32))
    assert cli.main(["render", str(scan), "-o", str(tmp_path / "r.png"), "-s", "1"]) == 2
    said = capsys.readouterr().err
    assert "-s/--sensor picks a sensor of an XML scene; a scan's render has one camera" in said, said
    assert cli.main(["study", str(scan), "-o", str(bad), "--quick", "-s", "1"]) == 2
    assert capsys.readouterr().err == said  # the same words: one function says both
    assert cli.main(["study", "-o", str(bad), "--quick", "-s", "1"]) == 2
    assert "study: -s/--sensor picks the sensor of your scene that its study renders" in capsys.readouterr().err
    with pytest.raises(OptionError, match=r"sensor: an index of the scene's sensors, an integer 0 or more"):
        st.run_study(str(bad), quick=True, scene=str(xml), sensor=1.5, progress=lambda s: None)
    assert not bad.exists()


# -- 2. a resample with opacity_correction=false ------------------------------------------------------------------
def _constant_demo(f: float, n: int = 8, **options):
    """test_review239's reproducer: the demo (post, a linear TF, no early termination, the opacity AOV) with a
    constant n^3 grid of 0.3, a control point's value of the demo's TF (opacity 0.02), at ``samples_per_voxel``
    f: resampled, the field is the same constant everywhere, so only the step's weighing can change the image."""
    import drjit as dr
    import mitsuba as mi

    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    scene = load_scene(scene_path("demo.xml"), res="16", f=str(f))
    scene.integrator().set_options(termination=0, opacity_aov=True, **options)
    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    params[key] = dr.full(mi.TensorXf, 0.3, (n, n, n, 1))
    params.update()
    return scene, params, key


def _opacity(scene, params, caught=None) -> np.ndarray:
    """The opacity AOV of a render (spp 1, seed 0), in float64; the unit warnings said into ``caught``."""
    import warnings

    import mitsuba as mi

    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        a = np.array(mi.render(scene, params, spp=1, seed=0))[..., 3].astype(np.float64)
    if caught is not None:
        caught.extend(str(w.message) for w in got if "voxel length h" in str(w.message))
    return a


def _resampled(params, key, n: int) -> None:
    import drjit as dr

    params[key] = dr.resample(params[key], (n, n, n, 1))
    params.update()


def test_a_resample_with_the_correction_off_warns_and_names_what_keeps_the_picture():
    """A user fits with ``opacity_correction=false`` (samples_per_voxel 4) and grows the grid mid-fit, as Mitsuba's
    volume tutorial does (``dr.resample`` of sigma_t.data, 8^3 -> 32^3, the same constant 0.3). Before: no word
    (review239's warning returned at once with the correction off), and the mean opacity went from 0.328 to 0.702.
    The derivation: with the correction off every sample composites the TF's alpha (0.02 here) whatever its length,
    and the step is h / f, so a chord of length L holds about f L / h samples: T = (1 - alpha)^n, n the ray's sample
    count, which h0 / h1 = 4 multiplies (T -> T^4), up to the chord's two partial segments (n = 1 + ceil((L - o) / dt)
    with the first segment o = (1 - jitter) dt: n1 - 4 n0 = ceil(4x + 3y) - 4 ceil(x) - 3 with x = (L - o) / dt0, y
    = o / dt0 in [0, 1), so within [-6, 3]). The twin reads each pixel's n = ln T / ln 0.98 (an integer, to 1e-3) and
    checks that bound. Now one warning names h before and after, T^4, and the two ways back: samples_per_voxel = 1
    (f h1 / h0: the step's length before, 0.0625), which renders the coarse picture (to 1e-5: the same sample count
    in every pixel), or the correction on with the TF's unit at that step (opacity_unit_distance 0.0625), which
    renders it without the partial segments' whole weights (each pixel's n within 2 of the coarse one's)."""
    scene, params, key = _constant_demo(4, opacity_correction=False)
    a0 = _opacity(scene, params)
    h0 = scene.integrator().renderer.grid(scene).voxel_length
    assert h0 == 0.25
    said: list[str] = []
    _resampled(params, key, 32)
    a1 = _opacity(scene, params, said)
    assert len(said) == 1, said
    assert "changed its voxel length h from 0.25 to 0.0625" in said[0] and "opacity_correction=false" in said[0]
    assert "transmittance T becomes T^4" in said[0]
    assert "params['integrator.samples_per_voxel'] = 1 " in said[0], said[0]
    assert "set_options(opacity_correction=True, opacity_unit_distance=0.0625)" in said[0]
    inside = a0 > 1e-3
    assert inside.sum() > 20
    n0, n1 = (np.log1p(-a[inside]) / np.log1p(-0.02) for a in (a0, a1))
    assert np.abs(n0 - np.rint(n0)).max() < 1e-3 and np.abs(n1 - np.rint(n1)).max() < 1e-3
    assert n0.max() > 20  # chords of many samples, not a few
    d = np.rint(n1) - 4 * np.rint(n0)
    assert d.min() >= -6 and d.max() <= 3, (d.min(), d.max())
    assert a1.mean() > 2 * a0.mean()  # 0.328 -> 0.702: the image changed with the resolution alone
    # the first way back: the step's length before
    ukey = next(k for k in params.keys() if k.endswith(".samples_per_voxel"))
    params[ukey] = 1.0
    params.update()
    again: list[str] = []
    a2 = _opacity(scene, params, again)
    assert not again and np.abs(a2 - a0).max() < 1e-5
    # the second: the correction on, the unit at the step before
    scene.integrator().set_options(samples_per_voxel=4.0, opacity_correction=True, opacity_unit_distance=0.0625)
    a3 = _opacity(scene, params, again)
    assert not again
    n3 = np.log1p(-a3[inside]) / np.log1p(-0.02)
    assert np.abs(n3 - n0).max() <= 2.0, np.abs(n3 - n0).max()


# slow tier (session 35): [on]; the default run keeps the warning's threshold with the correction off in [off] (the
# threshold is the change of 1 - T, the correction's either way), and with it on a material resample warned in
# tests/test_review239.py::test_a_grid_resampled_mid_fit_warns_that_the_opacity_unit_moved
@pytest.mark.parametrize("corrected", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["off", "on"])
def test_the_unit_warning_is_said_where_the_change_is_material(corrected):
    """When a change of h is material: the same TF on data of voxel length h1 in place of h0 multiplies each ray's
    optical depth by k = h0 / h1 (either way: the correction off, f / h samples a unit; on, a unit of h), so a ray's
    opacity 1 - T becomes 1 - T^k. Its largest change over T in [0, 1] is at T* = k^(1/(1-k)): T*(1/k - 1) (from
    d/dT (T^k - T) = 0); the warning is said where that reaches one 8-bit LSB, 1/255 (k outside [0.9894, 1.0107]).
    The twin: the largest |T^k - T| over 200001 values of T. Hard inputs: 100^3 -> 101^3 (k = 1.01, 0.00368 < 1/255:
    not said; review239's warning said every change of h over 1e-6 relative) and 100^3 -> 102^3 (k = 1.02, 0.00728:
    said), with the correction off and on; and back 102^3 -> 100^3 (k = 0.98, said)."""
    for n, warned in ((101, False), (102, True)):
        scene, params, key = _constant_demo(1, n=100, opacity_correction=corrected)
        _opacity(scene, params)
        said: list[str] = []
        _resampled(params, key, n)
        _opacity(scene, params, said)
        assert len(said) == int(warned), (corrected, n, said)
        if warned:
            _resampled(params, key, 100)
            _opacity(scene, params, said)
            assert len(said) == 2 and "from 0.0196078 to 0.02" in said[1], said

    from rcq.renderer import UNIT_MOVED_CHANGE, unit_moved_change

    assert UNIT_MOVED_CHANGE == 1.0 / 255.0
    t = np.linspace(0.0, 1.0, 200001)
    for k in (0.25, 0.5, 0.98, 0.99, 1.0, 1.01, 1.0107, 1.02, 2.0, 4.0):
        assert abs(unit_moved_change(k) - np.abs(t**k - t).max()) < 1e-6, k
    assert unit_moved_change(1.0) == 0.0 and abs(unit_moved_change(4.0) - 0.75 * 4 ** (-1 / 3)) < 1e-12


def test_physical_mode_without_the_correction_takes_no_change_from_a_resample():
    """Physical mode with the correction off weighs each sample by h (sigma_t h), over f / h samples a unit: sigma_t
    f a unit, h gone. absorb.xml's grid made a constant 8^3 of 0.3, f = 4, resampled to 32^3: no warning, and the
    mean opacity moves by under 1 % (0.8008 -> 0.7984, the chords' partial segments), where the TF scene's doubles
    (the test above)."""

    import drjit as dr
    import mitsuba as mi

    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    scene = load_scene(scene_path("absorb.xml"), res="16")
    scene.integrator().set_options(termination=0, opacity_aov=True, opacity_correction=False, samples_per_voxel=4)
    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    params[key] = dr.full(mi.TensorXf, 0.3, (8, 8, 8, 1))
    params.update()
    a0 = _opacity(scene, params)
    said: list[str] = []
    _resampled(params, key, 32)
    a1 = _opacity(scene, params, said)
    assert not said
    assert a0.mean() > 0.5 and abs(a1.mean() / a0.mean() - 1.0) < 0.01, (a0.mean(), a1.mean())


def test_preintegrated_with_the_correction_off_is_told_the_corrected_fix():
    """order='preintegrated' corrects its table for the step whatever opacity_correction says (measured: its mean
    opacity 0.0980 at f = 1 and 4, the correction on or off), so its image moves as the corrected one does, with
    the unit h: the warning offers opacity_unit_distance at h before, with the correction on (it is refused with
    the correction off); set so, the coarse picture comes back (to 2e-5, test_review239's bound)."""
    scene, params, key = _constant_demo(4, opacity_correction=False, order="preintegrated", shading="none")
    a0 = _opacity(scene, params)
    said: list[str] = []
    _resampled(params, key, 32)
    a1 = _opacity(scene, params, said)
    assert len(said) == 1 and a1.mean() > 2 * a0.mean()
    assert "set_options(opacity_correction=True, opacity_unit_distance=0.25)" in said[0], said[0]
    assert "samples_per_voxel'] =" not in said[0]
    scene.integrator().set_options(opacity_correction=True, opacity_unit_distance=0.25)
    a2 = _opacity(scene, params, said)
    assert len(said) == 1 and np.abs(a2 - a0).max() < 2e-5


# -- 3. area lights in single scattering --------------------------------------------------------------------------
def _lamp_scene(integrator, lamps: dict):
    """test_review52's spot scene with ``lamps`` in place of the spot: a 16^3 Gaussian blob (scale 4, albedo 0.8,
    isotropic) in a cube on [-1, 1]^3, seen from (0.9, 1.1, 3.4) on a 16x16 film, no other emitter."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    return mi.load_dict({
        "type": "scene", "integrator": integrator, **lamps,
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob), "accel": False,
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}}})


def _rect(angle: float) -> dict:
    """A 1.4 x 1.4 ``rectangle`` at y = 3 (out of the camera's view) with an ``area`` emitter of radiance
    (5, 4, 3): turned 90 degrees about x it faces down, onto the blob; -90 it faces away (Mitsuba's area light is
    one-sided)."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    return {"lamp": {"type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], angle).scale(0.7),
                     "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 4, 3]}}}}


_BALL = {"ball": {"type": "sphere", "center": [1.8, 1.2, -1.5], "radius": 0.4,
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [2, 3, 4]}}}}


# slow tier (session 34): [rect] and [ball] alone; the default run keeps each lamp's single scattering against
# volpath in [both] (both lamps in one render; measured, raycast 16 spp: the sphere sends 11 % of the red image mean
# and 28 % of the blue, the rectangle the rest: [both]'s bound of 1 % finds an error of 4 % in the sphere's term,
# 1.4 % in the rectangle's, where [ball] and [rect] find 1 %)
@pytest.mark.parametrize("lamps", [pytest.param("rect", marks=pytest.mark.slow),
                                   pytest.param("ball", marks=pytest.mark.slow), "both"])
def test_single_scattering_of_an_area_light_is_volpaths(lamps):
    """A Mitsuba user's scattering scene lit the Mitsuba way, by an ``area`` emitter on a shape (a rectangle above
    the medium; a sphere behind it; both), rendered by raycast in physical mode. Before: refused (review237's
    message: "knows 'directional', 'point' and 'spot' emitters and the environment, not the <emitter
    type="area"> of shape 'lamp'"). Now a point on each area light is drawn per march sample by the emitter's own
    ``sample_direction`` (radiance over the pdf in solid angle), its shadow march up to it: each channel's image
    mean (16x16, 4 x 16 spp, f = 8) within 1 % and 5 standard errors (both renderers') of volpath's at max_depth 2
    (single scattering; 4 x 512 spp). Measured: the rectangle 0.3 % under volpath, the sphere 0.28 %, both
    0.45 %, as a point light's -0.36 % (test_review52: the shadow march's quadrature)."""
    import mitsuba as mi

    chosen = {"rect": _rect(90), "ball": _BALL, "both": dict(_rect(90), **_BALL)}[lamps]
    rc = [np.array(mi.render(_lamp_scene({"type": "raycast", "samples_per_voxel": 8, "termination": 0.0}, chosen),
                             spp=16, seed=20 + k), np.float64).mean(axis=(0, 1)) for k in range(4)]
    vp_scene = _lamp_scene({"type": "volpath", "max_depth": 2}, chosen)
    vp = [np.array(mi.render(vp_scene, spp=512, seed=10 + k), np.float64).mean(axis=(0, 1)) for k in range(4)]
    m_rc, m_vp = np.mean(rc, axis=0), np.mean(vp, axis=0)
    se = np.hypot(np.std(rc, axis=0, ddof=1), np.std(vp, axis=0, ddof=1)) / 2.0
    assert np.all(m_vp > 1e-4), m_vp  # lit: something to agree on
    assert np.all(np.abs(m_rc - m_vp) < 5 * se), (m_rc, m_vp, se)
    assert np.all(np.abs(m_rc - m_vp) < 0.01 * m_vp), (m_rc, m_vp)


def test_an_area_light_facing_away_lights_nothing_and_the_switch_off_refuses_it(monkeypatch):
    """The rectangle turned to face away from the medium: Mitsuba's area light is one-sided, so volpath's image
    is 0, and raycast's is 0 in every pixel (sample_direction's weight is 0 behind it). With
    ``AREA_SCATTERING`` off (the code before) the scene is refused with review237's words."""
    import mitsuba as mi

    from rcq.errors import SceneError
    from rcq.march import lights

    away = _rect(-90)
    assert np.all(np.array(mi.render(_lamp_scene({"type": "raycast"}, away), spp=4)) == 0.0)
    assert np.array(mi.render(_lamp_scene({"type": "volpath", "max_depth": 2}, away), spp=16)).max() == 0.0
    monkeypatch.setattr(lights, "AREA_SCATTERING", False)
    with pytest.raises(RuntimeError) as info:
        mi.render(_lamp_scene({"type": "raycast"}, _rect(90)), spp=1)
    inner = info.value
    while inner.__cause__ is not None:
        inner = inner.__cause__
    assert isinstance(inner, SceneError) and "not the <emitter type=\"area\"> of shape 'lamp'" in str(inner)


def test_the_gradient_through_an_area_lights_shadow_rays_is_the_central_difference():
    """Reverse mode of the area lights' term: the adjoint walks the same shadow rays (the points drawn from the
    ray's seed and the sample's (piece, j), as the environment's directions). The derivative of the image mean
    along sigma_t.data's own direction (the data times 1 + e) against the central difference at e = +-0.01 of the
    same realization (mi.render's seed_grad 4 is the primal seed 4 of the differences): within 1e-3 relative
    (measured 4e-5 for the rectangle, 1e-4 for the sphere; a point light's 4e-5). Session 36: 2 spp, not 4: the
    rectangle and ball measured 5.1e-5 off at seeds 4, 6 and 8 (2 spp) and 5.4e-5 at 1 spp, 20 times inside."""
    import drjit as dr
    import mitsuba as mi

    from rcq.analysis import fit

    scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 4, "termination": 0.0}, dict(_rect(90), **_BALL))
    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    d0 = mi.TensorXf(params[key])

    def loss(e: float) -> float:
        params[key] = d0 * (1.0 + e)
        params.update()
        return float(np.array(mi.render(scene, params, spp=2, seed=4), np.float64).mean())

    fd = (loss(0.01) - loss(-0.01)) / 0.02
    params[key] = mi.TensorXf(d0)
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.mean(mi.render(scene, params, spp=2, seed=3, seed_grad=4), axis=None))
    ad = float((np.array(dr.grad(params[key]), np.float64) * np.array(d0, np.float64)).sum())
    assert fd > 0 and abs(ad / fd - 1.0) < 1e-3, (ad, fd)


_LAMP_XML = """<scene version="3.0.0">
    <integrator type="volpath"><integer name="max_depth" value="2"/></integrator>
    <shape type="rectangle" id="lamp">
        <transform name="to_world"><scale value="0.7"/><rotate x="1" angle="90"/><translate y="3"/></transform>
        <emitter type="area"><rgb name="radiance" value="5, 4, 3"/></emitter>
    </shape>
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0.8"/><float name="scale" value="4"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="data/blob.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform></volume>
        </medium>
    </shape>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
</scene>
"""


# slow tier (session 34): the default run keeps the area light's single scattering against volpath in
# tests/test_review249.py::test_single_scattering_of_an_area_light_is_volpaths[both] and compare's floor of an area
# light's pixels (area_bound) in tests/test_review256.py::test_area_bound_of_a_lamp_facing_away_from_the_boxs_centre
@pytest.mark.slow
def test_rcq_compare_of_an_area_lit_volpath_scene(tmp_path, capsys):
    """The user's volpath scene (max_depth 2) of the blob under the rectangle's area light, as an XML file, and
    ``rcq compare lamp.xml -o DIR --quick --res 16``. Before: exit 2 (raycast refused the area light). With the
    area light scattered but no bound of one volpath sample's value from it (the agreement's floor, which the
    delta lights and the environment have: ``sample_bound_image``), pixels whose 6 volpath batches were all 0 had
    a floor of 0: DISAGREE at max|t| 157 (p(pixel) 1.3e-4) where the image means agreed (p 0.79). Now
    :func:`rcq.analysis.compare.area_bound` (2 p_max L A / r^2, derived there) floors them: PASS (max|t| 2.67 in
    the run measured); and the test keeps its power: ``--raycast opacity_correction=false --raycast
    samples_per_voxel=4`` (the README's wrong raycast) FAILs (exit 1; max|t| 37.6, p(image mean) 4.5e-14)."""
    import mitsuba as mi

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    mi.VolumeGrid(np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]).write(
        str(tmp_path / "data" / "blob.vol"))
    xml = tmp_path / "lamp.xml"
    xml.write_text(_LAMP_XML, encoding="utf-8")
    base = ["compare", str(xml), "--quick", "--res", "16", "-q"]
    assert cli.main(base + ["-o", str(tmp_path / "ok")]) == 0
    assert "PASS: raycast and volpath agree" in capsys.readouterr().out
    report = json.loads((tmp_path / "ok" / "compare.json").read_text(encoding="utf-8"))
    assert report["agreement"]["max_abs_t"] < 5.0, report["agreement"]
    assert cli.main(base + ["-o", str(tmp_path / "wrong"), "--raycast", "opacity_correction=false",
                            "--raycast", "samples_per_voxel=4"]) == 1
    assert "FAIL: raycast and volpath disagree" in capsys.readouterr().out


def test_rcq_compare_refuses_a_shape_between_the_medium_and_an_area_light(tmp_path, capsys, monkeypatch):
    """The same scene with a plain rectangle 'shade' (1 x 1, Mitsuba's default diffuse BSDF) between the blob
    and the lamp, at y = 2: volpath's shadow rays to the lamp meet it, raycast's cross it (raycast draws media only),
    so the two render different scenes. compare refuses such scenes for delta lights and the environment
    (``undrawn_shadows``), naming what to do; for an area light it checked no shadow ray and would have run to a
    FAIL whatever raycast does. Now its shadow probes include 16 points drawn on each area light from every probe
    point (each ray ending short of the light's own surface): exit 2, "shadow rays from the medium to a light meet
    them"; the unshaded scene still compares (the test above: the lamp's own shape blocks nothing). (review261:
    raycast's shadow rays now stop at the shade as volpath's do, and compare compares the scene,
    tests/test_review261.py; the refusal stays where they do not, ``SHADOW_OCCLUSION`` off, as here.)"""
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    import mitsuba as mi

    from rcq.march import scatter

    monkeypatch.setattr(scatter, "SHADOW_OCCLUSION", False)

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    mi.VolumeGrid(np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]).write(
        str(tmp_path / "data" / "blob.vol"))
    xml = tmp_path / "shaded.xml"
    shade = ('<shape type="rectangle" id="shade"><transform name="to_world"><scale value="0.5"/><rotate x="1" '
             'angle="90"/><translate y="2"/></transform></shape>\n    <shape type="cube">')
    assert _LAMP_XML.count('<shape type="cube">') == 1
    xml.write_text(_LAMP_XML.replace('<shape type="cube">', shade), encoding="utf-8")
    assert cli.main(["compare", str(xml), "--quick", "--res", "16", "-q", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "'shade' (Rectangle)" in err and "shadow rays from the medium to a light meet them" in err, err
