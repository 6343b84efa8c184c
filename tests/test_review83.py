r"""review83: a second look at review71 / review75 / review82 (the kept final state of ``mi.render``'s
gradient, the front-to-back weight :math:`T_k - T_{k+1}`).

``mi.render(scene, params, spp=N)`` with N other than the sensor's sampler count: Mitsuba's render sets the
sampler's count to N (``SamplingIntegrator::render``, ``ADIntegrator.prepare``), so the kept state's key, read
before the render with the old count, never matched at ``dr.backward``: the primal was marched again (3
marches, not 2), silently, for every ``mi.render(..., spp=...)`` (the way Mitsuba's tutorials call it).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.test_review71 import DATA, SEED, TF, _counted, _direct, _equal, _grads, _params, _scene, _weights


@pytest.mark.parametrize("spp", [3, 1])
def test_mi_render_s_own_spp_keeps_the_state(one_thread, spp):
    """The sensor's sampler takes 2 samples a pixel; ``img = mi.render(scene, params, seed=5, spp=3)`` (or 1),
    ``dr.backward``: before, 3 marches (the key held sample count 2, the render had set it to 3); now 2 (the
    render, the replay from its kept state), and the gradient equals render_backward at seed 5 with that spp
    bit for bit (as before: the same rays either way)."""
    scene = _scene(TF)
    assert scene.sensors()[0].sampler().sample_count() == 2
    n = _counted(scene)
    params = _params(scene, ["data"])
    img = mi.render(scene, params, seed=SEED, spp=spp)
    dr.backward(dr.sum(img * _weights(), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 2
    want = _direct(_scene(TF), ["data"], _weights(), SEED, spp=spp)
    assert max(float(np.abs(x).max()) for x in want) > 1e-3
    assert _equal(got, want)


def test_two_renders_of_other_spp_then_one_backward(one_thread):
    """``a = mi.render(..., seed=5, spp=1)``, ``b = mi.render(..., seed=6, spp=3)``, one ``dr.backward`` of both:
    each op's rays (the second render left the sampler at 3) come from its own kept state: 4 marches (6
    before), the gradient the sum of render_backward at (5, 1 spp) and (6, 3 spp) to 1e-6 of its largest."""
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])
    a = mi.render(scene, params, seed=SEED, spp=1)
    b = mi.render(scene, params, seed=6, spp=3)
    dr.backward(dr.sum(a * _weights(seed=1), axis=None) + dr.sum(b * _weights(seed=2), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 4
    s2 = _scene(TF)
    want = [x + y for x, y in zip(_direct(s2, ["data"], _weights(seed=1), SEED, spp=1),
                                  _direct(s2, ["data"], _weights(seed=2), 6, spp=3), strict=True)]
    rel = max(float(np.abs(x - y).max() / np.abs(y).max()) for x, y in zip(got, want, strict=True))
    assert rel <= 1e-6


def test_the_sampler_s_count_changed_after_a_render_without_spp_keeps_the_image_s_rays(one_thread):
    """``mi.render(scene, params, seed=5)`` (the sampler's 2), then ``sampler.set_sample_count(3)`` (or another
    ``mi.render(..., spp=3)``, which sets it for good), then ``dr.backward``. Review83: the backward's rays were
    3 a pixel (spp 0 took the sampler's count at the backward), 3 marches, the gradient of a 3-spp image, not of
    the image rendered. Since review91 the render notes its rays' count: the backward replays the image's own
    2-a-pixel rays from the kept state (2 marches), the gradient render_backward's at seed 5 and 2 spp (the
    image's) bit for bit, whatever the count now."""
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])
    img = mi.render(scene, params, seed=SEED)
    scene.sensors()[0].sampler().set_sample_count(3)
    dr.backward(dr.sum(img * _weights(), axis=None))
    got = _grads(params, ["data"])
    assert n[0] == 2
    assert _equal(got, _direct(_scene(TF), ["data"], _weights(), SEED, spp=2))


def _change_sun(scene):
    p = mi.traverse(scene)  # another SceneParameters than the render's (which keeps the data alone)
    p["sun.irradiance.value"] = mi.Color3f(0.2, 3.0, 0.5)
    p.update()


# slow tier (session 36): [physical sun]; the default run keeps a light changed outside the render's params marching
# again (the key holds every traversed value, the light's too) in [Phong sun]
@pytest.mark.parametrize("name,integrator,kw", [
    pytest.param("physical, the sun's single scattering", {"jitter": True},
                 {"light": True, "albedo": 0.6, "env": False}, marks=pytest.mark.slow),
    ("TF, Phong lit by the sun", {**TF, "shading": "phong"}, {"light": True}),
], ids=["physical sun", "Phong sun"])
def test_a_light_changed_outside_the_render_s_params_marches_again(one_thread, name, integrator, kw):
    """Mitsuba's way: ``params = mi.traverse(scene); params.keep([data])``, ``img = mi.render(scene, params,
    seed=5)``; then the sun's irradiance changed through another ``mi.traverse(scene)`` and ``dr.backward``.
    The sun lights the march's colour (single scattering; Phong), so the kept final state (of the old sun) is
    not the primal of the new scene. Before: the key (the render's params, the sensor, the volumes) did not
    see the light, the kept state was used (2 marches) and the gradient was 0.74 (physical) / 0.61 (Phong) of
    its largest entry away from render_backward at seed 5 after the same change. Now the key holds every
    traversed value of the scene: 3 marches, that gradient bit for bit."""
    grads = []
    for direct in (False, True):
        scene = _scene(integrator, **kw)
        n = _counted(scene)
        params = mi.traverse(scene)
        params.keep([DATA])
        dr.enable_grad(params[DATA])
        params.update()
        if direct:
            _change_sun(scene)
            scene.integrator().render_backward(scene, params, _weights(), scene.sensors()[0], seed=SEED)
        else:
            img = mi.render(scene, params, seed=SEED)
            _change_sun(scene)
            dr.backward(dr.sum(img * _weights(), axis=None))
            assert n[0] == 3
        grads.append(np.array(dr.grad(params[DATA])))
    assert np.abs(grads[1]).max() > 1e-3
    assert np.array_equal(grads[0], grads[1]), float(np.abs(grads[0] - grads[1]).max() / np.abs(grads[1]).max())


def test_filtered_params_unchanged_keep_the_state(one_thread):
    """``params.keep([data])``, ``mi.render``, ``dr.backward`` with nothing changed: the scene's traversal in the
    key is stable (the same JIT variables each time), so the kept state is used (2 marches), the gradient
    render_backward's at seed 5 bit for bit."""
    scene = _scene({**TF, "shading": "phong"}, light=True)
    n = _counted(scene)
    params = mi.traverse(scene)
    params.keep([DATA])
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=SEED)
    dr.backward(dr.sum(img * _weights(), axis=None))
    got = np.array(dr.grad(params[DATA]))
    assert n[0] == 2
    assert np.array_equal(got, _direct(_scene({**TF, "shading": "phong"}, light=True), ["data"], _weights(), SEED)[0])


def test_the_weight_past_underflow_and_tau_max(rng):
    """A dense ray (review75's weight T_k - T_{k+1} on every sample: opacities 0.06 to 0.9, 200 samples, the
    depth passing 87 where float32's e^-tau flushes to 0, one opacity 1: tau_k = inf clamped to TAU_MAX):
    the colour within 5e-7 absolutely and 1e-6 relatively of float64 compositing of the same float32
    opacities (measured 7.9e-8, 1.3e-7: the carried T telescopes, so T's roundings move C by their size
    times the colour's steps), T exactly 0, nothing NaN; held before and after this review."""
    from tests.test_review75 import _errors, _run

    a = rng.uniform(0.06, 0.9, (64, 200))
    a[:, 150] = 1.0
    c = rng.uniform(size=a.shape + (3,))
    c_abs, c_rel, t_abs = _errors(a, c)
    assert c_abs < 5e-7 and c_rel < 1e-6, (c_abs, c_rel)
    acc = _run(a.astype(np.float32), c.astype(np.float32))
    assert np.all(np.array(acc.T) == 0.0) and np.all(np.isfinite(np.array(acc.C)))


@pytest.mark.parametrize("depth", [0.0, 10.0, 40.0, 80.0])
def test_the_weight_one_ulp_around_the_switch(depth):
    r"""tau_k = 1/16 and its float32 neighbours after a depth of 0 to 80 (the series below, T_k - T_{k+1} from
    1/16 on): :math:`w_k` within 4e-6 relatively of float64 :math:`e^{-\tau}(1 - e^{-\tau_k})` on both
    sides. Bound: T_k and T_{k+1} each within about 1.2e-7 (float32 exp, the depths exact here: 1/16 is a
    power of two and adds exactly to these depths), their difference's error over :math:`\alpha_k \ge 0.0606`:
    2 x 1.2e-7 / 0.0606 = 4e-6. Measured at most 7.1e-7 (depth 40), no jump at the switch beyond it."""
    from rcq.optics.composite.floating import ftb_weight

    tk = np.float32(1 / 16)
    taus = [np.nextafter(tk, np.float32(0)), tk, np.nextafter(tk, np.float32(1))]
    S = mi.Float(np.float32(depth))
    for x in taus:
        w = float(ftb_weight(dr.exp(-S), dr.exp(-(S + float(x))), mi.Float(float(x)))[0])
        ref = np.exp(-np.float64(depth)) * -np.expm1(-np.float64(x))
        assert abs(w - ref) <= 4e-6 * ref, (depth, x, w, ref)


def test_two_threads_share_one_integrator(one_thread, monkeypatch):
    """Two threads, each ``mi.render(scene_i, params_i, integrator=shared, seed=5)`` and ``dr.backward`` three
    times, on two scenes of other data with one raycast integrator (its render and derivatives take one lock:
    the kept states are each op's own): every gradient equals render_backward at seed 5 on its own scene bit
    for bit, and the shared integrator keeps nothing afterwards (``_finals`` None). (The replay through AD both
    ways: review160's compact flush, which a grid's second gradient takes, is another sum's rounding.)"""
    import threading

    from rcq.renderer import VolumeRenderer

    monkeypatch.setattr(VolumeRenderer, "tf_compact_cells", False)

    shared = _scene(TF).integrator()
    scenes = [_scene(TF), _scene(TF)]
    p1 = mi.traverse(scenes[1])
    p1[DATA] = mi.TensorXf(np.asarray(p1[DATA]) * 0.5 + 0.2)
    p1.update()
    want = [_direct(s, ["data"], _weights(), SEED)[0] for s in scenes]  # (each scene's own integrator)
    got, errors = [[], []], []

    def work(i):
        try:
            for _ in range(3):
                params = mi.traverse(scenes[i])
                params.keep([DATA])
                dr.enable_grad(params[DATA])
                params.update()
                img = mi.render(scenes[i], params, integrator=shared, seed=SEED)
                dr.backward(dr.sum(img * _weights(), axis=None))
                got[i].append(np.array(dr.grad(params[DATA])))
                dr.disable_grad(params[DATA])
        except Exception as e:  # noqa: BLE001 (reported below)
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors, errors
    assert not np.array_equal(want[0], want[1])
    for i in range(2):
        assert len(got[i]) == 3 and all(np.array_equal(g, want[i]) for g in got[i]), i
    assert shared._finals is None


def test_dr_freeze_around_the_backward_gives_the_image_s_gradient(one_thread, monkeypatch):
    """``@dr.freeze def step(img): dr.backward(dr.sum(img))``, called on three renders (seeds 5, 6, 7): each
    gradient is render_backward's at its image's seed bit for bit, from its own kept state (2 marches a
    render): Dr.Jit runs the render op's backward outside a recording here, so no frozen replay reuses a
    kept state of another image. (mi.render itself inside dr.freeze stays refused: raycast's RcqError. The replay
    through AD both ways: review160's compact flush, which a grid's second gradient takes, is another sum's
    rounding.)"""
    from rcq.renderer import VolumeRenderer

    monkeypatch.setattr(VolumeRenderer, "tf_compact_cells", False)
    scene = _scene(TF)
    n = _counted(scene)
    params = _params(scene, ["data"])

    @dr.freeze
    def step(img):
        dr.backward(dr.sum(img, axis=None))

    ones = mi.TensorXf(np.ones((8, 10, 3), np.float32))
    for k in range(3):
        step(mi.render(scene, params, seed=SEED + k))
        got = _grads(params, ["data"])
        assert n[0] == 2 * (k + 1)
        assert _equal(got, _direct(_scene(TF), ["data"], ones, SEED + k))


def _rgba_scene(integrator):
    from tests.conftest import grid_scene
    from tests.test_review71 import ENV, H, W, _data

    d = grid_scene(_data(), integrator={"type": "raycast", **integrator}, res=(W, H), env=ENV)
    d["sensor"]["film"]["pixel_format"] = "rgba"
    d["sensor"]["sampler"]["sample_count"] = 2
    return mi.load_dict(d)


def _dense_scene(integrator):
    scene = _scene(integrator)
    p = mi.traverse(scene)
    p["cube.interior_medium.scale"] = 30.0  # depths to ~200 along the rays: T underflows to 0 on many
    p.update()
    return scene


MODES = [
    ("rgba film, TF", {**TF}, ["data"], _rgba_scene, 4),
    ("rgba film, TF, opacity AOV", {**TF, "opacity_aov": True}, ["data"], _rgba_scene, 5),
    ("rgba film, physical", {}, ["data"], _rgba_scene, 4),
    ("hide_emitters, TF", {**TF, "hide_emitters": True}, ["data"], _scene, 3),
    ("TF, opacity AOV, termination 0.3", {**TF, "opacity_aov": True, "termination": 0.3}, ["data"], _scene, 4),
    ("pre colours+opacities, opacity AOV, jitter", {**TF, "order": "pre", "opacity_aov": True, "jitter": True},
     ["color", "alpha"], _scene, 4),
    ("preintegrated, jitter, f=0.7", {**TF, "order": "preintegrated", "jitter": True, "samples_per_voxel": 0.7},
     ["data"], _scene, 3),
    ("physical, dense (T underflows), no termination", {"termination": 0.0}, ["data"], _dense_scene, 3),
]


# slow tier (session 35): [preintegrated, jitter, f=0.7] and [pre colours+opacities, opacity AOV, jitter]; the
# default run keeps pre-integration's and the pre-classified TF colours' and opacities' kept state (bit for bit
# with render_backward's, 2 marches) in
# tests/test_review71.py::test_mi_render_s_gradient_is_the_rendered_rays_without_a_second_march
# ([preintegrated data], [pre TF colours and opacities]), jitter with the opacity AOV there and in the six others here
_SLOW_83 = {"preintegrated, jitter, f=0.7", "pre colours+opacities, opacity AOV, jitter"}


@pytest.mark.parametrize("name,integrator,kinds,make,channels",
                         [pytest.param(*m, marks=pytest.mark.slow if m[0] in _SLOW_83 else ()) for m in MODES],
                         ids=[m[0] for m in MODES])
def test_the_kept_state_in_modes_review71_did_not_test(one_thread, name, integrator, kinds, make, channels):
    """``img = mi.render(scene, params, seed=5)``, ``dr.backward(sum(w * img))`` in modes review71's list left out
    (an rgba film, whose alpha the render draws; hide_emitters; the opacity AOV with termination; pre-classified
    colours and opacities with jitter; pre-integration with partial segments; a dense medium whose T
    underflows): 2 marches (the kept state used) and the gradient render_backward's at seed 5 bit for bit,
    non-zero. Held before and after this review (checked, nothing to fix)."""
    from tests.test_review71 import _through_mi_render

    scene = make(integrator)
    n = _counted(scene)
    got = _through_mi_render(scene, kinds, _weights(channels), seed=SEED)
    assert n[0] == 2
    want = _direct(make(integrator), kinds, _weights(channels), SEED)
    assert max(float(np.abs(x).max()) for x in want) > 1e-7
    assert all(np.isfinite(x).all() for x in got)
    assert _equal(got, want)


def _tf70(**more):
    from tests.test_review82 import _pts

    return {"tf": "linear", "tf_points": _pts(), **more}


TF70_MODES = [
    ("jitter, opacity AOV, termination 0.3", _tf70(jitter=True, opacity_aov=True, termination=0.3), {}, 4),
    ("hide_emitters", _tf70(hide_emitters=True), {}, 3),
    ("Phong, a sun, f=0.7", _tf70(shading="phong", samples_per_voxel=0.7), {"light": True}, 3),
]


# slow tier (session 35): [Phong, a sun, f=0.7] (1.3 s cold); the default run keeps review82's gradient plan in the
# forward render honouring the options in [jitter, opacity AOV, termination 0.3] and [hide_emitters], and Phong's
# kept state at f=0.7 under a sun in
# tests/test_review71.py::test_mi_render_s_gradient_is_the_rendered_rays_without_a_second_march
# ([post data, Phong, jitter, f=0.7])
@pytest.mark.parametrize("name,integrator,kw,channels",
                         [pytest.param(*m, marks=pytest.mark.slow if m[0].startswith("Phong") else ())
                          for m in TF70_MODES],
                         ids=[m[0] for m in TF70_MODES])
def test_review82_s_forward_gradient_plan_in_other_modes(one_thread, name, integrator, kw, channels):
    """review82's forward render marches the gradient plan where a 70-point TF's opacities are differentiated;
    its test checked the unshaded image. Here with jitter + the opacity AOV + termination, hide_emitters, and
    Phong at f=0.7: the image (its AOV too) within 2 ulp of the one with review82's switch off (measured 2
    ulp, 5.96e-8, in each), so the gradient plan honours these options; and the gradient equals
    render_backward's at seed 5 bit for bit. Held (nothing to fix)."""
    from tests.test_review71 import _through_mi_render
    from tests.test_review82 import _off

    s, before = _scene(integrator, **kw), _off(_scene(integrator, **kw))
    img = np.array(mi.render(s, _params(s, ["alpha"]), seed=SEED))
    ib = np.array(mi.render(before, _params(before, ["alpha"]), seed=SEED))
    assert img.shape == ib.shape == (8, 10, channels)
    # 4 ulp since review146's float64 piece ends: the same pieces in both marches, the TF formulas' rounding at
    # the new sample positions (2 with VolumeRenderer.exact_pieces off; traced in test_review82)
    assert (np.abs(img - ib) <= 4 * np.spacing(np.maximum(np.abs(img), np.abs(ib)))).all()
    got = _through_mi_render(_scene(integrator, **kw), ["alpha"], _weights(channels), seed=SEED)
    assert _equal(got, _direct(_scene(integrator, **kw), ["alpha"], _weights(channels), SEED))


def test_an_external_sensor_and_another_integrator_keep_their_own_state(one_thread):
    """``mi.render(scene, params, sensor=cam, seed=5)`` with a perspective camera not in the scene (3 spp), and
    ``mi.render(scene, params, integrator=other, seed=5)`` with another raycast instance (f = 1.5, jitter):
    each backward replays its own op's kept state (2 marches, counted on the integrator that renders), its
    gradient render_backward's at seed 5 with that sensor / integrator bit for bit. Held."""
    def cam():
        return mi.load_dict({"type": "perspective", "fov": 45, "to_world": mi.ScalarTransform4f().look_at(
            origin=[0.5, 1, 4], target=[0, 0, 0], up=[0, 1, 0]), "film": {"type": "hdrfilm", "width": 10, "height": 8},
            "sampler": {"type": "independent", "sample_count": 3}})

    def other():
        return mi.load_dict({"type": "raycast", **TF, "samples_per_voxel": 1.5, "jitter": True})

    for how in ("sensor", "integrator"):
        scene = _scene(TF)
        kw = {"sensor": cam()} if how == "sensor" else {"integrator": other()}
        counted = scene if how == "sensor" else type("S", (), {"integrator": lambda self, i=kw["integrator"]: i})()
        n = _counted(counted)
        params = _params(scene, ["data"])
        img = mi.render(scene, params, seed=SEED, **kw)
        dr.backward(dr.sum(img * _weights(), axis=None))
        got = _grads(params, ["data"])
        assert n[0] == 2, how
        s2 = _scene(TF)
        p2 = _params(s2, ["data"])
        integrator = s2.integrator() if how == "sensor" else other()
        integrator.render_backward(s2, p2, _weights(), cam() if how == "sensor" else s2.sensors()[0], seed=SEED)
        want = _grads(p2, ["data"])
        assert max(float(np.abs(x).max()) for x in want) > 1e-3
        assert _equal(got, want), how


def test_the_variant_switched_before_the_backward_is_refused():
    """``img = mi.render(scene, params, seed=5)`` in llvm_ad_rgb, then ``mi.set_variant('llvm_ad_mono')``, then
    ``dr.backward``: raycast's RcqError naming the variant the integrator was loaded in and the one now (no
    replay of the kept state in another variant's types). Held."""
    from rcq.errors import RcqError

    variant = mi.variant()
    scene = _scene(TF)
    params = _params(scene, ["data"])
    img = mi.render(scene, params, seed=SEED)
    other = "llvm_ad_mono" if variant != "llvm_ad_mono" else "llvm_ad_rgb"
    try:
        mi.set_variant(other)
        with pytest.raises(RcqError, match=f"loaded in Mitsuba variant '{variant}', and the variant is now '{other}'"):
            dr.backward(dr.sum(img, axis=None))
    finally:
        mi.set_variant(variant)
