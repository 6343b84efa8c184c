"""Named views show the anatomy the right way round.

A 24^3 volume with one bright 4^3 marker in its right-anterior-superior
corner is written as NIfTI with an affine that flips and permutes the axes
(index x runs towards the patient's left, index y towards superior, index z
towards posterior), read back, framed from each named view and rendered.
The marker's image centroid must lie in the quadrant the radiological
convention puts that corner in (see rcq.scan.views).
"""

import numpy as np
import pytest

from rcq.io.readers import read_scan
from rcq.scan import prepare, render_scan

# (column side, row side) of the marker at the patient's right-anterior-superior corner.
EXPECTED = {
    "anterior": ("left", "top"),  # facing the patient: their right on our left
    "posterior": ("right", "top"),
    "left": ("left", "top"),  # seen from the patient's left: anterior on the left
    "right": ("right", "top"),
    "superior": ("right", "top"),  # from above, nose up: right on the right
    "inferior": ("left", "top"),  # from the feet, nose up: right on the left
}


@pytest.fixture(scope="module")
def marker_scan(tmp_path_factory):
    import nibabel as nib

    n = 24
    ijk = np.zeros((n, n, n), dtype=np.int16)  # nibabel's [i, j, k]
    # i -> left (so right is i small), j -> superior (superior is j large), k -> posterior (anterior is k small)
    ijk[2:6, n - 6:n - 2, 2:6] = 1000
    affine = np.array([[-2.0, 0, 0, 30], [0, 0, -3.0, 40], [0, 2.5, 0, -20], [0, 0, 0, 1]])
    path = tmp_path_factory.mktemp("orient") / "marker.nii.gz"
    nib.save(nib.Nifti1Image(ijk, affine), str(path))
    scan = read_scan(str(path))
    np.testing.assert_allclose(scan.affine, affine, atol=1e-5)  # the reader keeps the affine
    return scan


def _centroid(alpha):
    h, w = alpha.shape
    total = alpha.sum()
    assert total > 1.0, "the marker is not in the image"
    rows, cols = np.mgrid[0:h, 0:w]
    return float((cols * alpha).sum() / total) / w, float((rows * alpha).sum() / total) / h


@pytest.mark.parametrize("view", list(EXPECTED))
def test_marker_appears_in_the_expected_quadrant(marker_scan, tmp_path, view):
    tf = tmp_path / "marker.json"
    tf.write_text('{"type": "window_level", "window": 200, "level": 500, "alpha": 1}', encoding="utf-8")
    prep = prepare(marker_scan, preset=str(tf), view=view, res=48)
    img = render_scan(prep)
    x, y = _centroid(img[..., 3])
    col, row = EXPECTED[view]
    assert (x < 0.4) if col == "left" else (x > 0.6), f"{view}: marker centroid at x={x:.2f} of the width"
    assert y < 0.4 if row == "top" else y > 0.6, f"{view}: marker centroid at y={y:.2f} of the height"
