"""Review 91: a Mitsuba/Dr.Jit user optimising through ``raycast`` the tutorial way (``mi.traverse``,
``mi.ad.Adam``, ``mi.render(scene, params, seed=it)``, ``dr.backward`` / ``dr.forward_to``)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
KEY = "medium.interior_medium.sigma_t.data"
RES = 32


def _blob(n=16):
    """A smooth Gaussian blob on a floor of 0.05 (no voxel near the clamp at 0, where a central difference of
    a step h would straddle the kink)."""
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1) - 0.5
    return (np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08) + 0.05).astype(np.float32)


def _scene(sample_count=4):
    """Physical absorption (albedo 0) in a cube under a constant environment, one 32^2 camera whose
    ``independent`` sampler takes ``sample_count`` samples a pixel; jitter on (the rays' sample offsets are
    seed-dependent, so another spp gives other rays)."""
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "jitter": True},
        "medium": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()[..., None]),
                                            "to_world": T().translate(-1).scale(2.0)}}},
        "emitter": {"type": "constant"},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0, 0, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": sample_count}}})


def _directional_fd(scene, params, base, direction, weights, h=2e-3, seed=7):
    """d/de sum(weights * mi.render(scene, seed=seed)) at ``base + e * direction``, by central differences of
    two renders (float64 sums of float32 images), at the sensor's own sample count."""
    def render(values):
        params[KEY] = mi.TensorXf(values.astype(np.float32))
        params.update()
        return np.array(mi.render(scene, seed=seed), dtype=np.float64)

    out = ((render(base + h * direction) - render(base - h * direction)) / (2 * h) * weights).sum()
    params[KEY] = mi.TensorXf(base)
    params.update()
    return out


@pytest.mark.parametrize("mode", ["backward", "forward"])
def test_a_render_at_another_spp_between_the_image_and_its_derivative_leaves_the_image_s_rays(mode):
    """A user renders the image to differentiate with the sensor's own sample count
    (``img = mi.render(scene, params, seed=7)``, spp not given: 4), then a second image at another count
    before the derivative (``mi.render(scene, params, spp=16, seed=8)``: a loss on two renders, or a preview),
    then ``dr.backward(sum(w * img))`` (or ``dr.forward_to(img)`` along a direction d of the grid's data).

    Mitsuba's ``render`` sets the sensor's sampler to 16 samples for good, and ``mi.render``'s op holds spp = 0
    ("the sensor's count") for the first image: the derivative then made rays at 16 samples a pixel. Before:
    the derivative of another image than the one rendered, silently: <dL/dx, d> = -1099.744 (the central
    difference of a 16-spp image: -1099.751) against -1098.366 for the image rendered, 1.3e-3 off; the
    render's kept final state was not used either (its key's spp differed). Now: the rays of the image
    rendered (its 4 samples a pixel, noted at the render), 6e-6 from the central difference.

    Tolerance: float32 images of values up to 1 differenced at h = 2e-3 carry ~6e-8 / 4e-3 = 1.5e-5 of
    rounding a pixel, random in sign, ~1e-3 over 3072 weighted pixels (1e-6 of the sum of ~1100); the
    truncation O(h^2) measured 6e-6 relative; 1e-4 holds both with room and is 13 times below the error."""
    scene = _scene(sample_count=4)
    params = mi.traverse(scene)
    base = np.array(params[KEY])
    direction = np.random.default_rng(0).uniform(0, 1, base.shape).astype(np.float32)
    weights = np.random.default_rng(1).uniform(0, 1, (RES, RES, 3)).astype(np.float32)
    expected = _directional_fd(scene, params, base, direction, weights)

    dr.enable_grad(params[KEY])
    params.update()
    if mode == "forward":
        dr.set_grad(params[KEY], mi.TensorXf(direction))
    img = mi.render(scene, params, seed=7)
    other = mi.render(scene, params, spp=16, seed=8)
    assert scene.sensors()[0].sampler().sample_count() == 16  # Mitsuba's render set it
    if mode == "backward":
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        got = float((np.array(dr.grad(params[KEY]), dtype=np.float64) * direction).sum())
    else:
        got = float((np.array(dr.forward_to(img), dtype=np.float64) * weights).sum())
    del other
    dr.disable_grad(params[KEY])
    assert abs(got - expected) <= 1e-4 * abs(expected), (got, expected)


@pytest.mark.parametrize("given,said", [
    ({"samples_per_voxle": 8}, "('samples_per_voxle': did you mean 'samples_per_voxel'?)"),
    ({"termintion": 0.0}, "('termintion': did you mean 'termination'?)"),
    ({"tf_points_alpha": [0.1] * 6}, "('tf_points_alpha': a key of mi.traverse "
                                     "(params['<integrator id>.tf_points_alpha'] = ...; params.update()), not an "
                                     "option; as an option the control points are tf_points "
                                     "('value r g b alpha' rows))"),
])
def test_a_mistyped_option_or_a_traversal_key_given_to_set_options_is_named(given, said):
    """``scene.integrator().set_options(samples_per_voxle=8)`` (a typo), or ``set_options(tf_points_alpha=...)`` (the
    name mi.traverse shows for a linear TF's opacities). Before: "raycast: unknown option(s) 'samples_per_voxle';
    known: " and the 36 option names, nothing more. Now the same, then the near name ("did you mean
    'samples_per_voxel'?"), or, for the traversal's names, that it is a key of mi.traverse and which option holds
    the control points. The XML's error says the same (one parser; Mitsuba wraps it in a RuntimeError)."""
    from rcq.errors import OptionError

    scene = _scene()
    with pytest.raises(OptionError) as e:
        scene.integrator().set_options(**given)
    text = str(e.value)
    assert text.startswith(f"raycast: unknown option(s) '{next(iter(given))}'; known: "), text
    assert text.endswith(said), text
    name = next(iter(given))
    if name != "tf_points_alpha":
        with pytest.raises(RuntimeError) as e:  # the XML's parser (Mitsuba's RuntimeError around rcq's message)
            mi.load_dict({"type": "raycast", name: given[name]})
        assert said in str(e.value), str(e.value)


def test_an_unknown_name_near_none_gets_no_suggestion():
    """``set_options(zzz=1)``: no option is near; the message ends with the known names, as before."""
    from rcq.errors import OptionError

    with pytest.raises(OptionError) as e:
        _scene().integrator().set_options(zzz=1)
    assert str(e.value).endswith("tf_radius, volume_tf"), str(e.value)


def _tf_scene():
    """The bundled demo (a linear TF of 6 points) at 8^2."""
    import rcq.scenes

    return mi.load_file(rcq.scenes.path("demo.xml"), f="1", res="8")


@pytest.mark.parametrize("key,value,said", [
    ("integrator.tf_points_alpha", [0, 0, 0.02, float("nan"), 0.6, 0.9],
     "control point 4 (value 0.55): alpha must be finite (got nan), assigned through 'integrator.tf_points_alpha': "
     "a NaN or infinity after an optimiser's step comes from its gradient"),
    ("integrator.tf_points_color", "inf",
     "control point 3 (value 0.3): r must be finite (got inf), assigned through 'integrator.tf_points_color': "
     "a NaN or infinity"),
    ("integrator.tf_points_value", [0, 0.12, float("nan"), 0.55, 0.75, 1],
     "control point 3: its value must be finite (got nan); control-point values must be finite, assigned through "
     "'integrator.tf_points_value'"),
    ("integrator.tf_points_color", "negative",
     "control point 1 (value 0): r must lie in [0, 1] (got -0.1), assigned through 'integrator.tf_points_color': "
     "an optimiser's step can leave [0, 1]"),
])
def test_a_non_finite_or_out_of_range_tf_entry_through_params_names_its_key(key, value, said):
    """An optimiser's step that made a TF opacity NaN (a NaN loss), ``params.update(opt)``. Before: "transfer
    function: control point 4 (value 0.55): alpha must be finite (got nan)", no key named (the range error named
    one, "assigned through 'integrator.tf_points_color' or 'integrator.tf_points_alpha'", both where the update
    carried both, as after an earlier refused update). Now the refused key alone is named, with where a NaN
    comes from; the options and the parameters keep the values in force (the image unchanged, bit for bit)."""
    from rcq.errors import OptionError

    scene = _tf_scene()
    params = mi.traverse(scene)
    before = np.array(mi.render(scene, spp=1, seed=0))
    if value == "inf":
        value = mi.Color3f(*(np.array([0.5, 0.5, np.inf, 0.5, 0.5, 0.5], np.float32),) * 3)
    elif value == "negative":
        params["integrator.tf_points_alpha"] = mi.Float([0, 0, 0.02, 0.15, 0.6, 0.9])  # carried along, unchanged
        value = mi.Color3f(*(np.full(6, -0.1, np.float32),) * 3)
    else:
        value = mi.Float(value)
    params[key] = value
    with pytest.raises(OptionError) as e:
        params.update()
    assert said in str(e.value), str(e.value)
    assert " or 'integrator." not in str(e.value)
    assert np.array_equal(np.array(mi.render(scene, spp=1, seed=0)), before)


@pytest.mark.parametrize("start", ["blob", "flat"])
def test_a_nan_grid_from_an_optimiser_step_names_the_traversal_key(start):
    """The tutorial's loop: ``opt[KEY] = params[KEY]``, ``params.update(opt)``, a render, then a step that put a NaN
    in the grid (``opt[KEY]`` with one voxel NaN: a NaN loss does it) and ``params.update(opt)``;
    ``mi.render(scene, params)`` refuses it (Dr.Jit's RuntimeError whose ``__cause__`` is rcq's). Before: "the
    'sigma_t' grid holds 1 NaN/Inf values (first at voxel x,y,z=(5, 4, 3)); clean the data before rendering",
    which names no key (a user fitting the grid has no file to clean). Now it names mi.traverse's key and where a
    NaN comes from. ``blob``: the same-shape data are rebound to the grid rcq holds (its own check); ``flat``: a
    constant start grid is read afresh (the other check)."""
    from rcq.errors import SceneError

    scene = _scene()
    params = mi.traverse(scene)
    if start == "flat":
        params[KEY] = mi.TensorXf(np.full((16, 16, 16, 1), 0.1, np.float32))
        params.update()
    opt = mi.ad.Adam(lr=0.01)
    opt[KEY] = params[KEY]
    params.update(opt)
    dr.backward(dr.mean(mi.render(scene, params, spp=1, seed=0), axis=None))
    bad = np.array(params[KEY])
    bad[3, 4, 5, 0] = np.nan
    opt[KEY] = mi.TensorXf(bad)
    params.update(opt)
    with pytest.raises(RuntimeError) as e:
        mi.render(scene, params, spp=1, seed=1)
    cause = e.value.__cause__
    assert isinstance(cause, SceneError), repr(cause)
    assert str(cause).startswith("the 'sigma_t' grid holds 1 NaN/Inf values (first at voxel x,y,z=(5, 4, 3))"), cause
    assert f"mi.traverse's '{KEY}'" in str(cause), cause
    assert "check dr.grad before opt.step()" in str(cause), cause
