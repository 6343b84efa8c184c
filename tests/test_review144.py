"""review144: ``rcq compare`` says so when its raycast rate meets the cap of samples_per_voxel (64).

compare takes its raycast rate from the densest scattering medium's optical depth a voxel (review134): the power of
two >= 16 at or above 15.81 x that depth, at most 64, the largest samples_per_voxel allowed. Past 4.05 a voxel the
rate it would need is over 64, and the agreement's raycast loses more than compare's 0.05 % of its single
scattering (1 - sech(x / 2) a step of optical depth x = depth / f, rcq.renderer.scatter_step_error). Before, compare
said nothing of that loss; now a NOTE names the medium, its depth, the rate it needs, the loss at 64 and the grid's
voxel depth that 64 samples finely enough.
"""

import math

import pytest

from rcq.cli import main
from tests.conftest import no_figures
from tests.test_review134 import _xml


class _Rendering(Exception):
    """Raised where a compare stopped by :func:`_before_the_renders` would render its agreement."""


def _before_the_renders(monkeypatch):
    """rcq compare stopped where its agreement's first render would start (session 37): the NOTEs of its rate
    here are said before it (rcq.analysis.compare's set-up of the agreement's raycast), and its renders, rows and
    plots, all of the command's time but its set-up, are not what these tests check. The command then stops on
    :class:`_Rendering`, its lines printed up to there as it prints them, and its error line names it (what
    :func:`_stopped` checks)."""
    from rcq.analysis import compare

    def stop(*a, **k):
        raise _Rendering

    monkeypatch.setattr(compare, "render_batches", stop)


def _stopped(argv, capsys) -> str:
    """rcq ``argv``'s output, the command stopped by :func:`_before_the_renders` (said on its error line)."""
    assert main(argv) != 0
    out, err = capsys.readouterr()
    assert "rcq: error: _Rendering" in err, err
    return out


def test_compare_says_the_rate_it_needs_is_past_the_cap(tmp_path, capsys, monkeypatch):
    """A 3^3 grid of ones at scale 20 in a cube two across: optical depth 20 x 2 / 3 = 13.3 a voxel, 211 samples a
    voxel needed at 0.05 % (13.33 / (2 arccosh(1 / 0.9995))), compare takes 64: each step of depth 13.33 / 64 =
    0.2083 loses 1 - sech(0.1042) = 0.541 % of its scattered light. Before: compare's output held no word of it
    (the other NOTE speaks of a rate set below compare's own). Now the NOTE, with 4.05 (64 x 0.063257) as the
    depth a voxel that 64 samples finely enough."""
    path = _xml(tmp_path, 3, 20.0)
    # (--res 8, 16 before session 34: the NOTE is of the medium's optical depth a voxel, not of the film)
    _before_the_renders(monkeypatch)  # (session 37: the NOTE is said before them)
    said = _stopped(["compare", path, "-o", str(tmp_path / "cmp"), "--quick", "--res", "8"], capsys)
    need = (40.0 / 3.0) / (2.0 * math.acosh(1.0 / 0.9995))
    loss = 1.0 - 1.0 / math.cosh(0.5 * (40.0 / 3.0) / 64.0)
    assert f"NOTE: a scattering medium 'cube' of optical depth 13.3 a voxel needs samples_per_voxel {need:.3g}" \
        in said, said
    assert f"more than the largest allowed, 64: the agreement's raycast loses about {100 * loss:.3g} %" in said, said
    assert "optical depth a voxel at most 4.05) is sampled finely enough" in said, said


def test_no_note_where_the_rate_is_enough(tmp_path, capsys, monkeypatch):
    """review132's 3^3 grid at scale 2 (1.33 a voxel, 21.1 needed, compare takes 32): no such NOTE (said before the
    agreement's renders, where the compare stops: :func:`_before_the_renders`; that it gets there, and says its
    findings, is read from its agreement line's start)."""
    _before_the_renders(monkeypatch)
    said = _stopped(["compare", _xml(tmp_path, 3, 2.0), "-o", str(tmp_path / "cmp"), "--quick", "--res", "8"],
                    capsys)  # (--res 8: 16 before)
    assert "agreement: volpath 6 x 64 spp and raycast 4 x 32 spp" in said, said
    assert "more than the largest allowed" not in said


def _cropped_film_sensor():
    """A 24x20 film whose crop window is 10x8 pixels at (6, 5) (Mitsuba's hdrfilm crop_offset_x/y, crop_width/
    height): ``mi.render`` returns 10x8."""
    import mitsuba as mi

    return mi.load_dict({"type": "perspective", "film": {
        "type": "hdrfilm", "width": 24, "height": 20, "crop_offset_x": 6, "crop_offset_y": 5, "crop_width": 10,
        "crop_height": 8}})


def test_a_target_written_as_the_films_crop_window_is_taken(tmp_path):
    """A user fits a scene whose film has a crop window (10x8 at (6, 5) of 24x20) to a target EXR that Nuke or
    Blender wrote as that crop: a 10x8 data window at (6, 5) in a 24x20 display window. Before: refused ("not the
    10x8 pixels wanted": review135 placed the data in the display window, 24x20). Now the data window is the
    target, value for value."""
    import numpy as np

    from rcq.analysis.fit import read_targets
    from tests.test_review135 import _write_cropped

    px = np.arange(8 * 10 * 3, dtype=np.float32).reshape(8, 10, 3) / 500.0 + 0.1
    p = tmp_path / "crop.exr"
    _write_cropped(p, px, (6, 5), (24, 20))
    (img,) = read_targets([str(p)], [_cropped_film_sensor()])
    assert img.shape == (8, 10, 3) and np.array_equal(img, px)


@pytest.mark.parametrize("origin", [(5, 5), (6, 4), (0, 0)])
def test_a_crop_elsewhere_is_still_refused_naming_the_films_crop_window(tmp_path, origin):
    """The same 10x8 data in the 24x20 display window, but one pixel (or all the way) off the film's crop offset:
    it is not the image the film renders, so refused as before, the message now naming the film's crop window
    and the way to write the target."""
    import numpy as np

    from rcq.analysis.fit import read_targets
    from rcq.errors import RcqError
    from tests.test_review135 import _write_cropped

    p = tmp_path / "crop.exr"
    _write_cropped(p, np.full((8, 10, 3), 0.5, np.float32), origin, (24, 20))
    with pytest.raises(RcqError, match=r"the film's crop window, 10x8 at \(6, 5\) of its 24x20 pixels.*or as that "
                                       r"crop window in a 24x20 display window"):
        read_targets([str(p)], [_cropped_film_sensor()])


def _cylinder_points(rng):
    """Points in and around the capped cylinder of tests/test_review111 (radius 0.8, z from -0.8 to 0.8, turned
    30 degrees about x): in its local frame (radius 1, z from 0 to 1) the hard cases near each cap and the rim
    (0.02 inside and outside the cap's plane, a point 0.02 inside the rim at mid-height, the axis just under a
    cap), then 200 random ones in the box [-1.3, 1.3] x [-1.3, 1.3] x [-0.3, 1.3]."""
    import numpy as np

    hard = [(0.0, 0.0, 0.98), (0.0, 0.0, 1.02), (0.3, 0.2, 0.02), (0.3, 0.2, -0.02), (0.98, 0.0, 0.5),
            (0.0, 1.02, 0.5), (0.5, 0.5, 0.99), (0.0, 0.0, 0.5)]
    rand = np.column_stack([rng.uniform(-1.3, 1.3, (200, 2)), rng.uniform(-0.3, 1.3, 200)])
    return np.vstack([np.array(hard), rand])


def test_points_inside_a_capped_cylinder_near_its_caps(rng):
    """A medium in a cylinder capped by two disks (review111's scene), asked whether points lie inside the
    cylinder (what the camera checks and the nesting of media ask). Before: a point 0.02 under a cap, whose test
    ray (direction (0.577, 0.577, 0.578)) leaves through the cap and never meets the tube, was answered outside
    (the cylinder alone is traced), and one 0.02 below the bottom cap, whose ray enters through the cap and
    leaves through the tube, inside: 3 of the 8 hard points wrong, and 8 of 200 random ones (one seed). Now
    each point as the twin says: inside where x^2 + y^2 < 1 and 0 < z < 1 in the cylinder's local frame, the
    frame its to_world builds from p0, p1 and the radius, written out here from the scene's numbers (not read
    from Mitsuba): world = R_x(30 deg) (0.8 x, 0.8 y, 1.6 z - 0.8)."""
    import math

    import mitsuba as mi
    import numpy as np

    from rcq.volume.grid import points_inside
    from tests.test_review111 import _capped

    scene = mi.load_dict(_capped(axis=([1, 0, 0], 30)))
    tube = next(s for s in scene.shapes() if s.class_name() == "Cylinder")
    local = _cylinder_points(rng)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    world = (rot @ np.column_stack([0.8 * local[:, 0], 0.8 * local[:, 1], 1.6 * local[:, 2] - 0.8]).T).T
    twin = (local[:, 0] ** 2 + local[:, 1] ** 2 < 1.0) & (local[:, 2] > 0.0) & (local[:, 2] < 1.0)
    got = np.array(points_inside(scene, [(tube, p) for p in world]))
    assert twin[:8].tolist() == [True, False, True, False, True, False, True, True]
    assert np.array_equal(got, twin), np.flatnonzero(got != twin)


def test_a_camera_under_a_cylinders_cap_is_seen_inside_it(recwarn):
    """A user puts the camera inside the capped cylinder, 0.05 under its top cap, looking down its axis, and the
    sensor names no medium. volpath starts its rays outside every medium (they see none of it); raycast says so
    (its warning that the sensor is inside shape 'tube' whose medium it does not name). Before: no warning (the
    camera was judged outside the tube: its test ray left through the cap)."""
    import warnings

    import mitsuba as mi

    from tests.test_review111 import _capped

    d = _capped()
    d["sensor"]["to_world"] = mi.ScalarTransform4f().look_at(origin=[0, 0, 0.75], target=[0, 0, 0], up=[0, 1, 0])
    d["sensor"]["film"].update(width=8, height=8)
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        mi.render(mi.load_dict(dict(d, integrator={"type": "raycast"})), spp=1)
    text = [str(w.message) for w in said]
    assert any("is inside shape 'tube', whose interior medium 'ma' it does not name" in t for t in text), text


def test_the_note_on_a_rate_between_compares_loss_and_the_renderers(tmp_path, capsys, monkeypatch):
    """review147's finding: the same 3^3 grid of depth 1.33 a voxel with ``--raycast samples_per_voxel=16`` (compare's
    own choice is 32): each step of depth 1.333 / 16 = 0.0833 loses 1 - sech(0.04167) = 0.0868 % of its scattered
    light, over compare's 0.05 % and its test's resolution (about 0.15 % at --quick's counts, a few such losses)
    but under the renderer's 0.5 %. Before: no NOTE (the rule took the renderer's 0.5 %). Now the NOTE, with
    21.1 samples meeting compare's 0.05 %."""
    no_figures(monkeypatch)
    _before_the_renders(monkeypatch)  # (session 37: the NOTE is said before them)
    said = _stopped(["compare", _xml(tmp_path, 3, 2.0), "-o", str(tmp_path / "cmp"), "--quick", "--res", "8",
                     "--raycast", "samples_per_voxel=16"], capsys)  # (--res 8: 16 before session 35)
    loss = 1.0 - 1.0 / math.cosh(0.5 * (2.0 / 3.0 * 2.0) / 16.0)
    assert "NOTE: the agreement's raycast takes samples_per_voxel=16 (from --raycast)" in said, said
    assert f"loses about {100 * loss:.3g} %" in said and "21.1 or more meet compare's 0.05 %" in said, said
