r"""A Python scripter's review (25th): rcq driven through Mitsuba's own API, as a Mitsuba user scripts it
(``mi.load_dict``, ``mi.render`` with several sensors and with cameras made outside the scene,
``mi.traverse`` and ``params.update()``). Each test's docstring says what the user did, what happened
before the fix and what happens now, with the numbers measured."""

from __future__ import annotations

import subprocess
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from mitsuba import ScalarTransform4f as T

from rcq.errors import OptionError


def _blob(n=16, peak=2.0):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return (peak * np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.05)).astype(np.float32)[..., None]


def _camera(origin=(0.0, 0.0, 4.0), res=24, pixel_format="rgb", as_dict=False):
    d = {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0]),
         "film": {"type": "hdrfilm", "width": res, "height": res, "pixel_format": pixel_format,
                  "rfilter": {"type": "box"}}}
    return d if as_dict else mi.load_dict(d)


def _cube(data=None, to_world=None):
    return {"type": "cube", "bsdf": {"type": "null"},
            "interior": {"type": "heterogeneous", "albedo": 0.0,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob() if data is None else data),
                                     "to_world": to_world or T().translate(-1).scale(2)}}}


def _scene(integrator, sensors=None, **shapes):
    return mi.load_dict({"type": "scene", "integrator": integrator, **(sensors or {}),
                         **(shapes or {"cube": _cube()})})


PHONG_PRE = {"type": "raycast", "order": "pre", "shading": "phong", "specular": 0.8, "shininess": 8.0,
             "tf": "linear", "tf_points": "0 0 0 0 0; 0.3 1 0.5 0.2 0.2; 1 1 1 1 0.9"}
SUN = {"type": "directional", "direction": [0.2, -0.4, -1.0]}
SKY = {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}


def test_pre_classified_phong_shades_for_the_camera_given_to_mi_render():
    """A user renders one scene (a camera inside it) from a second camera made with mi.load_dict, with
    order='pre' and Phong shading: ``mi.render(scene, sensor=cam)``. Before: the voxels were shaded for the
    scene's own camera's direction (max |diff| 0.86 against the same camera as the scene's only sensor: the
    other view's highlight); a scene without sensors refused the outside camera. Now: the camera rendered is
    the one shaded for (max |diff| 0), in both scenes, and the scene's own camera again after it."""
    a, b = (0.0, 0.5, 4.0), (3.5, 1.0, -1.5)
    with_a = _scene(PHONG_PRE, {"s0": _camera(a, 16, as_dict=True), "sun": SUN}, cube=_cube())
    alone_b = np.array(mi.render(_scene(PHONG_PRE, {"s0": _camera(b, 16, as_dict=True), "sun": SUN}, cube=_cube()),
                                 spp=1))
    assert np.abs(alone_b).max() > 0.05
    assert np.abs(np.array(mi.render(with_a, sensor=_camera(b, 16), spp=1)) - alone_b).max() < 1e-6
    no_sensor = _scene(PHONG_PRE, {"sun": SUN}, cube=_cube())
    assert np.abs(np.array(mi.render(no_sensor, sensor=_camera(b, 16), spp=1)) - alone_b).max() < 1e-6
    alone_a = np.array(mi.render(_scene(PHONG_PRE, {"s0": _camera(a, 16, as_dict=True), "sun": SUN}, cube=_cube()),
                                 spp=1))
    assert np.abs(np.array(mi.render(with_a, spp=1)) - alone_a).max() < 1e-6


def test_ctrl_c_still_interrupts_after_renders(tmp_path):
    """rcq notes the rendered sensor by overriding ``render()``; Mitsuba's binding then runs twice nested
    (nanobind dispatches its C++ ``render`` back to the override once) and its second SIGINT handler kept
    the first as the 'previous' one: after one render, Ctrl-C only logged "Received interrupt signal" and
    was lost (why the override had been taken out). The test: after two renders (one by index, one with a
    camera object) a SIGINT raises KeyboardInterrupt in the process, as after volpath's renders."""
    code = (
        "import signal, rcq, mitsuba as mi, numpy as np\n"
        "rcq.set_variant('llvm_ad_rgb')\n"
        "from mitsuba import ScalarTransform4f as T\n"
        "cam = {'type': 'perspective', 'film': {'type': 'hdrfilm', 'width': 8, 'height': 8}}\n"
        "s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'raycast'}, 's': cam, 'cube': {'type': 'cube',\n"
        "    'to_world': T().translate([0, 0, 4]), 'bsdf': {'type': 'null'}, 'interior': {'type': 'heterogeneous',\n"
        "    'albedo': 0.0, 'sigma_t': {'type': 'gridvolume', 'data': mi.TensorXf(np.ones((4, 4, 4, 1), 'f')),\n"
        "    'to_world': T().translate([-1, -1, 3]).scale(2)}}}})\n"
        "mi.render(s, spp=1); mi.render(s, sensor=mi.load_dict(cam), spp=1)\n"
        "try:\n"
        "    signal.raise_signal(signal.SIGINT)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert out.stdout.strip() == "interrupted", (out.stdout, out.stderr[-2000:])



def test_alpha_of_a_camera_given_to_mi_render_is_the_volumes_opacity():
    """A user renders a scene whose own camera has an 'rgb' film from a camera of their own with an 'rgba'
    film (``mi.render(scene, sensor=cam)``), to composite the volume over a background. Before: A was 1 in
    every pixel (mean 1.0; the draw of A was skipped since no film *of the scene* keeps alpha); volpath gives
    mean 0.0732. Now: A as for the same camera inside the scene (mean 0.0720 at 64 spp, 0 outside the
    volume), and the scene's own rgb camera still renders 3 channels."""
    scene = _scene({"type": "raycast"}, {"s0": _camera(as_dict=True)})
    out = np.array(mi.render(scene, sensor=_camera(pixel_format="rgba"), spp=64))
    inside = np.array(mi.render(_scene({"type": "raycast"}, {"s0": _camera(pixel_format="rgba", as_dict=True)}),
                                spp=64))
    assert out.shape[-1] == 4
    assert np.array_equal(out[..., 3], inside[..., 3])
    assert out[..., 3].min() == 0.0 and 0.03 < out[..., 3].mean() < 0.15
    volpath = np.array(mi.render(_scene({"type": "volpath"}, {"s0": _camera(as_dict=True)}),
                                 sensor=_camera(pixel_format="rgba"), spp=64))
    assert abs(out[..., 3].mean() - volpath[..., 3].mean()) < 0.01
    assert np.array(mi.render(scene, spp=1)).shape[-1] == 3


def _kernels(render) -> set:
    """The hashes of the JIT kernels that ``render()`` launches (evaluated)."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.eval(render())
        dr.sync_thread()
        return {h["hash"] for h in dr.kernel_history((dr.KernelType.JIT,))}


WINDOW = {"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.9, "tf_alpha": 0.3}


@pytest.mark.parametrize("order", ["post", "preintegrated"])
def test_opacity_unit_distance_is_traversed_validated_and_keeps_the_kernel(order):
    """A user animates the TF's opacity unit (VTK's ScalarOpacityUnitDistance) between frames, as the other
    options: ``params['integrator.opacity_unit_distance'] = 0.5; params.update()``. Before: KeyError
    (mi.traverse had no such key; only set_options reached it). Now: the key exists, the image equals a
    scene loaded with that value (max |diff| 0), the same compiled kernel renders it, and a refused value
    (-1, or any in physical mode) raises XML's OptionError and leaves the option as it was."""
    from tests.conftest import grid_scene

    data = np.random.default_rng(3).uniform(0, 1, (8, 8, 8)).astype(np.float32)
    scene = mi.load_dict(grid_scene(data, integrator={**WINDOW, "order": order}, res=(16, 16)))
    before = _kernels(lambda: mi.render(scene, spp=1)) | _kernels(lambda: mi.render(scene, spp=1))
    params = mi.traverse(scene)
    key = "integrator.opacity_unit_distance"
    assert float(params[key][0]) == 0.0
    assert params.flags(key) & mi.ParamFlags.NonDifferentiable
    params[key] = 0.5
    params.update()
    assert scene.integrator().options.opacity_unit_distance == 0.5
    assert _kernels(lambda: mi.render(scene, spp=1)) <= before  # no kernel that the renders before had not
    other = mi.load_dict(grid_scene(data, integrator={**WINDOW, "order": order, "opacity_unit_distance": 0.5},
                                    res=(16, 16)))
    first = np.array(mi.render(scene, spp=1))
    assert np.abs(first - np.array(mi.render(other, spp=1))).max() == 0.0
    assert np.abs(first - np.array(mi.render(mi.load_dict(grid_scene(data, integrator={**WINDOW, "order": order},
                                                                      res=(16, 16))), spp=1))).max() > 1e-3
    params[key] = -1.0
    with pytest.raises(OptionError, match=r"'opacity_unit_distance' must be 0 \(the voxel length h\) or in "):
        params.update()
    assert scene.integrator().options.opacity_unit_distance == 0.5
    assert float(mi.traverse(scene)[key][0]) == 0.5
    physical = mi.load_dict(grid_scene(data, res=(16, 16)))
    p = mi.traverse(physical)
    p[key] = 2.0
    with pytest.raises(OptionError, match="physical mode"):
        p.update()
    assert physical.integrator().options.opacity_unit_distance == 0.0


def _cause(exc):
    """The innermost exception (mi.render wraps an integrator's error in Dr.Jit's custom-op error)."""
    while exc.__cause__ is not None or exc.__context__ is not None:
        exc = exc.__cause__ or exc.__context__
    return exc


def _two_volumes(integrator, shared=False):
    def cube(x, medium):
        return {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().translate([x, 0, 0]).scale(0.5),
                "interior": medium}

    def medium(x):
        return {"type": "heterogeneous", "albedo": 0.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()),
                            "to_world": T().translate([x - 0.5, -0.5, -0.5])}}
    if shared:  # one medium in two shapes (two cubes would be merged into one mesh by Mitsuba)
        shapes = {"med": {**medium(-0.6), "id": "med"}, "a": cube(-0.6, {"type": "ref", "id": "med"}),
                  "b": {"type": "sphere", "center": [0.6, 0, 0], "radius": 0.4, "bsdf": {"type": "null"},
                        "interior": {"type": "ref", "id": "med"}}}
    else:
        shapes = {"a": cube(-0.6, medium(-0.6)), "b": cube(0.6, medium(0.6))}
    return _scene(integrator, {"s0": _camera(res=16, as_dict=True), "sky": SKY}, **shapes)


# slow tier (session 36): [albedo]; the default run keeps the refusal at the forward render of a gradient two volumes
# cannot have in [tf], and of one without a derivative in [one volume, fixed point]
@pytest.mark.parametrize("case", [pytest.param("albedo", marks=pytest.mark.slow), "tf", "one volume, fixed point"])
def test_a_gradient_the_scene_cannot_have_is_refused_at_the_forward_render(case):
    """A user enables a gradient in a scene with two volumes (on one's albedo, or on the TF's opacities with
    order='preintegrated'; post- and pre-classified, review181 differentiates them: tests/test_review181.py), or on
    a setting without a derivative (a scene whose one medium two shapes hold, and each medium's ``sigma_t.data``
    of several, were refused too until review167, which differentiates them: tests/test_review167.py)
    (``accumulation_bits=12``), and runs ``img = mi.render(scene, params=params); dr.backward(loss(img))``.
    Before: the forward render ran in full (0.34 s for 64^2 x 4 spp) and the OptionError came only at
    dr.backward. Now: mi.render raises it at once, saying what to change; with the gradient disabled the same
    scene renders."""
    tf = {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 0.5"}
    if case == "one volume, fixed point":
        scene = _scene({"type": "raycast", "accumulation_bits": 12}, {"s0": _camera(res=16, as_dict=True),
                                                                       "sky": SKY})
        key, said = "cube.interior_medium.sigma_t.data", "accumulation_bits=0"
    else:
        # (the TF's opacities of two volumes post- or pre-classified are differentiated since review181:
        # pre-integrated stays refused)
        scene = _two_volumes({"type": "raycast", **({**tf, "order": "preintegrated"} if case == "tf" else {})},
                             shared=case == "shared")
        key = "integrator.tf_points_alpha" if case == "tf" else next(
            k for k in mi.traverse(scene).keys() if k.endswith("albedo.value.value"))
        said = "several volumes"
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(Exception) as info:
        mi.render(scene, params=params, spp=1)
    cause = _cause(info.value)
    assert isinstance(cause, OptionError) and said in str(cause), cause
    if said == "several volumes":
        assert "dr.disable_grad" in str(cause) and "one medium per scene" in str(cause), cause
    dr.disable_grad(params[key])
    params.update()
    img = np.array(mi.render(scene, params=params, spp=1))
    assert img.max() == 1.0 and img.min() < 0.9  # the sky, and the volume in front of it


def test_an_empty_grid_given_through_params_update_is_refused_by_name():
    """A script replaces the grid through ``params[...sigma_t.data] = mi.TensorXf(np.ones((0, 5, 6, 1)))``
    (an empty crop of a scan) and renders. Before: a raw Dr.Jit error from rcq's placement probe
    ("UInt.__floordiv__(): ... operands have incompatible sizes! (sizes: 0, 1)"; volpath fails with
    "jit_var(r0): unknown variable!"). Now a SceneError names the parameter and what it must hold; the
    scene renders again once a grid with voxels is given back."""
    from rcq.errors import SceneError

    scene = _scene({"type": "raycast"}, {"s0": _camera(res=8, as_dict=True), "sky": SKY})
    params = mi.traverse(scene)
    key = "cube.interior_medium.sigma_t.data"
    params[key] = mi.TensorXf(np.ones((0, 5, 6, 1), np.float32))
    params.update()
    with pytest.raises(Exception) as info:
        mi.render(scene, spp=1)
    cause = _cause(info.value)
    assert isinstance(cause, SceneError) and "'sigma_t' grid is empty (shape (0, 5, 6, 1))" in str(cause), cause
    params[key] = mi.TensorXf(_blob(8))
    params.update()
    assert np.array(mi.render(scene, spp=1)).min() < 0.9


def test_a_sensor_index_out_of_range_gets_mitsubas_message():
    """``scene.integrator().render(scene, 5)`` on a scene with one sensor. Before (with render() noting the
    sensor): a bare "IndexError: list index out of range". Now Mitsuba's own message, as volpath gives it:
    "Scene::render(): sensor index 5 is out of bounds!"."""
    scene = _scene({"type": "raycast"}, {"s0": _camera(res=8, as_dict=True)})
    with pytest.raises(RuntimeError, match="sensor index 5 is out of bounds"):
        scene.integrator().render(scene, 5)


@pytest.mark.parametrize("base", [{"samples_per_pass": 2}, {"timeout": 60.0}, {"block_size": 16}])
def test_mitsubas_own_sampling_integrator_properties_are_taken(base):
    """A Mitsuba user's integrator dict carries the properties every SamplingIntegrator reads
    (``samples_per_pass``, ``timeout``, ``block_size``: Mitsuba's base classes read them, volpath takes them),
    switched to ``raycast``. Before: refused at load, "raycast: unknown option(s) 'samples_per_pass'". Now
    they are left to Mitsuba's base class: with ``timeout`` or ``block_size`` the image is bit for bit the
    one without; ``samples_per_pass=2`` renders 8 spp in 4 passes (mean within 0.005 of one pass: other
    pixel positions)."""
    def render(extra):
        return np.array(mi.render(_scene({"type": "raycast", **extra}, {"s0": _camera(as_dict=True), "sky": SKY}),
                                  spp=8, seed=3))
    plain, img = render({}), render(base)
    assert img.min() < 0.9
    if "samples_per_pass" in base:
        assert abs(img.mean() - plain.mean()) < 0.005
    else:
        assert np.array_equal(img, plain)


# slow tier (session 37): [0.5]; the default run keeps the sky left out and A the volume's opacity, against volpath,
# in [0.0], and a scattering volume lit by the sky it hides, against volpath (rcq compare's agreement, the sky's
# share of the light measured) in tests/test_review121.py::test_compare_takes_the_scenes_volpath_hide_emitters
@pytest.mark.parametrize("albedo", [0.0, pytest.param(0.5, marks=pytest.mark.slow)])
def test_hide_emitters_as_volpath_takes_it(albedo):
    """A volpath user composites a volume over their own background: ``hide_emitters=True`` and an ``rgba``
    film, then switches the integrator to raycast. Before: refused at load ("'hide_emitters': a path
    tracer's option ... remove it"). Now as volpath (256 spp): the sky is left out of the image (RGB mean 0
    for an absorbing volume, volpath 0; the light the volume scatters alone for albedo 0.5, volpath 0.027)
    and A is the volume's opacity (mean 0.072, volpath 0.0717) where it was 1 everywhere with the sky. The
    sky still lights the volume."""
    cube = _cube()
    cube["interior"]["albedo"] = albedo
    cam = {"s0": _camera(pixel_format="rgba", as_dict=True), "sky": SKY}

    def render(integrator):
        return np.array(mi.render(_scene(integrator, cam, cube=cube), spp=256))
    rc, vp = render({"type": "raycast", "hide_emitters": True}), render({"type": "volpath", "max_depth": 2,
                                                                          "hide_emitters": True})
    shown = render({"type": "raycast"})
    assert shown[..., 3].min() == 1.0 and shown[..., :3].max() == 1.0
    assert abs(rc[..., 3].mean() - vp[..., 3].mean()) < 0.005 and rc[..., 3].min() == 0.0
    if albedo == 0.0:
        assert rc[..., :3].max() == 0.0 and vp[..., :3].max() == 0.0
    else:
        assert 0.01 < rc[..., :3].mean() and abs(rc[..., :3].mean() - vp[..., :3].mean()) < 0.003


def test_tf_arrays_taken_before_set_options_gave_new_points_say_to_traverse_again():
    """``params = mi.traverse(scene)`` on a 3-point linear TF, then ``set_options(tf_points=<4 points>)``, then
    ``params['integrator.tf_points_alpha'] = [0, .1, .2]; params.update()`` (a script that mixes both ways).
    Before: "'tf_points_alpha' must keep the shape (4,) (got (3,)); give a new 'tf_points' to change it",
    which blames the 3 values the user rightly gave for the TF they traversed. Now the OptionError says the
    parameters were taken before set_options changed the TF's points and to call mi.traverse(scene) again;
    the options stay as set_options left them, and a fresh traversal takes 4 values. A wrong count on fresh
    parameters keeps its message."""
    pts3 = "0 0 0 0 0; 0.5 1 1 1 .3; 1 1 1 1 .5"
    scene = _scene({"type": "raycast", "tf": "linear", "tf_points": pts3}, {"s0": _camera(res=8, as_dict=True)})
    params = mi.traverse(scene)
    scene.integrator().set_options(tf_points="0 0 0 0 0; 0.3 1 1 1 .2; 0.6 1 1 1 .3; 1 1 1 1 .5")
    params["integrator.tf_points_alpha"] = mi.Float([0, .1, .2])
    with pytest.raises(OptionError, match=r"taken before set_options.*call mi.traverse\(scene\) again"):
        params.update()
    np.testing.assert_allclose(scene.integrator().options.tf.points[:, 4], [0, .2, .3, .5], atol=1e-7)
    fresh = mi.traverse(scene)
    fresh["integrator.tf_points_alpha"] = mi.Float([0, .1, .2, .4])
    fresh.update()
    np.testing.assert_allclose(scene.integrator().options.tf.points[:, 4], [0, .1, .2, .4], atol=1e-7)
    fresh["integrator.tf_points_alpha"] = mi.Float([0, .1, .2])
    with pytest.raises(OptionError, match=r"must keep the shape \(4,\) \(got \(3,\)\)"):
        fresh.update()
