"""review276: a CLI researcher's findings (review271, their own engine block): a resumed sweep's timing, the images
parked in ``earlier/`` under another ``--param`` order, the columns' meaning, the reference's label. No timed
assertion: the timing is checked by the number and order of renders."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest


def _scene(tmp_path, name="ct.xml"):
    """A small TF scene (a 4^3 grid of 1, a window TF, an 8^2 film) with a default ``f`` that fills raycast's
    samples_per_voxel."""
    import mitsuba as mi

    vol = mi.VolumeGrid(np.full((4, 4, 4, 1), 1.0, dtype=np.float32))
    vol.write(str(tmp_path / f"{name}.vol"))
    (tmp_path / name).write_text(f"""<scene version="3.0.0">
    <default name="res" value="8"/>
    <default name="f" value="2"/>
    <integrator type="raycast"><string name="tf" value="window"/><float name="tf_lo" value="0"/>
        <float name="tf_hi" value="2"/><rgb name="tf_color" value="1, 0.5, 0.2"/>
        <float name="samples_per_voxel" value="$f"/>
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


def _records(folder):
    out = {}
    for n in sorted(os.listdir(folder)):
        if n.endswith(".json") and n not in ("results.json", "reference.json", "sweep.json"):
            with open(os.path.join(folder, n), encoding="utf-8") as fh:
                out[n[:-5]] = json.load(fh)
    return out


def _rate_of(record):
    return float(record["config"]["samples_per_voxel"])


def _rate(sc, integrator):
    return (integrator or sc.integrator()).renderer.options.samples_per_voxel


def test_a_sweep_interrupted_in_its_timing_resumes_it(tmp_path, monkeypatch):
    """review271: `timeout -s INT 16 rcq sweep scn/engine.xml --param samples_per_voxel=0.5,...,16 --param
    accumulation_bits=0,4,8,12 --param compositing=... --reference samples_per_voxel=64`, the interrupt in the timing
    in turn, then the same command: "done before, kept" 48 times, nothing timed, every record warm_renders = 1
    (f = 0.5: 0.0088 s against the uninterrupted sweep's 0.0165 s), where README promises at least 3 warm renders of a
    render under 1/3 s. Here a 2 x 2 sweep of an 8^2 film (every render well under 1/3 s: more_warm asks at least 3
    warm ones, up to 5 until they take 0.2 s) is interrupted at the first render of its second round in turn: each
    record on disk then holds its round (2 warm renders; before: 1, the rounds stored only once all were done); the
    rerun renders no image again, takes on from those 2 the renders left of each in turn (one settling render each
    first, then rounds of f = 1, 1, 2, 2 while each wants more), and every record, on disk and in results.json,
    meets the rule (before: 1 warm render each, no render)."""
    from rcq.analysis import sweep
    from rcq.errors import Interrupted

    scene = _scene(tmp_path)
    params = [("samples_per_voxel", ["1", "2"]), ("order", ["post", "pre"])]
    out = str(tmp_path / "sw")
    real = sweep.render
    seen = []
    # the first pass: a first and a warm render of each (8); the timing: 4 settling renders, then round 1 (4)
    cut = 8 + 4 + 4 + 1

    def cut_short(sc, *a, integrator=None, **kw):
        seen.append(_rate(sc, integrator))
        if len(seen) == cut:
            raise KeyboardInterrupt
        return real(sc, *a, integrator=integrator, **kw)

    monkeypatch.setattr(sweep, "render", cut_short)
    with pytest.raises(Interrupted):
        sweep.run_sweep(scene, params, out, progress=lambda s: None)
    stored = _records(out)
    assert len(stored) == 4
    for rec in stored.values():  # each timing round stored as it ended
        assert rec["warm_renders"] == 2 and len(rec["warm_times"]) == 2, rec

    seen.clear()

    def logged(sc, *a, integrator=None, **kw):
        seen.append(_rate(sc, integrator))
        return real(sc, *a, integrator=integrator, **kw)

    monkeypatch.setattr(sweep, "render", logged)
    said = []
    res = sweep.run_sweep(scene, params, out, progress=said.append)
    assert sum("done before, kept; its timing short of the rule (2 warm renders)" in s for s in said) == 4, said
    # no image rendered again: settle 1 1 2 2, then rounds in turn, each of the combinations that still want more
    # (a combination drops out once content, so round k holds those that end with more than 2 + k warm renders;
    # their number depends on the machine's load: 5 where 8^2 renders take under 0.04 s, at least 3)
    counts = [len(r["warm_times"]) for r in res.records]
    rounds = [_rate_of(r) for k in range(max(counts) - 2) for r in res.records if len(r["warm_times"]) > 2 + k]
    assert seen == [1.0, 1.0, 2.0, 2.0] + rounds and len(rounds) >= 4, (seen, counts)
    for r in res.records:
        assert r["kept"] is True and r["warm_renders"] == len(r["warm_times"]) >= 3
        assert not sweep.more_warm(r["warm_times"])
        assert r["warm_times"][:2] == stored[r["name"]]["warm_times"]  # taken on from the stored rounds
        assert r["seconds"] == pytest.approx(float(np.median(r["warm_times"])))
    for rec in _records(out).values():
        assert rec["warm_renders"] >= 3 and not sweep.more_warm(rec["warm_times"])
    # a third run: all timed, nothing rendered
    seen.clear()
    sweep.run_sweep(scene, params, out, progress=lambda s: None)
    assert seen == []


def test_a_resumed_sweep_before_the_fix_kept_its_one_warm_render(tmp_path, monkeypatch):
    """The control: RETIME_SHORT = False (the code before) keeps the records of a sweep interrupted after its first
    pass with their one warm render each, and renders nothing on the rerun (review271's 48 records)."""
    from rcq.analysis import sweep
    from rcq.errors import Interrupted

    monkeypatch.setattr(sweep, "RETIME_SHORT", False)
    scene = _scene(tmp_path)
    params = [("samples_per_voxel", ["1", "2"])]
    out = str(tmp_path / "sw")
    real = sweep.render
    seen = []

    def cut_short(sc, *a, integrator=None, **kw):
        seen.append(_rate(sc, integrator))
        if len(seen) == 4 + 2 + 1:  # the first pass (4), settling (2), the first of round 1
            raise KeyboardInterrupt
        return real(sc, *a, integrator=integrator, **kw)

    monkeypatch.setattr(sweep, "render", cut_short)
    with pytest.raises(Interrupted):
        sweep.run_sweep(scene, params, out, progress=lambda s: None)
    monkeypatch.setattr(sweep, "render", real)
    res = sweep.run_sweep(scene, params, out, progress=lambda s: None)
    assert [r["warm_renders"] for r in res.records] == [1, 1]
    assert all(sweep.more_warm(r["warm_times"]) for r in res.records)


def test_a_resume_without_timing_in_turn_renders_short_records_again(tmp_path, monkeypatch):
    """The same interrupt resumed where warm renders are not taken in turn (``--workers``, or ROUND_ROBIN = False as
    here, serially): each record short of the rule is rendered again and timed as a render of its own (a first and
    5 warm renders: 6 each), said so, and its image is the same bit for bit; before, kept with its one warm
    render."""
    from rcq.analysis import sweep
    from rcq.errors import Interrupted
    from rcq.io import images as io

    scene = _scene(tmp_path)
    params = [("samples_per_voxel", ["1", "2"])]
    out = str(tmp_path / "sw")
    real = sweep.render
    seen = []

    def cut_short(sc, *a, integrator=None, **kw):
        seen.append(_rate(sc, integrator))
        if len(seen) == 4 + 2 + 1:  # the first pass (4), settling (2), the first of round 1
            raise KeyboardInterrupt
        return real(sc, *a, integrator=integrator, **kw)

    monkeypatch.setattr(sweep, "render", cut_short)
    with pytest.raises(Interrupted):
        sweep.run_sweep(scene, params, out, progress=lambda s: None)
    before = {n: io.read_exr(os.path.join(out, n + ".exr")) for n in _records(out)}
    monkeypatch.setattr(sweep, "render", real)
    counted = _counting(monkeypatch)
    monkeypatch.setattr(sweep, "ROUND_ROBIN", False)
    said = []
    res = sweep.run_sweep(scene, params, out, progress=said.append)
    n1, n2 = (r["warm_renders"] for r in res.records)  # 5 where 8^2 renders take under 0.04 s, at least 3
    assert counted == [1.0] * (1 + n1) + [2.0] * (1 + n2) and min(n1, n2) >= 3, (counted, said)
    assert sum("stored image rendered again to time it (its 1 warm render short of the rule)" in s
               for s in said) == 2, said
    for r in res.records:
        assert r["kept"] is False and not sweep.more_warm(r["warm_times"])
        assert np.array_equal(io.read_exr(os.path.join(out, r["name"] + ".exr")), before[r["name"]])


def test_stored_times_of_records_written_before_warm_times():
    """A record of rcq before review276 holds the median, least and greatest and their count, not the times: one
    render's time is its median; two are the least and greatest; three the least, median and greatest (their order
    unknown: the least first, which errs toward one more render by the 1/3 s rule); four, the median twice between.
    A record's own warm_times are taken as they are."""
    from rcq.analysis.sweep import more_warm, stored_times

    assert stored_times({"seconds": 0.01, "warm_renders": 1}) == [0.01]
    assert stored_times({"seconds": 0.5, "seconds_min": 0.4, "seconds_max": 0.6, "warm_renders": 2}) == [0.4, 0.6]
    assert stored_times({"seconds": 0.02, "seconds_min": 0.01, "seconds_max": 0.05, "warm_renders": 3}) == \
        [0.01, 0.02, 0.05]
    assert stored_times({"seconds": 0.02, "seconds_min": 0.01, "seconds_max": 0.05, "warm_renders": 4}) == \
        [0.01, 0.02, 0.02, 0.05]
    assert stored_times({"warm_times": [0.3, 0.1], "seconds": 9, "warm_renders": 7}) == [0.3, 0.1]
    assert stored_times({"seconds": None}) == [] and stored_times({}) == []
    # the rule on them: one render of 0.01 s wants more; three of 0.01..0.05 s (0.08 s in all) want more (under
    # 0.2 s, fewer than 5); one render of 0.5 s is timed by it (over 1/3 s and 0.2 s in all)
    assert more_warm([0.01]) and more_warm([0.01, 0.02, 0.05]) and not more_warm([0.5])


def _counting(monkeypatch):
    from rcq.analysis import sweep

    real, seen = sweep.render, []

    def counted(sc, *a, integrator=None, **kw):
        seen.append(_rate(sc, integrator))
        return real(sc, *a, integrator=integrator, **kw)

    monkeypatch.setattr(sweep, "render", counted)
    return seen


def test_images_in_earlier_are_found_under_another_param_order(tmp_path, monkeypatch):
    """review271: a sweep of (samples_per_voxel, order) with a reference, then samples_per_voxel alone (the first
    sweep's images and reference moved into earlier/), then `--param order=pre,post --param
    samples_per_voxel=0.5,1,2,4 --reference samples_per_voxel=64` into the same folder: all 8 images and the reference
    were rendered again (earlier/ held each under the other order's name, samples_per_voxel-1_order-pre, and the
    reference was never looked for there), earlier/ grown to 44 files. Here with 2 x 2 images and a reference at
    f = 8: the third sweep renders nothing (before: 4 images and the reference, 1 + 4 x 2 + the timing), copies the
    4 images back under its own names (their records' configs and names in its order) and the reference, and its
    records equal the first sweep's images bit for bit."""
    from rcq.analysis import sweep
    from rcq.io import images as io
    from tests.conftest import no_figures

    # (session 37) each setting timed by one warm render, the figures empty files: the sweeps' times and figures
    # are not what this test reads (as tests/test_distributed.py's sweeps)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    no_figures(monkeypatch)
    scene = _scene(tmp_path)
    out = str(tmp_path / "sw")
    ref = {"samples_per_voxel": "8"}
    first = sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"]), ("order", ["pre", "post"])], out,
                            reference=ref, progress=lambda s: None)
    images = {tuple(sorted(r["config"].items())): io.read_exr(os.path.join(out, r["name"] + ".exr"))
              for r in first.records}
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"])], out, progress=lambda s: None)
    held = set(os.listdir(os.path.join(out, "earlier")))
    assert {"samples_per_voxel-1_order-pre.exr", "reference.exr", "reference.json"} <= held
    seen = _counting(monkeypatch)
    said = []
    third = sweep.run_sweep(scene, [("order", ["pre", "post"]), ("samples_per_voxel", ["1", "2"])], out,
                            reference=ref, progress=said.append)
    assert seen == [], (seen, said)
    assert any("4 images of this sweep's combinations and its reference copied back" in s for s in said), said
    for r in third.records:
        assert r["kept"] is True and r["name"] == sweep.config_name(r["config"])
        assert list(r["config"]) == ["order", "samples_per_voxel"]
        got = io.read_exr(os.path.join(out, r["name"] + ".exr"))
        assert np.array_equal(got, images[tuple(sorted(r["config"].items()))])
        with open(os.path.join(out, r["name"] + ".json"), encoding="utf-8") as fh:
            rec = json.load(fh)
        assert rec["name"] == r["name"] and list(rec["config"]) == ["order", "samples_per_voxel"]
    assert os.path.isfile(os.path.join(out, "reference.exr"))
    # the control: ORDER_FREE = False (the code before) renders them all again in a fresh copy of the same steps
    monkeypatch.setattr(sweep, "ORDER_FREE", False)
    out2 = str(tmp_path / "sw2")
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"]), ("order", ["pre", "post"])], out2,
                    reference=ref, progress=lambda s: None)
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"])], out2, progress=lambda s: None)
    seen.clear()
    sweep.run_sweep(scene, [("order", ["pre", "post"]), ("samples_per_voxel", ["1", "2"])], out2,
                    reference=ref, progress=lambda s: None)
    assert seen.count(8.0) == 1 and len(seen) > 8  # the reference once, the 4 images' first and warm renders


def test_values_in_another_order_are_the_same_sweep(tmp_path, monkeypatch):
    """review271: `--param f=2,1` after `--param f=1,2` moved results.json, results.csv and the contact sheet into
    earlier/ as "the tables, sheet or reference of another sweep's parameters": the same values in another order
    (or the --param flags swapped) are the same sweep, its tables written again in this order; nothing is moved
    (before: 3 files moved). A sweep of other values still moves them."""
    # (session 36: one warm render a setting and no contact sheet drawn, as session 35's
    # test_review223.py::test_fresh_keeps_the_users_own_earlier_folder: what is checked is the files and lines)
    from rcq.analysis import plots
    from rcq.analysis import sweep as _sw

    monkeypatch.setattr(_sw, "WARM_MIN", 1)
    monkeypatch.setattr(_sw, "WARM_SECONDS", 0.0)
    monkeypatch.setattr(plots, "contact_sheet", lambda *a, **k: None)
    from rcq.analysis import sweep

    scene = _scene(tmp_path)
    out = str(tmp_path / "sw")
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "2"]), ("order", ["pre", "post"])], out,
                    progress=lambda s: None)
    said = []
    sweep.run_sweep(scene, [("samples_per_voxel", ["2", "1"]), ("order", ["pre", "post"])], out, progress=said.append)
    sweep.run_sweep(scene, [("order", ["post", "pre"]), ("samples_per_voxel", ["1", "2"])], out, progress=said.append)
    assert not os.path.isdir(os.path.join(out, "earlier")), (os.listdir(os.path.join(out, "earlier")), said)
    with open(os.path.join(out, "results.json"), encoding="utf-8") as fh:
        assert json.load(fh)["params"] == [["order", ["post", "pre"]], ["samples_per_voxel", ["1", "2"]]]
    assert sweep._same_sweep({"params": [["f", ["1", "2"]]], "reference": {"a": "1", "b": "2"}}, [("f", ["2", "1"])],
                             {"b": "2", "a": "1"})
    assert not sweep._same_sweep({"params": [["f", ["1", "2"]]], "reference": None}, [("f", ["1", "2", "4"])], None)
    assert not sweep._same_sweep({"params": [["f", ["1", "2"]]], "reference": None}, [("f", ["1", "2"])],
                                 {"f": "8"})
    assert not sweep._same_sweep({"params": [["f", ["1"]], ["f", ["2"]]], "reference": None}, [("f", ["1"])], None)
    sweep.run_sweep(scene, [("samples_per_voxel", ["1", "4"]), ("order", ["pre", "post"])], out,
                    progress=lambda s: None)
    assert "results.json" in os.listdir(os.path.join(out, "earlier"))


def test_the_reference_is_named_by_its_own_rate(tmp_path):
    """review271: `rcq sweep scn/engine.xml --param f=1,2 --reference samples_per_voxel=64` (the scene's f fills
    raycast's samples_per_voxel) said "reference samples_per_voxel-64: ...; the scene's f=2" and the chart's title
    "reference: samples_per_voxel=64; the scene's f=2", which read as the reference's rate, where its
    samples_per_voxel=64 renders in f's place. Now a default whose every use fills an option the reference sets is
    not said (reference_scene_values holds none); one used elsewhere too (a file name) still is."""
    from rcq.analysis import sweep

    scene = _scene(tmp_path)
    said = []
    res = sweep.run_sweep(scene, [("f", ["1", "2"])], str(tmp_path / "sw"), reference={"samples_per_voxel": "8"},
                          progress=said.append)
    line = next(s for s in said if s.startswith("reference "))
    assert "the scene's" not in line and res.reference_scene == {}, line
    with open(tmp_path / "sw" / "results.json", encoding="utf-8") as fh:
        assert "reference_scene_values" not in json.load(fh)
    assert not sweep._replaced_by_reference(scene, "f", {"order": "pre"})  # f's rate is the reference's
    assert not sweep._replaced_by_reference(scene, "res", {"samples_per_voxel": "8"})  # the film's width
    both = tmp_path / "both.xml"
    both.write_text(scene_text := open(scene, encoding="utf-8").read().replace(
        'value="ct.xml.vol"', 'value="ct$f.vol"'))
    assert "$f" in scene_text
    assert sweep._replaced_by_reference(scene, "f", {"samples_per_voxel": "8"})
    assert not sweep._replaced_by_reference(str(both), "f", {"samples_per_voxel": "8"})  # f names a file too


def _readme() -> str:
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(here, "README.md"), encoding="utf-8") as fh:
        return fh.read()


def test_every_column_a_sweep_writes_is_named_in_readme(tmp_path):
    """review271 had to guess what the columns mean: rmse and max in what units (1/255 of the linear EXR's radiance,
    not of the sRGB PNG), over which pixels (the medium's: the shape's silhouette, transparent air included),
    max_abs_diff, pixels_over_1_255, diff_to, first_s, warm_renders. Now README's sweep section has a table row
    for every column results.csv writes and every key of a results.json record, and results.json's ``columns``
    holds the same words for the keys it has: a sweep with a reference and a skipped combination (interpolation=goss
    with order=post) writes every kind of record, and a column added without its words fails here. Before: no row
    at all (README's prose named 8 of the 21 record keys in backticks, not diff_to, max_abs_diff,
    pixels_over_1_255, max_abs_vs_reference, first_s or any unit)."""
    import csv

    from rcq.analysis import sweep

    readme = _readme()
    rows = set()
    for line in readme.splitlines():
        if line.startswith("| `"):
            rows.add(line.split("`")[1])
    out = tmp_path / "sw"
    # (order=pre, goss after the skipped order=post, goss: its "diff" says why it has no difference)
    # (session 35: one samples_per_voxel, 4 combinations, not 8: every kind of record and column still written)
    sweep.run_sweep(_scene(tmp_path), [("order", ["post", "pre"]), ("samples_per_voxel", ["1"]),
                                       ("interpolation", ["trilinear", "goss"])], str(out),
                    reference={"samples_per_voxel": "8"}, progress=lambda s: None)
    with open(out / "results.json", encoding="utf-8") as fh:
        table = json.load(fh)
    keys = {k for r in table["records"] for k in r}
    assert {"skipped", "diff", "diff_to", "rmse_vs_reference_medium", "warm_times", "kept"} <= keys, keys
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        header = next(csv.reader(fh))
    swept = ["order", "samples_per_voxel", "interpolation"]
    assert header[:3] == swept
    for col in sorted(keys | set(header[3:])):
        assert col in sweep.COLUMNS, f"{col!r}: not in sweep.COLUMNS"
        assert col in rows, f"{col!r}: no row `| \\`{col}\\` | ... |` in README.md's sweep section"
    assert set(table["columns"]) == keys and table["columns"]["diff_to"] == sweep.COLUMNS["diff_to"]
    assert set(sweep.COLUMNS) <= rows  # each word of COLUMNS in README
    for col in sweep.COLUMNS:  # README's row says what COLUMNS says (one text, two places)
        row = next(line for line in readme.splitlines() if line.startswith(f"| `{col}` |"))
        assert row == f"| `{col}` | {sweep.COLUMNS[col]} |", col
    # results.json's own keys, beside the records
    beside = readme[readme.index("Beside the records, `results.json` holds"):][:900]
    for k in table:
        assert k == "records" or f"`{k}`" in beside, k
    # the units said where a user reads them: 1/255 of the linear EXR, not the PNG; the medium's pixels
    assert "1/255 = 0.0039 is one step of an 8-bit linear image, not of the sRGB PNG" in sweep.COLUMNS["max_abs_diff"]
    assert "transparent air" in sweep.COLUMNS["mean_abs_diff_medium"]
