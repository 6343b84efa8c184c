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
