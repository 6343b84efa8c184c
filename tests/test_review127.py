"""review127: small things users meet (a fit target that is not what its name says, -q's findings lines,
compare's volpath NOTEs, a NIfTI's empty sform, the negative sigma_t warning once)."""

import os
import shutil

import numpy as np
import pytest

from rcq import cli
from rcq.analysis import fit
from rcq.io import images
from rcq.io.images import write_exr, write_png
from rcq.io.scene import load_scene
from rcq.scenes import path as scene_path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Target files a user has by mistake: an EXR named .png, a PNG named .exr, a text file, a NumPy array, a PNG
    cut at 40 bytes (in its IHDR's CRC) and one cut in half (inside its IDAT), an EXR cut 30 bytes short."""
    d = tmp_path_factory.mktemp("targets")
    rng = np.random.default_rng(0)
    write_exr(str(d / "real.exr"), rng.random((24, 24, 3), dtype=np.float32))
    write_png(str(d / "real.png"), rng.random((24, 24, 3), dtype=np.float32))
    exr, png = (d / "real.exr").read_bytes(), (d / "real.png").read_bytes()
    (d / "bad.png").write_bytes(exr)
    (d / "bad.exr").write_bytes(png)
    (d / "notes.png").write_text("hello, these are my notes\n")
    (d / "empty.jpg").write_bytes(b"")
    np.save(d / "arr.npy", np.zeros((4, 4)))
    (d / "arr.png").write_bytes((d / "arr.npy").read_bytes())
    (d / "cut40.png").write_bytes(png[:40])
    (d / "half.png").write_bytes(png[:len(png) // 2])
    (d / "short.exr").write_bytes(exr[:-30])
    return d


def test_image_kind_names_files_by_their_first_bytes(files):
    """The magic bytes (OpenEXR's 76 2f 31 01, PNG's 89 'PNG' 0d 0a 1a 0a, NumPy's 93 'NUMPY') name the
    file whatever its name; a text file is named so with its first words; an empty one is empty."""
    assert images.image_kind(str(files / "bad.png")) == ("exr", "an OpenEXR image")
    assert images.image_kind(str(files / "bad.exr")) == ("png", "a PNG image")
    assert images.image_kind(str(files / "arr.png")) == (None, "a NumPy array (.npy)")
    assert images.image_kind(str(files / "notes.png")) == (None, "a text file (it begins 'hello, these are my "
                                                                 "notes')")
    assert images.image_kind(str(files / "empty.jpg")) == (None, "empty (0 bytes)")
    (files / "raw.bin").write_bytes(bytes([0, 1, 2, 250, 251, 252, 253, 254, 255]))
    assert images.image_kind(str(files / "raw.bin")) == (None, "not an image file rcq knows (its first bytes: "
                                                               "00 01 02 fa fb fc fd fe)")


@pytest.mark.parametrize("name, message", [
    # before: Pillow's "cannot identify image file '.../bad.png'"
    ("bad.png", "is an OpenEXR image, not a PNG image as its name says (its first bytes); name it .exr"),
    # before: OpenEXR's "Unable to open '.../bad.exr' for read"
    ("bad.exr", "is a PNG image, not an OpenEXR image as its name says (its first bytes); name it .png"),
    ("notes.png", "is a text file (it begins 'hello, these are my notes'), not a PNG image as its name says (its "
                  "first bytes); fit reads EXR, PNG and JPEG target images"),
    ("arr.png", "is a NumPy array (.npy), not a PNG image"),
    ("empty.jpg", "is empty (0 bytes), not a JPEG image"),
    ("arr.npy", "give an .exr, .png or .jpg file (this one is a NumPy array (.npy))"),
    # before: "cannot identify image file", "image file is truncated" (no file named), and OpenEXR's
    # "Invalid part index '0': file has 0 parts."
    ("cut40.png", "begins as a PNG image but could not be read (40 bytes: truncated or damaged;"),
    ("half.png", "begins as a PNG image but could not be read ("),
    ("short.exr", "begins as an OpenEXR image but could not be read ("),
])
def test_a_target_that_is_not_what_its_name_says_is_named(files, name, message):
    """User: ``rcq fit demo bad.png`` where bad.png is an EXR (or a text file, a .npy, a truncated PNG).
    Before: ``rcq: error: cannot identify image file 'bad.png'`` (Pillow's words; fit's accepted formats
    unsaid). Now: what the file is, by its first bytes, and what to do (name it .exr) or what fit reads."""
    sensor = load_scene(scene_path("demo.xml"), res=24).sensors()[0]
    with pytest.raises(fit.OptionError) as exc:
        fit.read_targets([str(files / name)], [sensor])
    said = str(exc.value)
    assert said.startswith(f"fit: target image {str(files / name)!r}") and message in said, said
    if name == "half.png":
        assert f"({len((files / 'real.png').read_bytes()) // 2} bytes: truncated or damaged;" in said


def test_the_real_files_are_still_read(files):
    """The same images under their own names are read as before (the EXR to its float32 values)."""
    sensor = load_scene(scene_path("demo.xml"), res=24).sensors()[0]
    exr, png = fit.read_targets([str(files / "real.exr"), str(files / "real.png")], [sensor, sensor])
    assert exr.shape == png.shape == (24, 24, 3)
    np.testing.assert_array_equal(exr, images.read_exr(str(files / "real.exr")))


def test_the_cli_says_it_in_one_line(files, tmp_path, capsys):
    """``rcq fit demo bad.png``: one line, exit 2, naming the file as an OpenEXR image."""
    rc = cli.main(["fit", "demo", str(files / "bad.png"), "-o", str(tmp_path / "out"), "-D", "res=24",
                   "--iterations", "1", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "is an OpenEXR image, not a PNG image" in err, err


def test_precision_quiet_keeps_each_figures_result(tmp_path, capsys):
    """User: ``rcq precision fog -o DIR --quick -q``. Before: -q dropped every figure's result line and printed
    only ``{"front_to_back": 13, "back_to_front": 14} -> first buffer bits ...`` and ``wrote ...``; -q is to turn
    bars and per-step lines off (README), and rcq sweep/compare -q keep their findings (review125). Now the
    lines ``fig. 10 (front_to_back): buffer 8..24 bits, max error 4.1 -> 0.000 LSB``, ``figs. 12-13: ...`` and
    ``sqrt encoding: ...`` are said under -q as without it. (Session 37: one run, under -q, its lines checked
    against the numbers of its precision.json, as the run without -q says them; was a second run without -q
    whose lines were compared, 7.4 s cold in all. Before the fix each ``sum(...) == 1`` below fails: 0 lines.)"""
    import json

    assert cli.main(["precision", "fog", "-o", str(tmp_path / "q"), "--quick", "-q"]) == 0
    quiet = capsys.readouterr().out.splitlines()
    for start in ("mean errors: ", "fig. 10 (front_to_back): buffer 8..24 bits, max error ",
                  "fig. 10 (back_to_front): ", "fig. 11: ", "figs. 12-13: buffer sizes 8: ", "sqrt encoding: "):
        assert sum(line.startswith(start) for line in quiet) == 1, (start, quiet)
    # the lines say the numbers the run stored, formatted as rcq.analysis.precision_study's lines format them
    res = json.loads((tmp_path / "q" / "precision.json").read_text())
    for comp, c in res["fig10"]["curves"].items():
        assert f"fig. 10 ({comp}): buffer 8..24 bits, max error {c['max'][0]:.1f} -> {c['max'][-1]:.3f} LSB" in quiet
    sizes = ", ".join(f"{s['bits']}: {s['max_lsb']:.1f}" for s in res["fig12_13"])
    assert f"figs. 12-13: buffer sizes {sizes} LSB max error" in quiet, quiet
    assert f"{json.dumps(res['fig10']['max_within_1_lsb_from_bits'])} -> first buffer bits" in "\n".join(quiet)


def test_orbit_quiet_still_says_which_stored_frames_it_kept_or_discarded(tmp_path, monkeypatch, capsys):
    """User: ``rcq render anatomical.nii --orbit 4 -o turn.gif``, Ctrl-C after 2 frames; then ``rcq render
    anatomical.nii --orbit 4 --spp 2 -o turn.gif -q`` (other settings) and ``... -o spin.gif -q``. Before: -q
    dropped ``stored frames in .../.turn.gif.frames are of another render (spp changed): rendered again`` and
    ``an interrupted orbit's 2 frames (... MB) are in .../.turn.gif.frames: ...`` (findings, as sweep's
    earlier/ lines that review125 kept under -q), printing only ``rendered 4 views ...``. Now both are said
    under -q; the per-frame lines (``frame 1/4: azimuth ...``) still are not."""
    import importlib.util

    import rcq.scan.render as rs

    anatomical = str(tmp_path / "anatomical.nii")
    shutil.copy(os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                             "anatomical.nii"), anatomical)
    real_turn, calls = rs._turn, []

    def turn(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_turn(*a, **k)

    monkeypatch.setattr(rs, "_turn", turn)
    common = [anatomical, "--orbit", "4", "--res", "16"]
    assert cli.main(["render", *common, "-o", str(tmp_path / "turn.gif"), "-q"]) == 130
    capsys.readouterr()
    calls[:] = [0] * 10
    assert cli.main(["render", *common, "--spp", "2", "-o", str(tmp_path / "turn.gif"), "-q"]) == 0
    out = capsys.readouterr().out
    assert f"stored frames in {tmp_path / '.turn.gif.frames'} are of another render (" in out, out
    assert "): rendered again" in out and "frame 1/4" not in out, out
    # again interrupted after 2 frames, then another movie name beside it
    calls[:] = []
    assert cli.main(["render", *common, "-o", str(tmp_path / "turn.gif"), "-q"]) == 130
    capsys.readouterr()
    calls[:] = [0] * 10
    assert cli.main(["render", *common, "-o", str(tmp_path / "spin.gif"), "-q"]) == 0
    out = capsys.readouterr().out
    assert ("an interrupted orbit's 2 frames (" in out and f"are in {tmp_path / '.turn.gif.frames'}: its command "
            f"(-o {tmp_path / 'turn.gif'}) resumes it" in out), out
    assert "frame 1/4" not in out


def test_compare_quiet_keeps_the_note_of_volpaths_cost(tmp_path, capsys, monkeypatch):
    """User: ``rcq compare absorb -o DIR --quick --res 4 -D scale=600 -q`` (a dense medium: volpath expected to
    make 154 null collisions a path, over the 100 that compare notes; the estimate is rcq.analysis.collisions',
    tested in test_review73/81/94/101). Before: the line ``NOTE: volpath is expected to make 154 null collisions
    a path ...: its renders will be slow`` went to the progress lines alone, so -q dropped it and compare.json's
    ``findings`` (review125) lacked it. Now it is a finding: in compare.json and printed with the report under
    -q, once."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the note is checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    import json

    out = tmp_path / "cmp"
    # (session 34: --res 4, was 8: volpath's dense renders were most of the test's time; the estimate is per path)
    rc = cli.main(["compare", "absorb", "-o", str(out), "--quick", "--res", "4", "-D", "scale=600", "-q"])
    assert rc in (0, 1)
    said = capsys.readouterr().out
    notes = [line for line in said.splitlines() if line.startswith("NOTE: volpath is expected to make ")]
    assert len(notes) == 1 and notes[0].endswith(": its renders will be slow"), said
    findings = json.loads((out / "compare.json").read_text())["findings"]
    assert notes[0] in findings, findings
    nulls = json.loads((out / "compare.json").read_text())["volpath_null_collisions"]
    assert nulls["mean_per_path"] > 100 and f"make {nulls['mean_per_path']:.3g} null collisions a path" in notes[0]


def _nifti_with_sform_code(path, qform_code: int, sform_code: int, zero_sform: bool = True):
    """A 4x5x6 NIfTI-1 whose qform places voxel (i, j, k) at (10 + 2i, 20 + 3j, 30 + 4k) mm (RAS), its header's
    codes then set to ``qform_code`` / ``sform_code`` and (``zero_sform``) its srow_x, srow_y, srow_z (bytes
    280 to 327 of the NIfTI-1 header; the codes are the int16s at 252 and 254) zeroed, as a converter that sets
    sform_code alone writes it (nibabel's own save would fill the sform from the affine)."""
    import struct

    import nibabel as nib

    q = np.diag([2.0, 3.0, 4.0, 1.0])
    q[:3, 3] = [10.0, 20.0, 30.0]
    img = nib.Nifti1Image(np.arange(120, dtype=np.float32).reshape(4, 5, 6), q)
    img.set_qform(q, code=1)
    nib.save(img, str(path))
    b = bytearray(path.read_bytes())
    b[252:256] = struct.pack("<hh", qform_code, sform_code)
    if zero_sform:
        b[280:328] = bytes(48)
    path.write_bytes(bytes(b))


def test_a_nifti_with_an_empty_sform_says_it_is_placed_by_its_qform(tmp_path):
    """User: ``rcq render scan.nii -o out.png`` of a NIfTI whose sform_code is 2 (aligned) and whose sform is all
    zero (qform_code 1). nibabel gives it a zero affine; ITK's reader takes the qform. Before: placed by the
    qform (origin (10, 20, 30) mm, axes x, y, z, spacing 2, 3, 4) with nothing said. Now the same placement and
    a warning: ``scan '.../scan.nii': its header's sform_code is 2 (aligned) but its sform matrix (srow_x,
    srow_y, srow_z) is all zero: placed by its qform (qform_code 1, scanner), as ITK's reader (3D Slicer's)
    does; nibabel (FSL, SPM, nilearn) gives such a file a zero affine. ...``."""
    import warnings

    import nibabel as nib
    import SimpleITK as sitk

    from rcq.io.readers import read_scan

    path = tmp_path / "scan.nii"
    _nifti_with_sform_code(path, 1, 2)
    assert not np.any(nib.load(str(path)).affine[:3, :3])  # nibabel's zero affine: the case is what it says
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    said = [str(x.message) for x in w if "sform" in str(x.message)]
    assert said == [f"scan {str(path)!r}: its header's sform_code is 2 (aligned) but its sform matrix (srow_x, "
                    "srow_y, srow_z) is all zero: placed by its qform (qform_code 1, scanner), as ITK's reader "
                    "(3D Slicer's) does; nibabel (FSL, SPM, nilearn) gives such a file a zero affine. If the qform "
                    "is not the scan's placement, write its sform (nibabel: img.set_sform(affine, code=1)), or set "
                    "sform_code to 0"], [str(x.message) for x in w]
    # the placement kept: the qform's, written by hand above, and ITK's (LPS: x and y negated)
    np.testing.assert_array_equal(scan.spacing, [2.0, 3.0, 4.0])
    np.testing.assert_array_equal(scan.origin, [10.0, 20.0, 30.0])
    np.testing.assert_array_equal(scan.direction, np.eye(3))
    itk = sitk.ReadImage(str(path))
    assert itk.GetOrigin() == (-10.0, -20.0, 30.0) and itk.GetDirection() == (-1, 0, 0, 0, -1, 0, 0, 0, 1)


@pytest.mark.parametrize("qform_code, sform_code, zero", [(1, 0, True), (1, 2, False), (1, 1, False)])
def test_a_nifti_with_its_sform_or_without_one_says_nothing_of_it(tmp_path, qform_code, sform_code, zero):
    """sform_code 0 (the qform is the placement by NIfTI's own rule), or an sform that is filled in: no
    warning of the sform, and the same placement."""
    import warnings

    from rcq.io.readers import read_scan

    path = tmp_path / "scan.nii"
    _nifti_with_sform_code(path, qform_code, sform_code, zero)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        scan = read_scan(str(path))
    assert not [str(x.message) for x in w if "sform" in str(x.message)]
    np.testing.assert_array_equal(scan.origin, [10.0, 20.0, 30.0])
    np.testing.assert_array_equal(scan.spacing, [2.0, 3.0, 4.0])


def test_the_negative_sigma_t_warning_is_said_once_per_grid_of_a_scene():
    """User: the volumetric tutorial's loop in physical mode without its ``dr.clip`` line (Adam, lr 0.2, on a
    0.1-scaled blob towards a bright target: voxels below 0 from the first step on). Before: ``the sigma_t grid
    holds negative values (min -0.195) ...`` at every render whose grid went below 0, each with its own minimum,
    so Python's once-per-text did not hold it back: 5 warnings in 6 steps (min -0.195, -0.329, -0.433, -0.517,
    -0.589). Now once for the grid's key in that scene (``min -0.195; said once for
    'object.interior_medium.sigma_t.data' of this scene, not at each later step``, the clip named); another
    scene of the same key says it again."""
    import warnings

    import drjit as dr
    import mitsuba as mi

    T = mi.ScalarTransform4f
    key = "object.interior_medium.sigma_t.data"
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7 - 0.5
    blob = (0.05 + 0.9 * np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.04)).astype(np.float32) * 0.1

    def scene_of(data):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast"},
            "object": {"type": "cube", "bsdf": {"type": "null"},
                       "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                                    "sigma_t": {"type": "gridvolume", "to_world": T().translate(-1).scale(2.0),
                                                "grid": mi.VolumeGrid(mi.TensorXf(data[..., None]))}}},
            "emitter": {"type": "constant"}})

    sensor = mi.load_dict({
        "type": "perspective", "fov": 45, "to_world": T().look_at(target=[0, 0, 0], origin=[0, 0, 4], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": 16, "height": 16, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": 4}})

    def said_in(scene, steps):
        params = mi.traverse(scene)
        opt = mi.ad.Adam(lr=0.2)
        opt[key] = params[key]
        params.update(opt)
        minima = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("default")  # Python's own rule: a text said once (where it is the same)
            for it in range(steps):
                img = mi.render(scene, params, sensor=sensor, spp=1, seed=it)
                dr.backward(dr.mean(dr.square(img - 2.0), axis=None))
                opt.step()
                params.update(opt)
                minima.append(float(np.min(np.array(opt[key]))))
        return [str(w.message) for w in caught if "holds negative values" in str(w.message)], minima

    scene = scene_of(blob)
    said, minima = said_in(scene, 6)
    assert sum(m < 0 for m in minima[:-1]) >= 2 and len({round(m, 6) for m in minima if m < 0}) >= 2, minima
    assert len(said) == 1, said
    assert said[0].startswith("the sigma_t grid holds negative values (min ") and \
        f"said once for {key!r} of this scene" in said[0] and f"opt[{key!r}] = dr.clip(opt[{key!r}], 0, ...)" in said[0]
    again, _ = said_in(scene_of(blob), 2)  # a scene of its own: said for it
    assert len(again) == 1, again


def test_a_nifti_with_an_empty_sform_and_no_qform_is_refused_saying_why(tmp_path):
    """The same file with qform_code 0: nothing places it (ITK's reader refuses it: 'No orthonormal definition
    found'). Before: ``its affine is singular ([[0.0, 0.0, 0.0], ...]): its voxels have no volume; fix the
    header's sform or qform``, the zero matrix unexplained. Now it says the sform_code is 2 with an all-zero
    sform and qform_code 0, and how to fix it."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path = tmp_path / "scan.nii"
    _nifti_with_sform_code(path, 0, 2)
    with pytest.raises(SceneError) as exc:
        read_scan(str(path))
    said = str(exc.value)
    assert ("its sform_code is 2 but its sform matrix, srow_x, srow_y, srow_z, is all zero, and its qform_code is "
            "0: no placement is set") in said and "img.set_sform(affine, code=1)" in said, said


class _InlineExecutor:
    """A stand-in for a Dask cluster (as in test_review125): each task run here, one after another."""

    def __init__(self, workers=None, scheduler=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def close(self, exc=None):
        pass

    def run(self, fn, specs):
        for i, spec in enumerate(specs):
            yield i, fn(spec)


def test_study_quiet_says_which_section_was_redone_and_why(tmp_path, monkeypatch, capsys):
    """User: ``rcq study -o out --quick -q``, then (after an rcq update, which changes a section's key) the same
    command again. Before: -q dropped the line ``[4/10] ... (0 s) (redone: rcq changed)``: nothing said why a
    section was run again rather than kept. Now it is said under -q; the kept sections' lines are not (the
    last line counts them). The sections are stand-ins (each says it took 0 s), run through the --workers path."""
    import json

    from rcq.analysis import distribute, study

    def run_section(spec):
        return {"section": {"title": spec["name"], "text": "", "images": [], "numbers": {}},
                "claims": [], "seconds": 0.0, "files": {}}

    monkeypatch.setattr(distribute, "Started", _InlineExecutor)
    monkeypatch.setattr(study, "run_section", run_section)
    out = tmp_path / "study"
    args = ["study", "-o", str(out), "--quick", "--workers", "2", "-q"]
    assert cli.main(args) == 0
    first = capsys.readouterr().out.strip().splitlines()
    assert len(first) == 1, first  # the last line alone: nothing redone
    name = study.SECTIONS[3]
    ckpt = out / ".sections" / f"{name}-quick.json"
    saved = json.loads(ckpt.read_text(encoding="utf-8"))
    saved["key"]["rcq"] = "0.0.0-other"
    ckpt.write_text(json.dumps(saved), encoding="utf-8")
    assert cli.main(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[:-1] == [f"[4/{len(study.SECTIONS)}] {name} (0 s) (redone: rcq changed)"], lines
    assert "done before, kept" not in "\n".join(lines)


def test_a_png_named_jpg_and_a_jpeg_named_png_are_still_read(files, tmp_path):
    """Pillow reads a PNG or a JPEG by its bytes: fit read them whatever the name before this change, and still
    does (the refusal above is for an EXR, a text file, ...). A CMYK JPEG named .png is taken as a JPEG (its
    C, M, Y, K made R, G, B by Pillow), by its bytes: before, by the name, its four channels were read as RGBA
    and refused as 'not fully opaque'."""
    from PIL import Image

    sensor = load_scene(scene_path("demo.xml"), res=24).sensors()[0]
    (tmp_path / "png.jpg").write_bytes((files / "real.png").read_bytes())
    a, b = fit.read_targets([str(files / "real.png"), str(tmp_path / "png.jpg")], [sensor, sensor])
    np.testing.assert_array_equal(a, b)
    rgb = (np.random.default_rng(1).random((24, 24, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb).convert("CMYK").save(tmp_path / "cmyk.jpg")
    (tmp_path / "cmyk.png").write_bytes((tmp_path / "cmyk.jpg").read_bytes())
    a, b = fit.read_targets([str(tmp_path / "cmyk.jpg"), str(tmp_path / "cmyk.png")], [sensor, sensor])
    np.testing.assert_array_equal(a, b)
