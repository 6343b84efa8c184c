"""Review 108: researchers' own scans, written as the tools they come from write them (a classic DICOM series
written slice by slice with pydicom, NIfTI with both qform and sform, NRRD with sheared `space directions` and
a `data file: LIST`, MetaImage with a TransformMatrix and an AnatomicalOrientation), read by rcq: each marker
voxel's position checked against the file's own physical coordinates, computed here from the format's
definition (DICOM PS3.3 C.7.6.2.1.1, nibabel's qform/sform rule, the NRRD and MetaIO specifications), not
through rcq."""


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
    ds.ImagePositionPatient = [f"{v:.{decimals}f}" for v in position]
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
        positions.append(np.round(position, decimals))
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
    under 2 sqrt(3) x 0.05 = 0.17 mm), are still read, each slice within 0.1 mm of its place."""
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
    # rounded to 0.1 mm: read, each slice where its header says within the rounding
    true = [1.25 * k for k in range(5)]
    positions, row, col, ps = _dicom_series(tmp_path / "rounded", true, tilt_deg=0.0, decimals=1)
    scan = read_scan(str(tmp_path / "rounded"))
    for k in range(5):
        got = (scan.affine @ [0, 0, k, 1.0])[:3]
        np.testing.assert_allclose(got, _dicom_world(positions[k], row, col, ps, 0, 0), atol=0.1)

