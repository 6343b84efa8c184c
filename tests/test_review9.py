r"""A user's review of the command-line workflows on scenes written Mitsuba-style (a film with
``pixel_format`` ``rgba`` or ``luminance``, a crop window, several sensors), resumed and interrupted runs,
and the reports they write. Each test's docstring says what the user did, what happened before and what
happens now, with the numbers measured."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rcq.cli import main
from rcq.io.volfile import write_vol
from tests.conftest import homogeneous_cube_xml, no_figures


def _blob(n=10):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.exp(-((x - .4) ** 2 + (y - .5) ** 2 + (z - .6) ** 2) / 0.06).astype(np.float32)


def _scene(folder, *, integrator='<integrator type="raycast"/>', medium="", film="", res=16, name="s.xml"):
    """A scene file in ``folder``, Mitsuba-style: a cube medium on ``data/blob.vol`` under a constant sky,
    its film ``res`` pixels square with ``film``'s extra properties."""
    (folder / "data").mkdir(parents=True, exist_ok=True)
    write_vol(str(folder / "data" / "blob.vol"), _blob())
    text = f"""<scene version="3.0.0">
    <default name="spp" value="2"/>
    <default name="res" value="{res}"/>
    {integrator}
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/><integer name="height" value="$res"/>
            {film}
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1, 0.8, 0.6"/></emitter>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            {medium}
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/blob.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>
"""
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def test_compare_on_an_rgba_film_leaves_the_alpha_channel_out_of_the_multiple_scattering(tmp_path, capsys, monkeypatch):
    """A user compares a scattering scene (albedo 0.5, scale 3, a constant sky) whose film has
    ``pixel_format="rgba"``, as Mitsuba users write for compositing. The report said "multiple scattering
    left out: 9.1 % of the light" (``compare.json``: ``mean_full`` 0.800), where the same scene with an RGB
    film says 0.8 % (``mean_full`` 0.733): the unlimited-depth volpath image's mean was taken over its four
    channels, the film's alpha (1 in every pixel) among them, and the max_depth=2 image's over RGB. Now
    both over RGB.

    Session 37 (one compare, not two: 9.4 s cold): the rgba film's ``mean_full`` against its twin, Mitsuba's own
    volpath (unlimited depth) on the same file at 8^2, 64 spp, its mean over R, G, B alone: measured 0.733
    against the twin's 0.729 to 0.736 over seeds 0 to 3 (its spread about 0.003; compare's own render 128 spp).
    The fault (alpha's 1 in the mean) gives (3 * 0.733 + 1) / 4 = 0.800, 0.067 above: the bound 0.02 between.
    And relative_missing 0.0078 (the RGB film's 0.8 %) under 0.05, where the fault's is 1 - 0.727 / 0.800 = 0.091."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import mitsuba as mi

    medium = '<float name="albedo" value="0.5"/><float name="scale" value="3"/>'
    scene = _scene(tmp_path / "rgba", medium=medium, film='<string name="pixel_format" value="rgba"/>')
    out = tmp_path / "cmp_rgba"
    assert main(["compare", str(scene), "-o", str(out), "--quick", "--res", "8", "-q"]) == 0
    rgba = json.loads((out / "compare.json").read_text(encoding="utf-8"))["multiple_scattering"]
    capsys.readouterr()
    assert 0 < rgba["relative_missing"] < 0.05, rgba
    assert abs(rgba["relative_missing"] - (rgba["mean_full"] - rgba["mean_single"]) / rgba["mean_full"]) < 1e-6
    twin = np.array(mi.render(mi.load_file(str(scene), res=8), integrator=mi.load_dict({"type": "volpath",
                                                                                          "max_depth": -1}),
                              spp=64, seed=1))
    assert twin.shape == (8, 8, 4) and np.all(twin[..., 3] == 1)  # the film's alpha, which the mean leaves out
    assert abs(rgba["mean_full"] - float(twin[..., :3].mean())) < 0.02, (rgba, twin[..., :3].mean())


def _csv(path):
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_a_sweep_of_a_luminance_film_writes_its_tables_and_grey_differences(tmp_path, capsys):
    """A user sweeps f on a scene whose film has ``pixel_format="luminance"`` (one channel, Y, as Mitsuba
    writes it), with a reference at f = 8. Every image was rendered and written, then the sweep failed with
    "rcq: error: Third dimension must be 3 or 4" (exit 2): the difference image of a one-channel render went
    to the PNG writer as (H, W, 1); no results.csv, results.json nor contact sheet. Now the difference PNG is
    grey (RGB), and the tables are written: the CSV's RMSE and maximum against the reference are those of
    the EXR files' Y recomputed with NumPy (to float32 rounding)."""
    from rcq.io.images import read_exr

    scene = _scene(tmp_path, film='<string name="pixel_format" value="luminance"/>', res=10,
                   integrator='<integrator type="raycast"><float name="samples_per_voxel" value="$f"/>'
                              '</integrator><default name="f" value="1"/>')
    out = tmp_path / "sweep"
    assert main(["sweep", str(scene), "--param", "f=1,2", "--reference", "f=8", "-o", str(out), "-q"]) == 0, \
        capsys.readouterr().err
    ref = read_exr(str(out / "reference.exr"))
    assert ref.shape == (10, 10, 1)
    rows = _csv(out / "results.csv")
    for row in rows:
        img = read_exr(str(out / f"f-{row['f']}.exr")).astype(np.float64)
        d = img - ref
        assert abs(float(row["rmse_vs_reference"]) - np.sqrt(np.mean(d * d))) <= 1e-7
        assert abs(float(row["max_abs_vs_reference"]) - np.abs(d).max()) <= 1e-7
    assert float(rows[0]["rmse_vs_reference"]) > 1e-4  # f = 1 is not f = 8
    import matplotlib.image as mpimg

    diff = mpimg.imread(out / "diff_f-2.png")
    assert diff.shape[:2] == (10, 10) and diff.ndim == 3 and np.all(diff[..., 0] == diff[..., 1])
    assert (out / "contact_sheet.png").stat().st_size > 1000


def test_render_alpha_takes_the_volumes_opacity_not_an_rgba_films_alpha(tmp_path, capsys):
    """``rcq render scene.xml -o x.png --alpha`` (README: "a PNG whose alpha channel is the volume's
    opacity") on a scene whose film has ``pixel_format="rgba"``. Without the opacity AOV the PNG's alpha was
    the film's own alpha, 255 in every pixel (Mitsuba's alpha is 1 wherever a ray was traced), silently an
    opaque PNG, where an RGB film is refused ("needs the opacity AOV"); with ``--raycast opacity_aov=true``
    (five channels: R, G, B, A, opacity) it was refused as having no AOV. Now the opacity is found by the
    film's channel name: with the AOV the PNG is the RGB film's, bit for bit (alpha 0 to 125 here), without
    it refused as for an RGB film, naming opacity_aov. A luminance film's PNG is grey with the same alpha."""
    from PIL import Image

    pngs = {}
    for fmt in ("rgb", "rgba", "luminance"):
        scene = _scene(tmp_path / fmt, film=f'<string name="pixel_format" value="{fmt}"/>', res=10)
        out = tmp_path / f"{fmt}.png"
        assert main(["render", str(scene), "-o", str(out), "--alpha", "--raycast", "opacity_aov=true", "-q"]) == 0
        pngs[fmt] = np.array(Image.open(out))
        capsys.readouterr()
        assert main(["render", str(scene), "-o", str(tmp_path / f"{fmt}_no_aov.png"), "--alpha", "-q"]) == 2
        assert "opacity_aov=true" in capsys.readouterr().err
        assert not (tmp_path / f"{fmt}_no_aov.png").exists()
    rgb, rgba, lum = pngs["rgb"], pngs["rgba"], pngs["luminance"]
    assert rgb.shape == (10, 10, 4) and rgb[..., 3].min() < 10 and rgb[..., 3].max() > 64
    assert np.array_equal(rgba, rgb)
    assert np.array_equal(lum[..., 3], rgb[..., 3]) and np.array_equal(lum[..., 0], lum[..., 2])


# slow tier (session 34): the default run keeps an interrupted sweep's "N of 12 renders stored ... resume" and the
# rerun's keeping them in tests/test_review26.py::test_sigterm_stops_a_sweep_as_ctrl_c_does (SIGTERM, which takes
# Ctrl-C's path) and Ctrl-C's exit 130 and one line in tests/test_cli_errors.py::test_readme_interrupt_row
@pytest.mark.slow
def test_an_interrupted_sweep_says_what_it_stored_and_the_rerun_keeps_it(tmp_path, capsys):
    """A user starts ``rcq sweep demo -D res=160 --param f=0.5,1,...,64`` and presses Ctrl-C once the first
    images are in. It said "rcq: interrupted" and nothing more, though the images done were stored and a rerun
    keeps them. Now (exit 130, no traceback): "rcq: interrupted: N of 8 renders stored in DIR; the tables
    and contact sheet are written once all are done: run the same command again to resume ...", N being
    the records on disk; a rerun over those values says "done before, kept" for each of them."""
    import re
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sweep"
    argv = ["sweep", "demo", "-D", "res=160", "--param", "f=0.5,1,2,4,8,16,32,64", "-o", str(out)]
    # run outside the checkout (cwd): there, the checkout's rcq/ would shadow the installed wheel
    proc = subprocess.Popen([sys.executable, "-m", "rcq.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    # The wait ends as soon as the second render is stored; the deadline only guards a hang. 60 s was 2.5 times
    # what it took at a load of 17 on this 2-core machine with Dr.Jit's kernel cache warm (f-1.json after
    # 23.7 s; a fresh clone compiles the kernels too), and a Ctrl-C sent at the deadline, before two renders were in,
    # would fail the test's `2 <= len(stored)` however correct rcq was.
    deadline = time.time() + 300
    while not (out / "f-1.json").is_file() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    said = re.search(r"rcq: interrupted: (\d) of 8 renders stored in (.+); the tables and contact sheet are "
                     r"written once all are done: run the same command again to resume", err)
    assert said and said.group(2) == str(out), err
    stored = {p.stem for p in out.glob("f-*.json")}
    assert len(stored) == int(said.group(1)) and 2 <= len(stored) < 8, (stored, err)
    assert not (out / "results.csv").exists()
    capsys.readouterr()  # the rerun, over the values stored (the others would be rendered, as before)
    done = ",".join(v for v in "0.5,1,2,4,8,16,32,64".split(",") if f"f-{v}" in stored)
    assert main(argv[:4] + ["--param", f"f={done}", *argv[6:]]) == 0
    lines = capsys.readouterr().out.splitlines()
    kept = {ln.split("] ", 1)[1].split(":", 1)[0] for ln in lines if "done before, kept" in ln}
    assert kept == stored, (kept, stored)


def test_an_interrupted_fit_writes_the_tf_fitted_so_far_and_says_so(tmp_path, capsys, monkeypatch):
    """``rcq fit demo target.exr --iterations 500``, stopped with Ctrl-C after a few minutes: nothing was
    written (no tf.json, no fit.json), the iterations lost; "rcq: interrupted". (Measured with a real
    SIGINT 8 s in, at 64^2: 161 iterations done, loss 0.151 -> 0.00022, all lost.) Now the iterations done
    are kept: tf.json (the TF of the last step, which renders), tf.png, loss.png, after_0.png and fit.json
    (``"interrupted": true``, ``"iterations"`` and the curves of that many) are written, and the message says
    how far it got and where it is, exit 130. Here Ctrl-C arrives as it does inside a render: Dr.Jit's
    RuntimeError whose cause is the KeyboardInterrupt, in the 5th iteration's render."""
    import mitsuba as mi

    from rcq.io.images import read_exr

    assert main(["render", "demo", "-D", "res=16", "-o", str(tmp_path / "target.exr"), "-q"]) == 0
    real, calls = mi.render, []

    def render(*args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as exc:
                raise RuntimeError("drjit.custom(<mitsuba.python.util._RenderOp>): error while performing a "
                                   "custom differentiable operation. (see above)") from exc
        return real(*args, **kwargs)

    monkeypatch.setattr(mi, "render", render)
    out = tmp_path / "fit"
    capsys.readouterr()
    assert main(["fit", "demo", str(tmp_path / "target.exr"), "-D", "res=16", "-o", str(out),
                 "--iterations", "500", "-q"]) == 130
    err = capsys.readouterr().err
    # (review288: the fit's first gradient warns of its early termination, a line of its own before)
    err = "".join(line for line in err.splitlines(keepends=True)
                  if not line.startswith("rcq: warning: raycast: a gradient with termination="))
    assert err.startswith(f"rcq: interrupted: after 4 of 500 iterations: the TF fitted so far is in {out}/tf.json"), err
    fit = json.loads((out / "fit.json").read_text(encoding="utf-8"))
    assert fit["interrupted"] and fit["iterations"] == 4 and len(fit["loss"]) == len(fit["psnr_db"]) == 4
    assert fit["loss"][-1] < fit["loss"][0]
    for name in ("tf.png", "loss.png", "after_0.png", "before_0.png", "target_0.png"):
        assert (out / name).stat().st_size > 100, name
    monkeypatch.setattr(mi, "render", real)
    assert main(["render", "demo", "-D", "res=16", "--raycast", f"tf={out}/tf.json", "-o",
                 str(tmp_path / "check.exr"), "-q"]) == 0
    assert np.isfinite(read_exr(str(tmp_path / "check.exr"))).all()


def test_a_resumed_sweep_keeps_its_reference_and_records_what_it_was(tmp_path, capsys, monkeypatch):
    """``rcq sweep demo -D res=64 --param f=0.5,1 --reference f=64``, run again to resume (or after adding
    a value). Every image whose key matched was kept, but the reference, the most expensive render of a
    sweep (f = 64 at 64^2: 0.20 s warm against 0.01 s for f = 1; at 512^2, seconds), was rendered again on
    every rerun, and nothing in results.json said what the reference was (the CSV's ``rmse_vs_reference``
    against an unnamed image). Now the reference has its record (``reference.json``, its key) and is kept
    like the images ("reference f-64: done before, kept"), re-rendered when its key changes (another
    --reference: "defines, integrator options changed", demo's f being a default), and results.json holds
    ``"reference": {"f": "64"}``; the errors on the kept reference are the same to the last digit. (Session 35:
    at 8^2, not 24^2: three sweeps and their sheets.)"""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    out = tmp_path / "sweep"
    argv = ["sweep", "demo", "-D", "res=8", "--param", "f=0.5,1", "--reference", "f=64", "-o", str(out)]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "reference f-64:" in first and "done before" not in first
    rows = _csv(out / "results.csv")
    assert json.loads((out / "results.json").read_text(encoding="utf-8"))["reference"] == {"f": "64"}
    stamp = (out / "reference.exr").stat().st_mtime_ns
    assert main(argv) == 0
    again = capsys.readouterr().out
    assert "reference f-64: done before, kept" in again, again
    assert (out / "reference.exr").stat().st_mtime_ns == stamp
    assert [r["rmse_vs_reference"] for r in _csv(out / "results.csv")] == [r["rmse_vs_reference"] for r in rows]
    assert main(argv[:-4] + ["--reference", "f=32", "-o", str(out)]) == 0
    other = capsys.readouterr().out
    assert "stored reference re-rendered: defines, integrator options changed" in other, other
    assert json.loads((out / "results.json").read_text(encoding="utf-8"))["reference"] == {"f": "32"}


def test_rcq_scene_says_a_command_that_runs_for_a_path_with_spaces(tmp_path, capsys):
    """``rcq scene scan.npy -o "my scans/ct é.xml"`` ends with "render it with rcq render my scans/ct é.xml
    -o out.png"; pasted into a shell, that command renders "my" with the stray arguments "scans/ct", "é.xml"
    (refused). Now the path is quoted for the shell (``'my scans/ct é.xml'``), and the command as printed,
    split as a shell splits it, renders the scene."""
    import shlex

    np.save(tmp_path / "scan.npy", np.pad(np.ones((4, 4, 4), np.float32), 2))
    out = tmp_path / "my scans" / "ct é.xml"
    assert main(["scene", str(tmp_path / "scan.npy"), "-o", str(out), "--res", "8"]) == 0
    said = capsys.readouterr().out.strip()
    command = shlex.split(said.split("render it with ", 1)[1])
    assert command[:3] == ["rcq", "render", str(out)], command
    assert main([*command[1:-1], str(tmp_path / "out.png"), "-q"]) == 0


def test_compares_image_size_keeps_the_films_crop_window_in_place(tmp_path):
    """``rcq compare`` (its --res 48 by default) on a 64x48 film with a crop window at (16, 12), 32x24:
    the film was made 48x48 and the crop kept, so Mitsuba refused the scene ('Invalid crop window
    specification: crop_offset(16, 12) + crop_size(32, 24) > size(48, 48)'); at --res 16 the same. Now the
    window is scaled with the film: x 16 * 16 // 64 = 4, width round(32 * 16 / 64) = 8; y 12 * 16 // 48 = 4,
    height round(24 * 16 / 48) = 8: the same quarter of the view. A window that would round to nothing
    keeps one pixel, inside the film."""
    from rcq.io.scene import load_scene_with

    def scene(crop: str) -> str:
        return homogeneous_cube_xml(tmp_path / f"crop{len(crop)}.xml", width=64, height=48, film=crop)

    crop = ('<integer name="crop_offset_x" value="16"/><integer name="crop_width" value="32"/>'
            '<integer name="crop_offset_y" value="12"/><integer name="crop_height" value="24"/>')
    film = load_scene_with(scene(crop), size=16).sensors()[0].film()
    # the film keeps its 4:3 aspect ratio (review27): 16x12, the window y 12 * 12 // 48 = 3, round(24 * 12 / 48) = 6
    assert list(film.crop_offset()) == [4, 3] and list(film.crop_size()) == [8, 6] and list(film.size()) == [16, 12]
    corner = '<integer name="crop_offset_x" value="63"/><integer name="crop_width" value="1"/>'
    film = load_scene_with(scene(corner), size=16).sensors()[0].film()
    assert list(film.crop_offset()) == [15, 0] and list(film.crop_size()) == [1, 12]


def test_render_of_an_xyz_film_writes_x_y_z_channels_and_an_srgb_png(tmp_path, capsys):
    """A user renders a scene whose film has ``pixel_format="xyz"`` (Mitsuba's CIE XYZ output). Before, the
    EXR's channels were named R, G, B while holding X, Y, Z (a mean of 0.756 where the RGB film's is
    0.782), and the PNG showed X, Y, Z as red, green, blue. Now the EXR has Mitsuba's channel names X, Y,
    Z, with the values Mitsuba's ``srgb_to_xyz`` gives from the RGB film's image (its matrix, the
    forward one, written out here; rcq converts with the inverse), and the PNG is the RGB film's within
    one 8-bit step."""
    import OpenEXR
    from PIL import Image

    srgb_to_xyz = np.array([[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169],
                            [0.019334, 0.119193, 0.950227]])  # Mitsuba 3.9.1, include/mitsuba/core/spectrum.h
    files = {}
    for fmt in ("rgb", "xyz"):
        scene = _scene(tmp_path / fmt, film=f'<string name="pixel_format" value="{fmt}"/>', res=8)
        out = tmp_path / f"{fmt}.exr"
        assert main(["render", str(scene), "-o", str(out), "-q"]) == 0
        with OpenEXR.File(str(out)) as f:
            files[fmt] = {k: np.asarray(v.pixels, np.float64) for k, v in f.channels().items()}
        files[fmt + "_png"] = np.asarray(Image.open(tmp_path / f"{fmt}.png"), np.int32)[..., :3]
    capsys.readouterr()
    assert set(files["xyz"]) == {"X", "Y", "Z"}, set(files["xyz"])
    rgb = files["rgb"]["RGB"]
    expected = rgb @ srgb_to_xyz.T
    for i, c in enumerate("XYZ"):
        assert np.max(np.abs(files["xyz"][c] - expected[..., i])) < 1e-3, c
    assert np.max(np.abs(files["xyz_png"] - files["rgb_png"])) <= 1


def test_ctrl_c_while_a_scene_loads_is_an_interruption(tmp_path, capsys, monkeypatch):
    """A user presses Ctrl-C while ``rcq render`` (or a sweep's render) loads its scene, inside raycast's
    constructor. Mitsuba wraps a Python plugin's error into its own RuntimeError ("failed to instantiate
    integrator plugin of type "raycast": Traceback ... KeyboardInterrupt"), with no exception chain, so
    the command said "rcq: error: At .../demo.xml ...: failed to instantiate ..." and exited 2 (seen in the
    interrupted-sweep test above, SIGINT landing during a load). Now it is an interruption: exit 130,
    "rcq: interrupted". Simulated by an option parse that raises KeyboardInterrupt, as SIGINT would."""
    import rcq.options
    from rcq.errors import interruption

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    scene = _scene(tmp_path, res=8)
    monkeypatch.setattr(rcq.options.RaycastOptions, "parse", staticmethod(interrupted))
    assert main(["render", str(scene), "-o", str(tmp_path / "x.png"), "-q"]) == 130
    err = capsys.readouterr().err
    assert err.strip().splitlines() == ["rcq: interrupted"], err
    import mitsuba as mi

    try:
        mi.load_file(str(scene))
    except RuntimeError as exc:  # Mitsuba's own wrapping, as the command met it
        assert "failed to instantiate" in str(exc) and interruption(exc) is not None
    else:
        raise AssertionError("the load did not fail")
