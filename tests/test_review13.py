r"""A user's review with Mitsuba scenes written the way other people write them (a medium's shape mirrored,
media and emitters with the properties Mitsuba's own plugins take, shapes in instances), switched to
``raycast`` and checked against ``volpath``. Each test's docstring says what the user did, what happened
before and what happens now."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
UNIT_BOX = T().translate([-1, -1, -1]).scale(2)  # the gridvolume's unit cube onto [-1, 1]^3


def _blob(n=12):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08).astype(np.float32)


def _medium(data, scale=2.0, albedo=0.0, vol_to_world=UNIT_BOX, **kw):
    return {"type": "heterogeneous", "albedo": albedo, "scale": scale, **kw,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.asarray(data, np.float32)[..., None]),
                        "to_world": vol_to_world}}


def _scene(shapes, res=16, sky=1.0, **extra):
    """A perspective camera on +z looking at the origin, a constant sky, ``shapes`` and ``extra``."""
    d = {"type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 4},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": sky}}}
    d.update(shapes)
    d.update(extra)
    return d


def _render(d, integrator, spp, seed=1):
    d = dict(d, integrator=integrator)
    return np.array(mi.render(mi.load_dict(d), spp=spp, seed=seed))


def _refusal(fn) -> str:
    """``"ErrorClass: message"`` of the innermost error ``fn`` raises (mi.render wraps an integrator's)."""
    with pytest.raises(Exception) as info:
        fn()
    e = info.value
    while e.__cause__ is not None:
        e = e.__cause__
    return f"{type(e).__name__}: {e}"


def test_a_medium_without_emitter_sampling_scatters_no_delta_light():
    """A user copies a volpath scene whose medium has ``sample_emitters=false`` (Mitsuba's medium property:
    no next-event estimation at a scattering event, the phase function alone picks the next direction) lit
    by a sun (``directional``, irradiance 3) and a sky of 0.2; albedo 0.6. volpath then never finds the sun
    from inside the medium (a delta light is hit with probability 0), so the medium scatters the sky's light
    only: image mean 0.1907 (single scattering, ``max_depth=2``, 1024 spp, 16x16; the test renders 256). raycast
    ignored the property and scattered the sun as with ``sample_emitters=true``: 0.1996 (the sun's share, 0.0089,
    added). Now a medium without emitter sampling scatters the environment alone: 0.1908; with ``true`` both still
    agree with the sun in (0.1996 and 0.1995)."""
    means = {}
    for sample_emitters in (True, False):
        d = _scene({"cube": {"type": "cube", "bsdf": {"type": "null"},
                             "interior": _medium(_blob(), albedo=0.6, sample_emitters=sample_emitters)}},
                   sky=0.2, sun={"type": "directional", "direction": [0.3, -0.5, -1], "irradiance": 3.0})
        rc = _render(d, {"type": "raycast", "samples_per_voxel": 4}, spp=16)
        # (session 35: 256 samples a pixel, not 1024: volpath's image mean over seeds 0 to 3 spread 1.5e-4 about
        # its mean, measured, raycast 2.1e-4 and 2.8e-4 from the farthest; the bound 0.1 x the sun's 0.0089 is
        # some 5 of that spread above the 1e-4 they differ by at 1024; 0.5 s a render in place of 1 s)
        vp = _render(d, {"type": "volpath", "max_depth": 2}, spp=256)
        means[sample_emitters] = rc.mean(), vp.mean()
    sun = means[True][1] - means[False][1]
    assert sun > 0.005, means  # the sun's share is what the property takes away
    for rc, vp in means.values():
        assert abs(rc - vp) < 0.1 * sun, means


def _box_obj(path, half, clockwise=False, bottomless=False):
    """A closed box mesh [-half, half]^3 as an OBJ, its faces wound counter-clockwise seen from outside
    (normals outwards, as Mitsuba expects) or, ``clockwise``, the other way round; ``bottomless``: without
    its two triangles at z = -half (an open mesh)."""
    lo, hi = -half, half
    v = [(x, y, z) for z in (lo, hi) for y in (lo, hi) for x in (lo, hi)]
    v = [v[0], v[1], v[3], v[2], v[4], v[5], v[7], v[6]]
    faces = [(1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6),
             (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8)]
    if bottomless:
        faces = faces[2:]
    with open(path, "w") as f:
        f.writelines("v %g %g %g\n" % p for p in v)
        f.writelines("f %d %d %d\n" % (t[::-1] if clockwise else t) for t in faces)
    return str(path)


# slow tier (session 35): [cube flip_normals]; the default run keeps the cube's mesh turned inside out (by a
# mirror: its winding turned, as flip_normals turns it) refused and fixed in [cube mirrored]
@pytest.mark.parametrize("how", ["cube mirrored", "sphere mirrored", pytest.param("cube flip_normals",
                                                                                  marks=pytest.mark.slow),
                                 "obj wound clockwise"])
def test_a_medium_shape_turned_inside_out_is_refused_by_name(how, tmp_path):
    """A user mirrors the medium's shape (``to_world`` with ``scale(-1, 1, 1)``, to flip a scan left to right),
    sets ``flip_normals=true`` on it, or loads an OBJ exported with clockwise faces. Mitsuba 3.9.1 then has the
    shape's normals pointing inwards (a mirror turns a mesh's winding and the sphere's normals), and volpath,
    taking the interior on the side the normals point away from, puts the medium *outside* the shape: rays
    leaving it carry the medium to infinity and come back black. Measured (16x16, volpath 256 spp): the
    mirrored cube on a 12^3 blob, raycast 0.920 (the medium drawn inside, by the box test) against volpath
    0.528; the mirrored sphere and the flipped cube on a constant grid, 0.960 against 0.752 and 0.787 against
    0.528; the clockwise OBJ box, 0.995 against 0.726 (the walk saw slivers). Now each is refused, a SceneError
    naming the shape and the remedies; the mirror with ``flip_normals=true`` (normals out again) renders
    as volpath does, and so does the counter-clockwise OBJ."""
    shape = {"cube mirrored": {"type": "cube", "to_world": T().scale([-1, 1, 1])},
             "sphere mirrored": {"type": "sphere", "to_world": T().scale([-1, 1, 1])},
             "cube flip_normals": {"type": "cube", "flip_normals": True},
             "obj wound clockwise": {"type": "obj", "filename": _box_obj(tmp_path / "cw.obj", 0.8, True)}}[how]

    def scene_of(shape):
        return _scene({"vol": dict(shape, bsdf={"type": "null"}, interior=_medium(_blob()))})

    said = _refusal(lambda: mi.render(mi.load_dict(scene_of(shape))))
    assert said.startswith("SceneError: ") and "'vol' is inside out" in said and "flip_normals" in said, said
    if how == "obj wound clockwise":
        fixed = {"type": "obj", "filename": _box_obj(tmp_path / "ccw.obj", 0.8, False)}
    else:
        fixed = dict(shape, flip_normals=not shape.get("flip_normals", False))
    rc = _render(scene_of(fixed), {"type": "raycast", "samples_per_voxel": 4}, spp=4)
    vp = _render(scene_of(fixed), {"type": "volpath"}, spp=256)
    assert rc.mean() < 0.95 and abs(rc.mean() - vp.mean()) < 0.01, (rc.mean(), vp.mean())


@pytest.mark.parametrize("beside", [False, True], ids=["only the instanced medium", "beside a shape's medium"])
def test_a_medium_in_an_instanced_shapegroup_is_refused_by_name(beside):
    """A user builds the scene with a ``shapegroup`` holding the medium's cube and an ``instance`` placing
    it (as Mitsuba's instancing tutorial does for repeated geometry). volpath renders the instanced medium
    (its rays meet the group's cube through the instance: image mean 0.921, a 12^3 blob). raycast reads
    the media of the scene's own shapes: with the instanced medium alone it said "the scene has no volume.
    Add a shape (e.g. a 'cube') ...", which the scene has; with another medium's cube beside it, it rendered
    that one alone, silently (0.967 against volpath's 0.935 for the two). Now both are refused, a SceneError
    naming the group's shape and the instance and saying to put the shape in the scene itself."""
    def cube(to_world):
        return {"type": "cube", "to_world": to_world, "bsdf": {"type": "null"},
                "interior": _medium(_blob(), scale=4.0, vol_to_world=to_world @ UNIT_BOX)}

    shapes = {"group": {"type": "shapegroup", "b": cube(T().translate([1.0, 0, 0]).scale(0.6))},
              "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"}}}
    if beside:
        shapes["a"] = cube(T().translate([-1.0, 0, 0]).scale(0.6))
    scene = mi.load_dict(_scene(shapes))
    said = _refusal(lambda: mi.render(scene))
    assert said.startswith("SceneError: ") and "'group.b'" in said and "'copy'" in said \
        and "in the scene itself" in said, said


_HOMOGENEOUS_SPHERE = r"""
import sys
import rcq
rcq.set_variant("llvm_ad_rgb")
import mitsuba as mi
import numpy as np
T = mi.ScalarTransform4f
scene = mi.load_dict({
    "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 4},
    "sensor": {"type": "perspective", "fov": 40,
               "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
    "sun": {"type": "directional", "direction": [0.3, -0.5, -1], "irradiance": 3.0},
    "ball": {"type": "sphere", "bsdf": {"type": "null"},
             "interior": {"type": "homogeneous", "sigma_t": 1.5, "albedo": 0.7}}})
img = np.array(mi.render(scene, spp=4))
print(float(img.mean()), int(np.isfinite(img).all()))
"""


def test_single_scattering_in_a_homogeneous_sphere_finishes(tmp_path):
    """A user renders Mitsuba's most common participating medium, a ``homogeneous`` one (sigma_t 1.5,
    albedo 0.7) in a ``sphere``, lit by a sun, with ``raycast`` (16x16, 4 spp). The render never finished:
    Mitsuba leaves a homogeneous medium's box unbounded (``intersect_aabb``), and a shadow ray from a sample
    that float rounding puts on the far side of the sphere's surface misses it, so its piece inside the
    medium ran to infinity and its march never ended (still running after 12 minutes, killed; at 1, 2 or 3
    spp, other rays, it finished). Now a homogeneous medium is bounded by its shapes' bounding box: the
    render takes 0.4 s, mean 0.0188 (volpath, single scattering at 4096 spp: 0.0200; 0.0187 is raycast's 4
    samples across the one-voxel grid, 0.0200 at 64). Run in a child process, so that the old hang fails
    the test."""
    import subprocess
    import sys

    try:
        # run outside the checkout (cwd): there, the checkout's rcq/ would shadow the installed wheel
        out = subprocess.run([sys.executable, "-c", _HOMOGENEOUS_SPHERE], capture_output=True, text=True,
                             timeout=90, cwd=tmp_path)
    except subprocess.TimeoutExpired:
        pytest.fail("the render of a homogeneous sphere with a sun did not finish in 90 s")
    assert out.returncode == 0, out.stderr[-2000:]
    mean, finite = out.stdout.split()
    assert finite == "1" and 0.015 < float(mean) < 0.022, out.stdout


@pytest.mark.parametrize("how", ["cylinder", "disk", "bottomless obj"])
def test_a_medium_shape_that_is_not_closed_is_refused_by_name(how, tmp_path):
    """A user bounds the medium by a ``cylinder`` (the README listed it among the shapes raycast reads; but
    Mitsuba's cylinder has no caps), a ``disk``, or an OBJ box missing its bottom face. volpath's rays that
    enter the shape and leave its inside through the opening keep the medium (no surface says they left)
    and escape in it, which renders black: measured (16x16, a 12^3 blob, volpath 256 spp) the cylinder seen
    from the side, raycast 0.924 against volpath 0.846; the disk seen obliquely, 0.956 against 0.796; the
    bottomless box seen from above, 0.927 against 0.848 (raycast marched on to the medium's box). Now each
    is refused, a SceneError naming the shape, its class and why it is open, and saying to close it."""
    shape = {"cylinder": {"type": "cylinder", "p0": [0, 0, -1], "p1": [0, 0, 1], "radius": 0.9},
             "disk": {"type": "disk"},
             "bottomless obj": {"type": "obj", "filename": _box_obj(tmp_path / "open.obj", 0.8, bottomless=True)}}[how]
    d = _scene({"vol": dict(shape, bsdf={"type": "null"}, interior=_medium(_blob()))})
    said = _refusal(lambda: mi.render(mi.load_dict(d)))
    assert said.startswith("SceneError: ") and "'vol'" in said and "is not closed" in said, said
    assert ("4 of its edges lie in one face only" if how == "bottomless obj" else "Mitsuba's" if how == "cylinder"
            else "bounds no inside") in said, said


def test_a_mono_variant_scatters_the_sky_and_composites_back_to_front():
    """A user renders in ``llvm_ad_mono`` (which raycast's refusal in spectral variants recommends): a
    medium of albedo 0.6 under a constant sky of 0.5 (physical single scattering), and a window TF composited
    ``back_to_front``. Both failed in ``mi.render`` with "TypeError: mitsuba.Color3f.__setitem__(): could not
    initialize element with a value of type 'mitsuba.Color1f'": the conversion of the variant's spectrum to
    grey took a ``Color1f`` for its channel (the test ``size_v != 1`` chose the wrong branch). Now the sky's
    scattering renders as volpath's (mean 0.4767 against 0.4767, single scattering, 1024 spp) and back to
    front gives front to back's image (to 1.2e-7)."""
    import rcq

    try:
        rcq.set_variant("llvm_ad_mono")
        d = _scene({"cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": _medium(_blob(), albedo=0.6)}})
        d["sky"] = {"type": "constant", "radiance": 0.5}
        rc = _render(d, {"type": "raycast", "samples_per_voxel": 4}, spp=16)
        vp = _render(d, {"type": "volpath", "max_depth": 2}, spp=1024)
        assert rc.shape[-1] == 1 and abs(rc.mean() - vp.mean()) < 0.005, (rc.mean(), vp.mean())
        d["cube"]["interior"] = _medium(_blob())
        tf = {"type": "raycast", "tf": "window", "tf_lo": 0.3, "tf_hi": 1.0, "tf_alpha": 0.3}
        ftb = _render(d, tf, spp=1)
        btf = _render(d, dict(tf, compositing="back_to_front"), spp=1)
        assert ftb.max() > 0.3 and np.abs(ftb - btf).max() < 1e-5
    finally:
        rcq.set_variant("llvm_ad_rgb")


def _shaded_scene(sensor, extra=None):
    d = _scene({"cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": _medium(_blob())}},
               sun={"type": "directional", "direction": [0.3, -0.5, -1], "irradiance": 3.0}, **(extra or {}))
    if sensor is None:
        del d["sensor"]
    else:
        d["sensor"] = sensor
    return d


_ONE_PIXEL = {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}}
_LOOK = T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
_SENSORS = {
    "batch": {"type": "batch", "a": {"type": "perspective", "fov": 40, "to_world": _LOOK},
              "b": {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=[5, 0, 0], target=[0, 0, 0],
                                                                              up=[0, 1, 0])},
              "film": {"type": "hdrfilm", "width": 32, "height": 16, "rfilter": {"type": "box"}}},
    "radiancemeter": {"type": "radiancemeter", "origin": [0.1, 0, 5], "direction": [0, 0, -1], "film": _ONE_PIXEL},
    "irradiancemeter": None,  # on a rectangle facing the volume
}


@pytest.mark.parametrize("order", ["post", "pre"])
@pytest.mark.parametrize("kind", list(_SENSORS))
def test_phong_shading_with_a_batch_or_a_meter_sensor(kind, order):
    """A user shades a TF scene (``shading="phong"``, a sun) seen by a ``batch`` sensor (two cameras side by
    side on one film, as Mitsuba's multi-view examples do), a ``radiancemeter`` or an ``irradiancemeter`` on
    a rectangle. ``mi.render`` failed with a bare ``KeyError: 'to_world'``: the shading's view direction was
    read from the first sensor's traversed ``to_world``, which these sensors do not traverse, even for
    ``order="post"``, which shades each sample for its own ray and needs no view. Now ``post`` renders with
    every sensor; ``pre`` takes a radiancemeter's direction (``world_transform()``) and refuses a batch or an
    irradiancemeter (no one view direction) by name, saying to use ``order="post"``."""
    tf = {"type": "raycast", "tf": "window", "tf_lo": 0.3, "tf_hi": 1.0, "tf_alpha": 0.3, "shading": "phong",
          "order": order}
    sensor = _SENSORS[kind]
    extra = None
    if sensor is None:
        extra = {"meter": {"type": "rectangle", "to_world": T().translate([0, 0, 3]) @ T().rotate([1, 0, 0], 180)
                           @ T().scale(0.5), "sensor": {"type": "irradiancemeter", "film": _ONE_PIXEL}}}
    scene = mi.load_dict(dict(_shaded_scene(sensor, extra), integrator=tf))
    if order == "pre" and kind != "radiancemeter":
        said = _refusal(lambda: mi.render(scene, spp=4))
        assert said.startswith("SceneError: ") and "order='post'" in said \
            and ("BatchSensor" if kind == "batch" else "IrradianceMeter") in said, said
        return
    img = np.array(mi.render(scene, spp=4))
    assert np.isfinite(img).all() and img.max() > 0.05, img.max()


@pytest.mark.parametrize("medium", ["homogeneous sphere", "1x6x6 grid"])
@pytest.mark.parametrize("mode", ["physical", "TF"])
def test_error_target_on_a_grid_with_a_one_voxel_axis(medium, mode):
    """A user asks for ``error_target=0.01`` (the adaptive step) on a ``homogeneous`` medium in a sphere
    (rcq reads it as a one-voxel grid) or on a 1x6x6 grid (a single slice). ``mi.render`` failed with
    numpy's "ValueError: can't extend empty axis 2 using modes other than 'constant' or 'empty'": the
    derivative bounds padded the forward differences along an axis of one voxel, which has none. Now such an
    axis's differences are 0 (the lookup is constant along it) and the image lies within the target of the
    uniform f = 64 image (measured: at most 3.1e-5 apart on these)."""
    rng = np.random.default_rng(5)
    interior = ({"type": "homogeneous", "sigma_t": 0.6, "albedo": 0.0} if medium == "homogeneous sphere"
                else _medium(rng.uniform(0.0, 1.0, (1, 6, 6)), scale=1.5))
    shape = "sphere" if medium == "homogeneous sphere" else "cube"
    d = _scene({"vol": {"type": shape, "bsdf": {"type": "null"}, "interior": interior}}, sky=0.5)
    tf = {} if mode == "physical" else {"tf": "window", "tf_lo": 0.3, "tf_hi": 1.0, "tf_alpha": 0.3}
    adaptive = _render(d, {"type": "raycast", "error_target": 0.01, "jitter": False, **tf}, spp=1)
    uniform = _render(d, {"type": "raycast", "samples_per_voxel": 64, "jitter": False, **tf}, spp=1)
    assert np.abs(uniform - 0.5).max() > 0.05 and np.abs(adaptive - uniform).max() < 0.01


def test_a_scattering_homogeneous_medium_at_few_samples_is_warned_of():
    """A user renders a homogeneous sphere (sigma_t 1.5, albedo 0.7, radius 1) under a sun with raycast's
    defaults. rcq reads a homogeneous medium as one voxel, its shape's box, so ``samples_per_voxel=2`` puts 2
    samples across the whole sphere: absorption is exact at any step (constant extinction), but single
    scattering is a quadrature of the in-scattered light, and came out 19 % dark against volpath without a
    word (image mean 0.0162 against 0.0200, single scattering at 4096 spp; 0.0187 at f = 4, 0.0199 at 16).
    Now a UserWarning names the medium's shape, the option and the value to set (16), and at 16 the image is
    within 3 % of volpath's (32 spp; the pixels' own noise); absorption only (albedo 0) is not warned of.

    Since review277 (``CONSTANT_MEDIUM_RATE``) a constant medium left at the default rate is marched at the rate
    the warning recommends: the defaults render it within 3 % too, without a warning, and the warning is given
    where the user sets the low rate themselves (``samples_per_voxel=2``: the image before)."""
    def ball(albedo):
        return _scene({"ball": {"type": "sphere", "bsdf": {"type": "null"},
                                "interior": {"type": "homogeneous", "sigma_t": 1.5, "albedo": albedo}}},
                      sky=0.0, sun={"type": "directional", "direction": [0.3, -0.5, -1], "irradiance": 3.0})

    with pytest.warns(UserWarning, match="homogeneous medium of 'ball' scatters.*samples_per_voxel to 16"):
        dark = _render(ball(0.7), {"type": "raycast", "samples_per_voxel": 2}, spp=32)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # neither at 16, nor at the defaults (review277), nor without scattering
        fine = _render(ball(0.7), {"type": "raycast", "samples_per_voxel": 16}, spp=32)
        default = _render(ball(0.7), {"type": "raycast"}, spp=32)
        # (review261: the absorbing ball under a sky of radiance 0 and a sun is black, and raycast says so)
        warnings.filterwarnings("ignore", message=r"raycast: every pixel's colour is 0 .* radiance is 0")
        _render(ball(0.0), {"type": "raycast"}, spp=1)
    vp = _render(ball(0.7), {"type": "volpath", "max_depth": 2}, spp=2048)
    assert dark.mean() < 0.9 * vp.mean() and abs(fine.mean() / vp.mean() - 1.0) < 0.03, \
        (dark.mean(), fine.mean(), vp.mean())
    assert abs(default.mean() / vp.mean() - 1.0) < 0.03, (default.mean(), vp.mean())


def _uv_sphere_obj(path, radius=0.9, nu=16, nv=8):
    """A UV sphere as exporters write it: the seam's and the poles' vertices repeated (one per UV), their
    positions equal up to rounding (0.9 sin(2 pi) = -2e-16 where the first column has 0)."""
    verts = [(radius * np.sin(np.pi * j / nv) * np.cos(2 * np.pi * i / nu),
              radius * np.sin(np.pi * j / nv) * np.sin(2 * np.pi * i / nu), radius * np.cos(np.pi * j / nv))
             for j in range(nv + 1) for i in range(nu + 1)]
    faces = []
    for j in range(nv):
        for i in range(nu):
            a, b = j * (nu + 1) + i + 1, j * (nu + 1) + i + 2
            c, d = b + nu + 1, a + nu + 1
            faces += ([(a, d, b)] if j > 0 else []) + ([(b, d, c)] if j < nv - 1 else [])
    with open(path, "w") as f:
        f.writelines("v %.9g %.9g %.9g\n" % v for v in verts)
        f.writelines(f"vt {k / len(verts):g} 0\n" for k in range(len(verts)))
        f.writelines("f %d/%d %d/%d %d/%d\n" % (a, a, b, b, c, c) for a, b, c in faces)
    return str(path)


def test_a_closed_mesh_with_repeated_seam_vertices_is_not_refused(tmp_path):
    """A user's medium in a UV sphere exported as an OBJ with texture coordinates: the seam's and the poles'
    vertices are repeated, at positions equal up to rounding (-2e-16 for 0). The closedness check of this
    review (vertices welded by exact position) counted 46 edges in one face only and refused the closed
    mesh as open. Now vertices are welded to 1e-6 of the mesh's size: it renders as volpath does (image mean
    0.9319 against 0.9315)."""
    d = _scene({"vol": {"type": "obj", "filename": _uv_sphere_obj(tmp_path / "uv.obj"), "bsdf": {"type": "null"},
                        "interior": _medium(_blob())}})
    rc = _render(d, {"type": "raycast", "samples_per_voxel": 4}, spp=4)
    vp = _render(d, {"type": "volpath"}, spp=256)
    assert rc.mean() < 0.95 and abs(rc.mean() - vp.mean()) < 0.01, (rc.mean(), vp.mean())


def test_a_heterogeneous_medium_with_a_constant_sigma_t_is_told_of_homogeneous():
    """A user writes ``heterogeneous`` with ``<float name="sigma_t" value="0.5"/>`` (or a ``constvolume``),
    as Mitsuba lets them. Before: "the medium's 'sigma_t' must be a 'gridvolume'", with no word of the
    medium that takes a constant. Then the refusal said to use a ``homogeneous`` medium with that sigma_t.
    Since review 76 it renders as volpath does (the constvolume's box within the shape:
    tests/test_review76.py)."""
    for sigma in (0.5, {"type": "constvolume", "value": 0.5}):
        scene = {"type": "scene", "integrator": {"type": "raycast"},
                 "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
                            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                       up=[0, 1, 0])},
                 "cube": {"type": "cube", "bsdf": {"type": "null"},
                          "interior": {"type": "heterogeneous", "sigma_t": sigma, "albedo": 0.0}}}
        img = np.array(mi.render(mi.load_dict(scene)))
        assert np.all(np.isfinite(img)), img
