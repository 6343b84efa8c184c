r"""The report commands (``rcq compare``, ``rcq sweep``, ...) on scenes written the way Mitsuba users write
them: a ``homogeneous`` medium, no rcq ``<default>`` names, an integrator that is already ``volpath``, a
volume small in the frame, a film that is not square. Each test's docstring says what the user did, what
happened before and what happens now, with the numbers measured."""

from __future__ import annotations

import csv
import json

import numpy as np

from rcq import cli

SLAB = """<scene version="3.0.0">
    <integrator type="{integrator}"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, {distance}" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{width}"/><integer name="height" value="{height}"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1.0, 1.0, 1.0"/></emitter>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="homogeneous" name="interior">
            <rgb name="albedo" value="0, 0, 0"/>
            <rgb name="sigma_t" value="0.5, 0.5, 0.5"/>
        </medium>
    </shape>
</scene>
"""


def _slab(tmp_path, integrator="volpath", distance=12, width=64, height=48):
    path = tmp_path / "slab.xml"
    path.write_text(SLAB.format(integrator=integrator, distance=distance, width=width, height=height),
                    encoding="utf-8")
    return str(path)


def test_compare_says_how_much_of_the_frame_the_medium_covers(tmp_path, capsys):
    """A user's scene: an absorbing homogeneous cube (sigma_t 0.5, side 2) 12 units from the camera, a
    constant environment, ``<integrator type="volpath">``, no rcq defaults. ``rcq compare slab.xml
    --quick``. Before: volpath's RMSE at 64 spp was reported as 1.47e-2 and its time to RMSE 1e-3 as 1.2e3
    times raycast's, averaged over the whole 48x48 frame, of which the cube covers 144 pixels (6.2 %):
    the other 94 % are the background, exactly the same in both, error 0, which the report did not say.
    Now the report says the share (144 of 2304 pixels, 6.2 %) and gives RMSE(med), over the medium's pixels
    alone: 5.89e-2 at 64 spp (4x the frame's: 1/sqrt(0.062)), and the time to RMSE 1e-3 over them (ratio
    1.9e4); compare.csv and compare.json carry the same numbers."""
    out = tmp_path / "out"
    assert cli.main(["compare", _slab(tmp_path), "-o", str(out), "--quick", "-q"]) == 0
    text = capsys.readouterr().out
    res = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    cov = res["medium_pixels"]
    assert cov["of"] == 48 * 48 and 0.03 < cov["share"] < 0.12
    assert f"the medium covers {cov['pixels']} of its {cov['of']} pixels" in text
    with open(out / "compare.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    for row, r in zip(rows, res["rows"], strict=True):
        assert float(row["rmse_medium"]) == r["rmse_medium"]
        if r["method"] == "volpath":  # the frame's RMSE is the medium's diluted by sqrt(share)
            assert r["rmse"] > 0
            assert abs(r["rmse_medium"] * np.sqrt(cov["share"]) / r["rmse"] - 1) < 1e-6
            assert f"{r['rmse_medium']:.2e}" in text
    assert "time to RMSE 0.001 over the medium's pixels" in text
    assert res["time_to_rmse_medium"]["0.001"]["ratio"] > 3 * res["time_to_rmse"]["0.001"]["ratio"]
