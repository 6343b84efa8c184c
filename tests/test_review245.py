r"""review245: the shadow walks' adjoint by packed corner sums (issue 17, goal 3 with single scattering).

A user differentiates a scattering medium (physical mode, albedo > 0, a sun or a constant sky with ``env_samples``
1) in reverse mode. The replay back-propagated each shadow segment's optical depth through Dr.Jit's AD: eight
scalar scatter-adds (atomic) per shadow lookup per camera sample, 5 to 6 forward renders of the gradient's 6 to 10
(BENCHMARKS.md, "review241", "Session 26"). Now (:data:`rcq.march.adjoint.SHADOW_SHARES`) the walk reads the
detached lookup and writes each segment's eight corner shares :math:`\omega\,[v > 0]\,s\,\ell\,W_c` as one packet
into a cell-major array (Expand mode), summed once after the replay and handed to the data's gradient
(:class:`rcq.march.adjoint.ShadowShares` derives why these are AD's terms). Measured (BENCHMARKS.md, "review245";
``benchmarks/review245_grad.py --res 64``): the replay's kernel 263-295 -> 82-91 ms on the blob under a sun, the
gradient / forward render of sigma_t.data 6.2 -> 3.2.

The tests: (1) the shadow adjoint alone (the camera samples' depths detached in both paths, so that only the shadow
walks' terms reach the data) equals AD's per voxel within the derived rounding bound, on the blob under a sun, under
the sky, in a sphere (the shape's walk), on a rotated and non-uniformly scaled grid, and for two media (the media's
walk), and the planted errors (a corner dropped, the segment's length 5 % long) break that bound; (2) the whole
gradient (camera samples, colour walks, albedo) with the switch on and off within review241's bound; (3) review188's
two scattering media against the float64 twin's central differences, and a corner dropped fails it; (4) an attached
scale's gradient (Mitsuba traverses ``scale`` as a float: reached through the renderer's inputs) equals AD's.

**The bound of (1).** Per voxel v both paths add the same m_v terms (one per shadow segment i whose cell has v for a
corner, the padded copies folded to v by the padding gather's adjoint), :math:`t_i = g_i W_i` with :math:`g_i =
\omega\,[v > 0]\,s\,\ell` the segment's and :math:`W_i \le 1` the corner's weight. Here :math:`g_i` takes 2
roundings, :math:`W_i` 5 (1 - f and two products), the term one more: within :math:`8\varepsilon|t_i|`
(:math:`\varepsilon = 2^{-24}`). AD forms :math:`g_i` in 3 and then, through each of the three lerps, the partials
:math:`g t` and :math:`g - g t` (not :math:`g(1 - t)`: the subtraction's rounding is relative to g, not to the
smaller term, measured 66 ulps of a term at t near 1), each level within :math:`2\varepsilon` of its input's size:
within :math:`9\varepsilon|g_i|` in all. Each path's sum of m_v terms in any order is within :math:`(m_v -
1)\varepsilon\sum|t_i|` of the exact sum of its terms (each partial sum's rounding is at most :math:`\varepsilon`
times the magnitudes so far). So

.. math::

    |g_{on} - g_{off}| \le 2(m_v - 1)\,\varepsilon\,S_v + 8\varepsilon S_v + 9\varepsilon S'_v
        \le 2(m_v + 4)\,\varepsilon\,S_v + 10\,\varepsilon\,S'_v,

:math:`S_v = \sum|t_i|`, :math:`S'_v = \sum|g_i|` over the terms of nonzero weight (first order, the last factors
rounded up), both and :math:`m_v` measured by the explicit path itself (``ShadowShares.term_magnitude``: each
term's magnitude, its segment's, or 1 per corner, summed the same way; rounded within :math:`m_v\varepsilon` of
themselves, which the rounded-up factors cover).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint_module
import rcq.march.march as march_module
import rcq.renderer
from tests.test_review167 import _columns
from tests.test_review181 import KEY, _backward, _grids, _rays
from tests.test_review188 import TOL, _twin_directional
from tests.test_review188 import _scene as _media_scene

T = mi.ScalarTransform4f
MED = "object.interior_medium."
EPS = 2.0**-24

pytestmark = [pytest.mark.filterwarnings("ignore:the medium's scale"),
              pytest.mark.filterwarnings("ignore:albedo 0.6 and an environment emitter"),
              pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium")]

#: the grid's placement beyond the unit cube's [-1, 1]^3: turned about a skew axis, scaled unevenly, moved
TURNED = T().translate([0.2, -0.1, 0.3]).rotate([0.3, 1.0, 0.2], 35.0).scale([1.3, 0.8, 1.1])


def _blob(sun=True, env=False, shape="cube", place=None, n=8, res=6):
    """test_review241's blob (a cube of a smooth sigma_t blob, constant albedo 0.6) under a sun and/or a constant
    sky; ``shape`` 'sphere': the medium in a ball of radius 0.9 inside the grid's box (the shape's shadow walk);
    ``place``: a transform of the grid and its cube (a rotated, scaled grid)."""
    place = T() if place is None else place
    box = place @ T().translate(-1).scale(2.0)
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1) - 0.5
    sigma = (0.2 + 2.0 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.05)).astype(np.float32)[..., None]
    obj = {"type": shape, "bsdf": {"type": "null"},
           "interior": {"type": "heterogeneous", "albedo": 0.6,
                        "sigma_t": {"type": "gridvolume", "to_world": box, "grid": mi.VolumeGrid(sigma)}}}
    if shape == "sphere":
        obj["radius"] = 0.9
    obj["to_world"] = place
    d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": 1 if env else 0}, "object": obj,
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
    out = [np.array(dr.grad(params[k]), dtype=np.float64) for k in keys]
    for k in keys:
        dr.disable_grad(params[k])
    params.update()
    return out


def _camera_detached(monkeypatch):
    """The camera samples' optical depths detached in the replay (both paths): only the shadow walks' adjoint (and
    no colour term: the source is detached anyway) reaches the data's gradient."""
    real = march_module._segment

    def segment(*args, **kwargs):
        tau, color, alpha, v_carried, after = real(*args, **kwargs)
        return dr.detach(tau), color, alpha, v_carried, after

    monkeypatch.setattr(march_module, "_segment", segment)
    # (review259's walk of the camera depths by cells reads d tau / d v from the cell, not tau's AD: the primal then)
    monkeypatch.setattr(rcq.renderer, "TAU_WALK", False)


def _counting(monkeypatch):
    """A list whose first entry counts the traced calls of ShadowShares.add (the explicit path taken)."""
    calls = [0]
    real = adjoint_module.ShadowShares.add

    def add(self, *args):
        calls[0] += 1
        return real(self, *args)

    monkeypatch.setattr(adjoint_module.ShadowShares, "add", add)
    return calls


CASES = {"sun": lambda: (_blob(), None), "sky": lambda: (_blob(sun=False, env=True), None),
         "sun and sky in a sphere": lambda: (_blob(env=True, shape="sphere"), None),
         "turned grid": lambda: (_blob(place=TURNED), None),
         "two media": lambda: (_media_scene(), _rays())}


def _shadow_gradient(case, which="A"):
    """The data gradient of ``case`` (flat, float64): through mi.render, or review188's two media by
    ``VolumeRenderer.backward`` of medium ``which``'s data (40 rays)."""
    scene, rays = CASES[case]()
    if rays is None:
        return _gradient(scene, [MED + "sigma_t.data"])[0]
    key = KEY[which]
    return _backward(scene, [key], *rays)[key]


def _bound(case, monkeypatch):
    """Per voxel, 2 (m_v + 4) eps S_v + 10 eps S'_v (the module docstring), from the explicit path's magnitudes and
    counts."""
    out = {}
    for mode in ("abs", "segment", "count"):
        monkeypatch.setattr(adjoint_module.ShadowShares, "term_magnitude", mode)
        out[mode] = _shadow_gradient(case)
    monkeypatch.setattr(adjoint_module.ShadowShares, "term_magnitude", None)
    S, S1, m = out["abs"], out["segment"], out["count"]
    assert np.all(S >= 0.0) and np.all(S1 >= (1.0 - 1e-5) * S) and np.all(m == np.round(m))
    return 2.0 * (m + 4.0) * EPS * S + 10.0 * EPS * S1, S, m


#: review269: (bound, S, m, off, the explicit path's calls in off) per case, made once in a worker (the shadow
#: adjoint with the camera's depths detached, the switch off: deterministic, no random input): the rounding test and
#: the planted errors below took the same four gradients each (two media: 132 and 60 s of the planted tests, loaded)
_BOUND_OFF: dict = {}


def _bound_and_off(case, monkeypatch):
    """:func:`_bound` of ``case`` and its gradient with SHADOW_SHARES off (the explicit path's calls counted there),
    the camera's depths detached (the caller's :func:`_camera_detached`); made once per case and packet budget in a
    process (the budget test below takes its own)."""
    key = (case, adjoint_module.PACKED_BUDGET, adjoint_module.SHADOW_PACKED_BUDGET)
    if key not in _BOUND_OFF:
        bound, S, m = _bound(case, monkeypatch)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(adjoint_module, "SHADOW_SHARES", False)
            calls = _counting(mp)
            off = _shadow_gradient(case)
        _BOUND_OFF[key] = (bound, S, m, off, calls[0])
    return tuple(np.copy(v) if isinstance(v, np.ndarray) else v for v in _BOUND_OFF[key])


# (one xdist group: both tests on one worker, the case's bound and off gradient made once)
# slow tier (session 34): [two media] (its replay kernel, 7 s cold); the default run keeps the bound on the other four
# cases here and the media's walk's shares against the float64 twin in
# tests/test_review245.py::test_two_scattering_media_match_the_float64_twin
@pytest.mark.xdist_group("test_review245_bound_off")
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c == "two media" else c for c in CASES])
def test_the_shadow_shares_are_ads_terms_within_their_rounding(case, monkeypatch):
    """The shadow adjoint alone (camera depths detached): per voxel |g_shares - g_AD| <= 2 (m_v + 4) eps S_v
    + 10 eps S'_v (the module docstring's derivation), on every voxel, the explicit path traced (its calls counted)
    and the gradient not all zero; a sun, the sky (env_samples 1: the environment's directions), both in a sphere
    (the shape's walk), a turned and unevenly scaled grid (the to-local transform), two media (the media's walk,
    medium A's data: its own samples' shadows and those of B's that cross it). Measured: max |diff| / bound 0.008 to
    0.037 (printed)."""
    _camera_detached(monkeypatch)
    with pytest.MonkeyPatch.context() as mp:
        calls = _counting(mp)
        on = _shadow_gradient(case)
    assert calls[0] > 0
    bound, S, m, off, off_calls = _bound_and_off(case, monkeypatch)
    assert off_calls == 0
    diff = np.abs(on - off)
    print(f"{case}: max |g| {np.max(np.abs(off)):.3g}, max |diff| {np.max(diff):.3g}, max diff / bound "
          f"{np.max(diff / np.maximum(bound, 1e-300)):.3g}, terms per voxel up to {np.max(m):.0f}")
    assert np.max(np.abs(off)) > 0.0
    assert np.all(diff <= bound)


def test_a_grid_past_the_packet_budget_flushes_by_scalar_scatter_adds_within_the_bound(monkeypatch):
    """Where the packed array (8 floats a padded voxel, one copy per thread) would exceed ``PACKED_BUDGET`` (a large
    grid), the shares go by eight scalar scatter-adds into the padded grid's gradient (no AD): the same terms, the
    bound above holds (the blob under a sun, the budget set to 0)."""
    monkeypatch.setattr(adjoint_module, "PACKED_BUDGET", 0)
    monkeypatch.setattr(adjoint_module, "SHADOW_PACKED_BUDGET", None)  # (review252: PACKED_BUDGET the shares' limit)
    made = []
    real = adjoint_module.ShadowShares.__init__

    def init(self, *args):
        real(self, *args)
        made.append(self.packed)

    monkeypatch.setattr(adjoint_module.ShadowShares, "__init__", init)
    test_the_shadow_shares_are_ads_terms_within_their_rounding("sun", monkeypatch)
    assert made and not any(made)


# slow: [two media-*] (review320: each planted error another build of the two media's replay kernel, 18 s loaded);
# [sun-*] checks the same planted errors against the same bound, and test_two_scattering_media_match_the_float64_twin
# the media's walk's shares with a corner dropped (more than 2e-4 off the twin)
@pytest.mark.xdist_group("test_review245_bound_off")
@pytest.mark.parametrize("planted", ["a corner dropped", "the segment 5 % long"])
@pytest.mark.parametrize("case", ["sun", pytest.param("two media", marks=pytest.mark.slow)])
def test_a_planted_error_breaks_the_bound(case, planted, monkeypatch):
    """The bound above sees an error in the shares: corner 3 (x + 1, y + 1, z) of every cell dropped, or each
    segment's length taken 5 % long, and some voxel's |g_shares - g_AD| exceeds it (measured: by factors of
    hundreds)."""
    _camera_detached(monkeypatch)
    bound, _, _, off, _ = _bound_and_off(case, monkeypatch)
    if planted == "a corner dropped":
        real = adjoint_module.corner_weights
        monkeypatch.setattr(adjoint_module, "corner_weights", lambda w: tuple(0.0 * x if k == 3 else x
                                                                              for k, x in enumerate(real(w))))
    else:
        real = adjoint_module.ShadowShares.write  # (review260: the walk's lookup's and the kept segments' shares)
        monkeypatch.setattr(adjoint_module.ShadowShares, "write", lambda self, v, base, w, weight, scale, length:
                            real(self, v, base, w, weight, scale, length * 1.05))
    wrong = _shadow_gradient(case)
    excess = np.max(np.abs(wrong - off) / np.maximum(bound, 1e-300))
    print(f"{case}, {planted}: max diff / bound {excess:.3g}")
    assert excess > 1.0


# slow tier (session 36): [True-False] and [False-True]; the default run keeps the whole gradient as the AD path's,
# and the dropped shadow adjoint seen, with the sun and the environment both in [True-True]
@pytest.mark.parametrize("sun,env", [pytest.param(True, False, marks=pytest.mark.slow),
                                     pytest.param(False, True, marks=pytest.mark.slow), (True, True)])
def test_the_whole_gradient_is_the_ad_paths(sun, env, monkeypatch):
    """The gradients of sigma_t.data and the constant albedo (camera samples, colour walks, the albedo's share) with
    the switch on and off: within 1e-5 of the largest |g| (review241's bound for a reordering of the scatter-adds:
    the camera samples' AD terms are the same bits in both, the shadow terms within the bound above, all summed in
    another order; measured below 1e-6). A shadow adjoint left out moves the data's gradient by more than 1 %."""
    keys = [MED + "albedo.value.value", MED + "sigma_t.data"]
    on = _gradient(_blob(sun, env), keys)
    monkeypatch.setattr(adjoint_module, "SHADOW_SHARES", False)
    off = _gradient(_blob(sun, env), keys)
    for a, b in zip(on, off, strict=True):
        scale = float(np.max(np.abs(b)))
        print(f"max |on - off| {float(np.max(np.abs(a - b))):.3g} of max |g| {scale:.3g}")
        assert scale > 0.0
        assert np.max(np.abs(a - b)) <= 1e-5 * scale
    monkeypatch.setattr(adjoint_module, "SHADOW_SHARES", True)

    def no_shares(self, *args):  # no share written (review260: by the walk's lookup or the kept segments)
        pass

    monkeypatch.setattr(adjoint_module.ShadowShares, "write", no_shares)
    dropped = _gradient(_blob(sun, env), keys)[1]
    moved = np.linalg.norm(dropped - off[1]) / np.linalg.norm(off[1])
    print(f"without the shadow adjoint the data's gradient moves by {moved:.3g}")
    assert moved > 1e-2


# slow tier (session 34): the default run keeps the two media's shares against the twin in this test's [A] (medium
# A's own samples' shadows and those of B's samples that cross it)
@pytest.mark.parametrize("which", ["A", pytest.param("B", marks=pytest.mark.slow)])
def test_two_scattering_media_match_the_float64_twin(which, monkeypatch):
    """review188's two media (A, B, A along x; the media's shadow walk): each medium's sigma_t.data gradient along a
    random direction with the shares on is within review188's 2e-4 of the float64 twin's central difference (its
    derivation in tests/test_review188.py; the twin shares no kernel code), the explicit path traced; with corner 3
    of every cell's shares dropped it is more than 2e-4 off."""
    scene = _media_scene()
    o, d, dL = _rays()
    key = KEY[which]
    calls = _counting(monkeypatch)
    g = _backward(scene, [key], o, d, dL)[key]
    assert calls[0] > 0
    t = np.random.default_rng(17 if which == "A" else 18).uniform(-1.0, 1.0, _grids(scene)[which].data.shape)
    fd = _twin_directional(scene, o, d, dL, which, t)
    rev = float(np.sum(g.reshape(t.shape) * t))
    real = adjoint_module.corner_weights
    monkeypatch.setattr(adjoint_module, "corner_weights", lambda w: tuple(0.0 * x if k == 3 else x
                                                                          for k, x in enumerate(real(w))))
    wrong = float(np.sum(_backward(scene, [key], o, d, dL)[key].reshape(t.shape) * t))
    print(f"{which}: fd {fd:.6g}, reverse {rev:.6g} ({abs(rev - fd) / abs(fd):.3g}); a corner dropped "
          f"{wrong:.6g} ({abs(wrong - fd) / abs(fd):.3g})")
    assert abs(fd) > 0.05
    assert abs(rev - fd) <= TOL * abs(fd)
    assert abs(wrong - fd) > TOL * abs(fd)


def test_an_attached_scale_has_the_ad_paths_gradient(monkeypatch):
    """Mitsuba 3.9.1 traverses a medium's ``scale`` as a float (no gradient through mi.traverse), but the renderer
    takes an attached ``scale`` among its gradient inputs (``Grid.scale_ad``): given one (a leaf of the scale's
    value), its gradient with the shares (one float summed by packets, handed to the scale once: checked taken) equals
    AD's within 1e-5 relative (a sum of some thousand terms reordered), the data's alike, and both are nonzero."""
    rng = np.random.default_rng(4)
    o = np.tile([0.5, 0.7, 4.0], (24, 1))  # (from the blob's camera, toward the box)
    d = rng.uniform(-0.6, 0.6, (24, 3)) - o
    dL = rng.uniform(-1.0, 1.0, (24, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(_columns(mi.Point3f, o), _columns(mi.Vector3f, d))

    def grads():
        scene = _blob()
        R = scene.integrator().renderer
        params = mi.traverse(scene)
        data = params[MED + "sigma_t.data"]
        scale = mi.Float(float(params[MED + "scale"]))
        dr.enable_grad(data, scale)
        monkeypatch.setattr(R, "gradient_inputs", lambda s: {"sigma_t.data": data, "scale": scale})
        R.backward(scene, ray, None, _columns(mi.Color3f, dL))
        return float(dr.grad(scale)[0]), np.array(dr.grad(data), dtype=np.float64)

    calls = _counting(monkeypatch)
    summed = []  # (whether each finished ShadowShares summed the scale itself, not through AD)
    real = adjoint_module.ShadowShares.finish

    def finish(self):
        summed.append(self.scale_sum is not None)
        return real(self)

    monkeypatch.setattr(adjoint_module.ShadowShares, "finish", finish)
    s_on, g_on = grads()
    assert calls[0] > 0 and summed == [True]
    monkeypatch.setattr(adjoint_module, "SHADOW_SHARES", False)
    s_off, g_off = grads()
    print(f"scale: shares {s_on:.7g}, AD {s_off:.7g}; data max |diff| {np.max(np.abs(g_on - g_off)):.3g} of "
          f"{np.max(np.abs(g_off)):.3g}")
    assert s_off != 0.0 and np.max(np.abs(g_off)) > 0.0
    assert abs(s_on - s_off) <= 1e-5 * abs(s_off)
    assert np.max(np.abs(g_on - g_off)) <= 1e-5 * np.max(np.abs(g_off))


def test_a_wrapped_grid_keeps_ads_back_propagation(monkeypatch):
    """A gridvolume with ``wrap_mode`` 'repeat' (each corner's index wrapped on its own, not one base index plus
    offsets) is not taken by the shares (:meth:`ShadowShares.takes`): no share written, and its gradient is the AD
    path's (the same code: equal within the scatter-adds' reordering, 1e-5 of the largest |g|) and nonzero."""
    def wrapped():
        scene = _blob()
        medium = scene.shapes()[0].interior_medium()
        params = mi.traverse(medium)
        data = np.array(params["sigma_t.data"])
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", "env_samples": 0},
            "object": {"type": "cube", "bsdf": {"type": "null"},
                       "interior": {"type": "heterogeneous", "albedo": 0.6,
                                    "sigma_t": {"type": "gridvolume", "wrap_mode": "repeat",
                                                "to_world": T().translate(-1).scale(2.0),
                                                "grid": mi.VolumeGrid(data.astype(np.float32))}}},
            "sensor": scene.sensors()[0],
            "sun": {"type": "directional", "direction": [0.3, -1, -0.5], "irradiance": 2.0}})

    calls = _counting(monkeypatch)
    on = _gradient(wrapped(), [MED + "sigma_t.data"])[0]
    assert calls[0] == 0
    monkeypatch.setattr(adjoint_module, "SHADOW_SHARES", False)
    off = _gradient(wrapped(), [MED + "sigma_t.data"])[0]
    assert np.max(np.abs(off)) > 0.0
    assert np.max(np.abs(on - off)) <= 1e-5 * np.max(np.abs(off))


def test_the_padded_leaf_folded_by_the_renderer_takes_the_shares():
    """With ``explicit_fold`` (the padded array a leaf of its own, folded to the tensor by the renderer after the
    replay) the shares reach the tensor through that fold, not the padding gather: the same gradient within the
    reordering's 1e-5 of the largest |g| (measured 9e-8)."""
    a = _gradient(_blob(), [MED + "sigma_t.data"])[0]
    scene = _blob()
    scene.integrator().renderer.explicit_fold = True
    b = _gradient(scene, [MED + "sigma_t.data"])[0]
    assert np.max(np.abs(a)) > 0.0
    assert np.max(np.abs(a - b)) <= 1e-5 * np.max(np.abs(a))
