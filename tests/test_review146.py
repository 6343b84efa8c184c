r"""review146: a medium in a shape, far from the origin: the pieces' ends in float64.

A user places a scan where its header puts it (the grid's ``to_world`` translated by 1e3 or 1e4, the camera with
it) and holds its medium in a shape that is not the grid's box: a sphere, or a turned cube mesh. review120 made
the march's samples start from each piece's entry point computed in float64, but the pieces' ends came from the
scene walk (:mod:`rcq.march.extent`) in float32: each hit's ``t`` summed onto the last one's, and every spawned
ray's origin moved off the surface by Mitsuba's ``offset_p`` (``(1 + max|p|) * 1500 * 2^-24`` along the normal:
0.9 units at 1e4, ``include/mitsuba/render/interaction.h``), so that a ray spawned at a small shape's entry
could start past its exit. The walk now takes each hit of a sphere, a disk or a triangle mesh again from the
camera ray in float64 (:func:`rcq.march.extent.exact_hits`, :func:`~rcq.march.extent.exact_t`), spawns its next
ray 16 float32 epsilons off that float64 point, and clips the pieces to the medium's box in float64.

The twin: each pixel centre's float32 ray, in float64, intersected with the sphere (its centre and radius) or
with the mesh's twelve triangles (their float32 vertices, as the scene holds them; Moller-Trumbore) by this file
alone, clipped to the box by its own slab test, and integrated by :func:`rcq.march.march_ref.march_ref` from the
piece's start (no rcq or Mitsuba intersection code). Numbers measured on llvm_ad_rgb.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from rcq.scenes.generate import blobs
from tests.conftest import grid_scene

T = mi.ScalarTransform4f
TF = ("0.00 0.0 0.0 0.0 0.0; 0.12 0.1 0.2 0.6 0.0; 0.30 0.2 0.5 0.9 0.02; 0.55 1.0 0.6 0.2 0.15; "
      "0.75 1.0 0.9 0.6 0.6; 1.00 1.0 1.0 1.0 0.9")  # the demo's
EYE = np.array([2.6, 1.6, 3.2])
DIRECTION = np.array([1.0, -0.7, 0.4])  # the translations: s times this (exact in float32 for s = 1e3, 1e4)
RADIUS = 0.75
RES = 12


def _data():
    """Blobs on a floor of 0.5 (the TF's opacity 0.12 a voxel there): the medium is seen up to the shape's
    surface, where a piece's end moves the image."""
    data = np.asarray(blobs(n=(24, 20, 28), count=8, seed=4), np.float32)
    return (0.5 + 0.5 * data / data.max()).astype(np.float32)


def _scene(s, shape: str, options=None, far=1.0, radius=RADIUS):
    """The grid translated by s DIRECTION, the camera with it (``far`` times as far, the fov narrowed to keep the
    view); its medium in a sphere of ``radius`` or in a turned cube mesh."""
    shift = DIRECTION * s
    fov = float(np.degrees(2.0 * np.arctan(np.tan(np.radians(12.0)) / far)))
    sensor = {"type": "perspective", "fov": fov, "far_clip": 1e5,
              "to_world": T().look_at(origin=(EYE * far + shift).tolist(), target=shift.tolist(), up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": TF,
                                        "samples_per_voxel": 2.0, **(options or {})},
                   sensor=sensor, to_world=T().translate(shift.tolist()))
    if shape == "sphere":
        d["cube"] = {"type": "sphere", "center": shift.tolist(), "radius": radius, "bsdf": {"type": "null"},
                     "interior": d["cube"]["interior"]}
    else:  # a cube of half-width 0.55 turned about (1, 2, 3) by 37 degrees: its corners 0.95 from the centre
        axis = (np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)).tolist()
        d["cube"]["to_world"] = T().translate(shift.tolist()).rotate(axis, 37.0).scale(0.55)
    return mi.load_dict(d)


def _rays(scene):
    u = (np.arange(RES) + 0.5) / RES
    x, y = np.meshgrid(u, u)
    return scene.sensors()[0].sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x.ravel(), y.ravel()),
                                         mi.Point2f(0.5, 0.5))[0]


def _sphere_piece(o, d, c, r):
    """float64 [t0, t1] of the rays inside the ball |x - c| <= r (t0 > t1: none), the stable quadratic."""
    oc = o - c
    A = np.einsum("ij,ij->i", d, d)
    B = 2.0 * np.einsum("ij,ij->i", oc, d)
    C = np.einsum("ij,ij->i", oc, oc) - r * r
    disc = B * B - 4.0 * A * C
    sq = np.sqrt(np.maximum(disc, 0.0))
    q = -0.5 * (B + np.where(B >= 0.0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1, r2 = q / A, C / q
    t0, t1 = np.minimum(r1, r2), np.maximum(r1, r2)
    return np.where(disc > 0.0, t0, np.inf), np.where(disc > 0.0, t1, -np.inf)


def _mesh_piece(o, d, verts, faces):
    """float64 [t0, t1] of the rays between their first and last hit of the triangles (Moller-Trumbore)."""
    t0 = np.full(o.shape[0], np.inf)
    t1 = np.full(o.shape[0], -np.inf)
    for f in faces:
        v0, v1, v2 = verts[f[0]], verts[f[1]], verts[f[2]]
        e1, e2 = v1 - v0, v2 - v0
        p = np.cross(d, e2)
        det = p @ e1
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - v0
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("ij,ij->i", d, q) * inv
            t = (q @ e2) * inv
        hit = (det != 0.0) & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > 0.0)
        t0 = np.where(hit, np.minimum(t0, t), t0)
        t1 = np.where(hit, np.maximum(t1, t), t1)
    return t0, t1


def _box_clip(o, d, lo, hi, t0, t1):
    """[t0, t1] clipped to the axis-aligned box [lo, hi] (its own slab test)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - o) / d, (hi - o) / d
    return np.maximum(t0, np.minimum(ta, tb).max(axis=1)), np.minimum(t1, np.maximum(ta, tb).min(axis=1))


def _against_twin(scene, s, shape, radius=RADIUS):
    """max |C - C_twin| and |T - T_twin| over the pixel centres' rays, and how many rays cross the shape."""
    mi.render(scene, spp=1)  # the renderer's set-up, as a user's first render does it
    ray = _rays(scene)
    R = scene.integrator().renderer
    assert not R._box_path  # the walk's pieces
    C, Tr, _, _ = R.trace(scene, ray)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    shift = DIRECTION * s
    if shape == "sphere":
        t0, t1 = _sphere_piece(o, d, shift, radius)
    else:
        params = mi.traverse(scene.shapes()[0])
        t0, t1 = _mesh_piece(o, d, np.array(params["vertex_positions"], np.float64).reshape(-1, 3),
                             np.array(params["faces"], np.int64).reshape(-1, 3))
    t0, t1 = _box_clip(o, d, shift - 1.0, shift + 1.0, np.maximum(t0, 0.0), t1)
    some = t1 > t0
    C_ref, T_ref = np.zeros((o.shape[0], 3)), np.ones(o.shape[0])
    C_ref[some], T_ref[some] = march_ref(R.grid(scene), R.options, o[some] + t0[some, None] * d[some], d[some],
                                         maxt=(t1 - t0)[some])
    err = max(np.abs(np.array(C, np.float64).T - C_ref).max(), np.abs(np.array(Tr, np.float64) - T_ref).max())
    return err, int(some.sum()), C_ref.max()


# slow tier (session 35): s = 0 and 1e3 (4 of 6 cases); the default run keeps the farthest, s = 1e4, in [10000.0-sphere]
# and [10000.0-mesh] (each of the fault's sizes there over the bound: 0.30 and 0.46), 1e3 in
# ::test_one_medium_in_two_spheres_far_from_the_origin
@pytest.mark.parametrize("s, shape", [(s, shape) if s == 1e4 else pytest.param(s, shape, marks=pytest.mark.slow)
                                      for s in (0.0, 1e3, 1e4) for shape in ("sphere", "mesh")])
def test_a_shaped_medium_far_from_the_origin_marches_as_its_twin(shape, s):
    r"""A 24 x 20 x 28 grid of blobs on a floor of 0.5 (the demo's TF, f = 2) in [-1, 1]^3 translated by s (1, -0.7,
    0.4), the camera 4.4 from it moved with it; the medium in a sphere of radius 0.75 or in a cube mesh of
    half-width 0.55 turned by 37 degrees about (1, 2, 3) (its corners 0.95 from the centre: the box clips
    neither). Max over C and T of the 12 x 12 pixel centres' rays against the twin. Before (the walk's float32
    hits, ``VolumeRenderer.exact_pieces = False``): sphere 9.7e-4 at the origin (Mitsuba's spawn offset, 1.6e-4
    there, and its float32 sphere test), 0.20 at 1e3, 0.30 at 1e4; mesh 3.9e-6, 3.2e-4, 0.46 (at 1e4 the ray
    spawned at the entry face, 0.89 inside it, starts past the exit faces: the exit is missed and the piece runs
    on to the grid's box). Now 1.8e-7 to 2.5e-7 at all six; bound 1.5e-6 (review120's, images of about 1)."""
    err, crossing, peak = _against_twin(_scene(s, shape), s, shape)
    assert crossing > 60 and peak > 0.9
    assert err <= 1.5e-6, err


@pytest.mark.parametrize("shape", ["sphere", "mesh"])
def test_a_shaped_medium_seen_from_far_marches_as_its_twin(shape):
    r"""The same grid at the origin, the camera 1000 times as far (4400 units) with the fov narrowed: the hits'
    t of 4400 have float32 ulps of 4.9e-4. Before: sphere 2.3e-3, mesh 1.1e-3 (the hits' float32 t, and their sum
    over the spawned rays); now 1.9e-7 and 2.0e-7; bound 1.5e-6."""
    err, crossing, peak = _against_twin(_scene(0.0, shape, far=1000.0), 0.0, shape)
    assert crossing > 60 and peak > 0.9
    assert err <= 1.5e-6, err


def test_the_box_clip_far_away_is_float64():
    r"""review120's hard case: the medium in a sphere of radius 2 around the grid's box, whose pieces are the
    medium's box (``Medium::intersect_aabb``), seen from 1000 times the distance. Before: the box's float32 slab
    test, 2.3e-4 off the twin (review120: 5.9e-5 on its 8 x 8 view of a fainter grid); now 9e-8 (the same float32
    box, its slab test in float64: :func:`rcq.march.extent.medium_box`); bound 1.5e-6."""
    err, crossing, peak = _against_twin(_scene(0.0, "sphere", far=1000.0, radius=2.0), 0.0, "sphere", radius=2.0)
    assert crossing > 60 and peak > 0.9
    assert err <= 1.5e-6, err


def test_which_shapes_are_taken_again_in_float64():
    """:func:`rcq.march.extent.exact_hits` of a scene of medium-transition shapes: a sphere (its centre and radius
    as Mitsuba holds them), a disk (its plane: a point and the normal, the cross product of its to_world's first two
    columns), a cube (a triangle mesh in Mitsuba 3.9.1), a cylinder (review152: the inverse of its float32
    to_world); a shape that is no medium's boundary keeps Mitsuba's float32 hit (no entry)."""
    from rcq.march.extent import exact_hits

    med = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0}
    scene = mi.load_dict({"type": "scene",
                          "a": {"type": "sphere", "center": [1e4, 2.0, 3.0], "radius": 0.75, "interior": med},
                          "b": {"type": "disk", "to_world": T().translate([0, 0, 5.0]).scale(2.0), "interior": med},
                          "c": {"type": "cube", "to_world": T().translate([0, 9.0, 0]), "interior": med},
                          "e": {"type": "cylinder", "interior": med},
                          "f": {"type": "sphere", "center": [0, -9.0, 0]}})
    kinds = {sh.class_name(): k for sh in scene.shapes() for ptr, k, _ in exact_hits(scene)
             if ptr == mi.ShapePtr(sh)}
    assert kinds == {"Sphere": "sphere", "Disk": "disk", "Cube": "mesh", "Cylinder": "cylinder"} or kinds == {
        "Sphere": "sphere", "Disk": "disk", "Mesh": "mesh", "Cylinder": "cylinder"}, kinds
    data = {k: v for _, k, v in exact_hits(scene)}
    np.testing.assert_array_equal(data["sphere"][0], [1e4, 2.0, 3.0])
    assert data["sphere"][1] == 0.75
    np.testing.assert_array_equal(data["disk"][0], [0.0, 0.0, 5.0])
    np.testing.assert_array_equal(data["disk"][1], [0.0, 0.0, 4.0])  # (2, 0, 0) x (0, 2, 0)


# slow tier (session 35): [0.0] and [10000.0]; the default run keeps two spheres of one medium far from the origin in
# [1000.0] (before: 0.24 there), s = 1e4 in ::test_a_shaped_medium_far_from_the_origin_marches_as_its_twin
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), 1e3,
                               pytest.param(1e4, marks=pytest.mark.slow)])
def test_one_medium_in_two_spheres_far_from_the_origin(s):
    r"""One medium held by two spheres of radius 0.35, their centres 0.4 either side of the grid's centre along x
    (the walk by volpath's rule over several shapes, :func:`rcq.march.extent.media_pieces`), the grid translated by
    s with the camera, which looks along x through both; the twin marches each ray's two pieces (its own
    quadratics) and composites them front to back, :math:`C = C_1 + T_1 C_2`, :math:`T = T_1 T_2` (no early
    termination). Before: 2.8e-3 at the origin, 0.24 at 1e3, 0.30 at 1e4; now 2.6e-7, 3.1e-7, 1.8e-7; bound
    1.5e-6."""
    shift = DIRECTION * s
    centres = [shift + [-0.4, 0.0, 0.0], shift + [0.4, 0.0, 0.0]]
    d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": TF, "samples_per_voxel": 2.0,
                                        "termination": 0.0},  # (the twin composites its pieces after marching them)
                   sensor={"type": "perspective", "fov": 12.0, "far_clip": 1e5,
                           "to_world": T().look_at(origin=(shift + [4.0, 0.6, 0.5]).tolist(), target=shift.tolist(),
                                                   up=[0, 1, 0]),
                           "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                           "sampler": {"type": "independent", "sample_count": 1}},
                   to_world=T().translate(shift.tolist()))
    interior = d.pop("cube")["interior"]
    d["medium"] = {**interior, "id": "medium"}
    for k, c in enumerate(centres):
        d[f"ball{k}"] = {"type": "sphere", "center": c.tolist(), "radius": 0.35, "bsdf": {"type": "null"},
                         "interior": {"type": "ref", "id": "medium"}}
    scene = mi.load_dict(d)
    mi.render(scene, spp=1)
    ray = _rays(scene)
    R = scene.integrator().renderer
    C, Tr, _, _ = R.trace(scene, ray)
    o, dd = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    # the balls as the scene holds them: float32 centres (9999.6 is 9999.599609375 there) and radius
    pieces = [_sphere_piece(o, dd, np.float32(c).astype(np.float64), float(np.float32(0.35))) for c in centres]
    t0 = np.stack([p[0] for p in pieces], axis=1)
    t1 = np.stack([p[1] for p in pieces], axis=1)
    order = np.argsort(t0, axis=1)  # each ray's pieces in ray order
    C_ref, T_ref = np.zeros((o.shape[0], 3)), np.ones(o.shape[0])
    for j in range(2):
        a = np.take_along_axis(t0, order[:, j:j + 1], 1)[:, 0]
        b = np.take_along_axis(t1, order[:, j:j + 1], 1)[:, 0]
        some = b > a
        Cj, Tj = np.zeros((o.shape[0], 3)), np.ones(o.shape[0])
        Cj[some], Tj[some] = march_ref(R.grid(scene), R.options, o[some] + a[some, None] * dd[some], dd[some],
                                       maxt=(b - a)[some])
        C_ref += T_ref[:, None] * Cj
        T_ref *= Tj
    assert (T_ref < 0.9).sum() > 30 and (t1 > t0).all(axis=1).sum() > 20  # rays through both balls
    # rays that pass within 8 float32 ulps of the coordinates (8e-3 at 1e4) of a ball's silhouette left out: there
    # Mitsuba's own float32 sphere test decides hit or miss (at 1e4 one of these rays, 1.1e-3 inside ball 0's
    # silhouette, is missed by it: 2.2e-3 off), which no refinement of the hits it reports changes
    ulp = 8.0 * 2.0 ** -23 * max(float(np.abs(shift).max()), 1.0)
    clear = np.ones(o.shape[0], bool)
    for c in centres:
        dist = np.linalg.norm(np.cross(np.float32(c).astype(np.float64) - o, dd), axis=1)
        clear &= np.abs(dist - 0.35) > ulp
    assert clear.sum() >= o.shape[0] - 24
    err = max(np.abs(np.array(C, np.float64).T - C_ref)[clear].max(),
              np.abs(np.array(Tr, np.float64) - T_ref)[clear].max())
    assert err <= 1.5e-6, err
