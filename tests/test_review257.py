"""review257: a user's own scans, written by the field's libraries, rendered by rcq."""

import numpy as np
import pytest


def _raw(tmp_path, header: int):
    """A raw export: `header` bytes of header, then 4 x 3 x 2 big-endian int16 voxels (48 bytes)."""
    vox = np.arange(24, dtype=">i2").reshape(2, 3, 4)  # [z, y, x]
    path = tmp_path / "ct.raw"
    path.write_bytes(b"H" * header + vox.tobytes())
    return str(path), vox


def test_a_raw_file_with_a_header_larger_than_its_voxels_gets_the_offset(tmp_path):
    """A scanner's raw export with a big header: 1000003 bytes of header before 40 x 32 x 24 int16 voxels (61440
    bytes), ``rcq render big.raw --shape 40,32,24 --dtype int16`` (here 48 bytes of voxels after a 1000 byte
    header). Before: "needs 48 bytes after an offset of 0, but the file has 1048" and no guess: the header guess
    was made only for a header smaller than the voxels. Now: "a header of 1000 bytes before the voxels (--offset
    1000 ...)", 1048 - 48 = 1000; and --offset 1000 reads it, the voxel (x, y, z) = (3, 2, 1) being 1*12 + 2*4 + 3
    = 23. A header of 30 bytes (smaller than the voxels) is still said first, as before."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path, vox = _raw(tmp_path, 1000)
    raw = {"shape": (4, 3, 2), "dtype": "int16", "byte_order": "big"}
    with pytest.raises(SceneError, match=r"needs 48 bytes after an offset of 0, but the file has 1048: a header of "
                                         r"1000 bytes before the voxels \(--offset 1000; Python: offset=\.\.\.\)\?$"):
        read_scan(path, **raw)
    scan = read_scan(path, **raw, offset=1000)
    assert float(scan.data.reshape(2, 3, 4)[1, 2, 3]) == 23.0
    path, _ = _raw(tmp_path, 30)
    with pytest.raises(SceneError, match=r"the file has 78: a header of 30 bytes before the voxels \(--offset 30;"):
        read_scan(path, **raw)


def test_a_raw_offset_past_the_files_end_is_said_so(tmp_path):
    """``rcq render big.raw --shape 40,32,24 --dtype int16 --offset 5000000`` on a 1061443-byte file said "needs
    61440 bytes after an offset of 5000000, but the file has -3938557" (a negative size). Here a 1048-byte file
    (1000 bytes of header, 48 of voxels) with --offset 5000: now "'offset' (--offset) 5000 lies past the file's end
    (the file has 1048 bytes ...)" with the header its size leaves, 1048 - 48 = 1000. And a given offset short of
    the header (--offset 64) names the file's whole size and what lies after the offset, 1048 - 64 = 984, and the
    whole header's offset, 1000 (before: "the file has 984" and no header guess); 984 = 41 slices of 4 x 3 x 2
    bytes is guessed first."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path, _ = _raw(tmp_path, 1000)
    raw = {"shape": (4, 3, 2), "dtype": "int16", "byte_order": "big"}
    with pytest.raises(SceneError, match=r"'offset' \(--offset\) 5000 lies past the file's end \(the file has 1048 "
                                         r"bytes; shape 4x3x2 of int16 needs 48\): a header of 1000 bytes before "
                                         r"the voxels \(--offset 1000\)\?$"):
        read_scan(path, **raw, offset=5000)
    with pytest.raises(SceneError, match=r"needs 48 bytes after an offset of 64, but the file has 1048 \(984 after "
                                         r"the offset\): 41 slices of 4x3 \(--shape 4,3,41\); or a header of 1000 "
                                         r"bytes before the voxels \(--offset 1000;"):
        read_scan(path, **raw, offset=64)


def _volume():
    """A[i, j, k], i towards the patient's right (+x RAS), j anterior, k superior: 0, and a 1000 marker in the
    right-anterior-superior corner (i 6..8, j 5..6, k 4: index centroid (7, 5.5, 4)), a 600 "L" at the other."""
    a = np.zeros((10, 8, 6), np.int16)
    a[6:9, 5:7, 4] = 1000
    a[0:2, 0:2, 0:3] = 600
    a[0:4, 0, 0] = 600
    return a


def _marker_ras(scan):
    """The RAS mm centroid of the scan's 1000-voxels, from its fields alone: origin + direction (spacing * index)."""
    idx = np.argwhere(np.asarray(scan.data) > 900)[:, ::-1].astype(float)  # (Z, Y, X) -> (x, y, z) indices
    return scan.origin + scan.direction @ (scan.spacing * idx.mean(0))


def test_one_volume_written_by_nibabel_simpleitk_pydicom_and_tifffile_is_placed_alike(tmp_path):
    """A user writes one asymmetric volume (voxels 0.7 x 1.3 x 2 mm, the first voxel's centre at RAS (-20, -16,
    -24), tilted 20 degrees about x: R = [[1, 0, 0], [0, c, -s], [0, s, c]]) as the field's libraries write it: a
    NIfTI by nibabel stored with x flipped (LAS: the affine's first column -0.7 R e_x, its origin at the last
    voxel), a MetaImage by SimpleITK in LPS (the rows and columns flipped in storage, the direction L R with L =
    diag(-1, -1, 1), times diag(-1, -1, 1) for the flips), a DICOM series by pydicom (its files out of order, stored
    values (HU + 1024) / 2 with RescaleSlope 2, RescaleIntercept -1024, ImageOrientationPatient L R e_x, L R e_y),
    and a TIFF stack by tifffile (ImageJ resolution 1/0.7, 1/1.3 px/mm, spacing 2; placed at the origin, untilted,
    as rcq places a stack). The marker's centroid, index (7, 5.5, 4), must lie at RAS R (origin + (0.7 * 7, 1.3 *
    5.5, 2 * 4)) = R (-15.1, -8.85, -16) for the three medical files and at (4.9, 7.15, 8) for the stack: review257
    rendered them all (anterior, left, superior) to the same image, bit for bit (a swapped PixelSpacing in the DICOM
    files moved it 4.2 mm, the NIfTI's flip left out 3.5 mm: checked; 1e-4 asserted, NIfTI's float32 affine errs
    by about 1e-6 mm here)."""
    nib = pytest.importorskip("nibabel")
    sitk = pytest.importorskip("SimpleITK")
    pytest.importorskip("pydicom")
    tifffile = pytest.importorskip("tifffile")
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    from rcq.io.readers import read_scan

    a = _volume()
    sp = np.array([0.7, 1.3, 2.0])
    org = np.array([-20.0, -16.0, -24.0])
    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    lps = np.diag([-1.0, -1.0, 1.0])
    expect = rot @ (org + sp * [7, 5.5, 4])
    nx, ny, nz = a.shape

    aff = np.eye(4)  # LAS storage: index i' = nx - 1 - i
    aff[:3, :3] = rot @ np.diag(sp * [-1, 1, 1])
    aff[:3, 3] = rot @ (org + [(nx - 1) * sp[0], 0, 0])
    nib.save(nib.Nifti1Image(a[::-1].copy(), aff), str(tmp_path / "las.nii.gz"))

    im = sitk.GetImageFromArray(np.ascontiguousarray(a[::-1, ::-1].transpose(2, 1, 0)))  # LPS storage
    im.SetSpacing(tuple(sp))
    im.SetDirection(tuple((lps @ rot @ np.diag([-1.0, -1.0, 1.0])).ravel()))  # index axes -x, -y, +z
    im.SetOrigin(tuple(lps @ rot @ (org + [(nx - 1) * sp[0], (ny - 1) * sp[1], 0])))
    sitk.WriteImage(im, str(tmp_path / "lps.mha"))

    folder = tmp_path / "dcm"
    folder.mkdir()
    series, frame = generate_uid(), generate_uid()
    for n, k in enumerate([3, 0, 5, 1, 4, 2]):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = FileDataset(str(folder / f"s{n}.dcm"), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID, ds.SOPInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID
        ds.Modality, ds.PatientID, ds.InstanceNumber = "CT", "1", k + 1
        ds.SeriesInstanceUID, ds.StudyInstanceUID, ds.FrameOfReferenceUID = series, series, frame
        ds.Rows, ds.Columns = ny, nx
        ds.PixelSpacing = [float(sp[1]), float(sp[0])]  # between rows (y), between columns (x)
        ds.ImageOrientationPatient = [float(v) for v in np.r_[lps @ rot @ [1, 0, 0], lps @ rot @ [0, 1, 0]]]
        ds.ImagePositionPatient = [float(v) for v in lps @ rot @ (org + [0, 0, k * sp[2]])]
        ds.SliceThickness = float(sp[2])
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.RescaleSlope, ds.RescaleIntercept = 2, -1024
        ds.PixelData = ((a[:, :, k].T.astype(np.int32) + 1024) // 2).astype(np.int16).tobytes()  # [row j, col i]
        ds.save_as(str(folder / f"s{n}.dcm"), enforce_file_format=True)

    tifffile.imwrite(str(tmp_path / "stack.tif"), np.ascontiguousarray(a.transpose(2, 1, 0)), imagej=True,
                     resolution=(1 / 0.7, 1 / 1.3), metadata={"spacing": 2.0, "unit": "mm", "axes": "ZYX"})

    for name in ("las.nii.gz", "lps.mha", "dcm"):
        scan = read_scan(str(tmp_path / name))
        assert np.abs(_marker_ras(scan) - expect).max() < 1e-4, (name, _marker_ras(scan), expect)
        assert np.abs(np.asarray(scan.data, float).max() - 1000) < 1e-3, name  # the rescale applied: HU
    scan = read_scan(str(tmp_path / "stack.tif"))
    assert np.abs(_marker_ras(scan) - sp * [7, 5.5, 4]).max() < 1e-4, _marker_ras(scan)


@pytest.mark.parametrize("spacing, said", [((-1, 1, 1), "-1, 1, 1"), (0, "0"),
                                           ((1, float("nan"), 1), "1, nan, 1")])
def test_a_spacing_given_by_the_user_that_is_not_positive_names_the_option(tmp_path, spacing, said):
    """``rcq render ras.npy --spacing=-1,1,1`` (a user meaning to mirror x) or ``rcq render stack.tif
    --spacing=0``: before, "scan 'ras.npy': voxel spacing must be positive (got [-1.0, 1.0, 1.0])", naming
    neither the option nor how to mirror an axis. Now "'spacing' (--spacing) must be positive millimetres ...
    (got -1, 1, 1): to mirror an axis, flip the array (numpy.flip) or write the scan with an affine that says
    so". A positive spacing still reads: (0.7, 1.3, 2) back as given."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    np.save(tmp_path / "ras.npy", _volume())
    with pytest.raises(SceneError, match=rf"'spacing' \(--spacing\) must be positive millimetres, one number or "
                                         rf"three \(x, y, z\) \(got {said}\): to mirror an axis, flip the array"):
        read_scan(str(tmp_path / "ras.npy"), spacing=spacing)
    assert read_scan(str(tmp_path / "ras.npy"), spacing=(0.7, 1.3, 2)).spacing.tolist() == [0.7, 1.3, 2.0]
