r"""A user's review (fourth): scenes, scans and command lines as an outside user brings them.

Each test reproduces a bug found by trying rcq as a Mitsuba user would (the tutorials' scenes with the
integrator switched to ``raycast``, several sensors, other variants, one's own scans and folders), and
says in its comment what it failed with before the fix.
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest
from mitsuba import ScalarTransform4f as T

SIGMA, R = 0.7, 1.0


def _film(res=8):
    return {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}


def _ball_scene(integrator="raycast", inside_first=False):
    """A homogeneous absorbing ball (radius R, sigma_t SIGMA) under a unit sky; two sensors: one far
    outside looking away from the ball, one at the ball's centre whose ``medium`` is the ball's."""
    out = {"type": "perspective", "fov": 30, "film": _film(),
           "to_world": T().look_at(origin=[0, 0, 6], target=[0, 0, 12], up=[0, 1, 0])}
    # near_clip: Mitsuba's camera rays start at near_clip / cos(theta) (perspective.cpp), here 1e-6 of R
    inside = {"type": "perspective", "fov": 60, "film": _film(), "medium": {"type": "ref", "id": "med"},
              "near_clip": 1e-6, "to_world": T().look_at(origin=[0, 0, 0], target=[0.3, -0.2, -1], up=[0, 1, 0])}
    sensors = {"s0": inside, "s1": out} if inside_first else {"s0": out, "s1": inside}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator}, **sensors,
        "med": {"type": "homogeneous", "sigma_t": SIGMA, "albedo": 0.0},
        "ball": {"type": "sphere", "radius": R, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}})


def test_the_rendered_sensors_medium_starts_the_ray_inside_not_the_first_sensors():
    # Before: the camera's medium was read from scene.sensors()[0] whatever sensor mi.render was given, so
    # mi.render(scene, sensor=1) from inside the ball rendered 1.0 (no medium at all) where volpath renders
    # exp(-0.7) = 0.497 (max |diff| 0.503; a 16^3 grid in a sphere: mean 1.0 against volpath's 0.298).
    # Every camera ray from the centre crosses the radius R of the homogeneous ball: T = exp(-SIGMA R) exactly.
    expected = math.exp(-SIGMA * R)
    scene = _ball_scene()
    inside = np.array(mi.render(scene, sensor=1, spp=1))
    assert np.abs(inside - expected).max() < 2e-5
    by_object = np.array(mi.render(scene, sensor=scene.sensors()[1], spp=1))
    assert np.abs(by_object - expected).max() < 2e-5
    # the outside sensor sees the sky alone, before and after the inside render
    assert np.abs(np.array(mi.render(scene, sensor=0, spp=1)) - 1.0).max() < 1e-6
    # the same with the inside sensor first: the outside one must not start inside
    first = _ball_scene(inside_first=True)
    assert np.abs(np.array(mi.render(first, sensor=1, spp=1)) - 1.0).max() < 1e-6
    assert np.abs(np.array(mi.render(first, sensor=0, spp=1)) - expected).max() < 2e-5


def test_the_pre_classified_shading_takes_the_rendered_sensors_direction():
    # order="pre" with Phong shaded the RGBA grid for scene.sensors()[0]'s direction whatever sensor was
    # rendered: mi.render(scene, sensor=1) differed from the same camera rendered as the only sensor (the
    # specular highlight of the other view; max |diff| 0.675 here). Now render() notes the sensor (without
    # losing Ctrl-C: tests/test_review25.py).
    n = 12
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    data = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.06).astype(np.float32)[..., None]

    def cam(origin):
        return {"type": "perspective", "fov": 35, "film": _film(16),
                "to_world": T().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])}

    def scene(sensors):
        return mi.load_dict({
            "type": "scene", **sensors,
            "integrator": {"type": "raycast", "order": "pre", "shading": "phong", "specular": 0.8,
                           "shininess": 8.0, "tf": "linear", "tf_points": "0 0 0 0 0; 0.3 1 0.5 0.2 0.2; 1 1 1 1 0.9"},
            "sun": {"type": "directional", "direction": [0.2, -0.4, -1.0]},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "heterogeneous", "albedo": 0.0,
                                  "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                              "to_world": T().translate(-1).scale(2)}}}})

    a, b = [0.0, 0.5, 4.0], [3.5, 1.0, -1.5]
    two = scene({"s0": cam(a), "s1": cam(b)})
    alone = np.array(mi.render(scene({"s0": cam(b)}), spp=1))
    assert np.abs(alone).max() > 0.05  # something is drawn
    assert np.abs(np.array(mi.render(two, sensor=1, spp=1)) - alone).max() < 1e-6
    # and back to the first sensor: its own direction again
    first = np.array(mi.render(scene({"s0": cam(a)}), spp=1))
    assert np.abs(np.array(mi.render(two, sensor=0, spp=1)) - first).max() < 1e-6


def _cause(exc):
    """The innermost exception (mi.render wraps an integrator's error in Dr.Jit's custom-op error)."""
    while exc.__cause__ is not None or exc.__context__ is not None:
        exc = exc.__cause__ or exc.__context__
    return exc


@pytest.mark.skipif("llvm_ad_spectral" not in mi.variants(), reason="no llvm_ad_spectral in this build")
def test_spectral_variants_render_physical_absorption_and_refuse_rgb_colours():
    # Before: in llvm_ad_spectral the sky was evaluated at wavelength 0 (a zeroed interaction's), so physical
    # absorption rendered exactly 0 everywhere (volpath 0.737 on the absorb scene), silently; a TF scene
    # failed with "TypeError: mitsuba.Spectrum.__init__(): Input has the wrong size (expected 4 elements,
    # got 3)", and rcq render said only "drjit.custom(...): error while performing a custom differentiable
    # operation. (see above)" with nothing above.
    import rcq

    try:
        rcq.set_variant("llvm_ad_spectral")
        scene = _ball_scene()
        sky = np.array(mi.render(scene, sensor=0, spp=64))
        inside = np.array(mi.render(scene, sensor=1, spp=64))
        # a white sky's spectral estimate is about 1 (wavelengths drawn per sample: noise of a few %);
        # through the ball every ray keeps exp(-SIGMA R) of it
        assert abs(sky.mean() - 1.0) < 0.05
        assert abs(inside.mean() / sky.mean() - math.exp(-SIGMA * R)) < 0.02
        # A TF scene is refused when it loads (before: at the first mi.render, inside Mitsuba's "error while
        # performing a custom differentiable operation"), as every other bad option is: Mitsuba's parser
        # carries the OptionError's text
        with pytest.raises(RuntimeError) as info:
            mi.load_dict({"type": "scene", "integrator": {"type": "raycast", "tf": "window", "tf_lo": 0.1,
                                                           "tf_hi": 0.9},
                          "cam": {"type": "perspective", "film": _film(4),
                                  "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
                          "ball": {"type": "sphere", "bsdf": {"type": "null"},
                                   "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}}})
        msg = str(info.value)
        assert "OptionError" in msg and "llvm_ad_spectral" in msg and "llvm_ad_rgb" in msg, msg
        # and so is switching a loaded physical scene's integrator to a TF
        from rcq.errors import OptionError

        with pytest.raises(OptionError, match="llvm_ad_spectral"):
            scene.integrator().set_options(tf="window", tf_lo=0.1, tf_hi=0.9)
    finally:
        rcq.set_variant("llvm_ad_rgb")


def test_the_cli_says_the_cause_of_an_error_raised_inside_mi_render():
    # Before: rcq's one line was Dr.Jit's wrapper, "drjit.custom(<mitsuba.python.util._RenderOp>): error while
    # performing a custom differentiable operation. (see above)", for any error that is not rcq's own.
    from rcq import cli

    try:
        try:
            raise TypeError("Input has the wrong size (expected 4 elements, got 3).")
        except TypeError as inner:
            raise RuntimeError("drjit.custom(<mitsuba.python.util._RenderOp>): error while performing a custom "
                               "differentiable operation. (see above).") from inner
    except RuntimeError as exc:
        line = cli._friendly(exc)
    assert line == "Input has the wrong size (expected 4 elements, got 3)."


def test_a_scan_with_nan_or_inf_is_refused_naming_the_scan_and_the_voxel(tmp_path):
    # Before: a .npy or NRRD scan with one NaN failed with "transfer function: colour map 'range' needs finite
    # lo < hi (got [nan, nan])" (the preset's percentiles of NaN data): the TF was blamed, not the data.
    import SimpleITK as sitk

    from rcq import cli

    vol = np.arange(4 * 5 * 6, dtype=np.float32).reshape(6, 5, 4)  # (z, y, x)
    vol[2, 3, 1] = np.nan
    vol[4, 0, 0] = np.inf
    np.save(tmp_path / "nan.npy", vol.transpose(2, 1, 0))  # .npy is indexed [x, y, z]
    sitk.WriteImage(sitk.GetImageFromArray(vol), str(tmp_path / "nan.nrrd"))
    for name in ("nan.npy", "nan.nrrd"):
        from rcq.errors import SceneError
        from rcq.scan import prepare

        with pytest.raises(SceneError, match=r"holds 2 NaN/Inf values \(first at voxel x,y,z=\(1, 3, 2\)\)"):
            prepare(str(tmp_path / name), warn=lambda _: None)
    assert cli.main(["render", str(tmp_path / "nan.npy"), "-o", str(tmp_path / "x.png"), "--res", "8", "-q"]) == 2
    # integer scans cannot hold NaN: unaffected (and an all-finite float scan passes)
    vol[2, 3, 1] = vol[4, 0, 0] = 0
    np.save(tmp_path / "ok.npy", vol.transpose(2, 1, 0))
    prepare(str(tmp_path / "ok.npy"), warn=lambda _: None)


def test_a_scans_background_must_be_finite_and_non_negative(tmp_path):
    # Before: rcq render scan.npy --background nan rendered a black background (Mitsuba drops NaN samples,
    # silently) and --background=-1 a negative one; both exited 0.
    from rcq.errors import OptionError
    from rcq.scan import prepare

    vol = np.zeros((6, 5, 4), np.float32)
    vol[2:4, 2:4, 1:3] = 1
    np.save(tmp_path / "s.npy", vol.transpose(2, 1, 0))
    for bg in ([float("nan")], [0.2, -1.0, 0.3], [float("inf")]):
        with pytest.raises(OptionError, match="'background' must be finite radiances >= 0"):
            prepare(str(tmp_path / "s.npy"), background=bg, warn=lambda _: None)
    prepare(str(tmp_path / "s.npy"), background=[0.0], warn=lambda _: None)  # one number: grey, as --background 0


def test_a_raw_scan_refuses_a_negative_offset_and_non_positive_shape(tmp_path):
    # Before: --offset -4 said "needs 15360 bytes after an offset of -4, but the file has 15364" (the size plus
    # 4: the subtraction of a negative offset), and a zero axis fell through to the size check.
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    raw = tmp_path / "v.raw"
    np.zeros(24, np.int16).tofile(raw)
    with pytest.raises(SceneError, match=r"'offset' a byte count >= 0 \(got shape 2,3,4, offset -4\)"):
        read_scan(str(raw), shape=(2, 3, 4), dtype="int16", offset=-4)
    with pytest.raises(SceneError, match=r"three positive voxel counts"):
        read_scan(str(raw), shape=(0, 3, 4), dtype="int16")
    assert read_scan(str(raw), shape=(2, 3, 4), dtype="int16").data.shape == (4, 3, 2)


def test_sweep_fresh_removes_the_sweeps_files_and_not_the_users(tmp_path):
    # Before: --fresh removed every .exr, .png, .json and .csv in the folder: `rcq sweep ... -o . --fresh` in a
    # folder holding one's target.exr, notes.json or a scan's table deleted them with the old sweep.
    from rcq import cli

    out = tmp_path / "sw"
    base = ["sweep", "iso", "-D", "res=8", "-q", "-o", str(out)]
    assert cli.main(base + ["--param", "samples_per_voxel=1,2"]) == 0
    mine = {"target.exr": b"not a sweep's", "notes.json": b'{"mine": 1}', "table.csv": b"a,b", "photo.png": b"x"}
    for n, body in mine.items():
        (out / n).write_bytes(body)
    assert cli.main(base + ["--param", "order=pre,post", "--fresh"]) == 0
    left = {p.name for p in out.iterdir()}
    assert set(mine) <= left  # the user's files stay, unchanged
    assert all((out / n).read_bytes() == body for n, body in mine.items())
    # the old sweep's images, records and difference images are gone; the new sweep's are there
    assert not any(n.startswith(("samples_per_voxel-", "diff_samples_per_voxel")) for n in left)
    assert {"order-pre.exr", "order-post.exr", "order-pre.json", "results.json", "sweep.json"} <= left


def test_sweep_refuses_a_parameter_given_twice_or_a_repeated_value(tmp_path, capsys):
    # Before: `--param spp=1,2 --param spp=3` failed with the one line "rcq: error: ('1', '3')" (a KeyError of
    # the combinations), and `--param samples_per_voxel=1,1` rendered the same image twice under one name.
    from rcq import cli

    base = ["sweep", "iso", "-D", "res=8", "-q", "-o", str(tmp_path / "sw")]
    assert cli.main(base + ["--param", "spp=1,2", "--param", "spp=3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcq: error: sweep: --param 'spp' given more than once") and err.count("\n") == 1
    assert cli.main(base + ["--param", "samples_per_voxel=1,1"]) == 2
    assert "--param 'samples_per_voxel' repeats 1" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()  # refused before anything is written


def test_a_mask_or_a_constant_scan_is_visible_with_the_data_relative_preset(tmp_path):
    # Before: mr-generic's percentiles of a 0/1 mask's foreground (all 1) were nudged upwards to 1, 1+1e-6,
    # 1+2e-6: the opacity ramp began above every voxel, so the mask rendered empty (mean opacity 0.000, the
    # warning "no voxel falls where the transfer function has opacity"); a constant scan alike, silently.
    from rcq.scan import prepare
    from rcq.scan.presets import _percentiles

    # the mask's foreground is one value: the points end on it, increasing, below it otherwise
    v = _percentiles(np.array([0.0, 0.0, 1.0, 1.0]), [1, 50, 99.5])
    assert v[-1] == 1.0 and v[0] < v[1] < v[2]
    # data with spread and no ties: np.percentile's values of the voxels above the minimum, unchanged
    d = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert np.allclose(_percentiles(d, [25, 50]), np.percentile(d[d > 1], [25, 50]))

    z, y, x = np.mgrid[0:12, 0:12, 0:12]
    mask = ((x - 6) ** 2 + (y - 6) ** 2 + (z - 6) ** 2 < 16).astype(np.uint8)  # (z, y, x)
    np.save(tmp_path / "mask.npy", mask.transpose(2, 1, 0))
    warned = []
    p = prepare(str(tmp_path / "mask.npy"), warn=warned.append)
    _, alpha = p.tf.eval_ref(np.array([0.0, 1.0]))
    assert alpha[0] == 0 and alpha[1] > 0.5  # the outside empty, the mask's voxels opaque enough to see
    assert not any("no voxel falls" in w for w in warned)
    const = np.full((6, 6, 6), 7, np.int16)
    np.save(tmp_path / "const.npy", const)
    warned = []
    prepare(str(tmp_path / "const.npy"), warn=warned.append)
    assert any("every voxel holds the same value (7)" in w for w in warned)


AOV_XML = """<scene version="3.0.0">
    <integrator type="aov">
        <string name="aovs" value="dd.y:depth"/>
        <integrator type="raycast" name="rc">
            <boolean name="opacity_aov" value="true"/>
            <string name="tf" value="linear"/> <string name="tf_points" value="0 0 0 0 0; 1 1 0.5 0.2 0.8"/>
        </integrator>
    </integrator>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="6"/><integer name="height" value="5"/>
            <string name="pixel_format" value="{fmt}"/></film>
    </sensor>
    <shape type="sphere"><bsdf type="null"/>
        <medium type="homogeneous" name="interior"><float name="sigma_t" value="0.5"/>
            <float name="albedo" value="0"/></medium></shape>
</scene>"""


@pytest.mark.parametrize("fmt", ["rgb", "luminance_alpha"])
def test_rcq_render_writes_an_aov_integrators_channels_and_luminance_alpha_films(tmp_path, fmt):
    # Before: the image rendered, then writing failed, "rcq: error: image must be (H, W), (H, W, 1|3|4) and
    # non-empty (got (5, 6, 6))" for raycast nested in Mitsuba's aov integrator, "(got (5, 6, 2))" for an
    # hdrfilm with pixel_format luminance_alpha: nothing written, exit 2. Mitsuba's own writer names each
    # channel; the EXR now holds the film's channels by those names (its bitmap).
    import OpenEXR

    from rcq import cli

    xml = tmp_path / "aov.xml"
    body = AOV_XML.format(fmt=fmt)
    if fmt != "rgb":  # no aov integrator: raycast alone on a Y, A film
        body = body.replace('<integrator type="aov">\n        <string name="aovs" value="dd.y:depth"/>\n', "")
        body = body.replace('<boolean name="opacity_aov" value="true"/>', "").replace(
            "</integrator>\n    </integrator>", "</integrator>")
    xml.write_text(body, encoding="utf-8")
    out = tmp_path / "o.exr"
    assert cli.main(["render", str(xml), "-o", str(out), "-q"]) == 0
    with OpenEXR.File(str(out)) as f:
        ch = {k: np.asarray(v.pixels) for k, v in f.channels().items()}
    if fmt == "rgb":
        assert {"RGB", "rc.opacity", "dd.y.T"} <= set(ch)
        # the opacity AOV of the ball through the centre ray: 1 - exp(-0.5 * 2) at most
        assert 0 < ch["rc.opacity"].max() <= 1 - math.exp(-1.0) + 1e-5
        # the depth AOV is the sphere's: 3 from the camera to its surface at the centre, 0 where a pixel misses
        # it (pixels that see both mix them under the default gaussian filter)
        assert 2.5 < ch["dd.y.T"].max() < 3.5 and ch["dd.y.T"].min() >= 0
    else:
        assert set(ch) == {"Y", "A"} and ch["Y"].shape == (5, 6)
    assert (tmp_path / "o.png").is_file()


def test_a_volpath_scene_switched_to_raycast_is_told_why_max_depth_is_refused():
    # Before: a volpath scene's <integer name="max_depth" .../> (every volpath scene has one; the bundled
    # scatter.xml too) switched to raycast gave only "raycast: unknown option(s) 'max_depth'; known: ..."
    # (34 names), as if misspelt. review311: max_depth is taken and checked at the render against what raycast
    # computes (this ball absorbs only, albedo 0: any max_depth from 1, or -1; 0 refused naming it); rr_depth is
    # still refused with the path tracer's hint.
    from rcq.errors import OptionError

    base = {"type": "scene", "cam": {"type": "perspective", "film": _film(4)},
            "ball": {"type": "sphere", "bsdf": {"type": "null"},
                     "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}}}
    for depth in (2, -1):
        scene = mi.load_dict({**base, "integrator": {"type": "raycast", "max_depth": depth}})
        assert np.isfinite(np.asarray(mi.render(scene, spp=1))).all()
    with pytest.raises(Exception) as info:
        mi.render(mi.load_dict({**base, "integrator": {"type": "raycast", "max_depth": 0}}), spp=1)
    assert isinstance(_cause(info.value), OptionError) and "max_depth=0" in str(_cause(info.value))
    with pytest.raises(Exception) as info:
        mi.load_dict({**base, "integrator": {"type": "raycast", "max_depth": 2, "rr_depth": 5}})
    inner = _cause(info.value)
    text = str(info.value) if not isinstance(inner, OptionError) else str(inner)
    assert "unknown option(s) 'rr_depth' ('rr_depth': a path tracer's option" in text
    with pytest.raises(Exception) as info:  # a misspelling keeps the plain message
        mi.load_dict({**base, "integrator": {"type": "raycast", "sampels": 2}})
    assert "unknown option(s) 'sampels'; known:" in str(info.value)


def _grid_ball(scale, albedo, sun=False):
    """A constant unit grid over [-1, 1]^3 in a ball of radius R, the camera at its centre inside it."""
    scene = {"type": "scene", "integrator": {"type": "raycast"},
             "cam": {"type": "perspective", "fov": 50, "film": _film(6), "near_clip": 1e-6,
                     "medium": {"type": "ref", "id": "med"},
                     "to_world": T().look_at(origin=[0, 0, 0], target=[0.2, 0.1, -1], up=[0, 1, 0])},
             "med": {"type": "heterogeneous", "scale": scale, "albedo": albedo,
                     "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((4, 4, 4, 1), np.float32)),
                                 "to_world": T().translate(-1).scale(2)}},
             "ball": {"type": "sphere", "radius": R, "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "med"}},
             "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    if sun:
        scene["sun"] = {"type": "directional", "direction": [0.3, -1.0, -0.2]}
    return mi.load_dict(scene)


def test_the_mediums_scale_and_albedo_changed_by_params_update_are_rendered():
    # Before: params["...scale"] = 1.0; params.update() was ignored (the grid was keyed by its data alone): the
    # absorb scene rendered 0.5925 before and after (volpath: 0.5923 -> 0.7385); the albedo alike (the old
    # grid's albedo kept when new data came, and no new grid without new data).
    # Every ray from the centre crosses R of sigma_t = scale * 1: T = exp(-scale R) exactly.
    scene = _grid_ball(2.0, 0.0)
    assert np.abs(np.array(mi.render(scene, spp=1)) - math.exp(-2.0 * R)).max() < 2e-5
    params = mi.traverse(scene)
    params["cam.medium.scale"] = 0.5  # the ref-ed medium, keyed by its first holder
    params.update()
    assert np.abs(np.array(mi.render(scene, spp=1)) - math.exp(-0.5 * R)).max() < 2e-5
    # the albedo: 0 -> 0.6 under a sun adds its single scattering, as a scene loaded with 0.6 renders it
    lit = _grid_ball(0.5, 0.0, sun=True)
    dark = np.array(mi.render(lit, spp=1, seed=3))
    params = mi.traverse(lit)
    params["cam.medium.albedo.value.value"] = mi.Float(0.6)
    params.update()
    changed = np.array(mi.render(lit, spp=1, seed=3))
    fresh = np.array(mi.render(_grid_ball(0.5, 0.6, sun=True), spp=1, seed=3))
    assert np.abs(changed - dark).max() > 1e-2  # the scattered light shows
    assert np.abs(changed - fresh).max() < 1e-5


def test_orbit_zero_or_negative_is_refused_as_such(tmp_path, capsys):
    # Before: `rcq render scan.npy -o t.gif --orbit 0` said "output 't.gif': the extension must be one of .exr,
    # .png, .jpg, .jpeg" (0 views taken as no orbit), and --orbit -3 the same;
    from rcq import cli

    np.save(tmp_path / "s.npy", np.ones((4, 4, 4), np.float32))
    for n in ("0", "-3"):
        assert cli.main(["render", str(tmp_path / "s.npy"), "-o", str(tmp_path / "t.gif"), "--orbit", n]) == 2
        assert "argument --orbit: must be a positive integer" in capsys.readouterr().err
    # --fps 0 was passed on to the movie writer
    assert cli.main(["render", str(tmp_path / "s.npy"), "-o", str(tmp_path / "t.gif"), "--orbit", "2",
                     "--fps", "0"]) == 2
    assert "argument --fps: must be a positive integer" in capsys.readouterr().err


def test_composite_refuses_empty_sequences_and_a_misshapen_background_by_name():
    # Before: rcq.composite with background of shape (2,) raised NumPy's "operands could not be broadcast
    # together with remapped shapes"; zero rays "zero-size array to reduction operation minimum which has no
    # identity"; zero samples Dr.Jit's "dr.while_loop(): state variable 'A_flat' ... is uninitialized".
    import rcq
    from rcq.errors import OptionError

    c, a = np.full((2, 5, 3), 0.5), np.full((2, 5), 0.2)
    with pytest.raises(OptionError, match=r"'background' must be \(3,\) or \(rays, 3\) = \(2, 3\) \(got shape \(2,"):
        rcq.composite(c, a, np.zeros(2))
    for shape in ((0, 5), (2, 0)):
        with pytest.raises(OptionError, match="'alphas' needs at least one ray and one sample"):
            rcq.composite(np.zeros(shape + (3,)), np.zeros(shape), np.zeros(3))
    # one ray of one sample still works: C = a c + (1 - a) bg, A = a
    C, A = rcq.composite([[[1.0, 0.5, 0.0]]], [[0.25]], [0.0, 0.0, 1.0])
    assert np.allclose(C, [[0.25, 0.125, 0.75]], atol=1e-7) and np.allclose(A, [0.25])


def test_updating_tf_arrays_after_the_tfs_kind_changed_names_the_stale_keys():
    # Before: params taken with a linear TF, then set_options(tf="window"), then params[alpha] = ...;
    # params.update() raised a bare "KeyError: 'tf_points_alpha'".
    from rcq.errors import OptionError

    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raycast", "tf": "linear",
                                                          "tf_points": "0 0 0 0 0; 1 1 1 1 0.5"},
                          "cam": {"type": "perspective", "film": _film(4),
                                  "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
                          "ball": {"type": "sphere", "bsdf": {"type": "null"},
                                   "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}}})
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("tf_points_alpha"))
    scene.integrator().set_options(tf="window", tf_lo=0.2, tf_hi=0.6)
    params[key] = mi.Float([0.0, 0.3])
    with pytest.raises(OptionError, match=r"'tf_points_alpha' belongs to options no longer in force .*tf_lo.*"
                                          r"call mi.traverse\(scene\) again"):
        params.update()
    fresh = mi.traverse(scene)  # the window's values, traversable
    assert any(k.endswith(".tf_lo") for k in fresh.keys())


def test_a_scalar_variant_set_after_import_refuses_raycast_naming_the_variant():
    # Before: mi.set_variant("scalar_rgb") after `import rcq`, then a scene with raycast: Mitsuba's
    # "[PluginManager] Plugin "raycast" not found!", as if rcq were not installed (README: scalar_* is refused
    # with a message).
    import rcq

    try:
        mi.set_variant("scalar_rgb")
        with pytest.raises(Exception, match=r"raycast: variant 'scalar_rgb' is not a JIT variant.*llvm_ad_rgb"):
            mi.load_dict({"type": "scene", "integrator": {"type": "raycast"}})
    finally:
        rcq.set_variant("llvm_ad_rgb")
    assert mi.load_dict({"type": "raycast"}) is not None  # registered again for the JIT variant


def test_a_study_into_a_sweeps_folder_is_refused_before_it_overwrites_results_json(tmp_path, capsys):
    # Before: `rcq study -o DIR` into a folder holding a sweep ran and wrote its own results.json over the
    # sweep's table (the sweep refuses a study's folder, the study did not refuse a sweep's).
    from rcq import cli

    out = tmp_path / "sw"
    assert cli.main(["sweep", "iso", "-D", "res=8", "-q", "-o", str(out), "--param", "samples_per_voxel=1"]) == 0
    before = (out / "results.json").read_bytes()
    assert cli.main(["study", "-o", str(out), "--quick", "-q"]) == 2
    err = capsys.readouterr().err
    assert "study: " in err and "holds sweep.json and results.json" in err and err.count("\n") == 1
    assert (out / "results.json").read_bytes() == before and not (out / ".sections").exists()


def test_single_scattering_scatters_an_rgb_albedo_by_channel_not_its_first_channel_as_grey():
    # Before: albedo rgb (0.9, 0.5, 0.1) under a sun scattered as a grey 0.9 (the first channel), silently:
    # raycast [0.0378, 0.0378, 0.0378] against volpath (max_depth=2) [0.0388, 0.0216, 0.0043]; then refused
    # ("RGB albedo (0.9, 0.5, 0.1)"). Now (review262) each channel by its own: channel c is the grey a_c's.

    def scene(albedo, sun=True):
        d = {"type": "scene", "integrator": {"type": "raycast"},
             "cam": {"type": "perspective", "film": _film(4),
                     "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
             "cube": {"type": "cube", "bsdf": {"type": "null"},
                      "interior": {"type": "heterogeneous", "albedo": albedo,
                                   "sigma_t": {"type": "gridvolume", "to_world": T().translate(-1).scale(2),
                                               "data": mi.TensorXf(np.full((4, 4, 4, 1), 0.5, np.float32))}}}}
        if sun:
            d["sun"] = {"type": "directional", "direction": [0.3, -1.0, -0.2]}
        return mi.load_dict(d)

    img = np.array(mi.render(scene({"type": "rgb", "value": [0.9, 0.5, 0.1]}), spp=1))
    for c, a in enumerate((0.9, 0.5, 0.1)):
        np.testing.assert_array_equal(img[..., c], np.array(mi.render(scene(a), spp=1))[..., c])
    assert img[..., 0].max() > 1.5 * img[..., 1].max() > 0
    # a grey rgb albedo, and an rgb albedo where nothing scatters (no light), still render
    grey = np.array(mi.render(scene({"type": "rgb", "value": [0.6, 0.6, 0.6]}), spp=1))
    assert np.allclose(grey, np.array(mi.render(scene(0.6), spp=1)), atol=1e-6) and grey.max() > 0
    with pytest.warns(UserWarning, match="no emitter that physical mode scatters"):
        lone = np.array(mi.render(scene({"type": "rgb", "value": [0.9, 0.5, 0.1]}, sun=False), spp=1))
    assert np.isfinite(lone).all()


def _scaled_cube(scale):
    return mi.load_dict({"type": "scene", "integrator": {"type": "raycast"},
                         "cam": {"type": "perspective", "film": _film(4),
                                 "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
                         "sky": {"type": "constant"},
                         "cube": {"type": "cube", "bsdf": {"type": "null"},
                                  "interior": {"type": "heterogeneous", "scale": scale, "albedo": 0.0,
                                               "sigma_t": {"type": "gridvolume", "to_world": T().translate(-1).scale(2),
                                                           "data": mi.TensorXf(np.full((4, 4, 4, 1), 0.5,
                                                                                       np.float32))}}}})


def test_a_non_finite_scale_is_refused_by_name_and_a_negative_one_warns():
    # Before: scale = nan or inf failed with "the grid as reconstructed disagrees with Mitsuba's own gridvolume:
    # its lookups match none of the filters ..." (the placement blamed); scale = -2 rendered the sky straight
    # through (extinction clamped at 0) without the warning negative data get.
    from rcq.errors import SceneError

    for bad in (float("nan"), float("inf")):
        with pytest.raises(Exception) as info:
            mi.render(_scaled_cube(bad), spp=1)
        inner = _cause(info.value)
        assert isinstance(inner, SceneError) and "the medium's 'scale' must be a finite number" in str(inner)
    with pytest.warns(UserWarning, match=r"the medium's scale is negative \(-2\)"):
        img = np.array(mi.render(_scaled_cube(-2.0), spp=1))
    assert np.allclose(img, 1.0)  # clamped at 0: the unit sky, as the warning says


def test_an_area_light_with_single_scattering_is_refused_for_what_it_is(monkeypatch):
    # Before: physical mode (shading none) with albedo 0.8 and an area light said "shading knows 'directional'
    # and 'point' emitters, not AreaLight; remove it or use shading='none'": shading was already 'none'.
    # (review249: single scattering takes area lights now; the refusal checked here is that of AREA_SCATTERING off)
    from rcq.errors import SceneError
    from rcq.march import lights

    monkeypatch.setattr(lights, "AREA_SCATTERING", False)

    def scene(albedo):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast"},
            "cam": {"type": "perspective", "film": _film(4),
                    "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
            "lamp": {"type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90),
                     "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 5.0}}},
            "ball": {"type": "sphere", "bsdf": {"type": "null"},
                     "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": albedo}}})

    with pytest.raises(Exception) as info:
        mi.render(scene(0.8), spp=1)
    inner = _cause(info.value)
    assert isinstance(inner, SceneError) and str(inner).startswith("single scattering (physical mode, albedo > 0)")
    # review237: named by its XML name and its shape (it said "not AreaLight", a class name)
    assert "<emitter type=\"area\"> of shape 'lamp'" in str(inner) and "albedo 0" in str(inner)
    assert "shading" not in str(inner)
    # absorption only: the lamp is not needed and nothing is refused
    assert np.isfinite(np.array(mi.render(scene(0.0), spp=1))).all()


def test_the_gradient_of_a_render_from_inside_by_the_second_sensor_is_the_inside_images():
    # Before: the adjoint traced from scene.sensors()[0]'s medium too (the camera outside): the image from
    # inside the ball was the sky alone and the gradient 0 (sum |g| 0 against 60.8 here).
    # Central differences of the same function (seed = the gradient pass's seed_grad): the image is linear
    # in exp(-tau), smooth in each voxel; h = 1e-3 gives a truncation far below the 1e-3 relative tolerance.
    import drjit as dr

    def scene(data):
        out = {"type": "perspective", "film": _film(6),
               "to_world": T().look_at(origin=[0, 0, 6], target=[0, 0, 12], up=[0, 1, 0])}
        inside = {"type": "perspective", "fov": 50, "film": _film(6), "near_clip": 1e-6,
                  "medium": {"type": "ref", "id": "med"},
                  "to_world": T().look_at(origin=[0, 0, 0], target=[0.2, 0.1, -1], up=[0, 1, 0])}
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast"}, "s0": out, "s1": inside,
            "med": {"type": "heterogeneous", "albedo": 0.0,
                    "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                "to_world": T().translate(-1).scale(2)}},
            "ball": {"type": "sphere", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
            "sky": {"type": "constant"}})

    z, y, x = np.mgrid[0:6, 0:6, 0:6] / 5
    data = (0.5 + 0.3 * np.sin(3 * x) * np.cos(2 * y + z)).astype(np.float32)[..., None]
    s = scene(data)
    params = mi.traverse(s)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.sum(mi.render(s, params=params, sensor=1, spp=1, seed=1, seed_grad=7)))
    g = np.array(dr.grad(params[key])).ravel()
    assert np.abs(g).sum() > 10.0
    i, h = int(np.argmax(np.abs(g))), 1e-3

    def image_sum(dv):
        d = data.copy()
        d.ravel()[i] += dv
        return float(np.sum(np.array(mi.render(scene(d), sensor=1, spp=1, seed=7), dtype=np.float64)))

    fd = (image_sum(h) - image_sum(-h)) / (2 * h)
    assert abs(g[i] - fd) < 1e-3 * abs(fd)


def test_a_sweep_of_the_film_size_renders_and_a_reference_of_another_size_is_refused_first(tmp_path, capsys):
    # Before: `rcq sweep iso --param res=8,16` rendered both images, then failed with NumPy's "operands could not
    # be broadcast together with shapes (16,16,3) (8,8,3)" (no table, no contact sheet); a --reference at
    # another res failed the same way after rendering it.
    import json

    from rcq import cli

    out = tmp_path / "sw"
    assert cli.main(["sweep", "iso", "--param", "res=8,16", "-q", "-o", str(out)]) == 0
    records = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    assert [r.get("diff") for r in records] == [None, "image sizes differ (16x16 against 8x8)"]
    assert (out / "contact_sheet.png").is_file() and not (out / "diff_res-16.png").exists()
    ref = tmp_path / "ref"
    assert cli.main(["sweep", "iso", "-D", "res=8", "--param", "samples_per_voxel=1,2", "--reference", "res=16",
                     "-q", "-o", str(ref)]) == 2
    err = capsys.readouterr().err
    assert "sweep: the reference renders at 16x16 pixels, the sweep at 8x8" in err and not ref.exists()


@pytest.mark.parametrize("pose", [{"origin": [0, 0, 0], "target": [0, 0, 0], "up": [0, 1, 0]},
                                  {"origin": [0, 0, 4], "target": [0, 0, 0], "up": [0, 0, 1]},
                                  {"origin": [0, 0, 4], "target": [0, 0, "x"]}])
def test_fit_refuses_a_degenerate_pose(pose):
    # Before: origin == target (or up along the view) made look_at a NaN camera: the fit ran on black images,
    # "loss 1.57e-09 -> 1.57e-09, PSNR 80.1 dB", exit 0; a non-number coordinate gave nanobind's TypeError
    # "look_at(): incompatible function arguments".
    from rcq.analysis.fit import sensors_from_poses
    from rcq.errors import OptionError

    like = mi.load_dict({"type": "perspective", "film": _film(4)})
    with pytest.raises(OptionError, match="fit: pose 1: "):
        sensors_from_poses([pose], like)
    assert len(sensors_from_poses([{"origin": [0, 0, 4], "target": [0, 0, 0], "up": [0, 1, 0]}], like)) == 1


def test_a_boolean_for_a_numeric_option_is_refused():
    # Before: <boolean name="samples_per_voxel" value="true"/> was taken as 1.0 samples per voxel (a Python bool
    # is an int), silently; likewise set_options(skip_gaps=True) as 1.
    from rcq.errors import OptionError
    from rcq.options import RaycastOptions

    with pytest.raises(Exception, match=r"raycast: 'samples_per_voxel' must be a number \(got True\)"):
        mi.load_string('<scene version="3.0.0"><integrator type="raycast">'
                       '<boolean name="samples_per_voxel" value="true"/></integrator></scene>')
    with pytest.raises(OptionError, match=r"'skip_gaps' must be an integer \(got True\)"):
        RaycastOptions(skip_gaps=True)
    assert RaycastOptions(samples_per_voxel=4).samples_per_voxel == 4.0  # an integer for a float: fine
