"""review306: a researcher's study of a CT phantom of their own (``rcq study phantom.nrrd --quick --preset tf.json
--background 5 -o D``), checked against their own float64 ray caster.

1. The bits section compared each fixed-point buffer against float with the scene's early termination on (0.001,
   the default): where a fixed-point ray's opacity crossed 0.999 a sample before or after the float one's, up to
   0.001 x the light behind (a background of 5: 1.3 LSB) was kept or dropped however many bits there were. Front to
   back answered "16 bits" (12: 1.036 LSB, 16: 0.818; the curve hardly falling); at termination 0 it answers
   "12 bits" (0.678, 0.032), as their caster (0.454, 0.028). Now the section renders front to back at
   termination 0, float and fixed point alike, and says so on the page (here 0.680 and 0.032 LSB).
5. The samples section judged pre against post at f = 64 alone, which it never approaches (its classification's
   bias): how many samples pre needs was not on the page. Now each order's RMSE against its own f = 64 and the
   fewest f within 1 LSB of it (own_convergence) stand beside it: pre f = 4 (0.60 LSB; 172 LSB from post's).
4. The interpolation section's claim quoted the whole frame's RMSE where the samples section judges over the
   medium's pixels: now the medium's, labelled, the frame's beside it.
"""

from __future__ import annotations

import os
import struct

import numpy as np
import pytest

from rcq.analysis import study as st

TF_POINTS = "-1000 0 0 0 0; -200 0 0 0 0; 0 0.8 0.4 0.3 0.05; 300 1 0.2 0.2 0.3; 1200 1 1 1 0.9"


def _phantom(folder, background=5.0):
    """The researcher's phantom (their mk.py): 40 x 32 x 24 voxels of 1 x 0.8 x 2 mm, HU: air -1000, an
    ellipsoid of soft tissue (40) in a thin bone shell (1200), a sharp-edged insert (300); the scene rcq study
    writes for it (scene/scan.xml: perspective camera on the anterior axis, a constant background)."""
    nx, ny, nz = 40, 32, 24
    sx, sy, sz = 1.0, 0.8, 2.0
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    X, Y, Z = (x + 0.5) * sx - nx * sx / 2, (y + 0.5) * sy - ny * sy / 2, (z + 0.5) * sz - nz * sz / 2
    vol = np.full((nz, ny, nx), -1000, np.float32)
    r = np.sqrt((X / 16) ** 2 + (Y / 11) ** 2 + (Z / 20) ** 2)
    vol[r < 1.0] = 40
    vol[(r >= 0.86) & (r < 1.0)] = 1200
    vol[(X > 4) & (np.abs(Y) < 5) & (np.abs(Z) < 12)] = 300
    vol[:, :, :2] = -1000
    with open(os.path.join(folder, "scan.vol"), "wb") as fh:
        fh.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<3i", nx, ny, nz) + struct.pack("<i", 1)
                 + struct.pack("<6f", 0, 0, 0, 1, 1, 1) + vol.tobytes())
    xml = f"""<scene version="3.0.0">
    <default name="res" value="48"/>
    <integrator type="raycast"><float name="samples_per_voxel" value="1"/><string name="tf" value="linear"/>
        <string name="tf_points" value="{TF_POINTS}"/><boolean name="opacity_aov" value="true"/></integrator>
    <sensor type="perspective"><float name="fov" value="30"/>
        <float name="near_clip" value="1.1"/><float name="far_clip" value="380"/>
        <transform name="to_world"><lookat origin="0, 110.558757, 0" target="0, 0, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="{background}, {background}, {background}"/></emitter>
    <shape type="cube"><bsdf type="null"/>
        <transform name="to_world"><matrix value="-20 0 0 0 0 -12.8 0 0 0 0 24 0 0 0 0 1"/></transform>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="scan.vol"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world"><matrix value="-40 0 0 20 0 -25.6 0 12.8 0 0 48 -24 0 0 0 1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>"""
    path = os.path.join(folder, "scan.xml")
    with open(path, "w") as fh:
        fh.write(xml)
    return path


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    return _phantom(str(tmp_path_factory.mktemp("phantom")))


def _bits(folder, scene):
    s = st.Study(folder, True, progress=lambda *a, **k: None, scene=scene, res=48)
    s.bits()
    return s


def test_bits_section_measures_the_buffer_not_the_termination(phantom, tmp_path, monkeypatch):
    """The phantom before a background of 5, 48 px, the study's quick bits (6, 8, 12, 16): front to back's fewest
    bits within 1 LSB of float is 12 (the researcher's float64 caster: 12 bits 0.454 LSB, 16 bits 0.028), and its
    maximum error falls with the bits as the report's section 3.2 has it: a b-bit buffer's rounding is of the order
    of 2^-b of full scale, so 4 bits more divide it by about 16; asserted: 16 bits' max at most a quarter of 12's
    (before: 0.818 against 1.036, 1.27x; now 0.032 against 0.678). Back to front (no termination) is as before.
    The page says the front-to-back renders are at termination 0, and results.json says it too."""
    from rcq.analysis import plots

    # (session 35: the section's charts not drawn, matplotlib 2.4 of the bits section's 3.8 s here, measured; what is
    # checked is its numbers and text)
    for name in ("error_vs_bits_plot", "image_strip", "rate_error_plot"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)
    from rcq.analysis import sweep

    # (session 35: each setting timed by one warm render, not sweep.more_warm's 3 or more: the errors, masks and
    # text are checked here, not the times)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    s = _bits(str(tmp_path / "study"), phantom)
    sec = s.results["sections"]["bits"]
    nums = sec["numbers"]
    ftb = nums["bits"]["front_to_back"]
    assert ftb["bits"] == [6, 8, 12, 16]
    mx = dict(zip(ftb["bits"], ftb["max"], strict=True))
    assert nums["max_within_1_lsb_from_bits"]["front_to_back"] == 12, mx
    assert mx[16] <= mx[12] / 4, mx
    assert mx[16] < 0.25, mx  # (before: 0.818: the cut's, up to 0.001 x 5 x 255 = 1.3 LSB)
    assert all(a > b for a, b in zip(ftb["max"], ftb["max"][1:], strict=False)), mx
    assert nums["termination"] == {"front_to_back": 0.0, "scene": pytest.approx(1e-3)}
    assert "without early termination (the scene's termination=0.001 off)" in sec["text"], sec["text"]
    b2f = nums["bits"]["back_to_front"]
    assert nums["max_within_1_lsb_from_bits"]["back_to_front"] == 12, b2f


@pytest.fixture(scope="module")
def samples_study(phantom, tmp_path_factory):
    """The phantom's samples and interpolation sections (quick: f = 0.5 to 8; pre at f = 1 and 4). (Session 37: as
    the bits section's above, each setting timed by one warm render and the figures empty files: the tests read
    the sections' numbers, text and claims.)"""
    from rcq.analysis import sweep
    from tests.conftest import no_figures

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sweep, "WARM_MIN", 1)
        mp.setattr(sweep, "WARM_SECONDS", 0.0)
        no_figures(mp)
        s = st.Study(str(tmp_path_factory.mktemp("study")), True, progress=lambda *a, **k: None, scene=phantom,
                     res=48)
        s.samples()
        s.interpolation()
    return s


def test_samples_section_says_each_orders_own_convergence(samples_study):
    """The researcher asked how many samples pre needs: judged against post at f = 64 it never passes (its
    classification's bias: over the medium 170 to 175 LSB at every f before this background of 5), so the page
    could not say. Now each order's RMSE against its own image at f = 64 (own_convergence) and the fewest f within
    1 LSB of it stand beside the error against post: pre within 1 LSB of its own limit by f = 8 (here f = 4, 0.60
    LSB; their float64 caster: converged by f = 8) while 170 LSB from post's; post's own limit is the reference
    itself, so its figures are the section's own; the page and the claim say it."""
    sec = samples_study.results["sections"]["samples"]
    nums = sec["numbers"]
    own = nums["own_convergence"]
    assert set(own) == set(nums["orders"]) == {"post", "pre", "preintegrated"}
    rates = nums["rates"]
    # pre: never within 1 LSB of post's f = 64 over the medium, but within 1 LSB of its own by f = 8
    assert min(nums["rmse_medium"]["pre"]) * 255 > 10, nums["rmse_medium"]["pre"]
    f = own["pre"]["f_within_lsb"]["1"]
    assert f is not None and f <= 8, own["pre"]
    k = rates.index(f)
    assert own["pre"]["rmse_lsb"][k] <= 1.0 and all(e > 1.0 for e in own["pre"]["rmse_lsb"][:k]), own["pre"]
    assert own["pre"]["rmse_lsb"][0] > 10 * own["pre"]["rmse_lsb"][-1], own["pre"]  # it converges, to its own
    # post's own limit is the reference: the same RMSEs as the section's (LSB = 1/255)
    assert own["post"]["rmse_lsb"] == pytest.approx([e * 255 for e in nums["rmse_medium"]["post"]], rel=1e-9)
    said = f"pre: f = {f:g} ({own['pre']['rmse_lsb'][k]:.3g} LSB; against the reference " \
           f"{nums['rmse_medium']['pre'][k] * 255:.3g} LSB)"
    assert said in sec["text"], sec["text"]
    claim, = [c for c in samples_study.results["claims"] if c["report"].startswith("each order's own convergence")]
    assert said in claim["measured"], claim


def test_interpolation_claim_quotes_the_medium_rmse(samples_study):
    """The interpolation section's claim quoted the whole frame's RMSE ("trilinear (RMSE 0.093 at f = 1)") where
    the samples section judges over the medium's pixels (there 0.158): now each row has rmse_medium, over the
    samples section's pixels, the best is chosen by it and the claim names it (and the frame's beside it; this
    phantom: goss at f = 4, 0.594 over the medium, 0.450 over the frame). The
    medium's pixels are fewer than the frame's and hold every error (the background's is 0 with a constant
    background seen unattenuated), so the medium's RMSE is the frame's times sqrt(frame / medium pixels)."""
    nums = samples_study.results["sections"]["interpolation"]["numbers"]
    assert nums["judged_over"] == "medium"
    med = samples_study.results["sections"]["samples"]["numbers"]["medium_pixels"]
    ratio = np.sqrt(med["of"] / med["pixels"])
    for r in nums["rows"]:
        assert r["rmse_medium"] > r["rmse"], r
        assert r["rmse_medium"] <= r["rmse"] * ratio * (1 + 1e-9), (r, ratio)
    best = min(nums["rows"], key=lambda r: (r["rmse_medium"], r["seconds"]))
    claim, = [c for c in samples_study.results["claims"] if c["report"].startswith("the interpolation of")]
    assert claim["measured"] == (f"{best['interpolation']} (RMSE over the medium's pixels {best['rmse_medium']:.3g} "
                                 f"at f = {best['f']:g}; whole frame {best['rmse']:.3g})"), claim


README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def _readme():
    with open(README, encoding="utf-8") as fh:
        return fh.read()


def test_storage_bits_rounds_to_the_nearest_code_whatever_rounding_says():
    """README said the grid "stores k/(2^M-1)" and no more. rcq rounds the float32 classified value to the nearest
    code, and ``rounding`` (the buffer's) does not apply to the grid: an opacity and colour of 0.9 at M = 8 are
    stored as 229/255 with rounding='nearest' and 'truncate' alike. Hand derivation: float32(0.9) = 0.89999998,
    times 255 = 229.499994 (float64, exact), under 229.5: nearest 229 (truncation 229 too); 0.904 x 255 = 230.52
    tells the two apart: nearest 231, truncation 230, and the grid stores 231 with either ``rounding``. README
    now says so."""
    import mitsuba as mi

    from rcq.volume.classify import classify_voxels
    from rcq.volume.grid import find_grid
    from tests.conftest import grid_scene

    got = {}
    for rounding in ("nearest", "truncate"):
        for value in (0.9, 0.904):
            pts = f"0 {value} {value} {value} {value}; 1 {value} {value} {value} {value}"
            sc = mi.load_dict(grid_scene(np.full((2, 2, 2), 0.5, np.float32), res=(2, 2), integrator={
                "type": "raycast", "tf": "linear", "tf_points": pts, "order": "pre", "storage_bits": 8,
                "accumulation_bits": 16, "rounding": rounding}))
            R = sc.integrator().renderer
            mi.render(sc, spp=1)
            lights, view = R._lights_and_view(sc)
            rgba = np.array(classify_voxels(find_grid(sc), R.options, lights, view), np.float64)
            got[rounding, value] = np.unique(np.round(rgba * 255, 4))
    assert list(got["nearest", 0.9]) == list(got["truncate", 0.9]) == [229.0], got
    assert list(got["nearest", 0.904]) == list(got["truncate", 0.904]) == [231.0], got
    text = _readme()
    assert "k the nearest code to the float32 classified value (half up; `rounding` is the buffer's and does not " \
           "apply to the grid: 0.9 at M = 8 stores 229/255" in text


def test_uint8_keeps_zero_only_where_the_minimum_is_zero():
    """README said of data_format='uint8' "0 stays 0": for CT in HU (-1000 to 1200) the levels are
    -1000 + k 2200/255 and 0 reads 0.784: code rint(1000 / (2200/255)) = rint(115.909) = 116, and
    -1000 + 116 x 2200/255 = 0.78431. Data from 0 keep 0 (code 0, 0 + 0 x step). README now says the levels and that 0
    stays 0 only where the minimum is 0."""
    from rcq.volume.lookup import DataLookup

    hu = np.array([[[-1000.0, 0.0], [40.0, 1200.0]]], np.float32)
    stored = DataLookup(hu, "uint8").stored(np.array([0.0]))
    assert stored[0] == pytest.approx(-1000 + 116 * 2200 / 255, abs=1e-9) and abs(stored[0] - 0.78431) < 1e-5
    assert DataLookup(np.array([[[0.0, 1.0]]], np.float32), "uint8").stored(np.array([0.0]))[0] == 0.0
    text = _readme()
    assert "0 stays 0)" not in text
    assert "min + k (max - min)/255 over the data's range, each value to the nearest: 0 stays 0 only where the " \
           "data's minimum is 0; CT in HU from -1000 to 1200 reads 0 as 0.784" in text


def test_a_sweeps_csv_has_the_name_column_readme_lists(tmp_path):
    """README's column table lists ``name`` (the images' file stem) and diff_to's values are names, but
    results.csv had no name column (results.json's records alone): now it has, beside diff_to, and each row's name
    is its record's and the stem of its image on disk."""
    import csv
    import json

    from rcq.analysis import sweep

    scene = _phantom(str(tmp_path))
    out = tmp_path / "sw"
    sweep.run_sweep(scene, [("samples_per_voxel", ["0.5", "1"])], str(out), defines={"res": "8"},
                    progress=lambda s: None)
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    with open(out / "results.json", encoding="utf-8") as fh:
        records = json.load(fh)["records"]
    assert [r["name"] for r in rows] == [r["name"] for r in records] and len(rows) == 2, rows
    assert rows[1]["diff_to"] == rows[0]["name"], rows
    assert all((out / f"{r['name']}.exr").is_file() for r in rows)
    assert "| `name` | the file stem of its images" in _readme()


SECONDS = {"post": [0.0532, 0.0358, 0.0379, 0.065, 0.0581, 0.068, 0.0748],
           "pre": [0.0397, 0.0399, 0.0413, 0.036, 0.054, 0.0726, 0.14],
           "preintegrated": [0.0553, 0.0548, 0.044, 0.0482, 0.0521, 0.0834, 0.1147]}
RMSE = {"post": [0.157, 0.0759, 0.016, 0.00449, 0.00102, 0.000338, 8.42e-05],
        "pre": [0.213, 0.158, 0.177, 0.175, 0.175, 0.175, 0.175],
        "preintegrated": [0.174, 0.0893, 0.0126, 0.00534, 0.00186, 0.000778, 0.000597]}


def test_samples_chart_seconds_labels_do_not_run_together(tmp_path, monkeypatch):
    """The researcher's full study (samples_speed_vs_error.png, their seconds 0.036 to 0.14 s, 0.6 of a decade):
    every tick of the seconds axis was labelled and "0.07", "0.08", "0.09" ran together. Now no two visible labels'
    boxes (as drawn) overlap, and at least three are left (the axis still reads)."""
    from rcq.analysis import plots

    drawn = []

    def keep(fig, path, dpi=100):
        fig.tight_layout()
        fig.canvas.draw()
        ax = fig.axes[1]
        lo, hi = ax.get_xlim()
        drawn.append([(t.get_text(), t.get_window_extent()) for t in ax.xaxis.get_ticklabels(minor=False)
                      + ax.xaxis.get_ticklabels(minor=True) if t.get_text() and lo <= t.get_position()[0] <= hi])
        plots._plt().close(fig)

    monkeypatch.setattr(plots, "_save", keep)
    plots.rate_error_plot([0.5, 1, 2, 4, 8, 16, 32], RMSE, str(tmp_path / "s.png"), seconds=SECONDS)
    labels, = drawn
    assert len(labels) >= 3, labels
    for i, (a, ba) in enumerate(labels):
        for b, bb in labels[i + 1:]:
            assert ba.x1 <= bb.x0 or bb.x1 <= ba.x0, (a, b)
