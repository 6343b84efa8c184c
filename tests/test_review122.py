"""Review122: scans as researchers' own tools write them (nibabel, pynrrd, SimpleITK, pydicom), read by rcq.

Each file here is written byte by byte in the test (no nibabel, no SimpleITK on the test's side), with a
bright marker voxel at a known index; the expected value and RAS position are worked out from the header's
fields by hand, as the NIfTI-1 standard (nifti1.h) and SPM's Analyze convention define them.
"""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from rcq.io.readers import read_scan

NX, NY, NZ = 20, 24, 28
MARK = (3, 17, 22)  # i, j, k of the marker
#: an oblique sform, exact in float32: a rotation about z by atan2(0.8, 0.6), spacing 0.5 x 0.75 x 2 mm
ROT = np.array([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
SPACING = np.array([0.5, 0.75, 2.0])
OFFSET = np.array([-30.0, 12.5, 40.0])
#: the marker's RAS position by hand: x = 0.6*0.5*3 - 0.8*0.75*17 - 30 = 0.9 - 10.2 - 30 = -39.3,
#: y = 0.8*0.5*3 + 0.6*0.75*17 + 12.5 = 1.2 + 7.65 + 12.5 = 21.35, z = 2*22 + 40 = 84
MARK_RAS = np.array([-39.3, 21.35, 84.0])


def _volume(background: int, marker: int) -> np.ndarray:
    """int16 voxels indexed [x, y, z]: ``background`` everywhere, ``marker`` at MARK."""
    a = np.full((NX, NY, NZ), background, np.int16)
    a[MARK] = marker
    return a


def _header(slope: float, inter: float, magic: bytes, sform: bool) -> bytearray:
    """A 348-byte NIfTI-1 (``magic`` b'n+1' or b'ni1') or Analyze 7.5 (``magic`` b'') header for an int16
    NX x NY x NZ volume. Offsets of nifti1.h: dim at 40, datatype 70, bitpix 72, pixdim 76, vox_offset 108,
    scl_slope 112 and scl_inter 116 (Analyze's funused1 and funused2, SPM's scale factor and intercept),
    qform_code 252, sform_code 254, srow_x/y/z 280/296/312, magic 344."""
    h = bytearray(348)
    struct.pack_into("<i", h, 0, 348)
    struct.pack_into("<8h", h, 40, 3, NX, NY, NZ, 1, 1, 1, 1)
    struct.pack_into("<hh", h, 70, 4, 16)  # DT_INT16, 16 bits
    struct.pack_into("<8f", h, 76, 1.0, *SPACING, 1.0, 1.0, 1.0, 1.0)
    struct.pack_into("<f", h, 108, 352.0 if magic == b"n+1" else 0.0)
    struct.pack_into("<ff", h, 112, slope, inter)
    if sform:
        struct.pack_into("<hh", h, 252, 0, 1)  # qform_code 0, sform_code 1 (scanner)
        affine = ROT * SPACING[None, :]
        for r in range(3):
            struct.pack_into("<4f", h, 280 + 16 * r, *affine[r], OFFSET[r])
    if magic:
        h[344:348] = magic + b"\0"
    return h


def _nifti(path, slope: float, inter: float, stored: np.ndarray) -> str:
    """A single-file NIfTI-1 ``.nii``: the header, 4 bytes of (no) extension, the voxels (x fastest)."""
    path.write_bytes(bytes(_header(slope, inter, b"n+1", True)) + b"\0" * 4
                     + stored.transpose(2, 1, 0).astype("<i2").tobytes())
    return str(path)


def _analyze(folder, slope: float, inter: float, stored: np.ndarray, glminmax=None, calminmax=None) -> str:
    """An Analyze 7.5 pair ``a.hdr`` / ``a.img`` as SPM writes it: its scale factor in funused1 (SPM99),
    SPM2's intercept in funused2; ``glminmax``/``calminmax``: (min, max) into glmin/glmax and cal_min/cal_max."""
    h = _header(slope, inter, b"", False)
    if glminmax is not None:
        struct.pack_into("<ii", h, 140, glminmax[1], glminmax[0])  # glmax at 140, glmin at 144
    if calminmax is not None:
        struct.pack_into("<ff", h, 124, calminmax[1], calminmax[0])  # cal_max at 124, cal_min at 128
    (folder / "a.hdr").write_bytes(bytes(h))
    (folder / "a.img").write_bytes(stored.transpose(2, 1, 0).astype("<i2").tobytes())
    return str(folder / "a.hdr")


def _marker(scan):
    """(RAS position of the brightest voxel's centre, its value, the value at voxel 0) of a read scan."""
    z, y, x = np.unravel_index(int(np.argmax(scan.data)), scan.data.shape)
    assert (x, y, z) == MARK, (x, y, z)
    return (scan.affine @ [x, y, z, 1.0])[:3], scan.data[z, y, x], scan.data[0, 0, 0]


@pytest.mark.parametrize("slope", [0.0, float("nan"), float("inf")])
def test_a_nifti_whose_scl_slope_is_zero_is_not_scaled(tmp_path, slope):
    """A researcher's int16 NIfTI whose header says no scaling by a scl_slope of 0 (or NaN, or Inf) while its
    scl_inter holds 5 (a converter's leftover), stored voxels 10 with a marker of 1000: ``rcq render
    scan.nii`` / ``read_scan``. The NIfTI-1 standard scales only "if the scl_slope field is nonzero"
    (nifti1.h), and nibabel (``get_fdata``: 1000.0) and FreeSurfer's load_nifti.m read the stored 1000.
    Before: rcq read ITK's values, slope taken as 1 and the intercept added: float32 1005 and a background
    of 15. Now int16 1000 and 10; the marker at RAS (-39.3, 21.35, 84) mm, the sform's (see MARK_RAS)."""
    path = _nifti(tmp_path / "scan.nii", slope, 5.0, _volume(10, 1000))
    at, value, background = _marker(read_scan(path))
    assert read_scan(path).data.dtype == np.int16
    assert (value, background) == (1000, 10)
    assert np.allclose(at, MARK_RAS, atol=1e-4), at


def test_a_nifti_with_a_slope_is_still_scaled(tmp_path):
    """The same file with scl_slope 2 and scl_inter 5 (a real scaling): 2 * 1000 + 5 = 2005 and 2 * 10 + 5 =
    25, float32, as before review122 (the control: only a zero, NaN or infinite slope means no scaling)."""
    path = _nifti(tmp_path / "scan.nii", 2.0, 5.0, _volume(10, 1000))
    scan = read_scan(path)
    at, value, background = _marker(scan)
    assert scan.data.dtype == np.float32 and (value, background) == (2005.0, 25.0)
    assert np.allclose(at, MARK_RAS, atol=1e-4), at


@pytest.mark.parametrize("slope,inter,marker,background", [
    (2.0, 0.0, 2000.0, 20.0),      # SPM99's scale factor (funused1): 2 * 1000, 2 * 10
    (0.5, -1024.0, -524.0, -1019.0),  # SPM2's with its intercept (funused2): 0.5 * 1000 - 1024, 0.5 * 10 - 1024
])
def test_an_spm_analyze_pair_is_read_with_its_scale_factor(tmp_path, slope, inter, marker, background):
    """An Analyze 7.5 pair as SPM writes it (``a.hdr``, ``a.img``), its voxels' scale factor in the header's
    funused1 (SPM2: the intercept in funused2), ``rcq render a.hdr``. nibabel (Spm2AnalyzeHeader, SPM2's
    spm_vol_ana) and SPM read the stored 1000 as 2000 (0.5 and -1024: -524). Before: ITK's reader scales no
    Analyze file: int16 1000 and 10, off by the scale. Now the scaled values, float32."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "its header gives no orientation": said by review's earlier tests
        scan = read_scan(_analyze(tmp_path, slope, inter, _volume(10, 1000)))
    _, value, bg = _marker(scan)
    assert scan.data.dtype == np.float32
    assert (float(value), float(bg)) == (marker, background)
    assert np.allclose(scan.spacing, SPACING)


def test_an_spm2_analyze_pair_scaled_by_its_calibration(tmp_path):
    """SPM2's other scaling: funused1 0 (no scale factor), and glmin/glmax = 0/1000 with cal_min/cal_max =
    -1000/1000 in the header: slope (1000 - -1000) / (1000 - 0) = 2, intercept -1000 - 2 * 0 = -1000 (SPM2's
    spm_vol_ana, nibabel's Spm2AnalyzeHeader): the stored 1000 reads 1000, 10 reads -980. Before: 1000 and 10."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scan = read_scan(_analyze(tmp_path, 0.0, 0.0, _volume(10, 1000), glminmax=(0, 1000),
                                  calminmax=(-1000.0, 1000.0)))
    _, value, bg = _marker(scan)
    assert (float(value), float(bg)) == (1000.0, -980.0)


@pytest.mark.parametrize("slope", [1.0, 0.0])
def test_an_unscaled_analyze_pair_keeps_its_integers(tmp_path, slope):
    """A plain Analyze pair (funused1 1, as nibabel's AnalyzeImage writes it, or 0 and no calibration): the
    stored int16 values, unchanged (as before)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scan = read_scan(_analyze(tmp_path, slope, 0.0, _volume(10, 1000)))
    _, value, bg = _marker(scan)
    assert scan.data.dtype == np.int16 and (value, bg) == (1000, 10)


_OME = ('<?xml version="1.0" encoding="UTF-8"?><OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06">'
        '<Image ID="Image:0"><Pixels ID="Pixels:0" DimensionOrder="XYCZT" Type="uint16" SizeX="6" SizeY="5" '
        'SizeC="1" SizeZ="4" SizeT="1" PhysicalSizeX="0.5" PhysicalSizeY="0.25" PhysicalSizeZ="2000" '
        'PhysicalSizeZUnit="nm"/></Image></OME>')


def test_an_ome_tiff_is_read_at_the_voxel_size_its_ome_xml_gives(tmp_path):
    """A microscopist's OME-TIFF (tifffile's ``imwrite('s.ome.tif', a, metadata={'PhysicalSizeX': 0.5, ...})``,
    Bio-Formats, Fiji), 4 pages of 6 x 5 uint16, its voxel size in the OME-XML description only (tifffile
    writes no resolution tags beside it): PhysicalSizeX 0.5 and Y 0.25 (OME's default unit, um: 0.0005 and
    0.00025 mm), Z 2000 nm (0.002 mm); ``read_scan('s.ome.tif')``. Before: "no resolution tags: its pixel
    size is not in the file ... --spacing X,Y,Z"; then (review122) refused, "its OME-XML gives 0.0005 x 0.00025 x
    0.002 mm a voxel". Now (review198) read at that voxel size, no warning."""
    import warnings

    from PIL import Image

    from rcq.io.readers import read_scan

    vol = np.arange(4 * 5 * 6, dtype=np.uint16).reshape(4, 5, 6)
    pages = [Image.fromarray(vol[k]) for k in range(4)]
    path = tmp_path / "s.ome.tif"
    pages[0].save(str(path), save_all=True, append_images=pages[1:], description=_OME)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scan = read_scan(str(path))
    np.testing.assert_allclose(scan.spacing, [0.0005, 0.00025, 0.002], rtol=1e-12)
    assert scan.data.shape == (4, 5, 6) and np.array_equal(scan.data, vol)


@pytest.mark.parametrize(("head", "said"), [
    (b"\x89HDF\r\n\x1a\n" + bytes(504), r"it is an HDF5 file: rcq does not read HDF5: save the volume as \.npy "
                                        r"indexed \[x, y, z\] \(h5py: np\.save\('scan\.npy', h5py\.File\('v\.h5'\)"),
    (b"MATLAB 5.0 MAT-file, Platform: posix, Created on: Tue Dec 15 2026" + bytes(300),
     r"it is a MATLAB \.mat file: rcq does not read \.mat: .*scipy\.io\.loadmat\('v\.h5'\)"),
])
def test_an_hdf5_or_matlab_file_is_named(tmp_path, head, said):
    """A researcher's volume saved by h5py (``h5py.File('v.h5', 'w')['data'] = a``; HDF5's 8-byte signature
    first) or by MATLAB / scipy.io.savemat (a v5 .mat: its 'MATLAB 5.0 MAT-file' text header), given to
    ``rcq render`` or ``read_scan``. Before: "scene file 'v.h5' is not valid XML: not well-formed (invalid
    token): line 1, column 0" and "not a known format", nothing more. Now the file is named for what it is,
    with the line that saves it as .npy (the file's own name in it)."""
    from rcq.errors import SceneError

    path = tmp_path / "v.h5"
    path.write_bytes(head)
    with pytest.raises(SceneError, match=said):
        read_scan(str(path))
    from rcq.io.scene import not_xml_hint

    assert "does not read" in not_xml_hint(str(path))  # the XML scene's path (rcq render v.h5) says it too


def _nrrd_bzip2(folder, detached: bool, fields: str = "") -> str:
    """A bzip2 NRRD as pynrrd writes it (``nrrd.write(path, a, {'encoding': 'bzip2', 'space':
    'left-posterior-superior', ...})``, its header's lines in pynrrd's order), int16 NX x NY x NZ, stored 10
    with 1000 at MARK, ``space directions`` (0.5,0,0) (0,0.6,0) (0,0,2), ``space origin`` (1,2,3);
    ``detached``: ``a.nhdr`` and its ``a.raw.bz2``, as ``nrrd.write(..., detached_header=True)``."""
    import bz2

    body = bz2.compress(_volume(10, 1000).transpose(2, 1, 0).astype("<i2").tobytes())
    head = ("NRRD0005\n# This NRRD file was generated by pynrrd\n# on 2026-12-15 20:55:33(GMT).\n# Complete "
            f"NRRD file format specification at:\n# http://teem.sourceforge.net/nrrd/format.html\ntype: int16\n"
            f"dimension: 3\nspace: left-posterior-superior\nsizes: {NX} {NY} {NZ}\nspace directions: (0.5,0,0) "
            "(0,0.6,0) (0,0,2)\nendian: little\nencoding: bzip2\nspace origin: (1,2,3)\n" + fields)
    if detached:
        (folder / "a.raw.bz2").write_bytes(body)
        (folder / "a.nhdr").write_text(head + "data file: a.raw.bz2\n")
        return str(folder / "a.nhdr")
    (folder / "a.nrrd").write_bytes((head + "\n").encode() + body)
    return str(folder / "a.nrrd")


@pytest.mark.parametrize("detached", [False, True])
def test_a_bzip2_nrrd_as_pynrrd_writes_it_is_read(tmp_path, detached):
    """A researcher saves a scan with pynrrd's ``encoding: bzip2`` (or teem's ``unu save -e bz2``), attached
    or with ``detached_header=True``, and runs ``rcq render a.nrrd``. ITK's NRRD reader takes no bzip2.
    Before: "could not be read: its NRRD encoding 'bzip2' is not one ITK's NRRD reader takes". Now its
    voxels are decompressed into a raw NRRD in a temporary folder that ITK reads: int16 10 and 1000, the
    marker at LPS (1 + 0.5*3, 2 + 0.6*17, 3 + 2*22) = (2.5, 12.2, 47), RAS (-2.5, -12.2, 47) mm, as pynrrd's
    header places it (and as Slicer reads the same header gzipped)."""
    scan = read_scan(_nrrd_bzip2(tmp_path, detached))
    at, value, background = _marker(scan)
    assert scan.data.dtype == np.int16 and (value, background) == (1000, 10)
    assert np.allclose(at, [-2.5, -12.2, 47.0], atol=1e-9), at
    assert scan.source.endswith("a.nhdr" if detached else "a.nrrd")


def test_a_bzip2_nrrd_keeps_its_header_fields_and_names_itself(tmp_path):
    """The bzip2 NRRD's other header fields still apply (``space units: "microns"``: the marker at RAS
    (-0.0025, -0.0122, 0.047) mm), and a file cut short says so naming the file, not the temporary copy."""
    from rcq.errors import SceneError

    scan = read_scan(_nrrd_bzip2(tmp_path, False, 'space units: "microns" "microns" "microns"\n'))
    at, _, _ = _marker(scan)
    assert np.allclose(at, [-0.0025, -0.0122, 0.047], atol=1e-12), at
    whole = (tmp_path / "a.nrrd").read_bytes()
    cut = tmp_path / "cut.nrrd"
    cut.write_bytes(whole[:whole.index(b"\n\n") + 22])
    with pytest.raises(SceneError, match=r"^scan '[^']*cut\.nrrd' could not be read: its bzip2-compressed voxels "
                                         r"do not decompress .*truncated or damaged$"):
        read_scan(str(cut))


def _vector_nifti(path, dtype: str, slope: float, inter: float) -> str:
    """A vector field as nibabel writes one (``img.header.set_intent('vector')``: NIFTI_INTENT_VECTOR 1007,
    dim (5, NX, NY, NZ, 1, 3)), components of type ``dtype`` ('<i2', '<u1', '<f4'), component 1 holding 10
    everywhere and 100 at MARK, the others 0; scl_slope and scl_inter as given; placed by the sform."""
    code = {"<i2": (4, 16), "<u1": (2, 8), "<f4": (16, 32)}[dtype]
    h = _header(slope, inter, b"n+1", True)
    struct.pack_into("<8h", h, 40, 5, NX, NY, NZ, 1, 3, 1, 1)
    struct.pack_into("<h", h, 68, 1007)
    struct.pack_into("<hh", h, 70, *code)
    a = np.zeros((3, 1, NZ, NY, NX), dtype)  # on disk x fastest, then y, z, t, the component slowest
    a[1] = 10
    a[1, 0, MARK[2], MARK[1], MARK[0]] = 100
    path.write_bytes(bytes(h) + b"\0" * 4 + a.tobytes())
    return str(path)


@pytest.mark.parametrize("dtype,slope,inter,marker,background,kind", [
    ("<i2", 2.0, 0.0, 200.0, 20.0, np.float32),   # 2 * 100, 2 * 10
    ("<u1", 1.0, 5.0, 105.0, 15.0, np.float32),   # 100 + 5, 10 + 5
    ("<f4", 1.0, 5.0, 105.0, 15.0, np.float32),
    ("<f4", 2.0, 0.0, 200.0, 20.0, np.float32),
    ("<i2", 0.0, 5.0, 100.0, 10.0, np.int16),     # a zero slope: no scaling (see above)
])
def test_a_scaled_vector_nifti_is_read_and_its_components_scaled(tmp_path, dtype, slope, inter, marker, background,
                                                                  kind):
    """A researcher's vector field (a displacement or a colour map stored by nibabel as intent vector, (x, y,
    z, 1, 3)) whose header scales its components, ``rcq render field.nii --volume 1``. Before: SimpleITK
    2.5's reader, scaling it, wrote past its buffer for integer components: rcq died of SIGSEGV (exit 139, no
    message); float32 components came back scaled in the first third of the buffer only (the marker read
    100 where 105 is stored, its neighbours 0 and 5). Now nibabel reads such a file: component 1's marker
    ``slope * 100 + inter``, its background ``slope * 10 + inter``, at the sform's position."""
    scan = read_scan(_vector_nifti(tmp_path / "field.nii", dtype, slope, inter), volume=1)
    at, value, _ = _marker(scan)
    assert scan.data.dtype == kind
    assert (float(value), float(scan.data[0, 0, 1])) == (marker, background)
    assert np.allclose(at, MARK_RAS, atol=1e-4), at


# ---------------------------------------------------------------------------------------------------------
# files written by the tools themselves (tests/data/review122, made by nibabel 5.5.0, pynrrd 1.1.3,
# SimpleITK 2.5.8 and pydicom 3.0.2; expected.json holds, for each, the writer's call and the marker's RAS
# position as the writer's own geometry gives it: nibabel's img.affine, SimpleITK's
# TransformIndexToPhysicalPoint (LPS, x and y negated), pynrrd's space origin + space directions, DICOM's
# image position and orientation), read here with rcq alone

import json  # noqa: E402
from pathlib import Path  # noqa: E402

_DATA = Path(__file__).parent / "data" / "review122"
_EXPECTED = json.loads((_DATA / "expected.json").read_text())


@pytest.mark.parametrize("name", sorted(_EXPECTED))
def test_a_scan_written_by_its_tool_reads_where_the_tool_places_it(name):
    """A researcher's scan as their tool wrote it (nibabel's qform-only, sform-and-qform-disagreeing, qfac
    -1, scaled, NIfTI-2, sheared and 4D files and an MGH; pynrrd's LPS, RAS and LAS spaces, detached,
    bzip2, micron and vector files; SimpleITK's compressed .mha, .mhd, .nii.gz, .nrrd and a 4D .mha, with
    an oblique direction holding a flipped axis; pydicom's enhanced multi-frame CT with per-frame rescale),
    a bright marker at voxel (3, 17, 22), ``read_scan``: the brightest voxel is the marker at that index (the
    DICOM frames in the file's order), at the writer's RAS position within 1e-4 mm (1e-7 for the micron
    file), and the marker's and the background's values are the writer's after its rescale (expected.json:
    1000 and 10 stored; 0.5 x stored - 1024; 1234.5 and -1000.25 through nibabel's own int16 scaling; 1500
    and -1000 HU). Every case matched before review122 except the bzip2 NRRD (refused); the
    files pin that down."""
    want = _EXPECTED[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scan = read_scan(str(_DATA / name), volume=want["volume"])
    z, y, x = np.unravel_index(int(np.argmax(scan.data)), scan.data.shape)
    assert [int(x), int(y), int(z)] == want["index"], (name, (x, y, z))
    at = (scan.affine @ [x, y, z, 1.0])[:3]
    tol = 1e-4 if np.abs(want["ras"]).max() > 1 else 1e-7  # the micron file's marker lies 0.05 mm out
    assert np.allclose(at, want["ras"], atol=tol), (name, at, want)
    assert float(scan.data[z, y, x]) == pytest.approx(want["value"], rel=1e-6), name
    assert float(scan.data[0, 0, 0]) == pytest.approx(want["background"], rel=1e-6, abs=1e-9), name
