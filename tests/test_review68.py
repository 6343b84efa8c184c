"""Review 68: ``rcq sweep``, ``rcq study``, ``rcq compare`` and their output folders, as users run them."""

import json

import numpy as np


def test_sweep_integrator_raycast_on_a_volpath_scene(tmp_path, capsys):
    """``rcq sweep scatter --param g=0.1,0.5 -D res=16 -o DIR``, then the same with ``--integrator raycast
    --reference samples_per_voxel=4`` into the same folder, then without the flag again.

    Before: ``--integrator`` was not a sweep flag (argparse: unrecognized arguments), and a raycast option on
    scatter.xml was refused ("write <integrator type="raycast"/> in the scene"): the XML had to be edited.
    Now the second sweep renders with raycast (its records' keys hold raycast's options, not volpath's), says
    so in one line, re-renders the first sweep's volpath images ("integrator options changed") rather than
    keeping them, and the third re-renders them again as volpath: images of the two never mix under one key.
    Measured at 16x16: volpath's g=0.1 image mean 0.02343, raycast's 0.02415 (not equal pixels)."""
    from rcq import cli
    from rcq.io import images

    out = tmp_path / "sw"
    base = ["sweep", "scatter", "--param", "g=0.1,0.5", "-D", "res=16", "-o", str(out)]
    assert cli.main(base + ["-q"]) == 0, capsys.readouterr()
    recs = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    volpath_keys = [r["key"]["integrator"] for r in recs]
    assert all(not k.startswith("{") for k in volpath_keys), volpath_keys  # Mitsuba's description of volpath
    volpath_img = images.read_exr(str(out / "g-0.1.exr"))
    capsys.readouterr()

    assert cli.main(base + ["--integrator", "raycast", "--reference", "samples_per_voxel=4"]) == 0
    said = capsys.readouterr().out
    assert "in place of the scene's integrator, volpath" in said, said
    assert said.count("stored image re-rendered (integrator options changed)") == 2, said
    table = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert table["integrator"] == "raycast"
    raycast_keys = [json.loads(r["key"]["integrator"]) for r in table["records"]]  # raycast's option key
    assert all(k["order"] == "post" and "tf_points" in k for k in raycast_keys), raycast_keys
    assert all(np.isfinite(r["rmse_vs_reference"]) for r in table["records"])
    raycast_img = images.read_exr(str(out / "g-0.1.exr"))
    assert raycast_img.shape == volpath_img.shape and not np.array_equal(raycast_img, volpath_img)
    assert abs(raycast_img.mean() - volpath_img.mean()) < 0.2 * volpath_img.mean()  # the same scene, lit alike

    assert cli.main(base) == 0
    said = capsys.readouterr().out
    assert said.count("stored image re-rendered (integrator options changed)") == 2, said
    again = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert "integrator" not in again and [r["key"]["integrator"] for r in again["records"]] == volpath_keys
