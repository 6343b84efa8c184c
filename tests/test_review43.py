"""Review 43: numerics of quantized compositing (the pre-classified grid's stored colours above 1, fixed-point
back to front before a bright environment, TF positions that tie in float32, hard cases of few bits)."""

from __future__ import annotations

import sys
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_review37 import _img, _shaded  # noqa: E402


def _pre(**integ):
    d = _shaded(0)
    d["integrator"].update(order="pre", **integ)
    return d


# --------------------------------------------------------------------------
# 1. storage_bits keeps the classified colours above 1


# slow tier (session 36): [back_to_front] (0.3 s cold; the clip was in the stored grid, before either order); the
# default run keeps the stored colours' hue above 1 in [front_to_back]
@pytest.mark.parametrize("compositing", ["front_to_back", pytest.param("back_to_front", marks=pytest.mark.slow)])
def test_stored_grid_keeps_the_hue_of_colours_above_one(compositing):
    """A 16^3 blob, an orange TF (1, 0.5, 0.25), Phong, a ``directional`` light of irradiance 3,
    ``order="pre"``, ``storage_bits=12`` against ``storage_bits=0``.

    User's steps: ``mi.load_dict`` with ``order="pre"``, ``shading="phong"``, ``storage_bits=12``;
    ``mi.render``. Before: every voxel's shaded colour was clipped per channel to 1 in the stored grid, so
    the brightest pixel was grey (0.9997, 0.9905, 0.9502) against float's (2.809, 1.689, 1.129): max error
    1.81, mean error 24 % of the image's mean (both orders). After: the stored colours keep their integer
    part: max error 2.0e-4, mean 6e-5 of the image's mean; with ``accumulation_bits=12`` too, max 1.9e-3.
    """
    ref = _img(_pre(compositing=compositing))
    got = _img(_pre(compositing=compositing, storage_bits=12))
    assert ref.max() > 2.5
    assert np.abs(got - ref).max() < 1e-3
    assert np.abs(got - ref).mean() < 2e-4 * ref.mean()
    i = np.unravel_index(np.argmax(ref[..., 0]), ref.shape[:2])
    np.testing.assert_allclose(got[i] / got[i][0], ref[i] / ref[i][0], atol=1e-3)  # the hue
    both = _img(_pre(compositing=compositing, storage_bits=12, accumulation_bits=12))
    assert np.abs(both - ref).max() < 4e-3


def test_stored_colours_above_one_match_the_twin():
    """The classified grid of that scene (shaded colours up to 3.1) against its float64 twin
    (``classify_voxels_ref``) at 6, 8, 12 and 16 bits: the codes k = x (2^M - 1) agree within one (the
    kernel's float32 TF and shading against float64), on 99.9 % exactly up to 12 bits, and at every depth only
    where the unrounded value lies within float32's error of a rounding boundary; before, the kernel clipped at 1
    and so did the twin (both wrong alike: the twin now follows the kernel, not the clip)."""
    from rcq.volume.classify import classify_voxels, classify_voxels_ref
    from rcq.volume.grid import find_grid

    scene = mi.load_dict(_pre())
    r = scene.integrator().renderer
    grid = find_grid(scene)
    lights, view = r._lights_and_view(scene)
    for bits in (6, 8, 12, 16):
        opts = r.options.with_(storage_bits=bits)
        got = np.array(classify_voxels(grid, opts, lights, view), dtype=np.float64)
        ref = classify_voxels_ref(grid, opts, lights, view)
        levels = 2**bits - 1
        kg, kr = got * levels, ref * levels
        assert np.abs(kg - np.round(kg)).max() < 1e-3 * max(1.0, kg.max() * 2.0**-12)  # codes, as stored
        assert np.abs(np.round(kg) - np.round(kr)).max() <= 1
        # a code may differ only where the unrounded value lies within the kernel's float32 error of a rounding
        # boundary: the float32 shading's relative error reached 2.9e-6 on an AMD EPYC (AVX2: rsqrt's estimate
        # and Newton step, up to 3.6 ulps a unit vector, raised to the specular power), 1e-5 is 3.4 times that;
        # there 24 of 16384 codes at 16 bits differed (two values of the symmetric blob, 199008.41 and 86552.44
        # unrounded, repeated), 1.5e-3 of them, where the test asked under 1e-3 (measured on AVX-512, where they
        # agreed). At 6 to 12 bits 1e-5 is under 0.13 of a code, so the exact agreement stays asked there.
        v = classify_voxels_ref(grid, r.options.with_(storage_bits=0), lights, view) * levels
        near = np.abs(v - np.floor(v) - 0.5) <= 1e-5 * np.maximum(1.0, np.abs(v))
        differs = np.round(kg) != np.round(kr)
        assert not np.any(differs & ~near), np.argwhere(differs & ~near)[:5]
        if bits <= 12:
            assert np.mean(differs) < 1e-3
        assert ref[..., :3].max() > 3.0 and got[..., :3].max() > 3.0


# --------------------------------------------------------------------------
# 2. fixed point back to front in front of an environment brighter than 1


def _slab_env(env, **integ):
    from test_review36 import _flat_tf, _profile, _scene

    d = _scene(_profile(np.full(8, 5.0)), {"tf": "linear", "tf_points": _flat_tf(0.1), "samples_per_voxel": 1.0,
                                           **integ})
    d["env"]["radiance"]["value"] = list(env)
    return d


@pytest.mark.parametrize("bits", [4, 8, 12])
@pytest.mark.parametrize("rounding", ["nearest", "truncate"])
def test_fixed_point_back_to_front_starts_from_an_environment_brighter_than_one(bits, rounding):
    """A uniform slab (8 voxels of opacity 0.1, colour (1, 0.5, 0.25), f = 1) in front of a ``constant``
    environment of radiance (5, 3, 0.5), fixed point back to front.

    User's steps: ``mi.load_dict`` with ``accumulation_bits=8``, ``compositing="back_to_front"``;
    ``mi.render``. Before: an OptionError (the buffer held [0, 1]; before that refusal the environment was
    clipped to 1: (1.0, 0.719, 0.359) against float's (2.722, 1.576, 0.358)). After: the buffer gets the
    environment's integer bits (3: values up to 8) and renders the integer twin's value bit for bit, e.g.
    (2.699, 1.5625, 0.359) at 8 bits nearest, within 0.025 of float (12 bits: 0.0017).
    """
    from test_review36 import C0, _render

    from rcq.optics.composite.twins import composite_int_ref

    env = (5.0, 3.0, 0.5)
    _, img = _render(_slab_env(env, accumulation_bits=bits, rounding=rounding, compositing="back_to_front"))
    want, _ = composite_int_ref([[C0] * 8], [[float(np.float32(0.1))] * 8], env, compositing="back_to_front",
                                accumulation_bits=bits, rounding=rounding, headroom=3)
    assert np.array_equal(img[..., :3], np.broadcast_to(want[0], img[..., :3].shape))
    _, ref = _render(_slab_env(env, compositing="back_to_front"))
    assert np.abs(img - ref)[..., :3].max() < {4: 0.6, 8: 0.03, 12: 2e-3}[bits]
    assert img[..., 0].min() > 1.5  # not clipped at 1


def test_fixed_point_back_to_front_warns_of_an_environment_past_its_range():
    """An environment of radiance 1e8 (past 2^24, the buffer's largest range): rendered with a warning
    naming it; front to back (the environment added after the buffer in float) renders it without."""
    from test_review36 import _render

    with pytest.warns(UserWarning, match="environment behind the volume reaches 1e\\+08.*largest range 2\\^24"):
        _, img = _render(_slab_env((1e8, 1.0, 1.0), accumulation_bits=8, compositing="back_to_front"))
    assert np.all(np.isfinite(img))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, ftb = _render(_slab_env((1e8, 1.0, 1.0), accumulation_bits=8))
    assert ftb[..., 0].min() > 1e7


# --------------------------------------------------------------------------
# 3. LinearTF.eval_ref takes the kernel's float32 positions


def test_linear_tf_twin_jumps_where_float32_positions_tie():
    """``LinearTF([[0, red, 0.1], [1, red, 0.1], [1.0000000000000002, green, 0.6], [2, green, 0.6]])`` built in
    code: points 2 and 3 round to one float32 value (1.0), so the kernel jumps there to green.

    User's steps: build that TF, compare ``tf.eval`` with ``tf.eval_ref`` (or ``march_ref`` with a render).
    Before: at v = 1 the kernel gave green (0, 1, 0), opacity 0.6, the twin (float64 positions, a ramp one
    float64 ulp wide) red (1, 0, 0), 0.1. After: the tied positions take their float32 value in the twin
    too (the others stay float64), green 0.6; elsewhere the two agree to float32 rounding, also at v one
    float32 below the tie and at the ends, infinities and
    NaN as before. (XML/CLI/file input with such ties is refused: tests/test_review37.py.)"""
    from rcq.optics.transfer import LinearTF

    x1 = float(np.nextafter(1.0, 2.0))
    tf = LinearTF([[0, 1, 0, 0, 0.1], [1, 1, 0, 0, 0.1], [x1, 0, 1, 0, 0.6], [2, 0, 1, 0, 0.6]])
    below = float(np.nextafter(np.float32(1), np.float32(0)))
    v = np.array([-np.inf, -1.0, 0.0, 0.5, below, 1.0, 1.5, 2.0, 3.0, np.inf], dtype=np.float32)
    c, a = tf.eval(mi.Float(v))
    rgb, alpha = tf.eval_ref(v.astype(np.float64))
    np.testing.assert_allclose(rgb, np.array(c, dtype=np.float64).T, rtol=0, atol=1e-6)
    np.testing.assert_allclose(alpha, np.array(a, dtype=np.float64), rtol=0, atol=1e-6)
    assert tuple(rgb[5]) == (0.0, 1.0, 0.0) and alpha[5] == 0.6
    assert np.all(np.isnan(tf.eval_ref(np.array([np.nan]))[1]))
    # a tie of more than two points, and a one-point TF: still the kernel's
    x2 = float(np.nextafter(x1, 2.0))
    tf3 = LinearTF([[0, 0, 0, 0, 0], [1, 1, 0, 0, 0.2], [x1, 0, 1, 0, 0.4], [x2, 0, 0, 1, 0.8], [2, 1, 1, 1, 1.0]])
    v = np.float32([0.25, below, 1.0, 1.25, 2.0])
    np.testing.assert_allclose(tf3.eval_ref(v.astype(np.float64))[1], np.array(tf3.eval(mi.Float(v))[1]), atol=1e-6)
    one = LinearTF([[0.5, 0.2, 0.3, 0.4, 0.5]])
    rgb, alpha = one.eval_ref(np.array([-1.0, 0.5, 2.0]))
    assert np.all(rgb == [0.2, 0.3, 0.4]) and np.all(alpha == 0.5)
    rgb, alpha = tf.eval_ref(0.5)  # a scalar: rgb (3,), alpha a 0-d value
    assert rgb.shape == (3,) and np.ndim(alpha) == 0


# --------------------------------------------------------------------------
# 4. rcq.composite back to front in fixed point before a background brighter than 1


@pytest.mark.parametrize("bits", [1, 2, 4, 8, 12])
@pytest.mark.parametrize("rounding", ["nearest", "truncate"])
def test_composite_back_to_front_fixed_point_keeps_a_background_above_one(bits, rounding):
    """``rcq.composite(c, a, background, compositing="back_to_front", accumulation_bits=N)`` with a
    background above 1 (the library's own API, which checks colours in [0, 1] but any background >= 0).

    User's steps: ``rcq.composite(np.full((1, 4, 3), 0.5), np.full((1, 4), 0.25), [3, 1.5, 0.25],
    compositing="back_to_front", accumulation_bits=8)``. Before: (0.660, 0.660, 0.422), the background
    clipped silently to 1 per channel, against float's (1.291, 0.816, 0.421) and fixed front to back's
    (1.293, 0.818, 0.423). After: (1.293, 0.816, 0.422): the buffer's colours get the background's integer
    bits, and the integer twin (its default headroom, the fewest bits holding the background) agrees bit
    for bit on hard inputs (grid values, ties, 0, 1, backgrounds of exactly 1, 2 and 4, and 7.3); a
    background past 2^24 is refused, naming it.
    """
    import rcq
    from rcq.errors import OptionError
    from rcq.optics.composite.twins import composite_int_ref

    rng = np.random.default_rng(bits)
    one = 2**bits
    pick = [rng.integers(0, one + 1, (6, 5, 4)) / one, (rng.integers(0, one, (6, 5, 4)) + 0.5) / one,
            rng.choice([0.0, 1.0, 1.0 / one], (6, 5, 4)), rng.uniform(0, 1, (6, 5, 4))]
    v = np.choose(rng.integers(0, 4, (6, 5, 4)), pick)
    c, a = v[..., :3], v[..., 3]
    bg = np.array([[3.0, 1.5, 0.25], [1.0, 2.0, 4.0], [7.3, 0.0, 1.0], [0.5, 0.5, 0.5], [4.0, 4.0, 4.0],
                   [2.0 + 1.0 / one, 1.0 + 0.5 / one, 0.75]])
    got, A = rcq.composite(c, a, bg, compositing="back_to_front", accumulation_bits=bits, rounding=rounding)
    want, _ = composite_int_ref(c, a, bg, compositing="back_to_front", accumulation_bits=bits, rounding=rounding)
    np.testing.assert_array_equal(got, want)
    assert A is None
    flt, _ = rcq.composite(c, a, bg, compositing="back_to_front")
    assert np.abs(got - flt).max() <= len(a[0]) * 2.0 ** -bits + 2.0 ** -bits  # a code per step and the start
    got, _ = rcq.composite(np.full((1, 4, 3), 0.5), np.full((1, 4), 0.25), [3, 1.5, 0.25],
                           compositing="back_to_front", accumulation_bits=bits, rounding=rounding)
    assert abs(got[0, 0] - 1.291) < 8 * 2.0 ** -bits
    with pytest.raises(OptionError, match="'background' reaches 2e\\+07.*2\\^24"):
        rcq.composite(c[:1], a[:1], [2e7, 0, 0], compositing="back_to_front", accumulation_bits=bits)
