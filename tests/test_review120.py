r"""review120: numerical stability far from the origin.

A user places a scan where its DICOM/NIfTI header puts it (the grid's ``to_world`` translated by 1e3 or 1e4 units,
the camera with it), or a camera far away with a narrow field of view (10 to 1000 times the distance). Before,
the march formed each sample as :math:`a + b\,t` in float32 from the camera (``a = M o``, the camera in the grid's
unit-cube frame, and t its distance): both terms were D box sizes large, and their sum's rounding, float32's ulp of
D, moved every sample and every segment's length by its own amount; ``M o`` in float32 cancelled two numbers of
the translation's size. The march now measures t from the ray's entry into its interval (the box's slab test
and the entry point in float64, rounded once: :func:`rcq.march.march._from_entry`), so its error no longer grows
with the distance; the float64 twin (:func:`rcq.march.march_ref.march_ref`) still marches from the camera, the
same segments in exact arithmetic.

Each test marches the sensor's own float32 rays through the pixel centres (``renderer.trace``) and checks them
against the twin of the very same rays: what the float32 rays themselves change against the scene at the origin
(the sensor's rounding, which volpath's rays share) is no march's error. Numbers measured on llvm_ad_rgb.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from rcq.scenes.generate import blobs
from tests.conftest import grid_scene

T = mi.ScalarTransform4f
TF = ("0.00 0.0 0.0 0.0 0.0; 0.12 0.1 0.2 0.6 0.0; 0.30 0.2 0.5 0.9 0.02; 0.55 1.0 0.6 0.2 0.15; "
      "0.75 1.0 0.9 0.6 0.6; 1.00 1.0 1.0 1.0 0.9")  # the demo's
EYE = np.array([2.6, 1.6, 3.2])  # the demo's camera, looking at the box's centre


def _data():
    data = np.asarray(blobs(n=(24, 20, 28), count=8, seed=4), np.float32)
    return data / data.max()


def _perspective(eye, target, fov, res=8):
    return {"type": "perspective", "fov": float(fov), "far_clip": 1e5,
            "to_world": T().look_at(origin=list(map(float, eye)), target=list(map(float, target)), up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}


def _far(k):
    """The demo's camera k times as far from the box's centre, its fov narrowed to keep the image."""
    return _perspective(EYE * k, [0, 0, 0], np.degrees(2.0 * np.arctan(np.tan(np.radians(16.0)) / k)))


def _shifted(s):
    """The box translated by (s, -0.7 s, 0.4 s), the camera with it."""
    shift = np.array([1.0, -0.7, 0.4]) * s
    return _perspective(EYE + shift, shift, 32.0), T().translate(shift.tolist())


def _scene(sensor, integrator, to_world=None):
    return mi.load_dict(grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": TF,
                                                        "samples_per_voxel": 2.0, **integrator},
                                   sensor=sensor, to_world=to_world))


def _against_twin(scene, res=8):
    """max |C - C_twin| and |T - T_twin| over the pixel centres' float32 rays, and the twin's largest C."""
    mi.render(scene, spp=1)  # the renderer's set-up, as a user's first render does it
    u = (np.arange(res) + 0.5) / res
    x, y = np.meshgrid(u, u)
    ray, _ = scene.sensors()[0].sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x.ravel(), y.ravel()),
                                           mi.Point2f(0.5, 0.5))
    R = scene.integrator().renderer
    C, Tr, _, _ = R.trace(scene, ray)
    C_ref, T_ref = march_ref(R.grid(scene), R.options, np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T)
    return max(np.abs(np.array(C, np.float64).T - C_ref).max(), np.abs(np.array(Tr, np.float64) - T_ref).max()), \
        C_ref.max()


ORDERS = [{"order": "post"}, {"order": "pre"}, {"order": "preintegrated"}]


@pytest.mark.parametrize("options", ORDERS, ids=lambda o: o["order"])
def test_a_far_camera_marches_as_its_twin(options):
    r"""The demo's view of a 24 x 20 x 28 grid of blobs (its TF, f = 2), the camera 1, 100 and 1000 times as far
    from the box (4.4 to 4400 box half-widths) with the fov narrowed (32 degrees to 0.032) to keep the image; the
    8 x 8 pixel centres' rays against their twin. Before: max error 1.3e-6 (post), 2.8e-5 and 2.1e-4 (pre 1.3e-6,
    1.6e-5, 1.8e-4; pre-integrated 1.0e-6, 2.1e-5, 1.2e-4), growing with the distance as float32's ulp of it. Now
    1.1e-7 to 4.4e-7 at every distance; bound 1.5e-6 (images of about 0.9). (session 35: at 1000 times alone, the
    distance of the largest error before, 1.2e-4 to 2.1e-4, 80 times the bound; the near camera's march against
    its twin is tests/march's, and 100 times lay between the two.)"""
    errs = []
    for k in (1000.0,):
        err, peak = _against_twin(_scene(_far(k), options))
        assert peak > 0.5  # the blobs are seen
        errs.append(err)
    assert max(errs) <= 1.5e-6, errs


# slow tier (session 36): [pre] and [preintegrated]; the default run keeps the grid far from the origin against the
# twin in [post] (the ray's placement in the grid is the orders' one code), each order marching far from the origin
# in ::test_a_far_camera_marches_as_its_twin
@pytest.mark.parametrize("options", [ORDERS[0], *(pytest.param(o, marks=pytest.mark.slow) for o in ORDERS[1:])],
                         ids=lambda o: o["order"])
def test_a_grid_translated_far_from_the_origin_marches_as_its_twin(options):
    r"""The same view with the grid (its cube with it) translated by (1e4, -7e3, 4e3), as a scan placed by its
    header's ImagePositionPatient, and the camera moved with it. Before: ``M o`` in float32 cancelled numbers of
    1e4's size, and the march was 1.7e-3 off its twin (pre 1.5e-3, pre-integrated 1.6e-3; 3e-7 at 1e3); now 2.8e-7
    to 3.7e-7; bound 1.5e-6. (Its image still differs from the one at the origin by what the sensor's float32 rays
    change there, their origins rounded to 1e-3: 6.5e-3 on the demo, in volpath's rays too.)"""
    sensor, to_world = _shifted(1e4)
    err, peak = _against_twin(_scene(sensor, options, to_world))
    assert peak > 0.5
    assert err <= 1.5e-6, err


def test_a_steep_tf_far_away_is_no_worse_than_near():
    r"""A TF whose opacity rises from 0 to 0.999 over 2 % of the values (0.40 to 0.42), so that a sample's
    rounding moves the image much: the camera 1000 times as far is as close to its twin as the near one (the TF's
    own conditioning: float32 data and positions, the same at every distance). Before: 9.7e-4 near, 9.7e-4 at 100
    times the distance and 2.7e-2 at 1000 (on the 64^3 demo 9.7e-4, 3.8e-3 and 2.4e-2: benchmarks/review120_far.py);
    now 9.7e-4 at all three. Bound: twice the near error."""
    steep = {"order": "post", "tf_points": "0.0 0.0 0.0 0.0 0.0; 0.40 0.2 0.5 0.9 0.0; 0.42 1.0 0.7 0.3 0.999; "
                                           "1.0 1.0 1.0 1.0 0.999"}
    near, _ = _against_twin(_scene(_far(1.0), steep))
    far, _ = _against_twin(_scene(_far(1000.0), steep))
    assert far <= 2.0 * near + 1e-6, (near, far)


# slow tier (session 35): [preintegrated-jitter], [post-fixed-point]; the default run keeps skipping's equal bits
# far from the origin in [post-jitter] and [pre-jitter] (the skipper's walk is the orders' and the buffer's one)
@pytest.mark.parametrize("options", [{"order": "post", "jitter": True}, {"order": "pre", "jitter": True},
                                     pytest.param({"order": "preintegrated", "jitter": True}, marks=pytest.mark.slow),
                                     pytest.param({"order": "post", "accumulation_bits": 12}, marks=pytest.mark.slow)],
                         ids=["post-jitter", "pre-jitter", "preintegrated-jitter", "post-fixed-point"])
def test_skipping_far_from_the_origin_is_the_same_image_bit_for_bit(options):
    """Empty-space skipping changes which segments are visited, not their values: with the camera 1000 times as
    far, and the grid translated by 1e4, the images with and without it (jittered, 4 spp; and fixed point) are
    equal bit for bit, the skipper walking the blocks in the march's frame from the ray's entry. (A guard of the
    property the change had to keep: it held before too. Its first version, which marched an empty piece of a
    medium in a larger cube from the camera, kept the bits but took 6.7 times the samples: caught by
    tests/march/test_wrap_skip.py's count.)"""
    for sensor, to_world in ((_far(1000.0), None), _shifted(1e4)):
        imgs = [np.array(mi.render(_scene(sensor, {**options, "empty_space_skipping": skip}, to_world), spp=4,
                                   seed=3)) for skip in (True, False)]
        assert np.abs(imgs[0]).max() > 0.05
        assert np.array_equal(imgs[0], imgs[1])


def test_a_shaped_medium_seen_from_far_marches_from_its_pieces_start():
    r"""The march of pieces found by the scene walk (a medium in a sphere of radius 2 around the grid's box, not
    the box itself: each piece clipped to the medium's box, ``Medium::intersect_aabb``) takes the piece's start as
    its origin too. Seen from 1000 times the distance (the fov narrowed), against the box's twin: before 2.1e-4
    (post; 1.3e-6 near, 2.8e-5 at 100 times), now 5.9e-5 (5.1e-7, 3.4e-6). What is left grows with the distance
    still: the pieces' ends are Mitsuba's float32 hits and box clip from the camera, as volpath's ``mint`` and
    ``maxt`` are (``src/render/medium.cpp``), only the samples between them no longer. Bound 1e-4."""
    d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": TF, "samples_per_voxel": 2.0},
                   sensor=_far(1000.0))
    d["cube"] = {"type": "sphere", "radius": 2.0, "bsdf": {"type": "null"}, "interior": d["cube"]["interior"]}
    scene = mi.load_dict(d)
    err, peak = _against_twin(scene)
    assert not scene.integrator().renderer._box_path  # the walk's pieces, not the box test
    assert peak > 0.5
    assert err <= 1e-4, err


def test_the_entry_point_is_formed_in_float64():
    r""":func:`rcq.march.intervals.point_at` and :func:`~rcq.march.intervals.local_ray64` against hand-computed
    values: the box [-1, 1]^3 (unit-cube frame u = (x + 1) / 2) translated by 1e4 along x, a ray from
    (1e4 + 0.1, 0.2, 5000) along -z: it enters at t = 4999 exactly (z = 1), u = (0.55, 0.6, 1), and leaves at
    t = 5001 (float64 t's, exact here); the entry point is the float32 ray's own (its origin 10000.0996 in float32),
    rounded once."""
    from rcq.march.intervals import local_ray, local_ray64, point_at

    M = np.array([[0.5, 0, 0, 0.5 - 5000.0], [0, 0.5, 0, 0.5], [0, 0, 0.5, 0.5], [0, 0, 0, 1.0]])
    o, d = mi.Point3f(1e4 + 0.1, 0.2, 5000.0), mi.Vector3f(0.0, 0.0, -1.0)
    b, hit, t_near, t_far = local_ray64(M, o, d)
    assert bool(hit[0]) and float(t_near[0]) == 4999.0 and float(t_far[0]) == 5001.0
    assert isinstance(t_near, dr.float64_array_t(mi.Float))
    a, x = point_at(M, o, d, t_near)
    x0 = float(np.float32(1e4 + 0.1))  # the ray's own float32 origin
    np.testing.assert_array_equal(np.array(a)[:, 0], np.float32([0.5 * (x0 + 1.0) - 5000.0, 0.6, 1.0]))
    np.testing.assert_array_equal(np.array(x)[:, 0], np.float32([x0, 0.2, 1.0]))
    np.testing.assert_array_equal(np.array(b)[:, 0], np.array(local_ray(M, o, d)[1])[:, 0])  # (0, 0, -0.5)
