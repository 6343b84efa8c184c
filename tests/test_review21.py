"""Review 21: users coming from VTK, ParaView and 3D Slicer, with their habits and their files."""

from __future__ import annotations

import re
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

N = 16  # the slab's voxels across: the cube [-1, 1]^3, so h = 2/N and every ray crosses d = 2
ALPHA = 0.3


def _slab_opacity(u: float, f: float = 1.0, **extra) -> np.ndarray:
    """The opacity AOV of rays through a homogeneous slab of TF opacity ALPHA (per ``u``; 0: per voxel)."""
    integ = {"type": "raycast", "tf": "linear", "tf_points": f"0 1 1 1 {ALPHA}; 1 1 1 1 {ALPHA}",
             "samples_per_voxel": f, "opacity_aov": True, "termination": 0.0, **extra}
    if u:
        integ["opacity_unit_distance"] = u
    scene = mi.load_dict(grid_scene(np.full((N, N, N), 0.5, np.float32), integrator=integ))
    return np.asarray(mi.render(scene, spp=1))[..., 3]


# slow tier (session 35): u = 1 with the march options besides the plain one; the default run keeps every option
# in [0.25-extra0] to [0.25-extra5] and u = 1 in [1.0-extra0]
_EXTRAS = [{}, {"order": "pre"}, {"order": "preintegrated"}, {"jitter": True}, {"error_target": 1e-3},
           {"accumulation_bits": 20}]


@pytest.mark.parametrize("u, extra", [pytest.param(u, e, id=f"{u}-extra{i}", marks=[pytest.mark.slow] if u == 1.0 and e
                                                    else []) for u in (0.25, 1.0) for i, e in enumerate(_EXTRAS)])
def test_opacity_unit_distance_as_vtk_states_it(u, extra):
    """A VTK/Slicer user sets the TF's opacities per a unit distance (vtkVolumeProperty::
    SetScalarOpacityUnitDistance) that is not the voxel: ``--raycast opacity_unit_distance=1``.

    Before: ``rcq: error: raycast: unknown option(s) 'opacity_unit_distance'`` (opacities per voxel length h
    only: a 16^3 slab 2 units thick of opacity 0.3 gave 1 - 0.7^16 = 0.99668 whatever unit was meant).
    After: 1 - (1 - alpha)^(d/u), the float64 twin's value: 0.510000 at u = 1 and 0.942352 at u = 0.25 in
    post, pre, pre-integrated, jittered, error_target and 20-bit fixed point alike (measured within 1.3e-7 of
    it in float, 5.5e-6 in 20-bit fixed point), at f = 1 and f = 2.5."""
    expect = 1.0 - (1.0 - ALPHA) ** (2.0 / u)
    tol = 1e-5 if "accumulation_bits" in extra else 5e-7
    for f in (1.0, 2.5):
        A = _slab_opacity(u, f, **extra)
        assert np.all(np.abs(A - expect) < tol), (f, float(A.min()), float(A.max()), expect)
    # the unit is a distance: doubling it takes half the optical depth, and is not what h gives
    assert abs(float(np.median(_slab_opacity(0.0, **extra))) - (1 - (1 - ALPHA) ** N)) < tol


def test_opacity_unit_distance_default_and_h_are_the_same_bits():
    """The default (0: h) keeps today's picture bit for bit, and stating u = h gives the same bits."""
    for extra in ({}, {"order": "preintegrated"}, {"accumulation_bits": 12}):
        assert np.array_equal(_slab_opacity(0.0, 2.5, **extra), _slab_opacity(2.0 / N, 2.5, **extra)), extra


def test_opacity_unit_distance_twin_and_gradient():
    """The float64 twin (march_ref) takes the same unit, and the TF opacity's gradient follows it:
    dA/dalpha = (d/u) (1 - alpha)^(d/u - 1) = 1.4 at u = 1 (measured 1.40000 per ray)."""
    from rcq.march.march_ref import march_ref
    from rcq.volume.grid import Grid

    u = 1.0
    opts = RaycastOptions(tf="linear", tf_points=f"0 1 1 1 {ALPHA}; 1 1 1 1 {ALPHA}", opacity_unit_distance=u,
                          termination=0.0)
    to_world = np.diag([2.0, 2.0, 2.0, 1.0])
    to_world[:3, 3] = -1.0
    grid = Grid(data=np.full((N, N, N), 0.5, np.float32), to_local=np.linalg.inv(to_world))
    o = np.array([[0.1, 0.2, 5.0]])
    _, T = march_ref(grid, opts, o, np.array([[0.0, 0.0, -1.0]]))
    assert abs(float(1 - T[0]) - (1 - (1 - ALPHA) ** (2 / u))) < 1e-12

    integ = {"type": "raycast", "tf": "linear", "tf_points": f"0 1 1 1 {ALPHA}; 1 1 1 1 {ALPHA}",
             "opacity_unit_distance": u, "opacity_aov": True, "termination": 0.0}
    scene = mi.load_dict(grid_scene(np.full((N, N, N), 0.5, np.float32), integrator=integ, res=(4, 4)))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("tf_points_alpha"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=1)
    dr.backward(dr.sum(img[..., 3]) / 16.0)
    g = float(dr.sum(dr.grad(params[key]))[0])
    assert abs(g - (2 / u) * (1 - ALPHA) ** (2 / u - 1)) < 1e-4, g


@pytest.mark.parametrize("opts, said", [
    ({"opacity_unit_distance": -1.0, "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4},
     "'opacity_unit_distance' must be 0 (the voxel length h) or in [1e-06, 1e+06] (got -1.0)"),
    ({"opacity_unit_distance": 1.0}, "physical mode (tf='none') has extinction sigma_t per world unit"),
    ({"opacity_unit_distance": 1.0, "opacity_correction": False, "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4},
     "opacity_correction=false gives every sample its TF opacity whatever its length"),
])
def test_opacity_unit_distance_refused_where_it_means_nothing(opts, said):
    """A negative unit, a unit in physical mode (no TF opacity to scale) and a unit with the correction off
    are refused, naming the option (before: every one 'unknown option')."""
    with pytest.raises(OptionError, match=None) as e:
        RaycastOptions(**opts)
    assert said in str(e.value), str(e.value)


#: files written by VTK 9.7.2 (vtkXMLImageDataWriter, vtkStructuredPointsWriter) from one 4x3x2 int16 volume,
#: values -400 + 37 i (x fastest), spacing (0.5, 0.7, 1.2), origin (1, 2, 3), direction rows (0 -1 0; 1 0 0; 0 0 1)
#: (the legacy file drops the direction); cell.vti: 5x4x3 points of float32 cell data, the values / 10.
#: Each zlib-compressed and base64-encoded.
VTK_FILES = {
    "binz.vti": (
        "eNptUsluwjAQvfMVI18ROIEUeiAghxR1gRZK6XZBJkxTq46DHIvA39cBEqhUW5Zm3rxZPb3BLpGwRZ2JVPnEbTpk0K/1Xl8eRkIi"
        "mP0GfXKX8BhDbjj5y4TV3uAy1WvUPhkLYyTeqLXgisA3cosuj/6LO2U6HoEoTTYasyy19K35+RyLVRF1WMGkXwPoVeng7Tu1IXcG"
        "lfGJA21woGWfS+BJi1gUZVigTWC+4ZFQsSU1r8BpdsFttgiEQmNkDuU60HALT/uO1z3mmgqMEP5LUZgLQiqUORQzj7jkOvPJGlUm"
        "zP7EsJzCzLTm+3JeyrgdAo88wTMbvlKdcJtkJRTXVn/mKsZJ0UTDc5xS5zufeFduFRyAzVh14lIIz9hTXok+jrxgwsIpbYd1+dXp"
        "UEPrwfR6Q50ujWj9g3bb1Nte37JhzhazoMXuM5azUDKWBuN8tGDvP4GKb0O2GoYjmftlh7Rq8TQWWs3lBAxRyguVXuqWXYz5KFa/"
        "a9eMnvasX/sF9c67fQ=="
    ),
    "apprawz.vti": (
        "eNqdUttK5EAQ7cDCwnyAz0W/CTpJHC8PTgZEXRBd17sgyw5tUjM2ZrpDp5mdvC3sNywIgt/gsyAs+AF+giD4GxMriUZlZR/sUISc"
        "VNU5p6rbB3vrX2SMYLMEA742EH1cEVZwGKJJpVYB95o+h+PMYlebCE3AN6S1Ma6qSArF4QQFod2qfn9N2dYMh1APEoNpqil9aE+P"
        "NuRx0XW5hnmnAdCu6eDwRFPLkUVliRFa4MEMBTF/M7IvSYZPQIvDbiJCqfqFrDnwmgvgN4lvRRoMbSUXpv2ikqJ6/JKL2LYkhgjv"
        "knzsVH2LzloqW/rYDUUsTBrwCFUqbcafcyirSFgyRmTPw1bWn+ewKQb4kg89bQaC9IkkQRVhxGFHqD5+LWYwPet5/4qt/otRwGfn"
        "3vOie70UC8f8Px5In1sLrI25tbMaWsY4fgO4bxGqKeZc7tetF1x+Lj1ZKieFKtRRuUkjflZj6jqMzi/GPHotUox+OB67zZPxn/HV"
        "+G78KZ/MN/M0P8uv8/v8M5ti22zIztlf9sAajuvsOZlz4dw4l78nvpf0rwk7jbb7dNk7jUcp3tFC"
    ),
    "app64.vti": (
        "eNqdUk1PwkAQvfMrJnMlsq2ASkIxy1diUEHBj3ghSzutm7TbZrsK/Hu3BapE4sFt9rCvb2bem5nu9SaJ4ZN0LlPlodtw8LpX6z4v"
        "JmMZE5htRh7eJCKioTACj5mw2hpapjog7eGtNCamkQqkUAjvJCy63MU/3Shz0cJeDaBb5YKX99TyN4aU8dCBJjhwbq+LMNUykkUN"
        "CzQR5pnwpYosqdEGp3EJbuMcYSg1+abU4sCZW0Tau/vcspatNpPkE5ws8r+zy1tkTqUypY+5L2Khcw8DUrk0WzxwLKsgcK3F9tBJ"
        "ZdwLhHuR0DcfwlQnwuoTWUYqoADhUaiI7ooenLUc57fY3X+x8bDVPuUlDcOcCsf4hwerj1UCK2OsclZBA4rjI4AdIzam6HM5X1YN"
        "uHzyvaWyU6T8NCgnuRI57TcClnf8cPprlr3WPz4vQxYt2CTsTFlzxpJZvcPqt6y/5jkfj3gQDVbcBrUf+ITPr/rPfNzmb63+ej3y"
        "Sgk/i9plZvtt7tW+AF9LxT4="
    ),
    "default.vti": (
        "eNqdU01vozAQvedXjHyNGkNIkx5CKgMbtd20Tbeb/bpEDkyoVbCRsULy79eGlm611R7WyCN5eDPvvbE8vzyWBRxQ10LJkPgjj1wu"
        "BvNvXz8vRYFgThWG5LrkOSbccPKG9EY+gd3J4FbpDHVIVsKYAj/JTHBJ4Am5zW67+s21NMGYQKrKSmNdKws/mOdfK7FzXeM+TRYD"
        "gHlPB9+flG15NCiNZYQAPBjbbZnvtciFE2wTAYHHiqdC5k7WOXijGfgjy5cIjanp5MKZ7yrt7j6/5bJsa4Epwock/7e6vq6zEtK0"
        "Ph5TXnBdhyRDWQtzIq8Yi3IApjU/vQ5bGn9K4I6X+IaHvdIlt/p4VaHMMCPwhcscb90Mziae97fY7j8/hmRy/pEXtd/X6ByTf3iw"
        "+mgvsDdGe2d9KsaieJeg7zO2xs25vV/aX3B7ZC+W2kmhTFXW3uSO1ziddJPasgdmV+xC48J9G8MQb5roliVrGiTDYj+dUkOH0fqi"
        "ot6MpnT4k84COjlcXLG4YZuHaMxuatsgKRhT0apZbtiP50jmVwnbxcmyaMJW3p+C7FugL49hMfgN+mXaww=="
    ),
    "lzma.vti": (
        "eNptUk1v4jAQvfMrRr6uihO+VpUI1SSQXVQoTRtA5VK5wQ3eJg5yrED216/dQNrDOvLIM34zb/wy47tznkHFVSkK6RG365C7SWe8"
        "ie9DkXHQ9ZF7ZJ6zlE+ZZuQL6XRdAm+15q+F2nPlkYXQOuMzuRdMEjhwZqKvTf56LnW/RyAp8qPiZVkYeKU/Frsl2qpBGyaTDsC4"
        "pYPtoTAlz5pLbRihDw70zDbMKyVSYRs2gT6B5yNLhExtW0Nwuj/B7Rq+qVA80U27cOPaTLObz224HgVPOPyPwl5bQCGk/mzmOWEZ"
        "U6VH9lyWQtcXhMHYa1SK1Ve9pHZHBB5Yzr/Q8F6onBmSNyGZMv4Tkylf2kfcDBzn6rOzRwZDty0OgBGaFVhzsmZnDXoejfejbViY"
        "c3ic60EPS3SWwcwPU9ypKI5MXpU8jjZUqR99OpjRWtK4uv1Lh39o9U4FPSW4QP8Jf79gfpoirtYYpLMKN5HPo18ck6WP03jFHl4Q"
        "19HpkN7efxz9II8c/7MFDHfb1POuKtBWhot0tNXuEgh4ln1z6XffoO2vaI7tBJhRpJdZnHT+ATqAyMI="
    ),
    "cell.vti": (
        "eNptUtuO2jAQfecrRn6tmjjB7IJEWGWTZgklXWihKLysDBivaS7IcTcJX197uWxV1ZYvZzyeM3Ps4UOTZ/DGZCXKwkOOhdHDqDP8"
        "ufgaiYyBao/MQ3FOOQupoujDE1sOgk2r2Espd0x6aCqUytiXYidogeCVUW19Od9fxoXqugi2ZX6UrKpK7f6mfq2nYmOiBjczGnUA"
        "hjc6WL2WOmSjWKE0IxDA0NVDh3qWgguTMLjQRfDjSLei4CatHmDrHhxLO4VCsq06F6avmX5bz1QzwbYM/sdgjo1DKQplcrlg+19D"
        "wLLsA2qDAb6UtL2IF2Ulfa/+G8013AtZKQT7UuZUU25EQWWL4DstOEtMRZ8JvkLaeIj0LDzQrU/uieM6eEDQlQrAn/u6BXo8crNL"
        "azN7Hot6hzTyyfqprljA1WGexbNTn9BPmwmv64TWd/lxv3x008xfcTeWjcPTsU/Sp6bajG13EduhnOTJId/P3JC3STQnp2PZw4Nx"
        "ysLf831/2UwZXizjU3jH6nVCd+vEWe2wmiSFH5Ao4OurHvZNkKuEf0umBTVPcN7eHl7/QPvyBUedP0d5x0s="
    ),
    "lz4.vti": (
        "eNptUk1vwjAMvfMrrFzRSLvCNiTKFApICNhgsA/tgkJrSrQ2RWlG6b9fskLHYYlixfaLn1+S3uMpTeCIKheZ9Inbcshjv9F7W0/H"
        "IkHQ5QF9Mkl5jEOuOflDOi2XwLbUuMlUhMonM6F1giMZCS4J7JGb6KY6/zqR2rslEGbpQWGeZwZ+1F+zz7YtGtRR0m8A9Go2eN9n"
        "puJJo9SGEDxw4NYsQ/ysRCxsvybgEVgdeChkbLvqgNO6B7dl6IZCYairbuHGtSfNqqZbcS0Ehgj/Udi0BWRC6t9mViFPuMp9EqHM"
        "hS7PCIOxaaYULy/XJbV7R+CJp/iHhl2mUm5ItkJyZfwXLmOcWxE3bce5+Pzkk3bHrYsDsCUzI7CmsGYeW+v7D8G4oIeP5vfxfkfj"
        "NZ3uus/UW9B00ezS5owOCpaz8YhFcbBlc8Y6SzZlq4fBGxt32Gd7UBQj/6KA1hLOsmmt+xwIMEmuXHrtG7S9xmpbv575RfT8jfqN"
        "HyspsmM="
    ),
    "legacy.vtk": (
        "eNodjtFKwzAYhRMQhP8pfvBKkLp2G15nbTeCbVKTVPCqFKxYHOtY08EeRBAEH0QQBj6IIPgaje0uztXH+c65wL19wai05bJeV3hf"
        "7dq62eDc82EETWe3nYUFF0w9QMQM07FBbVQemlzFUZFJLoyGiKex0FwKjTOcYgA6YyEXK5x48yE36HsBSMVXXKCPAU7hVCxGIwYz"
        "0CFLmNL4WG3a2h6wfW52FiGR8jbPCsMWSTywp7JbW+i3/Wv/2f+4M3fphGvdm/tyv+ScXJE7sifv5Ej+KNBrauiBftBvSGPDxiHg"
        "YilVyszwEycA/8bXTyM="
    ),
}
VALUES = (np.arange(24, dtype=np.int16) * 37 - 400).reshape(2, 3, 4)
ASCII_VTI = """<?xml version="1.0"?>
<VTKFile type="ImageData" version="0.1" byte_order="LittleEndian" header_type="UInt32">
  <ImageData WholeExtent="0 3 0 2 0 1" Origin="1 2 3" Spacing="0.5 0.7 1.2" Direction="0 -1 0 1 0 0 0 0 1">
  <Piece Extent="0 3 0 2 0 1">
    <PointData Scalars="density">
      <DataArray type="Int16" Name="density" format="ascii" RangeMin="-400" RangeMax="451">
        -400 -363 -326 -289 -252 -215
        -178 -141 -104 -67 -30 7
        44 81 118 155 192 229
        266 303 340 377 414 451
      </DataArray>
    </PointData>
    <CellData>
    </CellData>
  </Piece>
  </ImageData>
</VTKFile>"""


def _vtk_file(tmp_path, name: str):
    import base64
    import zlib

    path = tmp_path / name
    path.write_bytes(zlib.decompress(base64.b64decode("".join(VTK_FILES[name]))))
    return str(path)


def _voxel_centre_lps(scan, ijk):
    return np.diag([-1.0, -1.0, 1.0]) @ (scan.origin + scan.direction @ (scan.spacing * np.asarray(ijk, float)))


@pytest.mark.parametrize("name", ["ascii.vti", "binz.vti", "apprawz.vti", "app64.vti", "default.vti", "lzma.vti"])
def test_vti_is_read_as_vtk_reads_it(tmp_path, name):
    """A ParaView user saves a CT as .vti (File > Save Data) and runs ``rcq render ct.vti -o ct.png``.

    Before: ``rcq: error: Error while loading XML file "ct.vti": invalid version number "0.1"`` (Mitsuba took
    the file for a scene; VTK 9's version "1.0" files were read as a scene too). After: every encoding VTK
    9.7.2 writes (ascii, inline base64 with zlib and UInt64 headers, appended raw with zlib, appended
    base64, the writer's defaults, LZMA) gives the int16 values bit for bit and the voxel centres VTK's own
    reader gives (vtkImageData.GetPoint: index 1 at (1, 2.5, 3), 4 at (0.3, 2, 3), 12 at (1, 2, 4.2)), the
    direction included."""
    from rcq.io.readers import read_scan

    if name == "ascii.vti":
        (tmp_path / name).write_text(ASCII_VTI, encoding="utf-8")
        path = str(tmp_path / name)
    else:
        path = _vtk_file(tmp_path, name)
    scan = read_scan(path)
    assert scan.data.dtype == np.int16 and np.array_equal(scan.data, VALUES)
    for ijk, world in (((1, 0, 0), (1, 2.5, 3)), ((0, 1, 0), (0.3, 2, 3)), ((0, 0, 1), (1, 2, 4.2))):
        assert np.allclose(_voxel_centre_lps(scan, ijk), world, atol=1e-12), (ijk, _voxel_centre_lps(scan, ijk))


def test_vti_cell_data_sits_at_cell_centres(tmp_path):
    """Cell data (a value per cell, e.g. a segmentation resampled in ParaView): VTK's vtkCellCenters puts the
    first cell at (1.25, 2.35, 3.6); rcq's first voxel centre is there, with the float32 values."""
    from rcq.io.readers import read_scan

    scan = read_scan(_vtk_file(tmp_path, "cell.vti"))
    assert scan.data.shape == (2, 3, 4) and scan.data.dtype == np.float32
    assert np.allclose(scan.data, VALUES / np.float32(10), rtol=1e-6)
    assert np.allclose(_voxel_centre_lps(scan, (0, 0, 0)), (1.25, 2.35, 3.6), atol=1e-12)


def test_legacy_vtk_structured_points_are_read(tmp_path):
    """``rcq render ct.vtk`` on VTK's legacy structured points (vtkStructuredPointsWriter, binary, version 5.1).

    Before: ``rcq: error: scene file 'ct.vtk' is not valid XML: not well-formed (invalid token): line 1``.
    After: read by SimpleITK's VTK reader (ITK and Slicer read it so), the values and the placement the
    same as the .vti of the same volume less its direction, which the legacy format cannot hold."""
    from rcq.io.readers import read_scan

    scan = read_scan(_vtk_file(tmp_path, "legacy.vtk"))
    assert np.array_equal(scan.data, VALUES) and np.allclose(scan.spacing, (0.5, 0.7, 1.2))
    assert np.allclose(_voxel_centre_lps(scan, (1, 2, 1)), (1.5, 3.4, 4.2), atol=1e-12)


@pytest.mark.parametrize("text, said", [
    ("# vtk DataFile Version 3.0\ntri\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\n",
     "a legacy VTK file of DATASET POLYDATA, not STRUCTURED_POINTS"),
    ('<?xml version="1.0"?><VTKFile type="UnstructuredGrid" version="1.0"><UnstructuredGrid/></VTKFile>',
     "is VTK XML of type 'UnstructuredGrid', not image data"),
    (ASCII_VTI.replace('Name="density" format', 'Name="density" NumberOfComponents="3" format'),
     "its array 'density' has 3 components per voxel"),
    (ASCII_VTI.replace("414 451", "414"), "holds 23 values, its extent [0, 3, 0, 2, 0, 1] 24 points"),
    ("lz4", "is compressed with 'vtkFooDataCompressor', which rcq does not read"),  # review28: LZ4 is read
])
def test_vtk_files_rcq_cannot_render_are_named(tmp_path, text, said):
    """A mesh, an unstructured grid, a vector field, a truncated array and LZ4 compression: each refused in one
    line naming what the file is and what to do (before: 'not valid XML' or Mitsuba's 'invalid version
    number' for all of them)."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    if text == "lz4":  # a compressor VTK may add later
        path = _vtk_file(tmp_path, "lz4.vti")
        Path(path).write_bytes(Path(path).read_bytes().replace(b"vtkLZ4DataCompressor", b"vtkFooDataCompressor"))
    else:
        path = tmp_path / ("x.vtk" if text.startswith("#") else "x.vti")
        path.write_text(text, encoding="utf-8")
    with pytest.raises(SceneError) as e:
        read_scan(str(path))
    assert said in str(e.value), str(e.value)


def test_rcq_render_takes_a_vti(tmp_path, monkeypatch, capsys):
    """The command itself: ``rcq render ct.vti -o out.png`` renders (exit 0, a PNG) and ``rcq scene`` writes
    the scene, as for a .mha of the same volume (the same grid placement in the scene's XML). (Session 35: the
    commands in this process, ``rcq.cli.main``, not three ``python -m rcq`` processes.)"""
    from rcq import cli

    (tmp_path / "ct.vti").write_text(ASCII_VTI, encoding="utf-8")
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(VALUES)
    img.SetSpacing((0.5, 0.7, 1.2))
    img.SetOrigin((1.0, 2.0, 3.0))
    img.SetDirection((0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    sitk.WriteImage(img, str(tmp_path / "ct.mha"))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["render", "ct.vti", "-o", "out.png", "--res", "16"]) == 0, capsys.readouterr().err
    assert (tmp_path / "out.png").stat().st_size > 0
    xml = {}
    for ext in ("vti", "mha"):
        assert cli.main(["scene", f"ct.{ext}", "-o", f"{ext}/ct.xml"]) == 0, capsys.readouterr().err
        xml[ext] = re.search(r'<matrix value="[^"]*"', (tmp_path / ext / "ct.xml").read_text()).group(0)
    assert xml["vti"] == xml["mha"]


# 3D Slicer's CT-Bone (presets.xml of its VolumeRendering module) as Slicer saves it in a .vp file
CT_BONE_VP = """1
1
0.9
0.1
0.2
10
8 -3024 0 -16.4458 0 641.385 0.715686 3071 0.705882
4 0 1 2000 1
16 -3024 0 0 0 -16.4458 0.729412 0.254902 0.301961 641.385 0.905882 0.815686 0.552941 3071 1 1 1
"""
PV_PRESET = {"ColorSpace": "RGB", "Name": "bone-ish", "NanColor": [1, 1, 0],
             "Points": [-1000, 0, 0.5, 0, 300, 0.2, 0.5, 0, 1500, 0.8, 0.5, 0],
             "RGBPoints": [-1000, 0, 0, 0, 300, 0.9, 0.8, 0.6, 1500, 1, 1, 1]}


def _ct(tmp_path):
    import nibabel as nib

    a = np.full((16, 16, 16), -1000, np.int16)
    a[4:12, 4:12, 4:12] = 1200
    nib.save(nib.Nifti1Image(a, np.diag([0.5, 0.5, 0.5, 1.0])), str(tmp_path / "ct.nii.gz"))
    return a


def test_slicer_vp_file_is_a_preset(tmp_path):
    """A Slicer user brings the volume property Slicer saved (``CT-Bone.vp``): ``rcq render ct.nii.gz --preset
    CT-Bone.vp``.

    Before: ``rcq: error: 'preset' must be one of ct-angio, ... or a .json file (got 'CT-Bone.vp')`` (and
    ``./CT-Bone.vp``: ``is not valid JSON: Extra data``). After: read as Slicer reads it: the TF equals the
    bundled ct-bone's (taken from the same Slicer preset) point for point, Phong with Slicer's ambient 0.1,
    diffuse 0.9, specular 0.2, power 10, and the opacities per voxel, as Slicer's default (GPU) ray caster
    takes VTK's unit distance 1 in voxel coordinates: the scene ``rcq scene --preset CT-Bone.vp`` writes is
    the one ``--preset ct-bone`` writes, but for the preset's name in its comment."""
    from rcq import cli
    from rcq.scan import presets

    (tmp_path / "CT-Bone.vp").write_text(CT_BONE_VP, encoding="utf-8")
    p = presets.load(str(tmp_path / "CT-Bone.vp"))
    ours, _ = presets.resolve(presets.load("ct-bone"), np.zeros(1))
    theirs, _ = presets.resolve(p, np.zeros(1))
    assert np.array_equal(ours.points, theirs.points)
    assert p.shading == {"shading": "phong", "ambient": 0.1, "diffuse": 0.9, "specular": 0.2, "shininess": 10.0}
    assert p.unit_distance((0.5, 0.5, 0.5)) == 0.0
    _ct(tmp_path)
    body = {}
    for preset in ("CT-Bone.vp", "ct-bone"):  # (session 36: in process, two subprocesses before; 1.4 s cold)
        with pytest.MonkeyPatch.context() as mp:
            mp.chdir(tmp_path)
            assert cli.main(["scene", "ct.nii.gz", "--preset", preset, "-o", f"out-{preset}/ct.xml"]) == 0
        text = (tmp_path / f"out-{preset}" / "ct.xml").read_text()
        body[preset] = re.sub(r'value="(\d+)\.0"', r'value="\1"', text[text.index("<scene"):])  # 10.0 is 10
    assert body["CT-Bone.vp"] == body["ct-bone"]


def test_slicer_vp_steps_and_gradient_opacity(tmp_path):
    """A .vp with a step (a value repeated, as Slicer's editor makes one) and a gradient opacity that is not
    constant: the step is kept (nudged up by one float32 ulp, as Slicer nudges it) and the gradient opacity
    is left out with a warning that says so (before: not read at all)."""
    from rcq.scan import presets

    text = CT_BONE_VP.replace("8 -3024 0 -16.4458 0 641.385 0.715686 3071 0.705882",
                              "8 -3024 0 200 0 200 0.5 3071 0.5").replace("4 0 1 2000 1", "4 0 0 100 1")
    (tmp_path / "step.vp").write_text(text, encoding="utf-8")
    with pytest.warns(UserWarning, match="gradient opacity .* is left out"):
        p = presets.load(str(tmp_path / "step.vp"))
    tf, _ = presets.resolve(p, np.zeros(1))
    _, a = tf.eval_ref(np.array([199.0, 201.0]))
    assert a[0] == 0.0 and a[1] == 0.5


def test_slicer_vp_json_unit_distance(tmp_path):
    """Slicer 5's JSON volume property (``.vp.json``): its scalarOpacityUnitDistance (2.5 here) is in voxels,
    as Slicer's GPU ray caster reads it: 1.25 mm on a scan of 0.5 mm smallest spacing; a point with a
    sharpness outside [0, 1] is refused, naming it (review28: a curved segment is read)."""
    import json

    from rcq.errors import OptionError
    from rcq.scan import presets

    def pts(rows, key):
        return {"points": [{"x": r[0], key: (r[1:] if key == "color" else r[1]), "midpoint": 0.5, "sharpness": 0.0}
                           for r in rows]}

    obj = {"@schema": "volume-property-schema-v1.0.0.json#", "volumeProperties": [{
        "effectiveRange": [-1000, 2000], "interpolationType": "linear", "components": [{
            "shade": True, "lighting": {"ambient": 0.3, "diffuse": 0.6, "specular": 0.1, "specularPower": 20},
            "scalarOpacityUnitDistance": 2.5,
            "rgbTransferFunction": pts([[-1000, 0, 0, 0], [2000, 1, 1, 1]], "color"),
            "scalarOpacity": pts([[-1000, 0], [2000, 0.4]], "y"),
            "gradientOpacity": pts([[0, 1], [255, 1]], "y")}]}]}
    (tmp_path / "v.vp.json").write_text(json.dumps(obj), encoding="utf-8")
    p = presets.load(str(tmp_path / "v.vp.json"))
    assert p.unit_distance((0.5, 0.7, 1.2)) == 1.25 and p.shading["shininess"] == 20.0
    tf, _ = presets.resolve(p, np.zeros(1))
    assert np.allclose(tf.points[:, 4], [0.0, 0.4])
    obj["volumeProperties"][0]["components"][0]["scalarOpacity"]["points"][1]["sharpness"] = 1.5
    (tmp_path / "v.vp.json").write_text(json.dumps(obj), encoding="utf-8")
    with pytest.raises(OptionError, match="scalar opacity point 2 .* sharpness 1.5"):  # review28: 0.5 is read
        presets.load(str(tmp_path / "v.vp.json"))


def test_paraview_preset_file(tmp_path):
    """A ParaView user exports a preset (Choose Preset > Export: a JSON list) and passes it as --preset.

    Before: ``rcq: error: pv.json: a preset must be a JSON object``. After: RGBPoints and Points become the TF
    (opacity 0.2 at 300, colour (0.9, 0.8, 0.6)), and ``rcq render`` renders with it."""
    import json

    from rcq import cli
    from rcq.scan import presets

    (tmp_path / "pv.json").write_text(json.dumps([PV_PRESET]), encoding="utf-8")
    tf, _ = presets.resolve(presets.load(str(tmp_path / "pv.json")), np.zeros(1))
    rgb, a = tf.eval_ref(np.array([300.0, 900.0]))
    assert np.allclose(rgb[0], [0.9, 0.8, 0.6]) and np.allclose(a, [0.2, 0.5])
    _ct(tmp_path)
    with pytest.MonkeyPatch.context() as mp:  # (session 36: in process, a subprocess before; 1.4 s cold)
        mp.chdir(tmp_path)
        assert cli.main(["render", "ct.nii.gz", "--preset", "pv.json", "-o", "x.png", "--res", "16"]) == 0
    assert (tmp_path / "x.png").stat().st_size > 0


@pytest.mark.parametrize("change, said", [
    ({"ColorSpace": "XYZ"}, "colour space 'XYZ': rcq reads"),  # review28, review34: VTK's spaces are read
    ({"IndexedColors": [1, 0, 0]}, "is categorical (IndexedColors"),
    ({"Points": [-1000, 0, 0.5, 1.4, 1500, 1, 0.5, 0]}, "opacity point 1 (x = -1000) has sharpness 1.4"),
    ("two", "holds 2 ParaView preset elements ('bone-ish', 'other'); name the one"),  # review34: or #NAME
])
def test_paraview_presets_rcq_cannot_render_as_meant_are_refused(tmp_path, change, said):
    """What ParaView means but rcq would draw otherwise is refused, naming it and what to do (before: every
    one 'a preset must be a JSON object')."""
    import json

    from rcq.errors import OptionError
    from rcq.scan import presets

    obj = [PV_PRESET, {**PV_PRESET, "Name": "other"}] if change == "two" else \
        [{k: v for k, v in {**PV_PRESET, **change}.items() if v is not None}]
    (tmp_path / "pv.json").write_text(json.dumps(obj), encoding="utf-8")
    with pytest.raises(OptionError) as e:
        presets.load(str(tmp_path / "pv.json"))
    assert said in str(e.value), str(e.value)


def test_scene_tf_names_a_paraview_or_slicer_file(tmp_path):
    """``tf="pv.json"`` (or a .vp) in a scene: refused with the way to use it (rcq scene --preset), not
    'must be an object with a type'."""
    import json

    from rcq.optics import transfer

    (tmp_path / "pv.json").write_text(json.dumps([PV_PRESET]), encoding="utf-8")
    (tmp_path / "CT-Bone.vp").write_text(CT_BONE_VP, encoding="utf-8")
    for name in ("pv.json", "CT-Bone.vp"):
        with pytest.raises(OptionError, match="rcq scene SCAN --preset FILE"):
            transfer.load(str(tmp_path / name))


def test_slicer_sample_distance_is_samples_per_voxel(tmp_path):
    """The README's mapping for a Slicer user: Slicer's "Normal" quality samples at the smallest spacing over
    its oversampling factor 2 (vtkMRMLVolumeRenderingDisplayNode::GetSampleDistance), and rcq's h is that
    smallest spacing, so ``--samples-per-voxel 2`` steps 0.25 mm on a (0.5, 0.7, 1.2) mm scan, as Slicer
    does (the mean spacing, 0.8 mm, would give 0.4)."""
    from rcq.io.readers import read_scan
    from rcq.volume.grid import Grid

    (tmp_path / "ct.vti").write_text(ASCII_VTI, encoding="utf-8")
    scan = read_scan(str(tmp_path / "ct.vti"))
    grid = Grid(data=scan.data.astype(np.float32), to_local=np.linalg.inv(scan.to_world))
    assert abs(grid.voxel_length / 2.0 - 0.25) < 1e-12


@pytest.mark.parametrize("name, text, said", [
    ("m.vtu", '<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0"><UnstructuredGrid/></VTKFile>',
     "is VTK XML data of type 'UnstructuredGrid', not a Mitsuba scene: rcq renders"),
    ("p.pvti", '<?xml version="1.0"?>\n<VTKFile type="PImageData" version="1.0"><PImageData/></VTKFile>',
     "is a parallel image (.pvti) that names no piece files"),  # review28: a .pvti is read
    ("p.xml", '<?xml version="1.0"?>\n<VTKFile type="PImageData" version="1.0"><PImageData/></VTKFile>',
     "of type 'PImageData', not a Mitsuba scene: name it .pvti"),
    ("ct.xml", ASCII_VTI, "of type 'ImageData', not a Mitsuba scene: name it .vti"),
])
def test_other_vtk_xml_files_are_named(tmp_path, name, text, said, monkeypatch, capsys):
    """``rcq render mesh.vtu`` (or a .pvti, or a .vti saved under another name).

    Before: ``rcq: error: Error while loading XML file "m.vtu": invalid version number "1.0"`` (Mitsuba's
    parser on VTK's version attribute). After: one line naming what the file is and what to do (exit 2).
    (Session 35: the command in this process, ``rcq.cli.main``, not ``python -m rcq``: 1 to 1.6 s a case of
    interpreter and Mitsuba start before; an error's exit status through the interpreter is
    tests/test_cli_errors.py's.)"""
    from rcq import cli

    (tmp_path / name).write_text(text, encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["render", name, "-o", "x.png"]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1, err


def test_vti_negative_spacing_is_a_flipped_axis(tmp_path):
    """VTK allows a negative spacing (an axis that runs backwards). A .vti with Spacing "-0.5 0.7 1.2" and an
    identity direction: VTK's GetPoint(1) is (0.5, 2, 3), GetPoint(13) (0.5, 2, 4.2).

    Before (the first .vti reader): ``voxel spacing must be positive (got [-0.5, 0.7, 1.2])``. After: the sign
    goes into the direction, and the voxel centres are VTK's."""
    from rcq.io.readers import read_scan

    text = ASCII_VTI.replace('Spacing="0.5 0.7 1.2" Direction="0 -1 0 1 0 0 0 0 1"', 'Spacing="-0.5 0.7 1.2"')
    (tmp_path / "neg.vti").write_text(text, encoding="utf-8")
    scan = read_scan(str(tmp_path / "neg.vti"))
    assert np.allclose(scan.spacing, (0.5, 0.7, 1.2))
    assert np.allclose(_voxel_centre_lps(scan, (1, 0, 0)), (0.5, 2.0, 3.0), atol=1e-12)
    assert np.allclose(_voxel_centre_lps(scan, (1, 0, 1)), (0.5, 2.0, 4.2), atol=1e-12)


def test_legacy_vtk_cell_data_is_not_misread(tmp_path):
    """A legacy .vtk of structured points whose values are CELL_DATA (5x4x3 points, 24 cells).

    Before: read by ITK as 60 point values, the 24 values followed by 36 copies of the last (23.0), silently.
    After: refused, naming the cell data and the two ways on (.vti, where cell data is read at the cells'
    centres, or ParaView's Cell Data to Point Data); the point-data file and a negative spacing still load."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    vals = " ".join(str(i) for i in range(24))
    head = "# vtk DataFile Version 3.0\nx\nASCII\nDATASET STRUCTURED_POINTS\n"
    (tmp_path / "cell.vtk").write_text(head + "DIMENSIONS 5 4 3\nSPACING 0.5 0.7 1.2\nORIGIN 1 2 3\nCELL_DATA 24\n"
                                       f"SCALARS s float 1\nLOOKUP_TABLE default\n{vals}\n", encoding="utf-8")
    with pytest.raises(SceneError, match="holds CELL_DATA"):
        read_scan(str(tmp_path / "cell.vtk"))
    (tmp_path / "neg.vtk").write_text(head + "DIMENSIONS 4 3 2\nSPACING -0.5 0.7 1.2\nORIGIN 1 2 3\nPOINT_DATA 24\n"
                                      f"SCALARS s float 1\nLOOKUP_TABLE default\n{vals}\n", encoding="utf-8")
    scan = read_scan(str(tmp_path / "neg.vtk"))
    assert np.array_equal(scan.data.ravel(), np.arange(24))
    assert np.allclose(_voxel_centre_lps(scan, (1, 0, 0)), (0.5, 2.0, 3.0), atol=1e-12)


def test_vti_without_active_scalars_passes_over_masks(tmp_path):
    """A .vti whose point data names no active scalars and lists ParaView's vtkValidPointMask first (as a
    Resample To Image output saved after its arrays were edited).

    Before (the first .vti reader): the mask was read, a volume of 1s, silently. After: the data array, and
    with a second data array beside it a warning naming the one read and the others."""
    from rcq.io.readers import read_scan

    mask = '<DataArray type="Int8" Name="vtkValidPointMask" format="ascii">' + " 1" * 24 + "</DataArray>\n"
    text = ASCII_VTI.replace('<PointData Scalars="density">', "<PointData>\n" + mask)
    (tmp_path / "a.vti").write_text(text, encoding="utf-8")
    assert np.array_equal(read_scan(str(tmp_path / "a.vti")).data, VALUES)
    other = '<DataArray type="Float32" Name="speed" format="ascii">' + " 0" * 24 + "</DataArray>\n"
    (tmp_path / "b.vti").write_text(text.replace("    </PointData>", other + "    </PointData>"), encoding="utf-8")
    with pytest.warns(UserWarning, match="read its first array, 'density', of 'density', 'speed'"):
        assert np.array_equal(read_scan(str(tmp_path / "b.vti")).data, VALUES)


SLICER_PRESETS_XML = """<?xml version="1.0" encoding="UTF-8"?>
<MRML>
  <VolumeProperty name="CT-AAA" interpolation="1" shade="1" diffuse="0.9" ambient="0.1" specular="0.2"
    specularPower="10" scalarOpacity="12 -3024 0 143.556 0 166.222 0.686275 214.389 0.696078 419.736 0.833333 3071
    0.803922" gradientOpacity="4 0 1 255 1" colorTransfer="24 -3024 0 0 0 143.556 0.615686 0.356863 0.184314 166.222
    0.882353 0.603922 0.290196 214.389 1 1 1 419.736 1 0.937033 0.954531 3071 0.827451 0.658824 1"/>
  <VolumeProperty name="CT-Bone" interpolation="1" shade="1" diffuse="0.9" ambient="0.1" specular="0.2"
    specularPower="10" scalarOpacity="8 -3024 0 -16.4458 0 641.385 0.715686 3071 0.705882"
    gradientOpacity="4 0 1 255 1" colorTransfer="16 -3024 0 0 0 -16.4458 0.729412 0.254902 0.301961 641.385 0.905882
    0.815686 0.552941 3071 1 1 1"/>
</MRML>
"""
PV_XML = """<ColorMaps>
<ColorMap name="ramp" space="RGB">
<Point x="-1000" o="0" r="0" g="0" b="0"/>
<Point x="300" o="0.2" r="0.9" g="0.8" b="0.6"/>
<Point x="1500" o="0.8" r="1" g="1" b="1"/>
<NaN r="1" g="1" b="0"/>
</ColorMap>
</ColorMaps>
"""


def test_slicer_presets_xml_and_mrml_volume_property(tmp_path):
    """Slicer's presets.xml (or a .mrml scene: the same VolumeProperty elements) as --preset, one chosen by
    ``FILE#NAME``.

    Before: ``'preset' must be one of ct-angio, ... or a .json file (got 'presets.xml#CT-Bone')``. After:
    CT-Bone from the XML equals the bundled ct-bone point for point; a file of two without a name, or a name
    it lacks, is refused listing the names it holds."""
    from rcq.errors import OptionError
    from rcq.scan import presets

    (tmp_path / "presets.xml").write_text(SLICER_PRESETS_XML, encoding="utf-8")
    (tmp_path / "scene.mrml").write_text(SLICER_PRESETS_XML, encoding="utf-8")
    ours, _ = presets.resolve(presets.load("ct-bone"), np.zeros(1))
    for f in ("presets.xml", "scene.mrml"):
        p = presets.load(str(tmp_path / f) + "#CT-Bone")
        assert np.array_equal(presets.resolve(p, np.zeros(1))[0].points, ours.points)
        assert p.name == "CT-Bone" and p.unit_distance((0.5, 0.5, 0.5)) == 0.0 and p.shading["shininess"] == 10.0
    with pytest.raises(OptionError, match=r"holds 2 Slicer VolumeProperty elements \('CT-AAA', 'CT-Bone'\)"):
        presets.load(str(tmp_path / "presets.xml"))
    with pytest.raises(OptionError, match="no Slicer VolumeProperty named 'Nope'; it holds 'CT-AAA', 'CT-Bone'"):
        presets.load(str(tmp_path / "presets.xml") + "#Nope")


def test_paraview_xml_colour_map(tmp_path):
    """ParaView's XML colour maps (``<ColorMap name space><Point x o r g b/>``): read as its JSON presets are
    (opacity 0.2 and colour (0.9, 0.8, 0.6) at 300); a Diverging one is refused, as in JSON (before: 'not valid
    JSON')."""
    from rcq.errors import OptionError
    from rcq.scan import presets

    (tmp_path / "maps.xml").write_text(PV_XML, encoding="utf-8")
    tf, _ = presets.resolve(presets.load(str(tmp_path / "maps.xml")), np.zeros(1))
    rgb, a = tf.eval_ref(np.array([300.0]))
    assert np.allclose(rgb[0], [0.9, 0.8, 0.6]) and np.allclose(a, [0.2])
    (tmp_path / "div.xml").write_text(PV_XML.replace('space="RGB"', 'space="XYZ"'), encoding="utf-8")
    with pytest.raises(OptionError, match="colour space 'XYZ'"):  # review28, review34: VTK's spaces are read
        presets.load(str(tmp_path / "div.xml"))


def test_preset_help_names_the_foreign_files(tmp_path):
    """``rcq render --help``: --preset names the Slicer and ParaView files it reads (before: '... or a preset
    or TF .json file' only)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "rcq", "render", "--help"], cwd=tmp_path, capture_output=True,
                       text=True)
    text = " ".join(r.stdout.split())
    assert r.returncode == 0 and "3D Slicer .vp, .vp.json, presets.xml or .mrml" in text, text


@pytest.mark.parametrize("name, text", [
    ("pv.json", '[{"ColorSpace": "RGB", "RGBPoints": "abc", "Points": [0, 0, 0.5, 0]}]'),
    ("pv.json", '[{"ColorSpace": "RGB", "RGBPoints": [0, 0, 0, 0], "Points": {"a": 1}}]'),
    ("v.vp.json", '{"volumeProperties": [{"components": "x"}]}'),
    ("v.vp.json", '{"volumeProperties": [{"components": [{"scalarOpacity": {"points": [{"x": "a"}]}, '
                  '"rgbTransferFunction": {"points": [{"x": 0}]}}]}]}'),
])
def test_foreign_files_of_wrong_types_are_one_line(tmp_path, name, text):
    """A ParaView or Slicer file with a field of another type (a string for RGBPoints, a dict for Points, a
    string for components, a string x): one OptionError naming the file (before this fix: ValueError,
    TypeError and AttributeError tracebacks, found by feeding such files)."""
    from rcq.errors import OptionError
    from rcq.scan import presets

    (tmp_path / name).write_text(text, encoding="utf-8")
    with pytest.raises(OptionError, match="is not a Slicer or ParaView transfer function rcq can read"):
        presets.load(str(tmp_path / name))


def test_damaged_vti_attributes_are_one_line(tmp_path):
    """A .vti whose Origin is not numbers (a damaged file): one SceneError (before this fix: a ValueError
    traceback, found by damaging VTK's files at random: 1 of 540; after, 1500 damaged files gave a
    SceneError or a volume)."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    (tmp_path / "d.vti").write_text(ASCII_VTI.replace('Origin="1 2 3"', 'Origin="1 HDj 3"'), encoding="utf-8")
    with pytest.raises(SceneError, match="could not be read .* the file is damaged"):
        read_scan(str(tmp_path / "d.vti"))


def test_vtk_midpoints_become_knees(tmp_path):
    """VTK's midpoint on a segment of sharpness 0 (ParaView's and Slicer's opacity editors set it by dragging):
    the halfway value at that fraction of the segment. ParaView Points (-1000, 0, mid 0.3), (300, 0.2, mid
    0.8), (1500, 0.8): VTK 9.7.2's vtkPiecewiseFunction.GetValue at -700, 200 and 1200 gives 0.051282,
    0.189011 and 0.55; rcq's TF gives the same (before this fix: refused, 'has midpoint 0.3')."""
    import json

    from rcq.scan import presets

    pv = {**PV_PRESET, "Points": [-1000, 0, 0.3, 0, 300, 0.2, 0.8, 0, 1500, 0.8, 0.5, 0]}
    (tmp_path / "pv.json").write_text(json.dumps([pv]), encoding="utf-8")
    tf, _ = presets.resolve(presets.load(str(tmp_path / "pv.json")), np.zeros(1))
    xs = np.linspace(-1100, 1600, 28)
    _, a = tf.eval_ref(xs[[3, 13, 24]])
    assert np.allclose(a, [0.051282, 0.189011, 0.55], atol=1e-6), a
