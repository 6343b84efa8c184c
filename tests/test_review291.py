"""review291: rcq compare's wrong verdicts on a user's scenes (review282's findings 1, 2, 6, 7).

1. An absorbing cube of fog over a floor and a wall FAILED (volpath at max_depth=-1 added the light between the
   surfaces, which raycast's direct lighting leaves out): volpath takes max_depth=2 wherever raycast draws a surface.
2. --quick's false FAILs: Welch's plug-in degrees of freedom too many in the far tail (at most the dominant
   side's now), and the verdict's four tests each at alpha (up to 4 alpha in all; each at alpha / 4 now).
3. ``rcq compare -o DIR`` replaced a user's own compare.csv: refused, as study refuses another run's files.
4. A per-pixel test that could not have failed (a loose floor) passed without a word: a NOTE now.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from rcq.errors import OptionError

_FLOORWALL = """<scene version="3.0.0">
  <integrator type="raycast"/>
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="1.0, 0.8, 0.6"/></emitter>
  {surfaces}
  <emitter type="directional"><vector name="direction" value="-0.3, -1, -0.5"/>
    <rgb name="irradiance" value="2, 2, 2"/></emitter>
  <shape type="cube"><bsdf type="null"/>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="0.0"/><float name="scale" value="4.0"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/>
        <boolean name="accel" value="false"/>
        <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform></volume></medium>
  </shape>
</scene>
"""
_SURFACES = """<shape type="rectangle"><transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/>
    <translate y="-1.3"/></transform><bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf></shape>
  <shape type="rectangle"><transform name="to_world"><scale value="3"/><translate z="-1.5"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.5, 0.8"/></bsdf></shape>"""


def _blob(n: int = 16) -> np.ndarray:
    """review282's blob (two gaussians, peak 1) on an n^3 grid."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    b = np.exp(-((x - 0.2) ** 2 + (y + 0.1) ** 2 + z ** 2) / 0.3) \
        + 0.5 * np.exp(-((x + 0.5) ** 2 + (y - 0.4) ** 2 + (z - 0.3) ** 2) / 0.08)
    return (b / b.max()).astype("<f4")


def _floorwall(tmp_path, surfaces: bool = True) -> str:
    a = _blob()
    with open(tmp_path / "blob.vol", "wb") as f:  # Mitsuba's .vol: float32, x fastest (here symmetric enough)
        f.write(b"VOL" + bytes([3]) + struct.pack("<iiiii", 1, *a.shape, 1) + struct.pack("<6f", -1, -1, -1, 1, 1, 1))
        f.write(a.tobytes())
    path = tmp_path / ("floorwall.xml" if surfaces else "cube.xml")
    path.write_text(_FLOORWALL.format(surfaces=_SURFACES if surfaces else ""))
    return str(path)


def test_absorbing_cube_over_a_floor_and_a_wall_passes_at_max_depth_2(tmp_path, monkeypatch):
    """review282: ``rcq compare floorwall_cube2.xml --quick --res 32`` (an absorbing cube of fog over a floor and a
    wall, under a sky and a sun) FAILED, p(image mean) 5e-8, max|t| 22.75: volpath ran at max_depth=-1 (albedo 0),
    its floor lit by the wall too, where raycast's surfaces="lit" takes Mitsuba's ``direct`` (one emitter and one
    BSDF sample at the first surface). In Mitsuba's volpath a camera ray's surface at depth 0 samples an emitter
    where depth + 1 < max_depth and its BSDF ray (depth 1) counts the emitter it meets; the next surface's emitter
    sample needs 2 < max_depth: max_depth=2 is ``direct``. By hand (review282, 512 / 2048 spp) raycast against
    volpath max_depth=2: the wall 0.4046 / 0.4044, the floor 0.4734 / 0.4739. Now PASS at 16x16 (res 32, after:
    p(image mean) 0.994, max|t| 5.01); the code before (drawn_surface False: max_depth -1) FAILS here. (Session
    34: at --res 8, was 16, for the default run's time: PASS at p(image mean) 0.79, max|t| 3.99; the code before
    FAILS at p(sum t^2) 9e-107, p(regions) 7e-17.)"""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the agreements are checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    from rcq.analysis import compare

    path = _floorwall(tmp_path)
    r = compare.run_compare(path, str(tmp_path / "out"), res=8, quick=True, progress=lambda s: None)
    assert r["volpath_max_depth"] == 2
    assert r["agreement"]["passed"], r["agreement"]
    with pytest.MonkeyPatch.context() as mp:  # the code before: max_depth -1 at albedo 0
        mp.setattr(compare, "drawn_surface", lambda *a: False)
        before = compare.run_compare(path, str(tmp_path / "before"), res=8, quick=True, progress=lambda s: None)
    assert before["volpath_max_depth"] == -1
    assert not before["agreement"]["passed"], before["agreement"]


def test_max_depth_stays_unlimited_for_media_alone(tmp_path):
    """The same cube without the floor and the wall (media alone, albedo 0): any depth gives the same image; the
    agreement's line and the render key keep max_depth=-1 (tests/test_review125.py reads it). With the surfaces,
    drawn by raycast's surfaces="lit": 2; with surfaces="none" (not drawn, their pixels left out): -1."""
    import mitsuba as mi

    from rcq.analysis.compare import drawn_surface

    assert not drawn_surface(mi.load_file(_floorwall(tmp_path, surfaces=False)), True)
    scene = mi.load_file(_floorwall(tmp_path))
    assert drawn_surface(scene, True)
    assert not drawn_surface(scene, False)


def _null_groups(rng, groups: int, shape=(24, 24)):
    """Agreeing stacks: both sides normal about the same per-pixel means (volpath 6 batches, raycast 4, their
    spreads unequal as compare's are), floor 0."""
    mu = rng.uniform(0.2, 1.0, shape)
    for _ in range(groups):
        a = mu + 0.003 * rng.standard_normal((4, *shape))
        b = mu + 0.02 * rng.standard_normal((6, *shape))
        yield a, b


def test_side_by_side_pixel_reads_its_dominant_sides_degrees_of_freedom():
    """review282: ``rcq compare side.xml --quick`` (two absorbing spheres side by side, 48x48) FAILED every run
    (its seeds fixed) at p(pixel, Sidak) 0.00269, max|t| 12.85, in the pixel at row 26, col 29, whose raycast is
    right (16384 spp: 0.8063 against volpath's 0.8054). Its R batches, rendered as compare renders them (volpath
    seeds 10000-10005, 6 x 64 spp; raycast seeds 0-3, 4 x 32 at f = 16), are below: volpath's six read 55, 55,
    55, 55, 54, 55 of 64 samples unabsorbed (its variance estimate small by chance, near raycast's), and
    Satterthwaite's plug-in gave 7.99 degrees of freedom, a thin tail, where volpath's noise, dominant in truth,
    has 5. Before (DOMINANT_DOF False): p 1.29e-6, Sidak over the 2088 values 0.00269 (the user's FAIL, to 3
    digits). Now the larger estimate's side's B - 1 = 5: p 5.09e-5, Sidak 0.101."""
    from rcq.analysis import stats

    rc = np.array([0.79984504, 0.80732679, 0.80595702, 0.80019122])
    vp = np.array([0.85937494, 0.85937494, 0.85937494, 0.85937494, 0.84374994, 0.859375])
    floor = 1.0 / 384  # the sample bound 1 (the sky's R) over 6 x 64 samples

    def sidak(switch):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(stats, "DOMINANT_DOF", switch)
            t, dof, _, _ = stats.welch_t(rc, vp, floor)
            dof = stats.pixel_dof(rc, vp, dof)
        return float(dof), stats._sidak(float(2.0 * stats._t_sf(abs(t), dof)), 2088)

    dof_before, p_before = sidak(False)
    dof_now, p_now = sidak(True)
    assert dof_before == pytest.approx(7.987, abs=1e-3) and p_before == pytest.approx(0.00269, abs=5e-6)
    assert dof_now == 5.0 and p_now == pytest.approx(0.1008, abs=1e-3)
    # raycast's side the larger: its 4 batches' 3
    wide = rc.mean() + 10 * (rc - rc.mean())
    t, dof, _, _ = stats.welch_t(wide, vp, floor)
    assert float(dof) > 3.0 and float(stats.pixel_dof(wide, vp, dof)) == 3.0


def test_the_verdict_holds_its_level():
    """review282: 2 FAILs in 29 --quick runs of correct scenes (side.xml above; small_grid.xml p(regions) 0.0053),
    where README said 0.3 % (one test's rate). On normal agreeing stacks (600 groups of 24x24, raycast 4 batches
    of sd 0.003, volpath 6 of sd 0.02, compare's counts and unlike spreads) the verdict before (Satterthwaite's
    plug-in, each of the four tests at alpha = 0.01) failed 21 to 30 of 600 (seeds 0-3: 3.5 % to 5 %; its per-
    pixel test alone 3 to 10 at 0.0025, its level 1.5 a group); now (DOMINANT_DOF, each test at alpha / 4:
    FAMILY_LEVEL) 3 to 7. Asserted: now at most 12 (2 %: the binomial's 99.9 % point of 600 x 1 % is 15), before
    at least 13. Each test's level in the verdict: alpha / 4.

    The stacks are drawn from seed 0 (now 4, before 21), not the suite's random seed (review300): 600 groups
    cannot tell the two rates apart on every draw. Over seeds 0-3 and 100-106 now was 2 to 7 (mean 4.7) and
    before 19 to 34 (mean 25); as binomials of 600 at those rates, now reaches 13 on 1.1e-3 of draws and before
    falls to 12 on 2.7e-3, so the random seed failed about 1 run in 250 (more than the whole suite's other tests
    together may; 2400 groups, threshold 48, would separate them but on 4e-9 of draws, at four times the test's time).
    The counts depend on NumPy's generator and the verdict's float64 arithmetic alone (no Dr.Jit kernel), so
    seed 0 gives them on every machine."""
    from rcq.analysis import stats

    groups = list(_null_groups(np.random.default_rng(0), 600))

    def fails(switch):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(stats, "DOMINANT_DOF", switch)
            mp.setattr(stats, "FAMILY_LEVEL", switch)
            out = 0
            for a, b in groups:
                v = stats.agreement(a, b, 0.01)[0]
                assert v.passed == (min(v.p_pixel, v.p_sumsq, v.p_region, v.p_mean) > stats.each_test_level(0.01))
                out += not v.passed
            return out, stats.each_test_level(0.01)

    (now, level_now), (before, level_before) = fails(True), fails(False)
    print("false FAILs of 600: now", now, "before", before)
    assert level_now == 0.0025 and level_before == 0.01
    assert now <= 12, now
    assert before >= 13, before


def test_a_wrong_raycast_still_fails(rng):
    """The family's level (each test at 0.0025) keeps true FAILs: a raycast 5 % dark in a quarter of the image, and
    one 1 % dark everywhere (a global bias, as env_samples=0 leaves the sky's scattered light out), on the same
    stacks, FAIL in each of 20 groups (the image mean and region tests, p far below 0.0025); measured on rendered
    scenes (benchmarks/review291_false_fail.py, --quick's counts): side.xml's raycast 5 % darker in the medium
    FAILS at p(image mean) 5.5e-7, p(regions) 1e-81; the pair scattering (albedo 0.8) with env_samples=0 at
    3.3e-13 and 0. Without DOMINANT_DOF and FAMILY_LEVEL these FAIL too (the change costs no power here)."""
    from rcq.analysis import stats

    for a, b in _null_groups(rng, 20):
        dark = a.copy()
        dark[:, :12, :12] *= 0.95
        assert not stats.agreement(dark, b, 0.01)[0].passed
        assert not stats.agreement(a * 0.99, b, 0.01)[0].passed


def test_compare_refuses_a_users_own_compare_csv(tmp_path):
    """review282: ``rcq compare scene.xml -o DIR`` replaced the user's own DIR/compare.csv without a word. Now
    refused before any render, naming the file, as ``rcq study`` refuses another run's results.json (the same
    function, rcq.io.images.refuse_others_files); an earlier compare's own output (its compare.json) is replaced
    as before."""
    from rcq.analysis import compare, study
    from rcq.io import images

    out = tmp_path / "mine"
    out.mkdir()
    (out / "compare.csv").write_text("my,own,table\n1,2,3\n")
    with pytest.raises(OptionError, match=r"compare\.csv of another run, not compare's own"):
        compare.run_compare(_floorwall(tmp_path), str(out), res=8, quick=True, progress=lambda s: None)
    assert (out / "compare.csv").read_text() == "my,own,table\n1,2,3\n"
    # an earlier compare's files: its own
    own = tmp_path / "own"
    own.mkdir()
    (own / "compare.json").write_text(json.dumps({"agreement": {}, "volpath_max_depth": -1}))
    (own / "compare.csv").write_text(",".join(compare.CSV_COLUMNS) + "\n")
    (own / "t_image.png").write_bytes(b"")
    assert compare.compare_output(str(own))
    (own / "compare.json").write_text(json.dumps({"my": "json"}))  # not compare's
    assert not compare.compare_output(str(own))
    (own / "compare.json").unlink()  # images without compare.json: nobody's known
    assert not compare.compare_output(str(own))
    (own / "t_image.png").unlink()
    assert compare.compare_output(str(own))  # compare's csv header alone
    assert compare.compare_output(str(tmp_path / "absent"))
    # study's refusal goes through the same function
    calls = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(images, "refuse_others_files", lambda *a, **k: calls.append(a[1]))
        site = tmp_path / "site"
        site.mkdir()
        study._claim_folder(str(site), str(site / ".sections"))
    assert calls == ["study"]
    (site / "results.json").write_text("{}")
    with pytest.raises(OptionError, match=r"results\.json of another run"):
        study._claim_folder(str(site), str(site / ".sections"))


def test_a_powerless_per_pixel_test_is_said():
    """review282: a bright envmap patch made the sample bound's floor dominate every pixel's standard error:
    max|t| 1.01 over 2304 pixels, p(sum t^2) = 1, PASS without a word. floor_power says so (compare prints a NOTE,
    measured on that scene at 32x32: the floor 100 % of se^2, a pixel fails only above a 152 % bias, the image
    mean sees 0.21 %). Hard inputs: every pixel's two sides alternate +-s about the same mean (their t exactly 0
    where s is the same: sum t^2 = 0, p 1), the floor f = 10 s (f^2 100 times the estimated variance: share
    100/102 > 1/2); without the floor (f = 0) the same stacks give p(sum t^2) 1 too but no note (share 0), and
    a floor of s / 10 no note either (share 0.005)."""
    from rcq.analysis import stats

    s = 0.01
    base = np.full((16, 16), 0.5)
    a = np.stack([base + s, base - s, base + s, base - s])
    b = np.stack([base + s, base - s] * 3)
    v, _ = stats.agreement(a, b, 0.01, floor=10 * s)
    assert v.passed and v.p_sumsq > stats.POWERLESS_SUMSQ_P
    power = stats.floor_power(a, b, 10 * s, v)
    assert power is not None
    # se^2 = s^2 4/3 / 4 + s^2 6/5 / 6 + 100 s^2: the share 100 / (100 + 1/3 + 1/5)
    assert power["floor_share"] == pytest.approx(100 / (100 + 1 / 3 + 1 / 5), rel=1e-9)
    assert power["pixel_bias"] > 10 * s / 0.5  # at least c f / mean, c > 1
    assert power["mean_bias"] < power["pixel_bias"] / 10
    v0, _ = stats.agreement(a, b, 0.01, floor=0.0)
    assert stats.floor_power(a, b, 0.0, v0) is None
    v1, _ = stats.agreement(a, b, 0.01, floor=s / 10)
    assert stats.floor_power(a, b, s / 10, v1) is None
