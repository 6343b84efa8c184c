"""review279: fixes from review278's reading of review275's merged code: the "TF written for other units"
warning on reasonable TFs, fit's best step and the study's mask. Each test says what the user did, what went
wrong and the numbers before and after."""

import numpy as np
import pytest

from rcq.optics import transfer
from rcq.scan import check


def _ct(seed=1, n=32):
    """review278's CT-like uint16 grid: air 0 to 3 (40 %), tissue 1000 to 1090 (55 %), bone 1500 to 4000 (5 %),
    shuffled."""
    rng = np.random.default_rng(seed)
    size = n ** 3
    air, tissue = int(0.4 * size), int(0.55 * size)
    v = np.concatenate([rng.integers(0, 4, air), rng.integers(1000, 1091, tissue),
                        rng.integers(1500, 4001, size - air - tissue)])
    rng.shuffle(v)
    return v.astype(np.uint16).reshape(n, n, n)


#: review278's TFs, each reasonable for the CT's units: (name, points)
REASONABLE = [
    ("a ramp [1000, 1002] then flat 0.05 to 1100", [[1000, 1, 1, 1, 0], [1002, 1, 1, 1, .05], [1100, 1, 1, 1, .05]]),
    ("a sharp threshold [1000, 1001]", [[1000, 1, 1, 1, 0], [1001, 1, 1, 1, .05], [1100, 1, 1, 1, .05]]),
    ("a constant opacity 0.05 with a colour ramp", [[990, 0, 0, 1, .05], [1100, 1, 0, 0, .05]]),
]


@pytest.mark.parametrize("name,points", REASONABLE, ids=[r[0] for r in REASONABLE])
def test_reasonable_tfs_on_ct_units_do_not_warn_of_other_units(name, points, monkeypatch):
    """A user's TFs written for a CT's units warned "the TF may be written for other units" with review275's
    switch on (none with it off): the ramp [1000, 1002] ("only 0.6% of the voxels lie where the TF's opacity
    changes, and 5% beyond"), the sharp threshold ("no voxel lies": no integer lies strictly inside a one-unit
    span, yet the cells between its sides interpolate through it), the constant opacity ("nowhere, and 45%
    beyond": beyond its points it holds the opacity it has between them). Now the warning needs a span where the
    opacity changes and the end values over the bulk (>= half the voxels, more than the cells reaching a span):
    5 % (the bone) is not the bulk, and a constant opacity has no span. Same answer with the switch off."""
    d = _ct()
    tf = transfer.LinearTF(np.array(points, np.float64))
    for on in (True, False):
        monkeypatch.setattr(check, "VARYING_SHARE", on)
        assert check.tf_warnings(d, tf) == [], (name, on)


def test_a_sharp_threshold_with_the_bulk_beyond_warns_and_counts_the_cells():
    """Hard input: integer data in two slabs, 0 below and 1000 above (the range [0, 1000]: the TF spans 0.1 % of
    it, opaque beyond its last point, so the check's gate passes), a sharp threshold [0, 1] ending at opacity
    0.5. No voxel lies strictly inside [0, 1]; the cells meeting it (inclusive bounds) are those with a corner
    at 0. Upper slab z >= 4 of 8: 50 % beyond, the cells of layers z0 = 0..3 of 7 meet it (4/7 = 57 % > 50 %):
    no warning (the interpolant passes the ramp over more of the grid than the end value holds). Upper slab
    z >= 2: 75 % beyond, cells 2/7 = 29 %: it warns, giving both shares."""
    d = np.zeros((8, 6, 6), np.uint16)
    d[4:] = 1000
    tf = transfer.LinearTF(np.array([[0, 1, 1, 1, 0], [1, 1, 1, 1, .5]], np.float64))
    assert check._cells_straddling(d, [(0.0, 1.0)]) == pytest.approx(4 / 7)
    assert check.tf_warnings(d, tf) == []
    d2 = np.zeros((8, 6, 6), np.uint16)
    d2[2:] = 1000
    assert check._cells_straddling(d2, [(0.0, 1.0)]) == pytest.approx(2 / 7)
    said = check.tf_warnings(d2, tf)
    assert len(said) == 1 and "no voxel lies where the TF's opacity changes ([0, 1]), values interpolated " \
        "between voxels reach it in 29% of the cells, and 75% beyond its points" in said[0], said


def test_the_bundled_scenes_warn_as_with_the_switch_off(monkeypatch):
    """review275's switch must add warnings only for TFs written for other units: the bundled scenes (each TF
    written for its data) give the same warnings with it on as off."""
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    for name in ("demo", "absorb", "fog", "iso", "layers", "selfocc", "scatter", "mni"):
        try:
            scene = load_scene(scene_path(f"{name}.xml"), res="8")
        except Exception as exc:  # noqa: BLE001 - a scene needing a file absent here is not this check's
            pytest.skip(f"{name}: {exc}")
        said = {}
        for on in (True, False):
            monkeypatch.setattr(check, "VARYING_SHARE", on)
            said[on] = check.scene_warnings(scene)
        assert said[True] == said[False], name


def _true_loss(points, target, res=16):
    """The loss of a TF's render at 64 spp, the mean of seeds 100 to 102 (review278's measure): a fit's own
    1 spp losses are one noisy sample each."""
    import mitsuba as mi

    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    scene = load_scene(scene_path("demo.xml"), res=str(res))
    scene.integrator().set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in points))
    return float(np.mean([np.mean((np.array(mi.render(scene, spp=64, seed=100 + k), dtype=np.float64)[..., :3]
                                   - target) ** 2) for k in range(3)]))


def test_fit_keeps_an_earlier_step_only_where_it_renders_better_at_the_same_seed(monkeypatch):
    """``rcq fit`` of demo (res 16, spp 1, 30 iterations at lr 0.02, a flat start) against its 64 spp render wrote
    step 28's TF: its loop loss 1.0e-3 was the least of 30 one-seed samples (biased low), compared with the last
    step's 1.4e-3 at another seed (the final images'); at 64 spp (seeds 100-102) step 28's TF has loss 3.85e-4,
    the last step's 3.48e-4 (10 % better). Now the candidate is rendered again at the final images' seed and
    spp and kept only where its loss there is lower: here the last step's TF is kept. The premise is checked
    with the switch off (step 28 kept, worse at 64 spp); review275's revert (a start 40 times better than the
    last step) is test_review275's."""
    import mitsuba as mi

    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    target = np.array(mi.render(load_scene(scene_path("demo.xml"), res="16"), spp=64), dtype=np.float32)[..., :3]
    # (the case as review278 measured it: the fit at termination 1e-3, which since review302 a fit takes only where
    # the scene gives it; at 0 its trajectory differs and step 28's TF is 4.3 %, not 10 %, worse at 64 spp)
    monkeypatch.setattr(fit, "UNCUT_FIT", False)
    # (session 37: the last step's TF read where the fit's keep_best begins, the scene then holding the last step's
    # values, in place of a third fit without keep_best along the same trajectory (a third of the fits' time, 5.5 s
    # cold in all); both fits' last TFs asserted the same to rounding: keep_best changes no step)
    last, real_keep_best = {}, fit._keep_best

    def spy(res, best, params, keys, targets, scene, *a):
        last[on] = np.array(scene.integrator().options.tf.points)
        return real_keep_best(res, best, params, keys, targets, scene, *a)

    monkeypatch.setattr(fit, "_keep_best", spy)
    kept = {}
    for on in (False, True):
        monkeypatch.setattr(fit, "SAME_SEED_BEST", on)
        scene = load_scene(scene_path("demo.xml"), res="16")
        fit.set_flat_tf(scene)
        res, pts = fit.fit_tf(scene, [target], iterations=30, lr=0.02, spp=1, flip_every=0, keep_best=True)
        kept[on] = (res.best, res.last_loss, pts)
    # (to float32 rounding: the gradients' sums take the order the threads reach them, measured 6e-8 apart once)
    np.testing.assert_allclose(last[False], last[True], rtol=0, atol=1e-6)
    last_true = _true_loss(last[True], target)
    (step_off, _), _, pts_off = kept[False]
    assert step_off < 30 and _true_loss(pts_off, target) > 1.05 * last_true, kept[False]  # the premise
    (step_on, loss_on), last_on, pts_on = kept[True]
    assert loss_on <= last_on
    assert _true_loss(pts_on, target) <= 1.01 * last_true, (kept[True], last_true)


# slow tier (session 34): two samples sections of demo (13 s cold); the default run keeps the study judging the pixels
# where the reference's opacity is above 0 (16 of a silhouette's 64) in
# tests/test_review275.py::test_the_scene_study_judges_the_settings_over_the_medium_pixels
@pytest.mark.slow
def test_the_study_judges_the_pixels_the_medium_shows_not_its_boxs_silhouette(tmp_path, monkeypatch):
    """``rcq study scenes/demo.xml --quick`` judged its settings over the medium shape's silhouette, for demo's
    cube the grid's box, mostly transparent: 2131 of 2304 pixels at 48 px where 571 show anything, so each
    setting's RMSE was diluted by sqrt(2131 / 571) = 1.9 (post f = 0.5: 0.32 LSB, 0.61 over the 571; pre
    1.05 against 2.06: review278 measured 0.64 against 1.28 at one spp). Now the
    pixels judged are the silhouette's where the reference's opacity (1 - T) is above 0, said on the page and
    in ``medium_pixels["by"]``. The twin: the pixels whose reference colour differs from the sky's (the
    median of those outside the silhouette) by over 1/255 lie in the mask, which holds few more (opacity under
    1/255 changes a pixel under an LSB) and far fewer than the silhouette. With the switch off: the silhouette
    (the premise), every setting's judged RMSE lower. The best's RMSEs are named apart (rmse_medium,
    rmse_frame), its key ``fastest_within_lsb`` (``rmse`` there was the medium's, the section's the frame's)."""
    import mitsuba as mi

    from rcq.analysis import study as st
    from rcq.analysis.compare import medium_pixels
    from rcq.io import images as io
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    monkeypatch.setattr(st.Study, "strip", lambda self, name, images, titles, **k: name)
    nums = {}
    for on in (False, True):
        monkeypatch.setattr(st, "MEDIUM_SEEN", on)
        s = st.Study(str(tmp_path / f"s{on}"), True, progress=lambda *a, **k: None, scene=scene_path("demo.xml"),
                     res=24)
        s.samples()
        nums[on] = s.results["sections"]["samples"]["numbers"]
        text = s.results["sections"]["samples"]["text"]
        assert ("where the reference's opacity 1 - T is above 0" in text) == on, text
    scene = load_scene(scene_path("demo.xml"), res="24")
    sil = medium_pixels(scene)
    assert nums[False]["medium_pixels"] == {"pixels": int(sil.sum()), "of": 576, "by": "silhouette"}
    assert sil.sum() > 0.8 * 576  # the premise: the box covers most of the frame
    got = nums[True]["medium_pixels"]
    assert got["by"] == "opacity" and got["of"] == 576
    integ = mi.load_dict({"type": "raycast"})
    integ.renderer.options = scene.integrator().renderer.options.with_(**st.STUDY_BASE, **st.REFERENCE)
    ref = io.colour(np.array(mi.render(scene, integrator=integ, seed=0))).astype(np.float64)
    sky = np.median(ref[~sil], axis=0)
    differs = np.abs(ref - sky).max(axis=2) > 1 / 255
    assert differs.sum() <= got["pixels"] <= 1.15 * differs.sum() < 0.5 * sil.sum(), (got, differs.sum())
    for order in nums[True]["orders"]:
        assert np.all(np.array(nums[True]["rmse_medium"][order]) > np.array(nums[False]["rmse_medium"][order]))
        assert nums[True]["rmse"][order] == nums[False]["rmse"][order]  # the frame's, the same renders
    for best in nums[True]["fastest_within_lsb"].values():
        assert best is None or ("rmse" not in best and {"rmse_medium", "rmse_frame"} <= set(best)), best
