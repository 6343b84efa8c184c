r"""review196: a Mitsuba user differentiates scenes of their own (issue 17): two media where light scatters.

The user's scene: two balls A (in front, z = 0.8) and B (behind, z = -0.8) on the camera's axis, each holding its own
``gridvolume`` read from a ``.vol`` file the user wrote (a rotated, scaled and translated ``to_world``, the ball not
the grid's box), ``scale`` 1.5 and 2, physical mode (``tf='none'``), a constant sky; B scatters (albedo 0.6), A
scatters or not. Reverse mode, the deterministic form the README gives for an image with Monte Carlo noise besides
its pixel samples (the sky's single scattering): ``integrator.render_backward(scene, params, w, sensor, seed=3,
spp=2)`` against central differences of ``integrator.render(scene, sensor, seed=3, spp=2)`` along a random
direction of one medium's ``sigma_t.data``.

What was wrong before:

- **A medium that does not scatter, in front of one that does** (A albedo 0, B 0.6, a sun from above whose shadow
  rays cross no other medium, no sky scattering): A's gradient left out that A dims B's scattered light behind it.
  The replay gave an absorbing volume's segment (no colour) the weight :math:`-\delta T\,T_N` alone, where in a
  coloured state it is :math:`-\delta T\,T_N - \delta C\cdot R_i` (:math:`R_i`: the colour composited behind the
  segment; ``rcq.march.adjoint.segment_weights`` with :math:`c_i = 0`). Measured on this scene: 2.7303 against the
  central differences' 3.4379 (21 % off); now 3.4377 (4e-5). (The user's first scene, other data: 0.8914 against
  0.9123, 2.3 %.)
- **The sky's shadow rays through the other medium** (env_samples=1, no sun): each sample's shadow rays towards
  the sky were walked through the scene's own, detached media (``VolumeRenderer._with_environment`` took
  ``scattering(scene).exit``), not the gradient plan's attached grids, so the pieces of the other medium took no
  gradient (the sun's shadow rays did since review188). Measured on review196's side-by-side scene (a ball and a
  turned cube): 0.6023 against 0.6041 and 1.6607 against 1.6544 (0.3 and 0.4 %), 1.4 % with two sky directions and
  a sun; on this scene 0.18 % (A, albedo 0), 0.34 % (A, albedo 0.6) and 0.76 % (B: 8.6034 against 8.6693, A
  scattering the sky through it); now within 4.5e-5.

Tolerance 3e-4 relative to the central difference: the central differences at h = 3e-3 and 1e-3 agree to 5e-5
of each other on these scenes (float32 renders, the loss summed in float64; data in [0.1, 0.9] and a direction
scaled so that no voxel crosses 0, where the extinction's clamp has its kink: the loss is smooth, h^2 |f'''| / 6 far
below), and the adjoint and forward march each round a few tens of float32 operations per sample (measured 6e-6
to 4.5e-5). The errors above are 6 to 700 times the tolerance.
"""

from __future__ import annotations

import struct

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint_module
import rcq.renderer as renderer_module

T = mi.ScalarTransform4f
TOL = 3e-4
H = 1e-3
SEED, SPP = 3, 2

pytestmark = [pytest.mark.filterwarnings("ignore:the .*medium"),
              pytest.mark.filterwarnings("ignore:albedo"),
              pytest.mark.filterwarnings("ignore:.*scatters")]


def _write_vol(path, data):
    """A Mitsuba .vol file (``src/volumes/grid.cpp``'s reader): 'VOL' 3, float32 encoding 1, x, y, z sizes,
    one channel, the bounding box, then the values with x fastest; ``data`` is (Z, Y, X)."""
    z, y, x = data.shape
    with open(path, "wb") as f:
        f.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<iii", x, y, z) + struct.pack("<i", 1))
        f.write(struct.pack("<6f", 0, 0, 0, 1, 1, 1) + np.ascontiguousarray(data, "<f4").tobytes())


def _scene(tmp_path, albedo_a, albedo_b, env_samples, sun):
    rng = np.random.default_rng(196)
    for name, shape in (("a.vol", (9, 10, 12)), ("b.vol", (6, 7, 5))):
        _write_vol(tmp_path / name, rng.uniform(0.1, 0.9, shape).astype(np.float32))

    def medium(name, centre, albedo, scale):
        return {"type": "heterogeneous", "scale": scale, "albedo": albedo, "phase": {"type": "hg", "g": 0.2},
                "sigma_t": {"type": "gridvolume", "filename": str(tmp_path / name),
                            "to_world": T().translate(centre) @ T().rotate([0, 1, 1], 20) @ T().scale(1.1)
                            @ T().translate([-0.5, -0.5, -0.5])}}
    d = {"type": "scene", "integrator": {"type": "raycast", "tf": "none", "env_samples": env_samples},
         "sensor": {"type": "perspective", "fov": 30,
                    "to_world": T().look_at(origin=[0.1, 0.1, 5], target=[0, 0, 0], up=[0, 1, 0]),
                    "sampler": {"type": "independent", "sample_count": SPP},
                    "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}},
         "A": {"type": "sphere", "center": [0, 0, 0.8], "radius": 0.5, "bsdf": {"type": "null"},
               "interior": medium("a.vol", [0, 0, 0.8], albedo_a, 1.5)},
         "B": {"type": "sphere", "center": [0, 0, -0.8], "radius": 0.5, "bsdf": {"type": "null"},
               "interior": medium("b.vol", [0, 0, -0.8], albedo_b, 2.0)},
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}}}
    if sun:  # from straight above: its shadow rays go up, out of both balls, crossing no other medium
        d["sun"] = {"type": "directional", "direction": [0, -1, 0],
                    "irradiance": {"type": "rgb", "value": [2, 1.8, 1.5]}}
    return mi.load_dict(d)


def _reverse_and_central(scene, which):
    """(reverse-mode derivative, central difference) of sum(w * image) along a random direction of medium
    ``which``'s sigma_t.data (0: A, 1: B)."""
    params = mi.traverse(scene)
    integrator, sensor = scene.integrator(), scene.sensors()[0]
    key = next(k for k in params.keys() if k.startswith("ABCD"[which]) and k.endswith("sigma_t.data"))
    rng = np.random.default_rng(7)
    base = np.array(params[key], np.float64)
    d = rng.normal(size=base.shape) * 0.02 / H  # |h d| <= 0.1 for |d| < 5 sigma: no voxel leaves [0, 1]
    w = rng.uniform(0, 1, (12, 12, 3))

    def loss(x):
        params[key] = mi.TensorXf(x.astype(np.float32))
        params.update()
        return float(np.sum(np.array(integrator.render(scene, sensor, seed=SEED, spp=SPP), np.float64) * w))

    central = (loss(base + H * d) - loss(base - H * d)) / (2 * H)
    params[key] = mi.TensorXf(base.astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    integrator.render_backward(scene, params, mi.TensorXf(w.astype(np.float32)), sensor, seed=SEED, spp=SPP)
    reverse = float(np.sum(np.array(dr.grad(params[key]), np.float64) * d))
    dr.disable_grad(params[key])
    params.update()
    return reverse, central


def test_an_absorbing_medium_in_front_of_a_scattering_one_dims_its_light(tmp_path):
    """A (albedo 0) in front of B (albedo 0.6) lit by a sun from above: A's reverse gradient takes that A dims
    B's scattered light. Before: 2.7303 against the central differences' 3.4379 (21 % off); now 4e-5."""
    scene = _scene(tmp_path, 0.0, 0.6, env_samples=0, sun=True)
    reverse, central = _reverse_and_central(scene, 0)
    assert abs(reverse - central) <= TOL * abs(central), (reverse, central)


def test_the_absorbing_term_is_what_the_test_sees(tmp_path, monkeypatch):
    """The test above fails with the code before (``ABSORBER_REST = False``: -dT T_N alone): 21 % off."""
    monkeypatch.setattr(adjoint_module, "ABSORBER_REST", False)
    scene = _scene(tmp_path, 0.0, 0.6, env_samples=0, sun=True)
    reverse, central = _reverse_and_central(scene, 0)
    assert abs(reverse - central) > 10 * TOL * abs(central), (reverse, central)


# slow tier (session 34): [0-0.6] and [1-0.0]; the default run keeps each medium's gradient through the sky's shadow
# rays: A's, B's rays crossing it, in [0-0.0], and B's with A scattering the sky through B (the case
# ::test_the_skys_plan_exit_is_what_the_test_sees fails with the code before) in [1-0.6]
SKY_DEFAULT = ((0, 0.0), (1, 0.6))


@pytest.mark.parametrize("which, albedo_a", [
    pytest.param(w, a, id=f"{w}-{a}", marks=[] if (w, a) in SKY_DEFAULT else [pytest.mark.slow])
    for a in (0.0, 0.6) for w in (0, 1)])
def test_the_skys_shadow_rays_carry_the_other_mediums_gradient(tmp_path, albedo_a, which):
    """The sky's single scattering (env_samples=1, no sun): B's shadow rays towards the sky cross A (and A's, when
    A scatters, cross B); each medium's reverse gradient takes those pieces. Before: 0.18 %, 0.34 % and 0.76 % off
    (B's pieces were right only while A, not scattering, sent no sky shadow rays through it); now within 4.5e-5."""
    scene = _scene(tmp_path, albedo_a, 0.6, env_samples=1, sun=False)
    reverse, central = _reverse_and_central(scene, which)
    assert abs(reverse - central) <= TOL * abs(central), (reverse, central)


def test_the_skys_plan_exit_is_what_the_test_sees(tmp_path, monkeypatch):
    """With the code before (``ENV_PLAN_EXIT = False``: the sky's shadow rays through the detached media) the
    test above fails: B's gradient, A scattering the sky through B, 8.6034 against 8.6693 (0.76 % off)."""
    monkeypatch.setattr(renderer_module, "ENV_PLAN_EXIT", False)
    scene = _scene(tmp_path, 0.6, 0.6, env_samples=1, sun=False)
    reverse, central = _reverse_and_central(scene, 1)
    assert abs(reverse - central) > 10 * TOL * abs(central), (reverse, central)
