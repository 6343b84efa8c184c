"""Every figure's text lies inside its canvas; log axes' tick labels do not overlap; differences carry a
colour bar with their unit. Each figure is drawn with the study's longest labels."""

import numpy as np
import pytest

from rcq.analysis import plots
from rcq.analysis.stats import agreement
from rcq.analysis.sweep import SweepResult

FIGURES = {}


def _drawn_tick_boxes(axis, renderer):
    """Extents of the major and minor tick labels matplotlib draws (ticks inside the view, with text)."""
    lo, hi = sorted(axis.get_view_interval())
    boxes = []
    for tick in axis.get_major_ticks() + axis.get_minor_ticks():
        if lo <= tick.get_loc() <= hi and tick.label1.get_visible() and tick.label1.get_text():
            boxes.append(tick.label1.get_window_extent(renderer))
    return boxes


@pytest.fixture
def drawn(monkeypatch):
    """Run the figure functions with _save checking each figure before it is written."""
    original = plots._save
    FIGURES.clear()

    def checking_save(fig, path, dpi=100):
        fig.set_dpi(dpi)
        fig.tight_layout()
        name = str(path).rsplit("/", 1)[-1]
        FIGURES[name] = {"overflow": plots.overflowing_text(fig), "fig": fig,
                         "texts": [t.get_text() for t in fig.findobj(plots._plt().Text)]}
        renderer = fig.canvas.get_renderer()
        FIGURES[name]["xticks"] = [_drawn_tick_boxes(ax.xaxis, renderer) for ax in fig.axes]
        original(fig, path, dpi)

    monkeypatch.setattr(plots, "_save", checking_save)
    return FIGURES


def _strip_titles():
    return ["pre + trilinear, blue empty class", "post, f = 0.5: coverage 0.123", "fog = 2^-16, stored in 16 bits",
            "pre, f = 1: max 0"]


def test_every_figure_fits_its_canvas(tmp_path, drawn, rng):
    imgs = [rng.uniform(0, 1, (24, 24, 3)).astype(np.float32) for _ in range(4)]
    plots.image_strip(imgs, _strip_titles(), str(tmp_path / "strip.png"), columns=2)
    plots.image_strip(imgs + imgs[:1], _strip_titles() + ["one row of five"], str(tmp_path / "row.png"))
    plots.image_strip(imgs[:2] + [np.abs(imgs[2] - imgs[3]) * 255] * 2, _strip_titles(), str(tmp_path / "diff.png"),
                      columns=2, scales=[None, None, (8.0, "|diff| (8-bit LSBs)"), (8.0, "|diff| (8-bit LSBs)")])
    curves = {c: {"bits": list(range(8, 25)), "max": list(np.geomspace(5, 1e-4, 17)),
                  "mean": list(np.geomspace(1, 1e-5, 17))} for c in ("front_to_back", "back_to_front")}
    plots.error_vs_bits_plot(curves, str(tmp_path / "fig10.png"))
    rows = [{"method": "raycast", "setting": f"f={f:g}", "seconds": 0.002 * f, "rmse": 1e-4 / f}
            for f in (0.5, 1, 2, 4, 8, 16)]
    rows += [{"method": "volpath", "setting": f"spp={s}", "seconds": 0.001 * s, "rmse": 0.3 / s ** 0.5}
             for s in (4, 16, 64, 256, 1024)]
    plots.speed_vs_error_plot(rows, str(tmp_path / "speed.png"))
    a = rng.normal(size=(4, 24, 24, 3))
    b = rng.normal(size=(6, 24, 24, 3))
    verdict, t_img = agreement(a, b, alpha=0.01)
    plots.t_image_plot(t_img, str(tmp_path / "t_image.png"), str(verdict))
    fl = {o: {"angles": list(range(0, 91, 10)), "shown_fraction": list(rng.uniform(0.5, 1, 10)), "flicker": 0.123}
          for o in ("pre", "post")}
    plots.flicker_plot(fl, str(tmp_path / "flicker.png"))
    plots.rate_error_plot([0.5, 1, 2, 4, 8], {"post": [0.2, 0.18, 0.12, 0.05, 0.02],
                                              "preintegrated": [7e-3, 4e-3, 3e-3, 2.7e-3, 2.6e-3]},
                          str(tmp_path / "rate.png"))
    result = SweepResult([("samples_per_voxel", ["1", "2", "4"]), ("shading", ["none", "phong"])])
    images = {}
    for f in ("1", "2", "4"):
        for sh in ("none", "phong"):
            result.records.append({"config": {"samples_per_voxel": f, "shading": sh}, "seconds": 0.0123})
            images[(f, sh)] = rng.uniform(0, 1, (24, 24, 3)).astype(np.float32)
    plots.contact_sheet(result, images, str(tmp_path / "contact_sheet.png"))

    assert len(drawn) == 9
    for name, fig in drawn.items():
        assert fig["overflow"] == [], f"{name}: text outside the canvas: {fig['overflow']}"
        for boxes in fig["xticks"]:  # neighbouring tick labels of one axis do not overlap
            boxes = sorted(boxes, key=lambda b: b.x0)
            for left, right in zip(boxes, boxes[1:], strict=False):
                assert left.x1 <= right.x0 + 0.5, f"{name}: tick labels overlap"
        assert (tmp_path / name).stat().st_size > 1000
    # The verdict is shown whole (wrapped), not cut off.
    title = " ".join(t for t in drawn["t_image.png"]["texts"] if "p(pixel" in t).replace("\n", " ")
    assert str(verdict).split()[-1] in title
    # Difference panels carry a colour bar with their unit; the sweep's too.
    assert "|diff| (8-bit LSBs)" in drawn["diff.png"]["texts"]
    assert len(drawn["diff.png"]["fig"].axes) == 4 + 2
    # (review287: the sheet's bar says its scale, linear in 1/255 of linear radiance; it said "|diff| (1/255)")
    assert plots.diff_scale_label(8.0) in drawn["contact_sheet.png"]["texts"]


def test_the_checker_sees_a_clipped_title(tmp_path):
    plt = plots._plt()
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.set_title("a title far too long for a figure two inches wide, as t_image's verdict was", fontsize=10)
    fig.tight_layout()
    assert plots.overflowing_text(fig)
    plt.close(fig)
