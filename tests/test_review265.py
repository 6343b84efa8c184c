"""review265: a reader's findings (review263, a CT scan): the study's quickest setting decided by timing noise, the
sweep's timing and messages, a TF file's errors. No timed assertion: the timing logic is tested with injected times
and a record of the renders' order."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from rcq.errors import OptionError

BAD_ROWS = {"type": "linear", "points": [[-1000, 0, 0, 0, 0], [0, 0.8, 0.4, 0.3], [3000, 1, 1, 1, 0.9]]}


def _study_numbers():
    """A study's samples section as review263's CT gave it (full, 128^2, load 7): post and preintegrated at f = 1,
    2, 4, both under 1 LSB from f = 2 on; the blocked medians had preintegrated f = 2 at 0.0169 s and post f = 2
    at 0.0339 s."""
    rates = [1, 2, 4]
    rmse = {"post": [0.01, 0.002, 0.0005], "preintegrated": [0.01, 0.002, 0.0004]}
    seconds = {"post": [0.03, 0.0339, 0.06], "preintegrated": [0.012, 0.0169, 0.07]}
    return rates, rmse, seconds


def test_the_quickest_within_1_lsb_is_named_from_alternated_repeats(monkeypatch):
    """`rcq study scan/ct.nii.gz -o study_full --res 128 --preset tf/good.json` named preintegrated f = 2 the
    quickest within 1 LSB (0.0169 s against post f = 2's 0.0339 s, each setting's repeats back to back), where 11
    alternated repeats gave preintegrated 0.0463 s and post 0.0320 s (1.45x the other way). Now the candidates
    that pass (f = 2 and 4 here; f = 1's RMSE 0.01 is 2.55 LSB) are re-timed in turn and the least median
    named; the injected alternated times are review263's medians with a spread of +-1 ms. Before: the blocked
    times decided (preintegrated f = 2); fastest_within took no re-timing."""
    from rcq.analysis import study

    # review265's rule, the three quickest re-timed and the least median named (review292's RETIME_ALL and
    # FEWEST_TIED re-time all four passing and name the fewest samples of a tie: tests/test_review292.py)
    monkeypatch.setattr(study, "RETIME_ALL", False)
    monkeypatch.setattr(study, "FEWEST_TIED", False)
    rates, rmse, seconds = _study_numbers()
    asked = []

    def retime(cands):
        asked.append(list(cands))
        base = {("post", 2): 0.0320, ("preintegrated", 2): 0.0463, ("post", 4): 0.060}
        return [[base[c] + d for d in (-0.001, 0.0, 0.001, 0.0005, -0.0005)] for c in cands]

    assert study.fastest_within(rates, rmse, seconds, 1 / 255.0)["order"] == "preintegrated"  # the blocked times'
    best = study.fastest_within(rates, rmse, seconds, 1 / 255.0, retime)
    # the 3 quickest passing by the blocked times, quickest first: preintegrated f = 2, post f = 2, post f = 4
    assert asked == [[("preintegrated", 2), ("post", 2), ("post", 4)]]
    assert (best["order"], best["f"]) == ("post", 2)
    assert best["seconds"] == pytest.approx(0.0320)  # the median of the five alternated
    assert best["block_seconds"] == 0.0339
    assert best["tied"] == []  # 0.0315 to 0.0325 s against 0.0458 to 0.0468 s: apart
    assert study.best_said(best).startswith("post, f = 2: 0.032 s a frame")
    assert study.candidates(rates, rmse, seconds, 1 / 255.0) == asked[0]


def test_overlapping_alternated_repeats_are_said_tied(monkeypatch):
    """Two candidates whose alternated repeats' quartiles overlap (post f = 2: 0.030, 0.031, 0.032, 0.033, 0.040;
    preintegrated f = 2: 0.031, 0.032, 0.033, 0.034, 0.035: quartiles 0.031 to 0.033 and 0.032 to 0.034) are
    "tied within noise", the one of the lower median first; one passing alone is not re-timed (nothing to
    compare it with)."""
    from rcq.analysis import study

    monkeypatch.setattr(study, "RETIME_ALL", False)  # review265's rule (as above)
    monkeypatch.setattr(study, "FEWEST_TIED", False)
    rates, rmse, seconds = _study_numbers()
    times = {("post", 2): [0.030, 0.031, 0.032, 0.033, 0.040], ("preintegrated", 2): [0.031, 0.032, 0.033, 0.034,
                                                                                      0.035],
             ("post", 4): [0.06] * 5}
    best = study.fastest_within(rates, rmse, seconds, 1 / 255.0, lambda cands: [times[c] for c in cands])
    assert (best["order"], best["f"]) == ("post", 2) and best["q1"] == pytest.approx(0.031)
    assert best["tied"] == ["preintegrated, f = 2"]
    said = study.best_said(best)
    assert said.startswith("tied within noise: post, f = 2: 0.032 s") and "preintegrated, f = 2: 0.033 s" in said
    # 0.4 LSB: preintegrated f = 4 alone passes (RMSE 0.0004 = 0.102 LSB; post f = 4's 0.0005 = 0.1275 LSB)
    called = []
    alone = study.fastest_within(rates, rmse, seconds, 0.11 / 255.0, lambda c: called.append(c))
    assert (alone["order"], alone["f"], called) == ("preintegrated", 4, [])
    assert study.fastest_within(rates, rmse, seconds, 1e-9, lambda c: called.append(c)) is None


def test_alternate_renders_in_turn_and_settles_first():
    """:func:`rcq.analysis.sweep.alternate`: each setting rendered once untimed (its caches built), then A B A B
    ... while each wants more; one that has enough drops out of later rounds. Before (review265) every
    setting's repeats ran back to back (A A A B B B), so a slow minute of the machine fell on one of them."""
    from rcq.analysis import sweep

    calls = []
    renders = {k: (lambda k=k: calls.append(k)) for k in "AB"}
    times = {"B": [0.5]}  # B rendered once warm already (a sweep's first pass)
    sweep.alternate(renders, times, more=lambda t: len(t) < 3)
    assert calls == ["A", "B", "A", "B", "A", "B", "A"]  # settle A B; rounds A B, A B, A
    assert len(times["A"]) == 3 and len(times["B"]) == 3 and times["B"][0] == 0.5
    assert all(t >= 0 for t in times["A"])
    assert sweep.spread([0.3, 0.1, 0.2]) == {"seconds": 0.2, "seconds_min": 0.1, "seconds_max": 0.3,
                                             "warm_renders": 3}
    assert sweep._still_wanted([0.01]) == 4 and sweep._still_wanted([0.5]) == 0  # more_warm's: 5 under 0.2 s


def _ct_scene(tmp_path, name="ct.xml", value=1.0):
    """A small TF scene (a 4^3 grid of ``value``, a window TF)."""
    import mitsuba as mi

    vol = mi.VolumeGrid(np.full((4, 4, 4, 1), value, dtype=np.float32))
    vol.write(str(tmp_path / f"{name}.vol"))
    (tmp_path / name).write_text(f"""<scene version="3.0.0">
    <default name="res" value="8"/>
    <integrator type="raycast"><string name="tf" value="window"/><float name="tf_lo" value="0"/>
        <float name="tf_hi" value="2"/><rgb name="tf_color" value="1, 0.5, 0.2"/>
        <float name="tf_alpha" value="0.3"/></integrator>
    <sensor type="perspective"><float name="fov" value="30"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
            <rfilter type="box"/></film></sensor>
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="{name}.vol"/>
                <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/><scale value="2"/>
                    <translate value="-0.5, -0.5, -0.5"/></transform></volume></medium></shape>
</scene>""")
    return str(tmp_path / name)


def test_a_serial_sweep_times_its_combinations_in_turn_and_writes_the_spread(tmp_path, monkeypatch):
    """review263's sweep (`--param samples_per_voxel=1,...,16 --param order=post,pre,preintegrated`) wrote post
    f = 8 0.117 s, faster than f = 4's 0.125 s (alternated: 0.222 and 0.096 s): each combination's warm renders
    back to back. Now each is rendered once warm where first rendered, then its further warm renders in turn
    with the others' (here 4 combinations of an 8^2 film, WARM_MAX made 3: 3 warm each, 2 of them in turn after
    one untimed settling render); results.csv holds seconds_min and seconds_max beside the median.
    Checked by the renders' order (the samples_per_voxel of each), not their times. Before: the four renders
    of each combination one after another, no spread in the tables."""
    from rcq.analysis import sweep

    scene = _ct_scene(tmp_path)
    seen = []
    real = sweep.render

    def logged(sc, *a, integrator=None, **kw):
        seen.append((integrator or sc.integrator()).renderer.options.samples_per_voxel)
        return real(sc, *a, integrator=integrator, **kw)

    monkeypatch.setattr(sweep, "render", logged)
    # the number of warm renders follows the renders' times (sweep.more_warm: 5 where each takes under 1/3 s); the
    # thresholds made unreachable, every combination takes WARM_MAX, however loaded the machine (at load 9 to 12 a
    # render of this 8^2 film took over 1/3 s and the test counted 4)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 1e9)
    monkeypatch.setattr(sweep, "WARM_BUDGET", 1e9)
    monkeypatch.setattr(sweep, "WARM_MAX", 3)  # (session 36: 3 warm renders, 2 rounds in turn; 5 and 4 before)
    out = str(tmp_path / "sw")
    res = sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"]), ("order", ["post", "pre"])], out,
                          progress=lambda s: None)
    # the first pass: per combination a first and one warm render (1 1 1 1 2 2 2 2 in pairs); then settle 1 1 2 2,
    # then 2 rounds of 1 1 2 2 (post and pre of each rate)
    assert seen[:8] == [1.0] * 4 + [2.0] * 4
    assert seen[8:12] == [1.0, 1.0, 2.0, 2.0]
    assert seen[12:] == [1.0, 1.0, 2.0, 2.0] * 2, seen
    for r in res.records:
        assert r["warm_renders"] == 3 and r["seconds_min"] <= r["seconds"] <= r["seconds_max"]
        with open(os.path.join(out, r["name"] + ".json"), encoding="utf-8") as fh:
            assert json.load(fh)["warm_renders"] == 3  # the record on disk holds the times in turn
    with open(os.path.join(out, "results.csv"), encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    assert header[2:6] == ["seconds", "seconds_min", "seconds_max", "warm_renders"]
    monkeypatch.setattr(sweep, "ROUND_ROBIN", False)  # the code before: each combination's renders in a block
    seen.clear()
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"])], str(tmp_path / "sw2"), progress=lambda s: None)
    assert seen == [1.0] * 4 + [2.0] * 4


def test_a_folder_of_another_scenes_sweep_is_refused_before_the_skipped_lines(tmp_path):
    """A sweep into a folder holding another scene's sweep printed "skipped ... (interpolation=goss with
    order=post)" and "the other 3 combinations are rendered", then refused the folder and rendered nothing. Now
    the refusal comes first, no skip line before it; into a folder of its own, the skip line is said."""
    from rcq.analysis import sweep

    a, b = _ct_scene(tmp_path, "a.xml"), _ct_scene(tmp_path, "b.xml", 1.5)
    out = str(tmp_path / "sw")
    sweep.run_sweep(a, [("samples_per_voxel", ["1"])], out, progress=lambda s: None)
    said = []
    params = [("order", ["post", "pre"]), ("interpolation", ["trilinear", "goss"])]
    with pytest.raises(OptionError, match="another scene|holds a sweep of"):
        sweep.run_sweep(b, params, out, progress=said.append)
    assert not [s for s in said if "skipped" in s or "rendered" in s], said
    said.clear()
    sweep.run_sweep(b, params, str(tmp_path / "own"), progress=said.append)
    assert any(s.startswith("skipped order-post_interpolation-goss") for s in said), said


def test_drawn_options_each_with_a_reason():
    """`--param opacity_aov=false` warned that it "changes what is drawn" though the RGB measured is the same
    (the opacity is a channel after it), while `--param interpolation=...` got no word either way: DRAWN was a
    bare set. Now every raycast option is in DRAWN_WHY or NOT_DRAWN, never both, each with its reason;
    opacity_aov and interpolation are not drawn, the TF's, shading's and hide_emitters are."""
    from rcq.analysis import sweep

    assert set(sweep.DRAWN_WHY) | set(sweep.NOT_DRAWN) == sweep.OPTION_NAMES
    assert not set(sweep.DRAWN_WHY) & set(sweep.NOT_DRAWN)
    assert all(isinstance(w, str) and len(w) > 10 for w in {**sweep.DRAWN_WHY, **sweep.NOT_DRAWN}.values())
    assert "opacity_aov" not in sweep.DRAWN and "interpolation" not in sweep.DRAWN
    assert {"tf", "tf_points", "shading", "hide_emitters", "opacity_unit_distance"} <= sweep.DRAWN


def test_a_malformed_tf_file_is_said_so_by_sweep_and_raycast(tmp_path):
    """`rcq sweep ct.xml --param tf=tf/cols.json,tf/good.json` of a file with a 4-number row ended "no
    combination of this sweep can use --param tf=tf/cols.json (...): sweep what it needs with it", where the
    file is at fault; `--raycast tf=cols.json` said the row's fault without naming the file. Now both name the
    file and say what is wrong in it, and the sweep says nothing of combinations."""
    from rcq.analysis import sweep
    from rcq.optics import transfer

    bad, good = tmp_path / "cols.json", tmp_path / "good.json"
    bad.write_text(json.dumps(BAD_ROWS))
    good.write_text(json.dumps({"type": "linear", "points": [[0, 0, 0, 0, 0], [2, 1, 1, 1, 0.5]]}))
    with pytest.raises(OptionError, match=r"^transfer-function file 'tf' = '.*cols\.json': transfer function: "
                                          r"'points' row 2 .* has 4 numbers"):
        transfer.load(str(bad))
    scene = _ct_scene(tmp_path)
    with pytest.raises(OptionError) as err:
        sweep.run_sweep(scene, [("tf", [str(bad), str(good)])], str(tmp_path / "sw"), progress=lambda s: None)
    assert "cols.json" in str(err.value) and "has 4 numbers" in str(err.value)
    assert "no combination" not in str(err.value) and "sweep what it needs" not in str(err.value)
    assert not os.path.exists(tmp_path / "sw" / "sweep.json")


def test_a_preset_key_inside_a_tf_says_where_it_belongs():
    """`{"type": "linear", "points": [...], "opacity_unit_distance": 2.5}` was refused as an unknown key, with
    no word of the preset wrapper it belongs in. Now the refusal writes the wrapper with the value given."""
    from rcq.optics import transfer

    with pytest.raises(OptionError) as err:
        transfer.from_json({"type": "linear", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]],
                            "opacity_unit_distance": 2.5})
    said = str(err.value)
    assert "unknown key(s) 'opacity_unit_distance'" in said
    assert '{"tf": {"type": "linear", ...}, "opacity_unit_distance": 2.5}' in said
    with pytest.raises(OptionError) as err:  # a key of neither: as before, no wrapper
        transfer.from_json({"type": "linear", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]], "opacity": 2})
    assert "preset" not in str(err.value)


def test_the_earlier_sweeps_files_are_named_and_verbs_agree():
    """"an earlier sweep's files (0 images of combinations this sweep has not; 4 files in all, ...)" left the 4 to
    guess: now they are named. "'tf_points_alpha' belong to options no longer in force": one name, "belongs"."""
    from rcq.analysis import sweep
    from rcq.plugins import raycast

    tables = ["results.json", "results.csv", "contact_sheet.png", "sweep_speed_vs_error.png"]
    said = sweep._moved_said([], [], tables)
    assert said == ("results.json, results.csv, contact_sheet.png, sweep_speed_vs_error.png: the tables, sheet or "
                    "reference of another sweep's parameters; 4 files in all")
    one = sweep._moved_said(["f-1"], [], ["f-1.exr", "f-1.png", "f-1.json"])
    assert one.startswith("1 image of combinations this sweep has not (f-1), with its PNG") and "3 files" in one
    assert raycast._names(["tf_points_alpha"], "belongs", "belong") == "'tf_points_alpha' belongs"
    assert raycast._names(["a", "b"], "belongs", "belong") == "'a', 'b' belong"


def test_the_sweep_charts_y_label_fits_the_figure(tmp_path):
    """sweep_speed_vs_error.png of `--reference samples_per_voxel=32` with shading=none swept: the y label
    "RMSE against the reference samples_per_voxel=32, shading=none" (60 characters on one line) ran past the
    figure's top ("RMSE ag" cut off; seen in the PNG). Now wrapped at 44 characters: every text inside."""
    import matplotlib.pyplot as plt

    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult

    recs = [{"config": {"samples_per_voxel": f, "order": o}, "seconds": 0.05 * float(f) * (1 + k),
             "rmse_vs_reference": 0.01 / float(f), "rmse_vs_reference_medium": 0.012 / float(f)}
            for f in ("1", "2", "4") for k, o in enumerate(("post", "pre"))]
    result = SweepResult(params=[("samples_per_voxel", ["1", "2", "4"]), ("order", ["post", "pre"])],
                         records=recs, reference={"samples_per_voxel": "32", "shading": "none"})
    kept, real_close = {}, plt.close
    plt.close = lambda fig=None: kept.setdefault("fig", fig)
    try:
        plots.sweep_speed_vs_error_plot(result, str(tmp_path / "s.png"))
    finally:
        plt.close = real_close
    label = kept["fig"].axes[0].get_ylabel()
    assert "samples_per_voxel=32, shading=none" in label.replace("\n", " ")
    assert max(len(line) for line in label.split("\n")) <= plots.YLABEL_CHARS
    assert plots.overflowing_text(kept["fig"]) == []
    real_close(kept["fig"])


def test_an_integrator_sharing_anothers_grids_renders_the_same_image(tmp_path):
    """The study's settings (and a sweep's renders in turn) each render with an integrator of their own; its first
    render read the scene's grids again (0.25 to 0.4 s at 64^2 against 0.06 s warm, demo.xml), which the re-timing
    in turn would pay once more a candidate. Now :meth:`VolumeRenderer.share_grids` takes another's grids, with
    caches of its own: the image bit for bit that of one that read its own (order=pre: its own classified grid;
    preintegrated: its own table), and nothing is shared in another data format, or from one that has read
    none."""
    import mitsuba as mi

    from rcq.io.scene import render

    scene = mi.load_file(_ct_scene(tmp_path))
    base = scene.integrator().renderer.options

    def fresh(**changes):
        integ = mi.load_dict({"type": "raycast"})
        integ.renderer.options = base.with_(**changes)
        return integ

    first = fresh()
    assert not fresh().renderer.share_grids(first.renderer)  # it has read nothing yet
    render(scene, integrator=first, seed=0)
    for changes in ({"order": "pre"}, {"order": "preintegrated", "samples_per_voxel": 2.0}):
        shared, own = fresh(**changes), fresh(**changes)
        assert shared.renderer.share_grids(first.renderer)
        a = np.asarray(render(scene, integrator=shared, seed=0))
        b = np.asarray(render(scene, integrator=own, seed=0))
        assert a.tobytes() == b.tobytes() and a[..., :3].max() > 0
        assert shared.renderer.caches is not first.renderer.caches
    assert not fresh(data_format="float16").renderer.share_grids(first.renderer)
