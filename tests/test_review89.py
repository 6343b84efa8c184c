"""Review 89: a volume-rendering researcher's own files through rcq's command line and Python API (a NIfTI,
NRRD, .vol and .npy of their own, transfer functions from files a user writes, sweeps interrupted and resumed,
rcq fit on their targets)."""

import json

import numpy as np
import pytest

import rcq.cli as cli
from rcq.errors import OptionError

TINY = float(np.finfo(np.float32).tiny)  # float32's smallest normal: the CPU backend flushes smaller ones to 0


def _ct(tmp_path, name="ct.nii.gz"):
    """A 20 x 16 x 12 int16 'CT' in HU (air -1000, an ellipsoid of 40 with a rod of 1000), 1 x 1.2 x 2 mm."""
    import nibabel as nib

    x, y, z = np.meshgrid(np.arange(20), np.arange(16), np.arange(12), indexing="ij")
    hu = np.full(x.shape, -1000, np.int16)
    r = ((x - 10) / 9) ** 2 + ((y - 8) / 7) ** 2 + ((z - 6) / 5) ** 2
    hu[r < 1] = 40
    hu[(r < 1) & ((y - 5) ** 2 + (z - 4) ** 2 < 4)] = 1000
    path = tmp_path / name
    nib.save(nib.Nifti1Image(hu, np.diag([1.0, 1.2, 2.0, 1.0])), str(path))
    return path


def _pv(tmp_path, preset: dict, name="pv.json"):
    path = tmp_path / name
    path.write_text(json.dumps([{"ColorSpace": "RGB", "Name": "mine", **preset}]), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------------------------------
# 1. transfer functions from files a user writes


def test_a_paraview_step_at_zero_renders(tmp_path, capsys):
    """A user's ParaView preset has a colour step at 0: two RGBPoints at x = 0 (-1000 black, 0 orange, 0 grey,
    1000 white), as ParaView keeps them (AllowDuplicateScalars); ``rcq render ct.nii.gz --preset pv.json``.
    Before: the second point was nudged up by one float32 step, from 0 to 1.4e-45, a subnormal the CPU backend
    flushes to 0, and the render was refused: "control points 2 and 3 of 'tf_points' (values 0.0 and
    1.40129846e-45) round to the same float32 value 0.0 ... merge the two points or move one" (points the user
    never wrote; a step at 5 rendered). Now it goes to float32's smallest normal, 1.18e-38: every value is 0
    or normal, strictly increasing, and the scan renders (exit 0)."""
    from rcq.scan import foreign

    pts = [-1000, 0, 0, 0, 0, 0.8, 0.4, 0.3, 0, 0.2, 0.4, 0.3, 1000, 1, 1, 1]
    out = foreign.from_paraview([{"Name": "step", "RGBPoints": pts}], "pv.json")
    xs = np.array([row[0] for row in out["tf"]["color"]])
    assert xs.tolist() == [-1000.0, 0.0, TINY, 1000.0]
    assert np.all((xs == 0) | (np.abs(xs) >= TINY)) and np.all(np.diff(xs.astype(np.float32)) > 0)
    assert [row[1:] for row in out["tf"]["color"]][1:3] == [[0.8, 0.4, 0.3], [0.2, 0.4, 0.3]]  # the step kept
    # a step just below 0: from -tiny the next value the kernel tells apart is 0 (not -1.4e-45)
    out = foreign.from_paraview([{"Name": "neg", "RGBPoints": [-1, 0, 0, 0, -TINY, 1, 1, 1, -TINY, 0, 0, 1,
                                                                1, 1, 1, 1]}], "pv.json")
    assert [row[0] for row in out["tf"]["color"]] == [-1.0, -TINY, 0.0, 1.0]
    ct, pv = _ct(tmp_path), _pv(tmp_path, {"RGBPoints": pts})
    assert cli.main(["render", str(ct), "--preset", str(pv), "--res", "16", "-o", str(tmp_path / "x.png"),
                     "-q"]) == 0, capsys.readouterr().err
    assert (tmp_path / "x.png").is_file()


@pytest.mark.parametrize(("preset", "said"), [
    ({"RGBPoints": [-1000, 0, 0, 0, 0, 0.8, 0.4, 0.3, 1000, 1, 1, 1], "Points": [-1000, 0, 0.5, 0, 0, 1.5, 0.5, 0,
                                                                               1000, 0.9, 0.5, 0]},
     "ParaView preset 'mine': 'Points' point 2 (x 0): its opacity must lie in [0, 1] (got 1.5)"),
    ({"RGBPoints": [-1000, 0, 0, 0, 0, 1.8, 0.4, 0.3, 1000, 1, 1, 1]},
     "ParaView preset 'mine': 'RGBPoints' point 2 (x 0): its colour must lie in [0, 1] (got 1.8, 0.4, 0.3)"),
    ({"RGBPoints": [-1000, 0, 0, 0, float("nan"), 0.8, 0.4, 0.3, 1000, 1, 1, 1]},
     "ParaView preset 'mine': 'RGBPoints' point 2 (nan, 0.8, 0.4, 0.3) holds a number that is not finite"),
    ({"RGBPoints": [-1000, 0, 0, 0, 1000, 1, 1, 1], "Points": [-1000, 0, 0.5, 0, 1000, float("nan"), 0.5, 0]},
     "ParaView preset 'mine': 'Points' point 2 (1000, nan, 0.5, 0) holds a number that is not finite"),
])
def test_a_paraview_preset_out_of_range_names_its_point_as_written(tmp_path, preset, said):
    """A user's ParaView preset (JSON, as its Color Map Editor exports it) with an opacity of 1.5 in 'Points',
    a colour 1.8 in 'RGBPoints', or a NaN value (``json.dumps`` writes NaN). Before: "transfer function: 'the
    colours or opacities of 'opacity'' must lie in [0, 1] (got [[0.0], [1.5], [0.9]])" (the preset, its key
    and its point unnamed, quotes inside quotes), the colour likewise, and the NaN at RGBPoints' point 2 as
    "'color' must be finite (row 3: [nan, ...])" (row 3 of the sorted curve: NaN sorts last). Now the file,
    the preset, its key and the point's number in the file, with the numbers at fault."""
    from rcq.scan import presets

    path = _pv(tmp_path, preset)
    with pytest.raises(OptionError) as exc:
        presets.load(str(path))
    assert str(exc.value) == f"{path}: {said}"


@pytest.mark.parametrize(("points", "said"), [
    ('<Point x="-1000" o="0" r="0" g="0" b="0"/><Point x="0" o="1.5" r="0.8" g="0.4" b="0.3"/>',
     "its Point 2 (x = 0) has o = 1.5; colours and opacities lie in [0, 1]"),
    ('<Point x="-1000" o="0" r="0" g="0" b="0"/><Point x="0" o="0.5" g="0.4" b="0.3"/>',
     "its Point 2 has no 'r' (each Point needs x, r, g, b, and o for an opacity curve)"),
    ('<Point x="-1000" o="0" r="0" g="0" b="0"/><Point x="0" o="0.5" r="1.2" g="0.4" b="0.3"/>',
     "its Point 2 (x = 0) has r = 1.2; colours and opacities lie in [0, 1]"),
])
def test_a_paraview_xml_colour_map_names_its_point_at_fault(tmp_path, points, said):
    """A user's ParaView XML colour map (``<ColorMaps><ColorMap name="mine">`` with ``<Point x o r g b/>``s,
    as ParaView's Save Color Map writes them) with an opacity o of 1.5 on its second Point, a Point without its
    r, or an r of 1.2. Before: "transfer function: 'opacity' row 2 (value 0): its opacity must lie in [0, 1]"
    (the file and the map unnamed), the missing r as "'color' must be finite (row 2: [0.0, nan, 0.4, 0.3])", and
    r = 1.2 as "'the colours or opacities of 'color'' must lie in [0, 1]". Now the file, the map, the Point as
    numbered in the file, and the attribute. The same o="1.5" on every Point, which ParaView reads no opacity
    from (it takes its default ramp), is not refused."""
    from rcq.scan import foreign

    path = tmp_path / "pv.xml"
    path.write_text(f'<ColorMaps><ColorMap name="mine" space="RGB">{points}<Point x="1000" o="0.9" r="1" g="1" '
                    'b="1"/></ColorMap></ColorMaps>', encoding="utf-8")
    with pytest.raises(OptionError) as exc:
        foreign.read_xml(str(path))
    assert str(exc.value) == f"{path}: ParaView ColorMap 'mine': {said}"
    path.write_text('<ColorMaps><ColorMap name="mine" space="RGB"><Point x="0" o="1.5" r="0" g="0" b="0"/>'
                    '<Point x="1" o="1.5" r="1" g="1" b="1"/></ColorMap></ColorMaps>', encoding="utf-8")
    assert foreign.read_xml(str(path))["tf"]["opacity"] == [[0.0, 0.0], [1.0, 1.0]]  # ParaView's default ramp


def test_a_preset_file_with_a_bad_tf_is_named(tmp_path, capsys):
    """A user renders with two of their TF files, ``--preset ct_op.json`` (a linear TF with an opacity of 1.2)
    and ``--preset mine.vp`` (Slicer's volume property, its last scalar-opacity point 1.2). Before: "transfer
    function: control point 2 (value 0): alpha must lie in [0, 1] (got 1.2)", which file unsaid (the code's
    comment promised "with the file's name in the error"). Now the message starts with the file's name."""
    ct = _ct(tmp_path)
    (tmp_path / "ct_op.json").write_text(json.dumps({"type": "linear", "points": [[-1000, 0, 0, 0, 0],
                                                                                    [0, 0.8, 0.4, 0.3, 1.2]]}))
    (tmp_path / "mine.vp").write_text("1\n1\n0.7\n0.1\n0.2\n10\n8 -1000 0 0 0.02 500 0.5 1000 1.2\n"
                                      "4 0 1 255 1\n12 -1000 0 0 0 0 0.8 0.4 0.3 1000 1 1 1\n")
    for name, said in (("ct_op.json", "transfer function: control point 2 (value 0): alpha must lie in [0, 1] "
                                      "(got 1.2)"),
                       ("mine.vp", "transfer function: 'opacity' row 4 (value 1000): its opacity must lie in "
                                   "[0, 1] (got 1.2)")):
        path = tmp_path / name
        assert cli.main(["render", str(ct), "--preset", str(path), "--res", "8", "-o", str(tmp_path / "x.png")]) == 2
        assert capsys.readouterr().err.strip() == f"rcq: error: {path}: {said}"


def test_a_colour_opacity_tf_out_of_range_names_its_row(tmp_path):
    """A TF file of rcq's colour/opacity form, ``{"type": "color_opacity", "color": [...], "opacity": [[-1000,
    0], [0, 1.1], [1000, 0.8]]}``, as ``--preset tf.json``. Before: "'the colours or opacities of 'opacity''
    must lie in [0, 1] (got [[0.0], [1.1], [0.8]])". Now: "'opacity' row 2 (value 0): its opacity must lie in
    [0, 1] (got 1.1)", and a colour likewise."""
    from rcq.optics import transfer

    with pytest.raises(OptionError, match=r"^transfer function: 'opacity' row 2 \(value 0\): its opacity must lie in "
                                          r"\[0, 1\] \(got 1\.1\)$"):
        transfer.from_json({"type": "color_opacity", "color": [[-1000, 0, 0, 0], [1000, 1, 1, 1]],
                            "opacity": [[-1000, 0], [0, 1.1], [1000, 0.8]]})
    with pytest.raises(OptionError, match=r"^transfer function: 'color' row 1 \(value -1000\): its colour must lie "
                                          r"in \[0, 1\] \(got -0\.5, 0, 0\)$"):
        transfer.from_json({"type": "color_opacity", "color": [[-1000, -0.5, 0, 0], [1000, 1, 1, 1]],
                            "opacity": [[-1000, 0], [1000, 0.8]]})


def test_a_json_tf_of_inline_points_or_without_its_type(tmp_path, capsys):
    """Users write a linear TF file three ways besides rcq's form: the points as the inline text they used with
    --raycast, ``{"type": "linear", "points": "-1000 0 0 0 0; 1000 1 1 1 0.9"}``; the rows alone, ``[[-1000, 0,
    0, 0, 0], [1000, 1, 1, 1, 0.9]]``; or ``{"points": [...]}`` without its type. Before: "'points' must be
    numbers: could not convert string to float: '-1000 0 0 0 0; 1000 1 1 1 0.9'"; "a preset must be a JSON
    object" (as --raycast tf=: "must be an object with a 'type' of ..."); "a preset needs a 'tf'". Now the
    inline text is read as tf_points is (the same TF as the rows: the scan renders bit for bit alike), and the
    other two say they hold a linear TF's points without its type, and what to write."""
    from rcq.optics import transfer

    text = transfer.from_json({"type": "linear", "points": "-1000 0 0 0 0; 0 0.8 0.4 0.3 0.02; 1000 1 1 1 0.9"})
    rows = transfer.from_json({"type": "linear", "points": [[-1000, 0, 0, 0, 0], [0, 0.8, 0.4, 0.3, 0.02],
                                                             [1000, 1, 1, 1, 0.9]]})
    np.testing.assert_array_equal(np.asarray(text.points), np.asarray(rows.points))
    ct = _ct(tmp_path)
    hint = ("it holds a linear TF's control points without its type: write {\"type\": \"linear\", \"points\": "
            "[[value, r, g, b, alpha], ...]}")
    for name, obj in (("rows.json", [[-1000, 0, 0, 0, 0], [1000, 1, 1, 1, 0.9]]),
                      ("untyped.json", {"points": [[-1000, 0, 0, 0, 0], [1000, 1, 1, 1, 0.9]]})):
        path = tmp_path / name
        path.write_text(json.dumps(obj), encoding="utf-8")
        assert cli.main(["render", str(ct), "--preset", str(path), "--res", "8", "-o", str(tmp_path / "x.png")]) == 2
        assert capsys.readouterr().err.strip().endswith(hint)
        with pytest.raises(OptionError) as exc:
            transfer.from_json(obj)
        assert "must be an object with a 'type' of" in str(exc.value) and str(exc.value).endswith("; " + hint)
    images = []
    for name, pts in (("text.json", "-1000 0 0 0 0; 0 0.8 0.4 0.3 0.02; 1000 1 1 1 0.9"),
                      ("rows.json", [[-1000, 0, 0, 0, 0], [0, 0.8, 0.4, 0.3, 0.02], [1000, 1, 1, 1, 0.9]])):
        (tmp_path / name).write_text(json.dumps({"type": "linear", "points": pts}), encoding="utf-8")
        out = tmp_path / f"{name}.exr"
        assert cli.main(["render", str(ct), "--preset", str(tmp_path / name), "--res", "8", "-o", str(out)]) == 0
        images.append(out.read_bytes())
    assert images[0] == images[1]


def test_a_tf_table_from_a_spreadsheet_is_refused_saying_what_is_read(tmp_path, capsys):
    """A user writes their TF as a spreadsheet's CSV (``value,r,g,b,a`` and three rows) and renders a scan with
    ``--preset tf.csv`` and a scene with ``--raycast tf=tf.csv``. Before: "preset file 'tf.csv' is not valid
    JSON: Expecting value: line 1 column 1 (char 0)" (what rcq does read left unsaid), and "raycast: 'tf' must
    be one of 'none', 'linear', 'window', 'levoy' or a .json file". Now both say that a table is not a TF file
    rcq reads, the JSON form to write its rows in, and the inline tf_points form for each command, which
    renders the same rows (exit 0)."""
    table = tmp_path / "tf.csv"
    table.write_text("value,r,g,b,a\n-1000,0,0,0,0\n0,0.8,0.4,0.3,0.02\n1000,1,1,1,0.9\n", encoding="utf-8")
    ct = _ct(tmp_path)
    assert cli.main(["render", str(ct), "--preset", str(table), "--res", "16", "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert f"rcq: error: preset file {str(table)!r} is a table (.csv), which rcq does not read as a transfer " \
           "function: write its rows as a JSON TF, {\"type\": \"linear\", \"points\": [[value, r, g, b, alpha], " \
           "...]}" in err and err.strip().endswith("--raycast tf=linear --raycast 'tf_points=value r g b alpha; ...'")
    assert cli.main(["render", "demo", "-D", "res=8", "--raycast", f"tf={table}", "-o", str(tmp_path / "y.png")]) == 2
    err = capsys.readouterr().err
    assert f"rcq: error: raycast: 'tf' = {str(table)!r} is a table (.csv)" in err
    # (review104: a refusal of the scene's options ends by naming the -D values it was loaded with)
    assert err.strip().endswith('tf=linear with tf_points="value r g b alpha; ..." '
                                '(the scene loaded with -D res=8)'), err
    # the inline form the refusal gives renders the table's rows over the preset's TF
    assert cli.main(["render", str(ct), "--res", "16", "-o", str(tmp_path / "z.png"), "-q", "--raycast", "tf=linear",
                     "--raycast", "tf_points=-1000 0 0 0 0; 0 0.8 0.4 0.3 0.02; 1000 1 1 1 0.9"]) == 0


def test_a_linear_tf_row_of_four_numbers_is_named(tmp_path):
    """A user's linear TF file leaves the red out of its second row: ``"points": [[-1000, 0, 0, 0, 0], [0, 0.8,
    0.4, 0.02], [1000, 1, 1, 1, 0.9]]``. Before: "transfer function: 'points' must be numbers: setting an array
    element with a sequence. The requested array has an inhomogeneous shape after 1 dimensions. The detected
    shape was (3,) + inhomogeneous part." (NumPy's words). Now: "'points' row 2 ([0, 0.8, 0.4, 0.02]) has 4
    numbers; each row is 5: value r g b alpha"; a word in a row ("red") names its row too. Every row short
    (shape (3, 4)) keeps its message."""
    from rcq.optics import transfer

    with pytest.raises(OptionError, match=r"^transfer function: 'points' row 2 \(\[0, 0\.8, 0\.4, 0\.02\]\) has 4 "
                                          r"numbers; each row is 5: value r g b alpha$"):
        transfer.from_json({"type": "linear", "points": [[-1000, 0, 0, 0, 0], [0, 0.8, 0.4, 0.02],
                                                      [1000, 1, 1, 1, .9]]})
    with pytest.raises(OptionError, match=r"^transfer function: 'points' row 2 \(\[0, 'red', 0\.4, 0\.3, 0\.02\]\) "
                                          r"must be 5 numbers \(value r g b alpha\)$"):
        transfer.from_json({"type": "linear", "points": [[-1000, 0, 0, 0, 0], [0, "red", 0.4, 0.3, 0.02]]})
    with pytest.raises(OptionError, match=r"got shape \(3, 4\)"):
        transfer.from_json({"type": "linear", "points": [[-1000, 0, 0, 0], [0, 0.8, 0.4, 0.02], [1000, 1, 1, 0.9]]})


# ---------------------------------------------------------------------------------------------------------
# 2. rcq fit on a user's targets


def test_fit_names_the_default_that_sizes_the_film_to_the_targets(tmp_path, capsys):
    """A user renders a 24x24 target of the bundled demo and fits with ``rcq fit demo target.png -D res=16``
    (the film 16x16), then the scene ``rcq scene`` wrote for their scan (film ``$width`` x ``$res``, width
    defaulting to ``$res``) with a 20x12 target. Before: "fit: target.png is 24x24 pixels but the film is 16x16:
    render the targets at the film's size or set the film's width and height" (the XML's film says ``$res``:
    what to set was left to find). Now "... or give the film theirs: -D res=24", and for the scan's scene
    "-D width=20 -D res=12", which then fits (exit 0); a square ``$res`` film and a 20x12 target: no flag to
    give, the old words."""
    from rcq.io.scene import film_size_flags
    from rcq.scenes import path as scene_path

    target = tmp_path / "target.png"
    assert cli.main(["render", "demo", "-D", "res=24", "-o", str(target), "-q"]) == 0
    capsys.readouterr()
    assert cli.main(["fit", "demo", str(target), "-D", "res=16", "-o", str(tmp_path / "fit"), "--iterations", "1",
                     "-q"]) == 2
    err = capsys.readouterr().err
    assert err.strip().endswith("is 24x24 pixels but the film is 16x16: render the targets at the film's size or "
                                "give the film theirs: -D res=24"), err
    assert film_size_flags(scene_path("demo.xml"), 20, 12) is None  # $res x $res: square only

    ct = _ct(tmp_path)
    xml = tmp_path / "mine" / "ct.xml"
    assert cli.main(["scene", str(ct), "-o", str(xml), "--res", "16"]) == 0
    assert film_size_flags(str(xml), 20, 12) == "-D width=20 -D res=12"
    assert film_size_flags(str(xml), 24, 24) == "-D res=24"
    wide = tmp_path / "wide.exr"
    assert cli.main(["render", str(xml), "-D", "width=20", "-D", "res=12", "-o", str(wide), "-q"]) == 0
    capsys.readouterr()
    assert cli.main(["fit", str(xml), str(wide), "-o", str(tmp_path / "fit2"), "--iterations", "1", "-q"]) == 2
    assert "is 20x12 pixels but the film is 16x16: render the targets at the film's size or give the film theirs: " \
           "-D width=20 -D res=12" in capsys.readouterr().err
    assert cli.main(["fit", str(xml), str(wide), "-D", "width=20", "-D", "res=12", "-o", str(tmp_path / "fit2"),
                     "--iterations", "1", "-q"]) == 0, capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------------
# 3. a user's own scans


def test_a_nifti_without_orientation_is_warned_of(tmp_path):
    """A user saves an array as NIfTI without an affine, ``nib.save(nib.Nifti1Image(data, None), 'ct.nii.gz')``
    (qform_code and sform_code 0, pixdim 0.8 x 1.2 x 2.5 mm), and renders its anterior view. rcq places it by
    nibabel's affine, diag(-0.8, 1.2, 2.5) (x along -i, y along +j); ITK's reader, which 3D Slicer uses, gives
    it LPS axes (measured here: direction identity in LPS, RAS y along -j): the two disagree about front and
    back. Before: nothing said. Now a warning that the file holds no orientation, what rcq assumed, that
    Slicer's differs, and how to write one; so too for an Analyze 7.5 pair (ana.hdr/.img), which holds no
    orientation; a file with a qform (code 1) or an sform (nibabel's default with an affine) says nothing."""
    import warnings

    import nibabel as nib
    import SimpleITK as sitk

    from rcq.io.readers import read_scan

    data = np.arange(6 * 5 * 4, dtype=np.int16).reshape(6, 5, 4)
    img = nib.Nifti1Image(data, None)
    img.header.set_zooms((0.8, 1.2, 2.5))
    bare = tmp_path / "bare.nii.gz"
    nib.save(img, str(bare))
    assert int(nib.load(str(bare)).header["qform_code"]) == int(nib.load(str(bare)).header["sform_code"]) == 0
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        scan = read_scan(str(bare))
    text = [str(w.message) for w in said]
    assert any("its header gives no orientation (qform_code and sform_code are 0)" in t and "ITK's reader (3D "
               "Slicer's) takes +j as posterior" in t and "img.set_qform(affine, code=1)" in t for t in text), text
    # what the warning says of each reader (the twins: nibabel's affine, ITK's direction in LPS)
    np.testing.assert_allclose(scan.direction, np.diag([-1.0, 1.0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(scan.spacing, [0.8, 1.2, 2.5], rtol=1e-6)
    itk_ras = np.diag([-1.0, -1.0, 1.0]) @ np.array(sitk.ReadImage(str(bare)).GetDirection()).reshape(3, 3)
    np.testing.assert_allclose(itk_ras, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)  # y: -j, against nibabel's +j
    # an Analyze 7.5 pair (SPM's older .hdr/.img) holds no orientation at all: the same guess, said so
    nib.save(nib.AnalyzeImage(data, np.diag([0.8, 1.2, 2.5, 1.0])), str(tmp_path / "ana.hdr"))
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        scan = read_scan(str(tmp_path / "ana.hdr"))
    text = [str(w.message) for w in said]
    assert any("its header gives no orientation (an Analyze 7.5 header, which holds none)" in t
               and "save it as NIfTI with its orientation" in t for t in text), text
    np.testing.assert_allclose(scan.direction, np.diag([-1.0, 1.0, 1.0]), atol=1e-12)
    itk = np.array(sitk.ReadImage(str(tmp_path / "ana.hdr")).GetDirection()).reshape(3, 3)
    np.testing.assert_allclose(np.diag([-1.0, -1.0, 1.0]) @ itk, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    for name, q, s in (("q.nii.gz", 1, 0), ("s.nii.gz", 0, 2), ("both.nii.gz", 1, 2)):
        img = nib.Nifti1Image(data, None)
        img.set_qform(np.diag([0.8, 1.2, 2.5, 1.0]), code=q)
        img.set_sform(np.diag([0.8, 1.2, 2.5, 1.0]), code=s)
        nib.save(img, str(tmp_path / name))
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            read_scan(str(tmp_path / name))
        assert not [w for w in said if "orientation" in str(w.message)], name


def _nhdr(folder, stem: str, data_file: str, raw: bytes, encoding: str):
    """A detached NRRD header ``stem.nhdr`` for a 5 x 4 x 3 int16 volume, naming ``data_file`` (written beside
    it), as teem's unu and 3D Slicer write them."""
    (folder / data_file).write_bytes(raw)
    head = ("NRRD0004\ntype: short\ndimension: 3\nspace: left-posterior-superior\nsizes: 5 4 3\n"
            "space directions: (0.8,0,0) (0,1.2,0) (0,0,2.5)\nspace origin: (0,0,0)\nendian: little\n"
            f"encoding: {encoding}\ndata file: {data_file}\n\n")
    path = folder / f"{stem}.nhdr"
    path.write_bytes(head.encode("utf-8"))
    return path


def test_a_gzipped_nrrd_data_file_is_read_through_its_header(tmp_path):
    """A user's NRRD as Slicer saves it compressed, ``ct.nhdr`` with ``encoding: gzip`` and ``data file:
    ct.raw.gz``, and they give the voxels' file: ``rcq render ct.raw.gz``. Before: "scan 'ct.raw.gz': not a known
    format; it is gzip-compressed: name it by what it holds (e.g. scan.nii.gz) or decompress it" (a plain
    ``ct.raw`` beside its ``.nhdr`` was and is read through the header). Now read through the header that names
    it: the voxels and spacing the header's; a ``.raw.gz`` that no header names is refused as before."""
    import gzip

    from rcq.errors import SceneError
    from rcq.io.readers import is_scan, read_scan

    vox = np.arange(60, dtype="<i2").reshape(3, 4, 5)  # (z, y, x): x fastest on disk
    _nhdr(tmp_path, "ct", "ct.raw.gz", gzip.compress(vox.tobytes()), "gzip")
    assert is_scan(str(tmp_path / "ct.raw.gz"))
    scan = read_scan(str(tmp_path / "ct.raw.gz"))
    np.testing.assert_array_equal(scan.data, vox)
    np.testing.assert_allclose(scan.spacing, [0.8, 1.2, 2.5])
    assert scan.format == "nhdr"
    (tmp_path / "other.raw.gz").write_bytes(gzip.compress(vox.tobytes()))
    with pytest.raises(SceneError, match="gzip-compressed"):
        read_scan(str(tmp_path / "other.raw.gz"))


@pytest.mark.parametrize("header", ["nrrd", "mhd"])
def test_a_detached_header_naming_a_non_ascii_data_file_is_read(tmp_path, header):
    """A user's scan of patient Müller, saved detached: ``müller.nhdr`` with ``data file: müller.raw`` (or a
    MetaImage ``müller.mhd`` with ``ElementDataFile = müller.raw``), the name in UTF-8 as the file system has
    it. ``rcq render müller.nhdr``. Before: "scan 'müller.nhdr' names its data file 'mÃ¼ller.raw', which does
    not exist (looked for '.../mÃ¼ller.raw')" (the header read as latin-1), though ITK reads the file; and
    ``rcq render müller.raw`` found no header naming it ("raw voxels ... need their layout"). Now both are
    read, the voxels the file's."""
    from rcq.io.readers import read_scan

    vox = np.arange(60, dtype="<i2").reshape(3, 4, 5)
    if header == "nrrd":
        path = _nhdr(tmp_path, "müller", "müller.raw", vox.tobytes(), "raw")
    else:
        (tmp_path / "müller.raw").write_bytes(vox.tobytes())
        path = tmp_path / "müller.mhd"
        path.write_bytes("ObjectType = Image\nNDims = 3\nDimSize = 5 4 3\nElementType = MET_SHORT\n"
                         "ElementSpacing = 0.8 1.2 2.5\nElementByteOrderMSB = False\n"
                         "ElementDataFile = müller.raw\n".encode("utf-8"))
    for given in (path, tmp_path / "müller.raw"):
        scan = read_scan(str(given))
        np.testing.assert_array_equal(scan.data, vox)
        np.testing.assert_allclose(scan.spacing, [0.8, 1.2, 2.5])


def test_a_numpy_archive_is_said_to_be_one_and_how_to_read_its_volume(tmp_path, capsys, monkeypatch):
    """A user saved their volume with ``np.savez('vol.npz', ct=hu)`` and renders it: ``rcq render vol.npz
    -o x.png --preset ct-bone``. Before: "--preset applies to a scan file (e.g. scan.nii.gz); for an XML scene
    edit it, ..." (the archive taken for an XML scene), and without flags "scene file 'vol.npz' is not valid
    XML: not well-formed (invalid token): line 1, column 2". Now both say it is a NumPy .npz archive of 1
    array ('ct') and the np.save line that makes the .npy rcq reads, which then renders (exit 0); another zip
    (a zipped DICOM export) is said to be a zip archive, to unpack."""
    import zipfile

    hu = np.full((6, 5, 4), -1000.0, np.float32)
    hu[1:5, 1:4, 1:3] = 400.0
    monkeypatch.chdir(tmp_path)
    np.savez("vol.npz", ct=hu)
    said = ("it is a NumPy .npz archive of 1 array ('ct'): rcq reads one volume as .npy, indexed [x, y, z]: "
            "np.save('scan.npy', np.load('vol.npz')['ct']), then rcq render scan.npy --spacing X,Y,Z")
    for flags in ([], ["--preset", "ct-bone"]):
        assert cli.main(["render", "vol.npz", "-o", "x.png", *flags]) == 2
        err = capsys.readouterr().err
        assert said in err and "applies to a scan file" not in err, err
    np.save("scan.npy", np.load("vol.npz")["ct"])  # the line the error gives
    assert cli.main(["render", "scan.npy", "--spacing", "1,1,1", "--res", "8", "-o", "x.png", "-q"]) == 0
    with zipfile.ZipFile("export.zip", "w") as z:
        z.writestr("DICOM/IM0001", b"\0" * 200)
    assert cli.main(["render", "export.zip", "-o", "x.png"]) == 2
    assert "it is a zip archive: unpack it (a DICOM series: give its folder" in capsys.readouterr().err


def test_a_folder_of_slices_says_how_to_stack_them(tmp_path, capsys):
    """A user's pipeline wrote one 2D .npy per slice (``slices/slice_000.npy`` ... ``slice_011.npy``), and they
    give the folder: ``rcq render slices -o x.png``. Before: "folder 'slices' holds no DICOM series" (nothing
    about the 12 files it does hold). Now it names them and gives the np.stack line that makes one [x, y, z]
    volume of them; that line's volume is the slices' (bit for bit) and renders. An empty folder keeps the old
    words."""
    import ast
    import glob

    from rcq.io.readers import read_scan

    vol = np.random.default_rng(3).normal(size=(7, 6, 12)).astype(np.float32)
    (tmp_path / "slices").mkdir()
    for k in range(vol.shape[2]):
        np.save(tmp_path / "slices" / f"slice_{k:03d}.npy", vol[:, :, k])
    folder = str(tmp_path / "slices")
    assert cli.main(["render", folder, "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert f"folder {folder!r} holds no DICOM series; it holds 12 .npy files (slice_000.npy ... slice_011.npy)" in err
    line = err[err.index("np.save("):err.index(", then rcq render")]
    pattern = __import__("re").search(r"glob\.glob\(('[^']*')\)", line).group(1)
    stacked = np.stack([np.load(f) for f in sorted(glob.glob(ast.literal_eval(pattern)))], axis=-1)  # the line
    np.testing.assert_array_equal(stacked, vol)
    np.save(tmp_path / "scan.npy", stacked)
    np.testing.assert_array_equal(read_scan(str(tmp_path / "scan.npy")).data, vol.transpose(2, 1, 0))
    (tmp_path / "empty").mkdir()
    assert cli.main(["render", str(tmp_path / "empty"), "-o", str(tmp_path / "x.png")]) == 2
    assert capsys.readouterr().err.strip().endswith("holds no DICOM series")


_NO_VARIANT_CHILD = r"""
import json, sys
import numpy as np
import rcq
import rcq.scenes
from rcq.io.readers import Scan
from rcq.io.scene import load_scene
from rcq.scan.render import prepare, render_scan
out = {}
data = np.full((4, 5, 6), -1000.0, np.float32)
data[1:3, 1:4, 1:5] = 500.0
prep = prepare(Scan(data=data, spacing=1.0, origin=(0, 0, 0), direction=np.eye(3)), preset="ct-bone", res=8)
for name, call in (("scan", lambda: render_scan(prep)), ("scene", lambda: load_scene(rcq.scenes.path("iso.xml")))):
    try:
        call()
        out[name] = "rendered"
    except Exception as exc:
        out[name] = f"{type(exc).__name__}: {exc}"
rcq.set_variant()
out["after"] = list(np.asarray(render_scan(prep)).shape)
print(json.dumps(out))
"""


def test_the_python_api_without_a_variant_says_to_set_one(tmp_path):
    """A user's script renders a NumPy volume with rcq's Python API, ``import rcq``, ``prepare(Scan(...))``,
    ``render_scan(prep)``, forgetting ``rcq.set_variant()`` (the README's snippet calls it). Before: "TypeError:
    __init__(): incompatible function arguments. The following argument types are supported: 1. __init__(self,
    variant: str) -> None; Invoked with types: mitsuba.parser.ParserConfig, NoneType" from Mitsuba's parser, and
    rcq.io.scene.load_scene "RuntimeError: No variant was set!". Now a BackendError naming the call and
    rcq.set_variant(); after it the same script renders (8 x 8 x 4)."""
    import os
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", _NO_VARIANT_CHILD], capture_output=True, text=True, timeout=300,
                         cwd=str(tmp_path),  # not the checkout: it hides the installed rcq
                         env={**os.environ, "RCQ_VARIANT": "",
                              "PYTHONPATH": os.path.dirname(os.path.dirname(os.path.abspath(cli.__file__)))})
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    said = "no Mitsuba variant is set: call rcq.set_variant() first"
    assert out["scan"].startswith("BackendError: rcq.scan render (load_scene): " + said), out
    assert out["scene"].startswith("BackendError: load_scene: " + said), out
    assert out["after"] == [8, 8, 4]


# ---------------------------------------------------------------------------------------------------------
# 4. sweeps into a user's folders


def test_a_sweep_into_a_folder_of_the_users_own_tables_names_them(tmp_path, capsys):
    """A user points a sweep at their analysis folder, which holds their own ``results.csv`` and
    ``results.json`` (no rcq sweep ever ran there) and a picture named ``samples_per_voxel-1.png``:
    ``rcq sweep iso --param samples_per_voxel=1,2 -o analysis``. Before: "sweep: 'analysis' holds a sweep of
    (an unrecorded scene), not of .../iso.xml; choose another folder or pass --fresh to replace it" (no sweep
    is there, and which files were meant was left to guess). Now: "has no sweep.json but holds files of a
    sweep's names (results.csv, results.json, samples_per_voxel-1.png), which this sweep would overwrite", and
    what --fresh does; nothing in the folder changes. A folder holding an earlier sweep's records without their
    keys keeps the old words (tests/test_sweep_keys.py)."""
    folder = tmp_path / "analysis"
    folder.mkdir()
    mine = {"results.csv": b"subject,score\n1,0.5\n", "results.json": b'{"mine": 1}', "notes.txt": b"x",
            "samples_per_voxel-1.png": b"\x89PNG not really"}
    for name, data in mine.items():
        (folder / name).write_bytes(data)
    rc = cli.main(["sweep", "iso", "--param", "samples_per_voxel=1,2", "-D", "res=8", "-o", str(folder), "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"rcq: error: sweep: {str(folder)!r} has no sweep.json but holds files of a sweep's names (results.csv, " \
           "results.json, samples_per_voxel-1.png), which this sweep would overwrite; choose another folder, or " \
           "pass --fresh" in err, err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == mine


def test_two_sweeps_alternated_in_one_folder_keep_their_images(tmp_path, capsys, monkeypatch):
    """A researcher alternates two sweeps of iso in one folder: ``--param samples_per_voxel=1,2``, then
    ``--param order=pre,post`` (the first's images set aside in earlier/), then the first again. Before: the
    third run rendered both images again ("[1/2] samples_per_voxel-1: 0.005 s ...") though earlier/ held them
    with matching keys, and the fourth likewise: every switch rendered the whole sweep. Now the third copies
    them back from earlier/ (said in a line) and keeps them ("done before, kept"), bit for bit the first run's;
    earlier/ keeps its copy, so a run at another -D (res 12) renders them again here while earlier/ still holds
    the res-8 images."""
    from rcq.analysis import sweep as sw
    from rcq.io import images as io
    from tests.conftest import no_figures

    # (session 37) each setting timed by one warm render, the figures empty files: the sweeps' times and figures
    # are not what this test reads (as tests/test_distributed.py's sweeps)
    monkeypatch.setattr(sw, "WARM_MIN", 1)
    monkeypatch.setattr(sw, "WARM_SECONDS", 0.0)
    no_figures(monkeypatch)
    out = tmp_path / "sw"

    def sweep(param, res="8"):
        assert cli.main(["sweep", "iso", "--param", param, "-D", f"res={res}", "-o", str(out)]) == 0
        return capsys.readouterr().out

    sweep("samples_per_voxel=1,2")
    first = {n: io.read_exr(str(out / f"samples_per_voxel-{n}.exr")) for n in (1, 2)}
    said = sweep("order=pre,post")
    assert "moved to" in said and not (out / "samples_per_voxel-1.exr").exists()
    said = sweep("samples_per_voxel=1,2")
    assert "2 images of this sweep's combinations copied back from" in said, said
    assert said.count("done before, kept") == 2, said
    for n in (1, 2):
        np.testing.assert_array_equal(io.read_exr(str(out / f"samples_per_voxel-{n}.exr")), first[n])
    said = sweep("order=pre,post")
    assert said.count("done before, kept") == 2, said
    said = sweep("samples_per_voxel=1,2", res="12")
    assert said.count("re-rendered") == 2 and io.read_exr(str(out / "samples_per_voxel-1.exr")).shape[0] == 12
    np.testing.assert_array_equal(io.read_exr(str(out / "earlier" / "samples_per_voxel-1.exr")), first[1])


@pytest.mark.parametrize("name", ["ct.nii", "ct.nii.gz"])
def test_a_nifti_cut_short_is_refused_not_filled_with_zeros(tmp_path, name):
    """A user's download of a CT stopped early: ``ct.nii`` holds 40000 of its 61792 bytes (or the .nii.gz its
    first two thirds). ``rcq render ct.nii``. Before: it rendered (exit 0): ITK's reader, measured here,
    reads such a file without a word, the missing voxels 0, so with scl_inter -1024 the last slices were air
    (-1024 where the scan is 40 and 1000); nibabel refuses it ("Expected 61440 bytes, got 39648 bytes").
    Now refused as cut short, with the sizes; the whole file reads as before."""
    import nibabel as nib
    import SimpleITK as sitk

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    x, y, z = np.meshgrid(np.arange(40), np.arange(32), np.arange(24), indexing="ij")
    stored = np.where((x + y + z) % 7 == 0, 1012, 532).astype(np.int16)  # HU 1000 and 40 at slope 2, -1024
    img = nib.Nifti1Image(stored, np.diag([0.8, 1.2, 2.5, 1.0]))
    img.header.set_slope_inter(2.0, -1024.0)
    whole = tmp_path / ("whole" + name[2:])
    nib.save(img, str(whole))
    np.testing.assert_array_equal(read_scan(str(whole)).data, (stored * 2.0 - 1024).transpose(2, 1, 0))
    cut = tmp_path / name  # the download's first bytes: a .nii.gz's gzip stream ends without its end marker
    cut.write_bytes(whole.read_bytes()[:len(whole.read_bytes()) * 2 // 3 if name.endswith(".gz") else 40000])
    itk = sitk.GetArrayFromImage(sitk.ReadImage(str(cut)))  # ITK's silence, the reason for the check
    assert itk.min() == -1024.0 and stored.min() * 2.0 - 1024 == 40.0
    how = "its gzip stream ends before they do" if name.endswith(".gz") else "the file ends after 39648 of them"
    with pytest.raises(SceneError, match=rf"is cut short: its header describes 40x32x24 voxels of int16 \(61440 "
                                         rf"bytes\), and {how} \(a download or copy that did not finish\?\)"):
        read_scan(str(cut))


def test_a_metaimage_cut_short_is_one_line(tmp_path, capfd):
    """A user's MetaImage copy stopped early, ``ct.mha`` holding 36737 of its 61440 bytes of voxels (or a
    ``ct.mhd`` whose ``ct.raw`` holds 30000). ``rcq render ct.mha``. Before: three lines on stderr, MetaIO's own
    "MetaImage: M_ReadElementsData: data not read completely" and "   ideal = 61440 : actual = 36737" above
    rcq's error (the README: every error is one line). Now rcq's line alone, saying the file is truncated,
    before ITK reads it; the whole file renders."""
    import SimpleITK as sitk

    vox = np.where(np.arange(40 * 32 * 24).reshape(24, 32, 40) % 5 == 0, 1000, -1000).astype(np.int16)
    img = sitk.GetImageFromArray(vox)
    img.SetSpacing((0.8, 1.2, 2.5))
    whole = tmp_path / "whole.mha"
    sitk.WriteImage(img, str(whole))
    cut = tmp_path / "ct.mha"
    data = whole.read_bytes()
    cut.write_bytes(data[:len(data) - 61440 + 36737])
    (tmp_path / "ct.raw").write_bytes(vox.tobytes()[:30000])
    (tmp_path / "ct.mhd").write_text("ObjectType = Image\nNDims = 3\nDimSize = 40 32 24\nElementType = MET_SHORT\n"
                                     "ElementSpacing = 0.8 1.2 2.5\nElementDataFile = ct.raw\n", encoding="utf-8")
    for path, have in ((cut, 36737), (tmp_path / "ct.mhd", 30000)):
        assert cli.main(["render", str(path), "-o", str(tmp_path / "x.png"), "--res", "8"]) == 2
        err = capfd.readouterr().err
        assert err.count("\n") == 1 and "M_ReadElementsData" not in err, err
        assert f"holds {have} bytes of voxels: the file is truncated" in err, err
    assert cli.main(["render", str(whole), "-o", str(tmp_path / "x.png"), "--res", "8"]) == 0


@pytest.mark.parametrize("name", ["ct.mgh", "ct.mgz"])
def test_an_mgh_cut_short_says_why(tmp_path, name):
    """A FreeSurfer volume copied in part (``ct.mgh`` holding 60 % of its bytes, or ``ct.mgz`` its gzip stream
    cut). Before: "scan 'ct.mgh' could not be read: nibabel could not read it as MGH" (no reason). Now
    nibabel's own: "Expected 122880 bytes, got 73... bytes ... could the file be damaged?", or "Compressed file
    ended before the end-of-stream marker was reached"."""
    import nibabel as nib

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    whole = tmp_path / ("whole" + name[2:])
    nib.save(nib.MGHImage(np.ones((40, 32, 24), np.float32), np.diag([0.8, 1.2, 2.5, 1.0])), str(whole))
    data = whole.read_bytes()
    (tmp_path / name).write_bytes(data[:len(data) * 3 // 5])
    why = r"Expected 122880 bytes, got \d+ bytes" if name.endswith(".mgh") else "Compressed file ended before"
    with pytest.raises(SceneError, match=rf"could not be read: nibabel could not read it as MGH \({why}"):
        read_scan(str(tmp_path / name))
