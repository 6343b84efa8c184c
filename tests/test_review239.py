"""review239: a researcher optimising with rcq (TF and density reconstruction, the Mitsuba way).

Each test is a failure met while fitting a synthetic CT (an oblique NIfTI through ``rcq scene``) and
Mitsuba's volume tutorial with raycast; its docstring says what was done, what went wrong, and the
numbers before and after.
"""

import json
import os
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import fit
from rcq.io.images import write_exr
from rcq.io.scene import load_scene
from rcq.scenes import path as scene_path

DK = "sigma_t.data"


def _black_demo(tmp_path):
    """The bundled demo with its environment made black (radiance 0) and the opacity AOV on, as ``rcq scene``
    writes every scan's scene (``<emitter type="constant"><rgb name="radiance" value="0, 0, 0"/>``,
    ``opacity_aov`` true)."""
    src = scene_path("demo.xml")
    text = open(src, encoding="utf-8").read()
    assert '<rgb name="radiance" value="0.02, 0.025, 0.04"/>' in text
    text = text.replace('<rgb name="radiance" value="0.02, 0.025, 0.04"/>', '<rgb name="radiance" value="0, 0, 0"/>')
    base = os.path.dirname(src)
    text = text.replace('value="data/', f'value="{base}/data/')
    assert text.count('<integrator type="$integrator" id="integrator">') == 1
    text = text.replace('<integrator type="$integrator" id="integrator">',
                        '<integrator type="$integrator" id="integrator">\n<boolean name="opacity_aov" value="true"/>')
    out = tmp_path / "black.xml"
    out.write_text(text, encoding="utf-8")
    return str(out)


def test_fit_takes_a_cut_out_target_over_a_black_environment(tmp_path):
    """A user wrote the scan's scene with ``rcq scene`` (its environment a ``constant`` of radiance 0), rendered
    8 targets with ``mi.render`` and saved them with ``mi.util.write_bitmap`` (RGBA: raycast's opacity AOV as A,
    no rcq mark), then ran ``rcq fit scene.xml t?.exr --poses poses.json``. Before: refused, "985 of 1024
    pixels not fully opaque ... the scene's background, which is not black (an environment emitter)", though
    it is black: the check asked whether there was an environment emitter, not whether it gives light. Now a
    target's colour over black is the render's wherever the environment's radiance is 0: the fit runs and its
    first loss is that of the scene's own TF against its own image (0 but for the pixel samples)."""
    path = _black_demo(tmp_path)
    scene = load_scene(path, res="16")
    img = np.array(mi.render(scene, spp=8), dtype=np.float32)
    assert img.shape[2] == 4  # RGB and the opacity AOV
    alpha = img[..., 3]
    assert np.count_nonzero(alpha < 1.0) > 0  # a cut-out target: the case that was refused
    target = tmp_path / "t0.exr"
    write_exr(str(target), img)  # RGBA, not marked as the opacity AOV: Mitsuba's write_bitmap writes this
    fit.run_fit(path, [str(target)], str(tmp_path / "out"), defines={"res": "16"}, iterations=1, start="scene")
    assert os.path.isfile(tmp_path / "out" / "tf.json")
    with open(tmp_path / "out" / "fit.json", encoding="utf-8") as fh:
        loss = json.load(fh)["loss"]
    # the scene's own TF against its own render: the fit's first render is mi.render(scene, spp=1, seed=0), and
    # its loss that render's mean squared error over RGB against the target's colour as written (over black)
    one = np.array(mi.render(load_scene(path, res="16"), spp=1, seed=0), dtype=np.float64)
    expected = float(np.mean((one[..., :3] - img[..., :3]) ** 2))
    assert abs(loss[0] - expected) <= 1e-3 * expected, (loss, expected)


def test_fit_still_refuses_a_cut_out_target_over_a_lit_environment(tmp_path):
    """The twin of the above: the bundled demo's environment gives light (0.02, 0.025, 0.04), so a cut-out
    target is not its render and stays refused, naming the pixels."""
    from rcq.errors import OptionError

    scene = load_scene(scene_path("demo.xml"), res="16")
    img = np.array(mi.render(scene, spp=2), dtype=np.float32)
    img = np.concatenate([img, np.full(img.shape[:2] + (1,), 0.5, np.float32)], axis=2)  # RGBA, a cut-out
    target = tmp_path / "t0.exr"
    write_exr(str(target), img)
    with pytest.raises(OptionError, match="not fully opaque"):
        fit.run_fit(scene_path("demo.xml"), [str(target)], str(tmp_path / "out"), defines={"res": "16"},
                    iterations=1)


def _coarse_demo():
    """The demo (post, a linear TF, opacities per voxel length, no early termination) with a constant 8^3 grid of
    0.3, a control point's value (opacity 0.02 per voxel length): resampled, the field is the same constant
    everywhere, so only the opacity unit can change the image."""
    scene = load_scene(scene_path("demo.xml"), res="16", f="1")
    scene.integrator().set_options(termination=0, opacity_aov=True)
    params = mi.traverse(scene)
    key = fit.find_key(params, DK)
    params[key] = dr.full(mi.TensorXf, 0.3, (8, 8, 8, 1))
    params.update()
    return scene, params, key


def test_a_grid_resampled_mid_fit_warns_that_the_opacity_unit_moved():
    """Mitsuba's volume tutorial grows its grid mid-run (``opt[key] = dr.upsample(opt[key], shape=...)``). Done on
    a TF scene, whose opacities are per voxel length (opacity_unit_distance 0, the default), the image changed
    with the resolution alone and said nothing: on review239's scan, an 8x9x10 grid resampled to 32x36x40 (the
    same interpolated values) took its mean opacity from 0.141 to 0.323, and the fit's loss jumped from 0.067
    to 0.178. Now a warning names the voxel lengths before and after and the assignment that keeps the TF's
    meaning. On a constant field (below), the resampled grid's transmittance is the coarse one's to the 4th power
    (4 times as many voxels a side, each at the TF's full per-voxel opacity); with the unit the warning names
    pinned, the coarse picture comes back pixel for pixel."""
    scene, params, key = _coarse_demo()
    coarse = mi.render(scene, params, spp=1, seed=0)
    a0 = np.array(coarse)[..., 3]
    h0 = scene.integrator().renderer.grid(scene).voxel_length
    params[key] = dr.resample(params[key], (32, 32, 32, 1))
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a1 = np.array(mi.render(scene, params, spp=1, seed=0))[..., 3]
    said = [str(w.message) for w in caught if "voxel length h" in str(w.message)]
    assert len(said) == 1, [str(w.message) for w in caught]
    h1 = scene.integrator().renderer.grid(scene).voxel_length
    assert abs(h1 - h0 / 4) < 1e-5 * h0  # the same box in 4 times as many voxels a side
    assert f"{h0:.9g}" in said[0] and "opacity_unit_distance" in said[0]
    # a constant field of opacity a per unit u: a ray of length L keeps T = (1 - a)^(L / u) whatever its steps, so
    # the unit shrunk 4 times gives T^4 in each pixel (the float32 correction and sums: within 2e-5 here)
    t0, t1 = 1.0 - a0.astype(np.float64), 1.0 - a1.astype(np.float64)
    inside = t0 < 0.999  # pixels whose rays cross the medium
    assert inside.sum() > 20
    assert np.abs(t1[inside] - t0[inside] ** 4).max() < 2e-5, np.abs(t1 - t0 ** 4).max()
    # the fix the warning names: the unit pinned at the length before, the resampled grid renders the coarse picture
    ukey = next(k for k in params.keys() if k.endswith(".opacity_unit_distance"))
    params[ukey] = h0
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a2 = np.array(mi.render(scene, params, spp=1, seed=0))[..., 3]
    assert not [w for w in caught if "voxel length h" in str(w.message)]  # a unit given: nothing to say
    assert np.abs(a2.astype(np.float64) - a0).max() < 2e-5  # the coarse grid's picture, pixel by pixel


def test_new_data_of_the_same_shape_and_physical_mode_do_not_warn():
    """New values at the grid's own resolution (every optimiser step) keep h: no warning. Physical mode's
    extinction is per world unit: a resampled grid there is the tutorial's own recipe, and no warning either."""
    scene, params, key = _coarse_demo()
    mi.render(scene, params, spp=1, seed=0)
    params[key] = params[key] * 0.5
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mi.render(scene, params, spp=1, seed=0)
    assert not [w for w in caught if "voxel length h" in str(w.message)]
    phys = load_scene(scene_path("absorb.xml"), res="8")
    pp = mi.traverse(phys)
    pkey = fit.find_key(pp, DK)
    mi.render(phys, spp=1)
    pp[pkey] = dr.resample(pp[pkey], tuple(2 * s for s in pp[pkey].shape[:3]) + (1,))
    pp.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mi.render(phys, spp=1)
    assert not [w for w in caught if "voxel length h" in str(w.message)]


def test_preintegrated_with_shading_says_what_to_change():
    """``rcq fit scan.xml ... --raycast order=preintegrated`` on the scene ``rcq scene`` wrote (its preset shades
    with Phong). Before: "order='preintegrated' tabulates a 1D TF of the value only: it takes neither a 2D TF
    (levoy) nor shading", not saying that the scene shades or what to set. Now the line names the scene's
    shading and the option to give with it; with that option the scene takes the order."""
    from rcq.errors import OptionError

    scene = load_scene(scene_path("demo.xml"), res="8")
    integ = scene.integrator()
    integ.set_options(shading="phong")
    with pytest.raises(OptionError, match=r"neither a 2D TF \(levoy\) nor shading \(shading='phong' here: give "
                                          r"shading='none' with it\)"):
        integ.set_options(order="preintegrated")
    integ.set_options(order="preintegrated", shading="none")
    assert integ.options.order == "preintegrated"


def test_the_fit_example_keeps_opacities_off_zero(tmp_path, monkeypatch, capsys):
    """``python examples/fit_tf.py`` (the Dr.Jit loop spelled out, which a researcher copies): it clamped the
    opacities to [0, 1], where the README's "Fitting" (and ``rcq fit``) floor them at 1e-6 because at 0 a point's
    gradient is the clamped side's, 0, and a point at 0 could never rise again. Before: after 6 iterations at
    8^2 from one view the first point's opacity was exactly 0. Now it is floored at 1e-6 (float32), as rcq fit's;
    no opacity lies below it. (Session 35: the script run in this process, ``runpy`` as ``__main__``, with the rcq
    under test; before, a ``python`` process of its own, some 1 s of its start. The script in a process of its own:
    tests/test_review23.py's argument checks.)"""
    import runpy
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    from rcq.analysis import fit

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(fit, "tf_plot", lambda *a, **k: None)  # (its fit_tf.png: matplotlib, not what is checked)
    monkeypatch.setattr(sys, "argv", ["fit_tf.py", "--res", "8", "--views", "1", "--iterations", "6"])
    runpy.run_path(os.path.join(root, "examples", "fit_tf.py"), run_name="__main__")
    capsys.readouterr()
    with open(tmp_path / "fit_tf.json", encoding="utf-8") as fh:
        alphas = np.array([row[4] for row in json.load(fh)["points"]])
    floor = float(np.float32(1e-6))
    assert alphas.min() >= floor, alphas
    assert np.isclose(alphas.min(), floor, rtol=1e-6, atol=0), alphas  # the floor was reached: the case of the fix


def test_poses_of_a_luminance_scene_are_compared_in_luminance(tmp_path):
    """``rcq fit lum.xml target.exr --poses poses.json`` where the scene's film is ``pixel_format="luminance"``
    (the README: "any target of a scene whose film is luminance is compared in luminance"). Before: the poses'
    cameras had an RGB film, so an RGB target was compared in R, G, B. Now a pose's film is a luminance film
    where the scene's first sensor's is: the first loss is the mean squared difference of the luminances
    (Y = 0.212671 R + 0.715160 G + 0.072169 B, in float64 here) of a plain render at the fit's first seed."""
    src = scene_path("demo.xml")
    text = open(src, encoding="utf-8").read().replace('value="data/', f'value="{os.path.dirname(src)}/data/')
    assert text.count('<film type="hdrfilm">') == 1
    text = text.replace('<film type="hdrfilm">', '<film type="hdrfilm"><string name="pixel_format" value="luminance"/>')
    (tmp_path / "lum.xml").write_text(text, encoding="utf-8")
    scene = load_scene(str(tmp_path / "lum.xml"), res="8")
    # (review302: a fit renders at termination 0 where the scene gives none: given here, the plain render is its)
    scene.integrator().set_options(termination=0.0)
    pose = {"origin": [0.5, 0.8, 4.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 35}
    sensors = fit.sensors_from_poses([pose], scene.sensors()[0])
    assert fit.film_channels(sensors[0]) == 1
    rgb_target = np.random.default_rng(5).uniform(0.0, 0.6, (8, 8, 3)).astype(np.float32)
    w = np.array([0.212671, 0.715160, 0.072169])
    render = np.array(mi.render(scene, sensor=sensors[0], spp=1, seed=0), dtype=np.float64)
    assert render.shape[2] == 1  # Y
    expected = np.mean((render[..., 0] - rgb_target.astype(np.float64) @ w) ** 2)
    res, _ = fit.fit_tf(scene, [rgb_target], sensors=sensors, iterations=1, spp=1, start=None)
    assert abs(res.loss[0] - expected) <= 1e-5 * expected, (res.loss[0], expected)


def test_fit_entries_are_spread_where_the_data_are(tmp_path):
    """``rcq fit scan.xml ... --entries 64`` on the scene of a CT whose preset (Slicer's CT-Bone) spans [-3024,
    3071] HU while the scan's values span [-1000, 760]: the 64 points were spread over the TF's whole range, 18
    of them within the data, and the other 46 at values no voxel takes (they show in no image and cannot be
    fitted). Now they are spread over the TF's range clipped to the data's: here the demo's data with a TF
    written over [-1, 2], 8 entries run from the data's least to its largest value, evenly; the resampled TF
    takes the scene's TF's values there (np.interp of its points, a linear TF being that interpolation)."""
    scene = load_scene(scene_path("demo.xml"), res="8")
    params = mi.traverse(scene)
    data = np.array(params[fit.find_key(params, DK)])
    lo, hi = float(data.min()), float(data.max())
    assert hi > lo
    tf = np.array([[-1.0, 0, 0, 0, 0], [0.5, 0.2, 0.6, 1.0, 0.3], [2.0, 1, 1, 1, 0.9]])
    text = "; ".join(" ".join(f"{x:.9g}" for x in row) for row in tf)
    img = np.array(mi.render(scene, spp=1), dtype=np.float32)  # any target of the film's size
    target = tmp_path / "t.exr"
    write_exr(str(target), img)
    fit.run_fit(scene_path("demo.xml"), [str(target)], str(tmp_path / "out"), defines={"res": "8"},
                raycast_options={"tf_points": text}, entries=8, iterations=1, start="scene")
    with open(tmp_path / "out" / "tf.json", encoding="utf-8") as fh:
        values = np.array([row[0] for row in json.load(fh)["points"]])
    want = np.linspace(lo, hi, 8)
    assert np.allclose(values, want, rtol=0, atol=1e-6 * (hi - lo)), (values, want)
    # the twin: resample_tf alone, without a range, keeps the TF's own ends; a range that misses the TF keeps them
    assert np.allclose(fit.resample_tf(tf, 4)[:, 0], [-1, 0, 1, 2])
    assert np.allclose(fit.resample_tf(tf, 4, within=(5.0, 6.0))[:, 0], [-1, 0, 1, 2])
    clipped = fit.resample_tf(tf, 3, within=(0.0, 1.0))
    assert np.allclose(clipped[:, 0], [0.0, 0.5, 1.0])
    assert np.allclose(clipped[1, 1:], tf[1, 1:])  # 0.5 is the TF's own point
    assert np.allclose(clipped[0, 1:], tf[0, 1:] + (tf[1, 1:] - tf[0, 1:]) * (1.0 / 1.5))  # 0 is 1/1.5 along
