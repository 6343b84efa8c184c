"""review198: users' own scans in microscopy's and MR's formats, read (before: refused, with a line to convert them).

TIFF stacks (tifffile), MRC/CCP4 maps (mrcfile), Philips PAR/REC (nibabel): each file is written by its library's
own writer (PAR/REC: nibabel's own test pair, which nibabel cannot write), read with ``read_scan`` and checked
against the values written, by hand: voxels (Z, Y, X), spacing in mm, origin.
"""

import os
import re
import shutil
import warnings

import mrcfile  # (rcq's own dependencies, as nibabel: a missing one fails here, not skipped)
import numpy as np
import pytest
import tifffile

from rcq import cli
from rcq.errors import SceneError
from rcq.io.readers import is_scan, read_scan

PARREC = os.path.join(os.path.dirname(__import__("nibabel").__file__), "tests", "data", "phantom_EPI_asc_CLEAR_2_1")


def _quiet_read(path, **kw):
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        scan = read_scan(str(path), **kw)
    return scan, [str(w.message) for w in record]


def _ramp(shape, dtype):
    return np.arange(int(np.prod(shape))).reshape(shape).astype(dtype)


# ---------------------------------------------------------------------------------------------------------
# TIFF


def test_an_imagej_hyperstack_reads_as_the_npy_the_old_refusal_wrote_and_renders_the_same(tmp_path, capsys):
    """A Fiji user's z stack, ``tifffile.imwrite('stack.tif', vol, imagej=True, resolution=(2, 2),
    metadata={'spacing': 2.5, 'unit': 'um'})``: 7 slices of 6 x 5 uint16, 2 pixels per micron, slices 2.5 micron
    apart; ``rcq render stack.tif``. Before: exit 2, "rcq does not read TIFF: save it as .npy indexed [x, y, z],
    np.save(...transpose(2, 1, 0)), then rcq render stack.npy --spacing 0.0005,0.0005,0.0025". Now it is read:
    voxels (Z, Y, X) as the pages hold them, spacing 1e-3 / 2 = 0.0005 mm in x and y, 2.5e-3 = 0.0025 mm in z, no
    warning; the same scan as that .npy at that --spacing (voxels, affine), and its render the same image bits."""
    vol = _ramp((7, 5, 6), np.uint16) * 97 % 4000
    tif = tmp_path / "stack.tif"
    tifffile.imwrite(tif, vol, imagej=True, resolution=(2.0, 2.0), metadata={"spacing": 2.5, "unit": "um",
                                                                            "axes": "ZYX"})
    scan, said = _quiet_read(tif)
    assert said == [], said
    assert scan.data.dtype == np.uint16 and np.array_equal(scan.data, vol)
    np.testing.assert_allclose(scan.spacing, [0.0005, 0.0005, 0.0025], rtol=1e-12)
    npy = tmp_path / "stack.npy"
    np.save(npy, vol.transpose(2, 1, 0))
    twin = read_scan(str(npy), spacing=(0.0005, 0.0005, 0.0025))
    assert np.array_equal(twin.data, scan.data) and np.allclose(twin.affine, scan.affine, rtol=1e-12, atol=0)
    from rcq.io.images import read_exr

    for src, extra, out in ((tif, [], "t.exr"), (npy, ["--spacing", "0.0005,0.0005,0.0025"], "n.exr")):
        assert cli.main(["render", str(src), "-o", str(tmp_path / out), "--res", "24", *extra]) == 0, \
            capsys.readouterr().err
    assert np.array_equal(read_exr(str(tmp_path / "t.exr")), read_exr(str(tmp_path / "n.exr")))


def test_an_ome_tiffs_voxel_size_wins_over_its_resolution_tags(tmp_path):
    """An OME-TIFF written by tifffile with OME metadata (PhysicalSizeX 0.5, Y 0.25, Z 2 um: OME's default unit)
    and resolution tags that disagree (10 pixels per cm: 1 mm). ``read_scan``: OME-XML's sizes, 0.0005, 0.00025,
    0.002 mm (the README's order: OME-XML, then resolution tags and ImageJ's spacing, then 1 mm with a warning);
    ``spacing=`` given wins over both. Before: refused."""
    vol = _ramp((3, 4, 5), np.float32) / 7
    path = tmp_path / "cells.ome.tif"
    tifffile.imwrite(path, vol, resolution=(10, 10), resolutionunit="CENTIMETER",
                     metadata={"axes": "ZYX", "PhysicalSizeX": 0.5, "PhysicalSizeY": 0.25, "PhysicalSizeZ": 2})
    scan, said = _quiet_read(path)
    assert said == [] and scan.data.dtype == np.float32 and np.array_equal(scan.data, vol)
    np.testing.assert_allclose(scan.spacing, [0.0005, 0.00025, 0.002], rtol=1e-12)
    assert read_scan(str(path), spacing=0.1).spacing.tolist() == [0.1, 0.1, 0.1]


def test_one_slice_and_a_bare_stack_are_read_at_1_mm_with_a_warning_naming_spacing(tmp_path):
    """A single 2D TIFF (``tifffile.imwrite('one.tif', img)``, no resolution tags) and a stack of 5 pages written
    without metadata. Read: one slice is a slab one voxel thick, (1, 4, 6); both at 1 mm voxels, with a warning
    that the file gives no voxel size and names ``--spacing X,Y,Z``; none with --spacing given. Before:
    refused."""
    img = _ramp((4, 6), np.uint8)
    tifffile.imwrite(tmp_path / "one.tif", img)
    tifffile.imwrite(tmp_path / "five.tif", _ramp((5, 4, 6), np.uint8), photometric="minisblack")
    for name, shape in (("one.tif", (1, 4, 6)), ("five.tif", (5, 4, 6))):
        scan, said = _quiet_read(tmp_path / name)
        assert scan.data.shape == shape and scan.spacing.tolist() == [1, 1, 1]
        assert len(said) == 1 and "1 mm taken for its x, y, z voxel size; give --spacing X,Y,Z" in said[0], said
        scan, said = _quiet_read(tmp_path / name, spacing=(0.2, 0.2, 1.5))
        assert said == [] and scan.spacing.tolist() == [0.2, 0.2, 1.5]
    assert np.array_equal(read_scan(str(tmp_path / "one.tif"), spacing=1).data[0], img)


def test_16_bit_signed_and_8_bit_stacks_keep_their_type_and_extremes(tmp_path):
    """A CT exported as signed 16-bit TIFF (-32768, -1024, 0, 32767 among its values) and an 8-bit one (0, 255):
    read with their own types and exact values (rcq's presets read Hounsfield units from int16)."""
    for dtype, ends in ((np.int16, (-32768, -1024, 0, 32767)), (np.uint8, (0, 255))):
        vol = np.zeros((3, 4, 5), dtype)
        vol.flat[:len(ends)] = ends
        path = tmp_path / f"{np.dtype(dtype).name}.tif"
        tifffile.imwrite(path, vol, photometric="minisblack")
        scan = read_scan(str(path), spacing=1)
        assert scan.data.dtype == dtype and np.array_equal(scan.data, vol)
        assert scan.value_range() == (min(ends), max(ends))


def test_pages_of_different_sizes_are_refused_naming_them(tmp_path):
    """A TIFF whose pages differ: two of 6x5 and one of 8x7 (tifffile's writer, page by page). Before: refused as
    TIFF. Now refused naming the sizes, their counts and first pages."""
    with tifffile.TiffWriter(tmp_path / "mixed.tif") as w:
        for shape in ((5, 6), (5, 6), (7, 8)):
            w.write(np.zeros(shape, np.uint16))
    with pytest.raises(SceneError, match=r"its 3 pages are not all one size and type \(2 of 6x5 uint16 \(page 1 "
                                         r"\.\.\.\); 1 of 8x7 uint16 \(page 3\)\); rcq reads a stack of equal slices"):
        read_scan(str(tmp_path / "mixed.tif"))


def test_channels_and_time_are_refused_by_name_with_a_line_that_takes_one_volume(tmp_path, monkeypatch):
    """A Fiji hyperstack of 3 time points, 4 slices and 2 channels of 5x6 (axes TZCYX). ``rcq render`` refuses
    it naming "3 time points (axis T); 2 channels (axis C)", with the np.save line that writes the first time
    point's first channel: run as given it writes the (6, 5, 4) volume [x, y, z] = vol[0, z, 0, y, x]."""
    vol = _ramp((3, 4, 2, 5, 6), np.uint16)
    monkeypatch.chdir(tmp_path)
    tifffile.imwrite("hyper.tif", vol, imagej=True, metadata={"axes": "TZCYX"})
    with pytest.raises(SceneError, match=r"axes TZCYX \(3, 4, 2, 5, 6\) holds 3 time points \(axis T\); 2 channels "
                                         r"\(axis C\); rcq renders one scalar value a voxel") as err:
        read_scan("hyper.tif")
    line = re.search(r"np\.save\(.*?\.transpose\(2, 1, 0\)\)", str(err.value)).group(0)
    exec(line, {"np": np, "tifffile": tifffile})
    assert np.array_equal(np.load("hyper_one.npy"), vol[0, :, 0].transpose(2, 1, 0))


def test_tiff_mrc_and_par_are_scans_by_name():
    """``rcq render x.tif`` (``.tiff``, ``.mrc``, ``.map``, ``.rec``, ``.PAR``) goes to the scan readers, not to
    Mitsuba's XML loader (before: "scene file ... is not valid XML" with the hint)."""
    assert all(is_scan(n) for n in ("a.tif", "a.TIFF", "a.ome.tif", "a.mrc", "a.map", "a.rec", "a.PAR"))


# ---------------------------------------------------------------------------------------------------------
# MRC


@pytest.mark.parametrize(("dtype", "mode"), [(np.int8, 0), (np.int16, 1), (np.float32, 2), (np.uint16, 6),
                                             (np.float16, 12)])
def test_an_mrc_map_reads_in_mm_at_its_origin(tmp_path, dtype, mode):
    """A cryo-ET tomogram written by ``mrcfile.new`` (mode 0, 1, 2, 6, 12), voxel size 1.5 x 2 x 2.5 angstrom
    (CELLA / MX, MY, MZ), its ORIGIN (30, 60, 90) angstrom; ``read_scan('tomo.mrc')``. Before: refused. Now
    read: voxels as mrcfile's (sections, rows, columns) = (Z, Y, X), the type the mode names, spacing
    1.5e-7, 2e-7, 2.5e-7 mm (1 angstrom = 1e-7 mm), the first voxel at (3e-6, 6e-6, 9e-6) mm; with ORIGIN 0 and
    NXSTART, NYSTART, NZSTART (2, 3, 4) voxels, at (2 * 1.5, 3 * 2, 4 * 2.5) angstrom = (3e-7, 6e-7, 1e-6) mm."""
    vol = (_ramp((4, 3, 5), np.float64) - 30).astype(dtype) if dtype != np.uint16 else _ramp((4, 3, 5), dtype)
    path = tmp_path / "tomo.mrc"
    with mrcfile.new(path) as m:
        m.set_data(vol)
        m.voxel_size = (1.5, 2.0, 2.5)
        m.header.origin = (30.0, 60.0, 90.0)
        assert int(m.header.mode) == mode
    scan, said = _quiet_read(path)
    assert said == [] and scan.data.dtype == dtype and np.array_equal(scan.data, vol)
    np.testing.assert_allclose(scan.spacing, [1.5e-7, 2e-7, 2.5e-7], rtol=1e-12)
    np.testing.assert_allclose(scan.origin, [3e-6, 6e-6, 9e-6], rtol=1e-12)
    with mrcfile.open(path, mode="r+") as m:
        m.header.origin = (0.0, 0.0, 0.0)
        m.header.nxstart, m.header.nystart, m.header.nzstart = 2, 3, 4
    np.testing.assert_allclose(read_scan(str(path)).origin, [3e-7, 6e-7, 1e-6], rtol=1e-12)


def test_a_ccp4_map_with_swapped_axes_is_put_in_x_y_z_order(tmp_path):
    """A crystallographer's CCP4 ``.map`` whose columns run along y and rows along x (MAPC 2, MAPR 1, MAPS 3),
    written as mrcfile's array of (sections, rows, columns) = (z, x, y) values: voxel x, y, z is D[z, x, y];
    CELLA over MX, MY, MZ gives 1, 2, 3 angstrom along x, y, z. Read: (Z, Y, X) with that voxel where it belongs,
    spacing 1e-7, 2e-7, 3e-7 mm."""
    nz, nx, ny = 2, 3, 4
    d = _ramp((nz, nx, ny), np.float32)
    path = tmp_path / "density.map"
    with mrcfile.new(path) as m:
        m.set_data(d)  # sets nx, ny, nz from the array's columns, rows, sections: (4, 3, 2)
        m.header.mapc, m.header.mapr, m.header.maps = 2, 1, 3
        m.header.mx, m.header.my, m.header.mz = nx, ny, nz
        m.header.cella = (1.0 * nx, 2.0 * ny, 3.0 * nz)
    scan = read_scan(str(path))
    assert scan.data.shape == (nz, ny, nx)
    for x, y, z in ((0, 0, 0), (2, 1, 0), (1, 3, 1)):
        assert scan.data[z, y, x] == d[z, x, y]
    np.testing.assert_allclose(scan.spacing, [1e-7, 2e-7, 3e-7], rtol=1e-12)


def test_mrc_refusals_complex_particle_stack_nan_and_no_voxel_size(tmp_path):
    """An MRC of mode 4 (complex64: a Fourier transform), a RELION particle stack (``.mrcs``), a float map with
    a NaN at voxel x, y, z = (2, 1, 0), and a map whose CELLA is 0 (mrcfile's default: no voxel size). Before:
    each refused as "an MRC file, which rcq does not read". Now: mode 4 refused by name (complex numbers); the
    particle stack as one (5 images of 4x3, not a volume); the NaN by rcq's own message (1 NaN/Inf value, first
    at x,y,z=(2, 1, 0)); the map without a voxel size read at 1 mm with a warning naming --spacing."""
    with mrcfile.new(tmp_path / "fft.mrc") as m:
        m.set_data(np.zeros((2, 3, 4), np.complex64))
    with pytest.raises(SceneError, match=r"is an MRC map of mode 4, complex numbers"):
        read_scan(str(tmp_path / "fft.mrc"))
    with mrcfile.new(tmp_path / "particles.mrcs") as m:
        m.set_data(np.zeros((5, 3, 4), np.float32))
        m.set_image_stack()
    with pytest.raises(SceneError, match=r"is a particle stack \(\.mrcs: 5 2D images of 4x3 pixels\), not a volume"):
        read_scan(str(tmp_path / "particles.mrcs"))
    vol = np.zeros((2, 3, 4), np.float32)
    vol[0, 1, 2] = np.nan
    with mrcfile.new(tmp_path / "nan.mrc") as m, pytest.warns(RuntimeWarning, match="NaN"):  # (mrcfile's own)
        m.set_data(vol)
        m.voxel_size = 1.0
    with pytest.raises(SceneError, match=r"holds 1 NaN/Inf values \(first at voxel x,y,z=\(2, 1, 0\)\)"):
        read_scan(str(tmp_path / "nan.mrc"))
    with mrcfile.new(tmp_path / "bare.mrc") as m:
        m.set_data(np.ones((2, 3, 4), np.int16))
    scan, said = _quiet_read(tmp_path / "bare.mrc")
    assert scan.spacing.tolist() == [1, 1, 1] and len(said) == 1, said
    assert "gives no x, y, z voxel size" in said[0] and "give --spacing X,Y,Z" in said[0], said


# ---------------------------------------------------------------------------------------------------------
# PAR/REC


def test_a_par_rec_pair_is_read_as_nibabel_places_it(tmp_path, capsys):
    """Philips' phantom_EPI_asc_CLEAR_2_1 pair (nibabel's test data: 64 x 64 x 9 voxels, 3 dynamics, 3.75 x 3.75
    mm pixels, 7 mm slices with a 1 mm gap: 8 mm apart). ``rcq render scan.PAR``: refused as 4D, naming --volume
    and its 3 volumes; ``--volume 1`` renders (exit 0). ``read_scan(volume=1)``: spacing 3.75, 3.75, 8 mm, the
    voxels nibabel's [..., 1] (x, y, z) as (Z, Y, X), its affine (RAS+ mm). The .REC given, or the REC named
    ``.rec`` beside ``.PAR`` (which nibabel's own load does not find), reads the same. Before: refused ("convert
    it with nibabel's parrec2nii")."""
    import nibabel as nib

    for ext in (".PAR", ".REC"):
        shutil.copy(PARREC + ext, tmp_path / ("scan" + ext))
    par = str(tmp_path / "scan.PAR")
    assert cli.main(["render", par, "-o", str(tmp_path / "x.png"), "--res", "16"]) == 2
    assert "is 4D (3 volumes of (64, 64, 9)" in capsys.readouterr().err
    assert cli.main(["render", par, "--volume", "1", "-o", str(tmp_path / "x.png"), "--res", "16"]) == 0, \
        capsys.readouterr().err
    scan = read_scan(par, volume=1)
    np.testing.assert_allclose(scan.spacing, [3.75, 3.75, 8.0], rtol=1e-6)
    img = nib.load(par)
    np.testing.assert_allclose(scan.affine, img.affine, rtol=0, atol=1e-9)
    want = np.asarray(img.dataobj)[..., 1].transpose(2, 1, 0)
    assert scan.data.shape == (9, 64, 64) and np.allclose(scan.data, want, rtol=1e-6)
    assert np.array_equal(read_scan(str(tmp_path / "scan.REC"), volume=1).data, scan.data)
    os.rename(tmp_path / "scan.REC", tmp_path / "scan.rec")
    assert np.array_equal(read_scan(par, volume=1).data, scan.data)


def test_a_par_without_its_rec_is_refused_naming_it(tmp_path):
    """A PAR header copied without its voxels (``scan.PAR`` alone). Before: "convert it with parrec2nii", which
    then fails with a FileNotFoundError. Now: refused, naming the missing ``scan.REC`` and the folder."""
    shutil.copy(PARREC + ".PAR", tmp_path / "scan.PAR")
    with pytest.raises(SceneError, match=r"its voxels are not beside it \(no scan\.REC\): copy the \.REC"):
        read_scan(str(tmp_path / "scan.PAR"))


def test_imods_mode_0_bytes_are_unsigned_unless_its_flags_say_signed(tmp_path):
    """An IMOD tomogram of bytes (``.rec``, mode 0): IMOD writes them unsigned (0..255), stamped 1146047817 at byte
    152 with bit 0 of its flags at byte 156 clear; MRC2014 (and mrcfile) read mode 0 as signed, so 255 became -1
    and 128 became -128: the densest voxels the faintest. Read: bytes written as -1, -128, 0, 127 (the bit
    patterns 255, 128, 0, 127) come back as uint8 255, 128, 0, 127 where stamped unsigned, as int8 -1, -128, 0, 127
    where the flags say signed or no IMOD stamp is there."""
    vol = np.zeros((2, 3, 4), np.int8)
    vol.flat[:4] = (-1, -128, 0, 127)
    for flags, dtype, first in ((0, np.uint8, (255, 128, 0, 127)), (1, np.int8, (-1, -128, 0, 127)),
                                (None, np.int8, (-1, -128, 0, 127))):
        path = tmp_path / f"tomo{flags}.rec"
        with mrcfile.new(path) as m:
            m.set_data(vol)
            m.voxel_size = 10.0
        if flags is not None:
            with open(path, "r+b") as fh:
                fh.seek(152)
                fh.write(np.array([1146047817, flags], "<i4").tobytes())
        scan = read_scan(str(path))
        assert scan.data.dtype == dtype and scan.data.flat[:4].tolist() == list(first), (flags, scan.data.flat[:4])


def test_same_sized_pages_written_one_by_one_stack_and_tifffiles_rgb_planes_are_said(tmp_path):
    """Two 5x6 pages written one by one (``TiffWriter.write`` twice: two series to tifffile) read as one stack of
    2 slices, page k at z = k; a (4, 5, 6) array given to ``tifffile.imwrite`` without ``photometric`` (which
    tifffile stores as RGB planes with an alpha plane, its DeprecationWarning says) is refused as colour, saying
    that tifffile stored it so and that ``photometric='minisblack'`` writes a stack that reads."""
    pages = [_ramp((5, 6), np.uint16), _ramp((5, 6), np.uint16) + 100]
    with tifffile.TiffWriter(tmp_path / "two.tif") as w:
        for p in pages:
            w.write(p)
    scan = read_scan(str(tmp_path / "two.tif"), spacing=1)
    assert scan.data.shape == (2, 5, 6) and np.array_equal(scan.data, np.stack(pages))
    with pytest.warns(DeprecationWarning):
        tifffile.imwrite(tmp_path / "four.tif", _ramp((4, 5, 6), np.uint16))
    with pytest.raises(SceneError, match=r"holds 4 colour samples \(axis S\).*tifffile\.imwrite stores an array "
                                         r"of 3 or 4 slices so unless given photometric='minisblack'"):
        read_scan(str(tmp_path / "four.tif"))


def test_a_big_endian_mrc_reads_in_native_order(tmp_path):
    """An MRC written on a big-endian machine (machine stamp 0x11 0x11: its header and int16 voxels big-endian; made
    here from mrcfile's little-endian file by swapping both). Read: the same values (-5 .. 18) and voxel size
    (2 angstrom = 2e-7 mm) as the little-endian file, the voxels in the machine's own byte order."""
    from mrcfile.dtypes import HEADER_DTYPE

    vol = _ramp((2, 3, 4), np.int16) - 5
    with mrcfile.new(tmp_path / "le.mrc") as m:
        m.set_data(vol)
        m.voxel_size = 2.0
    head = np.frombuffer((tmp_path / "le.mrc").read_bytes()[:1024], HEADER_DTYPE)
    head = head.astype(HEADER_DTYPE.newbyteorder(">"))
    head["machst"] = np.frombuffer(b"\x11\x11\x00\x00", np.uint8)
    (tmp_path / "be.mrc").write_bytes(head.tobytes() + vol.astype(">i2").tobytes())
    scan = read_scan(str(tmp_path / "be.mrc"))
    assert scan.data.dtype.byteorder in "=|" and scan.data.dtype == np.int16 and np.array_equal(scan.data, vol)
    np.testing.assert_allclose(scan.spacing, [2e-7] * 3, rtol=1e-12)
