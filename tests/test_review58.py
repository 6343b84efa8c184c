r"""Review 58: the README, ``rcq --help`` and the examples taken literally by a new user. Each test's docstring
says what the user did, what happened before and what happens now."""

from __future__ import annotations

from rcq import cli


def test_render_alpha_without_the_opacity_aov_is_refused_before_rendering(tmp_path, capsys, monkeypatch):
    """``rcq render --help`` said of ``--alpha`` only "PNG with an alpha channel from the volume's opacity";
    a user who wrote ``rcq render demo -o x.png --alpha`` (or ``-o x.jpg --alpha``) waited for the whole
    render (the 512x512 demo: 2.1 s at a load of 8 on 2 cores; a large scan minutes) and was then refused
    (needs ``--raycast opacity_aov=true``; JPEG has no alpha). Now the help names the flag an XML scene needs,
    and both refusals come before the render (measured: no render call), with the same words."""
    import rcq.io.scene as scene_io

    assert cli.main(["render", "--help"]) == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--alpha PNG with an alpha channel from the volume's opacity (an XML scene: with --raycast " \
           "opacity_aov=true" in help_text

    def no_render(*a, **k):
        raise AssertionError("rendered before refusing --alpha")

    monkeypatch.setattr(scene_io, "render", no_render)
    assert cli.main(["render", "demo", "-D", "res=8", "--alpha", "-q", "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcq: error: --alpha: an alpha channel needs the opacity AOV") and \
        "--raycast opacity_aov=true" in err, err
    assert cli.main(["render", "demo", "-D", "res=8", "--alpha", "--raycast", "opacity_aov=true", "-q",
                     "-o", str(tmp_path / "x.jpg")]) == 2
    assert "JPEG has none" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
    monkeypatch.undo()  # with the AOV, the flag the help names, it renders: an RGBA PNG
    from PIL import Image

    assert cli.main(["render", "demo", "-D", "res=8", "--alpha", "--raycast", "opacity_aov=true", "-q",
                     "-o", str(tmp_path / "x.png")]) == 0
    assert Image.open(tmp_path / "x.png").mode == "RGBA"


def test_tf_points_as_a_tensor_in_load_dict_works_and_the_readme_says_what_it_prints(capfd):
    """The option table offers, for ``mi.load_dict``, ``tf_points`` as the joined string or a (K, 5)
    ``mi.TensorXf(np.array(points, dtype=np.float32))``. A user who took the tensor got the TF, and three lines
    on stderr, ``nanobind: implicit conversion from type 'TensorXf' to type 'drjit.scalar.Array3f64' failed!``
    (and ``mitsuba.ScalarColor3f``, ``ScalarColor3d``), printed by Mitsuba 3.9.1's parser (C++, not a Python
    warning: no filter hides them) while it tries a colour first, which read like a failure. Now the table
    says they are printed and harmless; this holds both: the tensor gives the string's points (as float32),
    and the parser prints exactly those three lines (should a Mitsuba stop printing them, the note is stale).
    (Session 36: in this process, the C library's stderr read at its file descriptor (``capfd``) after
    ``fflush``: the lines sit in C's buffer until then; before, a child's stderr, 1.8 s cold.)"""
    import ctypes

    import mitsuba as mi
    import numpy as np

    import rcq.plugins  # noqa: F401  (registers raycast)

    libc = ctypes.CDLL(None)
    points = [[0, 0, 0, 0, 0], [0.5, 1, 0.6, 0.2, 0.1], [1, 1, 1, 1, 0.9]]
    a = mi.load_dict({"type": "raycast", "tf": "linear",
                      "tf_points": "; ".join(" ".join(map(str, row)) for row in points)})
    libc.fflush(None)
    capfd.readouterr()  # (what earlier code left in C's buffers: not this load's)
    b = mi.load_dict({"type": "raycast", "tf": "linear", "tf_points": mi.TensorXf(np.array(points, dtype=np.float32))})
    libc.fflush(None)
    err = capfd.readouterr().err
    pa, pb = a.options.tf.points, b.options.tf.points
    assert np.array_equal(pa.astype(np.float32), pb), (pa, pb)
    assert pb.shape == (3, 5)
    lines = [ln for ln in err.splitlines() if ln.startswith("nanobind:")]
    assert len(lines) == 3 and all(ln.startswith("nanobind: implicit conversion from type 'TensorXf'")
                                   and ln.endswith("failed!") for ln in lines), err
    from tests.test_review12 import README

    assert "harmless `nanobind: implicit conversion from type 'TensorXf' ... failed!` lines" in \
        open(README, encoding="utf-8").read()


def test_the_readme_quotes_the_tf_units_warning_as_rcq_prints_it(tmp_path, capsys, monkeypatch):
    """README, "A warning that saves the hour", quotes the line ``rcq render anatomical.nii --preset
    mni_tf.json`` prints (nibabel's test scan, the MNI example's TF for [0, 1]). The quote stopped at
    "(opacity 0.9))" where rcq goes on with the remedy, "; to stretch the preset over the scan's range, as
    ParaView's Rescale to data range does: --preset 'mni_tf.json@data'": a user reading the README did not
    learn the suffix the warning offers. Now the quote is the whole line, and this test renders it and
    compares the two, word for word."""
    import os
    import re

    import nibabel

    from tests.test_review12 import README

    anatomical = os.path.join(os.path.dirname(nibabel.__file__), "tests", "data", "anatomical.nii")
    (tmp_path / "mni_tf.json").write_text('{"type": "linear", "points": [[0, 0, 0, 0, 0], [0.7, 1, 0.9, 0.8, 0.3], '
                                          '[1, 1, 1, 1, 0.9]]}', encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["render", anatomical, "-o", "w.png", "--res", "16", "--preset", "mni_tf.json", "-q"]) == 0
    said = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("rcq: warning: preset mni_tf.json")]
    quoted = re.search(r"`(rcq: warning: preset mni_tf\.json:[^`]*)`", open(README, encoding="utf-8").read())
    assert quoted and len(said) == 1
    assert " ".join(quoted.group(1).split()) == " ".join(said[0].split()), (quoted.group(1), said[0])


def test_rcq_render_scatter_renders_volpath_as_the_readme_now_says(tmp_path, capsys):
    """README, "Scenes": "`scatter` (... single scattering, against `volpath -D max_depth=2`)", and the XML's
    comment "(-D integrator=volpath -D max_depth=2)": a user read the scene as raycast's, to be switched to
    volpath. ``rcq render scatter -o x.exr`` rendered volpath (the XML's default integrator, at max_depth 2),
    and ``-D integrator=raycast`` was refused (raycast has no max_depth). The scene is kept (the tests of
    single scattering load it as volpath's reference); the README and the comment now say so: volpath is
    its integrator, ``rcq compare scatter`` renders raycast against it, and the switch is refused. review311: raycast
    takes max_depth now, checked against the scene: the switch renders raycast (its max_depth 2 is what raycast
    computes of a scattering medium), ``-D max_depth=-1`` with it refused naming max_depth=2."""
    import rcq.scenes
    from rcq.io.scene import load_scene
    from tests.test_review12 import README

    path = rcq.scenes.path("scatter.xml")
    scene = load_scene(path, res=8)
    import mitsuba as mi

    assert str(scene.integrator()) == str(mi.load_dict({"type": "volpath", "max_depth": 2}))  # volpath's own
    assert cli.main(["render", "scatter", "-D", "res=8", "-D", "spp=1", "-D", "integrator=raycast", "-q",
                     "-o", str(tmp_path / "x.exr")]) == 0
    assert (tmp_path / "x.exr").is_file()
    capsys.readouterr()
    assert cli.main(["render", "scatter", "-D", "res=8", "-D", "integrator=raycast", "-D", "max_depth=-1", "-q",
                     "-o", str(tmp_path / "y.exr")]) == 2
    err = capsys.readouterr().err
    assert "max_depth=-1" in err and "max_depth=2" in err, err
    readme = " ".join(open(README, encoding="utf-8").read().split())
    assert "`rcq render scatter` renders volpath's image" in readme and \
        "`-D integrator=raycast` renders raycast, its `max_depth` 2 checked" in readme
    comment = " ".join(open(path, encoding="utf-8").read().split("-->")[0].split())
    assert "The integrator is volpath" in comment and "-D integrator=raycast renders raycast" in comment
