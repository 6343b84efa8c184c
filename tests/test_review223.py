"""Review 223: the open world, part 1: scenes, scans and the command line as other people write them (a user's
project folder that already holds things, Mitsuba scenes written from Mitsuba's own docs)."""

import rcq.cli as cli

# ---------------------------------------------------------------------------------------------------------
# 1. a sweep into a project folder that already holds the user's own earlier/


def test_fresh_keeps_the_users_own_earlier_folder(tmp_path, capsys):
    """A user sweeps into the project folder that holds their scene and a folder of their own renders named
    ``earlier/`` (``earlier/keep.txt``, ``earlier/old_render.exr``), sweeps again with other parameters (rcq
    sets the first sweep's images aside in that ``earlier/``), then sweeps again with ``--fresh``. Before:
    ``--fresh`` removed ``earlier/`` whole (``shutil.rmtree``), the user's two files with it, though the same
    flag leaves the user's own files beside the sweep's in the folder itself. Now it removes the files earlier
    sweeps set there (records, images, tables, differences: 10 of the 12) and keeps the user's two, said in a
    line; an ``earlier/`` holding sweeps' files alone still goes whole."""
    out = tmp_path / "project"
    mine = out / "earlier"
    mine.mkdir(parents=True)
    (mine / "keep.txt").write_text("my notes\n", encoding="utf-8")
    (mine / "old_render.exr").write_bytes(b"not rcq's")
    (out / "notes.txt").write_text("beside\n", encoding="utf-8")

    def sweep(*args):
        assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(out), *args]) == 0
        return capsys.readouterr().out

    sweep("--param", "samples_per_voxel=1,2")
    said = sweep("--param", "termination=0,0.1")
    assert "moved to" in said, said
    moved = {p.name for p in mine.iterdir()} - {"keep.txt", "old_render.exr"}
    assert {"samples_per_voxel-1.exr", "samples_per_voxel-1.json", "samples_per_voxel-2.exr",
            "results.json"} <= moved, moved
    said = sweep("--param", "samples_per_voxel=1,2", "--fresh")
    assert {p.name for p in mine.iterdir()} == {"keep.txt", "old_render.exr"}
    assert (mine / "keep.txt").read_text(encoding="utf-8") == "my notes\n"
    assert (mine / "old_render.exr").read_bytes() == b"not rcq's"
    assert (out / "notes.txt").read_text(encoding="utf-8") == "beside\n"
    assert "keeps 2 entries that no sweep set there (keep.txt, old_render.exr)" in said, said
    assert said.count("s elapsed") == 2  # --fresh rendered both again

    # an earlier/ of sweeps' files alone goes whole, as before
    other = tmp_path / "other"
    for param in ("samples_per_voxel=1,2", "termination=0,0.1"):
        assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(other), "--param", param]) == 0
    assert (other / "earlier" / "samples_per_voxel-1.exr").is_file()
    assert cli.main(["sweep", "iso", "-D", "res=8", "-o", str(other), "--param", "termination=0,0.1",
                     "--fresh"]) == 0
    assert not (other / "earlier").exists()
    assert "no sweep set there" not in capsys.readouterr().out
