r"""A user's review: media in shapes that touch (a face of one lies on a face of another), and a shape mirrored
through ``mi.traverse`` after a first render, each with what the user did, what happened before and what happens
now (review130).

The statistical test is test_review102's: volpath rendered twice with independent seeds (``a``, ``b``); the
standard error of the image mean of ``(a + b) / 2`` is ``sqrt(mean((a - b)^2) / (4 n_pixels))``; raycast agrees
where its image mean lies within 5 standard errors plus 0.001 of volpath's (0.001: raycast's midpoint-rule error
at 8 samples per voxel)."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
NULL = {"type": "null"}


def _ref(name):
    return {"type": "ref", "id": name}


def _medium(scale=3.0, n=8):
    """A Gaussian blob of extinction (peak ``scale``) in the gridvolume box [-1, 1]^3, absorbing only."""
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    blob = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08).astype(np.float32)
    return {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob[..., None]),
                        "to_world": T().translate([-1, -1, -1]).scale(2)}}


def _box(lo, hi):
    """The ``to_world`` of a ``cube`` (Mitsuba's [-1, 1]^3) onto the box [lo, hi]."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    return T().translate((0.5 * (lo + hi)).tolist()).scale((0.5 * (hi - lo)).tolist())


def _scene(shapes, res=32, cam=(3.5, 1.5, 2.0), target=(0, 0, 0)):
    """A perspective camera at ``cam`` looking at ``target``, a constant sky of 1, ``shapes``."""
    sensor = {"type": "perspective", "fov": 45, "to_world": T().look_at(origin=list(cam), target=list(target),
                                                                        up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}
    return {"type": "scene", "sensor": sensor, "sky": {"type": "constant"}, **shapes}


def _render(d, integrator, spp, seed=1):
    return np.array(mi.render(mi.load_dict(dict(d, integrator=integrator)), spp=spp, seed=seed))[..., 0]


def _volpath(d, spp=128):
    a = _render(d, {"type": "volpath"}, spp, seed=11)
    b = _render(d, {"type": "volpath"}, spp, seed=12)
    return 0.5 * (a + b), float(np.sqrt(np.mean((a - b) ** 2) / (4 * a.size)))


def _stack(cuts, names):
    """Four cubes side by side along x, filling [-1, 1]^3: cube ``names[i]`` from ``x = edges[i]`` to
    ``edges[i + 1]`` (``edges``: -1, ``cuts``, 1), each with its own medium (Mitsuba merges meshes of the same
    BSDF and media into one), the neighbours touching along the planes ``x = cuts[k]``."""
    edges = [-1.0, *cuts, 1.0]
    d = {"type": "scene"}
    for i, name in enumerate(names):
        d["m" + name] = _medium()
        d[name] = {"type": "cube", "bsdf": {"type": "null"}, "interior": _ref("m" + name),
                   "to_world": _box([edges[i], -1, -1], [edges[i + 1], 1, 1])}
    return d, edges


#: the stacks of :func:`test_points_of_touching_cubes_are_inside_their_own_cube`: the planes between the cubes,
#: the cubes' names from left to right (Embree's choice between two coincident faces follows the scene's build)
STACKS = [((-0.57, -0.30, 0.72), "abcd"), ((0.03, 0.45, 0.68), "adbc"), ((-0.56, 0.24, 0.40), "dcba"),
          ((-0.16, -0.12, 0.02), "dcba"), ((-0.15, 0.03, 0.55), "bcda"), ((0.15, 0.21, 0.45), "cadb")]


def test_points_of_touching_cubes_are_inside_their_own_cube():
    """A user fills a box with four media side by side, each in its own cube, neighbours touching (a face of
    one on a face of the next: six stacks, the planes between them at the x of ``STACKS``). Each point's inside
    test (``points_inside``: the hollow check, the nesting and unenclosed-exterior warnings, the camera checks
    ask it) walked a ray from the point through the scene to the first crossing of its cube; where that
    crossing lay on a neighbour's face, Embree returned one of the two faces, and the next ray, spawned past the
    plane, never met the other: the cube's own crossing was skipped and the point judged outside it (before:
    in all 6 stacks, 16 of the 24 cubes answered 1 to 99 of their 306 points wrongly; which face Embree returns
    follows the scene's build, and in 12 random stacks of this kind 9 had wrong answers).
    Now each cube's rays are traced against the cube alone: every point answered as the analytic test answers
    (strictly between the planes bounding its cube: ``edges[i] < x < edges[i + 1]``, all points inside the
    cubes' y and z extents), over random points and points 1e-6 on either side of each plane (16 float32 ulps
    at 0.5, clear of the cubes' rounded faces, 6e-8 off)."""
    from rcq.volume.grid import points_inside

    rng = np.random.default_rng(130)
    wrong = {}
    for cuts, names in STACKS:
        d, edges = _stack(cuts, names)
        scene = mi.load_dict(d)
        shapes = {sh.id(): sh for sh in scene.shapes()}
        assert sorted(shapes) == sorted(names)
        pts = list(rng.uniform(-0.99, 0.99, (300, 3)))
        pts += [np.array([c + s, 0.1 * k, -0.2 * k]) for k, c in enumerate(cuts) for s in (-1e-6, 1e-6)]
        for i, name in enumerate(names):
            got = points_inside(scene, [(shapes[name], p) for p in pts])
            want = [edges[i] < p[0] < edges[i + 1] for p in pts]
            bad = sum(g != w for g, w in zip(got, want, strict=True))
            if bad:
                wrong[cuts, name] = bad
    assert not wrong, wrong


def _flush_hole():
    """The fog 'ma' in the cube [-1, 1]^3 and a hollow 'hole' in it written with ``exterior`` (its interior
    none): the box [0.2, 1] x [-0.6, 0.6]^2, whose face x = 1 lies on the cube's."""
    return _scene({"ma": _medium(), "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")},
                   "hole": {"type": "cube", "bsdf": {"type": "null"}, "exterior": _ref("ma"),
                            "to_world": _box([0.2, -0.6, -0.6], [1, 0.6, 0.6])}})


def test_a_hollow_flush_with_its_cubes_face_is_not_said_to_escape(recwarn):
    """A user cuts a hollow into a fog cube, the hollow's face on the cube's (the box [0.2, 1] x [-0.6, 0.6]^2
    in [-1, 1]^3, written with ``exterior``: the fog outside it, none inside), and renders it with raycast. It
    warned that no shape holding the fog is around the hollow, so that "volpath renders them 0": the hollow's
    centre, walked to the cube's face, met the hollow's face on it first and was judged outside the cube (every
    one of 4 loads). volpath renders no pixel black (32x32, 2 x 128 spp: 0.9161, standard error 0.0004; the
    darkest pixel above 0.05). Now the centre is inside the cube (the cube alone traced), nothing is said, and
    raycast renders what it rendered (0.9168, its walk is volpath's: unchanged)."""
    d = _flush_hole()
    rc = _render(d, {"type": "raycast", "samples_per_voxel": 8}, spp=4)
    said = [str(w.message) for w in recwarn if "'hole'" in str(w.message)]
    assert not said, said
    # (session 36: 2 x 32 spp, not 2 x 128: the standard error doubles, 0.0004 -> about 0.0008, and the bound below
    # is 5 of the run's own standard errors)
    vp, se = _volpath(d, spp=32)
    assert (vp > 0.05).all(), float(vp.min())
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


def _mirror_faces(params, key):
    f = np.array(params[key], np.uint32).reshape(-1, 3)
    params[key] = mi.UInt32(f[:, ::-1].ravel())
    params.update()


def test_a_mesh_mirrored_after_a_render_is_refused_as_inside_out():
    """A user renders a fog cube (32x32), then reverses the winding of its faces through ``mi.traverse``
    (``params['cube.faces']``, each triangle's vertex order reversed: the normals point in, the box the same) and
    renders again. The renderer's grid key held the shapes' boxes only: the scene was taken as unchanged, its
    grids kept and its orientation not checked, and raycast rendered the fog inside the cube as before (0.8999,
    bit for bit the first image), where volpath's rays leaving the cube take it as entering and carry the fog
    away (0.4797, standard error 0.0003, 2 x 128 spp, 497 of 1024 pixels black; 0.8992 unmirrored). A scene
    loaded with those faces is refused ("is inside out"); now the key holds each shape's vertex and face
    buffers (and another shape's to_world) too, and the mirrored one is refused as the loaded one is. Reversing
    the winding again renders the first image again, bit for bit."""
    from rcq.errors import SceneError

    d = _scene({"ma": _medium(), "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")}},
               cam=(0.5, 1.5, 4.0))
    scene = mi.load_dict(dict(d, integrator={"type": "raycast"}))
    params = mi.traverse(scene)
    first = np.array(mi.render(scene, params, spp=1))
    _mirror_faces(params, "cube.faces")
    with pytest.raises((SceneError, RuntimeError)) as refused:  # mi.render's dr.custom wraps it
        mi.render(scene, params, spp=1)
    said = [refused.value, refused.value.__cause__, refused.value.__context__]
    assert any(isinstance(e, SceneError) and "is inside out" in str(e) for e in said), said
    _mirror_faces(params, "cube.faces")
    again = np.array(mi.render(scene, params, spp=1))
    assert np.array_equal(first, again)


def test_a_sphere_mirrored_through_its_to_world_after_a_render_is_refused():
    """A user renders a fog sphere, then sets its ``to_world`` through ``mi.traverse`` to a mirror (scale
    (-1, 1, 1): the same box, Mitsuba 3.9.1's sphere normals turned in by the negative determinant). The grid key's
    boxes were unchanged: it was not checked again, and raycast's walk, which takes each surface's target medium
    as volpath's does, rendered 0.9976 (0.9062 before the mirror) where volpath renders 0.7383 (standard error
    0.0002, 2 x 128 spp, 32x32; 0.9054 unmirrored). Now it is refused as inside out, as a scene loaded so is."""
    from rcq.errors import SceneError

    d = _scene({"ma": _medium(), "ball": {"type": "sphere", "bsdf": NULL, "interior": _ref("ma")}},
               cam=(0.5, 1.5, 4.0))
    loaded = dict(d, ball=dict(d["ball"], to_world=T().scale([-1, 1, 1])))
    with pytest.raises(Exception) as at_load:
        _render(loaded, {"type": "raycast"}, spp=1)
    e = at_load.value
    while e.__cause__ is not None:
        e = e.__cause__
    assert isinstance(e, SceneError) and "is inside out" in str(e), repr(e)
    scene = mi.load_dict(dict(d, integrator={"type": "raycast"}))
    params = mi.traverse(scene)
    mi.render(scene, params, spp=1)
    params["ball.to_world"] = mi.Transform4f(T().scale([-1, 1, 1]))
    params.update()
    with pytest.raises((SceneError, RuntimeError)) as refused:
        mi.render(scene, params, spp=1)
    said = [refused.value, refused.value.__cause__, refused.value.__context__]
    assert any(isinstance(e, SceneError) and "is inside out" in str(e) for e in said), said
