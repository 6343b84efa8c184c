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
from tests.march.test_volumes import _data

RES = 16
BATCHES, SPP = 8, 128
T = mi.ScalarTransform4f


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


def _scene(integrator, sun=True, env=None, volumes=None):
    sensor = {"type": "perspective", "fov": 50,
              "to_world": T().look_at(origin=[0.3, -3.6, 0.9], target=[0, 0, 0], up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = {"type": "scene", "integrator": integrator, "sensor": sensor,
         **{k: _volume(**v) for k, v in (TWO if volumes is None else volumes).items()}}
    if sun:
        d["sun"] = {"type": "directional", "direction": [1.0, 0.05, -0.1], "irradiance": {"type": "rgb", "value": 3.0}}
    if env is not None:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": env}}
    return mi.load_dict(d)


def _own_volume_only(original):
    """make_shadow whose walk through several volumes sees only the sample's own (the others left out)."""

    def make_shadow(grid, dt, exit=None, exact=True, occluders=None):
        if isinstance(exit, scatter.MediaExit):
            table = tuple((p, i if i == exit.index else -1, o if o == exit.index else -1) for p, i, o in exit.table)
            exit = dataclasses.replace(exit, table=table)
        return original(grid, dt, exit, exact, occluders)

    return make_shadow


def _check(sun, env, raycast_opts, seed0, spp=SPP, rc_spp=32, volumes=None):
    vp_scene = _scene({"type": "volpath", "max_depth": 2}, sun, env, volumes)
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=spp, seed0=seed0)
    rs = _scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0, **raycast_opts}, sun, env,
                volumes)
    renderer = rs.integrator().renderer
    grids = renderer.grids(rs)
    assert len(grids) == 2
    floor = max(sample_bound(vp_scene, g) for g in grids) / (BATCHES * spp)
    plans = renderer.plans(rs)
    scatters = {g.shape_id: bool(g.albedo) for g in grids}
    assert [p.source is not None for p in plans] == [scatters[g.shape_id] for g in grids]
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


# slow tier (session 35): the default run keeps shadow rays through both volumes against volpath in
# ::test_two_volumes_lit_by_a_directional_light_agree_with_volpath, and shadow rays through absorbing media (albedo 0)
# against their chord twin in tests/test_review283.py::test_shadow_rays_through_two_media_and_into_a_concave_mesh_twice
@pytest.mark.slow
def test_an_absorbing_volume_shadows_a_scattering_one():
    # the left cube with albedo 0 has no source of its own (its plan marches absorption only) but still
    # attenuates the right sphere's shadow rays
    volumes = {**TWO, "left": {**TWO["left"], "albedo": 0.0}}
    _check(sun=True, env=None, raycast_opts={}, seed0=800, volumes=volumes)


@pytest.mark.slow
def test_two_volumes_lit_by_a_constant_environment_agree_with_volpath():
    # the environment's shadow rays from the right sphere towards -x cross the left cube
    # (review317: slow, 114 s of a 2-core machine at a load of about 25, its volpath at 1024 spp and raycast at
    # 128, where the fault is faint: at 8 x 8 pixels it was no longer found, image mean p 1.5e-3. The default run
    # keeps its parts: the walk of shadow rays through both volumes, make_shadow's MediaExit, which the
    # environment's rays take as the sun's do, with this fault planted, in
    # test_two_volumes_lit_by_a_directional_light_agree_with_volpath; the environment's single scattering
    # against volpath in tests/march/test_env_scatter.py::test_environment_scattering_agrees_with_volpath.)
    _check(sun=False, env=1.0, raycast_opts={"env_samples": 2}, seed0=900, spp=1024, rc_spp=128)


def test_gradients_of_two_scattering_volumes_are_taken_since_review188():
    # the several volumes' shadow walk carried the derivative of the sample's own medium alone (review167: one
    # medium in several shapes), so a gradient of several scattering media was refused by name; review188 walks
    # the adjoint into every medium's pieces (checked against the twin in tests/test_review188.py): the reverse
    # mode's options are now given, and the switch back to the code before still refuses by name
    import drjit as dr

    rs = _scene({"type": "raycast"}, sun=True)
    params = mi.traverse(rs)
    key = "right.interior_medium.sigma_t.data"
    dr.enable_grad(params[key])
    params.update()
    R = rs.integrator().renderer
    assert R.gradient_options(rs, R.gradient_inputs(rs)) is R.options
    R.several_media_scattering = False
    with pytest.raises(OptionError, match=r"several volumes.*'right'.*scatters light"):
        R.gradient_options(rs, R.gradient_inputs(rs))


def _unit(rng, n):
    w = rng.normal(size=(n, 3))
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def _grazes_box(lo, hi, x, w, cos_min):
    """Rays x + t w (t >= 0) that cross the box [lo, hi] entering or leaving by a face at |w . n| < cos_min."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - x) / w, (hi - x) / w
    t_near, t_far = np.minimum(ta, tb), np.maximum(ta, tb)
    k_in, k_out = np.argmax(t_near, axis=1), np.argmin(t_far, axis=1)
    rows = np.arange(x.shape[0])
    t0, t1 = np.maximum(t_near[rows, k_in], 0.0), t_far[rows, k_out]
    crosses = t1 > t0
    enters = t_near[rows, k_in] > 0.0  # a sample inside the box enters by no face
    slanted = (enters & (np.abs(w[rows, k_in]) < cos_min)) | (np.abs(w[rows, k_out]) < cos_min)
    return crosses & slanted


@pytest.mark.parametrize("name", ["left", "right"], ids=["from the left cube", "from the right sphere"])
def test_shadow_walk_through_two_volumes_matches_twin(rng, name):
    # media_shadow_transmittance against its float64 twin (each volume's chord in closed form) on fresh
    # random points of one volume and directions, with hard cases: axis-parallel rays through both
    # volumes' centres, a ray along the gap's plane x = 0 tangent to neither, finite t_max that ends
    # inside the other volume and at 0.
    from rcq.march.scatter_ref import media_shadow_transmittance_ref

    rs = _scene({"type": "raycast", "shadow_samples_per_voxel": 4.0}, sun=True)
    renderer = rs.integrator().renderer
    grids = renderer.grids(rs)
    index = [g.shape_id for g in grids].index(name)
    exit = renderer.scattering(rs, grids[index]).exit
    assert isinstance(exit, scatter.MediaExit) and exit.index == index
    n = 4000
    c = np.array(TWO[name]["centre"])
    if name == "left":
        x = c + rng.uniform(-0.49, 0.49, (n, 3))
    else:
        x = c + _unit(rng, n) * 0.49 * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
    w = _unit(rng, n)
    t_max = np.full(n, np.inf)
    toward = -1.0 if name == "right" else 1.0  # towards the other volume
    x[:6] = [c, c, c + [0, 0.2, 0], c + [0, 0, -0.3], c, c]
    w[:6] = [[toward, 0, 0], [0, 0, 1], [toward, 0, 0], [toward, 0, 0], [toward, 0, 0], [toward, 0, 0]]
    t_max[4:6] = [1.0, 0.0]  # ends 0.4 inside the other volume; ends at once (T = 1)
    ours = np.array(scatter.make_shadow(grids[index], None, exit)(
        mi.Point3f(*x.T.astype(np.float32)), mi.Vector3f(*w.T.astype(np.float32)), mi.Float(t_max.astype(np.float32))))
    shapes = {"left": ("box", [-1.1, -0.5, -0.5], [-0.1, 0.5, 0.5]), "right": ("sphere", [0.6, 0.0, 0.0], 0.5)}
    vols = [(g, step, shapes[g.shape_id]) for g, step in zip(grids, exit.steps, strict=True)]
    ref = media_shadow_transmittance_ref(vols, x, w, t_max)
    # float32 positions and piece ends against float64: at each surface the walk spawns a new ray
    # (Mitsuba's offset along the normal, ~1e-4 world units here), which moves the piece's ends and so
    # every midpoint of its segments; an oblique ray crosses up to four surfaces with sigma * scale up
    # to ~2.4: max errors of 1e-3 to 2e-3 were seen (mean ~5e-6), hence 4e-3 and 1e-4.
    # Rays that graze the sphere (|b^2 - c| < 0.01, the discriminant of the twin's quadratic: a chord
    # of half-length under 0.1, or a miss by as little) are left out of the max: there Mitsuba's walk
    # can enter the sphere and, its spawned ray starting past the exit, miss the way out, so that the
    # piece runs on to the sphere's box (errors up to 2e-2 seen) -- the walk volpath's shadow rays take
    # too (the same ray_intersect and spawn_ray), on rays of measure ~0.
    # Likewise rays that cross the cube nearly parallel to the face they enter or leave by (|w . n| <
    # 0.05, here 0.5 degrees seen): the spawn offset there moves the piece's end by offset / |w . n|
    # (errors up to 5e-3 seen, 2 seeds in 40).
    err = np.abs(ours - ref)
    q = x - np.array(TWO["right"]["centre"])
    bq = np.sum(w * q, axis=1)
    grazing = np.abs(bq * bq - np.sum(q * q, axis=1) + 0.25) < 1e-2
    grazing |= _grazes_box(np.array(shapes["left"][1]), np.array(shapes["left"][2]), x, w, 0.05)
    assert grazing.mean() < 0.03 and not grazing[:6].any()
    print("max", err[~grazing].max(), "mean", err.mean(), "grazing", grazing.sum(), err[grazing].max(initial=0))
    assert err[~grazing].max() < 4e-3 and err.mean() < 1e-4, (err[~grazing].max(), err.mean())
    assert ours[5] == 1.0
    # the other volume matters: the twin without it is told apart (on the axis rays by far)
    alone = media_shadow_transmittance_ref([vols[index]], x, w, t_max)
    assert np.abs(alone - ref)[[0, 2, 3, 4]].min() > 0.05
    assert (alone - ref).max() > 0.3


def _nested(ext):
    """A sphere with its own scattering medium inside a cube with another (``ext``: the sphere's exterior
    is the cube's medium; else none, so that from the sphere's far side to the cube's face there is none)."""
    outer = _volume((0.0, 0.0, 0.0), 0.7, seed=5, scale=1.0, albedo=0.8)
    outer["interior"]["id"] = "outer_med"
    inner = _volume((0.2, 0.0, 0.0), 0.35, shape="sphere", n=8, seed=6, scale=4.0, albedo=0.6, g=0.5)
    if ext:
        inner["exterior"] = {"type": "ref", "id": "outer_med"}
    return {"outer_med": outer["interior"], "outer": {**outer, "interior": {"type": "ref", "id": "outer_med"}},
            "inner": inner}


# review317: "exterior the outer medium" is slow. Cold (CI's case) each case's first raycast render builds its
# kernels anew, 119 s of the first render against 2.7 s of the next (a 2-core machine at a load of about 25);
# the cases took 194 and 135 s cold there. The default run keeps "exterior none", where volpath's rule (the
# medium is the interior of the surface crossed last) differs from the medium of the innermost shape around a
# point, which the other case does not tell apart; the planted fault (own volume only) is found in both.
@pytest.mark.parametrize("ext", [pytest.param(True, marks=pytest.mark.slow), False],
                         ids=["exterior the outer medium", "exterior none"])
def test_nested_scattering_media_follow_volpaths_rule(ext):
    # Overlapping insides: the medium is the interior of the surface crossed last (volpath's
    # target_medium), for camera and shadow rays alike. Lit along +x, the inner sphere shadows the
    # cube's far part; a shadow ray from the cube through the sphere leaves the sphere into its
    # exterior. The shadow walk that sees only the sample's own medium is detected.
    def scene(integrator):
        sensor = {"type": "perspective", "fov": 50,
                  "to_world": T().look_at(origin=[0.3, -3.0, 0.9], target=[0, 0, 0], up=[0, 0, 1]),
                  "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                  "sampler": {"type": "independent", "sample_count": 1}}
        return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor, **_nested(ext),
                             "sun": {"type": "directional", "direction": [1.0, 0.05, -0.1],
                                     "irradiance": {"type": "rgb", "value": 3.0}}})

    vp_scene = scene({"type": "volpath", "max_depth": 2})
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=300)
    rs = scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0})
    grids = rs.integrator().renderer.grids(rs)
    floor = max(sample_bound(vp_scene, g) for g in grids) / (BATCHES * SPP)
    rc = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=floor)
    print("nested", ext, verdict, rc.mean(), vp.mean())
    assert verdict.passed, str(verdict)
    original = scatter.make_shadow
    try:
        scatter.make_shadow = _own_volume_only(original)
        wrong = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
    finally:
        scatter.make_shadow = original
    verdict, _ = agreement(wrong, vp, alpha=0.001, floor=floor)
    print("own volume only", verdict, wrong.mean())
    assert not verdict.passed, f"shadow rays that see only their own medium passed too: {verdict}"


# slow tier (session 35): the default run keeps one medium's shadow rays from one of its shapes into the other against
# their float64 twin in tests/test_review152.py::test_shadow_rays_from_one_ball_into_the_other, and shadow rays
# through two shapes against volpath in ::test_two_volumes_lit_by_a_directional_light_agree_with_volpath
@pytest.mark.slow
def test_one_medium_in_two_shapes_shadows_itself():
    # One scattering medium (one grid over [-1.1, 1.1] x [-0.5, 0.5]^2) held by a cube and a sphere with a
    # gap: a shadow ray from the sphere towards the light crosses the cube, in the same medium.
    # Shadow rays that leave through the sample's first shape only (what the one-shape walk,
    # ShapeExit, does: the scattering of this scene before several volumes' walk) are detected.
    grid_to_world = T().translate([-1.1, -0.5, -0.5]).scale([2.2, 1.0, 1.0])
    medium = {"type": "heterogeneous", "id": "med", "albedo": 0.8, "scale": 1.5,
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data(12, 3)[..., None]),
                          "to_world": grid_to_world}}

    def scene(integrator):
        sensor = {"type": "perspective", "fov": 50,
                  "to_world": T().look_at(origin=[0.3, -3.6, 0.9], target=[0, 0, 0], up=[0, 0, 1]),
                  "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                  "sampler": {"type": "independent", "sample_count": 1}}
        # a cube and a sphere (two cubes with the same medium Mitsuba merges into one mesh, one shape)
        held = {"type": "ref", "id": "med"}
        cubes = {"a": {"type": "cube", "to_world": T().translate([-0.6, 0, 0]).scale(0.5), "bsdf": {"type": "null"},
                       "interior": held},
                 "b": {"type": "sphere", "center": [0.6, 0, 0], "radius": 0.5, "bsdf": {"type": "null"},
                       "interior": dict(held)}}
        return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor, "med": dict(medium),
                             **cubes, "sun": {"type": "directional", "direction": [1.0, 0.05, -0.1],
                                              "irradiance": {"type": "rgb", "value": 3.0}}})

    vp_scene = scene({"type": "volpath", "max_depth": 2})
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=400)
    rs = scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0})
    renderer = rs.integrator().renderer
    (grid,) = renderer.grids(rs)
    assert len(grid.shapes) == 2 and isinstance(renderer.scattering(rs).exit, scatter.MediaExit)
    floor = sample_bound(vp_scene, grid) / (BATCHES * SPP)
    rc = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=floor)
    print("one medium, two shapes", verdict, rc.mean(), vp.mean())
    assert verdict.passed, str(verdict)
    original, table = scatter.make_shadow, scatter.transition_table

    def first_shape_only(g, dt, exit=None, exact=True, occluders=None):
        if isinstance(exit, scatter.MediaExit):
            return original(g, mi.Float(exit.steps[exit.index]), scatter.ShapeExit(exit.scene, g.shape, g.medium),
                            exact, occluders)
        return original(g, dt, exit, exact, occluders)

    def first_shape_table(scene, media):
        # (since review102 ShapeExit's walk takes every medium-transition surface of the medium's: the second
        # shape is left out of its table here, so that the walk sees the first shape only)
        return [row for row in table(scene, media) if row[0] == mi.ShapePtr(grid.shape)]

    try:
        scatter.make_shadow, scatter.transition_table = first_shape_only, first_shape_table
        wrong = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
    finally:
        scatter.make_shadow, scatter.transition_table = original, table
    verdict, _ = agreement(wrong, vp, alpha=0.001, floor=floor)
    print("first shape only", verdict, wrong.mean())
    assert not verdict.passed, f"shadow rays through the first shape only passed too: {verdict}"


def test_two_volumes_march_with_scattering_as_their_twins(rng):
    # The whole path, deterministic (delta light, no sky): rays from -x through two cubes on their
    # grids' boxes, through renderer.sample. The float64 reference composites each volume's own
    # march_ref, C = C_l + T_l C_r, with each volume's source J_v = albedo_v p_v E T, T the twin of the
    # shadow walk through both volumes (media_shadow_transmittance_ref), each with its own albedo and g.
    # Sources that see only their own volume are told apart.
    from rcq.march.lights import scene_lights
    from rcq.march.march_ref import march_ref
    from rcq.march.scatter_ref import media_shadow_transmittance_ref
    from rcq.optics.phase import hg_ref

    cubes = {"left": dict(centre=(-0.6, 0.0, 0.0), half=0.5, seed=1, albedo=0.7),
             "right": dict(centre=(0.6, 0.0, 0.0), half=0.5, n=12, seed=2, scale=2.0, albedo=0.9, g=0.4)}
    scene = _scene({"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0}, volumes=cubes)
    renderer = scene.integrator().renderer
    grids = renderer.grids(scene)
    n = 2000
    o = np.c_[np.full(n, -3.0), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)]
    target = np.c_[np.full(n, 1.0), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)]
    o[:2], target[:2] = [[-3.0, 0, 0], [-3.0, 0.25, -0.25]], [[1.0, 0, 0], [1.0, 0.25, -0.25]]  # along x
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    L, _ = renderer.sample(scene, ray, mi.Bool(True))
    C = np.array(L, dtype=np.float64).T
    o64, d64 = np.array(ray.o, dtype=np.float64).T, np.array(ray.d, dtype=np.float64).T
    lights = scene_lights(scene)
    exit = renderer.scattering(scene, grids[0]).exit
    shapes = {k: ("box", np.subtract(v["centre"], 0.5), np.add(v["centre"], 0.5)) for k, v in cubes.items()}
    vols = [(g, step, shapes[g.shape_id]) for g, step in zip(grids, exit.steps, strict=True)]

    def twin_source(k, every):
        cfg = cubes[k]
        mine = [v for v in vols if v[0].shape_id == k]

        def J(x, wi):
            out = np.zeros_like(x)
            for light in lights:
                Ld, E = light.at_ref(x)
                T = media_shadow_transmittance_ref(vols if every else mine, x, Ld, np.inf)
                out += (hg_ref(np.sum(wi * Ld, axis=1), cfg.get("g", 0.0)) * T)[:, None] * E
            return cfg["albedo"] * out

        return J

    def reference(every):
        by_id = {g.shape_id: g for g in grids}
        (C_l, T_l), (C_r, _) = (march_ref(by_id[k], renderer.options.for_volume(k), o64, d64,
                                           source=twin_source(k, every)) for k in ("left", "right"))
        return C_l + T_l[:, None] * C_r

    C_ref = reference(True)
    assert C_ref.max() > 0.02  # there is scattered light
    err = np.abs(C - C_ref)
    print("max", err.max(), "mean", err.mean())
    # float32 against float64 on box-shaped volumes (no surface walk offsets inside the march's
    # pieces): 6e-6 seen; 1e-4 allowed
    np.testing.assert_allclose(C, C_ref, atol=1e-4)
    assert np.abs(C - reference(False)).max() > 5e-3  # the other volume's shadow is seen (7.7e-3 here)
