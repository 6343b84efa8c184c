r"""A user's review with their own volume data and their own choice of how to ray-cast it: awkward values
(Hounsfield units, constant grids, one voxel, magnitudes of 1e30 and 1e-30, integer dtypes), every
``data_format``, ``error_target``, extreme rates and bit counts, anisotropic spacing and the ``rcq bits`` /
``rcq precision`` recommendations. Each test's docstring says what the user did, what happened before and
what happens now, with the numbers measured."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from tests.conftest import grid_scene


def _blob(n=16):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.exp(-((x - .4) ** 2 + (y - .5) ** 2 + (z - .6) ** 2) / 0.06)


def _render(data, integrator, **kw):
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, env=[1, 1, 1], **kw)
    return np.array(mi.render(mi.load_dict(d), spp=1))


def test_float16_storage_of_a_grid_below_its_normal_range_is_refused_by_name():
    """A user's extinction grid is in small units (a blob peaking at 9.8e-31, ``scale`` 3e30: the same optical
    depth as a peak of 1 at scale 3) and they store it as ``data_format="float16"`` to halve the memory. The
    image was the environment alone (mean 1.0 against float32's 0.382; max difference 0.907), with no word:
    every value lies below float16's smallest subnormal (6e-8) and was stored as 0. float16's stated error
    (11 significant bits) holds for a grid only where its largest magnitude is a normal half (2^-14 = 6.1e-5
    or more): below it the subnormals' fixed spacing 2^-24 is coarser than 2^-11 of the largest value. Now
    such a grid is refused, as one above 65504 is, naming its largest value and what to use instead; a
    grid just above the bound (peak 1e-4, scale 3e4) renders within float16's error of float32 (measured
    max difference 3.3e-4; the bound, 2^-11 of the peak's optical depth over the box's depth of 2, is
    2.9e-3)."""
    b = _blob()
    ref = _render(b, {}, scale=3.0)
    assert abs(ref.mean() - 0.382) < 0.01
    with pytest.raises(Exception) as info:
        _render(b * 1e-30, {"data_format": "float16"}, scale=3e30)
    err = info.value if isinstance(info.value, OptionError) else info.value.__cause__
    assert isinstance(err, OptionError), info.value
    assert "float16" in str(err) and "9.81652e-31" in str(err) and "float32" in str(err), str(err)
    ok = _render(b * 1e-4, {"data_format": "float16"}, scale=3e4)
    assert np.abs(ok - ref).max() < 2.0**-11 * 3.0 * 2


_BLACK = "-1024 0 0 0 0; 300 0 0 0 0; 400 0 0 0 0.8; 3000 0 0 0 0.9"  # a black TF: a silhouette


def test_error_target_bounds_a_black_tf_against_a_bright_sky():
    """A user renders a CT-like grid (a blob in Hounsfield units, -1024 to 2976) as a silhouette: a black
    linear TF (every colour 0, opacity from 300 HU) against a white sky, with ``error_target`` 1e-3. The
    image's error against ``samples_per_voxel`` 64 was 0.193 at every target (1e-2, 1e-3): the bound
    charged the extinction's errors by the TF's largest colour, 0 here, so it was 0 and every ray took the
    coarsest step (2 h; the same image as ``samples_per_voxel`` 0.5). The radiance from behind a sample
    is the background's (and other volumes') too: now the factor is the largest of the TF's colours, the
    environment's radiance, the other volumes' colours (and 1 with the opacity AOV). Measured: 0 at 1e-2
    and 1e-3 (the bound asks for the finest step here). The same holds for a sky brighter than the TF
    (physical mode on random data, scale 6, a sky of 1e4: 0.113 at a target of 1e-2 before, now 0)."""
    hu = _blob() * 4000 - 1024
    integ = {"tf": "linear", "tf_points": _BLACK}
    ref = _render(hu, {**integ, "samples_per_voxel": 64}, res=(24, 24))
    img = _render(hu, {**integ, "error_target": 1e-3, "samples_per_voxel": 0.5}, res=(24, 24))
    assert np.abs(img - ref).max() < 1e-3, np.abs(img - ref).max()
    noise = np.random.default_rng(1).uniform(0, 1, (16, 16, 16))
    d = {}
    for name, o in (("ref", {"samples_per_voxel": 64}), ("et", {"error_target": 1e-2, "samples_per_voxel": 0.5})):
        scene = grid_scene(noise, integrator={"type": "raycast", **o}, env=[1e4] * 3, scale=6.0, res=(24, 24))
        d[name] = np.array(mi.render(mi.load_dict(scene), spp=1))
    assert np.abs(d["et"] - d["ref"]).max() < 1e-2, np.abs(d["et"] - d["ref"]).max()


def test_error_target_bounds_a_black_volume_in_front_of_a_bright_one():
    """A user renders two volumes with ``volume_tf``: the left one black (colour 0, opacity from 0.5),
    the right one white, against a white sky, with ``error_target`` 1e-3. Seen from the left, the error
    against ``samples_per_voxel`` 64 was 0.386 at every target (1e-1 to 1e-3): the black volume's bound
    was 0 (its own TF's largest colour), though the white volume and the sky lie behind it. Now each
    volume's bound takes the largest colour of every volume and of the sky: measured 1.2e-4 at 1e-1, 6e-8
    at 1e-3."""
    import json

    from tests.march.test_volumes import TWO, _scene, _volume

    black = "0 0 0 0 0; 0.5 0 0 0 0.0; 0.7 0 0 0 0.8; 1.2 0 0 0 0.9"
    base = {"type": "raycast", "termination": 0.0, "tf": "linear",
            "tf_points": "0 1 1 1 0; 0.6 1 1 1 0.3; 1.2 1 1 1 0.9",
            "volume_tf": json.dumps({"left": {"tf": "linear", "tf_points": black}})}

    def render(o):
        return np.array(mi.render(_scene({**base, **o}, {k: _volume(**v) for k, v in TWO.items()}), spp=1))

    ref = render({"samples_per_voxel": 64})
    img = render({"error_target": 1e-3, "samples_per_voxel": 0.5})
    assert np.abs(img - ref).max() < 1e-3, np.abs(img - ref).max()


def test_one_bright_voxel_is_visible_with_the_data_relative_preset():
    """A user renders a scan holding one non-zero voxel (1000 in a 16^3 grid of 0s: a point source, a
    test of their pipeline) with ``rcq render`` and the default preset (``auto``: ``mr-generic``, its
    points percentiles of the voxels above the minimum). The image was black at every size (24 to 96
    pixels: no pixel with opacity), with the warning "only 0.024% of the voxels lie between the TF's
    first and last points; the TF may be written for other units": the percentiles of one value, nudged
    apart downwards from it by 1e-6 of the range, put the whole opacity ramp in [999.999, 1000], which the
    trilinear interpolant reaches only at the voxel's centre. Now the points that meet at the top value
    are spread evenly down towards the next lower voxel value (here 0: the ramp from 667 to 1000), and
    the voxel shows (48 pixels: opacity up to 0.28; 96: 0.54 over 4 pixels). A mask keeps its opaque
    inside (``tests/test_review4.py``)."""
    from rcq.io.readers import Scan
    from rcq.scan.render import prepare, render_scan

    d = np.zeros((16, 16, 16), np.float32)
    d[8, 8, 8] = 1000
    scan = Scan(data=d, spacing=np.ones(3), origin=np.zeros(3), direction=np.eye(3), source="one", format="npy")
    said = []
    prep = prepare(scan, res=48, spp=1, warn=said.append)
    img = np.array(render_scan(prep, raycast={"opacity_aov": True}))
    assert img[..., 3].max() > 0.2, img[..., 3].max()
    assert not said, said


@pytest.mark.parametrize("points, said", [
    ("-3e38 0 0 0 0; 3e38 1 1 1 0.5", r"lie 6e\+38 apart, beyond float32's range"),
    ("0 0 0 0 0; 1e38 1 1 1 0.5", "below float32's smallest normal"),
])
def test_a_tf_float32_cannot_evaluate_is_refused_by_name(points, said):
    """A user's data reach float32's extremes (a blob scaled to 1e38, or spread over -3e38 to 3e38) and
    their linear TF spans the data's range. Over [-3e38, 3e38] the image held 261 NaN values of 768,
    silently (``v - x_k`` overflows to inf, times a slope flushed to 0: NaN); over [0, 1e38] the
    image was the sky alone (mean 1.0 against 0.604 for the same blob and TF in units of 1): the slope
    0.5 / 1e38 = 5e-39 is below float32's smallest normal, flushed to 0, so the TF was flat at 0. Now
    such a TF is refused when it is built, naming the two points and float32's limit; the data at 1e37
    with its TF renders as the blob in units of 1 does (mean 0.604)."""
    from rcq.options import RaycastOptions

    with pytest.raises(OptionError, match=said) as info:
        RaycastOptions(tf="linear", tf_points=points)
    assert "control points 1 and 2" in str(info.value)
    with pytest.raises(RuntimeError, match=said):  # a scene's raycast: Mitsuba's load error carries it
        _render(_blob(12), {"tf": "linear", "tf_points": points}, res=(16, 16))
    b = _blob(12)
    one = _render(b, {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 0.5"}, res=(16, 16))
    big = _render(b * 1e37, {"tf": "linear", "tf_points": "0 0 0 0 0; 1e37 1 1 1 0.5"}, res=(16, 16))
    assert np.abs(big - one).max() < 1e-5


def test_the_environment_bound_of_an_envmap_is_its_largest_texel_times_its_scale():
    """error_target's radiance behind a sample reads an envmap's largest texel (times its scale): here one
    texel of 7.5 among values below 3, scale 2, gives 15 (the bitmap's own maximum, as Mitsuba stores the
    texels unscaled). Read once per data array (a render per frame copied the whole texture to float64 on
    the host): new texels through params.update() are read anew (a texel of 9: 18)."""
    import drjit as dr

    from rcq.renderer import environment_bound

    img = np.random.default_rng(1).uniform(0, 3, (16, 32, 3)).astype(np.float32)
    img[5, 7, 1] = 7.5
    scene = mi.load_dict({"type": "scene", "e": {"type": "envmap", "bitmap": mi.Bitmap(img), "scale": 2.0}})
    assert environment_bound(scene) == 15.0 and environment_bound(scene) == 15.0
    params = mi.traverse(scene)
    data = np.array(params["e.data"])
    data[3, 4, 0] = 9.0
    params["e.data"] = mi.TensorXf(data)
    params.update()
    assert environment_bound(scene) == 18.0
    assert dr.width(params["e.data"].array) == data.size
