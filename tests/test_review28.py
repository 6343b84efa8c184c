"""Review 28: users coming from ParaView, VTK and 3D Slicer with their transfer-function presets and files."""

from __future__ import annotations

import json

import numpy as np
import pytest

#: ParaView's "Cool to Warm" (its default colour map: Moreland's diverging, in its Diverging colour space)
COOL_TO_WARM = [0, 0.23137254902, 0.298039215686, 0.752941176471, 0.5, 0.865, 0.865, 0.865,
                1, 0.705882352941, 0.0156862745098, 0.149019607843]
OPACITY = [0, 0, 0.5, 0, 1, 1, 0.5, 0]


def _pv(tmp_path, **preset):
    from rcq.scan import presets

    obj = {"Name": "p", "ColorSpace": "RGB", "RGBPoints": COOL_TO_WARM, "Points": OPACITY, **preset}
    (tmp_path / "pv.json").write_text(json.dumps([obj]), encoding="utf-8")
    tf, _ = presets.resolve(presets.load(str(tmp_path / "pv.json")), np.zeros(1))
    return tf


def _vtk_color(space: str, rgb_points, xs, wrap: int = 0, log: bool = False):
    """VTK's colours, set as ParaView applies a preset (HSVWrap 0 unless the preset says 1)."""
    vtk = pytest.importorskip("vtk")
    c = vtk.vtkColorTransferFunction()
    getattr(c, "SetColorSpaceTo" + space)()
    c.SetHSVWrap(wrap)
    if log:
        c.SetScaleToLog10()
    rows = np.asarray(rgb_points, float).reshape(-1, 4)
    for r in rows:
        c.AddRGBPoint(*r)
    return np.array([c.GetColor(float(x)) for x in xs])


@pytest.mark.parametrize("space, rgb_points, x, want", [
    # Diverging between two saturated ends: white (Msh's M = 88, L* = 88) halfway: the middle of Cool to Warm
    ("Diverging", [0, 0.23137254902, 0.298039215686, 0.752941176471, 1, 0.705882352941, 0.0156862745098,
                   0.149019607843], 0.5, [0.865395, 0.865410, 0.865396]),
    # HSV red (h 0) to blue (h 2/3) through h 1/3: green, not RGB's (0.5, 0, 0.5) (ParaView: HSVWrap 0)
    ("HSV", [0, 1, 0, 0, 1, 0, 0, 1], 0.5, [0.0, 1.0, 0.0]),
    # Lab black to white: L* 50, Y = (66/116)^3, through VTK's XYZ matrix and sRGB's curve: 0.4663, not 0.5
    ("Lab", [0, 0, 0, 0, 1, 1, 1, 1], 0.5, [0.466330, 0.466338, 0.466330]),
])
def test_paraview_colour_spaces_are_interpolated_as_vtk_does(tmp_path, space, rgb_points, x, want):
    """A ParaView user exports a colour map in its Diverging (Cool to Warm, ParaView's default), HSV or Lab
    colour space and passes it as ``--preset pv.json``.

    Before: refused ('interpolates its colours in 'Diverging'; rcq interpolates in RGB'). After: the colours
    are VTK's: the values here derived by hand from vtkMath's formulas (Diverging's white of L* 88 = 0.8654,
    HSV's green, Lab's L* 50 grey 0.4663); RGB interpolation would give (0.468, 0.157, 0.451), (0.5, 0, 0.5)
    and 0.5."""
    tf = _pv(tmp_path, ColorSpace=space, RGBPoints=rgb_points)
    rgb, _ = tf.eval_ref(np.array([x]))
    assert np.allclose(rgb[0], want, atol=2e-3), rgb[0]


@pytest.mark.parametrize("space", ["Diverging", "HSV", "Lab", "Prolab", "Step"])
def test_paraview_colour_spaces_match_vtk_everywhere(tmp_path, space):
    """The TF rcq builds from a ParaView preset in each colour space against VTK 9's vtkColorTransferFunction
    on 20001 values across (and beyond) its range: within rcq.scan.vtkcurves.TOLERANCE (1/510, half an 8-bit
    step) everywhere (measured: 0.00185 for Cool to Warm with 35 points; 0.00195 at most over 36 random maps
    of 4 nodes in these spaces, 22 to 94 points). Before: refused."""
    from rcq.scan import vtkcurves

    pts = COOL_TO_WARM if space == "Diverging" else [-100, 0.1, 0.2, 0.9, 20, 0.9, 0.8, 0.1, 30, 0.2, 0.9, 0.3,
                                                     100, 1.0, 0.0, 0.5]
    tf = _pv(tmp_path, ColorSpace=space, RGBPoints=pts)
    lo, hi = pts[0], pts[-4]
    xs = np.linspace(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), 20001)
    ref = _vtk_color(space, pts, xs)
    rgb, _ = tf.eval_ref(xs)
    err = np.abs(rgb - ref).max()
    assert err <= vtkcurves.TOLERANCE + 1e-6, err
    assert len(tf.points) <= 200


def test_unknown_colour_space_is_refused_naming_those_read(tmp_path):
    """A colour space VTK does not have is refused naming the ones read (Lab/CIEDE2000 is read since review34,
    tests/test_review34.py)."""
    from rcq.errors import OptionError

    with pytest.raises(OptionError, match="colour space 'XYZ': rcq reads 'RGB', 'HSV'.*'Lab/CIEDE2000'"):
        _pv(tmp_path, ColorSpace="XYZ")


def _hermite(s, mid, sharp, y1=0.0, y2=1.0):
    """vtkPiecewiseFunction's curve (its GetValue, VTK 9) written out for one value s in [0, 1]."""
    s = 0.5 * s / mid if s < mid else 0.5 + 0.5 * (s - mid) / (1 - mid)
    e = 1 + 10 * sharp
    s = 0.5 * (2 * s) ** e if s < 0.5 else (1 - 0.5 * (2 * (1 - s)) ** e if s > 0.5 else s)
    h1, h2, h34 = 2 * s**3 - 3 * s**2 + 1, -2 * s**3 + 3 * s**2, 2 * s**3 - 3 * s**2 + s
    return h1 * y1 + h2 * y2 + h34 * (1 - sharp) * (y2 - y1)


@pytest.mark.parametrize("mid, sharp", [(0.5, 0.5), (0.3, 0.2), (0.8, 0.9), (0.5, 1.0)])
def test_opacity_sharpness_and_midpoint_follow_vtk(tmp_path, mid, sharp):
    """ParaView's opacity editor (and Slicer's) curves a segment by its sharpness: Points [0, 0, mid, sharp,
    1, 1, 0.5, 0]. Before: refused ('a sharpness other than 0 (VTK's curved segments) it cannot follow').
    After: the opacity at 0.1, 0.25, ..., 0.9 is VTK's Hermite curve written out by hand (``_hermite``), within
    the tolerance; e.g. mid 0.5, sharpness 0.5 at 0.25: 0.0043 (linear: 0.25)."""
    from rcq.scan import vtkcurves

    tf = _pv(tmp_path, RGBPoints=[0, 1, 1, 1, 1, 1, 1, 1], Points=[0, 0, mid, sharp, 1, 1, 0.5, 0])
    xs = np.array([0.1, 0.25, 0.4, 0.6, 0.75, 0.9])
    _, a = tf.eval_ref(xs)
    want = np.array([_hermite(x, mid, sharp) for x in xs])
    assert np.abs(a - want).max() <= vtkcurves.TOLERANCE + 1e-6, (a, want)
    if (mid, sharp) == (0.5, 0.5):
        assert abs(a[1] - 0.0043) < 1e-3 and abs(a[1] - 0.25) > 0.2


def test_opacity_curves_match_vtk_piecewise_function(tmp_path):
    """Random ParaView opacity curves (6 nodes, midpoints 0.01 to 0.99, sharpness 0 to 1) against VTK 9's
    vtkPiecewiseFunction.GetValue on 20001 values: within TOLERANCE everywhere (measured: 0.00196 at most over
    10 random curves, 16 to 84 points; before: refused)."""
    vtk = pytest.importorskip("vtk")
    from rcq.scan import vtkcurves

    rng = np.random.default_rng(28)
    for _ in range(4):
        x = np.sort(rng.uniform(-1000, 1000, 6))
        nodes = np.column_stack([x, rng.uniform(0, 1, 6), rng.uniform(0.01, 0.99, 6),
                                 rng.choice([0, 0.1, 0.5, 0.9, 0.995, 1.0], 6)])
        tf = _pv(tmp_path, RGBPoints=[-1000, 1, 1, 1, 1000, 1, 1, 1], Points=nodes.ravel().tolist())
        p = vtk.vtkPiecewiseFunction()
        for n in nodes:
            p.AddPoint(*n)
        xs = np.linspace(-1100, 1100, 20001)
        _, a = tf.eval_ref(xs)
        ref = np.array([p.GetValue(float(v)) for v in xs])
        assert np.abs(a - ref).max() <= vtkcurves.TOLERANCE + 1e-6


def test_out_of_range_midpoint_or_sharpness_is_refused(tmp_path):
    """A midpoint or sharpness outside [0, 1] (VTK refuses the node: 'Midpoint outside range'): named."""
    from rcq.errors import OptionError

    with pytest.raises(OptionError, match="opacity point 1 .* sharpness 1.5; VTK's sharpness lies in"):
        _pv(tmp_path, Points=[0, 0, 0.5, 1.5, 1, 1, 0.5, 0])


def _ct(tmp_path):
    import nibabel as nib

    a = np.full((16, 16, 16), -1000, np.int16)
    a[4:12, 4:12, 4:12] = 1200
    nib.save(nib.Nifti1Image(a, np.diag([0.5, 0.5, 0.5, 1.0])), str(tmp_path / "ct.nii.gz"))
    return a


def test_preset_rescaled_to_the_data_range(tmp_path, monkeypatch, capsys):
    """A ParaView preset saved normalised (0 to 1, as ParaView's own presets are) rendered on a CT of -1000 to
    1200: ``--preset pv.json@data`` (ParaView's "Rescale to data range"), ``pv.json@-500,500`` (its "Rescale to
    custom range").

    Before: ``'preset' must be one of ... (got 'pv.json@data')``, and the file alone puts the whole map in
    [0, 1] (every voxel beyond it: air and bone both fully opaque, bone and air the same red). After: the
    colour map spans the data: Cool to Warm's blue at -1000, its grey (0.865) at 100, its red at 1200, the
    opacity 0.5 at 100; @-500,500: grey at 0. Without the suffix the preset is as before (its values as they
    are)."""
    from rcq.scan import presets

    data = _ct(tmp_path)
    obj = {"Name": "c2w", "ColorSpace": "Diverging", "RGBPoints": COOL_TO_WARM, "Points": OPACITY}
    (tmp_path / "pv.json").write_text(json.dumps([obj]), encoding="utf-8")
    path = str(tmp_path / "pv.json")
    tf, _ = presets.resolve(presets.load(path + "@data", data), data)
    rgb, a = tf.eval_ref(np.array([-1000.0, 100.0, 1200.0]))
    assert np.allclose(rgb[0], COOL_TO_WARM[1:4]) and np.allclose(rgb[2], COOL_TO_WARM[9:12])
    assert np.allclose(rgb[1], 0.865, atol=2e-3) and np.allclose(a, [0, 0.5, 1])
    tf, _ = presets.resolve(presets.load(path + "@-500,500", data), data)
    rgb, a = tf.eval_ref(np.array([0.0]))
    assert np.allclose(rgb[0], 0.865, atol=2e-3) and np.allclose(a, 0.5)
    tf, _ = presets.resolve(presets.load(path, data), data)  # default unchanged
    assert tf.points[0, 0] == 0.0 and tf.points[-1, 0] == 1.0
    from rcq import cli

    monkeypatch.chdir(tmp_path)  # (session 36: the command in this process, not `python -m rcq`)
    assert cli.main(["scene", "ct.nii.gz", "--preset", "pv.json@data", "-o", "out/ct.xml"]) == 0, \
        capsys.readouterr().err
    assert "rescaled to [-1000, 1200]" in (tmp_path / "out" / "ct.xml").read_text()


@pytest.mark.parametrize("suffix, said", [
    ("@1,abc", "the suffix must be '@data' or '@LO,HI' with numbers"),
    ("@5,1", r"must be finite lo < hi \(got 5, 1\)"),
])
def test_preset_rescale_bad_ranges_are_named(tmp_path, suffix, said):
    from rcq.errors import OptionError
    from rcq.scan import presets

    (tmp_path / "pv.json").write_text(json.dumps([{"Name": "p", "RGBPoints": COOL_TO_WARM, "Points": OPACITY}]),
                                      encoding="utf-8")
    with pytest.raises(OptionError, match=said):
        presets.load(str(tmp_path / "pv.json") + suffix, np.zeros(4))
    with pytest.raises(OptionError, match="percentile units"):
        presets.load("mr-generic@data", np.arange(8.0))


def test_lz4_compressed_vti_is_read(tmp_path):
    """A ParaView user saves a scan with LZ4 compression (Save Data > Compressor Type: LZ4; VTK's
    vtkLZ4DataCompressor), the fastest of ParaView's compressors, and runs ``rcq render ct.vti``.

    Before: ``scan ... is compressed with 'vtkLZ4DataCompressor', which rcq does not read``. After: the file VTK
    9.7.2 wrote (test_review21's lz4.vti) gives the int16 values bit for bit, as its zlib and LZMA twins do;
    a damaged LZ4 block is one SceneError, not an lz4 traceback."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.test_review21 import VALUES, _vtk_file

    path = _vtk_file(tmp_path, "lz4.vti")
    scan = read_scan(path)
    assert scan.data.dtype == np.int16 and np.array_equal(scan.data, VALUES)
    text = open(path, encoding="ascii").read()
    assert "==8CFw/pX+" in text  # the one block after its base64 header: its first bytes made 0xff
    (tmp_path / "bad.vti").write_text(text.replace("==8CFw/pX+", "==////////"), encoding="ascii")
    with pytest.raises(SceneError, match="could not be decoded .*LZ4"):
        read_scan(str(tmp_path / "bad.vti"))


def test_vti_refusals_do_not_say_the_file_is_damaged(tmp_path):
    """A ParaView user saves a vector field (3 components) as .vti, or a file with a compressor rcq does not
    know, and gets the reader's refusal.

    Before: every such refusal came wrapped as ``scan 'x.vti': its VTK XML could not be read (scan 'x.vti': its
    array 'density' has 3 components per voxel; ...): the file is damaged`` (SceneError is a ValueError, which
    the reader's catch for bad attributes took in): a sound file called damaged. After: the refusal alone."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.test_review21 import ASCII_VTI

    texts = [ASCII_VTI.replace('Name="density" format', 'Name="density" NumberOfComponents="3" format'),
             ASCII_VTI.replace('<VTKFile type="ImageData"', '<VTKFile compressor="vtkFooDataCompressor" '
                               'type="ImageData"')]
    for text, said in zip(texts, ("has 3 components per voxel", "is compressed with 'vtkFooDataCompressor'"),
                          strict=True):
        assert text != ASCII_VTI
        (tmp_path / "x.vti").write_text(text, encoding="utf-8")
        with pytest.raises(SceneError) as e:
            read_scan(str(tmp_path / "x.vti"))
        assert said in str(e.value) and "damaged" not in str(e.value), str(e.value)


def _piece_vti(extent, values) -> str:
    e = " ".join(map(str, extent))
    return (f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian">\n'
            f'<ImageData WholeExtent="{e}" Origin="1 2 3" Spacing="0.5 0.7 1.2" Direction="0 -1 0 1 0 0 0 0 1">\n'
            f'<Piece Extent="{e}"><PointData Scalars="density">\n'
            f'<DataArray type="Int16" Name="density" format="ascii">{" ".join(map(str, values))}</DataArray>\n'
            '</PointData></Piece></ImageData></VTKFile>\n')


def _pvti(tmp_path, pieces, whole="0 2 0 1 0 3"):
    refs = "".join(f'<Piece Extent="{" ".join(map(str, e))}" Source="ct_{i}.vti"/>\n' for i, (e, _) in
                   enumerate(pieces))
    (tmp_path / "ct.pvti").write_text(
        '<?xml version="1.0"?>\n<VTKFile type="PImageData" version="1.0" byte_order="LittleEndian">\n'
        f'<PImageData WholeExtent="{whole}" GhostLevel="0" Origin="1 2 3" Spacing="0.5 0.7 1.2">\n'
        '<PPointData Scalars="density"><PDataArray type="Int16" Name="density"/></PPointData>\n'
        f'{refs}</PImageData></VTKFile>\n', encoding="utf-8")
    for i, (e, v) in enumerate(pieces):
        (tmp_path / f"ct_{i}.vti").write_text(_piece_vti(e, v), encoding="utf-8")
    return str(tmp_path / "ct.pvti")


def test_pvti_pieces_are_put_together(tmp_path):
    """A ParaView user saves a scan from a parallel (MPI) session, or with Save Data's number of pieces: a
    ``.pvti`` naming its pieces' ``.vti`` files, and runs ``rcq render ct.pvti``.

    Before: ``rcq: error: unknown scan type 'ct.pvti'`` (or the .vti reader: 'VTK XML of type 'PImageData''). After:
    the pieces (here, written by hand: a 3x2x4 grid in two pieces of z 0..2 and 2..3, sharing the plane z = 2,
    as VTK's point-data pieces do) are put together: the values v = x + 3 y + 6 z everywhere, the geometry the
    .pvti's (voxel (0, 0, 1) at (1, 2, 4.2); the pieces' Direction not applied, as VTK's reader does not:
    review34); a missing piece file and a gap in the whole extent are named."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.test_review21 import _voxel_centre_lps

    z, y, x = np.mgrid[0:4, 0:2, 0:3]
    v = (x + 3 * y + 6 * z).astype(np.int16)
    path = _pvti(tmp_path, [((0, 2, 0, 1, 0, 2), v[0:3].ravel()), ((0, 2, 0, 1, 2, 3), v[2:4].ravel())])
    scan = read_scan(path)
    assert scan.data.dtype == np.int16 and np.array_equal(scan.data, v)
    assert np.allclose(_voxel_centre_lps(scan, (0, 0, 1)), (1, 2, 4.2), atol=1e-12)
    # the pieces' Direction is not applied, as VTK's .pvti reader (ParaView's) does not: review34
    assert np.allclose(_voxel_centre_lps(scan, (1, 0, 0)), (1.5, 2, 3), atol=1e-12)
    (tmp_path / "ct_1.vti").unlink()
    with pytest.raises(SceneError, match="Piece 2's file 'ct_1.vti' does not exist"):
        read_scan(path)
    path = _pvti(tmp_path, [((0, 2, 0, 1, 0, 1), v[0:2].ravel()), ((0, 2, 0, 1, 3, 3), v[3:4].ravel())])
    with pytest.raises(SceneError, match=r"leave 6 of its points without a value \(the first at index \(0, 0, 2\)\)"):
        read_scan(path)


def test_pvti_matches_vtks_reader(tmp_path):
    """VTK 9.7.2's vtkXMLPImageDataWriter (3 pieces, ghost level 1: overlapping pieces with vtkGhostType
    arrays, zlib) from VTK's wavelet source on a 4x3x5 grid, read by rcq and by vtkXMLPImageDataReader:
    the same float32 values bit for bit and the same point positions."""
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    from rcq.io.readers import read_scan

    src = vtk.vtkRTAnalyticSource()
    src.SetWholeExtent(0, 3, 0, 2, 0, 4)
    info = vtk.vtkImageChangeInformation()
    info.SetInputConnection(src.GetOutputPort())
    info.SetOutputSpacing(0.5, 0.7, 1.2)
    info.SetOutputOrigin(1, 2, 3)
    w = vtk.vtkXMLPImageDataWriter()
    w.SetInputConnection(info.GetOutputPort())
    w.SetFileName(str(tmp_path / "w.pvti"))
    w.SetNumberOfPieces(3)
    w.SetStartPiece(0)
    w.SetEndPiece(2)
    w.SetGhostLevel(1)
    w.Write()
    r = vtk.vtkXMLPImageDataReader()
    r.SetFileName(str(tmp_path / "w.pvti"))
    r.Update()
    out = r.GetOutput()
    ref = vtk_to_numpy(out.GetPointData().GetArray("RTData")).reshape(5, 3, 4)
    scan = read_scan(str(tmp_path / "w.pvti"))
    assert scan.data.dtype == np.float32 and np.array_equal(scan.data, ref)
    from tests.test_review21 import _voxel_centre_lps

    for ijk in ((0, 0, 0), (3, 2, 4), (1, 2, 3)):
        pid = out.ComputePointId(list(ijk))
        assert np.allclose(_voxel_centre_lps(scan, ijk), out.GetPoint(pid), atol=1e-12)


@pytest.mark.parametrize("rgb_points, x, want", [
    # dark purple to light green: white (M 99.4) between them, the hue turned by VTK 9's signed difference
    ([0, 0.122, 0.065, 0.232, 1, 0.493, 0.942, 0.729], 0.15, [0.507728, 0.178079, 0.351045]),
    ([0, 0.122, 0.065, 0.232, 1, 0.493, 0.942, 0.729], 0.3, [0.837846, 0.513669, 0.476410]),
    ([0, 0.122, 0.065, 0.232, 1, 0.493, 0.942, 0.729], 0.7, [0.828471, 1.0, 0.907006]),
    # a nearly grey end (saturation under 0.05) takes the other end's hue: VTK's curve jumps just past the node
    ([0, 0.982, 0.951, 0.927, 1, 0.827, 0.532, 0.3], 0.001, [0.962585, 0.956899, 0.924405]),
])
def test_diverging_hue_path_is_vtk_9s(tmp_path, rgb_points, x, want):
    """Diverging maps whose ends' hues lie more than pi apart, or whose one end is nearly grey: VTK 9.7.2's
    vtkColorTransferFunction values (recorded here, so the check runs without VTK).

    Before this fix (VTK 8's hue interpolation, (1 - s) h1 + s h2, and the curve tied to the node's colour at
    its ends): up to 0.84 off (0.000, 0.656, 0.772 against VTK's 0.838, 0.514, 0.476 at 0.3) and 0.02 at 0.001.
    After: within the tolerance (1/510)."""
    from rcq.scan import vtkcurves

    tf = _pv(tmp_path, ColorSpace="Diverging", RGBPoints=rgb_points)
    rgb, _ = tf.eval_ref(np.array([x]))
    assert np.abs(rgb[0] - want).max() <= vtkcurves.TOLERANCE + 1e-6, rgb[0]


def test_paraview_time_series_and_multiblock_files(tmp_path):
    """A ParaView user saves a scan from a pipeline as a time series (``.pvd``: ParaView's Save Data of a
    dataset with time, or a collection) or a multiblock data set (``.vtm``), each naming ``.vti`` files, and
    runs ``rcq render series.pvd``.

    Before: ``rcq render``: 'is VTK XML data of type 'Collection', not a Mitsuba scene: ... resample it to an
    image (ParaView's Resample To Image) and save it as .vti' (the data is an image already), and ``rcq scene``:
    'raw voxels (.raw, .img, .bin, .dat) need their layout'. After: a .vtm or .pvd naming one .vti is read as
    that .vti (the same values); one naming several is refused listing them (with their timesteps) and the
    command for one; one naming a mesh (.vtu) is refused as not image data."""
    import subprocess
    import sys

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.test_review21 import VALUES, _vtk_file

    (tmp_path / "blocks").mkdir()
    _vtk_file(tmp_path / "blocks", "default.vti")
    (tmp_path / "mb.vtm").write_text('<?xml version="1.0"?>\n<VTKFile type="vtkMultiBlockDataSet" version="1.0">'
                                     '<vtkMultiBlockDataSet><DataSet index="0" file="blocks/default.vti"/>'
                                     '</vtkMultiBlockDataSet></VTKFile>', encoding="utf-8")
    scan = read_scan(str(tmp_path / "mb.vtm"))
    assert np.array_equal(scan.data, VALUES)
    steps = "".join(f'<DataSet timestep="{i}" part="0" file="blocks/t{i}.vti"/>' for i in range(6))
    (tmp_path / "s.pvd").write_text(f'<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1"><Collection>'
                                    f'{steps}</Collection></VTKFile>', encoding="utf-8")
    with pytest.raises(SceneError, match=r"time series \(.pvd\) of 6 data files \(blocks/t0.vti \(timestep 0\), "
                                         r".*, \.\.\.\); rcq renders one image: name one of them"):
        read_scan(str(tmp_path / "s.pvd"))
    r = subprocess.run([sys.executable, "-m", "rcq", "render", "s.pvd", "-o", "x.png"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert r.returncode == 2 and "rcq render blocks/t0.vti" in r.stderr, r.stderr
    (tmp_path / "m.pvd").write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1"><Collection>'
                                    '<DataSet timestep="0" file="mesh.vtu"/></Collection></VTKFile>', encoding="utf-8")
    with pytest.raises(SceneError, match="holds 'mesh.vtu', not image data"):
        read_scan(str(tmp_path / "m.pvd"))


def test_paraview_hsv_wrap_and_log_scale(tmp_path):
    """ParaView applies a preset without "HSVWrap" with HSVWrap 0 (vtkSMTransferFunctionProxy::ApplyPreset sets
    it), not VTK's default 1; "HSVWrap": 1 (and the XML's space="Wrapped", ParaView's SaveColorMap) wraps. A
    preset with "UseLogScale": 1 maps colours and opacities on log10 of the value.

    Before this fix (the colour-space commit): an HSV preset red to blue went through magenta (1, 0, 1) at its
    middle, where ParaView shows green (0, 1, 0); "UseLogScale" was passed over (a colour ramp 1 to 1000 gave
    its middle colour at 500, ParaView at 31.6). After: green, magenta with "HSVWrap": 1 or space="Wrapped",
    the middle at 31.6 (10^1.5) with the opacity 0.5 there."""
    from rcq.scan import presets

    tf = _pv(tmp_path, ColorSpace="HSV", RGBPoints=[0, 1, 0, 0, 1, 0, 0, 1], HSVWrap=1)
    rgb, _ = tf.eval_ref(np.array([0.5]))
    assert np.allclose(rgb[0], [1, 0, 1], atol=2e-3), rgb
    (tmp_path / "m.xml").write_text('<ColorMaps><ColorMap name="w" space="Wrapped"><Point x="0" o="0" r="1" g="0" '
                                    'b="0"/><Point x="1" o="1" r="0" g="0" b="1"/></ColorMap></ColorMaps>',
                                    encoding="utf-8")
    tf, _ = presets.resolve(presets.load(str(tmp_path / "m.xml")), np.zeros(1))
    rgb, _ = tf.eval_ref(np.array([0.5]))
    assert np.allclose(rgb[0], [1, 0, 1], atol=2e-3), rgb
    tf = _pv(tmp_path, RGBPoints=[1, 0, 0, 0, 1000, 1, 1, 1], Points=[1, 0, 0.5, 0, 1000, 1, 0.5, 0], UseLogScale=1)
    rgb, a = tf.eval_ref(np.array([10**1.5, 500.0]))
    assert np.allclose(rgb[0], 0.5, atol=2e-3) and abs(a[0] - 0.5) < 2e-3 and rgb[1, 0] > 0.85, (rgb, a)
    # '@' on a log preset: rescaled in log space since review34 (tests/test_review34.py)
    try:
        import vtk  # noqa: F401
    except ModuleNotFoundError:
        return  # the checks above hold without VTK; with it, against its own log-scale colour function:
    xs = np.geomspace(1, 1000, 2001)
    ref = _vtk_color("RGB", [1, 0, 0, 0, 1000, 1, 1, 1], xs, log=True)
    rgb, _ = tf.eval_ref(xs)
    assert np.abs(rgb - ref).max() <= 1 / 510 + 1e-6


def test_paraview_xml_points_out_of_order(tmp_path):
    """A ParaView XML colour map whose Points are not in order of x (hand-edited; ParaView sorts them when it
    reads one: ConvertLegacyColorMapXMLToJSON). Before: the points were nudged in file order (x 1, 0.5, 0
    became 1, 1+, 1++: the map collapsed onto x = 1, the colour at 0.25 that of x = 1, white); after: sorted,
    the colour at 0.25 is (0.25, 0.25, 0.25) as ParaView's. A Point missing its 'o' among others: named."""
    from rcq.errors import OptionError
    from rcq.scan import presets

    def write(points):
        body = "".join(f'<Point x="{x}"{o} r="{x}" g="{x}" b="{x}"/>' for x, o in points)
        (tmp_path / "m.xml").write_text(f'<ColorMaps><ColorMap name="g" space="RGB">{body}</ColorMap></ColorMaps>',
                                        encoding="utf-8")

    write([(1, ' o="1"'), (0.5, ' o="0.4"'), (0, ' o="0"')])
    tf, _ = presets.resolve(presets.load(str(tmp_path / "m.xml")), np.zeros(1))
    rgb, _ = tf.eval_ref(np.array([0.25]))
    assert np.allclose(rgb[0], 0.25), rgb
    write([(0, ' o="0"'), (0.5, ""), (1, ' o="1"')])
    with pytest.raises(OptionError, match=r"Point 2 \(x = 0.5\) has no 'o' opacity while others have"):
        presets.load(str(tmp_path / "m.xml"))


def test_normalised_preset_warning_names_the_rescale(tmp_path):
    """A ParaView preset in 0..1 on a CT of -1000..1200 without '@data': the warning rcq gives ('no voxel lies
    between the TF's first and last points; the TF may be written for other units') now ends with the way to
    stretch it, ``--preset 'pv.json@data'``; with the suffix there is no such warning (before: the warning
    alone, no hint of the option)."""
    from rcq.scan.render import prepare

    _ct(tmp_path)
    obj = {"Name": "c2w", "ColorSpace": "Diverging", "RGBPoints": COOL_TO_WARM, "Points": OPACITY}
    (tmp_path / "pv.json").write_text(json.dumps([obj]), encoding="utf-8")
    said = []
    path = str(tmp_path / "pv.json")
    prepare(str(tmp_path / "ct.nii.gz"), preset=path, warn=said.append)
    assert any("written for other units" in w and f"--preset '{path}@data'" in w for w in said), said
    said.clear()
    prepare(str(tmp_path / "ct.nii.gz"), preset=path + "@data", warn=said.append)
    assert not any("other units" in w for w in said), said


def test_paraview_preset_opacity_per_paraviews_unit_distance(tmp_path):
    """ParaView shows a volume with its opacities per the representation's Scalar Opacity Unit Distance, whose
    default for the data is the bounds' diagonal over the cube root of the number of cells (ParaView's
    vtkSMBoundsDomain, mode approximate_cell_length): on a 16^3 CT of 0.5 mm, sqrt(3) * 15 * 0.5 / 15 = 0.866 mm.

    Before: a ParaView preset's opacities were per rcq's voxel length (0.5 mm: every opacity as if 1.73 times
    as thick as in ParaView, an opacity 0.2 per sample became 1 - 0.8^1.73 = 0.32); after: per 0.866 mm, in the
    scene rcq writes too; on an anisotropic 30x20x10 scan of (0.5, 0.6, 2) mm: 25.77 / 4959^(1/3) = 1.5113 mm."""
    import re
    import subprocess
    import sys

    from rcq.scan import presets
    from rcq.scan.render import prepare

    _ct(tmp_path)
    (tmp_path / "pv.json").write_text(json.dumps([{"Name": "p", "RGBPoints": COOL_TO_WARM, "Points": OPACITY}]),
                                      encoding="utf-8")
    prep = prepare(str(tmp_path / "ct.nii.gz"), preset=str(tmp_path / "pv.json") + "@data", warn=lambda w: None)
    assert abs(prep.settings.shading["opacity_unit_distance"] - np.sqrt(3) * 0.5) < 1e-12
    p = presets.load(str(tmp_path / "pv.json"))
    diameter = np.sqrt((29 * 0.5) ** 2 + (19 * 0.6) ** 2 + (9 * 2.0) ** 2)
    assert abs(p.unit_distance((0.5, 0.6, 2.0), (10, 20, 30)) - diameter / 4959 ** (1 / 3)) < 1e-12
    assert abs(diameter / 4959 ** (1 / 3) - 1.5113) < 1e-4
    r = subprocess.run([sys.executable, "-m", "rcq", "scene", "ct.nii.gz", "--preset", "pv.json@data", "-o",
                        "out/ct.xml"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = re.search(r'name="opacity_unit_distance" value="([^"]+)"', (tmp_path / "out" / "ct.xml").read_text())
    assert m and abs(float(m.group(1)) - np.sqrt(3) * 0.5) < 1e-6, m


def test_vti_array_by_name(tmp_path):
    """A ParaView user's .vti holds several arrays (a simulation's density and temperature; a CT and its
    segmentation) and the one to render is not the active scalars: ``rcq render ct.vti#temperature``.

    Before: ``scan 'ct.vti#temperature' does not exist`` (the only way: make it the active scalars in ParaView,
    or save it alone). After: that array's values (here 10x density + 1, float32), of the point or the cell data;
    a name it lacks is refused listing the names it has; ``rcq render`` takes the form too (review318: its
    ``cli.main`` in this process, not ``python -m rcq`` in a subprocess: the form is parsed by the command, not
    by the interpreter's start)."""
    from rcq import cli
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan
    from tests.test_review21 import ASCII_VTI, VALUES

    temp = " ".join(str(10 * v + 1) for v in VALUES.ravel())
    text = ASCII_VTI.replace("    </PointData>", f'      <DataArray type="Float32" Name="temperature" '
                             f'format="ascii">{temp}</DataArray>\n    </PointData>')
    assert text != ASCII_VTI
    (tmp_path / "ct.vti").write_text(text, encoding="utf-8")
    assert np.array_equal(read_scan(str(tmp_path / "ct.vti")).data, VALUES)  # the active scalars, as before
    scan = read_scan(str(tmp_path / "ct.vti") + "#temperature")
    assert scan.data.dtype == np.float32 and np.array_equal(scan.data, 10 * VALUES + 1)
    with pytest.raises(SceneError, match="no point or cell data array named 'pressure'; it holds 'density', "
                                         "'temperature'"):
        read_scan(str(tmp_path / "ct.vti") + "#pressure")
    assert cli.main(["render", str(tmp_path / "ct.vti") + "#temperature", "-o", str(tmp_path / "x.png"), "--res",
                     "16", "-q"]) == 0
    assert (tmp_path / "x.png").is_file()


def test_slicer_json_curved_segments(tmp_path):
    """3D Slicer's .vp.json with a curved scalar-opacity segment (sharpness 0.5, midpoint 0.3: Slicer's transfer
    function editor's handles) and a colour midpoint of 0.8: read as VTK draws them (before the colour-space
    commit: refused, 'a sharpness other than 0 ... it cannot follow'). The opacity at 100..900 is VTK's Hermite
    curve written out (``_hermite``); the colour reaches its halfway grey (0.5) at 800, as VTK's midpoint says."""
    from rcq.scan import presets, vtkcurves

    obj = {"volumeProperties": [{"components": [{
        "rgbTransferFunction": {"points": [{"x": 0, "color": [0, 0, 0], "midpoint": 0.8, "sharpness": 0},
                                           {"x": 1000, "color": [1, 1, 1], "midpoint": 0.5, "sharpness": 0}]},
        "scalarOpacity": {"points": [{"x": 0, "y": 0, "midpoint": 0.3, "sharpness": 0.5},
                                     {"x": 1000, "y": 1, "midpoint": 0.5, "sharpness": 0}]}}]}]}
    (tmp_path / "v.vp.json").write_text(json.dumps(obj), encoding="utf-8")
    tf, _ = presets.resolve(presets.load(str(tmp_path / "v.vp.json")), np.zeros(1))
    xs = np.array([100.0, 300.0, 500.0, 700.0, 900.0])
    rgb, a = tf.eval_ref(xs)
    want = np.array([_hermite(x / 1000, 0.3, 0.5) for x in xs])
    assert np.abs(a - want).max() <= vtkcurves.TOLERANCE + 1e-6, (a, want)
    rgb, _ = tf.eval_ref(np.array([800.0]))
    assert np.allclose(rgb[0], 0.5)
