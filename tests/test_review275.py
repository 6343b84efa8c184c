"""review275: fixes from a CLI researcher's reading (review271) of fit, the study's metric, a TF written for other
units and a read-only output folder. Each test says what the user did, what went wrong and the numbers."""

import json
import os

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import fit
from rcq.errors import RcqError
from rcq.io.images import write_exr
from rcq.io.scene import load_scene
from rcq.scenes import path as scene_path
from tests.conftest import no_figures

DK = "sigma_t.data"


def _demo_target(tmp_path, res=8, spp=1):
    """The bundled demo's own render at ``res`` (any image of the film's size is a target)."""
    img = np.array(mi.render(load_scene(scene_path("demo.xml"), res=str(res)), spp=spp), dtype=np.float32)
    target = tmp_path / "t.exr"
    write_exr(str(target), img)
    return str(target)


def _demo_range():
    params = mi.traverse(load_scene(scene_path("demo.xml"), res="8"))
    data = np.array(params[fit.find_key(params, DK)])
    return float(data.min()), float(data.max())


def _points(path):
    with open(path, encoding="utf-8") as fh:
        return np.array(json.load(fh)["points"], dtype=np.float64)


def test_fit_entries_resamples_a_tf_read_from_a_json_file(tmp_path, monkeypatch):
    """``rcq fit scn/field.xml fit/target.exr -o fit/f16 --iterations 3 --entries 16`` on a scene whose XML
    says ``tf="field_tf.json"`` exited 2: "raycast: 'tf_points' given but tf='field_tf.json' does not use it;
    set tf='linear'" (the user gave no tf_points: --entries set them and kept the file's tf); ``--raycast
    tf=fit/eng3/tf.json --entries 8`` alike, so no fit could start again from a fit's own tf.json. Now the
    resampled TF is tf='linear' with the resampled points: the file's TF at ``entries`` values evenly spread
    over the data's range (np.interp of its points, a linear TF being that interpolation), and a second fit
    resamples the first's tf.json to 4 points over the same range."""
    # (session 35: the fit's two charts, loss.png and tf.png, not drawn: matplotlib took 1.2 to 1.5 s of each fit's
    # 1.8 here, measured, and what is checked is tf.json, fit.json and the warnings)
    monkeypatch.setattr(fit, "loss_plot", lambda *a, **k: None)
    monkeypatch.setattr(fit, "tf_plot", lambda *a, **k: None)
    lo, hi = _demo_range()
    tf = np.array([[lo - 1.0, 0, 0, 0, 0], [0.5 * (lo + hi), 0.2, 0.6, 1.0, 0.3], [hi + 1.0, 1, 1, 1, 0.9]])
    tf_file = tmp_path / "my_tf.json"
    tf_file.write_text(json.dumps({"type": "linear", "points": tf.tolist()}), encoding="utf-8")
    target = _demo_target(tmp_path)
    # lr tiny: the values checked are those of the resampling (the start), whichever step is kept
    fit.run_fit(scene_path("demo.xml"), [target], str(tmp_path / "a"), defines={"res": "8"},
                raycast_options={"tf": str(tf_file)}, entries=6, iterations=1, start="scene", lr=1e-9)
    got = _points(tmp_path / "a" / "tf.json")
    v = np.linspace(lo, hi, 6)
    assert np.allclose(got[:, 0], v, rtol=0, atol=1e-6 * (hi - lo)), got[:, 0]
    want = np.column_stack([np.interp(v, tf[:, 0], tf[:, j]) for j in range(1, 5)])
    assert np.allclose(got[:, 1:], want, atol=1e-5), (got[:, 1:], want)
    # again from the fit's own tf.json (the second refusal of review271)
    fit.run_fit(scene_path("demo.xml"), [target], str(tmp_path / "b"), defines={"res": "8"},
                raycast_options={"tf": str(tmp_path / "a" / "tf.json")}, entries=4, iterations=1, start="scene",
                lr=1e-9)
    again = _points(tmp_path / "b" / "tf.json")
    assert np.allclose(again[:, 0], np.linspace(lo, hi, 4), rtol=0, atol=1e-6 * (hi - lo)), again[:, 0]


def test_fit_writes_the_tf_of_the_least_loss_not_the_last_steps(tmp_path, monkeypatch):
    """``rcq fit ... --start scene`` against the scene's own render: loss 9.8e-5 at the start, 3.8e-3 after 3
    steps, and tf.json held the last step's TF, 40 times worse than the one the user gave. Now the TF of the
    least loss met is written (each iteration's loss is that of the TF before its step; the last step's is the
    MSE of the after_N renders), and fit.json says which (``best_step``: 0 the start) and its loss. Here the
    start is the target's own TF and Adam's rate 0.5 moves every point far: the start's TF is written, as it was
    given to float32's rounding (the traversed colours and opacities; the values through "%.9g"). The control
    is a flat start at rate 0.02, whose loss falls: the kept step's loss is the least of all it measured."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    lo, hi = _demo_range()
    tf = np.array([[lo, 0.1, 0.2, 0.3, 0.05], [0.5 * (lo + hi), 0.2, 0.6, 1.0, 0.3], [hi, 1, 1, 1, 0.9]])
    text = "; ".join(" ".join(f"{x:.9g}" for x in row) for row in tf)
    scene = load_scene(scene_path("demo.xml"), res="8")
    scene.integrator().set_options(tf_points=text)
    img = np.array(mi.render(scene, spp=16), dtype=np.float32)
    target = tmp_path / "own.exr"
    write_exr(str(target), img)
    out = fit.run_fit(scene_path("demo.xml"), [str(target)], str(tmp_path / "far"), defines={"res": "8"},
                      raycast_options={"tf_points": text}, iterations=3, start="scene", lr=0.5)
    with open(tmp_path / "far" / "fit.json", encoding="utf-8") as fh:
        table = json.load(fh)
    loss = table["loss"]
    assert table["last_loss"] > 10 * loss[0], table  # the premise: the steps made it worse
    # review279: the kept loss is the start's rendered again at the final images' seed (a sample like loss[0])
    assert table["best_step"] == 0 and table["best_loss"] < table["last_loss"] / 10, table
    got = _points(tmp_path / "far" / "tf.json")
    assert np.allclose(got, tf, rtol=0, atol=1e-7), (got, tf)  # a step at rate 0.5 moves a point by ~0.5
    assert np.array_equal(out["points"], got)
    assert out["result"].best == (0, table["best_loss"])
    # a flat start far from the target, a sane rate: the loss falls, the kept step's loss is the least measured
    fit.run_fit(scene_path("demo.xml"), [str(target)], str(tmp_path / "near"), defines={"res": "8"},
                raycast_options={"tf_points": text}, iterations=4, lr=0.02)
    with open(tmp_path / "near" / "fit.json", encoding="utf-8") as fh:
        table = json.load(fh)
    assert table["best_loss"] <= table["last_loss"], table  # review279: both at the final images' seed
    assert table["best_loss"] < table["loss"][0], table


def test_fit_and_study_refuse_a_read_only_folder_before_the_work(tmp_path, monkeypatch):
    """``rcq fit scene.xml t.exr -o romnt/fit`` on a read-only mount iterated, then said "rcq: error: Read-only
    file system: 'romnt/fit'"; ``rcq study scene.xml -o romnt/st`` said the same raw text after its sections.
    Now both are refused before any work, by the folder's name, as sweep, render and compare are (the
    read-only folder simulated as tests/test_review31.py does: its access check fails)."""
    from rcq.analysis import study

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if str(p) == str(ro) else real_access(p, mode, **k))
    worked = []
    monkeypatch.setattr(fit, "fit_tf", lambda *a, **k: worked.append("fit"))
    monkeypatch.setattr(study, "study_scene", lambda *a, **k: worked.append("study"))
    target = _demo_target(tmp_path)
    with pytest.raises(RcqError, match=r"cannot write into '.*/ro/fit': .*give -o a folder you can write to"):
        fit.run_fit(scene_path("demo.xml"), [target], str(ro / "fit"), defines={"res": "8"}, iterations=1)
    with pytest.raises(RcqError, match=r"cannot write into '.*/ro/st': .*give -o a folder you can write to"):
        study.run_study(str(ro / "st"), quick=True, scene=scene_path("demo.xml"), progress=lambda line: None)
    assert not worked and not os.listdir(ro)


def _small_cube_scene(folder, n=12):
    """A cube of side 0.5 (to_world scale 0.25) at the origin holding a smooth random field under a linear TF,
    seen by an orthographic camera from +z whose film spans [-0.5, 0.5]^2 (the camera's scale 0.5): at 16 x 16
    pixels the cube's silhouette is the pixels whose centres -0.5 + (i + 0.5) / 16 lie within +-0.25, i = 4 to 11,
    8 x 8 = 64 of the 256 (a quarter of the frame)."""
    import struct

    rng = np.random.default_rng(275)
    v = rng.random((n, n, n))
    for axis in range(3):  # smoothed: the rates' errors fall with f as a scan's do
        v = (v + np.roll(v, 1, axis) + np.roll(v, -1, axis)) / 3
    v = ((v - v.min()) / (v.max() - v.min())).astype(np.float32)
    with open(os.path.join(folder, "f.vol"), "wb") as fh:
        fh.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<3i", n, n, n) + struct.pack("<i", 1)
                 + struct.pack("<6f", -1, -1, -1, 1, 1, 1) + v.tobytes())
    xml = """<scene version="3.0.0">
    <integrator type="raycast"><string name="tf" value="linear"/>
        <string name="tf_points" value="0 0 0 0 0; 0.4 0.2 0.5 0.9 0.05; 0.6 1 0.6 0.2 0.6; 1 1 1 1 0.9"/>
    </integrator>
    <sensor type="orthographic">
        <transform name="to_world"><scale x="0.5" y="0.5"/><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.05, 0.05, 0.08"/></emitter>
    <shape type="cube"><bsdf type="null"/>
        <transform name="to_world"><scale value="0.25"/></transform>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="f.vol"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world"><scale value="0.25"/></transform></volume>
        </medium>
    </shape>
</scene>
"""
    path = os.path.join(folder, "cube.xml")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(xml)
    return path


def test_the_scene_study_judges_the_settings_over_the_medium_pixels(tmp_path, monkeypatch):
    """``rcq study scn/engine.xml --quick`` (48 px) said post f = 1 was the quickest setting within 1 LSB: its
    RMSE over the whole frame was 0.95 LSB, but the background, error-free at every rate, diluted it: over the
    pixels the medium covers it was 1.44 LSB (f = 2 needed), and the answer moved with the camera's fov. Now the
    settings are judged over the medium's pixels (the sweep's rmse_vs_reference_medium). Here the medium covers
    a quarter of the frame (64 of 256 pixels, derived in :func:`_small_cube_scene`) and the other pixels are the
    same sky at every rate, so each setting's RMSE over the medium is exactly twice the frame's (sqrt(256 / 64));
    the setting named within each threshold has its medium RMSE within it, and its frame RMSE beside it."""
    from rcq.analysis import plots

    # (session 35: the section's charts not drawn, matplotlib's: the bits section's 2.4 of 3.8 s in test_review312,
    # measured; what is checked is its numbers and text)
    for name in ("error_vs_bits_plot", "image_strip", "rate_error_plot"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)
    from rcq.analysis import study as st
    from rcq.analysis import sweep

    # (session 35: each setting timed by one warm render, not sweep.more_warm's 3 or more: the errors, masks and
    # text are checked here, not the times)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    path = _small_cube_scene(str(tmp_path))
    monkeypatch.setattr(st.Study, "strip", lambda self, name, images, titles, **k: name)
    s = st.Study(str(tmp_path / "study"), True, progress=lambda *a, **k: None, scene=path, res=16)
    s.samples()
    nums = s.results["sections"]["samples"]["numbers"]
    # review279: the pixels where the reference's opacity is above 0: 16 of the silhouette's 64 (the grid's
    # to_world maps its unit box onto a corner of the cube: 4 x 4 pixels of the colour differ from the sky),
    # so each setting's RMSE there is sqrt(256 / 16) = 4 times the frame's
    assert nums["medium_pixels"] == {"pixels": 16, "of": 256, "by": "opacity"} and nums["judged_over"] == "medium"
    for order in nums["orders"]:
        frame, medium = np.array(nums["rmse"][order]), np.array(nums["rmse_medium"][order])
        assert frame.max() > 1e-4, frame  # the premise: errors to judge
        np.testing.assert_allclose(medium, 4 * frame, rtol=1e-6)
    for t, best in nums["fastest_within_lsb"].items():  # review279: its RMSEs named apart
        if best is None:
            continue
        k = nums["rates"].index(best["f"])
        assert best["rmse_medium"] == nums["rmse_medium"][best["order"]][k] <= float(t) / 255.0, best
        assert best["rmse_frame"] == nums["rmse"][best["order"]][k], best
    said = [c for c in s.results["claims"] if "quickest" in c["report"]]
    assert len(said) == 2 and all("over the medium's pixels" in c["report"] and "1/255 of linear radiance"
                                  in c["report"] for c in said), said
    assert "pixels the medium covers (where the reference's opacity 1 - T is above 0)" in \
        s.results["sections"]["samples"]["text"]


def test_compare_chart_draws_the_rmse_over_the_medium_pixels(tmp_path, monkeypatch):
    """``rcq compare``'s speed_vs_error.png drew each row's whole-frame RMSE (y axis "RMSE against the reference
    (whole frame)") while its time-to-RMSE lines and a sweep's chart read the medium's pixels. Now the chart
    draws ``rmse_medium`` where every row has it, and says so; a row without it (no pixel sees a medium) keeps
    the whole frame's, said too. Rows with a medium RMSE 3 times the frame's (a medium covering a ninth of it)."""
    import matplotlib.axes

    from rcq.analysis import plots

    drawn, labels = [], []
    real_loglog, real_label = matplotlib.axes.Axes.loglog, matplotlib.axes.Axes.set_ylabel
    monkeypatch.setattr(matplotlib.axes.Axes, "loglog",
                        lambda self, x, y, *a, **k: drawn.append(list(y)) or real_loglog(self, x, y, *a, **k))
    monkeypatch.setattr(matplotlib.axes.Axes, "set_ylabel",
                        lambda self, text, *a, **k: labels.append(text) or real_label(self, text, *a, **k))
    rows = [{"method": "raycast", "setting": f"f={f}", "seconds": 0.1 * f, "rmse": 1e-2 / f, "rmse_medium": 3e-2 / f}
            for f in (1, 2, 4)] + [{"method": "volpath", "setting": "spp=4", "seconds": 1.0, "rmse": 2e-3,
                                    "rmse_medium": 6e-3}]
    plots.speed_vs_error_plot(rows, str(tmp_path / "a.png"), reference="raycast f=64")
    assert drawn == [[3e-2, 1.5e-2, 7.5e-3], [6e-3]], drawn
    assert "the medium's pixels" in labels[-1].replace("\n", " "), labels
    drawn.clear()
    plots.speed_vs_error_plot([{**r, "rmse_medium": None} for r in rows], str(tmp_path / "b.png"))
    assert drawn == [[1e-2, 5e-3, 2.5e-3], [2e-3]] and "whole frame" in labels[-1].replace("\n", " "), (drawn, labels)


def _engine(rng_seed=271):
    """review271's engine block (mkdata.py, smaller): uint16, air 0 to 39 (noise), aluminium 2400 to 2439, a
    cast-iron rim 4000 to 4039, (Z, Y, X) = (24, 12, 16)."""
    rng = np.random.default_rng(rng_seed)
    z, y, x = np.meshgrid(np.arange(24) + 0.5, np.arange(12) + 0.5, np.arange(16) + 0.5, indexing="ij")
    blk = (x > 2) & (x < 14) & (y > 2) & (y < 10) & (z > 2) & (z < 21)
    head = (x > 3) & (x < 13) & (y > 0.5) & (y <= 2) & (z > 4) & (z < 19)
    eng = np.zeros(x.shape, np.uint16)
    eng[blk] = 2400
    eng[head] = 4000
    return (eng + rng.integers(0, 40, eng.shape)).astype(np.uint16)


#: review271's engine_tf.json: air clear, aluminium grey, the rim orange, written for the data over 4000
ENGINE_TF = [[0.0, 0, 0, 0, 0], [0.45, 0.3, 0.3, 0.35, 0], [0.6, 0.7, 0.72, 0.75, 0.04],
             [0.8, 0.7, 0.72, 0.75, 0.04], [0.95, 1.0, 0.55, 0.1, 0.95], [1.05, 1.0, 0.55, 0.1, 0.95]]


def test_a_tf_written_for_other_units_warns_though_the_air_sits_on_its_first_point():
    """``rcq render "my data/engine.nii.gz" --preset scn/engine_tf.json`` (a TF over [0, 1.05] on uint16 data, 0
    to 4039) rendered a flat orange box without a warning: the air's voxels 0 and 1 lie on the TF's first
    points, 2.9 % of the voxels "between the TF's first and last points", over the check's 1 %, yet none lies
    where its opacity changes ([0.45, 0.6] and [0.8, 0.95]); 97 % lie past the last point, at its end value
    0.95. Now the voxels where the opacity changes are counted too: none here, so it warns, naming the spans.
    Controls: the same data over 4000 (the units the TF was written for: engine.vol's) do not warn, nor the TF
    rescaled to the data (the advice's @data), and the air's two values were indeed over 1 % (the premise)."""
    from rcq.optics import transfer
    from rcq.scan.check import tf_warnings

    eng = _engine()
    tf = transfer.LinearTF(np.array(ENGINE_TF))
    air = float(np.mean(eng <= 1.05))
    assert 0.01 < air < 0.1, air  # the premise: the old check's "within" share was over its 1 %
    said = tf_warnings(eng.astype(np.float32), tf)
    assert len(said) == 1 and "no voxel lies where the TF's opacity changes ([0.45, 0.6], [0.8, 0.95])" in said[0] \
        and "the TF may be written for other units" in said[0], said
    assert tf_warnings(eng.astype(np.float32) / 4000.0, tf) == []
    stretched = np.array(ENGINE_TF)
    stretched[:, 0] *= 4039 / 1.05
    assert tf_warnings(eng.astype(np.float32), transfer.LinearTF(stretched)) == []


def test_sweep_refuses_an_empty_value_of_a_param():
    """``rcq sweep scene.xml --param samples_per_voxel=1,,2`` was read as 1,2 without a word (a typo's missing
    value dropped). Now an empty value is refused, naming the parameter; ``1, 2`` (spaces) stays fine."""
    from rcq.analysis.sweep import parse_param
    from rcq.errors import OptionError

    assert parse_param("samples_per_voxel=1, 2") == ("samples_per_voxel", ["1", "2"])
    for bad in ("samples_per_voxel=1,,2", "samples_per_voxel=1,2,", "samples_per_voxel=,1", "samples_per_voxel=1, ,2"):
        with pytest.raises(OptionError, match=r"samples_per_voxel.*holds an empty value"):
            parse_param(bad)


def test_a_default_that_a_swept_option_replaces_is_said_as_the_cause(tmp_path, capsys):
    """``rcq sweep iso --param f=1,2 --param samples_per_voxel=4,8`` (iso.xml's f fills samples_per_voxel,
    ``<float name="samples_per_voxel" value="$f"/>``) rendered 4 images, two alike for each f, then said the
    generic "it has no effect on this scene's renders (an option the integrator does not use in this mode, or a
    default the scene does not read where it matters)". Now the note says that f fills samples_per_voxel, which
    the other --param sets in its place."""
    from rcq.analysis.sweep import parse_param, run_sweep
    from rcq.io.scene import integrator_defaults

    assert integrator_defaults(scene_path("iso.xml"))["f"] == ["samples_per_voxel"]
    said = []
    res = run_sweep(scene_path("iso.xml"), [parse_param("f=1,2"), parse_param("samples_per_voxel=4,8")],
                    str(tmp_path / "sw"), defines={"res": "8"}, progress=said.append)
    assert "f" in res.no_effect and "samples_per_voxel" not in res.no_effect, res.no_effect
    assert "the scene's default f fills the raycast integrator's samples_per_voxel, which --param samples_per_voxel " \
           "sets in every combination in its place" in res.no_effect["f"], res.no_effect
