"""review49: bad input in users' scan files gets an error naming the file, the field and what is allowed."""

import numpy as np
import pytest

from rcq.errors import SceneError
from rcq.io.readers import read_scan

VOXELS = np.arange(2 * 3 * 4, dtype=np.int16).tobytes()


def _nrrd(path, fields: str):
    path.write_bytes(("NRRD0004\ntype: short\ndimension: 3\nspace: left-posterior-superior\nsizes: 4 3 2\n"
                      + fields + "endian: little\nencoding: raw\n\n").encode() + VOXELS)
    return str(path)


def _mha(path, fields: str, spacing="1 1 1"):
    path.write_bytes(("ObjectType = Image\nNDims = 3\nDimSize = 4 3 2\nElementType = MET_SHORT\n"
                      f"ElementSpacing = {spacing}\n" + fields + "ElementDataFile = LOCAL\n").encode() + VOXELS)
    return str(path)


@pytest.mark.parametrize("origin", ["(nan,nan,nan)", "(1,nan,3)", "(inf,0,0)"])
def test_nrrd_nonfinite_origin_refused_naming_field(tmp_path, origin):
    """A NRRD with ``space origin: (nan,nan,nan)``: read_scan gave origin (0, 0, 0), silently; with
    ``(1,nan,3)`` NrrdIO's "_nrrdSpaceVectorParse: existance of all space vector coefficients must be
    consistent" (no field, no file named). Now: a SceneError naming the file, 'space origin' and "finite"."""
    path = _nrrd(tmp_path / "a.nrrd", f"space directions: (1,0,0) (0,1,0) (0,0,1)\nspace origin: {origin}\n")
    with pytest.raises(SceneError, match=r"a\.nrrd.*'space origin'.*finite"):
        read_scan(path)


def test_nrrd_nan_in_space_directions_refused_naming_field(tmp_path):
    """``space directions: (1,0,0) (0,nan,0) (0,0,1)``: NrrdIO's "_nrrdSpaceVectorParse: existance ... must be
    consistent" before. Now the error names 'space directions' and says the numbers must be finite; a
    ``none`` vector (a non-spatial axis) is still ITK's to judge, and a plain NRRD still reads."""
    path = _nrrd(tmp_path / "e.nrrd", "space directions: (1,0,0) (0,nan,0) (0,0,1)\n")
    with pytest.raises(SceneError, match=r"e\.nrrd.*'space directions'.*finite"):
        read_scan(path)
    ok = read_scan(_nrrd(tmp_path / "ok.nrrd", "space directions: (1,0,0) (0,2,0) (0,0,3)\n"
                                                "space origin: (1,2,3)\n"))
    assert np.allclose(ok.origin, [-1, -2, 3]) and np.allclose(ok.spacing, [1, 2, 3])


@pytest.mark.parametrize("field", ["Offset = nan 2 3", "Offset = 1 2 nan", "Offset = inf 2 3",
                                   "TransformMatrix = 1 0 0 0 nan 0 0 0 1"])
def test_metaimage_nonfinite_geometry_refused_naming_field(tmp_path, field):
    """MetaImage ``Offset = nan 2 3``: read as origin (0, 0, 0) (MetaIO dropped the whole field);
    ``Offset = 1 2 nan`` as (-1, -2, 0) RAS; ``inf 2 3`` as (0, 0, 0). Now refused, naming the field."""
    name = field.split(" =")[0]
    path = _mha(tmp_path / "c.mha", field + "\n")
    with pytest.raises(SceneError, match=rf"c\.mha.*'{name}'.*finite"):
        read_scan(path)
    ok = read_scan(_mha(tmp_path / "ok.mha", "Offset = 1 2 3\n"))
    assert np.allclose(ok.origin, [-1, -2, 3])


@pytest.mark.parametrize("preset", ["auto", "mr-generic", "ct-bone@data"])
def test_preset_over_too_wide_data_range_names_the_range(preset):
    """Data spanning 1e37 to 1.7e38 (float32, 16^3), ``rcq render big.npy --preset auto``: refused with
    "transfer function: control points 1 and 2 (values 1.16387e+37, 6.88778e+37): a colour or opacity changes
    by 5.58e-39 per unit value, below float32's smallest normal", about a TF the user never wrote. Now the
    error names the preset and the scan's range [1e+37, 1.7e+38] and says to rescale the data."""
    from rcq.errors import OptionError
    from rcq.io.readers import Scan
    from rcq.scan import render

    data = np.linspace(1e37, 1.7e38, 16 ** 3, dtype=np.float64).reshape(16, 16, 16).astype(np.float32)
    scan = Scan(data=data, spacing=np.ones(3), origin=np.zeros(3), direction=np.eye(3), source="big.npy")
    with pytest.raises(OptionError, match=r"scan's values span \[1e\+37, 1\.7e\+38\].*rescale the data") as info:
        render.prepare(scan, preset=preset, res=32)
    assert "control points" not in str(info.value)


def test_joined_multiframe_parts_of_int32_and_float32_are_float32(tmp_path):
    """A CT in two Enhanced CT files of one series (5 frames of 6 x 7 each), the second with its own Rescale
    Slope per frame (1, 1, 2, 2, 2), ``rcq render ct/``: part0 reads as int32, part1 as float32, and the
    joined volume was float64 (twice the memory of float32). Now float32, the values the same (first column
    -1000 ... 1520, 4904, 5744, 6584); integers beyond 2^24 (not exact in float32) still join as float64."""
    pydicom = pytest.importorskip("pydicom")
    from rcq.io.readers import _joined_type
    from tests.test_review33 import _enhanced

    folder = tmp_path / "ct"
    folder.mkdir()
    hu = (np.arange(10 * 6 * 7).reshape(10, 6, 7) * 10 - 1000).astype(np.int16)
    rescales = [(1.0, -1024.0)] * 2 + [(2.0, -1024.0)] * 3
    p0 = _enhanced(folder / "part0.dcm", hu[:5] + 1024, origin=(-10.0, -20.0, 30.0))
    p1 = _enhanced(folder / "part1.dcm", hu[5:] + 1024, origin=(-10.0, -20.0, 40.0), rescales=rescales)
    first, ds = pydicom.dcmread(p0), pydicom.dcmread(p1)
    ds.SeriesInstanceUID, ds.StudyInstanceUID = first.SeriesInstanceUID, first.StudyInstanceUID
    ds.save_as(p1)
    scan = read_scan(str(folder))
    want = np.concatenate([hu[:5].astype(np.float64),
                           [(hu[5 + k].astype(np.float64) + 1024) * s + i for k, (s, i) in enumerate(rescales)]])
    assert scan.data.dtype == np.float32
    np.testing.assert_array_equal(scan.data, want)
    assert scan.data[:, 0, 0].tolist() == [-1000, -580, -160, 260, 680, 1100, 1520, 4904, 5744, 6584]
    big = np.array([1 << 24, (1 << 24) + 1], np.int32)
    assert _joined_type(big, np.zeros(2, np.float32)) == np.float64
    assert _joined_type(big[:1], np.zeros(2, np.float32)) == np.float32
    assert _joined_type(np.zeros(2, np.float32), np.array([-(1 << 24) - 1], np.int32)) == np.float64


@pytest.mark.parametrize("attrs", ['Origin="nan 0 0" Spacing="1 1 1"',
                                   'Origin="0 0 0" Spacing="1 1 1" Direction="1 0 0 0 nan 0 0 0 1"'])
def test_vti_nonfinite_placement_refused_naming_attribute(tmp_path, attrs):
    """A .vti whose ImageData has ``Origin="nan 0 0"``: read_scan gave origin (nan, nan, nan) (RAS, the NaN
    spread by the LPS flip), silently; a NaN in ``Direction`` likewise. Now a SceneError naming the file and
    the attribute; a Scan built with a NaN origin is refused too."""
    from rcq.io.readers import Scan

    values = " ".join(map(str, range(24)))
    (tmp_path / "o.vti").write_text(
        '<?xml version="1.0"?>\n<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian">'
        f'<ImageData WholeExtent="0 3 0 2 0 1" {attrs}><Piece Extent="0 3 0 2 0 1"><PointData Scalars="v">'
        f'<DataArray type="Int16" Name="v" format="ascii">{values}</DataArray></PointData></Piece></ImageData>'
        "</VTKFile>")
    name = "Direction" if "Direction" in attrs else "Origin"
    with pytest.raises(SceneError, match=rf"o\.vti.*'{name}'.*finite"):
        read_scan(str(tmp_path / "o.vti"))
    with pytest.raises(SceneError, match="placement must be finite"):
        Scan(data=np.zeros((2, 2, 2)), spacing=np.ones(3), origin=[np.nan, 0, 0], direction=np.eye(3), source="x")


@pytest.mark.parametrize("kind,field", [("mha", "DimSize = 4 3 -2"), ("mha", "DimSize = 4 3 2.5"),
                                        ("nrrd", "sizes: 4 3 0"), ("nrrd", "spacings: inf 1 1")])
def test_bad_sizes_and_infinite_spacings_refused_naming_field(tmp_path, kind, field):
    """MetaImage ``DimSize = 4 3 -2``: "its header describes 4x3x4294967294 voxels ... truncated"; ``DimSize =
    4 3 2.5`` read as 4 x 3 x 2, silently; NRRD ``sizes: 4 3 0``: "[nrrd] _nrrdSizeCheck: axis 2 size is
    zero!"; ``spacings: inf 1 1``: "[nrrd] _nrrdFieldCheck_spacings: axis 0 spacing (inf) invalid". Now each
    names the header field and what it must be."""
    key = field.split(" =")[0].split(":")[0]
    if kind == "mha":
        path = tmp_path / "s.mha"
        path.write_bytes(("ObjectType = Image\nNDims = 3\n" + field + "\nElementType = MET_SHORT\n"
                          "ElementDataFile = LOCAL\n").encode() + VOXELS)
    else:
        path = tmp_path / "s.nrrd"
        sizes = "" if key == "sizes" else "sizes: 4 3 2\n"
        path.write_bytes(("NRRD0004\ntype: short\ndimension: 3\n" + sizes + field + "\nendian: little\n"
                          "encoding: raw\n\n").encode() + VOXELS)
    with pytest.raises(SceneError, match=rf"s\.{kind}.*'{key}'.*(whole numbers|finite)"):
        read_scan(str(path))


@pytest.mark.parametrize("kw,said", [({"dtype": "object"}, r"'dtype' 'object'.*not a voxel type.*int16"),
                                     ({"dtype": "U2"}, r"'dtype' 'U2'.*not a voxel type"),
                                     ({"shape": (4, 3, 2.5)}, r"'shape' must be three voxel counts"),
                                     ({"offset": 0.5}, r"'offset' a byte count")])
def test_raw_dtype_and_fractional_counts_refused(tmp_path, kw, said):
    """A raw file (48 bytes), ``read_scan('v.raw', shape=(4, 3, 2), dtype='object')``: "shape 4x3x2 of object
    needs 192 bytes ... but the file has 48" (as if the size were wrong); ``shape=(4, 3, 2.5)`` was read as
    4 x 3 x 2 and ``offset=0.5`` as 0, silently. Now each is refused naming the parameter; int16 still reads."""
    path = tmp_path / "v.raw"
    np.arange(24, dtype=np.int16).tofile(path)
    args = {"shape": (4, 3, 2), "dtype": "int16", **kw}
    with pytest.raises(SceneError, match=said):
        read_scan(str(path), **args)
    assert read_scan(str(path), shape=(4, 3, 2), dtype="int16").data[1, 2, 3] == 23
