"""review187: ``rcq scene SCAN --raycast OPTION=VALUE ...`` writes the options into the scene's integrator.

A user who found good options with ``rcq render SCAN --raycast samples_per_voxel=4 --raycast order=pre ...`` could
not write them into the scene handed to colleagues or to ``mi.load_file``: ``rcq scene`` took neither ``--raycast``
nor ``-q`` (exit 2, "unrecognized arguments: --raycast ..."). Now it takes both; the options are parsed and
checked as ``rcq render`` of the scan checks them (one code path, ``rcq.cli._raycast`` and
``rcq.scan.render._with_raycast``), written as XML properties of their declared types, and the scene loaded by
``mi.load_file`` renders the image ``rcq render SCAN --raycast ...`` renders, bit for bit for a scan centred on
the origin (``rcq render`` of a scan renders it centred; ``rcq scene`` writes it where it lies, which moves the
float32 positions: 6e-7 at most on a 16^3 ramp at 0..15 mm, as without ``--raycast``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mitsuba as mi
import nibabel as nib
import numpy as np
import pytest

from rcq import cli
from rcq.io.images import read_exr

_WINDOW = '{"type": "window", "lo": 0.3, "hi": 0.6}'


def _centred_scan(path):
    """A 16^3 ramp (0.6 x + 0.3 y + 0.1 z over [0, 1]) in a NIfTI whose 1 mm voxels' centres span -7.5..7.5 mm:
    its box's centre is the origin, so the scene rcq writes and the one rcq render builds are the same."""
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0
    data = (0.6 * x + 0.3 * y + 0.1 * z).astype(np.float32)  # [z, y, x]
    affine = np.eye(4)
    affine[:3, 3] = -7.5
    nib.save(nib.Nifti1Image(np.ascontiguousarray(data.transpose(2, 1, 0)), affine), str(path))
    return str(path)


def _integrator(xml_path) -> dict:
    """name -> (XML tag, value text) of the written scene's raycast integrator."""
    (node,) = ET.parse(xml_path).getroot().iter("integrator")
    return {c.get("name"): (c.tag, c.get("value")) for c in node}


def _loaded_render(xml_path) -> np.ndarray:
    return np.array(mi.render(mi.load_file(str(xml_path))))


@pytest.mark.parametrize("flags", [
    # floats, strings (order, interpolation), an integer, booleans, an <rgb> and a new TF
    ["samples_per_voxel=4", "order=pre", "interpolation=goss", "termination=0.01", "empty_space_skipping=false"],
    ["tf=window", "tf_lo=0.2", "tf_hi=0.7", "tf_color=0.3,0.2,0.1", "shading=none", "accumulation_bits=12",
     "jitter=false"],
])
def test_scene_raycast_renders_as_render_does(tmp_path, monkeypatch, capsys, flags):
    """``rcq render ct.nii.gz --res 16 --raycast ...`` then ``rcq scene ct.nii.gz --res 16 --raycast ... -q`` and
    ``mi.render(mi.load_file(scene))``. Before: the scene command exited 2 (no --raycast, no -q). Now: exit 0, the
    integrator's properties are of the options' types (``<float name="termination" value="0.01">``,
    ``<integer name="accumulation_bits" value="12">``, ``<boolean name="jitter" value="false">``, ``<rgb
    name="tf_color" value="0.3, 0.2, 0.1">``, ``<string name="order" value="pre">``), a new ``tf`` drops the
    preset's ``tf_points`` (as ``set_options`` does), and the loaded scene's image equals render's, every
    channel (RGB and the opacity AOV), bit for bit; the first set changes the image from the preset's own
    scene (a check that the options are used at all)."""
    monkeypatch.chdir(tmp_path)
    scan = _centred_scan(tmp_path / "ct.nii.gz")
    raycast = [a for f in flags for a in ("--raycast", f)]
    assert cli.main(["render", scan, "--res", "16", "-o", "r.exr", "-q", *raycast]) == 0
    assert cli.main(["scene", scan, "--res", "16", "-o", "s/ct.xml", "-q", *raycast]) == 0, capsys.readouterr().err
    props = _integrator("s/ct.xml")
    types = {"samples_per_voxel": "float", "termination": "float", "order": "string", "interpolation": "string",
             "empty_space_skipping": "boolean", "tf": "string", "tf_lo": "float", "tf_hi": "float", "tf_color": "rgb",
             "accumulation_bits": "integer", "jitter": "boolean", "shading": "string", "opacity_aov": "boolean"}
    for f in flags:
        name = f.split("=")[0]
        assert props[name][0] == types[name], (name, props[name])
    if "accumulation_bits=12" in flags:
        assert props["accumulation_bits"] == ("integer", "12")
        assert props["jitter"] == ("boolean", "false")
        assert props["tf_color"] == ("rgb", "0.3, 0.2, 0.1")
        assert props["tf"] == ("string", "window") and "tf_points" not in props
    else:
        assert props["order"] == ("string", "pre") and props["termination"] == ("float", "0.01")
        assert props["samples_per_voxel"] == ("float", "$f")
        assert ET.parse("s/ct.xml").getroot().find("default[@name='f']").get("value") == "4"
        assert props["shading"] == ("string", "phong")  # the preset's (mr-generic) kept
    mine = read_exr("r.exr")
    loaded = _loaded_render("s/ct.xml")
    assert loaded.shape == mine.shape == (16, 16, 4)
    np.testing.assert_array_equal(loaded, mine)
    assert cli.main(["scene", scan, "--res", "16", "-o", "plain/ct.xml", "-q"]) == 0
    assert np.abs(_loaded_render("plain/ct.xml") - loaded).max() > 1e-3


def test_scene_raycast_refused_as_render_refuses_it(tmp_path, monkeypatch, capsys):
    """A wrong name (``bogus=1``), a value out of range (``samples_per_voxel=1000``), a boolean as a number
    (``jitter=1``) and a combination the preset's shading forbids (``order=preintegrated`` on mr-generic's
    Phong shading). Before: "unrecognized arguments" for each. Now: exit 2 with the very line ``rcq render`` of
    the scan says (naming the flag, the option and what is allowed), and nothing written."""
    monkeypatch.chdir(tmp_path)
    scan = _centred_scan(tmp_path / "ct.nii.gz")
    cases = {"bogus=1": "--raycast bogus=1: unknown option(s) 'bogus'; known: accumulation_bits",
             "samples_per_voxel=1000": "--raycast samples_per_voxel=1000: 'samples_per_voxel' must lie in [0.5, 64] "
                                       "(got 1000.0)",
             "jitter=1": "--raycast jitter=1: 'jitter' must be true or false",
             "order=preintegrated": "(the scan's preset sets shading='phong': add --raycast shading=none"}
    for flag, said in cases.items():
        capsys.readouterr()
        assert cli.main(["render", scan, "--res", "16", "-o", "r/x.exr", "--raycast", flag]) == 2
        rendered = capsys.readouterr().err
        assert cli.main(["scene", scan, "--res", "16", "-o", "s/x.xml", "--raycast", flag, "-q"]) == 2
        written = capsys.readouterr().err
        assert said in written, written
        assert written == rendered
        assert not (tmp_path / "s").exists()


def test_tf_file_of_the_working_folder_is_copied_beside_the_scene(tmp_path, monkeypatch, capsys):
    """``cd work && rcq scene ../project/ct.nii.gz --raycast tf=window.json -o ../out/ct.xml``, window.json in
    work/ (the working folder; review162's rule: the working folder's, else the one beside the scan), out/
    already holding notes.txt and data/other.vol. Before: exit 2 ("unrecognized arguments"). Now: window.json
    is copied to out/data/ct.window.json (byte for byte) and the scene names ``data/ct.window.json``, found from
    the scene's folder by Mitsuba's resolver: loaded from a third folder it renders render's image bit for bit,
    and still does after work/window.json is deleted; out/'s own files are kept. A ``volume_tf`` naming the file
    gets the same copy; a TF file only beside the scan is found there, with render's notice line."""
    project, work, out, other = (tmp_path / n for n in ("project", "work", "out", "other"))
    for d in (project, work, out / "data", other):
        d.mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "data" / "other.vol").write_bytes(b"keep")
    (work / "window.json").write_text(_WINDOW)
    _centred_scan(project / "ct.nii.gz")
    monkeypatch.chdir(work)
    assert cli.main(["render", "../project/ct.nii.gz", "--res", "16", "--raycast", "tf=window.json",
                     "-o", "r.exr", "-q"]) == 0
    mine = read_exr("r.exr")
    assert cli.main(["scene", "../project/ct.nii.gz", "--res", "16", "--raycast", "tf=window.json",
                     "-o", "../out/ct.xml"]) == 0, capsys.readouterr().err
    assert _integrator(out / "ct.xml")["tf"] == ("string", "data/ct.window.json")
    assert (out / "data" / "ct.window.json").read_text() == _WINDOW
    assert (out / "notes.txt").read_text() == "mine" and (out / "data" / "other.vol").read_bytes() == b"keep"
    (work / "window.json").unlink()
    monkeypatch.chdir(other)
    np.testing.assert_array_equal(_loaded_render("../out/ct.xml"), mine)

    monkeypatch.chdir(work)
    (project / "window.json").write_text(_WINDOW)  # beside the scan only
    capsys.readouterr()
    assert cli.main(["scene", "../project/ct.nii.gz", "--res", "16", "-o", "../out/v.xml",
                     "--raycast", 'volume_tf={"scan": "window.json"}']) == 0, capsys.readouterr().err
    assert "no 'window.json' in the working folder; taken from beside the scan" in capsys.readouterr().out
    assert _integrator(out / "v.xml")["volume_tf"] == ("string", '{"scan": "data/v.window.json"}')
    assert (out / "data" / "v.window.json").read_text() == _WINDOW
    monkeypatch.chdir(other)
    np.testing.assert_array_equal(_loaded_render("../out/v.xml"), mine)


def test_samples_per_voxel_is_written_with_its_own_digits(tmp_path, monkeypatch):
    """``rcq scene ct.nii.gz --samples-per-voxel 1.2345678`` (or ``--raycast samples_per_voxel=1.2345678``), which
    ``rcq render`` of the scan renders at 1.2345678. Before: the scene's ``<default name="f">`` was written with
    ``%g``, "1.23457" (another sampling rate than the render's). Now its own digits, "1.2345678"; a rate that
    ``%g`` keeps (4) is written as before, "4"."""
    monkeypatch.chdir(tmp_path)
    scan = _centred_scan(tmp_path / "ct.nii.gz")
    for args, f in ((["--samples-per-voxel", "1.2345678"], "1.2345678"),
                    (["--raycast", "samples_per_voxel=1.2345678"], "1.2345678"),
                    (["--samples-per-voxel", "4"], "4")):
        assert cli.main(["scene", scan, "--res", "8", "-o", "s/ct.xml", "-q", *args]) == 0
        assert ET.parse("s/ct.xml").getroot().find("default[@name='f']").get("value") == f, args


@pytest.mark.parametrize("tf", ["linear", "levoy"])
def test_a_tf_object_from_python_is_written_by_its_options(tmp_path, tf):
    """``rcq.scan.write(prep, "s/ct.xml", raycast={"tf": LinearTF(...)})`` (as ``render_scan`` takes it), a TF object
    of two points with float64 digits float32 cannot hold (0.123456789012), or a ``LevoyTF``. Before: no
    ``raycast`` argument (TypeError). Now the scene's integrator gives ``tf="linear"`` and its points by their
    ``repr`` (``levoy``: ``tf_iso``, ``tf_radius``, ``<rgb name="tf_color">``, ``tf_alpha``), and the loaded scene
    renders ``render_scan``'s image bit for bit."""
    import rcq.scan
    from rcq.optics import transfer

    obj = (transfer.LinearTF([[0.123456789012, 0, 0, 0, 0], [1, 1, 0.5, 0.25, 0.9]]) if tf == "linear"
           else transfer.LevoyTF(iso=0.5, radius=1.5, color=(1.0, 0.5, 0.25), alpha=0.8))
    prep = rcq.scan.prepare(_centred_scan(tmp_path / "ct.nii.gz"), res=16, preset="ct-bone" if tf == "levoy"
                            else "mr-generic")
    raycast = {"tf": obj, "shading": "none"}
    mine = rcq.scan.render_scan(prep, raycast=raycast)
    xml = str(tmp_path / "s" / "ct.xml")
    rcq.scan.write(prep, xml, raycast=raycast)
    props = _integrator(xml)
    assert props["tf"] == ("string", tf)
    if tf == "linear":
        assert " ".join(props["tf_points"][1].split()) == "0.123456789012 0.0 0.0 0.0 0.0; 1.0 1.0 0.5 0.25 0.9"
    else:
        assert props["tf_color"] == ("rgb", "1.0, 0.5, 0.25") and props["tf_radius"] == ("float", "1.5")
    np.testing.assert_array_equal(_loaded_render(xml), mine)
