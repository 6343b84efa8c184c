"""Review 78: follow-ups to ``rcq compare`` (review73): a way past its dense-medium refusal and a cheaper
volpath, a warning before ``rcq render`` starts volpath on a dense medium, a way to compare the media of a
scene with a backdrop, and its report's lines said once."""

import json
import os
import subprocess
import sys
import time

import pytest

import rcq.scenes
from rcq.errors import OptionError
from tests.conftest import no_figures


def _absorb(tmp_path):
    """The bundled absorb.xml copied into tmp_path (its grid by absolute path)."""
    with open(rcq.scenes.path("absorb.xml"), encoding="utf-8") as fh:
        text = fh.read()
    data = os.path.join(os.path.dirname(rcq.scenes.path("absorb.xml")), "data", "absorb.vol")
    path = tmp_path / "absorb.xml"
    path.write_text(text.replace("data/absorb.vol", data), encoding="utf-8")
    return str(path)


def _rcq(args, cwd, timeout=60):
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "rcq", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)
    return proc, time.monotonic() - t0


@pytest.fixture
def here(capsys, monkeypatch):
    """:func:`_rcq`'s command called in this process (``rcq.cli.main``, in ``cwd``): what :func:`_rcq` gives, its
    ``returncode``, ``stdout`` and ``stderr`` (session 34: no Python started a command, 3 to 10 s each at a load of
    8; the module's other tests run the command line in a subprocess)."""
    from types import SimpleNamespace

    from rcq import cli

    def run(args, cwd, timeout=None):
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        t0 = time.monotonic()
        rc = cli.main([str(a) for a in args])
        cap = capsys.readouterr()
        return SimpleNamespace(returncode=rc, stdout=cap.out, stderr=cap.err), time.monotonic() - t0

    return run


# ---------------------------------------------------------------------------------------------------------
# 1. compare's dense-medium refusal: a way past it, and a cheaper volpath


# slow tier (session 34): [and the run] (the compare past the refusal, 9 paths a pixel); the default run keeps the
# refusal naming both flags in [refusal], and volpath's paths a pixel with --volpath-spp, by hand, in
# tests/test_review78.py::test_volpath_spp_counts_and_validation
@pytest.mark.parametrize("run", [pytest.param(False, id="refusal"),
                                 pytest.param(True, id="and the run", marks=pytest.mark.slow)])
def test_dense_refusal_names_its_override_and_the_cheaper_volpath(tmp_path, run, here):
    """A user compares absorb.xml at scale 3e4 (``rcq compare absorb.xml -D scale=3e4 --quick --res 8``):
    volpath's expected null collisions are 1.36e3 a path (mean over the medium's pixels), over the limit of
    1000, in compare's 596 paths a pixel. Before: refused, with no flag to run anyway nor one to lower volpath's
    596 paths. Now the refusal names ``--allow-slow-volpath`` and ``--volpath-spp N`` (1: 6 batches of 1 spp,
    the speed rows' 1 and the unlimited-depth render's 2: 9 paths a pixel), and with both the compare runs
    (about 5 s at 8x8) and PASSes, saying it ran on the estimate."""
    scene = _absorb(tmp_path)
    out = tmp_path / "out"
    proc, _ = here(["compare", scene, "-o", str(out), "-D", "scale=3e4", "--quick", "--res", "8"], tmp_path)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    err = proc.stderr
    assert "1.36e+03 null collisions a path" in err, err
    assert "--allow-slow-volpath" in err and "--volpath-spp" in err and "9 paths a pixel" in err, err
    assert not out.exists()
    if not run:
        return
    proc, took = here(["compare", scene, "-o", str(out), "-D", "scale=3e4", "--quick", "--res", "8",
                       "--volpath-spp", "1", "--allow-slow-volpath"], tmp_path)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    text = proc.stdout + proc.stderr
    assert "in compare's 9 paths a pixel" in text and "as --allow-slow-volpath asks" in text, text[-3000:]
    assert "volpath 6 x 1 spp" in text and "volpath  spp=1 " in text, text[-3000:]
    assert "volpath  spp=4 " not in text  # the speed rows' spp stop at --volpath-spp
    with open(out / "compare.json", encoding="utf-8") as fh:
        report = json.load(fh)
    assert report["volpath_samples"] == {"batches": 6, "spp": 1, "speed_spp": [1], "full_depth_spp": None,
                                         "given": 1}
    assert report["volpath_null_collisions"]["paths_per_pixel"] == 9


def test_volpath_spp_counts_and_validation(tmp_path, here):
    """The paths a pixel compare's volpath traces, by hand: --quick's 6 batches x 64 spp + the speed rows' 4 + 16
    + 64 + the unlimited-depth render's 2 x 64 = 596 (as review73 had it); with --volpath-spp 1: 6 + 1 + 2 = 9;
    with 16: 96 + (4 + 16) + 32 = 148; without --quick, 300: 8 x 300 + (4 + 16 + 64 + 256 + 300) + 4 x 300 =
    4240. A --volpath-spp of 0, -3 or 1.5 is a usage error naming the flag (before: "unrecognized arguments");
    run_compare's volpath_spp of 0, True or 2.0 an OptionError naming it, before anything is loaded."""
    from rcq.analysis.compare import run_compare, volpath_paths

    assert volpath_paths(True) == 596
    assert volpath_paths(True, 1) == 9
    assert volpath_paths(True, 16) == 148
    assert volpath_paths(False, 300) == 4240
    for bad in ("0", "-3", "1.5"):  # (session 36: in this process, `here`: the usage error is argparse's)
        proc, _ = here(["compare", "absorb", "-o", str(tmp_path / "o"), "--volpath-spp", bad], tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert "--volpath-spp" in proc.stderr and "positive integer" in proc.stderr, proc.stderr
        assert "unrecognized" not in proc.stderr
    for bad in (0, True, 2.0):
        with pytest.raises(OptionError, match=r"volpath_spp \(--volpath-spp\) must be a whole number"):
            run_compare(str(tmp_path / "missing.xml"), str(tmp_path / "o"), volpath_spp=bad)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------------------
# 4. compare's report: each line once


@pytest.mark.parametrize("quiet", [False, True])
def test_compare_says_each_report_line_once(tmp_path, quiet, here, monkeypatch):
    """``rcq compare absorb --quick --res 8`` (about 6 s). Before: the offsets' line, the coverage line
    ("errors: RMSE, max, PSNR and FLIP over the whole 8x8 frame ...") and the volpath rows' reference line came
    twice each, once as progress (stderr) and once under the table (stdout). Now once each; with --quiet (no
    progress) once each, under the table. (Session 34: --quiet's run in this process, whose stdout and stderr
    capsys holds whole; session 37: the other too, 7.1 s cold in a subprocess: its progress lines go to
    ``sys.stderr`` as plain lines (not a terminal), the stream a user's terminal gets, and capsys holds it whole.)"""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    args = ["compare", "absorb", "-o", str(tmp_path / "o"), "--quick", "--res", "8"] + (["-q"] if quiet else [])
    proc, _ = here(args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout + proc.stderr
    for line in ("volpath's ray offsets at null interfaces", "errors: RMSE, max, PSNR and FLIP over the whole 8x8",
                 "volpath rows' reference: raycast f=16"):
        assert text.count(line) == 1, (line, text)
        if quiet:
            assert line in proc.stdout
    assert text.count("method   setting") == 1


# ---------------------------------------------------------------------------------------------------------
# 3. a backdrop behind the medium: compare the media alone

_BACKDROP_SCENE = """<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>
            <rfilter type="box"/></film>
    </sensor>
    LIGHT
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <float name="scale" value="2"/>
            <rgb name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="GRID"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world"><translate value="-1, -1, -1"/><scale value="2"/></transform>
            </volume>
        </medium>
    </shape>
    <shape type="rectangle" id="backdrop">
        <transform name="to_world"><scale value="5"/><translate value="0, 0, -2"/></transform>
        BACKDROP
    </shape>
</scene>
"""
_SKY = '<emitter type="constant"><rgb name="radiance" value="1"/></emitter>'


def _backdrop(tmp_path, light=_SKY, backdrop='<bsdf type="diffuse"/>'):
    """A cube on [-1, 1]^3 holding an 8^3 blob (scale 2, albedo 0) seen from z = 4 (fov 30, 8x8: at the cube's
    front face, 3 away, the view spans +-tan(15 deg) x 3 = +-0.80, inside the face's +-1, so every pixel's ray
    meets the cube), a 10x10 rectangle at z = -2 behind it filling the view, and ``light``."""
    import mitsuba as mi
    import numpy as np

    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0 - 0.5
    mi.VolumeGrid(np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.1).astype(np.float32)[..., None]).write(
        str(tmp_path / "blob.vol"))
    path = tmp_path / "backdrop.xml"
    path.write_text(_BACKDROP_SCENE.replace("GRID", str(tmp_path / "blob.vol")).replace("LIGHT", light)
                    .replace("BACKDROP", backdrop), encoding="utf-8")
    return str(path)


# slow tier (session 34): [and the run] (the compare with --media-only, its PASS); the default run keeps the refusal
# naming --media-only in [refusal], and a --media-only compare that leaves shapes out, says so by name and records
# them in compare.json in tests/test_review90.py::test_media_only_leaves_out_shapes_of_included_files_and_instances
@pytest.mark.parametrize("run", [pytest.param(False, id="refusal"),
                                 pytest.param(True, id="and the run", marks=pytest.mark.slow)])
def test_media_only_compares_the_medium_in_front_of_a_backdrop(tmp_path, run, here):
    """A user's scene: a medium in a cube that fills the view (8x8), a diffuse rectangle ('backdrop') behind it
    filling the view too, a white sky. Before: ``rcq compare backdrop.xml --quick --res 8`` refused ("every
    pixel that sees a medium also sees a shape raycast does not draw ... remove it"), and the only way was to
    edit a copy of the scene. Now the refusal names ``--media-only``; with it both renders leave the rectangle
    out, the report says so ("leave out 1 shape(s) ... 'backdrop' (Rectangle)", compare.json's media_only),
    and none of the 64 pixels the medium covers is left out of the agreement (without the flag all 64 would be:
    the refusal), which PASSes."""
    scene = _backdrop(tmp_path)
    out = tmp_path / "out"
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw: the
    # code before, surfaces=none, in the subprocess)
    proc, _ = here(["compare", scene, "-o", str(out), "--quick", "--res", "8", "--raycast", "surfaces=none"],
                   tmp_path)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "also sees a shape raycast does not draw" in proc.stderr and "--media-only" in proc.stderr, proc.stderr
    if not run:
        return
    proc, took = here(["compare", scene, "-o", str(out), "--quick", "--res", "8", "--media-only"], tmp_path)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    text = proc.stdout + proc.stderr
    assert text.count("--media-only: both renders") == 1, text
    assert "leave out 1 shape(s)" in text and "'backdrop' (Rectangle)" in text, text
    assert "left out of the agreement" not in text, text
    assert "the medium covers 64 of its 64 pixels" in text, text
    with open(out / "compare.json", encoding="utf-8") as fh:
        report = json.load(fh)
    assert report["media_only"] == {"dropped": ["'backdrop' (Rectangle)"]}
    assert "undrawn_shapes" not in report


def test_media_only_refuses_where_the_backdrop_is_the_only_light(tmp_path, here):
    """The same scene lit by its backdrop alone (an area emitter on the rectangle, no sky): --media-only would
    leave both images 0 (a test passing whatever raycast does). Refused, naming the shape and what to do, before
    anything is rendered."""
    scene = _backdrop(tmp_path, light="", backdrop='<emitter type="area"><rgb name="radiance" value="1"/></emitter>')
    proc, _ = here(["compare", scene, "-o", str(tmp_path / "out"), "--quick", "--res", "8", "--media-only"],
                   tmp_path)  # (session 36: in this process; the refusal is compare's, not the interpreter's)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "the scene's only light" in proc.stderr and "'backdrop' (Rectangle, an area light)" in proc.stderr, \
        proc.stderr
    assert not (tmp_path / "out").exists()


def test_media_only_xml_keeps_media_and_invisible_shapes():
    """What _media_only keeps, by hand: a shape with an interior (a <medium> nested or a <ref>), an exterior ref,
    a null-BSDF sphere (nested, or a <ref> to a top-level null bsdf) without an emitter; and what it drops: a
    diffuse rectangle, a null-BSDF rectangle that is an area light, a shape with a <ref> to a diffuse bsdf."""
    import xml.etree.ElementTree as ET

    from rcq.io.scene import _media_only

    text = """<scene version="3.0.0"><bsdf type="null" id="nb"/><bsdf type="diffuse" id="db"/>
    <medium type="homogeneous" id="m"/>
    <shape type="cube" id="k1"><bsdf type="null"/><medium type="homogeneous" name="interior"/></shape>
    <shape type="cube" id="k2"><ref id="nb"/><ref id="m" name="interior"/></shape>
    <shape type="sphere" id="k3"><ref id="nb"/><ref id="m" name="exterior"/></shape>
    <shape type="sphere" id="k4"><bsdf type="null"/></shape>
    <shape type="sphere" id="k5"><ref id="nb"/></shape>
    <shape type="rectangle" id="d1"><bsdf type="diffuse"/></shape>
    <shape type="rectangle" id="d2"><bsdf type="null"/><emitter type="area"/></shape>
    <shape type="rectangle" id="d3"><ref id="db"/></shape>
    </scene>"""
    kept = [el.get("id") for el in ET.fromstring(_media_only(text)) if el.tag == "shape"]
    assert kept == ["k1", "k2", "k3", "k4", "k5"]


# ---------------------------------------------------------------------------------------------------------
# 2. rcq render: volpath on a dense medium, said before it starts


def test_render_warns_before_volpath_starts_on_a_dense_medium(tmp_path, here, monkeypatch, capsys):
    """``rcq render absorb.xml -D integrator=volpath -D scale=1e7 -D res=32 --spp 64`` (review73's case: 1.06e4
    null collisions a path, 5.6e8 in the 32 x 32 x 64 paths, minutes of one kernel). Before: nothing was said,
    and the render started. Now a warning comes on stderr before the render starts (the test's hook, where the
    render starts, takes what was said and then stops it), giving the expected count, the time (here "at least 5
    minutes" at 2 million a second; since review81 a range, 3 to 38 minutes) and what to do: --integrator
    raycast, a lower scale, fewer samples (--spp). (Session 36: in this process, ``here``; before, a child whose
    hook printed RENDERING, killed there.)"""
    import rcq.io.scene as s

    scene = _absorb(tmp_path)
    said = []
    check = s.check_scene

    def started(*a, **k):  # the render's last step before mi.render
        check(*a, **k)
        said.append(capsys.readouterr().err)
        raise KeyboardInterrupt

    monkeypatch.setattr(s, "check_scene", started)
    proc, _ = here(["render", scene, "-o", str(tmp_path / "vp.exr"), "-D", "integrator=volpath", "-D", "scale=1e7",
                    "-D", "res=32", "--spp", "64"], tmp_path)
    assert len(said) == 1 and proc.returncode == 130, (proc.returncode, said, proc.stderr[-2000:])
    text = "".join(said)
    assert "rcq: warning: volpath is expected to make" in text, text
    assert "null collisions a path" in text and "at 32x32 and 64 spp" in text and "minutes" in text, text
    assert "--integrator raycast" in text and "scale" in text and "--spp N" in text, text


def test_render_warning_estimate_and_silence():
    """The warning's figures and where it is silent. absorb.xml at scale 1e7 and 32x32, volpath at 64 spp:
    1.06e4 null collisions a path over the pixels that see the medium (compare's figure at 8x8: 7.28e3), and
    the total is the mean over the film times 32 x 32 x 64 paths (5.6e8); at 16 spp a quarter of it. Silent:
    raycast on the same scene (no null collisions), volpath on it at 8x8 and 1 spp (64 paths of 7e3: 0.2 s at
    2e6 a second, under the 60 s the warning waits for), and volpath and prbvolpath at fog.xml's own film and
    sample count (of the bundled scenes fog.xml makes the most, 170 a path, 0.08 s at its 64x64 and 1 spp; the
    others in the slow tier's test_render_warning_silent_on_every_bundled_scene)."""
    import mitsuba as mi

    from rcq.analysis.collisions import render_estimate, render_warning
    from rcq.io.scene import load_scene_with

    vp = mi.load_dict({"type": "volpath"})
    dense = load_scene_with(rcq.scenes.path("absorb.xml"), {"scale": "1e7", "res": "32"})
    e64, e16 = render_estimate(dense, 64), render_estimate(dense, 16)
    assert 3e3 < e64["per_path"] < 2e4, e64
    assert e64["pixels"] == (32, 32) and e64["majorant"] == pytest.approx(1e7, rel=1e-6)
    assert e16["total"] == pytest.approx(e64["total"] / 4, rel=1e-12)
    assert e64["total"] <= e64["per_path"] * 32 * 32 * 64  # the film's mean counts the rays missing the box as 0
    warning = render_warning(dense, vp, 64)
    assert warning is not None and f"{e64['per_path']:.3g} null collisions a path" in warning
    assert render_warning(dense, mi.load_dict({"type": "raycast"}), 64) is None
    small = load_scene_with(rcq.scenes.path("absorb.xml"), {"scale": "1e7", "res": "8"})
    assert render_warning(small, vp, 1) is None
    _silent_on_bundled_scenes(("fog",))  # (session 36: the bundled scene of the most null collisions; the others:
    # test_render_warning_silent_on_every_bundled_scene, slow tier)
    assert render_warning(dense, mi.load_dict({"type": "prbvolpath"}), 64).startswith("prbvolpath is expected")


def _silent_on_bundled_scenes(names):
    import mitsuba as mi

    from rcq.analysis.collisions import render_warning
    from rcq.io.scene import load_scene_with

    for name in names:
        scene = load_scene_with(rcq.scenes.path(f"{name}.xml"))
        spp = scene.sensors()[0].sampler().sample_count()
        for integrator in (mi.load_dict({"type": "volpath"}), mi.load_dict({"type": "prbvolpath"})):
            assert render_warning(scene, integrator, spp) is None, (name, integrator)


# slow tier (session 36): the default run keeps the warning silent on fog.xml, the bundled scene whose volpath makes
# the most null collisions (170 a path), in ::test_render_warning_estimate_and_silence
@pytest.mark.slow
def test_render_warning_silent_on_every_bundled_scene():
    """volpath and prbvolpath at each bundled scene's own film and sample count: no warning."""
    _silent_on_bundled_scenes(("absorb", "demo", "fog", "iso", "layers", "mni", "scatter", "selfocc"))
