"""Review 73: ``rcq compare`` and its volpath check on dense media, thin media, clipped cameras and scenes
written the way Mitsuba's own documentation writes them."""

import math
import os
import signal
import subprocess
import sys
import time

import mitsuba as mi
import numpy as np
import pytest

import rcq.scenes

T = mi.ScalarTransform4f
#: compare's --res in the tests of section 4 (16 before session 34, whose numbers their docstrings give; each
#: passes at 8, measured: the offsets' prediction still < -1e-6, the agreements PASS, the notes the same)
RES = 8


def _absorb(tmp_path, **defines):
    """The bundled absorb.xml copied into tmp_path (its grid by absolute path)."""
    with open(rcq.scenes.path("absorb.xml"), encoding="utf-8") as fh:
        text = fh.read()
    data = os.path.join(os.path.dirname(rcq.scenes.path("absorb.xml")), "data", "absorb.vol")
    path = tmp_path / "absorb.xml"
    path.write_text(text.replace("data/absorb.vol", data), encoding="utf-8")
    return str(path)


class _Stopped(Exception):
    """Raised where a compare stopped by :func:`_to_the_offsets` has described its offsets' check."""


def _to_the_offsets(monkeypatch) -> list:
    """A compare (``run_compare``) stopped where its offsets' check is described, after its agreement and before its
    speed rows (session 37: those rows, 40 % of a --quick compare's time, are not what the tests using this
    check): the list it returns gets that check's dict; the compare raises :class:`_Stopped` there."""
    from rcq.analysis import compare

    seen = []

    def stop(checked):
        seen.append(checked)
        raise _Stopped

    monkeypatch.setattr(compare, "describe_offsets", stop)
    return seen


# ---------------------------------------------------------------------------------------------------------
# 1. a dense medium: volpath's null collisions, and a signal inside its kernel


def test_compare_refuses_a_medium_whose_volpath_paths_make_millions_of_null_collisions(tmp_path, capsys, monkeypatch):
    """A user compares absorb.xml with its medium's scale at 1e7 (a scan in metres whose attenuation is per
    millimetre): ``rcq compare absorb.xml -D scale=1e7 --quick --res 8``. Before: volpath's delta tracking makes
    a tentative collision every 1e-7 units where the grid is thin (majorant 1e7, the grid's corners near 0), the
    first render ran 120 s at 8x8 (hours at compare's default 48x48, 8.7e10 null collisions expected) and a
    SIGTERM at 40 s was acted on 80 s later. Now it is refused in about a second, before anything is rendered or
    written, saying the expected count a path (1e4; the bundled scene at its scale 6: 6.5), the majorant and what
    to do; at scale 1e3 (260 a path) it runs, with a NOTE that volpath will be slow."""
    scene = _absorb(tmp_path)
    out = tmp_path / "out"
    from rcq import cli

    # (session 36: the command in this process, rcq.cli.main, not `python -m rcq`: the refusal is compare's)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    t0 = time.monotonic()
    rc = cli.main(["compare", scene, "-o", str(out), "-D", "scale=1e7", "--quick", "--res", "8"])
    took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert rc == 2, (rc, err[-2000:])
    assert "null collisions a path" in err and "majorant 1e+07" in err, err
    assert "scale" in err and "raycast alone" in err and "the limit is 1000" in err, err
    assert not out.exists(), os.listdir(out)
    assert took < 45, took
    # the check alone at the bundled scale and at 1e3: nothing said at 6, a NOTE at 1e3, no refusal
    from rcq.analysis.compare import dense_medium_check, medium_pixels
    from rcq.io.scene import load_scene_with

    for value, noted in (("6", False), ("1e3", True)):
        sc = load_scene_with(scene, {"scale": value}, size=16)
        said = []
        got = dense_medium_check(sc, mi.load_dict({"type": "raycast"}).renderer.grids(sc), medium_pixels(sc),
                                 True, said.append)
        assert (got["mean_per_path"] > 100) == noted and bool(said) == noted, (value, got, said)
        assert not noted or said[0].startswith("NOTE") and "will be slow" in said[0], said


def test_null_collisions_expected_on_a_constant_grid_with_one_hot_voxel():
    """The estimate compare's refusal rests on, against its closed form. An 8^3 grid of 0.5 (scale 4) with one
    voxel of 100 in a corner: volpath's majorant is 4 x 100 = 400 (``get_majorant``: scale x the grid's largest
    value), while a ray down the box's axis through its middle sees sigma_t = 4 x 0.5 = 2 exactly (trilinear
    interpolation reaches the hot voxel's neighbours only). Delta tracking there makes null collisions at rate
    400 - 2 while the ray survives, e^{-2t}: N = (400 - 2) (1 - e^{-2 L}) / 2 over the chord L = 2 of the box on
    [-1, 1]^3 = 199 (1 - e^{-4}) = 195.36. A grid of one value has none (its majorant is its sigma_t), nor a
    homogeneous medium however dense (scale 1e7: volpath samples it analytically)."""
    from rcq.analysis.collisions import expected_null_collisions, majorant

    def scene(grid, medium=None):
        medium = medium or {"type": "heterogeneous", "scale": 4.0, "albedo": 0.0,
                            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid), "accel": False,
                                        "to_world": T().translate([-1, -1, -1]).scale(2)}}
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast"},
            "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                       up=[0, 1, 0]).scale([0.05, 0.05, 1]),
                       "film": {"type": "hdrfilm", "width": 2, "height": 2, "rfilter": {"type": "box"}}},
            "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium}})

    grid = np.full((8, 8, 8, 1), 0.5, np.float32)
    grid[0, 0, 0, 0] = 100.0
    sc = scene(grid)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(sc)
    assert majorant(grids[0]) == pytest.approx(400.0)
    n = expected_null_collisions(sc, grids)
    expected = (400.0 - 2.0) * (1.0 - math.exp(-2.0 * 2.0)) / 2.0
    np.testing.assert_allclose(n, expected, rtol=1e-4)
    flat = scene(np.full((8, 8, 8, 1), 0.5, np.float32))
    assert np.abs(expected_null_collisions(flat, mi.load_dict({"type": "raycast"}).renderer.grids(flat))).max() \
        < 1e-9
    dense = scene(None, {"type": "homogeneous", "sigma_t": 1.0, "scale": 1e7, "albedo": 0.0})
    assert expected_null_collisions(dense, mi.load_dict({"type": "raycast"}).renderer.grids(dense)).max() == 0.0


# slow tier (session 34): the default run keeps the watching thread that stops a render inside its kernel in this
# test's [SIGTERM] (the same thread and grace for both signals; only the word and the exit status differ)
@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)],
                         ids=["SIGTERM", "SIGINT"])
def test_a_signal_inside_a_volpath_kernel_stops_the_command(tmp_path, sig):
    """A user renders a dense medium with volpath (``rcq render absorb.xml -D integrator=volpath -D scale=1e7
    -D res=32 --spp 64``: 1e4 null collisions a path, one kernel of many minutes) and stops it: ``timeout``'s
    SIGTERM, or Ctrl-C. Before: Python acts on a signal only between bytecodes and Dr.Jit runs its kernel to the
    end, so the process went on (80 s and more; at compare's sizes hours), stoppable by SIGKILL alone. Now a
    watching thread sees the signal (Python's wakeup fd) and, where the same render is still running
    ``RCQ_STOP_GRACE_S`` seconds later (1 here, 3 by default), removes rcq's temporaries, says ``rcq:
    terminated`` (``interrupted``) and exits 143 (130) within about a second."""
    scene = _absorb(tmp_path)
    # a line on stderr where the render starts (check_scene is render()'s last step before mi.render)
    code = ("import sys, rcq.io.scene as s; c = s.check_scene; "
            "s.check_scene = lambda *a, **k: (c(*a, **k), print('RENDERING', file=sys.stderr, flush=True))[0]; "
            "from rcq.cli import main; sys.exit(main(sys.argv[1:]))")
    env = dict(os.environ, RCQ_STOP_GRACE_S="1")
    proc = subprocess.Popen([sys.executable, "-c", code, "render", scene, "-o", str(tmp_path / "vp.exr"),
                             "-D", "integrator=volpath", "-D", "scale=1e7", "-D", "res=32", "--spp", "64"],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    try:
        line = proc.stderr.readline()
        while line and "RENDERING" not in line:
            line = proc.stderr.readline()
        assert "RENDERING" in line, proc.stderr.read()
        # inside the render: its kernel, or with an empty kernel cache (CI's fresh clone) its LLVM build, after
        # which mi.render returns with the kernel launched and Python's handler raises; session 34's cold run
        # went past the 20 s below there (2 of 5 cold runs here; the watched call now waits for its kernel:
        # tests/test_review84.py::test_a_signal_raised_as_the_render_returns_with_its_kernel_running_still_stops_it)
        time.sleep(1.0)
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(sig)
        try:
            err = proc.communicate(timeout=20)[1]
        except subprocess.TimeoutExpired:
            pytest.fail("the render went on 20 s after the signal")
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    word, code_ = ("terminated", 143) if sig == signal.SIGTERM else ("interrupted", 130)
    assert proc.returncode == code_, (proc.returncode, err)
    assert f"rcq: {word}: the render under way did not stop within 1 s" in err, err
    assert took < 10, took
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".rcq-")], os.listdir(tmp_path)
    assert not (tmp_path / "vp.exr").exists()


# ---------------------------------------------------------------------------------------------------------
# 2. the offsets' check on a nearly transparent medium


def _data(n=24, seed=4):
    """tests/test_volpath_offsets.py's grid."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    v = 0.6 + 0.4 * np.sin(5 * x + 3 * y) * np.cos(4 * z) + 0.1 * rng.uniform(size=(n, n, n))
    return np.clip(v, 0.05, None).astype(np.float32)


def _small_cube(integrator, thin):
    """tests/test_volpath_offsets.py's oblique orthographic view of a 24^3 grid in a cube of half-size 0.01 (a
    1 cm scene, where volpath's ray offsets show), its sigma_t times ``thin``, under a white sky, 16x16."""
    S = 0.01
    look = T().look_at(origin=[2.2 * S, 1.7 * S, 2.9 * S], target=[0, 0, 0], up=[0, 0, 1])
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "orthographic", "to_world": look @ T().scale([0.9 * S, 0.9 * S, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "cube": {"type": "cube", "to_world": T().scale(S), "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": thin / S,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                                          "to_world": T().scale(S).translate([-1, -1, -1]).scale(2)}}}})


def test_the_offsets_check_does_not_warn_of_a_bias_below_one_samples_step_in_a_thin_medium():
    """``rcq compare`` on a 1 cm cube whose medium is nearly transparent (sigma_t x 1e-6; optical depth about
    1e-6), at --quick's batches (volpath 6 x 64 spp, raycast 4 x 32; floor one sample's step, 1/384). volpath's
    offsets predict an image-mean bias of -2.1e-9, and the test's image mean cannot see anything below its floor
    of one sample's step, sqrt(mean f^2) / N = (1/384) / 256 = 1.0e-5 (review 60's floor). Before: the offsets'
    standard error had no floor; volpath's batches showed no collision (no spread), so it was raycast's pixel
    jitter alone, 1.8e-9, and compare said "WARNING: ... volpath's offsets ... a disagreement may be volpath's"
    at 1.14 standard errors. Now its standard error has the test's floor (1.02e-5): z 2e-4, no warning; the
    medium at full density (optical depth about 1) is unchanged (se 1.87e-3 before and after, z 0.36)."""
    from rcq.analysis import offsets
    from rcq.analysis.batches import render_batches
    from rcq.analysis.stats import agreement

    floor = 1.0 / 384
    checks = {}
    for thin in (1e-6, 1.0):
        s = _small_cube({"type": "volpath", "max_depth": -1}, thin)
        grids = mi.load_dict({"type": "raycast"}).renderer.grids(s)
        vp = render_batches(s, s.integrator(), batches=6, spp=64, seed0=10_000)
        r = _small_cube({"type": "raycast", "samples_per_voxel": 16.0, "termination": 0.0}, thin)
        rc = render_batches(r, r.integrator(), batches=4, spp=32, seed0=0)
        checks[thin] = offsets.offset_check(s, grids, rc, vp, floor)
        if thin < 1:
            assert agreement(rc, vp, floor=floor)[0].passed
            assert abs(checks[thin]["predicted_mean"]) < 1e-8  # far below the test's floor of 1.0e-5
    assert checks[1e-6]["se_mean"] >= (1.0 / 384) / 256, checks
    assert not checks[1e-6]["warn"] and checks[1e-6]["z_mean"] < 0.01, checks
    assert not offsets.describe(checks[1e-6]).startswith("WARNING")
    # a medium of normal density: the volpath noise dominates, the floor changes nothing measurable
    assert 1e-3 < checks[1.0]["se_mean"] < 4e-3 and 0.1 < checks[1.0]["z_mean"] < 1.0, checks[1.0]


# ---------------------------------------------------------------------------------------------------------
# 3. far_clip and a shape in front of the box


def _blob8(n=8):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1.0) - 0.5
    return (0.3 + np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08)).astype(np.float32)[..., None]


def _clipped(integrator, sphere):
    """A gridvolume in its cube on [-1, 1]^3 (the box test's path: one medium, its shape the grid's box) seen
    from z = 4 (fov 30, 12x12) with far_clip 2.5, before the box (entry at 3); ``sphere``: a sphere of radius
    0.5 at z = 1.8 (front at 1.9, within the clip) with a null BSDF, ``"invisible"`` (no medium) or
    ``"medium"`` (the interface of another, nearly empty, homogeneous medium)."""
    d = {"type": "scene", "integrator": integrator,
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob8()), "accel": False,
                                           "to_world": T().translate([-1, -1, -1]).scale(2)}}},
         "sensor": {"type": "perspective", "fov": 30, "far_clip": 2.5,
                    "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}}}
    if sphere:
        d["sphere"] = {"type": "sphere", "center": [0, 0, 1.8], "radius": 0.5, "bsdf": {"type": "null"}}
        if sphere == "medium":
            d["sphere"]["interior"] = {"type": "homogeneous", "albedo": 0.0,
                                       "sigma_t": {"type": "rgb", "value": 1e-4}}
    return mi.load_dict(d)


# slow tier (session 34): the default run keeps a surface before far_clip lifting it in this test's [invisible]
# (the case that failed before; a sphere of another medium took the walk and agreed before too) and [None]
@pytest.mark.parametrize("sphere", ["invisible", pytest.param("medium", marks=pytest.mark.slow), None])
def test_a_surface_before_far_clip_lifts_it_on_the_box_path_as_in_volpath(sphere):
    """A user's gridvolume cube with a sensor far_clip of 2.5, short of the box (entry at 3), and a null-BSDF
    sphere in front of it within the clip. volpath ends the camera ray's first segment at the sphere and spawns
    a ray without maxt there, so the pixels seen through the sphere show the medium (the centre's 4x4 pixels:
    0.094 at 1024 spp), the others the sky (1.0). Before: raycast's and rcq_exact's box test applied far_clip to
    the box itself (entered = t_near < maxt) and showed the sky, 1.0, through an invisible sphere (a sphere of
    another medium took the walk through every surface, and agreed). Now a surface before maxt lifts it there:
    0.0941 for raycast and rcq_exact, within volpath's standard error (0.0023 over the 16 pixels); without the
    sphere every method shows the sky (maxt still ends a ray that meets nothing before it)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # raycast draws media only (the invisible sphere is no medium's)
        vp = np.array(mi.render(_clipped({"type": "volpath", "max_depth": -1}, sphere), spp=1024, seed=1))[..., 0]
        rc = np.array(mi.render(_clipped({"type": "raycast", "samples_per_voxel": 8.0}, sphere), spp=16,
                                seed=1))[..., 0]
        ex = np.array(mi.render(_clipped({"type": "rcq_exact"}, sphere), spp=16, seed=1))[..., 0]
    c = slice(4, 8)
    if sphere is None:
        np.testing.assert_array_equal(vp, 1.0)
        np.testing.assert_allclose(rc, 1.0, atol=1e-6)
        np.testing.assert_allclose(ex, 1.0, atol=1e-6)
        return
    centre = vp[c, c]
    se = math.sqrt(centre.mean() * (1 - centre.mean()) / 1024 / centre.size)  # one sample: 0 or the sky's 1
    assert centre.mean() < 0.2  # volpath sees the medium through the sphere
    for img in (rc, ex):
        assert abs(img[c, c].mean() - centre.mean()) < 5 * se, (img[c, c].mean(), centre.mean(), se)
        assert abs(img.mean() - vp.mean()) < 0.01, (img.mean(), vp.mean())
    for img in (vp, rc, ex):  # the corners miss the sphere (13 degrees across, the corners 20 degrees out)
        np.testing.assert_allclose(img[[0, 0, -1, -1], [0, -1, 0, -1]], 1.0, atol=1e-6)  # clipped: the sky


# ---------------------------------------------------------------------------------------------------------
# 4. scenes written the way Mitsuba's documentation writes them

_DOC_SCENE = """<scene version="3.0.0">
    <integrator type="volpath"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="1, 1.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="48"/>
            <rfilter type="gaussian"/></film>
    </sensor>
    <emitter type="directional"><vector name="direction" value="0.3,-1,-0.2"/><rgb name="irradiance" value="2"/>
    </emitter>
    <shape type="cube">
        <transform name="to_world"><scale value="0.8, 0.6, 0.7"/><rotate y="1" angle="30"/></transform>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            ALBEDO
            <float name="scale" value="4"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="blob.vol"/>
                <transform name="to_world">
                    <scale value="2"/><translate value="-1, -1, -1"/>
                    <scale value="0.8, 0.6, 0.7"/><rotate y="1" angle="30"/>
                </transform>
            </volume>
        </medium>
    </shape>
    FLOOR
</scene>
"""
_FLOOR = ('<shape type="rectangle"><transform name="to_world"><scale value="4"/><rotate x="1" angle="90"/>'
          '<translate value="0, -1.2, 0"/></transform><bsdf type="diffuse"/></shape>')


def _doc_scene(tmp_path, albedo, floor=False, name="doc.xml"):
    """A rotated, scaled cube holding a 16^3 blob (scale 4) under a sun, Mitsuba's default gaussian filter;
    ``albedo``: a float, or ``"grid"`` (a gridvolume of its own ramping 0.3 to 0.9 along x, at Mitsuba's
    default placement, the unit cube, as the documentation's examples leave it)."""
    n = 16
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1.0) - 0.5
    mi.VolumeGrid(np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.06).astype(np.float32)[..., None]).write(
        str(tmp_path / "blob.vol"))
    mi.VolumeGrid((0.3 + 0.6 * (x + 0.5)).astype(np.float32)[..., None]).write(str(tmp_path / "albedo.vol"))
    text = _DOC_SCENE.replace("ALBEDO", '<volume type="gridvolume" name="albedo"><string name="filename" '
                              'value="albedo.vol"/></volume>' if albedo == "grid"
                              else f'<float name="albedo" value="{albedo}"/>')
    path = tmp_path / name
    path.write_text(text.replace("FLOOR", _FLOOR if floor else ""), encoding="utf-8")
    return str(path)


def test_compare_floors_and_shadows_take_an_albedo_grids_largest_value(tmp_path):
    """A user's medium whose ``albedo`` is a gridvolume texture (0.3 to 0.9; raycast scatters by it as volpath
    does since review 65), in a rotated, scaled cube under a sun: ``rcq compare doc.xml --quick --res 16``.
    Before: compare's per-pixel floor (one volpath sample's largest step) and its check for shapes shadowing the
    medium read ``grid.albedo``, None for an albedo grid, as 0: the floor was 1e-6 in every pixel (against
    0.9 x (1/4pi) x 2 / 384 = 3.7e-4 for a constant albedo of 0.9, the grid's largest), pixels whose volpath
    batches happened to agree closely got huge t, and compare said ``FAIL: raycast and volpath disagree``
    (max|t| 23.5, p(sum t^2) 0) of a raycast that agrees; and a floor under the medium, lit from above, was not
    seen to shadow it (a sun from below: compare went on to render where the floor blocks the light volpath
    scatters). Now both read ``albedo_max``: the floor is the constant albedo 0.9's to the bit, the compare
    agrees (max|t| 2.6), and the floor's shadow is found as for a constant albedo (compare refuses it)."""
    from rcq.analysis.compare import sample_bound_image, undrawn_shadows
    from rcq.io.scene import load_scene_with

    grid_path = _doc_scene(tmp_path, "grid")
    flat_path = _doc_scene(tmp_path, 0.9, name="flat.xml")
    floors = []
    for p in (grid_path, flat_path):
        sc = load_scene_with(p, {}, size=16)
        floors.append(sample_bound_image(sc, mi.load_dict({"type": "raycast"}).renderer.grids(sc)))
    assert floors[1].min() > 0.1  # the sun's scattering bound, 0.9 x (1/4pi) x 2 = 0.143
    np.testing.assert_array_equal(floors[0], floors[1])
    # (session 34: the compare's PASS on this scene in the slow tier, test_compare_agrees_on_an_albedo_grid below)
    # a floor under the cube and the sun below it (light going up): the floor blocks the light volpath
    # scatters, for the grid's albedo as for a constant one (before: the grid's medium had no points to test)
    shadows = []
    for albedo in ("grid", 0.9):
        path = _doc_scene(tmp_path, albedo, floor=True, name=f"floor-{albedo}.xml")
        with open(path, encoding="utf-8") as fh:
            text = fh.read().replace('value="0.3,-1,-0.2"', 'value="0.3,1,-0.2"')
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        lit = load_scene_with(path, {}, size=16)
        shadows.append(undrawn_shadows(lit, mi.load_dict({"type": "raycast"}).renderer.grids(lit)))
    assert shadows == [True, True], shadows


# slow tier (session 34): the default run keeps the floor's being the constant albedo's to the bit and the shadow
# found (the fix) in tests/test_review73.py::test_compare_floors_and_shadows_take_an_albedo_grids_largest_value
@pytest.mark.slow
def test_compare_agrees_on_an_albedo_grid(tmp_path):
    """The end of the test above: ``rcq compare doc.xml --quick`` on the albedo grid's scene agrees (before: FAIL,
    max|t| 23.5, its floor 1e-6 in every pixel)."""
    from rcq.analysis.compare import run_compare

    said = []
    r = run_compare(_doc_scene(tmp_path, "grid"), str(tmp_path / "out"), res=RES, quick=True, progress=said.append)
    assert r["agreement"]["passed"], r["agreement"]


def test_the_offsets_check_sees_the_medium_of_a_film_with_mitsubas_default_filter(tmp_path, monkeypatch):
    """A user's absorb.xml whose film has Mitsuba's default gaussian filter (``<rfilter type="gaussian"/>``, or
    no rfilter at all): ``rcq compare --quick --res 16``. The agreement renders a copy of the scene with a box
    filter, and the offsets' check traced that copy's rays against the original scene's shapes, which they never
    meet: before, its predicted bias was exactly 0 (``+0.00e+00``) for every such film, whatever the scene's size.
    Now it traces the copy's own shapes: the same prediction as the bundled box-filter scene's (-1.8e-5, equal to
    float rounding: the same camera rays and the same raycast batches). (Session 37: each compare stopped once its
    offsets are checked, :func:`_to_the_offsets`; the agreement's box filter read from its line, which
    compare.json's ``agreement_rfilter`` records from the same scene.)"""
    from rcq.analysis.compare import run_compare

    box = _absorb(tmp_path)
    with open(box, encoding="utf-8") as fh:
        text = fh.read()
    gaussian = tmp_path / "gaussian.xml"
    gaussian.write_text(text.replace('<rfilter type="box"/>', '<rfilter type="gaussian"/>'), encoding="utf-8")
    seen = _to_the_offsets(monkeypatch)
    said = []
    for path, out in ((box, "box"), (str(gaussian), "g")):
        with pytest.raises(_Stopped):
            run_compare(path, str(tmp_path / out), res=RES, quick=True, progress=said.append)
    off_box, off_g = seen
    assert [s for s in said if "box reconstruction filter in place of the scene's gaussian" in s], said
    assert off_box["predicted_mean"] < -1e-6, off_box
    assert off_g["predicted_mean"] == pytest.approx(off_box["predicted_mean"], rel=1e-6), (off_g, off_box)


def _ghost(tmp_path):
    """absorb.xml made to scatter (albedo 0.5) with a null-BSDF sphere of no medium in front of the cube."""
    with open(_absorb(tmp_path), encoding="utf-8") as fh:
        text = fh.read()
    text = text.replace('<float name="albedo" value="0"/>', '<float name="albedo" value="0.5"/>')
    ghost = ('<shape type="sphere" id="ghost"><point name="center" x="0.25" y="0.3" z="1.9"/>'
             '<float name="radius" value="0.4"/><bsdf type="null"/></shape>')
    path = tmp_path / "ghost.xml"
    path.write_text(text.replace("</scene>", ghost + "\n</scene>"), encoding="utf-8")
    return path


def test_a_null_bsdf_shape_of_no_medium_is_not_a_shape_raycast_leaves_out(tmp_path):
    """(session 34: the default run's part of the test below, which compares the scene) The ghost sphere of
    :func:`test_compare_walks_through_a_null_bsdf_shape_of_no_medium_as_volpath_does` is no undrawn shape (before:
    it was one, ``undrawn_shapes`` named it, and compare refused the scene)."""
    from rcq.io.scene import load_scene_with
    from rcq.volume.grid import undrawn_shapes

    assert undrawn_shapes(load_scene_with(str(_ghost(tmp_path)), {}, size=8)) == []


# slow tier (session 34): the default run keeps the ghost shape's not being an undrawn shape (the fix) in
# tests/test_review73.py::test_a_null_bsdf_shape_of_no_medium_is_not_a_shape_raycast_leaves_out; compare's agreement
# on a scattering medium in tests/test_review73.py::test_compare_floors_and_shadows_take_an_albedo_grids_largest_value
@pytest.mark.slow
def test_compare_walks_through_a_null_bsdf_shape_of_no_medium_as_volpath_does(tmp_path):
    """A user's absorb.xml made to scatter (albedo 0.5, under its sky) with a null-BSDF sphere of no medium in
    front of the cube (radius 0.4 at (0.25, 0.3, 1.9): a helper shape, a medium taken out of it): ``rcq compare
    --quick --res 16``. volpath neither draws it nor stops at it (its null BSDF passes the camera ray and shadow
    rays on), nor does raycast. Before: it counted as a shape raycast does not draw ("volpath draws it"), which
    in a scattering medium under an environment blocks light, and compare refused the scene ("the two render
    different scenes"). Now it is invisible to both: no warning names it, compare tests every medium pixel and
    agrees."""
    import warnings

    from rcq.analysis.compare import run_compare
    from rcq.io.scene import load_scene_with
    from rcq.volume.grid import undrawn_shapes

    path = _ghost(tmp_path)
    assert undrawn_shapes(load_scene_with(str(path), {}, size=16)) == []
    said = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # res 8 (16 before review216; the compare 22 s -> 6.4 s warm, loaded): the agreement (seeded, alpha 0.01)
        # passes at 8^2 on 63 pixels (61 medium), p(pixel) 0.79, p(mean) 0.89, max|t| 3.1 (16^2: 223 (221),
        # 0.96, 0.81, 3.5); no warning names the ghost at either
        r = run_compare(str(path), str(tmp_path / "out"), res=8, quick=True, progress=said.append)
    assert not [str(w.message) for w in caught if "ghost" in str(w.message)]
    assert "undrawn_shapes" not in r and r["agreement"]["passed"], r["agreement"]
    assert r["agreement"]["pixels"] >= r["medium_pixels"]["pixels"] - 8, (r["agreement"], r["medium_pixels"])


_SMOKE = """<scene version="3.0.0">
    <integrator type="volpath"><integer name="max_depth" value="-1"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="stratified"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/></film>
    </sensor>
    <emitter type="directional"><vector name="direction" value="-0.4, -1, -0.6"/>
        <rgb name="irradiance" value="2"/></emitter>
    <medium type="homogeneous" id="smoke">
        <rgb name="albedo" value="0.8, 0.8, 0.8"/>
        <float name="sigma_t" value="1.5"/>
        <phase type="isotropic"/>
    </medium>
    <shape type="sphere">
        <float name="radius" value="1"/>
        <bsdf type="null"/>
        <ref name="interior" id="smoke"/>
    </shape>
</scene>
"""


def test_compare_on_a_homogeneous_smoke_sphere_says_its_rate_once_and_only_where_it_matters(tmp_path, monkeypatch):
    """Mitsuba's documentation's way of writing a medium: a ``homogeneous`` medium with an ``<rgb>`` grey albedo
    in a ``sphere``, a stratified sampler and the default gaussian filter, under a sun: ``rcq compare smoke.xml
    --quick --res 16``. compare renders the agreement at f = 64 (a one-voxel scattering medium) and its speed
    rows sweep f from 0.5 on purpose. Before: raycast's warning "samples_per_voxel=F ... too few for its single
    scattering; set samples_per_voxel to 16 or more" came 5 times in rcq's output (at the default f = 2 as the
    grids loaded, then for f = 0.5, 1, 2, 4 of the rows), about no render the test looked at, and compare agreed.
    Now none; and where the agreement itself takes a low rate (``--raycast samples_per_voxel=4``) one NOTE says
    so."""
    import warnings

    from rcq.analysis import compare
    from rcq.analysis.compare import run_compare
    from tests.conftest import no_figures

    path = tmp_path / "smoke.xml"
    path.write_text(_SMOKE, encoding="utf-8")
    # (session 37) volpath's rows at 4 and 16 spp (not 4 to 64) and the figures empty files: raycast's rows, at
    # --quick's f = 0.5 to 4, are the ones whose warnings this test is about
    monkeypatch.setattr(compare, "SPP_SWEEP", (4, 16))
    no_figures(monkeypatch)
    said = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = run_compare(str(path), str(tmp_path / "out"), res=RES, quick=True, progress=said.append)
    assert r["agreement"]["passed"], r["agreement"]
    too_few = [str(w.message) for w in caught if "too few" in str(w.message)] + [s for s in said if "too few" in s]
    assert too_few == [], too_few
    said = []
    # (session 37) stopped after its agreement (:func:`_to_the_offsets`): the NOTE is said before the agreement
    # renders, and the speed rows' raycasts, the same as the first compare's (the scene's own options, not
    # --raycast's), are that compare's to check
    _to_the_offsets(monkeypatch)
    with warnings.catch_warnings(record=True) as caught, pytest.raises(_Stopped):
        warnings.simplefilter("always")
        run_compare(str(path), str(tmp_path / "low"), res=RES, quick=True, progress=said.append,
                    raycast_options={"samples_per_voxel": 4.0})
    notes = [s for s in said if "too few" in s]
    assert len(notes) == 1 and notes[0].startswith("NOTE") and "from --raycast" in notes[0], said
    assert not [w for w in caught if "too few" in str(w.message)]
