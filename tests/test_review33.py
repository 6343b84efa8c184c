r"""Review 33: a clinician's or researcher's own CT and MR scans as scanners, PACS and libraries write them
(DICOM series and multi-frame files, NIfTI, NRRD), read through ``rcq render`` / ``rcq scene`` /
:mod:`rcq.io.readers`. The test files are built here with SimpleITK, nibabel and pydicom; each test's
docstring says what the user did, what happened before and what happens now, with the numbers measured."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.test_review30 import _ct, _dicom_series


def test_percentile_presets_and_at_data_leave_the_files_padding_out(tmp_path):
    r"""A CT series padded outside its field of view with -2048 to -2025 (Pixel Padding Value -2048, Pixel
    Padding Range Limit -2025), rendered with a data-relative preset, ``rcq render ct/ --preset mr-generic``;
    and one padded with -2000 (Pixel Padding Value -2000) with a ParaView preset stretched over the scan,
    ``--preset pv.json@data``. Before: the percentiles took the padding voxels above its lowest value for
    data: the colour map ran from -2046 (not 40) to 1200 and the opacity ramp from -1000 (not 40); '@data'
    stretched the preset over -2000 to 1200. Now the padding is left out first: the same TF as the same CT
    without padding (range 40 to 1200, ramp from 40), and '@data' over -1000 to 1200, the range rcq reports."""
    from rcq.io.readers import read_scan
    from rcq.scan.render import prepare

    hu = _ct(pad=-2048)
    out = hu == -2048
    hu[out] = -2048 + np.random.default_rng(0).integers(0, 24, size=int(out.sum()))
    scan = read_scan(_dicom_series(tmp_path / "range", hu, (("0028|0120", "-2048"), ("0028|0121", "-2025"))))
    assert scan.padding == (-2048.0, -2025.0)
    quiet = {"res": 8, "warn": lambda *a, **k: None}
    padded = prepare(scan, preset="mr-generic", **quiet).info["resolved"]
    clean = hu.copy()
    clean[out] = -1000
    plain = prepare(read_scan(_dicom_series(tmp_path / "plain", clean)), preset="mr-generic", **quiet)
    np.testing.assert_allclose(padded["range"], plain.info["resolved"]["range"])
    np.testing.assert_allclose(padded["opacity"], plain.info["resolved"]["opacity"])
    assert padded["range"][0] == pytest.approx(40.0)

    pv = tmp_path / "pv.json"
    pv.write_text(json.dumps({"type": "linear", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]]}), encoding="utf-8")
    scan = read_scan(_dicom_series(tmp_path / "pad", _ct(pad=-2000), (("0028|0120", "-2000"),)))
    points = prepare(scan, preset=f"{pv}@data", **quiet).tf.points
    assert (float(points[0, 0]), float(points[-1, 0])) == (-1000.0, 1200.0)


def test_pixel_padding_of_a_series_whose_rescales_differ_is_found_in_every_slice(tmp_path):
    r"""A CT series from PACS whose slices carry their own Rescale Intercept (slices 1 to 3 store HU + 1024
    with intercept -1024, slices 4 to 6 HU with intercept 0) and one Pixel Padding Value, -976 (stored):
    -2000 HU in the first three slices, -976 HU in the others. ``rcq scene ct/ -o ct.xml``. Before: the
    padding was taken through the first slice's rescale only: -2000, so the last three slices' padding
    (-976) passed for data: "10.4% of the voxels hold -2000" and -976 among the voxels the TF warnings and
    percentiles count. Now every slice's padding is found through its own rescale and set to one value,
    -2000 (the lowest, below every voxel of data): "20.7% of the voxels hold -2000"."""
    from rcq.io.readers import read_scan
    from rcq.scan import check
    from tests.test_review22 import _set_implicit

    hu = _ct(pad=-2000)
    stored = np.where(hu == -2000, -976, hu)
    stored[:3] = np.where(hu[:3] == -2000, -976, hu[:3] + 1024)
    folder = _dicom_series(tmp_path / "ct", stored.astype(np.int16), (("0028|0120", "-976"),))
    for k in range(3):
        path = tmp_path / "ct" / f"s{k}.dcm"
        path.write_bytes(_set_implicit(path.read_bytes(), b"\x28\x00\x52\x10", b"0 ", b"-1024 "))
    scan = read_scan(folder)
    assert scan.padding == (-2000.0, -2000.0)
    np.testing.assert_array_equal(scan.data == -2000, hu == -2000)
    np.testing.assert_array_equal(scan.data[hu != -2000], hu[hu != -2000])
    share = 100 * np.mean(hu == -2000)
    assert check.range_text(scan.data, scan.padding).startswith(
        f"values -1000 to 1200; {share:.3g}% of the voxels hold -2000, the scanner's padding"), share


_PEAK = r"""
import gc, sys
import numpy as np
import SimpleITK  # noqa: F401 (its libraries loaded before the peak is measured)
from rcq.io.readers import read_scan

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024

want = np.load(sys.argv[2])
read_scan(sys.argv[3])  # once on a small scan of the same kind: what a first reading loads
gc.collect()
open("/proc/self/clear_refs", "w").write("5")  # the peak (VmHWM) from here
base = status("VmRSS")
scan = read_scan(sys.argv[1])
peak = status("VmHWM") - base
gc.collect()
assert np.array_equal(scan.data, want) and scan.data.flags.writeable
scan.data[0, 0, 0] += 1  # the array owns its voxels: writable, alive after the reader's image is gone
assert scan.data[0, 0, 0] == want[0, 0, 0] + 1
print(peak / scan.data.nbytes)
"""


@pytest.mark.parametrize("kind", ["nrrd", "dicom"])
def test_reading_a_scan_holds_its_voxels_once(tmp_path, kind):
    r"""A researcher reads a large CT (here 512 x 512 x 60 int16, 30 MiB; theirs 512 x 512 x 1500, 750 MiB)
    as a NRRD file or a DICOM series, ``rcq render ct.nrrd`` or ``read_scan("ct/")``, on a machine with
    little memory to spare. Before: SimpleITK's GetArrayFromImage copied ITK's voxels into NumPy's array,
    both held at once: the reading peaked at 2.00 (NRRD and DICOM) times the scan's size (RSS above what
    it was before, in a fresh process that had read a small scan once). Now the array is ITK's own buffer
    (writable, kept alive by the array): 1.00 and 1.01 times. ITK's NIfTI reader itself peaks at twice the
    size inside sitk.ReadImage (not changed here)."""
    import os
    import subprocess
    import sys

    import SimpleITK as sitk

    if not os.path.exists("/proc/self/clear_refs"):
        pytest.skip("needs Linux's /proc to measure the peak")
    data = np.random.default_rng(0).integers(-1000, 2000, size=(60, 512, 512)).astype(np.int16)
    np.save(tmp_path / "want.npy", data)
    if kind == "nrrd":
        path, small = str(tmp_path / "ct.nrrd"), str(tmp_path / "small.nrrd")
        sitk.WriteImage(sitk.GetImageFromArray(data), path)
        sitk.WriteImage(sitk.GetImageFromArray(data[:4, :8, :8]), small)
    else:
        path, small = _dicom_series(tmp_path / "ct", data), _dicom_series(tmp_path / "small", data[:4, :8, :8])
    out = subprocess.run([sys.executable, "-c", _PEAK, path, str(tmp_path / "want.npy"), small], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    ratio = float(out.stdout.split()[-1])
    assert ratio < 1.5, ratio

