r"""review241: the single-scattering replay walks each shadow ray twice, not three times (issue 17, goal 3).

A user differentiates a scattering medium (physical mode, albedo > 0, a sun, or a constant environment with
``env_samples`` 1) in reverse mode. Reverse mode's replay of each camera sample computed its source J (a shadow walk
per light for T_l, detached), then ``source.backward`` walked each shadow ray again for T_l and a third time for its
adjoint (the weight -(w_c . alb p E_l) T_l on each segment's optical depth). Now
(:data:`rcq.march.scatter.SHARE_REPLAY_T`) the replay takes ``source.replay``: J and an ``after(w_c)`` that keeps
the T_l of that J, so the second walk is gone. Measured (BENCHMARKS.md, "review241"; 2 shared cores, load 12-16,
alternated in one process, 64^2, ``benchmarks/review241_grad.py``): the gradient / forward render of the blob under
a sun, constant albedo + sigma_t.data 7.25 -> 6.52, albedo gridvolume + sigma_t.data 8.64 -> 7.89, sigma_t.data
alone 6.66 -> 6.07, under the constant environment 11.40 -> 10.01.

The gradients should not change but for the scatter-adds' order: the kept T_l is the same expression of the same
inputs, and the source's products are formed in the same order (``p * T_l * E``, ``-(w_c . (p * E * alb)) * T_l``).
The tests: both switch settings give the same gradients (within the reordering's bound) (sun and environment; a
constant albedo and an albedo gridvolume asked too); the number of shadow walks traced (the structural claim: a
forward render traces one walk per shadow ray, the gradient the backward's primal one plus the replay's three
before, two now); and review188's float64 twin's central difference of two scattering media (the media's shadow
walk, ``MediaExit``) with the switch on, within its 2e-4.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.scatter as scatter_module
from tests.test_review181 import KEY, _backward, _rays
from tests.test_review188 import _scene

T = mi.ScalarTransform4f
MED = "object.interior_medium."

pytestmark = [pytest.mark.filterwarnings("ignore:the medium's scale"),
              pytest.mark.filterwarnings("ignore:albedo 0.6 and an environment emitter"),
              pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium")]


def _blob(albedo_grid: bool, sun: bool = True, env: bool = False, n: int = 8, res: int = 6):
    """A cube of a smooth sigma_t blob (grad_albedo_cost.py's, smaller) under a sun and/or a constant sky."""
    box = T().translate(-1).scale(2.0)
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1) - 0.5
    sigma = (0.2 + 2.0 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.05)).astype(np.float32)[..., None]
    alb = (0.3 + 0.5 * np.random.default_rng(0).random((n // 2, n // 2, n // 2, 1))).astype(np.float32)
    d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": 1 if env else 0},
         "object": {"type": "cube", "bsdf": {"type": "null"},
                    "interior": {"type": "heterogeneous",
                                 "albedo": {"type": "gridvolume", "to_world": box, "grid": mi.VolumeGrid(alb)}
                                 if albedo_grid else 0.6,
                                 "sigma_t": {"type": "gridvolume", "to_world": box, "grid": mi.VolumeGrid(sigma)}}},
         "sensor": {"type": "perspective", "fov": 45,
                    "to_world": T().look_at(target=[0, 0, 0], origin=[0.5, 0.7, 4], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "pixel_format": "rgb"},
                    "sampler": {"type": "independent", "sample_count": 2}}}
    if sun:
        d["sun"] = {"type": "directional", "direction": [0.3, -1, -0.5], "irradiance": 2.0}
    if env:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}}
    return mi.load_dict(d)


def _gradient(scene, keys):
    """Each key's gradient of the image's sum weighted by a fixed ramp (mi.render + dr.backward, seed 3)."""
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params, seed=3)
    w = mi.TensorXf(np.linspace(0.5, 1.5, dr.width(img)).astype(np.float32).reshape(img.shape))
    dr.backward(dr.sum(img * w, axis=None))
    out = [np.array(dr.grad(params[k])) for k in keys]
    for k in keys:
        dr.disable_grad(params[k])
    params.update()
    return out


# slow tier (session 35): [False-True-False] and [True-True-True] (the sun and sky together, 1.4 s cold); the default
# run keeps the gradients equal with the shared transmittances on and off under a sun with an albedo gridvolume in
# [True-True-False] and under the sky with a constant albedo in [False-False-True]
@pytest.mark.parametrize("albedo_grid,sun,env", [pytest.param(False, True, False, marks=pytest.mark.slow),
                                                 (True, True, False), (False, False, True),
                                                 pytest.param(True, True, True, marks=pytest.mark.slow)])
def test_shared_transmittances_give_the_same_gradients(albedo_grid, sun, env, monkeypatch):
    """The sigma_t.data and albedo gradients with SHARE_REPLAY_T on and off are equal (a sun, a constant sky with
    env_samples 1, both; a constant albedo and an albedo gridvolume), and not all zero. The kernels' values are the
    same bits; the gradients' scatter-adds go to Dr.Jit's per-thread copies, whose split of the work among threads
    varies with the load, so each voxel's sum may come out in another order: up to (terms - 1) float32 roundings
    of its terms' size. Bound 1e-5 of the largest |g| (170 eps: a reordering of some hundred terms as large as the
    largest gradient; measured 0 here, up to 2e-7 of max |g| at 64^2 under load). A replay whose kept T_l is 1 %
    off fails it."""
    keys = [MED + ("albedo.data" if albedo_grid else "albedo.value.value"), MED + "sigma_t.data"]
    scene = _blob(albedo_grid, sun, env)
    on = _gradient(scene, keys)
    monkeypatch.setattr(scatter_module, "SHARE_REPLAY_T", False)
    off = _gradient(scene, keys)
    for a, b in zip(on, off, strict=True):
        scale = float(np.max(np.abs(b)))
        print(f"max |on - off| {float(np.max(np.abs(a - b))):.3g} of max |g| {scale:.3g}")
        assert scale > 0.0
        assert np.max(np.abs(a - b)) <= 1e-5 * scale


# slow tier (session 36): [True-True]; the default run keeps the replay's shadow walks falling by one forward count
# for a sun in [True-False] and for the sky in [False-True] (both together add their counts)
@pytest.mark.parametrize("sun,env", [(True, False), (False, True), pytest.param(True, True, marks=pytest.mark.slow)])
def test_the_replay_walks_each_shadow_ray_twice(sun, env, monkeypatch):
    """The shadow walks traced (calls of :func:`rcq.march.scatter.shadow_transmittance`, the grid's box march):
    a forward render's count F is one walk per shadow ray (times however often Dr.Jit traces its loop); the
    replay's are 3 F before (the colour's walk, T again, the adjoint), 2 F now, so the gradient's count falls by F
    (measured: a sun 8 -> 6 with F = 2; the sky 10 -> 8, its backward's primal walking twice; both 20 -> 16,
    F = 4). Before this change the count with the switch on was the switch off's."""
    calls = [0]
    real = scatter_module.shadow_transmittance

    def counted(*args, **kwargs):
        calls[0] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(scatter_module, "shadow_transmittance", counted)
    scene = _blob(False, sun, env)
    key = [MED + "sigma_t.data"]
    with dr.suspend_grad():
        dr.eval(mi.render(scene, seed=3))
    forward, calls[0] = calls[0], 0
    _gradient(scene, key)
    now, calls[0] = calls[0], 0
    monkeypatch.setattr(scatter_module, "SHARE_REPLAY_T", False)
    _gradient(scene, key)
    before = calls[0]
    print(f"forward {forward}, gradient before {before}, now {now}")
    assert forward > 0
    assert before - now == forward


def test_two_scattering_media_match_the_float64_twin_with_the_shared_transmittances(monkeypatch):
    """review188's two media (A, B, A along x; the media's shadow walk through every volume): medium A's
    sigma_t.data gradient with SHARE_REPLAY_T on is the switch off's within 1e-5 of its largest entry
    (test_shared_transmittances_give_the_same_gradients's bound). Session 37: the float64 twin's central difference
    of the switch on (its default), within review188's 2e-4, is
    tests/test_review188.py::test_each_scattering_medium_has_its_data_gradient_through_every_shadow_ray[A]'s, the
    same scene, rays and medium (this test ran it once more: 5.5 s cold)."""
    assert scatter_module.SHARE_REPLAY_T is True  # (what review188's twin check runs with)
    scene = _scene()
    o, d, dL = _rays()
    key = KEY["A"]
    g = _backward(scene, [key], o, d, dL)[key]
    monkeypatch.setattr(scatter_module, "SHARE_REPLAY_T", False)
    g_off = _backward(scene, [key], o, d, dL)[key]
    assert np.max(np.abs(g_off)) > 0
    assert np.max(np.abs(g - g_off)) <= 1e-5 * np.max(np.abs(g_off))
