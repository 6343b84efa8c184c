"""Review 69: users' scans and media, as review 65 left them (one-voxel axes of rotated scans, flat
spectra, the exact reference under a scattering medium)."""

import warnings

import numpy as np
import pytest

_ROT = np.array([[0.8137977, -0.4409696, 0.3785223],  # Euler xyz 20, 30, 10 degrees
                 [0.4698463, 0.8825641, 0.0180283],
                 [-0.3420201, 0.1631759, 0.9254166]])


def _affine(shape, box_shape=None):
    """A rotated NIfTI affine of 1.5 x 2 x 2.5 mm voxels; with ``box_shape``, the voxels of ``shape`` resized
    to fill the box of ``box_shape`` voxels (the same box, more voxels)."""
    box_shape = shape if box_shape is None else box_shape
    m = _ROT @ np.diag([1.5, 2.0, 2.5]) @ np.diag(np.divide(box_shape, shape))
    corner = _ROT @ np.diag([1.5, 2.0, 2.5]) @ np.full(3, -0.5) + [10.0, -5.0, 3.0]
    a = np.eye(4)
    a[:3, :3], a[:3, 3] = m, corner - m @ np.full(3, -0.5)
    return a


def _render_nii(tmp_path, name, data, affine, *extra):
    import nibabel as nib
    import OpenEXR

    from rcq import cli

    nib.Nifti1Image(data.astype(np.float32), affine).to_filename(tmp_path / f"{name}.nii")
    out = tmp_path / f"{name}.exr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = cli.main(["render", str(tmp_path / f"{name}.nii"), "-o", str(out), "--res", "32", "-q",
                       "--preset", "mr-generic", *extra])
    assert rc == 0
    f = OpenEXR.File(str(out))
    return np.array(next(iter(f.channels().values())).pixels)


@pytest.mark.parametrize("shape", [(1, 1, 12), (7, 1, 1)])
def test_a_rotated_scan_with_two_one_voxel_axes_renders_where_its_marker_is(tmp_path, shape):
    r"""A 1 x 1 x 12 (or 7 x 1 x 1) NIfTI of 1.5 x 2 x 2.5 mm voxels with a rotated affine (Euler 20, 30, 10
    degrees), one bright voxel (a marker, 100 over a floor of 10), ``rcq render line.nii``. Before: refused,
    "the 1x1x12 gridvolume has one voxel along x, y ... its z axis is not along a world axis. Give the grid
    at least 2 voxels along every axis (repeat the slice), or use a 'to_world' ...", advice for XML users
    about an XML rcq wrote itself. Now the scene writes each one-voxel axis as two equal voxels over the same
    box and pins opacity_unit_distance to the scan's voxel length (1.5 mm): the image equals that of the
    same data stored as 2 x 2 x 12 voxels of the same box (rendered with opacity_unit_distance=1.5), max
    |difference| measured 0 to 4e-6; the marker's brightest pixel is the twin's, and moving the marker
    moves it."""
    n = max(shape)
    axis = int(np.argmax(shape))
    twin_shape = tuple(s if s > 1 else 2 for s in shape)
    images = {}
    for k in (2, n - 3):
        d = np.full(shape, 10.0)
        d[tuple(k if a == axis else 0 for a in range(3))] = 100.0
        twin = np.broadcast_to(d, twin_shape)
        img = _render_nii(tmp_path, f"line{k}", d, _affine(shape))
        ref = _render_nii(tmp_path, f"twin{k}", twin, _affine(twin_shape, shape),
                          "--raycast", "opacity_unit_distance=1.5")
        assert img[..., 3].max() > 0.05  # something is drawn
        np.testing.assert_allclose(img, ref, atol=2e-5)
        images[k] = img
    peaks = [np.unravel_index(np.argmax(im[..., :3].sum(-1)), im.shape[:2]) for im in images.values()]
    assert np.hypot(*np.subtract(*peaks)) >= 3  # the marker moved in the image (pixels)


def test_a_rotated_one_voxel_scan_keeps_its_voxel_length(tmp_path):
    r"""A rotated 1 x 1 x 1 NIfTI (one voxel of 1.5 x 2 x 2.5 mm, value 50), ``rcq render dot.nii``. Before:
    rendered, but with the voxel length read from the world-aligned bounding box of the rotated voxel:
    image mean 0.0387 and 759 pixels of alpha > 0.01, where the same box as 2 x 2 x 2 equal voxels
    (opacity per 1.5 mm) gives 0.0551 and 767. Now the voxel is written as 2 x 2 x 2 with the unit pinned:
    0.0551 and 767, max |difference| 4e-5."""
    one = _render_nii(tmp_path, "dot", np.full((1, 1, 1), 50.0), _affine((1, 1, 1)))
    two = _render_nii(tmp_path, "dot2", np.full((2, 2, 2), 50.0), _affine((2, 2, 2), (1, 1, 1)),
                      "--raycast", "opacity_unit_distance=1.5")
    np.testing.assert_allclose(one, two, atol=2e-4)
