r"""A user's review: a medium bounded by several open shapes that close together (Mitsuba's ``cylinder`` capped by
two ``disk`` shapes; rectangles and mesh pieces, which Mitsuba merges into one mesh), a medium inside an
index-matched dielectric, and volpath's null-collision estimate with hollows, rendered with ``raycast`` and
checked against Mitsuba's ``volpath``. Each test's docstring says what the user did, what happened before and
what happens now.

The statistical test is test_review102's: volpath rendered twice with independent seeds (``a``, ``b``); the
standard error of the image mean of ``(a + b) / 2`` is ``sqrt(mean((a - b)^2) / (4 n_pixels))``; raycast agrees
where its image mean lies within 5 standard errors plus 0.001 of volpath's (0.001: raycast's midpoint-rule
error at 8 samples per voxel)."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
UNIT_BOX = T().translate([-1, -1, -1]).scale(2)  # the gridvolume's unit cube onto [-1, 1]^3
NULL = {"type": "null"}


def _ref(name):
    return {"type": "ref", "id": name}


def _medium():
    n = 12
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    blob = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08).astype(np.float32)
    return {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob[..., None]), "to_world": UNIT_BOX}}


def _scene(shapes, res=32, cam=(0, 3, 4)):
    """A perspective camera at ``cam`` looking at the origin, a constant sky of 1, ``shapes``."""
    sensor = {"type": "perspective", "fov": 40,
              "to_world": T().look_at(origin=list(cam), target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}
    d = {"type": "scene", "sensor": sensor, "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    d.update(shapes)
    return d


def _render(d, integrator, spp, seed=1):
    return np.array(mi.render(mi.load_dict(dict(d, integrator=integrator)), spp=spp, seed=seed))[..., 0]


#: review319: the volpath samples a pixel of the tests that count no black pixels (128 or 256 before: 5 to 26 s a
#: test, loaded); their faults were refusals and warnings, and their bound stays 5 measured standard errors + 0.001
VOLPATH_SPP_FEW = 64


def _volpath(d, spp=128):
    a = _render(d, {"type": "volpath"}, spp, seed=11)
    b = _render(d, {"type": "volpath"}, spp, seed=12)
    return 0.5 * (a + b), float(np.sqrt(np.mean((a - b) ** 2) / (4 * a.size)))


def _raycast(d):
    return _render(d, {"type": "raycast", "samples_per_voxel": 8}, spp=4)


def _refusal(d):
    with pytest.raises(Exception) as info:
        _raycast(d)
    e = info.value
    while e.__cause__ is not None:
        e = e.__cause__
    assert type(e).__name__ == "SceneError", repr(e)
    return str(e)


def _capped(top=None, bottom=None, tube=None, axis=None):
    """The medium 'ma' in a cylinder of radius 0.8 from z = -0.8 to 0.8 (``axis``: a rotation of the whole,
    ``(axis, degrees)``) and its two caps, the bottom one turned out by ``flip_normals``; ``top``, ``bottom``,
    ``tube``: changes to each shape's dict (None for a key: leave it out)."""
    ref = _ref("ma")
    turn = T().rotate(*axis) if axis else T()
    shapes = {"tube": {"type": "cylinder", "radius": 0.8, "p0": [0, 0, -0.8], "p1": [0, 0, 0.8],
                       "to_world": turn, "bsdf": NULL, "interior": ref},
              "top": {"type": "disk", "to_world": turn @ T().translate([0, 0, 0.8]).scale(0.8), "bsdf": NULL,
                      "interior": ref},
              "bottom": {"type": "disk", "to_world": turn @ T().translate([0, 0, -0.8]).scale(0.8),
                         "flip_normals": True, "bsdf": NULL, "interior": ref}}
    for name, change in (("top", top), ("bottom", bottom), ("tube", tube)):
        if change is None:
            continue
        if change == "remove":
            del shapes[name]
            continue
        shapes[name].update(change)
    return _scene({"ma": _medium(), **shapes})


# slow tier (session 35): the default run keeps the capped cylinder against volpath, and the nesting warning of
# the turned bottom cap, in [True]; upright, in
# ::test_the_capped_cylinder_scatters_and_holds_a_homogeneous_medium_as_volpath
@pytest.mark.parametrize("turned", [pytest.param(False, marks=pytest.mark.slow), True])
def test_a_cylinder_capped_by_two_disks_renders_as_volpath_does(turned, recwarn):
    """A user bounds a medium by Mitsuba's ``cylinder`` (which has no caps) and two ``disk`` shapes of the same
    radius on its rims, each holding the medium (the bottom disk with ``flip_normals``, so that both face out;
    ``turned``: the whole rotated 30 degrees about x). volpath's rays take each surface's target medium, and
    this closed union renders (32x32, 2 x 128 spp: 0.9107, standard error 0.0004, no pixel black). raycast
    checked each shape alone and refused it ("is not closed ... a cylinder capped by disk shapes is refused
    too"), though its walks follow the same rule at every such surface. Now the caps are matched to the
    cylinder's rims (the disks' unit circles mapped onto the cylinder's, facing out) and it renders as volpath
    does: 0.9114 against 0.9107 upright, 0.9105 against 0.9099 turned (standard errors 0.0004), and without the
    nesting warning (the turned bottom cap's box lies in the cylinder's, and was said to be "inside shape
    'tube' ... names no exterior"; it is the cylinder's boundary)."""
    d = _capped(axis=([1, 0, 0], 30) if turned else None)
    vp, se = _volpath(d)
    assert 0.5 < vp.mean() < 0.99 and (vp < 0.01).sum() == 0, (vp.mean(), (vp < 0.01).sum())  # seen, none black
    rc = _raycast(d)
    said = [str(w.message) for w in recwarn if "lies inside shape" in str(w.message)]
    assert not said, said
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


@pytest.mark.parametrize("how, said", [
    ("the bottom disk left out", "its rim at p0 (0, 0, -0.8) has no disk"),
    ("the top disk smaller (radius 0.7)", "its rim at p1 (0, 0, 0.8) has no disk"),
    ("the top disk moved up by 0.1", "its rim at p1 (0, 0, 0.8) has no disk"),
    ("the bottom disk facing in", "the cap 'bottom' of the medium's shape 'tube' faces into the cylinder"),
    ("the top disk holding no medium", "its rim at p1 (0, 0, 0.8) has no disk"),
    ("the cylinder with flip_normals", "the medium's shape 'tube' (Cylinder) faces inwards"),
])
def test_a_cylinder_whose_caps_do_not_close_it_stays_refused_saying_why(how, said):
    """The same capped cylinder with a cap that does not close it: left out, smaller than the rim, off the rim,
    facing into the cylinder (volpath: rays leaving through it take it as entering and escape in the medium, 9
    % of the pixels black), or holding no medium (a plain null-BSDF disk: volpath's rays cross it without
    changing medium), or the cylinder's wall turned in by ``flip_normals`` (volpath: 12 % of the pixels black).
    Refused before with one message for every case, which advised the disks; now refused, naming the
    cylinder's rim that is open (its centre, p0 or p1 in world space), the cap that faces in, or the wall."""
    change = {"the bottom disk left out": dict(bottom="remove"),
              "the top disk smaller (radius 0.7)": dict(top={"to_world": T().translate([0, 0, 0.8]).scale(0.7)}),
              "the top disk moved up by 0.1": dict(top={"to_world": T().translate([0, 0, 0.9]).scale(0.8)}),
              "the bottom disk facing in": dict(bottom={"flip_normals": False}),
              "the top disk holding no medium": dict(top={"interior": None}),
              "the cylinder with flip_normals": dict(tube={"flip_normals": True})}[how]
    top = change.get("top")
    if top and "interior" in top:
        d = _capped(top="remove")
        d["top"] = {"type": "disk", "to_world": T().translate([0, 0, 0.8]).scale(0.8), "bsdf": NULL}
    else:
        d = _capped(**change)
    msg = _refusal(d)
    assert said in msg and "'tube'" in msg, msg


def test_a_lone_disk_or_rectangle_is_still_refused_as_open():
    """A disk holding the medium on its own (no cylinder) bounds no inside: refused as before, naming it."""
    d = _scene({"ma": _medium(), "lid": {"type": "disk", "bsdf": NULL, "interior": _ref("ma")}})
    msg = _refusal(d)
    assert "'lid'" in msg and "is not closed" in msg, msg


@pytest.mark.parametrize("what", ["single scattering under a sun", "a homogeneous medium"])
def test_the_capped_cylinder_scatters_and_holds_a_homogeneous_medium_as_volpath(what):
    """The capped cylinder of the first test, turned, with a scattering medium (albedo 0.8) lit by a sun whose
    shadow rays cross the caps (volpath ``max_depth=2``: single scattering; raycast's shadow walk follows the
    caps' target media too): 0.9665 against volpath's 0.9663 (standard error 0.0002); or, upright, holding a
    homogeneous medium (sigma_t 0.8; rcq's one voxel over the three shapes' box): 0.8762 against 0.8762. Both
    refused before."""
    if what == "a homogeneous medium":
        d = _capped()
        d["ma"] = {"type": "homogeneous", "sigma_t": 0.8, "albedo": 0.0}
        depth = -1
    else:
        d = _capped(axis=([1, 0, 0], 30))
        d["ma"]["albedo"] = 0.8
        d["sun"] = {"type": "directional", "direction": [0.0, -1, -0.3], "irradiance": 3.0}
        depth = 2
    # (review319: 64 samples a pixel, not 256: the standard error doubles, 0.0004; the bound stays 5 of them
    # plus 0.001, the fault was a refusal. The tests that count black pixels keep 128: a pixel of
    # transmittance 0.05 renders 0 at all 2 x 64 samples with probability 0.95^128 = 1.4e-3)
    a = _render(d, {"type": "volpath", "max_depth": depth}, VOLPATH_SPP_FEW, seed=11)
    b = _render(d, {"type": "volpath", "max_depth": depth}, VOLPATH_SPP_FEW, seed=12)
    vp, se = 0.5 * (a + b), float(np.sqrt(np.mean((a - b) ** 2) / (4 * a.size)))
    rc = _raycast(d)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


def _in_glass(bsdf, albedo=0.0, sun=False):
    """The medium 'ma' in the grid-box cube, inside a sphere of radius 2 with ``bsdf`` (no medium of its own),
    seen from (0, 0, 5); ``sun``: a directional light whose shadow rays from the medium cross the sphere."""
    d = _scene({"ma": dict(_medium(), albedo=albedo), "cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")},
                "glass": {"type": "sphere", "radius": 2.0, "bsdf": bsdf}}, cam=(0, 0, 5))
    if sun:
        d["sun"] = {"type": "directional", "direction": [0.0, -1, -0.3], "irradiance": 3.0}
    return d


def _undrawn_warnings(recwarn):
    return [str(w.message) for w in recwarn if "not drawn" in str(w.message)]


# slow tier (session 35): the default run keeps a dielectric of eta 1 in [bsdf0] (rcq reads the eta Mitsuba
# resolved, grid.index_matched: the named indices of [bsdf1] reach it as the same 1.0) and a thindielectric in [bsdf2]
@pytest.mark.parametrize("bsdf", [{"type": "dielectric", "int_ior": 1.33, "ext_ior": 1.33},
                                  pytest.param({"type": "dielectric", "int_ior": "water", "ext_ior": "water"},
                                               marks=pytest.mark.slow),
                                  {"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.5}])
def test_an_index_matched_dielectric_around_an_absorbing_medium_is_not_warned_of(bsdf, recwarn):
    """A user puts an absorbing medium (albedo 0) inside a glass sphere whose interior and exterior indices are
    equal (index-matched: a tank of water in water, ``int_ior = ext_ior``). Mitsuba's ``dielectric`` then has eta
    = 1 (``src/bsdfs/dielectric.cpp``: ``m_eta = int_ior / ext_ior``, only negative indices refused): Fresnel
    reflectance 0, every sample transmitted straight on with weight 1; ``thindielectric`` likewise (and it is a
    null lobe). volpath renders the sphere invisible: 0.8954 with it against 0.8955 without (32x32, 256 spp).
    raycast warned "1 other shape 'glass' (Sphere) is not drawn ... (volpath draws it)", which it does not. Now
    no warning, and raycast agrees with volpath."""
    d = _in_glass(bsdf)
    rc = _raycast(d)
    said = _undrawn_warnings(recwarn)
    assert not said, said
    # (review319: the fault was the warning; the bound 5 se + 0.001. Session 35: 16 samples a pixel, not 64: the
    # standard error 0.0011 in place of 0.0006, measured, raycast 0.22 of the bound from volpath; its renders 0.14 to
    # 0.19 s in place of 1.3 to 1.5)
    vp, se = _volpath(d, spp=16)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


def test_an_index_matched_dielectric_around_a_sunlit_medium_is_still_warned_of():
    """The same index-matched ``dielectric`` sphere around a scattering medium (albedo 0.8) lit by a sun: the
    camera's rays cross it unchanged, but volpath's shadow rays stop at it (a ``dielectric`` has no null lobe,
    so ``eval_null_transmission`` is 0 and the sun, a delta light, is reached by next-event estimation only):
    volpath renders the medium unlit, 0.8954 (max_depth 3) against 0.9783 without the sphere. The warning that
    volpath draws it stays there; a ``thindielectric`` of eta 1 (its transmission a null lobe of weight 1,
    ``src/bsdfs/thindielectric.cpp``) passes the shadow rays too (volpath max_depth 2: 0.9617 with it and
    without), is not warned of and renders as volpath does (raycast 0.9622); a glass of index 1.5 in air is
    warned of, as before."""
    said = _warned(_in_glass({"type": "dielectric", "int_ior": 1.33, "ext_ior": 1.33}, albedo=0.8, sun=True))
    assert said and "'glass'" in said[0], said
    thin = _in_glass({"type": "thindielectric", "int_ior": 1.33, "ext_ior": 1.33}, albedo=0.8, sun=True)
    said = _warned(thin)
    assert not said, said
    # single scattering, as raycast (review319: 64 samples a pixel, not 256; the fault was the warning)
    a = _render(thin, {"type": "volpath", "max_depth": 2}, VOLPATH_SPP_FEW, seed=11)
    b = _render(thin, {"type": "volpath", "max_depth": 2}, VOLPATH_SPP_FEW, seed=12)
    se = float(np.sqrt(np.mean((a - b) ** 2) / (4 * a.size)))
    rc = _raycast(thin)
    assert abs(rc.mean() - 0.5 * (a + b).mean()) < 5 * se + 0.001, (rc.mean(), 0.5 * (a + b).mean(), se)
    said = _warned(_in_glass({"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}))
    assert said and "'glass'" in said[0], said


def _warned(d):
    """The "not drawn" warnings of raycast's render of ``d``, each counted (the same text twice included)."""
    import warnings

    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        _raycast(d)
    return [str(w.message) for w in got if "not drawn" in str(w.message)]


@pytest.mark.parametrize("case, chord", [("the cube alone", 2.0), ("a hollow sphere in it (exterior)", 1.0),
                                         ("a hollow sphere in it (flip_normals)", 1.0),
                                         ("the capped cylinder instead", 1.6)])
def test_the_null_collision_estimate_leaves_hollows_and_follows_the_caps(case, chord):
    """volpath's expected null collisions on the centre ray (``rcq.analysis.collisions``, which review107 made
    follow the medium's pieces): a grid that is 0 but in one corner voxel (majorant 0.01, the scale), so that
    along the centre ray, far from that corner, sigma_t = 0, T = 1 and N_null = majorant x the length in the
    medium: 0.02 through the cube [-1, 1]^3, 0.01 where a hollow sphere of radius 0.5 (written with
    ``exterior``, or by inward normals) takes out its diameter (volpath samples no medium there), 0.016 along
    the axis of the capped cylinder (z from -0.8 to 0.8). The hollows were feared ignored (over-counted at
    0.02): measured 0.0100 on main already (the walk of review102 follows them); kept here as a guard. The
    capped cylinder was refused; now 0.0160."""
    from rcq.analysis.collisions import expected_null_collisions
    from rcq.volume.grid import find_grids

    data = np.zeros((12, 12, 12, 1), np.float32)
    data[0, 0, 0, 0] = 1.0
    med = {"type": "heterogeneous", "albedo": 0.0, "scale": 0.01,
           "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data), "to_world": UNIT_BOX}}
    cube = {"cube": {"type": "cube", "bsdf": NULL, "interior": _ref("ma")}}
    hollow = {"type": "sphere", "radius": 0.5, "bsdf": NULL}
    shapes = {"the cube alone": cube,
              "a hollow sphere in it (exterior)": dict(cube, hole=dict(hollow, exterior=_ref("ma"))),
              "a hollow sphere in it (flip_normals)": dict(cube, hole=dict(hollow, flip_normals=True,
                                                                           interior=_ref("ma")))}
    if case == "the capped cylinder instead":
        d = _capped()
        d["ma"] = med
        d["sensor"]["to_world"] = T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
    else:
        d = _scene({"ma": med, **shapes[case]}, cam=(0, 0, 5))
    d["sensor"]["film"].update(width=1, height=1)
    scene = mi.load_dict(dict(d, integrator={"type": "volpath"}))
    n = expected_null_collisions(scene, find_grids(scene))
    assert n.shape == (1, 1) and abs(n[0, 0] - 0.01 * chord) < 2e-5, (n, 0.01 * chord)


def _box_of_rectangles(leave_out=()):
    """Six ``rectangle`` shapes holding 'ma', the faces of the cube [-0.8, 0.8]^3, each facing out (a rectangle
    faces +z in its frame: turned there by its to_world's rotation)."""
    turns = {"front": T(), "back": T().rotate([0, 1, 0], 180), "right": T().rotate([0, 1, 0], 90),
             "left": T().rotate([0, 1, 0], -90), "top": T().rotate([1, 0, 0], -90),
             "bottom": T().rotate([1, 0, 0], 90)}
    return {f"side_{k}": {"type": "rectangle", "to_world": r @ T().translate([0, 0, 0.8]).scale(0.8), "bsdf": NULL,
                          "interior": _ref("ma")} for k, r in turns.items() if k not in leave_out}


def _hemispheres(tmp_path, keep=("upper", "lower")):
    """An icosphere of radius 0.9 (320 faces, wound counter-clockwise seen from outside) cut at z = 0 into two
    obj meshes along its edges (each face to the half its centroid lies in), each holding 'ma'."""
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_review102 import _icosphere, _obj

    v, f = _icosphere()
    upper = v[f].mean(axis=1)[:, 2] > 0
    return {f"half_{k}": {"type": "obj", "bsdf": NULL, "interior": _ref("ma"),
                          "filename": _obj(tmp_path / f"{k}.obj", v, f[upper if k == "upper" else ~upper])}
            for k in keep}


# slow tier (session 35): the fault (a merged mesh's invalid bbox bounding a homogeneous medium) is kept in
# [six rectangles, homogeneous]; the heterogeneous cases agreed before too; merged obj pieces are kept
# (refused with a hole) in ::test_open_pieces_that_leave_a_hole_stay_refused
@pytest.mark.parametrize("how", [pytest.param("six rectangles", marks=pytest.mark.slow),
                                 pytest.param("two hemisphere meshes", marks=pytest.mark.slow),
                                 "six rectangles, homogeneous"])
def test_open_meshes_and_rectangles_that_close_together_render_as_volpath_does(how, tmp_path):
    """A user bounds the medium by open pieces that together close: the six faces of a box as ``rectangle``
    shapes, or a sphere mesh exported as two halves, each holding the medium. Mitsuba 3.9.1 merges shapes of
    the same BSDF and media into one mesh when it loads the scene (a "merge" shape of class Mesh, id ''), so
    the pieces reach raycast as one closed mesh, and volpath renders the union. With a heterogeneous medium
    raycast agreed already (0.9100 against 0.9094 for the box); with a homogeneous one (sigma_t 0.8) it rendered
    1.0, the medium gone, against volpath's 0.8501, silently: the merged mesh's ``bbox()`` is invalid, and rcq
    bounds a homogeneous medium by its shapes' box (NaN bounds, with NumPy's "invalid value" warnings). Now the
    box of an invalid-bbox mesh is its vertices' box: 0.8504 against 0.8501 (standard error 0.0006)."""
    shapes = _box_of_rectangles() if how.startswith("six") else _hemispheres(tmp_path)
    medium = {"type": "homogeneous", "sigma_t": 0.8, "albedo": 0.0} if how.endswith("homogeneous") else _medium()
    d = _scene({"ma": medium, **shapes}, cam=(1, 3, 4))
    vp, se = _volpath(d)
    assert 0.5 < vp.mean() < 0.99 and (vp < 0.01).sum() == 0, (vp.mean(), (vp < 0.01).sum())  # seen, none black
    rc = _raycast(d)
    assert abs(rc.mean() - vp.mean()) < 5 * se + 0.001, (rc.mean(), vp.mean(), se)


@pytest.mark.parametrize("how", ["five rectangles", "one hemisphere mesh"])
def test_open_pieces_that_leave_a_hole_stay_refused(how, tmp_path):
    """The same pieces with a hole (a box face left out, one hemisphere alone): Mitsuba's merged mesh is open,
    and refused as such, the count of its open edges named (a guard: so on main as well)."""
    shapes = _box_of_rectangles(leave_out=("top",)) if how == "five rectangles" else \
        _hemispheres(tmp_path, keep=("upper",))
    msg = _refusal(_scene({"ma": _medium(), **shapes}))
    assert "is not closed" in msg and "edges lie in one face only" in msg, msg


def test_compare_sees_an_absorbing_medium_through_an_index_matched_dielectric(tmp_path, monkeypatch):
    """A user runs ``rcq compare`` (``run_compare``) on the bundled ``absorb.xml`` with the medium's cube inside
    a sphere of radius 2.5 whose ``dielectric`` has ``int_ior = ext_ior = 1.33`` (the tank of water in water).
    volpath's camera rays cross it unchanged (eta 1), and raycast renders the medium. compare's walks stopped
    at the sphere as at a floor: "compare: the camera sees no medium: none of the 8x8 film's pixels' rays meet
    a shape with an interior medium (before any other surface)", an OptionError, where the medium fills the
    view. Now the camera rays' walks go through it (the shadow rays' still stop, as volpath's): the agreement
    runs on 63 of the 64 pixels, passes, and names no shape as undrawn."""
    import pathlib

    import rcq.scenes
    from rcq.analysis import compare, sweep

    # (session 35: compare's timed rows by one warm render each, not sweep.more_warm's 3 or more: the agreement and
    # the shapes undrawn are checked here, not the times)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    # (session 35: compare's two charts, t_image.png and speed_vs_error.png, not drawn: matplotlib's 4.1 of its
    # 6.5 s in test_review41, measured; its report's numbers are checked here)
    from rcq.analysis import plots

    monkeypatch.setattr(plots, "t_image_plot", lambda *a, **k: None)
    monkeypatch.setattr(plots, "speed_vs_error_plot", lambda *a, **k: None)

    src = pathlib.Path(rcq.scenes.path("absorb.xml"))
    xml = src.read_text().replace('value="data/absorb.vol"', f'value="{src.parent / "data" / "absorb.vol"}"')
    assert xml.count("</scene>") == 1 and str(src.parent / "data" / "absorb.vol") in xml
    xml = xml.replace("</scene>", '<shape type="sphere" id="glass"><float name="radius" value="2.5"/>'
                      '<bsdf type="dielectric"><float name="int_ior" value="1.33"/>'
                      '<float name="ext_ior" value="1.33"/></bsdf></shape></scene>')
    scene = tmp_path / "glass.xml"
    scene.write_text(xml)
    # (session 37: res 4, was 8, for the default run's time, 2.0 s cold: the walks through the sphere are every
    # pixel's; more than 3/4 of the pixels, as at 8: 63 of 64 there)
    r = compare.run_compare(str(scene), str(tmp_path / "out"), res=4, quick=True, progress=lambda *a, **k: None)
    assert r["agreement"]["passed"] and r["agreement"]["pixels"] > 12, r["agreement"]
    assert "undrawn_shapes" not in r, r.get("undrawn_shapes")
