r"""Review 38: users' own scans and colour maps: NIfTI and VTK files, enhanced multi-frame DICOM, EXR and
16-bit PNG fit targets, ParaView colour-map presets. Each test's docstring says what the user did, what
happened before and what happens now, with the numbers measured."""

from __future__ import annotations

import itertools
import subprocess
import sys
import warnings

import numpy as np
import pytest

from tests.test_review33 import _can_measure_peak, _peak_env, _vti

_PEAK = r"""
import gc, sys
import numpy as np
import SimpleITK as sitk
from rcq.io.readers import read_scan

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024

vol = int(sys.argv[4]) if len(sys.argv) > 4 else None  # one volume of a 4D file
read_scan(sys.argv[2], volume=vol)  # once on a small scan of the same kind: what a first reading loads
gc.collect()
open("/proc/self/clear_refs", "w").write("5")  # the peak (VmHWM) from here
base = status("VmRSS")
scan = read_scan(sys.argv[1], volume=vol)
peak = status("VmHWM") - base
if sys.argv[1].endswith(".vti"):
    want = np.load(sys.argv[3])
else:  # the voxels as ITK's reader gives them (what rcq read before)
    img = sitk.ReadImage(sys.argv[1])
    want = sitk.GetArrayFromImage(img if vol is None else img[:, :, :, vol])
assert scan.data.dtype == want.dtype and np.array_equal(scan.data, want), (scan.data.dtype, want.dtype)
assert scan.data.flags.writeable
print(peak / scan.data.nbytes)
"""


def _nifti(path, data, slope=None, inter=None, order="<"):
    """``data`` ([x, y, z]) as a NIfTI-1 file (nibabel), ``scl_slope``/``scl_inter`` and byte order as given."""
    import nibabel as nib

    img = nib.Nifti1Image(data, np.diag([0.7, 0.8, 1.2, 1.0]), dtype=data.dtype)
    if slope is not None:
        img.header["scl_slope"], img.header["scl_inter"] = slope, inter
    if order == ">":
        img = nib.Nifti1Image(img.dataobj, img.affine, img.header.as_byteswapped(">"))
    img.to_filename(str(path))
    return str(path)


# slow tier (session 35): [ct.nii-False]; the default run keeps the peak of a NIfTI read in [ct.nii.gz-True] (the
# scaled file, 2.51 before), the voxels of every kind of file against ITK's in
# ::test_nifti_voxels_read_as_itks_reader_gives_them
@pytest.mark.parametrize("name,scaled", [pytest.param("ct.nii", False, marks=pytest.mark.slow),
                                         ("ct.nii.gz", True)])
def test_reading_a_nifti_holds_its_voxels_once(tmp_path, name, scaled):
    r"""A researcher reads a large NIfTI CT (here 384 x 384 x 40 int16, 11 MiB; theirs 512 x 512 x 1500),
    ``rcq render ct.nii.gz``, on a machine with little memory to spare; also one stored with scl_slope 2.5,
    scl_inter -7.25 (read as float32). Peak RSS over the volume read (a fresh process that had read a small
    file once; glibc's mmap threshold fixed). Before: ITK's NIfTI reader read the file into a buffer of its
    own and copied it into the image's: 2.00 (.nii; .nii.gz too), 2.51 (the scaled .nii.gz; a float32 file
    2.50, the NaN check reading the file again). Now the voxels are read from the file into their array,
    slab by slab (ITK reads only the header): 1.00 (.nii.gz 1.03), 1.13; the values ITK's, bit for bit."""
    if not _can_measure_peak():
        pytest.skip("needs Linux's /proc/self/clear_refs (writable) to measure the peak")
    data = np.random.default_rng(0).integers(-1000, 2000, size=(384, 384, 40)).astype(np.int16)
    slope = (2.5, -7.25) if scaled else (None, None)
    path = _nifti(tmp_path / name, data, *slope)
    small = _nifti(tmp_path / ("small" + name[2:]), data[:8, :8, :4], *slope)
    out = subprocess.run([sys.executable, "-c", _PEAK, path, small], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120, env=_peak_env())
    assert out.returncode == 0, out.stderr
    ratio = float(out.stdout.split()[-1])
    assert ratio < 1.4, ratio


def test_nifti_voxels_read_as_itks_reader_gives_them(tmp_path):
    r"""The NIfTI voxels rcq now reads itself must be ITK's: every scalar type NIfTI-1 has, either byte order,
    .nii and .nii.gz, no scaling, scl_slope 0 with an intercept (ITK takes the slope as 1 and adds the intercept;
    the NIfTI standard and nibabel read no scaling, as rcq since review122: the stored voxels), scaled integers
    (float32, through float32 as ITK casts them) and scaled floats, NaN and Inf (ITK makes them 0, before the
    scaling). Checked against SimpleITK's ReadImage (what rcq read before) on each file: the same dtype and
    values, bit for bit (280 such files checked while writing this; a subset here); and the NaN/Inf warning
    counts them from the file as read, where before a scaled file's 0s were no longer 0 and it said nothing."""
    import SimpleITK as sitk

    from rcq.io import readers
    from rcq.io.readers import read_scan

    base = np.random.default_rng(1).integers(-2**31, 2**31 - 1, size=(9, 7, 5), dtype=np.int64)
    for dt, order, scale, ext in itertools.product(
            ["u1", "i1", "i2", "u2", "i4", "u4", "i8", "f4", "f8"], "<>", [(None, None), (0, 5), (1e-3, 1e5)],
            [".nii"]):
        if dt[0] in "iu":
            info = np.iinfo(dt)
            a = base.astype(dt) if dt[1] == "8" else (base % (int(info.max) - int(info.min) + 1)
                                                      + int(info.min)).astype(dt)
        else:
            a = (base * 1.2345e-3).astype(dt)
            a.flat[[3, 50, 77]] = [np.nan, np.inf, -np.inf]
        ext = ".nii.gz" if order == ">" and scale[0] == 0 else ext  # a .nii.gz of each type
        path = _nifti(tmp_path / f"v{dt}{order}{ext}", a.astype(a.dtype.newbyteorder(order)), *scale, order=order)
        reader = sitk.ImageFileReader()
        reader.SetFileName(path)
        reader.ReadImageInformation()
        assert readers._nifti_voxels(path, reader) is not None, path  # read by rcq, not ITK
        want = sitk.GetArrayFromImage(sitk.ReadImage(path))
        if scale[0] == 0:  # no scaling (the NIfTI standard, nibabel; ITK adds the 5: review122): the stored voxels
            want = np.nan_to_num(a.transpose(2, 1, 0), nan=0, posinf=0, neginf=0).astype(a.dtype.newbyteorder("="))
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            got = read_scan(path)
        assert got.data.dtype == want.dtype and np.array_equal(got.data, want), (path, got.data.dtype, want.dtype)
        if dt[0] == "f":
            assert any("holds 1 NaN and 2 Inf voxels (first at voxel x,y,z=(0, 0, 3))" in str(w.message)
                       for w in said), (path, [str(w.message) for w in said])


@pytest.mark.parametrize("compress", [False, True])
def test_reading_an_appended_vti_holds_its_voxels_once(tmp_path, compress):
    r"""A researcher reads a CT saved from VTK as .vti with raw appended data, uncompressed or zlib-compressed
    (ParaView's default) (here 384 x 384 x 40 int16, 11 MiB), ``rcq render ct.vti``. Before: the whole file
    was read into memory and the voxels copied out of it (the file's bytes read-only), or inflated from it:
    1.99 (uncompressed) and 1.83 (zlib) times the scan's size at the peak. Now only the XML is read; the
    voxels are read from the file at their offset into their array, or its blocks read one at a time and
    inflated into it: 1.00 and 1.00. (Review33's earlier reading peaked at 3.0 and 3.6 times, then 2.0 and
    1.8: this test replaces its, on the same files, with the tighter limit.)"""
    if not _can_measure_peak():
        pytest.skip("needs Linux's /proc/self/clear_refs (writable) to measure the peak")
    data = np.random.default_rng(0).integers(-1000, 2000, size=(40, 384, 384)).astype(np.int16)
    np.save(tmp_path / "want.npy", data)
    path = _vti(tmp_path / "ct.vti", data, compress)
    small = _vti(tmp_path / "small.vti", data[:4, :8, :8], compress)
    out = subprocess.run([sys.executable, "-c", _PEAK, path, small, str(tmp_path / "want.npy")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120, env=_peak_env())
    assert out.returncode == 0, out.stderr
    ratio = float(out.stdout.split()[-1])
    assert ratio < 1.4, ratio


def test_a_big_endian_or_truncated_raw_vti_reads_as_before(tmp_path):
    r"""A big-endian raw appended .vti (VTK on a big-endian machine, byte_order="BigEndian") reads its values
    (swapped in place now that the array is the file's bytes read once), and one cut short says so."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    data = np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6) - 50
    path = _vti(tmp_path / "le.vti", data, False)
    raw = open(path, "rb").read()
    head, body = raw.split(b">\n_", 1)
    be = head.replace(b"LittleEndian", b"BigEndian") + b">\n_" + len(data.tobytes()).to_bytes(4, "big") \
        + data.astype(">i2").tobytes() + body[4 + data.nbytes:]
    (tmp_path / "be.vti").write_bytes(be)
    np.testing.assert_array_equal(read_scan(str(tmp_path / "be.vti")).data, data)
    (tmp_path / "cut.vti").write_bytes(raw[:len(head) + 3 + 4 + 100])
    with pytest.raises(SceneError, match="truncated"):
        read_scan(str(tmp_path / "cut.vti"))



def _enhanced_parts(folder, hu, starts, frames=5):
    """``hu`` ((frames in all, rows, columns) HU) as Enhanced CT files of ``frames`` frames each, one series
    (one Series and Study Instance UID, as a scanner exporting one stack in parts writes them), the part k
    first placed at LPS z = ``starts[k]`` (2 mm between frames)."""
    import pydicom

    from tests.test_review33 import _enhanced

    folder.mkdir()
    paths = [_enhanced(folder / f"part{k}.dcm", hu[k * frames:(k + 1) * frames] + 1024,
                       origin=(-10.0, -20.0, float(z))) for k, z in enumerate(starts)]
    first = pydicom.dcmread(paths[0])
    for p in paths[1:]:
        ds = pydicom.dcmread(p)
        ds.SeriesInstanceUID, ds.StudyInstanceUID = first.SeriesInstanceUID, first.StudyInstanceUID
        ds.save_as(p)
    return paths


def test_a_series_of_several_enhanced_multiframe_files_is_read_as_one_volume(tmp_path):
    r"""A CT exported as one series of two Enhanced CT files (5 frames of 6 x 7 each, the second continuing
    the first at the frames' 2 mm step), ``rcq render ct/`` (or ``ct/part0.dcm``). Before: ITK's series reader
    took the two files for the volumes of a 4D series: "is 4D (2 volumes of (7, 6, 5): a time series ...):
    pick one with --volume K", and ``--volume 1`` then said "is one volume ... leave it out". Now each file
    is read as its own volume (placed and rescaled by its functional groups) and the parts are put together
    along the normal: 7 x 6 x 10, the HU of both parts, the first frame's place; naming one file reads that
    file alone (7 x 6 x 5). Parts that overlap (two stacks at the same place) are refused, naming the files
    and how far apart they are."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    hu = (np.arange(10 * 6 * 7).reshape(10, 6, 7) * 10 - 1000).astype(np.int16)
    paths = _enhanced_parts(tmp_path / "ct", hu, [40.0, 30.0])  # the second part first by place
    paths = paths[::-1]
    scan = read_scan(str(tmp_path / "ct"))
    assert scan.shape_xyz == (7, 6, 10)
    np.testing.assert_array_equal(scan.data, np.concatenate([hu[5:], hu[:5]]))
    np.testing.assert_allclose(scan.origin, [10, 20, 30])
    np.testing.assert_allclose(scan.spacing, [0.5, 0.6, 2.0])
    one = read_scan(paths[1])
    assert one.shape_xyz == (7, 6, 5)
    np.testing.assert_array_equal(one.data, hu[:5])
    with pytest.raises(SceneError, match=r"'volume' \(--volume\) picks one volume"):
        read_scan(str(tmp_path / "ct"), volume=1)
    _enhanced_parts(tmp_path / "twice", hu, [30.0, 30.0])
    with pytest.raises(SceneError, match=r"is 2 enhanced multi-frame files \(part0.dcm \(5 frames\), part1.dcm "
                                         r"\(5 frames\)\) that are not parts of one volume: .* does not continue "
                                         r".* \(it starts 10 mm away"):
        read_scan(str(tmp_path / "twice"))


def test_a_fit_target_from_an_xyz_film_is_read_in_colour(tmp_path):
    r"""A user renders a fit target with an xyz film (``pixel_format="xyz"``; rcq render and Mitsuba write its
    EXR as channels X, Y, Z), then fits an rgb-film scene to it, ``rcq fit scene.xml target.exr``. Before:
    rcq.io.read_exr took its Y channel alone: the target read as grey (6 x 8 x 1; a red pixel's 0.2126 Y
    where the render compares R, G, B 1, 0, 0). Now X, Y, Z are read and converted to linear sRGB R, G, B,
    as the sweep already read them: 6 x 8 x 3, the colours back to within 1e-5."""
    import mitsuba as mi

    from rcq.analysis.fit import read_targets
    from rcq.io import images as io

    mi.set_variant("llvm_ad_rgb")
    rgb = np.random.default_rng(3).random((6, 8, 3)).astype(np.float32)
    rgb[0, 0] = (1, 0, 0)
    xyz = (rgb.astype(np.float64) @ np.linalg.inv(io.XYZ_TO_SRGB).T).astype(np.float32)
    path = str(tmp_path / "target.exr")
    io.write_exr(path, xyz, ["X", "Y", "Z"])
    np.testing.assert_allclose(io.read_exr(path), rgb, atol=1e-5)
    sensor = mi.load_dict({"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 6,
                                                           "pixel_format": "rgb"}})
    target = read_targets([path], [sensor])[0]
    assert target.shape == (6, 8, 3)
    np.testing.assert_allclose(target[0, 0], [1, 0, 0], atol=1e-5)
    bitmap = str(tmp_path / "mitsuba.exr")  # Mitsuba's own writing of an xyz image
    mi.Bitmap(xyz, mi.Bitmap.PixelFormat.XYZ).write(bitmap)
    np.testing.assert_allclose(io.read_exr(bitmap), rgb, atol=1e-5)


def _png16(path, a16, orientation):
    """``a16`` (H, W, 3 or 4; uint16) as a 16-bit RGB or RGBA PNG with an eXIf chunk saying ``orientation``
    (as a phone's or a camera app's export carries it); Pillow writes no 16-bit colour PNG."""
    import struct
    import zlib

    from PIL import Image

    exif = Image.Exif()
    exif[0x0112] = orientation
    h, w, c = a16.shape

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\0" + a16[y].astype(">u2").tobytes() for y in range(h))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2 if c == 3 else 6, 0,
                                                                         0, 0))
                     + chunk(b"eXIf", exif.tobytes().removeprefix(b"Exif\0\0")) + chunk(b"IDAT", zlib.compress(rows))
                     + chunk(b"IEND", b""))
    return str(path)


@pytest.mark.parametrize("orientation", [3, 6, 8])
def test_a_16_bit_png_target_is_turned_by_its_exif_orientation_as_8_bit_ones_are(tmp_path, orientation):
    r"""A user's fit target is a 16-bit PNG (RGB; and RGBA over black) from a phone or camera app that stores
    the picture as taken and says how to show it in EXIF (eXIf: Orientation 3, 6 or 8), ``rcq fit scene.xml
    target.png``. An 8-bit PNG of the same picture is read turned, as viewers show it. Before: ffmpeg (the
    16-bit decoder) turned it on its own, and rcq laid the turned pixels into the stored size's rows: a
    stored 6 x 4 picture with Orientation 6 came back 4 x 6 (not 6 x 4), its pixels scrambled (Orientation
    3 came back right: ffmpeg's flip keeps the size). Now ffmpeg decodes it as stored and rcq turns it as
    imageio turns the 8-bit one: the same shape and pixels (all eight orientations checked in writing this)."""
    from PIL import Image

    from rcq.analysis.fit import _read_srgb

    a8 = np.random.default_rng(0).integers(0, 256, size=(4, 6, 4)).astype(np.uint8)
    a8[..., 3] = 255
    exif = Image.Exif()
    exif[0x0112] = orientation
    Image.fromarray(a8[..., :3]).save(tmp_path / "eight.png", exif=exif)
    want = _read_srgb(str(tmp_path / "eight.png"))
    assert want.shape == ((6, 4, 3) if orientation in (6, 8) else (4, 6, 3))
    got = _read_srgb(_png16(tmp_path / "rgb16.png", a8[..., :3].astype(np.uint16) * 257, orientation))
    np.testing.assert_allclose(got, want, atol=1e-6)
    got = _read_srgb(_png16(tmp_path / "rgba16.png", a8.astype(np.uint16) * 257, orientation), black_background=True)
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_paraview_presets_say_what_is_wrong_with_a_log_range_and_what_is_not_applied(tmp_path):
    r"""A user gives ParaView colour maps, ``rcq render ct.nii --preset map.json``. (1) A log-scale preset
    without Points (a colour map alone, "UseLogScale": 1) whose RGBPoints run from 0 to 100. Before:
    refused as "its opacity: a log scale needs values above 0 (the first is 0)": an opacity the preset does
    not have. Now: "is on a log scale (UseLogScale) but its RGBPoints range [0, 100] reaches 0 or below",
    with what to change. (2) A preset with "UseBelowRangeColor": 1 and "UseAboveRangeColor": 1 (ParaView's
    red below, green above the range). Before: passed over silently (those values took the map's end
    colours). Now a warning names each and says what rcq draws instead. (An XML colour map with
    indexedLookup="1", as ParaView writes it, was and is refused as categorical.)"""
    from rcq.errors import OptionError
    from rcq.scan import foreign

    with pytest.raises(OptionError, match=r"ParaView preset 'logmap' is on a log scale \(UseLogScale\) but its "
                                          r"RGBPoints range \[0, 100\] reaches 0 or below.*its RGBPoints above 0"):
        foreign.from_paraview([{"Name": "logmap", "RGBPoints": [0, 0, 0, 0, 100, 1, 1, 1], "UseLogScale": 1}],
                              "map.json")
    with pytest.raises(OptionError, match=r"'pts''s opacity: a log scale needs values above 0"):  # Points of its own
        foreign.from_paraview([{"Name": "pts", "RGBPoints": [1, 0, 0, 0, 100, 1, 1, 1], "UseLogScale": 1,
                                "Points": [0, 0, 0.5, 0, 100, 1, 0.5, 0]}], "map.json")
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        out = foreign.from_paraview([{"Name": "ends", "RGBPoints": [1, 0, 0, 0, 100, 1, 1, 1],
                                      "UseBelowRangeColor": 1, "BelowRangeColor": [1, 0, 0],
                                      "UseAboveRangeColor": 1, "AboveRangeColor": [0, 1, 0]}], "map.json")
    text = [str(w.message) for w in said]
    assert any("sets UseBelowRangeColor (BelowRangeColor [1, 0, 0]), which rcq does not apply: values below the "
               "colour map's range take its first colour" in t for t in text), text
    assert any("sets UseAboveRangeColor (AboveRangeColor [0, 1, 0])" in t and "its last colour" in t for t in text)
    assert out["tf"]["color"][0] == [1, 0, 0, 0]
    with warnings.catch_warnings(record=True) as said:  # set to 0 (ParaView's default, written by its Export)
        warnings.simplefilter("always")
        foreign.from_paraview([{"Name": "off", "RGBPoints": [1, 0, 0, 0, 100, 1, 1, 1], "UseBelowRangeColor": 0,
                                "BelowRangeColor": [1, 0, 0]}], "map.json")
    assert not [w for w in said if "RangeColor" in str(w.message)]
    xml = tmp_path / "map.xml"
    xml.write_text('<ColorMaps><ColorMap name="labels" space="RGB" indexedLookup="1"><Point x="0" o="1" r="0" g="0" '
                   'b="0"/><Point x="1" o="1" r="1" g="1" b="1"/></ColorMap></ColorMaps>', encoding="utf-8")
    with pytest.raises(OptionError, match=r"is categorical \(indexedLookup"):
        foreign.read_xml(str(xml))


def test_one_volume_of_a_4d_nifti_is_read_alone(tmp_path):
    r"""A researcher renders one volume of an fMRI time series (here 128 x 128 x 40 x 12 int16, 15.7 MiB; theirs
    hundreds of volumes), ``rcq render bold.nii --volume 7``, or forgets ``--volume``. Before: ITK read the
    whole series (into its buffer and the image's) and rcq then took volume 7: a peak of 23.9 times the
    volume's size (24.1 from .nii.gz); without --volume the refusal came after reading it all. Now only volume
    7's bytes are read, from its offset, into its array: 1.01 (1.28 from .nii.gz, the volumes before it inflated
    on the way), the values and placement ITK's; the refusal ("is 4D (12 volumes ...): pick one with --volume K")
    comes from the header."""
    import nibabel as nib

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    if not _can_measure_peak():
        pytest.skip("needs Linux's /proc/self/clear_refs (writable) to measure the peak")
    data = np.random.default_rng(0).integers(-1000, 2000, size=(128, 128, 40, 12)).astype(np.int16)
    path, small = str(tmp_path / "bold.nii"), str(tmp_path / "small.nii")
    nib.Nifti1Image(data, np.diag([2.0, 2.0, 3.0, 1.0])).to_filename(path)
    nib.Nifti1Image(data[:8, :8, :4], np.diag([2.0, 2.0, 3.0, 1.0])).to_filename(small)
    with pytest.raises(SceneError, match=r"is 4D \(12 volumes of \(128, 128, 40\)"):
        read_scan(path)
    out = subprocess.run([sys.executable, "-c", _PEAK, path, small, "-", "7"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env=_peak_env())
    assert out.returncode == 0, out.stderr
    ratio = float(out.stdout.split()[-1])
    assert ratio < 1.5, ratio
    np.testing.assert_allclose(read_scan(path, volume=7).spacing, [2, 2, 3])


@pytest.mark.parametrize("sheared", [False, True])
def test_nan_in_a_rescaled_nifti_is_said_to_read_as_the_intercept(tmp_path, sheared):
    """A float32 statistical map with NaN outside the mask and a rescale (scl_slope 2, scl_inter 5), ``rcq render
    map.nii``. ITK's reader (whose rules rcq's own NIfTI reading follows, review38) makes a NaN 0 and then
    rescales it: the voxel reads as 5. Before: the warning said "read as 0"; and a sheared affine's file (read
    by nibabel, which ITK refuses) made the voxel 0 after the rescale, so the same file read 5 there untilted
    and 0 tilted. Now the warning says "read as 5" and names the intercept, and both read 5 (checked); an
    unscaled file still says and reads 0 (test_review22)."""
    import nibabel as nib

    from rcq.io.readers import read_scan

    a = np.random.default_rng(2).random((12, 10, 8)).astype(np.float32)
    a[3, 4, 5] = np.nan
    affine = np.eye(4)
    if sheared:
        affine[0, 2] = 0.3  # a gantry tilt: ITK refuses it, nibabel reads it
    img = nib.Nifti1Image(a, affine)
    img.header.set_slope_inter(2.0, 5.0)
    nib.save(img, str(tmp_path / "map.nii"))
    with pytest.warns(UserWarning, match=r"holds 1 NaN voxels \(first at voxel x,y,z=\(3, 4, 5\)\): read as 5, "
                                         r".*scl_inter 5"):
        scan = read_scan(str(tmp_path / "map.nii"))
    assert np.isfinite(scan.data).all()
    nan_at = [v for v in np.asarray(scan.data).ravel() if v == 5.0]
    assert len(nan_at) == 1, "the NaN voxel reads as the intercept, 5"
