r"""A user's review of the documentation as the specification: every command and snippet of the README, every
``--help`` and the options table tried as written, each number, name, default and range checked against what
the software does. Each test's docstring says what the user did, what happened before and what happens now."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

from rcq import cli
from rcq.errors import OptionError
from rcq.options import BY_NAME, RaycastOptions, markdown_table
from tests.conftest import no_figures

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def test_the_termination_range_printed_is_the_one_enforced(capsys):
    """The README's option table (and the plugin's ``.. pluginparameters::``) gave ``termination`` as
    "0 to 1", and a value out of range was refused with "'termination' must lie in [0, 1] (got 1.5)"; a user
    who then gave 1, the end both name, was refused again, by another rule ("must be below 1"). Now the
    range is declared half-open: the table says "0 to below 1", every refusal says "[0, 1)" (1 with the
    reason), and the values at the ends of each other option's printed range are taken."""
    assert "| `termination` | float | 0 to below 1 |" in markdown_table()
    for bad in (1.0, 1.5, -0.1):
        with pytest.raises(OptionError, match=re.escape("'termination' must lie in [0, 1) (got")):
            RaycastOptions(termination=bad)
    assert RaycastOptions(termination=0.999).termination == pytest.approx(0.999)
    rc = cli.main(["render", "demo", "-D", "res=8", "--raycast", "termination=1", "-o", "/nonexistent/x.exr"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rcq: error: --raycast termination=1: 'termination' must lie in [0, 1) "
                                      "(got 1.0)"), err
    # every other numeric option takes both ends of the range the table prints (a TF or a mode where needed)
    window = {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}
    needs = {"tf_alpha": window, "tf_color": window, "tf_outside_color": window,
             "storage_bits": {**window, "order": "pre"}, "preintegration_table": {**window, "order": "preintegrated"},
             "opacity_unit_distance": window}
    for o in BY_NAME.values():
        if o.lo is None or o.hi_open:
            continue
        for end in (o.lo, o.hi):
            value = int(end) if o.type == "integer" else (end,) * 3 if o.type == "rgb" else end
            assert getattr(RaycastOptions(**needs.get(o.name, {}), **{o.name: value}), o.name) == value


def test_alpha_with_an_exr_output_gives_the_png_beside_it_the_opacity(tmp_path, capsys):
    """``rcq render demo -o x.exr --alpha --raycast opacity_aov=true``: the README says ``--alpha`` writes a
    PNG whose alpha channel is the volume's opacity, and for an EXR output a PNG is written beside it. That
    PNG's alpha was 255 in every pixel (16x16 demo: 256 of 256, where the EXR's opacity rounds to 255 in 9
    and to 0 in 190): ``--alpha`` was dropped without a word for an .exr. Now the PNG beside the EXR has the opacity as
    its alpha, as ``-o x.png --alpha`` writes it (the same bytes), and without the opacity AOV the command
    is refused, as for a .png, before anything is written."""
    from PIL import Image

    from rcq import io

    base = ["render", "demo", "-D", "res=16", "--alpha", "--raycast", "opacity_aov=true"]
    assert cli.main(base + ["-o", str(tmp_path / "x.exr")]) == 0
    assert cli.main(base + ["-o", str(tmp_path / "y.png")]) == 0
    beside = np.asarray(Image.open(tmp_path / "x.png"))
    opacity = io.read_exr(str(tmp_path / "x.exr"))[..., 3]
    assert beside.shape == (16, 16, 4) and (opacity < 0.5 / 255).sum() > 100
    np.testing.assert_array_equal(beside[..., 3], np.round(np.clip(opacity, 0, 1) * 255).astype(np.uint8))
    np.testing.assert_array_equal(beside, np.asarray(Image.open(tmp_path / "y.png")))
    capsys.readouterr()
    assert cli.main(["render", "demo", "-D", "res=16", "--alpha", "-o", str(tmp_path / "z.exr")]) == 2
    assert "opacity_aov=true" in capsys.readouterr().err
    assert not (tmp_path / "z.exr").exists() and not (tmp_path / "z.png").exists()


def test_a_misspelt_pose_key_is_refused_by_name(tmp_path, capsys):
    """``rcq fit demo target.exr --poses poses.json`` with a pose whose field of view was misspelt
    (``"fvo": 32``) fitted without a word, from a camera of 30 degrees (the default no document gave), not
    the 32 asked for; ``"fov": 0`` gave Mitsuba's "The horizontal field of view must be in the range [0,
    180]!" (0 is in that range), naming neither the pose nor ``--poses``. Now an unknown key is refused,
    naming it and the keys a pose takes with their defaults, and ``fov`` must lie in (0, 180), naming the
    pose; the README and ``--help`` give the defaults."""
    from rcq.analysis.fit import sensors_from_poses

    target = str(tmp_path / "t.exr")
    assert cli.main(["render", "demo", "-D", "res=8", "-o", target]) == 0
    pose = {"origin": [2.6, 1.6, 3.2], "target": [0, 0, 0], "up": [0, 1, 0]}
    for extra, says in (({"fvo": 32}, "fit: pose 1: unknown key(s) 'fvo'; a pose takes 'origin', 'target', 'up' "
                                      "(default [0, 0, 1]) and 'fov' (degrees, default 30)"),
                        ({"fov": 0}, "fit: pose 1: 'fov' must be a number of degrees in (0, 180) (got 0)"),
                        ({"fov": "wide"}, "fit: pose 1: 'fov' must be a number of degrees in (0, 180) (got 'wide')")):
        poses = tmp_path / "poses.json"
        poses.write_text(__import__("json").dumps([{**pose, **extra}]))
        capsys.readouterr()
        rc = cli.main(["fit", "demo", target, "-D", "res=8", "--poses", str(poses), "-o", str(tmp_path / "fit"),
                       "--iterations", "1", "-q"])
        err = capsys.readouterr().err
        assert rc == 2 and err.strip() == f"rcq: error: {says}", err
    assert not (tmp_path / "fit").exists()
    import mitsuba as mi

    like = mi.load_dict({"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}})
    (sensor,) = sensors_from_poses([{**pose, "fov": 32}], like)
    assert mi.traverse(sensor)["x_fov"][0] == pytest.approx(32.0)


def test_the_readme_scenes_section_names_every_bundled_scene():
    """The README's "Scenes" section listed six scenes (demo, layers, iso, fog, selfocc, absorb), while
    ``rcq scenes`` writes eight and ``rcq render NAME`` takes each: ``scatter`` (the scene the README's
    compare section names for single scattering) and ``mni`` (the study's real scan) were missing. Now the
    section names every scene of ``rcq.scenes.names()``."""
    import rcq.scenes

    text = open(README, encoding="utf-8").read()
    section = text.split("## Scenes (`scenes/`)", 1)[1].split("\n## ", 1)[0]
    missing = [n[:-4] for n in rcq.scenes.names() if f"`{n[:-4]}`" not in section]
    assert not missing, missing


def test_a_window_tfs_colours_have_their_range_in_the_table_and_the_option_named(capsys):
    """``tf_color`` and ``tf_outside_color`` had an empty "allowed" column in the README's option table, so a
    user gave a window TF a brighter-than-white colour (``--raycast tf_color=2,0,0`` on ``iso``): refused with
    "transfer function: 'color' must lie in [0, 1]", a range no table gave and a name the user had not
    written; ``tf_radius`` (refused at 0 and below) gave no range either. Now both colours are declared
    0 to 1 each (the table says so and the refusal names 'tf_color'), and tf_radius's text says > 0."""
    table = markdown_table()
    assert "| `tf_color` | rgb | 0 to 1 each |" in table and "| `tf_outside_color` | rgb | 0 to 1 each |" in table
    assert "(> 0)" in table.split("| `tf_radius` |", 1)[1].split("\n", 1)[0]
    rc = cli.main(["render", "iso", "-D", "res=8", "--raycast", "tf_color=2,0,0", "-o", "/nonexistent/x.exr"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rcq: error: --raycast tf_color=2,0,0: 'tf_color' must be one or three "
                                      "numbers in [0, 1] (got '2,0,0')"), err
    with pytest.raises(OptionError, match="'tf_outside_color' must be one or three numbers in"):
        RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.4, tf_outside_color=-0.5)


def test_device_checks_help_and_refusal_give_the_cpu_dry_run_that_works():
    """``python benchmarks/device_check.py --help`` said ``--quick``: "small sizes (a dry run on the CPU)";
    run as the help says on a machine without a GPU, ``device_check.py --quick`` printed "device_check: no
    CUDA device or driver on this machine" and exited 2: the dry run needs ``--variant llvm_ad_rgb`` too
    (as the script's docstring and BENCHMARKS.md say). Now the help of ``--quick`` and ``--variant`` and
    the refusal name the command that does the dry run."""
    import subprocess
    import sys

    script = os.path.join(os.path.dirname(README), "benchmarks", "device_check.py")
    help_text = subprocess.run([sys.executable, script, "--help"], capture_output=True, text=True, timeout=60).stdout
    # (review29 gave the dry run its own flag, --dry-run: the help and the refusal name it)
    assert "a dry run on the CPU: --dry-run" in " ".join(help_text.split())
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.CUDA):
        proc = subprocess.run([sys.executable, script, "--quick"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and "python benchmarks/device_check.py --dry-run" in proc.stdout, proc.stdout


def test_fits_start_says_the_forms_it_takes(tmp_path, capsys):
    """``rcq fit demo t.exr --start flatt`` (``flat`` misspelt) said "--start expects numbers separated by
    commas (got 'flatt')", as if only numbers were taken, and ``--start 2,0.5`` (a colour above 1) was
    refused by the TF ("transfer function: control point 1 (value 0): r must lie in [0, 1] (got 2)"),
    naming neither ``--start`` nor its range. Now both name the three forms ``--start`` takes (``flat``,
    ``scene``, COLOR,OPACITY in [0, 1]), before anything is written; 0.5,0.05 still fits."""
    target = str(tmp_path / "t.exr")
    assert cli.main(["render", "demo", "-D", "res=8", "-o", target]) == 0
    for start in ("flatt", "2,0.5", "0.5"):
        capsys.readouterr()
        rc = cli.main(["fit", "demo", target, "-D", "res=8", "--start", start, "-o", str(tmp_path / "fit"),
                       "--iterations", "1", "-q"])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("rcq: error: --start must be 'flat', 'scene' or COLOR,OPACITY (two "
                                          f"numbers in [0, 1], e.g. 0.5,0.05; got '{start}')"), err
    assert not (tmp_path / "fit").exists()
    assert cli.main(["fit", "demo", target, "-D", "res=8", "--start", "0.5,0.05", "-o", str(tmp_path / "fit"),
                     "--iterations", "1", "-q"]) == 0


def test_a_raw_file_without_its_layout_is_told_what_is_missing(tmp_path, capsys):
    """``rcq render ct.raw --dtype int16 -o x.png`` (the shape forgotten) said "scan 'ct.raw': not a known
    format (.nii, ..., .raw, .img, .bin, .dat or a DICOM folder)": a list that names .raw, for a .raw file.
    Now the refusal says raw voxels need their layout and which of shape and dtype is missing."""
    path = tmp_path / "ct.raw"
    np.zeros((4, 3, 2), dtype="<i2").tofile(path)
    for flags, missing in ((["--dtype", "int16"], "its shape is missing"), (["--shape", "2,3,4"], "its dtype is "
                           "missing"), ([], "its shape and dtype are missing")):
        capsys.readouterr()
        assert cli.main(["render", str(path), "-o", str(tmp_path / "x.png"), "--res", "8", *flags]) == 2
        err = capsys.readouterr().err
        assert "not a known format" not in err and f"raw voxels (.raw, .img, .bin, .dat) need their layout, and " \
            f"{missing}: give the shape (X, Y, Z) and the dtype (e.g. --shape 256,256,128 --dtype int16)" in err, err
    assert cli.main(["render", str(path), "-o", str(tmp_path / "x.png"), "--res", "8", "--shape", "2,3,4",
                     "--dtype", "int16"]) == 0


def test_a_preset_file_given_as_a_scenes_tf_says_what_to_do(tmp_path, capsys):
    """The README names the presets' files (``rcq/scan/presets/*.json``) and says a TF JSON file can be a
    scene's ``tf``. A user gave ``--raycast tf=.../ct-bone.json`` to an XML scene and got "transfer function
    JSON must be an object with a 'type' of 'linear', ...": the file has no 'type' because it is a preset
    (its TF under 'tf'), which the message did not say. Now the refusal says it is a preset, for
    ``--preset`` on a scan, and what a scene takes instead (the preset's 'tf' object as a file of its own;
    for a data-relative preset, render the scan with ``--preset``); following the advice renders."""
    import json

    import rcq.scan.presets as presets

    folder = os.path.dirname(presets.__file__)
    for name, says in (("ct-bone", "save the preset's 'tf' object as a file of its own"),
                       ("mr-generic", "this preset's values are percentiles of a scan's voxels, so render the "
                                      "scan with --preset")):
        capsys.readouterr()
        rc = cli.main(["render", "demo", "-D", "res=8", "--raycast", f"tf={folder}/presets/{name}.json",
                       "-o", str(tmp_path / "x.png")])
        err = capsys.readouterr().err
        assert rc == 2 and "this is a preset (a TF under 'tf', with 'units')" in err and says in err, err
    own = tmp_path / "bone_tf.json"
    own.write_text(json.dumps(json.load(open(f"{folder}/presets/ct-bone.json", encoding="utf-8"))["tf"]))
    assert cli.main(["render", "demo", "-D", "res=8", "--raycast", f"tf={own}", "-o", str(tmp_path / "x.png")]) == 0


def test_an_option_given_to_the_wrong_flag_is_told_the_right_one(tmp_path, capsys):
    """The README: ``-D`` fills the scene's defaults, ``--raycast`` sets raycast's options. A user swapped
    them. ``rcq render demo -D samples_per_voxel=8`` said the scene has no such default and listed them,
    but not that ``samples_per_voxel`` is a raycast option nor the flag that sets it; ``--raycast f=8``
    said "unknown option(s) 'f'; known: ..." (34 names), not that ``f`` is the scene's default. Now each
    refusal names the other flag with the user's value (``--raycast samples_per_voxel=8``, for a sweep
    ``--param``; ``-D f=8``), and following the advice renders."""
    out = str(tmp_path / "x.png")
    for argv, says in ((["-D", "samples_per_voxel=8"], "'samples_per_voxel' is a raycast option, not a default: "
                                                       "--raycast samples_per_voxel=8 (rcq sweep: --param "
                                                       "samples_per_voxel=8; Python: set_options)"),
                       (["--raycast", "f=8"], "rcq: error: --raycast 'f': not a raycast option but a <default> of "
                                              "'demo.xml': fill it with -D f=8")):
        capsys.readouterr()
        assert cli.main(["render", "demo", "-D", "res=8", *argv, "-o", out]) == 2
        err = capsys.readouterr().err
        assert says in err, err
    assert cli.main(["render", "demo", "-D", "res=8", "--raycast", "samples_per_voxel=8", "-o", out]) == 0
    assert cli.main(["render", "demo", "-D", "res=8", "-D", "f=8", "-o", out]) == 0


def test_the_empty_image_warning_holds_for_the_order_rendered(tmp_path, capsys):
    """``rcq render layers`` (the bundled fig. 3 scene, ``order="post"``) warned "no voxel falls where the
    transfer function has opacity: the image will be empty", while the image showed the layer (32x32: 30 %
    of the pixels above 0.01): the check classified the voxels alone, as ``pre`` does, whereas ``post``
    classifies the values trilinear between them (the window [69.2, 70.8] lies between the voxel values 69
    and 71: the README's "resample then classify shows the layer"). Now, under ``post`` and
    ``preintegrated``, where some cell's range of voxel values meets the TF's opacity, the warning says that
    only interpolated values reach it, in what share of the cells (3.1 % here), and that ``pre`` shows
    nothing; "the image will be empty" is said where no cell reaches it, and under ``pre`` (whose layers
    image is 0) by the voxels, as before."""
    from rcq import io
    from rcq.optics import transfer
    from rcq.scan.check import tf_warnings

    empty = "the image will be empty"
    between = "only values interpolated between voxels reach it (in 3.1% of the cells)"
    for order, warned in (("post", False), ("pre", True)):
        out = str(tmp_path / f"{order}.exr")
        capsys.readouterr()
        assert cli.main(["render", "layers", "-D", "res=32", "-D", f"order={order}", "-o", out]) == 0
        err = capsys.readouterr().err
        lit = float((io.read_exr(out)[..., :3].max(-1) > 0.01).mean())
        assert (empty in err) == warned and (between in err) != warned and (lit == 0.0) == warned, (order, lit, err)
    v = np.add.outer(np.arange(8), np.arange(8))[None].repeat(4, 0) * 2.0 + 1  # odd values 1 to 29
    window = transfer.WindowTF(7.2, 8.8)  # between the voxel values 7 and 9
    assert [w for w in tf_warnings(v, window) if "interpolated between voxels" in w and empty not in w]
    assert [w for w in tf_warnings(v, window, interpolated=False) if empty in w]
    assert [w for w in tf_warnings(v, transfer.WindowTF(40.0, 50.0)) if "nor any value between neighbouring "
            "voxels: the image will be empty" in w]  # above every value
    ramp = transfer.LinearTF([[0, 1, 1, 1, 0], [6, 1, 1, 1, 0], [6.5, 1, 1, 1, 0.5], [7, 1, 1, 1, 0], [99, 1, 1, 1, 0]])
    assert not [w for w in tf_warnings(v, ramp) if empty in w]  # opacity only near 6.5, a control point in (5, 7)


def test_composite_refuses_a_boolean_bit_count():
    """``rcq.composite(colors, alphas, accumulation_bits=True)`` (meaning "fixed point on") composited in a
    1-bit buffer without a word (True is 1 to Python): the colour of 5 white samples of opacity 0.3 came out
    1.0, against 0.832 in float. The integrator's option refuses a boolean for the same reason; now
    ``composite`` does too, naming the range; 1 itself is still taken."""
    import rcq

    alphas = np.full((1, 5), 0.3)
    colors = np.ones((1, 5, 3))
    for bad in (True, False, np.bool_(True)):
        with pytest.raises(OptionError, match=r"'accumulation_bits' must be an integer from 0 to 32 \(got"):
            rcq.composite(colors, alphas, accumulation_bits=bad)
    C, _ = rcq.composite(colors, alphas, accumulation_bits=1)
    assert set(np.unique(C)) <= {0.0, 0.5, 1.0}


def test_volume_tf_on_a_shape_without_an_id_says_to_give_it_one(tmp_path, capsys):
    """The README: ``volume_tf`` keys a volume's TF by its shape's id. A user gave it to a scene whose volume's
    shape has no id (``rcq render demo --raycast 'volume_tf={"vessels": ...}'``) and read "the volumes' shapes
    are ''": an empty name, not what to do. Now the refusal says how many volume shapes have no id and to
    give one in the scene; with ``id="vessels"`` on the demo's cube the same command renders."""
    import rcq.scenes

    tf = '{"vessels": {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.8}}'
    capsys.readouterr()
    assert cli.main(["render", "demo", "-D", "res=8", "--raycast", f"volume_tf={tf}", "-o",
                     str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err
    assert "are ''" not in err and "1 volume shape(s) without an id: give one in the scene (<shape type=\"...\" " \
        "id=\"name\">) to name it in 'volume_tf'" in err, err
    text = open(rcq.scenes.path("demo.xml"), encoding="utf-8").read().replace('<shape type="cube">',
                                                                              '<shape type="cube" id="vessels">')
    folder = os.path.dirname(rcq.scenes.path("demo.xml"))
    text = text.replace('value="data/demo.vol"', f'value="{folder}/data/demo.vol"')
    (tmp_path / "demo_id.xml").write_text(text, encoding="utf-8")
    assert cli.main(["render", str(tmp_path / "demo_id.xml"), "-D", "res=8", "--raycast", f"volume_tf={tf}", "-o",
                     str(tmp_path / "x.exr")]) == 0


def test_a_bundled_scenes_name_works_beside_a_folder_of_that_name(tmp_path, monkeypatch, capsys):
    """The README: ``rcq render demo -o out/demo.exr``, "a bundled scene by name, from anywhere". In a folder
    that holds a sub-folder ``demo`` (an earlier ``rcq sweep demo ... -o demo``) the same command said "-D
    fills an XML scene's <default>s; for a scan use --res ..." (without -D: "folder 'demo' holds no DICOM
    series"), and ``rcq sweep demo`` "'demo' is a scan, not an XML scene": the folder was taken for a DICOM
    series. Now a bundled scene's bare name is that scene unless a file of the name is there (``./demo``
    names the folder); a local ``demo.xml`` file still wins over the bundled one."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo").mkdir()
    assert cli.main(["render", "demo", "-D", "res=8", "-o", "x.exr"]) == 0
    assert cli.main(["sweep", "demo", "--param", "f=1,2", "-D", "res=8", "-o", "sw", "-q"]) == 0
    capsys.readouterr()
    assert cli.main(["render", "./demo", "-o", "y.png"]) == 2 and "holds no DICOM series" in capsys.readouterr().err
    assert cli.main(["scenes", "-o", "mine"]) == 0
    monkeypatch.chdir(tmp_path / "mine")
    text = open("demo.xml", encoding="utf-8").read().replace('<default name="res" value="512"/>',
                                                             '<default name="res" value="9"/>')
    open("demo.xml", "w", encoding="utf-8").write(text)
    assert cli.main(["render", "demo.xml", "-o", "z.exr"]) == 0 and "at 9x9" in capsys.readouterr().out


def test_a_folder_without_dicom_is_refused_in_one_line(tmp_path, capfd):
    """The README: "Every error is one line on stderr". ``rcq render empty_folder -o x.png`` (a folder is read
    as a DICOM series) printed ITK's own "WARNING: In .../itkGDCMSeriesFileNames.cxx, line 101" and
    "GDCMSeriesFileNames (0x...): No Series were found" (3 lines) before rcq's "folder ... holds no DICOM
    series". Now ITK's warnings are off while the series are listed: stderr is rcq's one line. (review318: in
    this process, ``capfd`` reading file descriptor 2, where ITK's C++ writes, with ITK's warnings on as in a
    fresh process, in place of a subprocess; with the switch planted away (SetGlobalWarningDisplay a no-op)
    ITK's three lines come before rcq's and this fails.)"""
    import SimpleITK as sitk

    (tmp_path / "scan").mkdir()
    shown = sitk.ProcessObject.GetGlobalWarningDisplay()
    sitk.ProcessObject.SetGlobalWarningDisplay(True)  # (ITK's default, what a fresh rcq starts with)
    try:
        capfd.readouterr()
        rc = cli.main(["render", str(tmp_path / "scan"), "-o", str(tmp_path / "x.png")])
        err = capfd.readouterr().err
    finally:
        sitk.ProcessObject.SetGlobalWarningDisplay(shown)
    assert rc == 2 and err.strip().splitlines() == [
        f"rcq: error: folder '{tmp_path / 'scan'}' holds no DICOM series"], err


def test_a_detached_header_without_its_data_file_names_it(tmp_path, capfd):
    """``rcq render scan.mhd`` whose ``ElementDataFile`` (``scan.raw``) was not copied along printed MetaIO's
    own "MetaImage: Read: Cannot open data file" and then "rcq: error: scan 'scan.mhd' could not be read:
    Reason: No such file or directory": two lines, and the missing file unnamed (the header exists). Now a
    ``.mhd`` or ``.nhdr`` whose data file is missing is refused before ITK reads it, in one line naming the
    file and where it was looked for; with the file beside it the scan renders. (review318: in this process,
    ``capfd`` reading file descriptor 2, where MetaIO's C++ writes, in place of a subprocess per header: two
    interpreter starts fewer.)"""
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(np.random.default_rng(0).random((6, 6, 6)).astype(np.float32))
    for ext in (".mhd", ".nhdr"):
        folder = tmp_path / ext[1:]
        folder.mkdir()
        sitk.WriteImage(img, str(folder / f"scan{ext}"))
        data = folder / "scan.raw"
        data.rename(folder / "kept.raw")
        capfd.readouterr()
        rc = cli.main(["render", str(folder / f"scan{ext}"), "-o", str(tmp_path / "x.png"), "--res", "8"])
        err = capfd.readouterr().err
        assert rc == 2 and err.strip().splitlines() == [
            f"rcq: error: scan '{folder / f'scan{ext}'}' names its data file 'scan.raw', which does not exist "
            f"(looked for '{data}'): put it beside the header or correct the header's file name"], err
        (folder / "kept.raw").rename(data)
        assert cli.main(["render", str(folder / f"scan{ext}"), "-o", str(folder / "x.png"), "--res", "8"]) == 0


def test_a_file_that_is_not_npy_is_not_called_a_pickle(tmp_path, capsys):
    """``rcq render scan.npy`` where scan.npy is not a .npy file at all (another format renamed, a truncated
    download) said "could not be read as a NumPy array: This file contains pickled (object) data. If you
    trust the file you can load it unsafely using the `allow_pickle=` keyword argument": NumPy's guess, and
    advice rcq offers no way to follow. Now a file without the .npy magic string is refused as not a .npy
    file, saying how to write one; an object array still gets NumPy's own reason."""
    bad = tmp_path / "scan.npy"
    bad.write_bytes(bytes(range(200)))
    assert cli.main(["render", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "pickle" not in err and "is not a NumPy .npy file (it does not begin with the .npy magic string); " \
        "write the volume with numpy.save, indexed [x, y, z]" in err, err
    np.save(tmp_path / "obj.npy", np.array([{}], dtype=object), allow_pickle=True)
    assert cli.main(["render", str(tmp_path / "obj.npy"), "-o", str(tmp_path / "x.png")]) == 2
    assert "Object arrays cannot be loaded" in capsys.readouterr().err
