"""The bundled scenes (rcq.scenes): names, a writable folder keyed by content, data made on first use."""

import os

import pytest

import rcq.scenes
from rcq import cli
from rcq.errors import SceneError


def test_a_scene_by_name_comes_with_its_data(tmp_path):
    path = rcq.scenes.path("absorb", out_dir=str(tmp_path))
    assert path == str(tmp_path / "absorb.xml") == rcq.scenes.path("absorb.xml", out_dir=str(tmp_path))
    assert os.path.isfile(path) and (tmp_path / "data" / "absorb.vol").is_file()
    assert not (tmp_path / "data" / "demo.vol").exists()  # only what the scene names
    assert rcq.scenes.grids_of("scatter.xml") == ["absorb"]
    assert rcq.scenes.path("data/fog.vol", out_dir=str(tmp_path)) == str(tmp_path / "data" / "fog.vol")
    assert (tmp_path / "data" / "fog.vol").is_file()


def test_unknown_names_list_the_bundled_ones(tmp_path):
    with pytest.raises(SceneError, match="no bundled scene 'nope.xml'; scenes: absorb, demo"):
        rcq.scenes.path("nope", out_dir=str(tmp_path))
    with pytest.raises(SceneError, match="no bundled grid 'data/nope.vol'"):
        rcq.scenes.path("data/nope.vol", out_dir=str(tmp_path))


def test_default_folder_is_keyed_by_content(monkeypatch, tmp_path):
    monkeypatch.delenv("RCQ_SCENES", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert rcq.scenes.default_dir() == str(tmp_path / "cache" / "rcq" / f"scenes-{rcq.scenes.key()}")
    assert len(rcq.scenes.key()) == 12
    monkeypatch.setenv("RCQ_SCENES", str(tmp_path / "mine"))
    assert rcq.scenes.default_dir() == str(tmp_path / "mine")


def test_grids_of_another_generator_are_remade(tmp_path):
    rcq.scenes.path("layers", out_dir=str(tmp_path))
    vol = tmp_path / "data" / "layers.vol"
    good = vol.read_bytes()
    vol.write_bytes(b"stale")
    rcq.scenes.path("layers", out_dir=str(tmp_path))
    assert vol.read_bytes() == b"stale"  # same key: kept
    (tmp_path / "data" / ".key").write_text("0123456789ab\n", encoding="utf-8")  # made by another generator
    rcq.scenes.path("layers", out_dir=str(tmp_path))
    assert vol.read_bytes() == good
    assert (tmp_path / "data" / ".key").read_text(encoding="utf-8").strip() == rcq.scenes.key()


def test_an_edited_scene_file_is_kept(tmp_path, capsys):
    rcq.scenes.materialise(str(tmp_path), quiet=True)
    assert sorted(p.name for p in tmp_path.glob("*.xml")) == rcq.scenes.names()
    demo = tmp_path / "demo.xml"
    demo.write_text(demo.read_text(encoding="utf-8").replace('value="512"', 'value="64"'))
    rcq.scenes.materialise(str(tmp_path))
    assert 'value="64"' in demo.read_text(encoding="utf-8")
    assert f"kept {demo}" in capsys.readouterr().out


def test_cli_scenes_and_render_by_name(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("RCQ_SCENES", str(tmp_path / "cache"))
    assert cli.main(["scenes", "-o", str(tmp_path / "s")]) == 0
    assert (tmp_path / "s" / "iso.xml").is_file() and (tmp_path / "s" / "data" / "iso.vol").is_file()
    assert f"scenes in {tmp_path / 's'}" in capsys.readouterr().out
    out = tmp_path / "demo.exr"
    assert cli.main(["render", "demo", "-o", str(out), "-D", "res=8", "--spp", "1"]) == 0
    assert out.is_file() and (tmp_path / "cache" / "data" / "demo.vol").is_file()
    assert cli.main(["render", "nope", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "scene file 'nope' does not exist, and no bundled scene has that name (absorb, demo" in err
