r"""review188: physical single scattering of several media differentiated in reverse mode (issue 17).

Before, a scene of two media (each its own grid and shapes) whose media scatter light (physical mode, an emitter,
albedo > 0) refused every gradient (OptionError "... scatters light ..."). Now reverse mode (dr.backward) takes
each medium's ``sigma_t.data``: its gradient plan's sources scatter with each medium's albedo and phase, and each
sample's shadow ray is walked through every volume's attached grid
(:func:`rcq.march.scatter.media_shadow_transmittance` back-propagates the shadow's adjoint into the pieces of every
medium it crosses, not only the sample's own). Forward mode stays refused there, saying so.

The scene: review181's (medium A in spheres s0 and s2, B in s1 between them, centres along x), albedo 0.6 and HG
g = 0.3, a sun from +x (direction (-1, -0.15, 0.1)): shadow rays from A's left sphere cross B and A's right one;
half the camera rays run along x through A, B, A. No environment scattering (env_samples=0).

The twin: review181's (pieces by the analytic ray-sphere chords, each marched by ``march_ref``) with each medium's
source :math:`J(x, \omega_i) = a\,p(\omega_i\cdot L)\,T(x, L)\,E`, T by
:func:`rcq.march.scatter_ref.media_shadow_transmittance_ref` (each sphere's chord, closed form, marched on its own
grid at its own shadow step), float64, no kernel code.

Tolerance 2e-4 of the largest central difference (review181's derivation: float32 roundings of a few tens of
operations per sample over at most 5 camera samples a ray and 40 rays, sqrt(1e4) x 6e-8 as they fall, 6e-4 where
all had one sign; each sample's source adds a shadow march of at most 3 x 0.8 / 0.5 = 5 segments, the same order).
Central differences: float64, h = 1e-4, on trilinear data in [0.1, 0.9] (smooth: no max() kink), h^2 |f'''| / 6
of order 1e-9.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.scatter as scatter_module
from rcq.march.lights import scene_lights
from rcq.march.march_ref import march_ref
from rcq.march.scatter_ref import media_shadow_transmittance_ref
from rcq.optics.phase import hg_ref
from tests.test_review167 import ENV, _refusal, _sphere_interval
from tests.test_review181 import KEY, RADIUS, SPHERES, _backward, _grids, _rays

T = mi.ScalarTransform4f
TOL = 2e-4
ALBEDO, G = 0.6, 0.3
SUN = {"type": "directional", "direction": [-1.0, -0.15, 0.1], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}

pytestmark = [pytest.mark.filterwarnings("ignore:the medium's scale"),
              pytest.mark.filterwarnings("ignore:albedo 0.6 and an environment emitter"),
              pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium")]


def _data(seed):
    return np.random.default_rng(seed).uniform(0.1, 0.9, (4, 5, 6)).astype(np.float32)


def _scene(integrator=None):
    def medium(data, **extra):
        return {"type": "heterogeneous", "albedo": ALBEDO, "scale": 2.0, **extra,
                "phase": {"type": "hg", "g": G},
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                            "to_world": T().translate([-1.5, -1, -1]).scale([3, 2, 2])}}
    d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": 0, **(integrator or {})},
         "sensor": {"type": "orthographic",
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([1.5, 1, 1]),
                    "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}}},
         "medA": medium(_data(1), id="medA"), "sun": SUN,
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": ENV.tolist()}}}
    for i, (c, m) in enumerate(SPHERES):
        d[f"s{i}"] = {"type": "sphere", "center": list(c), "radius": RADIUS, "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "medA"} if m == "A" else medium(_data(5))}
    return mi.load_dict(d)


def _twin(scene, o, d, grids):
    """(n, 3) float64 radiance: the pieces in the spheres (front to back), each marched with its medium's source."""
    R = scene.integrator().renderer
    opts = R.options
    (light,) = scene_lights(scene, "scattering")
    f = min(opts.shadow_samples_per_voxel, opts.samples_per_voxel)
    volumes = [(grids[m], grids[m].voxel_length / f, ("sphere", np.asarray(c, np.float64), RADIUS))
               for c, m in SPHERES]

    def source(x, wi):
        L, E = light.at_ref(x)
        Tl = media_shadow_transmittance_ref(volumes, x, L, np.full(len(x), np.inf))
        return ALBEDO * (hg_ref(np.sum(wi * L, axis=1), G) * Tl)[:, None] * E

    n = len(o)
    C, Tr = np.zeros((n, 3)), np.ones(n)
    cuts = [_sphere_interval(o, d, c, RADIUS) for c, _ in SPHERES]
    order = np.argsort(np.stack([c[1] for c in cuts], 1), 1)
    for k in range(len(SPHERES)):
        for i in range(n):
            s = order[i, k]
            hit, t0, t1 = (c[i] for c in cuts[s])
            if not hit:
                continue
            t0 = max(t0, 0.0)
            Ci, Ti = march_ref(grids[SPHERES[s][1]], opts, (o[i] + t0 * d[i])[None], d[i][None], maxt=t1 - t0,
                               source=source)
            C[i] += Tr[i] * Ci[0]
            Tr[i] *= Ti[0]
    return C + Tr[:, None] * ENV


def _twin_directional(scene, o, d, dL, which, t, h=1e-4):
    """The twin's central difference of sum dL . L along ``t`` in medium ``which``'s data."""
    grids = _grids(scene)
    grid = grids[which]
    held = grid.data.copy()

    def loss(x):
        grid.data = x
        try:
            return float(np.sum(dL * _twin(scene, o, d, grids)))
        finally:
            grid.data = held
    x0 = held.astype(np.float64)
    return (loss(x0 + h * t) - loss(x0 - h * t)) / (2 * h)


# slow tier (session 34): [B]; the default run keeps a scattering medium's data gradient through the other medium's
# shadow rays against the twin's central differences (the walk's own pieces alone told apart: 3.9 % off) in [A]
@pytest.mark.parametrize("which", ["A", pytest.param("B", marks=pytest.mark.slow)])
def test_each_scattering_medium_has_its_data_gradient_through_every_shadow_ray(which, monkeypatch):
    """A user optimises two scattering media (albedo 0.6, a sun) with dr.backward. Before: OptionError (the medium
    scatters light). Now each medium's sigma_t.data gradient (``VolumeRenderer.backward``: 40 rays, half through
    A, B, A along x) along two random directions is within 2e-4 of the float64 twin's central difference
    (measured: A 3.4e-7, B 2.1e-8 relative). The shadow rays' share through the other medium is checked: with the
    walk's adjoint taken into the sample's own medium's pieces alone (``scatter.EVERY_PIECE`` False, the walk as it
    was) the derivative is more than 1 % off (measured: A 3.9 %, B 3.4 %: B's data darkens the light A's left
    sphere scatters, A's right sphere shadows B's samples)."""
    scene = _scene()
    o, d, dL = _rays()
    key = KEY[which]
    rng = np.random.default_rng(7 if which == "A" else 8)
    g = _backward(scene, [key], o, d, dL)[key]
    monkeypatch.setattr(scatter_module, "EVERY_PIECE", False)
    own_only = _backward(scene, [key], o, d, dL)[key]
    for _ in range(2):
        t = rng.uniform(-1.0, 1.0, _grids(scene)[which].data.shape)
        fd = _twin_directional(scene, o, d, dL, which, t)
        rev, rev_own = float(np.sum(g.reshape(t.shape) * t)), float(np.sum(own_only.reshape(t.shape) * t))
        print(f"{which}: fd {fd:.6g}, reverse {rev:.6g} ({abs(rev - fd) / abs(fd):.3g}), own pieces alone "
              f"{rev_own:.6g} ({abs(rev_own - fd) / abs(fd):.3g})")
        assert abs(fd) > 0.05
        assert abs(rev - fd) <= TOL * abs(fd)
        assert abs(rev_own - fd) > 1e-2 * abs(fd)


# slow tier (session 35): the default run keeps the two scattering media's gradient against the float64 twin's central
# difference in ::test_each_scattering_medium_has_its_data_gradient_through_every_shadow_ray [A], mi.render's reverse
# mode of two media against its central difference in
# tests/test_review181.py::test_forward_mode_through_mi_render_equals_the_reverse_mode, and of a scattering medium in
# tests/test_review126.py::test_albedo_grid_gradient_is_the_central_difference_of_the_render
@pytest.mark.slow
def test_mi_render_reverse_mode_of_two_scattering_media_matches_its_central_difference():
    """Through mi.render (8x8, 2 spp): dr.backward of sum w . image in both media's data along a random direction
    equals a central difference of two renders at x +- 1e-3 t (float32 images: within 2e-3 relative, review167's
    bound; measured below). Before: OptionError from mi.render."""
    rng = np.random.default_rng(3)
    keys = [KEY["A"], KEY["B"]]

    make = _scene
    scene = make()
    params = mi.traverse(scene)
    x0 = {k: np.array(params[k]) for k in keys}
    t = {k: rng.uniform(-1, 1, x0[k].shape).astype(np.float32) for k in keys}
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    w = rng.uniform(-1, 1, np.array(img).shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    rev = sum(float(np.sum(np.array(dr.grad(params[k]), dtype=np.float64) * t[k])) for k in keys)

    def loss(sign):
        s = make()
        p = mi.traverse(s)
        for k in keys:
            p[k] = mi.TensorXf((x0[k] + sign * 1e-3 * t[k]).astype(np.float32))
        p.update()
        return float(np.sum(np.array(mi.render(s, p, spp=2, seed=3), dtype=np.float64) * w))
    fd = (loss(1.0) - loss(-1.0)) / 2e-3
    print(f"reverse {rev:.6g}, central difference {fd:.6g}: {abs(rev - fd) / abs(fd):.3g}")
    assert abs(fd) > 1e-2
    assert abs(rev - fd) <= 2e-3 * abs(fd)


def test_forward_mode_of_scattering_media_and_the_old_switch_are_refused_saying_so(monkeypatch):
    """dr.forward_to through mi.render of two scattering media: OptionError saying that the reverse mode takes it
    (its shadow walks would be loops reading attached values inside the camera's loop). With
    ``several_media_scattering`` off (the code before) the reverse mode is refused as before, naming the scattering
    medium; the message names what is supported now."""
    said = _refusal(_scene(), [KEY["B"]], forward=True)
    assert "forward-mode" in said and "scatter light" in said and "reverse mode (dr.backward)" in said, said
    from rcq.renderer import VolumeRenderer

    monkeypatch.setattr(VolumeRenderer, "several_media_scattering", False)
    said = _refusal(_scene(), [KEY["B"]])
    for what in ("scatters light", "physical single scattering", "reverse mode where media scatter light"):
        assert what in said, (what, said)
