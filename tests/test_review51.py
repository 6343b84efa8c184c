"""Review 51: raycast's options as Python users write them in ``mi.load_dict`` and scripts."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError

T = mi.ScalarTransform4f
PTS = [[0.0, 0.0, 0.0, 0.0, 0.0], [0.3, 1.0, 0.6, 0.2, 0.1], [1.0, 1.0, 1.0, 1.0, 0.9]]
PTS_TEXT = "0 0 0 0 0; 0.3 1 0.6 0.2 0.1; 1 1 1 1 0.9"


def _blob(n=16):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    return np.exp(-2 * (x * x + y * y + z * z)).astype(np.float32)[..., None]


def _scene(integrator, origin=(0.0, 0.0, 4.0), *, near_clip=None, res=16):
    """A Gaussian blob in a cube on the grid's box [-1, 1]^3, a constant sky of 1, a camera at ``origin``
    looking at the centre; the sensor names no medium."""
    med = {"type": "heterogeneous", "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()),
                                                "to_world": T().translate([-1, -1, -1]).scale(2)},
           "scale": 3.0, "albedo": 0.0}
    sensor = {"type": "perspective", "fov": 40,
              "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}
    if near_clip is not None:
        sensor["near_clip"] = near_clip
    return mi.load_dict({"type": "scene", "integrator": integrator, "med": med,
                         "env": {"type": "constant", "radiance": 1.0},
                         "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
                         "sensor": sensor})


def _render(scene, spp=1):
    return np.array(mi.render(scene, spp=spp, seed=1), dtype=np.float64)


def test_tf_points_as_a_tensor_in_load_dict_is_taken_as_its_string_form():
    """A user builds a linear TF's points as a NumPy (3, 5) array and writes ``"tf_points": pts`` in
    ``mi.load_dict``. Mitsuba's dict parser refuses a list or an ndarray itself ("could not assign an object
    of type 'ndarray' to key 'tf_points'", "Did you mean to cast this value into a Dr.Jit array"), so the user
    casts it, ``mi.TensorXf(pts)``. Before: raycast refused that with "'tf_points' must be a string".
    Now a (K, 5) TensorXf (and, from Python, an ndarray or list of rows) is the same TF as the string form:
    the image equals the string form's exactly; a wrong shape names the accepted forms."""
    tensor = mi.TensorXf(np.array(PTS, dtype=np.float32))
    img_t = _render(_scene({"type": "raycast", "tf": "linear", "tf_points": tensor}))
    img_s = _render(_scene({"type": "raycast", "tf": "linear", "tf_points": PTS_TEXT}))
    assert img_s.std() > 1e-3  # the TF draws something
    assert np.abs(img_t - img_s).max() < 1e-6
    rc = mi.load_dict({"type": "raycast", "tf": "linear", "tf_points": PTS_TEXT})
    rc.set_options(tf_points=np.array(PTS))
    assert np.allclose(rc.options.tf.points, PTS)
    with pytest.raises(Exception, match=r"tf_points.*\(K, 5\).*TensorXf") as e:
        mi.load_dict({"type": "raycast", "tf": "linear", "tf_points": mi.TensorXf(np.zeros(10, np.float32))})
    assert "shape (10,)" in str(e.value)
    with pytest.raises(OptionError, match=r"tf_points.*\(K, 5\)"):
        rc.set_options(tf_points=[[0, 1, 2]])
    with pytest.raises(OptionError, match=r"strictly increasing"):  # the checks of the string form
        rc.set_options(tf_points=np.array(PTS)[::-1])


def test_volume_tf_as_a_dict_from_python_is_taken_as_its_json():
    """A user writes ``volume_tf`` as a Python dict. In ``mi.load_dict`` Mitsuba's parser reads the dict as a
    nested plugin and stops with "[volume_tf] missing 'type' attribute" before raycast sees it (the README's
    option table says to write ``json.dumps({...})``). Through ``set_options`` (and ``RaycastOptions``) the
    dict does reach rcq: before, "'volume_tf' must be a string"; now the dict is taken as its JSON (the same
    overrides as the string form), and another non-string names the JSON form."""
    import json
    table = {"box": {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.8}}
    rc = mi.load_dict({"type": "raycast", "volume_tf": json.dumps(table)})
    rc2 = mi.load_dict({"type": "raycast"})
    rc2.set_options(volume_tf=table)
    assert rc2.options.volume_overrides() == rc.options.volume_overrides() == table
    with pytest.raises(OptionError, match=r"volume_tf.*JSON string.*json\.dumps"):
        rc2.set_options(volume_tf=[("box", "none")])
    with pytest.raises(Exception, match="missing 'type' attribute"):  # Mitsuba's own refusal, documented
        mi.load_dict({"type": "raycast", "volume_tf": table})


def test_readme_gradients_say_a_homogeneous_sigma_t_is_refused():
    """A user enables a gradient on a ``homogeneous`` medium's ``med.sigma_t.value.value`` and calls
    ``dr.backward``: refused (OptionError "gradients of a homogeneous medium's sigma_t are not supported",
    the cause of Dr.Jit's RuntimeError). Before: the README's "Gradients" section did not say so (its table
    lists grid data only). Now it names the key, the error and the fix (a one-voxel gridvolume)."""
    import pathlib

    import drjit as dr
    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("### Gradients", 1)[1].split("\n## ", 1)[0]
    assert "sigma_t.value.value" in section and "one-voxel `gridvolume`" in section
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raycast"},
                          "med": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0},
                          "env": {"type": "constant", "radiance": 1.0},
                          "box": {"type": "cube", "bsdf": {"type": "null"},
                                  "interior": {"type": "ref", "id": "med"}},
                          "sensor": {"type": "perspective", "fov": 40,
                                     "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                                     "film": {"type": "hdrfilm", "width": 8, "height": 8}}})
    params = mi.traverse(scene)
    dr.enable_grad(params["med.sigma_t.value.value"])
    params.update()
    with pytest.raises(Exception) as e:
        dr.backward(dr.mean(mi.render(scene, params=params, spp=1)))
    err = e.value if isinstance(e.value, OptionError) else e.value.__cause__
    assert isinstance(err, OptionError) and "homogeneous medium's sigma_t" in str(err)


def test_a_near_clip_that_starts_the_rays_inside_the_cube_is_warned_of():
    """A user's camera is at z=4, outside a fog cube on [-1, 1]^3, with ``near_clip=3.5`` (the sensor names no
    medium): the rays start on the near plane, inside the cube, outside every medium (volpath's rule), leave
    it into its exterior and see none of the fog: raycast 1.0 and volpath 1.0 (image means, 4 spp; 0.719
    and 0.719 with the default near_clip). Before: no warning (review44's warning tested the camera's
    position only). Now raycast warns, naming the sensor, the shape, the near_clip and the fix; rcq compare's
    "sees no medium" message says it too. The default near_clip gives no warning."""
    import warnings

    from rcq.analysis.compare import camera_outside_medium
    with pytest.warns(UserWarning) as rec:
        rc = _render(_scene({"type": "raycast"}, near_clip=3.5))
    said = [str(w.message) for w in rec if "near_clip" in str(w.message)]
    assert said and "sensor 'sensor'" in said[0] and "'box'" in said[0] and "near_clip=3.5" in said[0], said
    scene = _scene({"type": "volpath", "max_depth": 1}, near_clip=3.5)
    vp = _render(scene)
    assert np.allclose(vp, 1.0) and np.abs(rc - vp).max() < 1e-6
    probe = mi.load_dict({"type": "raycast"})
    msg = camera_outside_medium(scene, probe.renderer.grids(scene))
    assert msg and "near_clip=3.5" in msg
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*(inside|near_clip).*")
        img = _render(_scene({"type": "raycast"}))
    assert 0.6 < img.mean() < 0.8


def test_jit_colours_and_floats_in_load_dict_are_taken_as_numbers():
    """A script writes ``"tf_color": mi.Color3f(1, 0, 0)`` and ``"tf_lo": mi.Float(0.1)`` in ``mi.load_dict``
    (the JIT types of the variant, as elsewhere in the script). Mitsuba passes them through as objects of one
    entry. Before: "'tf_color' must be one or three numbers (got [[1, 0, 0]])" and "'tf_lo' must be a number
    (got [0.1])", while ``mi.ScalarColor3f``, lists and NumPy arrays were accepted. Now they are the same
    numbers (tf_lo 0.1 as float32, as a NumPy float32 gives); values of several entries are still refused."""
    base = {"type": "raycast", "tf": "window", "tf_lo": 0.1, "tf_hi": 0.9}
    rc = mi.load_dict({**base, "tf_color": mi.Color3f(1, 0, 0), "tf_lo": mi.Float(0.1)})
    assert rc.options.tf_color == (1.0, 0.0, 0.0)
    assert rc.options.tf_lo == float(np.float32(0.1))
    with pytest.raises(Exception, match=r"'tf_color' must be one or three (finite )?numbers"):
        mi.load_dict({**base, "tf_color": mi.Color3f([1, 0], [0, 0], [0, 1])})
    with pytest.raises(Exception, match=r"'tf_lo' must be a number"):
        mi.load_dict({**base, "tf_lo": mi.Float([0.1, 0.2])})
    with pytest.raises(OptionError, match=r"'tf_lo' must be a number"):
        rc.set_options(tf_lo="low")


def test_readme_says_how_to_give_a_tf_object():
    """A user puts an ``rcq.optics.transfer.LinearTF`` object as ``"tf"`` in ``mi.load_dict``: Mitsuba's
    parser refuses it ("could not assign an object of type 'rcq.optics.transfer.LinearTF' to key 'tf'"),
    and the README did not say how to give one. Now its Python example names ``set_options(tf=obj)``, which
    takes it (checked here)."""
    import pathlib

    from rcq.optics import transfer
    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    assert "set_options(tf=obj)" in readme
    tf = transfer.LinearTF(np.array(PTS))
    with pytest.raises(Exception, match="could not assign an object"):
        mi.load_dict({"type": "raycast", "tf": tf})
    rc = mi.load_dict({"type": "raycast"})
    rc.set_options(tf=tf)
    assert np.allclose(rc.options.tf.points, PTS)
