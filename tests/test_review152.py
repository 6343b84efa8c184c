r"""review152: media far from the origin, the parts review146 left: shadow rays, cylinders, short corner chords.

A user places a scan where its header puts it (the grid's ``to_world`` translated by s (1, -0.7, 0.4), s = 1e3 or
1e4, the camera and the lights with it) and holds its scattering medium (albedo 0.8, physical mode) in a sphere, a
turned cube mesh, two balls of one medium, or Mitsuba's cylinder capped by two disks. review146 made the camera
rays' pieces exact in float64; single scattering's shadow rays (:mod:`rcq.march.scatter`) still took Mitsuba's
float32 hits and its spawned rays (``(1 + max|p|) 1500 2^-24`` off the surface along the normal,
``Interaction::offset_p`` in ``include/mitsuba/render/interaction.h``: 0.089 at 1e3), the cylinder's hits stayed
Mitsuba's float32 ones (``src/shapes/cylinder.cpp``: the ray taken into its frame by the float32 inverse), and a
chord shorter than the walk's 16-ulp spawn offset ran on to the medium's box.

The twins are this file's own float64 geometry (a sphere's quadratic, Moller-Trumbore of the mesh's float32
triangles, the cylinder's quadratic in the frame of its float32 ``to_world`` and its caps' own planes) and
:func:`rcq.march.scatter_ref` / :func:`rcq.march.march_ref.march_ref` for the integrals. Numbers measured on
llvm_ad_rgb.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from rcq.march.scatter_ref import _tau_piece, media_shadow_transmittance_ref
from tests.conftest import grid_scene
from tests.test_review146 import DIRECTION, EYE, RES, TF, T, _box_clip, _data, _mesh_piece, _rays

NULL = {"type": "null"}
AXIS = (np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)).tolist()


def _medium(shift):
    return {"type": "heterogeneous", "albedo": 0.8, "scale": 2.0, "id": "ma",
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                        "to_world": T().translate(shift.tolist()) @ T().translate([-1, -1, -1]).scale(2)}}


def _scattering_scene(s, shape):
    """The medium in a sphere of radius 0.75, the turned cube mesh of review146, or two balls of radius 0.35 0.4
    either side of the centre along x; a sun along -x."""
    shift = DIRECTION * s
    d = {"type": "scene", "integrator": {"type": "raycast"}, "ma": _medium(shift),
         "sun": {"type": "directional", "direction": [-1.0, -0.3, -0.2], "irradiance": 3.0},
         "sensor": {"type": "perspective", "fov": 30.0, "to_world": T().look_at(
             origin=(shift + [0.3, 0.8, 4.0]).tolist(), target=shift.tolist(), up=[0, 1, 0]),
             "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}}
    ref = {"type": "ref", "id": "ma"}
    if shape == "sphere":
        d["ball"] = {"type": "sphere", "center": shift.tolist(), "radius": 0.75, "bsdf": NULL, "interior": ref}
    elif shape == "mesh":
        d["cube"] = {"type": "cube", "to_world": T().translate(shift.tolist()).rotate(AXIS, 37.0).scale(0.55),
                     "bsdf": NULL, "interior": ref}
    else:
        for k, c in enumerate(_balls(s)):
            d[f"ball{k}"] = {"type": "sphere", "center": c.tolist(), "radius": 0.35, "bsdf": NULL, "interior": ref}
    return mi.load_dict(d)


def _balls(s):
    shift = DIRECTION * s
    return [shift + [-0.4, 0.0, 0.0], shift + [0.4, 0.0, 0.0]]


def _shadow(scene, x32, w32):
    """The renderer's shadow transmittance (its own exit and shadow step) from the points along the directions."""
    mi.render(scene, spp=1)  # the renderer's set-up
    R = scene.integrator().renderer
    g = R.grids(scene)[0]
    sc = R.scattering(scene, g)
    from rcq.march import scatter

    dt = sc.exit.steps[0] if isinstance(sc.exit, scatter.MediaExit) else None
    if dt is None:
        o = R.options
        dt = g.voxel_length / min(o.shadow_samples_per_voxel, o.samples_per_voxel)
    shadow = scatter.make_shadow(g, mi.Float(dt), sc.exit)
    T_ = shadow(mi.Point3f(*x32.T), mi.Vector3f(*w32.T), mi.Float(dr.inf))
    return np.array(T_, np.float64), g, dt


def _points(rng, n, centre, radius):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return centre + u * radius * rng.uniform(0.0, 1.0, (n, 1)) ** (1 / 3)


@pytest.mark.parametrize("shape", ["sphere", "mesh"])
# slow tier (session 35): s = 0 and 1e3 (about 0.5 s cold each); the default run keeps both shapes' shadow rays
# against the twin at 1e4, where the float32 code before was furthest off, in [10000.0-sphere] and [10000.0-mesh]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4])
def test_shadow_rays_out_of_a_sphere_or_a_turned_cube_far_from_the_origin(shape, s):
    r"""1000 shadow rays from points within 0.5 of the medium's centre (a sphere of radius 0.75, or the turned cube
    of half-width 0.55), random directions, marched by the renderer's shadow march against the twin: the exit's t
    by the float64 quadratic or Moller-Trumbore from the float32 point, the same segments marched in float64
    (:func:`rcq.march.scatter_ref._tau_piece`). Before (``VolumeRenderer.exact_shadows = False``): sphere 1.3e-7,
    3.2e-5, 4.8e-4 at s = 0, 1e3, 1e4 (Mitsuba's float32 sphere test, and the unit-cube origin ``M x`` in float32);
    mesh 1.3e-7, 1.5e-7, 2.0e-4. Now 1.1e-7 to 1.2e-7 at all six; bound 1e-6."""
    rng = np.random.default_rng(1)
    shift = DIRECTION * s
    x32 = _points(rng, 1000, shift, 0.5).astype(np.float32)
    w = rng.normal(size=(1000, 3))
    w32 = (w / np.linalg.norm(w, axis=1, keepdims=True)).astype(np.float32)
    scene = _scattering_scene(s, shape)
    got, grid, dt = _shadow(scene, x32, w32)
    x, w = x32.astype(np.float64), w32.astype(np.float64)
    if shape == "sphere":  # |x + t w - c|^2 = r^2, |w| = 1 to float32 rounding: the exit root of the full quadratic
        q = x - shift
        A = np.sum(w * w, axis=1)
        B = np.sum(w * q, axis=1)
        t1 = (-B + np.sqrt(B * B - A * (np.sum(q * q, axis=1) - 0.75 ** 2))) / A
    else:
        params = mi.traverse(scene.shapes()[0])
        _, t1 = _mesh_piece(x, w, np.array(params["vertex_positions"], np.float64).reshape(-1, 3),
                            np.array(params["faces"], np.int64).reshape(-1, 3))
    ref = np.exp(-_tau_piece(grid, x, w, np.zeros(len(x)), t1, dt))
    assert ref.min() < 0.3 and ref.max() > 0.7
    err = np.abs(got - ref).max()
    assert err <= 1e-6, err


# slow tier (session 36): s = 0 and 1e3 (0.3 s cold each); the default run keeps the two balls' shadow walk against
# the twin at 1e4, where the spawn offset before was furthest off (0.66), in [10000.0]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4])
def test_shadow_rays_from_one_ball_into_the_other(s):
    r"""One medium in two balls of radius 0.35 (the several shapes' shadow walk, :class:`rcq.march.scatter
    .MediaExit`); 1000 shadow rays from points of the first ball towards the second (along +x, spread by 0.1).
    The twin: each ball's float64 chord on the same grid (:func:`rcq.march.scatter_ref
    .media_shadow_transmittance_ref`). Before: 1.1e-3, 0.41, 0.66 at s = 0, 1e3, 1e4 (Mitsuba's spawn offset at
    the first ball's exit, 1.6e-4 / 0.089 / 0.89 along its normal, moved the re-entry into the second); now
    1.9e-6 at the origin and 1.6e-7 at 1e3 and 1e4 over the rays more than 8 float32 ulps of the coordinates from
    the second ball's silhouette (there Mitsuba's own float32 sphere test decides hit or miss: 4 rays of 1000 at
    1e3, up to 0.043 off, 10 at 1e4, up to 0.13; review146 left the camera rays there too); bound 1e-5."""
    rng = np.random.default_rng(1)
    n = 1000
    c0, c1 = (np.float32(c).astype(np.float64) for c in _balls(s))
    x32 = _points(rng, n, c0, 0.3).astype(np.float32)
    w = np.tile([1.0, 0.0, 0.0], (n, 1)) + 0.1 * rng.normal(size=(n, 3))
    w32 = (w / np.linalg.norm(w, axis=1, keepdims=True)).astype(np.float32)
    got, grid, dt = _shadow(_scattering_scene(s, "two balls"), x32, w32)
    x, w = x32.astype(np.float64), w32.astype(np.float64)
    r = float(np.float32(0.35))
    ref = media_shadow_transmittance_ref([(grid, dt, ("sphere", c0, r)), (grid, dt, ("sphere", c1, r))], x, w,
                                         np.full(n, np.inf))
    dist = np.linalg.norm(np.cross(c1 - x, w), axis=1) / np.linalg.norm(w, axis=1)
    clear = np.abs(dist - r) > 8.0 * 2.0 ** -23 * max(abs(s), 1.0)
    through = clear & (dist < r)
    assert through.sum() > 400 and clear.sum() >= n - 40
    err = np.abs(got - ref)[clear].max()
    assert err <= 1e-5, err


def _cylinder_scene(s):
    """The medium in a cylinder of radius 0.6 from z = -0.7 to 0.7 turned by 37 degrees about (1, 2, 3), capped by
    two disks (the bottom one facing out by ``flip_normals``), all translated by s DIRECTION; review146's view."""
    shift = DIRECTION * s
    sensor = {"type": "perspective", "fov": 24.0, "far_clip": 1e5,
              "to_world": T().look_at(origin=(EYE + shift).tolist(), target=shift.tolist(), up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": TF,
                                        "samples_per_voxel": 2.0},
                   sensor=sensor, to_world=T().translate(shift.tolist()))
    d["ma"] = {**d.pop("cube")["interior"], "id": "ma"}
    ref = {"type": "ref", "id": "ma"}
    turn = T().translate(shift.tolist()).rotate(AXIS, 37.0)
    d["tube"] = {"type": "cylinder", "radius": 0.6, "p0": [0, 0, -0.7], "p1": [0, 0, 0.7], "to_world": turn,
                 "bsdf": NULL, "interior": ref}
    d["top"] = {"type": "disk", "to_world": turn @ T().translate([0, 0, 0.7]).scale(0.6), "bsdf": NULL,
                "interior": ref}
    d["bottom"] = {"type": "disk", "to_world": turn @ T().translate([0, 0, -0.7]).scale(0.6), "flip_normals": True,
                   "bsdf": NULL, "interior": ref}
    return mi.load_dict(d)


def _cylinder_piece(o, d, scene):
    """float64 [t0, t1] of the rays inside the capped cylinder: the tube x^2 + y^2 <= 1 in the frame of its float32
    to_world (the stable quadratic), between the two caps' own planes (each disk's float32 to_world: its centre and
    the normal, the cross product of its first two columns, oriented away from the tube's centre)."""
    mats = {sh.class_name() + str(k): np.array(mi.traverse(sh)["to_world"].matrix, np.float32).reshape(4, 4)
            .astype(np.float64) for k, sh in enumerate(scene.shapes())}
    M = next(m for k, m in mats.items() if k.startswith("Cylinder"))
    inv = np.linalg.inv(M)
    a = o @ inv[:3, :3].T + inv[:3, 3]
    b = d @ inv[:3, :3].T
    A = b[:, 0] ** 2 + b[:, 1] ** 2
    B = 2.0 * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    C = a[:, 0] ** 2 + a[:, 1] ** 2 - 1.0
    disc = B * B - 4.0 * A * C
    sq = np.sqrt(np.maximum(disc, 0.0))
    q = -0.5 * (B + np.where(B >= 0.0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1, r2 = q / A, C / q
    t0 = np.where(disc > 0.0, np.minimum(r1, r2), np.inf)
    t1 = np.where(disc > 0.0, np.maximum(r1, r2), -np.inf)
    centre = M[:3, :3] @ [0.0, 0.0, 0.5] + M[:3, 3]
    for k, D in mats.items():
        if not k.startswith("Disk"):
            continue
        c, nn = D[:3, 3], np.cross(D[:3, 0], D[:3, 1])
        nn = nn if np.dot(nn, c - centre) > 0.0 else -nn
        den = d @ nn
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = ((c - o) @ nn) / den
        t0 = np.where(den < 0.0, np.maximum(t0, tp), t0)
        t1 = np.where(den > 0.0, np.minimum(t1, tp), t1)
    return t0, t1


# slow tier (session 35): s = 0 and 1e3 (0.8 and 1.2 s cold); the default run keeps the capped cylinder against its
# twin far from the origin at 1e4 (its caps rounded, the short chord under the spawn offset) in [10000.0]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4])
def test_a_capped_cylinder_far_from_the_origin_marches_as_its_twin(s):
    r"""review146's grid and view (the demo's TF, f = 2, 12 x 12 pixel centres) with the medium in a capped cylinder
    (``_cylinder_scene``), max over C and T against the twin (``_cylinder_piece``, clipped to the box, marched by
    ``march_ref``). Before: 6.0e-5 at the origin and 4.4e-3 at 1e3 (the tube's hits Mitsuba's float32 ones, its
    spawned rays 0.089 off the surface at 1e3); at 1e4 the scene was refused ("the medium's shape 'tube'
    (Cylinder) is not closed": the caps' centres, rounded to float32 at 1e4, lay 1.6e-3 off the rims in the tube's
    frame, over the 1e-4 allowed), and with that allowed it rendered 0.031 off. Now 2.0e-7, 1.7e-7; at 1e4 1.9e-7
    but on the one ray of 144 that clips the rim over a chord (3.7e-3) shorter than the walk's spawn offset (16
    float32 ulps, 9.5e-3 at 1e4): its piece now ends at its entry (7.5e-3 off), where it ran on to the box (0.85
    off, ``skipped_exit``). Bound 1.5e-6 (review146's), 0.02 on rays whose chord is under the offset."""
    scene = _cylinder_scene(s)
    mi.render(scene, spp=1)
    R = scene.integrator().renderer
    ray = _rays(scene)
    C, Tr, _, _ = R.trace(scene, ray)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    shift = DIRECTION * s
    t0, t1 = _cylinder_piece(o, d, scene)
    t0, t1 = _box_clip(o, d, shift - 1.0, shift + 1.0, np.maximum(t0, 0.0), t1)
    some = t1 > t0
    C_ref, T_ref = np.zeros((o.shape[0], 3)), np.ones(o.shape[0])
    C_ref[some], T_ref[some] = march_ref(R.grid(scene), R.options, o[some] + t0[some, None] * d[some], d[some],
                                         maxt=(t1 - t0)[some])
    assert some.sum() > 60 and C_ref.max() > 0.9
    err = np.maximum(np.abs(np.array(C, np.float64).T - C_ref).max(axis=1), np.abs(np.array(Tr, np.float64) - T_ref))
    short = some & (t1 - t0 < 16.0 * 2.0 ** -24 * (1.0 + np.abs(shift).max()))
    assert short.sum() <= 2
    assert err[~short].max() <= 1.5e-6, err[~short].max()
    assert err.max() <= 0.02, err.max()


def test_a_capped_cylinder_at_1e4_is_closed():
    """The capped cylinder of ``_cylinder_scene`` at 1e4: its caps are its rims (``rcq.volume.grid.capped_cylinders``)
    to the float32 rounding of the three to_world's translations. Before: the caps' centres, 1.6e-3 off the rims in
    the tube's frame (its ulps of 1e4, 9.8e-4, over the radius 0.6), were over the 1e-4 allowed and the scene was
    refused as not closed; a cap 0.05 off its rim (world units, along the axis: 0.036 of the tube's length) is
    still refused."""
    from rcq.errors import SceneError
    from rcq.volume.grid import capped_cylinders

    scene = _cylinder_scene(1e4)
    shapes = [sh for sh in scene.shapes() if sh.is_medium_transition()]
    assert len(capped_cylinders(shapes)) == 3
    d = {sh.id(): sh for sh in shapes}
    tube = d["tube"]
    turn = T().translate((DIRECTION * 1e4).tolist()).rotate(AXIS, 37.0)
    off = mi.load_dict({"type": "disk", "to_world": turn @ T().translate([0, 0, 0.75]).scale(0.6),
                        "bsdf": NULL, "interior": tube.interior_medium()})
    with pytest.raises(SceneError, match="not closed"):
        capped_cylinders([tube, d["bottom"], off])


def test_a_corner_chord_shorter_than_the_spawn_offset_is_not_run_on_to_the_box():
    r"""review146's turned cube mesh at 1e3 and the ray of its stress test (benchmarks/review146_stress.py, seed 0)
    that clips a corner over a chord of 9.2e-5, shorter than the walk's spawn offset of 16 float32 ulps (9.5e-4
    there): the ray spawned off the entry starts past the exit and meets no surface. Before: its piece ran on to
    the grid's box, 0.86 long; now it ends at the entry (``rcq.march.extent.skipped_exit``): 0 long, 9.2e-5 off."""
    from rcq.march.extent import medium_intervals
    from tests.test_review146 import _scene

    scene = _scene(1e3, "mesh")
    sh = scene.shapes()[0]
    o32 = np.array([[999.10791015625, -703.8806762695312, 400.38037109375]], np.float32)
    d32 = np.array([[0.009410147555172443, 0.9881203174591064, -0.1533937305212021]], np.float32)
    params = mi.traverse(sh)
    a, b = _mesh_piece(o32.astype(np.float64), d32.astype(np.float64),
                       np.array(params["vertex_positions"], np.float64).reshape(-1, 3),
                       np.array(params["faces"], np.int64).reshape(-1, 3))
    assert 0.0 < b[0] - a[0] < 1e-4
    pieces = medium_intervals(scene, sh, sh.interior_medium(), mi.Point3f(*(mi.Float(o32[:, i]) for i in range(3))),
                              mi.Vector3f(*(mi.Float(d32[:, i]) for i in range(3))), mi.Float(np.inf), mi.Bool(True))
    length = sum(max(float(np.array(hi)[0]) - float(np.array(lo)[0]), 0.0) for lo, hi in pieces)
    assert abs(length - (b[0] - a[0])) <= 1e-4, length
