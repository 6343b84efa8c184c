"""Review 65: a researcher's own scans and scene files, written the way other people write them (NIfTI
affines, Mitsuba ``.vol`` grids of other tools, media in rotated boxes, spheres and meshes)."""

import warnings

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import compare_verdict


def _blob(n=8):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1.0) - 0.5
    return np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]


def _albedo_scene(albedo, *, integrator=None, env=False):
    """An 8^3 blob (scale 4) in a cube on [-1, 1]^3 under a sun, its medium's ``albedo`` as given (a float or
    a gridvolume of its own), on a 12x12 film."""
    T = mi.ScalarTransform4f
    if isinstance(albedo, np.ndarray):
        albedo = {"type": "gridvolume", "data": mi.TensorXf(albedo.astype(np.float32)), "accel": False}
    d = {"type": "scene", "integrator": integrator or {"type": "raycast", "samples_per_voxel": 4.0},
         "sun": {"type": "directional", "direction": [-0.3, -1.0, -0.2], "irradiance": 3.0},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": albedo, "scale": 4.0,
                               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()), "accel": False,
                                           "to_world": T().translate([-1, -1, -1]).scale(2)}}},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}}}
    if env:
        d["env"] = {"type": "constant", "radiance": 0.5}
    return mi.load_dict(d)


def _render(scene):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        img = np.array(mi.render(scene, spp=1, seed=3))
    return img, [str(w.message) for w in caught]


@pytest.mark.parametrize("channels", [1, 3])
def test_an_albedo_grid_of_one_value_scatters_as_that_value(channels):
    """A scene whose medium's albedo is a ``gridvolume`` holding one value (0.6) in every voxel, as Mitsuba's
    own example scenes write an ``albedo.vol`` and as a converter writes a constant field (1 or 3 equal
    channels), under a sun: ``mi.render`` warned "the medium's albedo is not a constant; physical mode renders
    absorption only" and the image was black (mean 0.0; the same scene with ``<float name="albedo"
    value="0.6"/>``: 0.0142, volpath's value). Now the grid's one value is the albedo: the image is the float
    albedo's, bit for bit, without a warning."""
    grid = np.full((4, 5, 6, channels), 0.6, np.float32)
    img, said = _render(_albedo_scene(grid))
    ref, _ = _render(_albedo_scene(0.6))
    assert ref.mean() > 1e-3  # the sun's scattered light
    assert not any("albedo" in m for m in said), said
    np.testing.assert_array_equal(img, ref)


def test_an_albedo_grid_of_zeros_renders_absorption_without_a_warning():
    """An albedo ``gridvolume`` of zeros (an absorbing medium written with an albedo grid) under a sun and a
    sky: the warning "renders absorption only (no scattering)" came, though absorption is all there is. Now
    it is albedo 0: the image of ``albedo=0``, bit for bit, no warning."""
    img, said = _render(_albedo_scene(np.zeros((3, 3, 3, 1), np.float32), env=True))
    ref, _ = _render(_albedo_scene(0.0, env=True))
    assert not any("albedo" in m for m in said), said
    np.testing.assert_array_equal(img, ref)


def _cause(exc):
    while exc.__cause__ is not None:
        exc = exc.__cause__
    return exc


def _centred_scene(albedo, env=False):
    """A 16^3 grid whose non-zero voxels (indices 6 to 9) keep the medium, trilinear support and all,
    within u in (0.344, 0.656) of its cube on [-1, 1]^3, with ``albedo`` an 8^3 gridvolume (its own default
    placement over the same cube) or a float."""
    T = mi.ScalarTransform4f
    data = np.zeros((16, 16, 16, 1), np.float32)
    data[6:10, 6:10, 6:10] = 1.0
    data[7:9, 7:9, 6:10] = 2.0
    if isinstance(albedo, np.ndarray):
        albedo = {"type": "gridvolume", "data": mi.TensorXf(albedo), "accel": False,
                  "to_world": T().translate([-1, -1, -1]).scale(2)}
    d = {"type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 4.0},
         "sun": {"type": "directional", "direction": [-0.3, -1.0, -0.2], "irradiance": 3.0},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": albedo, "scale": 4.0,
                               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data), "accel": False,
                                           "to_world": T().translate([-1, -1, -1]).scale(2)}}},
         "sensor": {"type": "perspective", "fov": 30,
                    "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}}}
    if env:
        d["env"] = {"type": "constant", "radiance": 0.5}
    return mi.load_dict(d)


@pytest.mark.parametrize("env", [False, True])
def test_an_albedo_grid_that_varies_scatters_by_its_value_at_each_sample(env):
    """A medium whose albedo is a ``gridvolume`` that varies (Mitsuba's ``textures/albedo.vol`` kind), under
    a sun (and a sky): raycast warned "the medium's albedo is not a constant; physical mode renders absorption
    only" and rendered a black image under the sun alone (mean 0.0; volpath at max_depth 2: 0.0126), and
    ``rcq compare`` said ``FAIL: raycast and volpath disagree`` (exit 1). Now each sample's albedo is read
    from the medium (Mitsuba's sigma_s / sigma_t there, as volpath reads it): ``rcq compare`` of such scenes
    passes (measured: a 0.3 / 0.7 grid in its own placement, p(image mean) 0.18; in a sphere larger than the
    grids under a sky, 0.48; one of two media sharing a grid, 0.19). Here: an 8^3 albedo grid that is 0.6
    where the medium is (its 4^3 central voxels and the trilinear reach of them) and 0.05 elsewhere gives the
    image of ``albedo=0.6`` (to float32 rounding of the ratio), and the grid 0.05 everywhere another one."""
    grid = np.full((8, 8, 8, 1), 0.05, np.float32)
    grid[2:6, 2:6, 2:6] = 0.6
    img, said = _render(_centred_scene(grid, env))
    ref, _ = _render(_centred_scene(0.6, env))
    low, _ = _render(_centred_scene(0.05, env))
    assert not any("albedo" in m for m in said), said
    assert np.abs(ref - low).max() > 0.02  # the albedo shows
    np.testing.assert_allclose(img, ref, rtol=2e-5, atol=1e-7)


def test_an_albedo_grid_whose_channels_differ_scatters_each_channel_by_its_own():
    """An albedo ``gridvolume`` of 3 channels that differ (a coloured albedo) under a sun: rendered absorption
    only (a black image) with a warning; then refused (review65), naming the grid's size, range and mean. Now
    (review262) each channel scatters by its own: the image's channel c is that of the grey grid of channel c
    (to float32 rounding of sigma_s / sigma_t), no warning; the green channel differs from red's."""
    grid = np.full((4, 4, 4, 3), 0.3, np.float32)
    grid[:, :, 2:, 1] = 0.7
    img, said = _render(_albedo_scene(grid))
    assert not any("albedo" in m for m in said), said
    for c in range(3):
        grey, _ = _render(_albedo_scene(np.repeat(grid[..., c:c + 1], 3, axis=3)))
        np.testing.assert_allclose(img[..., c], grey[..., c], rtol=2e-6, atol=1e-8)
    assert np.abs(img[..., 1] - img[..., 0]).max() > 1e-3


def test_a_coloured_albedo_grid_renders_in_tf_mode():
    """A coloured albedo grid (channels that differ) in TF mode, where the albedo is not read: rendered, as
    before, not refused."""
    grid = np.full((4, 4, 4, 3), 0.3, np.float32)
    grid[:, :, 2:, 0] = 0.7
    tf = {"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 1.0}
    img, _ = _render(_albedo_scene(grid, integrator=tf))
    assert img[..., :3].max() > 0.1


def test_an_albedo_grid_assigned_through_traverse_is_read_again():
    """A constant albedo grid (0.6) rendered, then ``params[...albedo.data]`` set to 0.3 everywhere and
    ``params.update()``: the image is the 0.3 albedo's (half the scattered light: measured 0.0211 -> 0.0105);
    then to a coloured grid (channels that differ): rendered as in a scene file (review262; refused before), the
    grid's data being in raycast's scene key: its blue channel is no longer the grey grid's."""
    scene = _albedo_scene(np.full((4, 4, 4, 1), 0.6, np.float32))
    first, _ = _render(scene)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("albedo.data"))
    params[key] = mi.TensorXf(np.full((4, 4, 4, 1), 0.3, np.float32))
    params.update()
    second, _ = _render(scene)
    ref, _ = _render(_albedo_scene(0.3))
    np.testing.assert_array_equal(second, ref)
    assert second.mean() < 0.6 * first.mean()
    coloured = np.full((4, 4, 4, 3), 0.3, np.float32)
    coloured[0, ..., 2] = 0.9
    params[key] = mi.TensorXf(coloured)
    params.update()
    third, _ = _render(scene)
    fresh, _ = _render(_albedo_scene(coloured))
    np.testing.assert_array_equal(third, fresh)
    # (red 0.3 everywhere: the constant's image, to the rounding of Mitsuba's sigma_s / sigma_t read per sample)
    np.testing.assert_allclose(third[..., 0], second[..., 0], rtol=2e-6, atol=1e-9)
    assert np.abs(third[..., 2] - second[..., 2]).max() > 1e-4


def test_compare_of_a_coloured_albedo_grid_passes(tmp_path, monkeypatch):
    """``rcq compare`` of a scene file whose medium has an albedo grid of channels that differ, and a sun: it
    rendered volpath's references (6 to 12 s at --quick --res 24) and said ``FAIL: raycast and volpath
    disagree`` (exit 1); then (review65) it was refused before anything was rendered. Now (review262) raycast
    scatters each channel by its own albedo and agrees with volpath (tests/test_review262.py has the planted
    fault that makes it FAIL)."""
    from rcq.io.volfile import write_vol

    grid = np.full((4, 4, 4, 3), 0.3, np.float32)
    grid[:, :, 2:, 0] = 0.7
    write_vol(str(tmp_path / "alb.vol"), grid)
    write_vol(str(tmp_path / "dens.vol"), _blob())
    xml = tmp_path / "s.xml"
    xml.write_text("""<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="12"/><integer name="height" value="12"/></film>
    </sensor>
    <emitter type="directional"><vector name="direction" value="-0.3, -1, -0.2"/></emitter>
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="albedo"><string name="filename" value="alb.vol"/></volume>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="dens.vol"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>""", encoding="utf-8")
    # (session 37) the compare stopped at the agreement's verdict: its speed rows, plots and report (more than
    # half of its time) are not this test's
    verdict = compare_verdict(monkeypatch, xml, tmp_path / "out", res=12)
    assert verdict.passed, verdict


def test_compare_of_a_tf_scene_with_raycast_tf_none_says_where_to_set_it(tmp_path, capsys):
    """``rcq scene scan.nii.gz -o s.xml`` (a TF scene), then ``rcq compare s.xml --raycast tf=none``: refused
    with "... set tf='none' ...", which the user had just done. Now the message adds that ``--raycast`` sets
    the agreement check's raycast only and that tf goes in the scene file (without ``--raycast tf``: as
    before)."""
    from rcq import cli
    from rcq.scenes import path

    for extra, said in (([], False), (["--raycast", "tf=none"], True)):
        code = cli.main(["compare", path("demo.xml"), "-o", str(tmp_path / "out"), "--quick", "--res", "8", *extra])
        err = capsys.readouterr().err
        assert code == 2 and "uses a transfer function" in err, err
        assert ("--raycast tf=none sets the agreement check's raycast only" in err) == said, err
        assert ('set tf in the scene file (its <string name="tf" value="none"/>' in err) == said, err
    assert not (tmp_path / "out").exists()


def test_vol_files_of_other_tools_headers_are_named(tmp_path):
    """``.vol`` files as other tools write them: a header written big-endian (a Java or MATLAB
    ``'ieee-be'`` writer), Mitsuba 0.6's uint8 encoding 3, a version byte 2. rcq said "encoding 16777216 is
    not supported", "encoding 3 is not supported (only 1 = float32)" and "is not a Mitsuba .vol file
    (version 3)". Now the big-endian header is named with the grid it reads as, the encoding with its
    Mitsuba 0.6 name, the version byte with its value, each with what to do."""
    import struct

    from rcq.errors import SceneError
    from rcq.io.volfile import check_vol, write_vol

    good = tmp_path / "good.vol"
    write_vol(str(good), np.ones((2, 3, 4), np.float32))
    raw = good.read_bytes()
    cases = {"be.vol": (raw[:4] + struct.pack(">iiiii", 1, 4, 3, 2, 1) + raw[24:],
                        r"its header is big-endian \(read so: encoding 1, a 4x3x2x1 grid\).*write it little-endian"),
             "u8.vol": (raw[:4] + struct.pack("<i", 3) + raw[8:],
                        r"encoding 3 \(uint8, a Mitsuba 0\.6 encoding\) is not supported.*convert the data to float32"),
             "v2.vol": (raw[:3] + b"\x02" + raw[4:], r"its version byte is 2, and Mitsuba 3 reads version 3 only")}
    assert check_vol(str(good)) == (4, 3, 2, 1)
    for name, (data, said) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(SceneError, match=said):
            check_vol(str(tmp_path / name))


def test_an_mgh_scans_nan_warning_does_not_name_a_nifti_reader(tmp_path):
    """A FreeSurfer ``.mgz`` float map with a NaN and an Inf (nibabel writes it): read as 0 with the warning
    "... read as 0, as ITK's NIfTI reader makes them", naming a reader of another format. Now: "as rcq reads
    a NIfTI file's (ITK's NIfTI reader makes them so)"; a NIfTI file's warning is as before."""
    import nibabel as nib

    from rcq.io.readers import read_scan

    d = np.ones((6, 5, 4), np.float32)
    d[1, 2, 3], d[0, 0, 0] = np.nan, np.inf
    nib.save(nib.MGHImage(d, np.eye(4)), str(tmp_path / "m.mgz"))
    nib.save(nib.Nifti1Image(d, np.eye(4)), str(tmp_path / "m.nii.gz"))
    for name, said in (("m.mgz", "as rcq reads a NIfTI file's (ITK's NIfTI reader makes them so)"),
                       ("m.nii.gz", "as ITK's NIfTI reader makes them (")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            scan = read_scan(str(tmp_path / name))
        msgs = [str(w.message) for w in caught]
        assert np.isfinite(scan.data).all() and scan.data.min() == 0.0
        assert any("1 NaN and 1 Inf voxels" in m and said in m for m in msgs), msgs
