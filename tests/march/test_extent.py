"""The medium where volpath has it: inside its shape, within the grid's world-axis-aligned box.

Each scene is rendered by Mitsuba's volpath (albedo 0: the unbiased
estimate of L_env T) and by raycast in physical mode (f = 8, no early
termination), and compared with the per-pixel Welch test of
:mod:`rcq.analysis.stats`. Each case also shows that the test can fail:
marching the grid's own box instead (what raycast did before it followed
the shape) is detected.
"""

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.stats import agreement
from rcq.march.extent import medium_intervals, shape_is_grid_box
from rcq.scenes import generate

RES = 20
BATCHES, SPP = 8, 128
FLOOR = 1.0 / (BATCHES * SPP)  # volpath's samples are 0 or L_env = 1: one sample's weight in a pixel mean


def _data(n=12, seed=4):
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    v = 0.6 + 0.4 * np.sin(5 * x + 3 * y) * np.cos(4 * z) + 0.1 * rng.uniform(size=(n, n, n))
    return np.clip(v, 0.05, None).astype(np.float32)


def _scene(shape: dict, grid_to_world, integrator, sensor_medium=False, origin=(0.4, 3.2, 2.6), medium=None,
           **gridvolume):
    """The volume in ``shape``, seen against a white sky; ``medium`` replaces the heterogeneous one, and
    ``gridvolume`` adds properties to its grid (``wrap_mode``)."""
    medium = dict(medium) if medium is not None else {
        "type": "heterogeneous", "albedo": 0.0, "scale": 1.5,
        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]), "to_world": grid_to_world,
                    **gridvolume}}
    medium["id"] = "med"
    sensor = {"type": "perspective", "fov": 50,
              "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    if sensor_medium:
        sensor["medium"] = {"type": "ref", "id": "med"}
    return mi.load_dict({"type": "scene", "integrator": integrator, "med": medium, "sensor": sensor,
                         "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
                         "vol": {**shape, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}}})


BOX = mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)


def _torus_obj(path):
    return generate.torus_obj(str(path))  # R = 0.6, r = 0.25 about z


def _cases(tmp_path):
    rotated = mi.ScalarTransform4f().rotate([0, 0, 1], 30).rotate([1, 0, 0], 20).scale([0.8, 0.6, 0.7]) @ BOX
    return {
        "sphere in a larger grid": dict(shape={"type": "sphere", "radius": 0.8}, grid_to_world=BOX),
        "rotated grid, border clamped, in a cube": dict(shape={"type": "cube"}, grid_to_world=rotated),
        "torus mesh": dict(shape={"type": "obj", "filename": _torus_obj(tmp_path / "torus.obj")},
                           grid_to_world=BOX),
        "camera inside the torus": dict(shape={"type": "obj", "filename": _torus_obj(tmp_path / "torus.obj")},
                                        grid_to_world=BOX, sensor_medium=True, origin=(0.6, 0.0, 0.0)),
    }


# slow tier (session 34): [sphere in a larger grid] and [torus mesh]; the default run keeps a shape's extent against
# volpath (and the grid's box alone told apart) on a mesh that is not convex in [camera inside the torus] (the same
# torus, its rays starting inside it) and on a shape that is not the grid's box in [rotated grid, border clamped, in
# a cube]; the sphere's extent against volpath in ::test_a_homogeneous_medium_agrees_with_volpath[sphere]
@pytest.mark.parametrize("case", [pytest.param("sphere in a larger grid", marks=pytest.mark.slow),
                                  "rotated grid, border clamped, in a cube",
                                  pytest.param("torus mesh", marks=pytest.mark.slow), "camera inside the torus"])
def test_raycast_agrees_with_volpath(tmp_path, case):
    kw = _cases(tmp_path)[case]
    vp_scene = _scene(integrator={"type": "volpath", "max_depth": 1}, **kw)
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    scene = _scene(integrator={"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, **kw)
    rc = render_batches(scene, scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, f"{case}: {verdict}"
    # The same scene marched over the grid's box, ignoring the shape (and the
    # border beyond the rotated box), must be told apart.
    renderer = scene.integrator().renderer
    renderer.grid(scene)
    renderer._box_path = True
    wrong = render_batches(scene, scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(wrong, vp, alpha=0.001, floor=FLOOR)
    assert not verdict.passed, f"{case}: the box alone passed too: {verdict}"


def test_the_grid_box_cube_takes_the_box_path():
    scene = _scene({"type": "cube"}, BOX, {"type": "raycast"})  # Mitsuba's cube is [-1, 1]^3, as BOX maps the grid
    grid = scene.integrator().renderer.grid(scene)
    assert shape_is_grid_box(grid.shape, grid.to_world)
    assert scene.integrator().renderer._box_path
    sphere = _scene({"type": "sphere"}, BOX, {"type": "raycast"})
    grid = sphere.integrator().renderer.grid(sphere)
    assert not shape_is_grid_box(grid.shape, grid.to_world)


def test_intervals_of_a_torus_by_hand(tmp_path):
    # A ray along the x axis through a torus R = 0.6, r = 0.25 crosses it on
    # [-0.85, -0.35] and [0.35, 0.85] (|x| = R -+ r), from o = (-2, 0, 0):
    # t in [1.15, 1.65] and [2.35, 2.85]; a triangle mesh of 48 x 24 facets
    # is within r (1 - cos(pi/24)) = 2.1e-3 of the true surface.
    scene = _scene({"type": "obj", "filename": _torus_obj(tmp_path / "t.obj")}, BOX, {"type": "raycast"})
    grid = scene.integrator().renderer.grid(scene)
    pieces = medium_intervals(scene, grid.shape, grid.medium, mi.Point3f(-2, 0, 0), mi.Vector3f(1, 0, 0),
                              mi.Float(np.inf), mi.Bool(True))
    got = [(float(a[0]), float(b[0])) for a, b in pieces]
    np.testing.assert_allclose(got, [(1.15, 1.65), (2.35, 2.85)], atol=3e-3)
    # The grid's box [-1, 1]^3 clips: a ray that starts inside the torus (sensor medium) begins at 0.
    pieces = medium_intervals(scene, grid.shape, grid.medium, mi.Point3f(0.6, 0, 0), mi.Vector3f(1, 0, 0),
                              mi.Float(np.inf), mi.Bool(True), inside0=True)
    np.testing.assert_allclose([(float(a[0]), float(b[0])) for a, b in pieces], [(0.0, 0.25)], atol=3e-3)


@pytest.mark.parametrize("case", ["sphere in a larger grid", "rotated grid, border clamped, in a cube", "torus mesh"])
def test_skipping_stays_exact_on_the_general_path(tmp_path, case):
    # Empty blocks (a zero slab through the data) inside shapes that are not
    # the grid's box: the skipped march is the full march, bit for bit.
    kw = _cases(tmp_path)[case]
    images = []
    for skip in (True, False):
        scene = _scene(integrator={"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0,
                                   "empty_space_skipping": skip}, **kw)
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        data = np.array(params[key])
        data[:, :, :10] = 0.0  # the first of two blocks along x empty, with the voxel its stencils reach
        params[key] = mi.TensorXf(data)
        params.update()
        images.append(np.array(mi.render(scene, spp=2, seed=1)))
        if skip:
            assert scene.integrator().renderer.plan(scene).skipper is not None
    assert np.array_equal(images[0], images[1])


# slow tier (session 34): [mirror]; the default run keeps a wrap mode against volpath (clamp told apart) in [repeat]
# and the mirror's lookup, far outside the box, against its twin in ::test_wrapped_lookup_matches_its_twin
@pytest.mark.parametrize("wrap_mode", ["repeat", pytest.param("mirror", marks=pytest.mark.slow)])
def test_wrap_modes_agree_with_volpath(wrap_mode):
    # A rotated, shrunken grid inside a larger cube: the cube's inside within the grid's world-axis-aligned
    # box reads the wrapped data (Dr.Jit's tex_wrap: modulo, mirror reflecting every other period).
    small = mi.ScalarTransform4f().rotate([0, 0, 1], 30).rotate([1, 0, 0], 20).scale([0.5, 0.4, 0.45]) @ BOX

    def scene(integrator, wrap):
        return _scene({"type": "cube"}, small, integrator, wrap_mode=wrap)

    vp_scene = scene({"type": "volpath", "max_depth": 1}, wrap_mode)
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    rc_scene = scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, wrap_mode)
    assert rc_scene.integrator().renderer.grid(rc_scene).wrap == wrap_mode  # read from Mitsuba's lookups
    rc = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, f"{wrap_mode}: {verdict}"
    # reading the border voxels instead (clamp) is told apart
    clamp = scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, "clamp")
    wrong = render_batches(clamp, clamp.integrator(), batches=4, spp=32, seed0=0)
    assert not agreement(wrong, vp, alpha=0.001, floor=FLOOR)[0].passed


def test_wrapped_lookup_matches_its_twin(rng):
    # The kernel's wrapped lookup against the plain NumPy twin, far outside the box too.
    from rcq.volume.grid import trilinear_ref
    from rcq.volume.lookup import DataLookup

    data = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    u = rng.uniform(-3, 4, (4000, 3))
    u[:8] = [[0, 0, 0], [1, 1, 1], [-1, 0.5, 0.5], [2, 0.5, 0.5], [0.5 / 7, 0.5, 0.5], [-0.5 / 7, 0.5, 0.5],
             [1 + 0.5 / 7, 0.5, 0.5], [3.0, -2.0, 1.5]]  # faces, centres of border voxels, whole periods
    for wrap in ("clamp", "repeat", "mirror"):
        ours = np.array(DataLookup(data, wrap=wrap).eval(mi.Point3f(*u.T.astype(np.float32)))[0], dtype=np.float64)
        u64 = u.astype(np.float32).astype(np.float64)
        ref = trilinear_ref(data, u64, wrap)
        np.testing.assert_allclose(ours, ref, atol=2e-5, err_msg=wrap)
        # the shading stencil: value and central differences one voxel either side, wrapped alike
        v, du = DataLookup(data, wrap=wrap).eval_gradient(mi.Point3f(*u.T.astype(np.float32)))
        np.testing.assert_allclose(np.array(v, dtype=np.float64), ref, atol=2e-5, err_msg=wrap)
        for k, n in enumerate((7, 6, 5)):
            e = np.zeros(3)
            e[k] = 1.0 / n
            d_ref = (trilinear_ref(data, u64 + e, wrap) - trilinear_ref(data, u64 - e, wrap)) * n / 2
            np.testing.assert_allclose(np.array(du[k], dtype=np.float64), d_ref, atol=2e-4, err_msg=wrap)


# slow tier (session 35): [sphere]; the default run keeps a homogeneous medium's extent against volpath (a wrong
# extinction told apart) in [cube], and in a sphere (with a hollow) in
# tests/test_review102.py::test_a_hollow_or_wall_inside_the_medium_is_empty_as_in_volpath
@pytest.mark.parametrize("shape", [pytest.param({"type": "sphere", "radius": 0.9}, marks=pytest.mark.slow),
                                   {"type": "cube"}], ids=["sphere", "cube"])
def test_a_homogeneous_medium_agrees_with_volpath(shape):
    # Constant sigma_t = 0.9 inside the shape: T = exp(-0.9 chord). The one-voxel grid over the shape's
    # bounding box reads 0.9 everywhere; the extent is the shape's inside.
    def scene(integrator):
        return _scene(shape, BOX, integrator, medium={"type": "homogeneous", "sigma_t": 0.9, "albedo": 0.0})

    vp_scene = scene({"type": "volpath", "max_depth": 1})
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    rc_scene = scene({"type": "raycast", "termination": 0.0})
    rc = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, str(verdict)
    # a wrong extinction is told apart
    params = mi.traverse(rc_scene)
    params["med.sigma_t.value.value"] = 0.8
    params.update()
    wrong = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    assert not agreement(wrong, vp, alpha=0.001, floor=FLOOR)[0].passed


def test_two_media_are_refused_by_the_one_grid_reader_naming_both_shapes():
    # find_grid (the exact plugin's reader) takes one medium; the renderer reads several (test_volumes.py)
    from rcq.errors import SceneError
    from rcq.volume.grid import find_grid

    med = {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}
    scene = mi.load_dict({"type": "scene",
                          "left": {"type": "sphere", "center": [-2, 0, 0], "bsdf": {"type": "null"}, "interior": med},
                          "right": {"type": "sphere", "center": [2, 0, 0], "bsdf": {"type": "null"},
                                    "interior": {**med, "sigma_t": 0.6}}})
    with pytest.raises(SceneError, match="2 media \\('left', 'right'\\)"):
        find_grid(scene)
    assert len(mi.load_dict({"type": "raycast"}).renderer.grids(scene)) == 2
    # Mitsuba makes one medium of two equal definitions: one grid, held by both shapes
    same = mi.load_dict({"type": "scene",
                         "left": {"type": "sphere", "center": [-2, 0, 0], "bsdf": {"type": "null"}, "interior": med},
                         "right": {"type": "sphere", "center": [2, 0, 0], "bsdf": {"type": "null"},
                                   "interior": dict(med)}})
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(same)
    assert len(grids) == 1 and [s.id() for s in grids[0].shapes] == ["left", "right"]
