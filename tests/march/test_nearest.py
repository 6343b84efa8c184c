"""filter_type="nearest": the gridvolume reads voxel floor(N u), wrapped; rcq reads it the same way.

Dr.Jit's nearest lookup (``tex_eval``, ``include/drjit/texture_impl.h``)
takes no half-voxel shift and no interpolation: the voxel holding the point,
its index wrapped by ``tex_wrap`` (clipped under clamp).
"""

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.stats import agreement
from rcq.volume.grid import find_grid, nearest_ref
from rcq.volume.lookup import DataLookup

RES = 20
BATCHES, SPP = 8, 128
FLOOR = 1.0 / (BATCHES * SPP)
T = mi.ScalarTransform4f
BOX = T().translate([-1, -1, -1]).scale(2)


@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
@pytest.mark.parametrize("fmt", ["float32", "float16", "uint8"])
def test_nearest_lookup_matches_its_twin(rng, wrap, fmt):
    # Resolutions of powers of two: u = k/N and N u are exact in float32, so the cell faces themselves
    # (the hard case: floor jumps there) compare exactly, as do centres, corners and far periods.
    data = rng.uniform(0, 1, (2, 8, 4)).astype(np.float32)
    data[0, 0, 0] = 0.0
    look = DataLookup(data, fmt, wrap=wrap, filter="nearest")
    stored = look.stored(data)
    faces = np.stack(np.meshgrid(np.arange(-4, 9) / 4, np.arange(-8, 17) / 8, np.arange(-2, 5) / 2,
                                 indexing="ij"), axis=-1).reshape(-1, 3)
    u = np.vstack([faces, rng.uniform(-3, 4, (4000, 3))]).astype(np.float32)
    got = np.array(look.eval(mi.Point3f(*u.T))[0], dtype=np.float64)
    ref = nearest_ref(stored, u.astype(np.float64), wrap)
    # exact voxel values (uint8's lo + k step is rounded to float32 in the kernel)
    tol = 1e-6 if fmt == "uint8" else 0.0
    np.testing.assert_allclose(got, ref, rtol=tol, atol=tol)
    # the stencil: the voxel read and central differences of the voxels one either side
    v, du = look.eval_gradient(mi.Point3f(*u.T))
    np.testing.assert_allclose(np.array(v, dtype=np.float64), ref, rtol=tol, atol=tol)
    for k, n in enumerate((4, 8, 2)):
        e = np.zeros(3)
        e[k] = 1.0 / n
        # the voxels one either side of the voxel read, taken from its centre (exact for these powers of two): from
        # u itself, u + 1/N rounded to float32 can step two voxels where u lies an ulp below a face (session 31:
        # u_y = 1 - 2^-24, N = 8: u + 1/8 rounds to 1.125, voxel 9, mirrored to 6, where the stencil reads 8 -> 7)
        c = u.astype(np.float64)
        c[:, k] = (np.floor(u[:, k] * np.float32(n)).astype(np.float64) + 0.5) / n
        d_ref = (nearest_ref(stored, c + e, wrap) - nearest_ref(stored, c - e, wrap)) * n / 2
        np.testing.assert_allclose(np.array(du[k], dtype=np.float64), d_ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
def test_nearest_twin_matches_mitsuba(rng, wrap):
    # The float64 twin against Mitsuba's own gridvolume, on a rotated grid with 6 x 5 x 7 voxels, at
    # points inside and far beyond the box (kept 1e-4 voxel clear of faces, where float32 may flip).
    data = rng.uniform(0, 1, (7, 5, 6)).astype(np.float32)
    to_world = T().rotate([0.0, 0.6, 0.8], 40).scale([0.6, 0.9, 0.7]) @ BOX  # a unit axis (see README)
    scene = mi.load_dict({"type": "scene", "c": {
        "type": "cube", "bsdf": {"type": "null"},
        "interior": {"type": "heterogeneous", "sigma_t": {
            "type": "gridvolume", "data": mi.TensorXf(data[..., None]), "to_world": to_world,
            "filter_type": "nearest", "wrap_mode": wrap}}}})
    grid = find_grid(scene)
    assert (grid.filter, grid.wrap) == ("nearest", wrap)
    np.testing.assert_allclose(grid.to_world, np.array(to_world.matrix), atol=1e-6)
    u = rng.uniform(-1.5, 2.5, (3000, 3))
    res = np.array([6, 5, 7])
    u = u[np.all(np.abs(u * res - np.round(u * res)) > 1e-4, axis=1)]
    world = np.c_[u, np.ones(len(u))] @ np.array(to_world.matrix).T
    mei = mi.MediumInteraction3f()
    mei.p = mi.Point3f(*world[:, :3].T.astype(np.float32))
    theirs = np.array(grid.medium.get_scattering_coefficients(mei)[2])[0]
    np.testing.assert_allclose(nearest_ref(data, u, wrap), theirs, atol=1e-6)


def _scene(integrator, filter_type="nearest", wrap="clamp"):
    rng = np.random.default_rng(3)
    # coarse, with one dense voxel: nearest draws it as a sharp box, trilinear as a blur over its neighbours
    data = rng.uniform(0.1, 0.3, (3, 4, 3)).astype(np.float32)
    data[1, 2, 1] = 3.0
    rotated = T().rotate([0, 0, 1], 30).rotate([1, 0, 0], 20).scale([0.8, 0.6, 0.7]) @ BOX
    sensor = {"type": "perspective", "fov": 50,
              "to_world": T().look_at(origin=[0.4, 3.2, 2.6], target=[0, 0, 0], up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor,
                         "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
                         "vol": {"type": "sphere", "radius": 0.9, "bsdf": {"type": "null"},
                                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 1.5,
                                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                                          "to_world": rotated, "filter_type": filter_type,
                                                          "wrap_mode": wrap}}}})


@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
def test_nearest_agrees_with_volpath(wrap):
    # A rotated, anisotropic 3 x 4 x 3 grid under nearest inside a sphere (beyond the oriented box the
    # wrap mode's voxels). Reading it trilinearly instead is told apart.
    vp_scene = _scene({"type": "volpath", "max_depth": 1}, wrap=wrap)
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    rc_scene = _scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, wrap=wrap)
    assert (rc_scene.integrator().renderer.grid(rc_scene).filter,
            rc_scene.integrator().renderer.grid(rc_scene).wrap) == ("nearest", wrap)
    rc = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, str(verdict)
    grid = rc_scene.integrator().renderer.grid(rc_scene)
    grid.filter = "trilinear"
    grid.store(grid.data_format)
    wrong = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    assert not agreement(wrong, vp, alpha=0.001, floor=FLOOR)[0].passed


# slow tier (session 35): [options2] (Goss), [options3] (Phong), [options4] (preintegrated: skipping alone, no twin);
# the default run keeps the nearest grid's march against march_ref and skipping's equal image in [options0] (post)
# and [options1] (pre)
@pytest.mark.parametrize("options", [{}, {"order": "pre"},
                                     *(pytest.param(o, marks=pytest.mark.slow) for o in (
                                         {"order": "pre", "interpolation": "goss"}, {"shading": "phong"},
                                         {"order": "preintegrated"}))])
def test_nearest_march_matches_its_twin_and_skipping_changes_no_bit(rng, options):
    # TF mode on a nearest grid: the march against march_ref (the twin reads voxel floor(N u) too); a
    # sample whose float32 position lies on the other side of a cell face than its float64 one reads the
    # neighbouring voxel, so a small share of rays may differ. Skipping on and off: the same image.
    from rcq.io.scene import render
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.optics.shade import Light
    from rcq.renderer import make_plan
    from tests.conftest import grid_scene

    data = np.zeros((16, 18, 20), np.float32)
    data[3:9, 4:12, 2:10] = rng.uniform(0.2, 1.0, (6, 8, 8))
    d = grid_scene(data, to_world=T().rotate([0, 0.6, 0.8], 25).scale([1.0, 0.8, 0.9]), env=[0.2, 0.2, 0.2],
                   res=(24, 24))
    d["cube"]["interior"]["sigma_t"]["filter_type"] = "nearest"
    d["sun"] = {"type": "directional", "direction": [0.3, -1.0, -0.4], "irradiance": {"type": "rgb", "value": 1.0}}
    d["integrator"] = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.1 0 0 0 0; 1 1 0.6 0.3 0.6",
                       "samples_per_voxel": 2.0, "termination": 0.0, **options}
    scene = mi.load_dict(d)
    renderer = scene.integrator().renderer
    grid = renderer.grid(scene)
    assert grid.filter == "nearest"
    lights = [Light("directional", (0.3, -1.0, -0.4), (1.0, 1.0, 1.0))] if "shading" in options else []
    n = 3000
    o = rng.normal(size=(n, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    dirs = rng.uniform(-0.6, 0.6, (n, 3)) - o
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    if options.get("order") != "preintegrated":  # the twin has no pre-integration table
        opts = renderer.options.with_(empty_space_skipping=False)
        C, _, _ = march(make_plan(grid, opts, lights, (0.0, 0.6, 0.8)), mi.Point3f(*o.T.astype(np.float32)),
                        mi.Vector3f(*dirs.T.astype(np.float32)), mi.Float(np.inf), True)
        o64, d64 = o.astype(np.float32).astype(np.float64), dirs.astype(np.float32).astype(np.float64)
        C_ref, _ = march_ref(grid, opts, o64, d64, lights=lights, view=(0.0, 0.6, 0.8))
        err = np.abs(np.array(C, dtype=np.float64).T - C_ref).max(axis=1)
        assert np.mean(err > 1e-4) < 0.01 and np.median(err) < 1e-5
        grid.filter = "trilinear"  # the twin reading trilinearly is told apart
        C_tri, _ = march_ref(grid, opts, o64, d64, lights=lights, view=(0.0, 0.6, 0.8))
        grid.filter = "nearest"
        assert np.mean(np.abs(np.array(C, dtype=np.float64).T - C_tri).max(axis=1) > 1e-3) > 0.2
    images = []
    for skip in (False, True):
        renderer.set_options(empty_space_skipping=skip)
        images.append(render(scene, seed=2))
    assert renderer.plan(scene).skipper is not None
    assert np.array_equal(images[0], images[1])


@pytest.mark.parametrize("integrator", [{}, {"tf": "linear", "tf_points": "0 0.1 0.2 0.9 0.05; 1 0.95 0.9 0.2 0.9"}],
                         ids=["physical", "linear"])
def test_gradient_under_nearest_matches_central_differences_of_the_twin(rng, integrator):
    # The lookup of voxel floor(N u) is linear in the data: reverse mode by the replay against central
    # differences of march_ref (which reads nearest too), entry by entry.
    from tests.conftest import grid_scene
    from tests.test_gradients import FD_SHAPE, _clear_rays, _fd, _reverse

    # (review317: test_gradients' grid of its central differences, 3 x 4 x 5, 60 entries; 4 x 5 x 6 before)
    data = np.random.default_rng(3).uniform(0, 1, FD_SHAPE).astype(np.float32)
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, res=(8, 8), env=[0.5, 0.7, 1.0], scale=2.0,
                   to_world=T().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    d["cube"]["interior"]["sigma_t"]["filter_type"] = "nearest"
    scene = mi.load_dict(d)
    assert scene.integrator().renderer.grid(scene).filter == "nearest"
    o, dirs = _clear_rays(rng, scene, 1e-5)  # samples clear of the cell faces (NEAREST_FACE) and other kinks
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    key = next(k for k in mi.traverse(scene).keys() if k.endswith("sigma_t.data"))
    g = _reverse(scene, key, o, dirs, dL)
    fd = _fd(scene, "data", o, dirs, dL)
    g = g.reshape(fd.shape)
    assert np.abs(fd).max() > 1e-3
    assert np.abs(g - fd).max() / np.abs(fd).max() < 2e-4
