r"""review266: ``rcq compare`` checks each channel.

A user compared a medium of coloured albedo ``<rgb name="albedo" value="0.9, 0.6, 0.3"/>`` under a white sun.
The statistical check (:func:`rcq.analysis.stats.agreement`) averaged each pixel's channels before testing, so a
raycast whose albedo's channels were swapped (red's light in blue) passed it: under a white light the swap swaps the
image's channels and leaves each pixel's mean of them (review262's two volumes: the same p-values). Now, where the
channels differ, the per-pixel test and the image mean are taken per channel too (Šidák-corrected over every
(channel, pixel) value and over the channels' image means) and the worst channel is named; grey images (equal
channels) keep the channels' mean and its verdict, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from rcq.analysis.stats import agreement


def _stacks(rng, B, H, W, colour, noise=0.05):
    """Batch stacks (B, H, W, 3) of an image of colour ``colour`` per pixel (a fixed pattern times it), the
    channels' noise correlated (a common part and an own part, as a path's throughput is shared)."""
    base = np.add.outer(np.linspace(0.5, 1.5, H), np.linspace(0.0, 0.4, W))[..., None] * np.asarray(colour)
    common = rng.normal(size=(B, H, W, 1))
    own = rng.normal(size=(B, H, W, 3))
    return base + noise * base * (0.8 * common + 0.6 * own)


def test_swapped_channels_fail_and_the_right_ones_pass(rng):
    """The swap on synthetic stacks: a (0.9, 0.6, 0.3) image against its reverse (0.3, 0.6, 0.9): each pixel's
    mean of the channels is the same expectation (0.6 times the pattern), so the channels' mean alone passes it
    (p of the image mean and per pixel above the level: checked here on the channels' mean given as one channel),
    where the per-channel test fails it (red 0.9 against 0.3 is some 20 standard errors per pixel) and names red
    or blue (green is unchanged). The right channels pass."""
    H = W = 12
    ref = _stacks(rng, 8, H, W, (0.9, 0.6, 0.3))
    right = _stacks(rng, 4, H, W, (0.9, 0.6, 0.3))
    swapped = right[..., ::-1]
    mean_only, _ = agreement(swapped.mean(axis=-1), ref.mean(axis=-1))
    assert mean_only.passed and mean_only.worst_channel == -1, mean_only  # what compare tested before
    v, t_img = agreement(swapped, ref)
    assert not v.passed, v
    assert v.p_pixel < 1e-6 and v.p_mean < 1e-6, v
    assert v.worst_channel in (0, 2), v
    assert t_img.shape == (H, W) and np.abs(t_img).max() > 5
    assert "worst" in str(v) and "DISAGREE" in str(v)
    ok, _ = agreement(right, ref)
    assert ok.passed and ok.worst_channel in (0, 1, 2) and len(ok.channel_p) == 3, ok


def test_grey_images_keep_the_channels_mean_verdict_bit_for_bit(rng):
    """Equal channels (a grey medium under white light): the verdict is the channels' mean's, every field bit for
    bit (the path before), its t image too; a bias in them still fails, as before."""
    H = W = 10
    a = np.repeat(_stacks(rng, 4, H, W, (0.5, 0.5, 0.5))[..., :1], 3, axis=-1)
    b = np.repeat(_stacks(rng, 8, H, W, (0.5, 0.5, 0.5))[..., :1], 3, axis=-1)
    for bias in (1.0, 1.2):
        va, ta = agreement(a * bias, b, floor=1e-3)
        vm, tm = agreement((a * bias).mean(axis=-1), b.mean(axis=-1), floor=1e-3)
        assert va.to_dict() == vm.to_dict() and va.worst_channel == -1 and va.channel_p == ()
        np.testing.assert_array_equal(ta, tm)
        assert va.passed == (bias == 1.0), va


def test_a_constant_channel_and_exact_pixels(rng):
    """Hard inputs: a channel that is 0 in every batch of both sides (a red-free light) is exact and skipped;
    a channel exactly different on both sides without noise (0.5 against 0.4, no floor) is a mismatch: FAIL."""
    H = W = 6
    a, b = _stacks(rng, 4, H, W, (0.0, 0.6, 0.3)), _stacks(rng, 6, H, W, (0.0, 0.6, 0.3))
    a[..., 0] = b[..., 0] = 0.0
    v, _ = agreement(a, b)
    assert v.passed and v.channel_p[0] == (1.0, 1.0), v
    a[..., 0], b[..., 0] = 0.5, 0.4
    v, _ = agreement(a, b)
    assert not v.passed, v


def test_the_per_channel_tests_keep_their_level():
    """Agreeing stacks of correlated channels (coloured, 400 groups at level 0.05, 8 x 8 pixels, 4 against 6
    batches): the Šidák corrections (over every channel's pixels; over the channels' three image means) keep each
    test's false alarms at most the level for dependent tests (Šidák's inequality, module docstring): each rate
    below 0.05 + 3 binomial standard deviations (0.083). Measured (seed 1): per pixel 0 (0.035 when written), image
    mean 0.0475 (the channels' mean alone: 0.045, 0.0525); the verdict, four tests each at the level, 0.11 (0.0975
    before).

    The stacks are drawn from seed 1, not the suite's random seed (review300): a test at its level passes 33 of
    400 on 2.1e-3 of draws (Binomial(400, 0.05)), two such rates on 4.1e-3, so the random seed failed about 1 run
    in 250 to 1000; a bound that a random draw passes but on 1e-5 (41 of 400) would let the image mean without its
    Šidák correction over the channels through on some 15 % of draws (it FAILs 46 to 59 of 400, seeds 0-2). The
    counts are NumPy's and the verdict's float64 arithmetic (no Dr.Jit kernel): the same on every machine."""
    rng = np.random.default_rng(1)
    n, pixel, mean = 400, 0, 0
    for _ in range(n):
        a, b = _stacks(rng, 4, 8, 8, (0.9, 0.6, 0.3)), _stacks(rng, 6, 8, 8, (0.9, 0.6, 0.3))
        v = agreement(a, b, alpha=0.05)[0]
        assert v.worst_channel >= 0
        pixel, mean = pixel + (v.p_pixel <= 0.05), mean + (v.p_mean <= 0.05)
    print("false alarms: per pixel", pixel / n, "image mean", mean / n)
    assert max(pixel, mean) / n < 0.05 + 3 * np.sqrt(0.05 * 0.95 / n)


def _white_sun_xml(tmp_path):
    """scatter.xml (volpath, max_depth 2) with the albedo ``<rgb>`` 0.9, 0.6, 0.3 under a white sun (3, 3, 3)."""
    from tests.conftest import scene_path

    text = open(scene_path("scatter.xml"), encoding="utf-8").read()
    text = text.replace("data/absorb.vol", scene_path("data/absorb.vol"))
    albedo = '<rgb name="albedo" value="0.9, 0.6, 0.3"/>'
    text = text.replace('<float name="albedo" value="$albedo"/>', albedo)
    text = text.replace('<rgb name="irradiance" value="3.0, 2.8, 2.5"/>', '<rgb name="irradiance" value="3, 3, 3"/>')
    assert albedo in text and 'value="3, 3, 3"' in text
    path = tmp_path / "white.xml"
    path.write_text(text, encoding="utf-8")
    return path


# slow tier (session 34): the default run keeps the per-channel verdict that sees a channel swap in
# tests/test_review266.py::test_swapped_channels_fail_and_the_right_ones_pass (agreement on synthetic stacks) and
# the coloured albedo's swap told apart from volpath, each channel's mean, in
# tests/test_review262.py::test_two_volumes_of_coloured_albedos_agree_with_volpath
@pytest.mark.slow
def test_rcq_compare_sees_swapped_channels_under_a_white_light(tmp_path, capsys, monkeypatch):
    """``rcq compare --quick --res 8`` of the coloured albedo under a white sun: PASS (exit 0); with raycast's
    albedo channels swapped (the planted fault of review262, :func:`rcq.march.scatter.albedo_colour` handing the
    source (b, g, r): raycast's scene alone, volpath's untouched) FAIL (exit 1), the worst channel red or blue.
    Before (the channels' mean alone) the swapped one PASSed: each pixel's mean of the channels is the same under
    white light."""
    import mitsuba as mi

    import rcq.cli as cli
    from rcq.march import scatter

    xml = _white_sun_xml(tmp_path)
    # review320: the PASS at 8^2 too, the planted fault's size (its kernels shared): 25.6 -> 16.2 CPU s (cold kernel
    # cache, load 18-28)
    args = ["compare", str(xml), "-o", str(tmp_path / "out"), "--quick", "--res", "8", "-q"]
    assert cli.main(args) == 0, capsys.readouterr()
    out = capsys.readouterr().out
    assert "PASS" in out and "each channel tested" in out, out
    monkeypatch.setattr(scatter, "albedo_colour", lambda r, g, b: mi.Color3f(b, g, r))
    # the planted fault at 8^2 (review269: 0.4 of a 16^2 compare's time, per-ray bound): FAIL
    # (measured: p(pixel) 1.2e-8, p(image mean) 7.1e-14, max|t| 71, at the level 0.01)
    assert cli.main(args[:3] + [str(tmp_path / "wrong")] + args[4:]) == 1
    out = capsys.readouterr().out
    print(out)
    assert "FAIL" in out and ("worst R" in out or "worst B" in out), out


# -- a coloured sigma_t rendered one march per channel (rcq.renderer.BY_CHANNEL) ----------------------------------
def _grid(data):
    import mitsuba as mi

    return {"type": "gridvolume", "grid": mi.VolumeGrid(np.asarray(data, np.float32)), "accel": False,
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}


def _medium_scene(sigma_t, albedo=(0.9, 0.6, 0.3), film=None, integrator=None, scale=4.0, aov=False):
    """A cube of medium (heterogeneous, or homogeneous where ``sigma_t`` is a number or an <rgb>) under a white
    sun and a grey sky, 24x24, 4 spp."""
    import mitsuba as mi

    T4 = mi.ScalarTransform4f
    integ = integrator or {"type": "raycast", "opacity_aov": aov}
    if isinstance(sigma_t, np.ndarray):
        medium = {"type": "heterogeneous", "sigma_t": _grid(sigma_t), "scale": scale}
    else:
        medium = {"type": "homogeneous", "scale": scale,
                  "sigma_t": sigma_t if not isinstance(sigma_t, tuple) else {"type": "rgb", "value": list(sigma_t)}}
    medium["albedo"] = {"type": "rgb", "value": list(albedo)}
    return mi.load_dict({
        "type": "scene", "integrator": integ,
        "sensor": {"type": "perspective", "fov": 40, "to_world": T4().look_at([0.9, 1.1, 3.4], [0, 0, 0], [0, 1, 0]),
                   "film": film or {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "sun": {"type": "directional", "direction": [-0.5, -1, -0.3],
                "irradiance": {"type": "rgb", "value": [3, 3, 3]}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.2, 0.2]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium}})


def _field(rng, shape=(6, 7, 5)):
    return rng.uniform(0.0, 1.0, shape).astype(np.float32)


def _recipe(make, channels):
    """The user's own recipe: one render per channel c with that channel's sigma_t alone, channel c kept."""
    import mitsuba as mi

    parts = [np.array(mi.render(make(ch), seed=5)) for ch in channels]
    out = parts[0].copy()
    for c in range(3):
        out[..., c] = parts[c][..., c]
    return out, parts


# slow tier (session 35): [rgb], [grid], [grid, one channel 0] (0.5 to 0.8 s cold each); the default run keeps the
# coloured <rgb> with its zero channel (the sky through it) in [rgb with a 0], and the 3-channel grid with its opaque
# channel in [grid, one channel 1000x], each bit for bit the recipe's three grey renders
@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.slow) if k in ("rgb", "grid", "grid, one channel 0")
                                  else k for k in ("rgb", "grid", "grid, one channel 0", "grid, one channel 1000x",
                                                   "rgb with a 0")])
def test_a_coloured_sigma_t_renders_as_the_users_three_grey_renders(rng, kind):
    """A medium of ``<rgb name="sigma_t" value="0.125, 0.5, 1"/>`` (scale 4) or a 3-channel sigma_t gridvolume
    whose channels differ, a coloured albedo, a white sun and a grey sky. Before: refused ("the ray caster needs
    one ... render once per channel c"). Now rendered, bit for bit the user's own recipe of that refusal: three
    renders, each with channel c of sigma_t alone (a ``<float>``; a one-channel grid), channel c kept of each.
    Hard inputs: a channel of sigma_t 0 everywhere (that channel sees the sky through the cube: 0.2 exactly)
    and one channel 1000 times the others (an opaque channel: finite, the recipe's bits)."""
    import mitsuba as mi

    if kind.startswith("rgb"):
        sigma = (0.125, 0.5, 1.0) if kind == "rgb" else (0.0, 0.5, 1.0)
        img = np.array(mi.render(_medium_scene(sigma), seed=5))
        ref, _ = _recipe(lambda s: _medium_scene({"type": "rgb", "value": [s] * 3}), sigma)
    else:
        data = np.stack([_field(rng), _field(rng), _field(rng)], axis=-1)
        if kind.endswith("0"):
            data[..., 0] = 0.0
        elif kind.endswith("1000x"):
            data[..., 1] *= 1000.0
        img = np.array(mi.render(_medium_scene(data), seed=5))
        ref, _ = _recipe(lambda d: _medium_scene(d), [data[..., c:c + 1] for c in range(3)])
    assert np.all(np.isfinite(img))
    np.testing.assert_array_equal(img, ref)
    assert np.abs(img[..., 0] - img[..., 2]).max() > 1e-3  # the channels do differ
    if kind.endswith("0") or kind == "rgb with a 0":
        np.testing.assert_array_equal(img[..., 0], np.float32(0.2))  # no extinction in red: the sky through it


def test_the_opacity_aov_and_alpha_are_the_channels_mean(rng):
    """An rgba film with the opacity AOV: R, G, B the recipe's channels; A and the opacity AOV the mean of the
    three channel renders' (volpath draws its real interaction in a channel chosen uniformly: its alpha's
    expectation is that mean, :func:`rcq.renderer.by_channel_image`), within float32's rounding of a mean of 3."""
    import mitsuba as mi

    film = {"type": "hdrfilm", "width": 16, "height": 16, "pixel_format": "rgba", "rfilter": {"type": "box"}}
    data = np.stack([_field(rng), 0.3 * _field(rng), 3.0 * _field(rng)], axis=-1)
    img = np.array(mi.render(_medium_scene(data, film=film, aov=True), seed=5))
    ref, parts = _recipe(lambda d: _medium_scene(d, film=film, aov=True), [data[..., c:c + 1] for c in range(3)])
    assert img.shape[-1] == 5  # R, G, B, A, opacity
    np.testing.assert_array_equal(img[..., :3], ref[..., :3])
    mean = np.mean([p[..., 3:] for p in parts], axis=0)
    np.testing.assert_allclose(img[..., 3:], mean, rtol=1e-6, atol=1e-7)
    assert np.ptp([p[..., 4] for p in parts], axis=0).max() > 0.05  # the channels' opacities do differ


def test_a_grey_sigma_t_renders_as_before(rng):
    """A grey sigma_t (equal <rgb> values; a 3-channel grid of equal channels; one channel) takes the grey path:
    not by channel, the same bits with :data:`rcq.renderer.BY_CHANNEL` off (the code before)."""
    import mitsuba as mi

    import rcq.renderer as R

    f = _field(rng)
    for sigma in ((0.5, 0.5, 0.5), np.repeat(f[..., None], 3, axis=-1), f[..., None]):
        scene = _medium_scene(sigma)
        assert not scene.integrator().renderer.by_channel(scene)
        on = np.array(mi.render(scene, seed=2))
        try:
            R.BY_CHANNEL = False
            off = np.array(mi.render(_medium_scene(sigma), seed=2))
        finally:
            R.BY_CHANNEL = True
        np.testing.assert_array_equal(on, off)


def _raised(fn, cls):
    """The exception of class ``cls`` that ``fn`` raised, directly or as the cause of Dr.Jit's custom op's
    RuntimeError (``mi.render`` runs the integrator inside one)."""
    with pytest.raises(Exception) as info:
        fn()
    exc = info.value
    while exc is not None and not isinstance(exc, cls):
        exc = exc.__cause__ or exc.__context__
    assert exc is not None, info.value
    return str(exc)


def test_without_the_switch_and_in_tf_mode_it_is_refused(rng):
    """BY_CHANNEL False: the refusal with its recipe, as before; TF mode (sigma_t the data a TF classifies, no
    per-channel image): refused as before, with its own hint."""
    import mitsuba as mi

    import rcq.renderer as R
    from rcq.errors import RcqError

    data = np.stack([_field(rng), _field(rng), _field(rng)], axis=-1)
    try:
        R.BY_CHANNEL = False
        assert "render once per channel" in _raised(lambda: mi.render(_medium_scene(data), seed=0), RcqError)
    finally:
        R.BY_CHANNEL = True
    tf = {"type": "raycast", "tf": "linear", "tf_points": "0 1 1 1 0; 1 1 1 1 1"}
    assert "In TF mode the transfer function classifies one scalar" in _raised(
        lambda: mi.render(_medium_scene(data, integrator=tf), seed=0), RcqError)


def test_a_gradient_of_a_coloured_sigma_t_scene_is_refused(rng):
    """A derivative (reverse mode of the albedo; forward mode) of a scene rendered per channel is refused with
    an OptionError that names the cause and what to do (the per-channel renders' backward is not built)."""
    import drjit as dr
    import mitsuba as mi

    from rcq.errors import OptionError

    data = np.stack([_field(rng), _field(rng), _field(rng)], axis=-1)
    scene = _medium_scene(data)
    params = mi.traverse(scene)
    key = [k for k in params.keys() if k.endswith("albedo.value.value")][0]
    dr.enable_grad(params[key])

    def reverse():
        dr.backward(dr.sum(mi.render(scene, params, seed=0)))

    msg = _raised(reverse, OptionError)
    assert "coloured sigma_t" in msg and "one march per channel" in msg and "grey sigma_t" in msg, msg
    msg = _raised(lambda: scene.integrator().render_forward(scene, params, seed=0), OptionError)
    assert "one march per channel" in msg, msg


def _coloured_grid_xml(tmp_path):
    """scatter.xml (volpath, max_depth 2) under a white sun (3, 3, 3), its sigma_t grid absorb.vol times (1, 0.4,
    0.1) by channel, the albedo <rgb> 0.9, 0.6, 0.3."""
    import mitsuba as mi

    from rcq.io.volfile import write_vol
    from tests.conftest import scene_path

    g = np.array(mi.VolumeGrid(scene_path("data/absorb.vol")))
    write_vol(str(tmp_path / "rgb.vol"), (g[..., None] * np.array([1.0, 0.4, 0.1], np.float32)).astype(np.float32))
    text = open(scene_path("scatter.xml"), encoding="utf-8").read()
    text = text.replace("data/absorb.vol", str(tmp_path / "rgb.vol"))
    text = text.replace('<rgb name="irradiance" value="3.0, 2.8, 2.5"/>', '<rgb name="irradiance" value="3, 3, 3"/>')
    text = text.replace('<float name="albedo" value="$albedo"/>', '<rgb name="albedo" value="0.9, 0.6, 0.3"/>')
    path = tmp_path / "rgb.xml"
    path.write_text(text, encoding="utf-8")
    return path


# slow tier (session 34): the default run keeps a coloured sigma_t's render, bit for bit the user's three grey
# renders (each grey one agreeing with volpath elsewhere), with its hard channels (0, 1000x) in
# tests/test_review266.py::test_a_coloured_sigma_t_renders_as_the_users_three_grey_renders
@pytest.mark.slow
def test_rcq_compare_of_a_coloured_sigma_t_against_volpath(tmp_path, capsys, monkeypatch):
    """``rcq compare --quick --res 8`` of the coloured sigma_t grid: before, refused (exit 2); now PASS (exit 0)
    against volpath (which estimates each channel with its own extinction); with raycast's channels marched in
    reverse order (red's light through blue's extinction: a planted fault in the channel renderers, volpath's
    scene untouched) FAIL (exit 1)."""
    import rcq.cli as cli
    from rcq.renderer import VolumeRenderer

    xml = _coloured_grid_xml(tmp_path)
    # review320: the PASS at 8^2 too, the planted fault's size (its kernels shared): 62.3 -> 35.7 CPU s (cold kernel
    # cache, load 18-28)
    args = ["compare", str(xml), "-o", str(tmp_path / "out"), "--quick", "--res", "8", "-q"]
    assert cli.main(args) == 0, capsys.readouterr()
    assert "PASS" in capsys.readouterr().out
    own = VolumeRenderer.channel_renderers
    monkeypatch.setattr(VolumeRenderer, "channel_renderers", lambda self: own(self)[::-1])
    # the planted fault at 8^2 (review269: 38 s against 97 for a 16^2 compare, the raycast batches per-ray
    # bound): FAIL (measured: p(pixel) 4.8e-7, p(image mean) 4.8e-10, max|t| 49, at the level 0.01)
    assert cli.main(args[:3] + [str(tmp_path / "wrong")] + args[4:]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out, out


def test_new_coloured_data_through_params_update_renders_as_a_fresh_scene(rng):
    """A fit or a sweep changes the coloured sigma_t grid through ``params.update()``: each channel's grid is rebound
    to the new data's channel (not read afresh: a fresh read at every render had cost 1.2-1.3x the recipe), and
    the image is a fresh scene's, bit for bit; to equal channels (grey: the grey path) and back to coloured."""
    import mitsuba as mi

    first = np.stack([_field(rng), _field(rng), _field(rng)], axis=-1)
    scene = _medium_scene(first)
    np.asarray(mi.render(scene, seed=1))
    params = mi.traverse(scene)
    key = "cube.interior_medium.sigma_t.data"
    grey = np.repeat(_field(rng)[..., None], 3, axis=-1)
    for data in (np.stack([_field(rng), 2 * _field(rng), 0.5 * _field(rng)], axis=-1), grey, first):
        params[key] = mi.TensorXf(data)
        params.update()
        img = np.array(mi.render(scene, seed=1))
        np.testing.assert_array_equal(img, np.array(mi.render(_medium_scene(data), seed=1)))
        assert scene.integrator().renderer.by_channel(scene) == (data is not grey)


@pytest.mark.parametrize("fmt", ["luminance", "xyz"])
def test_a_film_that_mixes_the_channels_is_refused(rng, fmt):
    """A ``luminance`` or ``xyz`` film mixes R, G and B in each of its channels, so channel c of the render of
    channel c's extinction is not the scene's: refused with an OptionError naming the pixel_format and what to
    give (rgb, rgba), not a wrong image."""
    import mitsuba as mi

    from rcq.errors import OptionError

    film = {"type": "hdrfilm", "width": 8, "height": 8, "pixel_format": fmt, "rfilter": {"type": "box"}}
    data = np.stack([_field(rng), _field(rng), _field(rng)], axis=-1)
    msg = _raised(lambda: mi.render(_medium_scene(data, film=film), seed=0), OptionError)
    assert f"pixel_format {fmt!r}" in msg and "'rgb' or 'rgba'" in msg, msg
