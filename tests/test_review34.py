"""Review 34: users coming from ParaView, VTK and 3D Slicer with their presets, colour maps and files."""

from __future__ import annotations

import json

import numpy as np
import pytest

#: ParaView's "Cool to Warm" as its preset list holds it: colours only (no "Points"), normalised to [0, 1]
COOL_TO_WARM = {"Name": "Cool to Warm", "ColorSpace": "Diverging",
                "RGBPoints": [0, 0.23137254902, 0.298039215686, 0.752941176471, 0.5, 0.865, 0.865, 0.865,
                              1, 0.705882352941, 0.0156862745098, 0.149019607843]}
GREYS = {"Name": "Grayscale", "ColorSpace": "RGB", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]}
LOG = {"Name": "log", "ColorSpace": "RGB", "RGBPoints": [1, 0, 0, 0, 1000, 1, 1, 1],
       "Points": [1, 0, 0.5, 0, 1000, 1, 0.5, 0], "UseLogScale": 1}


def _tf(spec: str, data=None):
    from rcq.scan import presets

    data = np.zeros(1) if data is None else data
    tf, _ = presets.resolve(presets.load(spec, data), data)
    return tf


def _write(tmp_path, presets_list, name="pv.json") -> str:
    (tmp_path / name).write_text(json.dumps(presets_list), encoding="utf-8")
    return str(tmp_path / name)


def test_colour_only_paraview_preset_takes_paraviews_default_opacity_ramp(tmp_path):
    """A ParaView user exports "Cool to Warm" (or any of ParaView's list: most hold colours only, no "Points")
    and runs ``--preset pv.json@data``; or a ParaView XML colour map without 'o' on its Points.

    ParaView applies such a preset's colours and leaves the opacity function as it was: its default ramp
    (Points 0, 0 to 1, 1, rescaled with the colour map). Before: refused ('has colours only ... a volume
    needs an opacity curve'), the JSON and the XML alike. After: the ramp 0 to 1 over the colour map's range:
    opacity 0.25 at a quarter, 0.5 at the middle, where Cool to Warm's colour is its white (0.8654, VTK's
    Diverging, as test_review28 derives it); @-1000,1000: the same at 0; the source says so."""
    from rcq.scan import presets

    path = _write(tmp_path, [COOL_TO_WARM])
    rgb, a = _tf(path).eval_ref(np.array([0.0, 0.25, 0.5, 1.0]))
    assert np.allclose(a, [0, 0.25, 0.5, 1.0]), a
    assert np.allclose(rgb[2], 0.8654, atol=2e-3), rgb
    assert "default ramp" in presets.load(path).source
    rgb, a = _tf(path + "@-1000,1000").eval_ref(np.array([-1000.0, -500.0, 0.0]))
    assert np.allclose(a, [0, 0.25, 0.5]) and np.allclose(rgb[2], 0.8654, atol=2e-3), (rgb, a)
    (tmp_path / "m.xml").write_text('<ColorMaps><ColorMap name="g" space="RGB"><Point x="-100" r="0" g="0" b="0"/>'
                                    '<Point x="300" r="1" g="1" b="1"/></ColorMap></ColorMaps>', encoding="utf-8")
    rgb, a = _tf(str(tmp_path / "m.xml")).eval_ref(np.array([0.0, 100.0]))
    assert np.allclose(a, [0.25, 0.5]) and np.allclose(rgb[:, 0], [0.25, 0.5]), (rgb, a)
    vtk = pytest.importorskip("vtk")  # in the [test] extra: skipped visibly where it is missing
    # against VTK: the ramp is vtkPiecewiseFunction's of ParaView's default Points rescaled to [-1000, 1000]
    pwf = vtk.vtkPiecewiseFunction()
    pwf.AddPoint(-1000, 0, 0.5, 0)
    pwf.AddPoint(1000, 1, 0.5, 0)
    xs = np.linspace(-1200, 1200, 241)
    _, a = _tf(path + "@-1000,1000").eval_ref(xs)
    assert np.abs(a - [pwf.GetValue(x) for x in xs]).max() < 1e-6


def test_paraview_file_of_several_presets_by_name(tmp_path):
    """A ParaView user exports several presets at once (Choose Preset, select several, Export: one JSON list),
    or passes ParaView's own ColorMaps.json (some 200 presets), and names one: ``--preset 'pv.json#NAME'``.

    Before: refused whatever was named ('a ParaView preset file with 2 presets ...; rcq takes one: export the
    one to render on its own'; 'pv.json#Grayscale' read as a missing file). After: the one named (Grayscale:
    colour 0.3 at 0.3), with '@' too; unnamed: the names and the form to use; 20 presets: the first 12 listed
    and '8 more'; a name not there: the names it holds."""
    from rcq.errors import OptionError

    path = _write(tmp_path, [COOL_TO_WARM, GREYS, LOG])
    rgb, _ = _tf(path + "#Grayscale").eval_ref(np.array([0.3]))
    assert np.allclose(rgb, 0.3), rgb
    rgb, _ = _tf(path + "#Grayscale@0,10").eval_ref(np.array([3.0]))
    assert np.allclose(rgb, 0.3), rgb
    with pytest.raises(OptionError, match=r"holds 3 ParaView preset.*'Cool to Warm', 'Grayscale', 'log'.*#NAME"):
        _tf(path)
    with pytest.raises(OptionError, match=r"no ParaView preset named 'Viridis'; it holds 'Cool to Warm'"):
        _tf(path + "#Viridis")
    many = _write(tmp_path, [{**GREYS, "Name": f"g{i}"} for i in range(20)], "many.json")
    with pytest.raises(OptionError, match=r"holds 20 ParaView presets \('g0', .*'g11' and 8 more\)"):
        _tf(many)


def test_log_scale_preset_rescaled_in_log_space(tmp_path):
    """A ParaView preset with UseLogScale (black to white, opacity 0 to 1, over [1, 1000]) rescaled with
    ``@10,100000`` or ``@data``.

    ParaView rescales a log map in log space (vtkSMTransferFunctionProxy::RescaleTransferFunction: the nodes
    normalised in log10, spread over [log10 lo, log10 hi]). Before: refused ('on a log scale ..., which '@'
    cannot rescale linearly'). After: the middle (grey 0.5, opacity 0.5) at 10^3 = sqrt(10 * 1e5), not at the
    linear middle 50005 (where it is 0.94); a range reaching 0 (@data on [-5, 200]) is moved as ParaView's
    AdjustRangeForLog moves it, to [0.02, 200] with a warning; within 1/510 of VTK's log-scale functions."""
    path = _write(tmp_path, [LOG])
    rgb, a = _tf(path + "@10,100000").eval_ref(np.array([1000.0, 50005.0]))
    assert np.allclose(rgb[0], 0.5, atol=2e-3) and abs(a[0] - 0.5) < 2e-3, (rgb, a)
    assert rgb[1, 0] > 0.9, rgb
    with pytest.warns(UserWarning, match=r"reaches 0 or below; rescaled to \[0.02, 200\]"):
        tf = _tf(path + "@data", np.array([-5.0, 200.0]))
    rgb, _ = tf.eval_ref(np.array([2.0]))  # the middle of [0.02, 200] in log space: 10^0.3 = 2.0
    assert np.allclose(rgb, 0.5, atol=2e-3), rgb
    vtk = pytest.importorskip("vtk")  # in the [test] extra: skipped visibly where it is missing
    c, o = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    c.SetScaleToLog10()
    o.SetUseLogScale(True)
    c.AddRGBPoint(10, 0, 0, 0)
    c.AddRGBPoint(1e5, 1, 1, 1)
    o.AddPoint(10, 0)
    o.AddPoint(1e5, 1)
    xs = np.geomspace(10, 1e5, 3001)
    rgb, a = _tf(path + "@10,100000").eval_ref(xs)
    assert np.abs(rgb - [c.GetColor(x) for x in xs]).max() <= 1 / 510 + 1e-6
    assert np.abs(a - [o.GetValue(x) for x in xs]).max() <= 1 / 510 + 1e-6


def test_colour_only_preset_of_several_renders(tmp_path, monkeypatch, capsys):
    """The command a ParaView user types: ``rcq render ct.nii.gz --preset 'ColorMaps.json#Cool to Warm@data'``
    (a colour-only preset of several, rescaled to the data). Before: exit 2 ("'preset' must be one of ct-angio,
    ... or a .json file (got 'ColorMaps.json#Cool to Warm')"); after: exit 0 and a PNG, no warning. (review318:
    the command's ``cli.main`` in this process, not ``python -m rcq``: it prints a warning as ``rcq: warning:``
    on stderr there too, its own ``warnings.showwarning``.)"""
    import nibabel as nib

    from rcq import cli

    a = np.full((16, 16, 16), -1000, np.int16)
    a[4:12, 4:12, 4:12] = 1200
    nib.save(nib.Nifti1Image(a, np.diag([0.5, 0.5, 0.5, 1.0])), str(tmp_path / "ct.nii.gz"))
    _write(tmp_path, [COOL_TO_WARM, GREYS], "ColorMaps.json")
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    rc = cli.main(["render", "ct.nii.gz", "--preset", "ColorMaps.json#Cool to Warm@data", "-o", "x.png",
                   "--res", "16"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert (tmp_path / "x.png").is_file() and "warning" not in err, err



def test_pvti_is_placed_as_vtks_reader_places_it(tmp_path):
    """A ParaView user saves an oriented image (Direction 0 -1 0, 1 0 0, 0 0 1: index x along +y) as a
    parallel image, ``ct.pvti`` and two pieces, and renders it. VTK 9.7.2's vtkXMLPImageDataWriter writes the
    Direction into the pieces only and its vtkXMLPImageDataReader, which ParaView uses, reads none: ParaView
    shows the image axis-aligned.

    Before: rcq took the pieces' Direction (voxel (1, 0, 0) at LPS (1, 2.5, 3)), unlike ParaView. After: as
    VTK's reader, (1.5, 2, 3), with a warning naming the dropped Direction; a Direction in the .pvti itself
    is named the same way. With VTK: every voxel centre equals vtkXMLPImageDataReader's point."""
    from rcq.io.readers import read_scan
    from tests.test_review21 import _voxel_centre_lps
    from tests.test_review28 import _pvti

    z, y, x = np.mgrid[0:4, 0:2, 0:3]
    v = (x + 3 * y + 6 * z).astype(np.int16)
    path = _pvti(tmp_path, [((0, 2, 0, 1, 0, 2), v[0:3].ravel()), ((0, 2, 0, 1, 2, 3), v[2:4].ravel())])
    with pytest.warns(UserWarning, match=r"its Direction \(0 -1 0 1 0 0 0 0 1, from its pieces\) is not applied"):
        scan = read_scan(path)
    assert np.array_equal(scan.data, v)
    assert np.allclose(_voxel_centre_lps(scan, (1, 0, 0)), (1.5, 2, 3), atol=1e-12)
    assert np.allclose(_voxel_centre_lps(scan, (0, 1, 2)), (1, 2.7, 5.4), atol=1e-12)
    text = (tmp_path / "ct.pvti").read_text(encoding="utf-8").replace(
        'Spacing="0.5 0.7 1.2">', 'Spacing="0.5 0.7 1.2" Direction="-1 0 0 0 1 0 0 0 1">')
    (tmp_path / "ct.pvti").write_text(text, encoding="utf-8")
    with pytest.warns(UserWarning, match=r"its Direction \(-1 0 0 0 1 0 0 0 1, from the .pvti\) is not applied"):
        scan = read_scan(path)
    assert np.allclose(_voxel_centre_lps(scan, (1, 0, 0)), (1.5, 2, 3), atol=1e-12)
    vtk = pytest.importorskip("vtk")  # in the [test] extra: skipped visibly where it is missing
    from vtk.util.numpy_support import numpy_to_vtk

    im = vtk.vtkImageData()
    im.SetDimensions(4, 3, 5)
    im.SetSpacing(0.5, 0.7, 1.2)
    im.SetOrigin(1, 2, 3)
    im.SetDirectionMatrix(0, -1, 0, 1, 0, 0, 0, 0, 1)
    arr = numpy_to_vtk(np.arange(60, dtype=np.float32))
    arr.SetName("v")
    im.GetPointData().SetScalars(arr)
    w = vtk.vtkXMLPImageDataWriter()
    w.SetFileName(str(tmp_path / "w.pvti"))
    w.SetInputData(im)
    w.SetNumberOfPieces(2)
    w.SetStartPiece(0)
    w.SetEndPiece(1)
    w.Write()
    r = vtk.vtkXMLPImageDataReader()
    r.SetFileName(str(tmp_path / "w.pvti"))
    r.Update()
    out = r.GetOutput()
    with pytest.warns(UserWarning, match="is not applied"):
        scan = read_scan(str(tmp_path / "w.pvti"))
    assert np.array_equal(scan.data.ravel(), np.arange(60, dtype=np.float32))
    for ijk in np.ndindex(4, 3, 5):
        assert np.allclose(_voxel_centre_lps(scan, ijk), out.GetPoint(out.ComputePointId(list(ijk))), atol=1e-12)


def test_window_level_preset(tmp_path):
    """A radiologist (or a Slicer user with "Synchronize with Volumes module") renders with the slice viewer's
    window and level: ``--preset window:400,40`` (soft tissue).

    Before: refused ("'preset' must be one of ct-angio, ... or a .json file (got 'window:400,40')"); the
    window_level TF existed only inside a JSON file. After: Slicer's mapping (vtkSlicerVolumeRenderingLogic::
    SetWindowLevelToVolumeProp and SetThresholdToVolumeProp): black and opacity 0 up to -160, grey 0.5 and
    opacity 0.5 at 40, white and opacity 1 from 240 on (1000 too), Slicer's shading (ambient 0.3, diffuse
    0.6, specular 0.5, power 40); a third number sets the top opacity (0.2: 0.1 at the level); bad forms named."""
    from rcq.errors import OptionError
    from rcq.scan.render import prepare

    rgb, a = _tf("window:400,40").eval_ref(np.array([-1000.0, -160.0, 40.0, 240.0, 1000.0]))
    assert np.allclose(rgb[:, 0], [0, 0, 0.5, 1, 1]) and np.allclose(a, [0, 0, 0.5, 1, 1]), (rgb, a)
    _, a = _tf("window:400,40,0.2").eval_ref(np.array([40.0, 500.0]))
    assert np.allclose(a, [0.1, 0.2]), a
    import nibabel as nib

    v = np.full((16, 16, 16), -1000, np.int16)
    v[4:12, 4:12, 4:12] = 60
    nib.save(nib.Nifti1Image(v, np.diag([0.5, 0.5, 0.5, 1.0])), str(tmp_path / "ct.nii.gz"))
    said = []
    prep = prepare(str(tmp_path / "ct.nii.gz"), preset="window:400,40", warn=said.append, res=16)
    assert prep.settings.shading == {"shading": "phong", "ambient": 0.3, "diffuse": 0.6, "specular": 0.5,
                                     "shininess": 40.0}, prep.settings.shading
    assert not said, said
    for spec, msg in (("window:400", "window:W,L or window:W,L,A"), ("window:a,b", "window:W,L or window:W,L,A"),
                      ("window:-5,40", "window width W must be > 0"), ("window:400,40,2", "top opacity A")):
        with pytest.raises(OptionError, match=msg):
            _tf(spec)


def test_lab_ciede2000_colour_space_is_followed_as_vtk(tmp_path):
    """A ParaView user's colour map in the Lab/CIEDE2000 colour space (ParaView's Color Map Editor offers it
    beside Lab): VTK's vtkCIEDE2000 walks the shortest path by the CIEDE2000 colour difference through a
    17^3 grid of RGB colours, from the first colour snapped to the grid to the second.

    Before: refused ("colour space 'Lab/CIEDE2000': rcq reads ..."). After: black to white goes along the
    greys, each grid step weighted by its CIEDE2000 difference |dL*| / S_L: the middle at L* 50.008, grey
    0.46641 (derived here by hand; VTK 9.7.2 gives 119/255 = 0.46667, rcq 0.46581); just past a node the
    colour is the grid's, (0.23, 0.299, 0.754) -> (4, 5, 12)/16 = (0.25, 0.3125, 0.75), as VTK's (64, 80,
    191)/255; with VTK: 2 random maps (3 nodes, random midpoints and sharpness) within 0.0045 of VTK's 8-bit
    colours off the nodes (0.0039 at most measured on 40 such maps)."""
    rgb, _ = _tf(_write(tmp_path, [{**GREYS, "ColorSpace": "Lab/CIEDE2000"}])).eval_ref(np.array([0.5]))
    g = np.arange(17) / 16  # the grid's greys: L* by sRGB's curve and CIE's cube root (Y of a grey: its value)
    y = np.where(g > 0.04045, ((g + 0.055) / 1.055) ** 2.4, g / 12.92)
    lum = 116 * np.where(y > 0.008856, np.cbrt(y), 7.787 * y + 16 / 116) - 16
    mid = 0.5 * (lum[1:] + lum[:-1])
    steps = np.diff(lum) / (1 + 0.015 * (mid - 50) ** 2 / np.sqrt(20 + (mid - 50) ** 2))  # CIEDE2000 of greys
    frac = np.concatenate([[0], np.cumsum(steps)]) / steps.sum()
    f = (np.interp(0.5, frac, lum) + 16) / 116
    want = 1.055 * (f**3) ** (1 / 2.4) - 0.055
    assert abs(want - 0.46641) < 1e-5 and np.allclose(rgb[0], want, atol=1 / 510), (rgb, want)
    rgb, _ = _tf(_write(tmp_path, [{**COOL_TO_WARM, "ColorSpace": "Lab/CIEDE2000",
                                    "RGBPoints": [0, 0.23, 0.299, 0.754, 1, 0.706, 0.016, 0.150]}])
                 ).eval_ref(np.array([0.0, 1e-5]))
    assert np.allclose(rgb[0], [0.23, 0.299, 0.754]) and np.allclose(rgb[1], [0.25, 0.3125, 0.75], atol=1e-3), rgb
    vtk = pytest.importorskip("vtk")  # in the [test] extra: skipped visibly where it is missing
    from rcq.scan import vtkcurves

    rng = np.random.default_rng(7)
    q = np.linspace(0, 1, 20001)
    for trial in range(2):
        xs = np.array([0.0, rng.uniform(0.2, 0.8), 1.0])
        nodes = np.column_stack([xs, rng.uniform(0, 1, (3, 3)), rng.uniform(0.05, 0.95, 3),
                                 rng.uniform(0, 1, 3) if trial % 2 else np.zeros(3)])
        c = vtk.vtkColorTransferFunction()
        c.SetColorSpaceToLabCIEDE2000()
        for r in nodes:
            c.AddRGBPoint(*r)
        ref = np.zeros(3 * len(q))
        c.GetTable(0.0, 1.0, len(q), ref)
        rows = vtkcurves.color_rows(nodes, "Lab/CIEDE2000")
        mine = np.stack([np.interp(q, rows[:, 0], rows[:, j]) for j in (1, 2, 3)], -1)
        err = np.abs(mine - ref.reshape(-1, 3)).max(axis=1)
        err[np.isin(q, xs)] = 0  # at a node VTK's colour is already the grid's; rcq's a millionth later
        assert err.max() <= 0.0045, (trial, err.max())


def test_paraview_written_xml_colour_map_takes_the_default_ramp(tmp_path):
    """A ParaView user saves a colour map as XML, as ParaView 5 writes one (vtkSMTransferFunctionProxy::
    SaveColorMap: indexedLookup="0", o="1" on every Point, a NaN colour), and passes it as --preset.

    ParaView reads no opacity back from such a file (ConvertLegacyColorMapXMLToJSON takes x, r, g, b): the
    opacity stays its default ramp. Before: rcq took o="1" as the opacity everywhere (1 per voxel at 0.25 and
    at 0: every voxel opaque, the image the box's faces). After: the ramp over the map's range (0.25 at 0.25,
    0 at 0), the colours the map's; an 'o' that varies is still read as the curve; a categorical map
    (indexedLookup="1", Points without x) is refused as categorical (before: "transfer function: 'color' must
    be finite", the missing x read as NaN)."""
    from rcq.errors import OptionError

    body = "".join(f'<Point x="{x}" r="{x}" g="{x}" b="{x}" o="1"/>' for x in (0, 0.5, 1))
    (tmp_path / "pv.xml").write_text(f'<ColorMaps><ColorMap name="g" indexedLookup="0" space="RGB">{body}'
                                     '<NaN r="1" g="1" b="0"/></ColorMap></ColorMaps>', encoding="utf-8")
    rgb, a = _tf(str(tmp_path / "pv.xml")).eval_ref(np.array([0.0, 0.25, 1.0]))
    assert np.allclose(a, [0, 0.25, 1]) and np.allclose(rgb[1], 0.25), (rgb, a)
    body = "".join(f'<Point r="{c}" g="0" b="0" o="1"/>' for c in (0, 0.5, 1))
    (tmp_path / "cat.xml").write_text(f'<ColorMap name="labels" indexedLookup="1">{body}</ColorMap>',
                                      encoding="utf-8")
    with pytest.raises(OptionError, match="ColorMap 'labels' is categorical"):
        _tf(str(tmp_path / "cat.xml"))


def test_continuous_preset_with_annotations_is_read(tmp_path):
    """A ParaView user annotates a continuous colour map (Color Map Editor: Annotations, labels on the legend)
    and exports it: "RGBPoints" and "Annotations", no "IndexedColors". ParaView's ApplyPreset takes a preset
    as categorical by "IndexedColors" alone. Before: refused as categorical; after: read (grey 0.3 at 0.3),
    and one with "IndexedColors" is still refused."""
    from rcq.errors import OptionError

    rgb, _ = _tf(_write(tmp_path, [{**GREYS, "Annotations": ["0", "air", "1", "bone"]}])).eval_ref(np.array([0.3]))
    assert np.allclose(rgb, 0.3), rgb
    with pytest.raises(OptionError, match="is categorical"):
        _tf(_write(tmp_path, [{**GREYS, "IndexedColors": [1, 0, 0, 0, 1, 0]}]))
