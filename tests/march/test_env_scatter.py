"""The environment's single scattering (``constant``, ``envmap``): sampling, twin, volpath.

The source a march sample adds is :math:`\\varpi\\sum_k W_k T(x,\\omega_k)`
with fresh directions at every march sample (:mod:`rcq.march.scatter`). Checked here:
the HG draw against Mitsuba's own ``hg`` sampler; the weights' expectation
against a quadrature of :math:`\\int p\\,L_{env}\\,d\\omega` (unbiasedness, no
shadow); the kernel against its float64 twin given the same directions
(grid box and sphere exits, the march too); and whole images against volpath
at ``max_depth = 2``, with the environment's term switched off detected.
"""

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer
from rcq.analysis.batches import render_batches
from rcq.analysis.compare import sample_bound
from rcq.analysis.stats import agreement
from rcq.march import scatter
from rcq.march.march import MarchPlan, march
from rcq.march.march_ref import march_ref
from rcq.march.scatter_ref import source_ref
from rcq.optics import composite, phase
from rcq.optics.shade import Light
from rcq.options import RaycastOptions
from rcq.volume.grid import find_grid
from tests.march.env_scenes import envmap_exr, scene


def _f(a):
    return mi.Float(np.asarray(a, np.float32))


def _v(a):
    a = np.asarray(a, np.float32)
    return mi.Vector3f(a[:, 0], a[:, 1], a[:, 2])


def _np(v):
    return np.array(v, dtype=np.float64).T


def _unit(rng, n):
    w = rng.normal(size=(n, 3))
    return w / np.linalg.norm(w, axis=1, keepdims=True)


@pytest.mark.parametrize("g", [0.0, 0.3, -0.6, 0.9])
def test_hg_draw_matches_mitsubas_sampler(rng, g):
    n = 2000
    wi = _unit(rng, n)
    u = rng.uniform(0, 1, (n, 2))
    ours = _np(scatter.sample_hg(_v(wi), g, mi.Point2f(_f(u[:, 0]), _f(u[:, 1]))))
    med = mi.load_dict({"type": "heterogeneous", "phase": {"type": "hg", "g": g},
                        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((2, 2, 2, 1), np.float32))}})
    mei = dr.zeros(mi.MediumInteraction3f, n)
    mei.wi = _v(wi)
    mei.sh_frame = mi.Frame3f(mei.wi)
    wo, _, pdf = med.phase_function().sample(mi.PhaseFunctionContext(None), mei, _f(u[:, 0]),
                                              mi.Point2f(_f(u[:, 0]), _f(u[:, 1])))
    theirs = _np(wo)
    # The same inverse CDF: the same angle to wi for the same u_x (phi's origin is the frame's).
    np.testing.assert_allclose(np.sum(ours * wi, 1), np.sum(theirs * wi, 1), atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0, atol=1e-5)
    # Mitsuba's pdf is the phase function at the drawn direction: ours evaluates it there.
    np.testing.assert_allclose(phase.hg_ref(np.sum(ours * wi, 1), g), np.array(pdf), rtol=2e-3, atol=1e-6)


def _env_emitter(kind, tmp_path):
    if kind == "constant":
        return mi.load_dict({"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}})
    return mi.load_dict({"type": "envmap", "filename": envmap_exr(tmp_path / "sky.exr")})


def _quadrature(env, wi, g, n_theta=400, n_phi=800):
    """int p(wi . w) L(w) dw over the sphere, midpoint rule in (cos theta, phi) (dw = dcos dphi)."""
    c = -1 + (np.arange(n_theta) + 0.5) * 2 / n_theta
    ph = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    C, P = np.meshgrid(c, ph, indexing="ij")
    s = np.sqrt(1 - C * C)
    w = np.stack([s * np.cos(P), s * np.sin(P), C], -1).reshape(-1, 3)
    si = dr.zeros(mi.SurfaceInteraction3f, w.shape[0])
    si.wi = -_v(w)
    L = _np(env.eval(si))
    p = phase.hg_ref(w @ wi, g)
    return (p[:, None] * L).sum(0) * (2 / n_theta) * (2 * np.pi / n_phi)


@pytest.mark.parametrize("kind, g", [("constant", 0.3), ("envmap", 0.0), ("envmap", 0.7), ("envmap", -0.5)])
def test_env_weights_are_unbiased(tmp_path, kind, g):
    # E[sum_k W_k] = int p L dw for every estimator the sampler implements (no shadow: T = 1).
    env = _env_emitter(kind, tmp_path)
    wi = np.array([0.3, 0.5, -0.81])
    wi /= np.linalg.norm(wi)
    n, k = 200_000, 2
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(7, n)
    dirs = scatter.env_directions(env, _v(np.tile(wi, (n, 1))), mi.Point3f(0.0, 0.0, 0.0), g,
                                  lambda: sampler.next_2d(True), k, True)
    assert len(dirs) == (k if kind == "constant" else 2 * k)  # the emitter strategy only for an envmap
    total = sum(_np(weight) for _, weight in dirs)
    est, se = total.mean(0), total.std(0) / np.sqrt(n)
    ref = _quadrature(env, wi, g)
    assert np.all(np.abs(est - ref) < 4 * se + 2e-3 * ref), (est, ref, se)
    if kind == "constant":  # phase sampling of a constant sky: each weight is L / K exactly
        np.testing.assert_allclose(np.broadcast_to(total, (n, 3)), np.tile([0.2, 0.3, 0.4], (n, 1)), rtol=1e-5)


def test_sample_rng_gives_every_sample_fresh_uniform_numbers():
    # One ray's samples (its segments j = 0, 1, ... of its first piece) under one seed: uniform, uncorrelated from
    # one sample to the next; the same segments of its second piece, and of another ray's seed (one bit apart),
    # give other numbers; the same (seed, piece, j) gives the same numbers (the adjoint's replay draws them again).
    from scipy import stats

    n = 20000
    j = mi.Float(np.arange(n, dtype=np.float32))
    seed = mi.UInt64(0x1234567890ABCDEF)
    u = np.array(scatter.sample_rng(seed, (0, j)).next_float32(), np.float64)
    again = np.array(scatter.sample_rng(seed, (0, j)).next_float32(), np.float64)
    u1 = np.array(scatter.sample_rng(seed, (1, j)).next_float32(), np.float64)
    u2 = np.array(scatter.sample_rng(mi.UInt64(0x1234567890ABCDEE), (0, j)).next_float32(), np.float64)
    assert np.array_equal(u, again)
    for v in (u, u1, u2):
        assert stats.kstest(v, "uniform").pvalue > 1e-4
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.03  # 4 standard errors of n = 20000
    assert abs(np.corrcoef(u, u1)[0, 1]) < 0.03 and abs(np.corrcoef(u, u2)[0, 1]) < 0.03
    assert np.mean(u == u1) < 1e-3 and np.mean(u == u2) < 1e-3
    assert len(np.unique(u)) > 0.99 * n  # (float32's 2^23 values: a few ties by chance, 24 expected)


def _sphere_scene(rng):
    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32)
    d = scene({"type": "raycast"}, shape="sphere", env=("constant", 0.2))
    d["medium_shape"]["interior"]["sigma_t"] = {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                                "to_world": d["medium_shape"]["interior"]["sigma_t"]["to_world"]}
    d["medium_shape"]["interior"]["scale"] = 2.0
    return mi.load_dict(d)


@pytest.mark.parametrize("exit", ["grid box", "sphere"])
def test_source_matches_twin(rng, exit):
    sc = _sphere_scene(rng)
    grid = find_grid(sc)
    n = 3000
    x = _unit(rng, n) * 0.79 * rng.uniform(0.0, 1.0, (n, 1)) ** (1 / 3)  # inside the sphere of radius 0.8
    x[:5] = [[0, 0, 0], [0.5, 0, 0], [0, -0.5, 0.25], [0.0, 0.0, 0.79], [-0.25, 0.25, -0.25]]  # exact points
    wi = _unit(rng, n)
    dirs = [(_unit(rng, n), rng.uniform(0, 1, (n, 3))) for _ in range(3)]
    dirs[0][0][:3] = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]  # axis-parallel shadow rays
    lights = [Light("directional", (0.3, -1.0, -0.4), (0.8, 0.8, 0.7)), Light("point", (2.5, 2.0, 3.0), (6, 6, 6))]
    dt = grid.voxel_length / 8
    ex = None if exit == "grid box" else scatter.ShapeExit(sc, grid.shape, grid.medium)
    src = scatter.make_source(grid, lights, 0.7, 0.4, mi.Float(dt), exit=ex)
    given = [(_v(w), mi.Color3f(*np.asarray(c, np.float32).T)) for w, c in dirs]
    src = scatter.with_environment(src, grid, lambda x, wi, sample: given, 0.7, mi.Float(dt), ex)
    ours = _np(src(mi.Point3f(*x.T.astype(np.float32)), _v(wi)))
    ref = source_ref(grid, x, wi, 0.7, 0.4, dt, lights, dirs, sphere=None if ex is None else ((0, 0, 0), 0.8))
    # float32 positions and segment ends against float64: a segment count may differ by one at
    # an exit (a piece of at most dt^2-order weight); 2e-3 absolute on sources of order 1.
    err = np.abs(ours - ref)
    assert err.max() < 2e-3 and err.mean() < 1e-4, (err.max(), err.mean())
    # The twin can tell the exits apart (else this test could not fail)
    other = source_ref(grid, x, wi, 0.7, 0.4, dt, lights, dirs, sphere=((0, 0, 0), 0.8) if ex is None else None)
    assert np.abs(other - ref).max() > 0.05


def test_march_with_environment_matches_twin(rng):
    sc = _sphere_scene(rng)
    grid = find_grid(sc)
    opts = RaycastOptions.parse({"samples_per_voxel": 4.0, "termination": 0.0})
    n = 2000
    o = _unit(rng, n) * 3.0
    d = rng.uniform(-0.7, 0.7, (n, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dirs = [(_unit(rng, n), rng.uniform(0, 1, (n, 3))) for _ in range(2)]
    dt = grid.voxel_length / 2
    given = [(_v(w), mi.Color3f(*np.asarray(c, np.float32).T)) for w, c in dirs]
    # the same directions at every sample of a ray, so that the twin can be handed them
    src = scatter.with_environment(scatter.make_source(grid, (), 0.8, 0.0, mi.Float(dt)), grid,
                                   lambda x, wi, sample: given, 0.8, mi.Float(dt))
    comp = composite.make(opts.compositing, opts.accumulation_bits, opts.rounding, opts.termination, True)
    C, T, _ = march(MarchPlan(grid, opts, comp, source=src), mi.Point3f(*o.T.astype(np.float32)), _v(d),
                    mi.Float(np.inf), True)

    def twin_source(x, wi):  # the ray's own directions: the twin's rays are the same N rays
        return source_ref(grid, x, wi, 0.8, 0.0, dt, (), dirs)

    C_ref, T_ref = march_ref(grid, opts, o, d, source=twin_source)
    assert np.abs(_np(C) - C_ref).max() < 2e-3
    assert np.abs(np.array(T) - T_ref).max() < 1e-3
    assert C_ref.max() > 0.05  # there is scattered light


#: review317: 8 x 8 (16 x 16 before: the envmap case 79 s, 46 s at 16 x 16 against 17 s, 8 s at 8 x 8, alternated
#: in one process, a 2-core machine at a load of about 22). The
#: verdicts' level (alpha, Sidak over the pixels) is the same at either size, so is their false-failure rate; the
#: term left out is found as surely (the issue's scene: image mean p 1.1e-14 at 8 x 8, 1.3e-18 at 16 x 16; the
#: envmap 8.8e-18, isotropic 4e-13, sphere 2.3e-14 at 8 x 8; each test's level 2.5e-4). What is given up: the
#: image mean of a quarter of the pixels has twice the standard error, so a bias half the smallest one that
#: 16 x 16 would find is no longer found.
RES = 8
BATCHES, SPP = 8, 128


def _agreement(kw, *, env_samples=1):
    vp_scene = mi.load_dict(scene({"type": "volpath", "max_depth": 2}, res=RES, **kw))
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=500)
    floor = sample_bound(vp_scene, find_grid(vp_scene)) / (BATCHES * SPP)

    def verdict(k):
        rs = mi.load_dict(scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0,
                                 "env_samples": k}, res=RES, **kw))
        rc = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
        return agreement(rc, vp, alpha=0.001, floor=floor)[0]

    return verdict(env_samples), verdict(0)


# slow tier (session 34): the cube's cases; the default run keeps the environment's single scattering against volpath
# (and its term left out told apart) in [sphere medium] (the constant sky and sun, the blob in a sphere), the
# envmap's estimators unbiased (phase and emitter sampling, isotropic and HG) in
# tests/march/test_env_scatter.py::test_env_weights_are_unbiased and the march with them against its twin in
# ::test_march_with_environment_matches_twin
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) for c in (
    "constant + directional (the issue's scene)", "envmap", "envmap, isotropic")] + ["sphere medium"])
def test_environment_scattering_agrees_with_volpath(tmp_path, case):
    kw = {"constant + directional (the issue's scene)": {},
          "envmap": {"env": ("envmap", envmap_exr(tmp_path / "sky.exr")), "directional": False},
          "envmap, isotropic": {"env": ("envmap", envmap_exr(tmp_path / "sky.exr")), "g": 0.0},
          "sphere medium": {"shape": "sphere"}}[case]
    with pytest.warns(UserWarning, match="env_samples=0"):
        ok, off = _agreement(kw)
    assert ok.passed, f"{case}: {ok}"
    assert not off.passed, f"{case}: the environment's term left out passed too: {off}"


def test_scenes_without_environment_scattering_build_no_env_work(monkeypatch):
    # No environment, or albedo 0, or env_samples=0: the directions are never drawn, so the
    # kernel traces no environment term (and the sampler is not asked for them).
    def refuse(*a, **k):
        raise AssertionError("env_draw called")

    monkeypatch.setattr(rcq.renderer, "env_draw", refuse)
    for kw, k in [({"env": None}, 1), ({"albedo": 0.0}, 1), ({}, 0)]:
        s = mi.load_dict(scene({"type": "raycast", "env_samples": k}, res=4, **kw))
        with pytest.warns(UserWarning) if k == 0 else _nowarn():
            mi.render(s, spp=1)


class _nowarn:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def test_environment_scattering_is_reproducible_and_zero_for_a_black_sky():
    # The same seed gives the same image (the per-sample streams come from the sampler's seed);
    # another seed another one; a sky of radiance 0 adds exactly nothing to the delta light's image.
    s = mi.load_dict(scene({"type": "raycast"}, res=8))
    a, b, c = (np.array(mi.render(s, spp=2, seed=k)) for k in (5, 5, 6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # (review261: a sky of radiance 0 is known black, so env_samples=0 leaves nothing out there and is not warned
    # of; a sky that is not black still is)
    black = mi.load_dict(scene({"type": "raycast", "jitter": False}, res=8, env=("constant", 0.0)))
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*env_samples=0")
        off = mi.load_dict(scene({"type": "raycast", "jitter": False, "env_samples": 0}, res=8,
                                 env=("constant", 0.0)))
        ref = np.array(mi.render(off, spp=1, seed=0))
    np.testing.assert_array_equal(np.array(mi.render(black, spp=1, seed=0)), ref)
    with pytest.warns(UserWarning, match="env_samples=0"):
        lit = mi.load_dict(scene({"type": "raycast", "jitter": False, "env_samples": 0}, res=8,
                                 env=("constant", 0.5)))
        mi.render(lit, spp=1, seed=0)


# slow tier (session 34): [sphere]; the default run keeps the environment term's reverse mode against forward mode
# (its shadow marches' adjoint left out told apart) in [cube], and the sphere's exit of the environment's source
# against its twin in tests/march/test_env_scatter.py::test_source_matches_twin[sphere]
@pytest.mark.parametrize("shape", ["cube", pytest.param("sphere", marks=pytest.mark.slow)])
def test_environment_scattering_gradient_reverse_agrees_with_forward(rng, shape):
    # The environment's term in reverse mode (the replay walks each direction's shadow march again,
    # the directions drawn again from the sampler's clone) against forward-mode AD through mi.render
    # (no shared gradient code), along a random direction: <w, J v> = <J^T w, v>.
    data = np.random.default_rng(3).uniform(0.2, 1.0, (5, 6, 4)).astype(np.float32)

    def make():
        d = scene({"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0}, res=6, shape=shape,
                  directional=False, scale=2.0, g=0.3)
        d["medium_shape"]["interior"]["sigma_t"] = {
            "type": "gridvolume", "data": mi.TensorXf(data[..., None]),
            "to_world": d["medium_shape"]["interior"]["sigma_t"]["to_world"]}
        s = mi.load_dict(d)
        p = mi.traverse(s)
        return s, p, next(k for k in p.keys() if k.endswith("sigma_t.data"))

    s, params, key = make()
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(s, params=params, spp=2, seed=4)
    assert float(np.array(img).mean()) > 0.01
    w = rng.uniform(0, 1, img.shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w)))
    g = np.array(dr.grad(params[key]), dtype=np.float64)
    s, params, key = make()
    v = rng.normal(size=g.shape).astype(np.float32)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], mi.TensorXf(v))
    img = mi.render(s, params=params, spp=2, seed=4)
    dr.forward_to(img)
    fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))
    rev = float(np.sum(g * v))
    print(f"{shape}: forward {fwd:.7g} reverse {rev:.7g}")
    assert abs(fwd - rev) < 1e-4 * np.sum(np.abs(g * v))
    # Deliberately wrong: the environment's shadow marches left out of the replay.
    original = rcq.renderer.with_environment

    def without_env_adjoint(*a, **k):
        src = original(*a, **k)
        src.backward = lambda *b: None
        if hasattr(src, "replay"):  # (SHARE_REPLAY_T's replay: its adjoint left out too)
            del src.replay
        return src

    try:
        rcq.renderer.with_environment = without_env_adjoint
        s, params, key = make()
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(s, params=params, spp=2, seed=4)
        dr.backward(dr.sum(img * mi.TensorXf(w)))
        wrong = np.array(dr.grad(params[key]), dtype=np.float64)
    finally:
        rcq.renderer.with_environment = original
    # The whole gradient, not its projection on v: a random v can be nearly orthogonal to the
    # environment's share (CI drew one where the projections differed by 0.2 %).
    missing = np.linalg.norm(wrong - g) / np.linalg.norm(g)
    print(f"{shape}: the environment's share of the gradient {missing:.3g}")
    assert missing > 1e-2, missing
