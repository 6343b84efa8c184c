"""The gather-based data lookup against its float64 twins, in every storage format."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import render
from rcq.volume.gradient import gradient, gradient_ref
from rcq.volume.grid import trilinear_ref
from rcq.volume.lookup import DATA_FORMATS, DataLookup
from tests.conftest import grid_scene


def _p3(u):
    return mi.Point3f(*np.asarray(u, dtype=np.float32).T)


def _grid(rng, fmt):
    shape = tuple(int(s) for s in rng.integers(1, 12, 3))
    data = rng.uniform(0, 3, shape).astype(np.float32)
    data[rng.uniform(size=shape) < 0.2] = 0.0
    if fmt == "float16":
        data[rng.uniform(size=shape) < 0.1] = rng.uniform(1e-7, 6e-5)  # half's subnormals
    return data


@pytest.mark.parametrize("fmt", DATA_FORMATS)
def test_lookup_matches_twin(rng, fmt):
    data = _grid(rng, fmt)
    lut = DataLookup(data, fmt)
    stored = lut.stored(data)
    # Points inside, on the border and outside the unit cube (clamped).
    u = rng.uniform(-0.2, 1.2, (4000, 3))
    u[:200] = np.round(u[:200] * 4) / 4
    u32 = u.astype(np.float32).astype(np.float64)  # the kernel sees float32 points
    v = np.array(lut.eval(_p3(u))[0], dtype=np.float64)
    ref = trilinear_ref(stored, u32)
    # Nested lerps in float32: a few ulps of the largest corner (3 here).
    assert np.abs(v - ref).max() < 3 * 4e-7 * max(1.0, float(np.abs(stored).max()))


# slow tier (session 36): [float16]; the default run keeps the value and gradient against their twins in [float32]
# and [uint8], and float16's value in ::test_lookup_matches_twin
@pytest.mark.parametrize("fmt", [f if f != "float16" else pytest.param(f, marks=pytest.mark.slow)
                                 for f in DATA_FORMATS])
def test_value_and_gradient_match_twins(rng, fmt):
    data = _grid(rng, fmt)
    lut = DataLookup(data, fmt)
    stored = lut.stored(data)
    A = rng.normal(size=(3, 3))
    u = rng.uniform(-0.1, 1.1, (3000, 3))
    u32 = u.astype(np.float32).astype(np.float64)
    v, g = gradient(lut, _p3(u), data.shape[::-1], A.tolist(), with_value=True)
    g = np.array(g, dtype=np.float64).T
    np.testing.assert_allclose(np.array(v, dtype=np.float64), trilinear_ref(stored, u32), rtol=0, atol=2e-6)
    # |dv/du_k| <= N_k * max|v|, then the matrix; float32 differences of
    # values up to 3 lose about 1e-6 each.
    scale = np.abs(A).sum() * max(data.shape) * 3.0
    assert np.abs(g - gradient_ref(stored, u32, A)).max() < 1e-6 * scale


def test_storage_rounding(rng):
    data = rng.uniform(0, 2, (5, 6, 7)).astype(np.float32)
    data[0, 0, 0] = 0.0
    data[1, 1, 1] = 1e-5  # a half subnormal
    u8 = DataLookup(data, "uint8").stored(data)
    step = float(data.max()) / 255
    assert np.abs(u8 - data).max() <= step / 2 + 1e-6  # 256 levels over [0, max]: half a level
    assert u8[0, 0, 0] == 0.0  # empty space stays exactly empty
    f16 = DataLookup(data, "float16").stored(data)
    # Round to nearest, 11 significant bits; below 2^-14 (half's subnormals) the
    # spacing is 2^-24, so the error is at most 2^-25 there.
    assert np.all(np.abs(f16 - data) <= np.maximum(2.0**-11 * np.abs(data), 2.0**-25))
    constant = DataLookup(np.full((3, 3, 3), 0.7, np.float32), "uint8")
    assert np.all(constant.stored(np.full((3, 3, 3), 0.7, np.float32)) == np.float32(0.7))


def test_bad_formats():
    with pytest.raises(OptionError, match="'data_format' must be one of float32, float16, uint8"):
        DataLookup(np.zeros((2, 2, 2), np.float32), "int4")
    with pytest.raises(OptionError, match="65504"):
        DataLookup(np.full((2, 2, 2), 1e5, np.float32), "float16")


@pytest.mark.parametrize("fmt", ["float16", "uint8"])
def test_skipping_is_exact_for_narrow_formats(rng, fmt):
    # Values that sit just below the TF's first nonzero opacity in float32
    # may round up into it when stored: the block bounds must see the stored
    # values, or skipping would drop samples that the unskipped march takes.
    data = np.zeros((48, 48, 48), np.float32)
    data[20:28, 20:28, 20:28] = rng.uniform(0.2, 1.0, (8, 8, 8))
    data[20, 20, 20] = 1.0  # uint8: 255 levels of 1/255
    # 0.10099 < 0.101, where the TF's opacity starts; stored, it becomes
    # 0.101013 (float16's nearest) or 26/255 = 0.10196 (uint8): visible.
    data[18:20, 18:20, 14:16] = np.float32(0.10099)  # in blocks of its own, seen by the camera
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.101 0 0 0 0; 1 1 0.6 0.3 0.6",
             "data_format": fmt}
    scene = mi.load_dict(grid_scene(data, integrator=integ, env=[0.1, 0.1, 0.1], res=(24, 24)))
    r = scene.integrator().renderer
    r.count_samples = True
    skipped = render(scene, seed=1)
    n_skip = float(dr.sum(r.last_steps)[0])
    r.set_options(empty_space_skipping=False)
    full = render(scene, seed=1)
    n_full = float(dr.sum(r.last_steps)[0])
    assert np.array_equal(full, skipped) and n_skip < n_full


def test_lookup_of_nan_and_infinite_points_stays_in_the_grid():
    # A ray that misses the box has t = inf, and 0 * inf = NaN: such points
    # reach the lookup in masked or discarded lanes and must read inside the
    # array (as the border value), never outside it.
    data = np.arange(27, dtype=np.float32).reshape(3, 3, 3)
    lut = DataLookup(data, "float32")
    nan, inf = float("nan"), float("inf")
    p = mi.Point3f(mi.Float([nan, inf, -inf, 0.5]), mi.Float([nan, 0.5, 0.5, inf]), mi.Float([0.5, 0.5, 0.5, -inf]))
    v = np.array(lut.eval(p)[0])
    assert np.all(np.isfinite(v)) and np.all((v >= 0) & (v <= 26))
    v, du = lut.eval_gradient(p)
    assert np.all(np.isfinite(np.array(v)))


def test_too_many_voxels_for_32_bit_indices():
    big = np.lib.stride_tricks.as_strided(np.zeros(1, np.float32), shape=(1700, 1700, 1700), strides=(0, 0, 0))
    with pytest.raises(OptionError, match="32-bit indices"):
        DataLookup(big, "float32")
