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


_XML = """<scene version="3.0.0">
  <integrator type="raycast"/>
  <medium type="heterogeneous" id="fog">
    <volume name="sigma_t" type="gridvolume"><string name="filename" value="g.vol"/>
      <boolean name="use_grid_bbox" value="true"/></volume>
    <float name="scale" value="3"/><rgb name="albedo" value="0"/>
  </medium>
  <shape type="cube" id="box"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
  <sensor type="perspective" id="cam">{medium}
    <float name="fov" value="60"/>
    <transform name="to_world"><lookat origin="{origin}" target="0,0,-1" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/></film>
  </sensor>
</scene>
"""


def _xml(tmp_path, origin, sensor_medium) -> str:
    import struct

    a = _blob()[..., 0]
    with open(tmp_path / "g.vol", "wb") as f:
        f.write(b"VOL" + bytes([3]) + struct.pack("<iiiii", 1, *a.shape, 1) + struct.pack("<6f", -1, -1, -1, 1, 1, 1))
        f.write(a.astype("<f4").tobytes())
    path = tmp_path / f"s{int(sensor_medium)}.xml"
    path.write_text(_XML.format(origin=origin, medium='<ref id="fog" name="medium"/>' if sensor_medium else ""))
    return str(path)


def test_compare_on_a_camera_inside_the_cube_without_the_sensors_medium_says_the_fix(tmp_path):
    """``rcq compare fog.xml`` of the scene above (the camera inside the cube, no ``medium`` on the sensor).
    Before: compare ran, its medium mask took every pixel as the medium's, and the agreement tested raycast's
    fog (mean 0.114) against volpath's empty view (1.0): FAIL, raycast blamed. After raycast's fix the two
    agree on an image without medium, which would PASS on nothing. Now compare walks its medium mask by
    volpath's rule from the sensor's medium, finds no pixel in the medium and refuses (exit 2), naming the
    sensor, the shape, the medium and the line to add."""
    from rcq.analysis.compare import run_compare
    from rcq.errors import OptionError

    with pytest.raises(OptionError) as e:
        run_compare(_xml(tmp_path, "0,0,0.2", False), str(tmp_path / "out"), res=16, quick=True,
                    progress=lambda s: None)
    said = str(e.value)
    assert "the camera sees no medium" in said and "sensor 'cam' is inside shape 'box'" in said
    assert '<ref id="fog" name="medium"/>' in said


def test_compare_leaves_out_volpaths_zero_for_rays_that_escape_the_sensors_medium(tmp_path):
    """The sensor names the cube's medium but the camera is outside the cube (z = 3). volpath starts the rays
    in the medium; those that miss the cube leave it without a surface and volpath 3.9.1 renders them 0 (its
    spectral-extinction tracking divides a transmittance of 0 by a pdf of 0; measured image mean 0.539 against
    raycast's 0.789, and 0.789 in volpath itself with ``has_spectral_extinction=false``). Before: ``rcq
    compare`` reported FAIL with nothing said (176 of 576 pixels at 24x24 near 0 in volpath). Now
    :func:`volpath_escapes` finds those pixels (the ones volpath renders 0 here, none with
    ``has_spectral_extinction=false``), compare leaves them out of the test with a NOTE, and warns that
    volpath is biased with a sensor's medium the camera is not in."""
    from rcq.analysis.compare import escapes_line, sensor_medium_outside, volpath_escapes

    scene = _scene({"type": "raycast"}, (0.0, 0.0, 3.0), True)
    pixels, media = volpath_escapes(scene)
    vp = _render(_scene({"type": "volpath", "max_depth": 1}, (0.0, 0.0, 3.0), True), spp=16)[..., 0]
    rc = _render(scene)[..., 0]
    assert 0 < pixels.sum() < pixels.size and media == ["med"]
    assert vp[pixels].mean() < rc[pixels].mean() - 0.5  # volpath dark there (0.08 against 1.0 measured)
    assert abs(vp[~pixels].mean() - rc[~pixels].mean()) < 0.03  # and not elsewhere
    assert sensor_medium_outside(scene) == "med"
    assert "has_spectral_extinction" in escapes_line(int(pixels.sum()), pixels.size, media)
    fixed = _scene({"type": "raycast"}, (0.0, 0.0, 3.0), True, hse=False)
    assert not volpath_escapes(fixed)[0].any()
    # without the sensor's medium, or with the camera inside the cube that it names: nothing said
    assert not volpath_escapes(_scene({"type": "raycast"}, (0.0, 0.0, 3.0), False))[0].any()
    assert sensor_medium_outside(_scene({"type": "raycast"}, (0.0, 0.0, 3.0), False)) is None
    assert sensor_medium_outside(_scene({"type": "raycast"}, (0.0, 0.0, 0.2), True)) is None
    assert not volpath_escapes(_scene({"type": "raycast"}, (0.0, 0.0, 0.2), True))[0].any()


def test_a_sensors_homogeneous_medium_with_the_camera_outside_its_shape_is_said():
    """The sensor names a homogeneous medium (sigma_t 0.5) held by a unit sphere, the camera outside the
    sphere, as a Mitsuba user writes "the camera is in the fog". volpath's homogeneous medium is unbounded:
    it attenuates from the camera on and absorbs every ray that meets no surface (image mean 0.040 at 64 spp,
    16x16); raycast's ends at the sphere's box (0.743; 0.855 without the sensor's medium, volpath 0.855).
    Before: nothing said, by raycast or by compare. Now raycast warns, naming the sensor and the medium and
    the remedy, and compare's :func:`sensor_medium_outside` names it (its WARNING line)."""
    from rcq.analysis.compare import sensor_medium_outside

    def scene(origin, sensor_medium=True):
        sensor = {"type": "perspective", "fov": 50, "film": {"type": "hdrfilm", "width": 8, "height": 8},
                  "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0])}
        if sensor_medium:
            sensor["medium"] = {"type": "ref", "id": "fog"}
        return mi.load_dict({"type": "scene", "integrator": {"type": "raycast"},
                             "fog": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0},
                             "ball": {"type": "sphere", "bsdf": {"type": "null"},
                                      "interior": {"type": "ref", "id": "fog"}},
                             "env": {"type": "constant", "radiance": 1.0}, "cam": sensor})

    outside = scene((0.3, 0.5, 3.5))
    with pytest.warns(UserWarning, match="names the homogeneous medium 'fog' as its medium but is outside"):
        _render(outside, spp=1)
    assert sensor_medium_outside(outside) == "fog"
    inside = scene((0.1, 0.0, 0.2))  # in the ball: nothing to say
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _render(inside, spp=1)
    assert sensor_medium_outside(inside) is None
