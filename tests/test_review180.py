"""review180: a researcher choosing how to ray-cast their own scene with ``rcq study``, ``rcq sweep`` and ``rcq
compare``.

Before: ``rcq study`` studied the bundled scenes only (``rcq study scan/blob.xml -o DIR``: exit 2,
"unrecognized arguments: scan/blob.xml"); its lines said no time left (sweep's and fit's do, review174); ``rcq
compare``'s bar advanced one step per render whatever it cost.
"""

from __future__ import annotations

import json
import os
import re
import types

import numpy as np
import pytest

from rcq import cli
from rcq.analysis import study as st
from rcq.analysis import sweep

TF = "0.0 0 0 0 0; 0.3 0.2 0.4 1.0 0.05; 0.7 1.0 0.6 0.2 0.4; 1.0 1 1 1 0.9"


def _user_scene(folder, name="blob.xml", integrator=f'<string name="tf" value="linear"/>'
                f'<string name="tf_points" value="{TF}"/>', emitter="", medium=True) -> str:
    """A hand-written scene as a user writes one: a medium in a sphere (a Gaussian blob on a 12^3 grid in
    data/blob.vol beside the XML), a 200 x 150 film the study scales down."""
    from rcq.io.volfile import write_vol

    os.makedirs(os.path.join(folder, "data"), exist_ok=True)
    x = np.linspace(-1, 1, 12)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    write_vol(os.path.join(folder, "data", "blob.vol"), np.exp(-3 * (X**2 + Y**2 + Z**2)).astype(np.float32)[..., None])
    inside = """<bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/blob.vol"/>
                <transform name="to_world"><translate value="-1, -1, -1"/><scale value="1"/></transform>
            </volume>
        </medium>""" if medium else ""
    path = os.path.join(folder, name)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"""<scene version="3.0.0">
    <integrator type="raycast">{integrator}</integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0.5, 3.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="200"/><integer name="height" value="150"/></film>
    </sensor>
    {emitter}
    <shape type="sphere">
        {inside}
    </shape>
</scene>
""")
    return path


@pytest.fixture
def small(monkeypatch):
    """The scene study's settings cut down (two rates, two bits, one warm render each): the tests check what
    it writes and says, not its timings."""
    monkeypatch.setattr(st, "SCENE_RATES", {"quick": [1, 4], "full": [1, 4]})
    monkeypatch.setattr(st, "SCENE_INTERPOLATION_RATES", {"quick": [2], "full": [2]})
    monkeypatch.setattr(st, "SCENE_BITS", {"quick": [6, 16], "full": [6, 16]})
    monkeypatch.setattr(sweep, "WARM_MAX", 1)
    # (session 35: no re-timing of the passing settings in turn, rcq.analysis.study.RETIME's five rounds of
    # each; no test here reads its figures, which tests/test_review265.py and test_review292.py check)
    monkeypatch.setattr(st, "RETIME", False)


def test_a_study_of_the_users_own_scene_from_another_folder_into_one_that_holds_notes(tmp_path, monkeypatch,
                                                                                          capsys, small):
    """The user's steps: a project folder ``user/`` with ``notes.txt`` and their scene ``user/scan/blob.xml``
    (its grid in ``user/scan/data/``); from a folder beside it, ``rcq study ../user/scan/blob.xml -o ../user
    --quick --res 16``.

    Before: exit 2, ``unrecognized arguments: ../user/scan/blob.xml``: the study had no way to take a scene.
    Now exit 0: the three sections (order and
    samples, interpolation, bits) are in results.json and on the page with their figures, notes.txt is the
    same bytes, and the errors are those the sections' settings must give: post's RMSE against post at f = 64
    falls from f = 1 to f = 4, a 16-bit buffer is nearer float than a 6-bit one (both compositing orders),
    and each line but the last says the time the rest take. And no warning: the first version of this study
    guessed each section's cost from the grids of a default raycast (physical mode), which said "rcq: warning:
    albedo 0.75 but no emitter that physical mode scatters" of this TF scene; now the scene's own raycast's."""
    user, here = tmp_path / "user", tmp_path / "elsewhere"
    (user / "scan").mkdir(parents=True)
    here.mkdir()
    (user / "notes.txt").write_bytes(b"my notes\n")
    _user_scene(str(user / "scan"))
    monkeypatch.chdir(here)
    assert cli.main(["study", "../user/scan/blob.xml", "-o", "../user", "--quick", "--res", "16"]) == 0
    out, err = capsys.readouterr()
    assert "warning" not in err, err
    assert (user / "notes.txt").read_bytes() == b"my notes\n"
    res = json.loads((user / "results.json").read_text(encoding="utf-8"))
    assert list(res["sections"]) == list(st.SCENE_SECTIONS)
    assert res["scene"] == os.path.realpath(user / "scan" / "blob.xml")
    page = (user / "index.html").read_text(encoding="utf-8")
    assert "rcq study of blob.xml" in page and "What this scene measures" in page
    assert "images 16 pixels on their longer side" in page  # (a 200 x 150 film: 16 x 12, not 16&sup2;)
    for sec in res["sections"].values():
        for src, _ in sec["images"]:
            assert (user / src).is_file() and f"src='{src}'" in page, src
    samples = res["sections"]["samples"]["numbers"]
    assert samples["orders"] == ["post", "pre", "preintegrated"]
    assert samples["rmse"]["post"][1] < samples["rmse"]["post"][0]  # f = 4 nearer f = 64 than f = 1
    bits = res["sections"]["bits"]["numbers"]["bits"]
    for comp in ("front_to_back", "back_to_front"):
        assert bits[comp]["max"][1] < bits[comp]["max"][0], bits[comp]
    interp = res["sections"]["interpolation"]["numbers"]["rows"]
    assert [r["interpolation"] for r in interp] == ["trilinear", "goss"]
    lines = [ln for ln in out.splitlines() if ln.startswith("[")]
    assert len(lines) == 3 and all(", about " in ln and ln.endswith(" left") for ln in lines[:2]), lines
    assert " left" not in lines[2]
    assert out.splitlines()[-1].startswith("3 sections of blob.xml;")


def test_a_scene_study_interrupted_resumes_keeping_its_finished_section(tmp_path, monkeypatch, capsys, small):
    """``rcq study scan/blob.xml -o user --quick --res 16`` interrupted (Ctrl-C) in its second section, then the
    same command again: exit 130 and "1 of 3 sections stored"; the rerun says the first "done before, kept",
    runs the other two and writes the page; notes.txt stays. (Before: no scene study to interrupt.) A rerun
    with another --res (6) renders another film: every section is redone, and the lines say that res changed.
    Between them (session 34) the project folder is moved: its sections are kept."""
    user = tmp_path / "user"
    (user / "scan").mkdir(parents=True)
    (user / "notes.txt").write_text("keep\n")
    _user_scene(str(user / "scan"))
    monkeypatch.chdir(tmp_path)
    real = st.Study.interpolation
    calls = []

    def interrupted(self):
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(st.Study, "interpolation", interrupted)
    # (session 37: --res 8 and then 6, were 16 and 12, for the default run's time: 4.9 s cold before)
    argv = ["study", "user/scan/blob.xml", "-o", "user", "--quick", "--res", "8"]
    assert cli.main(argv) == 130
    err = capsys.readouterr().err
    assert "1 of 3 sections stored" in err, err
    assert not (user / "index.html").exists() and (user / "notes.txt").read_text() == "keep\n"
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "[1/3] Classification order and samples per voxel: speed against error: done before, kept" in out
    assert "[2/3]" in out and "[3/3]" in out and (user / "index.html").is_file()
    assert (user / "notes.txt").read_text() == "keep\n"
    # (session 34, from test_a_project_folder_moved_keeps_its_studys_sections, now in the slow tier) the project
    # folder renamed (mv user moved) and the same command on it: the three sections kept (their key holds the
    # scene's files by content, its defines and res, not its path; the study's first version redid all three)
    os.rename(user, tmp_path / "moved")
    argv = ["study", "moved/scan/blob.xml", "-o", "moved", "--quick", "--res", "8"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("done before, kept") == 3, out
    res = json.loads((tmp_path / "moved" / "results.json").read_text())
    assert res["scene"] == os.path.realpath(tmp_path / "moved" / "scan" / "blob.xml")
    assert cli.main(argv[:-1] + ["6"]) == 0
    out = capsys.readouterr().out
    assert "done before, kept" not in out and "res changed" in out, out


def test_scenes_it_cannot_study_are_refused_before_the_folder_is_made(tmp_path, capsys, monkeypatch):
    """``rcq study SCENE -o DIR`` on a scene without a medium (a sphere with no interior), and on one in
    physical mode (tf='none') with no <emitter> (every pixel 0, every setting 'exact'): exit 2, one line
    saying what is missing and what to add, and DIR not made. -D or --res without a scene are refused too."""
    monkeypatch.chdir(tmp_path)
    cases = {
        "none.xml": dict(medium=False, emitter='<emitter type="constant"/>'),
        "dark.xml": dict(integrator='<string name="tf" value="none"/>'),
    }
    said = {"none.xml": "has no volume", "dark.xml": "has no <emitter>: every pixel would be 0"}
    for name, kw in cases.items():
        path = _user_scene(str(tmp_path), name, **kw)
        assert cli.main(["study", path, "-o", str(tmp_path / f"out_{name}"), "--quick", "--res", "8"]) == 2
        err = capsys.readouterr().err
        assert said[name] in err and "study:" in err, err
        assert not (tmp_path / f"out_{name}").exists()
    assert cli.main(["study", "-o", "x", "-D", "res=8"]) == 2
    assert "-D fills the defaults of your scene" in capsys.readouterr().err
    assert cli.main(["study", "-o", "x", "--res", "8"]) == 2
    assert "--res sets the film of a study of your scene" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_physical_scene_is_studied_as_post_only_and_says_why(tmp_path, capsys, monkeypatch, small):
    """A physical-mode scene (tf='none') with a constant emitter: the samples section has post alone (order='pre'
    and 'preintegrated' classify with a TF: raycast refuses them in physical mode), the interpolation section
    says it does not apply. Before: no scene study. (Session 35: the two sections alone, the bits section's
    renders left out: a physical scene's bits section runs in tests/test_review226.py::
    test_a_study_of_another_scene_leaves_no_figure_of_the_first, which also checks "not applicable".)"""
    monkeypatch.setattr(st, "SCENE_SECTIONS", ("samples", "interpolation"))
    path = _user_scene(str(tmp_path), "phys.xml", integrator='<string name="tf" value="none"/>',
                       emitter='<emitter type="constant"><rgb name="radiance" value="1, 0.9, 0.8"/></emitter>')
    assert cli.main(["study", path, "-o", str(tmp_path / "out"), "--quick", "--res", "12"]) == 0
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert res["sections"]["samples"]["numbers"]["orders"] == ["post"]
    interp = res["sections"]["interpolation"]["numbers"]
    assert interp["applicable"] is False and "has nothing to pre-classify" in interp["why"], interp
    assert "not applicable" in res["sections"]["interpolation"]["title"]


def _said_left(line: str):
    """``(low, high, one number, rounding)`` in seconds of a line's ", about 20 s left", "about 20 to 40 s left",
    "about 50 s to 3 min left" or "about 3 min left" (rcq.analysis.sweep._span's words)."""
    m = re.search(r", about (\d+(?:\.\d+)?)(?: (s|min|h))?(?: to (\d+(?:\.\d+)?))? (s|min|h) left$", line)
    assert m, line
    scale = {"s": 1.0, "min": 60.0, "h": 3600.0}
    hi_unit = scale[m.group(4)]
    lo_unit = scale[m.group(2)] if m.group(2) else hi_unit
    lo = float(m.group(1)) * lo_unit
    hi = float(m.group(3)) * hi_unit if m.group(3) else lo
    return lo, hi, m.group(3) is None, 0.5 * hi_unit if hi_unit < 3600 else 180.0


def test_the_report_study_says_the_time_left_by_each_sections_cost(tmp_path, capsys, monkeypatch):
    """``rcq study -o DIR --quick`` on a fake clock where each section takes 2 x its measured seconds
    (SECTION_SECONDS; the sections replaced by stand-ins that only advance the clock): before, the lines said
    "[k/10] title (S s)" and no time left. Now each line but the last says it, and from the third on (two costs
    or more done) the fit of a + b cost is exact: the time said is the truth to rounding (the rest's measured
    seconds, doubled). The mean pace would be wrong: after sampling (19.4 s) and thin_window (3.4 s), 11.4 s a
    section, 91 s for the 8 left, whose truth is 2 x 72.3 = 145 s."""
    clock = [100.0]
    costs = st.SECTION_SECONDS["quick"]

    def stand_in(name):
        def run(self):
            clock[0] += 2.0 * costs[name]
            self.section(name, f"Section {name}", "t", [], {"x": 1.0})
        return run

    for name in st.SECTIONS:
        monkeypatch.setattr(st.Study, name, stand_in(name))
    monkeypatch.setattr(st, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    assert cli.main(["study", "-o", str(tmp_path / "s"), "--quick"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert len(lines) == len(st.SECTIONS), lines
    names = list(st.SECTIONS)
    for k, ln in enumerate(lines[:-1]):
        truth = 2.0 * sum(costs[n] for n in names[k + 1:])
        lo, hi, one, half = _said_left(ln)
        # (a range within 25 % is said as its middle: the truth within 25 % of it)
        assert lo / 1.25 - half <= truth <= 1.25 * hi + half, (ln, truth)
        if k >= 2:
            assert one and abs(lo - truth) <= half, (ln, truth)
    assert " left" not in lines[-1]


def _plan(**kw):
    from rcq.analysis.compare import F_SWEEP, bar_plan

    args = dict(pixels=48 * 48, depth=48, nulls=6.16, quick=False, volpath_spp=None, f_own=16.0, f_ref=16.0,
                f_sweep=F_SWEEP, scattering=False, exact=True)
    args.update(kw)
    return bar_plan(**args)


def test_compares_bar_gives_its_costly_last_steps_their_share():
    """``rcq compare absorb -o DIR`` (48^2, the full run), measured step by step (review180, load 6 to 8): its
    31 steps took 55 s, the volpath row at 1024 spp and its reference (raycast f = 16 at 1024 spp) 25.5 s of
    it, 46 %, but moved the bar 3 of its 42 (7 %), after which the bar stood at 93 % with half the time to go.
    Now each step moves it by its expected seconds (compare.bar_plan): those two hold 21.7 of the plan's
    50.4 s, 43 % of the bar (their time's share was 46 %); over the run the bar's share and the
    time's share differ by at most 0.11, where the count of steps differed by 0.48. Here: the plan's own
    figures, and the order of its steps (6 raycast rows, each timed; the first with the offsets' check)."""
    from rcq.analysis.compare import OFFSETS_S

    plan = _plan()
    assert len(plan) == 8 + 4 + (6 + 1) + (5 + 5) + 1 + 1 == 31
    last_two = plan[-4] + plan[-3]  # the 1024 spp row and its reference, before the half rate and the exact
    assert 0.35 < last_two / sum(plan) < 0.5, (last_two, sum(plan))
    assert 3 / 42 < 0.1  # what the bar gave them before
    # the rows' cost grows with their spp: volpath's timed rows at 4, 16, 64, 256, 1024 spp
    vp_rows = plan[19:29:2]
    assert all(b > a for a, b in zip(vp_rows, vp_rows[1:], strict=False)), vp_rows
    assert plan[12] > OFFSETS_S  # the first raycast row carries the offsets' check


def test_a_scattering_compares_raycast_batches_weigh_more_than_its_volpath_batches():
    """``rcq compare scatter -o DIR --quick --res 24``: its 6 volpath batches (64 spp) took 0.2 s each, its 4
    raycast batches (f = 16, 32 spp, each sample with its shadow march of 2 x 48 samples toward the sun) 3.9 to
    5.1 s each: the plan, from the shadow samples, gives them 4.2 s each (0.13 s without them: it said the
    batches cost the same); every ray of raycast without scattering (absorb) keeps that cost."""
    from rcq.analysis.compare import F_SWEEP

    plan = _plan(pixels=24 * 24, quick=True, f_sweep=F_SWEEP[:4], scattering=True, exact=False, shadow=2 * 48.0)
    flat = _plan(pixels=24 * 24, quick=True, f_sweep=F_SWEEP[:4], scattering=True, exact=False)
    assert len(plan) == 6 + 4 + (4 + 1) + (3 + 3) + 1 + 1 == 23
    vp, rc = plan[:6], plan[6:10]
    assert min(rc) > 10 * max(vp) and 3.0 < rc[0] < 6.0, (vp, rc)
    assert flat[6] < 2 * flat[0]


def test_compares_bar_ends_at_its_end(monkeypatch, tmp_path):
    """``rcq compare absorb -o DIR --quick --res 4``: the bar's steps sum to 100 (per cent) at its close, one
    tick a planned step: the plan and the ticks are the same steps (a tick past the plan or a planned step never
    ticked would leave it short or past 100)."""
    from rcq import scenes
    from rcq.analysis import compare
    from rcq.analysis import progress as bars

    steps, plans = [], []
    real_update, real_plan = bars._Bar.update, compare.bar_plan

    def update(self, n=1):
        if self._desc == "compare":
            steps.append(n)
        return real_update(self, n)

    def plan(*a, **k):
        plans.append(real_plan(*a, **k))
        return plans[-1]

    monkeypatch.setattr(bars._Bar, "update", update)
    monkeypatch.setattr(compare, "bar_plan", plan)
    # (session 37: res 4, was 16, for the default run's time (4.1 s cold): the plan's steps are batches, not pixels;
    # its timed rows by one warm render each, its charts not drawn: a step's ticks, not its renders, are checked)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    compare.run_compare(scenes.path("absorb"), str(tmp_path / "c"), res=4, quick=True, progress=lambda line: None)
    assert len(steps) == len(plans[0]) == 23 and sum(steps) == 100, (steps, plans)
    assert all(n >= 0 for n in steps)


def test_a_shaded_scene_with_quantized_storage_is_studied_in_the_orders_it_takes(tmp_path, capsys, monkeypatch,
                                                                                 small):
    """The user's scene shades (shading='phong', a directional light) and stores its classified grid in 8 bits
    (order='pre', storage_bits=8): ``rcq study shaded.xml -o out --quick --res 16``.

    Before (this study's first version): exit 2 before a section was stored, "raycast: 'storage_bits'
    quantizes the pre-classified RGBA grid; it needs order='pre' (got order='post' ...)" (the reference, post at
    f = 64, took the scene's storage_bits); with those left out, "order='preintegrated' tabulates a 1D TF of the
    value only: it takes neither a 2D TF (levoy) nor shading" in the samples section. Now exit 0: a line says
    storage_bits=8 is studied as 0 (each setting against the float image), the samples section has post and pre
    and says why not preintegrated, the interpolation section runs (pre is taken). (Session 35: these two
    sections alone, the bits section's renders left out: the storage_bits line is said as the scene is loaded,
    and the bits section of a user's scene runs in
    test_a_study_of_the_users_own_scene_from_another_folder_into_one_that_holds_notes.)"""
    monkeypatch.setattr(st, "SCENE_SECTIONS", ("samples", "interpolation"))
    path = _user_scene(str(tmp_path), "shaded.xml",
                       integrator=f'<string name="tf" value="linear"/><string name="tf_points" value="{TF}"/>'
                                  '<string name="shading" value="phong"/><string name="order" value="pre"/>'
                                  '<integer name="storage_bits" value="8"/>',
                       emitter='<emitter type="directional"><vector name="direction" value="0, -0.5, -1"/>'
                               '</emitter>')
    assert cli.main(["study", path, "-o", str(tmp_path / "out"), "--quick", "--res", "16"]) == 0
    out = capsys.readouterr().out
    assert "storage_bits=8 studied as storage_bits=0" in out, out
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    samples = res["sections"]["samples"]["numbers"]
    assert samples["orders"] == ["post", "pre"] and list(samples["orders_refused"]) == ["preintegrated"]
    assert "neither a 2D TF (levoy) nor shading" in samples["orders_refused"]["preintegrated"]
    assert "not preintegrated" in res["sections"]["samples"]["text"]
    assert res["sections"]["interpolation"]["numbers"]["applicable"] is True


def test_a_scan_is_studied_through_the_scene_rcq_scene_writes(tmp_path, capsys, monkeypatch, small):
    """``rcq study ball.npy -o out --quick --res 12`` (a 16^3 scan), twice. Before: exit 2, "'ball.npy' is a
    scan, not an XML scene: write its scene first (rcq scene ball.npy -o DIR/scan.xml) and give that"; with that
    scene written and given, exit 2 in the bits section: "opacity_aov needs compositing='front_to_back'" (rcq
    scene's scenes have the opacity AOV). Now exit 0: a line says the scene was written to out/scene/scan.xml
    (its preset), the bits section runs, and the second run keeps it (the scene is written again the same, byte
    for byte: its key is the same). (Session 35: the bits section alone, the one that failed; the samples and
    interpolation sections of a user's scene run in
    test_a_study_of_the_users_own_scene_from_another_folder_into_one_that_holds_notes.)"""
    monkeypatch.setattr(st, "SCENE_SECTIONS", ("bits",))
    x = np.linspace(-1, 1, 16)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    np.save(tmp_path / "ball.npy", (1000 * np.exp(-4 * (X**2 + Y**2 + Z**2))).astype(np.int16))
    monkeypatch.chdir(tmp_path)
    argv = ["study", "ball.npy", "-o", "out", "--quick", "--res", "12"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert f"study: the scene of ball.npy written to {os.path.join('out', 'scene', 'scan.xml')}" in out, out
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert res["scene"] == os.path.realpath(tmp_path / "out" / "scene" / "scan.xml")
    assert set(res["sections"]["bits"]["numbers"]["bits"]) == {"front_to_back", "back_to_front"}
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.count("done before, kept") == 1


# slow tier (session 34): the default run keeps a moved project folder's sections kept in
# tests/test_review180.py::test_a_scene_study_interrupted_resumes_keeping_its_finished_section
@pytest.mark.slow
def test_a_project_folder_moved_keeps_its_studys_sections(tmp_path, capsys, monkeypatch, small):
    """``rcq study user/scan/blob.xml -o user/study --quick --res 12``, then the project folder renamed
    (``mv user moved``) and ``rcq study moved/scan/blob.xml -o moved/study --quick --res 12``: the three
    sections kept (their key holds the scene's files by content, its defines and res, not its path). In this
    study's first version the key held the scene's real path: all three redone, "(redone: scene changed)"."""
    user = tmp_path / "user"
    (user / "scan").mkdir(parents=True)
    _user_scene(str(user / "scan"))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["study", "user/scan/blob.xml", "-o", "user/study", "--quick", "--res", "12"]) == 0
    os.rename(user, tmp_path / "moved")
    capsys.readouterr()
    assert cli.main(["study", "moved/scan/blob.xml", "-o", "moved/study", "--quick", "--res", "12"]) == 0
    out = capsys.readouterr().out
    assert out.count("done before, kept") == 3, out
    res = json.loads((tmp_path / "moved" / "study" / "results.json").read_text())
    assert res["scene"] == os.path.realpath(tmp_path / "moved" / "scan" / "blob.xml")
