r"""review95: the derivative of an image whose sensor moved (or whose film changed) after ``mi.render`` warns.

A user renders two views with one sensor object moved between them::

    img1 = mi.render(scene, params, sensor=cam)
    p = mi.traverse(cam); p["to_world"] = pose2; p.update()
    img2 = mi.render(scene, params, sensor=cam)
    dr.backward(f(img1) + f(img2))

At the backward, the first image's kept state (review71's ``_final_key``) no longer matches and raycast marches
it again at the sensor's *current* pose: the first image's gradient is that of a view at pose 2 (as in
Mitsuba's own integrators, whose render op re-renders at the sensor's state then). That stays (review71 tests it
on purpose), but it was silent; now ``render_backward`` / ``render_forward`` called by a render op compare the
sensor's traversed values (pose, field of view, film size / crop, clip planes) with those noted at its render and
give one UserWarning naming the changed keys and the fix (a sensor object per view, or ``dr.backward`` per image
before moving it); one per message between two renders, so a backward of several stale images of one sensor
warns once.

Parameters changed between the render and the backward (``params.update()``: another data, a light, an option)
did not warn here: review71 / review83 keep the gradient at the new parameters (the tests of that behaviour change
the data, scale, TF and lights on purpose), and the render's ``SceneParameters`` commonly hold values the image
does not depend on (a second sensor, shapes without a medium), which would warn falsely. review107 warns of them
too, the gradient kept, comparing only what the image depends on (tests/test_review107.py, which also keeps the
values it does not depend on silent; this file's test that a data change does not warn went). The ordinary
loop (render, backward, step, update) changes nothing between a render and its backward: no warning.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

DATA = "cube.interior_medium.sigma_t.data"
W, H = 10, 8
T = mi.ScalarTransform4f


def _data():
    rng = np.random.default_rng(5)
    data = rng.uniform(0, 1, (8, 9, 10)).astype(np.float32)
    data[:, :3, :] = 0.0
    return data


def _pose(x):
    return T().look_at(origin=[x, 0.4, 4.0], target=[0, 0, 0], up=[0, 1, 0])


def _sensor():
    return {"type": "perspective", "fov": 40, "to_world": _pose(-1.5),
            "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 2}}


def _scene():
    d = grid_scene(_data(), integrator={"type": "raycast"}, res=(W, H), env=[0.5, 0.7, 1.0], scale=2.0)
    d["sensor"] = _sensor()
    return mi.load_dict(d)


def _params(scene):
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    return params


def _weights(seed):
    return mi.TensorXf(np.random.default_rng(seed).uniform(0, 1, (H, W, 3)).astype(np.float32))


def _move(cam, x):
    p = mi.traverse(cam)
    p["to_world"] = _pose(x)
    p.update()


def _grad(params):
    g = np.array(dr.grad(params[DATA]), dtype=np.float64)
    dr.set_grad(params[DATA], 0)
    return g


def _ours(records):
    return [r for r in records if "between mi.render and the" in str(r.message)]


def test_a_camera_moved_between_two_renders_warns_once_and_keeps_the_gradient_at_the_new_pose(one_thread):
    """The user's steps above (pose x=-1.5, then x=+1.5; one dr.backward of both images' weighted sums). Before:
    no word, and the gradient is the sum of both images' gradients at pose 2 (render_backward at the second pose
    for each, to 1e-6), 0.37 of its largest entry off the gradient of the two images rendered (pose 1's gradient
    of image 1 plus pose 2's of image 2: measured). Now: the same gradient, and one UserWarning (the first image's;
    the second's sensor is as at its render) naming 'sensor', to_world and the fix, at the dr.backward line."""
    scene = _scene()
    cam = scene.sensors()[0]
    params = _params(scene)
    w1, w2 = _weights(1), _weights(2)
    img1 = mi.render(scene, params, sensor=cam)
    _move(cam, 1.5)
    img2 = mi.render(scene, params, sensor=cam)
    with pytest.warns(UserWarning) as records:
        dr.backward(dr.sum(img1 * w1, axis=None) + dr.sum(img2 * w2, axis=None))
    got = _grad(params)
    ours = _ours(records)
    assert len(ours) == 1, [str(r.message) for r in records]
    text = str(ours[0].message)
    assert "'sensor'" in text and "(to_world)" in text and "its own sensor object" in text
    assert "dr.backward on each image before moving its sensor" in text
    assert ours[0].filename == __file__  # pointed at the dr.backward line

    pose2_w2 = _grad_direct(scene, params, cam, w2)
    at_pose2 = _grad_direct(scene, params, cam, w1) + pose2_w2
    assert np.abs(got - at_pose2).max() <= 1e-6 * np.abs(at_pose2).max()
    _move(cam, -1.5)
    rendered = _grad_direct(scene, params, cam, w1) + pose2_w2  # the gradient of the two images rendered
    assert np.abs(got - rendered).max() > 0.25 * np.abs(rendered).max()


def _grad_direct(scene, params, cam, w):
    """Today's code at the sensor's current pose, the image's seed (0): render_backward called directly."""
    scene.integrator().render_backward(scene, params, w, cam, seed=0)
    return _grad(params)


def test_a_sensor_per_view_or_a_backward_per_image_does_not_warn(one_thread):
    """The two fixes the warning names, with warnings turned into errors: two sensor objects (one a pose), one
    backward of both; and one sensor, dr.backward of each image before it moves. No warning, and each gives the
    gradient of the images rendered (both the same, to 1e-6)."""
    scene = _scene()
    cam2 = mi.load_dict({**_sensor(), "to_world": _pose(1.5)})
    params = _params(scene)
    w1, w2 = _weights(1), _weights(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = mi.render(scene, params, sensor=scene.sensors()[0])
        b = mi.render(scene, params, sensor=cam2)
        dr.backward(dr.sum(a * w1, axis=None) + dr.sum(b * w2, axis=None))
        two_sensors = _grad(params)
        cam = scene.sensors()[0]
        dr.backward(dr.sum(mi.render(scene, params, sensor=cam) * w1, axis=None))
        _move(cam, 1.5)
        dr.backward(dr.sum(mi.render(scene, params, sensor=cam) * w2, axis=None))
        per_image = _grad(params)
    assert np.abs(two_sensors - per_image).max() <= 1e-6 * np.abs(per_image).max()


def test_the_ordinary_optimisation_loop_never_warns():
    """Render, backward, Adam step, params.update(opt), over 4 iterations, with the camera moved before each
    render (a multi-view loop over one sensor) and without: warnings are errors, none is raised (the loss, the
    image's mean square, falls at each pose: the loop ran)."""
    for moving in (False, True):
        scene = _scene()
        cam = scene.sensors()[0]
        params = mi.traverse(scene)
        opt = mi.ad.Adam(lr=0.05)
        opt[DATA] = params[DATA]
        params.update(opt)
        losses = []
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for i in range(4):
                if moving:
                    _move(cam, [-1.5, 1.5][i % 2])
                img = mi.render(scene, params, sensor=cam, seed=i)
                loss = dr.mean(dr.square(img), axis=None)  # darker: denser
                dr.backward(loss)
                opt.step()
                opt[DATA] = dr.clip(opt[DATA], 0, 10)
                params.update(opt)
                losses.append(float(np.asarray(loss).ravel()[0]))
        assert losses[2] < losses[0] and losses[3] < losses[1]  # (one pose each)


def test_forward_mode_of_a_moved_camera_warns(one_thread):
    """``img = mi.render(scene, params)``, the camera moved, ``dr.forward(params[DATA])``: one warning naming
    the forward-mode derivative and to_world; without the move none (warnings as errors)."""
    for move in (False, True):
        scene = _scene()
        params = _params(scene)
        img = mi.render(scene, params)
        if move:
            _move(scene.sensors()[0], 1.5)
            with pytest.warns(UserWarning, match=r"\(to_world\) between mi.render and the forward-mode derivative"):
                dr.forward(params[DATA])
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                dr.forward(params[DATA])
        assert dr.width(dr.grad(img)) == W * H * 3


def test_the_film_s_crop_offset_and_the_fov_changed_warn_a_value_set_again_does_not(one_thread):
    """Changes of the sensor other than its pose, same image shape: the film's crop window moved (crop 6 x 4 at
    (0, 0), then at (3, 2)) and the field of view (40 -> 45 degrees), each named; the pose set again to the very
    numbers it had (a new JIT variable, the same values) does not warn (warnings as errors)."""
    for change, key in (("crop", "film.crop_offset"), ("fov", "x_fov"), ("same", None)):
        sensor = _sensor()
        if change == "crop":
            sensor["film"] = {**sensor["film"], "crop_width": 6, "crop_height": 4}
        d = grid_scene(_data(), integrator={"type": "raycast"}, res=(W, H), env=[0.5, 0.7, 1.0], scale=2.0)
        d["sensor"] = sensor
        scene = mi.load_dict(d)
        params = _params(scene)
        img = mi.render(scene, params)
        w = mi.TensorXf(np.ones(img.shape, dtype=np.float32))
        p = mi.traverse(scene.sensors()[0])
        if change == "crop":
            p["film.crop_offset"] = mi.ScalarPoint2u(3, 2)
        elif change == "fov":
            p["x_fov"] = 45.0
        else:
            p["to_world"] = _pose(-1.5)
        p.update()
        if key is None:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                # (review288: the termination warning is not this test's; its scenes keep termination=1e-3)
                warnings.filterwarnings("ignore", message="raycast: a gradient with termination")
                dr.backward(dr.sum(img * w, axis=None))
        else:
            with pytest.warns(UserWarning, match=rf"\({key}\) between mi.render and the backward pass"):
                dr.backward(dr.sum(img * w, axis=None))


def test_two_stale_images_of_one_sensor_warn_once_and_again_after_the_next_render(one_thread):
    """Two images at pose 1 (seeds 0 and 1), the camera moved, one dr.backward of both: both are stale, one warning
    (one message per backward, not per image: 2 without the dedup). Rendered and moved again, the next
    dr.backward warns again (a render starts the count anew), 'always' shown so Python's own once-per-place
    filter does not hide it."""
    scene = _scene()
    cam = scene.sensors()[0]
    params = _params(scene)
    counts = []
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        for x in (1.5, -1.5):
            a, b = mi.render(scene, params, seed=0), mi.render(scene, params, seed=1)
            _move(cam, x)
            before = len(_ours(records))
            dr.backward(dr.sum(a * _weights(1), axis=None) + dr.sum(b * _weights(2), axis=None))
            counts.append(len(_ours(records)) - before)
    assert counts == [1, 1]
