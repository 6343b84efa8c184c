"""review302: a fog TF is not told it was written for other units (and, next, ``rcq fit`` at its defaults)."""
import numpy as np
import pytest

from rcq.optics import transfer
from rcq.scan import check


# -- 2. a fog and other units ----------------------------------------------------------------------------------
def _units(said):
    return [w for w in said if "written for other units" in w]


def _data(lo, hi):
    d = np.random.default_rng(2).uniform(lo, hi, (16, 16, 16)).astype(np.float32)
    d[0, 0, 0], d[-1, -1, -1] = lo, hi
    return d


@pytest.mark.parametrize("points", [
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.004",                          # scenes/fog.xml's fog, two points
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.004; 2 0.4 0.4 0.45 0.004",    # three
    "0 1 1 1 1; 1 1 1 1 1",                                                 # opaque everywhere (exact: no bound)
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.00401",                        # nearly: flat by review297's bound
])
def test_a_fog_on_data_beyond_its_points_is_not_told_other_units(monkeypatch, points):
    """review297's note: a TF constant on purpose (the same colour and opacity at every point: a fog) on data
    beyond its points (its points 0 and 1, the data in [100, 1000]) warned "no voxel lies between the TF's first
    and last points; the TF may be written for other units", though a constant TF classifies every value alike
    in any unit. Now no such warning (nor any other, but an opaque one's faces). The third is opaque everywhere:
    review297's bound has nothing to say there (opacity 1), the points' exact equality does. The fourth's opacity
    moves by 1e-5: its pixel bound dsigma / sigma_min = (-ln(1 - 0.00401) + ln(1 - 0.004)) / -ln(1 - 0.004) =
    2.50e-3 is under one 8-bit step, 1/255 = 3.92e-3. Before
    (FLAT_TF_ANY_UNITS False): warned, each."""
    tf = transfer.LinearTF(transfer.parse_points(points))
    d = _data(100.0, 1000.0)
    said = check.tf_warnings(d, tf)
    assert _units(said) == [], said
    assert all("grid's faces" in w for w in said), said
    monkeypatch.setattr(check, "FLAT_TF_ANY_UNITS", False)
    assert len(_units(check.tf_warnings(d, tf))) == 1


@pytest.mark.parametrize("points", [
    "0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.5",      # the opacity ramps
    "0 0.4 0.4 0.45 0.004; 1 0.9 0.4 0.45 0.004",    # the colour alone does (red 0.4 -> 0.9)
    "0 0 0 0 0; 1 0.4 0.4 0.45 0.004",               # transparent to fog (fog.xml's first two points)
])
def test_a_tf_that_is_not_constant_on_data_beyond_its_points_still_warns(points):
    """The twin: the same data under TFs that are not constant (by their opacity, by their colour alone: a
    colour spread of 0.5, over 1/255; fog.xml's ramp from transparent) still warn "written for other units"."""
    tf = transfer.LinearTF(transfer.parse_points(points))
    assert not check._flat_everywhere(tf)
    assert len(_units(check.tf_warnings(_data(100.0, 1000.0), tf))) == 1


def test_flat_everywhere_at_hard_inputs():
    """The predicate alone: a one-point TF is flat; a window (transparent outside) is not, even of opacity 0
    inside; a red of 0 and 1/255 exactly over a point pair of one opacity is not flat (review297's bound is
    strict: dc < 1/255, and the extinction term is 0), 0 and 1/512 is."""
    one = transfer.LinearTF(transfer.parse_points("5 0.2 0.3 0.4 0.5"))
    assert check._flat_everywhere(one)
    w = transfer.WindowTF(lo=0.0, hi=1.0, alpha=0.5, color=(1.0, 1.0, 1.0), outside_color=(0.0, 0.0, 0.0))
    assert not check._flat_everywhere(w)
    step = transfer.LinearTF(np.array([[0, 0, 0.5, 0.5, 0.1], [1, 1 / 255, 0.5, 0.5, 0.1]], np.float64))
    assert not check._flat_everywhere(step)
    half = transfer.LinearTF(np.array([[0, 0, 0.5, 0.5, 0.1], [1, 1 / 512, 0.5, 0.5, 0.1]], np.float64))
    assert check._flat_everywhere(half)


def test_a_fog_scene_with_data_beyond_its_points_renders_unwarned(tmp_path, capsys):
    """End to end: ``rcq render`` of a scene whose grid holds [100, 1000] under a two-point fog TF prints no
    "other units" warning; the same scene with the fog ramping from transparent does."""
    from rcq.cli import main
    from rcq.io.volfile import write_vol

    write_vol(str(tmp_path / "d.vol"), _data(100.0, 1000.0))
    xml = """<scene version="3.0.0">
    <default name="tfp" value="0 0.4 0.4 0.45 0.004; 1 0.4 0.4 0.45 0.004"/>
    <integrator type="raycast"><string name="tf" value="linear"/><string name="tf_points" value="$tfp"/></integrator>
    <sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/>
    </transform><film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film></sensor>
    <shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
    <volume type="gridvolume" name="sigma_t"><string name="filename" value="d.vol"/></volume></medium></shape>
</scene>"""
    (tmp_path / "s.xml").write_text(xml, encoding="utf-8")
    capsys.readouterr()
    assert main(["render", str(tmp_path / "s.xml"), "-o", str(tmp_path / "a.exr"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "other units" not in err, err
    assert main(["render", str(tmp_path / "s.xml"), "-D", "tfp=0 0 0 0 0; 1 0.4 0.4 0.45 0.004",
                 "-o", str(tmp_path / "b.exr"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "other units" in err, err
