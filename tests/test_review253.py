"""review253: review251's read of the README against rcq's messages and options, each finding fixed.

1. ``rcq render absorb --raycast hide_emitters=true`` rendered 0 in every pixel and said nothing (the README says
   raycast warns once, and why): the dark-scene check returned None for any environment emitter, hidden or not.
2. ``rcq sweep demo --param kernel_tf=parameter,literal`` said "it has no effect on this scene's renders ...:
   sweep another" of an option swept for its time.
3. ``--param skip_gaps=1,8 --param empty_space_skipping=false`` said "the gaps it jumps are empty": none is jumped.
4. ``--raycast tf_color=1,0,0`` on a linear TF named no TF that uses it.
5. ``--raycast sampels=2`` (the README's own typo) got no "did you mean".
6. A file ``demo`` in the working folder: "scene file 'demo' is not valid XML", its hiding of the bundled scene
   unsaid.
7. ``--preset nosuch`` listed .json and window:W,L, not Slicer's and ParaView's files that --help lists.
8. Drift: --help's scan formats, the plugin's docstring, skip_gaps' text against GAP_MARGIN, README's
   error_target "e.g. 1/255", which the options refuse (review197: as Mitsuba's XML <float> does).
"""

import os
import re
import subprocess
import sys
import warnings

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _rcq(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "rcq", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


# 1 ------------------------------------------------------------------------------------------------------------


def _render(d):
    """The image's colour and the raycast warnings ``mi.load_dict(d)`` and its render gave."""
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        img = np.array(mi.render(mi.load_dict(d)))[..., :3]
    return img, [str(x.message) for x in w if "every pixel's colour is 0" in str(x.message)]


def _area_light():
    return {"type": "rectangle", "emitter": {"type": "area"},
            "to_world": mi.ScalarTransform4f().translate([0, 0, -3]).scale(4)}  # behind the cube, facing the camera


@pytest.mark.parametrize("case", ["hidden sky", "scattering, no emitter"])
def test_a_render_bound_to_be_black_says_why(case):
    """Nothing an absorbing medium (albedo 0) shows: the environment hidden (``hide_emitters=true``: the sky
    behind the medium is its only light); or a scattering medium (albedo 0.5) in a scene of no emitter. Before:
    the hidden sky said nothing (max pixel 0.0, no warning); the scattering medium a warning that no scattered
    light is added. Now one warning says every pixel is 0, why, and what to change. The image is asserted 0
    too: the warning's claim."""
    d = grid_scene(np.full((4, 4, 4), 1.0), env=[1.0, 0.8, 0.6] if "sky" in case else None,
                   albedo=0.5 if "scattering" in case else 0.0,
                   integrator={"type": "raycast", "hide_emitters": "hidden" in case})
    img, said = _render(d)
    assert float(img.max()) == 0.0
    assert len(said) == 1, said
    if "sky" in case:
        assert "hide_emitters=true leaves the environment seen through the medium out" in said[0], said
        assert "set hide_emitters=false" in said[0] and "albedo above 0" in said[0], said
    else:
        assert "no emitter at all, so its scattering media have no light to scatter" in said[0], said


@pytest.mark.parametrize("case", ["sky shown", "hidden sky, scattering"])
def test_a_render_that_is_not_black_does_not_warn(case):
    """No warning where the image is not 0: the sky seen through an absorbing medium; a hidden sky that still
    lights a scattering medium (albedo 0.5: volpath's depth 0 hidden, its scattered light kept)."""
    d = grid_scene(np.full((4, 4, 4), 1.0), env=[1.0, 0.8, 0.6], albedo=0.5 if "scattering" in case else 0.0,
                   integrator={"type": "raycast", "hide_emitters": "hidden" in case})
    img, said = _render(d)
    assert float(img.max()) > 0.01 and said == []


def test_a_hidden_sky_with_an_area_light_keeps_review223s_rule(monkeypatch):
    """An area light (review223's rule, kept): volpath sees its surface, raycast draws media only and warns of the
    undrawn shape instead of the black image, hidden sky or not (the hidden environment is no area light: before
    this fix the check never got that far with any environment)."""
    # (review272: raycast draws opaque surfaces now, surfaces="lit"; this test is of the shapes it does not draw:
    # the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    d = grid_scene(np.full((4, 4, 4), 1.0), env=[1.0, 0.8, 0.6], integrator={"type": "raycast", "hide_emitters": True})
    d["light"] = _area_light()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        img = np.array(mi.render(mi.load_dict(d)))[..., :3]
    said = [str(x.message) for x in w]
    assert float(img.max()) == 0.0
    assert any("raycast draws media only" in m and "an area light" in m for m in said), said
    assert not any("every pixel's colour is 0" in m for m in said), said


def test_the_readme_command_warns(tmp_path, monkeypatch, capsys):
    """The finding's own command, through the CLI (session 36: ``cli.main`` in this process, not a subprocess:
    the warning's line is the property, not the interpreter)."""
    from rcq import cli

    monkeypatch.chdir(tmp_path)
    rc = cli.main(["render", "absorb", "--raycast", "hide_emitters=true", "-D", "res=8", "-o", "he.exr"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "rcq: warning: raycast: every pixel's colour is 0" in err and "hide_emitters=true" in err


def _tmp_dir(name):
    import tempfile

    return tempfile.mkdtemp(prefix=f"review253_{name}_")


# 2, 3 ---------------------------------------------------------------------------------------------------------


def test_a_kernel_tf_sweep_is_said_time_only():
    """Two values of kernel_tf of the same image (by design, bit for bit): before, "it has no effect on this
    scene's renders ...: sweep another"; now that the image is meant to be the same and the time differs."""
    from rcq.analysis.sweep import no_effect

    params = [("kernel_tf", ["parameter", "literal"])]
    same = ((8, 8, 3), "0" * 64)
    said = no_effect(params, {("parameter",): same, ("literal",): same})["kernel_tf"]
    assert "the time differs" in said and "sweep another" not in said, said


def test_skip_gaps_without_skipping_is_unused():
    """skip_gaps does nothing with empty_space_skipping=false (every block walked, no gap) or in order
    'preintegrated' (rcq.march.skip: its segments carry their end value, no jump). Before: unused() said None,
    and the sweep said "the gaps it jumps are empty". Now it names why; where it is used (post, pre, skipping on),
    None."""
    win = {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}
    assert "empty_space_skipping=false" in RaycastOptions(empty_space_skipping=False).unused("skip_gaps")
    assert "jumps no gap" in RaycastOptions(order="preintegrated", **win).unused("skip_gaps")
    assert RaycastOptions().unused("skip_gaps") is None
    assert RaycastOptions(order="pre", **win).unused("skip_gaps") is None
    assert RaycastOptions(order="post", **win).unused("skip_gaps") is None


@pytest.mark.parametrize("opts", [{"empty_space_skipping": False},
                                  {"order": "preintegrated", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}])
def test_where_skip_gaps_is_said_unused_it_changes_no_bit(opts):
    """The claim checked: a grid of three slabs (two gaps between them along the view) renders the same bits at
    skip_gaps 1 and 8 where unused() says so."""
    data = np.zeros((24, 8, 8), np.float32)
    data[0:4], data[10:13], data[20:24] = 0.3, 0.3, 0.3  # z slabs, empty gaps of 6 and 7 voxels between
    imgs = []
    for k in (1, 8):
        d = grid_scene(data, env=[1, 1, 1], integrator={"type": "raycast", "skip_gaps": k, **opts}, res=(6, 6))
        imgs.append(np.array(mi.render(mi.load_dict(d))))
    assert np.array_equal(imgs[0], imgs[1])


def test_the_sweep_refuses_skip_gaps_without_skipping():
    """The finding's sweep: refused before rendering, saying why (every combination leaves it unused)."""
    r = _rcq("sweep", "demo", "--param", "skip_gaps=1,8", "--param", "empty_space_skipping=false", "-D", "res=8",
             "-o", "sw", cwd=_tmp_dir("sw"))
    assert r.returncode != 0
    assert "'skip_gaps' changes nothing here: empty_space_skipping=false walks every block" in r.stderr, r.stderr


# 4, 5 ---------------------------------------------------------------------------------------------------------


def test_a_tf_option_of_another_tf_names_the_tfs_that_use_it():
    """Before: "'tf_color' given but tf='linear' does not use it" alone (only tf='none' named TFs to set)."""
    pts = "0 0 0 0 0; 1 1 1 1 1"
    with pytest.raises(OptionError, match=r"'tf_color' given but tf='linear' does not use it; set tf='window' or "
                                          r"'levoy' \(which use it\), or remove it"):
        RaycastOptions(tf="linear", tf_points=pts, tf_color="1,0,0")
    with pytest.raises(OptionError, match=r"'tf_points' given but tf='none' does not use it; set tf='linear' "
                                          r"\(which uses it\)"):
        RaycastOptions(tf_points=pts)
    with pytest.raises(OptionError, match=r"'tf_iso', 'tf_points' given but tf='window' does not use them; "
                                          r"'tf_iso' is used by tf='levoy'; 'tf_points' is used by tf='linear'"):
        RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.4, tf_iso=0.3, tf_points=pts)


def _hint(word):
    with pytest.raises(OptionError) as e:
        RaycastOptions(**{word: 2})
    m = re.search(r"did you mean '([a-z_]+)'\?( \(or [^)]*\))?", str(e.value))
    return m and m.group(0)


def test_the_readmes_typo_gets_a_suggestion():
    """``sampels``: difflib's ratio to 'samples_per_voxel' is 2*6/24 = 0.5 (under the 0.75 cutoff), so nothing was
    offered. Its longest common part with any option, 'samp' (4 of its 7 letters), starts 'samples_per_voxel' and is
    inside 'env_samples' and 'shadow_samples_per_voxel': the first suggested, the others after."""
    assert _hint("sampels") == ("did you mean 'samples_per_voxel'? (or 'env_samples', "
                                "'shadow_samples_per_voxel')")
    assert _hint("samples_per_voxle") == "did you mean 'samples_per_voxel'?"  # difflib's, as before
    assert _hint("hide") == "did you mean 'hide_emitters'?"


@pytest.mark.parametrize("word", ["xyzzy", "bogus_option_name", "foo", "qq", "mode"])
def test_a_word_that_matches_nothing_gets_no_suggestion(word):
    """No nonsense: a word that shares under 4 letters in a row (or under half its length) with every option."""
    assert _hint(word) is None


# 6 ------------------------------------------------------------------------------------------------------------


def test_a_file_hiding_a_bundled_scene_is_named(tmp_path, monkeypatch, capsys):
    """A file named ``demo`` (not XML) in the working folder: before, "scene file 'demo' is not valid XML" alone;
    now the error says that the file hides the bundled scene and that 'demo.xml' reaches it, which is checked:
    ``rcq render demo.xml`` there renders the bundled scene."""
    from rcq import cli  # (session 36: in process, not two subprocesses: the working folder is chdir's)

    (tmp_path / "demo").write_text("hello\n")
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["render", "demo", "-D", "res=8", "-o", "a.exr"])
    err = capsys.readouterr().err
    assert rc != 0
    assert "the file 'demo' in the working folder hides the bundled scene 'demo'" in err, err
    assert "give 'demo.xml'" in err, err
    rc = cli.main(["render", "demo.xml", "-D", "res=8", "-o", "b.exr"])
    err = capsys.readouterr().err
    assert rc == 0 and (tmp_path / "b.exr").is_file(), err


def test_the_hint_is_only_for_a_bare_bundled_name(tmp_path, monkeypatch):
    from rcq.io.scene import shadow_hint

    monkeypatch.chdir(tmp_path)
    for name in ("demo.xml", "mine", "mine.xml"):
        (tmp_path / name).write_text("hello\n")
    assert "give 'demo' (no file of that name here)" in shadow_hint("demo.xml")
    (tmp_path / "demo").write_text("hello\n")  # both names files: only a rename reaches the bundled scene
    assert "rename or move 'demo.xml' to render the bundled scene" in shadow_hint("demo.xml")
    assert shadow_hint("mine") == shadow_hint("mine.xml") == shadow_hint("./demo.xml") == ""
    assert shadow_hint("iso") == ""  # no file of that name: the bundled scene is what it names


# 7, 8 ---------------------------------------------------------------------------------------------------------


def test_an_unknown_preset_lists_every_form(capsys):
    """``--preset nosuch``: the error lists Slicer's and ParaView's files as --help does (one text)."""
    import rcq.cli
    from rcq.scan import foreign, presets

    with pytest.raises(OptionError) as e:
        presets.load("nosuch")
    said = str(e.value)
    for form in (".vp,", ".vp.json", "presets.xml", ".mrml", "ParaView preset .json", "colour-map .xml",
                 "window:W,L", "ct-bone", "mr-generic"):
        assert form in said, (form, said)
    assert all(s in said for s in foreign.SUFFIXES)
    with pytest.raises(SystemExit):
        rcq.cli.build_parser().parse_args(["render", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert " ".join(presets.FORMS.split()) in help_text


def test_the_help_lists_every_scan_format(capsys):
    """``rcq render --help`` and ``rcq scene --help`` named no TIFF, MRC, PAR/REC, .pvd or .vtm: now every
    extension rcq reads as a scan (rcq.io.readers.SCAN_EXTENSIONS) but .mrcs, a particle stack it refuses."""
    import rcq.cli
    from rcq.io.readers import SCAN_EXTENSIONS

    for cmd in ("render", "scene"):
        with pytest.raises(SystemExit):
            rcq.cli.build_parser().parse_args([cmd, "--help"])
        text = " ".join(capsys.readouterr().out.split()).lower()
        missing = [x for x in SCAN_EXTENSIONS if x != ".mrcs" and not re.search(re.escape(x) + r"\b", text)]
        assert missing == [], (cmd, missing)


def test_the_docstring_and_option_text_say_what_the_code_does():
    """The plugin's docstring said it rejects "scenes without one heterogeneous medium": a homogeneous medium
    renders (checked), and so do several volumes. skip_gaps' text said auto takes 1 "where no K saves more than
    it costs"; the code keeps 1 unless a K saves more than GAP_MARGIN = 5 %."""
    from rcq.march.skip import GAP_MARGIN
    from rcq.options import BY_NAME
    from rcq.plugins.raycast import RaycastIntegrator

    assert "without one heterogeneous medium" not in RaycastIntegrator.__doc__
    assert "homogeneous" in RaycastIntegrator.__doc__
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raycast"}, "env": {"type": "constant"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
                                     "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0])},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}}})
    img = np.array(mi.render(scene))[..., :3]
    # the central pixel's ray crosses the cube (2 units) at sigma_t 0.5: exp(-1) of the white sky
    assert abs(float(img[2, 2, 0]) - np.exp(-1.0)) < 0.05 and float(img[0, 0, 0]) > float(img[2, 2, 0])
    assert GAP_MARGIN == 0.05 and "more than 5 %" in BY_NAME["skip_gaps"].doc


def test_the_readme_writes_error_target_as_it_is_read():
    """README: "**`error_target`** (e.g. `1/255` ...)", which --raycast refuses (review197, as Mitsuba's XML
    <float> does). Now the decimal, which is taken."""
    text = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    assert "e.g. `1/255`" not in text
    m = re.search(r"\*\*`error_target`\*\* \(e\.g\. `([0-9.]+)`", text)
    assert m, "README's error_target paragraph"
    assert abs(RaycastOptions(error_target=m.group(1)).error_target - 1 / 255) < 1e-8
