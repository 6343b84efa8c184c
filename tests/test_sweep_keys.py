"""A resumed sweep keeps only images whose key (what made them) matches; another scene's folder is refused."""

import json
import os
import shutil

import numpy as np

from rcq import cli, io
from rcq.io.volfile import write_vol
from tests.conftest import scene_path


def _own_scene(folder, data):
    """absorb.xml copied into a folder of the user's, with a grid of their own beside it."""
    os.makedirs(folder / "data", exist_ok=True)
    shutil.copy(scene_path("absorb.xml"), folder / "mine.xml")
    write_vol(str(folder / "data" / "absorb.vol"), data)
    return str(folder / "mine.xml")


def _sweep(capsys, scene, out, *extra):
    rc = cli.main(["sweep", scene, "--param", "scale=2,4", "-D", "res=12", "--spp", "1", "-o", str(out), *extra])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_another_scenes_folder_is_refused_and_fresh_replaces_it(tmp_path, capsys):
    out = tmp_path / "sw"
    argv = ["sweep", scene_path("demo.xml"), "--param", "f=1,2", "-D", "res=12", "--spp", "1", "-o", str(out)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    before = sorted(os.listdir(out))
    iso = ["sweep", scene_path("iso.xml"), "--param", "f=1,2", "-D", "res=12", "--spp", "1", "-o", str(out)]
    assert cli.main(iso) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a sweep of" in err and "demo.xml" in err and "--fresh" in err
    assert sorted(os.listdir(out)) == before  # nothing touched
    assert cli.main(iso + ["--fresh"]) == 0
    printed = capsys.readouterr().out
    assert "done before, kept" not in printed
    rec = json.load(open(out / "results.json", encoding="utf-8"))
    assert rec["scene"].endswith("iso.xml")
    assert all(r["key"]["scene"] == "iso.xml" for r in rec["records"])
    # The same names as the demo sweep's, but iso's pixels: iso rendered alone gives the same image.
    alone = tmp_path / "alone"
    assert cli.main(iso[:-2] + ["-o", str(alone)]) == 0
    for r in rec["records"]:
        np.testing.assert_array_equal(io.read_exr(str(out / f"{r['name']}.exr")),
                                      io.read_exr(str(alone / f"{r['name']}.exr")))


def test_a_folder_of_unknown_origin_is_refused(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    (out / "scale-2.json").write_text('{"config": {"scale": "2"}, "name": "scale-2", "seconds": 1}', encoding="utf-8")
    io.write_exr(str(out / "scale-2.exr"), np.zeros((12, 12, 3), np.float32))
    rc, _, err = _sweep(capsys, scene_path("absorb.xml"), out)
    assert rc == 2 and "holds a sweep of (an unrecorded scene)" in err


def test_changed_define_data_file_or_option_re_renders(tmp_path, capsys, rng, monkeypatch):
    # (session 37: each setting timed by one warm render, not sweep.more_warm's 3 or more, for the default
    # run's time: what is kept or re-rendered is checked here, not the times)
    from rcq.analysis import sweep as _sweep_module

    monkeypatch.setattr(_sweep_module, "WARM_MAX", 1)
    data = rng.uniform(0, 1, (6, 7, 8)).astype(np.float32)
    scene = _own_scene(tmp_path / "scene", data)
    out = tmp_path / "sw"
    assert _sweep(capsys, scene, out)[0] == 0
    rc, printed, _ = _sweep(capsys, scene, out)
    assert rc == 0 and printed.count("done before, kept") == 2
    first = io.read_exr(str(out / "scale-2.exr"))

    # A -D change (the film size): every image re-rendered, at the new size.
    rc = cli.main(["sweep", scene, "--param", "scale=2,4", "-D", "res=10", "--spp", "1", "-o", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0 and printed.count("re-rendered") == 2 and "defines" in printed
    assert io.read_exr(str(out / "scale-2.exr")).shape[:2] == (10, 10)
    assert _sweep(capsys, scene, out)[1].count("re-rendered") == 2  # and back

    # A changed data file, the XML untouched: re-rendered, and the new image is the new data's.
    write_vol(str(tmp_path / "scene" / "data" / "absorb.vol"), data * 0.25)
    rc, printed, _ = _sweep(capsys, scene, out)
    assert rc == 0 and printed.count("re-rendered") == 2 and "file data/absorb.vol" in printed
    assert not np.array_equal(io.read_exr(str(out / "scale-2.exr")), first)

    # A changed option the parameters do not name (samples per pixel, the seed's partner).
    rc = cli.main(["sweep", scene, "--param", "scale=2,4", "-D", "res=12", "--spp", "2", "-o", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0 and printed.count("re-rendered") == 2 and "spp" in printed


def test_changed_integrator_option_re_renders(tmp_path, capsys, monkeypatch):
    # (session 37: each setting timed by one warm render, not sweep.more_warm's 3 or more, for the default
    # run's time: what is re-rendered is checked here, not the times)
    from rcq.analysis import sweep as _sweep_module

    monkeypatch.setattr(_sweep_module, "WARM_MAX", 1)
    out = tmp_path / "sw"
    base = ["sweep", scene_path("iso.xml"), "--param", "f=1,2", "-D", "res=12", "-o", str(out)]
    assert cli.main(base) == 0
    capsys.readouterr()
    # shading is an option of iso.xml's integrator reached through its default: same names, other images.
    assert cli.main(base + ["-D", "shading=phong"]) == 0
    assert capsys.readouterr().out.count("re-rendered") == 2
    # An option swept in the XML's place: the resolved options differ, so does the key.
    argv = ["sweep", scene_path("iso.xml"), "--param", "samples_per_voxel=1,2", "-D", "res=12", "-o", str(out)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    rec = json.load(open(out / "samples_per_voxel-1.json", encoding="utf-8"))
    assert '"samples_per_voxel": 1.0' in rec["key"]["integrator"]
    assert cli.main(argv + ["-D", "order=pre"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("re-rendered") == 2 and "integrator options" in printed


def test_bad_combination_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "never"
    rc = cli.main(["sweep", scene_path("iso.xml"), "--param", "spp=1,0", "-D", "res=8", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "sample count is 0" in err and err.count("\n") == 1
    assert not out.exists()
    rc = cli.main(["sweep", scene_path("iso.xml"), "--param", "f=1,100", "-D", "res=8", "-o", str(out)])
    assert rc == 2 and not out.exists()


def test_the_code_is_part_of_the_key(tmp_path, monkeypatch):
    # rcq's version alone would miss a change of the code without a new number:
    # the key carries a digest of the installed source, which follows any file.
    from rcq.analysis import provenance

    v1 = provenance.code_version()
    assert v1.startswith(__import__("rcq").__version__ + "+") and len(v1.split("+")[1]) == 12
    real = provenance.file_digest
    provenance.code_version.cache_clear()
    monkeypatch.setattr(provenance, "file_digest",
                        lambda p: "changed" if p.endswith("options.py") else real(p))
    try:
        assert provenance.code_version() != v1
    finally:
        monkeypatch.undo()
        provenance.code_version.cache_clear()
    assert provenance.code_version() == v1
