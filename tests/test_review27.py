r"""A researcher's review of rcq's reports (``rcq compare``, ``rcq precision``, ``rcq fit``) on their own
scenes and target images: the numbers checked against an independent computation, target images in odd
formats and sizes. Each test's docstring says what the user did, what happened before and what happens
now, with the numbers measured."""

from __future__ import annotations

import json

import numpy as np  # noqa: F401  (the later tests)

from rcq.cli import main
from tests.conftest import homogeneous_cube_xml


def test_compare_res_sets_the_longer_side_and_keeps_the_films_aspect_ratio(tmp_path, capsys):
    """A user runs ``rcq compare scene.xml --res 16`` on a scene whose film is 64x32 (no ``res`` default),
    and another whose film is 24x48. Before, both films were made 16x16 (the report said "at 16x16",
    ``compare.json``'s key: film [16, 16]): the view stretched, a different image from the scene's. Now
    ``--res`` is the longer side and the aspect ratio is kept: 16x8 and 8x16 (the loaded films, and the
    report's line). A scene with a ``res`` default whose film is ``$res`` x ``$res`` stays square."""
    from rcq.io.scene import load_scene_with

    wide = homogeneous_cube_xml(tmp_path / "wide.xml", width=64, height=32)
    tall = homogeneous_cube_xml(tmp_path / "tall.xml", width=24, height=48)
    assert list(load_scene_with(wide, size=16).sensors()[0].film().size()) == [16, 8]
    assert list(load_scene_with(tall, size=16).sensors()[0].film().size()) == [8, 16]
    odd = homogeneous_cube_xml(tmp_path / "odd.xml", width=100, height=1)  # a line camera keeps one row
    assert list(load_scene_with(odd, size=16).sensors()[0].film().size()) == [16, 1]
    text = (tmp_path / "wide.xml").read_text(encoding="utf-8")
    (tmp_path / "named.xml").write_text(text.replace('<scene version="3.0.0">', '<scene version="3.0.0">'
                                                     '<default name="w" value="60"/>').replace('"64"', '"$w"'),
                                        encoding="utf-8")
    # a $name width: read from the scene's default, or from -D
    assert list(load_scene_with(str(tmp_path / "named.xml"), size=12).sensors()[0].film().size()) == [12, 6]
    assert list(load_scene_with(str(tmp_path / "named.xml"), {"w": 16}, size=12).sensors()[0].film().size()) \
        == [6, 12]
    out = tmp_path / "cmp"
    assert main(["compare", wide, "-o", str(out), "--quick", "--res", "16"]) in (0, 1)
    said = capsys.readouterr().out
    assert json.loads((out / "compare.json").read_text(encoding="utf-8"))["key"]["film"] == [16, 8]
    assert "at 16x8" in said, said


def test_a_fit_target_exr_with_alpha_is_taken_over_black_or_refused(tmp_path, capsys):
    """The user cut their target out as an EXR (R, G, B premultiplied by A, OpenEXR's convention; A 0 on
    the left 6 columns, colour 0 there) and ran ``rcq fit demo cut.exr -D res=16``. Before: the alpha was
    dropped without a word and the fit ran on the black R, G, B against a render over demo's sky (a PNG
    cut-out was refused). Now, consistently for EXR and PNG: refused where the scene's background is not
    black (demo's constant sky), naming the file and the 96 of 256 pixels not opaque; taken as the picture
    over black where the scene has no environment (EXR: R, G, B as they are, 0.5 where A = 1; PNG: the
    linear colour times its straight alpha, 0.5 * 0.5). rcq render's own EXR with raycast's opacity AOV
    as A (its colour over the sky already, opacity below 1 on all 256 pixels) is marked in its header
    and read as before."""
    import imageio.v3 as iio
    import pytest

    from rcq.analysis import fit
    from rcq.io import images as io
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    rgba = np.full((16, 16, 4), 0.5, np.float32)
    rgba[..., 3] = 1.0
    rgba[:, :6] = 0.0
    io.write_exr(str(tmp_path / "cut.exr"), rgba)
    with pytest.raises(fit.OptionError, match=r"cut.exr.*96 of 256 pixels not fully opaque.*premultiplied"):
        fit.read_targets([str(tmp_path / "cut.exr")], [sensor])
    assert main(["fit", "demo", str(tmp_path / "cut.exr"), "-D", "res=16", "-o", str(tmp_path / "out"),
                 "--iterations", "1", "-q"]) == 2
    assert "not fully opaque" in capsys.readouterr().err
    t = fit.read_targets([str(tmp_path / "cut.exr")], [sensor], black_background=True)[0]
    assert t.shape == (16, 16, 3) and t[0, 0, 0] == 0.0 and t[0, 10, 0] == 0.5
    png = np.full((16, 16, 4), 255, np.uint8)
    png[:, :6, 3] = 128
    iio.imwrite(tmp_path / "cut.png", png)
    t = fit.read_targets([str(tmp_path / "cut.png")], [sensor], black_background=True)[0]
    assert abs(t[0, 0, 0] - 128 / 255) < 1e-6 and t[0, 10, 0] == 1.0
    assert main(["render", "demo", "-D", "res=16", "--raycast", "opacity_aov=true", "-o",
                 str(tmp_path / "own.exr"), "-q"]) == 0
    alpha, marked = io.read_exr_alpha(str(tmp_path / "own.exr"))
    assert marked and np.count_nonzero(alpha < 1) > 100
    own = fit.read_targets([str(tmp_path / "own.exr")], [sensor])[0]
    assert np.array_equal(own, io.read_exr(str(tmp_path / "own.exr"))[..., :3])


def _padded_ct(path):
    """A CT-like scan (Hounsfield units) of 24x32x32 voxels: air -1000, a soft-tissue cylinder 40 with a bone
    core 700, and outside the scanner's circular field of view the padding value -32768 (30.1 % of the
    voxels), as DICOM's Pixel Padding Value fills it."""
    z, y, x = np.mgrid[0:24, 0:32, 0:32]
    r = np.hypot(x - 15.5, y - 15.5)
    d = np.full((24, 32, 32), -1000, np.int16)
    d[r < 8], d[r < 4], d[r > 15] = 40, 700, -32768
    np.save(path, d)
    return str(path)


def test_a_scans_reported_range_leaves_the_scanners_padding_out(tmp_path):
    """The user's CT has -32768 outside the scanner's field of view (30.1 % of the voxels) and they run
    ``rcq scene ct.npy -o ct.xml``, then ``rcq render ct.npy --tf tf.json`` with a TF written for data
    scaled to [0, 1]. Before: the scene's comment said "values -32768 to 700" and the warning "the data
    spans [-32768, 700]": the padding, not the scan. Now: "values -1000 to 700; 30.1% of the voxels hold
    -32768, the scanner's padding, left out of that range", and the warning "the data spans [-1000, 700]
    (and 30.1% of the voxels hold -32768, ...)". A scan without such a padding (its minimum -1000) reads as
    before."""
    from rcq.optics import transfer
    from rcq.scan import check
    from rcq.scan.render import prepare

    ct = _padded_ct(tmp_path / "ct.npy")
    said = prepare(ct, res=8, warn=lambda *a, **k: None).comment()
    assert "values -1000 to 700; 30.1% of the voxels hold -32768, the scanner's padding" in said, said
    data = np.load(ct)
    tf = transfer.from_json({"type": "linear", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]]})
    lines = check.tf_warnings(data, tf)
    assert lines and all("the data spans [-1000, 700] (and 30.1% of the voxels hold -32768" in w for w in lines), \
        lines
    plain = np.where(data == -32768, -1000, data).astype(np.int16)
    assert check.own_range(plain) == (-1000.0, 700.0, None, 0.0)
    assert check.range_text(plain) == "values -1000 to 700"
