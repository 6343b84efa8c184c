"""Reading scans: real data from wheels, written to every format and read back with its geometry.

nibabel's ``anatomical.nii`` (33 x 41 x 25, big-endian int16, 2 mm, x
flipped: an LAS affine) and nilearn's MNI152 template (197 x 233 x 189,
uint8, 1 mm) are written to NRRD, MetaImage, a DICOM series and .npy in the
test and read back; spacing, origin and direction must survive, and the
voxels at each physical position must be the same.
"""

import importlib.util
import os

import numpy as np
import pytest

from rcq.errors import SceneError
from rcq.io.readers import read_scan

ANATOMICAL = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                          "anatomical.nii")
MNI = os.path.join(os.path.dirname(importlib.util.find_spec("nilearn").origin), "datasets", "data",
                   "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz") if importlib.util.find_spec("nilearn") \
    else ""


def _sources():
    out = [pytest.param(ANATOMICAL, id="anatomical")]
    out.append(pytest.param(MNI, id="mni", marks=pytest.mark.skipif(not os.path.isfile(MNI or "/nonexistent"),
                                                                     reason="nilearn not installed")))
    return out


def write_dicom_series(img, folder):
    """Write a 3D SimpleITK image as one DICOM file per slice, with the tags that place it.

    GDCM's writer sets the process's C locale (its text encoding turns ASCII): it is put back after.
    """
    import locale

    import SimpleITK as sitk

    saved = locale.setlocale(locale.LC_ALL)
    try:
        _write_dicom_slices(sitk, img, folder)
    finally:
        locale.setlocale(locale.LC_ALL, saved)


def _write_dicom_slices(sitk, img, folder):
    os.makedirs(folder, exist_ok=True)
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    d = img.GetDirection()
    uid = "1.2.826.0.1.3680043.2.1125.1.42"
    common = [("0008|0060", "MR"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
              ("0008|103e", "rcq test series"),
              ("0020|0037", "\\".join(f"{v:.10g}" for v in (d[0], d[3], d[6], d[1], d[4], d[7]))),
              ("0018|0050", f"{img.GetSpacing()[2]:.10g}")]
    for k in range(img.GetDepth()):
        sl = img[:, :, k]
        for tag, val in common:
            sl.SetMetaData(tag, val)
        sl.SetMetaData("0020|0032", "\\".join(f"{v:.10g}" for v in img.TransformIndexToPhysicalPoint((0, 0, k))))
        sl.SetMetaData("0020|0013", str(k + 1))
        sl.SetMetaData("0008|0018", f"{uid}.3.{k + 1}")
        writer.SetFileName(os.path.join(folder, f"slice{k:04d}.dcm"))
        writer.Execute(sl)


def assert_same_field(a, b, atol=1e-4):
    """Every voxel of ``a`` has a voxel of ``b`` at the same RAS position (within atol mm) with the same value."""
    m = np.linalg.inv(b.affine) @ a.affine  # a's index -> b's index: a signed permutation plus an offset
    perm = np.round(m[:3, :3])
    assert np.allclose(m[:3, :3], perm, atol=atol) and sorted(np.abs(perm).sum(0)) == [1, 1, 1], m
    assert np.allclose(m[:3, 3], np.round(m[:3, 3]), atol=atol), m
    nx, ny, nz = a.shape_xyz
    ijk = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    ijk_b = np.round(ijk @ perm.T + m[:3, 3]).astype(np.int64)
    va = a.data[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
    vb = b.data[ijk_b[:, 2], ijk_b[:, 1], ijk_b[:, 0]]
    np.testing.assert_array_equal(va, vb)


@pytest.mark.parametrize("src", _sources())
def test_nifti_geometry_equals_nibabels(src):
    import nibabel as nib

    img = nib.load(src)
    scan = read_scan(src)
    np.testing.assert_allclose(scan.affine, img.affine, atol=1e-4)
    np.testing.assert_array_equal(scan.data, np.asarray(img.dataobj).transpose(2, 1, 0))
    assert scan.data.dtype == np.asarray(img.dataobj).dtype.newbyteorder("=")  # integer data keeps its type and units


@pytest.mark.parametrize("ext", [".nrrd", ".nhdr", ".mha", ".mhd"])
@pytest.mark.parametrize("src", _sources())
def test_nrrd_and_metaimage_keep_geometry(tmp_path, src, ext):
    import SimpleITK as sitk

    orig = read_scan(src)
    path = str(tmp_path / f"scan{ext}")
    sitk.WriteImage(sitk.ReadImage(src), path)
    back = read_scan(path)
    np.testing.assert_allclose(back.spacing, orig.spacing, rtol=1e-6)
    np.testing.assert_allclose(back.origin, orig.origin, atol=1e-4)
    np.testing.assert_allclose(back.direction, orig.direction, atol=1e-6)
    np.testing.assert_array_equal(back.data, orig.data)
    assert back.data.dtype == orig.data.dtype


def test_dicom_series_keeps_geometry(tmp_path):
    import SimpleITK as sitk

    orig = read_scan(ANATOMICAL)
    folder = str(tmp_path / "series")
    write_dicom_series(sitk.ReadImage(ANATOMICAL), folder)
    assert len(os.listdir(folder)) == orig.shape_xyz[2]
    back = read_scan(folder)
    assert back.format == "dicom"
    np.testing.assert_allclose(np.sort(back.spacing), np.sort(orig.spacing), rtol=1e-5)
    # DICOM's slice axis is the cross product of row and column: the LAS affine's third axis comes
    # back reversed, with the origin at the other end; each voxel keeps its position and value.
    assert_same_field(orig, back)
    np.testing.assert_allclose(back.corners().min(0), orig.corners().min(0), atol=1e-3)
    np.testing.assert_allclose(back.corners().max(0), orig.corners().max(0), atol=1e-3)


@pytest.mark.parametrize("src", _sources())
def test_npy_is_xyz_with_given_spacing(tmp_path, src):
    import nibabel as nib

    arr = np.asarray(nib.load(src).dataobj)  # nibabel's [x, y, z]
    path = str(tmp_path / "scan.npy")
    np.save(path, arr)
    back = read_scan(path, spacing=(0.5, 2, 3))
    np.testing.assert_array_equal(back.data, arr.transpose(2, 1, 0))
    np.testing.assert_allclose(back.affine, np.diag([0.5, 2, 3, 1]))


def test_raw_big_endian_and_vol(tmp_path):
    from rcq.io.volfile import write_vol

    orig = read_scan(ANATOMICAL)
    raw = tmp_path / "scan.raw"
    raw.write_bytes(b"HEAD" + orig.data.astype(">i2").tobytes())
    back = read_scan(str(raw), shape=orig.shape_xyz, dtype="int16", byte_order="big", offset=4, spacing=2)
    np.testing.assert_array_equal(back.data, orig.data)
    with pytest.raises(SceneError, match="needs 67650 bytes"):
        read_scan(str(raw), shape=orig.shape_xyz, dtype="int16", byte_order="big")
    with pytest.raises(SceneError, match="give the shape"):
        read_scan(str(raw))
    vol = str(tmp_path / "scan.vol")
    write_vol(vol, orig.data)
    np.testing.assert_array_equal(read_scan(vol).data, orig.data.astype(np.float32))


def test_spacing_is_refused_for_files_with_geometry():
    with pytest.raises(SceneError, match="carries its own voxel spacing"):
        read_scan(ANATOMICAL, spacing=1.0)


def test_mitsuba_places_each_voxel_where_the_affine_says(tmp_path):
    # The scene's gridvolume, evaluated by Mitsuba at the RAS position of voxel (i, j, k)'s centre
    # (affine @ (i, j, k)), returns that voxel's value: trilinear interpolation at a centre is exact.
    import drjit as dr
    import mitsuba as mi

    from rcq.io.scene import load_scene
    from rcq.optics.transfer import LinearTF
    from rcq.scan.scene import SceneSettings, write_scene

    scan = read_scan(ANATOMICAL)
    xml = str(tmp_path / "scene.xml")
    write_scene(scan, xml, LinearTF([[0, 1, 1, 1, 0], [1000, 1, 1, 1, 1]]), SceneSettings(res=8))
    scene = load_scene(xml)
    med = scene.shapes()[0].interior_medium()
    rng = np.random.default_rng(3)
    nx, ny, nz = scan.shape_xyz
    ijk = np.c_[rng.integers(0, nx, 200), rng.integers(0, ny, 200), rng.integers(0, nz, 200)]
    world = (scan.affine @ np.c_[ijk, np.ones(200)].T).T[:, :3]
    mei = dr.zeros(mi.MediumInteraction3f, 200)
    mei.p = mi.Point3f(*(world[:, c] for c in range(3)))
    _, _, sigma_t = med.get_scattering_coefficients(mei)
    got = np.array(sigma_t)[0]
    want = scan.data[ijk[:, 2], ijk[:, 1], ijk[:, 0]].astype(np.float64)
    np.testing.assert_allclose(got, want, atol=1e-3 * np.abs(want).max())
