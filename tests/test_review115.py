"""review115: a -D (or --reference, --raycast) name given twice; -D against --reference in a sweep; the XML
scene render's progress line."""

import os

from rcq import cli
from tests.conftest import no_figures, scene_path


def test_a_define_given_twice_with_two_values_is_said(tmp_path, capsys):
    """A user runs ``rcq render fog.xml -D f=2 -D f=8``. Before: the render ran with f=8 (the last value), the
    f=2 dropped without a word. Now a warning line names both values and says the last is used (said, not
    refused: a script that appends its user's -D to its own defaults expects the last to win), and the image is
    written. The same for --reference in a sweep. The same value twice (-D res=8 -D res=8) says nothing."""
    out = tmp_path / "r.exr"
    argv = ["render", scene_path("fog.xml"), "-D", "res=8", "-D", "f=2", "-D", "f=8", "-o", str(out)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "'f' given twice" in err and "f=2" in err and "the last, f=8, is used" in err, err
    assert out.exists()
    argv = ["sweep", scene_path("fog.xml"), "--param", "f=1", "-D", "res=8", "--reference", "f=2", "--reference",
            "f=3", "-o", str(tmp_path / "sw")]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "--reference 'f' given twice" in err and "the last, f=3, is used" in err, err
    argv = ["render", scene_path("fog.xml"), "-D", "res=8", "-D", "res=8", "-o", str(out), "--quiet"]
    assert cli.main(argv) == 0
    assert "given twice" not in capsys.readouterr().err


def test_sweep_says_a_define_that_the_reference_changes(tmp_path, capsys, monkeypatch):
    """A user runs ``rcq sweep fog.xml --param spp=1,2 -D res=8 -D f=2 --reference f=8``. Before: the reference
    rendered at f=8 and the images at f=2, and nothing said that the -D f=2 (read as fixed for every render) did
    not hold for the reference. Now a warning line (said, not refused, as review112 treats -D against --param)
    names -D f=2 and --reference f=8 and says which render takes which; reference.json's defines still say
    f=8 (the reference's own). With --reference f=2 (the same as -D) nothing is said."""
    no_figures(monkeypatch)
    import json

    out = tmp_path / "sw"
    argv = ["sweep", scene_path("fog.xml"), "--param", "spp=1,2", "-D", "res=8", "-D", "f=2", "--reference", "f=8",
            "-o", str(out)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "-D f=2" in err and "--reference f=8" in err and "the reference renders with f=8" in err, err
    assert "the sweep's images with f=2" in err, err
    with open(out / "reference.json") as fh:
        assert json.load(fh)["key"]["defines"] == {"f": "8", "res": "8"}
    argv = ["sweep", scene_path("fog.xml"), "--param", "spp=1,2", "-D", "res=8", "-D", "f=2", "--reference", "f=2",
            "-o", str(tmp_path / "same")]
    assert cli.main(argv) == 0
    assert "given both by" not in capsys.readouterr().err


def test_a_long_xml_scene_render_says_a_line_while_it_works(tmp_path, capsys, monkeypatch):
    """A user renders an XML scene into a log (``rcq render fog.xml -o f.png 2> log``, stderr not a terminal).
    Before: nothing on stderr until it was done (the scan render has said a line since review112, the XML
    scene's render did not). Now: a line once the render has run LINE_EVERY seconds, naming the scene and what
    it is doing. Here LINE_EVERY is made 0.1 s and the render made to take 0.4 s more (rcq.io.scene.render wrapped
    with a sleep; the heartbeat wakes every LINE_EVERY / 4), so at least one line comes; the image and stdout's
    line are as before. (session 35: 0.2 s and 1.2 s before, each of the two renders sleeping.)"""
    import time

    from rcq.analysis import progress
    from rcq.io import scene as sc

    real = sc.render

    def slow(*a, **k):
        time.sleep(0.4)
        return real(*a, **k)

    monkeypatch.setattr(progress, "LINE_EVERY", 0.1)
    monkeypatch.setattr(sc, "render", slow)
    out = str(tmp_path / "f.png")
    assert cli.main(["render", scene_path("fog.xml"), "-D", "res=8", "-o", out]) == 0
    got = capsys.readouterr()
    lines = [ln for ln in got.err.splitlines() if ln.startswith("rcq: render fog.xml: 0/1 renders, ")]
    assert lines and "compiling the kernel and rendering the image" in lines[0], got.err
    assert got.out.startswith(f"rendered {scene_path('fog.xml')} at 8x8 in ") and os.path.isfile(out)
    # --quiet: nothing, however long it takes
    assert cli.main(["render", scene_path("fog.xml"), "-D", "res=8", "-o", out, "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_a_quick_xml_scene_render_says_nothing_more(tmp_path, capsys):
    """The same render without the sleep and at rcq's LINE_EVERY (20 s): stderr is empty, as before review115
    (a quick render's output in tests that read stderr is unchanged); --quiet the same. An EXR too."""
    for extra in ([], ["--quiet"]):
        for name in ("q.png", "q.exr"):
            argv = ["render", scene_path("fog.xml"), "-D", "res=8", "-o", str(tmp_path / name)] + extra
            assert cli.main(argv) == 0
            got = capsys.readouterr()
            assert got.err == "", got.err
            assert got.out.startswith(f"rendered {scene_path('fog.xml')} at 8x8 in ")
