r"""review161: shaped media far from the origin, session 20's leftovers (review146, review152, review157).

A user places a medium where a scan's header puts it (1e3 to 3e4 from the origin) and holds it in a capped cylinder
(a ``cylinder`` and two ``disk`` caps) or in a non-convex ``obj`` mesh (a U). rcq's walk (:mod:`rcq.march.extent`)
takes each hit again from the camera ray in float64 and spawns its next ray 16 float32 ulps of the coordinates off
that point along the surface's normal (9.5e-3 at 1e4). Two things were still wrong:

* a grazing entry into the capped cylinder's wall moved the spawned ray off the camera ray's line, and it left
  through a cap where the camera ray leaves through the wall: the cap's plane, taken on the camera ray, lay outside
  the rim there (review157: 73 of 13823 rays over 1e-3 at 1e4, max 0.51);
* a chord of the U's arm shorter than the spawn offset put the spawned ray past the exit; it met the other arm
  entering and the walk, still inside, ran on over the gap between the arms (review152's note).

The twins are this file's own float64 geometry: the capped cylinder's interval (its wall's quadratic in the frame of
the tube's float32 ``to_world``, met with the half-spaces of the caps' own planes), and the U's every triangle hit
(Moller-Trumbore of its float32 vertices) sorted by t, the inside where the entries outnumber the exits. The media
are homogeneous (sigma_t 1, albedo 0) under a sky of 1, so the renderer's T is exp(-length inside). Numbers
measured on llvm_ad_rgb.
"""

from __future__ import annotations

import warnings

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
DIRECTION = np.array([1.0, -0.7, 0.4])  # the translations: s times this (exact in float32 for s = 1e3, 1e4, 3e4)
AXIS = (np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)).tolist()
FOG = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0, "id": "fog"}
NULL = {"type": "null"}


def _ulps8(s):
    """8 float32 ulps of the largest coordinate near s DIRECTION (plus one): where Mitsuba's float32 tests decide."""
    return 8.0 * 2.0 ** -23 * (1.0 + abs(s))


def _trace_T(scene, o32, d32):
    """The renderer's T along the float32 rays (its own walk and march), after a user's first render."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mi.render(scene, spp=1)
    R = scene.integrator().renderer
    assert not R._box_path
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(o32[:, i]) for i in range(3))),
                   mi.Vector3f(*(mi.Float(d32[:, i]) for i in range(3))))
    _, Tr, _, _ = R.trace(scene, ray)
    return np.array(Tr, np.float64)


def _tube_scene(s):
    """test_review155's capped tube (radius 0.6, length 1.4, turned by 37 degrees about (1, 2, 3), its caps built from
    its own to_world and facing out) at s DIRECTION, holding the homogeneous fog; a sky of 1; a camera 4.4 away (the
    rays are given to the renderer directly)."""
    shift = DIRECTION * s
    frame = T().translate(shift.tolist()).rotate(AXIS, 37.0)
    tube = frame @ T().translate([0.0, 0.0, -0.7]) @ T().scale([0.6, 0.6, 1.4])
    ref = {"type": "ref", "id": "fog"}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"}, "fog": FOG, "sky": {"type": "constant"},
        "sensor": {"type": "perspective", "fov": 24.0, "to_world": T().look_at(
            origin=(shift + [2.6, 1.6, 3.2]).tolist(), target=shift.tolist(), up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}}},
        "tube": {"type": "cylinder", "to_world": tube, "bsdf": NULL, "interior": ref},
        "cap0": {"type": "disk", "to_world": tube @ T().scale([1.0, -1.0, -1.0]), "bsdf": NULL, "interior": ref},
        "cap1": {"type": "disk", "to_world": tube @ T().translate([0.0, 0.0, 1.0]), "bsdf": NULL, "interior": ref}})


def _tube_chord(o, d, frames, grow=0.0):
    """float64 length of the rays inside the closed tube grown by ``grow`` world units (negative: shrunk): the wall
    x^2 + y^2 <= 1 of the tube's float32 to_world's frame (radius 0.6: 1 + grow / 0.6 there) met with the half-spaces
    behind each cap's own plane (its float32 to_world's origin and the cross product of its first two columns, which
    faces out), moved out by ``grow``."""
    inv = np.linalg.inv(frames["tube"])
    a = o @ inv[:3, :3].T + inv[:3, 3]
    b = d @ inv[:3, :3].T
    rho = 1.0 + grow / 0.6
    A = b[:, 0] ** 2 + b[:, 1] ** 2
    B = 2.0 * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    C = a[:, 0] ** 2 + a[:, 1] ** 2 - rho * rho
    disc = B * B - 4.0 * A * C
    sq = np.sqrt(np.maximum(disc, 0.0))
    t0, t1 = (-B - sq) / (2.0 * A), (-B + sq) / (2.0 * A)
    t0, t1 = np.where(disc > 0.0, t0, np.inf), np.where(disc > 0.0, t1, -np.inf)
    for cap in (frames["cap0"], frames["cap1"]):
        n = np.cross(cap[:3, 0], cap[:3, 1])
        n /= np.linalg.norm(n)
        s0, sd = (o - cap[:3, 3]) @ n - grow, d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -s0 / sd
        t0 = np.where(sd < 0.0, np.maximum(t0, t), t0)
        t1 = np.where(sd > 0.0, np.minimum(t1, t), t1)
    return np.maximum(t1 - np.maximum(t0, 0.0), 0.0), t0, t1


def _near_edge(o, d, frames, e):
    """The rays within ``e`` world units of the closed tube's silhouette (its chord 0 grown by ``e`` or shrunk by it,
    not both) or whose entry lies within ``e`` of a rim (the circle where the wall meets a cap): the camera ray's
    first hit, Mitsuba's float32 test's alone. (Not the exit: the walk's spawned ray finds it, and rcq takes it.)"""
    grown, shrunk = _tube_chord(o, d, frames, e)[0], _tube_chord(o, d, frames, -e)[0]
    near = (grown > 0.0) != (shrunk > 0.0)
    chord, t0, t1 = _tube_chord(o, d, frames)
    inv = np.linalg.inv(frames["tube"])
    for t in (t0,):
        with np.errstate(invalid="ignore"):
            p = (o + np.where(chord > 0.0, t, 0.0)[:, None] * d) @ inv[:3, :3].T + inv[:3, 3]
        rho = np.hypot(p[:, 0], p[:, 1])
        rim = np.minimum(np.hypot(0.6 * (rho - 1.0), 1.4 * p[:, 2]), np.hypot(0.6 * (rho - 1.0), 1.4 * (p[:, 2] - 1.0)))
        near |= (chord > 0.0) & (rim < e)
    return near


def _pixel_rays(scene, res):
    u = (np.arange(res) + 0.5) / res
    x, y = np.meshgrid(u, u)
    ray = scene.sensors()[0].sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x.ravel(), y.ravel()),
                                        mi.Point2f(0.5, 0.5))[0]
    o = np.broadcast_to(np.array(ray.o, np.float32).T, (res * res, 3))
    return np.ascontiguousarray(o), np.ascontiguousarray(np.array(ray.d, np.float32).T)


# slow tier (session 36): [0.0] and [30000.0]; the default run keeps the grazing rays far from the origin (11 rays
# over 1e-3 there before the fix) in [10000.0]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), 1e4,
                               pytest.param(3e4, marks=pytest.mark.slow)])
def test_grazing_rays_into_a_capped_cylinder_far_from_the_origin(s):
    r"""A user holds a homogeneous medium (sigma_t 1) in test_review155's capped tube and places it at s (1, -0.7,
    0.4); the camera's 96 x 96 pixel centres (fov 24, 4.4 away) against exp(-chord), the chord of each float32 ray in
    float64 (:func:`_tube_chord`). Rays within 8 float32 ulps of the coordinates of the solid's silhouette, or whose
    entry lies that near a rim (:func:`_near_edge`: 361 of 9216 at 1e4, 1122 at 3e4), are left out: there the camera
    ray's first hit is Mitsuba's own float32 cylinder or disk test's, hit or miss, for volpath too (an entry through
    a cap within 1e-3 of its rim missed, and the wall met from inside: the whole chord lost, 4 rays at 1e4 and 12 at
    3e4, not changed). Before (each surface's own float64 refiner, review152): the next ray, spawned off a grazing
    entry along the wall's normal, left through a cap whose plane lay outside the rim on the camera ray, or, spawned
    past a rim chord, met nothing and ran on; relative error of T 1.4e-7 at the origin, 11 rays of the 4765 kept
    crossing over 1e-3 at 1e4 (max 8.8e-3), 38 of 4331 at 3e4 (max 0.083). Now every hit of the tube or a cap takes
    the camera ray's interval of the whole closed solid (:func:`rcq.march.extent._capped_t`) and a lost exit ends at
    that solid's exit (:func:`rcq.march.extent.lost_exit_end`): 1.4e-7 at every placement; bound 1e-6 (float32's T
    of a constant medium over a chord under 1.7: a few 2^-24 relative, as test_review157's)."""
    scene = _tube_scene(s)
    o32, d32 = _pixel_rays(scene, 96)
    got = _trace_T(scene, o32, d32)
    frames = {sh.id(): np.array(mi.traverse(sh)["to_world"].matrix, np.float32).reshape(4, 4).astype(np.float64)
              for sh in scene.shapes()}
    o, d = o32.astype(np.float64), d32.astype(np.float64)
    chord = _tube_chord(o, d, frames)[0]
    near_edge = _near_edge(o, d, frames, _ulps8(s))
    keep = ~near_edge
    assert (chord[keep] > 0.0).sum() > 3000 and near_edge.sum() < 1200, (int((chord > 0).sum()), int(near_edge.sum()))
    rel = np.abs(got / np.exp(-chord) - 1.0)[keep]
    assert rel.max() <= 1e-6, (rel.max(), int((rel > 1e-3).sum()))


def _u_obj(path, shift, gap=0.2):
    """A U as a closed, outward-wound obj mesh: the polygon of the square [-0.6, 0.6]^2 with a slot of width ``gap``
    from y = -0.2 up to its top edge, extruded over z in [-0.5, 0.5], translated by ``shift`` (its text rounds the
    vertices to float32, as Mitsuba reads them)."""
    g = gap / 2.0
    poly = [(-0.6, -0.6), (0.6, -0.6), (0.6, 0.6), (g, 0.6), (g, -0.2), (-g, -0.2), (-g, 0.6), (-0.6, 0.6)]
    n = len(poly)
    verts = [(x, y, -0.5) for x, y in poly] + [(x, y, 0.5) for x, y in poly]
    faces = []
    for a, b, c, e in ((0, 1, 4, 5), (1, 2, 3, 4), (5, 6, 7, 0)):  # the U's three convex quads, bottom and top
        faces += [(a, c, b), (a, e, c), (a + n, b + n, c + n), (a + n, c + n, e + n)]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    with open(path, "w") as f:
        for v in verts:
            f.write("v {:.9g} {:.9g} {:.9g}\n".format(*(np.float32(c) for c in np.add(v, shift))))
        for t in faces:
            f.write("f {} {} {}\n".format(*(k + 1 for k in t)))


def _u_length(o, d, verts, faces):
    """float64 length inside the closed mesh: every triangle's hit (Moller-Trumbore, t > 0) sorted by t, each entry
    (d . n < 0) one deeper and each exit one shallower; inside where the depth is over 0."""
    ts, signs = [], []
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
        ts.append(np.where(hit, t, np.inf))
        signs.append(np.where(hit, -np.sign(d @ np.cross(e1, e2)), 0.0))
    ts, signs = np.array(ts).T, np.array(signs).T
    order = np.argsort(ts, axis=1)
    ts, signs = np.take_along_axis(ts, order, 1), np.take_along_axis(signs, order, 1)
    depth = np.cumsum(signs, axis=1)
    with np.errstate(invalid="ignore"):
        seg = np.diff(np.concatenate([ts, np.full((len(ts), 1), np.inf)], axis=1), axis=1)
    return np.sum(np.where((depth > 0) & np.isfinite(seg), seg, 0.0), axis=1)


# slow tier (session 35): s = 0 and 1e3 (0.6 s and about 0.5 s cold); the default run keeps the short chord then the
# other arm far from the origin, where the chords fall under the spawn offset, in [10000.0] and [30000.0]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4, 3e4])
def test_a_short_chord_then_the_other_arm_of_a_u_mesh(s, tmp_path):
    r"""A user holds a homogeneous medium (sigma_t 1) in a U-shaped ``obj`` mesh (:func:`_u_obj`, the slot 0.2 wide)
    placed at s (1, -0.7, 0.4), and looks at it across the slot: 2000 rays (seed 0) along +x falling 0.3 to 0.6 per
    unit, each passing the left arm's inner top corner within 0.01 below it, so that it clips the corner over a chord
    of at most 0.01 / 0.3 and then, past the slot, enters the right arm. Where that chord is shorter than the walk's
    spawn offset (16 float32 ulps of the coordinates: 9.5e-4 at 1e3, 9.5e-3 at 1e4, 2.9e-2 at 3e4), the ray spawned
    off the corner's entry starts past its exit and meets the right arm, entering. Before, the walk, still inside,
    ran on over the slot. Relative error of T before: 0 rays over 1e-3 at the origin, 4 of 2000 at 1e3, 10 at 1e4,
    62 at 3e4, each about 0.21 off (T exp(-0.23) too dark: the slot's 0.2 over its slope). Now a second entry of the
    shape that the walk entered last ends the piece at that entry and starts the next at this one
    (:func:`rcq.march.extent.crossed_again`): off by the lost chord at most, largest relative error 1.4e-7 / 2.5e-5 /
    5.4e-4 / 1.1e-3 (3 rays over 1e-3 at 3e4: their chords, under 16 ulps); bound 1e-6 plus the offset over the
    smallest slope."""
    shift = DIRECTION * s
    path = str(tmp_path / "u.obj")
    _u_obj(path, shift)
    u = {"type": "obj", "filename": path, "bsdf": NULL, "interior": {"type": "ref", "id": "fog"}}
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raycast"}, "fog": FOG, "sky": {"type": "constant"},
                          "u": u, "sensor": {"type": "perspective", "to_world": T().look_at(
                              origin=(shift + [-3.0, 1.0, 0.0]).tolist(), target=shift.tolist(), up=[0, 1, 0]),
                              "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    rng = np.random.default_rng(0)
    n = 2000
    slope = rng.uniform(-0.6, -0.3, n)
    d = np.stack([np.ones(n), slope, rng.uniform(-0.01, 0.01, n)], axis=1)
    y_corner = 0.6 - rng.uniform(0.0, 0.01, n)  # the height at the inner wall x = -0.1
    o = shift + np.stack([np.full(n, -3.0), y_corner - slope * 2.9, rng.uniform(-0.4, 0.4, n)], axis=1)
    d /= np.linalg.norm(d, axis=1)[:, None]
    o32, d32 = o.astype(np.float32), d.astype(np.float32)
    got = _trace_T(scene, o32, d32)
    params = mi.traverse(scene.shapes()[0])
    length = _u_length(o32.astype(np.float64), d32.astype(np.float64),
                       np.array(params["vertex_positions"], np.float64).reshape(-1, 3),
                       np.array(params["faces"], np.int64).reshape(-1, 3))
    assert np.all(length > 0.5) and np.all(length < 1.0)
    rel = np.abs(got / np.exp(-length) - 1.0)
    offset = 16.0 * 2.0 ** -24 * (1.0 + np.abs(shift).max())
    assert rel.max() <= 1e-6 + offset / 0.3, (rel.max(), int((rel > 1e-3).sum()))


def _cube_scene(s):
    """The fog in review146's cube mesh of half-width 0.55 turned by 37 degrees about (1, 2, 3) (Mitsuba's ``cube``,
    whose 24 vertices repeat each corner for each face) at s DIRECTION; a sky of 1; a camera 4.4 away, fov 24."""
    shift = DIRECTION * s
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"}, "fog": FOG, "sky": {"type": "constant"},
        "sensor": {"type": "perspective", "fov": 24.0, "to_world": T().look_at(
            origin=(shift + [2.6, 1.6, 3.2]).tolist(), target=shift.tolist(), up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}}},
        "cube": {"type": "cube", "to_world": T().translate(shift.tolist()).rotate(AXIS, 37.0).scale(0.55),
                 "bsdf": NULL, "interior": {"type": "ref", "id": "fog"}}})


@pytest.mark.parametrize("s", [0.0, 1e4, 3e4])
def test_a_turned_cube_meshs_edges_far_from_the_origin(s):
    r"""A user holds a homogeneous medium (sigma_t 1) in a turned ``cube`` (review146's) placed at s (1, -0.7, 0.4); the
    camera's 96 x 96 pixel centres against exp(-length), the length inside by :func:`_u_length` (every triangle's
    float64 hit). Rays within 8 float32 ulps of the coordinates of the cube's silhouette (the cube scaled about its
    centre by that much larger or smaller: one gives a chord, the other none; 336 of 9216 at 1e4, 1025 at 3e4) are
    left out: there Mitsuba's float32 test decides hit or miss. The walk's ray spawned off the entry (16 float32
    ulps along the entry face's normal: 9.5e-3 at 1e4) leaves by the face beside the camera ray's exit face where
    that exit lies near an edge, and the hit triangle's plane, taken within its slack of 16 ulps, was 3e-3 to 1.1e-2
    off at 1e4 (review146, review152); and an entry within float32 rounding of an edge spawned its ray outside the
    face beside it, which it entered at once: the same point, found again, was spawned by Mitsuba's offset (0.89 at
    1e4, off the camera ray's line), which met a far face whose plane was no use: 0.72 short. Before: relative
    error of T 1.4e-7 at the origin, 16 of the 4767 rays kept crossing over 1e-3 at 1e4 (max 1.05: T twice its
    value), 37 of 4432 at 3e4 (max 0.034). Now the point is looked for in the face across the edge it lies beyond
    too (:func:`rcq.march.extent.mesh_neighbours`, edges matched by their ends' positions), and a point found again
    is spawned on along the camera ray's line by the walk's offset: 1.4e-7 at every placement; bound 1e-6."""
    scene = _cube_scene(s)
    o32, d32 = _pixel_rays(scene, 96)
    got = _trace_T(scene, o32, d32)
    params = mi.traverse(scene.shapes()[0])
    verts = np.array(params["vertex_positions"], np.float64).reshape(-1, 3)
    faces = np.array(params["faces"], np.int64).reshape(-1, 3)
    o, d = o32.astype(np.float64), d32.astype(np.float64)
    length = _u_length(o, d, verts, faces)
    centre = verts.mean(axis=0)
    e = _ulps8(s) / 0.55
    grown = _u_length(o, d, centre + (verts - centre) * (1.0 + e), faces)
    shrunk = _u_length(o, d, centre + (verts - centre) * (1.0 - e), faces)
    keep = (grown > 0.0) == (shrunk > 0.0)
    assert (length[keep] > 0.0).sum() > 2000 and (~keep).sum() < 1200, (int((length > 0).sum()), int((~keep).sum()))
    rel = np.abs(got / np.exp(-length) - 1.0)[keep]
    assert rel.max() <= 1e-6, (rel.max(), int((rel > 1e-3).sum()))


# slow tier (session 36): [0.0]; the default run keeps the slot narrower than the spawn offset (0.82 relative error
# before the fix) in [10000.0]
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), 1e4])
def test_a_slot_narrower_than_the_spawn_offset_across_a_u_mesh(s, tmp_path):
    r"""The same U (:func:`_u_obj`) with a slot 0.004 wide, narrower than the walk's spawn offset at 1e4 (16 float32
    ulps of the coordinates, 9.5e-3), seen across it: 500 rays (seed 1) along +x through both arms (at heights -0.1 to
    0.5, within 0.02 of level). The ray spawned off the left arm's exit (along the inner wall's normal, +x) starts in
    the right arm, past its entry, and meets its exit: the shape left twice in a row. Before, the walk, outside after
    the first exit, took that exit as nothing and lost the right arm: T exp(0.6) too bright, relative error 0.82 on
    all 500 rays at 1e4 (1.0e-7 at the origin, where the offset is 9.5e-7). Now the gap's far side is given back, a
    piece from the last exit to this one (:func:`rcq.march.extent.crossed_again`): off by the gap, counted as
    medium: 3.9e-3 relative at 1e4 (exp(0.0039) - 1, the gap over the ray's slope), 1.0e-7 at the origin; bound 1e-6
    + 1.05 x the gap's width."""
    shift = DIRECTION * s
    gap = 0.004
    path = str(tmp_path / "u.obj")
    _u_obj(path, shift, gap=gap)
    u = {"type": "obj", "filename": path, "bsdf": NULL, "interior": {"type": "ref", "id": "fog"}}
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raycast"}, "fog": FOG, "sky": {"type": "constant"},
                          "u": u, "sensor": {"type": "perspective", "to_world": T().look_at(
                              origin=(shift + [-3.0, 1.0, 0.0]).tolist(), target=shift.tolist(), up=[0, 1, 0]),
                              "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    rng = np.random.default_rng(1)
    n = 500
    d = np.stack([np.ones(n), rng.uniform(-0.02, 0.02, n), rng.uniform(-0.02, 0.02, n)], axis=1)
    o = shift + np.stack([np.full(n, -3.0), rng.uniform(-0.1, 0.5, n), rng.uniform(-0.4, 0.4, n)], axis=1)
    o -= 3.0 * d * [0.0, 1.0, 1.0]  # (the heights and depths are those at x = 0)
    d /= np.linalg.norm(d, axis=1)[:, None]
    o32, d32 = o.astype(np.float32), d.astype(np.float32)
    got = _trace_T(scene, o32, d32)
    params = mi.traverse(scene.shapes()[0])
    length = _u_length(o32.astype(np.float64), d32.astype(np.float64),
                       np.array(params["vertex_positions"], np.float64).reshape(-1, 3),
                       np.array(params["faces"], np.int64).reshape(-1, 3))
    assert np.all(length > 1.19) and np.all(length < 1.2)
    rel = np.abs(got / np.exp(-length) - 1.0)
    assert rel.max() <= 1e-6 + 1.05 * gap, (rel.max(), int((rel > 1e-3).sum()))
