"""review294: an ``aov`` integrator around raycast, raycast's ``opacity_aov`` changed by ``set_options`` after the
scene was loaded, aborted the interpreter.

What a user did (review287's scene, ``S_XML`` below): an ``aov`` integrator (``dd.y:depth,nn:sh_normal``) around
raycast, a homogeneous medium in a sphere, a spot light, an rgba film; then
``nested_raycasts(scene.integrator())[0].set_options(opacity_aov=True)`` and ``mi.render(scene, spp=2)`` (or
``rcq render s.xml --raycast opacity_aov=true``). The image came back, shape (8, 8, 9), and the process aborted at
exit with Dr.Jit's "jit_var_dec_ref(): variable r5 has no references!" (rc 134, 3 of 3 runs; with
``samples_per_voxel=16`` too; ``scene.integrator().render(...)`` called directly aborted the same).

The cause (Mitsuba 3.9.1's src/integrators/aov.cpp): the ``aov`` integrator reads its nested integrators'
``aov_names()`` once, in its constructor, and sizes its film's channels by them; ``SamplingIntegrator::render``
allocates ``new Float[n_channels]`` by that count, and the aov's ``sample`` lets raycast's Python ``sample`` copy
its AOVs into it (``std::copy(aovs_.begin(), aovs_.end(), aovs)`` in the binding), then steps on by raycast's
``aov_names().size()`` of now. Loaded without the opacity AOV and given it later, raycast returned one AOV more
than the array holds room for: the aov's last channel (nn.Z) was written one Float past the array's end, a
Dr.Jit variable index assigned over memory not reference-counted as one, hence the abort. The other way round
(loaded with it, set_options(opacity_aov=False)) left a channel unwritten: "jit_var_scatter(r0, ...): operands
have incompatible sizes!". Not a Dr.Jit bug: the layout is fixed at load, and raycast changed it.

After: the change is refused with an OptionError naming opacity_aov (``rcq render``: rc 2, before rendering);
opacity_aov given in the scene itself renders with the aov's channels where they belong; raycast as the scene's
own integrator (whose film is prepared by raycast's current AOVs at every render) takes the change as before.

The abort cannot be caught in-process, so each case runs in a subprocess that must exit 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import rcq

#: the checkout whose rcq this test imported: the subprocesses import the same one
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(rcq.__file__)))

#: review287's scene (/tmp/crash294/s.xml): the nested integrator's type is ``$integ`` (raycast by default), its
#: opacity_aov given by ``$opac``
S_XML = """<scene version="3.0.0">
    <default name="integ" value="raycast"/>
    <default name="res" value="8"/>
    <default name="opac" value="false"/>
    <integrator type="aov">
        <string name="aovs" value="dd.y:depth,nn:sh_normal"/>
        <integrator type="$integ" name="main"><boolean name="opacity_aov" value="$opac"/></integrator>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/><integer name="height" value="$res"/>
            <string name="pixel_format" value="rgba"/><rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="spot">
        <transform name="to_world"><lookat origin="2, 2, 2" target="0, 0, 0" up="0, 1, 0"/></transform>
        <rgb name="intensity" value="10, 8, 6"/>
        <float name="cutoff_angle" value="20"/>
    </emitter>
    <shape type="sphere">
        <float name="radius" value="0.9"/>
        <bsdf type="null"/>
        <medium type="homogeneous" name="interior">
            <rgb name="albedo" value="0.9, 0.7, 0.5"/>
            <float name="sigma_t" value="1.5"/>
            <phase type="hg"><float name="g" value="0.4"/></phase>
        </medium>
    </shape>
</scene>
"""

#: the subprocess: loads S_XML (``opac`` as argv[2]), sets the nested raycast's options (argv[3], a Python dict),
#: renders through mi.render or (argv[4] == "direct") the aov's own render, and prints what came of it: the image's
#: shape, or the innermost exception's type and message (mi.render's custom op wraps it in a RuntimeError)
SCRIPT = textwrap.dedent("""
    import ast, sys
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import numpy as np
    import rcq
    from rcq.io.scene import nested_raycasts
    scene = mi.load_file(sys.argv[1], opac=sys.argv[2])
    nested_raycasts(scene.integrator())[0].set_options(**ast.literal_eval(sys.argv[3]))
    try:
        if sys.argv[4] == "direct":
            img = scene.integrator().render(scene, scene.sensors()[0])
        else:
            img = mi.render(scene, spp=2)
        print("RENDERED", np.array(img).shape)
    except Exception as e:
        while e.__cause__ is not None or e.__context__ is not None:
            e = e.__cause__ or e.__context__
        print("REFUSED", type(e).__name__, str(e))
""")


def _run(tmp_path, args):
    if not (tmp_path / "s.xml").exists():
        (tmp_path / "s.xml").write_text(S_XML)
    (tmp_path / "run.py").write_text(SCRIPT)
    env = dict(os.environ, PYTHONPATH=_ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
               RCQ_TEST_DIR=os.path.dirname(os.path.abspath(__file__)))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=600)


# the variants of the bisection that aborted on main (rc 134): opacity_aov set after loading, with
# samples_per_voxel=16 too, and the aov's render called directly (no mi.render: raycast's sample alone sees it);
# and the other way round, which on main failed with Dr.Jit's "operands have incompatible sizes" for r0
# slow tier (session 35): [false-options1-mi.render] (a second option set beside opacity_aov); the default run keeps
# the refusal of opacity_aov set alone in [false-options0-mi.render], through raycast's sample in
# [false-options2-direct] and the other way round in [true-options3-mi.render]
@pytest.mark.parametrize("opac, options, how", [
    ("false", {"opacity_aov": True}, "mi.render"),
    pytest.param("false", {"opacity_aov": True, "samples_per_voxel": 16.0}, "mi.render", marks=pytest.mark.slow),
    ("false", {"opacity_aov": True}, "direct"),
    ("true", {"opacity_aov": False}, "mi.render"),
])
def test_changing_a_nested_raycasts_aovs_is_refused_not_an_abort(tmp_path, opac, options, how):
    proc = _run(tmp_path, ["run.py", "s.xml", opac, repr(options), how])
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("REFUSED OptionError raycast nested in an aov integrator"), last
    now = "true" if options["opacity_aov"] else "false"
    assert f"(opacity_aov={now}), not those it was loaded with" in last and "(opacity_aov=" + opac + ")" in last
    assert "jit_var_dec_ref" not in proc.stderr


def test_a_grid_without_lights_under_an_aov_is_refused_too(tmp_path):
    """Not the sphere, the spot light, the homogeneous medium or the rgba film: review287's grid scene (an aov with
    one AOV, dd.y:depth, around raycast, a 4^3 grid of 0.5, an rgb film, no emitter), opacity_aov set after
    loading, aborted on main as well (rc 134, "jit_var(r96): unknown variable!"); review287 saw it render because
    its raycast had opacity_aov in the dict it was loaded from."""
    last = _python(tmp_path, """
        import mitsuba as mi
        mi.set_variant("llvm_ad_rgb")
        import numpy as np
        import rcq
        from rcq.io.scene import nested_raycasts
        import os, sys
        sys.path.append(os.environ["RCQ_TEST_DIR"])  # (tests/ itself: under `bash run.sh test` rcq is the wheel's)
        from conftest import grid_scene
        integrator = {"type": "aov", "aovs": "dd.y:depth", "main": {"type": "raycast"}}
        scene = mi.load_dict(grid_scene(np.full((4, 4, 4), 0.5, np.float32), integrator=integrator))
        nested_raycasts(scene.integrator())[0].set_options(opacity_aov=True)
        try:
            print("RENDERED", np.array(mi.render(scene, spp=2)).shape)
        except Exception as e:
            while e.__cause__ is not None or e.__context__ is not None:
                e = e.__cause__ or e.__context__
            print("REFUSED", type(e).__name__, str(e))
    """)
    assert last.startswith("REFUSED OptionError raycast nested in an aov integrator: set_options makes"), last


def test_a_raycast_nested_in_moment_is_refused_too_not_its_opacity_dropped(tmp_path):
    """Mitsuba 3.9.1's ``moment`` steps on by the AOV count it read when built: on main the opacity AOV set after
    loading was overwritten by moment's own X channel, the image (8, 8, 10) without it, rc 0 (silently). Now the
    same OptionError, naming the moment integrator (which prints itself "Scene[...]": it was named "Scene")."""
    moment = S_XML.replace('<integrator type="aov">', '<integrator type="moment">').replace(
        '<string name="aovs" value="dd.y:depth,nn:sh_normal"/>', "")
    (tmp_path / "m.xml").write_text(moment)
    proc = _run(tmp_path, ["run.py", "m.xml", "false", repr({"opacity_aov": True}), "mi.render"])
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("REFUSED OptionError raycast nested in a moment integrator: set_options makes"), last


def test_the_cli_refuses_raycast_opacity_aov_for_a_nested_raycast_before_rendering(tmp_path, capsys):
    """``rcq render s.xml --raycast opacity_aov=true``: rc 134 after the render on main; now rc 2, no EXR."""
    (tmp_path / "s.xml").write_text(S_XML)
    proc = _run(tmp_path, ["-m", "rcq", "render", "s.xml", "--spp", "2", "--raycast", "opacity_aov=true",
                           "-o", "x.exr"])
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "rcq: error: raycast nested in an aov integrator: --raycast makes its AOVs opacity" in proc.stderr
    assert not (tmp_path / "x.exr").exists()
    # review287's --alpha message stays for opacity_aov given in the scene (its advice, to render without --alpha,
    # holds there); refused before rendering, in this process
    from rcq.cli import main

    assert main(["render", str(tmp_path / "s.xml"), "-D", "opac=true", "--alpha", "-o", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err
    assert "the scene's raycast is nested in its aov" in err and "render without --alpha" in err, err


def _python(tmp_path, script):
    (tmp_path / "s.xml").write_text(S_XML)
    (tmp_path / "script.py").write_text(textwrap.dedent(script))
    proc = _run(tmp_path, ["script.py"])
    assert proc.returncode == 0, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    return proc.stdout.strip().splitlines()[-1]


def test_opacity_aov_given_in_the_scene_keeps_the_aovs_channels(tmp_path):
    """The supported route: opacity_aov in the XML. Mitsuba 3.9.1's aov image is raycast's own image (R G B A,
    then its opacity) and then the aov's AOV channels, main.opacity among them: 4 + 4 = 8 channels without the
    opacity AOV (dd.y, nn.X, nn.Y, nn.Z last), 5 + 5 = 10 with it. The aov's own channels (depth, shading
    normal: from its own ray intersection, which raycast's AOV does not touch) are the last four in both, equal
    bit for bit (same seed); on main after set_options they were written one slot on (the opacity in dd.y's).
    (Session 35: rendered in this process, not a child's: no option is changed after loading here, the route that
    aborted; 2.2 s cold before, most of it the child's start.)"""
    import mitsuba as mi

    (tmp_path / "s.xml").write_text(S_XML)
    without, with_ = (np.array(mi.render(mi.load_file(str(tmp_path / "s.xml"), opac=o), spp=2, seed=3))
                      for o in ("false", "true"))
    assert without.shape == (8, 8, 8) and with_.shape == (8, 8, 10)
    np.testing.assert_array_equal(with_[..., 6:], without[..., 4:])
    depth = without[..., 4]
    assert depth.max() > 0.0 and depth.min() == 0.0  # the sphere seen (t > 0) and missed (0) both
    opacity = with_[..., 4]
    assert opacity.min() >= 0.0 and opacity.max() <= 1.0 and opacity.max() > 0.0


def test_a_raycast_that_is_the_scenes_integrator_still_takes_opacity_aov_from_set_options(tmp_path):
    """Not over-refused: raycast as the scene's integrator (its film prepared by its own AOVs at each render), and
    the nested raycast rendered alone (``mi.render(scene, integrator=nested)``, its own render), take the change:
    an rgba film's R G B A, plus the opacity channel."""
    plain = S_XML.replace('<integrator type="aov">\n        <string name="aovs" value="dd.y:depth,nn:sh_normal"/>\n'
                          '        <integrator type="$integ" name="main">', '<integrator type="raycast">')
    plain = plain.replace("</integrator>\n    </integrator>", "</integrator>")
    assert plain.count("<integrator") == 1
    (tmp_path / "plain.xml").write_text(plain)
    last = _python(tmp_path, """
        import mitsuba as mi
        mi.set_variant("llvm_ad_rgb")
        import numpy as np
        import rcq
        from rcq.io.scene import nested_raycasts
        top = mi.load_file("plain.xml")
        shapes = [np.array(mi.render(top, spp=2)).shape]
        top.integrator().set_options(opacity_aov=True)
        shapes.append(np.array(mi.render(top, spp=2)).shape)
        nested_scene = mi.load_file("s.xml")
        inner = nested_raycasts(nested_scene.integrator())[0]
        inner.set_options(opacity_aov=True)
        shapes.append(np.array(mi.render(nested_scene, integrator=inner, spp=2)).shape)
        print("SHAPES", shapes)
    """)
    assert last == "SHAPES [(8, 8, 4), (8, 8, 5), (8, 8, 5)]"
