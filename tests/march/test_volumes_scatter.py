"""Single scattering with several volumes, against volpath at ``max_depth = 2``.

A sample of one volume is lit through every volume its shadow ray crosses
(:func:`rcq.march.scatter.media_shadow_transmittance`, volpath's rule of
which medium is where); each volume scatters with its own albedo, phase
function and ``scale``. The scenes: two separate volumes side by side along
x (a cube, and a sphere inside its larger grid), lit along +x so that the
left one shadows the right one, seen from -y. Each test also shows that it
can fail: the other volume left out of the shadow march is detected.
"""

import dataclasses

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.compare import sample_bound
from rcq.analysis.stats import agreement
from rcq.errors import OptionError
from rcq.march import scatter

RES = 16
BATCHES, SPP = 8, 128
T = mi.ScalarTransform4f


def _data(n, seed):
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    v = 0.6 + 0.4 * np.sin(5 * x + 3 * y + seed) * np.cos(4 * z) + 0.1 * rng.uniform(size=(n, n, n))
    return np.clip(v, 0.05, None).astype(np.float32)


def _volume(centre, half, shape="cube", n=10, seed=1, scale=1.5, albedo=0.8, g=0.0):
    """A shape at ``centre`` holding its own grid over the box ``centre -+ half`` (a sphere: radius half)."""
    grid_to_world = T().translate(list(np.subtract(centre, half))).scale(2 * half)
    medium = {"type": "heterogeneous", "albedo": albedo, "scale": scale,
              "phase": {"type": "hg", "g": g} if g else {"type": "isotropic"},
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data(n, seed)[..., None]),
                          "to_world": grid_to_world}}
    body = ({"type": "cube", "to_world": T().translate(list(centre)).scale(half)} if shape == "cube"
            else {"type": "sphere", "center": list(centre), "radius": half})
    return {**body, "bsdf": {"type": "null"}, "interior": medium}


# The left cube shadows the right sphere for light travelling along +x; different albedo, phase and scale.
TWO = {"left": dict(centre=(-0.6, 0.0, 0.0), half=0.5, seed=1, albedo=0.7),
       "right": dict(centre=(0.6, 0.0, 0.0), half=0.5, shape="sphere", n=12, seed=2, scale=2.0, albedo=0.9,
                     g=0.4)}


def _scene(integrator, sun=True, env=None):
    sensor = {"type": "perspective", "fov": 50,
              "to_world": T().look_at(origin=[0.3, -3.6, 0.9], target=[0, 0, 0], up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = {"type": "scene", "integrator": integrator, "sensor": sensor, **{k: _volume(**v) for k, v in TWO.items()}}
    if sun:
        d["sun"] = {"type": "directional", "direction": [1.0, 0.05, -0.1], "irradiance": {"type": "rgb", "value": 3.0}}
    if env is not None:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": env}}
    return mi.load_dict(d)


def _own_volume_only(original):
    """make_shadow whose walk through several volumes sees only the sample's own (the others left out)."""

    def make_shadow(grid, dt, exit=None):
        if isinstance(exit, scatter.MediaExit):
            table = tuple((p, i if i == exit.index else -1, o if o == exit.index else -1) for p, i, o in exit.table)
            exit = dataclasses.replace(exit, table=table)
        return original(grid, dt, exit)

    return make_shadow


def _check(sun, env, raycast_opts, seed0, spp=SPP, rc_spp=32):
    vp_scene = _scene({"type": "volpath", "max_depth": 2}, sun, env)
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=spp, seed0=seed0)
    rs = _scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0, **raycast_opts}, sun, env)
    renderer = rs.integrator().renderer
    grids = renderer.grids(rs)
    assert len(grids) == 2
    floor = max(sample_bound(vp_scene, g) for g in grids) / (BATCHES * spp)
    plans = renderer.plans(rs)
    assert all(p.source is not None for p in plans)  # both volumes scatter
    rc = render_batches(rs, rs.integrator(), batches=4, spp=rc_spp, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=floor)
    print("two volumes", verdict, rc.mean(), vp.mean())
    assert verdict.passed, str(verdict)
    original = scatter.make_shadow
    try:
        scatter.make_shadow = _own_volume_only(original)
        wrong = render_batches(rs, rs.integrator(), batches=4, spp=rc_spp, seed0=0)
    finally:
        scatter.make_shadow = original
    verdict, _ = agreement(wrong, vp, alpha=0.001, floor=floor)
    print("own volume only", verdict, wrong.mean())
    assert not verdict.passed, f"shadow rays that see only their own volume passed too: {verdict}"
    assert wrong.mean() > rc.mean()  # the other volume's shadow is missing: brighter
    return rc, vp


def test_two_volumes_lit_by_a_directional_light_agree_with_volpath():
    _check(sun=True, env=None, raycast_opts={}, seed0=700)


def test_two_volumes_lit_by_a_constant_environment_agree_with_volpath():
    # the environment's shadow rays from the right sphere towards -x cross the left cube
    _check(sun=False, env=1.0, raycast_opts={"env_samples": 2}, seed0=900, spp=1024, rc_spp=128)


def test_gradients_of_two_scattering_volumes_are_refused():
    # the several volumes' shadow walk has no reverse mode: a gradient asked is refused by name
    import drjit as dr

    rs = _scene({"type": "raycast"}, sun=True)
    params = mi.traverse(rs)
    key = "right.interior_medium.sigma_t.data"
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(OptionError, match="several volumes.*'right'"):
        rs.integrator().renderer.gradient_inputs(rs)
    with pytest.raises(NotImplementedError, match="several volumes"):  # and the walk itself refuses a weight
        exit = rs.integrator().renderer.scattering(rs, rs.integrator().renderer.grids(rs)[1]).exit
        shadow = scatter.make_shadow(None, None, exit)
        shadow(mi.Point3f(0.6, 0, 0), mi.Vector3f(-1, 0, 0), mi.Float(dr.inf), weight=mi.Float(1.0))
