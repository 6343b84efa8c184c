"""review292: review282's findings 3, 4, 5 and 8 (silent empty or flat pictures, a study that skipped a cheaper
answer, docs and messages). Each test says what a user did, what went wrong and the numbers before and after."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.scan import check

#: the bad TF of review282's finding 3: opaque above 1000, on data in [0, 1]
FAR_TF = "1000 0 0 0 0; 1001 1 1 1 1"
#: a TF opaque (alpha 1) over every value: every face voxel opaque
OPAQUE_TF = "-1 1 1 1 1; 2 1 1 1 1"
#: a TF that shows data in [0, 1]: a ramp to opacity 0.5
FITS_TF = "0 0 0 0 0; 1 1 1 1 0.5"


def _blob(n=8):
    """A grid of values in [0, 1] (0 at a corner to 1 at the opposite one: exact grid values, both ends held)."""
    z, y, x = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    return ((x + y + z) / (3 * (n - 1))).astype(np.float32)


def _two_volumes(tmp_path, raycast: str, ids=(None, None)):
    """review282's side2f.xml / side_ids.xml in small: two spheres of grid media side by side (x = -0.7, 0.7),
    each of :func:`_blob`'s data, the second given the id ``ids[1]`` where not None; ``raycast``: the
    integrator's XML properties."""
    mi.VolumeGrid(_blob()).write(str(tmp_path / "blob.vol"))
    shapes = ""
    for x, sid in zip((-0.7, 0.7), ids, strict=True):
        shapes += f"""
  <shape type="sphere"{f' id="{sid}"' if sid else ''}><point name="center" value="{x}, 0, 0"/>
    <float name="radius" value="0.6"/><bsdf type="null"/>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="0.0"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/>
        <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/><scale value="0.6"/>
          <translate value="{x}, 0, 0"/></transform></volume></medium></shape>"""
    (tmp_path / "s.xml").write_text(f"""<scene version="3.0.0">
  <integrator type="raycast">{raycast}</integrator>
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film></sensor>
  <emitter type="constant"/>{shapes}
</scene>""", encoding="utf-8")
    return mi.load_file(str(tmp_path / "s.xml"))


def _tf(points):
    return f'<string name="tf" value="linear"/><string name="tf_points" value="{points}"/>'


def test_a_scene_of_two_volumes_gets_the_tf_warnings_of_each(tmp_path, monkeypatch):
    """``rcq render side2f.xml --raycast tf=linear --raycast 'tf_points=1000 0 0 0 0; 1001 1 1 1 1'`` (two spheres
    of data in [0, 1]): pure background and no warning, where the one-sphere sphere.xml said "no voxel falls where
    the transfer function has opacity". scene_warnings checked a scene of exactly one volume (len(shapes) != 1:
    none). Now every volume is checked against its TF, each warning led by its volume's name: two warnings here
    (shapes without ids: '<shape type="sphere"> (volume i of 2)'); before (switch off): none."""
    scene = _two_volumes(tmp_path, _tf(FAR_TF))
    said = check.scene_warnings(scene)
    assert len(said) == 2, said
    for i, line in enumerate(said):
        assert line.startswith(f'volume <shape type="sphere"> (volume {i + 1} of 2): no voxel falls where the '
                               "transfer function has opacity"), line
    monkeypatch.setattr(check, "PER_VOLUME", False)
    assert check.scene_warnings(scene) == []


def test_volume_tf_gives_each_volume_its_own_checks(tmp_path, monkeypatch):
    """side_ids.xml with ``volume_tf`` giving the shape 'right' the TF above 1000 (the integrator's TF [0, 1] fits
    the data): one warning, naming 'right'; with an opaque TF for 'right' the opaque-faces warning, naming it.
    The first volume (the integrator's TF, which shows the data) warns of nothing. Before: none at all."""
    for tf, expected in ((FAR_TF, "no voxel falls where the transfer function has opacity"),
                         (OPAQUE_TF, "every voxel on the grid's faces has opacity >= 0.9 per voxel")):
        table = '{&quot;right&quot;: {&quot;tf&quot;: &quot;linear&quot;, &quot;tf_points&quot;: &quot;%s&quot;}}' % tf
        scene = _two_volumes(tmp_path, _tf(FITS_TF) + f'<string name="volume_tf" value="{table}"/>',
                             ids=(None, "right"))
        said = check.scene_warnings(scene)
        assert len(said) == 1 and said[0].startswith(f"volume 'right': {expected}"), said
        monkeypatch.setattr(check, "PER_VOLUME", False)
        assert check.scene_warnings(scene) == []
        monkeypatch.setattr(check, "PER_VOLUME", True)


def test_one_volume_and_fitting_tfs_warn_as_before(tmp_path):
    """A scene of one volume warns as before (no name in front: the bundled scenes' messages unchanged), and two
    volumes under a TF that shows their data warn of nothing."""
    from tests.conftest import grid_scene

    one = mi.load_dict(grid_scene(_blob(), integrator={"type": "raycast", "tf": "linear", "tf_points": FAR_TF}))
    said = check.scene_warnings(one)
    assert len(said) == 1 and said[0].startswith("no voxel falls where the transfer function has opacity"), said
    fits = _two_volumes(tmp_path, _tf(FITS_TF))
    assert check.scene_warnings(fits) == []


def _narrow_ct(n=16, seed=3):
    """review282's ct_narrow.nrrd in small: a scan whose values all lie in [1000, 1000.31] (float32: 1000 at a
    corner voxel, 1000.31 at the opposite one, noise between)."""
    from rcq.io.readers import Scan

    rng = np.random.default_rng(seed)
    d = (1000.0 + 0.31 * rng.random((n, n, n))).astype(np.float32)
    d[0, 0, 0], d[-1, -1, -1] = 1000.0, np.float32(1000.31)
    return Scan(data=d, spacing=(0.8, 0.8, 0.8), origin=(0, 0, 0), direction=np.eye(3))


def test_a_narrow_band_scan_under_an_hu_preset_warns_of_a_flat_box(monkeypatch):
    """``rcq render ct_narrow.nrrd --preset ct-bone`` (values in [1000, 1000.31]): a flat box, silently. ct-bone is
    linear there between its points 641.385 (colour (0.906, 0.816, 0.553), opacity 0.715686) and 3071 ((1, 1, 1),
    0.705882): over 0.31 HU its colour moves by 0.31 * (1 - 0.553) / 2429.6 = 5.7e-5 (blue, the steepest) and its
    opacity by 0.31 * 0.0098 / 2429.6 = 1.25e-6: every voxel opacity 0.7147, under the opaque-faces warning's
    0.9, and no voxel outside the TF's opacity. Now: "nearly constant over the data's range", with the bound on a
    pixel's change (dc + dsigma / sigma_min: 5.7e-5 + 1.25e-6 / (0.2847 * 1.2572) = 6.1e-5, under 1/255) and the
    hint --preset 'ct-bone@data'. Before (switch off): no warning."""
    from rcq.scan.render import prepare

    said = []
    prepare(_narrow_ct(), preset="ct-bone", res=8, warn=said.append)
    assert len(said) == 1 and "nearly constant over the data's range" in said[0], said
    assert "--preset 'ct-bone@data'" in said[0] and "under one 8-bit step" in said[0], said
    # the derivation's figures: blue's slope and the opacity's, over the scan's own range
    dc, da, bound = check._flat_over(prepare(_narrow_ct(), preset="ct-bone", res=8, warn=lambda w: None).tf,
                                     1000.0, float(np.float32(1000.31)))
    assert dc == pytest.approx(0.31 * (1 - 0.552941) / (3071 - 641.385), rel=1e-3)
    assert da == pytest.approx(0.31 * (0.715686 - 0.705882) / (3071 - 641.385), rel=1e-3)
    a = 0.715686 - (1000 - 641.385) * (0.715686 - 0.705882) / (3071 - 641.385)  # ct-bone's opacity at 1000
    assert bound == pytest.approx(dc + da / ((1 - a) * -np.log1p(-a)), rel=1e-2)
    monkeypatch.setattr(check, "FLAT_WARNING", False)
    said = []
    prepare(_narrow_ct(), preset="ct-bone", res=8, warn=said.append)
    assert said == []


def test_the_flat_bound_at_its_edges():
    """Hard inputs for _flat_over: a constant TF (opacity 0.5, grey) over [0, 1]: dc = da = 0, bound 0 (flat); a
    TF with opacity 0 somewhere in the range (sigma_min 0: infinite bound) or 1 (sigma infinite): None (the
    empty and opaque warnings' cases); a blue channel from 0 to 1/255 over the range: the bound 1/255, not under
    the step: None (to 1/512: flat, dc 1/512); a window holding the whole range: flat; a window's edge inside the
    range: its jump counts: None."""
    from rcq.optics import transfer

    lin = lambda rows: transfer.LinearTF(np.array(rows, np.float64))  # noqa: E731
    assert check._flat_over(lin([[0, .5, .5, .5, .5], [1, .5, .5, .5, .5]]), 0.0, 1.0) == (0.0, 0.0, 0.0)
    assert check._flat_over(lin([[0, .5, .5, .5, 0], [1, .5, .5, .5, .5]]), 0.0, 1.0) is None
    assert check._flat_over(lin([[0, .5, .5, .5, .5], [1, .5, .5, .5, 1]]), 0.0, 1.0) is None
    assert check._flat_over(lin([[0, .5, .5, 0, .5], [1, .5, .5, 1 / 255, .5]]), 0.0, 1.0) is None  # dc 1/255 exactly
    assert check._flat_over(lin([[0, .5, .5, .5, .5], [1, .5, .5, .5 + 1 / 512, .5]]), 0.0, 1.0)[0] \
        == pytest.approx(1 / 512)
    w = transfer.WindowTF(lo=-1.0, hi=2.0, alpha=0.5, color=(1.0, 1.0, 1.0), outside_color=(0.0, 0.0, 0.0))
    assert check._flat_over(w, 0.0, 1.0) == (0.0, 0.0, 0.0)
    assert check._flat_over(w, 0.0, 3.0) is None  # beyond hi: transparent, black


def test_no_flat_warning_on_the_bundled_scenes_the_mni_scan_or_the_presets_on_their_data(monkeypatch):
    """The new warning must not fire where the TF shows the data: the bundled scenes (scene_warnings the same
    with the switch on and off), the MNI template under every preset for MR and auto, and a CT phantom in HU
    (tests/scan/test_scan_cli.py's) under every CT preset and auto."""
    import rcq.scenes
    from rcq.io.scene import load_scene
    from rcq.scan import presets
    from rcq.scan.render import prepare
    from tests.scan.test_readers import MNI
    from tests.scan.test_scan_cli import _ct_phantom

    for name in rcq.scenes.names():
        try:
            scene = load_scene(rcq.scenes.path(name), res="8")
        except Exception as exc:  # noqa: BLE001 - a scene needing a file absent here is not this check's
            print(f"{name}: skipped ({exc})")
            continue
        said = {}
        for on in (True, False):
            monkeypatch.setattr(check, "FLAT_WARNING", on)
            said[on] = check.scene_warnings(scene)
        assert said[True] == said[False], name
    monkeypatch.setattr(check, "FLAT_WARNING", True)
    scans = [("ct", _ct_phantom())] + ([("mr", MNI)] if MNI else [])
    for kind, scan in scans:
        for name in presets.names():
            if name != "auto" and not name.startswith(kind):
                continue
            said = []
            prepare(scan, preset=name, res=8, warn=said.append)
            assert not any("nearly constant" in w for w in said), (kind, name, said)


#: review282's `rcq study s/sphere_study.xml -o st2 --quick --res 24`: post alone (the TF's shading refuses the
#: others), its RMSE over the medium at f = 0.5 ... 8 (all within 0.25 LSB = 9.8e-4) and the first pass's seconds
STUDY_RATES = [0.5, 1, 2, 4, 8]
STUDY_RMSE = {"post": [4.3403e-4, 1.2404e-4, 2.6367e-5, 7.0037e-6, 1.8013e-6]}
STUDY_SECONDS = {"post": [0.1341, 0.1345, 0.1001, 0.0879, 0.0960]}
#: alternated repeats: f = 4 the least median (0.092), its quartiles 0.084 to 0.112; f = 0.5, 1 and 2 overlap
#: them (q1 0.088 to 0.090 <= 0.112), f = 8's too (q1 0.094)
STUDY_RETIMED = {0.5: [0.084, 0.090, 0.095, 0.110, 0.118], 1: [0.086, 0.089, 0.096, 0.112, 0.119],
                 2: [0.085, 0.088, 0.096, 0.116, 0.118], 4: [0.080, 0.084, 0.092, 0.112, 0.120],
                 8: [0.090, 0.094, 0.120, 0.122, 0.130]}


@pytest.mark.parametrize("lsb", [1.0, 0.25])
def test_the_study_re_times_every_passing_setting_and_names_the_fewest_samples_of_a_tie(lsb, monkeypatch):
    """`rcq study sphere_study.xml --quick --res 24` answered post f = 4 "tied within noise" with f = 2 and 8 for
    both thresholds, while f = 0.5 passed both (RMSE 4.3e-4, 0.11 LSB) and was never re-timed: only the three
    quickest of the first pass were (that pass, each setting's repeats back to back: 0.134 s for f = 0.5 against
    0.088 s for f = 4). Now every passing setting is re-timed (all five here), and of those tied with the
    quickest re-timed (f = 4: quartiles 0.084 to 0.112 s; f = 0.5's q1 0.090 under 0.112) the fewest samples is
    named, f = 0.5, its count said ("5 of the 5 settings passing re-timed"). Before (both switches off): f = 4,
    from the three re-timed (f = 4, 8, 2 by the first pass)."""
    from rcq.analysis import study

    asked = []

    def retime(cands):
        asked.append(list(cands))
        return [STUDY_RETIMED[f] for _, f in cands]

    best = study.fastest_within(STUDY_RATES, STUDY_RMSE, STUDY_SECONDS, lsb / 255.0, retime)
    assert asked == [[("post", 4), ("post", 8), ("post", 2), ("post", 0.5), ("post", 1)]]  # by the first pass
    assert (best["order"], best["f"]) == ("post", 0.5)
    assert best["seconds"] == pytest.approx(0.095) and best["quickest"] == "post, f = 4"
    assert (best["retimed_count"], best["passing_count"]) == (5, 5)
    assert sorted(best["tied"]) == ["post, f = 1", "post, f = 2", "post, f = 4", "post, f = 8"]
    assert best["tied"][0] == "post, f = 4"  # (the others tied by their medians, the quickest first)
    said = study.best_said(best)
    assert said.startswith("tied within noise: post, f = 0.5: 0.095 s a frame") and \
        "the fewest samples per voxel named; 5 of the 5 settings passing re-timed in turn" in said, said
    assert study.candidates(STUDY_RATES, STUDY_RMSE, STUDY_SECONDS, lsb / 255.0) == asked[0]
    monkeypatch.setattr(study, "RETIME_ALL", False)
    monkeypatch.setattr(study, "FEWEST_TIED", False)
    asked.clear()
    before = study.fastest_within(STUDY_RATES, STUDY_RMSE, STUDY_SECONDS, lsb / 255.0, retime)
    assert asked == [[("post", 4), ("post", 8), ("post", 2)]] and before["f"] == 4


def test_a_setting_of_fewer_samples_beyond_the_noise_is_not_named():
    """Hard input: f = 0.5 re-timed clearly slower (quartiles 0.20 to 0.22 s, above f = 4's q3 0.112): not tied,
    so the quickest, f = 4, is named with the others it ties with (1, 2 and 8), the fewest samples among them
    being f = 1: f = 1 named. And with no tie at all (every other setting's q1 above f = 4's q3): f = 4, said
    "re-timed in turn" with its count."""
    from rcq.analysis import study

    times = {**STUDY_RETIMED, 0.5: [0.19, 0.20, 0.21, 0.22, 0.23]}
    best = study.fastest_within(STUDY_RATES, STUDY_RMSE, STUDY_SECONDS, 1 / 255.0,
                                lambda cands: [times[f] for _, f in cands])
    assert best["f"] == 1 and "post, f = 0.5" not in best["tied"] and best["quickest"] == "post, f = 4"
    apart = {f: [t + 0.1 for t in v] for f, v in STUDY_RETIMED.items() if f != 4}
    apart[4] = STUDY_RETIMED[4]
    best = study.fastest_within(STUDY_RATES, STUDY_RMSE, STUDY_SECONDS, 1 / 255.0,
                                lambda cands: [apart[f] for _, f in cands])
    assert best["f"] == 4 and best["tied"] == [] and "quickest" not in best
    assert study.best_said(best).endswith(", 5 of the 5 settings passing re-timed in turn")


# slow tier (session 34): the default run keeps every passing setting re-timed, its count (retimed_count,
# passing_count) and the claim's words "N of the N settings passing re-timed in turn" in
# tests/test_review292.py::test_the_study_re_times_every_passing_setting_and_names_the_fewest_samples_of_a_tie and
# ::test_a_setting_of_fewer_samples_beyond_the_noise_is_not_named (study.fastest_within and best_said, which the
# samples section calls)
@pytest.mark.slow
def test_the_study_page_and_json_say_how_many_were_re_timed(tmp_path, monkeypatch):
    """The study's samples section on demo.xml at 24 px (its own renders; the re-timing injected: each passing
    setting's alternated times its f in ms, so that none ties and the fewest samples passing is the quickest):
    fastest_within_lsb gives retimed_count = passing_count = the settings whose RMSE over the medium passes, and
    the claims say "N of the N settings passing re-timed in turn"."""
    from rcq.analysis import study as st
    from rcq.scenes import path as scene_path

    monkeypatch.setattr(st.Study, "strip", lambda self, name, images, titles, **k: name)
    monkeypatch.setattr(st.Study, "_retime", lambda self, cands: {c: [c[1] * 1e-3 * (1 + k / 100) for k in range(5)]
                                                                   for c in cands})
    s = st.Study(str(tmp_path / "s"), True, progress=lambda *a, **k: None, scene=scene_path("demo.xml"), res=24)
    s.samples()
    nums = s.results["sections"]["samples"]["numbers"]
    claims = " ".join(str(c) for c in s.results["claims"])
    for t, best in nums["fastest_within_lsb"].items():
        passing = sum(e <= float(t) / 255.0 for v in nums["rmse_medium"].values() for e in v)
        if best is None or passing < 2:
            continue
        assert best["retimed_count"] == best["passing_count"] == passing, (t, best)
        assert best["f"] == min(f for o, v in nums["rmse_medium"].items() for f, e in zip(nums["rates"], v,
                                                                                       strict=True)
                                if e <= float(t) / 255.0)
        assert f"{passing} of the {passing} settings passing re-timed in turn" in claims, claims


def _no_nilearn(monkeypatch):
    """nilearn as absent: importlib.util.find_spec answers None for it (what rcq.scenes.generate.mni_path asks)."""
    import importlib.util

    find = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, package=None: None if name.split(".")[0] == "nilearn" else find(name, package))


#: README's install command for the MNI scan (its set-up section)
NILEARN_PIP = "pip install --no-deps nilearn==0.14.1"


def test_without_nilearn_rcq_scenes_and_the_render_of_mni_name_the_install(tmp_path, monkeypatch, capsys):
    """`rcq scenes -o DIR` without nilearn wrote and listed mni.xml as the others, and `rcq render DIR/mni.xml`
    said only "volume file '.../mni.vol' does not exist". Now the list says mni is not renderable here and why
    (README's pip command), and so does the render's error, with the `rcq scenes` to run after; with nilearn a
    missing bundled grid says `rcq scenes -o DIR makes it`. README gives that command (the twin: its text)."""
    import os

    from rcq import cli

    with open(os.path.join(os.path.dirname(__file__), "..", "README.md"), encoding="utf-8") as fh:
        assert NILEARN_PIP in fh.read()
    _no_nilearn(monkeypatch)
    folder = str(tmp_path / "sc")
    assert cli.main(["scenes", "-o", folder]) == 0
    out = capsys.readouterr().out
    assert os.path.isfile(os.path.join(folder, "mni.xml")) and not os.path.exists(os.path.join(folder, "data",
                                                                                              "mni.vol"))
    assert f"mni (not renderable here: the MNI152 volume ships inside the nilearn wheel: {NILEARN_PIP})" in out, out
    assert "demo, fog" in out  # the others listed bare
    rc = cli.main(["render", os.path.join(folder, "mni.xml"), "-o", str(tmp_path / "m.png")])
    err = capsys.readouterr().err
    assert rc == 2 and "mni.vol' does not exist: it is the bundled grid 'mni', which rcq scenes could not make" \
        in err and NILEARN_PIP in err and f"then rcq scenes -o {folder}" in err, err
    monkeypatch.undo()  # nilearn back: the missing grid is one rcq scenes makes
    from rcq.scenes import missing_grid_hint

    hint = missing_grid_hint(os.path.join(folder, "data", "mni.vol"))
    assert hint == f"it is the bundled grid 'mni': rcq scenes -o {folder} makes it"
    assert missing_grid_hint(str(tmp_path / "data" / "mine.vol")) is None  # not a bundled grid's name
    assert missing_grid_hint(str(tmp_path / "mni.vol")) is None  # not in a scenes folder's data/


def test_readme_says_what_rcq_is_and_how_the_study_judges():
    """README's examples run `.venv/bin/rcq`, which a pip user lacks: it now says once, before them, that rcq is
    `.venv/bin/rcq` in a clone and plain `rcq` after pip install. It said the study judges over the shape's
    silhouette, where since review279 it judges over the pixels where the reference's opacity is above 0."""
    import os
    import re

    with open(os.path.join(os.path.dirname(__file__), "..", "README.md"), encoding="utf-8") as fh:
        text = fh.read()
    use = text.index("## Use")
    first = text.index("\n    .venv/bin/rcq", use)  # the first example (a code line)
    said = " ".join(text[use:first].split())
    assert "plain `rcq`" in said and "after `pip install" in said, said
    study = " ".join(text[text.index("### The study of your own scene"):].split("\n## ")[0].split())
    assert "where the reference's opacity (1 - T, raycast's opacity AOV) is above 0" in study
    assert not re.search(r"pixels the medium covers \(the shape's silhouette", study)
