r"""review303: with ``hide_emitters=true`` raycast's camera rays passed an area lamp inside a medium and marched the fog
behind it, where volpath stops at the lamp.

What a user did (session 30's finding): a small area light (a ``rectangle`` with an ``area`` emitter) inside a ball
of fog (a ``homogeneous`` or ``heterogeneous`` medium), rendered with ``<boolean name="hide_emitters"
value="true"/>``. What went wrong: review296's pass of hidden lamps (:data:`rcq.march.surfaces.SKIP_HIDDEN_EMITTERS`)
let the camera rays through the lamp, so raycast showed the fog behind it (a lamp at a fog ball's centre, nothing
behind it, the centre 4 x 4 pixels: alpha 0.841, RGB 0.0933) where volpath shows the lamp's unlit face in front of it
(alpha 1.0, RGB 0.0869; raycast stopping there: 1.0 and 0.0848). Mitsuba 3.9.1's volpath skips a hidden lamp only
where the camera ray meets it outside every medium (its skip's mask needs ``intersect``, false for a ray that found
its surface in the medium branch: the line-by-line reading is in :data:`rcq.march.surfaces.LAMPS_IN_MEDIA_STOP`'s
comment). After the fix raycast stops at a lamp met inside a medium, in physical mode (TF modes pass every lamp).

Derivation of the analytic pixel (:func:`test_lamp_in_fog_analytic`): a radiancemeter at (0, 0, 5) looking down -z;
a ball of radius 1 at the origin holding a homogeneous medium of sigma_t 1 and albedo 0 (no in-scattering: the
pixel is the lamp's reflected light alone); the lamp a 0.8 x 0.8 rectangle at z = 0 facing +z, with a diffuse BSDF
of reflectance rho = 0.5 (its emitter's ``sampling_weight`` 1e-6, so that the surface's one emitter sample takes the
point light with probability 1 - 1e-6); a point light of intensity I = 5 at (0, 0, 3). The camera ray meets the
lamp at the origin after d = 1 of fog (z from 1 to 0): T_cam = exp(-1). There the light comes from +z at r = 3,
cos = 1, through 1 of fog: T_light = exp(-1). A diffuse surface's radiance is rho / pi * I cos / r^2 * T_light, so
the pixel is rho I / (9 pi) exp(-2) = 0.0119663 (raycast 0.0119695: 2.7e-4 relative, Mitsuba's spawn offsets of
about 9e-5 on the shadow ray's length and on its fog's, within the 1e-3 asserted), A = 1. Before: the lamp passed,
the ray marches the ball's whole chord (2) with nothing behind: RGB 0, A = 1 - exp(-2) = 0.865 in expectation
(stochastic, the alpha mask: 0.9375 at 16 samples). volpath (4096 spp) 0.01155, within its noise (~2 %).
"""

import numpy as np
import pytest

import rcq

rcq.set_variant()
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

from rcq.march import surfaces  # noqa: E402

T4 = mi.ScalarTransform4f
# (review272's dark-scene check warns that an absorbing medium under a point light sends no light, though the
# rectangle drawn here is lit: left as it is, its warning not this test's subject)
pytestmark = pytest.mark.filterwarnings("ignore:raycast. every pixel's colour is 0")


@pytest.fixture
def stop(monkeypatch):
    def set_(on):
        monkeypatch.setattr(surfaces, "LAMPS_IN_MEDIA_STOP", on)
    return set_


def _meter_scene(integ="raycast", lamp_z=0.0, emits=True):
    lamp = {"type": "rectangle", "to_world": T4().translate([0.0, 0.0, lamp_z]).scale(0.4),
            "bsdf": {"type": "diffuse", "reflectance": 0.5}}
    if emits:
        lamp["emitter"] = {"type": "area", "radiance": 3.0, "sampling_weight": 1e-6}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integ, "hide_emitters": True},
        "sensor": {"type": "radiancemeter", "origin": [0, 0, 5], "direction": [0, 0, -1],
                   "sampler": {"type": "independent", "sample_count": 16},
                   "film": {"type": "hdrfilm", "width": 1, "height": 1, "pixel_format": "rgba",
                            "rfilter": {"type": "box"}}},
        "light": {"type": "point", "position": [0.0, 0.0, 3.0], "intensity": 5.0},
        "ball": {"type": "sphere", "radius": 1.0, "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0}},
        "lamp": lamp})


def test_lamp_in_fog_analytic(stop):
    expected = 0.5 * 5.0 / (9.0 * np.pi) * np.exp(-2.0)  # (the module docstring's derivation)
    px = np.array(mi.render(_meter_scene(), seed=1)).ravel()
    assert np.allclose(px[:3], expected, rtol=1e-3, atol=0.0)
    assert px[3] == 1.0
    stop(False)  # review296's code: the lamp passed, the fog behind it marched, nothing behind: black
    old = np.array(mi.render(_meter_scene(), seed=1)).ravel()
    assert np.all(old[:3] == 0.0) and old[3] < 1.0


def test_volpath_stops_at_the_lamp_in_fog():
    """The derivation's premise on volpath itself: its pixel is the lamp's reflected light (the fog behind the lamp
    would give 0), within 5 of its standard deviations (free-flight sampling of T_cam = exp(-1): a Bernoulli
    estimate, relative std sqrt((1 - p) / (p N)) = 2.0 % at N = 4096 with p = exp(-1) ... the lamp's own light path
    draws a shadow ray's T analytically in a homogeneous medium)."""
    expected = 0.5 * 5.0 / (9.0 * np.pi) * np.exp(-2.0)
    v = np.array(mi.render(_meter_scene("volpath"), seed=1, spp=4096)).ravel()
    p = np.exp(-1.0)
    assert abs(v[0] - expected) < 5 * expected * np.sqrt((1 - p) / (p * 4096))
    assert v[3] == 1.0


def _ball_scene(kind="homogeneous", lamp="inside", emits=True, hide=True, tf=False, tmp_path=None):
    """A fog ball (radius 1, sigma_t 1 or a 16^3 blob, albedo 0) with a diffuse 0.8 x 0.8 rectangle at its centre or
    behind it, lit by a point light, seen by a 24 x 24 perspective camera."""
    if kind == "homogeneous":
        med = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0}
    else:
        z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
        a = np.exp(-((x - 0.1) ** 2 + y ** 2 + (z + 0.05) ** 2) / 0.08).astype(np.float32)
        med = {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
               "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(a[..., None]),
                           "to_world": T4().translate([-1.0, -1.0, -1.0]).scale(2.0)}}
    z = 0.0 if lamp == "inside" else -1.6
    rect = {"type": "rectangle", "to_world": T4().translate([0.0, 0.0, z]).scale(0.4),
            "bsdf": {"type": "diffuse", "reflectance": 0.5}}
    if emits:
        rect["emitter"] = {"type": "area", "radiance": 3.0, "sampling_weight": 1e-6}
    integ = {"type": "raycast", "hide_emitters": hide}
    if tf:
        integ.update(tf="linear", tf_points="0 1 1 1 0; 1 1 1 1 0.5")
    return mi.load_dict({
        "type": "scene", "integrator": integ,
        "sensor": {"type": "perspective", "fov": 35.0,
                   "to_world": T4().look_at(origin=[0.3, 0.4, 4.0], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": 24, "height": 24, "pixel_format": "rgba",
                            "rfilter": {"type": "box"}}},
        "light": {"type": "point", "position": [0.0, 2.0, 3.0], "intensity": 5.0},
        "ball": {"type": "sphere", "radius": 1.0, "bsdf": {"type": "null"}, "interior": med},
        "lamp": rect})


# slow tier (session 36): [heterogeneous]; the default run keeps the hidden lamp in fog as the plain surface in
# [homogeneous] (a heterogeneous fog's walk to a lamp in ::test_only_the_rays_that_meet_a_lamp_walk_same_bits)
@pytest.mark.parametrize("kind", ["homogeneous", pytest.param("heterogeneous", marks=pytest.mark.slow)])
def test_hidden_lamp_in_fog_is_the_plain_surface(stop, kind):
    """Twin: with albedo 0 the lamp's light reaches the image only through what it lights, here nothing (no
    scattering; it lights no other surface): the hidden lamp inside the fog renders as the same rectangle without
    an emitter does (review272's surface search, no walk). Not bit for bit: the walk's distance sums its spawned
    rays' (about 1e-4 off), and the emitter sample's weight is 1 + 1e-6; both within 1e-3 of the largest value.
    Before: the rectangle's pixels show the fog behind it, black and less opaque."""
    img = np.array(mi.render(_ball_scene(kind), seed=2))
    twin = np.array(mi.render(_ball_scene(kind, emits=False), seed=2))
    rect = (twin[..., 0] > 0.0) & (twin[..., 3] == 1.0)  # (the lit rectangle's whole pixels: 0 elsewhere, albedo 0)
    assert rect.sum() >= 40
    assert np.abs(img - twin).max() <= 1e-3 * twin[..., 0].max()
    assert np.all(img[..., 3][rect] == 1.0)
    stop(False)
    old = np.array(mi.render(_ball_scene(kind), seed=2))
    assert np.all(old[..., 0][rect] == 0.0) and old[..., 3][rect].mean() < 0.99


def test_lamp_behind_the_fog_is_passed_as_before(stop):
    """A lamp behind the ball (met outside every medium) is passed as review296 passes it: bit for bit as before,
    its bounding box clear of the ball's, so no walk is built."""
    sc = _ball_scene(lamp="behind")
    assert not surfaces.camera_surfaces(sc, hide_emitters=True).lamps_in_media
    new = np.array(mi.render(sc, seed=3))
    stop(False)
    assert np.array_equal(new, np.array(mi.render(_ball_scene(lamp="behind"), seed=3)))


def _kernels(scene):
    """The rendered image and the operation counts of every kernel one render launches (Dr.Jit's history)."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = np.array(mi.render(scene, seed=4))
        return img, [k.get("operation_count", 0) for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


# slow tier (session 36): [False-True]; the default run keeps the same kernels without hidden lamps in [False-False]
# (physical) and with them in a TF mode in [True-True]
@pytest.mark.parametrize("hide,tf", [(False, False), (True, True), pytest.param(False, True, marks=pytest.mark.slow)])
def test_scenes_without_a_hidden_lamp_in_fog_build_the_same_kernels(stop, hide, tf):
    """Without hidden emitters (physical and TF), and with them in a TF mode (every lamp passed there), the lamp in
    the fog builds the kernels it built before (the same operation counts) and the same image, bit for bit."""
    kind = "heterogeneous" if tf else "homogeneous"  # (a TF reads a grid)
    new, ops = _kernels(_ball_scene(kind, hide=hide, tf=tf))
    stop(False)
    old, ops_old = _kernels(_ball_scene(kind, hide=hide, tf=tf))
    assert ops and ops == ops_old
    assert np.array_equal(new, old)


def test_the_walk_adds_kernel_work_only_where_a_lamp_is_in_fog(stop):
    """The check of the kernel test above: a hidden lamp in the fog in physical mode does change the kernels."""
    _, ops = _kernels(_ball_scene())
    stop(False)
    _, ops_old = _kernels(_ball_scene())
    assert ops != ops_old


# slow tier (session 34): the default run keeps raycast stopping at a lamp inside fog where volpath does, against the
# analytic pixel, in tests/test_review303.py::test_lamp_in_fog_analytic (volpath's own pixel the same in
# ::test_volpath_stops_at_the_lamp_in_fog) and in a blob of fog in ::test_hidden_lamp_in_fog_is_the_plain_surface
@pytest.mark.slow
def test_compare_of_a_lamp_inside_a_blob_of_fog(stop, tmp_path):
    """``rcq.analysis.compare --quick`` (res 16) against volpath of review283's floor under a ball of fog (a 16^3
    Gaussian blob) with a dim lamp (radiance 1e-5: compare's sample bound takes an area light's emitter sample
    at 0.01 from a lamp inside the medium's box, which at radiance 3 leaves its tests no power) at the ball's
    centre, its diffuse face (reflectance 0.5) up to the point light, hide_emitters=true: PASS, max |t| 5.84 (a
    floor pixel's, the value without the lamp); before (every lamp passed) FAIL, max |t| 18.7."""
    from rcq.analysis import compare
    from tests import test_review283 as t

    lamp = ('<shape type="rectangle" id="lamp"><transform name="to_world"><scale value="0.5"/>'
            '<rotate x="1" angle="-90"/></transform><bsdf type="diffuse"><rgb name="reflectance" value="0.5"/>'
            '</bsdf><emitter type="area"><rgb name="radiance" value="1e-5"/></emitter></shape>')
    ball = '<shape type="sphere" id="ball"><bsdf type="null"/><ref id="fog" name="interior"/></shape>'
    x = t._XML.replace('<integrator type="raycast"/>',
                       '<integrator type="raycast"><boolean name="hide_emitters" value="true"/></integrator>')
    p = tmp_path / "lamp.xml"
    p.write_text(x.format(media=t._medium_xml(tmp_path, "fog", "heterogeneous"), shapes=ball + lamp,
                          light=t._LIGHTS["point"]))

    def agreement(name):
        return compare.run_compare(str(p), str(tmp_path / name), res=16, quick=True,
                                   progress=lambda s: None)["agreement"]

    a = agreement("fixed")
    assert a["passed"] and a["max_abs_t"] < 10.0
    stop(False)
    b = agreement("before")
    assert not b["passed"] and b["max_abs_t"] > 12.0


# slow tier (session 35): [homogeneous]; the default run keeps the lamp rays' walk the same bits in [heterogeneous]
@pytest.mark.parametrize("kind", [pytest.param("homogeneous", marks=pytest.mark.slow), "heterogeneous"])
def test_only_the_rays_that_meet_a_lamp_walk_same_bits(monkeypatch, kind):
    """:data:`rcq.march.surfaces.LAMP_RAYS_ONLY` (the walk for the rays that meet a lamp before their surface, a
    search of the lamps alone picking them) against every ray walking: the same image, bit for bit."""
    sc = _ball_scene(kind)
    assert surfaces.camera_surfaces(sc, hide_emitters=True).lamps is not None
    few = np.array(mi.render(sc, seed=5))
    monkeypatch.setattr(surfaces, "LAMP_RAYS_ONLY", False)
    assert np.array_equal(few, np.array(mi.render(_ball_scene(kind), seed=5)))


def _room_scene(emits=True):
    """The camera inside a room of fog (a sphere of radius 10 around everything, the sensor's medium its interior:
    homogeneous, sigma_t 0.3, albedo 0), a diffuse rectangle 3 in front of it, lit by a point light."""
    fog = mi.load_dict({"type": "homogeneous", "sigma_t": 0.3, "albedo": 0.0})
    rect = {"type": "rectangle", "to_world": T4().scale(0.5), "bsdf": {"type": "diffuse", "reflectance": 0.5}}
    if emits:
        rect["emitter"] = {"type": "area", "radiance": 3.0, "sampling_weight": 1e-6}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "hide_emitters": True},
        "sensor": {"type": "perspective", "fov": 30.0, "medium": fog,
                   "to_world": T4().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "pixel_format": "rgba",
                            "rfilter": {"type": "box"}}},
        "light": {"type": "point", "position": [0.0, 1.0, 2.0], "intensity": 5.0},
        "room": {"type": "sphere", "radius": 10.0, "bsdf": {"type": "null"}, "interior": fog},
        "lamp": rect})


def test_camera_inside_the_fog_stops_at_the_lamp(stop):
    """The camera's own medium (the walk's start, not -1): the lamp in front of it is met inside the fog and stops
    the rays, as the same rectangle without an emitter does (within 1e-3, the test above's twin); before, passed:
    the room's fog behind it, black (albedo 0)."""
    img = np.array(mi.render(_room_scene(), seed=6))
    twin = np.array(mi.render(_room_scene(emits=False), seed=6))
    rect = (twin[..., 0] > 0.0) & (twin[..., 3] == 1.0)
    assert rect.sum() >= 20
    assert np.abs(img - twin).max() <= 1e-3 * twin[..., 0].max()
    stop(False)
    old = np.array(mi.render(_room_scene(), seed=6))
    assert np.all(old[..., 0][rect] == 0.0)
