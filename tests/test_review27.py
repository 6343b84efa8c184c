r"""A researcher's review of rcq's reports (``rcq compare``, ``rcq precision``, ``rcq fit``) on their own
scenes and target images: the numbers checked against an independent computation, target images in odd
formats and sizes. Each test's docstring says what the user did, what happened before and what happens
now, with the numbers measured."""

from __future__ import annotations

import json

import numpy as np  # noqa: F401  (the later tests)

from rcq.cli import main
from tests.conftest import homogeneous_cube_xml


def test_compare_res_sets_the_longer_side_and_keeps_the_films_aspect_ratio(tmp_path, capsys):
    """A user runs ``rcq compare scene.xml --res 16`` on a scene whose film is 64x32 (no ``res`` default),
    and another whose film is 24x48. Before, both films were made 16x16 (the report said "at 16x16",
    ``compare.json``'s key: film [16, 16]): the view stretched, a different image from the scene's. Now
    ``--res`` is the longer side and the aspect ratio is kept: 16x8 and 8x16 (the loaded films, and the
    report's line). A scene with a ``res`` default whose film is ``$res`` x ``$res`` stays square."""
    from rcq.io.scene import load_scene_with

    wide = homogeneous_cube_xml(tmp_path / "wide.xml", width=64, height=32)
    tall = homogeneous_cube_xml(tmp_path / "tall.xml", width=24, height=48)
    assert list(load_scene_with(wide, size=16).sensors()[0].film().size()) == [16, 8]
    assert list(load_scene_with(tall, size=16).sensors()[0].film().size()) == [8, 16]
    odd = homogeneous_cube_xml(tmp_path / "odd.xml", width=100, height=1)  # a line camera keeps one row
    assert list(load_scene_with(odd, size=16).sensors()[0].film().size()) == [16, 1]
    text = (tmp_path / "wide.xml").read_text(encoding="utf-8")
    (tmp_path / "named.xml").write_text(text.replace('<scene version="3.0.0">', '<scene version="3.0.0">'
                                                     '<default name="w" value="60"/>').replace('"64"', '"$w"'),
                                        encoding="utf-8")
    # a $name width: read from the scene's default, or from -D
    assert list(load_scene_with(str(tmp_path / "named.xml"), size=12).sensors()[0].film().size()) == [12, 6]
    assert list(load_scene_with(str(tmp_path / "named.xml"), {"w": 16}, size=12).sensors()[0].film().size()) \
        == [6, 12]
    out = tmp_path / "cmp"
    assert main(["compare", wide, "-o", str(out), "--quick", "--res", "16"]) in (0, 1)
    said = capsys.readouterr().out
    assert json.loads((out / "compare.json").read_text(encoding="utf-8"))["key"]["film"] == [16, 8]
    assert "at 16x8" in said, said
