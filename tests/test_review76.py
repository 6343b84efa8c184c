"""Review 76: the open world -- Mitsuba users' own scenes and researchers' own scans, as other people write
them (Mitsuba 3's tests and docs, converters' headers)."""

import struct
import warnings

import numpy as np
import pytest


def _rot():
    """Euler xyz 20, -35, 50 degrees: an oblique scan's direction cosines"""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()


def _oblique_affine():
    a = np.eye(4)
    a[:3, :3] = _rot() @ np.diag([0.7, 1.3, 2.5])
    a[:3, 3] = [-40.0, 12.0, 33.0]
    return a


def _nifti_with_negative_pixdim(path, qform_code, sform_code):
    """A 12 x 9 x 5 NIfTI-1 file placed by the oblique affine (as a qform and/or an sform), its pixdim[1]
    then written as -0.7 on disk, as some converters write a flipped axis; returns (data [x, y, z], the
    affine nibabel reads)."""
    import nibabel as nib

    data = np.arange(12 * 9 * 5, dtype=np.float32).reshape(12, 9, 5)
    img = nib.Nifti1Image(data, _oblique_affine())
    img.set_qform(_oblique_affine(), code=qform_code)
    img.set_sform(_oblique_affine(), code=sform_code)
    nib.save(img, str(path))
    raw = bytearray(path.read_bytes())
    assert struct.unpack("<f", raw[80:84])[0] == pytest.approx(0.7)  # pixdim[1]: bytes 76 + 4
    raw[80:84] = struct.pack("<f", -0.7)
    path.write_bytes(bytes(raw))
    from nibabel.imageglobals import logger

    logger.disabled = True  # nibabel's "setting to abs" line
    try:
        affine = np.asarray(nib.load(str(path)).affine, np.float64)
    finally:
        logger.disabled = False
    return data, affine


@pytest.mark.parametrize("codes", [(1, 0), (0, 1), (1, 2), (0, 0)])
def test_a_nifti_with_a_negative_pixdim_is_placed_by_its_affine_as_nibabel_reads_it(tmp_path, capfd, codes):
    """A researcher's NIfTI whose header gives the x voxel size as -0.7 (pixdim[1] < 0, which NIfTI does not
    allow; some converters write a flip so), placed by a qform and/or sform (codes as parametrized; (0, 0):
    neither, pixdim alone), read by ``read_scan`` (``rcq render scan.nii``). Before: refused, "scan ...: voxel
    spacing must be positive (got [-0.699999988079071, 1.2999999523162842, 2.5])": rcq's one-pass NIfTI
    reader took ITK's ImageIO spacing as it is, while ITK's own ImageFileReader (sitk.ReadImage) makes it
    positive and turns that direction round; and nibabel's "pixdim[1,2,3] should be positive; setting to abs
    of pixdim values" was printed on stderr. Now: the scan is placed by the affine nibabel (FSL, SPM) reads
    (its |pixdim|: the sform, the qform, or diag(-0.7, 1.3, 2.5) with the centre's offset), within 1e-6 mm,
    spacing (0.7, 1.3, 2.5), the voxels in nibabel's order; one rcq warning names the negative pixdim and
    that ITK (Slicer) mirrors the scan along x; nothing of nibabel's on stderr."""
    from rcq.io.readers import read_scan

    path = tmp_path / "neg.nii"
    data, affine = _nifti_with_negative_pixdim(path, *codes)
    capfd.readouterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    err = capfd.readouterr().err
    assert "should be positive" not in err, err
    said = [str(w.message) for w in caught if "pixdim" in str(w.message)]
    assert len(said) == 1 and "negative along x" in said[0] and "ITK" in said[0], said
    assert np.allclose(scan.affine, affine, rtol=0, atol=1e-6), (scan.affine, affine)
    assert np.allclose(scan.spacing, [0.7, 1.3, 2.5], atol=1e-6), scan.spacing
    assert np.array_equal(scan.data, data.transpose(2, 1, 0))
    if codes != (0, 0):  # the file's own oblique placement, not a default's
        assert np.allclose(scan.affine, _oblique_affine(), rtol=0, atol=1e-5)
