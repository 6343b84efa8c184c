r"""A researcher's review with their own scan files, as the libraries and scanners write them (NRRD,
NIfTI, MetaImage, DICOM series, ...: rotated, anisotropic, tiny), and with output folders that already
hold something. Each test's docstring says what the user did, what happened before and what happens
now, with the numbers measured."""

from __future__ import annotations

import numpy as np

from rcq.cli import main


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
