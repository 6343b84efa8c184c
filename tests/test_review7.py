r"""A user's review of the integrator's traversed parameters, the TF one pass's masked rows and the gradient
plan's cached skip flags, through ``mi.traverse``, ``params.update()`` and ``mi.render(scene, params, ...)``
as a Mitsuba user calls them (helpers and tolerances of ``tests/test_review3.py``)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.test_review3 import ALPHA, FD_TOL, PTS, SG, _blob, _fd, _grad, _scene, _weights

# (the tests that compare two gradients within 1e-6 of each other take ``one_thread``: a scalar's gradient is a sum
# over the pixels of signed terms, added across Dr.Jit's threads in the order they take the kernel's blocks, and
# the session-32 fresh clone saw the shininess gradient 1.13e-6 off its fresh scene's, 0.00741094 against
# 0.00741095, on 2 threads; on one thread the two are summed in the same order)


def _kernel_hashes(fn) -> list:
    """The hashes of the JIT kernels ``fn`` launches (a literal baked into a kernel changes its hash, whether
    or not the kernel is found in Dr.Jit's caches)."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    return sorted(h["hash"] for h in hist)


# slow tier (session 35): half the cases; the default run keeps each coefficient once and each order twice in
# [ambient-post], [diffuse-pre], [specular-post], [shininess-pre]
_KEPT_7 = {("ambient", "post"), ("diffuse", "pre"), ("specular", "post"), ("shininess", "pre")}


@pytest.mark.parametrize("key,order", [pytest.param(k, o, id=f"{k}-{o}", marks=() if (k, o) in _KEPT_7
                                                    else pytest.mark.slow)
                                       for k in ("ambient", "diffuse", "specular", "shininess")
                                       for o in ("post", "pre")])
def test_a_new_phong_coefficient_reuses_the_kernels(order, key):
    """A user fitting (or animating) a Phong coefficient changes ``integrator.<key>`` through ``mi.traverse``
    and ``params.update()`` every frame. The coefficients were Python floats baked into the kernels as
    literals: each new value compiled a new march kernel (post) or three new classification kernels (pre),
    every iteration of a fit. Now they are opaque inputs: two values launch the same kernels (hashes), and
    each image is a fresh scene's with that value (so the value does reach the kernel). (An integral
    shininess, the default 32, stays a literal: Dr.Jit's power is a chain of multiplies then, 10 % of a
    shaded render faster than exp2(s log2 c); the values here are not integral.)"""
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "order": order, "shading": "phong"}, sun=True)
    scene = mi.load_dict(d)
    with dr.suspend_grad():
        mi.render(scene, seed=0)
    base = float(mi.traverse(scene)[f"integrator.{key}"][0])
    hashes = []
    for factor in (1.1, 0.7):  # (session 35: two values, 1.3 too before: a literal baked in gives two kernels)
        params = mi.traverse(scene)
        params[f"integrator.{key}"] = mi.Float(base * factor)
        params.update()
        with dr.suspend_grad():
            hashes.append(_kernel_hashes(lambda: mi.render(scene, seed=0)))
            img = np.array(mi.render(scene, seed=0))
            fresh = mi.load_dict({**d, "integrator": {**d["integrator"], key: float(np.float32(base * factor))}})
            ref = np.array(mi.render(fresh, seed=0))
        assert np.abs(img - ref).max() <= 1e-6, factor
    assert hashes[0] == hashes[1]


DATA = "cube.interior_medium.sigma_t.data"


@pytest.mark.parametrize("key", [DATA, "integrator.samples_per_voxel"])
def test_preintegrated_new_data_or_rate_reuses_the_kernels(key):
    """A density fit in ``order="preintegrated"`` gives the grid new data every iteration (``params.update()``);
    an animation changes ``integrator.samples_per_voxel``. The table is rebuilt then (its range is the data's,
    its segments f's), but its build baked the data's range and the step as literals, and the march's table
    lookup the range: every iteration compiled five new kernels (the table's four and the march). Now they are
    opaque inputs: three values launch the same kernels (hashes), each image a fresh scene's."""
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "order": "preintegrated"})
    scene = mi.load_dict(d)
    with dr.suspend_grad():
        mi.render(scene, seed=0)
    hashes = []
    for factor in (0.8, 0.9, 1.1):
        params = mi.traverse(scene)
        if key == DATA:
            value = mi.TensorXf((_blob() * factor)[..., None])
            fresh = _scene(_blob() * factor, d["integrator"])
        else:
            value = mi.Float(2.0 * factor + 1.0)
            fresh = {**d, "integrator": {**d["integrator"], "samples_per_voxel": 2.0 * factor + 1.0}}
        params[key] = value
        params.update()
        with dr.suspend_grad():
            hashes.append(_kernel_hashes(lambda: mi.render(scene, seed=0)))
            img = np.array(mi.render(scene, seed=0))
            ref = np.array(mi.render(mi.load_dict(fresh), seed=0))
        assert np.abs(ref).max() > 0.1 and np.abs(img - ref).max() <= 1e-6, factor
    assert len(hashes[0]) >= 5 and hashes[0] == hashes[1] == hashes[2]


# slow tier (session 36): [post]; the default run keeps the finite forward derivative in the shininess, equal to the
# reverse gradient and to central differences, in [pre] (the same Phong specular term, rcq's shared shading code)
@pytest.mark.parametrize("order", [pytest.param("post", marks=pytest.mark.slow), "pre"])
def test_forward_mode_in_the_shininess_is_finite(order):
    """Forward mode, as Mitsuba documents it: ``dr.enable_grad(params["integrator.shininess"])``,
    ``dr.set_grad(..., 1)``, ``mi.render(scene, params, seed_grad=SG)`` and ``dr.forward_to(image)``. The
    image's derivative was NaN (post and pre): the specular ``cos^s`` at ``cos = 0`` (samples facing away
    from the half vector, every shaded scene has them) differentiates in s to ``0^s ln 0 = 0 * -inf`` in
    Dr.Jit's power. Its limit is 0 (s >= 1): now taken there, and the forward derivative equals the reverse
    gradient (the same sums in another order: 1e-5) and the image's central differences (h = 0.1 on s = 32:
    the truncation h^2 f'''/6 is negligible, measured 2e-5 relative; FD_TOL)."""
    key = "integrator.shininess"
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "termination": 0.0, "order": order,
                         "shading": "phong"}, sun=True)
    w = _weights(d)
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], 1.0)
    img = mi.render(scene, params, seed=0, seed_grad=SG)
    dr.forward_to(img)
    forward = float(np.sum(w * np.array(dr.grad(img), dtype=np.float64)))
    reverse = _grad(d, [key], w)[0]
    fd = _fd(d, [key], w, [0], h=0.1)[0]
    assert np.isfinite(forward) and abs(fd) > 1e-3
    assert abs(forward - reverse) <= 1e-5 * abs(reverse)
    assert abs(forward - fd) <= FD_TOL * abs(fd)


@pytest.mark.parametrize("key, value", [("samples_per_voxel", [2.0, 3.0]), ("termination", [0.01, 0.2, 0.3]),
                                        ("jitter", [True, False]), ("tf_color", [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])])
def test_several_values_for_a_one_value_option_are_refused_by_name(key, value):
    """``params["integrator.samples_per_voxel"] = mi.Float([2, 3])`` (say, one rate per view meant): the
    update took the first value silently and rendered with it; a window TF's ``tf_color`` given two colours
    took the first three numbers of the six (r0, r1, g0: a colour nobody gave). Now refused naming the
    option and the count, and the option and its traversed value stay as they were (as other refused values
    do)."""
    from rcq.errors import OptionError

    tf = {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.6} if key == "tf_color" else {"tf": "linear", "tf_points": PTS}
    scene = mi.load_dict(_scene(_blob(8), {**tf, "jitter": True}))
    params = mi.traverse(scene)
    before = scene.integrator().options.tf.color if key == "tf_color" else getattr(scene.integrator().options, key)
    kind = mi.Bool if key == "jitter" else mi.Color3f if key == "tf_color" else mi.Float
    params[f"integrator.{key}"] = kind(*value) if key == "tf_color" else kind(value)
    said = "takes one colour" if key == "tf_color" else rf"takes one value \(got {len(value)}"
    with pytest.raises(OptionError, match=rf"'{key}' {said}"):
        params.update()
    after = scene.integrator().options.tf.color if key == "tf_color" else getattr(scene.integrator().options, key)
    assert np.array_equal(np.asarray(after, dtype=np.float64), np.asarray(before, dtype=np.float64))
    shown = mi.traverse(scene)[f"integrator.{key}"]
    assert dr.width(shown) == 1
    assert np.array_equal(np.array(shown, dtype=np.float64).ravel(), np.float32(before).ravel().astype(np.float64))


@pytest.mark.parametrize("integrator", [{"tf": "linear", "tf_points": PTS}, {}], ids=["post TF", "physical"])
def test_a_density_given_as_a_function_of_the_users_variable_is_differentiated(integrator, monkeypatch):
    """A density fit parametrised the usual way: ``params[data] = dr.exp(log_density)`` (log_density a
    tensor with gradients), ``params.update()``, ``mi.render(scene, params)``, ``dr.backward``. On a scene not
    rendered before, ``mi.render`` raised Dr.Jit's raw "tried to forward-propagate derivatives across edge
    ... outside of the current dr.isolate_grad() scope": reading the grid's placement probes the gridvolume
    by forward-mode AD on its data, which here is an AD node computed outside mi.render. Now the probe runs
    on a detached copy and the user's tensor is put back: the gradient reaching ``log_density`` is the data's
    gradient times exp(log_density), that of a scene given the same data directly (1e-6: the same kernels;
    seen 0), and later renders do not probe again."""
    import rcq.volume.grid as grid_module

    calls = []
    real = grid_module.grid_to_local
    monkeypatch.setattr(grid_module, "grid_to_local", lambda *a, **k: calls.append(1) or real(*a, **k))
    data = _blob()
    d = _scene(data, {"termination": 0.0, **integrator})
    w = _weights(d)
    direct = _grad(d, [DATA], w)  # d L / d data, the data given as they are
    calls.clear()
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    log_density = mi.TensorXf(np.log(np.maximum(data, 1e-6))[..., None].astype(np.float32))
    dr.enable_grad(log_density)
    for _ in range(2):  # as a fit's iterations do (dr.backward clears the graph from log_density on)
        params[DATA] = dr.exp(log_density)
        params.update()
        img = mi.render(scene, params, seed=0, seed_grad=SG)
        dr.backward(dr.sum(mi.TensorXf(w) * img))
    assert len(calls) == 1
    g = np.array(dr.grad(log_density), dtype=np.float64).ravel() / 2  # two backward passes accumulated
    expected = direct * np.exp(np.array(log_density, dtype=np.float64).ravel())
    assert np.abs(expected).max() > 0.05
    assert np.abs(g - expected).max() <= 1e-5 * np.abs(expected).max()


def _innermost(e: BaseException) -> BaseException:
    """The innermost exception (mi.render wraps an integrator's error in Dr.Jit's custom-op error)."""
    while e.__cause__ is not None:
        e = e.__cause__
    return e


def test_a_scene_without_sensors_renders_phong_with_the_camera_given_to_mi_render():
    """Mitsuba's multi-view tutorials keep the cameras out of the scene and pass them to
    ``mi.render(scene, sensor=camera)``. With ``shading="phong"`` that raised a raw AttributeError
    ("'NoneType' object has no attribute 'traverse'"): the view of pre-classified shading was read from a
    sensor that is not there, whatever the order. Post-classified shading takes each sample's own ray: now
    its image and data gradient equal the same scene's with the camera inside it (the same kernels: 1e-6).
    Pre-classified shading shades for the camera rendered (raycast's ``render()`` notes it): its image equals
    the same scene's with the camera inside it too (it was refused by a SceneError before that)."""
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "termination": 0.0, "shading": "phong"}, sun=True)
    no_sensor = {k: v for k, v in d.items() if k != "sensor"}
    camera = mi.load_dict(d["sensor"])
    w = _weights(d)
    scene = mi.load_dict(no_sensor)
    params = mi.traverse(scene)
    with dr.suspend_grad():
        img = np.array(mi.render(scene, sensor=camera, seed=0))
        ref = np.array(mi.render(mi.load_dict(d), seed=0))
    assert np.abs(ref).max() > 0.1 and np.abs(img - ref).max() <= 1e-6
    dr.enable_grad(params[DATA])
    params.update()
    image = mi.render(scene, params, sensor=camera, seed=0, seed_grad=SG)
    dr.backward(dr.sum(mi.TensorXf(w) * image))
    g = np.array(dr.grad(params[DATA]), dtype=np.float64).ravel()
    expected = _grad(d, [DATA], w)
    assert np.abs(g - expected).max() <= 1e-6 * np.abs(expected).max()
    pre = mi.load_dict({**no_sensor, "integrator": {**d["integrator"], "order": "pre"}})
    pre_inside = mi.load_dict({**d, "integrator": {**d["integrator"], "order": "pre"}})
    with dr.suspend_grad():
        img = np.array(mi.render(pre, sensor=camera, seed=0))
        ref = np.array(mi.render(pre_inside, seed=0))
    assert np.abs(ref).max() > 0.1 and np.abs(img - ref).max() <= 1e-6


PTS6 = "0.0 0.1 0.2 0.9 0.1; 0.2 0.5 0.5 0.5 0.2; 0.35 0.9 0.4 0.1 0.5; 0.5 0.8 0.7 0.6 0.6; 0.7 0.3 0.3 0.3 0.4; " \
       "0.9 0.6 0.9 0.2 0.7"
PTS4 = "0.0 0.1 0.2 0.9 0.1; 0.3 0.5 0.5 0.5 0.2; 0.6 0.9 0.4 0.1 0.5; 0.8 0.8 0.7 0.6 0.6"


@pytest.mark.parametrize("order", ["post", "pre"])
@pytest.mark.parametrize("new, said", [(PTS6, "has 4 entries, but the TF in force has 6 points"),
                                       (PTS4, "holds other values than the TF the image is rendered with")],
                         ids=["six points", "four other points"])
def test_tf_arrays_traversed_before_set_options_are_refused_for_gradients(order, new, said, one_thread):
    """``params = mi.traverse(scene)``, then ``scene.integrator().set_options(tf_points=...)`` (rcq's documented
    way to change the TF), then ``dr.enable_grad(params["integrator.tf_points_alpha"])`` and a gradient. The
    gradient took the old arrays: with six points a raw RuntimeError ("operands have incompatible sizes"), with
    four other points a silently wrong gradient (the old opacities at the new positions: 2.85 where the
    image rendered has 4.64, post). Now an OptionError says why and what to do (mi.traverse again); after it
    the gradient is a fresh scene's."""
    from rcq.errors import OptionError

    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "order": order, "termination": 0.0})
    w = _weights(d)
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    scene.integrator().set_options(tf_points=new)
    dr.enable_grad(params[ALPHA])
    with pytest.raises(Exception) as e:
        img = mi.render(scene, params, seed=0, seed_grad=SG)
        dr.backward(dr.sum(mi.TensorXf(w) * img))
    assert isinstance(_innermost(e.value), OptionError) and said in str(_innermost(e.value))
    dr.disable_grad(params[ALPHA])
    fresh = _grad(_scene(_blob(), {**d["integrator"], "tf_points": new}), [ALPHA], w)
    assert np.abs(fresh).max() > 0.1
    assert np.abs(_grad(d, [ALPHA], w, scene=scene) - fresh).max() <= 1e-6 * np.abs(fresh).max()


def test_a_tf_array_assigned_without_update_is_refused_for_gradients(one_thread):
    """``params["integrator.tf_points_alpha"] = new`` with gradients enabled and no ``params.update()``: the
    image is rendered with the TF in force (the options, unchanged: the same bits), but the gradient took the
    assigned values, so it was the derivative of another image, silently (1.32 for the first opacity where
    the image rendered has 5.77). Refused now, saying to call params.update(); after the
    update the gradient is a fresh scene's with those values."""
    from rcq.errors import OptionError

    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "termination": 0.0})
    w = _weights(d)
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    new = mi.Float([0.3, 0.2, 0.8, 0.4])
    params[ALPHA] = new
    dr.enable_grad(params[ALPHA])
    with pytest.raises(Exception) as e:
        img = mi.render(scene, params, seed=0, seed_grad=SG)
        dr.backward(dr.sum(mi.TensorXf(w) * img))
    assert isinstance(_innermost(e.value), OptionError) and "call params.update()" in str(_innermost(e.value))
    params.update()
    img = mi.render(scene, params, seed=0, seed_grad=SG)
    dr.backward(dr.sum(mi.TensorXf(w) * img))
    g = np.array(dr.grad(params[ALPHA]), dtype=np.float64)
    other = mi.load_dict(d)
    p2 = mi.traverse(other)
    p2[ALPHA] = new
    p2.update()
    fresh = _grad(d, [ALPHA], w, scene=other)
    assert np.abs(g - fresh).max() <= 1e-6 * np.abs(fresh).max()


@pytest.mark.parametrize("order", ["post", "pre"])
@pytest.mark.parametrize("how", ["assigned without update", "set_options after traverse"])
def test_a_phong_coefficient_out_of_step_with_the_image_is_refused_for_gradients(order, how, one_thread):
    """The shininess at 32 in the options; the user either assigns ``params["integrator.shininess"] = 20``
    without ``params.update()`` or calls ``set_options(shininess=20)`` after ``mi.traverse``, then asks its
    gradient. The image is rendered with the options' value, the gradient took the traversed one: the
    derivative of another image (post: 7.41e-3 with the image at 32, whose derivative is 5.16e-3; after
    set_options, 5.16e-3 with the image at 20, whose derivative is 7.41e-3), silently. Now refused, saying
    what to do; done, the gradient is a fresh scene's at 20."""
    from rcq.errors import OptionError

    key = "integrator.shininess"
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "termination": 0.0, "shading": "phong", "order": order},
               sun=True)
    w = _weights(d)
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    if how == "assigned without update":
        params[key] = mi.Float(20.0)
    else:
        scene.integrator().set_options(shininess=20.0)
    dr.enable_grad(params[key])
    with pytest.raises(Exception) as e:
        img = mi.render(scene, params, seed=0, seed_grad=SG)
        dr.backward(dr.sum(mi.TensorXf(w) * img))
    assert isinstance(_innermost(e.value), OptionError) and "integrator.shininess" in str(_innermost(e.value))
    if how == "assigned without update":
        params.update()
    else:
        params = mi.traverse(scene)
    fresh = _grad({**d, "integrator": {**d["integrator"], "shininess": 20.0}}, [key], w)
    assert abs(fresh[0]) > 1e-3
    assert np.abs(_grad(d, [key], w, scene=scene) - fresh).max() <= 1e-6 * np.abs(fresh).max()


@pytest.mark.parametrize("value, said", [
    ("{bad", "'volume_tf' must be a JSON object"),
    ('{"cube": {"tf": "linear", "tf_points": "garbage"}}', "'volume_tf' for 'cube': transfer function: 'tf_points'"),
    ('{"cube": {"tf_lo": 3}}', "'volume_tf' for 'cube': 'tf_lo' given but tf='linear' does not use it"),
    ('{"cube": {"tf": "window", "tf_lo": 0.6, "tf_hi": 0.2}}', "'volume_tf' for 'cube'"),
])
def test_a_bad_volume_tf_is_refused_when_given(value, said):
    """``scene.integrator().set_options(volume_tf=...)`` with malformed JSON or a volume's bad TF was taken
    (and ``mi.load_dict`` with it loaded); the error came at the first render, far from the call that caused
    it. Every other option is validated when given: now ``volume_tf`` too (its JSON and each volume's TF
    options; a ``.json`` TF file and the shape ids, which need the scene, are still checked at the render),
    and the options in force stay as they were."""
    from rcq.errors import OptionError

    scene = mi.load_dict(_scene(_blob(8), {"tf": "linear", "tf_points": PTS}))
    before = scene.integrator().options
    with pytest.raises(OptionError) as e:
        scene.integrator().set_options(volume_tf=value)
    assert said in str(e.value)
    assert scene.integrator().options == before
    with pytest.raises(Exception) as e:
        mi.load_dict(_scene(_blob(8), {"tf": "linear", "tf_points": PTS, "volume_tf": value}))
    assert said in str(e.value)


def test_a_far_clip_inside_the_medium_is_volpaths():
    """A unit extinction cube [-1, 1]^3 seen along the z axis from z = 4.5 with ``far_clip=4.6``: the clip
    plane lies 1.1 inside the medium. volpath applies the far clip to the camera ray up to its first surface
    (the cube's null face at 3.5); the ray it spawns there has no far clip (``spawn_ray``: maxt = inf), so the
    whole cube attenuates: T = exp(-2) = 0.135 (measured 0.1438 at 4096 spp, sigma 0.0054). raycast clipped the
    medium at 4.6: exp(-1.1) = 0.333 (an xfail until session 14); now it ends only the first segment at maxt,
    as volpath: 0.13534. (A near_clip inside a box-shaped medium is a documented deviation: README, "camera
    inside".)"""
    import math

    from tests.conftest import grid_scene

    T = mi.ScalarTransform4f
    cam = {"type": "perspective", "fov": 5, "near_clip": 0.01, "far_clip": 4.6,
           "film": {"type": "hdrfilm", "width": 3, "height": 3, "rfilter": {"type": "box"}},
           "sampler": {"type": "independent", "sample_count": 1},
           "to_world": T().look_at(origin=[0, 0, 4.5], target=[0, 0, 0], up=[0, 1, 0])}
    d = grid_scene(np.ones((4, 4, 4), np.float32), integrator={"type": "raycast", "termination": 0.0}, sensor=cam,
                   env=[1.0, 1.0, 1.0])
    centre = float(np.array(mi.render(mi.load_dict(d)))[1, 1, 0])
    assert abs(centre - math.exp(-2.0)) < 1e-3, centre


@pytest.mark.parametrize("part", ["integrator", "medium"])
def test_parameters_of_a_traversed_sub_object_are_differentiated(part):
    """``params = mi.traverse(scene.integrator())`` (or of the medium, ``mi.traverse(shape.interior_medium())``),
    a common Mitsuba idiom: the keys have no prefix (``tf_points_alpha``, ``sigma_t.data``). A gradient of
    them was refused, "gradients are enabled on 'tf_points_alpha', which raycast does not differentiate",
    while the same message listed integrator.tf_points_alpha as differentiable: the check matched the keys
    by their suffix after a dot. Now they are differentiated, equal to the whole scene's traversal's
    gradient (the same kernels: 1e-6)."""
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "termination": 0.0})
    w = _weights(d)
    scene = mi.load_dict(d)
    if part == "integrator":
        params, key, full = mi.traverse(scene.integrator()), "tf_points_alpha", ALPHA
    else:
        params, key, full = mi.traverse(scene.shapes()[0].interior_medium()), "sigma_t.data", DATA
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=0, seed_grad=SG)
    dr.backward(dr.sum(mi.TensorXf(w) * img))
    g = np.array(dr.grad(params[key]), dtype=np.float64).ravel()
    expected = _grad(d, [full], w)
    assert np.abs(expected).max() > 0.1
    assert np.abs(g - expected).max() <= 1e-6 * np.abs(expected).max()


# slow tier (session 35): [goss]; the default run keeps the moved camera's view an opaque input of the
# classification's kernels in [trilinear] (the view is the shading's, not the lookup's)
@pytest.mark.parametrize("interpolation", ["trilinear", pytest.param("goss", marks=pytest.mark.slow)])
def test_a_moving_camera_reuses_the_pre_classified_shadings_kernels(interpolation, one_thread):
    """A turntable or a multi-view fit of a pre-classified Phong scene moves the camera (``mi.traverse`` of
    the sensor, ``params.update()``) every frame. The classification shades each voxel for the first
    sensor's view, which it baked into its kernels as literals: every new camera compiled three new
    classification kernels (measured: 3 of 9 new per frame). Now the view is an opaque input: two camera
    positions launch the same kernels (after the first move: Mitsuba's camera itself is a literal until
    first updated), and each image is a fresh scene's at that camera, gradient included (1e-6)."""
    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "order": "pre", "shading": "phong", "termination": 0.0,
                         "interpolation": interpolation}, sun=True)
    scene = mi.load_dict(d)
    hashes = []
    for a in (0.3, 0.5, 0.7):  # (session 35: 0.9 too before; the first move and two more suffice)
        origin = [4.5 * np.sin(a), 0.8, 4.5 * np.cos(a)]
        params = mi.traverse(scene.sensors()[0])
        params["to_world"] = mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])
        params.update()
        with dr.suspend_grad():
            hashes.append(_kernel_hashes(lambda: mi.render(scene, seed=0)))
            img = np.array(mi.render(scene, seed=0))
        moved = {**d, "sensor": {**d["sensor"], "to_world": mi.ScalarTransform4f().look_at(
            origin=origin, target=[0, 0, 0], up=[0, 1, 0])}}
        with dr.suspend_grad():
            ref = np.array(mi.render(mi.load_dict(moved), seed=0))
        assert np.abs(ref).max() > 0.1 and np.abs(img - ref).max() <= 1e-6, a
    assert hashes[1] == hashes[2]
    w = _weights(moved)
    fresh = _grad(moved, [ALPHA], w)
    assert np.abs(_grad(moved, [ALPHA], w, scene=scene) - fresh).max() <= 1e-6 * np.abs(fresh).max()


@pytest.mark.parametrize("with_data", [False, True], ids=["g alone", "g and new data"])
def test_the_phase_functions_g_changed_by_params_update_is_rendered(with_data):
    """Physical single scattering with a Henyey-Greenstein phase function: ``params["...phase_function.g"] =
    0.7; params.update()`` (g from 0) left the image as it was (max |difference| 0.17 to a fresh scene with
    g = 0.7): the grid was keyed by its data, scale and albedo, not g, and new data kept the old grid's g.
    Now the image is a fresh scene's with the new g (and data), within 1e-6."""
    def scene_dict(g, data):
        d = _scene(data, {}, sun=True)
        d["cube"]["interior"].update({"albedo": 0.8, "phase": {"type": "hg", "g": g}})
        return d

    data = _blob() * 3
    scene = mi.load_dict(scene_dict(0.0, data))
    with dr.suspend_grad():
        before = np.array(mi.render(scene, seed=0))
    params = mi.traverse(scene)
    params["cube.interior_medium.phase_function.g"] = 0.7
    if with_data:
        data = data * 0.8
        params[DATA] = mi.TensorXf(data[..., None])
    params.update()
    with dr.suspend_grad():
        img = np.array(mi.render(scene, seed=0))
        ref = np.array(mi.render(mi.load_dict(scene_dict(0.7, data)), seed=0))
    assert np.abs(ref - before).max() > 0.05
    assert np.abs(img - ref).max() <= 1e-6


@pytest.mark.parametrize("integrator", [{"tf": "linear", "tf_points": PTS}, {}], ids=["post TF", "physical"])
def test_a_medium_shape_resized_by_params_update_is_rendered(integrator):
    """The medium's ``cube`` narrowed to half its width along x through ``mi.traverse`` (its
    ``vertex_positions``) and ``params.update()``, the grid left as it was: volpath's medium is then the
    narrower cube's inside. raycast rendered the same image as before (0.60 from a fresh scene with the
    narrow cube, TF mode; 0.36 physical): the grid was keyed by its data and constants, so it kept treating
    the whole grid box as the medium (the box test, ``_box_path``). Now the shapes' boxes are in the key: the
    image is the fresh scene's (1e-6)."""
    data = _blob() * 2
    d = _scene(data, integrator)
    scene = mi.load_dict(d)
    with dr.suspend_grad():
        before = np.array(mi.render(scene, seed=0))
    params = mi.traverse(scene)
    xyz = np.array(params["cube.vertex_positions"], dtype=np.float32)
    xyz[0::3] *= 0.5  # x of every vertex (a flat x, y, z array)
    params["cube.vertex_positions"] = mi.Float(xyz)
    params.update()
    narrow = _scene(data, integrator)
    narrow["cube"]["to_world"] = mi.ScalarTransform4f().scale([0.5, 1.0, 1.0])  # the cube alone, not the grid
    with dr.suspend_grad():
        img = np.array(mi.render(scene, seed=0))
        ref = np.array(mi.render(mi.load_dict(narrow), seed=0))
    assert np.abs(ref - before).max() > 0.1
    assert np.abs(img - ref).max() <= 1e-6


# slow tier (session 36): [constant]; the default run keeps three values of g launching the same kernels, each image
# a fresh scene's, in [envmap] (with the environment's HG sampling as well)
@pytest.mark.parametrize("env", [pytest.param("constant", marks=pytest.mark.slow), "envmap"])
def test_a_new_phase_g_reuses_the_kernels(env):
    """Once a new g is rendered (the test above), a sweep or fit of g through ``params.update()`` compiled a
    new scattering kernel per value: Henyey-Greenstein's constants (and the environment's HG sampling) were
    literals. Now opaque: three values of g launch the same kernels (hashes), each image a fresh scene's."""
    def scene_dict(g):
        d = _scene(_blob() * 3, {"termination": 0.0}, sun=True, env=env)
        d["cube"]["interior"].update({"albedo": 0.8, "phase": {"type": "hg", "g": g}})
        return d

    scene = mi.load_dict(scene_dict(0.2))
    with dr.suspend_grad():
        mi.render(scene, seed=0)  # the grid read (its placement probed) once
    hashes = []
    for g in (0.3, 0.5, -0.4):
        params = mi.traverse(scene)
        params["cube.interior_medium.phase_function.g"] = g
        params.update()
        with dr.suspend_grad():
            hashes.append(_kernel_hashes(lambda: mi.render(scene, seed=0)))
            img = np.array(mi.render(scene, seed=0))
            ref = np.array(mi.render(mi.load_dict(scene_dict(g)), seed=0))
        assert np.abs(img - ref).max() <= 1e-6, g
    assert hashes[0] == hashes[1] == hashes[2]
