r"""A user's review: media shaped other than the grid's box, written the way other Mitsuba users write them
(hollows and one-sided walls inside a medium, open shapes, meshes of their own), rendered with ``raycast``
and checked against Mitsuba's ``volpath``. Each test's docstring says what the user did, what happened
before and what happens now.

The statistical test: volpath is rendered twice with independent seeds (``a``, ``b``); each pixel's mean
``m = (a + b) / 2`` has variance ``E[(a - b)^2] / 4``, so the standard error of the image mean of ``m`` is
``sqrt(mean((a - b)^2) / (4 n_pixels))``: measured from the renders themselves, for absorption and for
scattering alike. raycast agrees where its image mean lies within 5 standard errors plus 0.001 of
volpath's (0.001: raycast's own midpoint-rule error at 8 samples per voxel and volpath's ray offsets, up
to +0.0008 measured on the shapes here without a hollow); the disagreements fixed here were 20 to 68 standard
errors at 256 samples a pixel (4 to 9 times the tolerance), and are 2.5 to 6 times the tolerance at the 64
rendered now."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
UNIT_BOX = T().translate([-1, -1, -1]).scale(2)  # the gridvolume's unit cube onto [-1, 1]^3
NULL = {"type": "null"}


def _ref(name):
    return {"type": "ref", "id": name}


def _blob(n=12):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08).astype(np.float32)


def _medium(albedo=0.0, vol_to_world=UNIT_BOX):
    return {"type": "heterogeneous", "albedo": albedo, "scale": 3.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()[..., None]), "to_world": vol_to_world}}


def _scene(shapes, res=32, cam=(0, 0, 5), fov=40, sensor_medium=None, **extra):
    """A perspective camera at ``cam`` looking at the origin, a constant sky of 1, ``shapes`` and ``extra``."""
    sensor = {"type": "perspective", "fov": fov,
              "to_world": T().look_at(origin=list(cam), target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}
    if sensor_medium:
        sensor["medium"] = _ref(sensor_medium)
    d = {"type": "scene", "sensor": sensor, "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    d.update(shapes)
    d.update(extra)
    return d


def _render(d, integrator, spp, seed=1):
    return np.array(mi.render(mi.load_dict(dict(d, integrator=integrator)), spp=spp, seed=seed))[..., 0]


#: review319: 64 samples a pixel, not 256 or 128 (volpath's renders took 4 times as long: the file 149 s ->
#: 53-69 s, load 17-25): the standard errors double (0.0005 to 0.0008 for absorption, 0.00025 for single
#: scattering, measured), the tolerance ``5 se + 0.001`` becomes 0.0036 to 0.0050 (single scattering 0.0022 to
#: 0.0024), and the smallest disagreement fixed here (0.0105, the homogeneous sphere; the shadow rays alone, 0.0055
#: and 0.0042) stays over it by 1.75 to 6 times; the bound stays 5 standard errors of its own renders.
VOLPATH_SPP = 64


#: session 35: the two tests of a camera in a nested medium or a hollow (their faults: warnings) at 16 samples a
#: pixel: their volpath renders were 5.4 of their 9.9 s (a camera inside the medium, every ray marching it); the
#: standard error doubles again (0.00085 and 0.00087 at 64, 0.0017 and 0.0018 at 16, measured), the bound stays 5
#: of them plus 0.001 (raycast within 0.05 and 0.12 of it at 16)
VOLPATH_SPP_CAMERA = 16


def _volpath(d, spp=VOLPATH_SPP, depth=-1):
    """volpath's image (two seeds' mean) and the standard error of its mean (the module's docstring)."""
    a = _render(d, {"type": "volpath", "max_depth": depth}, spp, seed=11)
    b = _render(d, {"type": "volpath", "max_depth": depth}, spp, seed=12)
    return 0.5 * (a + b), float(np.sqrt(np.mean((a - b) ** 2) / (4 * a.size)))


def _raycast(d, integrator="raycast"):
    options = {"type": "raycast", "samples_per_voxel": 8} if integrator == "raycast" else {"type": integrator}
    return _render(d, options, spp=4)


def _cube_with(hollow):
    """The medium 'ma' in the cube [-1, 1]^3 (its grid's own box: raycast's box test before) and ``hollow``."""
    return {"ma": _medium(), "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")}, **hollow}


#: a sphere inside the medium naming it as its exterior and nothing as its interior: a hollow, which volpath
#: leaves empty (entering it the ray's medium becomes its interior, none; leaving it, its exterior)
_BUBBLE = {"bubble": {"type": "sphere", "radius": 0.5, "bsdf": NULL, "exterior": _ref("ma")}}

CASES = {
    # the hollow in the grid-box cube (the box test looked at the grid's box alone): 0.8955 against 0.9166
    "a hollow sphere in the cube": lambda: _scene(_cube_with(_BUBBLE)),
    # the hollow in a sphere (the shape's walk looked at the medium's own shape alone): 0.9027 against 0.9241
    "a hollow sphere in a sphere": lambda: _scene({
        "ma": _medium(), "ball": {"type": "sphere", "bsdf": NULL, "interior": _ref("ma")}, **_BUBBLE}),
    # a one-sided wall: a rectangle facing the camera whose exterior is the medium, its interior none; rays
    # entering it (d . n < 0) leave the medium, which behind it is empty: 0.8955 against 0.9110
    "a rectangle naming the medium as its exterior": lambda: _scene(_cube_with({
        "wall": {"type": "rectangle", "to_world": T().scale(0.5), "bsdf": NULL, "exterior": _ref("ma")}})),
    # a homogeneous medium (one voxel over the sphere's box) with the hollow: 0.8451 against 0.8556
    "a hollow in a homogeneous sphere": lambda: _scene({
        "ma": {"type": "homogeneous", "sigma_t": 0.8, "albedo": 0.0},
        "ball": {"type": "sphere", "bsdf": NULL, "interior": _ref("ma")}, **_BUBBLE}),
    # the camera in the medium (the sensor names it), a hollow ahead of it: 0.0430 against 0.0668
    "the camera in the medium, a hollow ahead": lambda: _scene({
        "ma": _medium(vol_to_world=T().scale(2.0) @ UNIT_BOX),
        "cube": {"type": "cube", "to_world": T().scale(2.0), "bsdf": NULL, "interior": _ref("ma")},
        "bubble": {"type": "sphere", "radius": 0.6, "bsdf": NULL, "exterior": _ref("ma")}},
        cam=(0, 0.3, 1.4), fov=70, sensor_medium="ma"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_hollow_or_wall_inside_the_medium_is_empty_as_in_volpath(case):
    """A user hollows out a medium as Mitsuba's nested media are written: a shape inside the medium's
    shape whose ``exterior`` is the medium and whose ``interior`` is nothing (an air bubble in fog; or a
    rectangle that names the medium on its back side only). volpath's medium after a surface is the surface's
    target medium (Mitsuba 3.9.1 ``src/integrators/volpath.cpp``, ``medium = si.target_medium(ray.d)`` for
    every ``si.is_medium_transition()``; ``target_medium`` in ``include/mitsuba/render/interaction.h``: the
    interior where ``d . n < 0``), so the hollow is empty. raycast with one medium looked at the medium's own
    shape alone (the grid-box cube by a box test, another shape by a walk that took every other surface as
    none) and filled the hollow: image means (32x32, raycast 4 spp, volpath 256 spp; the test renders 64, its
    tolerance 0.0036 to 0.0044) 0.8955 against 0.9166
    for the sphere in the cube, 0.9027 against 0.9241 in a sphere, 0.8955 against 0.9110 behind the
    rectangle, 0.8451 against 0.8556 in a homogeneous sphere, 0.0430 against 0.0668 from a camera in the medium (20 to
    68 standard errors, no warning). Now the walk follows volpath's rule at every medium-transition surface
    and the box test is kept for a medium's only such shape: 0.9166, 0.9240, 0.9116, 0.8545, 0.0666."""
    d = CASES[case]()
    vp, se = _volpath(d)
    rc = _raycast(d)
    assert 0.01 < 1.0 - vp.mean() < 0.99, vp.mean()  # the medium is seen
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)
    if case == "a hollow sphere in the cube":  # (session 35: test_rcq_exact_leaves_the_hollow_empty_too's check,
        ex = _raycast(d, "rcq_exact")  # on these volpath renders; 0.8955 before its fix, volpath 0.9166)
        assert abs(ex.mean() - vp.mean()) < 5 * se + 0.001, (ex.mean(), vp.mean(), se)


# slow tier (session 35): the default run keeps rcq_exact's hollow against volpath in
# ::test_a_hollow_or_wall_inside_the_medium_is_empty_as_in_volpath (its case of the hollow sphere in the cube)
@pytest.mark.slow
def test_rcq_exact_leaves_the_hollow_empty_too():
    """The same hollow sphere in the grid-box cube with ``rcq_exact`` (the float64 twin of raycast's
    absorption, sharing raycast's walk of the shape but none of its march): it took the same box test, and
    rendered 0.8955 where volpath renders 0.9166; now 0.9166, as raycast."""
    d = _scene(_cube_with(_BUBBLE))
    vp, se = _volpath(d)
    ex = _raycast(d, "rcq_exact")
    assert abs(ex.mean() - vp.mean()) < 5 * se + 0.001, (ex.mean(), vp.mean(), se)


# slow tier (session 34): [sphere] (1.8 s cold); the default run keeps the shadow rays' walk through a hollow in
# [cube], and a hollow in a sphere's walk in test_a_hollow_or_wall_inside_the_medium_is_empty_as_in_volpath
# [a hollow sphere in a sphere]
@pytest.mark.parametrize("outer", ["cube", pytest.param("sphere", marks=pytest.mark.slow)])
def test_single_scattering_sees_the_hollow_on_its_shadow_rays(outer):
    """A sun over a scattering medium (albedo 0.8) with a hollow sphere in it, off centre so that the
    sun's shadow rays cross it: volpath's shadow rays (``sample_emitter``: ``medium = si.target_medium(ray.d)``
    at every surface) are not attenuated inside the hollow. raycast's shadow march walked the medium's own
    shape alone: 0.9622 against volpath's 0.9824 (single scattering, ``max_depth=2``, 2 x 256 spp, standard
    error 0.00013; the test renders 2 x 64: 0.00025 and 0.00028, tolerance 0.0022 and 0.0024) in the cube,
    0.9634 against 0.9771 in a sphere. Now 0.9822 and 0.9772. With the camera's walk fixed and the shadow rays'
    not, 0.9769 and 0.9730: this test checks the shadow rays' walk too."""
    d = _scene({"ma": _medium(albedo=0.8), "vol": {"type": outer, "bsdf": NULL, "interior": _ref("ma")},
                "bubble": {"type": "sphere", "radius": 0.5 if outer == "sphere" else 0.6, "bsdf": NULL,
                           "to_world": T().translate([0.2, 0.3, 0]), "exterior": _ref("ma")}},
               sun={"type": "directional", "direction": [0.0, -1, -0.3], "irradiance": 3.0})
    vp, se = _volpath(d, depth=2)
    rc = _raycast(d)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


# test_a_cylinder_capped_by_disks_is_refused_saying_so: since review111 such a capped cylinder renders as volpath
# does (tests/test_review111.py); the caps that do not close it are refused there, naming the open rim.


def test_a_hollow_placed_by_an_instance_is_refused_by_name():
    """A user places the hollow of the first test through a ``shapegroup`` and an ``instance`` (Mitsuba
    allows media boundaries in a shapegroup: ``src/render/shapegroup.cpp`` refuses emitters, sensors and
    nested groups only; volpath's hit reports the group's sphere as ``si.shape``, and its exterior as the
    target medium). raycast's walks know the scene's own shapes only: it filled the hollow, 0.8955 against
    volpath's 0.9153 (32x32), with a warning that the instance is "not drawn (volpath draws it)", as if it
    were a surface. (A medium *inside* a shapegroup was refused already, test_review13.) Now refused, a
    SceneError naming the group's shape, the instance and the medium, and saying to put the shape in the
    scene itself."""
    d = _scene({"ma": _medium(), "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")},
                "group": {"type": "shapegroup", "bubble": {"type": "sphere", "radius": 0.5, "bsdf": NULL,
                                                           "exterior": _ref("ma")}},
                "copy": {"type": "instance", "shapegroup": _ref("group"), "to_world": T().translate([0.2, 0, 0])}})
    with pytest.raises(Exception) as info:
        _raycast(d)
    e = info.value
    while e.__cause__ is not None:
        e = e.__cause__
    said = str(e)
    assert type(e).__name__ == "SceneError" and "'group.bubble'" in said and "'copy'" in said, said
    assert "exterior 'ma'" in said and "in the scene itself" in said, said


def test_a_camera_in_a_nested_medium_its_sensor_names_is_not_warned_of(recwarn):
    """A user puts the camera inside a sphere of medium B, which lies inside a cube of medium A (the sphere's
    ``exterior`` A, as Mitsuba's nested media are written), and names B as the sensor's ``medium``: right, and
    raycast agrees with volpath (0.2320 against 0.2331, 32x32, standard error 0.0008). But raycast warned
    "sensor 'sensor' is inside shape 'cube', whose interior medium 'ma' it does not name as its medium: its
    rays start outside every medium ... and see none of this medium", which is false (they see A beyond the
    sphere) and told the user to name A instead, which would be wrong. Now no such warning; a camera in the
    cube outside the sphere whose sensor names B is still warned of (there it is in A's cube, not in B)."""
    def scene(cam):
        return _scene({"ma": _medium(vol_to_world=T().scale(2.0) @ UNIT_BOX),
                       "mb": _medium(vol_to_world=T().scale(0.9) @ UNIT_BOX),
                       "cube": {"type": "cube", "to_world": T().scale(2.0), "bsdf": NULL, "interior": _ref("ma")},
                       "ball": {"type": "sphere", "radius": 0.9, "bsdf": NULL, "interior": _ref("mb"),
                                "exterior": _ref("ma")}}, cam=cam, fov=70, sensor_medium="mb")
    d = scene((0, 0.2, 0.5))
    rc = _raycast(d)
    said = [str(w.message) for w in recwarn if "does not name as its medium" in str(w.message)]
    assert not said, said
    vp, se = _volpath(d, spp=VOLPATH_SPP_CAMERA)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)
    recwarn.clear()
    _raycast(scene((0, 0.2, 1.5)))  # in the cube, outside the sphere
    said = [str(w.message) for w in recwarn if "does not name as its medium" in str(w.message)]
    assert said and "inside shape 'cube'" in said[0], said


def test_a_camera_in_a_hollow_of_the_medium_is_not_warned_of(recwarn):
    """A user puts the camera in an air bubble inside a cube of fog (a sphere naming the fog as its
    ``exterior`` alone) and names no medium on the sensor: right, the camera is in no medium, and its rays
    see the fog beyond the bubble (raycast 0.1173, volpath 0.1160, 32x32, standard error 0.0006). raycast
    warned "sensor 'sensor' is inside shape 'cube', whose interior medium 'ma' it does not name as its
    medium: its rays ... see none of this medium from inside it", false, and told the user to name the fog
    as the sensor's medium, which would fill the bubble (0.0430). Now not warned; a camera in the fog
    outside the bubble whose sensor names no medium still is."""
    def scene(cam):
        return _scene({"ma": _medium(vol_to_world=T().scale(2.0) @ UNIT_BOX),
                       "cube": {"type": "cube", "to_world": T().scale(2.0), "bsdf": NULL, "interior": _ref("ma")},
                       "bubble": {"type": "sphere", "radius": 0.8, "center": [0, 0.2, 1.2], "bsdf": NULL,
                                  "exterior": _ref("ma")}}, cam=cam, fov=70)
    d = scene((0, 0.3, 1.4))
    rc = _raycast(d)
    said = [str(w.message) for w in recwarn if "does not name as its medium" in str(w.message)]
    assert not said, said
    vp, se = _volpath(d, spp=VOLPATH_SPP_CAMERA)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)
    recwarn.clear()
    _raycast(scene((0, -0.5, 0.0)))  # in the fog, below the bubble
    said = [str(w.message) for w in recwarn if "does not name as its medium" in str(w.message)]
    assert said and "inside shape 'cube'" in said[0], said


def _icosphere(radius=0.9, subdivisions=2):
    """An icosphere's vertices and faces, every face wound counter-clockwise seen from outside."""
    t = (1 + 5 ** .5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    v = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(subdivisions):
        cache, finer = {}, []

        def mid(a, b, cache=cache):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = v[a] + v[b]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            finer += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = finer
    return np.array(v) * radius, np.array(f)


def _obj(path, v, f):
    with open(path, "w") as out:
        out.writelines("v %.9g %.9g %.9g\n" % tuple(p) for p in v)
        out.writelines("f %d %d %d\n" % tuple(i + 1 for i in t) for t in f)
    return str(path)


def test_a_mesh_with_some_faces_wound_the_other_way_is_refused_by_name(tmp_path):
    """A user exports a closed mesh (an icosphere of 320 faces) in which some faces are wound clockwise (every
    7th here, 46 faces: an exporter's or a modelling tool's mistake; the normals Mitsuba uses, ``si.n``, are
    the faces' own, from their winding: ``src/render/mesh.cpp``, ``face_normal``). Those faces' normals point
    in, and volpath's rays leaving through them take it as entering (``target_medium``: the interior where
    d . n < 0), stay in the medium and escape in it, black. raycast's orientation check looks at a majority of
    probe rays and passed; it rendered 0.9239 against volpath's 0.9052 (32x32, about 45 standard errors),
    silently. Now refused, a SceneError naming the shape and the edges (138: three per turned face) and how to
    fix the winding; the same mesh wound consistently renders as volpath does (0.9110 against 0.9109)."""
    v, f = _icosphere()
    turned = f.copy()
    turned[::7] = turned[::7, ::-1]

    def scene(faces, name):
        return _scene({"vol": {"type": "obj", "filename": _obj(tmp_path / name, v, faces), "bsdf": NULL,
                               "interior": _medium()}})

    with pytest.raises(Exception) as info:
        _raycast(scene(turned, "turned.obj"))
    e = info.value
    while e.__cause__ is not None:
        e = e.__cause__
    said = str(e)
    assert type(e).__name__ == "SceneError" and "'vol'" in said and "wound against their neighbours" in said, said
    assert "138 of its edges" in said, said
    d = scene(f, "good.obj")
    # (session 36: 16 samples a pixel, not 64; the bound 5 se + 0.001 scales with the two seeds' own standard
    # error, and the fault, the turned faces, is refused above: the agreement is the control)
    vp, se = _volpath(d, spp=16)
    rc = _raycast(d)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


# slow tier (session 35): the default run keeps a hollow of inward normals in [an obj wound clockwise], and a
# flipped sphere against volpath in ::test_an_inside_out_shape_inside_a_cube_of_another_medium_renders_as_volpath_does
@pytest.mark.parametrize("how", [pytest.param("a sphere with flip_normals", marks=pytest.mark.slow),
                                 "an obj wound clockwise"])
def test_a_hollow_modelled_by_inward_normals_renders_as_volpath_does(how, tmp_path, recwarn):
    """A user models the hollow of the first test the other way Mitsuba allows: a shape inside the fog cube
    whose normals point inwards (``flip_normals=true``, or a mesh wound clockwise) and whose ``interior`` is
    the fog. volpath's rays entering it meet its normals from inside (d . n > 0: its exterior, none) and
    leaving it from outside (its interior, the fog): a hollow, 0.9173 and 0.9165 (one seed, 32x32, 256 spp),
    as the hollow written with ``exterior`` (0.9166). raycast refused it as an inside-out medium shape ("rays
    leaving it carry the medium away and render black", which the cube around it prevents). Now a shape
    turned inside out within a shape holding the same medium is taken as the hollow it is: 0.9166 and 0.9158,
    without the nesting warning (which said rays leaving it are in no medium)."""
    hole = ({"type": "sphere", "radius": 0.5, "flip_normals": True} if how == "a sphere with flip_normals" else
            {"type": "obj", "filename": _obj(tmp_path / "hole.obj", *_clockwise(_icosphere(0.5)))})
    d = _scene(_cube_with({"hole": dict(hole, bsdf=NULL, interior=_ref("ma"))}))
    rc = _raycast(d)
    said = [str(w.message) for w in recwarn if "'hole'" in str(w.message)]
    assert not said, said
    # (session 35: 16 samples a pixel, not 64: the standard error 0.0012 in place of 0.00056, measured; raycast 0.2
    # of the bound from volpath, the hollow filled (the solid cube's 0.8955) 3.0 times it; 0.14 s in place of 2.0)
    vp, se = _volpath(d, spp=16)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)
    solid = _raycast(_scene(_cube_with({})))
    assert rc.mean() - solid.mean() > 0.015, (rc.mean(), solid.mean())  # the hollow is there


def _clockwise(mesh):
    v, f = mesh
    return v, f[:, ::-1]


def test_an_inside_out_shape_inside_a_cube_of_another_medium_renders_as_volpath_does():
    """The same flipped sphere (interior the fog 'ma') inside a cube of another medium 'mb': volpath's rays
    entering the sphere take its exterior (none), leaving it its interior, the fog, up to the cube's face,
    where they take the cube's exterior (none): the fog fills the cube's inside beyond the sphere, not the
    world (nothing black: the darkest pixel 0.566). raycast refused it as inside out; now it renders it as
    volpath does (0.9599 against 0.9598, 32x32, standard error 0.0002). Alone
    (test_review13) such a sphere is still refused: nothing ends its fog."""
    d = _scene({"ma": _medium(), "mb": _medium(vol_to_world=T().scale(0.8) @ UNIT_BOX),
                "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("mb")},
                "hole": {"type": "sphere", "radius": 0.5, "flip_normals": True, "bsdf": NULL,
                         "interior": _ref("ma")}})
    vp, se = _volpath(d)
    rc = _raycast(d)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


def test_a_homogeneous_hollow_by_inward_normals_needs_its_own_medium_around():
    """The flipped sphere of the test before holding a *homogeneous* medium inside a cube of another one:
    volpath's homogeneous medium is unbounded, and fills the cube beyond the sphere; rcq bounds it by its own
    shapes' box, the sphere's, which holds none of it. Taken as a hollow it rendered 0.9833 against volpath's
    0.9664 (32x32); so it stays refused as inside out. Inside a cube of the same homogeneous medium (whose box
    bounds it) it renders as volpath does (0.7289 against 0.7290)."""
    homogeneous = {"type": "homogeneous", "sigma_t": 0.8, "albedo": 0.0}
    hole = {"type": "sphere", "radius": 0.5, "flip_normals": True, "bsdf": NULL, "interior": _ref("ma")}
    d = _scene({"ma": homogeneous, "mb": _medium(vol_to_world=T().scale(0.8) @ UNIT_BOX),
                "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("mb")}, "hole": hole})
    with pytest.raises(Exception) as info:
        _raycast(d)
    e = info.value
    while e.__cause__ is not None:
        e = e.__cause__
    assert type(e).__name__ == "SceneError" and "'hole' is inside out" in str(e), str(e)
    d = _scene({"ma": homogeneous, "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")}, "hole": hole})
    vp, se = _volpath(d, spp=16)  # (session 36: 16, not 64, as in the test before's; 0.7289 against 0.7290 at 64)
    rc = _raycast(d)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)
