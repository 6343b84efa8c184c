"""Presets, the field's TF forms, and the warnings when a TF cannot show the data."""

import json

import matplotlib
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.optics import transfer
from rcq.scan import presets
from rcq.scan.check import tf_warnings


def test_color_opacity_equals_both_curves(rng):
    color = np.c_[np.sort(rng.uniform(-1000, 1000, 5)), rng.uniform(0, 1, (5, 3))]
    opacity = np.c_[np.sort(rng.uniform(-1200, 1200, 4)), rng.uniform(0, 1, 4)]
    tf = transfer.color_opacity_tf(color, opacity)
    v = rng.uniform(-1500, 1500, 2000)
    rgb, a = tf.eval_ref(v)
    for j in range(3):
        np.testing.assert_allclose(rgb[:, j], np.interp(v, color[:, 0], color[:, j + 1]), atol=1e-12)
    np.testing.assert_allclose(a, np.interp(v, opacity[:, 0], opacity[:, 1]), atol=1e-12)
    c_k, a_k = tf.eval(mi.Float(v.astype(np.float32)))  # the kernel agrees with the twin
    np.testing.assert_allclose(np.array(a_k), a, atol=1e-4)


def test_colormap_follows_matplotlib_within_8bit_levels():
    tf = transfer.colormap_tf("viridis", (-100, 300), [[0, 0], [300, 0.5]])
    v = np.linspace(-100, 300, 1001)
    rgb, a = tf.eval_ref(v)
    ref = matplotlib.colormaps["viridis"]((v + 100) / 400)[:, :3]
    # matplotlib looks its 256-entry table up (nearest); the TF joins 17 of its colours linearly
    assert np.abs(rgb - ref).max() < 3 / 255 and len(tf.points) <= 33
    np.testing.assert_allclose(a, np.interp(v, [0, 300], [0, 0.5]))
    with pytest.raises(OptionError, match="matplotlib colour map"):
        transfer.colormap_tf("no-such-map", (0, 1), [[0, 1]])


def test_window_level_ramp():
    tf = transfer.window_level_tf(window=400, level=40, alpha=0.8)
    _, a = tf.eval_ref(np.array([-1000, -160, 40, 240, 3000]))
    np.testing.assert_allclose(a, [0, 0, 0.4, 0.8, 0.8])
    obj = transfer.from_json({"type": "window_level", "window": 400, "level": 40, "alpha": 0.8})
    np.testing.assert_array_equal(obj.points, tf.points)
    with pytest.raises(OptionError, match="'window' must be > 0"):
        transfer.window_level_tf(0, 40)


def test_ct_bone_is_slicers_preset_in_hu():
    p = presets.load("ct-bone")
    tf, info = presets.resolve(p, np.zeros((2, 2, 2)))
    assert p.units == "data" and "CT-Bone" in p.source and "presets.xml" in p.source
    # 3D Slicer's CT-Bone scalarOpacity: -3024 0, -16.4458 0, 641.385 0.715686, 3071 0.705882
    _, a = tf.eval_ref(np.array([-1000.0, -16.4458, 641.385, 3071.0]))
    np.testing.assert_allclose(a, [0, 0, 0.715686, 0.705882])
    assert p.shading["shading"] == "phong" and p.shading["shininess"] == 10


@pytest.mark.parametrize("name", [n for n in presets.names() if n != "auto"])
def test_every_preset_loads_and_names_its_source(name):
    p = presets.load(name)
    assert p.source and p.description
    tf, _ = presets.resolve(p, np.arange(1000, dtype=np.float64).reshape(10, 10, 10))
    assert isinstance(tf, transfer.LinearTF)


def test_percentiles_are_of_the_voxels_above_the_minimum():
    data = np.zeros((10, 10, 10))
    data.flat[500:] = np.arange(1, 501)  # half background, then 1..500
    p = presets.from_json({"tf": {"type": "linear", "points": [[50, 1, 1, 1, 0], [100, 1, 1, 1, 1]]},
                           "units": "percentile"})
    tf, info = presets.resolve(p, data)
    np.testing.assert_allclose(tf.points[:, 0], [np.percentile(np.arange(1, 501), 50), 500])
    assert info["resolved"]["points"][0][0] == pytest.approx(250.5)


def test_auto_tells_ct_from_mr():
    ct = np.full((4, 4, 4), -1024.0)
    ct[1:3, 1:3, 1:3] = 700
    assert presets.load("auto", ct).name == "ct-bone"
    assert presets.load("auto", np.abs(ct)).name == "mr-generic"


def test_preset_and_tf_json_files(tmp_path):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"type": "colormap", "colormap": "bone", "range": [0, 10], "opacity": [[0, 0], [10, 1]]}),
                 encoding="utf-8")
    assert presets.load(str(f)).units == "data"
    f.write_text("{not json", encoding="utf-8")
    with pytest.raises(OptionError, match="not valid JSON"):
        presets.load(str(f))
    with pytest.raises(OptionError, match="'preset' must be one of"):
        presets.load("ct-bones")


def test_warning_when_no_voxel_has_opacity():
    # A TF for data scaled to [0, 1] on a CT volume of air (-1000 HU): nothing shows.
    data = np.full((8, 8, 8), -1000.0)
    tf = transfer.LinearTF([[0.2, 1, 1, 1, 0], [0.7, 1, 1, 1, 0.3], [1.0, 1, 1, 1, 0.0]])
    (w,) = tf_warnings(data, tf)
    assert "no voxel falls where the transfer function has opacity" in w
    assert "[-1000, -1000]" in w and "[0.2, 1]" in w


def test_warning_when_the_box_is_opaque_and_units_differ():
    # The MNI TF on HU: every voxel above 1 is 0.9 opaque, the faces included: an opaque white block.
    rng = np.random.default_rng(1)
    data = rng.uniform(-1000, 1200, (16, 16, 16))
    data[0], data[-1], data[:, 0], data[:, -1], data[:, :, 0], data[:, :, -1] = (40,) * 6
    tf = transfer.LinearTF([[0, 0, 0, 0, 0], [0.7, 1, 0.9, 0.8, 0.3], [1.0, 1, 1, 1, 0.9]])
    ws = tf_warnings(data, tf)
    assert len(ws) == 2
    assert "faces" in ws[0] and "box's surface" in ws[0]
    assert "other units" in ws[1] and "the data spans [-999.789, 1199.54]" in ws[1]


def test_no_warning_when_the_tf_fits(rng):
    data = rng.uniform(0, 1, (16, 16, 16))
    assert tf_warnings(data, transfer.LinearTF([[0, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]])) == []
