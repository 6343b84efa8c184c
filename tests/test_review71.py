r"""review71 (issue 17): ``mi.render(scene, params)`` + ``dr.backward`` differentiates the image it rendered.

Before, Mitsuba's render op called ``render_backward`` with ``seed_grad`` (``mi.sample_tea_32(seed, 1)[0]``
unless given): other camera rays than the image's, so the backward pass marched its primal again for
their final state (about one forward render of the 4.4 to 6.2 an MNI data gradient cost) and gave the
gradient of another image (0.1 to 3.7 % off central differences of ``mi.render`` on review23's scene).
Now the render keeps each ray's final compositing state (``C``, ``C_err``, ``T``: 28 bytes a ray, 4 in
physical absorption) on Mitsuba's render op, and the backward pass replays the image's own rays (its seed
and spp) from it: no primal march. The kept state is the primal march's bits (asserted below in every
mode where it is used), so the gradient equals, bit for bit on one thread, today's code run with one seed
(``render_backward(scene, params, dL, sensor, seed=s)``, what ``mi.render`` refuses to ask for).

Where it is not used (and a primal march runs, as before): anything changed between the render and the
backward (a parameter, an option, the sensor); a second backward of a kept graph; the TF's colours and
opacities post-classified (their gradient plan's classification is 1 ulp off the forward's, and their
one pass needs no primal anyway). Mitsuba's decorrelated ``seed_grad`` stays where the caller gives one,
with another ``spp_grad``, with ``primal_rays = False``, and where the image has Monte Carlo noise besides
its pixel samples and jitter (the environment's single scattering: the last test shows why).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
TF = {"tf": "linear", "tf_points": PTS}
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
ENV = [0.5, 0.7, 1.0]
DATA = "cube.interior_medium.sigma_t.data"
KEYS = {"data": DATA, "color": "integrator.tf_points_color", "alpha": "integrator.tf_points_alpha",
        "diffuse": "integrator.diffuse", "shininess": "integrator.shininess"}
SEED = 5
W, H = 10, 8


def _data():
    rng = np.random.default_rng(3)
    data = rng.uniform(0, 1, (9, 10, 12)).astype(np.float32)
    data[:, :4, :] = 0.0  # empty blocks: skipping at work
    data[2, 5, 6] = 0.35  # a sample may sit on a TF control point
    return data


def _scene(integrator, light=False, albedo=0.0, env=True, spp=2, two_sensors=False):
    d = grid_scene(_data(), integrator={"type": "raycast", **integrator}, res=(W, H), env=ENV if env else None,
                   scale=2.0, albedo=albedo,
                   to_world=mi.ScalarTransform4f().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2])
                   .rotate([1, 1, 0], 20))
    d["sensor"]["sampler"]["sample_count"] = spp
    if two_sensors:
        d["cam2"] = {"type": "perspective", "fov": 45,
                     "to_world": mi.ScalarTransform4f().look_at(origin=[0.5, 1, 4], target=[0, 0, 0], up=[0, 1, 0]),
                     "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "gaussian"}},
                     "sampler": {"type": "independent", "sample_count": 3}}
    if light:
        d["sun"] = SUN
    return mi.load_dict(d)


def _counted(scene):
    """The renderer's marches, counted (the forward render's, the backward's primal, its replay)."""
    R = scene.integrator().renderer
    n = [0]
    trace = R.trace

    def counted(*a, **k):
        n[0] += 1
        return trace(*a, **k)

    R.trace = counted
    return n


def _params(scene, kinds):
    params = mi.traverse(scene)
    for k in kinds:
        dr.enable_grad(params[KEYS[k]])
    params.update()
    return params


def _weights(channels=3, seed=1, h=H, w=W):
    return mi.TensorXf(np.random.default_rng(seed).uniform(0, 1, (h, w, channels)).astype(np.float32))


def _grads(params, kinds):
    out = [np.array(dr.grad(params[KEYS[k]]), dtype=np.float64) for k in kinds]
    for k in kinds:
        dr.set_grad(params[KEYS[k]], 0)
    return out


def _through_mi_render(scene, kinds, w, **kw):
    params = _params(scene, kinds)
    img = mi.render(scene, params, **kw)
    dr.backward(dr.sum(img * w, axis=None))
    return _grads(params, kinds)


def _direct(scene, kinds, w, seed, spp=0, sensor=0):
    """Today's code with one seed: the integrator's render_backward called directly (its own primal march)."""
    params = _params(scene, kinds)
    scene.integrator().render_backward(scene, params, w, scene.sensors()[sensor], seed=seed, spp=spp)
    return _grads(params, kinds)


def _equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def _rel(a, b):
    return max(float(np.abs(x - y).max() / np.abs(y).max()) for x, y in zip(a, b, strict=True))


def _tea(seed):
    return int(mi.sample_tea_32(seed, 1)[0])


KEPT = [
    ("physical absorption", {}, ["data"], {}),
    ("physical, jitter, opacity AOV, termination", {"jitter": True, "opacity_aov": True, "termination": 0.2},
     ["data"], {}),
    ("physical, a sun's single scattering", {"jitter": True}, ["data"], {"light": True, "albedo": 0.6, "env": False}),
    ("post data", TF, ["data"], {}),
    ("post data, Phong, jitter, f=0.7", {**TF, "shading": "phong", "jitter": True, "samples_per_voxel": 0.7},
     ["data"], {"light": True}),
    ("post Phong coefficients", {**TF, "shading": "phong"}, ["diffuse", "shininess"], {"light": True}),
    ("pre TF colours and opacities", {**TF, "order": "pre"}, ["color", "alpha"], {}),
    ("pre Goss data", {**TF, "order": "pre", "interpolation": "goss"}, ["data"], {}),
    ("preintegrated data", {**TF, "order": "preintegrated"}, ["data"], {}),
]


@pytest.mark.parametrize("name,integrator,kinds,kw", KEPT, ids=[c[0] for c in KEPT])
def test_mi_render_s_gradient_is_the_rendered_rays_without_a_second_march(one_thread, name, integrator, kinds, kw):
    """``img = mi.render(scene, params, seed=5)``, ``dr.backward(sum(w * img))``: before, the backward pass
    marched the primal again (3 marches with the forward render's) on ``seed_grad``'s rays, and its gradient
    differed from the one of the image's own rays (``render_backward(..., seed=5)``) by 0.17 to 0.76 of its
    largest entry on this 10x8, 2 spp view (measured on the code before); now 2 marches (the render's, the
    replay), the gradient equal to it bit for bit (one thread: the scatter-adds in one order), so the kept
    state is the primal march's bits. Tomorrow's can-fail: a kept state of other bits moves the colour still
    to come (R = C - C_i, 0 at a ray's end only with the same bits) and the entries of the near-opaque tails."""
    ch = 4 if integrator.get("opacity_aov") else 3
    scene = _scene(integrator, **kw)
    n = _counted(scene)
    got = _through_mi_render(scene, kinds, _weights(ch), seed=SEED)
    assert n[0] == 2
    want = _direct(_scene(integrator, **kw), kinds, _weights(ch), SEED)
    assert max(float(np.abs(x).max()) for x in want) > 1e-3
    assert _equal(got, want), _rel(got, want)


def test_the_kept_state_is_what_the_replay_needs_and_goes_with_the_backward(monkeypatch):
    """The render keeps, on Mitsuba's render op, C, C_err (3 floats each) and T per ray (28 bytes a ray: 80
    pixels x 2 spp here, 4480 bytes), equal bit for bit to the primal march of the backward pass's rays
    (the gradient plan's march with the forward's primal plan, as ``VolumeRenderer.backward`` runs it), and
    physical absorption T alone (4 bytes a ray); after ``dr.backward`` the op holds none of it."""
    import rcq.plugins.raycast as rc

    ops = []
    find = rc._render_op

    def noting(frame, method="eval"):
        op = find(frame, method)
        if op is not None and method == "eval":
            ops.append(op)
        return op

    monkeypatch.setattr(rc, "_render_op", noting)
    for integrator, kinds, floats in ((TF, ["data"], 7), ({}, ["data"], 1)):
        scene = _scene(integrator)
        params = _params(scene, kinds)
        img = mi.render(scene, params, seed=SEED)
        op = ops[-1]
        _, _, state = op._rcq_final
        kept = [v for k, v in state.items() if v is not None and k != "intervals"]  # (review87's pieces aside)
        assert sum(dr.width(v) * (3 if isinstance(v, mi.Color3f) else 1) for v in kept) == floats * W * H * 2
        integ, R = scene.integrator(), scene.integrator().renderer
        with dr.suspend_grad():
            _, sampler, _, ray, _, _ = integ._rays(scene, scene.sensors()[0], SEED, 0)
            inputs = R.gradient_inputs(scene)
            plan = R._forward_primal(scene, inputs) or R.gradient_plan(scene, inputs)
            keep = {}
            _, T, _, _ = R.trace(scene, ray, mi.Bool(True), sampler.clone(), plan=plan, keep=keep)
            assert np.array_equal(np.array(state["T"]), np.array(T))
            if floats == 7:
                assert np.array_equal(np.array(state["C"]), np.array(keep["acc"].C))
                assert np.array_equal(np.array(state["C_err"]), np.array(keep["acc"].C_err))
                assert np.abs(np.array(state["C_err"])).max() > 0  # compensations there to keep
        dr.backward(dr.sum(img, axis=None))
        assert not hasattr(op, "_rcq_final")


def test_two_renders_then_one_backward_of_both(one_thread):
    """Two images (sensor 0 at seed 5, 2 spp; the perspective sensor 1 with a gaussian filter at seed 6, 3 spp),
    then one ``dr.backward`` of a loss of both: each op replays its own rays from its own kept state (4
    marches: two renders, two replays; 6 before), and the gradient is the sum of the two images' own
    gradients (render_backward at seed 5 on sensor 0 and at seed 6 on sensor 1) to 1e-6 of its largest
    entry (0.25 before: seed_grad's rays)."""
    scene = _scene(TF, two_sensors=True)
    n = _counted(scene)
    params = _params(scene, ["data"])
    a = mi.render(scene, params, seed=SEED)
    b = mi.render(scene, params, sensor=1, seed=6)
    dr.backward(dr.sum(a * _weights(seed=1), axis=None) + dr.sum(b * _weights(seed=2), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 4
    s2 = _scene(TF, two_sensors=True)
    want = [x + y for x, y in zip(_direct(s2, ["data"], _weights(seed=1), SEED),
                                  _direct(s2, ["data"], _weights(seed=2), 6, sensor=1), strict=True)]
    assert _rel(got, want) <= 1e-6


def _new_data(params, f):
    new = mi.TensorXf(f(np.asarray(params[DATA])))
    dr.enable_grad(new)  # as an optimiser's step leaves it: attached
    params[DATA] = new


def _change_data(scene, params):
    _new_data(params, lambda a: a * 0.7 + 0.1)
    params.update()


def _change_in_place(scene, params):
    t = params[DATA]
    with dr.suspend_grad():
        t[4, 6, 5, 0] = 0.9  # an in-place write into the traversed tensor (no new Python object), no update()
    dr.enable_grad(t)


def _change_assigned(scene, params):
    _new_data(params, lambda a: a + 0.05)  # assigned, params.update() not called


def _change_scale(scene, params):
    params["cube.interior_medium.scale"] = 1.5
    params.update()


def _change_option(scene, params):
    scene.integrator().set_options(samples_per_voxel=1.5)


def _change_tf(scene, params):
    params["integrator.tf_points_alpha"] = mi.Float([0.1, 0.6, 0.3, 0.8])
    params.update()


def _change_sensor(scene, params):
    params["sensor.to_world"] = mi.ScalarTransform4f().look_at(
        origin=[0.3, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ mi.ScalarTransform4f().scale([0.5, 0.5, 1])
    params.update()


CHANGES = [("data, params.update()", TF, _change_data), ("data in place", {}, _change_in_place),
           ("data assigned, no update", {}, _change_assigned), ("scale", {}, _change_scale),
           ("set_options", TF, _change_option), ("the TF through params", TF, _change_tf),
           ("the sensor moved", {}, _change_sensor)]
# (the sensor's sampler count changed after a render without spp was here: since review91 the backward makes the
# image's own rays, its count noted at the render, and replays the kept state: tests/test_review83.py)


@pytest.mark.parametrize("name,integrator,change", CHANGES, ids=[c[0] for c in CHANGES])
def test_a_change_between_the_render_and_the_backward_marches_again(one_thread, name, integrator, change):
    """``img = mi.render(scene, params, seed=5)``, then a change to what the image depends on, then
    ``dr.backward``: the kept state (of the old values, or of the old rays) is not used, the backward
    marches its primal (3 marches in all), and the gradient is today's code's at the new state with the
    image's seed (render_backward at seed 5 after the same change), bit for bit. Replaying the old state
    instead gives another gradient (measured with the key's comparison taken out: 4e-3 (in place) to 0.40
    (scale) of the largest entry apart)."""
    grads = []
    for direct in (False, True):
        scene = _scene(integrator)
        n = _counted(scene)
        params = _params(scene, ["data"])
        if direct:
            change(scene, params)
            grads.append(_direct(scene, ["data"], _weights(), SEED))
        else:
            img = mi.render(scene, params, seed=SEED)
            change(scene, params)
            dr.backward(dr.sum(img * _weights(), axis=None))
            grads.append(_grads(params, ["data"]))
            assert n[0] == 3
    assert max(float(np.abs(x).max()) for x in grads[1]) > 1e-3
    assert _equal(grads[0], grads[1]), _rel(grads[0], grads[1])


def test_an_unchanged_params_update_keeps_the_state(one_thread):
    """``params.update()`` with nothing changed between the render and the backward (the JIT variables the
    same): the kept state is used (2 marches), the gradient that of the image's rays bit for bit."""
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])
    img = mi.render(scene, params, seed=SEED)
    params.update()
    dr.backward(dr.sum(img * _weights(), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 2
    assert _equal(got, _direct(_scene(TF), ["data"], _weights(), SEED))


def test_a_second_backward_of_a_kept_graph_gives_the_same_gradient(one_thread):
    """``dr.backward(loss, flags=dr.ADFlag.ClearNone)``, then ``dr.backward(loss)``: the first uses the kept state
    (dropped then), the second marches the primal of the same rays (the image's seed; 2 marches more). Dr.Jit
    hands the second the image's adjoint 3 w (the kept graph's nodes hold the first's w and add the second
    loss adjoint's 2 w: measured), so its gradient is 3 times the first's, to 1e-6 (the adjoint's rounding);
    on seed_grad's rays it would be another gradient (0.2 apart, first test)."""
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])
    loss = dr.sum(mi.render(scene, params, seed=SEED) * _weights(), axis=None)
    dr.backward(loss, flags=dr.ADFlag.ClearNone)
    first = _grads(params, ["data"])
    assert n[0] == 2
    dr.backward(loss)
    second = _grads(params, ["data"])
    assert n[0] == 4
    assert _rel([3 * x for x in first], second) <= 1e-6


@pytest.mark.parametrize("how", ["seed_grad", "spp_grad", "primal_rays=False", "samples_per_pass"])
def test_mitsubas_decorrelated_gradient_on_request(one_thread, how):
    """A ``seed_grad`` of one's own, another ``spp_grad``, ``integrator.primal_rays = False``, or an integrator
    whose ``samples_per_pass`` splits the render in passes: Mitsuba's gradient as before (render_backward at
    ``seed_grad``, the default one ``mi.sample_tea_32(seed, 1)[0]``, with ``spp_grad``), its primal marched
    (3 marches; samples_per_pass=1 at 2 spp: 4), bit for bit."""
    integrator = {**TF, "samples_per_pass": 1} if how == "samples_per_pass" else TF
    scene = _scene(integrator)
    n = _counted(scene)
    kw, seed, spp = {"seed": SEED}, _tea(SEED), 0
    if how == "seed_grad":
        kw["seed_grad"], seed = 9, 9
    elif how == "spp_grad":
        kw["spp_grad"], spp = 3, 3
    elif how == "primal_rays=False":
        scene.integrator().primal_rays = False
    got = _through_mi_render(scene, ["data"], _weights(), **kw)
    assert n[0] == (4 if how == "samples_per_pass" else 3)
    assert _equal(got, _direct(_scene(integrator), ["data"], _weights(), seed, spp=spp))


def test_post_classified_tf_points_take_the_image_s_rays_in_one_pass(one_thread):
    """The TF's colours and opacities, post-classified: the forward's final state is not the gradient plan's
    bits (its classification evaluated from the traversed float32 arrays: 1 ulp apart on some rays,
    asserted), so none is kept (``keeps_final`` false); the one pass runs as before (2 marches with the
    render) on the image's own rays: equal bit for bit to render_backward at seed 5 (before: at seed_grad's,
    0.17 apart)."""
    scene = _scene(TF)
    R = scene.integrator().renderer
    params = _params(scene, ["color", "alpha"])
    assert not R.keeps_final(scene)
    rng = np.random.default_rng(4)
    o = rng.normal(size=(300, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (300, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    with dr.suspend_grad():
        C_fwd = np.array(R.trace(scene, ray, mi.Bool(True))[0])
        C_grad = np.array(R.trace(scene, ray, mi.Bool(True), plan=R.gradient_plan(scene))[0])
    assert not np.array_equal(C_fwd, C_grad) and np.abs(C_fwd - C_grad).max() < 1e-6
    del params
    scene = _scene(TF)
    n = _counted(scene)
    got = _through_mi_render(scene, ["color", "alpha"], _weights(), seed=SEED)
    assert n[0] == 2
    assert _equal(got, _direct(_scene(TF), ["color", "alpha"], _weights(), SEED))


def test_forward_mode_through_mi_render_is_the_rendered_image_s_derivative(one_thread):
    """``dr.set_grad(data, v)``, ``img = mi.render(scene, params, seed=5)``, ``dr.forward_to(img)``: the
    derivative image is the integrator's render_forward at seed 5 (the image's rays), bit for bit (before: at
    seed_grad's), so forward and reverse mode through mi.render stay adjoint to each other
    (tests/test_gradients.py) with reverse mode on the image's rays."""
    out = []
    for direct in (False, True):
        scene = _scene(TF)
        params = _params(scene, ["data"])
        v = np.random.default_rng(7).normal(size=params[DATA].shape).astype(np.float32)
        dr.set_grad(params[DATA], mi.TensorXf(v))
        if direct:
            out.append(np.array(scene.integrator().render_forward(scene, params, scene.sensors()[0], seed=SEED)))
        else:
            img = mi.render(scene, params, seed=SEED)
            dr.forward_to(img)
            out.append(np.array(dr.grad(img)))
    assert np.abs(out[1]).max() > 1e-3
    assert np.array_equal(out[0], out[1])


def test_central_differences_of_mi_render_itself_agree():
    """Review23's user checked the TF opacities' gradient of their scene (jitter, 2 spp, a box filter)
    against central differences of ``mi.render`` at seed 5: 0.1 to 3.7 % apart before (the gradient was of
    seed_grad's rays); now mi.render's own gradient is of the image's rays, and they agree on the three
    largest entries to 1e-3 (the measured gap is the central differences' truncation)."""
    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:12, 0:14, 0:16]
    g = (0.3 + 0.7 * np.exp(-((x - 8) ** 2 + (y - 7) ** 2 + (z - 6) ** 2) / 20.0)).astype(np.float32)
    pts = "; ".join(f"{v} {0.3 + 0.5 * v} {0.8 - 0.3 * v} 0.5 {0.02 + 0.3 * v * v}" for v in np.linspace(0, 1, 40))
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "samples_per_voxel": 1.5, "jitter": True, "tf": "linear", "tf_points": pts},
        "ball": {"type": "sphere", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "sigma_t": {
                     "type": "gridvolume", "data": mi.TensorXf(g[..., None]),
                     "to_world": T().rotate([1, 1, 0], 25).scale([1.6, 1.3, 1.1]).translate(-0.5)}}},
        "emitter": {"type": "constant"},
        "cam": {"type": "perspective", "fov": 40, "film": {"type": "hdrfilm", "width": 24, "height": 20,
                                                           "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 2},
                "to_world": T().look_at(origin=[0, 0.5, 4], target=[0, 0, 0], up=[0, 1, 0])}})
    w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (20, 24, 3)).astype(np.float32))
    key = "integrator.tf_points_alpha"
    params = mi.traverse(scene)
    a0 = np.array(params[key], dtype=np.float64)
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.sum(mi.render(scene, params, seed=5) * w, axis=None))
    ad = np.array(dr.grad(params[key]), dtype=np.float64)
    dr.disable_grad(params[key])

    def loss(a):
        params[key] = mi.Float(np.asarray(a, np.float32))
        params.update()
        with dr.suspend_grad():
            return float(np.sum(np.array(mi.render(scene, seed=5), dtype=np.float64) * np.array(w)))

    h = 3e-3
    for j in np.argsort(-np.abs(ad))[:3]:
        up, down = a0.copy(), a0.copy()
        up[j] += h
        down[j] -= h
        fd = (loss(up) - loss(down)) / (2 * h)
        assert abs(fd - ad[j]) <= 1e-3 * abs(fd), (j, fd, ad[j])


def test_the_environment_s_single_scattering_keeps_mitsubas_decorrelated_seed(one_thread):
    r"""Physical mode, albedo 0.8, the environment's single scattering (directions drawn per sample: Monte
    Carlo noise besides the pixel samples and jitter). For :math:`\mathcal{L} = \sum (I - t)^2` the gradient
    of the rendered image, :math:`2\sum(\hat I_s - t)\,\partial\hat I_s`, has the expectation
    :math:`2\sum (I - t)\,\partial I + 2\sum \mathrm{Cov}(\hat I, \partial\hat I)`; from an independent seed
    :math:`s'` (Mitsuba's ``seed_grad``), :math:`2\sum(\hat I_s - t)\,\partial\hat I_{s'}` has the unbiased
    :math:`2\sum (I - t)\,\partial I`. So ``mi.render`` keeps Mitsuba's seed_grad here: before and now its
    gradient is render_backward at ``mi.sample_tea_32(5, 1)[0]`` (3 marches) and no state is kept. (The
    covariance is small on this view: over 24 seeds the two estimators' mean difference in the sum of the
    gradient's entries was 0.16 with a standard error of 0.40, measured once: the choice is the safe one,
    not a measured necessity.)"""
    scene = _scene({"env_samples": 1}, albedo=0.8, spp=1)
    R = scene.integrator().renderer
    _params(scene, ["data"])
    assert R.random_beyond_pixels(scene) and not R.keeps_final(scene)
    scene = _scene({"env_samples": 1}, albedo=0.8, spp=1)
    n = _counted(scene)
    got = _through_mi_render(scene, ["data"], _weights(), seed=SEED)
    assert n[0] == 3
    want = _direct(_scene({"env_samples": 1}, albedo=0.8, spp=1), ["data"], _weights(), _tea(SEED))
    assert max(float(np.abs(x).max()) for x in want) > 1e-3
    assert _equal(got, want), _rel(got, want)
