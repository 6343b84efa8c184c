"""review221: cleanups left by session 24's final read (outside the gradient code).

1. ``rcq study``'s scan flags: what counts as "given" (a scan's flag, refused in a study of no scan) was a dict in
   rcq/cli.py (``_STUDY_SCAN_FLAGS``) that wrote each flag's default again by hand. A default changed where the
   flag is declared (``_add_scan_flags``) and not in the dict would have refused every XML scene's study with no
   flag given (``--background: flags of a scan's study``). Now the study's parser hands its own declared defaults
   to the check (``args.scan_flags``).
2. TIFF tag parsing (``tiff_spacing``) sat in rcq/io/scene.py, imported by the TIFF reader (rcq/io/stacks.py):
   moved to the reader, ``rcq.io.scene.tiff_spacing`` kept as the same function. No behaviour changes.
3. ``rcq.io.stacks._plain_scan`` was ``rcq.io.readers._plain`` with an origin: one function. No behaviour changes.
4. ``rcq.scan.render.write`` centred a scan only beyond 1e-9 of a voxel off the origin, ``render_scan`` always: a
   scan centred to float64 rounding was written at z +8.9e-16 mm and rendered at -8.9e-16 (two XML lines apart).
   Now ``centred`` holds the rule (``off_centre``) and both call it: the same scene, centring twice is once.
5. The tiled march's lane order was held one (film, spp) at a time: renders alternating spp 1 and 4 at 256^2
   rebuilt it each time (15.5 ms of a 275 ms render at 4 spp). Now several are kept (``KEEP_LANE_ORDERS``),
   bounded by ``tile_lanes_max`` lanes together (16 MiB); 0.06 ms a render (benchmarks/review221_lane_orders.py).
"""

from __future__ import annotations

import pytest

from rcq import cli
from rcq.errors import OptionError


def _sub(parser, name):
    return next(a for a in parser._actions if a.dest == "command").choices[name]


def test_the_studys_scan_flags_have_the_scan_commands_defaults():
    """Each of the study's scan flags has, unparsed, the value ``rcq scene SCAN`` and ``rcq render SCAN`` give
    the same flag unparsed (their parsers, not a list), and the study's list holds every scan flag of ``rcq scene``
    (the scan command) but its positional and output: a flag added there and not reaching the study's check would
    be taken silently by an XML scene's study."""
    parser = cli.build_parser()
    study = parser.parse_args(["study", "-o", "x"])
    scene = parser.parse_args(["scene", "scan.nii", "-o", "x.xml"])
    render = parser.parse_args(["render", "scan.nii", "-o", "x.exr"])
    assert study.scan_flags, study
    for dest, default in study.scan_flags.items():
        assert getattr(scene, dest) == default == getattr(render, dest), dest
    scene_dests = {a.dest for a in _sub(parser, "scene")._actions} - {"help", "scan", "output", "quiet", "res",
                                                                      "func"}
    assert scene_dests == set(study.scan_flags), scene_dests ^ set(study.scan_flags)
    # the defaults as the flags' help says them (hard values: preset auto, background 0, offset 0, the rest unset)
    assert study.scan_flags["preset"] == "auto" and study.scan_flags["background"] == "0"
    assert study.scan_flags["offset"] == 0 and study.scan_flags["spacing"] is None


def test_a_changed_scan_default_reaches_the_studys_check(monkeypatch):
    """A default changed where the scan flags are declared (here ``--background`` to 0.5, as a maintainer might):
    an XML scene's study with no scan flag given is not refused, and one given ``--background 0`` (the old
    default, now a flag given) is, by name. Before: the hand-written dict kept "0", so the plain study was refused
    with "--background: flags of a scan's study" and the given one taken silently."""
    declared = cli._add_scan_flags

    def changed(p, *a, **k):
        actions = declared(p, *a, **k)
        p.set_defaults(background="0.5")
        return actions

    monkeypatch.setattr(cli, "_add_scan_flags", changed)
    parser = cli.build_parser()
    plain = parser.parse_args(["study", "scene.xml", "-o", "x"])
    assert plain.background == "0.5"
    cli._study_scan_flags_refused(plain)  # no flag given: not refused
    given = parser.parse_args(["study", "scene.xml", "-o", "x", "--background", "0"])
    with pytest.raises(OptionError, match="--background: flags of a scan's study"):
        cli._study_scan_flags_refused(given)


def test_tiff_tags_are_read_where_tiffs_are():
    """2. The TIFF tag parsing (``tiff_spacing``, OME-XML's and ImageJ's units) lived in rcq/io/scene.py (the scene
    loader) and rcq/io/stacks.py, the TIFF reader, imported it from there; it is now the reader's, and the name
    ``rcq.io.scene.tiff_spacing`` (used by its hint for a TIFF under another name) is the same function. Hard
    values: 40 pixels per cm is 10 / 40 = 0.25 mm a pixel; an OME-XML PhysicalSizeX of 2 nm is 2e-6 mm; ImageJ's
    unit=micron with 4 pixels per micron is 1e-3 / 4 = 2.5e-4 mm and its spacing=3 microns 3e-3 mm."""
    from rcq.io import scene, stacks

    assert scene.tiff_spacing is stacks.tiff_spacing
    assert not hasattr(scene, "_ome_spacing") and not hasattr(scene, "_IMAGEJ_MM")
    sp, said = stacks.tiff_spacing(40.0, 40.0, 3, "")
    assert sp == [0.25, 0.25, None] and "per cm" in said
    ome = ('<OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06"><Image><Pixels PhysicalSizeX="2" '
           'PhysicalSizeXUnit="nm"/></Image></OME>')
    assert stacks.tiff_spacing(1.0, 1.0, 1, ome)[0] == [2e-6, None, None]
    sp, said = stacks.tiff_spacing(4.0, 4.0, 1, "ImageJ=1.53\nunit=micron\nspacing=3\n")
    assert sp == pytest.approx([2.5e-4, 2.5e-4, 3e-3], rel=1e-12) and "ImageJ's spacing" in said


def test_one_plain_scan_for_every_reader(tmp_path):
    """3. ``rcq.io.stacks._plain_scan`` (TIFF, MRC) was ``rcq.io.readers._plain`` (.npy, .vol, raw) with an origin:
    one function now, the origin an argument. Hard values: an MRC of 2 x 3 x 4 voxels of 5 angstroms with ORIGIN
    (10, 20, 30) angstroms lies at 1e-6, 2e-6, 3e-6 mm with 5e-7 mm voxels (1 angstrom = 1e-7 mm); a TIFF of 2
    pages of 2 x 3 pixels (x by y) with no resolution tags, given spacing 2, at the origin with 2 mm voxels; a .npy
    at the origin with 1 mm voxels."""
    import mrcfile
    import numpy as np
    import tifffile

    from rcq.io import readers, stacks
    from rcq.io.readers import read_scan

    assert not hasattr(stacks, "_plain_scan")
    vox = np.arange(24, dtype=np.float32).reshape(4, 3, 2)  # (z, y, x): mrcfile's order
    with mrcfile.new(str(tmp_path / "m.mrc")) as m:
        m.set_data(vox)
        m.voxel_size = 5.0
        m.header.origin = (10.0, 20.0, 30.0)
    scan = read_scan(str(tmp_path / "m.mrc"))
    assert np.allclose(scan.origin, [1e-6, 2e-6, 3e-6], rtol=1e-12, atol=0)
    assert np.allclose(scan.spacing, 5e-7, rtol=1e-12, atol=0) and scan.format == "mrc"
    assert scan.origin.dtype == np.float64 and np.array_equal(scan.direction, np.eye(3))
    tifffile.imwrite(str(tmp_path / "t.tif"), vox[:2].astype(np.uint16))
    scan = read_scan(str(tmp_path / "t.tif"), spacing=2)
    assert np.array_equal(scan.origin, [0, 0, 0]) and np.array_equal(scan.spacing, [2, 2, 2])
    assert scan.data.shape == (2, 3, 2) and scan.format == "tif"
    plain = readers._plain(vox, "x.npy", "npy", None)
    assert np.array_equal(plain.origin, [0, 0, 0]) and np.array_equal(plain.spacing, [1, 1, 1])
    with pytest.raises(Exception, match="'spacing' must be one number or three"):
        readers._plain(vox, "x.npy", "npy", (1, 2))


def _centred_once():
    """A 6 x 5 x 6 scan of spacing (2.2837876023363157, 0.528973903776374, 2.4769174854459033) mm centred by
    :func:`rcq.scan.render.centred` from the origin: its centre then lies float64 rounding off 0, z 8.9e-16 mm
    (found by a search of random sizes and spacings: 176 of 3000 centred once move again when centred twice)."""
    import numpy as np

    from rcq.io.readers import Scan
    from rcq.scan import render as R

    data = np.zeros((6, 5, 6), np.float32)
    data[2:4, 1:4, 2:4] = 1.0
    scan = Scan(data=data, spacing=np.array([2.2837876023363157, 0.528973903776374, 2.4769174854459033]),
                origin=np.zeros(3), direction=np.eye(3), source="blob.npy", format="npy")
    return R.centred(scan)


def test_write_and_render_scan_place_a_scan_alike(tmp_path, monkeypatch):
    """4. ``write()`` (``rcq scene``, ``rcq study SCAN``, a distributed orbit) centred a scan only beyond 1e-9 of
    its voxel off the origin, while ``render_scan`` (``rcq render SCAN``) centred every scan: a scan centred once
    (its centre z 8.9e-16 mm, float64 rounding) was written as it lay, camera and grid at z +8.9e-16, and rendered
    moved to -8.9e-16 (the XMLs differed in two lines). Both follow one rule now (``centred`` leaves a scan
    centred to rounding where it lies): the scene written and the scene rendered are the same text, and centring
    twice is centring once. Mitsuba's convention, hard values: voxel centres at (i + 0.5) / N of the unit cube,
    the box's centre is voxel 0's centre plus (N - 1) / 2 voxels, so a 4 x 2 x 2 scan of 1 mm voxels at origin
    (-1.5, -0.5, -0.5) is centred exactly (left as it lies), and at (100, 0, 0) it moves to (-1.5, -0.5, -0.5)
    exactly (100 - 101.5), the offset said in the XML's comment."""
    import numpy as np

    from rcq.io.readers import Scan
    from rcq.scan import render as R
    from rcq.scan import scene as S

    once = _centred_once()
    assert once.centre[2] != 0.0 and not R.off_centre(once)
    assert np.array_equal(R.centred(once).origin, once.origin)  # before: z moved by 1.8e-15
    prep = R.prepare(once, preset="window:1,0.5", res=16)
    written, rendered = [], []
    write_scene, load_scene = S.write_scene, S.load_scene

    def write_seen(scan, *a, **k):
        written.append(scan)
        return write_scene(scan, *a, **k)

    def load_seen(scan, *a, **k):
        rendered.append(scan)
        return load_scene(scan, *a, **k)

    monkeypatch.setattr(R, "write_scene", write_seen)
    monkeypatch.setattr(S, "load_scene", load_seen)
    xml = R.write(prep, str(tmp_path / "scan.xml"))
    img = R.render_scan(prep)
    (w,), (r,) = written, rendered
    assert np.array_equal(w.origin, r.origin), (w.origin, r.origin)
    assert S.scene_xml(w, "v.vol", prep.tf, prep.settings) == S.scene_xml(r, "v.vol", prep.tf, prep.settings)
    assert "placed centred on the origin" not in open(xml, encoding="utf-8").read()
    from rcq.io.scene import load_scene as load_file
    from rcq.io.scene import render

    assert np.array_equal(render(load_file(xml), spp=prep.settings.spp), img)  # the same image, bit for bit

    box = np.zeros((2, 2, 4), np.float32)
    box[:, :, 1] = 1.0
    exact = Scan(data=box, spacing=np.ones(3), origin=np.array([-1.5, -0.5, -0.5]), direction=np.eye(3),
                 source="box.npy", format="npy")
    assert np.array_equal(exact.centre, [0, 0, 0]) and not R.off_centre(exact)
    assert np.array_equal(R.centred(exact).origin, [-1.5, -0.5, -0.5])
    far = Scan(data=box, spacing=np.ones(3), origin=np.array([100.0, 0.0, 0.0]), direction=np.eye(3),
               source="box.npy", format="npy")
    assert R.off_centre(far) and np.array_equal(R.centred(far).origin, [-1.5, -0.5, -0.5])
    written.clear()
    text = open(R.write(R.prepare(far, preset="window:1,0.5", res=16), str(tmp_path / "far.xml")),
                encoding="utf-8").read()
    assert np.array_equal(written[0].origin, [-1.5, -0.5, -0.5])
    assert "the scanner's coordinates are these plus (101.5, 0.5, 0.5) mm" in text, text[:2000]


def test_renders_alternating_spp_keep_their_tile_orders(rng, monkeypatch, one_thread):
    """5. A user previews at 1 spp and at 4 in turn (``mi.render(scene, spp=...)``): the tiled march's lane order
    (:func:`rcq.renderer._tile_lanes`, keyed by film and spp) was held one at a time, rebuilt at every change (at
    256^2 and 4 spp 15.5 ms a render of about 275, benchmarks/review221_lane_orders.py). Now the renderer keeps
    several (``KEEP_LANE_ORDERS``), while they hold at most ``tile_lanes_max`` lanes together, the one used
    longest ago dropped. Hard values on an 8 x 8 film: 64, 128, 256 lanes at 1, 2, 4 spp; with tile_lanes_max 400
    spp 1 and 4 in turn build two orders (320 lanes), where the code before built five; spp 1, 2, 4, 2, 1 keeps 1
    and 2 (192 lanes), 4 drops 1 (448 > 400: 384 left), 2 is found, 1 is built again and drops 4.
    Each image that of the code before (``KEEP_LANE_ORDERS`` False) bit for bit, one thread (test_review202's
    reason: two threads' splats add in any order)."""
    import mitsuba as mi
    import numpy as np

    import rcq.renderer as R
    from tests.test_review202 import _scene, _sensor

    scene = _scene(rng, _sensor((8, 8)))
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(renderer, "tile_lanes_max", 400)
    built = []
    tile_lanes = R._tile_lanes

    def counted(*key):
        built.append(key[2])
        return tile_lanes(*key)

    monkeypatch.setattr(R, "_tile_lanes", counted)
    images = {}
    for keep in (False, True):
        monkeypatch.setattr(R, "KEEP_LANE_ORDERS", keep)
        renderer.__dict__.pop("_lane_tiles", None)
        built.clear()
        for k, spp in enumerate((1, 4, 1, 4, 1)):
            images[keep, k] = np.array(mi.render(scene, spp=spp, seed=k))
        assert built == ([1, 4, 1, 4, 1] if not keep else [1, 4]), (keep, built)
    for k in range(5):
        np.testing.assert_array_equal(images[True, k], images[False, k], err_msg=str(k))
    assert np.abs(images[True, 1]).max() > 0.1
    renderer.__dict__.pop("_lane_tiles", None)
    built.clear()
    for spp in (1, 2, 4, 2, 1):
        mi.render(scene, spp=spp)
    # 1, 2 kept (192); 4 drops 1 (384); 2 found (now the newest); 1 built, dropping 4 (448 > 400: 192 left)
    assert built == [1, 2, 4, 1] and list(renderer._lane_tiles) == [(8, 8, 2), (8, 8, 1)], \
        (built, list(renderer._lane_tiles))
