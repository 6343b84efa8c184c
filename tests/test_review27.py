r"""A researcher's review of rcq's reports (``rcq compare``, ``rcq precision``, ``rcq fit``) on their own
scenes and target images: the numbers checked against an independent computation, target images in odd
formats and sizes. Each test's docstring says what the user did, what happened before and what happens
now, with the numbers measured."""

from __future__ import annotations

import json

import numpy as np

from rcq.cli import main
from tests.conftest import homogeneous_cube_xml


def test_compare_res_sets_the_longer_side_and_keeps_the_films_aspect_ratio(tmp_path, capsys, monkeypatch):
    """A user runs ``rcq compare scene.xml --res 16`` on a scene whose film is 64x32 (no ``res`` default),
    and another whose film is 24x48. Before, both films were made 16x16 (the report said "at 16x16",
    ``compare.json``'s key: film [16, 16]): the view stretched, a different image from the scene's. Now
    ``--res`` is the longer side and the aspect ratio is kept: 16x8 and 8x16 (the loaded films, and the
    report's line). A scene with a ``res`` default whose film is ``$res`` x ``$res`` stays square."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the film and the line are checked
    # here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    from rcq.io.scene import load_scene_with

    wide = homogeneous_cube_xml(tmp_path / "wide.xml", width=64, height=32)
    tall = homogeneous_cube_xml(tmp_path / "tall.xml", width=24, height=48)
    assert list(load_scene_with(wide, size=16).sensors()[0].film().size()) == [16, 8]
    assert list(load_scene_with(tall, size=16).sensors()[0].film().size()) == [8, 16]
    odd = homogeneous_cube_xml(tmp_path / "odd.xml", width=100, height=1)  # a line camera keeps one row
    assert list(load_scene_with(odd, size=16).sensors()[0].film().size()) == [16, 1]
    text = (tmp_path / "wide.xml").read_text(encoding="utf-8")
    (tmp_path / "named.xml").write_text(text.replace('<scene version="3.0.0">', '<scene version="3.0.0">'
                                                     '<default name="w" value="60"/>').replace('"64"', '"$w"'),
                                        encoding="utf-8")
    # a $name width: read from the scene's default, or from -D
    assert list(load_scene_with(str(tmp_path / "named.xml"), size=12).sensors()[0].film().size()) == [12, 6]
    assert list(load_scene_with(str(tmp_path / "named.xml"), {"w": 16}, size=12).sensors()[0].film().size()) \
        == [6, 12]
    out = tmp_path / "cmp"
    # (session 37: --res 8, was 16, for the default run's time, 3.0 s cold: the same longer side rule, 8x4)
    assert main(["compare", wide, "-o", str(out), "--quick", "--res", "8"]) in (0, 1)
    said = capsys.readouterr().out
    assert json.loads((out / "compare.json").read_text(encoding="utf-8"))["key"]["film"] == [8, 4]
    assert "at 8x4" in said, said


def test_a_fit_target_exr_with_alpha_is_taken_over_black_or_refused(tmp_path, capsys):
    """The user cut their target out as an EXR (R, G, B premultiplied by A, OpenEXR's convention; A 0 on
    the left 6 columns, colour 0 there) and ran ``rcq fit demo cut.exr -D res=16``. Before: the alpha was
    dropped without a word and the fit ran on the black R, G, B against a render over demo's sky (a PNG
    cut-out was refused). Now, consistently for EXR and PNG: refused where the scene's background is not
    black (demo's constant sky), naming the file and the 96 of 256 pixels not opaque; taken as the picture
    over black where the scene has no environment (EXR: R, G, B as they are, 0.5 where A = 1; PNG: the
    linear colour times its straight alpha, 0.5 * 0.5). rcq render's own EXR with raycast's opacity AOV
    as A (its colour over the sky already, opacity below 1 on all 256 pixels) is marked in its header
    and read as before."""
    import imageio.v3 as iio
    import pytest

    from rcq.analysis import fit
    from rcq.io import images as io
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    rgba = np.full((16, 16, 4), 0.5, np.float32)
    rgba[..., 3] = 1.0
    rgba[:, :6] = 0.0
    io.write_exr(str(tmp_path / "cut.exr"), rgba)
    with pytest.raises(fit.OptionError, match=r"cut.exr.*96 of 256 pixels not fully opaque.*premultiplied"):
        fit.read_targets([str(tmp_path / "cut.exr")], [sensor])
    assert main(["fit", "demo", str(tmp_path / "cut.exr"), "-D", "res=16", "-o", str(tmp_path / "out"),
                 "--iterations", "1", "-q"]) == 2
    assert "not fully opaque" in capsys.readouterr().err
    t = fit.read_targets([str(tmp_path / "cut.exr")], [sensor], black_background=True)[0]
    assert t.shape == (16, 16, 3) and t[0, 0, 0] == 0.0 and t[0, 10, 0] == 0.5
    png = np.full((16, 16, 4), 255, np.uint8)
    png[:, :6, 3] = 128
    iio.imwrite(tmp_path / "cut.png", png)
    t = fit.read_targets([str(tmp_path / "cut.png")], [sensor], black_background=True)[0]
    assert abs(t[0, 0, 0] - 128 / 255) < 1e-6 and t[0, 10, 0] == 1.0
    assert main(["render", "demo", "-D", "res=16", "--raycast", "opacity_aov=true", "-o",
                 str(tmp_path / "own.exr"), "-q"]) == 0
    alpha, marked = io.read_exr_alpha(str(tmp_path / "own.exr"))
    assert marked and np.count_nonzero(alpha < 1) > 100
    own = fit.read_targets([str(tmp_path / "own.exr")], [sensor])[0]
    assert np.array_equal(own, io.read_exr(str(tmp_path / "own.exr"))[..., :3])


def _padded_ct(path):
    """A CT-like scan (Hounsfield units) of 24x32x32 voxels: air -1000, a soft-tissue cylinder 40 with a bone
    core 700, and outside the scanner's circular field of view the padding value -32768 (30.1 % of the
    voxels), as DICOM's Pixel Padding Value fills it."""
    z, y, x = np.mgrid[0:24, 0:32, 0:32]
    r = np.hypot(x - 15.5, y - 15.5)
    d = np.full((24, 32, 32), -1000, np.int16)
    d[r < 8], d[r < 4], d[r > 15] = 40, 700, -32768
    np.save(path, d)
    return str(path)


def test_a_scans_reported_range_leaves_the_scanners_padding_out(tmp_path):
    """The user's CT has -32768 outside the scanner's field of view (30.1 % of the voxels) and they run
    ``rcq scene ct.npy -o ct.xml``, then ``rcq render ct.npy --tf tf.json`` with a TF written for data
    scaled to [0, 1]. Before: the scene's comment said "values -32768 to 700" and the warning "the data
    spans [-32768, 700]": the padding, not the scan. Now: "values -1000 to 700; 30.1% of the voxels hold
    -32768, the scanner's padding, left out of that range", and the warning "the data spans [-1000, 700]
    (and 30.1% of the voxels hold -32768, ...)". A scan without such a padding (its minimum -1000) reads as
    before."""
    from rcq.optics import transfer
    from rcq.scan import check
    from rcq.scan.render import prepare

    ct = _padded_ct(tmp_path / "ct.npy")
    said = prepare(ct, res=8, warn=lambda *a, **k: None).comment()
    assert "values -1000 to 700; 30.1% of the voxels hold -32768, the scanner's padding" in said, said
    data = np.load(ct)
    tf = transfer.from_json({"type": "linear", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]]})
    lines = check.tf_warnings(data, tf)
    assert lines and all("the data spans [-1000, 700] (and 30.1% of the voxels hold -32768" in w for w in lines), \
        lines
    plain = np.where(data == -32768, -1000, data).astype(np.int16)
    assert check.own_range(plain) == (-1000.0, 700.0, None, 0.0)
    assert check.range_text(plain) == "values -1000 to 700"


def _extrema_by_boxes(values, k, wrap):
    """Per-block (min, max) over each block and one voxel around it, box by box (the definition)."""
    def index(L):
        out = []
        for b in range(-(-L // k)):
            i = np.arange(b * k - 1, min(b * k + k, L) + 1)
            out.append(i % L if wrap == "repeat" else np.clip(i, 0, L - 1))
        return out
    iz, iy, ix = (index(n) for n in values.shape)
    mn = np.empty((len(iz), len(iy), len(ix)), values.dtype)
    mx = mn.copy()
    for a, z in enumerate(iz):
        for b, y in enumerate(iy):
            for c, x in enumerate(ix):
                box = values[np.ix_(z, y, x)]
                mn[a, b, c], mx[a, b, c] = box.min(), box.max()
    return mn, mx


def test_a_data_fit_rebuilds_only_the_block_bounds_its_skipping_reads(tmp_path):
    """A user fits a density grid (gradients w.r.t. ``sigma_t.data``, ``params.update()`` every iteration,
    physical mode, empty-space skipping on). Each iteration's new data made rcq compute every block's min
    and max afresh (measured at 128^3: 0.030-0.040 s of 0.095-0.128 s per iteration, 2 cores, loaded),
    though physical mode reads the maxima alone, and a density clamped above 0 has no empty block at all.
    Now: the maxima alone (``block_bounds`` holds no minima), none where every voxel is positive (the
    fits of benchmarks/density_tomography.py clamp to [1e-6, 1]), by a reduction about 3x faster at 128^3
    (both bounds, alternated on a loaded 2-core machine: 60.8 -> 19.1 and 99.8 -> 35.4 ms; idle 22 -> 8.5 ms;
    the max alone 13-16 ms loaded), the same values. The skipping stays exact for each iteration's data: the
    image is the one without skipping, and the bounds are those of the boxes, by definition."""
    import drjit as dr
    import mitsuba as mi

    from rcq.march import skip
    from tests.conftest import grid_scene

    rng = np.random.default_rng(3)
    for shape in [(1, 1, 1), (3, 17, 9), (16, 16, 16), (9, 8, 25)]:
        v = rng.normal(size=shape).astype(np.float32)
        for wrap in ("clamp", "repeat", "mirror"):
            for k in (8, 3):
                got, want = skip._block_extrema(v, k, wrap), _extrema_by_boxes(v, k, wrap)
                assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]), (shape, wrap, k)

    z, y, x = np.mgrid[0:32, 0:32, 0:32] / 31.0
    blob = np.maximum(0, 1 - ((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.04).astype(np.float32)
    for data, positive in ((blob, False), (blob + 1e-3, True)):
        scene = mi.load_dict(grid_scene(data, res=(16, 16)))
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        renderer = scene.integrator().renderer
        for it in range(2):  # new data each iteration, a gradient taken
            params[key] = mi.TensorXf(np.asarray(params[key]) * 0.9)
            params.update()
            dr.enable_grad(params[key])
            img = mi.render(scene, params, spp=1, seed=it)
            dr.backward(dr.mean(img))
            grid = renderer.grids(scene)[0]
            assert (8, "clamp") not in grid.block_bounds, list(grid.block_bounds)  # no minima computed
            assert ((8, "clamp", "max") in grid.block_bounds) != positive, list(grid.block_bounds)
            if not positive:  # the corner blocks are empty: skipped
                assert np.count_nonzero(grid.block_bounds[(8, "clamp", "max")] <= 0) >= 8
            assert np.all(np.isfinite(np.asarray(dr.grad(params[key]))))
        skipped = np.asarray(mi.render(scene, spp=1, seed=5))
        renderer.set_options(empty_space_skipping=False)
        assert np.array_equal(skipped, np.asarray(mi.render(scene, spp=1, seed=5)))


HOMOGENEOUS_SCATTERING = """<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="directional"><vector name="direction" value="-0.5, -1, -0.3"/>
        <rgb name="irradiance" value="3.0"/></emitter>
    <shape type="cube"><bsdf type="null"/>
        <medium type="homogeneous" name="interior">
            <float name="sigma_t" value="1.5"/><float name="albedo" value="0.8"/>
            <phase type="hg"><float name="g" value="0.3"/></phase>
        </medium>
    </shape>
</scene>"""


def test_compares_volpath_reference_samples_a_homogeneous_scattering_medium_finely(tmp_path, capsys, monkeypatch):
    """The user compares a cube of homogeneous scattering medium (sigma_t 1.5, albedo 0.8, HG g 0.3, a sun)
    with ``rcq compare cube.xml --quick --res 16``. The volpath rows were measured against raycast at
    f = 16, whose one voxel (the cube's box) took 16 samples across: its image mean came out 1.19 % below
    volpath's (max_depth 2, 24 x 512 spp at 24^2: +-0.044 %); at f = 32 0.29 %, at 64 0.05 %: the
    sampling rate (error ~ f^-2), not a bias nor the multiple scattering (volpath scatters once there).
    volpath's error floored at that gap. Now the reference (and the agreement) take f = 64 where a
    scattering volume is under 16 voxels across, and the report says so, with the reference's mean against
    half its rate (f = 32: +0.24 %). Checked here against volpath itself at 16^2 (8 x 256 spp)."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the reference is checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    import mitsuba as mi

    from rcq.analysis.compare import _raycast
    from rcq.io.scene import load_scene_with, render

    path = tmp_path / "cube.xml"
    path.write_text(HOMOGENEOUS_SCATTERING, encoding="utf-8")
    scene = load_scene_with(str(path))
    volpath = mi.load_dict({"type": "volpath", "max_depth": 2})
    v = np.mean([render(scene, integrator=volpath, spp=256, seed=100 + s).mean() for s in range(8)])
    share = {f: render(scene, integrator=_raycast(f), spp=4, seed=0).mean() / v - 1 for f in (16.0, 64.0)}
    assert share[16.0] < -0.006 and abs(share[64.0]) < 0.5 * abs(share[16.0]), share  # volpath: +-0.2 % noise
    out = tmp_path / "cmp"
    assert main(["compare", str(path), "-o", str(out), "--quick", "--res", "16"]) == 0
    said = capsys.readouterr().out
    ref = json.loads((out / "compare.json").read_text(encoding="utf-8"))["volpath_reference"]
    assert ref["f"] == 64 and ref["few_voxels"] == 1 and 0 < ref["relative_mean_difference"] < 0.005, ref
    assert "volpath rows' reference: raycast f=64 (a scattering volume 1 voxel(s) across" in said, said


def test_a_phone_jpeg_target_is_read_the_way_up_it_is_shown(tmp_path):
    """The user's target is a JPEG from a phone: stored sideways with EXIF Orientation 6 (rotate 90
    degrees clockwise to show), as phones write it. Every viewer shows its red band on the right; ``rcq
    fit`` read the stored pixels (the band at the top: mean red 243 on the top 4 rows, 64 in the right 4
    columns), and for a non-square target refused the size the user sees as the film's. Now it is read as
    shown: the band in the right columns (243), none at the top (64)."""
    from PIL import Image

    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    stored = np.zeros((16, 16, 3), np.uint8)
    stored[:4, :, 0] = 255  # red along the top, as stored
    im = Image.fromarray(stored)
    exif = im.getexif()
    exif[0x0112] = 6  # Orientation: rotate 90 degrees clockwise to display
    im.save(tmp_path / "phone.jpg", exif=exif, quality=100)
    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    t = fit.read_targets([str(tmp_path / "phone.jpg")], [sensor])[0]
    red = t[..., 0]
    assert red[:, -4:].mean() > 0.8 and red[:4, :12].mean() < 0.05, (red[:, -4:].mean(), red[:4, :12].mean())


def test_a_blender_multilayer_exr_target_is_read_by_its_combined_pass(tmp_path):
    """The user renders the target in Blender and saves it as a multi-layer EXR (channels
    ``ViewLayer.Combined.R/G/B/A``, ``ViewLayer.Depth.Z``). ``rcq fit`` said "image file ... has no
    Y/RGB/RGBA channels", without naming what it has. Now the Combined pass is the picture (R, G, B 0.1,
    0.2, 0.3 read back), its A the alpha (0.9 here: refused under demo's sky as any cut-out is); an EXR
    of several RGB layers and no Combined is refused naming them, and one with none names its channels."""
    import OpenEXR
    import pytest

    from rcq.analysis import fit
    from rcq.errors import RcqError
    from rcq.io import images as io
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def exr(name, channels):
        with OpenEXR.File(header, {k: np.full((16, 16), v, np.float32) for k, v in channels.items()}) as f:
            f.write(str(tmp_path / name))
        return str(tmp_path / name)

    combined = {"ViewLayer.Combined.R": 0.1, "ViewLayer.Combined.G": 0.2, "ViewLayer.Combined.B": 0.3}
    path = exr("blender.exr", {**combined, "ViewLayer.Combined.A": 1.0, "ViewLayer.Depth.Z": 5.0,
                               "ViewLayer.DiffCol.R": 1, "ViewLayer.DiffCol.G": 1, "ViewLayer.DiffCol.B": 1})
    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    t = fit.read_targets([path], [sensor])[0]
    assert np.allclose(t[0, 0], [0.1, 0.2, 0.3]), t[0, 0]
    cut = exr("cut.exr", {**combined, "ViewLayer.Combined.A": 0.9})
    with pytest.raises(fit.OptionError, match="256 of 256 pixels not fully opaque"):
        fit.read_targets([cut], [sensor])
    two = exr("two.exr", {"A.Diffuse.R": 1, "A.Diffuse.G": 1, "A.Diffuse.B": 1,
                          "A.Gloss.R": 1, "A.Gloss.G": 1, "A.Gloss.B": 1})
    with pytest.raises(RcqError, match=r"several RGB layers \(A.Diffuse, A.Gloss\)"):
        io.read_exr(two)
    with pytest.raises(RcqError, match=r"no Y/RGB/RGBA channels \(its channels: Depth.Z\)"):
        io.read_exr(exr("depth.exr", {"Depth.Z": 1.0}))


def test_a_palette_png_targets_transparent_colour_is_its_alpha(tmp_path):
    """The user's target is a palette PNG (an indexed-colour export, two colours) whose first colour is
    marked transparent (PNG's tRNS chunk), e.g. a cut-out saved by an image editor. ``rcq fit`` read it as
    opaque RGB (imageio applies the palette and drops the tRNS): the transparent half came in as solid red,
    fitted against demo's sky without a word, where an RGBA PNG cut-out is refused. Now the transparency is
    its alpha: refused alike under demo's sky (128 of 256 pixels), over black for a scene without an
    environment (the transparent half 0, the blue half blue); an RGB PNG with a transparent colour key alike."""
    import pytest
    from PIL import Image

    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    index = np.zeros((16, 16), np.uint8)
    index[:, 8:] = 1
    im = Image.fromarray(index, "P")
    im.putpalette([255, 0, 0, 0, 0, 255])
    im.save(tmp_path / "cut.png", transparency=0)
    rgb = Image.fromarray(np.where(index[..., None] == 1, [0, 0, 255], [255, 0, 0]).astype(np.uint8))
    rgb.save(tmp_path / "key.png", transparency=(255, 0, 0))
    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    for name in ("cut.png", "key.png"):
        with pytest.raises(fit.OptionError, match="128 of 256 pixels not fully opaque"):
            fit.read_targets([str(tmp_path / name)], [sensor])
        t = fit.read_targets([str(tmp_path / name)], [sensor], black_background=True)[0]
        assert np.array_equal(t[0, 0], [0, 0, 0]) and np.array_equal(t[0, 15], [0, 0, 1]), (name, t[0, 0], t[0, 15])


def test_compares_sample_bound_counts_an_envmaps_scale(tmp_path):
    """The user compares a scene lit by an ``envmap`` of texels 0.5 with ``scale`` 4 (radiance 2 in every
    direction). The agreement test's floor, one volpath sample's largest radiance over the samples, read
    the texels alone: ``sample_bound`` 0.5, a quarter of what a sample that escapes carries (2.0), so the
    test was stricter than its own bound allows. Now 2.0: the envmap's largest texel times its scale."""
    import mitsuba as mi

    from rcq.analysis.compare import sample_bound
    from rcq.io import images as io
    from tests.conftest import grid_scene

    io.write_exr(str(tmp_path / "sky.exr"), np.full((8, 16, 3), 0.5, np.float32))
    d = grid_scene(np.ones((4, 4, 4), np.float32))
    d["sky"] = {"type": "envmap", "filename": str(tmp_path / "sky.exr"), "scale": 4.0}
    scene = mi.load_dict(d)
    grid = mi.load_dict({"type": "raycast"}).renderer.grids(scene)[0]
    assert abs(sample_bound(scene, grid) - 2.0) < 1e-3, sample_bound(scene, grid)


def test_a_luminance_chroma_exr_target_is_refused_not_read_grey(tmp_path):
    """The user's target EXR was saved with OpenEXR's luminance/chroma encoding (channels Y, RY, BY, an
    option of several EXR writers). ``rcq fit`` read its Y alone: a colour picture became a grey target
    (shape (16, 16, 1)), fitted in luminance without a word. Now refused, naming the channels and what to
    do; a grey EXR (Y alone) is read as before."""
    import OpenEXR
    import pytest

    from rcq.analysis import fit
    from rcq.io import images as io
    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": np.full((16, 16), .5, np.float32), "RY": np.full((16, 16), .1, np.float32),
                               "BY": np.full((16, 16), -.1, np.float32)}) as f:
        f.write(str(tmp_path / "yc.exr"))
    sensor = load_scene(scene_path("demo.xml"), res=16).sensors()[0]
    with pytest.raises(io.RcqError, match=r"luminance/chroma EXR \(channels Y, RY, BY"):
        fit.read_targets([str(tmp_path / "yc.exr")], [sensor])
    io.write_exr(str(tmp_path / "grey.exr"), np.full((16, 16, 1), .5, np.float32))
    assert fit.read_targets([str(tmp_path / "grey.exr")], [sensor])[0].shape == (16, 16, 1)


def test_compares_res_scales_the_crop_window_of_a_film_sized_by_res(tmp_path):
    """The user's scene sizes its film by a ``res`` default (width and height ``$res``, 64) and renders a
    crop window of it (offset 16, 16, size 32 x 32). ``rcq compare scene.xml --res 16`` set ``res=16`` and
    kept the window: Mitsuba refused the scene ('Invalid crop window specification ... > size(16, 16)').
    Now the window is scaled with the film, as for a film of fixed size: offset 4, 4, size 8 x 8."""
    from rcq.io.scene import load_scene_with

    crop = ('<integer name="crop_offset_x" value="16"/><integer name="crop_width" value="32"/>'
            '<integer name="crop_offset_y" value="16"/><integer name="crop_height" value="32"/>')
    homogeneous_cube_xml(tmp_path / "s.xml", film=crop)
    text = (tmp_path / "s.xml").read_text(encoding="utf-8")
    text = text.replace('<scene version="3.0.0">', '<scene version="3.0.0"><default name="res" value="64"/>')
    text = text.replace('value="8"/><integer name="height" value="8"', 'value="$res"/><integer name="height" '
                        'value="$res"')
    (tmp_path / "s.xml").write_text(text, encoding="utf-8")
    film = load_scene_with(str(tmp_path / "s.xml"), size=16).sensors()[0].film()
    assert list(film.size()) == [16, 16] and list(film.crop_offset()) == [4, 4] and list(film.crop_size()) == [8, 8]


def test_render_of_a_luminance_alpha_film_with_the_opacity_aov_names_its_exr_channels(tmp_path, capsys):
    """The user renders a scene whose film is ``pixel_format="luminance_alpha"`` with ``--raycast
    opacity_aov=true`` to an EXR (to fit against later). The EXR held channels R, G, B that were Y, A and
    the opacity: read back (by rcq fit, or any EXR viewer) as a colour picture whose green is the alpha.
    Now its channels are Y, A and opacity, as the film names them; the Y is the render's, and rcq fit reads
    the file as a grey target."""
    import OpenEXR

    from rcq.io import images as io
    from tests.test_review9 import _scene

    scene = _scene(tmp_path, film='<string name="pixel_format" value="luminance_alpha"/>', res=8)
    out = tmp_path / "o.exr"
    assert main(["render", str(scene), "--raycast", "opacity_aov=true", "-o", str(out), "-q"]) == 0
    capsys.readouterr()
    with OpenEXR.File(str(out)) as f:
        channels = sorted(f.channels())
    assert channels == ["A", "Y", "opacity"], channels
    assert io.read_exr(str(out)).shape == (8, 8, 1)


def test_a_scan_renders_exr_marks_its_opacity_as_not_premultiplied(tmp_path, capsys):
    """The user renders their CT to an EXR (``rcq render ct.npy -o ct.exr``): R, G, B over the background
    and the volume's opacity as A. Unlike an XML scene's EXR (marked since this review), it carried no
    mark, so to any reader its A claimed the colour premultiplied by it. Now the header's
    ``rcqAlphaIsOpacity`` says otherwise, as for ``rcq render scene.xml --raycast opacity_aov=true``."""
    from rcq.io import images as io

    ct = _padded_ct(tmp_path / "ct.npy")
    assert main(["render", ct, "-o", str(tmp_path / "ct.exr"), "--res", "16", "-q"]) == 0
    capsys.readouterr()
    alpha, marked = io.read_exr_alpha(str(tmp_path / "ct.exr"))
    assert alpha is not None and marked
