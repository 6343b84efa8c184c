r"""review304 (issue 17): gradients of a scene with opaque surfaces in the camera's view.

A DiffDVR user fitting a TF (or the grid's data) put a floor under the medium, lit by a point light, as Mitsuba's
tutorials and DiffDVR's figures have one, and a small wall in front of part of the medium. ``mi.render`` drew them
(review272), but ``dr.backward`` raised "gradients of a scene with opaque surfaces drawn are not supported (the
option surfaces="lit" ...)", and so did a scene whose only surface in view was an area lamp behind the medium,
though a lamp's radiance does not depend on the medium. Now (:data:`rcq.renderer.SURFACE_GRADIENTS`), in TF modes,
the camera ray's march ends at the surface and its pixel is :math:`L = C + T_{end} L_{surface}`: the surfaces'
light crosses no medium there (``_surface_light``), so it is a constant of every parameter, and the adjoints take
it as each ray's light behind the medium (the environment's place), from the render's own sampler draws. Physical
mode stays refused, with a message naming the case: its surfaces' shadow rays cross the medium.

**The reference: central differences of the render itself** (the same seed), not of the float64 twin. A surface's
light is a Monte Carlo estimate (one emitter and one BSDF sample per camera sample, as Mitsuba's ``direct``); the
render with the same seed draws the same samples, so its central difference is the derivative of the very estimate
differentiated, and a backward pass that took another estimate (other draws, or the environment's light where the
surface's belongs: the code before review304 in the one pass and the kept state) is detected. The loss is
:math:`\sum w\cdot\text{image}` (w uniform in [0, 1] per pixel and channel), its derivative along a random direction
v of the parameter (every entry at once), reverse (:math:`\langle\nabla, v\rangle`) and forward mode
(:math:`\langle w, \partial_v \text{image}\rangle`).

Tolerance, 1e-3 of the central difference: a float32 render's loss (about 30, 256 pixels) is rounded to a few ulp
of each pixel; over 2h (h = 1e-3) that is about :math:`6\cdot10^{-8}\cdot 30/10^{-3} \approx 2\cdot10^{-3}`
absolute at worst if every pixel's rounding added up, 1e-3 of the smallest derivative here (2.5) once they are
uncorrelated (the sum of 768 roundings: :math:`\sqrt{768}` of one, not 768); the TF is piecewise linear and Phong
has :math:`\max(0, n\cdot L)`: a stencil across a kink measures neither slope, which shrinks with h (Phong's data at
h = 1e-3 was 0.8 off, at 1e-4 1.5e-4; the jittered data 2.3e-3 off at 1e-3, 1.0e-4 at 1e-4, and 1.6e-3 at 1e-3 with
``surfaces="none"`` too: both take h = 1e-4). Measured (load 10 to 15): at most 2.1e-4 (the pre-integrated data),
else 7.8e-5 or less; the deliberate breaks are 0.12 to 0.19 off (:func:`test_a_wrong_light_behind_the_medium_is_
detected`).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as renderer_module
from rcq.errors import OptionError
from tests.conftest import grid_scene

T = mi.ScalarTransform4f
PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
KEYS = {"color": "integrator.tf_points_color", "alpha": "integrator.tf_points_alpha",
        "data": "cube.interior_medium.sigma_t.data"}
TOL = 1e-3
MODES = {"post": {}, "pre": {"order": "pre"}, "phong": {"shading": "phong"},
         "preintegrated": {"order": "preintegrated"}, "jitter": {"jitter": True}}


def _data():
    """10^3 values in (0.1, 0.9): a smooth blob, a little noise, and a plateau of exactly 0.5 (ties between
    voxels: its samples interpolate equal corners)."""
    rng = np.random.default_rng(5)
    z, y, x = np.mgrid[0:10, 0:10, 0:10] / 9.0 - 0.5
    d = 0.15 + 0.7 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.1) + 0.05 * rng.uniform(-1, 1, (10, 10, 10))
    d[2:4, 2:5, 5:7] = 0.5
    return d.astype(np.float32)


def _two_volumes(data, **kw):
    """:func:`grid_scene` with two half-size cubes side by side (x = -0.6 and 0.6), the second's data mirrored."""
    d = grid_scene(data, to_world=T().translate([-0.6, 0, 0]).scale(0.5), **kw)
    d["cube2"] = grid_scene(data[::-1].copy(), to_world=T().translate([0.6, 0, 0]).scale(0.5))["cube"]
    return d


def _scene(integrator: dict, kind: str = "floor", res: int = 16):
    """The grid's cube [-1, 1]^3 seen from above and in front (perspective, 16 x 16, one sample a pixel), a dark
    sky (0.05, 0.05, 0.1). ``floor``: a diffuse floor (reflectance 0.8) at y = -1.2 seen behind and beside the
    medium, lit by a point light above, and a small diffuse wall (reflectance 0.3) between the camera and part of
    the medium (about 1/20 of the view); ``lamp``: an area lamp (a 2.4 x 2.4 rectangle, radiance (2, 1.5, 1)) behind
    the medium, the only surface; ``two``: the floor's scene with two media (:func:`_two_volumes`)."""
    sensor = {"type": "perspective", "fov": 50.0,
              "to_world": T().look_at(origin=[0.9, 1.8, 4.4], target=[0, -0.4, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = (_two_volumes if kind == "two" else grid_scene)(_data(), integrator={"type": "raycast", **integrator},
                                                         sensor=sensor, env=[0.05, 0.05, 0.1])
    if kind in ("floor", "two"):
        d["floor"] = {"type": "rectangle", "to_world": T().translate([0, -1.2, 0]).rotate([1, 0, 0], -90).scale(4),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}}}
        d["lamp"] = {"type": "point", "position": [0.5, 3, 0.5], "intensity": {"type": "rgb", "value": [20, 16, 12]}}
        d["wall"] = {"type": "rectangle", "to_world": T().translate([0.5, 0.3, 1.6]).scale(0.35),
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.3}}}
    else:
        d["panel"] = {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(1.2),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [2, 1.5, 1]}}}
    return mi.load_dict(d)


def _derivatives(integrator: dict, key: str, kind: str = "floor", h: float = 1e-3, seed: int = 2, renderer=None):
    """``(fd, reverse, forward)``: the loss's derivative along a random direction v of ``key``, by central
    differences of the render (the same seed), by ``dr.backward`` and by ``dr.forward_to``. ``renderer``: the
    renderer's attributes set before (a dict)."""
    scene = _scene(integrator, kind)
    for name, value in (renderer or {}).items():
        setattr(scene.integrator().renderer, name, value)
    params = mi.traverse(scene)
    x0 = np.array(params[key], np.float64)
    rng = np.random.default_rng(7)
    v = rng.uniform(-1, 1, x0.shape)
    w = rng.uniform(0, 1, (16, 16, 3))
    kind_of = type(params[key])

    def loss(x):
        params[key] = kind_of(x.astype(np.float32))
        params.update()
        return float(np.sum(w * np.array(mi.render(scene, spp=1, seed=seed), np.float64)))

    fd = (loss(x0 + h * v) - loss(x0 - h * v)) / (2 * h)
    params[key] = kind_of(x0.astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=1, seed=seed)
    dr.backward(dr.sum(img * mi.TensorXf(w.astype(np.float32)), axis=None))
    reverse = float(np.sum(np.array(dr.grad(params[key]), np.float64) * v))
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], kind_of(v.astype(np.float32)))
    img = mi.render(scene, params, spp=1, seed=seed)
    dr.forward_to(img)
    forward = float(np.sum(w * np.array(dr.grad(img), np.float64)))
    return fd, reverse, forward


# slow tier (session 34): the default run keeps each mode and each parameter once here (post: colours, pre and
# preintegrated: opacities, phong and jitter: the data at their h of 1e-4), reverse and forward mode against the
# render's central difference with the floor and wall in view
_KEPT_304 = {("post", "color"), ("pre", "alpha"), ("preintegrated", "alpha"), ("phong", "data"), ("jitter", "data")}


@pytest.mark.parametrize("mode,param", [pytest.param(m, p, id=f"{m}-{p}",
                                                     marks=() if (m, p) in _KEPT_304 else pytest.mark.slow)
                                        for m in sorted(MODES) for p in sorted(KEYS)])
def test_a_floor_and_a_wall_in_view_match_central_differences_of_the_render(mode, param):
    """The floor behind and beside the medium, the wall in front of part of it: reverse and forward mode of the TF
    points' colours and opacities and of the grid's data (post- and pre-classified, Phong) within 1e-3 of the
    render's central difference (module docstring). Before: OptionError "gradients of a scene with opaque surfaces
    drawn are not supported" for each."""
    integrator = {"tf": "linear", "tf_points": PTS, **MODES[mode]}
    h = 1e-4 if mode in ("phong", "jitter") and param == "data" else 1e-3  # (their kinks: module docstring)
    fd, rev, fwd = _derivatives(integrator, KEYS[param], h=h)
    print(f"{mode} {param}: fd {fd:+.6f} reverse {rev:+.6f} forward {fwd:+.6f}")
    assert abs(fd) > 1.0  # a derivative to compare
    assert abs(rev - fd) <= TOL * abs(fd) and abs(fwd - fd) <= TOL * abs(fd)


# slow tier (session 35): the default run keeps the lamp alone differentiated in [color] (the opacities and the
# data against the render's central difference: test_a_floor_and_a_wall_in_view_match_central_differences_of_the_render)
@pytest.mark.parametrize("param", [p if p == "color" else pytest.param(p, marks=pytest.mark.slow)
                                   for p in sorted(KEYS)])
def test_a_lamp_alone_behind_the_medium_is_differentiated(param):
    """The scene's only surface is an area lamp behind the medium (post-classified): refused before as any surface
    (``seen_by_camera`` counted the lamp), now differentiated, within 1e-3 of the render's central difference."""
    fd, rev, fwd = _derivatives({"tf": "linear", "tf_points": PTS}, KEYS[param], kind="lamp")
    print(f"lamp {param}: fd {fd:+.6f} reverse {rev:+.6f} forward {fwd:+.6f}")
    assert abs(fd) > 1.0
    assert abs(rev - fd) <= TOL * abs(fd) and abs(fwd - fd) <= TOL * abs(fd)


# slow tier (session 36): [data]; the default run keeps the backward pass's own primal in [alpha], and the data's
# gradient through a primal march of its own (two media's _media_backward) in ::test_two_volumes_with_the_floor_in_view
@pytest.mark.parametrize("param", ["alpha", pytest.param("data", marks=pytest.mark.slow)])
def test_the_backward_passs_own_primal(param):
    """No kept state of the render (``keep_final`` off) and no one pass (``tf_one_pass`` off): the backward pass
    marches a primal of its own, whose trace gives the surfaces' light (the tests above take the one pass and the
    kept state): within 1e-3 of the render's central difference."""
    fd, rev, fwd = _derivatives({"tf": "linear", "tf_points": PTS}, KEYS[param],
                                renderer={"keep_final": False, "tf_one_pass": False})
    print(f"own primal {param}: fd {fd:+.6f} reverse {rev:+.6f} forward {fwd:+.6f}")
    assert abs(fd) > 1.0
    assert abs(rev - fd) <= TOL * abs(fd) and abs(fwd - fd) <= TOL * abs(fd)


def test_the_replay_without_the_surfaces_light_gives_the_same_bits(monkeypatch, one_thread):
    """:data:`rcq.renderer.SURFACE_LIGHT_ONCE` (the replay's trace leaves the surfaces' light out: its adjoint's
    light behind came with dT, and those draws are the last before the march) and :data:`rcq.renderer.SURFACE_KEPT`
    (the render keeps the light behind and the stop, the replay searches no surface) on and off: the same gradient
    bits of the TF's opacities (the one pass) and the data (the kept state's replay).

    review315: on one thread (``one_thread``): each gradient is a scatter-add of the 256 rays' terms into the TF's
    points and the 10^3 grid's voxels, summed in the order the threads took the kernel's blocks; under
    ``RCQ_TEST_THREADS=16`` the data's gradients of the two differed in 1 of 4 runs (the TF's agreed). On one
    thread each kernel is one block, one order every run, and the bits show that the switches change no
    arithmetic."""
    grads = {}
    for once, kept in ((True, True), (False, False)):
        monkeypatch.setattr(renderer_module, "SURFACE_LIGHT_ONCE", once)
        monkeypatch.setattr(renderer_module, "SURFACE_KEPT", kept)
        for param in ("alpha", "data"):
            scene = _scene({"tf": "linear", "tf_points": PTS})
            params = mi.traverse(scene)
            dr.enable_grad(params[KEYS[param]])
            params.update()
            img = mi.render(scene, params, spp=1, seed=2)
            dr.backward(dr.sum(img * img, axis=None))
            grads[(once, param)] = np.array(dr.grad(params[KEYS[param]]))
    for param in ("alpha", "data"):
        assert np.abs(grads[(True, param)]).max() > 0.1
        assert np.array_equal(grads[(True, param)], grads[(False, param)])
    # (and SURFACE_KEPT's state is there: the render of a data gradient keeps the stop and the light behind)
    monkeypatch.setattr(renderer_module, "SURFACE_KEPT", True)
    scene = _scene({"tf": "linear", "tf_points": PTS})
    params = mi.traverse(scene)
    dr.enable_grad(params[KEYS["data"]])
    params.update()
    mi.render(scene, params, spp=1, seed=2)
    R = scene.integrator().renderer
    final = {}
    R.sample(scene, mi.Ray3f(mi.Point3f(0.9, 1.8, 4.4), dr.normalize(mi.Vector3f(-0.9, -2.2, -4.4))), True,
             mi.load_dict({"type": "independent"}), final=final)
    assert {"stop", "L_env"} <= set(final) and np.isfinite(np.array(final["stop"])).all()


# slow tier (session 35): the default run keeps two media's backward pass (its own primal, then the replay) with
# the floor and the wall in view in [data] (the TF's opacities with the floor in view, one medium:
# test_a_floor_and_a_wall_in_view_match_central_differences_of_the_render)
@pytest.mark.parametrize("param", [pytest.param("alpha", marks=pytest.mark.slow), "data"])
def test_two_volumes_with_the_floor_in_view(param):
    """Two media (``_media_backward``: a primal march of its own, then the replay) with the floor and the wall in
    view: the TF's opacities and the second medium's data within 1e-3 of the render's central difference (measured
    4e-6 and 2.9e-5)."""
    key = KEYS[param] if param != "data" else "cube2.interior_medium.sigma_t.data"
    fd, rev, fwd = _derivatives({"tf": "linear", "tf_points": PTS}, key, kind="two")
    print(f"two volumes {param}: fd {fd:+.6f} reverse {rev:+.6f} forward {fwd:+.6f}")
    assert abs(fd) > 1.0
    assert abs(rev - fd) <= TOL * abs(fd) and abs(fwd - fd) <= TOL * abs(fd)


# slow tier (session 35): the default run keeps each wrong light detected once, the environment's alone in the one
# pass in [alpha-environment_alone] and other draws in the kept state's replay in [data-other_draws]
@pytest.mark.parametrize("param,which", [pytest.param(p, w, id=f"{p}-{w}", marks=() if (p, w) in (
    ("alpha", "environment_alone"), ("data", "other_draws")) else pytest.mark.slow)
    for p in ("alpha", "data") for w in ("environment_alone", "other_draws")])
def test_a_wrong_light_behind_the_medium_is_detected(monkeypatch, param, which):
    """The can-fail of the tests above: the backward pass's light behind the medium taken as the code before took it
    in the one pass (the TF's opacities) and from a kept state (the data), the environment's alone where a surface's
    belongs, or the surface's from other sampler draws than the render's: reverse mode 0.12 to 0.19 off the central
    difference (measured), over 100 times the tolerance; forward mode (no such pass) unchanged."""
    key = KEYS[param]
    integrator = {"tf": "linear", "tf_points": PTS}
    R = renderer_module.VolumeRenderer

    def environment_alone(self, scene, ray, sampler, plan):
        return self._environment_radiance(scene, ray, mi.Bool(True)), None

    def other_draws(self, scene, ray, sampler, plan):
        s = sampler.clone()
        s.next_1d()
        _, L_env, _, _, stop = self._trace_start(scene, ray, mi.Bool(True), s, plan)
        return L_env, stop

    # (the kept state's light behind, SURFACE_KEPT, is the render's own: off, the data's replay takes _behind_light's)
    monkeypatch.setattr(renderer_module, "SURFACE_KEPT", False)
    for wrong in {"environment_alone": (environment_alone,), "other_draws": (other_draws,)}[which]:
        monkeypatch.setattr(R, "_behind_light", wrong)
        fd, rev, fwd = _derivatives(integrator, key)
        print(f"{wrong.__name__} {param}: fd {fd:+.6f} reverse {rev:+.6f} forward {fwd:+.6f}")
        assert abs(rev - fd) > 0.05 * abs(fd)
        assert abs(fwd - fd) <= TOL * abs(fd)


def _refusal(scene, key):
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(Exception) as e:  # (mi.render's custom op raises it as its RuntimeError's cause)
        img = mi.render(scene, params, spp=1)
        dr.backward(dr.mean(img, axis=None))
    err = e.value
    while not isinstance(err, OptionError) and err.__cause__ is not None:
        err = err.__cause__
    assert isinstance(err, OptionError), e.value
    return str(err)


def test_the_switch_off_refuses_as_before(monkeypatch):
    """:data:`rcq.renderer.SURFACE_GRADIENTS` False: the TF's gradient with the floor in view refused with the
    message before review304, naming the surfaces and ``surfaces="none"``."""
    monkeypatch.setattr(renderer_module, "SURFACE_GRADIENTS", False)
    msg = _refusal(_scene({"tf": "linear", "tf_points": PTS}), KEYS["alpha"])
    assert msg.startswith("gradients of a scene with opaque surfaces drawn are not supported"), msg
    assert "'floor'" in msg and "'wall'" in msg and 'surfaces="none"' in msg


@pytest.mark.parametrize("kind", ["floor", "lamp"])
def test_physical_mode_is_refused_naming_the_case(kind):
    """Physical mode (no TF) with the floor, or the lamp alone (it reflects the sky, whose shadow rays cross the
    medium), in view: refused, the message naming physical mode, the shadow rays through the medium and the two ways
    out (surfaces="none", a TF)."""
    msg = _refusal(_scene({}, kind), KEYS["data"])
    assert "physical mode" in msg and "shadow rays through the medium" in msg, msg
    assert 'surfaces="none"' in msg and "tf=" in msg, msg


@pytest.mark.parametrize("integrator", [pytest.param({"tf": "linear", "tf_points": PTS}, marks=pytest.mark.slow),
                                        {"tf": "linear", "tf_points": PTS, "order": "pre", "jitter": True},
                                        {}], ids=["post", "pre_jitter", "physical"])
# slow tier (session 35): the default run keeps the switch's equal bits with the floor and the wall in view in
# [floor-pre_jitter] and [floor-physical] (post's plain march: pre_jitter's less the jitter and the pre-classification;
# the lamp's scene: its surfaces' light the same code, _surface_light)
@pytest.mark.parametrize("kind", ["floor", pytest.param("lamp", marks=pytest.mark.slow)])
def test_the_image_is_the_same_bits_with_the_switch_on_and_off(monkeypatch, integrator, kind, one_thread):
    """The render (3 samples a pixel: the surfaces' light, the jitter) is the same bits with
    :data:`rcq.renderer.SURFACE_GRADIENTS` on and off (the surfaces' light detached in TF modes, the trace's start
    moved into ``_trace_start``: checked against main's code before review304 too, 24^2, post, pre, Phong with
    jitter and physical, equal bits); the floor's pixels are lit (a test that sees the surfaces).

    review315: on one thread (``one_thread``): a pixel's 3 samples are summed by ``ImageBlock.put``'s scatter-add
    in the order the threads took the kernel's blocks; under ``RCQ_TEST_THREADS=3`` the floor's post, pre_jitter
    and physical images differed in 1 of 2 runs (none in 3 at 16, 1 at 2). One thread, one order: the bits show the
    switch changes no arithmetic."""
    imgs = []
    for on in (True, False):
        monkeypatch.setattr(renderer_module, "SURFACE_GRADIENTS", on)
        imgs.append(np.array(mi.render(_scene(integrator, kind), spp=3, seed=4)))
    assert np.array_equal(imgs[0], imgs[1])
    assert imgs[0].max() > 0.3
