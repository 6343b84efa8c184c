"""review59: rcq_exact and a sensor's far_clip; uint32 films; Phong shading with a spot light."""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

T = mi.ScalarTransform4f


def _clipped_camera(kind: str) -> dict:
    cam = {"type": kind, "near_clip": 0.01, "far_clip": 4.6,
           "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
           "sampler": {"type": "independent", "sample_count": 1},
           "to_world": T().look_at(origin=[0, 0, 4.5], target=[0, 0, 0], up=[0, 1, 0])}
    if kind == "perspective":
        cam["fov"] = 20
    else:
        cam["to_world"] = cam["to_world"] @ T().scale([0.5, 0.5, 1])
    return cam


@pytest.mark.parametrize("kind", ["perspective", "orthographic"])
def test_rcq_exact_takes_far_clip_as_raycast(kind):
    """The user renders a cube-shaped grid (a random 8^3 grid, scale 2, on [-1, 1]^3) seen from z = 4.5 with
    ``far_clip=4.6`` (the clip plane 1.1 inside the medium) with ``raycast`` and with ``rcq_exact``, the
    float64 reference ``rcq compare`` reports raycast against. review59: rcq_exact integrated to the box's far
    face and ignored the ray's maxt, while raycast clipped the medium at maxt (image mean 0.1398 perspective /
    0.1438 orthographic against raycast's 0.3488 / 0.3440), so review59 made rcq_exact clip too. Session 14:
    both follow volpath, whose maxt ends the camera ray's first segment only (the rays spawned at the cube's
    entry face have none, tests/test_review7.py): the whole cube is integrated by both (within 1e-4 of each
    other at samples_per_voxel=64), and the unit-extinction cube's centre ray gives exp(-2), not exp(-1.1)."""
    cam = _clipped_camera(kind)
    rng = np.random.default_rng(1)
    data = rng.uniform(0, 1, (8, 8, 8)).astype(np.float32)
    ims = {}
    for integ in ({"type": "raycast", "termination": 0.0, "samples_per_voxel": 64}, {"type": "rcq_exact"}):
        d = grid_scene(data, integrator=integ, sensor=cam, env=[1.0, 1.0, 1.0], scale=2.0)
        ims[integ["type"]] = np.array(mi.render(mi.load_dict(d), seed=3))[..., 0]
    assert np.abs(ims["raycast"] - ims["rcq_exact"]).max() < 1e-4, (ims["raycast"].mean(), ims["rcq_exact"].mean())

    # and the optical depth itself: a unit extinction cube, the centre ray's whole chord of 2 -> exp(-2), which
    # the clip plane 1.1 inside the medium does not cut (it would give exp(-1.1) = 0.333)
    cam = dict(cam, fov=5) if kind == "perspective" else cam
    d = grid_scene(np.ones((4, 4, 4), np.float32), integrator={"type": "rcq_exact"}, sensor=cam,
                   env=[1.0, 1.0, 1.0])
    centre = np.array(mi.render(mi.load_dict(d)))[7:9, 7:9, 0]
    assert np.allclose(centre, math.exp(-2.0), atol=2e-3), centre


@pytest.mark.parametrize("pixel_format", ["rgb", "xyz"])
def test_render_writes_a_uint32_films_exr_as_mitsuba_does(tmp_path, capsys, pixel_format):
    """A user's film says ``<string name="component_format" value="uint32"/>``; ``mitsuba s.xml`` (the
    film's ``write()``) writes an EXR of UINT channels, the linear values in [0, 1] scaled to the integers'
    range (Bitmap.convert: 1 and beyond saturate at 4294967040, 0.5 -> 2147483648). ``rcq render s.xml -o
    u.exr`` wrote float32 channels with a warning (16x16 absorb.xml: RGB float32, mean 0.59101). Now the
    EXR's channels are uint32, equal, bit for bit, to Mitsuba's ``film.write()`` of the same render (RGB mean
    0.5910 * 2^32; an xyz film's X, Y, Z alike), and nothing is warned."""
    import OpenEXR

    from rcq import cli
    from tests.test_review52 import _absorb_with

    film = f'<string name="component_format" value="uint32"/><string name="pixel_format" value="{pixel_format}"/>'
    path = _absorb_with(tmp_path, '<rfilter type="box"/>', '<rfilter type="box"/>' + film)
    out = tmp_path / "u.exr"
    capsys.readouterr()
    assert cli.main(["render", path, "-o", str(out), "-D", "res=16", "-q"]) == 0
    assert "component_format" not in capsys.readouterr().err
    ours = OpenEXR.File(str(out)).channels()

    scene = mi.load_file(path, res="16")
    mi.render(scene)
    scene.sensors()[0].film().write(str(tmp_path / "m.exr"))
    theirs = OpenEXR.File(str(tmp_path / "m.exr")).channels()
    assert set(ours) == set(theirs), (set(ours), set(theirs))
    for name, ch in ours.items():
        assert ch.pixels.dtype == np.uint32, (name, ch.pixels.dtype)
        assert 0.3 < float(ch.pixels.astype(np.float64).mean()) / 2**32 < 0.9
        assert np.array_equal(ch.pixels, theirs[name].pixels), name  # bit for bit


def _spot_shaded_scene(light: dict, order: str = "post") -> dict:
    rng = np.random.default_rng(7)
    data = rng.uniform(0, 1, (10, 10, 10)).astype(np.float32)
    integ = {"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.9, "tf_alpha": 0.3, "shading": "phong",
             "order": order, "termination": 0.0}
    d = grid_scene(data, integrator=integ, res=(24, 24))
    d["light"] = light
    return d


SPOT = {"type": "spot", "cutoff_angle": 10.0, "intensity": {"type": "rgb", "value": [9.0, 8.0, 7.0]},
        "to_world": T().look_at([0.6, 0.4, 3.0], [0.0, 0.0, 0.0], [0, 1, 0])}


# slow tier (session 36): [post]; the default run keeps the spot's Phong shading against its float64 twin in [pre]
# (the spot's light in the pre-shaded voxels), post-classified Phong in
# tests/march/test_shading.py::test_shaded_slab_is_analytic
@pytest.mark.parametrize("order", [pytest.param("post", marks=pytest.mark.slow), "pre"])
def test_phong_shading_takes_a_spot_light(order):
    """The user shades a volume (``shading="phong"``, a window TF, random 10^3 grid, 24x24 orthographic)
    lit by ``<emitter type="spot" cutoff_angle="10">`` 3.1 from the box's centre, aimed at it (the cone
    covers part of the box). Before: refused, 'shading knows 'directional' and 'point' emitters, not
    SpotLight', though single scattering took spots since review52 (Light.at: a point light times Mitsuba's
    falloff, src/emitters/spot.cpp). Now it renders: the march on 2000 random rays agrees with its float64
    twin (march_ref, Light.at_ref) within 1e-4 at the 99th percentile (measured max 2.1e-6 post, 1.2e-6 pre);
    against a point light of the same intensity at the spot's place the image is no brighter anywhere and
    darker outside the cone (image mean 0.3975 against 0.5736 post, 0.2659 against 0.3845 pre)."""
    from rcq.march.lights import scene_lights
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.renderer import make_plan
    from rcq.volume.grid import find_grid

    scene = mi.load_dict(_spot_shaded_scene(SPOT, order))
    spot_img = np.array(mi.render(scene, seed=1))
    lights = scene_lights(scene)
    assert [li.kind for li in lights] == ["spot"]
    assert np.isfinite(spot_img).all()

    point = {"type": "point", "position": [0.6, 0.4, 3.0], "intensity": SPOT["intensity"]}
    point_img = np.array(mi.render(mi.load_dict(_spot_shaded_scene(point, order)), seed=1))
    assert np.all(spot_img[..., :3] <= point_img[..., :3] + 1e-5)
    assert spot_img[..., :3].mean() < 0.95 * point_img[..., :3].mean(), (spot_img.mean(), point_img.mean())

    # the march against its float64 twin on random rays, the spot's Light as the scene gives it
    grid = find_grid(scene)
    opts = scene.integrator().renderer.options
    view = (0.0, 0.0, 1.0)
    rng = np.random.default_rng(3)
    o = rng.normal(size=(2000, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.8, 0.8, (2000, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    C, _, _ = march(make_plan(grid, opts, lights, view), mi.Point3f(*o.T.astype(np.float32)),
                    mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    C = np.array(C, dtype=np.float64).T
    C_ref, _ = march_ref(grid, opts, o, d, lights=lights, view=view)
    err = np.abs(C - C_ref).max(axis=1)
    assert np.quantile(err, 0.99) < 1e-4, np.quantile(err, 0.99)
    assert np.ptp(C_ref[:, 0]) > 0.05  # lit and unlit rays both there
