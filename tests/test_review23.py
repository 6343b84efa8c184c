r"""A researcher optimising with rcq on scenes and images of their own: ``mi.traverse`` and gradients,
``rcq fit`` on their own targets, ``examples/*.py``. Each test's docstring says what the user did, what
happened before and what happens now, with the numbers measured."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from rcq.analysis import fit
from rcq.io.scene import load_scene
from rcq.scenes import path as scene_path
from tests.conftest import no_figures


def test_a_png_target_with_transparent_pixels_is_refused(tmp_path):
    """The user cut their target out (a PNG with a transparent background: straight alpha 0 there, R, G, B
    black) and ran ``rcq fit demo cut.png -D res=32 --iterations 20``. Before: the alpha was dropped
    without a word and the fit ran on the black R, G, B (384 of 1024 pixels transparent; loss 0.163 ->
    0.0037, exit 0), against a render over the scene's background. Now: refused, exit 2, naming the file
    and how many pixels are not opaque. rcq's own PNGs (alpha 255 everywhere) are read as before; the PNG
    of ``rcq render --alpha`` (colour divided by the opacity: 995 of 1024 pixels not opaque on demo at
    res=32), fitted before as that brighter colour, is refused too, pointing to the EXR."""
    import imageio.v3 as iio

    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    rgba = np.full((16, 16, 4), 200, np.uint8)
    rgba[..., 3] = 255
    iio.imwrite(tmp_path / "opaque.png", rgba)
    assert fit.read_targets([str(tmp_path / "opaque.png")], [sensor])[0].shape == (16, 16, 3)
    rgba[:, :6] = 0
    iio.imwrite(tmp_path / "cut.png", rgba)
    ga = np.stack([rgba[..., 0], rgba[..., 3]], axis=-1)  # grey and alpha
    iio.imwrite(tmp_path / "cut_la.png", ga)
    for name in ("cut.png", "cut_la.png"):
        with pytest.raises(fit.OptionError, match=r"96 of 256 pixels not fully opaque"):
            fit.read_targets([str(tmp_path / name)], [sensor])
    r = subprocess.run([sys.executable, "-m", "rcq", "fit", "demo", str(tmp_path / "cut.png"), "-D", "res=16",
                        "-o", str(tmp_path / "out"), "--iterations", "1", "-q"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "cut.png" in r.stderr and "not fully opaque" in r.stderr and "Traceback" not in r.stderr


def test_a_one_bit_png_target_is_read_white_as_white(tmp_path):
    """The user's target is a 1-bit PNG (a black-and-white silhouette, PIL mode "1"), read by
    ``rcq fit``. Before: imageio gives its pixels as bool and they were divided by 255, so white came back
    as linear 0.000304 (1/255 through the sRGB curve) and the fit was driven to a black image. Now: white
    is 1 and black 0."""
    from PIL import Image

    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    bw = np.zeros((16, 16), np.uint8)
    bw[4:12, 4:12] = 255
    Image.fromarray(bw).convert("1").save(tmp_path / "bw.png")
    t = fit.read_targets([str(tmp_path / "bw.png")], [sensor])[0]
    assert t.shape == (16, 16, 1)
    assert t[8, 8, 0] == 1.0 and t[0, 0, 0] == 0.0
    assert np.count_nonzero(t == 1.0) == 64


def test_a_fit_started_from_zero_opacity_is_refused(tmp_path, capsys, monkeypatch):
    """The user started a fit from nothing: ``rcq fit demo target.exr -D res=32 --start 0.5,0``. Before:
    every opacity 0, the image the background alone, and raycast's gradient at opacity 0 is 0 (the clamped
    side's), so the 10 iterations moved nothing: "loss 0.0262 -> 0.0262", exit 0, a tf.json of zeros. Now:
    refused, exit 2, saying why and to start above 0; nothing written. A start of 0.001 still fits."""
    no_figures(monkeypatch)
    from rcq import cli

    tgt = tmp_path / "t.exr"
    assert cli.main(["render", "demo", "-D", "res=16", "-o", str(tgt), "-q"]) == 0
    out = tmp_path / "fit0"
    with pytest.raises(fit.OptionError, match=r"opacity is 0 at the start \(a start opacity of 0\)"):
        fit.run_fit(scene_path("demo.xml"), [str(tgt)], str(out), defines={"res": "16"}, iterations=2, start=(0.5, 0.0))
    assert not out.exists()
    # (session 35: the command through cli.main, in place of a child ``python -m rcq`` (2-4 s of interpreter and
    # Mitsuba start); an exception escaping would fail here as a traceback would there; the exit codes through a
    # real interpreter are tests/test_cli.py's)
    capsys.readouterr()
    rc = cli.main(["fit", "demo", str(tgt), "-D", "res=16", "-o", str(out), "--iterations", "2", "-q", "--start",
                   "0.5,0"])
    err = capsys.readouterr().err
    assert rc == 2 and "--start 0.5,0.05" in err and "Traceback" not in err, err
    assert not out.exists()
    assert cli.main(["fit", "demo", str(tgt), "-D", "res=16", "-o", str(tmp_path / "fit1"), "--iterations", "2",
                     "-q", "--start", "0.5,0.001"]) == 0


def test_an_optimiser_step_out_of_0_1_names_the_key_and_the_clip():
    """The user's own loop: ``opt = mi.ad.Adam(lr=0.05); opt[k] = params[k]`` for
    ``integrator.tf_points_alpha``, then ``opt.step(); params.update(opt)`` without clipping. A point at
    opacity 0 stepped to -0.05. Before: "transfer function: control point 1 (value 0): alpha must lie in
    [0, 1] (got -0.05)", naming neither the key assigned nor what to do. Now the same line goes on with
    the key and the clip to add (``dr.clip(opt[key], 0, 1)``)."""
    import drjit as dr
    import mitsuba as mi

    scene = load_scene(scene_path("demo.xml"), res=16)
    params = mi.traverse(scene)
    key = "integrator.tf_points_alpha"
    a = np.array(params[key])
    a[0] = -0.05
    params[key] = mi.Float(a)
    with pytest.raises(fit.OptionError, match=r"alpha must lie in \[0, 1\] \(got -0.05\), assigned through "
                                              r"'integrator.tf_points_alpha'.*dr.clip\(opt\[key\], 0, 1\)"):
        params.update()
    params = mi.traverse(scene)
    c = np.array(params["integrator.tf_points_color"])
    c[0, 2] = 1.25
    params["integrator.tf_points_color"] = mi.Color3f(c)
    with pytest.raises(fit.OptionError, match=r"must lie in \[0, 1\] \(got 1.25\), assigned through "
                                              r"'integrator.tf_points_color'"):
        params.update()
    params = mi.traverse(scene)
    params[key] = mi.Float(dr.clip(mi.Float(a), 0, 1))
    params.update()  # clipped: accepted
    assert np.array(scene.integrator().options.tf.points)[0, 4] == 0.0


def test_a_cmyk_jpeg_target_is_read_as_its_rgb(tmp_path):
    """The user's target is a JPEG saved in CMYK (as print-oriented tools and some journals' figure
    pipelines write them). imageio gives its C, M, Y, K. Before: C, M, Y were taken as R, G, B (an
    inverted picture: a grey 200 came back as linear 0.038 instead of 0.578, exit 0; on this branch, K taken as
    alpha, it was refused as "not fully opaque"). Now: converted to
    R, G, B as Pillow does: the RGB JPEG's pixels to 0.02 away from the edge."""
    from PIL import Image

    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    rgb = np.full((16, 16, 3), 200, np.uint8)
    rgb[:8, :, 0] = 30
    Image.fromarray(rgb).convert("CMYK").save(tmp_path / "cmyk.jpg", quality=100)
    Image.fromarray(rgb).save(tmp_path / "rgb.jpg", quality=100)
    a, b = (fit.read_targets([str(tmp_path / n)], [sensor])[0] for n in ("cmyk.jpg", "rgb.jpg"))
    assert a.shape == (16, 16, 3)
    away = np.r_[0:5, 11:16]  # away from the edge, where the two JPEGs' chroma subsampling differ
    assert np.max(np.abs(a[away] - b[away])) < 0.02
    assert a[12, 8, 1] == pytest.approx(((200 / 255 + 0.055) / 1.055) ** 2.4, abs=0.01)


def test_several_volumes_gradient_refusal_reads_as_a_sentence():
    """Two volumes of the user's own (cubes 'a' and 'b', each its own medium), a gradient enabled on
    'b.interior_medium.albedo.value.value' (its sigma_t.data is differentiated since review167), ``dr.backward``.
    Refused, as the README says (by mi.render itself, before
    the forward render: tests/test_review25.py); before, the line read
    "not supported ('b''s 'sigma_t.data' has gradients enabled)"; now "(the volume 'b' has gradients
    enabled on its 'sigma_t.data')"."""
    import drjit as dr
    import mitsuba as mi

    T = mi.ScalarTransform4f
    g = mi.TensorXf(np.full((4, 4, 4, 1), 0.5, np.float32))

    def vol(x):
        return {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().translate([x, 0, 0]).scale(0.4),
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "gridvolume", "data": g,
                                         "to_world": T().translate([x, 0, 0]).scale(0.8).translate(-0.5)}}}

    scene = mi.load_dict({"type": "scene", "integrator": {"type": "raycast"}, "a": vol(-0.5), "b": vol(0.5),
                          "emitter": {"type": "constant"},
                          "cam": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
                                  "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])}})
    params = mi.traverse(scene)
    key = "b.interior_medium.albedo.value.value"
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(Exception) as info:
        dr.backward(dr.mean(mi.render(scene, params, spp=1)))
    err = info.value if isinstance(info.value, fit.OptionError) else info.value.__cause__
    assert isinstance(err, fit.OptionError), repr(info.value)
    assert "(the volume 'b' has gradients enabled on its 'albedo.value.value')" in str(err) and "''s" not in str(err)


def test_an_rgb_tensor_assigned_to_the_grid_names_the_shape_to_give(monkeypatch):
    """Mitsuba's tutorials optimise an RGB extinction; the user assigned
    ``params['...sigma_t.data'] = mi.TensorXf(np.repeat(g[..., None], 3, -1))`` (16^3 x 3) and rendered.
    Before: "the 'sigma_t' grid has 3 channels ... Select one channel when writing the .vol file." (no
    .vol file was written). Now the line also names the (Z, Y, X, 1) tensor to assign and the shape given."""
    # review266: physical mode renders a coloured sigma_t one march per channel; its refusal, checked here,
    # is the code with that switch off
    monkeypatch.setattr("rcq.renderer.BY_CHANNEL", False)
    import mitsuba as mi

    scene = load_scene(scene_path("absorb.xml"))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    g = np.array(params[key])
    params[key] = mi.TensorXf(np.concatenate([g, 0.5 * g, g], axis=-1))  # channels that differ (review69)
    params.update()
    with pytest.raises(Exception) as info:
        mi.render(scene, spp=1)
    err = info.value.__cause__ or info.value
    assert "3 channels" in str(err) and "(Z, Y, X, 1) tensor" in str(err)
    assert f"(got shape {g.shape[:3] + (3,)})" in str(err)


@pytest.mark.parametrize("script, args, said", [
    ("fit_tf.py", ["--views", "0"], "argument --views: must be above 0 (got '0')"),
    ("fit_tf.py", ["--iterations", "0"], "argument --iterations: must be above 0 (got '0')"),
    ("fit_tf.py", ["--res", "0"], "argument --res: must be above 0 (got '0')"),
    ("fit_tf.py", ["--lr", "-1"], "argument --lr: must be above 0 (got '-1')"),
    ("density_tomography.py", ["--iterations", "0"], "argument --iterations: must be above 0 (got '0')"),
    ("density_tomography.py", ["--lr", "nan"], "argument --lr: must be above 0 (got 'nan')"),
])
def test_the_examples_refuse_counts_that_fit_nothing(tmp_path, monkeypatch, capsys, script, args, said):
    """``python examples/fit_tf.py --views 0`` (or ``--iterations 0``) ran, fitted nothing and printed
    "fitted opacities [0.05 0.05 0.05 0.05 0.05 0.05]", exit 0; ``--res 0`` and
    ``density_tomography.py --iterations 0`` ended in tracebacks (a RuntimeError from drjit.custom; a
    broadcast ValueError (16,16,16) against (64,64,64)), ``--lr -1`` in Dr.Jit's "'lr' must be >0". Now
    argparse refuses each with one line naming the argument, exit 2, before anything is rendered.
    (review318: each script's first case runs it in a subprocess, as a user does; the other four run it in
    this process, ``runpy`` as ``__main__`` with its argv, where a traceback would be the exception raised
    in place of argparse's SystemExit(2): an interpreter start fewer each, 8 to 10 s at load ~25. Session 36:
    only fit_tf.py's first case runs in a subprocess; density_tomography.py's run in this process too, 0.8 s
    cold saved: the process is not the property, argparse's one line and exit 2 are.)"""
    import pathlib
    import runpy

    path = pathlib.Path(__file__).resolve().parent.parent / "examples" / script
    if script == "fit_tf.py" and args[0] == "--views":  # (the first case: a real interpreter, as a user runs it)
        r = subprocess.run([sys.executable, str(path), *args], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 2, r.stderr[-2000:]
        assert said in r.stderr and "Traceback" not in r.stderr
        return
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(path), *args])
    with pytest.raises(SystemExit) as e:
        runpy.run_path(str(path), run_name="__main__")
    err = capsys.readouterr().err
    assert e.value.code == 2 and said in err, err[-2000:]


def test_finite_differences_agree_through_render_and_render_backward_with_one_seed():
    """The user checked the TF opacities' gradient of their own scene (a rotated, scaled 20x24x28 grid in
    a sphere, 40 control points, 1 spp, a box filter) against central differences of ``mi.render`` with
    seed 0: 0.1 %, 1.7 %, 2.9 % and 3.7 % apart on four entries, since ``mi.render`` gives the gradient
    pass another seed (``seed_grad``; ``seed_grad == seed`` is refused), hence other pixel samples: no
    rcq bug, a pitfall the README did not name. It does now (a documentation change: this test guards
    the recipe it gives, and passed before too): the integrator's ``render`` and ``render_backward`` with
    one seed agree with central differences, here with jitter on and 2 spp, to 6e-5 on the three
    largest entries (asserted to 1e-3)."""
    import drjit as dr
    import mitsuba as mi

    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:12, 0:14, 0:16]
    g = (0.3 + 0.7 * np.exp(-((x - 8) ** 2 + (y - 7) ** 2 + (z - 6) ** 2) / 20.0)).astype(np.float32)
    pts = "; ".join(f"{v} {0.3 + 0.5 * v} {0.8 - 0.3 * v} 0.5 {0.02 + 0.3 * v * v}" for v in np.linspace(0, 1, 40))
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "samples_per_voxel": 1.5, "jitter": True, "tf": "linear", "tf_points": pts},
        "ball": {"type": "sphere", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "sigma_t": {
                     "type": "gridvolume", "data": mi.TensorXf(g[..., None]),
                     "to_world": T().rotate([1, 1, 0], 25).scale([1.6, 1.3, 1.1]).translate(-0.5)}}},
        "emitter": {"type": "constant"},
        "cam": {"type": "perspective", "fov": 40, "film": {"type": "hdrfilm", "width": 24, "height": 20},
                "to_world": T().look_at(origin=[0, 0.5, 4], target=[0, 0, 0], up=[0, 1, 0])}})
    integrator, sensor = scene.integrator(), scene.sensors()[0]
    w = np.random.default_rng(0).uniform(0, 1, (20, 24, 3)).astype(np.float32)
    key = "integrator.tf_points_alpha"

    def loss(a):
        params = mi.traverse(scene)
        params[key] = mi.Float(np.asarray(a, np.float32))
        params.update()
        img = np.array(integrator.render(scene, sensor, seed=5, spp=2), dtype=np.float64)
        return float(np.sum(img * w))

    params = mi.traverse(scene)
    a0 = np.array(params[key], dtype=np.float64)
    dr.enable_grad(params[key])
    params.update()
    integrator.render_backward(scene, params, mi.TensorXf(w), sensor, seed=5, spp=2)
    ad = np.array(dr.grad(params[key]))
    dr.disable_grad(params[key])
    h = 3e-3
    for j in np.argsort(-np.abs(ad))[:3]:
        up, down = a0.copy(), a0.copy()
        up[j] += h
        down[j] -= h
        fd = (loss(up) - loss(down)) / (2 * h)
        assert ad[j] == pytest.approx(fd, rel=1e-3), (j, ad[j], fd)
