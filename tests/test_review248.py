"""review248: the open world, scenes and scripts written the way other Mitsuba users write them (``mi.load_dict``
media from NumPy grids, meshes, cameras inside and behind the medium, variant switches, the command line on a
project folder of spaces and accents), each checked against volpath or a hand-reasoned image.
"""

from __future__ import annotations

from rcq import cli

# ---------------------------------------------------------------------------------------------------------
# 1. a swept <default> that fills what is drawn, with a reference that does not set it

SCENE = """<scene version="3.0.0">
    <default name="spp" value="4"/>
    <default name="res" value="8"/>
    <default name="integrator" value="raycast"/>
    <default name="f" value="2"/>
    <default name="lo" value="0.2"/>
    <default name="density" value="2"/>
    <default name="depth" value="3"/>
    <integrator type="$integrator">
        <float name="samples_per_voxel" value="$f"/>
        <float name="tf_lo" value="$lo"/>
        <integer name="max_depth" value="$depth"/>
    </integrator>
    <sensor type="perspective">
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/></film>
    </sensor>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="g.vol"/></volume>
            <float name="scale" value="$density"/>
        </medium>
    </shape>
</scene>
"""


def test_the_defaults_that_fill_what_is_drawn_are_found(tmp_path):
    """:func:`rcq.io.scene.drawn_defaults` on a scene of the defaults a user writes: ``lo`` fills the raycast
    integrator's ``tf_lo`` (the TF: drawn), ``density`` the medium's ``scale`` (drawn); ``f`` fills
    ``samples_per_voxel`` (how exactly), ``spp`` and ``res`` the sampler and the film, ``integrator`` the
    integrator's type (raycast or another: what the sweep compares), ``depth`` a property raycast's options do not
    name (volpath's ``max_depth``, which a raycast scene would refuse; not raycast's picture): none of those."""
    from rcq.analysis.sweep import DRAWN
    from rcq.io.scene import drawn_defaults

    path = tmp_path / "s.xml"
    path.write_text(SCENE, encoding="utf-8")
    assert drawn_defaults(str(path), DRAWN) == {
        "lo": ["the raycast integrator's tf_lo"], "density": ["<medium type=\"heterogeneous\">'s scale"]}


def test_a_swept_default_that_fills_the_tf_is_said_as_its_option_is(tmp_path, capsys):
    """A user sweeps the bundled iso scene's own ``<default name="lo">`` (it fills the window TF's ``tf_lo``) over
    f with ``--reference f=16``: the one reference renders the scene's lo = 49.5, and every image is measured
    against it. Before: the lo = 45 images' "RMSE vs reference" was 0.163 at f = 1 and 0.164 at f = 4 (not
    falling with f: the distance between two pictures) without a word, where the same sweep written ``--param
    tf_lo=45,49.5`` warns (review165). Now the default is warned of as its option is, naming what it fills; with
    ``--reference lo=45`` it is not, nor is a swept default of how exactly (``f``, ``samples_per_voxel``'s)."""
    base = ["sweep", "iso", "-D", "res=8", "--param", "f=1,2", "-q"]
    capsys.readouterr()
    assert cli.main(base + ["--param", "lo=45,49.5", "--reference", "f=8", "-o", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert ("sweep: --param lo=45,49.5 fills the raycast integrator's tf_lo, which changes what is drawn, and "
            "--reference does not set 'lo'") in err, err
    assert "--reference lo=VALUE" in err, err
    assert cli.main(base + ["--param", "lo=45,49.5", "--reference", "f=8", "--reference", "lo=45",
                            "-o", str(tmp_path / "b")]) == 0
    assert "changes what is drawn" not in capsys.readouterr().err
    assert cli.main(base + ["--reference", "f=8", "-o", str(tmp_path / "c")]) == 0
    assert "changes what is drawn" not in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------------
# 2. the flags of Mitsuba's own command line


def test_mitsubas_own_flags_are_told_what_rcq_takes(capsys):
    """A user who renders with ``mitsuba -m llvm_ad_rgb -a ../data scene.xml`` typed the same flags to rcq. Before:
    ``rcq: error: unrecognized arguments: -m llvm_ad_rgb`` alone (exit 2), and so for ``-a DIR`` (Mitsuba's resource
    search path) and ``-v``. Now the line says what they are and what rcq takes: ``--variant``, a ``<path>`` in the
    scene, nothing for ``-v``; still exit 2 and nothing rendered. Commands that take no ``--variant`` (``bits``)
    get no such hint."""
    cases = {("-m", "llvm_ad_mono"): "; -m is Mitsuba's variant flag (mitsuba -m); rcq's is --variant llvm_ad_mono",
             ("--mode=llvm_ad_mono",): ("; --mode is Mitsuba's variant flag (mitsuba -m); rcq's is --variant "
                                        "llvm_ad_mono"),
             ("-a", "../data"): ("; -a is Mitsuba's resource search path (mitsuba -a); rcq finds a scene's files as "
                                 "Mitsuba does, in its <path> folders, beside it, then in the working folder: add "
                                 '<path value="../data"/> to the scene'),
             ("-v",): "; -v is Mitsuba's verbosity flag (mitsuba -v); rcq says its steps by default (-q: fewer)"}
    for flags, said in cases.items():
        for command in (["render", "demo", "-o", "x.exr"], ["sweep", "demo", "--param", "f=1,2", "-o", "d"]):
            assert cli.main([*command, *flags]) == 2
            err = capsys.readouterr().err
            assert err.startswith(f"rcq: error: unrecognized arguments: {' '.join(flags)}{said} (see "), err
    assert cli.main(["bits", "--epsilon", "0.1", "--samples-per-voxel", "1", "-m", "x"]) == 2
    assert "Mitsuba's" not in capsys.readouterr().err
