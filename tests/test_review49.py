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
