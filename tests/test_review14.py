r"""A researcher's review with their own scan files, as the libraries and scanners write them (NRRD,
NIfTI, MetaImage, DICOM series, ...: rotated, anisotropic, tiny), and with output folders that already
hold something. Each test's docstring says what the user did, what happened before and what happens
now, with the numbers measured."""

from __future__ import annotations

import os

import numpy as np

from rcq.cli import main
from tests.conftest import no_figures


def test_a_tiny_scans_default_preset_renders(tmp_path, capsys):
    """A user renders a 2x2x2 float32 NRRD (SimpleITK, values 0 to 1000 evenly) with ``rcq render
    scan.nrrd`` and the default preset (``mr-generic``: matplotlib's bone map over the 1st to 99.5th
    percentiles, an opacity ramp up to the 99.5th). It failed: "transfer function: control-point values
    must be strictly increasing (got [..., 995.714286, 995.714286])": the colour map's last knot, computed
    as lo + 1 * (hi - lo), missed hi (995.7142864990234) by one ulp, so the TF held it beside the opacity
    curve's point at hi, and the scene's 9-digit XML made the two equal. Now the map's ends are lo and hi
    exactly: the scan renders (the same for ``rcq scene``)."""
    import SimpleITK as sitk

    from rcq.optics.transfer import colormap_tf

    lo, hi = 151.4285760498047, 995.7142864990234  # the percentiles of that scan
    assert lo + (hi - lo) != hi
    tf = colormap_tf("bone", (lo, hi), [[571.4285888671875, 0.0], [hi, 0.6]])
    assert tf.points[-1, 0] == hi and np.all(np.diff(np.float32(tf.points[:, 0])) > 0), tf.points[:, 0]

    img = sitk.GetImageFromArray(np.linspace(0, 1000, 8, dtype=np.float32).reshape(2, 2, 2))
    path = str(tmp_path / "tiny.nrrd")
    sitk.WriteImage(img, path)
    assert main(["render", path, "-o", str(tmp_path / "tiny.png"), "--res", "16"]) == 0, capsys.readouterr().err
    assert main(["scene", path, "-o", str(tmp_path / "s" / "tiny.xml")]) == 0
    assert main(["render", str(tmp_path / "s" / "tiny.xml"), "-o", str(tmp_path / "s.png"), "-D", "res=16"]) == 0, \
        capsys.readouterr().err


def test_a_nifti_is_placed_by_its_sform_as_nibabel_places_it(tmp_path):
    """A user's T1 registered to MNI space, as nibabel pipelines write it: the sform (code 4, MNI: rotated
    20 degrees about z, moved to (5, 6, 7) mm) holds the registration, the qform (code 1, scanner) still
    the scanner's axis-aligned 2 mm grid. ``rcq render t1.nii`` and ``read_scan`` placed it by the qform
    (ITK's choice where the sform's code is not 'scanner'): 20 degrees off and 9 mm from where nibabel,
    FSL, SPM and nilearn put it, silently (the README promises the NIfTI affine, nibabel's). Now the
    affine is nibabel's: the sform (the qform where the sform's code is 0)."""
    import nibabel as nib

    from rcq.io.readers import read_scan

    th = np.radians(20)
    sform = np.eye(4)
    sform[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
    sform[:3, :3] *= 2
    sform[:3, 3] = [5, 6, 7]
    data = np.arange(7 * 6 * 5, dtype=np.int16).reshape(7, 6, 5)
    for sform_code, qform_code in ((4, 1), (2, 1), (0, 1)):
        img = nib.Nifti1Image(data, None)
        img.set_sform(sform, code=sform_code)
        img.set_qform(np.diag([2.0, 2, 2, 1]) if sform_code else sform, code=qform_code)
        path = str(tmp_path / f"t1_{sform_code}.nii.gz")
        nib.save(img, path)
        scan = read_scan(path)
        np.testing.assert_allclose(scan.affine, nib.load(path).affine, atol=1e-5)
        np.testing.assert_allclose(scan.affine, sform, atol=1e-5)
        np.testing.assert_array_equal(scan.data, data.transpose(2, 1, 0))


def test_a_sheared_nifti_is_read_and_placed_by_its_affine(tmp_path, capsys):
    """A user's CT with a gantry tilt, converted to NIfTI keeping the tilt in the affine (each slice moved
    0.8 mm anterior per 2 mm slice: a sheared sform, as dcm2niix writes without tilt correction, and as
    nibabel writes any affine registration's output). ``rcq render ct.nii.gz`` said "could not be read:
    ITK ERROR: ITK only supports orthonormal direction cosines. No orthonormal definition found!": nothing
    the user could act on, though rcq's grids take any affine. Now the file is read by nibabel and placed
    by its affine: Mitsuba's grid returns each voxel's value at the position the affine gives it (200
    voxels, within 1e-3 of the range), and ``rcq render`` draws it."""
    import drjit as dr
    import mitsuba as mi
    import nibabel as nib

    from rcq.io.readers import read_scan
    from rcq.io.scene import load_scene
    from rcq.optics.transfer import LinearTF
    from rcq.scan.scene import SceneSettings, write_scene

    rng = np.random.default_rng(5)
    data = (rng.random((12, 10, 8)) * 1000).astype(np.int16)  # nibabel's [x, y, z]
    affine = np.array([[2, 0, 0, 10], [0, 2, 0.8, -5], [0, 0, 2, 7], [0, 0, 0, 1.0]])
    path = str(tmp_path / "ct tilt.nii.gz")
    nib.save(nib.Nifti1Image(data, affine), path)
    scan = read_scan(path)
    np.testing.assert_allclose(scan.affine, affine, atol=1e-6)
    np.testing.assert_array_equal(scan.data, data.transpose(2, 1, 0))

    xml = str(tmp_path / "scene.xml")
    write_scene(scan, xml, LinearTF([[0, 1, 1, 1, 0], [1000, 1, 1, 1, 1]]), SceneSettings(res=8))
    med = load_scene(xml).shapes()[0].interior_medium()
    ijk = np.c_[rng.integers(0, 12, 200), rng.integers(0, 10, 200), rng.integers(0, 8, 200)]
    world = (affine @ np.c_[ijk, np.ones(200)].T).T[:, :3]
    mei = dr.zeros(mi.MediumInteraction3f, 200)
    mei.p = mi.Point3f(*(world[:, c] for c in range(3)))
    got = np.array(med.get_scattering_coefficients(mei)[2])[0]
    np.testing.assert_allclose(got, data[ijk[:, 0], ijk[:, 1], ijk[:, 2]], atol=1.0)
    assert main(["render", path, "-o", str(tmp_path / "ct.png"), "--res", "16"]) == 0, capsys.readouterr().err


def test_an_spm_nifti_pair_hdr_img_is_read_as_nifti(tmp_path, capsys):
    """A user's SPM output, a NIfTI-1 pair (``wT1.hdr`` with its voxels in ``wT1.img``, nibabel's
    Nifti1Pair; 2 x 3 x 4 mm, origin (10, 20, 30)). ``rcq render wT1.img`` said "not a known format ...
    to read it as raw voxels give its shape (X, Y, Z) and dtype", though its header lay beside it, and
    ``rcq render wT1.hdr --res 16`` took it for an XML scene ("--res apply to a scan file"). Now both
    read the pair (ITK's NIfTI reader, nibabel's affine) and render; raw reading of an ``.img`` with
    ``--shape``/``--dtype`` is unchanged."""
    import nibabel as nib

    from rcq.io.readers import is_scan, read_scan

    data = (np.random.default_rng(2).random((8, 9, 10)) * 1000).astype(np.int16)
    affine = np.diag([2.0, 3, 4, 1])
    affine[:3, 3] = [10, 20, 30]
    nib.save(nib.Nifti1Pair(data, affine), str(tmp_path / "wT1.img"))
    for name in ("wT1.img", "wT1.hdr"):
        path = str(tmp_path / name)
        assert is_scan(path)
        scan = read_scan(path)
        np.testing.assert_allclose(scan.affine, affine, atol=1e-6)
        np.testing.assert_array_equal(scan.data, data.transpose(2, 1, 0))
        assert main(["render", path, "-o", str(tmp_path / f"{name}.png"), "--res", "16"]) == 0, \
            capsys.readouterr().err
    raw = read_scan(str(tmp_path / "wT1.img"), shape=(8, 9, 10), dtype="int16")  # the voxels alone
    assert raw.format == "raw" and raw.data.shape == (10, 9, 8)


def _demo_tf_scene(folder):
    """The demo scene copied into ``folder`` with its TF in ``tf.json`` beside it (tf="tf.json")."""
    import json
    import re

    import rcq.scenes

    text = open(rcq.scenes.path("demo.xml"), encoding="utf-8").read()
    points = re.search(r'name="tf_points" value="([^"]*)"', text).group(1)
    rows = [[float(v) for v in row.split()] for row in points.split(";")]
    text = re.sub(r'<string name="tf" value="linear"/>\s*<string name="tf_points" value="[^"]*"/>',
                  '<string name="tf" value="tf.json"/>', text)
    text = text.replace('value="data/', f'value="{os.path.dirname(rcq.scenes.path("demo.xml"))}/data/')
    (folder / "demo.xml").write_text(text, encoding="utf-8")
    (folder / "tf.json").write_text(json.dumps({"type": "linear", "points": rows}), encoding="utf-8")
    return str(folder / "demo.xml")


def test_fit_keeps_the_scenes_own_tf_file_and_one_fits_views(tmp_path, capsys, monkeypatch):
    """A user keeps their scene's TF in ``tf.json`` beside ``scene.xml`` (tf="tf.json") and fits it with
    ``rcq fit scene.xml target.exr -o .`` (the scene's folder): the fit wrote its own tf.json over the
    scene's, so the next render of the scene used the fitted TF and the original was gone, without a word.
    Now an -o whose files would replace an input (the scene, a file it loads, a target, the poses) is
    refused before fitting. And a fit of one view into a folder that held a fit of two left before_1.png,
    after_1.png and target_1.png of the earlier fit beside this one's: now they are removed, and said."""
    no_figures(monkeypatch)
    import json

    folder = tmp_path / "mine"
    folder.mkdir()
    scene = _demo_tf_scene(folder)
    original = (folder / "tf.json").read_text()
    tgt = str(tmp_path / "target.exr")
    assert main(["render", scene, "-o", tgt, "-D", "res=16", "--spp", "2", "-q"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    rc = main(["fit", scene, tgt, "-o", str(folder), "-D", "res=16", "--iterations", "1", "-q"])
    assert rc == 2 and "would overwrite the fit's input" in capsys.readouterr().err
    assert (folder / "tf.json").read_text() == original

    out = tmp_path / "fit"
    poses = tmp_path / "poses.json"
    pose = {"origin": [2.6, 1.6, 3.2], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 32}
    poses.write_text(json.dumps([pose, dict(pose, origin=[-2.6, 1.6, 3.2])]))
    assert main(["fit", scene, tgt, tgt, "--poses", str(poses), "-o", str(out), "-D", "res=16",
                 "--iterations", "1", "-q"]) == 0, capsys.readouterr().err
    assert (out / "after_1.png").is_file()
    capsys.readouterr()
    assert main(["fit", scene, tgt, "-o", str(out), "-D", "res=16", "--iterations", "1", "-q"]) == 0
    err = capsys.readouterr().err
    assert not any((out / f"{k}_1.png").exists() for k in ("before", "after", "target")), sorted(os.listdir(out))
    assert (out / "after_0.png").is_file() and "removed after_1.png, before_1.png, target_1.png" in err, err


def test_a_dicom_series_with_a_missing_slice_is_refused_by_name(tmp_path):
    """A user's CT series copied from PACS with one slice lost on the way (6 axial slices 2.5 mm apart, the
    third missing). ``rcq render series/`` rendered it: ITK stacked the 5 slices evenly at their mean
    spacing (3.125 mm), moving the slices between the first and the last (the one after the gap, at 37.5
    mm, drawn at 36.25), with only ITK's own multi-line 'WARNING: In .../itkImageSeriesReader.hxx ... Non uniform
    sampling or missing slices detected'. Now the series is refused, naming the folder, both spacings and
    the two files around the gap; the intact series reads as before."""
    import shutil

    import pytest
    import SimpleITK as sitk

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.scan.test_readers import write_dicom_series

    img = sitk.GetImageFromArray((np.arange(6 * 5 * 4).reshape(6, 5, 4) * 10 - 500).astype(np.int16))
    img.SetSpacing((0.5, 0.8, 2.5))
    img.SetOrigin((10, 20, 30))
    whole, gap = str(tmp_path / "whole"), str(tmp_path / "gap")
    write_dicom_series(img, whole)
    scan = read_scan(whole)
    assert scan.data.shape == (6, 5, 4) and np.isclose(scan.spacing[2], 2.5)
    shutil.copytree(whole, gap)
    os.remove(os.path.join(gap, "slice0002.dcm"))
    with pytest.raises(SceneError, match=r"not evenly spaced \(2.5 mm apart, but 5 mm between slices 2 and 3 .*"
                                         r"slice0001.dcm and slice0003.dcm"):
        read_scan(gap)


def test_a_nrrd_or_metaimage_header_that_lies_about_its_size_is_refused(tmp_path):
    """A user writes the header of their microscope's raw stack by hand (NRRD, and a MetaImage .mha), with
    one slice too few in ``sizes`` / ``DimSize`` (2 3 3 for 2 x 3 x 4 int16 voxels). ``rcq render`` read
    the first 18 voxels and rendered a stack one slice short, silently; a MetaImage cut short (10 bytes of
    48) was refused as 'could not be read: Reason: No such file or directory', though the file was there.
    Now an uncompressed file whose voxels fill more than its header says is refused with both sizes, and
    one whose voxels fall short says the header's size and the bytes there: truncated, or its data file
    missing or short. Correct files read as before."""
    import pytest

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    vox = np.arange(24, dtype=">i2").tobytes()
    nrrd = "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 {z}\nendian: big\nencoding: raw\nspacings: 1 1 2\n\n"
    mha = "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\nDimSize = 2 3 {z}\n" \
          "ElementType = MET_SHORT\nElementDataFile = LOCAL\n"
    for ext, head in ((".nrrd", nrrd), (".mha", mha)):
        good, lying, short = (tmp_path / f"{n}{ext}" for n in ("good", "lying", "short"))
        good.write_bytes(head.format(z=4).encode() + vox)
        lying.write_bytes(head.format(z=3).encode() + vox)
        short.write_bytes(head.format(z=4).encode() + vox[:10])
        np.testing.assert_array_equal(read_scan(str(good)).data.ravel(), np.arange(24))
        with pytest.raises(SceneError, match=r"describes 2x3x3 voxels \(36 bytes\), but .* holds 48 bytes"):
            read_scan(str(lying))
        with pytest.raises(SceneError, match=r"describes 2x3x4 voxels \(48 bytes\) but .* holds 10 bytes.*truncated"):
            read_scan(str(short))


def test_one_dicom_slice_given_reads_its_series(tmp_path, capsys):
    """A user points rcq at one file of their series, as a viewer lets them (``rcq render
    series/slice0003.dcm -o ct.png``): it said "scene file 'series/slice0003.dcm' is not valid XML: not
    well-formed", and ``rcq scene`` "not a known format ... give its shape and dtype": neither says to
    give the folder. Now a ``.dcm`` (or ``.ima``) file reads the series of its folder that holds it: the
    same scan as the folder (6 slices, 2.5 mm), rendered."""
    import SimpleITK as sitk

    from rcq.io.readers import read_scan
    from tests.scan.test_readers import write_dicom_series

    img = sitk.GetImageFromArray((np.arange(6 * 5 * 4).reshape(6, 5, 4) * 10 - 500).astype(np.int16))
    img.SetSpacing((0.5, 0.8, 2.5))
    folder = str(tmp_path / "series")
    write_dicom_series(img, folder)
    one = os.path.join(folder, "slice0003.dcm")
    whole, single = read_scan(folder), read_scan(one)
    np.testing.assert_array_equal(single.data, whole.data)
    np.testing.assert_allclose(single.affine, whole.affine)
    assert single.data.shape == (6, 5, 4)
    assert main(["render", one, "-o", str(tmp_path / "ct.png"), "--res", "16"]) == 0, capsys.readouterr().err
    assert main(["scene", one, "-o", str(tmp_path / "s" / "ct.xml")]) == 0, capsys.readouterr().err


def test_a_scans_scene_resized_with_d_res_keeps_its_square_image(tmp_path, capsys):
    """``rcq scene ct.nrrd -o mine/ct.xml`` (384 x 384 by default), then ``rcq render mine/ct.xml -o ct.png -D
    res=64`` to preview it small, as the bundled scenes are: the image was 384 x 64, a strip across the
    middle of the volume (the film's width kept its own default of 384, and Mitsuba's fov is horizontal),
    with no word. Now the scene's width defaults to ``$res``: 64 x 64, the whole volume framed; ``-D
    width=`` still sets a wide image."""
    import SimpleITK as sitk

    from rcq.io.images import read_exr

    img = sitk.GetImageFromArray(np.full((4, 4, 4), 1000, np.int16))
    path = str(tmp_path / "ct.nrrd")
    sitk.WriteImage(img, path)
    xml = str(tmp_path / "mine" / "ct.xml")
    assert main(["scene", path, "-o", xml]) == 0
    for extra, size in ((["-D", "res=24"], (24, 24)), (["-D", "res=24", "-D", "width=40"], (24, 40))):
        out = str(tmp_path / f"ct{size[1]}.exr")
        assert main(["render", xml, "-o", out, *extra]) == 0, capsys.readouterr().err
        assert read_exr(out).shape[:2] == size


def test_a_file_rcq_does_not_read_says_what_it_is_and_what_to_do(tmp_path, capsys):
    """A microscopist renders their TIFF stack (``rcq render stack.tif -o x.png``), a user their DICOM slice
    exported without an extension (``IM0001``: now read as DICOM by its content, test_scan_cli), another a
    ``.nii.gz`` renamed ``.nii``: rcq said "scene
    file 'stack.tif' is not valid XML: syntax error: line 1, column 0" (the DICOM file likewise), and for the
    renamed NIfTI "sitk::ERROR: Unable to determine ImageIO reader": nothing says what the file is or what
    to do. Now the message names what the first bytes say it is, and what to do (write the stack as NRRD,
    NIfTI or .npy with its spacing; name the DICOM file .dcm or give its folder; name the gzip file by what
    it holds)."""
    import gzip

    import nibabel as nib
    import SimpleITK as sitk

    stack = str(tmp_path / "stack.dat")  # (review198: a .tif is read; a TIFF under another name is named)
    sitk.WriteImage(sitk.GetImageFromArray(np.zeros((3, 4, 5), np.uint8)), str(tmp_path / "stack.tif"))
    os.replace(tmp_path / "stack.tif", stack)
    nii = tmp_path / "t1.nii"
    nii.write_bytes(gzip.compress(nib.Nifti1Image(np.zeros((3, 4, 5), np.int16), np.eye(4)).to_bytes()))
    # (the stack's own pixel size, ITK's 1 mm written as 25.4 pixels per inch, and the commands: test_review108)
    for path, said in ((stack, "it is a TIFF stack of 3 pages of 5x4 pixels (L); its resolution tags give 1 x 1 mm "
                               "a pixel (25.4 x 25.4 pixels per inch). rcq reads TIFF stacks named .tif or .tiff: "
                               "name it 'stack.tif' (rcq render stack.tif --spacing 1,1,Z)"),
                       (str(nii), "it is gzip-compressed: name it by what it holds (e.g. scan.nii.gz)")):
        for cmd in (["render", path, "-o", str(tmp_path / "x.png")], ["scene", path, "-o", str(tmp_path / "x.xml")]):
            assert main(cmd) == 2
            err = capsys.readouterr().err
            assert said in err and err.count("\n") == 1, (cmd, err)
    bad = tmp_path / "bad.nrrd"  # a NRRD its reader refuses is not misnamed: ITK's reason stands
    bad.write_bytes(b"NRRD0004\ntype: short\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nspace: nowhere\n\n" + bytes(16))
    assert main(["render", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "couldn't parse space" in err and "name it" not in err, err


def test_rcq_scenes_into_a_users_folder_keeps_their_grids(tmp_path, capsys):
    """A user's project folder holds their own simulation's grid, ``work/data/fog.vol`` (for their smoke.xml); they
    run ``rcq scenes -o work`` to have the examples beside it. rcq deleted their ``data/fog.vol`` (a folder
    without rcq's ``data/.key`` was taken for grids of an older generator) and wrote its own fog grid under
    that name, without a word: their scene then rendered rcq's fog. Now a grid rcq did not write is never
    removed: the command is refused, naming the file and what to do, and the folder is as it was."""
    from rcq.io.volfile import write_vol

    work = tmp_path / "work"
    (work / "data").mkdir(parents=True)
    write_vol(str(work / "data" / "fog.vol"), np.full((3, 3, 3), 7.0, np.float32))
    theirs = (work / "data" / "fog.vol").read_bytes()
    assert main(["scenes", "-o", str(work)]) == 2
    err = capsys.readouterr().err
    assert "holds fog.vol, which rcq did not write there" in err and err.count("\n") == 1, err
    assert (work / "data" / "fog.vol").read_bytes() == theirs
    assert main(["scenes", "-o", str(tmp_path / "fresh")]) == 0  # an empty folder, or rcq's own, as before
    assert main(["scenes", "-o", str(tmp_path / "fresh")]) == 0


def test_a_raw_dtype_that_names_its_byte_order_is_read_in_it(tmp_path, capsys):
    """A user reads their big-endian raw CT (int16, 4 x 4 x 4, values 0, 10, 20, ...) with ``--dtype '>i2'``,
    NumPy's own way of saying big-endian int16, and no ``--byte-order``: the voxels were read little-endian
    (0, 2560, 5120, ...: every value byte-swapped), silently, since the default byte order replaced the
    dtype's. Now the dtype's own order holds unless --byte-order is given; the two disagreeing are refused
    by name."""
    import pytest

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path = str(tmp_path / "ct.raw")
    (np.arange(64) * 10).astype(">i2").tofile(path)
    for kw in ({"dtype": ">i2"}, {"dtype": "int16", "byte_order": "big"}, {"dtype": ">i2", "byte_order": "big"}):
        np.testing.assert_array_equal(read_scan(path, shape=(4, 4, 4), **kw).data.ravel(), np.arange(64) * 10)
    with pytest.raises(SceneError, match="'>i2' is big-endian but 'byte_order' says 'little'"):
        read_scan(path, shape=(4, 4, 4), dtype=">i2", byte_order="little")
    little = str(tmp_path / "le.raw")
    (np.arange(64) * 10).astype("<i2").tofile(little)
    np.testing.assert_array_equal(read_scan(little, shape=(4, 4, 4), dtype="int16").data.ravel(), np.arange(64) * 10)
    assert main(["render", path, "--shape", "4,4,4", "--dtype", ">i2", "-o", str(tmp_path / "ct.png"), "--res", "8"]) \
        == 0, capsys.readouterr().err


def _second_series(folder, description, uid):
    """Each DICOM file in ``folder`` rewritten as a series of its own (new series UID and description)."""
    import SimpleITK as sitk

    for name in sorted(os.listdir(folder)):
        path = os.path.join(folder, name)
        img = sitk.ReadImage(path)
        img.SetMetaData("0020|000e", uid)
        img.SetMetaData("0008|103e", description)
        img.SetMetaData("0008|0018", f"{uid}.{name[5:9]}")
        writer = sitk.ImageFileWriter()
        writer.KeepOriginalImageUIDOn()
        writer.SetFileName(path)
        writer.Execute(img)


def test_a_dicom_folder_of_two_series_says_which_it_reads(tmp_path, capsys):
    """A user's study folder holds two reconstructions of one CT (a soft-tissue and a bone kernel, 4 slices
    each, as scanners export them side by side). ``rcq render study/`` rendered one of them, with no word
    of the other or of how to choose. Now the command warns, naming each series (description, slices, a
    file), which one it reads, and how to read the other: give one of its files (``.dcm``), which reads
    that series."""
    import shutil

    import SimpleITK as sitk

    from rcq.io.readers import read_scan
    from tests.scan.test_readers import write_dicom_series

    img = sitk.GetImageFromArray((np.arange(4 * 5 * 6).reshape(4, 5, 6) * 10).astype(np.int16))
    soft, bone, study = (str(tmp_path / n) for n in ("soft", "bone", "study"))
    write_dicom_series(img, soft)
    write_dicom_series(sitk.GetImageFromArray(sitk.GetArrayFromImage(img)[::-1].copy()), bone)
    _second_series(bone, "bone kernel", "1.2.826.0.1.3680043.2.1125.1.77")
    os.makedirs(study)
    for src, tag in ((soft, "s"), (bone, "b")):
        for name in os.listdir(src):
            shutil.copy(os.path.join(src, name), os.path.join(study, tag + name))
    assert main(["render", study, "-o", str(tmp_path / "ct.png"), "--res", "8"]) == 0
    err = capsys.readouterr().err
    assert "holds 2 series (" in err and "bone kernel: 4 slices" in err and "rcq test series: 4 slices" in err, err
    assert "give one of its files" in err, err
    np.testing.assert_array_equal(read_scan(os.path.join(study, "bslice0000.dcm")).data, read_scan(bone).data)
    np.testing.assert_array_equal(read_scan(os.path.join(study, "sslice0000.dcm")).data, read_scan(soft).data)


def test_a_nifti_in_metres_or_microns_is_placed_in_millimetres(tmp_path):
    """A NIfTI whose header says its units are metres (voxels of 0.002 x 0.003 x 0.004, origin 0.01, 0.02,
    0.03) or microns: ITK reads it in millimetres (2 x 3 x 4 mm), and so did rcq, until nibabel's affine
    (in the header's own units) placed NIfTI files: 0.002 mm voxels, a scene a thousand times too small.
    Now nibabel's affine is scaled to millimetres as ITK's geometry is."""
    import nibabel as nib

    from rcq.io.readers import read_scan

    affine = np.diag([0.002, 0.003, 0.004, 1.0])
    affine[:3, 3] = [0.01, 0.02, 0.03]
    for unit, mm in (("meter", 1000.0), ("micron", 1e-3), ("mm", 1.0)):
        img = nib.Nifti1Image(np.ones((3, 4, 5), np.int16), affine)
        img.header.set_xyzt_units(unit)
        nib.save(img, str(tmp_path / f"{unit}.nii"))
        scan = read_scan(str(tmp_path / f"{unit}.nii"))
        np.testing.assert_allclose(scan.spacing, np.array([0.002, 0.003, 0.004]) * mm, rtol=1e-6)
        np.testing.assert_allclose(scan.origin, np.array([0.01, 0.02, 0.03]) * mm, rtol=1e-6)


def test_a_folder_in_the_way_of_an_output_file_is_named_and_nothing_is_left(tmp_path, capsys):
    """``rcq render scene.xml -o out/x.exr`` where ``out/x.png`` (the PNG written beside the EXR) is a folder,
    and ``rcq scene ct.npy -o mine/ct.xml`` where ``mine/data/ct.vol`` is one: the first wrote x.exr, then
    failed with "Is a directory: 'out/.rcq-g_5sdufz.png'" (a temporary file's name); the second failed with
    "Is a directory: 'mine/data/ct.vol.tmp25262'" and left that temporary file (the voxels) in the user's folder.
    Now both are refused before anything is written, naming the folder in the way, and leave nothing."""
    out = tmp_path / "out"
    (out / "x.png").mkdir(parents=True)
    assert main(["render", "demo", "-D", "res=8", "-o", str(out / "x.exr")]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {str(out / 'x.png')!r}: a folder of that name is in the way" in err, err
    assert sorted(os.listdir(out)) == ["x.png"]
    np.save(tmp_path / "ct.npy", np.ones((4, 4, 4), np.float32))
    mine = tmp_path / "mine"
    (mine / "data" / "ct.vol").mkdir(parents=True)
    assert main(["scene", str(tmp_path / "ct.npy"), "-o", str(mine / "ct.xml")]) == 2
    err = capsys.readouterr().err
    assert "ct.vol': a folder of that name is in the way" in err, err
    assert sorted(os.listdir(mine)) == ["data"] and sorted(os.listdir(mine / "data")) == ["ct.vol"]


def test_an_interrupted_compare_leaves_the_earlier_compares_files_whole(tmp_path, capsys, monkeypatch):
    """A user reruns ``rcq compare absorb -o out`` with other options into the folder of an earlier compare
    and presses Ctrl-C in its second half: the folder then held the new run's t_image.png beside the old
    run's compare.json, compare.csv and speed_vs_error.png, one run's picture under another's numbers,
    with no word (``rcq precision`` alike). Now the files are written into a hidden folder and moved over
    their names together at the end: the interrupted run leaves the earlier files byte for byte, and no
    hidden folder."""
    # (session 37: compare's timed rows by one warm render each: the files are checked here, the charts among them)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch, charts=False)
    import rcq.analysis.plots as plots

    out = tmp_path / "out"
    # (session 37: --res 4, was 8, for the default run's time: 5.3 s cold; the files are the property, not the pixels)
    args = ["compare", "absorb", "-o", str(out), "--quick", "--res", "4", "-q"]
    assert main(args) in (0, 1), capsys.readouterr().err
    before = {n: (out / n).read_bytes() for n in os.listdir(out)}
    assert sorted(before) == ["compare.csv", "compare.json", "speed_vs_error.png", "t_image.png"]

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "speed_vs_error_plot", interrupted)
    assert main(args + ["--raycast", "opacity_correction=false", "--raycast", "samples_per_voxel=4"]) == 130
    assert {n: (out / n).read_bytes() for n in os.listdir(out)} == before


def test_the_python_api_refuses_a_malformed_spacing_or_raw_shape_by_name(tmp_path):
    """From Python, ``read_scan("ct.npy", spacing=(0.7, 2.5))`` (x and z only, y forgotten) raised NumPy's
    "operands could not be broadcast together with remapped shapes", ``spacing="0.7 mm"`` "could not convert
    string to float", and a raw file's ``shape=(256, 256)`` "not enough values to unpack": none names the
    scan or the argument. Now each is a SceneError naming the file, the argument and what it takes."""
    import pytest

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    np.save(tmp_path / "ct.npy", np.ones((2, 3, 4), np.float32))
    (np.arange(24).astype("<i2")).tofile(tmp_path / "ct.raw")
    for spacing in ((0.7, 2.5), "0.7 mm", [[1, 2], [3, 4]]):
        with pytest.raises(SceneError, match=r"ct.npy'.*'spacing' must be one number or three"):
            read_scan(str(tmp_path / "ct.npy"), spacing=spacing)
    np.testing.assert_allclose(read_scan(str(tmp_path / "ct.npy"), spacing=(0.7, 1, 2.5)).spacing, [0.7, 1, 2.5])
    for shape in ((2, 3), (2, 3, "four")):
        with pytest.raises(SceneError, match=r"ct.raw'.*'shape' must be three voxel counts"):
            read_scan(str(tmp_path / "ct.raw"), shape=shape, dtype="int16")


def test_a_nifti_with_a_broken_sform_is_placed_by_itk_as_before(tmp_path):
    """A NIfTI whose sform holds a NaN (a converter's bug; its qform is sound: 2 x 3 x 4 mm): ITK places it
    by the qform, and so did rcq, until nibabel's affine placed NIfTI files: "voxel spacing must be positive
    (got [nan, 3.0, 4.0])". Now an affine nibabel cannot make finite leaves ITK's geometry, and nibabel's
    warnings about it stay quiet. Since review49 a non-finite placement is refused (ITK's directions hold the
    NaN: [[nan, nan, nan], ...]), so the qform places it, with a warning naming the sform."""
    import struct
    import warnings

    import nibabel as nib

    from rcq.io.readers import read_scan

    path = tmp_path / "broken.nii"
    nib.save(nib.Nifti1Image(np.ones((3, 4, 5), np.int16), np.diag([2.0, 3, 4, 1])), str(path))
    raw = bytearray(path.read_bytes())
    raw[280:296] = struct.pack("<4f", float("nan"), 0, 0, 0)  # srow_x
    path.write_bytes(bytes(raw))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    said = [str(w.message) for w in caught]
    assert len(said) == 1 and "sform" in said[0] and "qform" in said[0], said  # nibabel's own stay quiet
    np.testing.assert_allclose(scan.spacing, [2, 3, 4])
    assert np.all(np.isfinite(scan.direction)) and np.all(np.isfinite(scan.origin)), (scan.direction, scan.origin)
    np.testing.assert_allclose(np.abs(np.linalg.det(scan.direction)), 1.0, atol=1e-6)


def test_a_file_where_the_output_folder_should_be_is_refused_before_rendering(tmp_path, capsys, monkeypatch):
    """``rcq render ct.npy -o notes/turn.gif --orbit 8`` where ``notes`` is a file: every frame was rendered
    (8 here; a 72-frame turntable of a real scan takes minutes) before the movie's folder could not be made;
    with ``--workers`` the message named rcq's temporary folder ('notes/.rcq-orbit-4kr6z66j'). Now a file
    in the way of the output's folder is refused before any frame is rendered, naming it."""
    import rcq.scan.render as scan_render

    np.save(tmp_path / "ct.npy", np.random.default_rng(1).random((6, 6, 6)).astype(np.float32))
    (tmp_path / "notes").write_text("my notes")
    frames = []
    real = scan_render._turn
    monkeypatch.setattr(scan_render, "_turn", lambda *a, **k: frames.append(1) or real(*a, **k))
    for extra in ([], ["--workers", "1"]):
        rc = main(["render", str(tmp_path / "ct.npy"), "-o", str(tmp_path / "notes" / "turn.gif"), "--orbit", "8",
                   "--res", "8", *extra])
        err = capsys.readouterr().err
        assert rc == 2 and f"cannot make the output folder {str(tmp_path / 'notes')!r}" in err, err
        assert not frames and ".rcq-orbit" not in err
    assert (tmp_path / "notes").read_text() == "my notes"


def test_compare_and_fit_refuse_a_file_in_the_way_before_their_work(tmp_path, capsys, monkeypatch):
    """``rcq compare absorb -o notes`` (notes a file; since this branch's staged outputs, its folder is made at
    the first output) rendered the whole agreement check before "cannot make the output folder"; ``rcq fit demo
    t.exr -o notes/fit`` ran every iteration before it. Now both are refused before any render, naming it."""
    import rcq.analysis.compare as compare
    import rcq.analysis.fit as fit

    (tmp_path / "notes").write_text("my notes")
    calls = []
    monkeypatch.setattr(compare, "render_batches", lambda *a, **k: calls.append("compare"))
    monkeypatch.setattr(fit, "fit_tf", lambda *a, **k: calls.append("fit"))
    tgt = str(tmp_path / "t.exr")
    assert main(["render", "demo", "-D", "res=8", "-o", tgt, "-q"]) == 0
    for cmd in (["compare", "absorb", "-o", str(tmp_path / "notes"), "--quick", "--res", "8"],
                ["compare", "absorb", "-o", str(tmp_path / "notes" / "cmp"), "--quick", "--res", "8"],
                ["fit", "demo", tgt, "-D", "res=8", "-o", str(tmp_path / "notes" / "fit"), "--iterations", "2"]):
        rc = main(cmd)
        err = capsys.readouterr().err
        assert calls == [], (cmd, calls)
        assert rc == 2 and "cannot make the output folder" in err and "notes" in err, err


def test_a_gantry_tilted_dicom_series_keeps_its_slices_where_they_are(tmp_path, capsys):
    """A user's head CT acquired with a gantry tilt: 6 axial slices 2.5 mm apart along z, each moved 0.9 mm
    anterior-posterior within its plane (ImagePositionPatient y = 20 + 0.9 k). ``rcq render series/``
    stacked them along the slice normal at the distance between positions (2.657 mm): the tilt lost, the
    head 6 % too tall, the last slice drawn 4.6 mm off its own position, silently (ITK's series reader does
    this). Now the slice axis is the step between the slices' own positions (a sheared grid, which rcq's
    gridvolume takes): each slice's first voxel lies at its file's position, and the series renders."""
    import locale

    import SimpleITK as sitk

    from rcq.io.readers import read_scan

    img = sitk.GetImageFromArray((np.arange(6 * 5 * 4).reshape(6, 5, 4) * 10).astype(np.int16))
    img.SetSpacing((0.5, 0.8, 2.5))
    folder = tmp_path / "series"
    folder.mkdir()
    uid = "1.2.826.0.1.3680043.2.1125.1.99"
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    saved = locale.setlocale(locale.LC_ALL)  # GDCM's writer sets the C locale
    try:
        for k in range(6):
            sl = img[:, :, k]
            position = f"10\\{20 + 0.9 * k:g}\\{30 + 2.5 * k:g}"
            for tag, val in (("0008|0060", "CT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                             ("0020|0037", "1\\0\\0\\0\\1\\0"), ("0020|0032", position),
                             ("0020|0013", str(k + 1)), ("0008|0018", f"{uid}.3.{k + 1}")):
                sl.SetMetaData(tag, val)
            writer.SetFileName(str(folder / f"s{k:03d}.dcm"))
            writer.Execute(sl)
    finally:
        locale.setlocale(locale.LC_ALL, saved)
    scan = read_scan(str(folder))
    for k in range(6):  # voxel (0, 0, k): the file's position, LPS (10, 20 + 0.9 k, 30 + 2.5 k), in RAS
        np.testing.assert_allclose(scan.affine @ [0, 0, k, 1], [-10, -20 - 0.9 * k, 30 + 2.5 * k, 1], atol=1e-4)
    np.testing.assert_allclose(scan.spacing, [0.5, 0.8, np.hypot(2.5, 0.9)], rtol=1e-6)
    assert main(["render", str(folder), "-o", str(tmp_path / "ct.png"), "--res", "16"]) == 0, capsys.readouterr().err


def test_a_4d_or_2d_scan_is_refused_with_advice_for_its_format(tmp_path):
    """A user gives a 4D NRRD (3 time points, as Slicer saves a sequence) and a 2D NRRD (one slice): the 4D
    one was refused with "extract one (e.g. nibabel's img.slicer[..., 0])", though nibabel cannot read NRRD,
    and the 2D one with "is 2D; rcq renders 3D volumes". Now the 4D advice is SimpleITK's for NRRD and
    MetaImage (nibabel's for NIfTI) and a 2D image is told to give the 3D file or series it comes from."""
    import pytest
    import SimpleITK as sitk

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    vol = sitk.GetImageFromArray(np.zeros((3, 4, 5), np.int16))
    sitk.WriteImage(sitk.JoinSeries([vol] * 3), str(tmp_path / "seq.nrrd"))
    sitk.WriteImage(sitk.GetImageFromArray(np.zeros((4, 5), np.int16)), str(tmp_path / "slice.nrrd"))
    with pytest.raises(SceneError, match=r"is 4D \(3 volumes .*SimpleITK: sitk.WriteImage\(sitk.ReadImage\(path\)"):
        read_scan(str(tmp_path / "seq.nrrd"))
    with pytest.raises(SceneError, match="is 2D; a single 2D image: give the 3D file or series it comes from"):
        read_scan(str(tmp_path / "slice.nrrd"))
