"""Review 41: scenes written as other Mitsuba users write them (Mitsuba's docs and tutorials), raycast swapped in."""

import numpy as np
import pytest

from tests.test_review32 import _film_scene


def _png(path):
    from PIL import Image

    return np.asarray(Image.open(path), dtype=np.int32)


@pytest.mark.parametrize("alpha", [False, True])
def test_render_to_png_of_an_xyz_film_writes_srgb(tmp_path, capsys, alpha):
    """The user's scene has Mitsuba's ``<string name="pixel_format" value="xyz"/>`` film and they render
    straight to a picture: ``rcq render demo_xyz.xml -D res=16 -o out.png`` (or with ``--alpha --raycast
    opacity_aov=true``). Before: the PNG held X, Y, Z as if they were R, G, B (the EXR's PNG beside it was
    converted): off by up to 35/255 in a channel from the rgb film's PNG of the same render (2.8/255 on
    average; 47/255, 1.7 on average, with --alpha). Now converted to sRGB first, as the ``-o out.exr`` path and the sweep do:
    within 1/255 of the rgb film's PNG."""
    from rcq import cli

    extra = ["--alpha", "--raycast", "opacity_aov=true"] if alpha else []
    pngs = {}
    for fmt in ("rgb", "xyz"):
        out = tmp_path / f"{fmt}.png"
        argv = ["render", _film_scene(tmp_path, fmt), "-D", "res=16", "-D", "spp=1", "-o", str(out), "-q", *extra]
        assert cli.main(argv) == 0, capsys.readouterr()
        pngs[fmt] = _png(out)
    assert pngs["rgb"].shape == pngs["xyz"].shape
    d = np.abs(pngs["xyz"] - pngs["rgb"])
    assert pngs["rgb"][..., :3].std() > 5  # a picture, not a flat field
    assert d.max() <= 1, (d.max(), d.mean())
