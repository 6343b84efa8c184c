"""review79: follow-ups of reviews 76 and 77 -- a scan's extraction hint, nested media, booleans given as
integers."""

import re

import numpy as np
import pytest

from rcq.errors import SceneError
from rcq.io.readers import read_scan


@pytest.mark.parametrize("shape", [(4, 5, 6, 1, 3), (4, 5, 6, 2, 3), (4, 5, 6, 2, 1, 3), (4, 5, 6, 2, 3, 2)])
def test_a_scan_with_axes_beyond_the_fourth_is_told_the_slice_that_gives_one_3d_volume(shape, tmp_path):
    """A user renders a NIfTI of shape ``shape`` (a vector field saved without the vector intent; a time series
    of vectors) and follows the message's suggestion to extract one 3D volume with nibabel. Before: the
    (4, 5, 6, 1, 3) file (ITK drops its axis of 1: a 4D scan of 3 volumes) was told ``img.slicer[..., 0]``,
    which gives (4, 5, 6, 1), not a 3D volume; a 6D file (NIfTI holds 7 axes, ITK reads 5) failed with
    SimpleITK's own "RuntimeError: ... Unsupported number of dimensions specified by size: [ 1, 1, 1, 1, 1, 1 ]"
    from rcq's diagnostic. Now every case is a SceneError whose suggested ``img.slicer[...]`` has one index
    per axis beyond the third of the file: applied as written it gives (4, 5, 6), which rcq reads."""
    import nibabel as nib

    path = tmp_path / "v.nii"
    nib.save(nib.Nifti1Image(np.arange(np.prod(shape), dtype=np.float32).reshape(shape), np.eye(4)), str(path))
    with pytest.raises(SceneError) as err:
        read_scan(str(path))
    m = re.search(r"img\.slicer\[\.\.\.((?:, 0)+)\]", str(err.value))
    assert m, str(err.value)
    index = (Ellipsis,) + (0,) * m.group(1).count("0")
    one = nib.load(str(path)).slicer[index]
    assert one.shape == (4, 5, 6), (one.shape, str(err.value))
    nib.save(one, str(tmp_path / "one.nii"))
    scan = read_scan(str(tmp_path / "one.nii"))
    assert scan.data.shape == (6, 5, 4)  # (z, y, x), the file's first voxels: the volume at index 0 of each axis
    assert float(scan.data[0, 0, 1]) == float(np.arange(np.prod(shape)).reshape(shape)[1, 0, 0].ravel()[0])
