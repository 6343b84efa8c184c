"""Review 31: long work (sweeps, studies, turntables, resumed and interrupted runs) on a user's own scenes
and folders."""

from __future__ import annotations

import json


def _strict(text: str):
    """JSON as RFC 8259 has it (Python's reader takes Infinity and NaN; JavaScript's JSON.parse does not)."""

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_a_sweeps_results_json_is_strict_json_when_an_image_has_an_inf_pixel(tmp_path, monkeypatch):
    """``rcq sweep mine.xml --param samples_per_voxel=1,2 -o out`` where a pixel of every image is Inf (an
    overflowing emission): the difference image of the two is NaN there. Before: results.json held
    ``"max_abs_diff": NaN`` and ``"mean_abs_diff": NaN`` (2 values; JSON.parse and every strict reader refuse
    the file). Now it is strict JSON: each such value null, ``non_finite`` naming it
    (``records/1/max_abs_diff``: "NaN") and a note, as the study's results.json (review26)."""
    import numpy as np

    import rcq.scenes
    from rcq.analysis import sweep

    real = sweep.render

    def with_inf(*args, **kwargs):
        img = np.array(real(*args, **kwargs))
        img[0, 0, 0] = np.inf
        return img

    monkeypatch.setattr(sweep, "render", with_inf)
    out = tmp_path / "out"
    sweep.run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["1", "2"])], str(out),
                    defines={"res": "16"}, spp=1, progress=lambda line: None)
    table = _strict((out / "results.json").read_text())
    second = table["records"][1]
    assert second["max_abs_diff"] is None and second["mean_abs_diff"] is None, second
    assert table["non_finite"]["records/1/max_abs_diff"] == "NaN", table["non_finite"]
    assert "null" in table["note"]
    assert table["records"][0]["seconds"] > 0  # the finite values as they were


def test_a_fits_json_is_strict_json_when_it_matches_its_target_exactly(tmp_path):
    """``rcq fit demo target.exr -o out`` with the target rendered from the scene's own TF: the first
    iteration's images equal the target, PSNR Infinity. Before: fit.json held ``"psnr_db": [Infinity, ...]``
    (not JSON: JSON.parse refuses it). Now that value is null and ``non_finite`` names it
    (``psnr_db/0``: "Infinity"); the finite values are as they were."""
    import numpy as np

    from rcq.analysis.fit import FitResult, write_outputs

    img = np.full((4, 4, 3), 0.5, np.float32)
    res = FitResult(keys=["k"], loss=[0.0, 1e-6], psnr_db=[float("inf"), 60.0], seconds=[0.5, 0.1],
                    initial_images=[img], final_images=[img])
    out = write_outputs(res, str(tmp_path / "out"))
    table = _strict(open(out["json"], encoding="utf-8").read())
    assert table["psnr_db"] == [None, 60.0] and table["non_finite"] == {"psnr_db/0": "Infinity"}, table
    assert table["loss"] == [0.0, 1e-6] and table["iterations"] == 2
