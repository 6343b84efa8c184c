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
