"""The lead's fixes of session 13 (each test fails without its fix)."""

import matplotlib
import matplotlib.image as mpimg
import numpy as np

from rcq.analysis import plots
from rcq.analysis.sweep import SweepResult


def _srgb8(x: float) -> int:
    """sRGB's encoding of linear x in [0, 1] (IEC 61966-2-1), rounded to 8 bits: written out here, not taken
    from rcq.io.images."""
    s = 12.92 * x if x <= 0.0031308 else 1.055 * x ** (1 / 2.4) - 0.055
    return int(np.floor(s * 255.0 + 0.5))


def test_the_contact_sheet_is_one_picture_whose_cells_hold_the_images_and_their_differences(tmp_path, monkeypatch):
    """`rcq sweep` of 16 values x 8 combinations (or more, cut to those): the sheet was 256 matplotlib axes
    and 120 colour bars (one per difference panel, every one the same 0..8/255 magma), 28 s on an idle 2-core
    machine (60 s in a loaded suite) and 124 s under a load of 6; now one picture of the cells, their titles as
    text and one colour bar: 14 s under the same load (about 3 s idle). Checked here on a 2 x 2 sweep of flat
    images: the sheet has one colour bar (labelled), and the pixel at the middle of each picture is the
    image's sRGB colour, the middle of each difference panel magma's colour of the difference in 1/255
    (scaled so that 8/255 is the top), the first value's difference cell blank."""
    drawn = {}
    real_save = plots._save

    def keep(fig, path, dpi=100):
        drawn["axes"] = [a.get_label() for a in fig.axes]
        drawn["texts"] = [t.get_text() for t in fig.findobj(matplotlib.text.Text)]
        drawn["overflow"] = plots.overflowing_text(fig)
        real_save(fig, path, dpi)

    monkeypatch.setattr(plots, "_save", keep)
    # flat linear colours; a and b differ by 2.2/255 and 5.3/255 in their largest channel (away from the edges
    # of magma's 256 entries, which lie at multiples of 8/256 / 255)
    colours = {("1", "x"): (0.2, 0.4, 0.6), ("2", "x"): (0.2, 0.4, 0.6 + 2.2 / 255),
               ("1", "y"): (0.5, 0.1, 0.05), ("2", "y"): (0.5 + 5.3 / 255, 0.1, 0.05)}
    result = SweepResult([("f", ["1", "2"]), ("order", ["x", "y"])])
    images = {}
    for (f, o), c in colours.items():
        result.records.append({"config": {"f": f, "order": o}, "seconds": 0.5})
        images[(f, o)] = np.broadcast_to(np.float32(c), (5, 7, 3)).copy()
    plots.contact_sheet(result, images, str(tmp_path / "sheet.png"))
    # one colour bar, not one a panel; its label says the scale and units since review287 (plots.SCALE_LABELLED)
    assert len(drawn["axes"]) == 1 and plots.diff_scale_label(8) in drawn["texts"]
    assert drawn["overflow"] == []
    sheet = np.round(mpimg.imread(tmp_path / "sheet.png")[..., :3] * 255).astype(int)
    H, W = sheet.shape[:2]
    # Find the pictures by their colours, not from the layout's constants: each flat image is one block.
    for (f, o), c in colours.items():
        want = [_srgb8(float(np.float32(v))) for v in c]
        ys, xs = np.nonzero(np.all(sheet == want, axis=-1))
        assert ys.size > 1000, (f, o, want)  # a cell's picture, drawn large (about 224 x 160 px)
        # one rectangle, filled: its bounding box holds nothing else
        assert ys.size == (ys.max() - ys.min() + 1) * (xs.max() - xs.min() + 1), (f, o)
        assert xs.max() - xs.min() + 1 > 150 and (xs.max() - xs.min() + 1) / (ys.max() - ys.min() + 1) > 1.3
    magma = matplotlib.colormaps["magma"]
    for peak in (2.2, 5.3):  # the difference panels: magma at 2.2/8 and 5.3/8
        want = np.array(magma(np.clip(peak / 8.0, 0, 1), bytes=True)[:3], int)
        ys, xs = np.nonzero(np.all(np.abs(sheet - want) <= 1, axis=-1))
        assert ys.size > 1000, peak
    assert any(t.startswith("vs 1: max 2.2") for t in drawn["texts"])
    assert any(t.startswith("vs 1: max 5.3") for t in drawn["texts"])
    assert W < 1000 and H < 1200  # two cells across, four down, the bar: not a sheet sized for many more


def test_a_grid_with_only_an_inf_or_only_a_minus_inf_is_refused_as_before():
    """The finiteness check now looks at the grid's min and max before it makes a mask of the grid (no
    whole-grid temporary): a grid whose only bad value is +Inf, or -Inf, or one NaN among -Inf and
    float32's largest values, is still refused, naming how many and the first voxel; a grid of float32's
    extremes (finite) is not."""
    import pytest

    from rcq.errors import SceneError
    from rcq.volume import grid as gridmod

    big = np.finfo(np.float32).max
    for bad, count, first in ((np.inf, 1, (3, 2, 1)), (-np.inf, 1, (3, 2, 1)), (np.nan, 2, (0, 0, 0))):
        data = np.ones((4, 4, 4), np.float32)
        data[1, 2, 3] = bad
        if count == 2:
            data[0, 0, 0] = -np.inf
            data[3, 3, 3] = big
        with pytest.raises(SceneError, match=rf"holds {count} NaN/Inf values \(first at voxel x,y,z=\({first[0]}, "
                                             rf"{first[1]}, {first[2]}\)\)"):
            gridmod._check_finite(data)
    gridmod._check_finite(np.array([[[big, -big, 0.0]]], np.float32))  # finite: no error
    gridmod._check_finite(np.zeros((0, 2, 2), np.float32))


_TFS = {
    "thin window": ("window", (49.5, 50.5, (1, 0.85, 0.6), 0.9), (0.0, 100.0)),
    "window one ulp wide at 2^-2": ("window", (0.25, float(np.nextafter(np.float32(0.25), np.float32(1))),
                                              (1, 1, 1), 1.0), (0.0, 1.0)),
    "window of opacity 0": ("window", (0.3, 0.6, (1, 1, 1), 0.0), (0.0, 1.0)),
    "window far from 0": ("window", (1e6, 1e6 + 1, (1, 1, 1), 1.0), (1e6 - 50, 1e6 + 50)),
    "hump between zeros": ("linear", ([[0, 0, 0, 0, 0], [0.3, 0, 0, 0, 0], [0.4, 1, 0.5, 0.2, 0.7],
                                       [0.5, 0, 1, 0, 0], [1, 1, 1, 1, 0]],), (0.0, 1.0)),
    "opaque above a ramp": ("linear", ([[0, 0, 0, 0, 0], [0.5, 1, 1, 1, 1], [1, 1, 1, 1, 1]],), (-0.2, 1.2)),
    "opaque below": ("linear", ([[0.2, 1, 0, 0, 0.5], [0.6, 0, 1, 0, 0]],), (0.0, 1.0)),
    "all transparent": ("linear", ([[0, 0, 0, 0, 0], [1, 1, 1, 1, 0]],), (0.0, 1.0)),
}


def _tf(kind, args):
    from rcq.optics.transfer import LinearTF, WindowTF

    return WindowTF(*args) if kind == "window" else LinearTF(np.array(args[0], np.float64))


def test_a_tf_has_opacity_zero_outside_its_support_at_every_float32_value_tried():
    """The pre-integration table skips the sub-segments whose value lies outside the TF's opacity support:
    that is exact only if the kernel's opacity is exactly 0 there. Checked on the kernel itself (TF.eval in
    Dr.Jit) at the support's ends and their float32 neighbours, the control points and their neighbours,
    and 4096 random values, for windows (one a single ulp wide, one of opacity 0) and piecewise-linear TFs
    (zero ends, an opaque end that holds beyond its point, all transparent)."""
    import mitsuba as mi

    rng = np.random.default_rng(13)
    for name, (kind, args, (lo_v, hi_v)) in _TFS.items():
        tf = _tf(kind, args)
        lo, hi = tf.opacity_support()
        ends = [x for x in (lo, hi) if np.isfinite(x)]
        if kind == "linear":
            ends += list(tf.points[:, 0])
        else:
            ends += [tf.lo, tf.hi]
        f32 = np.float32
        probes = [np.nextafter(f32(e), f32(-np.inf)) for e in ends] + [f32(e) for e in ends] + \
                 [np.nextafter(f32(e), f32(np.inf)) for e in ends]
        probes = np.concatenate([np.array(probes, np.float32),
                                 rng.uniform(lo_v, hi_v, 4096).astype(np.float32)])
        _, alpha = tf.eval(mi.Float(probes))
        alpha = np.array(alpha)
        v = probes.astype(np.float64)
        if kind == "linear":  # hi exclusive: from the point after the last opaque one, opacity 0
            outside = (v < lo) | (v >= hi)
        else:
            outside = (v < lo) | (v > hi)
        assert np.all(alpha[outside] == 0.0), (name, v[outside & (alpha != 0)])
        if lo <= hi:  # the support is not empty: somewhere inside, the TF is not transparent
            assert np.any(alpha[~outside] > 0.0), name


def test_the_preintegration_table_skipping_transparent_sub_segments_is_the_same_bit_for_bit(monkeypatch):
    """`order=preintegrated` with a thin window (the iso scene): each table entry took M = 64 TF evaluations,
    nearly all outside the window; the table of the study's five rates took 16 s each under a load of 7
    (the quick study's preintegration section 96 s); now the sub-segments that cannot reach the TF's opacity
    are left out: 10 s for the whole section under the same load. The table is the same bit for bit as the
    loop that takes every sub-segment (checked here on the TFs above, two step lengths, and data ranges
    whose step puts entries exactly on the support's ends)."""
    import drjit as dr
    import mitsuba as mi

    from rcq.volume import preintegrate as P

    def table(tf, lo, hi, n, length, every):
        if every:
            monkeypatch.setattr(P, "_substeps_to_take", lambda tf, a, b, m: (mi.UInt32(0), m))
        else:
            monkeypatch.undo()
        t = P.build_table(tf, lo, hi, n, length)
        dr.eval(t)
        return np.array(t)

    for name, (kind, args, (lo, hi)) in _TFS.items():
        tf = _tf(kind, args)
        for n, length in ((101, 0.5), (64, 3.0)):  # n = 101 over [0, 1]: entries at 0.3, 0.4, 0.5 (the points)
            a, b = table(tf, lo, hi, n, length, False), table(tf, lo, hi, n, length, True)
            assert np.array_equal(a.view(np.uint32), b.view(np.uint32)), (name, n, length)
            if name == "thin window":
                assert np.count_nonzero(a) > 0


def test_cli_main_called_from_python_leaves_the_progress_settings_as_they_were(tmp_path, monkeypatch):
    """A program calls `rcq.cli.main(["render", ...])` with stderr no terminal (a notebook's log, a pipe): the
    command configured plain progress lines for itself and left them on, so the program's later sweeps and
    studies printed a line every 20 s on stderr (review53's found item). Now the settings are put back."""
    from rcq import cli
    from rcq.analysis import progress

    monkeypatch.chdir(tmp_path)
    for before in ((False, False), (True, False)):
        progress.configure(*before)
        assert cli.main(["render", "demo", "-D", "res=4", "-o", str(tmp_path / "d.png")]) == 0
        assert (progress._enabled, progress._lines) == before
    progress.configure(False, False)


def test_the_march_twin_of_an_opaque_tf_warns_of_nothing_and_stays_finite():
    """`march_ref` with a TF of opacity 1 (review56's found item): the rays' zero-length segments (finished
    rays, a ray that misses) made -log1p(-1) * 0 = inf * 0 = NaN, masked afterwards but warned of by NumPy
    ('invalid value encountered in multiply'); the kernel takes TAU_MAX * 0 = 0 there. Now no warning, and
    every ray ends with T = 0 and C = 1 (an opaque white first sample)."""
    import warnings

    from rcq.march.march_ref import march_ref
    from rcq.options import RaycastOptions
    from rcq.volume.grid import Grid

    data = np.ones((4, 4, 4), np.float32)
    grid = Grid(data=data, to_local=np.eye(4))
    opts = RaycastOptions(tf="linear", tf_points="0 1 1 1 1; 2 1 1 1 1", termination=0.0)
    # rays of different lengths through the box (1 and 0.9 sqrt 2): the shorter one has finished segments
    o = np.array([[0.5, 0.5, -1.0], [-0.9, 0.5, -1.0], [0.25, 0.75, -1.0]])
    d = np.array([[0.0, 0.0, 1.0], [2 ** -0.5, 0.0, 2 ** -0.5], [0.0, 0.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C, T = march_ref(grid, opts, o, d)
    assert np.all(np.isfinite(C)) and np.all(np.isfinite(T))
    assert T.tolist() == [0.0, 0.0, 0.0] and np.all(C == 1.0)


def test_a_film_that_does_not_name_its_component_format_is_written_in_float32(tmp_path, capsys):
    """Review52 wrote a half EXR for every film whose component_format is float16, and hdrfilm's default is
    float16: `rcq render absorb.xml -o img.exr` wrote 0.7998046875 where the render is 0.800000011920929
    (four tests of the suite failed). rcq's EXRs are measurements: a film that does not say is float32 again,
    bit for bit the render; one whose file says float16 is still half (test_review52)."""
    import OpenEXR

    from rcq import cli, io
    from rcq.io.scene import load_scene, render
    from tests.conftest import scene_path

    out = tmp_path / "img.exr"
    assert cli.main(["render", scene_path("absorb.xml"), "-o", str(out), "-D", "res=8", "--spp", "2"]) == 0
    with OpenEXR.File(str(out)) as f:
        pixels = next(iter(f.channels().values())).pixels
    assert pixels.dtype == np.float32
    want = render(load_scene(scene_path("absorb.xml"), res=8), spp=2, seed=0)
    np.testing.assert_array_equal(io.read_exr(str(out)), want)


def test_an_orbit_on_workers_reports_the_median_later_frame_not_the_compiling_ones(tmp_path, monkeypatch, capsys):
    """`rcq render scan.nii --orbit N --workers W` said "later frames X s each (kernel reused)" with X the mean of
    frames 2 to N, which took in each other worker's first, compiling frame: 0.312 s shown against 0.03 to 0.04
    s a frame in the progress lines (review58). Now the median: here frames of 1.0 s (the first), two more
    workers' first frames of 0.9 s, and nine of 0.03 to 0.05 s give 0.040, where the mean gave 0.195."""
    import importlib.util
    import os

    from rcq import cli
    from rcq import scan as rs

    anatomical = os.path.join(os.path.dirname(importlib.util.find_spec("nibabel").origin), "tests", "data",
                              "anatomical.nii")
    frames = [1.0, 0.9, 0.03, 0.04, 0.9, 0.05, 0.04, 0.03, 0.05, 0.04, 0.04, 0.03]
    monkeypatch.setattr(rs, "render_orbit", lambda *a, **k: {"seconds": frames})
    monkeypatch.chdir(tmp_path)
    assert cli.main(["render", anatomical, "--orbit", "12", "--res", "8", "-q", "-o", str(tmp_path / "t.mp4")]) == 0
    line = capsys.readouterr().out
    assert "first frame 1.000 s, later frames 0.040 s each (median; kernel reused)" in line, line
    assert abs(sum(frames[1:]) / 11 - 0.195) < 1e-3  # what the line said before
