"""review166: the README's promises, run as written from a fresh install.

README, "Your own data": "**Your own TF or preset** as a JSON file (`--preset my.json`, or `tf="my.json"` in a
scene): the existing forms (`linear` points ..., `window`, `levoy`)". A scan's scene (``rcq scene`` and the
scene ``rcq render SCAN`` renders) is written by :func:`rcq.scan.scene.scene_xml`, which had an XML form for
the linear TF and the window's lo, hi, colour and opacity only.
"""

import numpy as np
import pytest

from rcq.io.readers import Scan
from rcq.optics.transfer import LevoyTF, WindowTF
from rcq.scan.scene import SceneSettings, load_scene, scene_xml


def _scan():
    """A 12^3 ball of value 1 in 0 (1 mm voxels): a window [0.5, 1.5] holds it, the outside class is the 0s."""
    z, y, x = np.mgrid[0:12, 0:12, 0:12]
    r = np.sqrt((x - 5.5) ** 2 + (y - 5.5) ** 2 + (z - 5.5) ** 2)
    data = np.where(r < 4.0, 1.0, 0.0).astype(np.float32)
    return Scan(data=data, spacing=np.ones(3), origin=np.zeros(3), direction=np.eye(3), source="ball.npy",
                format="npy")


def _options(scene):
    return scene.integrator().renderer.options


def test_a_levoy_preset_makes_a_scan_scene():
    """`rcq render ct.nii.gz --preset lev.json -o x.png` with lev.json `{"type": "levoy", "iso": 500, "radius":
    2, "color": [1, 1, 1], "alpha": 1}` (the README's `levoy` form) failed with exit 2, `rcq: error: scene_xml:
    transfer function LevoyTF has no XML form here` (so did `rcq scene ... --preset lev.json`); now the scene
    holds the levoy TF with its iso-value, radius, colour and opacity as given."""
    tf = LevoyTF(iso=0.5, radius=2.0, color=(0.25, 0.5, 1.0), alpha=0.75)
    settings = SceneSettings(res=8)
    text = scene_xml(_scan(), "data/ball.vol", tf, settings)
    assert '<string name="tf" value="levoy"/>' in text
    scene = load_scene(_scan(), tf, settings)
    assert _options(scene).tf == tf


def test_a_window_presets_outside_colour_is_kept():
    """A window preset `{"type": "window", "lo": 0, "hi": 2000, "color": [1, 1, 1], "alpha": 0.3,
    "outside_color": [0, 0, 1]}` lost its `outside_color` in the scan's scene: the XML had no `tf_outside_color`,
    so it read the default black. With `--raycast order=pre` (trilinear: the outside class's colour is
    interpolated into the boundary) the README's own self-occlusion effect then vanished: a 32x32 render of a
    CT ball had a mean (R, G, B) of (0.276, 0.276, 0.276) before, and (0.276, 0.276, 0.310) now, the blue of the
    outside class showing at the border. Now the scene's TF is the one given, outside colour included, and
    the pre-classified image is bluer than it is red."""
    tf = WindowTF(lo=0.5, hi=1.5, color=(1.0, 1.0, 1.0), alpha=0.3, outside_color=(0.0, 0.0, 1.0))
    settings = SceneSettings(res=16, light=0.0)
    text = scene_xml(_scan(), "data/ball.vol", tf, settings)
    assert '<rgb name="tf_outside_color" value="0, 0, 1"/>' in text
    scene = load_scene(_scan(), tf, settings)
    assert _options(scene).tf == tf
    import mitsuba as mi

    scene.integrator().set_options(order="pre")
    img = np.array(mi.render(scene))
    red, blue = float(img[..., 0].sum()), float(img[..., 2].sum())
    # the white class alone gives R = B in every pixel; the blue outside class, interpolated in at the border
    # where the opacity is not 0, adds blue only
    assert red > 0.0
    assert blue > red * 1.01


@pytest.mark.parametrize("outside", [(0.0, 0.0, 0.0), (0.5, 0.25, 0.125)])
def test_window_outside_colour_round_trips(outside):
    """The default black outside colour is written too (explicitly, `0, 0, 0`), and any other one read back
    exactly (values that float32 and 9 digits hold)."""
    tf = WindowTF(lo=0.25, hi=0.75, color=(1.0, 0.5, 0.25), alpha=1.0, outside_color=outside)
    scene = load_scene(_scan(), tf, SceneSettings(res=8))
    assert _options(scene).tf.outside_color == outside


@pytest.mark.parametrize("radius", [0.0, -1.0])
def test_a_levoy_radius_not_above_0_names_tf_radius(radius):
    """README's option table: `tf_radius` "`levoy`: opacity falls to 0 this many voxels from the iso-surface
    (> 0)"; README, bad input: "unknown `raycast` option, wrong value, out-of-range number: rejected, naming the
    option and what is allowed". `<float name="tf_radius" value="0"/>` was refused as "transfer function: levoy
    'radius' must be > 0 voxels (got 0.0)", the JSON key's name, not the option's (a window's lo > hi names
    'tf_lo' and 'tf_hi'); now the message names 'tf_radius' too."""
    from rcq.errors import OptionError
    from rcq.options import RaycastOptions

    with pytest.raises(OptionError) as err:
        RaycastOptions(tf="levoy", tf_iso=0.3, tf_radius=radius)
    assert "must be > 0" in str(err.value)
    assert "'tf_radius'" in str(err.value)
    assert RaycastOptions(tf="levoy", tf_iso=0.3, tf_radius=1e-3).tf.radius == 1e-3  # any radius above 0 is taken


_SCENE = '''
import numpy as np, mitsuba as mi, rcq
rcq.set_variant("llvm_ad_rgb")


def scene(width=8, sample_count=1):
    grid = {"type": "gridvolume", "data": mi.TensorXf(np.full((4, 4, 4, 1), 0.5, np.float32))}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at([0.5, 0.5, 3.5], [0.5, 0.5, 0.5], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": width, "height": width, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": sample_count}},
        "shape": {"type": "cube", "bsdf": {"type": "null"},
                  "to_world": mi.ScalarTransform4f().translate([0.5, 0.5, 0.5]).scale(0.5),
                  "interior": {"type": "heterogeneous", "sigma_t": grid, "albedo": 0.0}}})


def refusal(call):
    """The rcq error in the chain of what ``call`` raises (mi.render raises Dr.Jit's RuntimeError, rcq's error
    its __cause__), or None where it renders."""
    try:
        call()
    except Exception as exc:  # noqa: BLE001
        while exc is not None and not isinstance(exc, rcq.errors.RcqError):
            exc = exc.__cause__
        return exc
    return None
'''


def _namespace():
    ns = {}
    exec(compile(_SCENE, "review166_scene", "exec"), ns)  # noqa: S102 - the child's script, run here too
    return ns


def test_a_film_of_no_pixels_is_refused_from_python():
    """README, bad input: "image size 0 or negative: rejected (`image size must be positive`, ...)". `rcq
    render demo -D res=0` says so, but `mi.render(scene)` from Python of a film of width and height 0 failed
    inside Dr.Jit, "jit_var_shr(r0, r34): operands have incompatible sizes! (sizes: 0, 1)" (volpath the same).
    Now raycast refuses it with an OptionError, the `__cause__` of mi.render's RuntimeError as its other
    refusals are, saying the size; a one-pixel film still renders."""
    import mitsuba as mi

    ns = _namespace()
    err = ns["refusal"](lambda: mi.render(ns["scene"](width=0)))
    assert err is not None and "image size must be positive (got 0x0" in str(err)
    assert ns["refusal"](lambda: mi.render(ns["scene"](width=1))) is None


def test_a_sample_count_of_0_is_refused_not_a_crash(tmp_path):
    """README's error table: "the scene's sample count is 0 (Mitsuba would die of SIGFPE)". From Python,
    `mi.render(scene)` of a sensor whose sampler has `sample_count` 0 killed the process with SIGFPE (exit
    136 from a shell, -8 here; volpath the same). Now raycast refuses it with an OptionError naming the sample
    count; `mi.render(scene, spp=2)` of the same scene renders (mi.render's spp replaces the sampler's count).
    A child process runs it, so that the crash before the fix fails this test rather than the test run."""
    child = _SCENE + '''
import mitsuba as mi
sc = scene(sample_count=0)
err = refusal(lambda: mi.render(sc))
print("REFUSED:", type(err).__name__, err)
print("WITH SPP:", refusal(lambda: mi.render(sc, spp=2)))
'''
    import os
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", child], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env=dict(os.environ))
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    assert "REFUSED: OptionError raycast: the sensor's sample count is 0" in out.stdout
    assert "WITH SPP: None" in out.stdout


def test_a_traversed_colour_out_of_range_is_said_by_its_digits():
    """`params["integrator.tf_color"] = mi.Color3f(2, 0, 0); params.update()` was refused as "'tf_color' must
    be one or three numbers in [0, 1] (got (np.float64(2.0), np.float64(0.0), np.float64(0.0)))", NumPy 2's
    reprs; now "(got (2.0, 0.0, 0.0))", and a NaN one "(got (nan, 0.5, 0.0))". A string keeps its own form
    ("(got '1.5 0 0')"), a number its own (1.5)."""
    import numpy as np

    from rcq.errors import OptionError
    from rcq.options import RaycastOptions

    window = {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.5}
    with pytest.raises(OptionError) as err:
        RaycastOptions(**window, tf_color=(np.float64(2.0), np.float64(0.0), np.float64(0.0)))
    assert str(err.value) == "raycast: 'tf_color' must be one or three numbers in [0, 1] (got (2.0, 0.0, 0.0))"
    with pytest.raises(OptionError) as err:
        RaycastOptions(**window, tf_color=(np.float64(np.nan), np.float64(0.5), np.float64(0.0)))
    assert str(err.value) == "raycast: 'tf_color' must be one or three finite numbers (got (nan, 0.5, 0.0))"
    with pytest.raises(OptionError) as err:
        RaycastOptions(**window, tf_outside_color="1.5 0 0")
    assert str(err.value).endswith("(got '1.5 0 0')")
    with pytest.raises(OptionError) as err:
        RaycastOptions(**window, tf_color="1 2")
    assert str(err.value).endswith("(got '1 2')")
    with pytest.raises(OptionError) as err:
        RaycastOptions(**window, tf_color=1.5)
    assert str(err.value).endswith("in [0, 1] (got 1.5)")


@pytest.mark.parametrize("body", ['{"type": "levoy", "iso": 500, "radius": 2}',
                                  '{"units": "percentile", "tf": {"type": "linear", "points": [[0, 0, 0, 0, 0], '
                                  '[100, 1, 1, 1, 0.5]]}}'])
def test_a_name_after_an_rcq_json_says_it_holds_one(tmp_path, body):
    """README: `--preset 'presets.xml#CT-Bone'` (or a ParaView export's `#NAME`) picks one preset of a file of
    several. `--preset lev.json#x` on rcq's own JSON (a TF, or a preset wrapping one) was refused as "lev.json:
    no ParaView preset named 'x'; it holds ''"; now it says the file holds one TF or preset, and the --preset
    to give."""
    from rcq.errors import OptionError
    from rcq.scan import presets

    path = tmp_path / "lev.json"
    path.write_text(body, encoding="utf-8")
    with pytest.raises(OptionError) as err:
        presets.load(f"{path}#x")
    assert "holds one rcq transfer function or preset" in str(err.value)
    assert f"--preset {str(path)!r}" in str(err.value)
    presets.load(str(path))  # the file itself loads
