"""Session 15's own fixes (the lead's), each with the user's steps.

``rcq scenes -o DIR`` ended by suggesting ``rcq render demo``: a name alone renders the packaged copy of
the scene, so a user who edited ``DIR/demo.xml`` and followed the suggestion rendered the unedited scene
(review77's note). The suggestion now renders the written file, and says what a name alone renders.
"""

from __future__ import annotations

import os
import shlex

import rcq.cli


def test_scenes_suggests_rendering_the_written_file(tmp_path, capsys):
    folder = tmp_path / "my scenes"
    assert rcq.cli.main(["scenes", "-o", str(folder)]) == 0
    out = capsys.readouterr().out
    written = os.path.join(str(folder), "demo.xml")
    assert os.path.isfile(written)
    assert f"rcq render {shlex.quote(written)} -o" in out  # a folder with a space: quoted, to copy
    assert "rcq render demo -o" not in out  # a name alone is not what to run on an edited folder
