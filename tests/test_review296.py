r"""review296: with ``hide_emitters=true`` raycast's camera rays stopped at an area emitter's shape they saw directly.

What a user did (review295's finding 1): a scene with a small area light (a ``rectangle`` with an ``area``
emitter) in front of a floor and a ball of fog, rendered with ``<boolean name="hide_emitters" value="true"/>``.
What went wrong: review272's first-surface search (``rcq.march.surfaces.camera_surfaces``) kept the lamp among the
surfaces the camera rays stop at, so the lamp's pixels were black (its radiance dropped) where volpath shows what
lies behind it: alpha 1.0 where volpath gives 0 (5 pixels with nothing behind the lamp), 9 pixels off by > 0.01
(raycast 0 against volpath 0.0485), ``rcq compare --quick`` FAIL (max |t| 24.4; PASS 5.8 with hide_emitters=false).

Mitsuba 3.9's ``volpath.cpp``: at ``depth == 0`` with ``m_hide_emitters``, a surface interaction whose shape has an
emitter is replaced by ``Base::skip_area_emitters``' next one (every area emitter along the ray passed); the
medium march of that segment ended at the lamp, and the segment from the lamp to the next surface is not marched
(a lamp outside every medium, as here, leaves nothing out). Its shadow rays (``sample_emitter``) multiply
``eval_null_transmission``, 0 for the lamp's diffuse BSDF: lamps still occlude. After the fix
(:data:`rcq.march.surfaces.SKIP_HIDDEN_EMITTERS`) the camera rays pass the lamps; shadow rays keep them.

Derivation of the exact twin: the lamp is a one-sided rectangle (normal +z) facing the camera at z = 4; everything
it could light lies behind it (z < 2), on its back side, where an area emitter's ``eval`` and
``sample_direction`` are 0 (``area.cpp``: ``dot(ds.d, ds.n) < 0`` required). Moving it along its normal to
z = 6, behind the camera and still facing away from the scene, changes neither its light (0 everywhere in both)
nor the emitter list nor the sampler's draws, and the point light's shadow rays (to (0, 3, 3)) meet it at neither
place. A camera ray that passes the lamp sees exactly what the moved scene shows: the two renders must be equal
bit for bit. volpath agrees (its front and moved renders differ by 2.6e-7 at 256 spp: a spawned ray's offset).
On main the lamp's 100 pixels are 0 with alpha 1 in the front render: 53 of them show the wall in the moved one.
"""

import numpy as np
import pytest

import rcq

rcq.set_variant()
import mitsuba as mi  # noqa: E402

from rcq.march import surfaces  # noqa: E402

T4 = mi.ScalarTransform4f


def _scene(hide, lamp_z=2.0, integ="raycast"):
    d = {"type": "scene", "integrator": {"type": integ, "hide_emitters": hide},
         "sensor": {"type": "perspective", "fov": 40.0,
                    "to_world": T4().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "sampler": {"type": "independent", "sample_count": 4},
                    "film": {"type": "hdrfilm", "width": 24, "height": 24, "pixel_format": "rgba",
                             "rfilter": {"type": "box"}}},
         "ball": {"type": "sphere", "center": [-0.4, 0.0, -0.5], "radius": 0.5, "bsdf": {"type": "null"},
                  "interior": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.5}},
         "light": {"type": "point", "position": [0.0, 3.0, 3.0], "intensity": 5.0},
         "lamp": {"type": "rectangle", "to_world": T4().translate([0.0, 0.0, lamp_z]).scale(0.3),
                  "emitter": {"type": "area", "radiance": 3.0}},
         # the wall's right edge at x = 0: the lamp's left half is seen against it, its right half against nothing
         "wall": {"type": "rectangle", "to_world": T4().translate([-1.5, 0.0, -1.5]).scale(1.5),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}}}
    if integ == "volpath":
        d["integrator"]["max_depth"] = 2
    return mi.load_dict(d)


def _render(hide, lamp_z=2.0):
    return np.array(mi.render(_scene(hide, lamp_z), seed=1))


@pytest.fixture
def skip(monkeypatch):
    def set_(on):
        monkeypatch.setattr(surfaces, "SKIP_HIDDEN_EMITTERS", on)
    return set_


def _lamp_pixels():
    """Where the camera sees the lamp: hide_emitters=false shows its radiance 3 there (> 0.5 over the moved scene)."""
    return np.abs(_render(False)[..., 0] - _render(False, 6.0)[..., 0]) > 0.5


def test_camera_rays_pass_the_hidden_lamp_bit_for_bit(skip):
    lamp = _lamp_pixels()
    assert lamp.sum() >= 50  # (100 at 24 x 24: the lamp's 0.6 wide square at distance 2, fov 40)
    front, moved = _render(True), _render(True, 6.0)
    behind_wall = lamp & (moved[..., 0] > 0.0)
    behind_nothing = lamp & (moved[..., 3] == 0.0)
    assert behind_wall.sum() >= 20 and behind_nothing.sum() >= 20  # (53 and 47)
    assert np.array_equal(front, moved)  # every pixel, the lamp's among them (the module docstring's derivation)
    assert np.all(front[..., 3][behind_nothing] == 0.0)  # (volpath's alpha 0 there: nothing behind the lamp)
    skip(False)  # main's code: the lamp's pixels black and opaque
    old = _render(True)
    assert np.all(old[..., 3][behind_nothing] >= 0.75)  # (1, or 0.75 where 1 of 4 samples misses the lamp)
    # (main drew the lamp's diffuse face lit by the point light, the wall behind it unseen)
    assert np.abs(old[..., :3] - moved[..., :3])[behind_wall].max() > 0.01
    assert not np.array_equal(old, moved)


def test_without_hide_emitters_unchanged_bit_for_bit(skip):
    new = _render(False)
    skip(False)
    assert np.array_equal(new, _render(False))


def test_volpath_agrees_front_and_moved():
    """The derivation's premise, on volpath itself: the lamp passed at depth 0, its light 0 on its back side."""
    v = np.array(mi.render(_scene(True, integ="volpath"), seed=1, spp=64))
    vm = np.array(mi.render(_scene(True, 6.0, integ="volpath"), seed=1, spp=64))
    assert np.abs(v - vm).max() < 1e-5  # (2.6e-7 at 256 spp: the spawned ray's offset past the lamp)


def test_walk_passes_the_lamp_as_the_scene_alone_does():
    """The walk through the whole scene (an ``instance`` among the surfaces: ``alone`` None) passes the lamp too:
    the same surface and distance as the search of the other surfaces alone."""
    sc = _scene(True)
    surf = surfaces.camera_surfaces(sc, hide_emitters=True)
    assert surf.skip_emitters and surf.seen is not None
    walk = surfaces.Surfaces(sc, surf.names, None, skip_emitters=True)
    n = 64
    u = (mi.Float(np.arange(n)) + 0.5) / n
    x, y = u * 0.56 - 0.28, mi.Float(0.05)  # (within the lamp's x in [-0.3, 0.3])
    ray = mi.Ray3f(mi.Point3f(x, y, 4.0), mi.Vector3f(0.0, 0.0, -1.0))
    a, ha = surfaces.first_surface(surf, ray, True)
    b, hb = surfaces.first_surface(walk, ray, True)
    ha, hb = ha.numpy(), hb.numpy()
    assert np.array_equal(ha, hb) and ha.any() and not ha.all()  # (x < 0: the wall; x > 0: nothing)
    assert np.allclose(a.t.numpy()[ha], 5.5) and np.allclose(b.t.numpy()[hb], 5.5, atol=1e-3)
    # (the wall at z = -1.5; the walk sums its spawned rays' t, each origin offset past the surface passed)
    stopped, hs = surfaces.first_surface(surfaces.Surfaces(sc, surf.names, None), ray, True)
    assert hs.numpy().all() and np.allclose(stopped.t.numpy(), 2.0)  # (without skipping: the lamp at z = 2)


# slow tier (session 34): the default run keeps the camera rays passing the hidden lamp (the fix, bit for bit, and
# main's code's lamp drawn) in tests/test_review296.py::test_camera_rays_pass_the_hidden_lamp_bit_for_bit, and
# compare's PASS of a floor under a ball in
# tests/test_review283.py::test_rcq_compare_of_a_floor_under_a_ball_and_under_two_passes_against_volpath
@pytest.mark.slow
def test_compare_passes_with_hide_emitters(skip, tmp_path):
    """review295's scene (test_review283's floor and point light, a ball of fog, the lamp between them and the
    camera) under ``rcq.analysis.compare --quick`` with hide_emitters=true: PASS, max |t| 5.84 (as with
    hide_emitters=false: 5.8); main's code FAIL, max |t| 24.4."""
    from rcq.analysis import compare
    from tests import test_review283 as t

    med = ('<medium type="homogeneous" id="fog"><float name="sigma_t" value="1.0"/>'
           '<rgb name="albedo" value="0.5"/></medium>')
    ball = '<shape type="sphere" id="ball"><bsdf type="null"/><ref id="fog" name="interior"/></shape>'
    lamp = ('<shape type="rectangle" id="lamp"><transform name="to_world"><scale value="0.35"/>'
            '<translate x="0.3" y="-0.6" z="1.8"/></transform>'
            '<emitter type="area"><rgb name="radiance" value="3"/></emitter></shape>')
    x = t._XML.replace('<integrator type="raycast"/>',
                       '<integrator type="raycast"><boolean name="hide_emitters" value="true"/></integrator>')
    p = tmp_path / "lamp.xml"
    p.write_text(x.format(media=med, shapes=ball + lamp, light=t._LIGHTS["point"]))

    def agreement(name):
        return compare.run_compare(str(p), str(tmp_path / name), res=16, quick=True,
                                   progress=lambda s: None)["agreement"]

    a = agreement("fixed")
    assert a["passed"] and a["max_abs_t"] < 10.0
    skip(False)
    b = agreement("main")
    assert not b["passed"] and b["max_abs_t"] > 15.0
