"""review61: the ``rcq`` command line as a user meets it with their own files and folders."""

import os

import pytest


def test_render_a_volpath_scene_with_raycast(tmp_path, capsys):
    """``rcq render scatter -o x.exr --raycast samples_per_voxel=4`` (the bundled scatter.xml, whose
    integrator is volpath with max_depth) said ``--raycast sets options of the raycast integrator; this
    scene's integrator is MonteCarloIntegrator`` (exit 2), ``-D integrator=raycast`` failed on volpath's
    max_depth, and nothing rendered it with raycast. Now ``--integrator raycast`` renders it with raycast in
    place of volpath, with a warning line that names volpath; the refusal without it names volpath and the
    flag. Measured at 32x32: raycast (f = 16) image mean 0.015555, volpath 64 spp 0.015549."""
    import rcq.scenes
    from rcq import cli
    from rcq.io.images import read_exr

    path = rcq.scenes.path("scatter.xml")
    out = tmp_path / "x.exr"
    assert cli.main(["render", path, "-o", str(out), "--raycast", "samples_per_voxel=4", "-D", "res=16", "-q"]) == 2
    err = capsys.readouterr().err
    assert "volpath" in err and "--integrator raycast" in err, err
    assert not out.exists()
    assert cli.main(["render", path, "-o", str(out), "--integrator", "raycast", "--raycast", "samples_per_voxel=4",
                     "-D", "res=16", "-q"]) == 0
    err = capsys.readouterr().err
    assert "in place of the scene's integrator, volpath" in err, err
    rc = read_exr(str(out))
    assert cli.main(["render", path, "-o", str(tmp_path / "vp.exr"), "-D", "res=16", "--spp", "64", "-q"]) == 0
    vp = read_exr(str(tmp_path / "vp.exr"))
    assert rc.mean() > 0.005, rc.mean()
    assert abs(rc.mean() - vp.mean()) < 0.1 * vp.mean(), (rc.mean(), vp.mean())


class _Unreachable:
    """distributed.Client as it fails on an address where no scheduler listens (after its 30 s timeout)."""

    def __init__(self, address, *args, **kwargs):
        raise OSError(f"Timed out trying to connect to {address} after 30 s")


@pytest.mark.parametrize("command", ["sweep", "study"])
def test_an_unreachable_scheduler_leaves_the_folder_as_it_was(tmp_path, capsys, monkeypatch, command):
    """``rcq sweep iso --param samples_per_voxel=1,2 -D res=16 -o out --scheduler tcp://127.0.0.1:9`` (no
    scheduler there) wrote ``out/sweep.json`` and then, after 30 s, said ``cannot reach the Dask scheduler at
    tcp://127.0.0.1:9 (after 30 s: OSError)``; ``rcq study -o out --quick --scheduler ...`` left ``out/.sections/``.
    Now the scheduler is reached (once, 0.03 s where it runs) before anything is written: no folder is made, a
    folder that exists keeps what it held, and the error names ``--scheduler`` and why (Dask's own words)."""
    import distributed

    from rcq import cli

    monkeypatch.setattr(distributed, "Client", _Unreachable)
    fresh, held = tmp_path / "fresh", tmp_path / "held"
    held.mkdir()
    (held / "notes.txt").write_text("mine", encoding="utf-8")
    for out in (fresh, held):
        args = ["sweep", "iso", "--param", "samples_per_voxel=1,2", "-D", "res=8"] if command == "sweep" \
            else ["study", "--quick"]
        assert cli.main([*args, "-o", str(out), "--scheduler", "tcp://127.0.0.1:9", "-q"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("rcq: error: --scheduler tcp://127.0.0.1:9: cannot reach") and "Timed out" in err, err
    assert not fresh.exists()
    assert sorted(os.listdir(held)) == ["notes.txt"]


def test_read_exr_reads_a_uint32_films_exr_as_the_values_it_stands_for(tmp_path):
    """An EXR of a ``component_format="uint32"`` film (Mitsuba's ``film.write()``, ``rcq render`` since review59:
    linear [0, 1] scaled to the integers) given to ``read_exr`` (``rcq fit``'s target, a sweep's kept image):
    0.25, 0.5, 0.8 came back as 1.07e9, 2.15e9, 3.44e9, the raw integers. Now they come back as 0.25, 0.5, 0.8
    (within 1e-7), 1.5 (saturated by Mitsuba) as 1; the alpha channel too. Float EXRs read as before."""
    import mitsuba as mi
    import numpy as np

    import rcq
    from rcq.io.images import read_exr, read_exr_alpha, write_exr

    rcq.set_variant("llvm_ad_rgb")
    img = np.array([[[0.0, 0.25, 0.5, 1.0], [0.8, 1.0, 1.5, 0.25]]], np.float32)
    path = str(tmp_path / "u.exr")
    mi.Bitmap(img, mi.Bitmap.PixelFormat.RGBA).convert(component_format=mi.Struct.Type.UInt32,
                                                       srgb_gamma=False).write(path)
    back = read_exr(path)
    assert back.dtype == np.float32 and back.shape == (1, 2, 4), (back.dtype, back.shape)
    assert np.abs(back - np.minimum(img, 1.0)).max() < 1e-7, back
    alpha, _ = read_exr_alpha(path)
    assert np.abs(alpha - [[1.0, 0.25]]).max() < 1e-7, alpha
    write_exr(str(tmp_path / "f.exr"), img)
    assert np.array_equal(read_exr(str(tmp_path / "f.exr")), img)


def _absorb_film(tmp_path, film_extra: str, included: bool = False) -> str:
    """The bundled absorb.xml with ``film_extra`` in its film (its grid's path made absolute), a
    ``<default name="cf" value="float16"/>``; ``included``: the film kept in ``film.xml``, ``<include>``d."""
    import re

    import rcq.scenes

    src = rcq.scenes.path("absorb.xml")
    text = open(src, encoding="utf-8").read()
    vol = os.path.join(os.path.dirname(src), "data", "absorb.vol")
    text = text.replace('value="data/absorb.vol"', f'value="{vol}"')
    text = text.replace('<scene version="3.0.0">', '<scene version="3.0.0">\n    <default name="cf" value="float16"/>')
    film = re.search(r'<film type="hdrfilm">.*?</film>', text, re.S).group(0)
    mine = film.replace('<rfilter type="box"/>', '<rfilter type="box"/>' + film_extra)
    if included:
        (tmp_path / "film.xml").write_text(f'<scene version="3.0.0">\n{mine}\n</scene>\n', encoding="utf-8")
        mine = '<include filename="film.xml"/>'
    path = tmp_path / ("b.xml" if included else "a.xml")
    path.write_text(text.replace(film, mine), encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("case", ["default", "-D", "include"])
def test_a_float16_film_through_a_default_or_an_include_is_written_in_half(tmp_path, case):
    """A film whose ``component_format`` is ``value="$cf"`` with ``<default name="cf" value="float16"/>``, or
    ``float16`` in an ``<include>``d ``film.xml``: ``rcq render s.xml -o x.exr`` wrote float32 channels (the
    rule read the scene file for a literal ``float16``), where Mitsuba writes half. Now both are written in
    float16, and ``-D cf=float32`` gives float32 (8x8 absorb.xml)."""
    import OpenEXR

    from rcq import cli

    path = _absorb_film(tmp_path, '<string name="component_format" value="$cf"/>' if case != "include" else
                        '<string name="component_format" value="float16"/>', included=case == "include")
    out = tmp_path / "x.exr"
    extra = ["-D", "cf=float32"] if case == "-D" else []
    assert cli.main(["render", path, "-o", str(out), "-D", "res=8", *extra, "-q"]) == 0
    dtypes = {k: v.pixels.dtype.name for k, v in OpenEXR.File(str(out)).channels().items()}
    assert dtypes == {"RGB": "float32" if case == "-D" else "float16"}, dtypes


def test_a_sweeps_relative_tf_file_is_found_by_workers_in_another_working_folder(tmp_path, monkeypatch):
    """``cd ~/tfs && rcq sweep ../scenes/selfocc.xml --param tf=a.json,b.json -o out --scheduler tcp://...`` where
    the cluster's workers run in another working folder (measured with ``dask worker`` started in ``/``): the
    serial check found ``a.json`` in the working folder, then the first task failed the sweep with ``rcq:
    error: transfer-function file 'tf' = 'a.json' does not exist`` (``out/sweep.json`` written). Now the tasks
    name the file by its absolute path and the images equal the serial sweep's (their keys, which hold the
    TF's content, too). (The worker is this process, each task run from another folder, as in review31.)"""
    import contextlib
    import json

    import numpy as np

    import rcq.scenes
    from rcq.analysis import distribute
    from rcq.analysis.sweep import run_sweep
    from rcq.io.images import read_exr
    from rcq.optics.transfer import LinearTF

    tfs, elsewhere = tmp_path / "tfs", tmp_path / "elsewhere"
    tfs.mkdir()
    elsewhere.mkdir()
    for name, colour in (("a.json", [1, 0.5, 0.2]), ("b.json", [0.2, 0.5, 1])):
        tf = LinearTF([[0, 0, 0, 0, 0], [1, *colour, 0.5]])
        (tfs / name).write_text(json.dumps(tf.to_json()), encoding="utf-8")

    class Elsewhere:  # a cluster whose worker runs each task in its own working folder
        def run(self, fn, specs, starting=None):
            for i, spec in enumerate(specs):
                here = os.getcwd()
                os.chdir(elsewhere)
                try:
                    distribute.STATE["setup"] = {"variant": None}
                    result = fn(spec)
                finally:
                    distribute.STATE["setup"] = None
                    os.chdir(here)
                yield i, result

    monkeypatch.chdir(tfs)
    kw = dict(defines={"res": "8"}, spp=1, progress=lambda line: None)
    params = [("tf", ["a.json", "b.json"])]
    serial = run_sweep(rcq.scenes.path("selfocc.xml"), params, "serial", **kw)
    monkeypatch.setattr(distribute, "executor", lambda *a, **k: contextlib.nullcontext(Elsewhere()))
    spread = run_sweep(rcq.scenes.path("selfocc.xml"), params, "spread", **kw, workers=1)
    assert [r["kept"] for r in spread.records] == [False, False]
    for a, b in zip(serial.records, spread.records, strict=True):
        assert a["key"] == b["key"]
        assert np.array_equal(read_exr(f"serial/{a['name']}.exr"), read_exr(f"spread/{b['name']}.exr"))
    assert not np.array_equal(read_exr("spread/tf-a.json.exr"), read_exr("spread/tf-b.json.exr"))


def test_a_linked_scene_whose_grid_is_beside_the_linked_file_says_so(tmp_path, capsys):
    """``ln -s ~/scenes/iso.xml here/iso.xml && rcq render here/iso.xml -o x.png``: the scene's ``data/iso.vol``
    is found from the link's folder, as Mitsuba finds it (its own ``mi.load_file`` fails alike), and rcq said
    ``volume file 'here/data/iso.vol' does not exist`` of a file the user sees beside ``~/scenes/iso.xml``.
    Now the error says the scene is a link, where the grid is, and what to give instead; the real file
    renders."""
    import shutil

    import rcq.scenes
    from rcq import cli

    src = rcq.scenes.path("iso.xml")
    scenes, here = tmp_path / "scenes", tmp_path / "here"
    (scenes / "data").mkdir(parents=True)
    here.mkdir()
    shutil.copy(src, scenes / "iso.xml")
    shutil.copy(os.path.join(os.path.dirname(src), "data", "iso.vol"), scenes / "data" / "iso.vol")
    os.symlink(scenes / "iso.xml", here / "iso.xml")
    assert cli.main(["render", str(here / "iso.xml"), "-o", str(tmp_path / "x.png"), "-D", "res=8", "-q"]) == 2
    err = capsys.readouterr().err
    assert "is a symbolic link to" in err and str(scenes / "iso.xml") in err and "'data'" in err, err
    rc = cli.main(["render", str(scenes / "iso.xml"), "-o", str(tmp_path / "x.png"), "-D", "res=8", "-q"])
    assert rc == 0, capsys.readouterr().err


def test_a_grid_named_by_D_relative_to_the_working_folder_is_found_as_mitsuba_finds_it(tmp_path, monkeypatch, capsys):
    """A user's scene with ``<string name="filename" value="$vol"/>`` (default ``data/iso.vol``), run from their
    working folder holding ``mine.vol``: ``rcq render ../scenes/iso.xml -D vol=mine.vol -o a.png`` said ``volume
    file '.../scenes/mine.vol' does not exist`` (exit 2), where Mitsuba's ``mi.load_file`` loads it (its file
    resolver looks in the working folder after the scene's). Now it renders, the same image as with the file's
    absolute path (8x8); a name found in neither place is refused as before; a sweep on a running cluster
    (``--scheduler``), whose workers run in other folders (with ``dask worker`` started in ``/`` the first
    task failed the sweep), is refused before it writes anything, the absolute path named (a local
    ``--workers`` cluster starts in this folder and finds it)."""
    import shutil

    import imageio.v3 as iio
    import numpy as np

    import rcq.scenes
    from rcq import cli

    src = rcq.scenes.path("iso.xml")
    scenes, work = tmp_path / "scenes", tmp_path / "work"
    scenes.mkdir()
    work.mkdir()
    text = open(src, encoding="utf-8").read().replace('value="data/iso.vol"', 'value="$vol"').replace(
        '<scene version="3.0.0">', '<scene version="3.0.0">\n    <default name="vol" value="data/iso.vol"/>')
    assert "$vol" in text
    (scenes / "iso.xml").write_text(text, encoding="utf-8")
    shutil.copy(rcq.scenes.path("data/selfocc.vol"), work / "mine.vol")
    monkeypatch.chdir(work)
    args = ["render", "../scenes/iso.xml", "-D", "res=8", "-q"]
    assert cli.main([*args, "-D", "vol=mine.vol", "-o", "a.png"]) == 0, capsys.readouterr().err
    assert cli.main([*args, "-D", f"vol={work / 'mine.vol'}", "-o", "b.png"]) == 0
    a, b = iio.imread("a.png"), iio.imread("b.png")
    assert np.array_equal(a, b) and a.std() > 0
    assert cli.main([*args, "-D", "vol=nope.vol", "-o", "c.png"]) == 2
    assert "nope.vol' does not exist" in capsys.readouterr().err
    # a running cluster's workers run in folders of their own: refused before anything is written or connected
    assert cli.main(["sweep", "../scenes/iso.xml", "--param", "samples_per_voxel=1,2", "-D", "res=8", "-D",
                     "vol=mine.vol", "-o", "sw", "--scheduler", "tcp://127.0.0.1:9", "-q"]) == 2
    err = capsys.readouterr().err
    assert "'mine.vol' is found in the working folder" in err and str(work / "mine.vol") in err, err
    assert not os.path.exists("sw")


def test_D_integrator_raycast_on_a_volpath_scene_points_to_the_flag(tmp_path, capsys):
    """``rcq render scatter -D integrator=raycast`` (the scene's volpath block keeps its ``max_depth``) said
    ``remove it from the raycast integrator`` only; the user's scene need not change: the line named
    ``rcq render --integrator raycast`` too. Since review311 raycast takes ``max_depth``, checked against the scene:
    scatter's 2 is what raycast computes of a scattering medium, so the switch renders (exit 0); a max_depth it does
    not compute (``-D max_depth=5``) is refused (exit 2) naming max_depth and the 2 it computes (test_review58 and
    test_review311 hold the rest)."""
    import rcq.scenes
    from rcq import cli

    path = rcq.scenes.path("scatter.xml")
    assert cli.main(["render", path, "-D", "integrator=raycast", "-D", "res=8", "-o", str(tmp_path / "x.exr")]) == 0
    capsys.readouterr()
    assert cli.main(["render", path, "-D", "integrator=raycast", "-D", "max_depth=5", "-D", "res=8",
                     "-o", str(tmp_path / "y.exr")]) == 2
    err = capsys.readouterr().err
    assert "max_depth=5" in err and "max_depth=2" in err, err


def test_a_folder_given_as_a_turntable_or_a_fit_target_is_named_a_folder(tmp_path, capsys):
    """``rcq render scan.npy --orbit 2 -o f.gif`` where ``f.gif`` is a folder said ``give a file name (.exr,
    .png, .jpg)``, none of which a turntable writes; ``rcq fit demo f.gif -o out`` said ``target image 'f.gif'
    does not exist`` of a folder the user sees. Now: ``(.mp4 or .gif)``, and ``is a folder``."""
    import numpy as np

    from rcq import cli

    (tmp_path / "f.gif").mkdir()
    np.save(tmp_path / "v.npy", np.ones((4, 4, 4), np.float32))
    assert cli.main(["render", str(tmp_path / "v.npy"), "--orbit", "2", "-o", str(tmp_path / "f.gif")]) == 2
    err = capsys.readouterr().err
    assert "-o names a folder" in err and "(.mp4 or .gif)" in err, err
    assert cli.main(["fit", "demo", str(tmp_path / "f.gif"), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "f.gif' is a folder" in err, err
    assert not (tmp_path / "out").exists()
