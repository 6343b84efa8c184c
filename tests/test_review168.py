"""review168: a review of review162 (files named relative to a scene), review166 and review163 (the environment's
noise seeded by (piece, j), medium_box's frame kept on the grid)."""

from __future__ import annotations

import numpy as np
import pytest

from rcq import cli
from rcq.io.images import read_exr

# review156's hand-written raycast scene (a cube of g.vol) and its ramp grid (0.6 x + 0.4 y, 6^3)
from tests.test_review156 import _TF_SCENE, _ramp  # noqa: E402

_WINDOW = '{"type": "window", "lo": 0.3, "hi": 0.6}'
_OTHER = '{"type": "window", "lo": 0.1, "hi": 0.9}'
_POINTS = '<string name="tf_points" value="0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.9"/>'


def _render(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    rc = cli.main(["render", *args, "--spp", "1"])
    said = capsys.readouterr()
    return rc, said.out + said.err


def test_a_raycast_tf_name_in_the_working_folder_is_that_file_where_the_xml_names_a_path_folders(
        tmp_path, capsys, monkeypatch):
    """A scene with ``<path value="tfs"/>`` whose integrator says ``tf="window.json"`` (found by Mitsuba in
    ``project/tfs/``); the user, in ``work/`` with a ``window.json`` of other contents, runs ``rcq render
    ../project/scene.xml --raycast tf=window.json``. The rule (``rcq.io.scene.user_file``): a name typed on the
    command line is the working folder's where it is there and not beside the scene (``project/window.json`` does
    not exist). Before: the typed name was passed on relative, and the options took it as the name the XML gave,
    the file found at the load (``RaycastOptions._files``): ``tfs/window.json`` rendered, without a word, bit for
    bit (max |difference| 0 to the render of its absolute path, 1.0 to the working folder's). Now the working
    folder's file renders: bit for bit its absolute path's, 1.0 from the path folder's (a window 0.3..0.6 against
    0.1..0.9 on a ramp 0..1: some pixel is opaque in one, clear in the other)."""
    project, work = tmp_path / "project", tmp_path / "work"
    (project / "tfs").mkdir(parents=True)
    work.mkdir()
    _ramp(project / "g.vol")
    (project / "tfs" / "window.json").write_text(_WINDOW)
    (work / "window.json").write_text(_OTHER)
    xml = (_TF_SCENE.replace(_POINTS, "").replace('<string name="tf" value="linear"/>',
                                                   '<string name="tf" value="window.json"/>')
           .replace('<scene version="3.0.0">', '<scene version="3.0.0">\n    <path value="tfs"/>'))
    assert 'value="window.json"' in xml and "tf_points" not in xml and '<path value="tfs"/>' in xml
    (project / "scene.xml").write_text(xml)
    monkeypatch.chdir(work)
    for args, out in ((["--raycast", "tf=window.json"], "typed.exr"),
                      (["--raycast", f"tf={work / 'window.json'}"], "work.exr"),
                      (["--raycast", f"tf={project / 'tfs' / 'window.json'}"], "tfs.exr")):
        rc, said = _render(capsys, "../project/scene.xml", *args, "-o", out)
        assert rc == 0, said
    typed, mine, theirs = (read_exr(f)[..., :3] for f in ("typed.exr", "work.exr", "tfs.exr"))
    assert np.abs(mine - theirs).max() > 0.5  # the two files render apart: the test can tell them
    np.testing.assert_array_equal(typed, mine)


@pytest.mark.parametrize("value, said", [(np.float64(2.0), "(got 2.0)"), (np.float32(1.5), "(got 1.5)"),
                                         (np.float64("nan"), "(got nan)"), (2.0, "(got 2.0)"), (2, "(got 2)"),
                                         (np.array([2.0, 0.0, 0.0]), "(got (2.0, 0.0, 0.0))")])
def test_a_numpy_scalar_colour_out_of_range_is_said_by_its_digits(value, said):
    """A user's script sets a TF colour from NumPy arithmetic, ``RaycastOptions(tf="window", tf_color=np.float64(2.0),
    ...)`` (a grey out of [0, 1]). review166 said numbers by their digits, not NumPy 2's reprs, for sequences; a
    NumPy float64 scalar is a Python float too and was shown by its repr: "(got np.float64(2.0))" (NaN: "(got
    np.float64(nan))"), a float32 scalar as a one-tuple "(got (1.5))". Now "(got 2.0)", "(got nan)", "(got 1.5)";
    a Python float, int and a NumPy array are said as before."""
    from rcq.errors import OptionError
    from rcq.options import RaycastOptions

    with pytest.raises(OptionError) as e:
        RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.8, tf_color=value)
    assert "'tf_color' must be one or three" in str(e.value) and said in str(e.value), str(e.value)
    assert "np." not in str(e.value)


def _sky_ball():
    """A heterogeneous ball (radius 1, a 16^3 blob, scale 3, albedo 0.8) under a constant sky alone (the
    environment's single scattering is all its light): its rays' pieces are the sphere's (``medium_intervals``)."""
    import mitsuba as mi

    c = -1 + 2 * (np.arange(16) + 0.5) / 16
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    data = np.maximum(0.0, 1.0 - (x * x + y * y + z * z) / 0.3).astype(np.float32)[..., None]
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[1.25, 1.5, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 2}},
        "ball": {"type": "sphere", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 3.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "env": {"type": "constant", "radiance": 1.0}})


def test_reverse_and_forward_mode_differentiate_the_same_sky_noise():
    """A user differentiates the sky-lit ball's image with respect to its grid, once in reverse mode
    (``render_backward`` of an image of ones, dotted with a direction) and once in forward mode (``render_forward``
    along that direction), same seed. Both derive the same estimator only where the backward pass's primal march
    and its replay draw the environment's directions that the forward pass draws: review163 names each sample by
    (piece, j) (the ball's pieces) in place of its position's bits. Measured (llvm_ad_rgb): 3.265419282 and
    3.265419303, 6e-9 apart relatively (the float32 sums' order); another seed's forward derivative, 3.409710713, is
    4.4e-2 away (checked as over 1e-3: the test can tell a redraw). The code before agreed too (its draws were a
    function of the sample's point, which the replay recomputes bit for bit). No fix: a property the review found
    no test of."""
    import drjit as dr
    import mitsuba as mi

    scene = _sky_ball()
    key = "ball.interior_medium.sigma_t.data"
    params = mi.traverse(scene)
    shape = np.array(params[key]).shape
    direction = mi.TensorXf(np.random.default_rng(0).normal(size=shape).astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    image = mi.render(scene, seed=3, spp=2)
    scene.integrator().render_backward(scene, params, dr.ones(mi.TensorXf, image.shape), seed=3, spp=2)
    reverse = float((np.array(dr.grad(params[key]), np.float64) * np.array(direction, np.float64)).sum())

    def forward(seed):
        p = mi.traverse(scene)
        dr.enable_grad(p[key])
        p.update()
        dr.set_grad(p[key], direction)
        return float(np.array(scene.integrator().render_forward(scene, p, seed=seed, spp=2), np.float64).sum())

    same, other = forward(3), forward(4)
    print(f"reverse {reverse:.10g} forward {same:.10g} another seed {other:.10g}")
    assert abs(same) > 1.0  # a derivative, not a zero
    assert abs(reverse - same) <= 1e-5 * abs(same), (reverse, same)
    assert abs(other - same) > 1e-3 * abs(same), (other, same)


@pytest.mark.parametrize("option", ["tf", "volume_tf"])
def test_set_options_after_a_chdir_finds_a_tf_name_in_the_new_working_folder(tmp_path, monkeypatch, option):
    """A Python session loads ``project/scene.xml`` (a linear TF), works in ``a/``: ``set_options(tf="w.json")``
    (or ``volume_tf='{"box": "w.json"}'``) renders ``a/w.json``; then ``os.chdir("b")`` and the same call, to
    render ``b/w.json`` (the options' rule: a name given to set_options is relative to the working folder). Before:
    the options remembered the name as the file first found (review162's ``RaycastOptions._files``, meant for the
    names the scene's XML gave, found from its folder), and rendered ``a/w.json`` again: max |difference| 0 to the
    first image, 1.0 to ``b/w.json``'s absolute path's. Now ``b/w.json``: 0 to its absolute path's, 1.0 to ``a``'s
    (a window 0.3..0.6 against 0.1..0.9 on a ramp 0..1)."""
    import mitsuba as mi

    for d in ("project", "a", "b"):
        (tmp_path / d).mkdir()
    _ramp(tmp_path / "project" / "g.vol")
    (tmp_path / "project" / "scene.xml").write_text(_TF_SCENE.replace('<shape type="cube">',
                                                                      '<shape type="cube" id="box">'))
    (tmp_path / "a" / "w.json").write_text(_WINDOW)
    (tmp_path / "b" / "w.json").write_text(_OTHER)
    scene = mi.load_file(str(tmp_path / "project" / "scene.xml"))
    integrator = scene.integrator()

    def render(name):
        value = name if option == "tf" else '{"box": "%s"}' % name
        integrator.set_options(**{option: value})
        return np.array(mi.render(scene, spp=1, seed=0))

    monkeypatch.chdir(tmp_path / "a")
    first = render("w.json")
    monkeypatch.chdir(tmp_path / "b")
    second = render("w.json")
    by_path = render(str(tmp_path / "b" / "w.json"))
    assert np.abs(by_path - first).max() > 0.5  # the two files render apart: the test can tell them
    np.testing.assert_array_equal(second, by_path)


def test_an_xml_tf_file_of_the_working_folder_survives_a_chdir_and_an_option(tmp_path, monkeypatch):
    """A Python session in ``project/`` loads ``scene.xml`` there (its integrator's ``tf="w.json"``, beside it: the
    working folder's), then ``os.chdir("../elsewhere")`` (which holds another ``w.json``) and
    ``set_options(samples_per_voxel=4)``: the copy must keep the file the XML's name was found as; then
    ``set_options(tf="w.json")``, a name given there, is the working folder's of then (``elsewhere/w.json``). Before
    (review162's memory of every find): the first right, the second the XML's file again (0 apart, 1.0 from
    ``elsewhere/w.json``); with this review's first fix alone (the working folder's finds not kept) the first
    rendered ``elsewhere/w.json`` (as before review162). Now both as meant, bit for bit the renders of the files'
    absolute paths, which are 1.0 apart."""
    import mitsuba as mi

    project, elsewhere = tmp_path / "project", tmp_path / "elsewhere"
    project.mkdir()
    elsewhere.mkdir()
    _ramp(project / "g.vol")
    (project / "w.json").write_text(_WINDOW)
    (elsewhere / "w.json").write_text(_OTHER)
    (project / "scene.xml").write_text(_TF_SCENE.replace(_POINTS, "").replace(
        '<string name="tf" value="linear"/>', '<string name="tf" value="w.json"/>'))
    monkeypatch.chdir(project)
    scene = mi.load_file("scene.xml")
    integrator = scene.integrator()
    monkeypatch.chdir(elsewhere)

    def render(**opts):
        integrator.set_options(**opts)
        return np.array(mi.render(scene, spp=1, seed=0))

    kept = render(samples_per_voxel=4)
    xml_file = render(tf=str(project / "w.json"))
    here = render(tf=str(elsewhere / "w.json"))
    assert np.abs(xml_file - here).max() > 0.5  # the two files render apart
    np.testing.assert_array_equal(kept, xml_file)
    integrator.set_options(tf="w.json")  # given again, here: the working folder's now
    np.testing.assert_array_equal(np.array(mi.render(scene, spp=1, seed=0)), here)
