r"""Gradients of raycast (rcq.march.adjoint) against central differences of the float64 twin.

The loss is :math:`\mathcal{L} = \sum_{rays} \delta L \cdot L`, L = C + T
L_env, with random adjoints :math:`\delta L` on random rays through a small
random grid; the reverse-mode gradient (``VolumeRenderer.backward``: the
primal march and its replay, as ``render_backward`` runs them) is compared
with central differences of :func:`rcq.march.march_ref.march_ref` (float64,
shares no kernel code) for every parameter kind and mode.

Tolerance: ``|g - fd| <= TOL * max|fd|`` with TOL = 2e-4. The twin's primal
agrees with the float32 kernel to about 1e-6 relatively (tests/march); each
gradient entry is a sum over the segments of products of float32 factors
(T, a, c, the trilinear weights), each rounded to 6e-8 relatively, plus the
compensated tail (2 eps relative, rcq.march.adjoint): a few 1e-6 of the
largest entry. Central differences with step h err by
:math:`h^2 f'''/6` (1e-10 for h = 1e-5 on these smooth losses) plus the
float64 rounding of the loss over 2h (1e-16 * |L| / 1e-5 = 1e-11 * |L|); the
loss is piecewise smooth (trilinear cells, TF control points, max(v, 0)), so
a sample whose value lies within h of a kink moves the difference by up to
its share: rare at h = 1e-5. The measured errors are printed by ``-s``; the
worst seen was 4e-6 of max|fd|, 50 times below TOL, and a replay without the
colour still to come (``drop_rest``) errs by more than 0.1 (detected).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.march.march_ref import march_ref
from tests.conftest import grid_scene

ENV = np.array([0.5, 0.7, 1.0])
PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
TOL = 2e-4


def _scene(rng, integrator, data=None, scale=2.0, light=False, shape=(4, 5, 6), env=True):
    data = rng.uniform(0, 1, shape).astype(np.float32) if data is None else data
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, res=(8, 8), env=ENV.tolist() if env else None,
                   scale=scale,
                   to_world=mi.ScalarTransform4f().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    if light:
        d["sun"] = SUN
    return mi.load_dict(d), data


def _rays(rng, n=48):
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _reverse(scene, key, o, d, dL, drop_rest=False):
    """The gradient of sum dL . L with respect to the traversed ``key``, by the replay."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    scene.integrator().renderer.backward(scene, ray, None, mi.Color3f(*dL.T.astype(np.float32)),
                                         drop_rest=drop_rest)
    return np.array(dr.grad(params[key]), dtype=np.float64)


def _twin_loss(scene, o, d, dL, grid=None, opts=None):
    R = scene.integrator().renderer
    grid = R.grid(scene) if grid is None else grid
    lights, view = R._lights_and_view(scene)
    C, T = march_ref(grid, opts or R.options, o, d, lights=lights, view=view)
    env = ENV if scene.environment() is not None else 0.0
    L = T[:, None] * env if C is None else C + T[:, None] * env
    return float(np.sum(dL * L))


def _central(f, x, h):
    """Central differences of f at x (an array), entry by entry."""
    x = np.array(x, dtype=np.float64)
    out = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        p, m = x.copy(), x.copy()
        p[idx] += h
        m[idx] -= h
        out[idx] = (f(p) - f(m)) / (2 * h)
    return out


def _fd(scene, kind, o, d, dL, h=1e-5):
    R = scene.integrator().renderer
    grid = R.grid(scene)
    opts = R.options
    if kind == "data":
        data = grid.data.copy()

        def f(x):
            grid.data = x
            try:
                return _twin_loss(scene, o, d, dL, grid)
            finally:
                grid.data = data
        return _central(f, data.astype(np.float64), h)
    if kind == "scale":
        s0 = grid.scale

        def f(x):
            grid.scale = float(x[0])
            try:
                return _twin_loss(scene, o, d, dL, grid)
            finally:
                grid.scale = s0
        return _central(f, np.array([s0]), h)
    if kind in ("tf_points_color", "tf_points_alpha"):
        pts = opts.tf.points
        x0 = pts[:, 1:4].T if kind == "tf_points_color" else pts[:, 4]  # (3, K) as the Color3f array reads
        return _central(lambda x: _twin_loss(scene, o, d, dL, grid, opts.with_traversed(
            {kind: x.T if kind == "tf_points_color" else x})), x0, h)
    # a Phong coefficient
    return _central(lambda x: _twin_loss(scene, o, d, dL, grid, opts.with_(**{kind: float(x[0])})),
                    np.array([getattr(opts, kind)]), h)


KEYS = {"data": "cube.interior_medium.sigma_t.data"}

CASES = [
    # (integrator options, light, parameter kinds)
    ({}, False, ("data",)),
    ({"tf": "linear", "tf_points": PTS}, False, ("data", "tf_points_color", "tf_points_alpha")),
    ({"tf": "linear", "tf_points": PTS, "shading": "phong"}, True,
     ("data", "tf_points_color", "tf_points_alpha", "ambient", "diffuse", "specular", "shininess")),
    ({"tf": "linear", "tf_points": PTS, "order": "pre"}, False, ("data", "tf_points_color", "tf_points_alpha")),
    ({"tf": "linear", "tf_points": PTS, "order": "pre", "interpolation": "goss"}, False,
     ("data", "tf_points_color", "tf_points_alpha")),
    ({"tf": "linear", "tf_points": PTS, "order": "pre", "shading": "phong"}, True, ("data", "diffuse")),
    ({"tf": "linear", "tf_points": PTS, "termination": 0.3, "samples_per_voxel": 3.0}, False,
     ("data", "tf_points_alpha")),
]


def _id(case):
    opts, _, kinds = case
    return "-".join([f"{k}={v}" for k, v in opts.items() if k != "tf_points"] or ["physical"])


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_reverse_matches_central_differences_of_the_twin(rng, case):
    integrator, light, kinds = case
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    for kind in kinds:
        scene, _ = _scene(np.random.default_rng(3), integrator, light=light)
        key = KEYS.get(kind, f"integrator.{kind}")
        g = _reverse(scene, key, o, d, dL)
        fd = _fd(scene, kind, o, d, dL)
        g = g.reshape(fd.shape)
        err = np.abs(g - fd).max() / np.abs(fd).max()
        print(f"{_id(case)} {kind}: max|g - fd| / max|fd| = {err:.2e} (max|fd| {np.abs(fd).max():.3g})")
        assert np.abs(fd).max() > 1e-3, f"{kind}: no gradient to compare"
        assert err < TOL, kind


def test_the_colour_to_come_is_needed(rng):
    """Dropping R_i (the radiance still to come) from dL/dtau is detected by the same comparison."""
    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS})
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    wrong = _reverse(scene, KEYS["data"], o, d, dL, drop_rest=True)
    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS})
    fd = _fd(scene, "data", o, d, dL)
    assert np.abs(wrong.reshape(fd.shape) - fd).max() / np.abs(fd).max() > 0.1


@pytest.mark.parametrize("change, match", [
    ({"accumulation_bits": 12}, "accumulation_bits=0"),
    ({"compositing": "back_to_front"}, "compositing='front_to_back'"),
    ({"data_format": "uint8"}, "data_format='float32'"),
])
def test_settings_without_a_derivative_say_what_to_change(rng, change, match):
    scene, _ = _scene(rng, {"tf": "linear", "tf_points": PTS, **change})
    params = mi.traverse(scene)
    dr.enable_grad(params[KEYS["data"]])
    params.update()
    img = mi.render(scene, params=params)
    with pytest.raises(OptionError, match=match):
        dr.backward(img)


def test_the_scale_derivative_is_the_data_derivative_weighed_by_the_data(rng):
    """Mitsuba 3.9.1's heterogeneous medium traverses ``scale`` as a Python float (no gradient can be
    enabled on it, for prbvolpath either). tau = scale * sigma_t(x) * length is bilinear in (scale, data), so
    dL/dscale = sum_v data_v dL/ddata_v / scale: checked against central differences of the twin in scale."""
    scene, _ = _scene(np.random.default_rng(3), {})
    assert isinstance(mi.traverse(scene)["cube.interior_medium.scale"], float)
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    g = _reverse(scene, KEYS["data"], o, d, dL)
    data = scene.integrator().renderer.grid(scene).data
    fd = _fd(scene, "scale", o, d, dL)[0]
    assert abs(np.sum(data * g.reshape(data.shape)) / 2.0 - fd) < TOL * abs(fd)


# Near-opaque: every control point's opacity 1 - 2^-23 (float32's largest below 1, so that the kernel and
# the twin see the same number), one sample per voxel: each segment has alpha = 1 - 1.2e-7 and rays that
# cross 5 voxels end with T = 2^-115 = 2.4e-35. Fog: opacities 1e-9 per voxel length.
OPAQUE = 1.0 - 2.0**-23


@pytest.mark.parametrize("alpha, f", [(OPAQUE, 1.0), (1e-9, 2.0)], ids=["near-opaque", "fog"])
def test_every_entry_is_accurate_on_near_opaque_and_fog_thin_rays(rng, alpha, f):
    """Each gradient entry, not only the largest, within 1e-3 of its own central difference (the adjoint
    divides by nothing; see rcq.march.adjoint); the data's entries within TOL of the largest.

    A derivative in alpha passes through 1/(1 - alpha) = 8.4e6, exact in float32 where 1 - alpha is (AD of
    neg_log1m's log(1 - a)). An opacity entry is a sum over segments of (T_{i+1} c_i - R_i) ... whose
    terms cancel where neighbouring colours are alike (R_i is about T_{i+1} c_{i+1} behind a near-opaque
    segment): the float32 inputs' rounding (6e-8) grows by that cancellation, not by the opacity; the worst
    seen over 8 seeds was 2e-4. Central differences: h = 1e-10 in alpha (truncation (h / (1 - alpha))^2
    = 7e-7 relatively, rounding 1e-16 / h = 1e-6), 0.05 in the colours (the loss is linear in them)."""
    pts = f"0 0.2 0.5 0.9 {alpha!r}; 0.5 0.6 0.3 0.1 {alpha!r}; 1 0.9 0.6 0.3 {alpha!r}"
    integrator = {"tf": "linear", "tf_points": pts, "samples_per_voxel": f, "termination": 0.0}
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    if alpha == OPAQUE:
        R = _scene(np.random.default_rng(3), integrator)[0].integrator().renderer
        scene = _scene(np.random.default_rng(3), integrator)[0]
        _, T = march_ref(scene.integrator().renderer.grid(scene), R.options, o, d)
        assert T.min() < 1e-30  # the hard case is there: float64 T down to 1e-60, below float32's range
    # The loss is linear in the colours (no truncation error: a large step), smooth in alpha and data.
    # Without an environment the fog's loss is its emission alone, 1e-9 of the one with it: differences of
    # the twin's loss then keep their digits.
    env = alpha == OPAQUE
    for kind, h in (("tf_points_alpha", 1e-10), ("tf_points_color", 0.05),
                    ("data", 1e-5)):
        scene, _ = _scene(np.random.default_rng(3), integrator, env=env)
        g = _reverse(scene, KEYS.get(kind, f"integrator.{kind}"), o, d, dL)
        fd = _fd(scene, kind, o, d, dL, h=h)
        g = g.reshape(fd.shape)
        big = np.abs(fd) > 1e-6 * np.abs(fd).max()
        rel = np.abs(g - fd)[big] / np.abs(fd)[big]
        print(f"alpha={alpha:.3g} {kind}: max relative error per entry {rel.max():.2e}")
        assert rel.max() < 1e-3 if kind != "data" else np.abs(g - fd).max() < TOL * np.abs(fd).max(), kind


MODES = [
    {},
    {"jitter": True, "opacity_aov": True, "termination": 0.2},
    {"tf": "linear", "tf_points": PTS},
    {"tf": "linear", "tf_points": PTS, "order": "pre", "interpolation": "goss"},
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated"},
    {"tf": "linear", "tf_points": PTS, "jitter": True, "opacity_aov": True},
]


@pytest.mark.parametrize("integrator", MODES, ids=[_id((m, 0, 0)) for m in MODES])
def test_reverse_through_mi_render_agrees_with_forward_mode(rng, integrator):
    """dr.backward through mi.render (the replay) against dr.forward through it (forward-mode AD of an
    evaluated loop: no shared gradient code), along a random direction: <w, J v> = <J^T w, v>. This is the
    check of the pre-integrated mode, which the float64 twin does not model."""
    key = KEYS["data"]
    scene, data = _scene(np.random.default_rng(3), integrator)
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, seed=4)
    w = rng.uniform(0, 1, img.shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w)))
    g = np.array(dr.grad(params[key]), dtype=np.float64)
    scene, _ = _scene(np.random.default_rng(3), integrator)
    params = mi.traverse(scene)
    v = rng.normal(size=g.shape).astype(np.float32)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], mi.TensorXf(v))
    img = mi.render(scene, params=params, seed=4)
    dr.forward_to(img)
    fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))
    rev = float(np.sum(g * v))
    print(f"{_id((integrator, 0, 0))}: forward {fwd:.7g} reverse {rev:.7g}")
    assert abs(fwd - rev) < 1e-4 * np.sum(np.abs(g * v))


def test_single_scattering_against_central_differences_of_the_kernel(rng, monkeypatch):
    """Physical mode with albedo 0.6 and a sun: the colour of each segment is the scattered light, whose
    shadow march the replay walks again (rcq.march.scatter). The float64 twin has no scattering, so the
    reference is central differences of the float32 kernel itself along a random direction v:
    (L(x + h v) - L(x - h v)) / 2h with h = 1e-2, whose truncation (h^2 L'''/6, the loss being smooth in
    positive data) and rounding (6e-8 |L| / h) are both below 1e-4 of <g, v> here; bound 1e-3. Without
    the shadow marches' adjoint (scattering treated as emission) the same comparison fails."""
    key = KEYS["data"]
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))

    def make():
        data = np.random.default_rng(3).uniform(0.2, 1, (4, 5, 6)).astype(np.float32)
        dct = grid_scene(data, integrator={"type": "raycast"}, res=(8, 8), env=ENV.tolist(), scale=2.0, albedo=0.6)
        dct["sun"] = SUN
        return mi.load_dict(dct), data

    scene, data = make()
    g = _reverse(scene, key, o, d, dL).reshape(data.shape)
    v = rng.normal(size=data.shape)
    scene, _ = make()
    R, params = scene.integrator().renderer, mi.traverse(scene)
    R.grid(scene)
    assert R.scattering(scene) is not None

    def loss(x):
        params[key] = mi.TensorXf(x.astype(np.float32)[..., None])
        params.update()
        C, T, L_env, _ = R.trace(scene, ray, mi.Bool(True))
        return float(np.sum(dL * (np.array(C, dtype=np.float64).T + np.array(T)[:, None] * ENV)))

    h = 1e-2
    fd = (loss(data + h * v) - loss(data - h * v)) / (2 * h)
    rev = float(np.sum(g * v))
    print(f"scattering: <g, v> {rev:.7g}, central difference {fd:.7g}")
    assert abs(rev - fd) < 1e-3 * abs(fd)

    import rcq.renderer

    def without_shadow_adjoint(*args, **kwargs):
        plan = make_plan(*args, **kwargs)
        if plan.source is not None:
            plan.source.backward = lambda *a: None
        return plan

    make_plan = rcq.renderer.make_plan
    monkeypatch.setattr(rcq.renderer, "make_plan", without_shadow_adjoint)
    scene, _ = make()
    wrong = float(np.sum(_reverse(scene, key, o, d, dL).reshape(data.shape) * v))
    assert abs(wrong - fd) > 1e-2 * abs(fd), (wrong, fd)


@pytest.mark.parametrize("integrator", [{}, {"samples_per_voxel": 5.0, "termination": 0.5}])
def test_physical_replay_by_cells_equals_the_replay_through_ad(rng, integrator):
    """Physical absorption's explicit adjoint (corner shares summed per cell, rcq.march.adjoint.Replay.by_cells)
    against the replay through Dr.Jit's AD (eight scatter-adds per sample): the same sums in another order,
    to float32 rounding (1e-6 of the largest entry); the FD comparison above runs by cells."""
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    out = {}
    for cells in (True, False):
        scene, _ = _scene(np.random.default_rng(3), integrator)
        scene.integrator().renderer.by_cells = cells
        out[cells] = _reverse(scene, KEYS["data"], o, d, dL)
    assert np.abs(out[True]).max() > 1e-3
    assert np.abs(out[True] - out[False]).max() < 1e-6 * np.abs(out[False]).max()
