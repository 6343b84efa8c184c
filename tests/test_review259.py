r"""review259 (issue 17, goal 3): a reverse-mode gradient that marches no primal of its own.

A user differentiates an image under a sky (single scattering, the environment's directions drawn per sample):
the gradient takes ``seed_grad``'s rays, not the image's, so ``VolumeRenderer.backward`` marched a primal of its own
(shadow walks and all) before the replay, only to learn each ray's final C and T_N: 4.12 to 4.85 forward renders
(``benchmarks/review259_grad.py``, the sky at 24^3, 64^2). Now (:data:`rcq.renderer.TAU_WALK`) the replay runs first
with each depth's weight cut to its part known at the segment, :math:`P_i = \delta C\cdot(T_{i+1}c_i + C_{\le i})`,
storing each ray's :math:`K = \delta C\cdot C + \delta T\,T_N` as it goes, and a walk of the camera rays for the
depths alone (no colour, no source, no shadow rays) adds :math:`-K\,\partial\tau_i/\partial\theta`: 3.71 forward
renders (0.77 of before; 0.67 at 64^3, 128^2).

**The bound** (:mod:`rcq.march.adjoint`, "Without a primal"). Each segment's two terms :math:`P_i\,\partial\tau_i`
and :math:`-K\,\partial\tau_i` are float32 products within :math:`8u` of themselves (u = 2^-24: the dot product's
three products and two adds, the compensated partial sum, the product with the depth's derivative and with the
corner weight), and :math:`|P_i|, |K| \le B = \|\delta C\,c_{max}\|_1 + |\delta T|` (channel by channel
:math:`T_{i+1} c_i + C_{\le i} \le c_{max}`, :math:`T_N \le 1`), where today's one term :math:`w_i\,\partial\tau_i`
has :math:`|w_i| \le B` too. A voxel's gradient is a float32 sum of its n terms (:math:`\gamma_n`, Higham 4.2), so
both paths are within :math:`(\gamma_{2n} + 8u)\,2 M_k` of the exact sum, :math:`M_k = \sum_{rays} B \sum_i
|\partial\tau_i/\partial v_k|`, and of each other by twice that. Physical data: :math:`\partial\tau_i/\partial v_k =
s\,\ell_i\,w_{ik} \ge 0`, so :math:`M_k = \partial(\sum_{rays} B\,\tau_{ray})/\partial v_k`, read off the float64
twin by a central difference (the total depth is linear in the data: exact but for rounding). What it means: today's
error is relative to the tail (:math:`|w_i|`, tiny behind a near-opaque front), the split's to K: the voxels behind a
near-opaque front (T down to 1e-53 here) lose digits. Measured against the twin's central differences (seed 5): the
near-opaque case's largest error 1.0e-6 of max|fd| before, 9.3e-6 after; per entry (entries down to 6e-6 of the
largest) 3.2e-5 before, 3.9e-2 after; the fog (scale 1e-7) and the middle case (T down to 0.017) unchanged
(2.3e-7 -> 2.6e-7 of max|fd|). The gain is a forward render (the primal's shadow walks), so the switch stays on where
single scattering marches a primal of its own, and only there (in TF mode the walk's scatter-adds cost more than the
primal they replace: 1.5 times the jittered TF gradient's time, left off).

Each check can fail: K's sign flipped (:attr:`VolumeRenderer.tau_walk_flip`) or a walk that stops some segments
early (its termination's depth lowered) leaves the bound and the twin by orders of magnitude.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as R
from rcq.march.march_ref import march_ref
from rcq.march.scatter_ref import source_ref
from tests.conftest import grid_scene
from tests.test_gradients import ENV, SUN, _central, _rays, _reverse

U = 2.0**-24
KEY = "cube.interior_medium.sigma_t.data"
ALBEDO = 0.6
SUN_E = np.array(SUN["irradiance"]["value"], np.float64)


#: the grid of the twin's central differences (each entry two twin losses with the sun's shadow walks, and two for the
#: bound's M). Session 34: 3 x 4 x 5 (60 entries) in place of 4 x 5 x 6 (120; the module docstring's measured
#: numbers are its), as review317 took for test_gradients: [near-opaque] 30 s -> 12 s here (alternated in one
#: process, load 9-11); it passes on seeds 1, 2, 3, 11 (largest error 5.7e-6 of max|fd|, 6.5e-6 of the bound) and
#: with K's sign flipped (tau_walk_flip) fails, 51 times max|fd| off (106 times the bound)
SHAPE = (3, 4, 5)


def _make(scale, termination=0.0, spv=2.0):
    data = np.random.default_rng(3).uniform(0.2, 1, SHAPE).astype(np.float32)
    d = grid_scene(data, integrator={"type": "raycast", "termination": termination, "samples_per_voxel": spv},
                   res=(8, 8), env=ENV.tolist(), scale=scale, albedo=ALBEDO,
                   to_world=mi.ScalarTransform4f().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    d["sun"] = SUN
    return mi.load_dict(d)


def _twin(scene, o, d, grid, dL=None, termination=None):
    """The float64 twin: march_ref with the sun's single scattering (source_ref, isotropic phase, the kernel's
    shadow step); ``(C, T)``, or with ``dL`` the loss sum dL . (C + T ENV)."""
    ren = scene.integrator().renderer
    lights, view = ren._lights_and_view(scene)
    opts = ren.options if termination is None else ren.options.with_(termination=termination)
    dt = grid.voxel_length / min(opts.shadow_samples_per_voxel, opts.samples_per_voxel)
    C, T = march_ref(grid, opts, o, d, lights=lights, view=view,
                     source=lambda x, wi: source_ref(grid, x, wi, ALBEDO, 0.0, dt, lights))
    return (C, T) if dL is None else float(np.sum(dL * (C + T[:, None] * ENV)))


def _twin_T(scene, o, d, grid):
    """The twin's T_N alone, no termination: march_ref without the source (its T is the same floats: the source adds
    to C only; review269: a third of each case's time went to the bound's shadow walks)."""
    ren = scene.integrator().renderer
    return march_ref(grid, ren.options.with_(termination=0.0), o, d)[1]


def _per_data(scene, f, h):
    """Central differences of f(grid) in each data entry (the grid's data moved and put back)."""
    grid = scene.integrator().renderer.grid(scene)
    d0 = grid.data.copy()

    def at(x):
        grid.data = x
        try:
            return f(grid)
        finally:
            grid.data = d0
    return _central(at, d0.astype(np.float64), h).ravel()


def _bound(scene, o, d, dL):
    r"""Per entry, :math:`(\gamma_{2n} + 8u)\,2 M_k` (the module docstring): B per ray from the sun's bound on the
    colour (albedo E / 4 pi, isotropic, shadow T <= 1) and dT = dL . ENV; M from the twin's total depths (no
    termination: more segments, a larger M); n the most segments a ray takes (samples per unit length times the
    box's diagonal) times the rays."""
    c_max = ALBEDO * SUN_E / (4 * np.pi)
    B = dL @ c_max + np.abs(dL @ ENV)
    M = _per_data(scene, lambda g: float(np.sum(B * -np.log(_twin_T(scene, o, d, g)))), 1e-3)
    grid = scene.integrator().renderer.grid(scene)
    f = scene.integrator().renderer.options.samples_per_voxel
    n = o.shape[0] * (int(np.ceil(np.sqrt(3) * 2 * 1.2 / (grid.voxel_length / f))) + 2)
    gamma = 2 * n * U / (1 - 2 * n * U)
    return (gamma + 8 * U) * 2 * np.abs(M), M


CASES = {"near-opaque": (60.0, 1e-5), "fog": (1e-7, 0.1), "middle": (2.0, 1e-5)}


# slow tier (session 34): the default run keeps the gradient without a primal against the twin, its bound and
# today's path in tests/test_review259.py::test_the_gradient_without_a_primal_matches_the_twin_and_todays_path
# [near-opaque] (the hard case: T down to 1e-53, where the split loses digits; the same code and checks)
@pytest.mark.parametrize("case", ["near-opaque", pytest.param("fog", marks=pytest.mark.slow),
                                  pytest.param("middle", marks=pytest.mark.slow)])
def test_the_gradient_without_a_primal_matches_the_twin_and_todays_path(rng, case, monkeypatch):
    """A sunlit scattering medium (albedo 0.6), the gradient of sum dL . L in its data from
    ``renderer.backward`` without a sampler (no kept state: a primal of its own before review259): with
    TAU_WALK on, within 2e-4 of max|fd| of the float64 twin's central differences (test_gradients' TOL), each
    entry within 1e-3 of its own difference plus the bound plus the difference's rounding 8 eps |L| / h (the fog's
    step 0.1: the loss is linear there; at 1e-5 its rounding was 3e-3 of the entries), and within twice the bound of
    today's path (TAU_WALK off) entry by entry. The near-opaque case reaches T = 1e-53."""
    scale, h = CASES[case]
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    calls = []
    walk = R.VolumeRenderer._depths_walk

    def counted(self, *a, **k):
        calls.append(1)
        return walk(self, *a, **k)

    monkeypatch.setattr(R.VolumeRenderer, "_depths_walk", counted)
    g = {}
    for on in (False, True):
        monkeypatch.setattr(R, "TAU_WALK", on)
        g[on] = _reverse(_make(scale), KEY, o, d, dL).ravel()
    assert len(calls) == 1  # (on: the walk; off: none)
    scene = _make(scale)
    fd = _per_data(scene, lambda grid: _twin(scene, o, d, grid, dL), h)
    bound, _ = _bound(scene, o, d, dL)
    # the twin's own rounding: each loss within 8 eps |L| (eps = 2^-53; test_gradients' measure), so a central
    # difference errs by 8 eps |L| / h whatever the entry (a voxel that only the shadow rays of a near-opaque ray read
    # has a gradient of 1e-31, its difference 0: seed 2069381859)
    rounding = 8 * 2.0**-53 * abs(_twin(scene, o, d, scene.integrator().renderer.grid(scene), dL)) / h
    if case == "near-opaque":
        assert _twin(scene, o, d, scene.integrator().renderer.grid(scene))[1].min() < 1e-40
    for on in (False, True):
        err = np.abs(g[on] - fd)
        print(f"{case} TAU_WALK={on}: max|g - fd| / max|fd| {err.max() / np.abs(fd).max():.2e}, "
              f"max (|g - fd| - 1e-3 |fd|) / (bound + rounding) "
              f"{np.max((err - 1e-3 * np.abs(fd)) / (bound + rounding)):.2e}")
        assert err.max() < 2e-4 * np.abs(fd).max(), on
        assert np.all(err <= 1e-3 * np.abs(fd) + bound + rounding), on
    diff = np.abs(g[True] - g[False])
    print(f"{case}: max |on - off| / (2 bound) {np.max(diff / np.maximum(2 * bound, 1e-300)):.2e}")
    assert np.all(diff <= 2 * bound)


def _sky_scene(termination=1e-3, options=None):
    data = np.random.default_rng(4).uniform(0.0, 2.0, (9, 10, 11)).astype(np.float32)
    data[:, :, :3] = 0.0  # (an empty slab: skipped)
    integ = {"type": "raycast", "env_samples": 1, "termination": termination, "samples_per_voxel": 1.5,
             **(options or {})}
    sensor = {"type": "perspective", "fov": 40,
              "film": {"type": "hdrfilm", "width": 20, "height": 14, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 2},
              "to_world": mi.ScalarTransform4f().look_at(origin=[1.4, 1.1, 3.2], target=[0, 0, 0], up=[0, 1, 0])}
    return mi.load_dict(grid_scene(data, integrator=integ, sensor=sensor, env=[0.4, 0.5, 0.6], scale=6.0,
                                   albedo=0.7))


def _render_gradient(monkeypatch, make, on, attrs=None, seed=3):
    """(gradient, the renderer's tau_walk_check, walks) of mi.render(scene, params) and dr.backward of
    sum(w * image), w in [0.2, 1]."""
    monkeypatch.setattr(R, "TAU_WALK", on)
    scene = make()
    ren = scene.integrator().renderer
    ren.tau_walk_check = []
    for k, v in (attrs or {}).items():
        setattr(ren, k, v)
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(scene, params, seed=seed)
    w = np.random.default_rng(7).uniform(0.2, 1.0, np.array(img).shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    return np.array(dr.grad(params[KEY]), np.float64).ravel(), ren.tau_walk_check


# slow tier (session 35): [sky]; the default run keeps the walk stopping where the replay stopped through mi.render,
# with jitter and an opacity AOV besides, in [sky, jitter, opacity]
@pytest.mark.parametrize("options", [pytest.param({}, marks=pytest.mark.slow), {"jitter": True, "opacity_aov": True}],
                         ids=["sky", "sky, jitter, opacity"])
def test_through_mi_render_the_walk_stops_where_the_replay_stopped(monkeypatch, one_thread, options):
    """Under a sky through ``mi.render`` (seed_grad's rays, early termination at 1e-3, skipping, jitter, an
    opacity AOV): one walk, whose rays' final compensated depths are the replay's bit for bit (the same segments
    stopped at), and a gradient within 1e-5 of today's path in l2 (measured 2e-7; the two sum the same terms in
    other splits, the bound above). A walk that stops some segments early (its termination's depth lowered
    10 %) and K's sign flipped both fail it."""
    make = lambda: _sky_scene(options=options)  # noqa: E731
    before, checks = _render_gradient(monkeypatch, make, False)
    assert checks == []
    after, checks = _render_gradient(monkeypatch, make, True)
    assert len(checks) == 1
    tau_replay, tau_walk = checks[0]
    assert np.array_equal(tau_replay, tau_walk)
    assert np.mean(np.exp(-tau_replay) < 1e-3) > 0.05  # (rays that stopped early are there)
    rel = np.linalg.norm(after - before) / np.linalg.norm(before)
    print(f"{options}: |on - off| / |off| {rel:.2e}")
    assert rel < 1e-5

    flipped, _ = _render_gradient(monkeypatch, make, True, {"tau_walk_flip": True})
    assert np.linalg.norm(flipped - before) / np.linalg.norm(before) > 0.1

    walk = R.VolumeRenderer._depths_walk

    def early(self, scene, ray, sampler, plan, *a):
        comp = type(plan.compositor).__new__(type(plan.compositor))
        comp.__dict__.update(plan.compositor.__dict__, tau_stop=0.9 * plan.compositor.tau_stop)
        import dataclasses
        return walk(self, scene, ray, sampler, dataclasses.replace(plan, compositor=comp), *a)

    monkeypatch.setattr(R.VolumeRenderer, "_depths_walk", early)
    dropped, checks = _render_gradient(monkeypatch, make, True)
    assert not np.array_equal(*checks[0])
    assert np.linalg.norm(dropped - before) / np.linalg.norm(before) > 1e-3


def test_the_walk_replaces_a_primal_only_where_one_was_marched(monkeypatch):
    """The walk runs where the backward marched a primal of its own with single scattering (the sky; a sun with
    ``primal_rays`` off), not where the forward render's kept state serves (a sun through mi.render), not in TF
    mode (its primal has no shadow walks: measured 1.5 times slower with the walk), not with the switch off."""
    sun = lambda: mi.load_dict({**grid_scene(  # noqa: E731
        np.random.default_rng(5).uniform(0, 2, (6, 7, 8)).astype(np.float32), scale=1.5, albedo=0.7,
        integrator={"type": "raycast"}, res=(10, 9)), "sun": SUN})

    def sun_other_rays():
        scene = sun()
        scene.integrator().primal_rays = False
        return scene

    def tf_other_rays():
        scene = mi.load_dict(grid_scene(np.random.default_rng(5).uniform(0, 2, (6, 7, 8)).astype(np.float32),
                                        integrator={"type": "raycast", "tf": "linear", "jitter": True,
                                                    "tf_points": "0 0 0 0 0; 1 1 0.5 0 0.6; 2 0 0.5 1 0.9"},
                                        res=(10, 9)))
        scene.integrator().primal_rays = False
        return scene

    # (session 36: the sky's one walk with the switch on and none with it off are left to
    # test_through_mi_render_the_walk_stops_where_the_replay_stopped, which asserts both under a sky)
    for make, on, walks in ((sun, True, 0), (sun_other_rays, True, 1), (tf_other_rays, True, 0)):
        _, checks = _render_gradient(monkeypatch, make, on)
        assert len(checks) == walks, (make, on)
