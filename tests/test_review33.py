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


def _peak_env() -> dict:
    """The peak subprocesses' environment: glibc's mmap threshold fixed at its initial 128 KiB. By default
    glibc raises it after a large block is freed, so whether ITK's buffers come from mmap or the heap (and
    the peak RSS counted) depended on the process's earlier allocations: the same DICOM reading measured 2.01
    in the fresh clone's wheel install and 0.96 in an editable one (session 10). Fixed, both give 1.00-1.03,
    and the copy this checks against (SimpleITK's GetArrayFromImage) still 2.03."""
    import os

    return {**os.environ, "MALLOC_MMAP_THRESHOLD_": "131072"}


def _can_measure_peak() -> bool:
    """Whether this Linux lets a process reset its peak RSS (VmHWM), as the peak tests' subprocesses do."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


# slow tier (session 36): [dicom]; the default run keeps the voxels held once (rcq.io.readers' one ITK-buffer
# array, NRRD's and DICOM's alike) in [nrrd]
@pytest.mark.parametrize("kind", ["nrrd", pytest.param("dicom", marks=pytest.mark.slow)])
def test_reading_a_scan_holds_its_voxels_once(tmp_path, kind):
    r"""A researcher reads a large CT (here 384 x 384 x 40 int16, 11 MiB; theirs 512 x 512 x 1500, 750 MiB)
    as a NRRD file or a DICOM series, ``rcq render ct.nrrd`` or ``read_scan("ct/")``, on a machine with
    little memory to spare. Before: SimpleITK's GetArrayFromImage copied ITK's voxels into NumPy's array,
    both held at once: the reading peaked at 2.00 (NRRD and DICOM) times the scan's size (RSS above what
    it was before, in a fresh process that had read a small scan once). Now the array is ITK's own buffer
    (writable, kept alive by the array): 1.00 and 1.01 times. ITK's NIfTI reader itself peaks at twice the
    size inside sitk.ReadImage (not changed here)."""
    import subprocess
    import sys

    import SimpleITK as sitk

    if not _can_measure_peak():
        pytest.skip("needs Linux's /proc/self/clear_refs (writable) to measure the peak")
    data = np.random.default_rng(0).integers(-1000, 2000, size=(40, 384, 384)).astype(np.int16)
    np.save(tmp_path / "want.npy", data)
    if kind == "nrrd":
        path, small = str(tmp_path / "ct.nrrd"), str(tmp_path / "small.nrrd")
        sitk.WriteImage(sitk.GetImageFromArray(data), path)
        sitk.WriteImage(sitk.GetImageFromArray(data[:4, :8, :8]), small)
    else:
        path, small = _dicom_series(tmp_path / "ct", data), _dicom_series(tmp_path / "small", data[:4, :8, :8])
    out = subprocess.run([sys.executable, "-c", _PEAK, path, str(tmp_path / "want.npy"), small], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120, env=_peak_env())
    assert out.returncode == 0, out.stderr
    ratio = float(out.stdout.split()[-1])
    assert ratio < 1.5, ratio


def _enhanced(path, stored, spacing=(0.5, 0.6), step=2.0, origin=(-10.0, -20.0, 30.0), orient=(1, 0, 0, 0, 1, 0),
              rescales=None, positions=None, padding=None):
    """``stored`` (frames, rows, columns; int16) as one Enhanced CT Image file (pydicom), as scanners and PACS
    write multi-frame CT: Pixel Measures, Plane Orientation and (where ``rescales`` is None: slope 1,
    intercept -1024) Pixel Value Transformation in the Shared Functional Groups; each frame's Plane Position
    (``positions``, LPS mm; default ``origin`` + k ``step`` along the normal) and, where given, its own
    (slope, intercept) of ``rescales`` in the Per-frame Functional Groups; ``padding``: Pixel Padding Value."""
    pydicom = pytest.importorskip("pydicom")
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.sequence import Sequence
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    def item(**elements):
        ds = Dataset()
        for key, value in elements.items():
            setattr(ds, key, value)
        return Sequence([ds])

    frames, rows, cols = stored.shape
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.2.1"  # Enhanced CT Image Storage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID, ds.SeriesInstanceUID = generate_uid(), generate_uid()
    ds.Modality, ds.PatientName, ds.PatientID = "CT", "Phantom", "1"
    ds.Rows, ds.Columns, ds.NumberOfFrames = rows, cols, frames
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.ImageType = ["ORIGINAL", "PRIMARY", "AXIAL"]
    if padding is not None:
        ds.PixelPaddingValue = padding
    shared = Dataset()
    shared.PixelMeasuresSequence = item(PixelSpacing=[spacing[1], spacing[0]], SliceThickness=step,
                                        SpacingBetweenSlices=step)
    shared.PlaneOrientationSequence = item(ImageOrientationPatient=list(orient))
    if rescales is None:
        shared.PixelValueTransformationSequence = item(RescaleIntercept=-1024, RescaleSlope=1, RescaleType="HU")
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    normal = np.cross(orient[:3], orient[3:])
    per = []
    for k in range(frames):
        frame = Dataset()
        at = positions[k] if positions is not None else np.add(origin, k * step * normal)
        frame.PlanePositionSequence = item(ImagePositionPatient=[float(v) for v in at])
        frame.FrameContentSequence = item(InStackPositionNumber=k + 1, StackID="1")
        if rescales is not None:
            frame.PixelValueTransformationSequence = item(RescaleSlope=rescales[k][0], RescaleIntercept=rescales[k][1],
                                                          RescaleType="HU")
        per.append(frame)
    ds.PerFrameFunctionalGroupsSequence = Sequence(per)
    ds.PixelData = stored.astype("<i2").tobytes()
    ds.save_as(str(path), enforce_file_format=True)
    assert pydicom.dcmread(str(path)).NumberOfFrames == frames
    return str(path)


def test_an_enhanced_multiframe_ct_is_placed_and_rescaled_frame_by_frame(tmp_path):
    r"""A CT exported from a modern scanner or PACS as one Enhanced CT file (5 frames of 6 x 7, per-frame
    functional groups), ``rcq render ct.dcm -o ct.png``. Its geometry (an oblique stack, 0.5 x 0.6 x 2 mm,
    first frame at LPS (-10, -20, 30)) and a shared rescale (intercept -1024) were read right before and
    still are. Before: (1) frames with their own Rescale Slope (1, 1, 2, 2, 2; intercept -1024) were all
    read through the first frame's: -160, 260, 680 where the files say 704, 1544, 2384; (2) the Pixel
    Padding Value (-976 stored, -2000 HU) was taken as -976, not through the functional groups' rescale, so
    the padding passed for data. Now each frame is read through its own rescale (float32), and the padding
    is -2000."""
    from rcq.io.readers import read_scan

    hu = (np.arange(5 * 6 * 7).reshape(5, 6, 7) * 10 - 1000).astype(np.int16)
    o = (1, 0, 0, 0, np.cos(0.3), -np.sin(0.3))
    scan = read_scan(_enhanced(tmp_path / "oblique.dcm", hu + 1024, orient=o))
    np.testing.assert_array_equal(scan.data, hu)
    np.testing.assert_allclose(scan.spacing, [0.5, 0.6, 2.0])
    np.testing.assert_allclose(scan.origin, [10, 20, 30])
    lps = np.column_stack([o[:3], o[3:], np.cross(o[:3], o[3:])])
    np.testing.assert_allclose(scan.direction, np.diag([-1, -1, 1]) @ lps, atol=1e-6)

    (tmp_path / "b").mkdir()
    rescales = [(1.0, -1024.0)] * 2 + [(2.0, -1024.0)] * 3
    scan = read_scan(_enhanced(tmp_path / "b" / "ct.dcm", hu + 1024, rescales=rescales))
    want = np.array([(hu[k] + 1024) * s + i for k, (s, i) in enumerate(rescales)])
    np.testing.assert_allclose(scan.data, want)
    assert scan.data[:, 0, 0].tolist() == [-1000, -580, 704, 1544, 2384]

    (tmp_path / "c").mkdir()
    ct = np.full((5, 6, 7), -1000, np.int16)
    ct[:, :, :2], ct[:, 3, 4] = -2000, 500
    scan = read_scan(_enhanced(tmp_path / "c" / "ct.dcm", ct + 1024, padding=-976))
    assert scan.padding == (-2000.0, -2000.0) and int(scan.data.min()) == -2000


def test_an_enhanced_multiframe_ct_with_a_frame_missing_or_a_gantry_tilt(tmp_path):
    r"""Two Enhanced CT files whose frames' Plane Positions say more than the shared Pixel Measures:
    one with a frame missing (positions 0, 2, 4, 8, 10 mm), one acquired with a gantry tilt (each frame
    moved 0.5 mm along y as it steps 2 mm along z). ``rcq render ct.dcm``. Before: the first was read with
    1 mm voxels at the origin (GDCM dropped the whole geometry, silently: spacing 1, 1, 1 where the file
    says 0.5, 0.6, 2); the second as an upright stack, its last frame placed at RAS (0, 0, 8) instead of
    (0, -2, 8). Now the first is refused, naming the frames and the gap (as a series with a slice missing
    is), as is a file of two phases (6 frames at 3 positions: before, stacked as one volume of 6), and the
    second is a sheared grid (slice axis 2.06 mm along the frames' step) that puts every frame where the
    file says."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    ct = np.full((5, 6, 7), 24, np.int16)
    gap = [(0.0, 0.0, z) for z in (0.0, 2.0, 4.0, 8.0, 10.0)]
    with pytest.raises(SceneError, match=r"5 frames are not evenly spaced \(2 mm apart, but 4 mm between frames 3 "
                                         r"and 4, in position order\): a frame missing"):
        read_scan(_enhanced(tmp_path / "gap.dcm", ct, positions=gap))
    (tmp_path / "4d").mkdir()  # two phases of a cardiac CT in one file: frames at the same positions
    with pytest.raises(SceneError, match=r"its 6 frames lie at 3 positions \(several volumes in one file"):
        read_scan(_enhanced(tmp_path / "4d" / "ct.dcm", np.concatenate([ct[:3], ct[:3]]),
                            positions=[(0.0, 0.0, z) for z in (0, 2, 4, 0, 2, 4)]))
    (tmp_path / "t").mkdir()
    tilt = [(0.0, 0.5 * k, 2.0 * k) for k in range(5)]
    scan = read_scan(_enhanced(tmp_path / "t" / "tilt.dcm", ct, positions=tilt))
    np.testing.assert_allclose(scan.spacing, [0.5, 0.6, np.hypot(0.5, 2.0)])
    for k, at in enumerate(tilt):
        np.testing.assert_allclose((scan.affine @ [0, 0, k, 1])[:3], [-at[0], -at[1], at[2]], atol=1e-9)


def _slice(path, pixels, z, series, study, k, spacing=(0.5, 0.5)):
    """One CT slice (pydicom, explicit VR little endian) at LPS (0, 0, ``z``), axial, of ``series``."""
    pytest.importorskip("pydicom")
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID = "1.2.840.10008.5.1.4.1.1.2", generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.Modality, ds.PatientName, ds.PatientID = study, series, "CT", "P", "1"
    ds.InstanceNumber, ds.ImagePositionPatient, ds.ImageOrientationPatient = k + 1, [0, 0, z], [1, 0, 0, 0, 1, 0]
    ds.PixelSpacing, ds.SliceThickness, (ds.Rows, ds.Columns) = list(spacing), 2, pixels.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.RescaleSlope, ds.RescaleIntercept = 1, 0
    ds.StudyDate, ds.StudyTime, ds.StudyID, ds.AccessionNumber, ds.SeriesNumber = "20261214", "120000", "1", "1", 1
    ds.PixelData = pixels.astype("<i2").tobytes()
    ds.save_as(str(path), enforce_file_format=True)


def test_two_series_under_one_series_uid_are_told_apart_by_their_grid(tmp_path):
    r"""A PACS export where a derived series (a 10 x 10 reformat, 3 slices) was saved under the original's
    Series Instance UID beside it (8 x 8, 4 slices), and another folder where one slice has another size
    (8 x 6) or pixel spacing (0.7 mm, not 0.5). ``rcq render folder/``. Before: the first was refused as
    "its 7 slices are not evenly spaced (0.5 mm apart, but 1.5 mm ...): a slice missing" (the wrong cause),
    the odd-sized slice gave ITK's "ImageIO returns IO region that does not fully contain the requested
    region", and the slice of 0.7 mm was stacked silently at 0.5 mm. Now the slices are grouped by grid
    (rows, columns, pixel spacing): the grid most slices share is read, with a warning naming the others
    ("left out 3 of 10x10 pixels at 0.5 x 0.5 mm (e.g. b0.dcm); to read those, give one of their files"),
    and giving one of the others' files reads theirs; a lone odd slice is named, then the gap it leaves
    refused as a slice missing."""
    pytest.importorskip("pydicom")
    from pydicom.uid import generate_uid

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    folder = tmp_path / "two"
    folder.mkdir()
    series, study = generate_uid(), generate_uid()
    for k in range(4):
        _slice(folder / f"a{k}.dcm", np.full((8, 8), k, np.int16), 2.0 * k, series, study, k)
    for k in range(3):
        _slice(folder / f"b{k}.dcm", np.full((10, 10), 10 + k, np.int16), 2.0 * k + 0.5, series, study, k)
    with pytest.warns(UserWarning, match=r"read the 4 of 8x8 pixels at 0.5 x 0.5 mm \(e.g. a0.dcm\), left out 3 of "
                                         r"10x10 pixels at 0.5 x 0.5 mm \(e.g. b0.dcm\)"):
        scan = read_scan(str(folder))
    assert scan.shape_xyz == (8, 8, 4) and scan.data[:, 0, 0].tolist() == [0, 1, 2, 3]
    with pytest.warns(UserWarning, match=r"read the 3 of 10x10"):
        scan = read_scan(str(folder / "b1.dcm"))
    assert scan.shape_xyz == (10, 10, 3) and scan.data[:, 0, 0].tolist() == [10, 11, 12]
    np.testing.assert_allclose(scan.origin, [0, 0, 0.5])

    for name, shape, spacing in (("size", (6, 8), (0.5, 0.5)), ("spacing", (8, 8), (0.7, 0.7))):
        folder = tmp_path / name
        folder.mkdir()
        series = generate_uid()
        for k in range(4):
            odd = k == 2
            _slice(folder / f"{k}.dcm", np.full(shape if odd else (8, 8), k, np.int16), 2.0 * k, series, study, k,
                   spacing if odd else (0.5, 0.5))
        with pytest.warns(UserWarning, match=r"left out 1 of .* \(e.g. 2.dcm\)"), \
                pytest.raises(SceneError, match=r"not evenly spaced .*a slice missing"):
            read_scan(str(folder))


def test_a_nifti_whose_sform_and_qform_differ_reads_without_itks_warnings(tmp_path, capfd):
    r"""A researcher's NIfTI after a registration (FSL's flirt, ANTs) wrote a new sform (code 2, aligned:
    the axes swapped, 0.6 x 0.5 x 2 mm) beside the scanner's qform (0.5 x 0.6 x 2 mm): ``rcq render
    reg.nii.gz``. rcq places it by the sform, as nibabel, FSL and SPM do. Before: ITK's NIfTI reader also
    printed, twice, a 3-line "WARNING: In .../itkNiftiImageIO.cxx, line 2008 NiftiImageIO (0x...): ... has
    unexpected scales in sform" on stderr, about the geometry rcq does not take from it. Now nothing is
    printed; the placement is nibabel's, as before."""
    import nibabel as nib

    from rcq.io.readers import read_scan

    arr = np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6)
    img = nib.Nifti1Image(arr, None)
    img.set_qform(np.diag([0.5, 0.6, 2.0, 1.0]), code=1)
    sform = np.array([[0, -0.5, 0, 5], [0.6, 0, 0, 6], [0, 0, 2, 7], [0, 0, 0, 1.0]])
    img.set_sform(sform, code=2)
    nib.save(img, str(tmp_path / "reg.nii.gz"))
    capfd.readouterr()
    scan = read_scan(str(tmp_path / "reg.nii.gz"))
    np.testing.assert_allclose(scan.affine, sform)
    assert scan.data[0, 0, :3].tolist() == [0, 30, 60]
    err = capfd.readouterr().err
    assert "WARNING" not in err and "sform" not in err, err


def test_an_enhanced_multiframe_file_with_its_frames_out_of_position_order_is_sorted(tmp_path):
    r"""An Enhanced CT file whose frames are stored in acquisition order, not position order (frames at z =
    4, 0, 8, 2, 6 mm; each frame its own rescale, slope 1 to 5), as scanners and PACS that index frames by
    their Dimension Index write them: ``rcq render ct.dcm``. Before: stacked in file order (GDCM's) with 1 mm
    voxels (GDCM dropped the geometry: spacing 1, 1, 1 where the file says 0.5, 0.6, 2), the anatomy
    shuffled along z, every frame through the first frame's rescale: values 600, 0, 1200, 300, 900. Now the
    frames are sorted by position, each with its own rescale: 0, 200, 600, 1200, 2000 at z = 0, 2, 4, 6, 8."""
    from rcq.io.readers import read_scan

    stored_at = [2, 0, 4, 1, 3]  # the position (in steps of 2 mm) of each stored frame
    stored = np.stack([np.full((6, 7), 100 * k, np.int16) for k in stored_at])
    rescales = [(float(k + 1), 0.0) for k in stored_at]
    scan = read_scan(_enhanced(tmp_path / "ct.dcm", stored, positions=[(0.0, 0.0, 2.0 * k) for k in stored_at],
                               rescales=rescales))
    assert scan.data[:, 0, 0].tolist() == [0, 200, 600, 1200, 2000]
    np.testing.assert_allclose(scan.spacing, [0.5, 0.6, 2.0])
    np.testing.assert_allclose(scan.origin, [0, 0, 0])
    np.testing.assert_allclose(scan.direction, np.diag([-1, -1, 1]), atol=1e-12)


def test_a_series_whose_positions_are_rounded_in_its_headers_is_read(tmp_path, capfd):
    r"""A thin-slice CT (40 slices 0.625 mm apart) whose Image Position (Patient) was written rounded to 0.01
    mm (an anonymiser, a converter, an older scanner): z = 0, 0.62, 1.25, 1.88, ... ``rcq render ct/``.
    Before: refused as "its 40 slices are not evenly spaced (0.62 mm apart, but 0.63 mm between slices 14
    and 15 ...): a slice missing or unreadable" (steps within 1 % were required). Now a series is uneven
    where a position strays from the evenly spaced line by more than a fifth of a step (a slice missing
    strays by a third of one or more): read at 0.6251 mm, ITK's own "Non uniform sampling" warning not
    printed; the same series with slice 20 missing is still refused."""
    pytest.importorskip("pydicom")
    from pydicom.uid import generate_uid

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    study = generate_uid()
    for name, skip in (("ct", None), ("gap", 20)):
        folder = tmp_path / name
        folder.mkdir()
        series = generate_uid()
        for k in range(40):
            if k != skip:
                _slice(folder / f"{k:02d}.dcm", np.full((8, 8), k, np.int16), round(0.625 * k, 2), series, study, k)
    capfd.readouterr()
    scan = read_scan(str(tmp_path / "ct"))
    assert scan.shape_xyz == (8, 8, 40) and scan.data[:, 0, 0].tolist() == list(range(40))
    assert scan.spacing[2] == pytest.approx(24.38 / 39)
    err = capfd.readouterr().err
    assert "WARNING" not in err and "uniform" not in err, err
    with pytest.raises(SceneError, match=r"its 39 slices are not evenly spaced .*a slice missing"):
        read_scan(str(tmp_path / "gap"))


def test_a_dicomdir_given_as_the_scan_names_the_series_below_it(tmp_path):
    r"""A clinician copies a patient CD (a DICOMDIR beside PT000000/ST000000/SE000000/IM000000 ..., as
    pydicom's FileSet and the scanners' CD writers lay it out) and runs ``rcq render cd/DICOMDIR``, the file
    a CD viewer opens. Before: "scan 'cd/DICOMDIR': not a DICOM file that GDCM can read (no DICOM series in
    its folder)", wrong (it is DICOM) and no way on. Now: "... is a DICOMDIR, the index of a CD or PACS
    export, which holds no image; its subfolders hold DICOM files: .../PT000000/ST000000/SE000000 (4
    files); give one of them (a series' folder)"."""
    pytest.importorskip("pydicom")
    from pydicom.fileset import FileSet
    from pydicom.uid import generate_uid

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    (tmp_path / "export").mkdir()
    series, study = generate_uid(), generate_uid()
    fs = FileSet()
    for k in range(4):
        path = tmp_path / "export" / f"s{k}.dcm"
        _slice(path, np.full((8, 8), k, np.int16), 2.0 * k, series, study, k)
        fs.add(str(path))
    fs.write(str(tmp_path / "cd"))
    with pytest.raises(SceneError, match=r"is a DICOMDIR, the index of a CD or PACS export, which holds no image; "
                                         r"its subfolders hold DICOM files: .*SE000000 \(4 files\)"):
        read_scan(str(tmp_path / "cd" / "DICOMDIR"))
    series_folder = next((tmp_path / "cd").rglob("SE000000"))
    assert read_scan(str(series_folder)).shape_xyz == (8, 8, 4)


def _vti(path, data, compress: bool):
    """``data`` (Z, Y, X int16) as a .vti with raw appended data, zlib-compressed in 32 KiB blocks (VTK's
    vtkZLibDataCompressor, ParaView's default) where ``compress`` says so."""
    import struct
    import zlib

    nz, ny, nx = data.shape
    raw = data.astype("<i2").tobytes()
    comp = ' compressor="vtkZLibDataCompressor"' if compress else ""
    head = (f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" '
            f'header_type="UInt32"{comp}>\n<ImageData WholeExtent="0 {nx - 1} 0 {ny - 1} 0 {nz - 1}" Origin="0 0 0" '
            f'Spacing="0.7 0.7 1">\n<Piece Extent="0 {nx - 1} 0 {ny - 1} 0 {nz - 1}"><PointData Scalars="ct">'
            '<DataArray type="Int16" Name="ct" format="appended" offset="0"/></PointData></Piece>\n</ImageData>\n'
            '<AppendedData encoding="raw">\n_').encode()
    if compress:
        block = 1 << 15
        blocks = [zlib.compress(raw[i:i + block], 1) for i in range(0, len(raw), block)]
        last = len(raw) % block
        body = struct.pack(f"<{3 + len(blocks)}I", len(blocks), block, last, *map(len, blocks)) + b"".join(blocks)
    else:
        body = struct.pack("<I", len(raw)) + raw
    path.write_bytes(head + body + b"\n</AppendedData>\n</VTKFile>\n")
    return str(path)


# The .vti peak test (3.0 and 3.6 times the scan before, 2.0 and 1.8 after) is test_review38's
# test_reading_an_appended_vti_holds_its_voxels_once now, with review38's tighter limit (1.00 and 1.00).


_RESOLVE_PEAK = r"""
import sys
import numpy as np
from rcq.scan import presets

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024

data = np.load(sys.argv[1])
preset = presets.load("mr-generic")
presets.resolve(preset, data[:4, :8, :8].copy())  # once on a small grid: what a first call loads
open("/proc/self/clear_refs", "w").write("5")  # the peak (VmHWM) from here
base = status("VmRSS")
tf, info = presets.resolve(preset, data)
peak = status("VmHWM") - base
flat = data.astype(np.float64).ravel()
want = np.percentile(flat[flat > flat.min()], [1, 99.5, 50, 99.5])
got = [*info["resolved"]["range"], *(r[0] for r in info["resolved"]["opacity"])]
assert np.array_equal(np.array(got)[:3], want[:3]), (got, want)
print(peak / data.nbytes)
"""


def test_a_percentile_preset_is_resolved_without_a_float64_copy_of_the_scan(tmp_path):
    r"""An MR researcher renders a large scan (here 384 x 384 x 40 int16, 11 MiB; theirs 512 x 512 x 1500,
    750 MiB) with the default preset, which for MR is the data-relative ``mr-generic``: ``rcq render
    t1.nii.gz``. Before: resolving its percentiles made a float64 copy of the grid (4 times an int16 scan's
    size), a selection of it above the minimum (4 more) and NumPy's partition copy (4 more): the step
    peaked at 12.0 times the scan's size (12.0 too for the whole prepare on a 512 x 512 x 100 scan). Now
    the selection and partition are in the data's own type, and the two order statistics per percentile
    are interpolated in float64 as NumPy's 'linear' method does, bit for bit (checked here against
    ``np.percentile`` of the float64 voxels): 1.5 times (3.5 for that prepare, its TF check's sample).
    NumPy's percentile of an int16 array itself would interpolate in int16 (the 50th of -32768 and 32767
    is 32767.5); this one gives -0.5."""
    import subprocess
    import sys

    from rcq.scan.presets import _linear_percentiles

    assert _linear_percentiles(np.array([-32768, 32767], np.int16), np.array([50.0]))[0] == -0.5
    if not _can_measure_peak():
        pytest.skip("needs Linux's /proc/self/clear_refs (writable) to measure the peak")
    data = np.random.default_rng(0).integers(0, 4000, size=(40, 384, 384)).astype(np.int16)
    np.save(tmp_path / "t1.npy", data)
    out = subprocess.run([sys.executable, "-c", _RESOLVE_PEAK, str(tmp_path / "t1.npy")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120, env=_peak_env())
    assert out.returncode == 0, out.stderr
    ratio = float(out.stdout.split()[-1])
    assert ratio < 5, ratio


@pytest.mark.parametrize(("signed", "bits", "slope", "intercept"), [(True, 16, 1, 0), (True, 16, 2.5, -10),
                                                                    (False, 16, 1, -1024), (False, 12, 1, 0)])
def test_a_monochrome1_series_keeps_its_values(tmp_path, signed, bits, slope, intercept):
    r"""A PET or NM series (or a CT) stored as MONOCHROME1, "display the lowest value white", as some vendors
    export them: ``rcq render pet/``. The rescaled values (the Modality LUT) are the physical ones whatever
    the display. Before: GDCM inverted the stored values before the rescale, so the data came out negated:
    stored 0, 100, 200 (signed, slope 1) read as -1, -101, -201; unsigned 16-bit with intercept -1024 as
    64511, 64411, 62511 instead of -1024, -924, 976; 12-bit as 4095 - s. Now each slice's inversion is
    undone: the values the rescale of the stored values gives."""
    pydicom = pytest.importorskip("pydicom")
    from pydicom.uid import generate_uid

    from rcq.io.readers import read_scan

    folder = tmp_path / "pet"
    folder.mkdir()
    series, study = generate_uid(), generate_uid()
    stored = [0, 100, 200, 2000]
    for k, v in enumerate(stored):
        path = folder / f"{k}.dcm"
        _slice(path, np.zeros((8, 8), np.int16), 2.0 * k, series, study, k)
        ds = pydicom.dcmread(path)
        ds.PhotometricInterpretation, ds.PixelRepresentation, ds.BitsStored, ds.HighBit = \
            "MONOCHROME1", int(signed), bits, bits - 1
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
        ds.PixelData = np.full((8, 8), v, "<i2" if signed else "<u2").tobytes()
        ds.save_as(path)
    scan = read_scan(str(folder))
    np.testing.assert_allclose(scan.data[:, 0, 0], [v * slope + intercept for v in stored])
    assert np.all(scan.data == scan.data[:, :1, :1])


def test_rescales_written_differently_but_equal_keep_the_series_integer(tmp_path):
    r"""A CT series put together from two exports, whose slices write one rescale two ways (Rescale Slope
    "1" and "1.0", Rescale Intercept "0" and "0.0"; or "-1024" and "-1024.0"): ``rcq render ct/``. Before:
    the tags' texts differed, so the series was taken for one with per-slice rescales and read as float32:
    twice the memory of the int16 GDCM reads for intercept 0 (for -1024 GDCM reads int32, as large). Now
    rescales are compared as numbers: int16 (int32), the same values."""
    pydicom = pytest.importorskip("pydicom")
    from pydicom.uid import generate_uid

    from rcq.io.readers import read_scan

    for intercept, want in (("0", np.int16), ("-1024", np.int32)):
        folder = tmp_path / f"ct{intercept}"
        folder.mkdir()
        series, study = generate_uid(), generate_uid()
        for k in range(4):
            path = folder / f"{k}.dcm"
            _slice(path, np.full((8, 8), 1000 + k, np.int16), 2.0 * k, series, study, k)
            ds = pydicom.dcmread(path)
            ds.RescaleSlope, ds.RescaleIntercept = ("1", intercept) if k % 2 else ("1.0", intercept + ".0")
            ds.save_as(path)
        scan = read_scan(str(folder))
        assert scan.data.dtype == want, scan.data.dtype
        assert scan.data[:, 0, 0].tolist() == [1000 + k + int(intercept) for k in range(4)]
