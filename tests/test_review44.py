"""Review 44: scenes written as other Mitsuba users write them, checked against Mitsuba's ``volpath``."""

import warnings

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
RES = 16


def _blob(n=16):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    return np.exp(-2 * (x * x + y * y + z * z)).astype(np.float32)[..., None]


def _scene(integrator, origin, sensor_medium, *, shape="cube", hse=True):
    """A Gaussian blob (scale 3) in a cube on the grid's box [-1, 1]^3 (or another shape), a constant sky of
    1, a camera at ``origin`` looking down -z; ``sensor_medium``: the sensor names the medium 'med'."""
    med = {"type": "heterogeneous", "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()),
                                                "to_world": T().translate([-1, -1, -1]).scale(2)},
           "scale": 3.0, "albedo": 0.0}
    if not hse:
        med["has_spectral_extinction"] = False
    sensor = {"type": "perspective", "fov": 60,
              "to_world": T().look_at(origin=list(origin), target=[0, 0, -1], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}}
    if sensor_medium:
        sensor["medium"] = {"type": "ref", "id": "med"}
    return mi.load_dict({"type": "scene", "integrator": integrator, "med": med,
                         "env": {"type": "constant", "radiance": 1.0},
                         "box": {"type": shape, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
                         "sensor": sensor})


def _render(scene, spp=4):
    return np.array(mi.render(scene, spp=spp, seed=1), dtype=np.float64)


def test_a_camera_inside_a_cube_without_the_sensors_medium_sees_none_of_it_as_volpath():
    """A user puts the camera inside a fog cube (the cube on the grid's box) and gives the sensor no
    ``medium``, as a volpath scene written without that line. volpath starts the rays in the sensor's
    medium (none): they leave the cube into its exterior and see none of the fog (image 1.0 at any spp).
    Before: raycast's box test took the camera inside as inside the medium, image mean 0.114 (rcq_exact
    too), silently against volpath's 1.0. Now raycast and rcq_exact follow volpath's rule (1.0), and a
    warning names the sensor, the shape, the medium and the fix (``<ref id="med" name="medium"/>`` on the
    sensor); with that line all three see the fog from inside (raycast 0.114, volpath 0.114 at 64 spp)."""
    inside = (0.0, 0.0, 0.2)
    with pytest.warns(UserWarning) as rec:
        rc = _render(_scene({"type": "raycast"}, inside, False))
    said = [str(w.message) for w in rec if "is inside shape" in str(w.message)]
    assert said and "sensor 'sensor'" in said[0] and "'box'" in said[0] and "'med'" in said[0], said
    assert '<ref id="med" name="medium"/>' in said[0]
    vp = _render(_scene({"type": "volpath", "max_depth": 1}, inside, False))
    ex = _render(_scene({"type": "rcq_exact"}, inside, False))
    assert np.allclose(vp, 1.0) and np.allclose(ex, 1.0)
    assert np.abs(rc - vp).max() < 1e-6
    # the sensor names the medium: the fog is seen from inside, as volpath sees it (no warning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc_in = _render(_scene({"type": "raycast"}, inside, True))
    ex_in = _render(_scene({"type": "rcq_exact"}, inside, True))
    vp_in = _render(_scene({"type": "volpath", "max_depth": 1}, inside, True), spp=64)
    assert rc_in.mean() < 0.2
    assert np.abs(rc_in - ex_in).max() < 1e-3
    assert abs(rc_in.mean() - vp_in.mean()) < 0.01
    # a sphere (the walk through its surface) warns the same, and also sees nothing from inside
    with pytest.warns(UserWarning, match="is inside shape 'box'"):
        sph = _render(_scene({"type": "raycast"}, inside, False, shape="sphere"))
    assert np.allclose(sph, 1.0)

