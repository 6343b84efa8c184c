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


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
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
    kernel's float32 TF and shading against float64), on 99.9 % exactly; before, the kernel clipped at 1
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
        assert np.mean(np.round(kg) != np.round(kr)) < 1e-3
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
