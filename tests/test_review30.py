r"""Review 30: small follow-ups. DICOM's Pixel Padding Value read; ``rcq sweep``'s opacity EXRs marked;
``rcq_exact`` taking Mitsuba's integrator properties; ``pre``'s classified grid kept for two views. Each
test's docstring says what the user did, what happened before and what happens now, with the numbers."""

from __future__ import annotations

import json
import locale

import numpy as np
import pytest


def _ct(n=32, nz=6, pad=-2000):
    """test_review22's CT phantom (air in the field of view, a body, a bone rod, ``pad`` outside), smaller."""
    from tests.test_review22 import _ct as phantom

    return phantom(n=n, nz=nz, pad=pad)


def _dicom_series(folder, data, tags=()):
    """``data`` (Z, Y, X) as a DICOM CT series in ``folder``, each slice carrying ``tags``."""
    import SimpleITK as sitk

    folder.mkdir()
    uid = "1.2.826.0.1.3680043.2.1125.1.30"
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    saved = locale.setlocale(locale.LC_ALL)
    try:
        for k in range(data.shape[0]):
            sl = sitk.GetImageFromArray(data[k])
            sl.SetSpacing((0.7, 0.7))
            for tag, value in (("0008|0060", "CT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                               ("0020|0037", "1\\0\\0\\0\\1\\0"), ("0020|0032", f"0\\0\\{2.0 * k}"),
                               ("0020|0013", str(k + 1)), ("0008|0018", f"{uid}.3.{k + 1}")) + tuple(tags):
                sl.SetMetaData(tag, value)
            writer.SetFileName(str(folder / f"s{k}.dcm"))
            writer.Execute(sl)
    finally:
        locale.setlocale(locale.LC_ALL, saved)
    return str(folder)


@pytest.mark.parametrize("pad", [-2000, -3024])
def test_a_dicom_cts_pixel_padding_value_is_left_out_of_its_reported_range(tmp_path, pad):
    r"""A radiologist's CT series comes padded outside its field of view with -2000 (or -3024), which the
    files say in their Pixel Padding Value (0028,0120); they run ``rcq scene ct/ -o ct.xml``. Before: the
    tag was not read, and a padding above -3100 passed for data: the scene's comment said "values -2000 to
    1200" (-3024 to 1200), and a TF's warning "the data spans [-2000, 1200]". Now: "values -1000 to 1200;
    20.7% of the voxels hold -2000, the scanner's padding, left out of that range", and the warning "the
    data spans [-1000, 1200] (and 20.7% of the voxels hold -2000, ...)". The same data without the tag
    reads as before (-2000 is a value a CT can hold)."""
    from rcq.io.readers import read_scan
    from rcq.optics import transfer
    from rcq.scan import check
    from rcq.scan.render import prepare

    data = _ct(pad=pad)
    folder = _dicom_series(tmp_path / "ct", data, (("0028|0120", str(pad)),))
    scan = read_scan(folder)
    assert scan.padding == (float(pad), float(pad))
    said = prepare(scan, res=8, warn=lambda *a, **k: None).comment()
    share = 100 * np.mean(data == pad)
    assert f"values -1000 to 1200; {share:.3g}% of the voxels hold {pad}, the scanner's padding" in said, said
    tf = transfer.from_json({"type": "linear", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]]})
    lines = check.tf_warnings(scan.data, tf, padding=scan.padding)
    assert lines and all(f"the data spans [-1000, 1200] (and {share:.3g}% of the voxels hold {pad}" in w
                         for w in lines), lines
    plain = read_scan(_dicom_series(tmp_path / "plain", data))
    assert plain.padding is None
    assert check.range_text(plain.data, plain.padding) == f"values {pad} to 1200"


def test_a_pixel_padding_range_and_a_rare_deep_padding_are_left_out(tmp_path):
    r"""Two CT series whose files name their padding. One pads with -32768 in only a few corner voxels
    (0.05 %, under the 0.1 % that rcq's guess needs), its Pixel Padding Value (0028,0120) -32768; ``rcq
    render ct/ -o ct.png`` with the default preset. Before: the tag was not read, the minimum -32768 taken
    for data, and ``auto`` picked ``mr-generic`` (its percentile ramp lights the air). Now: the padding is
    left out, ``auto`` picks ``ct-bone``. The other pads with a range of values, -2048 to -2025 (Pixel
    Padding Value -2048, Pixel Padding Range Limit (0028,0121) -2025); before:
    "values -2048 to 1200", now "values -1000 to 1200; 20.7% of the voxels hold -2048 to -2025, the
    scanner's padding, ..."."""
    from rcq.io.readers import read_scan
    from rcq.scan import check, presets

    data = _ct(pad=-1000)
    data[0, 0, :3] = -32768  # 3 of the 6144 voxels, in one slice's corner
    share = np.mean(data == -32768)
    assert share < 0.001
    folder = _dicom_series(tmp_path / "deep", data, (("0028|0120", "-32768"),))
    scan = read_scan(folder)
    assert not presets.looks_like_ct(scan.data)  # the guess alone: too few voxels for a padding
    assert presets.looks_like_ct(scan.data, scan.padding)
    assert presets.load("auto", scan.data, scan.padding).name == "ct-bone"

    hu = _ct(pad=-2048)
    rng = np.random.default_rng(0)
    out = hu == -2048
    hu[out] = -2048 + rng.integers(0, 24, size=int(out.sum()))
    folder = _dicom_series(tmp_path / "range", hu, (("0028|0120", "-2048"), ("0028|0121", "-2025")))
    scan = read_scan(folder)
    assert scan.padding == (-2048.0, -2025.0)
    assert int(scan.data.min()) == -2048
    text = check.range_text(scan.data, scan.padding)
    assert text.startswith(f"values -1000 to 1200; {100 * out.mean():.3g}% of the voxels hold -2048 to -2025, "
                           "the scanner's padding"), text


def test_sweep_marks_its_opacity_exrs_as_render_does(tmp_path, capsys):
    r"""The user sweeps a scene with the opacity AOV, ``rcq sweep iso.xml --param order=pre,post --raycast
    opacity_aov=true -D res=16 -o sw`` (or the AOV swept as ``--param opacity_aov=true``), to composite the
    images later. Before: each ``<config>.exr`` (and ``reference.exr``) held RGBA, the A raycast's opacity
    AOV, without the ``rcqAlphaIsOpacity`` header mark that ``rcq render`` writes: read back
    (:func:`rcq.io.images.read_exr_alpha`) as marked = False, an alpha the colour is premultiplied by
    (OpenEXR's convention), which it is not. Now every such EXR is marked, as ``rcq render``'s; a sweep
    without the AOV (RGB EXRs) carries no mark."""
    from rcq import cli
    from rcq.io import images
    from tests.conftest import scene_path

    out = tmp_path / "sw"
    argv = ["sweep", scene_path("iso.xml"), "--param", "opacity_aov=true,false", "--reference",
            "opacity_aov=true", "-D", "res=16", "-o", str(out)]
    assert cli.main(argv) == 0, capsys.readouterr()
    rec = json.loads((out / "results.json").read_text(encoding="utf-8"))
    seen = set()
    for r in rec["records"]:
        path = str(out / f"{r['name']}.exr")
        alpha, marked = images.read_exr_alpha(path)
        aov = r["config"]["opacity_aov"] in (True, "true")
        seen.add(aov)
        assert (alpha is not None) == aov and marked == aov, (r["name"], alpha is None, marked)
    assert seen == {True, False}
    alpha, marked = images.read_exr_alpha(str(out / "reference.exr"))
    assert alpha is not None and marked


def test_rcq_exact_takes_mitsubas_integrator_properties(tmp_path):
    r"""The user switches a volpath (or raycast) scene to the exact reference, ``<integrator
    type="rcq_exact">``, keeping its ``<integer name="block_size" value="16"/>`` (or ``timeout``,
    ``samples_per_pass``, ``hide_emitters``), all of which Mitsuba's own integrators and ``raycast`` take.
    Before: refused, "rcq_exact: takes no options (got 'block_size')". Now: ``block_size``, ``timeout`` and
    ``samples_per_pass`` are left to Mitsuba (the image equals the one without them, 0 difference), and
    ``hide_emitters=true`` leaves the environment seen through the volume out, as volpath and raycast do
    (absorb.xml at 16^2: 0 everywhere, against a mean of 0.59 without); ``hide_emitters`` given as a
    string is refused by name; an unknown option is still refused."""
    import mitsuba as mi

    from rcq.errors import OptionError
    from rcq.io.scene import load_scene_with
    from tests.conftest import scene_path

    scene = load_scene_with(scene_path("absorb.xml"), {"res": 16, "spp": 2})

    def render(**props):
        integ = mi.load_dict({"type": "rcq_exact", **props})
        return np.array(mi.render(scene, integrator=integ, seed=3))

    plain = render()
    assert plain.mean() > 0.1
    for props in ({"block_size": 16}, {"timeout": 100.0}, {"samples_per_pass": 2}, {"hide_emitters": False}):
        assert np.array_equal(render(**props), plain), props
    hidden = render(hide_emitters=True)
    assert hidden.shape == plain.shape and not hidden.any()
    with pytest.raises((OptionError, RuntimeError), match="hide_emitters"):
        render(hide_emitters="yes")
    with pytest.raises((OptionError, RuntimeError), match="takes no options.*'sample_count'"):
        render(sample_count=4)


def _two_view_scene(n=20, res=24):
    import mitsuba as mi

    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32)
    c = (n - 1) / 2
    data = np.clip(100 - 10 * np.sqrt((x - c) ** 2 + (y - c) ** 2 + (z - c) ** 2), 0, 100).astype(np.float32)

    def sensor(origin):
        return {"type": "perspective", "fov": 40,
                "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0]),
                "sampler": {"type": "independent", "sample_count": 1},
                "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}

    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "order": "pre", "shading": "phong", "tf": "window", "tf_lo": 40.0,
                       "tf_hi": 70.0, "tf_alpha": 0.5, "tf_color": [1.0, 0.8, 0.6]},
        "s0": sensor([0.4, 2.4, 3.0]), "s1": sensor([3.0, 0.5, -1.5]),
        "sun": {"type": "directional", "direction": [-0.4, -1, -0.6], "irradiance": 1.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": mi.ScalarTransform4f().scale(2).translate([-0.5] * 3)}}},
    })


def test_pre_shaded_renders_of_two_sensors_in_turn_keep_both_classified_grids(monkeypatch):
    r"""An animator renders two cameras of one ``order="pre"``, ``shading="phong"`` scene in turn,
    ``mi.render(scene, sensor=0)``, ``sensor=1``, ``sensor=0``, ... (a stereo pair, a preview beside the
    shot). The classified grid is shaded for one view, and was kept for one only: every switch classified
    the grid again (this scene at 96^3 and 64^2, 2 CPU cores: 142 ms a render against 16 ms for one camera;
    here 5 renders classified 5 times). Now the last two views' classified grids (and their empty-space
    flags) are kept, 16 bytes per padded voxel more for the second: 11 ms a render (10 ms for one camera);
    here 5 renders classify twice, and every image is bit for bit the one a fresh integrator renders for
    that camera. A change of anything else (the TF, the light) still frees the kept grids first."""
    import mitsuba as mi

    import rcq.renderer as renderer

    scene = _two_view_scene()
    fresh = [np.array(mi.render(scene, integrator=mi.load_dict({"type": "raycast", "order": "pre",
                                                                 "shading": "phong", "tf": "window",
                                                                 "tf_lo": 40.0, "tf_hi": 70.0, "tf_alpha": 0.5,
                                                                 "tf_color": [1.0, 0.8, 0.6]}),
                                sensor=k, seed=0)) for k in (0, 1)]
    assert np.abs(fresh[0] - fresh[1]).max() > 0.01
    built = []
    classify = renderer.classified_lookup
    monkeypatch.setattr(renderer, "classified_lookup", lambda *a, **k: built.append(1) or classify(*a, **k))
    for k in (0, 1, 0, 1, 0):
        img = np.array(mi.render(scene, sensor=k, seed=0))
        assert np.array_equal(img, fresh[k]), k
    assert len(built) == 2, len(built)
    # another TF, another light: a new family, the kept views freed first; a refusal for memory with
    # another view held is tried again alone (as when one grid was kept)
    cache = renderer.Cache()
    for view in "abc":
        cache.get("tf1" + view, lambda v=view: v, family="tf1")
    assert [e[1] for e in cache._entries] == ["tf1b", "tf1c"]
    assert cache.get("tf2a", lambda: "x", family="tf2") == "x" and len(cache._entries) == 1
    from rcq.errors import OptionError

    held = []

    def build():
        if cache._entries:
            raise OptionError("order='pre' classifies ... GiB are available")
        held.append(1)
        return "y"

    assert cache.get("tf2b", build, family="tf2") == "y" and held and len(cache._entries) == 1


def test_a_pixel_padding_value_is_taken_through_the_rescale(tmp_path):
    r"""The tag holds a stored value, before Rescale Slope and Intercept (as PACS CTs store HU + 1024 with
    intercept -1024): Pixel Padding Value -976 is -2000 HU. ``rcq scene ct/`` says "values -1000 to 1200;
    20.7% of the voxels hold -2000, the scanner's padding" (before: "values -2000 to 1200")."""
    from rcq.io.readers import read_scan
    from rcq.scan import check

    hu = _ct(pad=-2000)
    folder = _dicom_series(tmp_path / "ct", (hu + 1024).astype(np.int16), (("0028|0120", "-976"),))
    tag, old, new = b"\x28\x00\x52\x10", b"0 ", b"-1024 "  # Rescale Intercept, implicit VR little endian
    for path in (tmp_path / "ct").iterdir():
        raw = path.read_bytes()
        at = tag + len(old).to_bytes(4, "little") + old
        assert raw.count(at) == 1
        path.write_bytes(raw.replace(at, tag + len(new).to_bytes(4, "little") + new))
    scan = read_scan(folder)
    assert int(scan.data.min()) == -2000 and scan.padding == (-2000.0, -2000.0)
    assert check.range_text(scan.data, scan.padding).startswith(
        f"values -1000 to 1200; {100 * np.mean(hu == -2000):.3g}% of the voxels hold -2000, the scanner's padding")
