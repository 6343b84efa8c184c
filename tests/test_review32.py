r"""Review 32: a researcher checks the numbers of rcq's reports (``rcq compare``, ``rcq sweep``, ``rcq fit``)
against an independent computation, on their own scenes and target images. Each test's docstring says what
the user did, what happened before and what happens now, with the numbers."""

from __future__ import annotations

import numpy as np
import pytest

from rcq.analysis import stats


def _absorbing_stacks(rng, *, B=6, spp=64, H=36, W=48, bias=0.0):
    """Batch stacks as ``rcq compare`` makes them for an absorbing medium (albedo 0) in a constant
    environment: volpath's samples are 0 or 1 (a path absorbed or not), so a batch's pixel is
    Binomial(spp, T) / spp; raycast's is T (times 1 + ``bias``) with a small pixel-footprint noise."""
    yy, xx = np.mgrid[0:H, 0:W]
    T = 0.05 + 0.9 * (0.5 + 0.5 * np.sin(xx / 7.0) * np.cos(yy / 5.0))  # transmittance 0.05 .. 0.95
    vp = rng.binomial(spp, T, size=(B, H, W)) / spp
    rc = (T * (1.0 + bias))[None] + 1e-4 * rng.standard_normal((4, H, W))
    return rc, vp


def test_compare_per_pixel_test_holds_its_level_with_few_batches():
    """``rcq compare --quick`` on the user's 48x36 slab (volpath 6 x 64 spp against raycast 4 x 32) said
    ``FAIL: raycast and volpath disagree`` at one pixel (p(pixel, Sidak) = 0.0082), while 8 x 256 spp agreed.

    Cause: the floor's square (a known constant added to each standard error squared) was counted in the
    Welch-Satterthwaite degrees of freedom, so a pixel whose 6 batches happened to lie close together (its
    sample variance far below the true one, the floor dominating) got ~14 degrees of freedom instead of 5:
    the thinnest t tail exactly where the spread was least known. Before: on real renders of such a slab
    (groups drawn from 120 volpath and 40 raycast batches) 17.5 % of agreeing groups failed the per-pixel
    test at level 1 %; on this binomial model 17.3 % at 6 batches, 7.3 % at 8. After (the estimated part's
    degrees of freedom, derived in :mod:`rcq.analysis.stats`): 0.3 % on the renders, 0 % here; a 1 % bias
    of every pixel still fails 100 % of the seeds here (99 % on the renders), a 2 % bias 100 %."""
    fails = {0.0: [], 0.01: [], 0.02: []}
    for bias in fails:
        for seed in range(150 if bias == 0.0 else 40):
            B = 6 if seed % 2 == 0 else 8
            rc, vp = _absorbing_stacks(np.random.default_rng(seed), B=B, bias=bias)
            verdict, _ = stats.agreement(rc, vp, alpha=0.01, floor=1.0 / (B * 64))
            fails[bias].append((verdict.p_pixel <= 0.01, not verdict.passed))
    pixel0, any0 = np.mean(fails[0.0], axis=0)
    assert pixel0 <= 0.02, f"the per-pixel test failed {pixel0:.1%} of agreeing stacks (level 1 %)"
    # four tests since review42's region test (at most 4 % together): 8 of these 150 (5.3 %: the region test 4,
    # which failed 0 of the next 400 seeds' stacks)
    assert any0 <= 0.06, f"the four tests failed {any0:.1%} of agreeing stacks (each at level 1 %)"
    for bias in (0.01, 0.02):
        caught = np.mean(fails[bias], axis=0)[1]
        assert caught >= 0.95, f"a {bias:.0%} bias passed {1 - caught:.0%} of the seeds"


# slow tier (session 34): the default run keeps the per-pixel test's level with compare --quick's few batches (the
# floor's square out of the Welch degrees of freedom, this scene's false FAIL) in
# tests/test_review32.py::test_compare_per_pixel_test_holds_its_level_with_few_batches (a model of the same slab's
# 6 x 64 and 4 x 32 batches, 150 seeds), the statistics of this test's real renders alone in the slow tier
@pytest.mark.slow
def test_compare_quick_on_the_bundled_absorb_scene_agrees():
    """``rcq compare absorb --quick -o DIR`` (the bundled scene, README's example, at the default --res 48):
    before, exit 1, ``FAIL: raycast and volpath disagree``, p(pixel, Sidak) = 0.000296 (max|t| 7.82 over 1899
    values; p(sum t^2) 0.999, p(image mean) 0.521: nothing else saw a difference). The same batches as
    compare's (volpath 6 x 64 spp from seed 10000, raycast at f = 16 without termination 4 x 32 spp from
    seed 0): now p(pixel, Sidak) = 0.246, "agree"."""
    import mitsuba as mi

    from rcq.analysis.batches import render_batches
    from rcq.analysis.compare import sample_bound
    from rcq.io.scene import load_scene_with
    from tests.conftest import scene_path

    scene = load_scene_with(scene_path("absorb.xml"), {}, size=48)
    probe = mi.load_dict({"type": "raycast"})
    grids = probe.renderer.grids(scene)
    probe.renderer.options = probe.renderer.options.with_(samples_per_voxel=16.0, termination=0.0)
    volpath = mi.load_dict({"type": "volpath", "max_depth": -1, "hide_emitters": False})
    vp = render_batches(scene, volpath, batches=6, spp=64, seed0=10_000)
    rc = render_batches(scene, probe, batches=4, spp=32, seed0=0)
    floor = max(sample_bound(scene, g) for g in grids) / (6 * 64)
    verdict, _ = stats.agreement(rc, vp, alpha=0.01, floor=floor)
    assert verdict.passed and verdict.p_pixel > 0.05, verdict
    assert verdict.pixels > 1800 and verdict.max_abs_t > 5, verdict  # the pixel that failed is still tested


def test_welch_degrees_of_freedom_ignore_the_floor():
    """The degrees of freedom are the estimated variances' alone: a floor far above the spread leaves
    them at Welch's value (here B - 1 = 5 with one side exact), where before it raised them towards 1e6."""
    rng = np.random.default_rng(3)
    a = np.full((4, 1, 3), 0.5)  # exact side
    b = 0.5 + 1e-4 * rng.standard_normal((6, 1, 3))
    _, dof, _, _ = stats.welch_t(a, b, floor=1e-2)
    assert np.allclose(dof, 5.0), dof
    _, dof0, _, _ = stats.welch_t(a, b, floor=0.0)
    assert np.allclose(dof, dof0)


def _film_scene(tmp_path, pixel_format: str) -> str:
    """The bundled demo with its film's ``pixel_format`` set, written beside the user's files."""
    from pathlib import Path

    from tests.conftest import scene_path

    text = Path(scene_path("demo.xml")).read_text(encoding="utf-8")
    text = text.replace('<rfilter type="box"/>',
                        f'<rfilter type="box"/><string name="pixel_format" value="{pixel_format}"/>')
    text = text.replace('value="data/demo.vol"', f'value="{scene_path("data/demo.vol")}"')
    path = tmp_path / f"demo_{pixel_format}.xml"
    path.write_text(text, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("pixel_format, channels", [("luminance_alpha", ["A", "Y", "opacity"]),
                                                    ("rgba", ["A", "B", "G", "R", "opacity"]),
                                                    ("luminance", ["Y", "opacity"])])
def test_sweep_names_its_exr_channels_as_the_film_does(tmp_path, capsys, pixel_format, channels):
    """The user sweeps a scene whose film is ``luminance_alpha`` (or ``rgba``, or ``luminance``) with the
    opacity AOV, ``rcq sweep demo_luminance_alpha.xml --param f=1,2 --param opacity_aov=true --reference f=8
    -D res=16 -o sw``, and reads the EXRs with OpenEXR. Before: the luminance_alpha film's Y, A, opacity were
    written as channels R, G, B (a reader saw a colour picture: G the film's alpha, B the opacity), the rgba
    film's R, G, B, A, opacity as R, G, B, C3, C4, the luminance film's Y, opacity as Y, A (the opacity taken
    for an alpha, unmarked); and the sweep's numbers averaged the alpha and opacity in as colour: measured
    on luminance_alpha at 16^2, mean_abs_diff 2.62e-5 (Y, A and opacity averaged) and rmse_vs_reference
    0.544 (the alpha and the opacity taken against the reference's Y) where Y alone gives 5.14e-5 and
    4.75e-5; the PNG coloured. Now the channels carry the film's names, as ``rcq render``'s EXR
    does (Y, A, opacity; R, G, B, A, opacity; Y, opacity), and the numbers are those of the colour alone,
    recomputed here from the EXRs."""
    import json

    import OpenEXR

    from rcq import cli
    from rcq.io import images

    out = tmp_path / "sw"
    argv = ["sweep", _film_scene(tmp_path, pixel_format), "--param", "f=1,2", "--param", "opacity_aov=true",
            "--reference", "f=8", "-D", "res=16", "-o", str(out), "-q"]
    assert cli.main(argv) == 0, capsys.readouterr()
    rec = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    imgs = {}
    for r in rec:
        with OpenEXR.File(str(out / f"{r['name']}.exr")) as f:
            ch = {k: np.asarray(v.pixels, np.float64) for k, v in f.channels().items()}
        flat = {}
        for k, v in ch.items():  # OpenEXR groups R, G, B, A as one RGBA
            flat.update({c: v[..., i] for i, c in enumerate(k)} if v.ndim == 3 else {k: v})
        assert sorted(flat) == channels, (r["name"], sorted(flat))
        imgs[r["name"]] = np.stack([flat[c] for c in (["Y"] if "Y" in flat else ["R", "G", "B"])], axis=-1)
        assert np.all((flat["opacity"] >= 0) & (flat["opacity"] <= 1))
    ref = images.colour(images.read_exr(str(out / "reference.exr"))).astype(np.float64)
    second = rec[1]
    d = np.abs(imgs[second["name"]] - imgs[rec[0]["name"]])
    assert np.isclose(second["mean_abs_diff"], d.mean(), rtol=1e-6), (second["mean_abs_diff"], d.mean())
    assert np.isclose(second["max_abs_diff"], d.max(), rtol=1e-6)
    e = imgs[second["name"]] - ref
    assert np.isclose(second["rmse_vs_reference"], np.sqrt(np.mean(e * e)), rtol=1e-6)
    png = np.asarray(__import__("matplotlib.image", fromlist=["imread"]).imread(str(out / f"{second['name']}.png")))
    if "Y" in channels:  # the PNG of a grey film is grey
        assert np.array_equal(png[..., 0], png[..., 1]) and np.array_equal(png[..., 1], png[..., 2])


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    import struct
    import zlib

    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def _png16(path, a, key=None) -> None:
    """A 16-bit PNG of ``a`` (grey (H, W), grey + alpha, RGB or RGBA (H, W, C) uint16, Sub-filtered rows)
    with a tRNS key (grey or RGB)."""
    import struct
    import zlib

    a = np.asarray(a, np.uint16)
    c = 1 if a.ndim == 2 else a.shape[2]
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    h, w = a.shape[:2]
    bpp = 2 * c
    rows = []
    for y in range(h):  # filter 1 (Sub): each byte minus the byte one pixel to its left, as encoders write
        raw = np.frombuffer(a[y].astype(">u2").tobytes(), np.uint8).astype(np.int16)
        sub = raw.copy()
        sub[bpp:] -= raw[:-bpp]
        rows.append(b"\x01" + (sub % 256).astype(np.uint8).tobytes())
    out = b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0))
    if key is not None:
        out += _png_chunk(b"tRNS", struct.pack(">" + "H" * (1 if ctype == 0 else 3), *np.atleast_1d(key)))
    with open(path, "wb") as fh:
        fh.write(out + _png_chunk(b"IDAT", zlib.compress(b"".join(rows))) + _png_chunk(b"IEND", b""))


def _srgb_linear(x):
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def _targets(path, w, h, black_background=True):
    import mitsuba as mi

    from rcq.analysis.fit import read_targets

    sensor = mi.load_dict({"type": "perspective", "film": {"type": "hdrfilm", "width": w, "height": h}})
    return read_targets([str(path)], [sensor], black_background=black_background)[0]


def test_fit_reads_16_bit_png_targets_whole_and_their_transparent_key(tmp_path):
    """The user gives ``rcq fit`` a 16-bit PNG target with a transparent colour (a tRNS key) on a scene with a
    black background. Before: Pillow (so imageio) keeps 8 of the 16 bits and compares the key with those: an
    RGB key (5, 6, 7) made every pixel (1285, 1542, 1799) transparent (its high bytes are 5, 6, 7: the target
    black there) and left the keyed pixel opaque; a grey key was dropped (the keyed pixel read as grey
    123/65535). And every 16-bit RGB, RGBA or grey + alpha target lost its low 8 bits (values off by up to
    0.4 % of full scale, the alpha too). Now such PNGs are decoded whole (the ffmpeg of imageio-ffmpeg, a
    dependency) and both keys compare with the 16-bit values: the keyed pixel alone is black, the others
    equal the sRGB curve of value / 65535 (within 1e-6), times the 16-bit alpha where there is one."""
    rng = np.random.default_rng(0)
    a = rng.integers(0, 65536, (5, 7, 3)).astype(np.uint16)
    a[0, 0] = (5, 6, 7)
    a[0, 1] = (1285, 1542, 1799)  # the key's high bytes, not the key
    _png16(tmp_path / "rgb16.png", a, key=(5, 6, 7))
    t = _targets(tmp_path / "rgb16.png", 7, 5)
    expect = _srgb_linear(a / 65535.0)
    expect[0, 0] = 0.0
    assert np.allclose(t, expect, atol=1e-6), float(np.abs(t - expect).max())
    g = np.full((3, 4), 40000, np.uint16)
    g[1, 2] = 123
    _png16(tmp_path / "g16.png", g, key=123)
    t = _targets(tmp_path / "g16.png", 4, 3)[..., 0]
    expect = _srgb_linear(g / 65535.0)
    expect[1, 2] = 0.0
    assert np.allclose(t, expect, atol=1e-6), t
    # without a black background the key is a cut-out, refused as any transparent target is
    with pytest.raises(Exception, match="not fully opaque"):
        _targets(tmp_path / "g16.png", 4, 3, black_background=False)
    # 16-bit RGBA and grey + alpha: every bit of the colour and of the alpha (before: 8 of each)
    for c in (2, 4):
        a = rng.integers(0, 65536, (3, 5, c)).astype(np.uint16)
        _png16(tmp_path / f"c{c}.png", a)
        t = _targets(tmp_path / f"c{c}.png", 5, 3)
        expect = _srgb_linear(a[..., :-1] / 65535.0) * (a[..., -1:] / 65535.0)
        assert np.allclose(t, expect, atol=1e-6), (c, float(np.abs(t - expect).max()))


def _icc_rgb(r, g, b, desc: str) -> bytes:
    """A matrix/TRC RGB display profile (ICC v2): colorants ``r``, ``g``, ``b`` (XYZ, D50) and the sRGB tone
    curve (parametric curve type 3)."""
    import struct

    def s15(x):
        return struct.pack(">i", int(round(x * 65536)))

    def xyz(v):
        return b"XYZ " + b"\0" * 4 + b"".join(s15(c) for c in v)

    d = desc.encode("ascii") + b"\0"
    tdesc = b"desc" + b"\0" * 4 + struct.pack(">I", len(d)) + d + b"\0" * 8 + b"\0" * 3 + b"\0" * 67
    para = b"para" + b"\0" * 4 + struct.pack(">HH", 3, 0) + b"".join(
        s15(v) for v in (2.4, 1 / 1.055, 0.055 / 1.055, 1 / 12.92, 0.04045))
    tags = [(b"desc", tdesc), (b"wtpt", xyz((0.9642, 1.0, 0.8249))), (b"rXYZ", xyz(r)), (b"gXYZ", xyz(g)),
            (b"bXYZ", xyz(b)), (b"rTRC", para), (b"gTRC", para), (b"bTRC", para),
            (b"cprt", b"text" + b"\0" * 4 + b"none\0")]
    off, table, body = 128 + 4 + 12 * len(tags), b"", b""
    for sig, data in tags:
        body += b"\0" * (-(off + len(body)) % 4)
        table += sig + struct.pack(">II", off + len(body), len(data))
        body += data
    header = (struct.pack(">I", off + len(body)) + b"lcms" + struct.pack(">I", 0x02100000) + b"mntrRGB XYZ "
              + struct.pack(">6H", 2026, 12, 15, 0, 0, 0) + b"acspAPPL" + b"\0" * 24 + s15(0.9642) + s15(1.0)
              + s15(0.8249) + b"lcms" + b"\0" * 44)
    assert len(header) == 128
    return header + struct.pack(">I", len(tags)) + table + body


#: Display P3's colorants adapted to D50 (Apple's profile) and P3-D65 to sRGB-D65, linear
P3_D50 = ((0.515102, 0.241196, -0.001053), (0.291965, 0.692236, 0.041885), (0.157153, 0.066574, 0.784378))
P3_TO_SRGB = np.array([[1.2249, -0.2247, 0.0], [-0.0420, 1.0419, 0.0], [-0.0197, -0.0786, 1.0979]])


def test_fit_converts_a_display_p3_target_to_srgb(tmp_path):
    """The user's target is a Display P3 PNG (a phone's or a Mac's screenshot: an ICC profile in its iCCP
    chunk). Before: the profile was ignored silently, the P3 numbers read as sRGB: a P3 (200, 100, 50) became
    linear (0.578, 0.127, 0.032) where it is (0.679, 0.109, 0.014) in sRGB, R 15 % low. Now the picture is
    converted to sRGB with Pillow's ImageCms (measured within 0.0010 of the matrix conversion, the
    8-bit rounding) and a warning says so; a PNG carrying an sRGB profile is read as before, silently; an
    RGBA one keeps its alpha."""
    import warnings

    from PIL import Image, ImageCms

    c = np.array([200, 100, 50], np.uint8)
    expect = P3_TO_SRGB @ _srgb_linear(c / 255.0)
    rgba = np.zeros((3, 4, 4), np.uint8)
    rgba[...] = (*c, 255)
    rgba[0, 0, 3] = 0
    Image.fromarray(rgba).save(tmp_path / "p3.png", icc_profile=_icc_rgb(*P3_D50, "Display P3 (test)"))
    with pytest.warns(UserWarning, match="Display P3 .test.* converted to sRGB"):
        t = _targets(tmp_path / "p3.png", 4, 3)
    assert np.allclose(t[1, 1], expect, atol=2e-3), (t[1, 1], expect)
    assert np.all(t[0, 0] == 0) and np.allclose(t[2, 3], t[1, 1])
    srgb = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    Image.fromarray(rgba[..., :3]).save(tmp_path / "srgb.png", icc_profile=srgb)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = _targets(tmp_path / "srgb.png", 4, 3)
    assert np.allclose(t, _srgb_linear(c / 255.0), atol=1e-7)


def test_sweep_of_an_xyz_film_keeps_x_y_z_and_measures_in_srgb(tmp_path, capsys):
    """The user sweeps a scene whose film is ``pixel_format="xyz"``: ``rcq sweep demo_xyz.xml --param f=1,2
    --reference f=8 -D res=16 -o sw``. Before: the EXRs held X, Y, Z under the names R, G, B (``rcq render``
    writes X, Y, Z), the PNGs showed X, Y, Z as sRGB (off by up to 33/255 in R against the rgb film's PNG,
    6.6/255 on average) and the numbers were XYZ differences (mean_abs_diff 6.20e-5 where the rgb film's
    sweep says 6.89e-5). Now the EXRs carry X, Y, Z as rcq render's, and the PNGs and numbers are of the
    linear sRGB image (the rgb film's sweep: the same PNG, mean_abs_diff 6.885e-5 within 1e-5 relative);
    recomputed here from the EXRs with the XYZ-to-sRGB matrix."""
    import json

    import matplotlib.image as mpimg
    import OpenEXR

    from rcq import cli
    from rcq.io import images

    out = tmp_path / "sw"
    argv = ["sweep", _film_scene(tmp_path, "xyz"), "--param", "f=1,2", "--reference", "f=8", "-D", "res=16",
            "-o", str(out), "-q"]
    assert cli.main(argv) == 0, capsys.readouterr()
    rec = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]

    def rgb(name):
        with OpenEXR.File(str(out / f"{name}.exr")) as f:
            ch = f.channels()
            # (the reference keeps its opacity beside them since review287: the sweep's medium pixels are read
            # from it on a resume, sweep.REFERENCE_SEEN)
            assert sorted(ch) == ["X", "Y", "Z"] + (["opacity"] if name == "reference" else []), sorted(ch)
            xyz = np.stack([np.asarray(ch[c].pixels, np.float64) for c in "XYZ"], axis=-1)
        return xyz @ images.XYZ_TO_SRGB.T

    first, second, ref = rgb(rec[0]["name"]), rgb(rec[1]["name"]), rgb("reference")
    d = np.abs(second - first)
    assert np.isclose(rec[1]["mean_abs_diff"], d.mean(), rtol=1e-5), (rec[1]["mean_abs_diff"], d.mean())
    # the sweep converts in float32: a difference of two values near 0.5 carries their rounding, up to an ulp
    # of 0.5 each (6e-8), which at the max's 0.0027 is 2e-5 relative (review75's one-exp step moved it there)
    assert np.isclose(rec[1]["max_abs_diff"], d.max(), rtol=1e-5, atol=2.4e-7)
    assert np.isclose(rec[1]["rmse_vs_reference"], np.sqrt(np.mean((second - ref) ** 2)), rtol=1e-5)
    png = np.round(mpimg.imread(str(out / f"{rec[0]['name']}.png"))[..., :3] * 255).astype(int)
    assert np.abs(png - images.srgb8(first.astype(np.float32)).astype(int)).max() <= 1


def test_compare_times_each_row_as_the_median_of_warm_renders(monkeypatch):
    """``rcq compare``'s speed rows (and the time-to-RMSE ratios from them) took one warm render's time: at
    its 48^2 a raycast render of 0.01-0.03 s; measured six times per f on absorb (a shared 2-core machine),
    one render's time spread 1.4-3.1x (max/min; f = 1 once 0.0105 s, once 0.032 s). Now the median of warm
    renders repeated until 0.2 s (at most 5), as the sweep times them: spread 1.4-1.8x there. Here with a
    fake clock: a first render of 1 s, then warm ones of 0.01, 0.05, 0.02, 0.03, 0.04 s: the row's time is
    their median 0.03 s (before: 0.01 s) and its compile time 0.97 s; a render over 0.2 s is timed once."""
    from rcq.analysis import compare

    def run(durations):
        clock = {"t": 0.0, "k": 0}

        def fake_render(*_a, **_k):
            clock["t"] += durations[clock["k"]]
            clock["k"] += 1
            return np.zeros((2, 2, 3))

        monkeypatch.setattr(compare, "render", fake_render)
        monkeypatch.setattr(compare.time, "perf_counter", lambda: clock["t"])
        _, sec, comp = compare._timed(None, None, 4, 0)
        return sec, comp, clock["k"]

    sec, comp, n = run([1.0, 0.01, 0.05, 0.02, 0.03, 0.04, 9.0])
    assert (n, round(sec, 9), round(comp, 9)) == (6, 0.03, 0.97)
    sec, comp, n = run([2.0, 0.5, 9.0])
    assert (n, sec, comp) == (2, 0.5, 1.5)
