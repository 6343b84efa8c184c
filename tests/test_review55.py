"""Review 55: ``rcq compare`` with a sensor's medium and the camera outside the medium's shape, and other
geometry people write, checked against Mitsuba's ``volpath``."""

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f


def _blob(n=16):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    return np.exp(-2 * (x * x + y * y + z * z)).astype(np.float32)[..., None]


def _scene(integrator, sensor_medium=True, rfilter="box", res=16, fov=60, origin=(0, 0, 3)):
    """A Gaussian blob (scale 3, albedo 0) in a cube on the grid's box [-1, 1]^3, a sky of 1, a camera at z = 3
    outside the cube looking down -z (fov 60: the rays of the film's outer ring miss the cube)."""
    med = {"type": "heterogeneous", "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()),
                                                "to_world": T().translate([-1, -1, -1]).scale(2)},
           "scale": 3.0, "albedo": 0.0}
    sensor = {"type": "perspective", "fov": fov,
              "to_world": T().look_at(origin=list(origin), target=[0, 0, -1], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": rfilter}}}
    if sensor_medium:
        sensor["medium"] = {"type": "ref", "id": "med"}
    return mi.load_dict({"type": "scene", "integrator": integrator, "med": med,
                         "env": {"type": "constant", "radiance": 1.0},
                         "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
                         "sensor": sensor})


def _volpath(scene_kw, spp, seeds):
    s = _scene({"type": "volpath", "max_depth": -1}, **scene_kw)
    return np.mean([np.array(mi.render(s, spp=spp, seed=k), dtype=np.float64)[..., 0] for k in seeds], axis=0)


def test_compare_leaves_out_every_pixel_that_volpaths_escaping_samples_reach():
    """The sensor names the cube's medium, the camera outside the cube (z = 3, fov 60, 16x16). volpath renders
    the samples whose rays miss the cube 0 (review 44), and Mitsuba's film splats each sample into the pixels
    within its reconstruction filter's radius. Measured (volpath with the sensor's medium against without,
    4 x 1024 spp): box filter, the ring of pixels 7 % of whose area misses the cube -7 % (z -11 to -52), 0
    further in; Mitsuba's default gaussian (radius 2) -20 % one pixel in and -0.3 % two pixels in. Before:
    :func:`volpath_escapes` took a pixel only where 2 of its 16 probe rays escape, so those pixels stayed in
    compare's test, the cause of the "0.3-1.3 % darker" FAIL (`rcq compare` on review 44's scene: DISAGREE,
    p(regions) 1e-20, max|t| 21.7). Now a probe ray reaches the pixels within the filter's radius plus one
    probe spacing: the box filter's ring and the gaussian's two rings are left out, and volpath with the
    sensor's medium matches volpath without it on the rest (measured -0.01 %, z -0.04 over a view whose rays
    all meet the cube)."""
    from rcq.analysis.compare import volpath_escapes

    box, _ = volpath_escapes(_scene({"type": "raycast"}))
    gauss, _ = volpath_escapes(_scene({"type": "raycast"}, rfilter="gaussian"))
    rows = box.sum(axis=1)
    assert rows[0] == rows[1] == 16 and rows[2] == 4 and rows[8] == 4, rows  # the 7 % ring is out
    assert gauss.sum(axis=1)[2] == 16 and gauss.sum(axis=1)[8] == 6, gauss.sum(axis=1)  # a ring more
    assert not volpath_escapes(_scene({"type": "raycast"}, fov=40))[0].any()  # every ray meets the cube
    # volpath itself: the left-out ring is where it is dark, the rest is not biased
    with_m = _volpath({"rfilter": "box"}, 256, (1, 2))
    without = _volpath({"rfilter": "box", "sensor_medium": False}, 256, (3, 4))
    ring = box & ~np.pad(np.ones((12, 12), bool), 2)  # the pixels the fix added (rows and columns 1, 14)
    ring[[0, -1], :] = ring[:, [0, -1]] = False
    assert ring.sum() == 52
    assert with_m[ring].mean() < 0.96 * without[ring].mean()  # measured 0.93
    rest = ~box
    assert abs(with_m[rest].mean() / without[rest].mean() - 1) < 0.02  # 4 standard errors (0.5 % each)


# slow tier (session 34): [and the compare] (review 44's scene compared at 24^2); the default run keeps the
# correlation read from the film's filter and the region test allowing for it, 40 trials of noise splatted as
# Mitsuba's film does, in [trials], and review 44's scene's escaping pixels found (those compare leaves out) in
# tests/test_review44.py::test_compare_leaves_out_volpaths_zero_for_rays_that_escape_the_sensors_medium
@pytest.mark.parametrize("user", [pytest.param(False, id="trials"),
                                  pytest.param(True, id="and the compare", marks=pytest.mark.slow)])
def test_the_agreement_allows_for_the_pixel_correlation_of_a_wide_reconstruction_filter(tmp_path, user):
    """A user's scene without an ``<rfilter>`` gets Mitsuba's default gaussian (radius 2): each sample splats
    into 4x4 pixels, neighbouring pixels' noise is correlated (0.367 at one pixel), and a tile's summed noise
    has up to 3.1 times the variance of its pixels' summed variances, which the region test took as
    independent. Before: on noise of one expectation splatted as Mitsuba's film does (24x24, 6 against 4
    batches) the region test failed 50 of 100 trials at level 0.01 (1 with the correction), and
    ``rcq compare`` on review 44's scene (the camera outside the cube, the cube's medium on the sensor, no
    rfilter), after the escapes fix above, still said DISAGREE (p(regions) 0.00093, a 3x3 tile's z 5.6).
    Now :func:`pixel_correlation` reads the film's filter and the region test and the sum of t^2 allow for
    it: that compare agrees (p(regions) 0.044), and a wrong raycast (opacity_correction=false,
    samples_per_voxel=4) still fails (p(regions) 0)."""
    import sys

    from rcq.analysis.compare import pixel_correlation, run_compare
    from rcq.analysis.stats import agreement

    rf = mi.load_dict({"type": "gaussian"})
    rho = pixel_correlation(rf)
    assert rho is not None and abs(rho[1] - 0.367) < 0.005 and pixel_correlation(mi.load_dict({"type": "box"})) is None
    H, sub = 24, 4
    k = (np.arange(H * sub) + 0.5) / sub
    w = np.asarray(rf.eval(mi.Float((k[None, :] - (np.arange(H) + 0.5)[:, None]).ravel().astype(np.float32))))
    w = w.reshape(H, H * sub)
    w /= w.sum(axis=1, keepdims=True)
    rng = np.random.default_rng(5)
    fails = {"independent": 0, "filter": 0}
    for _ in range(40):
        a, b = [np.array([w @ rng.standard_normal((H * sub, H * sub)) @ w.T for _ in range(n)]) for n in (6, 4)]
        fails["independent"] += agreement(a, b, alpha=0.01)[0].p_region < 0.01
        fails["filter"] += agreement(a, b, alpha=0.01, rho=rho)[0].p_region < 0.01
    assert fails["independent"] >= 10 and fails["filter"] <= 3, fails
    if not user:
        return
    # the user's compare
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from test_review44 import _xml

    r = run_compare(_xml(tmp_path, "0,0,3", True), str(tmp_path / "out"), res=24, quick=True, progress=lambda s: None)
    assert r["agreement"]["passed"], r["agreement"]


_FOG = """<scene version="3.0.0">
  <integrator type="raycast"/>
  <medium type="homogeneous" id="fog"><rgb name="sigma_t" value="0.5"/><rgb name="albedo" value="0"/></medium>
  <shape type="sphere" id="ball"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
  <sensor type="perspective" id="cam"><ref id="fog" name="medium"/>
    <float name="fov" value="50"/>
    <transform name="to_world"><lookat origin="{origin}" target="0,0,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
      <rfilter type="box"/></film>
  </sensor>
</scene>
"""


def test_compare_refuses_a_sensors_homogeneous_medium_with_the_camera_outside(tmp_path):
    """``rcq compare fog.xml``: the sensor names a homogeneous fog held by a unit sphere, the camera outside the
    sphere (0.3, 0.5, 3.5). volpath's homogeneous medium is unbounded: it attenuates every ray from the camera
    on and absorbs those that miss the sphere; raycast's ends at the sphere's box: two different scenes.
    Before: compare rendered for 40 s (16x16, --quick), printed a WARNING and ended ``FAIL: raycast and
    volpath disagree`` (p(regions) 6e-53, exit 1) whatever raycast did. Now it refuses before rendering
    (OptionError: exit 2), naming the sensor, the medium, why, and the line to remove; nothing is written."""
    import pytest

    from rcq.analysis.compare import run_compare
    from rcq.errors import OptionError

    path = tmp_path / "fog.xml"
    path.write_text(_FOG.format(origin="0.3,0.5,3.5"))
    with pytest.raises(OptionError) as e:
        run_compare(str(path), str(tmp_path / "out"), res=16, quick=True, progress=lambda s: None)
    said = str(e.value)
    assert "sensor 'cam'" in said and "homogeneous medium 'fog'" in said and "unbounded" in said, said
    assert '<ref id="fog" name="medium"/>' in said and "camera is outside" in said, said
    assert not (tmp_path / "out" / "compare.json").exists()


def test_compare_refuses_when_every_medium_pixel_is_left_out(tmp_path):
    """A user gives the fog cube its medium as ``interior`` and as ``exterior`` (``<ref id="fog"
    name="exterior"/>``, "fog inside and around it"), the camera outside the cube, no sensor medium. volpath
    carries the medium on past the cube, where its rays meet no further surface and render 0 (the
    heterogeneous medium's 0/0, review 44): every pixel that sees the cube is among volpath's escapes. Before:
    ``rcq compare`` left all of them out, tested 0 values and said ``PASS: raycast and volpath agree``
    (exit 0). Now it refuses before rendering (exit 2): nothing would be tested, why, the shape, and the
    remedies (remove the exterior ref, or has_spectral_extinction=false, with which the same compare agrees:
    214 values, p(regions) 0.67)."""
    import sys

    import pytest

    from rcq.analysis.compare import run_compare
    from rcq.errors import OptionError

    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from test_review44 import _xml

    path = tmp_path / "ie.xml"
    text = open(_xml(tmp_path, "0.5,0.7,3", False)).read()
    path.write_text(text.replace('<ref id="fog" name="interior"/></shape>',
                                 '<ref id="fog" name="interior"/><ref id="fog" name="exterior"/></shape>'))
    with pytest.raises(OptionError) as e:
        run_compare(str(path), str(tmp_path / "out"), res=16, quick=True, progress=lambda s: None)
    said = str(e.value)
    assert "every pixel that sees a medium is left out" in said and "nothing would be tested" in said, said
    assert "shape 'box' names medium 'fog' as its exterior" in said, said
    assert '<ref id="fog" name="exterior"/>' in said and "has_spectral_extinction" in said, said
