"""Review 108: researchers' own scans, written as the tools they come from write them (a classic DICOM series
written slice by slice with pydicom, NIfTI with both qform and sform, NRRD with sheared `space directions` and
a `data file: LIST`, MetaImage with a TransformMatrix and an AnatomicalOrientation), read by rcq: each marker
voxel's position checked against the file's own physical coordinates, computed here from the format's
definition (DICOM PS3.3 C.7.6.2.1.1, nibabel's qform/sform rule, the NRRD and MetaIO specifications), not
through rcq."""

import re
import warnings

import numpy as np
import pytest

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])  # DICOM's, ITK's, NRRD's LPS to rcq's RAS+: x and y negated


# ---------------------------------------------------------------------------------------------------------
# DICOM: one file per slice


def _dicom_slice(path, pixels, position, orientation, series, *, pixel_spacing=(0.7, 0.9), slope=1.0,
                 intercept=0.0, number=1, description="AX", decimals=6):
    """One CT slice as a scanner's export writes it (explicit VR little endian, signed 16 bits): its Image
    Position (Patient) written with ``decimals`` decimals (LPS mm), its rescale as given."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID = "1.2.840.10008.5.1.4.1.1.2", generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.FrameOfReferenceUID = "1.2.826.0.1.108", series, "1.2.826.0.1.9"
    ds.Modality, ds.PatientName, ds.PatientID, ds.SeriesDescription = "CT", "P", "1", description
    ds.InstanceNumber = number
    places = decimals if isinstance(decimals, tuple) else (decimals,) * 3
    ds.ImagePositionPatient = [f"{v:.{n}f}" for v, n in zip(position, places, strict=True)]
    ds.ImageOrientationPatient = [f"{v:.6f}" for v in orientation]
    ds.PixelSpacing = [f"{v:g}" for v in pixel_spacing]
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.RescaleSlope, ds.RescaleIntercept = f"{slope:g}", f"{intercept:g}"
    ds.PixelData = pixels.astype("<i2").tobytes()
    ds.save_as(str(path), enforce_file_format=True)


MARKER = (2, 1, 3)  # column i, row j, slice k (in position order) of the one bright pixel


def _dicom_series(folder, along, *, tilt_deg=20.0, names=None, rescales=None, decimals=6):
    """A 6 x 4 pixel series of ``len(along)`` slices at ``along`` mm down their normal, its columns tilted by
    ``tilt_deg`` from the patient's posterior towards superior (a gantry tilt's orientation); each slice's
    pixels 10 + k, the marker pixel 1000. Returns (the slices' positions (LPS), row direction, column
    direction, Pixel Spacing)."""
    from pydicom.uid import generate_uid

    folder.mkdir(exist_ok=True)
    t = np.radians(tilt_deg)
    row, col = np.array([1.0, 0.0, 0.0]), np.array([0.0, np.cos(t), np.sin(t)])
    normal = np.cross(row, col)
    series, spacing = generate_uid(), (0.7, 0.9)
    positions = []
    for k, d in enumerate(along):
        position = np.array([-10.0, 20.0, 30.0]) + d * normal
        pixels = np.full((4, 6), 10 + k, np.int16)
        if k == MARKER[2]:
            pixels[MARKER[1], MARKER[0]] = 1000
        slope, intercept = rescales[k] if rescales else (1.0, 0.0)
        _dicom_slice(folder / (names[k] if names else f"s{k}.dcm"), pixels, position, [*row, *col], series,
                     pixel_spacing=spacing, slope=slope, intercept=intercept, number=k + 1, decimals=decimals)
        positions.append([round(float(v), n) for v, n in
                          zip(position, decimals if isinstance(decimals, tuple) else (decimals,) * 3, strict=True)])
    return np.array(positions), row, col, spacing


def _dicom_world(position, row, col, pixel_spacing, i, j):
    """DICOM PS3.3 C.7.6.2.1.1: pixel (column i, row j) of a slice lies at S + i * Xr * dc + j * Yr * dr,
    Xr, Yr its row and column direction cosines, dc the column spacing (Pixel Spacing's second value) and
    dr the row spacing (its first); in RAS+."""
    return LPS_TO_RAS @ (position + i * row * pixel_spacing[1] + j * col * pixel_spacing[0])


def _marker_world(scan):
    k, j, i = np.unravel_index(int(np.argmax(scan.data)), scan.data.shape)
    return (int(i), int(j), int(k)), (scan.affine @ [i, j, k, 1.0])[:3]


def test_a_tilted_dicom_series_of_shuffled_files_with_a_localizer_and_another_series_is_placed(tmp_path):
    """A researcher copies a tilted CT's slices into one folder with the scout and a second, coronal series;
    the files are named by their SOP UIDs' order, not the slices' (b, e, a, d, c), each slice rescaled on its
    own (slopes 1, 0.5, 2, 1.5, 1; intercepts 0, -1024, 5, -3.5, 0). ``read_scan(folder)`` reads the 5-slice
    axial series (warning of the other) in position order, the marker pixel (column 2, row 1 of the 4th slice
    by position, stored 1000 with slope 1.5 and intercept -3.5) reads 1496.5 at its DICOM position (8.2,
    -18.09, 37.29) RAS within 1e-4 mm, and every slice's value is its own rescale of 10 + k. This was right
    before this review and is kept (the twin is DICOM's own pixel-position formula, not ITK)."""
    pytest.importorskip("pydicom")
    from pydicom.uid import generate_uid

    from rcq.io.readers import read_scan

    rescales = [(1.0, 0.0), (0.5, -1024.0), (2.0, 5.0), (1.5, -3.5), (1.0, 0.0)]
    folder = tmp_path / "ct"
    positions, row, col, ps = _dicom_series(folder, [0.0, 2.5, 5.0, 7.5, 10.0],
                                            names=["b.dcm", "e.dcm", "a.dcm", "d.dcm", "c.dcm"], rescales=rescales)
    # the scout: one slice of another size and orientation, its own series; a coronal series of 3 slices
    _dicom_slice(folder / "scout.dcm", np.zeros((8, 3), np.int16), [0, 0, 0], [1, 0, 0, 0, 0, -1], generate_uid(),
                 pixel_spacing=(1, 1), description="LOC")
    other = generate_uid()
    for k in range(3):
        _dicom_slice(folder / f"cor{k}.dcm", np.zeros((4, 4), np.int16), [0, 2.0 * k, 0], [1, 0, 0, 0, 0, -1],
                     other, number=k + 1, description="COR")
    with pytest.warns(UserWarning, match=r"holds 3 series \(AX: 5 slices.*COR: 3 slices.*LOC: 1 slices"):
        scan = read_scan(str(folder))
    assert scan.shape_xyz == (6, 4, 5)
    marker, world = _marker_world(scan)
    assert marker == MARKER
    np.testing.assert_allclose(world, _dicom_world(positions[MARKER[2]], row, col, ps, *MARKER[:2]), atol=1e-4)
    assert float(scan.data.max()) == 1000 * 1.5 - 3.5
    np.testing.assert_array_equal(scan.data[:, 0, 0], [(10 + k) * s + b for k, (s, b) in enumerate(rescales)])
    # every corner voxel where DICOM puts it: the sheared grid (tilt) is the slices' own positions
    for i, j, k in ((0, 0, 0), (5, 0, 0), (0, 3, 4), (5, 3, 4)):
        np.testing.assert_allclose((scan.affine @ [i, j, k, 1.0])[:3], _dicom_world(positions[k], row, col, ps, i, j),
                                   atol=1e-4)


def test_a_dicom_series_of_unequal_slice_gaps_is_refused_not_misplaced(tmp_path):
    """A tilted series whose slices lie 2.5, 2.5, 3.0 and 2.5 mm apart (positions written to the micrometre,
    as scanners write them): ``read_scan(folder)``. Before: read as if evenly spaced, 2.625 mm apart (the
    uneven check allowed a fifth of a step, 0.525 mm, meant for positions rounded in the headers), every
    slice between the ends misplaced: slice 3 by 0.25 mm (5 mm along the normal put at 5.25), the marker on
    slice 4 by 0.125 mm (8 put at 7.875); a 9-slice series with one 2.9 mm gap among 2.5 mm ones by up to
    0.2 mm, silently. Now refused, naming the folder, the slices around the widest gap and how far a slice
    would be moved (0.25 mm, 9.5 % of a step); positions written to 0.1 mm (1.25 mm slices at 0.0, 1.2,
    2.5, 3.8, 5.0: steps of 1.2 and 1.3 mm), whose rounding explains their unevenness (a stray of 0.05 mm,
    under 2 x 0.05 mm, z's rounding along the normal twice), are still read, each slice within 0.1 mm of its
    place; so too where only z is written so, x and y to the micrometre (before this fix's second step the
    finest digit of any coordinate set the bound: refused, 'a slice 0.05 mm (4 % of a step) from where even
    spacing puts it')."""
    pytest.importorskip("pydicom")
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    _dicom_series(tmp_path / "gaps", [0.0, 2.5, 5.0, 8.0, 10.5])
    with pytest.raises(SceneError, match=r"'[^']*gaps'.* 5 slices are not evenly spaced \(2\.5 mm apart, but 3 mm "
                                         r"between slices 3 and 4 in position order \(s2\.dcm and s3\.dcm\)\).*"
                                         r"unequally spaced, a slice 0\.25 mm \(9\.5 % of a step\).*resample"):
        read_scan(str(tmp_path / "gaps"))
    _dicom_series(tmp_path / "gap9", [0.0, 2.5, 5.0, 7.5, 10.0, 12.9, 15.4, 17.9, 20.4])
    with pytest.raises(SceneError, match=r"9 slices are not evenly spaced \(2\.5 mm apart, but 2\.9 mm between "
                                         r"slices 5 and 6"):
        read_scan(str(tmp_path / "gap9"))
    # rounded to 0.1 mm: read, each slice where its header says within the rounding; so too where only z is
    # rounded so, x and y written to the micrometre (an axial series' normal is z: only z's rounding counts)
    true = [1.25 * k for k in range(5)]
    for name, decimals in (("rounded", 1), ("z_rounded", (6, 6, 1))):
        positions, row, col, ps = _dicom_series(tmp_path / name, true, tilt_deg=0.0, decimals=decimals)
        scan = read_scan(str(tmp_path / name))
        for k in range(5):
            got = (scan.affine @ [0, 0, k, 1.0])[:3]
            np.testing.assert_allclose(got, _dicom_world(positions[k], row, col, ps, 0, 0), atol=0.1)


# ---------------------------------------------------------------------------------------------------------
# MetaImage: TransformMatrix and AnatomicalOrientation


def _metaimage(path, matrix, orientation=None, *, offset=(10.0, -20.0, 30.0), spacing=(0.7, 0.8, 2.0)):
    """A 6 x 5 x 4 int16 MetaImage as a hand-written or pipeline header has it: ``TransformMatrix`` row by row
    (MetaIO: row k is index axis k's direction, LPS), the marker voxel (2, 1, 3) 700."""
    vol = np.zeros((4, 5, 6), np.int16)
    vol[MARKER[2], MARKER[1], MARKER[0]] = 700
    head = (f"ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
            f"TransformMatrix = {' '.join(f'{v:g}' for v in np.ravel(matrix))}\n"
            f"Offset = {' '.join(f'{v:g}' for v in offset)}\nElementSpacing = {' '.join(f'{v:g}' for v in spacing)}\n"
            + (f"AnatomicalOrientation = {orientation}\n" if orientation else "")
            + "DimSize = 6 5 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n")
    path.write_bytes(head.encode() + vol.tobytes())
    # MetaIO's physical point of index p: Offset + sum_k p_k * spacing_k * (row k of TransformMatrix), LPS
    lps = np.asarray(offset) + (np.asarray(matrix, float) * np.asarray(spacing)[:, None]).T @ np.asarray(MARKER, float)
    return LPS_TO_RAS @ lps


@pytest.mark.parametrize(("matrix", "orientation", "warned"), [
    (np.eye(3), "RAI", False),  # as ITK writes an identity direction: each axis named by the side it starts from
    (np.eye(3), "LPS", False),  # the same axes named by the side they run to (some writers): not a contradiction
    (np.eye(3), None, False),
    ([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], "ALI", False),  # x towards the posterior, y towards the right: ITK's ALI
    (np.eye(3), "RAS", True),  # a hand-written header meaning RAS+: neither reading fits the identity matrix
    ([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], "RAI", True),  # the matrix rotated, its orientation left as before
])
def test_a_metaimage_whose_anatomical_orientation_contradicts_its_matrix_is_warned_of(tmp_path, matrix,
                                                                                     orientation, warned):
    """A researcher's pipeline writes a MetaImage by hand: ``TransformMatrix = 1 0 0 0 1 0 0 0 1`` with
    ``AnatomicalOrientation = RAS`` (meaning RAS+), or turns the matrix 90 degrees and leaves the orientation
    ``RAI``. ``read_scan(ct.mha)``: placed by the TransformMatrix, as ITK (and so 3D Slicer) places it, which
    do not read AnatomicalOrientation: the marker where MetaIO's formula puts it. Before: the contradiction
    passed silently (the scan upside down, or turned, if the orientation was the true one). Now a warning names
    the file, both fields, the orientation its matrix has (ITK's 'RAI' / 'ALI') and what to correct; a header
    that agrees, read either way (ITK's 'RAI', each axis named by the side it starts from, or 'LPS', by the
    side it runs to), or has no AnatomicalOrientation, is read without one."""
    from rcq.io.readers import read_scan

    path = tmp_path / "ct.mha"
    want = _metaimage(path, matrix, orientation)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    marker, world = _marker_world(scan)
    assert marker == MARKER
    np.testing.assert_allclose(world, want, atol=1e-9)
    said = [str(w.message) for w in caught if "AnatomicalOrientation" in str(w.message)]
    if not warned:
        assert said == []
        return
    assert len(said) == 1, said
    has = "RAI" if np.allclose(matrix, np.eye(3)) else "ALI"
    assert str(path) in said[0] and f"'AnatomicalOrientation' is {orientation!r}" in said[0], said[0]
    assert "'TransformMatrix'" in said[0] and f"ITK names {has!r}" in said[0] and "correct" in said[0], said[0]


# ---------------------------------------------------------------------------------------------------------
# NRRD without a world space: the axes' own extent


@pytest.mark.parametrize(("centerings", "extra", "want_spacing", "want_first"), [
    # NRRD's definition (teem's NRRD_SPACING): a cell-centred axis's spacing is (max - min) / size, its first
    # sample's centre min + spacing / 2; a node-centred one's (max - min) / (size - 1), its first at min;
    # an axis of no centering is cell-centred (teem's nrrdDefaultCenter)
    ("cell cell cell", "", [12 / 6, 10 / 5, 8 / 4], [11.0, 21.0, 31.0]),
    ("node node node", "", [12 / 5, 10 / 4, 8 / 3], [10.0, 20.0, 30.0]),
    (None, "", [2.0, 2.0, 2.0], [11.0, 21.0, 31.0]),
    ("cell node cell", "spacings: nan 2.5 nan\n", [2.0, 2.5, 2.0], [11.0, 20.0, 31.0]),  # a spacing given: kept
])
def test_a_nrrd_placed_by_its_axis_mins_and_maxs_has_their_spacing(tmp_path, centerings, extra, want_spacing,
                                                                    want_first):
    """teem's ``unu axinfo -mm`` (and other NRRD writers without a world space) give each axis's extent as
    ``axis mins: 10 20 30`` and ``axis maxs: 22 30 38`` instead of ``spacings``; ``read_scan(ct.nrrd)``, a 6 x
    5 x 4 grid. Before: read at 1 mm along every axis (ITK's reader places the first sample by the extent,
    11 mm for a cell-centred x, but derives no spacing from it), silently: the marker voxel (2, 1, 3) of a
    cell-centred file at LPS (13, 22, 34) instead of (15, 23, 37), the scan half its size. Now each axis
    without a spacing has the one its extent gives, as NRRD defines it (cell: 12 mm / 6 = 2 mm; node: 12 mm
    / 5 = 2.4 mm), and no warning that it is read as 1 mm; a ``spacings`` value given is kept."""
    from rcq.io.readers import read_scan

    vol = np.zeros((4, 5, 6), np.int16)
    vol[MARKER[2], MARKER[1], MARKER[0]] = 700
    head = ("NRRD0004\ntype: short\ndimension: 3\nsizes: 6 5 4\n"
            + (f"centerings: {centerings}\n" if centerings else "")
            + f"axis mins: 10 20 30\naxis maxs: 22 30 38\n{extra}endian: little\nencoding: raw\n\n")
    path = tmp_path / "ct.nrrd"
    path.write_bytes(head.encode() + vol.tobytes())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    assert not [w for w in caught if "1 mm" in str(w.message)], [str(w.message) for w in caught]
    np.testing.assert_allclose(scan.spacing, want_spacing, rtol=1e-12)
    marker, world = _marker_world(scan)
    assert marker == MARKER
    # no world space: world axis k is index axis k, taken as LPS (as ITK takes it)
    want = LPS_TO_RAS @ (np.asarray(want_first) + np.asarray(want_spacing) * np.asarray(MARKER, float))
    np.testing.assert_allclose(world, want, atol=1e-9)


# ---------------------------------------------------------------------------------------------------------
# a detached header naming one file a slice


def _slices(folder, count=4):
    """``count`` slice files sl0.raw ... of 6 x 5 int16 voxels (60 bytes each), slice k holding 100 k + its
    index within the slice."""
    for k in range(count):
        (folder / f"sl{k}.raw").write_bytes((100 * k + np.arange(30, dtype="<i2")).tobytes())


_MHD = ("ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\nDimSize = 6 5 4\n"
        "ElementType = MET_SHORT\nElementDataFile = ")
_NHDR = "NRRD0004\ntype: short\ndimension: 3\nsizes: 6 5 4\nendian: little\nencoding: raw\ndata file: "


@pytest.mark.parametrize(("name", "header", "said"), [
    # MetaIO read these silently, the missing slice as zeros, the extra file left out
    ("a.mhd", _MHD + "LIST\nsl0.raw\nsl1.raw\nsl2.raw\n",
     r"'ElementDataFile' \(LIST\) names 3 data files, but its DimSize \(6 5 4\) needs 4, one for each 6x5 "
     r"slice: .*one file a slice"),
    ("b.mhd", _MHD + "LIST\nsl0.raw\nsl1.raw\nsl2.raw\nsl3.raw\nsl3.raw\n",
     r"'ElementDataFile' \(LIST\) names 5 data files, but its DimSize \(6 5 4\) needs 4"),
    ("c.mhd", _MHD + "sl%d.raw 0 2 1\n", r"'ElementDataFile' \(sl%d.raw 0 2 1\) names 3 data files, but its "
                                          r"DimSize \(6 5 4\) needs 4"),
    # NrrdIO refused these as "[nrrd] _nrrdDataFNCheck: expected 4 filenames (of 2-D pieces) but got 3"
    ("d.nhdr", _NHDR + "LIST\nsl0.raw\nsl1.raw\nsl2.raw\n",
     r"'data file' \(LIST\) names 3 data files, but its sizes \(6 5 4\) need 4"),
    ("e.nhdr", _NHDR + "sl%d.raw 0 2 1\n", r"'data file' \(sl%d.raw 0 2 1\) names 3 data files, but its sizes "
                                           r"\(6 5 4\) need 4"),
    # one slice file cut short: was "its header describes 6x5x4 voxels (240 bytes) but they could not be read
    # ... (ITK: Reason: No such file or directory)" (and MetaIO's "ideal = 60 : actual = 40" on stderr)
    ("f.mhd", _MHD + "LIST\nsl0.raw\nsl1.raw\nshort.raw\nsl3.raw\n",
     r"'short\.raw' holds 40 bytes, but each of its 4 data files must hold one 6x5 slice, 60 bytes"),
    ("g.nhdr", _NHDR + "LIST\nsl0.raw\nsl1.raw\nshort.raw\nsl3.raw\n",
     r"'short\.raw' holds 40 bytes, but each of its 4 data files must hold one 6x5 slice, 60 bytes"),
])
def test_a_header_naming_the_wrong_number_of_slice_files_is_refused_saying_so(tmp_path, capfd, name, header,
                                                                              said):
    """A microscopist's stack saved a slice a file, with a MetaImage or NRRD header listing them
    (``ElementDataFile = LIST`` / ``data file: LIST``, or a pattern ``sl%d.raw 0 2 1``), one slice left out
    of the list (or listed twice, or one file cut short); ``read_scan(header)``. Before: the MetaImage read,
    its last slice all zeros (3 files for 4 slices) or the extra file left out, silently; the NRRD refused as
    "[nrrd] _nrrdDataFNCheck: expected 4 filenames (of 2-D pieces) but got 3", a short file as "could not be
    read ... (ITK: Reason: No such file or directory)". Now refused before ITK reads, naming the header, its
    field, how many files it names and how many its sizes need (one a slice), or the short file and its
    bytes; the four-file list (and the pattern 0 to 3) still read, slice 3 holding 300 to 329."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    _slices(tmp_path)
    (tmp_path / "short.raw").write_bytes(b"\0" * 40)
    (tmp_path / name).write_text(header)
    capfd.readouterr()
    with pytest.raises(SceneError, match=said) as caught:
        read_scan(str(tmp_path / name))
    assert str(tmp_path / name) in str(caught.value)
    assert "ideal" not in capfd.readouterr().err
    mhd = name.endswith(".mhd")
    listed = "LIST\n" + "".join(f"sl{k}.raw\n" for k in range(4))
    for ok, tail in (("ok_list", listed), ("ok_pattern", "sl%d.raw 0 3 1\n")):
        (tmp_path / (ok + name[-5:])).write_text((_MHD if mhd else _NHDR) + tail)
        scan = read_scan(str(tmp_path / (ok + name[-5:])))
        np.testing.assert_array_equal(scan.data[3].ravel(), 300 + np.arange(30))


# ---------------------------------------------------------------------------------------------------------
# NIfTI: qform and sform both set, and disagreeing


def _quatern_affine(h):
    """The qform of NIfTI-1's header ``h`` by the standard's own formula (nifti1.h, method 2): quaternion
    (a, b, c, d), a = sqrt(1 - b^2 - c^2 - d^2); the z spacing times qfac = pixdim[0] (0 read as 1); offset
    qoffset_x, y, z."""
    b, c, d = (float(h[k]) for k in ("quatern_b", "quatern_c", "quatern_d"))
    a = np.sqrt(max(0.0, 1.0 - b * b - c * c - d * d))
    r = np.array([[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                  [2 * (b * c + a * d), a * a + c * c - b * b - d * d, 2 * (c * d - a * b)],
                  [2 * (b * d - a * c), 2 * (c * d + a * b), a * a + d * d - c * c - b * b]])
    pix = np.asarray(h["pixdim"], dtype=np.float64)
    qfac = -1.0 if pix[0] < 0 else 1.0
    out = np.eye(4)
    out[:3, :3] = r @ np.diag([pix[1], pix[2], qfac * pix[3]])
    out[:3, 3] = [float(h[k]) for k in ("qoffset_x", "qoffset_y", "qoffset_z")]
    return out


@pytest.mark.parametrize(("qcode", "scode", "frames"), [(1, 2, 0), (2, 1, 0), (1, 0, 0), (0, 1, 0), (4, 3, 0),
                                                        (1, 2, 1), (1, 0, 3)])
def test_a_nifti_with_a_qform_and_an_sform_that_disagree_is_placed_by_nibabels_rule(tmp_path, qcode, scode, frames):
    """An fMRI pipeline's output (FSL, SPM, ANTs) with the qform turned one way about z (a mirrored z: qfac
    -1) and the sform another about x, both codes set; a 4D file of one volume (dim[4] = 1) or of three
    (``volume=2``). ``read_scan(f.nii)``: placed by the sform where its code is set, else by the qform,
    nibabel's rule (``get_best_affine``), the marker voxel (2, 1, 3) where the header's srow or quaternion
    puts it, computed here by NIfTI-1's formulas; values as stored (volume 2 holds 3 x 500). This was right
    before this review (ITK's own reader, which takes the qform where the sform's code is not 'scanner', is
    corrected by rcq) and is kept."""
    nib = pytest.importorskip("nibabel")
    from rcq.io.readers import read_scan

    data = np.zeros((6, 5, 4) + ((frames,) if frames else ()), np.int16)
    data[2, 1, 3] = 500 * (1 + np.arange(frames)) if frames else 500
    t, u = 0.3, -0.5
    q = np.eye(4)
    q[:3, :3] = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]]) @ np.diag([0.8, 0.9, -1.5])
    q[:3, 3] = [10, -20, 30]
    sf = np.eye(4)
    sf[:3, :3] = np.array([[1, 0, 0], [0, np.cos(u), -np.sin(u)], [0, np.sin(u), np.cos(u)]]) @ np.diag([0.8, 0.9, 1.5])
    sf[:3, 3] = [-5, 7, 2]
    img = nib.Nifti1Image(data, None)
    img.header.set_qform(q, code=qcode)
    img.header.set_sform(sf, code=scode)
    path = tmp_path / "f.nii"
    nib.save(img, str(path))
    h = nib.load(str(path)).header
    assert float(h["pixdim"][0]) == -1.0  # the mirrored z is the qform's qfac
    srow = np.vstack([h["srow_x"], h["srow_y"], h["srow_z"], [0, 0, 0, 1]]).astype(np.float64)
    want = srow if h["sform_code"] > 0 else _quatern_affine(h)
    scan = read_scan(str(path), volume=2 if frames == 3 else None)
    marker, world = _marker_world(scan)
    assert marker == (2, 1, 3)
    np.testing.assert_allclose(world, (want @ [2, 1, 3, 1.0])[:3], atol=1e-4)
    assert float(scan.data.max()) == (1500 if frames == 3 else 500)


@pytest.mark.parametrize(("space", "to_ras", "data_file"), [
    ("left-posterior-superior", LPS_TO_RAS, None),
    ("right-anterior-superior", np.eye(3), None),
    ("left-posterior-superior", LPS_TO_RAS, "LIST"),
])
def test_a_nrrd_of_sheared_space_directions_is_placed_as_its_header_says(tmp_path, space, to_ras, data_file):
    """A NRRD (Slicer's or teem's) whose ``space directions`` are not orthogonal (a resampled oblique
    acquisition: (0.8,0.1,0) (0.3,0.9,0) (0,0.2,1.5)), its ``space origin`` (10,-20,30) and ``centerings:
    cell cell cell``, attached or as a ``data file: LIST`` of slices. ``read_scan``: the marker voxel (2, 1,
    3) at origin + 2 d_x + 1 d_y + 3 d_z in the header's space (NRRD's definition: the origin is the first
    sample's centre, whatever the centering), turned to RAS. This was right before this review and is kept."""
    from rcq.io.readers import read_scan

    dirs = np.array([[0.8, 0.1, 0.0], [0.3, 0.9, 0.0], [0.0, 0.2, 1.5]])  # row k: axis k's step
    origin = np.array([10.0, -20.0, 30.0])
    vol = np.zeros((4, 5, 6), np.int16)
    vol[MARKER[2], MARKER[1], MARKER[0]] = 700
    sd = " ".join("(" + ",".join(f"{v:g}" for v in d) + ")" for d in dirs)
    head = (f"NRRD0004\ntype: short\ndimension: 3\nspace: {space}\nsizes: 6 5 4\nspace directions: {sd}\n"
            f"centerings: cell cell cell\nendian: little\nencoding: raw\nspace origin: (10,-20,30)\n")
    if data_file:
        for k in range(4):
            (tmp_path / f"sl{k}.raw").write_bytes(vol[k].tobytes())
        path = tmp_path / "ct.nhdr"
        path.write_text(head + "data file: LIST\n" + "".join(f"sl{k}.raw\n" for k in range(4)))
    else:
        path = tmp_path / "ct.nrrd"
        path.write_bytes(head.encode() + b"\n" + vol.tobytes())
    scan = read_scan(str(path))
    marker, world = _marker_world(scan)
    assert marker == MARKER
    np.testing.assert_allclose(world, to_ras @ (origin + dirs.T @ np.asarray(MARKER, float)), atol=1e-9)


def test_an_enhanced_multiframe_ct_of_unequal_frame_gaps_is_refused_not_misplaced(tmp_path):
    """The same unequal gaps (2.5, 2.5, 3 and 2.5 mm) in one Enhanced CT file, each frame's Plane Position
    (Patient) written as pydicom writes a float (``8.0``), as a scanner's multi-frame export holds them:
    ``read_scan(ct.dcm)``. Before: read 2.625 mm apart, frame 3 moved by 0.25 mm, silently (a fifth of a
    step, 0.525 mm, allowed). Now refused as the series is, naming the file, the frames around the widest gap
    and how far a frame would move (0.25 mm); the same file at even 2.5 mm steps still read, 2.5 mm apart."""
    pytest.importorskip("pydicom")
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.test_review33 import _enhanced

    stored = np.stack([np.full((4, 6), 10 * k, np.int16) for k in range(5)])
    path = _enhanced(tmp_path / "ct.dcm", stored, positions=[(0.0, 0.0, z) for z in (0.0, 2.5, 5.0, 8.0, 10.5)])
    with pytest.raises(SceneError, match=r"'[^']*ct\.dcm'.* 5 frames are not evenly spaced \(2\.5 mm apart, but 3 mm "
                                         r"between frames 3 and 4, in position order\): its frames unequally "
                                         r"spaced, a frame 0\.25 mm .*Resample"):
        read_scan(str(path))
    even = _enhanced(tmp_path / "even.dcm", stored, positions=[(0.0, 0.0, 2.5 * k) for k in range(5)])
    assert read_scan(str(even)).spacing[2] == pytest.approx(2.5)


# ---------------------------------------------------------------------------------------------------------
# a TIFF stack


@pytest.mark.parametrize(("tags", "said", "spacing"), [
    ({"dpi": (254, 127)}, r"resolution tags give 0\.1 x 0\.2 mm a pixel \(254 x 127 pixels per inch\): 1 mm taken "
                          r"for its z voxel size; give --spacing 0\.1,0\.2,Z", (0.1, 0.2, 1.0)),
    ({"resolution": 50.0, "resolution_unit": 3}, r"resolution tags give 0\.2 x 0\.2 mm a pixel \(50 x 50 pixels "
                                                 r"per cm\).*--spacing 0\.2,0\.2,Z", (0.2, 0.2, 1.0)),
    # ImageJ's hyperstack: pixels per unit (its description's unit=micron), the slices' spacing= in that unit
    ({"resolution": 2.0, "resolution_unit": 1,
      "description": "ImageJ=1.54f\nimages=4\nslices=4\nunit=micron\nspacing=2.5\n"}, None, (0.0005, 0.0005, 0.0025)),
    ({}, r"no resolution tags: its pixel size is not in the file: 1 mm taken for its x, y, z voxel size; give "
         r"--spacing X,Y,Z", (1.0, 1.0, 1.0)),
])
def test_a_tiff_stack_is_read_at_the_pixel_size_its_tags_give(tmp_path, tags, said, spacing):
    """A microscopist's or a scanner's TIFF stack (4 pages of 6 x 5 uint16, written by Pillow), its resolution
    tags written by the tool it came from (254 x 127 dpi; 50 per cm; ImageJ's 2 pixels per micron and
    spacing=2.5); ``read_scan(stack.tif)``. Before review198: refused, naming the pixel size and the commands
    that save it as .npy. Now it is read: the voxels (Z, Y, X) as the pages hold them (voxel x=2, y=1, z=3 is
    page 3's row 1, column 2), at the pixel size the tags give in mm (25.4 / 254 = 0.1 mm, 25.4 / 127 = 0.2;
    10 / 50 = 0.2 mm; 1e-3 / 2 = 0.0005 mm, ImageJ's 2.5 micron slices 0.0025 mm); an axis none gives is 1 mm,
    with a warning naming --spacing; ``spacing=`` given wins over the file's."""
    import warnings

    from PIL import Image

    from rcq.io.readers import read_scan

    vol = np.arange(4 * 5 * 6, dtype=np.uint16).reshape(4, 5, 6)
    pages = [Image.fromarray(vol[k]) for k in range(4)]
    path = tmp_path / "stack.tif"
    extra = {}
    if "resolution" in tags:  # PIL writes these tags as given
        extra = {"resolution": tags["resolution"], "resolution_unit": tags["resolution_unit"]}
    if "description" in tags:
        extra["description"] = tags["description"]
    if "dpi" in tags:
        extra["dpi"] = tags["dpi"]
    pages[0].save(str(path), save_all=True, append_images=pages[1:], **extra)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    said_now = [str(w.message) for w in record]
    if said is None:
        assert not said_now, said_now
    else:
        assert len(said_now) == 1 and re.search(said, said_now[0]), said_now
    assert scan.data.shape == (4, 5, 6) and scan.data.dtype == np.uint16 and scan.data[3, 1, 2] == vol[3, 1, 2]
    np.testing.assert_allclose(scan.spacing, spacing, rtol=1e-12)
    assert scan.origin.tolist() == [0, 0, 0] and scan.direction.tolist() == np.eye(3).tolist()
    assert read_scan(str(path), spacing=(0.3, 0.4, 0.5)).spacing.tolist() == [0.3, 0.4, 0.5]


# ---------------------------------------------------------------------------------------------------------
# VTK image data and raw voxels


def test_a_vti_and_a_raw_file_are_placed_by_their_spacing_origin_and_direction(tmp_path):
    """A ParaView user's ``.vti`` (VTK's XML writer: spacing 0.5, 0.6, 2.5, origin (1, 2, 3), a Direction
    turned 53 degrees about z) and the same voxels as big-endian raw with ``shape``, ``dtype``, ``byte_order``
    and ``spacing`` given. ``read_scan``: the marker voxel (2, 1, 3) of the .vti at VTK's index-to-physical
    point, origin + Direction (spacing * index) (vtkImageData::TransformIndexToPhysicalPoint), taken as LPS
    as rcq's README says; the raw one at spacing * index from the origin, its index axes RAS+ (as a .npy's,
    nibabel's arrays, README); the raw voxels as stored
    (700 at the marker). This was right before this review and is kept."""
    vtk = pytest.importorskip("vtk")
    from vtk.util import numpy_support

    from rcq.io.readers import read_scan

    vol = np.zeros((4, 5, 6), np.int16)
    vol[MARKER[2], MARKER[1], MARKER[0]] = 700
    spacing, origin = np.array([0.5, 0.6, 2.5]), np.array([1.0, 2.0, 3.0])
    turn = np.array([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
    img = vtk.vtkImageData()
    img.SetDimensions(6, 5, 4)
    img.SetSpacing(*spacing)
    img.SetOrigin(*origin)
    img.SetDirectionMatrix(*turn.ravel())
    arr = numpy_support.numpy_to_vtk(vol.ravel(), deep=True)
    arr.SetName("ct")
    img.GetPointData().SetScalars(arr)
    writer = vtk.vtkXMLImageDataWriter()
    writer.SetFileName(str(tmp_path / "ct.vti"))
    writer.SetInputData(img)
    assert writer.Write() == 1
    point = [0.0, 0.0, 0.0]
    img.TransformIndexToPhysicalPoint(*MARKER, point)  # VTK's own placement of the marker
    np.testing.assert_allclose(point, origin + turn @ (spacing * MARKER), atol=1e-12)
    marker, world = _marker_world(read_scan(str(tmp_path / "ct.vti")))
    assert marker == MARKER
    np.testing.assert_allclose(world, LPS_TO_RAS @ np.array(point), atol=1e-9)

    (tmp_path / "ct.raw").write_bytes(vol.astype(">i2").tobytes())  # x fastest, then y, then z
    scan = read_scan(str(tmp_path / "ct.raw"), shape=(6, 5, 4), dtype="int16", byte_order="big", spacing=spacing)
    marker, world = _marker_world(scan)
    assert marker == MARKER and scan.data.max() == 700
    np.testing.assert_allclose(world, spacing * MARKER, atol=1e-12)  # index axes as RAS+, as .npy (README)
