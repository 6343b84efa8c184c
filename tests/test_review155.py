r"""review155: a fresh-eyes review of session 19's merges (float64 piece ends, the medium box's slab test, the
min/max selects, constant-albedo gradients and forward mode's single-scattering tangent, CellBricks, compare's
NOTEs). Each test's docstring says what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.compare import volpath_box_pixels

T = mi.ScalarTransform4f
BOX = T().translate(-1).scale(2.0)
MEDIUM = "object.interior_medium"


def _sigma() -> np.ndarray:
    return (0.5 + np.random.default_rng(1).random((4, 4, 4, 1))).astype(np.float32)


def _unlit_scene(albedo):
    """review143's 8x8 scene of a medium in its grid's box (physical mode), with no emitter at all: nothing
    scatters light into the camera, so the image (the environment's 0 through the medium) does not depend on the
    albedo."""
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "scale": 1.5, "albedo": albedo,
                                "sigma_t": {"type": "gridvolume", "to_world": BOX, "grid": mi.VolumeGrid(_sigma())}}},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0.5, 0.7, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 2}}})


#: a constant albedo (review143's new gradient) and an albedo gridvolume (review126's)
UNLIT_ALBEDOS = {
    "albedo.value.value": 0.6,
    "albedo.data": {"type": "gridvolume", "to_world": BOX,
                    "grid": mi.VolumeGrid(np.full((4, 4, 4, 1), 0.6, np.float32))},
}


@pytest.mark.parametrize("splat_tangent", [True, False])
@pytest.mark.parametrize("key", list(UNLIT_ALBEDOS))
def test_forward_mode_of_an_albedo_nothing_lights_is_zero_not_an_error(key, splat_tangent):
    """A user differentiates the medium's albedo (a constant, ``albedo.value.value``, which review143 made
    differentiable, or an albedo gridvolume's ``albedo.data``) in forward mode, in a scene with no emitter:
    ``dr.enable_grad(params[key])``, ``img = mi.render(scene, params)``, ``dr.set_grad(params[key], 1)``,
    ``dr.forward_to(img)``. raycast warns that "the image does not depend on the albedo, and its gradient is 0",
    and reverse mode gives 0. Before: forward mode raised RuntimeError from raycast's own ``dr.forward_to`` ("the
    argument does not depend on the input variable(s) being differentiated"), with the rays' derivative splatted
    (review143's default) and with the image differentiated (the code before it) alike. Now: the derivative is
    the image of zeros (64 pixels x 3 channels, every one 0.0), as reverse mode's gradient is 0."""
    scene = _unlit_scene(UNLIT_ALBEDOS[key])
    scene.integrator().forward_splat_tangent = splat_tangent
    params = mi.traverse(scene)
    name = f"{MEDIUM}.{key}"
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        dr.enable_grad(params[name])
        params.update()
        img = mi.render(scene, params, spp=2, seed=1)
        dr.set_grad(params[name], 1.0)
        dr.forward_to(img)
        d_img = np.array(dr.grad(img))
        dr.disable_grad(params[name])
        params.update()
        # reverse mode of the same image: gradient 0
        dr.enable_grad(params[name])
        params.update()
        img = mi.render(scene, params, spp=2, seed=1)
        dr.backward(dr.sum(img, axis=None))
        g = np.array(dr.grad(params[name]), dtype=np.float64)
    assert any("does not depend on the albedo" in str(w.message) for w in said)
    assert d_img.shape == (8, 8, 3)
    assert np.all(d_img == 0.0), d_img
    assert np.all(g == 0.0), g


def _far_ortho_scene(S: float, box_to_world, half: float = 1.0):
    """review148's scene moved by S along (1, 1, 1): the ``cube`` [-1, 1]^3 + S holding a heterogeneous medium of
    sigma_t 1.5 (Mitsuba's constvolume, its box ``box_to_world``'s unit cube), albedo 0, a sky of 1, an
    orthographic view along -z of the film [-half, half]^2 + S, 16x16, box filter."""
    s = [S, S, S]
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "orthographic",
                   "to_world": T().translate(s).scale([half, half, 1.0]).look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                                up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant"},
        "box": {"type": "cube", "to_world": T().translate(s), "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "constvolume", "value": 1.5, "to_world": box_to_world}}}})


def test_compare_finds_no_volpath_box_pixels_from_its_own_float32_rounding_far_from_the_origin():
    """A user runs ``rcq compare`` on a scene placed at 1e4 (a scan where its header puts it), seen by an
    orthographic camera along -z (every ray's d.x = d.y = 0, the rays :func:`rcq.analysis.compare.
    volpath_box_pixels` walks): the medium's box [-1, 1] x [-1, 1] x [-0.65, 0.65] (+ 1e4) holds every ray's x and
    y, so Mitsuba's box test is right for all of them and no pixel is volpath's error. review148's probe compared
    Mitsuba's float32 interval with rcq's slab test in float32, in the box's unit frame: the unit coordinate
    ``o z / 1.3 - 1e4 / 1.3`` cancels two numbers of 7.7e3 (float32's ulp there 4.9e-4), so rcq's own interval was
    off by about 1e-3, over the 1e-4 x box size (2e-4) the probe allows. Before: all 256 of 256 pixels were taken
    for volpath's error (compare would leave every medium pixel out and refuse: "every pixel that sees a medium is
    left out of the agreement"); at the origin, 1e3 and 3e4 none. Now rcq's side is the float64 slab test: none at
    every placement."""
    for S in (0.0, 1e3, 1e4, 3e4):
        box = T().translate([S, S, S]).scale([2.0, 2.0, 1.3]).translate([-0.5, -0.5, -0.5])
        pixels, found = volpath_box_pixels(_far_ortho_scene(S, box, half=0.9))
        assert int(pixels.sum()) == 0 and found == [], (S, int(pixels.sum()), found)


def test_compare_still_finds_volpaths_box_pixels_far_from_the_origin():
    """The same probe on review148's own case moved to 1e3 and 1e4: the constvolume's box [0, 1]^3 (+ S; its z side
    0.65 too) in the cube [-1, 1]^3 (+ S), where Mitsuba's box test is wrong for the rays in the box's x slab and
    outside its y slab. The pixels found are those found at the origin (81 of 256: the 8x8 quarter and its margin,
    tests/test_review148.py), before and after the fix: rcq's float64 side loses none of them."""
    at_origin, _ = volpath_box_pixels(_far_ortho_scene(0.0, T()))
    assert int(at_origin.sum()) == 81
    for S in (1e3, 1e4):
        for z in (1.0, 0.65):
            pixels, found = volpath_box_pixels(_far_ortho_scene(S, T().translate([S, S, S]).scale([1.0, 1.0, z])))
            assert np.array_equal(pixels, at_origin), (S, z, int(pixels.sum()))
            assert [f["axis"] for f in found] == ["z"]


def _capped_tube_scene(s: float, radius: float = 0.6, half: float = 0.7):
    """review146's far scene (the grid of blobs translated by s DIRECTION, the camera with it, the demo's TF) with
    its medium in a tube turned about (1, 2, 3) by 37 degrees: a ``cylinder`` of ``radius`` and length 2 ``half``
    centred on the grid's centre, closed by two ``disk`` caps facing out, all three naming the medium as their
    interior (README: a cylinder with two disk caps is a closed shape)."""
    from tests import test_review146 as r146
    from tests.conftest import grid_scene

    shift = r146.DIRECTION * s
    sensor = {"type": "perspective", "fov": 24.0, "far_clip": 1e5,
              "to_world": T().look_at(origin=(r146.EYE + shift).tolist(), target=shift.tolist(), up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": r146.RES, "height": r146.RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = grid_scene(r146._data(), integrator={"type": "raycast", "tf": "linear", "tf_points": r146.TF,
                                             "samples_per_voxel": 2.0},
                   sensor=sensor, to_world=T().translate(shift.tolist()))
    medium = d["cube"].pop("interior")
    del d["cube"]
    d["fog"] = dict(medium, id="fog")
    axis = (np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)).tolist()
    frame = T().translate(shift.tolist()).rotate(axis, 37.0)
    tube = frame @ T().translate([0.0, 0.0, -half]) @ T().scale([radius, radius, 2.0 * half])
    ref = {"type": "ref", "id": "fog"}
    null = {"type": "null"}
    d["tube"] = {"type": "cylinder", "to_world": tube, "bsdf": null, "interior": ref}
    # the caps: the tube's own frame at z = 0 turned half a turn about x (its normal out, -axis) and at z = 1
    d["cap0"] = {"type": "disk", "to_world": tube @ T().scale([1.0, -1.0, -1.0]), "bsdf": null, "interior": ref}
    d["cap1"] = {"type": "disk", "to_world": tube @ T().translate([0.0, 0.0, 1.0]), "bsdf": null, "interior": ref}
    return mi.load_dict(d)


def _tube_piece(o, d, tube, caps):
    """float64 [t0, t1] of the rays inside the closed tube (t0 > t1: none): inside the wall x^2 + y^2 <= 1 of the
    local frame of the tube's float32 ``to_world`` (its float64 inverse) and behind each cap's plane (its float32
    ``to_world``'s origin and the cross product of its first two columns, which faces out), the three intervals met."""
    inv = np.linalg.inv(tube)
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
    t0, t1 = np.minimum(r1, r2), np.maximum(r1, r2)
    ok = (disc > 0.0) & (A > 0.0)
    for cap in caps:  # n . (o + t d - c) <= 0
        n = np.cross(cap[:3, 0], cap[:3, 1])
        s0, sd = (o - cap[:3, 3]) @ n, d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -s0 / sd
        t0 = np.where(sd < 0.0, np.maximum(t0, t), t0)
        t1 = np.where(sd > 0.0, np.minimum(t1, t), t1)
        ok &= (sd != 0.0) | (s0 <= 0.0)
    return np.where(ok, t0, np.inf), np.where(ok, t1, -np.inf)


# slow tier (session 35): [0.0], [1000.0]; the default run keeps the capped tube against its twin in [10000.0] (the
# largest error before, 1.6e-2, 1e4 times the bound; each hit taken again in float64 at any distance)
@pytest.mark.parametrize("s", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4])
def test_a_capped_cylinder_far_from_the_origin_marches_as_its_twin(s):
    """A user holds a scan's medium in a capped cylinder (a ``cylinder`` and two ``disk`` caps, the closed shape
    the README names) and places it where the scan's header puts it: 1e3 or 1e4 from the origin, the camera with
    it. review146 took each hit of a sphere, a disk or a mesh again in float64 and spawned the walk's next ray 16
    float32 epsilons off it; the cylinder's wall kept Mitsuba's float32 hit and ``spawn_ray``, whose offset moves
    the ray (1 + max|p|) 1500 2^-24 along the normal: 0.089 at 1e3, 0.89 at 1e4 (a radial chord through the axis
    of a tube of radius 0.5 came out 0.91 long at 1e3 and 0.10 at 1e4, the exit wall missed or met early).
    Measured on 12x12 pixel centres against the twin (:func:`_tube_piece`: each float32 ray's chord of the closed
    tube in float64, the wall's interval met with the caps' half-spaces, clipped to the medium's box, marched by
    ``march_ref``): before, 6.1e-5 at the origin, 4.4e-3 at 1e3, 1.6e-2 at 1e4; now the wall's hit is taken again in
    float64 and the next ray spawned as review146's (review152's implementation, merged first; review155's own,
    the root of the local frame's x^2 + y^2 = 1 on the float32 hit's side, gave the same figures): 2.0e-7, 1.7e-7,
    1.5e-7 (bound 1.5e-6, review146's). (A tube of radius 0.6 turned about (1, 2, 3), 80 of 144 rays through it.)"""
    from tests import test_review146 as r146

    scene = _capped_tube_scene(s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mi.render(scene, spp=1)  # the renderer's set-up, as a user's first render does it
    R = scene.integrator().renderer
    assert not R._box_path
    ray = r146._rays(scene)
    C, Tr, _, _ = R.trace(scene, ray)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    o, d = np.broadcast_arrays(o, d)
    frames = {sh.id(): np.array(mi.traverse(sh)["to_world"].matrix, np.float32).reshape(4, 4).astype(np.float64)
              for sh in scene.shapes()}
    t0, t1 = _tube_piece(o, d, frames["tube"], [frames["cap0"], frames["cap1"]])
    shift = r146.DIRECTION * s
    t0, t1 = r146._box_clip(o, d, shift - 1.0, shift + 1.0, np.maximum(t0, 0.0), t1)
    some = t1 > t0
    C_ref, T_ref = np.zeros((o.shape[0], 3)), np.ones(o.shape[0])
    C_ref[some], T_ref[some] = r146.march_ref(R.grid(scene), R.options, o[some] + t0[some, None] * d[some], d[some],
                                              maxt=(t1 - t0)[some])
    err = max(np.abs(np.array(C, np.float64).T - C_ref).max(), np.abs(np.array(Tr, np.float64) - T_ref).max())
    assert some.sum() > 40 and C_ref.max() > 0.5, (int(some.sum()), C_ref.max())
    assert err <= 1.5e-6, err


@pytest.mark.parametrize("s", [1e4, 3e4])
def test_a_capped_cylinder_far_from_the_origin_is_closed(s):
    """A user places a capped cylinder (a ``cylinder`` of radius 0.6 and its two ``disk`` caps, built from the tube's
    own to_world) at 1e4 or 3e4 from the origin and renders it. The caps' to_world, rounded to float32 there (its
    ulp 9.8e-4 at 1e4), puts the far cap's centre 1.7e-4 (1e4) and 1.8e-3 (3e4) off the rim in the tube's frame
    (units of the radius and the length), over the 1e-4 that :func:`rcq.volume.grid.capped_cylinders` allowed.
    Before: SceneError "the medium's shape 'tube' (Cylinder) is not closed (Mitsuba's cylinder has no caps: its rim
    at p1 ... has no disk ...)", however the caps were written. Now the centre is allowed the float32
    rounding of the two to_world's translations as well (review152's rule in :func:`capped_cylinders`,
    which this test, written against review155's own 4-epsilon rule, checks too): the three shapes are one
    closed shape and the scene renders. A cap moved off the rim by a tenth of the radius is still refused,
    naming the rim."""
    from rcq.errors import SceneError
    from rcq.volume.grid import capped_cylinders

    scene = _capped_tube_scene(s)
    shapes = {sh.id(): sh for sh in scene.shapes()}
    assert capped_cylinders(list(shapes.values())) == {sh.ptr for sh in shapes.values()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        img = np.array(mi.render(scene, spp=1))
    assert np.isfinite(img).all() and img.max() > 0.1
    params = mi.traverse(scene)
    moved = np.array(params["cap1.to_world"].matrix, np.float64).reshape(4, 4) @ np.array(T().translate([0.1, 0, 0])
                                                                                      .matrix, np.float64)
    params["cap1.to_world"] = mi.Transform4f(moved.tolist())  # (the disk's frame: its unit is the radius)
    params.update()
    with pytest.raises(SceneError, match=r"not closed .*its rim at p1"):
        capped_cylinders(list(shapes.values()))


def _sunlit_ball(S: float, half: float = 1.3, radius: float = 2.0):
    """A heterogeneous medium whose sigma_t is the constvolume 1 over the box [S - half, S + half]^3 (albedo 0.5),
    in a sphere of ``radius`` about (S, S, S) that reaches beyond the box (the box clips the medium: review146's
    'box clip' case), a sun, physical mode (single scattering: shadow rays through the sphere and the box)."""
    c = [S, S, S]
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "ball": {"type": "sphere", "center": c, "radius": radius, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.5,
                              "sigma_t": {"type": "constvolume", "value": 1.0,
                                          "to_world": T().translate([S - half] * 3).scale(2.0 * half)}}},
        "sun": {"type": "directional", "direction": [0.3, -1.0, -0.5]},
        "sensor": {"type": "perspective", "to_world": T().look_at(origin=[S, S, S + 6], target=c, up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 4, "height": 4}}})


# slow tier (session 36): S = 0 and 1e3 (0.2 s cold each); the default run keeps the shadow rays' float64 box exit
# at 1e4, where the float32 slab test before was furthest off (3.8e-3), in [10000.0]
@pytest.mark.parametrize("S", [pytest.param(0.0, marks=pytest.mark.slow), pytest.param(1e3, marks=pytest.mark.slow),
                               1e4])
def test_a_shadow_ray_leaves_the_medium_box_in_float64(S):
    """A user renders a sunlit medium in a sphere reaching beyond the medium's box (a constvolume's), placed at 1e3
    or 1e4 from the origin (a scan where its header puts it). Each sample's shadow ray (the renderer's own shadow
    march, :func:`rcq.march.scatter.make_shadow` of its grid and shape exit, here from 1975 points inside the ball
    and the box, random directions, where the box ends the ray 0.01 or more before the sphere) has, the medium
    being the constant 1, the transmittance exp(-t_box) exactly (midpoint rule on a constant), t_box the ray's exit
    from the float32 box Mitsuba holds (:func:`rcq.march.extent.medium_aabb`) taken in float64 here. review142 gave
    the box rcq's own slab test in place of Mitsuba's ``intersect_aabb``; the shadow rays took it in float32, in
    the box's unit frame, where ``o / 2.6 - (S - 1.3) / 2.6`` cancels two numbers of the coordinates' size: the
    largest relative error of T 1.2e-6 / 3.9e-4 / 3.8e-3 at 0 / 1e3 / 1e4 (Mitsuba's own test was 2e-7 off).
    Now the float64 slab test, rounded once (review152's shadow frame, merged first; review155's own gave the
    same): 1.7e-7 at each. Bound: the optical depth is a float32 sum of at most
    3.3 / 0.05 = 66 segments, each addition rounded by 2^-24 relative, and T and the segment ends by a few more:
    2^-24 (66 + 8) = 4.4e-6 (passed at the origin before too; failed at 1e3 and 1e4)."""
    from rcq.march.extent import medium_aabb
    from rcq.march.scatter import make_shadow

    scene = _sunlit_ball(S)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mi.render(scene, spp=1)  # the renderer's set-up, as a user's first render does it
    R = scene.integrator().renderer
    shadow = make_shadow(R.grid(scene), 0.05, R.scattering(scene).exit)
    rng = np.random.default_rng(2)
    u = rng.uniform(-1.2, 1.2, (4096, 3))
    x = (S + u[np.linalg.norm(u, axis=1) < 1.9][:2048]).astype(np.float32)
    w = rng.normal(size=x.shape)
    w = (w / np.linalg.norm(w, axis=1)[:, None]).astype(np.float32)
    Tr = np.array(shadow(mi.Point3f(*(mi.Float(x[:, i]) for i in range(3))),
                         mi.Vector3f(*(mi.Float(w[:, i]) for i in range(3))), mi.Float(np.inf)), np.float64)
    x64, w64 = x.astype(np.float64), w.astype(np.float64)
    lo, hi = medium_aabb(scene.shapes()[0].interior_medium())
    with np.errstate(divide="ignore"):
        t_box = np.maximum((lo - x64) / w64, (hi - x64) / w64).min(axis=1)
    oc = x64 - S
    B, C = np.einsum("ij,ij->i", oc, w64), np.einsum("ij,ij->i", oc, oc) - 4.0
    t_ball = -B + np.sqrt(B * B - C)
    clear = t_ball - t_box > 0.01
    assert clear.sum() > 1900
    rel = np.abs(Tr / np.exp(-t_box) - 1.0)[clear]
    assert rel.max() <= 2.0 ** -24 * (66 + 8), (rel.max(), np.median(rel))
