r"""A clinician's or researcher's own CT and MR scans, as they come off scanners and PACS, read through
``rcq render`` / ``rcq scene`` / :mod:`rcq.io.readers`. The test files are built here with SimpleITK and
nibabel (what rcq installs); each test's docstring says what the user did, what happened before and what
happens now, with the numbers measured."""

from __future__ import annotations

import numpy as np
import pytest

from rcq.scan import presets


def _ct(n=64, nz=40, pad=-3024, spacing=(0.7, 0.7, 2.0)):
    """A CT phantom in HU, (Z, Y, X) int16: air (-1000) in the circular field of view, a soft-tissue body
    (40), a bone rod (1200), and ``pad`` outside the circle (the scanner's padding)."""
    z, y, x = np.mgrid[0:nz, 0:n, 0:n].astype(np.float64)
    c = (n - 1) / 2
    a = np.full((nz, n, n), -1000, np.int16)
    a[np.hypot((x - c) / (0.35 * n), (y - c) / (0.25 * n)) < 1] = 40
    a[np.hypot((x - c) / (0.1 * n), (y - c - 0.1 * n) / (0.1 * n)) < 1] = 1200
    a[np.hypot(x - c, y - c) > n / 2] = pad
    return a


def _nifti(path, data, spacing=(0.7, 0.7, 2.0), origin=(0.0, 0.0, 0.0)):
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(data)
    img.SetSpacing(spacing)
    img.SetOrigin(origin)
    sitk.WriteImage(img, str(path))
    return str(path)


def _write_dicom(img, path):
    """``sitk.WriteImage`` to DICOM; GDCM's writer sets the process's C locale, put back after."""
    import locale

    import SimpleITK as sitk

    saved = locale.setlocale(locale.LC_ALL)
    try:
        sitk.WriteImage(img, str(path))
    finally:
        locale.setlocale(locale.LC_ALL, saved)


@pytest.mark.parametrize("case", ["pad-32768", "metal"])
def test_auto_takes_ct_bone_for_a_ct_padded_with_32768_or_holding_metal(tmp_path, case):
    r"""A radiologist renders a CT with the default preset, ``rcq render ct.nii.gz -o ct.png``. Two CTs
    as scanners write them: one padded outside its circular field of view with -32768 (DICOM's Pixel
    Padding Value; others use -2048 or -3024), one with a small metal implant at 30000 HU (an extended HU
    scale; 16 voxels of 163840). Before: ``auto`` took the data's minimum and maximum (CT only for a
    minimum in [-3100, -900] and a maximum <= 4000), so both got ``mr-generic``, whose percentile ramp
    made the air inside the field of view opaque: the image showed the field of view's grey cylinder
    (96 x 96: 26.9 % of the pixels lit, differing from the same CT padded with -3024 by up to 112 of
    255). Now the padding value is passed over and the 99th percentile, not the largest value, must lie
    within 4000: ``ct-bone``, the same image as the -3024-padded CT (lit 25.9 %; the metal one differs
    only where the metal is)."""
    from rcq import scan as rs

    data = _ct(pad=-32768 if case == "pad-32768" else -3024)
    if case == "metal":
        data[20, 30:34, 30:34] = 30000
    path = _nifti(tmp_path / "ct.nii.gz", data)
    assert presets.looks_like_ct(data)
    prep = rs.prepare(path, res=48, warn=lambda line: None)
    assert prep.info["preset"] == "ct-bone"
    # a water phantom padded with -3024 stays CT, as before (its padding is its lowest value)
    water = _ct(pad=-3024)
    water[water == -1000] = -50
    assert presets.looks_like_ct(water)
    # MR-like data stays MR: non-negative, or a phase image spanning [-4096, 4095]
    assert not presets.looks_like_ct(np.abs(data))
    rng = np.random.default_rng(3)
    assert not presets.looks_like_ct(rng.integers(-4096, 4096, size=(20, 20, 20)))


def test_a_scan_far_from_the_origin_renders_as_the_same_scan_at_the_origin(tmp_path):
    r"""A researcher's CT carries scanner (or stage) coordinates far from the origin: NIfTI origin
    (1e5, 1e5, 1e5) mm (or 1e4, 1e6). ``rcq render far.nii.gz -o far.png``. Before: the scene was written
    in those coordinates, where Mitsuba's float32 placement errs by a good part of a voxel: at 1e4 mm the
    96 x 96 image differed from the same scan at the origin by up to 5 of 255, and at 1e5 and 1e6 mm the
    render was refused with 'the grid as reconstructed disagrees with Mitsuba's own gridvolume ...
    please report this scene' (max difference 7.24 and 75.6 HU). Now the image is rendered with the scan
    centred on the origin (its camera and light are relative to its box): identical to the scan at the
    origin, byte for byte, at 1e3, 1e4, 1e5 and 1e6 mm. ``rcq scene`` on such a scan (beyond about 12 m
    at 0.7 mm voxels) writes it centred, with a warning and the offset in the XML's comment, and that XML
    renders (before: the same refusal)."""
    from rcq import scan as rs
    from rcq.io.scene import load_scene, render

    data = _ct(n=32, nz=12)
    images = []
    for o in (0.0, 1e5):
        prep = rs.prepare(_nifti(tmp_path / f"far{o:g}.nii.gz", data, origin=(o, o, o)), res=24,
                          warn=lambda line: None)
        images.append(rs.render_scan(prep))
    assert np.abs(images[0]).max() > 0.05  # something is seen
    assert np.array_equal(images[0], images[1])
    said = []
    xml = rs.write(prep, str(tmp_path / "far.xml"), warn=said.append)
    assert len(said) == 1 and "from the origin" in said[0] and "(-100011, -100011, 100011) mm" in said[0], said
    assert "plus (-100011, -100011, 100011) mm" in open(xml).read()
    img = render(load_scene(xml))
    assert np.abs(img[..., :3] - images[0][..., :3]).max() < 1e-5
    near = rs.prepare(str(tmp_path / "far0.nii.gz"), res=24, warn=lambda line: None)
    said.clear()
    rs.write(near, str(tmp_path / "near.xml"), warn=said.append)
    assert not said  # a scan near the origin keeps its coordinates


def test_a_one_slice_dicom_series_is_as_thick_as_its_slice(tmp_path):
    r"""A clinician exports one CT slice (a localiser, a single 3 mm axial slice) from PACS as
    ``slice.dcm`` and runs ``rcq render slice.dcm -o s.png``. Before: ITK's series reader gave the one
    slice 1 mm along its normal whatever its Slice Thickness (0018,0050) said: spacing (0.5, 0.6, 1.0) for a
    3 mm slice, the slab a third of its thickness. Now its Slice Thickness (else its Spacing Between
    Slices, 0018,0088) is taken: spacing (0.5, 0.6, 3.0), the slab centred on the slice's position; a slice
    with neither is 1 mm thick, with a warning that says so."""
    import SimpleITK as sitk

    from rcq.io.readers import read_scan

    sl = sitk.GetImageFromArray((np.arange(80).reshape(8, 10) % 50).astype(np.uint16))
    sl.SetSpacing((0.5, 0.6))
    for tag, value in (("0008|0060", "CT"), ("0018|0050", "3.0"), ("0020|0032", "10\\20\\30"),
                       ("0020|0037", "1\\0\\0\\0\\1\\0")):
        sl.SetMetaData(tag, value)
    (tmp_path / "one").mkdir()
    _write_dicom(sl, tmp_path / "one" / "slice.dcm")
    scan = read_scan(str(tmp_path / "one" / "slice.dcm"))
    assert scan.shape_xyz == (10, 8, 1)
    np.testing.assert_allclose(scan.spacing, [0.5, 0.6, 3.0])
    np.testing.assert_allclose(scan.origin, [-10.0, -20.0, 30.0])  # LPS (10, 20, 30) in RAS
    np.testing.assert_allclose(scan.corners()[:, 2].min(), 28.5)
    np.testing.assert_allclose(scan.corners()[:, 2].max(), 31.5)
    # neither tag (both renamed to tags nobody reads): 1 mm, said
    path = tmp_path / "one" / "slice.dcm"
    raw = path.read_bytes()
    for tag, other in ((b"\x18\x00\x50\x00", b"\x18\x00\x51\x00"), (b"\x18\x00\x88\x00", b"\x18\x00\x89\x00")):
        assert raw.count(tag) <= 1
        raw = raw.replace(tag, other)
    path.write_bytes(raw)
    with pytest.warns(UserWarning, match="is one slice without a Slice Thickness or Spacing Between Slices: "
                                         "rendered 1 mm thick"):
        scan = read_scan(str(path))
    np.testing.assert_allclose(scan.spacing, [0.5, 0.6, 1.0])


@pytest.mark.parametrize("sheared", [False, True])
def test_nan_and_inf_in_a_float_nifti_are_said(tmp_path, sheared):
    r"""A researcher renders a statistical map, a float32 NIfTI with NaN outside the brain (SPM's masked
    voxels) and an Inf (an overflow in their pipeline): ``rcq render tmap.nii.gz -o t.png``. Before: ITK's
    NIfTI reader (and rcq's nibabel path for a sheared affine) made them 0 without a word, while the same
    voxels in NRRD, MetaImage, .npy or raw were refused; the user could not know that 3 of 8000 voxels
    were not theirs. Now a warning says ``holds 2 NaN and 1 Inf voxels (first at voxel x,y,z=(0, 0, 0)):
    read as 0, as ITK's NIfTI reader makes them``; the voxels still read as 0, never NaN."""
    import nibabel as nib

    from rcq.io.readers import read_scan

    a = np.random.default_rng(1).random((20, 20, 20)).astype(np.float32)
    a[0, 0, 0] = a[5, 6, 7] = np.nan
    a[1, 1, 1] = np.inf
    affine = np.eye(4)
    if sheared:
        affine[0, 2] = 0.3  # a gantry tilt: ITK refuses it, nibabel reads it
    nib.save(nib.Nifti1Image(a, affine), str(tmp_path / "tmap.nii.gz"))
    with pytest.warns(UserWarning, match=r"holds 2 NaN and 1 Inf voxels \(first at voxel x,y,z=\(0, 0, 0\)\): "
                                         "read as 0"):
        scan = read_scan(str(tmp_path / "tmap.nii.gz"))
    assert np.isfinite(scan.data).all() and scan.data[7, 6, 5] == 0 and scan.data[1, 1, 1] == 0
    nib.save(nib.Nifti1Image(np.nan_to_num(a, posinf=0), affine), str(tmp_path / "clean.nii.gz"))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_scan(str(tmp_path / "clean.nii.gz"))


def test_one_volume_of_a_4d_scan_is_rendered_with_volume_k(tmp_path, capsys):
    r"""A researcher renders an fMRI run or a perfusion CT, a 4D NIfTI of 5 volumes (the same in NRRD and
    MetaImage, as Slicer saves a sequence): ``rcq render run.nii.gz -o v.png``. Before: refused ('is 4D
    (5 volumes of (10, 10, 10)); rcq renders one 3D volume: extract one (e.g. nibabel's img.slicer[...,
    0])'), and no way to pick one from the command: the user had to write a file with Python first. Now
    ``--volume K`` (``read_scan(path, volume=K)``) picks volume K (volume 3 reads the values 3, with the
    file's 2 mm spacing), the refusal names --volume and the range 0 to 4, and a K out of range, or
    --volume on a 3D scan or an XML scene, is refused naming what it takes."""
    import nibabel as nib
    import SimpleITK as sitk

    from rcq.cli import main
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    c = np.zeros((10, 10, 10, 5), np.float32)
    for k in range(5):
        c[..., k] = k
    nib.save(nib.Nifti1Image(c, np.diag([2.0, 2.0, 2.0, 1.0])), str(tmp_path / "run.nii.gz"))
    sitk.WriteImage(sitk.ReadImage(str(tmp_path / "run.nii.gz")), str(tmp_path / "run.nrrd"))
    for name in ("run.nii.gz", "run.nrrd"):
        path = str(tmp_path / name)
        with pytest.raises(SceneError, match=r"is 4D \(5 volumes .*pick one with --volume K, K from 0 to 4"):
            read_scan(path)
        scan = read_scan(path, volume=3)
        assert scan.value_range() == (3.0, 3.0) and scan.shape_xyz == (10, 10, 10)
        np.testing.assert_allclose(scan.spacing, [2.0, 2.0, 2.0])
        with pytest.raises(SceneError, match=r"'volume' must be a whole number from 0 to 4 .*got 5"):
            read_scan(path, volume=5)
    out = str(tmp_path / "v.png")
    assert main(["render", str(tmp_path / "run.nii.gz"), "-o", out, "--res", "8", "--volume", "2"]) == 0
    capsys.readouterr()
    three = _nifti(tmp_path / "ct.nii.gz", _ct(n=8, nz=4))
    assert main(["render", three, "-o", out, "--res", "8", "--volume", "0"]) == 2
    assert "is 3D, one volume: 'volume' (--volume) picks one volume of a 4D scan" in capsys.readouterr().err
    assert main(["render", "demo", "-o", out, "--volume", "0"]) == 2
    assert "--volume appl" in capsys.readouterr().err  # "apply" ("applies" for one flag on main)


def _phase_series(folder, phases=3, slices=6, told_by="0020|0100", instance=None):
    """A 4D CT series as cardiac CT and perfusion write it: one Series Instance UID, ``phases`` volumes of
    ``slices`` slices at the same positions (2 mm apart), told apart by ``told_by`` (Temporal Position
    Identifier, 0020,0100, 1 to ``phases``); the files numbered in acquisition order (phase after phase)
    unless ``instance(phase, slice)`` says otherwise. Voxel value 100 * phase + slice."""
    import locale

    import SimpleITK as sitk

    folder.mkdir()
    uid = "1.2.826.0.1.3680043.2.1125.1.78"
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    saved = locale.setlocale(locale.LC_ALL)
    try:
        n = 0
        for ph in range(phases):
            for k in range(slices):
                sl = sitk.GetImageFromArray(np.full((8, 8), 100 * ph + k, np.int16))
                sl.SetSpacing((0.5, 0.5))
                for tag, value in (("0008|0060", "CT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                                   ("0020|0037", "1\\0\\0\\0\\1\\0"), ("0020|0032", f"0\\0\\{2.0 * k}"),
                                   ("0020|0013", str(instance(ph, k) if instance else n + 1)),
                                   ("0008|0018", f"{uid}.3.{n + 1}"), (told_by, str(ph + 1)), ("0018|0050", "2")):
                    sl.SetMetaData(tag, value)
                writer.SetFileName(str(folder / f"im{n:03d}.dcm"))
                writer.Execute(sl)
                n += 1
    finally:
        locale.setlocale(locale.LC_ALL, saved)
    return str(folder)


def test_one_phase_of_a_4d_dicom_series_is_read(tmp_path):
    r"""A cardiologist exports a cardiac CT of 3 phases (one series: 18 files, 3 at each of 6 positions,
    Temporal Position Identifier 1 to 3) and runs ``rcq render ct_folder -o heart.png``. Before: refused as
    'its 18 slices are not evenly spaced (2 mm apart, but 10 mm between slices 6 and 7 ...): a slice missing
    or unreadable ... Complete the series': the wrong diagnosis, and nothing the user could do short of
    sorting the files into folders. Now: 'is 4D: 3 volumes of 6 slices each at the same positions (phases
    or time points, told apart by their Temporal Position Identifier) ... pick one with --volume K, K from 0
    to 2, or give one of its files'; ``--volume 1`` reads phase 2 (values 100 to 105, 2 mm apart), and
    giving one file (im013.dcm, phase 3) reads its phase."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    folder = _phase_series(tmp_path / "ct")
    with pytest.raises(SceneError, match=r"is 4D: 3 volumes of 6 slices each .*Temporal Position Identifier.*"
                                         r"--volume K, K from 0 to 2"):
        read_scan(folder)
    for k in range(3):
        scan = read_scan(folder, volume=k)
        assert scan.shape_xyz == (8, 8, 6)
        assert scan.data[:, 0, 0].tolist() == [100 * k + j for j in range(6)]
        np.testing.assert_allclose(scan.spacing, [0.5, 0.5, 2.0])
    assert read_scan(str(tmp_path / "ct" / "im013.dcm")).data[:, 0, 0].tolist() == list(range(200, 206))
    with pytest.raises(SceneError, match=r"'volume' must be a whole number from 0 to 2"):
        read_scan(folder, volume=3)


def _series(folder, compressor=None, syntax=None):
    """A 4-slice int16 CT series (2 mm apart), JPEG 2000 compressed where ``compressor`` says so; ``syntax``:
    the JPEG 2000 transfer syntax UID in each file's meta group replaced by another of the same length."""
    import locale

    import SimpleITK as sitk

    folder.mkdir()
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    if compressor:
        writer.SetUseCompression(True)
        writer.SetCompressor(compressor)
    uid = "1.2.826.0.1.3680043.2.1125.1.79"
    saved = locale.setlocale(locale.LC_ALL)
    try:
        for k in range(4):
            sl = sitk.GetImageFromArray((np.arange(64).reshape(8, 8) + k).astype(np.int16))
            sl.SetSpacing((0.5, 0.5))
            for tag, value in (("0008|0060", "CT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                               ("0020|0037", "1\\0\\0\\0\\1\\0"), ("0020|0032", f"0\\0\\{2.0 * k}"),
                               ("0020|0013", str(k + 1)), ("0008|0018", f"{uid}.3.{k + 1}")):
                sl.SetMetaData(tag, value)
            path = folder / f"im{k:03d}.dcm"
            writer.SetFileName(str(path))
            writer.Execute(sl)
            if syntax:
                raw = path.read_bytes()
                assert b"1.2.840.10008.1.2.4.90" in raw[:1024] and len(syntax) == 22
                path.write_bytes(raw.replace(b"1.2.840.10008.1.2.4.90", syntax.encode(), 1))
    finally:
        locale.setlocale(locale.LC_ALL, saved)
    return str(folder)


def test_a_dicom_series_gdcm_cannot_decode_names_its_transfer_syntax(tmp_path):
    r"""A clinician exports a series from PACS in a transfer syntax GDCM does not decode: JPIP Referenced
    (1.2.840.10008.1.2.4.94: the pixels stay on a server), or one GDCM does not know (here a made-up
    1.2.840.10008.1.2.4.99, as a newer codec's is to an older GDCM). ``rcq render series/ -o s.png``.
    Before: 'rcq: error: Exception thrown in SimpleITK ImageSeriesReader_Execute:
    /tmp/SimpleITK-build/ITK/Modules/IO/GDCM/src/itkGDCMImageIO.cxx:312: ITK ERROR: ... Failed to change
    to Implicit Transfer Syntax', and for the unknown one 'folder ... holds no DICOM series' (it holds four
    DICOM files). Now both name the encoding and its UID and say what to do (gdcmconv --raw, DCMTK's
    dcmdjpeg, or an uncompressed export); a JPEG 2000 series GDCM does decode reads as before."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    assert read_scan(_series(tmp_path / "j2k", "JPEG2000")).data[:, 0, 0].tolist() == [0, 1, 2, 3]
    jpip = _series(tmp_path / "jpip", "JPEG2000", "1.2.840.10008.1.2.4.94")
    with pytest.raises(SceneError, match=r"could not be read by GDCM: its pixel data are encoded as JPIP Referenced "
                                         r".*\(transfer syntax UID 1\.2\.840\.10008\.1\.2\.4\.94\).*gdcmconv --raw"):
        read_scan(jpip)
    unknown = _series(tmp_path / "new", "JPEG2000", "1.2.840.10008.1.2.4.99")
    for path in (unknown, unknown + "/im001.dcm"):
        with pytest.raises(SceneError, match=r"no DICOM series.*: its pixel data are encoded as an unknown transfer "
                                             r"syntax \(transfer syntax UID 1\.2\.840\.10008\.1\.2\.4\.99\)"):
            read_scan(path)


@pytest.mark.parametrize("voxel", [5e-6, 250.0])
def test_a_scan_of_nanometre_or_metre_voxels_is_seen(tmp_path, voxel):
    r"""A researcher renders an electron-microscopy stack written in millimetres (5 nm voxels: 5e-6 mm), or
    a micro-CT NRRD whose 250 micrometre spacing the scanner wrote as ``250`` (read as mm: 32 voxels make
    a box 8 m wide): ``rcq render stack.nrrd -o s.png``. Before: the image was black, without a word (0 %
    of the pixels lit): the camera frames the box from 1e-5 mm, or from 3.2e4 mm, and Mitsuba's default
    clipping planes (near 0.01, far 1e4) cut the whole box away. Now the clipping planes follow the
    camera's distance (1 % of it in front, 3 times it plus the box behind): 13.7 % of the 32 x 32 pixels
    lit, the image of the same grid at 20 micrometre voxels to within 7.2e-6 (at 64 x 64 through ``rcq
    render``: 24.7 % lit, within 2 of 255 but for one pixel)."""
    from rcq import scan as rs

    data = _ct(n=32, nz=12)
    images = {}
    for sp in (0.02, voxel):
        path = _nifti(tmp_path / f"v{sp:g}.nii.gz", data, spacing=(sp, sp, sp))
        images[sp] = rs.render_scan(rs.prepare(path, res=32, warn=lambda line: None))[..., :3]
    lit = float(np.mean(images[voxel].max(axis=2) > 0.02))
    assert lit > 0.1, lit
    assert float(np.abs(images[voxel] - images[0.02]).max()) < 1e-3


@pytest.mark.parametrize("ext", ["mha", "nrrd"])
def test_a_header_with_a_zero_spacing_is_named_as_such(tmp_path, ext):
    r"""A researcher's converter wrote a MetaImage with ``ElementSpacing = 0.7 0.7 0`` (or a NRRD whose
    third space direction is ``(0,0,0)``): the slice spacing left 0. ``rcq render scan.mha -o s.png``.
    Before: 'its header describes 6x5x4 voxels (480 bytes) but they could not be read; ... holds 480 bytes
    of voxels: the file is truncated, or its data file missing or short (ITK: Refusing to change spacing
    from [1, 1, 1] to [0.7, 0.7, 0])': the file was blamed for being short while it holds every byte. Now:
    'its header's voxel spacing is not positive ... correct the header's spacing (NRRD: 'spacings' or
    'space directions'; MetaImage: 'ElementSpacing')'."""
    import re

    import SimpleITK as sitk

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    img = sitk.GetImageFromArray(np.random.default_rng(0).random((4, 5, 6)).astype(np.float32))
    img.SetSpacing((0.7, 0.7, 2.0))
    path = tmp_path / f"scan.{ext}"
    sitk.WriteImage(img, str(path))
    raw = path.read_bytes()
    if ext == "mha":
        raw = re.sub(rb"ElementSpacing = [^\n]*", b"ElementSpacing = 0.7 0.7 0", raw, count=1)
    else:
        assert b"(0,0,2)" in raw
        raw = raw.replace(b"(0,0,2)", b"(0,0,0)", 1)
    path.write_bytes(raw)
    with pytest.raises(SceneError, match=r"its header's voxel spacing is not positive .*Refusing to change spacing"):
        read_scan(str(path))


def _set_implicit(raw: bytes, tag: bytes, old: bytes, new: bytes) -> bytes:
    """Replace one element's value in an implicit-VR little-endian DICOM file (tag as 4 bytes, group then
    element, little endian), with its new length."""
    at = tag + len(old).to_bytes(4, "little") + old
    assert raw.count(at) == 1, raw.count(at)
    return raw.replace(at, tag + len(new).to_bytes(4, "little") + new)


def test_per_slice_rescale_is_applied_to_every_slice_in_full(tmp_path):
    r"""A PET or MR series from PACS whose slices each carry their own Rescale Slope and Intercept (stored
    uint16; the first slice slope 1 and intercept 0, the others slope 0.37 or 1.5, or intercept -1024).
    ``rcq render pet/ -o p.png``. Before: ITK's series reader took its pixel type from the first slice
    (unsigned 16 bits) and cast every other slice's rescaled values to it: 373.7 read as 373, 381.1 as
    381, and 1020 - 1024 = -4 wrapped to 65532. Now a series whose rescales differ is read as float32:
    1000, 373.7, -4, 381.1, 1560, as each slice's own tags say."""
    import locale

    import SimpleITK as sitk

    from rcq.io.readers import read_scan

    folder = tmp_path / "pet"
    folder.mkdir()
    uid = "1.2.826.0.1.3680043.2.1125.1.81"
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    saved = locale.setlocale(locale.LC_ALL)
    try:
        for k in range(5):
            sl = sitk.GetImageFromArray(np.full((8, 8), 1000 + 10 * k, np.uint16))
            for tag, value in (("0008|0060", "PT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                               ("0020|0037", "1\\0\\0\\0\\1\\0"), ("0020|0032", f"0\\0\\{2.0 * k}"),
                               ("0020|0013", str(k + 1)), ("0008|0018", f"{uid}.3.{k + 1}"),
                               ("0028|1052", "0"), ("0028|1053", "1")):
                sl.SetMetaData(tag, value)
            writer.SetFileName(str(folder / f"s{k}.dcm"))
            writer.Execute(sl)
    finally:
        locale.setlocale(locale.LC_ALL, saved)
    slope, intercept = b"\x28\x00\x53\x10", b"\x28\x00\x52\x10"
    for k, (new_slope, new_intercept) in enumerate([(None, None), (b"0.37", None), (None, b"-1024 "),
                                                    (b"0.37", None), (b"1.5 ", None)]):
        path = folder / f"s{k}.dcm"
        raw = path.read_bytes()
        if new_slope:
            raw = _set_implicit(raw, slope, b"1 ", new_slope)
        if new_intercept:
            raw = _set_implicit(raw, intercept, b"0 ", new_intercept)
        path.write_bytes(raw)
    scan = read_scan(str(folder))
    np.testing.assert_allclose(scan.data[:, 0, 0], [1000, 373.7, -4, 381.1, 1560], rtol=1e-6)


def test_a_localizer_filed_in_the_axial_series_is_left_out(tmp_path):
    r"""A PACS export files the scout (a coronal localizer, im000.dcm) in the same series as the 5 axial
    slices, as some scanners do: ``rcq render ct/ -o ct.png``. Before: GDCM put it last and the series was
    refused: 'its 6 slices are not evenly spaced (2 mm apart, but 10 mm between slices 5 and 6 ... (im005.dcm
    and im000.dcm)): a slice missing or unreadable ... Complete the series': the wrong diagnosis, the
    axial slices complete. Now the slices across the series' main orientation are left out with a warning
    naming them ('1 of its 6 slices lie across the others (a localizer or scout: im000.dcm)'), and the 5
    axial slices are read (values 1 to 5, 2 mm apart)."""
    import locale

    import SimpleITK as sitk

    from rcq.io.readers import read_scan

    folder = tmp_path / "ct"
    folder.mkdir()
    uid = "1.2.826.0.1.3680043.2.1125.1.82"
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    saved = locale.setlocale(locale.LC_ALL)
    try:
        for k in range(6):
            sl = sitk.GetImageFromArray(np.full((8, 8), k, np.int16))
            sl.SetSpacing((0.5, 0.5))
            orient, pos = ("1\\0\\0\\0\\1\\0", f"0\\0\\{2.0 * k}") if k else ("1\\0\\0\\0\\0\\-1", "0\\50\\20")
            for tag, value in (("0008|0060", "CT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                               ("0020|0037", orient), ("0020|0032", pos), ("0020|0013", str(k + 1)),
                               ("0008|0018", f"{uid}.3.{k + 1}")):
                sl.SetMetaData(tag, value)
            writer.SetFileName(str(folder / f"im{k:03d}.dcm"))
            writer.Execute(sl)
    finally:
        locale.setlocale(locale.LC_ALL, saved)
    with pytest.warns(UserWarning, match=r"1 of its 6 slices lie across the others \(a localizer or scout: "
                                         r"im000\.dcm\)"):
        scan = read_scan(str(folder))
    assert scan.shape_xyz == (8, 8, 5) and scan.data[:, 0, 0].tolist() == [1, 2, 3, 4, 5]
    np.testing.assert_allclose(scan.spacing, [0.5, 0.5, 2.0])


def test_a_no_data_fill_value_near_float32s_largest_is_named(tmp_path):
    r"""A researcher's pipeline writes a float32 NIfTI whose voxels outside the mask hold -3.4028235e38
    (-FLT_MAX, a common 'no data' fill value), or a float64 one with 1e300: ``rcq render map.nii.gz -o
    m.png``. Before: for -FLT_MAX 'the grid as reconstructed disagrees with Mitsuba's own gridvolume ...
    (max differences trilinear/clamp inf, ...); please report this scene' (float32 interpolation overflows
    on the difference of two voxels), and for 1e300 an error blaming the preset's TF ('control points 1 and
    2 ... changes by 8.78e-301 per unit value'). Now the scan is refused naming the data: '2000 voxels of
    magnitude above 1.7e+38 (e.g. -3.4028235e+38 at voxel x,y,z=(0, 0, 0)) ... a 'no data' fill value ...?
    Replace them first'. A fill value of -1e30 still renders."""
    import nibabel as nib

    from rcq import scan as rs
    from rcq.errors import SceneError

    a = np.random.default_rng(2).random((20, 20, 20)) * 100
    for fill, dtype in ((-float(np.finfo(np.float32).max), np.float32), (1e300, np.float64)):
        a[:5] = fill
        path = str(tmp_path / "map.nii.gz")
        nib.save(nib.Nifti1Image(a.astype(dtype), np.eye(4)), path)
        with pytest.raises(SceneError, match=r"holds 2000 voxels of magnitude above 1\.7e\+38 \(e\.g\. .* at voxel "
                                             r"x,y,z=\(0, 0, 0\)\).*'no data' fill value"):
            rs.prepare(path, res=16, warn=lambda line: None)
    a[:5] = -1e30
    nib.save(nib.Nifti1Image(a.astype(np.float32), np.eye(4)), path)
    img = rs.render_scan(rs.prepare(path, res=16, warn=lambda line: None))
    assert np.isfinite(img).all() and img[..., :3].max() > 0.01


def test_a_pacs_export_folder_names_the_series_folders_below_it(tmp_path):
    r"""A clinician copies a PACS or CD export (DICOM/ST000000/SE000001/IM0000..., files without an
    extension) and gives its top folder: ``rcq render export -o ct.png``. Before: 'folder 'export' holds no
    DICOM series', though 46 DICOM files lay two levels down. Now: '... holds no DICOM series; its
    subfolders hold DICOM files: export/DICOM/ST000000/SE000001 (4 files), export/DICOM/ST000000/SE000002 (4
    files); give one of them', and the first of them renders."""
    import os
    import re

    from rcq.cli import main
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    export = tmp_path / "export"
    for k in (1, 2):
        series = _series(tmp_path / f"s{k}")
        target = export / "DICOM" / "ST000000" / f"SE00000{k}"
        target.mkdir(parents=True)
        for i, name in enumerate(sorted(os.listdir(series))):
            os.rename(os.path.join(series, name), target / f"IM{i:06d}")
    top = str(export)
    first = os.path.join(top, "DICOM", "ST000000", "SE000001")
    with pytest.raises(SceneError, match=rf"holds no DICOM series; its subfolders hold DICOM files: {re.escape(first)} "
                                         r"\(4 files\), .*SE000002 \(4 files\); give one of them"):
        read_scan(top)
    assert main(["render", first, "-o", str(tmp_path / "ct.png"), "--res", "8"]) == 0


def test_a_scan_too_big_for_the_memory_is_refused_by_name_before_writing(tmp_path, monkeypatch):
    r"""A researcher renders a micro-CT larger than the machine's memory can render (here: the available
    memory made 1 MB, for a 64 x 64 x 40 scan needing 2.6 MB): ``rcq render big.nii.gz -o b.png``. Before:
    the scan was converted and written to a temporary float32 .vol first (for a 1024^2 x 1500 scan, 6 GiB
    of disk and time), then refused naming that file, one the user never gave: 'volume file
    '/tmp/rcq-scan-avemmfk9/data/scene.vol': a 64x64x40x1 grid needs about ...'. Now the render is refused
    before anything is written, naming the scan, its size, the memory needed and available, and what to do
    (crop or downsample, e.g. sitk.Shrink); ``rcq scene`` (no render) still writes it."""
    import rcq.io.volfile as volfile
    import rcq.scan.scene as scene_module
    from rcq import scan as rs
    from rcq.errors import SceneError

    path = _nifti(tmp_path / "big.nii.gz", _ct())
    prep = rs.prepare(path, res=16, warn=lambda line: None)
    written = []
    real = scene_module.write_vol
    monkeypatch.setattr(scene_module, "write_vol", lambda p, d: (written.append(p), real(p, d)))
    monkeypatch.setattr(volfile, "available_memory", lambda: 1_000_000)
    with pytest.raises(SceneError, match=r"scan '.*big\.nii\.gz': rendering its 64x64x40 voxels needs about .* "
                                         r"available: crop or downsample it first"):
        rs.render_scan(prep)
    with pytest.raises(SceneError, match=r"scan '.*big\.nii\.gz': rendering its 64x64x40 voxels"):
        rs.render_orbit(prep, str(tmp_path / "t.gif"), 2)
    assert written == []
    rs.write(prep, str(tmp_path / "big.xml"))
    assert len(written) == 1


def test_writing_a_scans_data_file_makes_no_copy_of_its_bytes(tmp_path):
    r"""``rcq render`` and ``rcq scene`` write the scan as a float32 .vol. Before: ``write_vol`` converted
    it to float32 and then made a second full copy (``tobytes``) to write: for a 512 x 512 x 300 int16 CT
    the peak rose by 600 MB over the scan (300 MB float32 twice), 2.4 GB more for a 1024^2 x 600
    micro-CT. Now the float32 array's own bytes are written: 300 MB (the conversion alone); for data
    already float32, no copy at all (tracemalloc's peak while writing 16 MB of float32: under 1 MB,
    before 16 MB). The file is the same."""
    import tracemalloc

    from rcq.io.volfile import HEADER, write_vol

    a = np.random.default_rng(4).random((64, 256, 256)).astype(np.float32)  # 16 MiB
    tracemalloc.start()
    try:
        write_vol(str(tmp_path / "a.vol"), a)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 0.1 * a.nbytes, peak
    back = np.fromfile(tmp_path / "a.vol", dtype="<f4", offset=HEADER.size).reshape(a.shape)
    assert np.array_equal(back, a)


@pytest.mark.parametrize("ext", ["nii", "nii.gz"])
def test_a_nifti2_file_is_read(tmp_path, ext):
    r"""A researcher renders a NIfTI-2 file (what HCP's pipelines, AFNI and nibabel write for large or
    64-bit headers): ``rcq render scan.nii -o s.png``. The module docstring promised NIfTI-1/2. Before:
    'scan 'scan.nii' could not be read: sitk::ERROR: Unable to determine ImageIO reader for "scan.nii"'
    (SimpleITK 2.5.8 reads NIfTI-1 only). Now nibabel reads it, placed by its affine (spacing 0.5, 0.6,
    0.7 mm, origin (10, 20, 30) RAS), the voxels as written; a 4D one takes --volume as NIfTI-1 does."""
    import nibabel as nib

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    a = np.random.default_rng(5).random((10, 12, 14)).astype(np.float32)
    affine = np.diag([0.5, 0.6, 0.7, 1.0])
    affine[:3, 3] = [10, 20, 30]
    path = str(tmp_path / f"scan.{ext}")
    nib.save(nib.Nifti2Image(a, affine), path)
    scan = read_scan(path)
    np.testing.assert_allclose(scan.affine, affine, atol=1e-6)
    assert np.array_equal(scan.data, a.transpose(2, 1, 0))
    nib.save(nib.Nifti2Image(np.stack([a, 2 * a, 3 * a], axis=3), affine), path)
    with pytest.raises(SceneError, match=r"is 4D \(3 volumes .*--volume K, K from 0 to 2"):
        read_scan(path)
    np.testing.assert_allclose(read_scan(path, volume=2).data, 3 * a.transpose(2, 1, 0), rtol=1e-6)


def test_a_freesurfer_mgz_is_read_and_placed_by_its_affine(tmp_path, capsys):
    r"""A neuroscientist renders FreeSurfer's output, ``rcq render subj/mri/T1.mgz -o t1.png``. Before: not a
    scan extension, so it was read as an XML scene: 'scene file 'T1.mgz' is not valid XML ...; it is
    gzip-compressed: name it by what it holds (e.g. scan.nii.gz) or decompress it' (renaming it .nii.gz
    makes a broken NIfTI), and with --res 'apply to a scan file'. Now .mgz and .mgh are read by nibabel,
    placed by their vox2ras affine (here a 1 mm LIA-like conformed affine, as FreeSurfer writes), 4D
    frames with --volume; the render works."""
    import nibabel as nib

    from rcq.cli import main
    from rcq.io.readers import read_scan

    a = (np.random.default_rng(6).random((16, 18, 20)) * 100).astype(np.uint8)
    affine = np.array([[-1.0, 0, 0, 8], [0, 0, 1, -10], [0, -1, 0, 9], [0, 0, 0, 1]])  # FreeSurfer's LIA
    path = str(tmp_path / "T1.mgz")
    nib.save(nib.MGHImage(a, affine), path)
    scan = read_scan(path)
    np.testing.assert_allclose(scan.affine, nib.load(path).affine, atol=1e-5)
    assert np.array_equal(scan.data, a.transpose(2, 1, 0))
    assert main(["render", path, "-o", str(tmp_path / "t1.png"), "--res", "16"]) == 0, capsys.readouterr().err
    nib.save(nib.MGHImage(np.stack([a, a + 1], axis=3), affine), path)
    assert read_scan(path, volume=1).data.min() == a.min() + 1


@pytest.mark.parametrize("ext", ["nii.gz", "nrrd"])
def test_one_component_of_a_vector_image_is_rendered_with_volume_k(tmp_path, ext):
    r"""A researcher renders a vector image, a NIfTI of intent 'vector' with 3 components per voxel (a
    displacement field, DTI's principal direction) or a vector NRRD: ``rcq render field.nii.gz -o f.png``.
    Before: refused, 'has 3 components per voxel; rcq renders scalar volumes (convert colour or vector data
    to one channel first)', with no way to pick one from the command. Now the refusal names --volume K (0
    to 2), and ``--volume 1`` renders component 1 (values 2 here); K out of range is refused."""
    import nibabel as nib
    import SimpleITK as sitk

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path = str(tmp_path / f"field.{ext}")
    if ext == "nrrd":
        sitk.WriteImage(sitk.Compose([sitk.GetImageFromArray(np.full((12, 11, 10), k + 1.0, np.float32))
                                      for k in range(3)]), path)
    else:
        d = np.zeros((10, 11, 12, 1, 3), np.float32)
        for k in range(3):
            d[..., 0, k] = k + 1
        img = nib.Nifti1Image(d, np.eye(4))
        img.header.set_intent("vector")
        nib.save(img, path)
    with pytest.raises(SceneError, match=r"has 3 components per voxel .*pick one with --volume K, K from 0 to 2"):
        read_scan(path)
    scan = read_scan(path, volume=1)
    assert scan.shape_xyz == (10, 11, 12) and scan.value_range() == (2.0, 2.0)
    with pytest.raises(SceneError, match=r"'volume' must be a whole number from 0 to 2"):
        read_scan(path, volume=3)


def test_a_dicom_file_without_extension_with_scan_flags_says_what_it_is(tmp_path, capsys):
    r"""A clinician renders one file of a PACS export, which carries no extension (``IM0003``), with the
    flags a scan takes: ``rcq render export/IM0003 -o ct.png --res 96``. Before: '--res apply to a scan
    file (e.g. scan.nii.gz); for an XML scene edit it, fill its <default>s with -D ...': the file was
    taken for an XML scene and the user told that their scan flags do not apply to it. Now: ''IM0003' is
    not an XML scene; it is a DICOM file: name it .dcm, or give the folder that holds its series (--res:
    flags for scans)', what the same file without flags already said. Since then a DICOM file is known by
    its content (tests/scan/test_scan_cli.py): it renders, flags and all, as its folder does."""
    import os

    from rcq.cli import main

    series = _series(tmp_path / "export")
    first = sorted(os.listdir(series))[0]
    bare = os.path.join(series, "IM0003")
    os.rename(os.path.join(series, first), bare)
    assert main(["render", bare, "-o", str(tmp_path / "ct.png"), "--res", "8"]) == 0, capsys.readouterr().err
    assert (tmp_path / "ct.png").exists()
    assert main(["render", series, "-o", str(tmp_path / "ct.png"), "--res", "8"]) == 0  # its folder renders


def test_the_echoes_of_a_multi_echo_series_are_told_apart_by_echo_number(tmp_path):
    r"""A researcher exports a multi-echo MR series (2 echoes at each of 6 positions, Echo Numbers
    (0018,0086) 1 and 2, no Temporal Position Identifier; this scanner numbered the second echo's images
    first). ``rcq render mr/ --volume 0 -o e1.png``. Before: the volumes were told apart by Instance
    Number, so volume 0 was the second echo (values 100 to 105) and the message said 'told apart by their
    Instance Number'. Now Echo Numbers comes before Acquisition Time/Number and Instance Number: volume 0 is
    echo 1 (values 0 to 5), and the refusal says 'told apart by their Echo Numbers'."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    folder = _phase_series(tmp_path / "mr", phases=2, told_by="0018|0086",
                           instance=lambda echo, k: (1 - echo) * 6 + k + 1)
    with pytest.raises(SceneError, match=r"is 4D: 2 volumes of 6 slices each .*told apart by their Echo Numbers"):
        read_scan(folder)
    assert read_scan(folder, volume=0).data[:, 0, 0].tolist() == list(range(6))
    assert read_scan(folder, volume=1).data[:, 0, 0].tolist() == list(range(100, 106))
