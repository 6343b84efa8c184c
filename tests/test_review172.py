r"""review172: an integrator shared by several scenes held a dropped scene's grid; the medium's ``scale`` derivative.

1. ``VolumeRenderer._marked_plan`` (review160's compact flush of TF mode's data gradient) kept the last grid it saw
   (``_compact_grid``, and ``_opaque_kept`` beside it) by a strong reference: an integrator given to
   ``mi.render(scene, params, integrator=...)`` of one TF scene's data gradient, then of another scene, still held
   the first scene's Grid (its numpy data, its Mitsuba medium and shape, so the scene's tensor) after the user
   dropped it. Now both are weak references.
2. The medium's ``scale`` is a Python float in Mitsuba 3.9.1's ``mi.traverse`` (one medium or several):
   ``dr.enable_grad`` of it does nothing, so no integrator sees it and ``dr.backward`` of the image fails in Dr.Jit
   ("does not depend on the input variable(s)") before raycast is called. What a user can do (README): scale
   sigma_t's data by a grad-enabled variable ``s`` (the optical depth is ``scale * sigma_t``): in physical mode
   d/dscale = d/ds / scale. Tested here with two media (each its own grid), against central differences of the
   scale itself.
"""

from __future__ import annotations

import gc
import weakref

import drjit as dr
import mitsuba as mi
import numpy as np

T = mi.ScalarTransform4f
TF = {"type": "raycast", "tf": "linear", "tf_points": "0 0.2 0.5 0.9 0.3; 1 0.9 0.4 0.1 0.8"}
KEY = "cube.interior_medium.sigma_t.data"


def _cube(seed, n=12, integrator=None):
    data = np.random.default_rng(seed).uniform(0.1, 0.9, (n, n, n, 1)).astype(np.float32)
    d = {"type": "scene",
         "sensor": {"type": "orthographic",
                    "to_world": T().look_at(origin=[0.5, 0.5, 3], target=[0.5, 0.5, 0.5], up=[0, 1, 0])
                    @ T().scale([0.6, 0.6, 1]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
         "cube": {"type": "cube", "to_world": T().translate([0.5] * 3).scale(0.5), "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": 0.0,
                               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data)}}}}
    if integrator is not None:
        d["integrator"] = integrator
    return mi.load_dict(d)


def test_a_shared_integrator_lets_a_dropped_tf_scene_go():
    """One TF integrator, mi.render(..., integrator=it) of a 12^3 scene A's data gradient twice (the compact flush's
    first and second gradient), A dropped, then renders of two other scenes B and C by the same integrator (the
    renderer keeps one scene besides the current one aside by design, ``_other_scene``: after C, B's). Before: A's
    grid data (numpy) stayed alive, held by the renderer's _compact_grid and _opaque_kept (a weakref to it live
    after gc.collect(), 6 runs in 6). Now it is freed; the renderer's own grids are C's (and B's aside)."""
    integrator = mi.load_dict(TF)
    renderer = integrator.renderer
    scene = _cube(1)
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    for _ in range(2):
        img = mi.render(scene, params, spp=1, integrator=integrator)
        dr.backward(dr.sum(img, axis=None))
    assert np.abs(np.array(dr.grad(params[KEY]))).max() > 0.0
    held = weakref.ref(renderer._grid.data)
    del scene, params, img
    b, c = _cube(2), _cube(3)
    mi.render(b, spp=1, integrator=integrator)
    mi.render(c, spp=1, integrator=integrator)
    gc.collect()
    data = held()
    holders = [] if data is None else [n for n, v in vars(renderer).items() if any(
        getattr(x, "data", None) is data for x in (v if isinstance(v, tuple) else (v,)))]
    assert data is None, holders
    assert renderer._grid.medium.ptr == c.shapes()[0].interior_medium().ptr  # (the current scene's, kept)


def _two_media(res=8):
    def medium(seed):
        data = np.random.default_rng(seed).uniform(0.1, 0.9, (4, 5, 6, 1)).astype(np.float32)
        return {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                            "to_world": T().translate([-1.5, -1, -1]).scale([3, 2, 2])}}
    d = {"type": "scene", "integrator": {"type": "raycast"},
         "sensor": {"type": "orthographic",
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([1.5, 1, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.7, 1.0]}}}
    for i, c in enumerate([(-0.7, 0.0, 0.0), (0.7, 0.1, 0.0)]):
        d[f"s{i}"] = {"type": "sphere", "center": list(c), "radius": 0.5, "bsdf": {"type": "null"},
                      "interior": medium(1 + 4 * i)}
    return mi.load_dict(d)


def test_the_scale_of_one_of_two_media_is_differentiated_through_its_data():
    """Two spheres, each its own medium (scale 2). ``params['s0.interior_medium.scale']`` is a Python float
    (dr.enable_grad of it leaves dr.grad_enabled False: nothing to differentiate). The README's way: the data times a
    grad-enabled ``s = 1``; d loss/d scale = d loss/d s / scale, since scale * (s data) is the optical depth. It
    matches a central difference of the scale itself (steps of 1 % of it: the loss is smooth in it; measured
    0.18011527 vs 0.18011686, 1e-5 relative, float32 renders) within 1e-3 relative."""
    scene = _two_media()
    params = mi.traverse(scene)
    scale_key, data_key = "s0.interior_medium.scale", "s0.interior_medium.sigma_t.data"
    assert isinstance(params[scale_key], float)
    dr.enable_grad(params[scale_key])
    assert not dr.grad_enabled(params[scale_key])
    s = mi.Float(1.0)
    dr.enable_grad(s)
    params[data_key] = mi.TensorXf(params[data_key]) * s
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    w = np.random.default_rng(4).uniform(-1, 1, np.array(img).shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    scale = params[scale_key]
    derivative = float(dr.grad(s)[0]) / scale

    def loss(value):
        other = _two_media()
        p = mi.traverse(other)
        p[scale_key] = value
        p.update()
        return float(np.sum(np.array(mi.render(other, p, spp=2, seed=3), dtype=np.float64) * w))
    fd = (loss(scale * 1.01) - loss(scale * 0.99)) / (0.02 * scale)
    assert abs(fd) > 1e-2
    assert abs(derivative - fd) <= 1e-3 * abs(fd), (derivative, fd)


def _said(record, text):
    return sum(1 for w in record if text in str(w.message))


def test_a_plan_that_fails_after_a_warning_says_it_once(tmp_path):
    """A TF whose first opacity (1e-39) the kernel flushes to 0, error_target=0.01 and a gridvolume of
    filter_type='nearest': making the plans warns of the opacity, then raises SceneError ("error_target bounds the
    error of trilinear data"). Before: render() made the plans before the trace (prepare_plans), the failure was
    dropped, sample() made them again, warning again: the warning 2 times (also under Python's default filter:
    two call sites), then the SceneError. Now prepare_plans keeps the exception and sample() raises it: the warning
    once, the same SceneError."""
    import warnings

    from rcq.errors import SceneError

    data = np.random.default_rng(1).uniform(0.1, 0.9, (6, 6, 6, 1)).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": "0 1 1 1 1e-39; 1 1 1 1 0.5",
                       "error_target": 0.01},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0.5, 0.5, 3], target=[0.5, 0.5, 0.5], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 4, "height": 4}},
        "cube": {"type": "cube", "to_world": T().translate([0.5] * 3).scale(0.5), "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous",
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                          "filter_type": "nearest"}}}})
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        try:
            mi.render(scene, spp=1)
            raise AssertionError("rendered")
        except Exception as exc:  # noqa: BLE001 - Mitsuba wraps it: its cause is ours
            cause = exc
            while cause.__cause__ is not None:
                cause = cause.__cause__
    assert isinstance(cause, SceneError) and "filter_type is 'nearest'" in str(cause), cause
    assert _said(record, "opacity 1e-39") == 1, [str(w.message)[:80] for w in record]


def test_a_sweeps_error_target_with_few_bits_is_said_once_a_render(tmp_path, monkeypatch):
    """rcq sweep fog --param error_target=0.01,0.02 --param accumulation_bits=8 (at res=16): the options' warning
    "error_target=... bounds the sampling error only, not the rounding of accumulation_bits=8". Before: said 2
    times for each of the 2 renders (validate()'s check of the combination, then _scene's options for its
    render). Now once each."""
    # (session 36: one warm render a setting and no contact sheet drawn, as session 35's
    # test_review223.py::test_fresh_keeps_the_users_own_earlier_folder: what is checked is the files and lines)
    from rcq.analysis import plots
    from rcq.analysis import sweep as _sw

    monkeypatch.setattr(_sw, "WARM_MIN", 1)
    monkeypatch.setattr(_sw, "WARM_SECONDS", 0.0)
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    import warnings

    import rcq.scenes
    from rcq.analysis import sweep

    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        sweep.run_sweep(rcq.scenes.path("fog.xml"), [("error_target", ["0.01", "0.02"]), ("accumulation_bits", ["8"])],
                        str(tmp_path / "sw"), defines={"res": "16"}, progress=lambda *a, **k: None)
    for target in ("0.01", "0.02"):
        assert _said(record, f"error_target={target} bounds the sampling error only") == 1, \
            [str(w.message)[:60] for w in record]
