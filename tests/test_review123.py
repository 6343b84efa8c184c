r"""Review 123: Mitsuba's optimisation tutorials run nearly verbatim through ``raycast`` (``mi.traverse``,
``mi.ad.Adam`` / ``mi.ad.SGD``, ``params.update(opt)``, ``dr.clip``, a loss over several sensors,
``dr.upsample`` mid-loop, ``params.keep``, ``dr.forward`` of one parameter, ``spp_grad`` / ``seed_grad``).
Each test's docstring says what the user does, what happened before and what happens now, with numbers."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
PTS = "0 0.1 0.1 0.1 0.05; 0.3 0.9 0.3 0.1 0.2; 0.6 0.2 0.6 0.9 0.5; 1 0.9 0.9 0.9 0.8"
GRID = "object.interior_medium.sigma_t.data"
RES = 16


def _blob(n: int) -> np.ndarray:
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1) - 0.5
    return (0.05 + 0.9 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.04)).astype(np.float32)


def _sensor(angle: float):
    """The tutorial's sensors: a perspective camera on a circle of radius 4 around the volume."""
    origin = T().rotate([0, 1, 0], angle) @ mi.ScalarPoint3f(0, 0, 4)
    return mi.load_dict({
        "type": "perspective", "fov": 45, "to_world": T().look_at(target=[0, 0, 0], origin=origin, up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "tent"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": 4}})


def _tf_scene(shading="phong"):
    """A 12^3 blob in a cube under a directional light, a linear TF of 4 points (no 0 or 1 among its colours and
    opacities, so that a central difference stays in range)."""
    grid = mi.VolumeGrid(mi.TensorXf(_blob(12)[..., None]))
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": PTS, "shading": shading},
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "albedo": 0.0,
                                "sigma_t": {"type": "gridvolume", "grid": grid,
                                            "to_world": T().translate(-1).scale(2.0)}}},
        "sun": {"type": "directional", "direction": [0.3, -1, -0.5], "irradiance": 2.0}})


@pytest.mark.parametrize("key, other", [
    ("integrator.diffuse", "integrator.tf_points_color"),
    ("integrator.tf_points_color", "integrator.tf_points_alpha"),
    ("integrator.specular", "integrator.diffuse"),
    (GRID, "integrator.tf_points_alpha"),
])
def test_dr_forward_of_one_parameter_while_another_has_gradients_too(key, other):
    """Mitsuba's forward-mode recipe, ``dr.enable_grad`` on the parameters an optimisation registers (here two),
    ``img = mi.render(scene, params, ...)``, then ``dr.forward(params[key])`` (Dr.Jit's ``forward_from``: a
    tangent of 1 on every entry of that one) and ``dr.grad(img)``. Before: Dr.Jit's RuntimeError "ad_traverse():
    tried to forward-propagate derivatives across edge a2 -> a6, which lies outside of the current
    dr.isolate_grad() scope" for every pair of parameters tried (diffuse with the TF's colours, the colours with
    the opacities, specular with diffuse, the grid with the opacities; Mitsuba's prb and direct_projective raise
    the same; with only ``key`` enabled it worked). Now the derivative image is the central difference of the
    render along that direction (step 1e-3, the same seed and spp): measured sums 14.869 (diffuse), 122.70 (the
    colours), 18.886 (specular), 310.87 (the grid), each equal to the one with ``key`` alone enabled."""
    sensor = _sensor(60.0)
    scene = _tf_scene()
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    dr.enable_grad(params[other])
    params.update()
    img = mi.render(scene, params, sensor=sensor, spp=2, seed=3)
    dr.forward(params[key])
    deriv = np.array(dr.grad(img))

    # the twin: a central difference of the render along a step of h on every entry of params[key]
    h = 1e-3
    base = np.array(params[key])
    images = []
    for sign in (1.0, -1.0):
        params[key] = type(params[key])(base + sign * h)
        params.update()
        with dr.suspend_grad():
            images.append(np.array(mi.render(scene, params, sensor=sensor, spp=2, seed=3)))
    fd = (images[0] - images[1]) / (2 * h)
    assert np.abs(fd).max() > 1e-3  # the image depends on the parameter
    scale = np.abs(fd).max()
    assert np.abs(deriv - fd).max() <= 2e-2 * scale, (np.abs(deriv - fd).max(), scale)
    assert abs(deriv.sum() - fd.sum()) <= 1e-2 * np.abs(fd).sum()


def test_the_tutorials_albedo_beside_sigma_t_is_refused_naming_the_albedo_and_what_to_do():
    """The volumetric inverse-rendering tutorial registers ``sigma_t.data`` and ``albedo.data`` (a (8, 8, 8, 3)
    albedo grid, 0.6, under a ``constant`` environment: single scattering) in one ``mi.ad.Adam`` and renders.
    raycast does not differentiate the albedo: refused before and now, the OptionError being the ``__cause__`` of
    Dr.Jit's RuntimeError. Before, it said "(its gradient would be 0)" (read as: the image does not depend on the
    albedo, where here it does) and "disable the others' gradients" only; now it says that the albedo stays
    fixed in raycast's gradients (prbvolpath differentiates it) and how to leave a key out of the optimiser
    (``params.keep``).

    review126: physical mode differentiates the albedo gridvolume's data now (tests/test_review126.py); the
    refusal stands where the albedo takes no part in the image, a TF mode (here order='post', a linear TF)."""
    from rcq.errors import OptionError

    box = T().translate(-1).scale(2.0)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "tf": "linear", "tf_points": PTS},
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "scale": 4.0,
                                "albedo": {"type": "gridvolume", "to_world": box,
                                           "grid": mi.VolumeGrid(dr.full(mi.TensorXf, 0.6, (8, 8, 8, 3)))},
                                "sigma_t": {"type": "gridvolume", "to_world": box,
                                            "grid": mi.VolumeGrid(dr.full(mi.TensorXf, 0.2, (8, 8, 8, 1)))}}},
        "emitter": {"type": "constant"}})
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.02)
    for key in (GRID, "object.interior_medium.albedo.data"):
        opt[key] = params[key]
    params.update(opt)
    with pytest.raises(RuntimeError) as info:
        img = mi.render(scene, params, sensor=_sensor(0.0), spp=2, seed=0)
        dr.backward(dr.mean(dr.abs(img - 0.3), axis=None))
    cause = info.value.__cause__
    assert isinstance(cause, OptionError), info.value
    said = str(cause)
    assert "gradients are enabled on 'object.interior_medium.albedo.data'" in said, said
    assert "albedo ('object.interior_medium.albedo.data') stays fixed" in said and "prbvolpath" in said, said
    assert "params.keep([...])" in said and "would be 0)" not in said, said


# slow tier (session 35): [ambient-...] (1.3 s cold: 21 Adam steps to leave the range); the default run keeps a Phong
# coefficient stepped out of [0, 10] named with its key and clip in [diffuse--3.0-0.5-must lie in [0, 10] (got
# -0.2996], and shininess's step below its [1, 10000] in the shininess case
@pytest.mark.parametrize("key, target, lr, said", [
    ("diffuse", -3.0, 0.5, "must lie in [0, 10] (got -0.2996"),
    pytest.param("ambient", 5.0, 0.5, "must lie in [0, 10] (got 10.36", marks=pytest.mark.slow),
    ("shininess", 5.0, 20.0, "must lie in [1, 10000] (got -4.84"),
])
def test_a_phong_coefficient_an_adam_step_took_out_of_range_names_its_key_and_the_clip(key, target, lr, said):
    """A user fits a Phong coefficient the tutorial way (``opt[key] = params[key]``, ``opt.step()``,
    ``params.update(opt)``) and forgets the ``dr.clip``: an Adam step takes ``diffuse`` below 0 at the second
    step (-0.2997), ``ambient`` above 10 at the 21st (10.367), ``shininess`` below 1 at the second (-4.845). Before:
    "raycast: 'diffuse' must lie in [0, 10] (got -0.29968455)", no traversal key and no clip named (the TF's
    arrays name both since review91). Now the same words, then "assigned through 'integrator.diffuse': an
    optimiser's step can leave [0, 10]; clip after each step, before params.update(opt): opt[key] =
    dr.clip(opt[key], 0, 10)"; and the parameter still holds the value in force (the render goes on)."""
    from rcq.errors import OptionError

    sensor = _sensor(20.0)
    scene = _tf_scene()
    params = mi.traverse(scene)
    full = f"integrator.{key}"
    before = None
    opt = mi.ad.Adam(lr=lr)
    opt[full] = params[full]
    params.update(opt)
    with pytest.raises(OptionError) as info:
        for it in range(30):
            img = mi.render(scene, params, sensor=sensor, spp=1, seed=it)
            dr.backward(dr.mean(dr.square(img - target), axis=None))
            before = float(params[full][0])
            opt.step()
            params.update(opt)
    text = str(info.value)
    assert f"raycast: '{key}' {said}" in text, text
    o = {"diffuse": (0, 10), "ambient": (0, 10), "shininess": (1, 10000)}[key]
    assert (f"assigned through '{full}': an optimiser's step can leave [{o[0]}, {o[1]}]; clip after each step, "
            f"before params.update(opt): opt[key] = dr.clip(opt[key], {o[0]}, {o[1]})") in text, text
    assert float(params[full][0]) == pytest.approx(before, rel=1e-6)  # the value in force shown again
    np.array(mi.render(scene, params, sensor=sensor, spp=1, seed=0))


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_phong_coefficient_through_params_names_its_key(value):
    """``params['integrator.diffuse'] = mi.Float(nan)`` (an optimiser's step from a NaN gradient), then
    ``params.update()``. Before: "raycast: 'diffuse' must be finite (got nan)"; now that, then "assigned through
    'integrator.diffuse': a NaN or infinity after an optimiser's step comes from its gradient ...", as the TF's
    arrays and the grid say it (review91)."""
    from rcq.errors import OptionError

    params = mi.traverse(_tf_scene())
    params["integrator.diffuse"] = mi.Float(value)
    with pytest.raises(OptionError, match=r"'diffuse' must be finite \(got (nan|inf)\), assigned through "
                                          r"'integrator.diffuse': a NaN or infinity after an optimiser's step"):
        params.update()


def test_a_grid_an_adam_step_took_below_zero_warns_naming_its_key_and_the_clip():
    """The volumetric tutorial's loop in physical mode without its ``dr.clip`` line: Adam (lr 0.2) on a
    0.1-scaled blob towards a bright target drives voxels below 0 (min -0.195 after the first step). Before, the
    warning said "the sigma_t grid holds negative values (min -0.195); physical mode clamps extinction at 0" at
    every step, not which key nor what to write. Now it names 'object.interior_medium.sigma_t.data', that the
    gradient is 0 where the interpolated extinction is clamped (twin below: a region all below 0 gets a gradient
    of exactly 0 in every voxel, where one negative voxel among positive ones still gets one: -0.263), and the
    clip: ``opt['object.interior_medium.sigma_t.data'] = dr.clip(...)``."""
    import warnings

    box = T().translate(-1).scale(2.0)

    def scene_of(data):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast"},
            "object": {"type": "cube", "bsdf": {"type": "null"},
                       "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                                    "sigma_t": {"type": "gridvolume", "to_world": box,
                                                "grid": mi.VolumeGrid(mi.TensorXf(data[..., None]))}}},
            "emitter": {"type": "constant"}})

    sensor = _sensor(0.0)
    scene = scene_of(_blob(8) * 0.1)
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.2)
    opt[GRID] = params[GRID]
    params.update(opt)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for it in range(1):  # (session 36: one step, not two: the first already takes voxels below 0)
            img = mi.render(scene, params, sensor=sensor, spp=1, seed=it)
            dr.backward(dr.mean(dr.square(img - 2.0), axis=None))
            opt.step()
            params.update(opt)
        mi.render(scene, params, sensor=sensor, spp=1, seed=2)
    said = [str(w.message) for w in caught if "holds negative values" in str(w.message)]
    assert said, [str(w.message) for w in caught]
    assert f"opt['{GRID}'] = dr.clip(opt['{GRID}'], 0, ...)" in said[-1], said[-1]
    assert "the gradient is 0 where the interpolated extinction is clamped" in said[-1], said[-1]

    # the twin of "0 where clamped": gradients of sum(image) on grids holding -0.1 at one voxel
    for fill, zero in ((0.5, False), (-0.5, True)):
        data = np.full((8, 8, 8), fill, np.float32)
        data[4, 4, 4] = -0.1
        s = scene_of(data)
        p = mi.traverse(s)
        dr.enable_grad(p[GRID])
        p.update()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            img = mi.render(s, p, sensor=sensor, spp=2, seed=0)
            dr.backward(dr.sum(img, axis=None))
        grad = np.array(dr.grad(p[GRID]))[..., 0]
        if zero:
            assert np.all(grad == 0.0)
        else:
            assert grad[4, 4, 4] < -1e-3  # inside a positive neighbourhood the negative voxel still has one
