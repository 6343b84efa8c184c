"""review292: review282's findings 3, 4, 5 and 8 (silent empty or flat pictures, a study that skipped a cheaper
answer, docs and messages). Each test says what a user did, what went wrong and the numbers before and after."""

import mitsuba as mi
import numpy as np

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
