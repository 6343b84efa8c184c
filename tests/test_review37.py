"""Review 37: numerical hard cases earlier reviews found and left (fixed point's clipped highlights, the
opacity AOV in fog, TF points that round together, a stuck opacity point, a frozen render)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

ORANGE = (1.0, 0.5, 0.25)


def _blob(n=16):
    z, y, x = np.mgrid[:n, :n, :n]
    c = (n - 1) / 2
    r = np.sqrt((x - c) ** 2 + (y - c) ** 2 + (z - c) ** 2) / (n / 2)
    return np.clip(1 - r, 0, 1).astype(np.float32)


def _shaded(bits, irradiance=3.0, compositing="front_to_back", res=32, light=None):
    c = ORANGE
    pts = f"0 {c[0]} {c[1]} {c[2]} 0; 0.2 {c[0]} {c[1]} {c[2]} 0.3; 1 {c[0]} {c[1]} {c[2]} 0.6"
    return {
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": pts, "shading": "phong",
                       "accumulation_bits": bits, "compositing": compositing, "termination": 0.0},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "light": light or {"type": "directional", "direction": [0, 0, -1],
                           "irradiance": {"type": "rgb", "value": irradiance}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_blob()[..., None]),
                                          "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}},
    }


def _img(d):
    return np.array(mi.render(mi.load_dict(d), spp=1), dtype=np.float64)


# --------------------------------------------------------------------------
# 1. fixed point keeps shaded colours above 1


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
def test_fixed_point_keeps_the_hue_of_highlights_above_one(compositing):
    """A 16^3 blob, an orange TF (1, 0.5, 0.25), Phong, a ``directional`` light of irradiance 3, 12-bit
    fixed point against float.

    User's steps: ``mi.load_dict`` with ``shading="phong"``, ``accumulation_bits=12``; ``mi.render``.
    Before: every sample's shaded colour was clipped per channel to 1, so the centre pixel was grey
    (0.9995, 0.9961, 0.9832) against float's (3.080, 1.940, 1.370): max error 2.08, mean error 23 % of the
    image's mean (both orders; 16 and 24 bits the same). After: the colour buffer gets 2 integer bits
    (values up to 4): max error 1.9e-3 front to back, 8.4e-4 back to front, mean 5e-4 and 3e-4 of the
    image's mean; at 24 bits 5e-7.
    """
    ref = _img(_shaded(0, compositing=compositing))
    fixed = _img(_shaded(12, compositing=compositing))
    assert ref.max() > 3.0
    assert np.abs(fixed - ref).max() < 4e-3
    assert np.abs(fixed - ref).mean() < 2e-3 * ref.mean()
    i = np.unravel_index(np.argmax(ref[..., 0]), ref.shape[:2])
    np.testing.assert_allclose(fixed[i] / fixed[i][0], ref[i] / ref[i][0], atol=2e-3)  # the hue


def test_fixed_point_colours_above_one_match_the_integer_twin():
    """The kernel with a colour buffer of 2 integer bits against the integer twin (exact rationals) on
    colours up to 3.9: equal bit for bit, both orders and roundings (before there was no such buffer:
    both clipped at 1)."""
    from rcq.optics.composite import make
    from rcq.optics.composite.api import _run
    from rcq.optics.composite.twins import composite_int_ref

    rng = np.random.default_rng(3)
    c = rng.uniform(0, 3.9, (5, 7, 3))
    a = rng.uniform(0, 1, (5, 7))
    bg = np.array([3.5, 0.25, 1.75])
    F = dr.float64_array_t(mi.Float)
    for compositing in ("front_to_back", "back_to_front"):
        for rounding in ("nearest", "truncate"):
            comp = make(compositing, 10, rounding, 0.0, True)
            comp.headroom = 2
            b = tuple(F(np.full(5, v)) for v in bg) if comp.reverse else None
            acc = _run(comp, F(c.ravel()), F(a.ravel()), 5, 7, b, True)
            Ck, _ = comp.buffer(acc)
            got = np.stack([np.array(x, dtype=np.uint64) for x in Ck], -1) / 2.0**10
            want, _ = composite_int_ref(c, a, bg if comp.reverse else None, compositing=compositing,
                                        accumulation_bits=10, rounding=rounding, headroom=2)
            np.testing.assert_array_equal(got, want)
            assert got.max() > 1.0


def test_fixed_point_warns_of_a_point_light_inside_the_box():
    """A point light at the blob's centre: its irradiance has no bound in the box, so the buffer takes its
    largest range (2^24) and warns that channels above it are clipped; the image stays finite."""
    light = {"type": "point", "position": [0.0, 0.0, 0.0], "intensity": {"type": "rgb", "value": 1.0}}
    with pytest.warns(UserWarning, match="largest range 2\\^24"):
        img = _img(_shaded(12, light=light, res=16))
    assert np.all(np.isfinite(img))


# --------------------------------------------------------------------------
# 2. the opacity AOV keeps its relative precision in fog


def _slab_aov(alpha, **integ):
    import sys
    from pathlib import Path

    from rcq.march.march_ref import march_ref
    from rcq.volume.grid import find_grid

    sys.path.insert(0, str(Path(__file__).parent))
    from test_review36 import _flat_tf, _profile, _scene

    scene = mi.load_dict(_scene(_profile(np.full(8, 5.0)),
                                {"tf": "linear", "tf_points": _flat_tf(alpha), "opacity_aov": True, **integ}))
    img = np.array(mi.render(scene, spp=1), dtype=np.float64)
    _, T = march_ref(find_grid(scene), scene.integrator().options, np.array([[0.1, 0.05, 5.0]]),
                     np.array([[0.0, 0.0, -1.0]]), lights=(), view=(0.0, 0.0, 1.0))
    return img[..., 3], 1.0 - T[0]


@pytest.mark.parametrize("alpha, rtol", [(1e-7, 1e-6), (1e-4, 1e-6), (0.5, 1e-7), (0.9, 1e-7)])
def test_opacity_aov_keeps_its_digits_in_fog(alpha, rtol):
    """A uniform slab of 8 voxels of TF opacity alpha per voxel, ``opacity_aov=true``, against the float64
    twin's 1 - T.

    User's steps: ``mi.load_dict`` with ``opacity_aov=true``; ``mi.render``; channel 3. Before: A = 1 - T
    in float32: 7.7486e-7 at alpha = 1e-7 against the twin's 8.0000e-7, 3.1 % off (the absolute error
    1 - T can have, 6e-8). After: A from the compensated optical depth, ``one_minus_exp(tau)``: 7.5e-8
    relatively; the near-opaque cases (A = 0.996, 1 - 1e-8) are unchanged.
    """
    A, ref = _slab_aov(alpha)
    np.testing.assert_allclose(A, ref, rtol=rtol)


def test_opacity_aov_of_fixed_point_is_the_buffers_a():
    """32-bit fixed point, the same fog slab (A = 8e-7): the AOV is the buffer's A, k / 2^32, itself.
    Before: 1 - (1 - A) in float32, 7.7486e-7 (13 * 2^-24: T's float32 grid), 3.1 % off; after: 8.0094e-7
    (the buffer's 8 rounded writes), a multiple of 2^-32 within 0.2 % of the twin."""
    A, ref = _slab_aov(1e-7, accumulation_bits=32)
    k = A * 2.0**32
    np.testing.assert_array_equal(k, np.round(k))
    np.testing.assert_allclose(A, ref, rtol=2e-3)


# --------------------------------------------------------------------------
# 3. TF points that round to the same float32 value

_CLOSE = "0 1 0 0 0.1; 1 1 0 0 0.1; 1.00000001 0 1 0 0.6; 2 0 1 0 0.6"


def _slab_scene(tf_points):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_review36 import _profile, _scene

    return _scene(_profile(np.full(8, 1.0)), {"tf": "linear", "tf_points": tf_points})


def _root(exc):
    while exc.__cause__ is not None or exc.__context__ is not None:
        exc = exc.__cause__ or exc.__context__
    return exc


def test_tf_points_that_round_together_in_float32_are_refused(tmp_path):
    """``tf_points`` "0 ...; 1 (red, 0.1); 1.00000001 (green, 0.6); 2 ...", data 1 everywhere.

    User's steps: ``mi.load_dict`` with that ``tf_points``; ``mi.render``. Before: accepted, and the
    kernel (float32 positions: both points at 1) took the green segment at v = 1 while the float64 twin
    took the red one: pixel (0.0006, 0.9998, 0.0003) against the twin's (0.957, 0.301, 0.215). After: an
    OptionError naming 'tf_points', points 2 and 3, their values and the float32 value, as the
    strictly-increasing rule refuses equal values (a TF has no jumps). Also through ``set_options``,
    a TF file's ``points`` (or a ``color_opacity`` curve) and an assignment to
    ``integrator.tf_points_value``. (A ``LinearTF`` built in code keeps such a tie as the kernel's jump:
    ``tests/optics/test_transfer_search.py`` checks the kernel on it.)
    """
    from rcq.errors import OptionError
    from rcq.optics.transfer import LinearTF, load

    with pytest.raises(Exception) as info:
        mi.load_dict(_slab_scene(_CLOSE))
    err = _root(info.value)  # (Mitsuba's parser passes the plugin's message on in a RuntimeError)
    for part in ("'tf_points'", "control points 2 and 3", "1.00000001", "same float32 value 1.0"):
        assert part in str(err)
    import json

    f = tmp_path / "close.json"
    f.write_text(json.dumps({"type": "linear", "points": [[0, 1, 0, 0, 0.1], [1, 1, 0, 0, 0.1],
                                                          [1.00000001, 0, 1, 0, 0.6]]}))
    with pytest.raises(OptionError, match="'points'.*1.00000001"):
        load(str(f))
    f.write_text(json.dumps({"type": "color_opacity", "color": [[0, 1, 0, 0], [1, 0, 1, 0]],
                             "opacity": [[0, 0.1], [1, 0.1], [1.00000001, 0.6]]}))
    with pytest.raises(OptionError, match="'opacity'.*1.00000001"):
        load(str(f))
    scene = mi.load_dict(_slab_scene("0 1 0 0 0.1; 1 1 0 0 0.1; 1.5 0 1 0 0.6; 2 0 1 0 0.6"))
    with pytest.raises(OptionError, match="control points 2 and 3 of 'tf_points'"):
        scene.integrator().set_options(tf_points=_CLOSE)
    params = mi.traverse(scene)
    params["integrator.tf_points_value"] = np.array([0.0, 1.0, 1.00000001, 2.0])
    with pytest.raises(Exception) as info:
        params.update()
    assert "'integrator.tf_points_value'" in str(info.value)
    # one float32 step apart: accepted
    LinearTF([[0, 1, 0, 0, 0.1], [1, 1, 0, 0, 0.1], [float(np.nextafter(np.float32(1), np.float32(2))), 0, 1, 0, 0.6]])


# --------------------------------------------------------------------------
# 4. an opacity point at 0 between neighbours at 0 is no longer stuck in a TF fit


def test_tf_fit_raises_an_opacity_point_pinned_at_zero_between_zeros():
    """Data 0.5 everywhere (an 8 x 4 x 4 slab), a 5-point TF whose points at 0.25, 0.5, 0.75 have opacity 0
    (the ends 0.2, which no sample reaches); the target is rendered with 0.3 at 0.5.

    User's steps: ``rcq.analysis.fit.fit_tf(scene, [target], parts=("alpha",), start=None)`` (``rcq fit
    --fit alpha --start scene``). Before: every sample's opacity is exactly 0, where raycast's gradient is
    the clamped side's (0, so that gradients skip empty blocks exactly): the three points got gradient 0
    and stayed 0 for ever, the loss constant (the image the background's). After: the fit keeps
    opacities in [1e-6, 1] after each step (the start's zeros lifted by the first), the derivative
    from above: after 10 iterations the
    middle point is 0.144 and the loss falls from 0.104 to 0.0085.
    """
    import sys
    from pathlib import Path

    from rcq.analysis.fit import ALPHA_FLOOR, fit_tf
    from rcq.errors import OptionError

    sys.path.insert(0, str(Path(__file__).parent))
    from test_review36 import _profile, _scene

    def scene(a_mid):
        pts = f"0 1 1 1 0.2; 0.25 1 1 1 0; 0.5 1 1 1 {a_mid}; 0.75 1 1 1 0; 1 1 1 1 0.2"
        return mi.load_dict(_scene(_profile(np.full(8, 0.5)), {"tf": "linear", "tf_points": pts}, res=4))

    target = np.array(mi.render(scene(0.3), spp=1))[..., :3]
    s = scene(0)
    res, pts = fit_tf(s, [target], parts=("alpha",), iterations=10, lr=0.02, start=None)
    assert pts[2, 4] > 0.1
    assert res.loss[-1] < 0.3 * res.loss[0]
    assert pts[:, 4].min() >= np.float32(ALPHA_FLOOR)
    # alpha_floor=0 (``rcq fit --alpha-floor 0``: empty blocks still skipped, about twice as fast) keeps
    # the old clamp, and with it the stuck point: the trade-off the option's help states
    res0, pts0 = fit_tf(scene(0), [target], parts=("alpha",), iterations=3, lr=0.02, start=None, alpha_floor=0)
    assert np.all(pts0[1:4, 4] == 0) and res0.loss[-1] == res0.loss[0]
    for bad in (-1e-3, 1.0, float("nan")):  # a floor outside [0, 1): named, before any render
        with pytest.raises(OptionError, match="alpha_floor"):
            fit_tf(scene(0), [target], parts=("alpha",), iterations=1, start=None, alpha_floor=bad)


# --------------------------------------------------------------------------
# 5. dr.freeze of a render: a clear refusal


def _chain(exc):
    out = []
    while exc is not None:
        out.append(exc)
        exc = exc.__cause__ or exc.__context__
    return out


def test_a_frozen_render_is_refused_clearly():
    """``dr.freeze`` around ``mi.render`` of a raycast scene (a 16^3 blob, 16^2).

    User's steps: ``f = dr.freeze(lambda scene, seed: mi.render(scene, spp=1, seed=seed))``; ``f(scene, 0)``.
    Before: Dr.Jit's "jit_var_read(): reading from evaluated variables while recording a frozen function
    is not supported! ... setting JitFlag::SymbolicLoops to true might solve the issue" from the grid's
    host-side check (``dr.any`` in rcq.volume.grid), which it would not: every render reads the scene
    on the host. After: an RcqError in the chain saying that a render inside ``dr.freeze`` is not
    supported, why, and to call ``mi.render`` outside it; the same for ``dr.freeze`` of a gradient step
    (``render_backward``), and the scene still renders unfrozen afterwards.
    """
    from rcq.errors import RcqError

    scene = mi.load_dict(_shaded(0, res=16))

    @dr.freeze
    def frozen(scene, seed):
        return mi.render(scene, spp=1, seed=seed)

    with pytest.raises(RuntimeError) as info:
        frozen(scene, 0)
    ours = [e for e in _chain(info.value) if isinstance(e, RcqError)]
    assert ours and "dr.freeze is not supported" in str(ours[0]) and "outside dr.freeze" in str(ours[0])
    assert not any("reading from evaluated variables" in str(e) for e in _chain(info.value))

    integrator = scene.integrator()
    params = mi.traverse(scene)

    @dr.freeze
    def step(scene):
        integrator.render_backward(scene, params, mi.TensorXf(dr.ones(mi.Float, 16 * 16 * 3), (16, 16, 3)))
        return mi.Float(0.0)

    with pytest.raises(RuntimeError) as info:
        step(scene)
    assert any(isinstance(e, RcqError) and "render_backward" in str(e) for e in _chain(info.value))
    img = np.array(mi.render(scene, spp=1))
    assert np.all(np.isfinite(img)) and img.max() > 0


@pytest.mark.parametrize("name", ["auto", "mr-generic", "ct-bone"])
@pytest.mark.parametrize("value, dtype", [(1000, np.int16), (1000.0, np.float32), (-3.3e7, np.float32), (0, np.uint8)])
def test_presets_on_a_constant_scan_give_points_float32_tells_apart(name, value, dtype):
    """``rcq scene ct.nrrd -o mine/ct.xml`` of a constant volume (every voxel 1000, int16): after the float32 tie
    refusal above, it failed with "control points 2 and 3 of 'color' (values 999.99992 and 999.99997) round to
    the same float32 value" (test_review14's square-image test, in the full suite): a percentile preset's
    colour-map range is then one float32 step wide (the percentiles' nudges), and the map's inner knots
    fell on its ends' float32 values; with those dropped, the scene's merged tf_points (colour and opacity
    points) still tied, refused when the XML was read back. Now the colour map keeps an inner knot only
    where its float32 value is its own, and the merged curves make one point of a float32 group: every
    preset's points are strictly increasing in float32 (6 of 45 preset and constant-volume pairs failed
    before: mr-generic and auto at 1000 and -3.3e7)."""
    from rcq.optics.transfer import check_float32_distinct
    from rcq.scan import presets

    data = np.full((4, 4, 4), value, dtype)
    tf, _ = presets.resolve(presets.load(name, data), data)
    x = np.asarray(tf.points)[:, 0]
    assert np.all(np.diff(x.astype(np.float32)) > 0), x
    check_float32_distinct(x, "points")


def test_a_colour_and_an_opacity_point_one_float32_value_apart_merge_into_one():
    """``color_opacity_tf`` (ParaView's and Slicer's two curves) with a colour point at 1000 and an opacity
    point at 1000.00001 (the same float32 value, 1000): the union held both, a LinearTF the kernel sees as a
    jump and a scene's tf_points refuses. Now one point at float32 1000, where the colour is the colour
    curve's there (its end, 1) and the opacity the opacity curve's (its value at 1000, 0.5 * 1000 / 1000.00001
    by the line from (0, 0) to (1000.00001, 0.5), 0.4999999950): both curves kept to float32."""
    from rcq.optics.transfer import color_opacity_tf

    tf = color_opacity_tf([[0, 0, 0, 0], [1000.0, 1, 1, 1]], [[0, 0], [1000.00001, 0.5]])
    pts = np.asarray(tf.points)
    assert pts.shape[0] == 2 and np.float32(pts[1, 0]) == np.float32(1000.0)
    np.testing.assert_allclose(pts[1, 1:4], 1.0, rtol=0, atol=1e-7)
    np.testing.assert_allclose(pts[1, 4], 0.5 * 1000 / 1000.00001, rtol=1e-9)
