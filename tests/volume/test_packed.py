"""The bricked lookup (rcq.volume.packed) against the float64 twin and against DataLookup, bit for bit."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import render
from rcq.volume.grid import trilinear_ref
from rcq.volume.lookup import DATA_FORMATS, WRAPS, DataLookup
from rcq.volume.packed import BRICK, PackedLookup, half_to_float
from tests.conftest import grid_scene


def _p3(u):
    return mi.Point3f(*np.asarray(u, dtype=np.float32).T)


def _grid(rng, fmt, shape=None):
    """Random values with the hard ones mixed in: zeros, ones, runs of equal values (ties), half subnormals."""
    if shape is None:
        # 1 to 2.5 bricks along each axis (padded), so that cells straddle bricks
        shape = tuple(int(s) for s in rng.integers(1, 2 * BRICK + 6, 3))
    data = rng.uniform(-1, 3, shape).astype(np.float32)
    data[rng.uniform(size=shape) < 0.15] = 0.0
    data[rng.uniform(size=shape) < 0.15] = 1.0
    flat = data.reshape(-1)
    if flat.size > 4:
        flat[1:4] = flat[0]  # a run of equal neighbours
    if fmt == "float16":
        data[rng.uniform(size=shape) < 0.1] = rng.uniform(1e-7, 6e-5)
    return data


def _points(rng, shape, n=4000):
    """Unit-cube points: inside, beyond the box (every wrap mode reaches there), on voxel centres
    (weights 0), on cell midpoints (weights 1/2: ties), and on the box's faces."""
    res = np.array(shape[::-1], dtype=np.float64)
    u = rng.uniform(-1.3, 2.3, (n, 3))
    k = n // 8
    u[:k] = (rng.integers(-2 * res.astype(int) - 1, 2 * res.astype(int) + 1, (k, 3)) + 0.5) / res
    u[k:2 * k] = rng.integers(-res.astype(int), 2 * res.astype(int) + 1, (k, 3)) / res
    u[2 * k:3 * k] = rng.choice([0.0, 1.0], (k, 3))
    return u.astype(np.float32).astype(np.float64)  # the kernel sees float32 points


@pytest.mark.parametrize("wrap", WRAPS)
@pytest.mark.parametrize("fmt", DATA_FORMATS)
def test_packed_matches_twin(rng, fmt, wrap):
    data = _grid(rng, fmt)
    lut = PackedLookup(data, fmt, wrap=wrap)
    stored = lut.stored(data)
    u = _points(rng, data.shape)
    v = np.array(lut.eval(_p3(u))[0], dtype=np.float64)
    ref = trilinear_ref(stored, u, wrap)
    # Two roundings in float32: (1) seven nested lerps fma(t, b - a, a), each rounding b - a and
    # the fma: a few ulps (2^-24 relative) of the largest corner |c| <= 3; (2) the grid coordinate
    # x = fma(u, N, -0.5), rounded to within 2^-24 |x|, moves each axis's weight by as much, and the
    # value by that times the spread of the corners (<= 4), on each of the three axes.
    x_max = float(np.max(np.abs(u) * np.array(data.shape[::-1]) + 0.5))
    tol = 8 * 2.0**-24 * 3.0 + 3 * 2.0**-24 * x_max * 4.0
    assert np.abs(v - ref).max() < tol


# slow tier (session 34): the default run keeps each data format and each wrap mode once in
# tests/volume/test_packed.py::test_packed_equals_data_lookup_bit_for_bit (float32-clamp, float16-repeat, uint8-mirror)
@pytest.mark.parametrize("fmt, wrap", [
    (f, w) if DATA_FORMATS.index(f) == WRAPS.index(w) else pytest.param(f, w, marks=pytest.mark.slow)
    for f in DATA_FORMATS for w in WRAPS])
def test_packed_equals_data_lookup_bit_for_bit(rng, fmt, wrap):
    """Same stored values, weights and lerps: value and gradient stencil equal to DataLookup's exactly."""
    data = _grid(rng, fmt)
    a, b = DataLookup(data, fmt, wrap=wrap), PackedLookup(data, fmt, wrap=wrap)
    p = _p3(_points(rng, data.shape))
    np.testing.assert_array_equal(np.array(b.eval(p)[0]), np.array(a.eval(p)[0]))
    (va, ga), (vb, gb) = a.eval_gradient(p), b.eval_gradient(p)
    np.testing.assert_array_equal(np.array(vb), np.array(va))
    for x, y in zip(gb, ga, strict=True):
        np.testing.assert_array_equal(np.array(x), np.array(y))


@pytest.mark.parametrize("fmt", DATA_FORMATS)
def test_constant_grids_are_exact(rng, fmt):
    """A grid of one value c returns c exactly everywhere (every lerp of equal corners is exact), 0 and 1 included."""
    shape = (5, 9, 12)
    for c in (0.0, 1.0, 2.5):
        lut = PackedLookup(np.full(shape, c, dtype=np.float32), fmt)
        v = np.array(lut.eval(_p3(_points(rng, shape)))[0])
        np.testing.assert_array_equal(v, np.float32(c))


def test_layout_is_bricked(rng):
    """The device array holds the grid in bricks: voxel (x, y, z) of the padded grid at the brick index
    (so a row-by-row copy, the feature switched off, fails this)."""
    data = rng.uniform(0, 1, (10, 11, 13)).astype(np.float32)
    lut = PackedLookup(data, "float32")
    arr = np.array(lut.array)
    padded = np.pad(data, 3, mode="edge")
    for z, y, x in rng.integers(0, [16, 17, 19], (200, 3)):
        B = BRICK
        idx = (((z // B) * lut.bricks[1] + (y // B)) * lut.bricks[0] + (x // B)) * B**3 \
            + (z % B) * B * B + (y % B) * B + (x % B)
        assert arr[idx] == padded[z, y, x]
    assert not np.array_equal(arr[:padded.size], padded.ravel())


def test_half_decode_exhaustive():
    """Every finite half (all 63488 bit patterns with exponent < 31), low and high half of a word,
    decodes to NumPy's float16 -> float32 bit for bit; the magnitude-only form drops the sign only."""
    bits = np.arange(1 << 16, dtype=np.uint32)
    bits = bits[(bits & 0x7C00) != 0x7C00]
    want = bits.astype(np.uint16).view(np.float16).astype(np.float32)
    lo = np.array(half_to_float(mi.UInt32(bits), False))
    hi = np.array(half_to_float(mi.UInt32(bits << 16 | 0x3C00), True))
    np.testing.assert_array_equal(lo.view(np.uint32), want.view(np.uint32))
    np.testing.assert_array_equal(hi.view(np.uint32), want.view(np.uint32))
    mag = np.array(half_to_float(mi.UInt32(bits), False, signed=False))
    np.testing.assert_array_equal(mag, np.abs(want))
    # The check can fail: a decode that re-biases subnormals like normals is caught.
    moved = (mi.UInt32(bits) << 13) & 0x0FFFE000
    wrong = np.array(dr.reinterpret_array(mi.Float, moved + (112 << 23)))
    assert not np.array_equal(np.abs(wrong), np.abs(want))


def test_grid_selects_packed_unless_told(rng):
    """Bricks for the trilinear filter unless told not to; nearest reads row by row (PackedLookup refuses it)."""
    from rcq.volume.grid import Grid

    data = rng.uniform(0, 1, (4, 5, 6)).astype(np.float32)
    g = Grid(data=data.copy(), to_local=np.eye(4))
    assert type(g.store("float32")) is PackedLookup
    assert type(g.row_lookup()) is DataLookup
    g.packed = False
    assert type(g.store("uint8")) is DataLookup
    g.packed, g.filter = True, "nearest"
    assert type(g.store("float32")) is DataLookup
    with pytest.raises(OptionError, match="trilinear"):
        PackedLookup(data, "float32", filter="nearest")


# slow tier (session 36): [options0] and [options2]; the default run keeps the packed lookup's renders equal to
# DataLookup's bit for bit in [options1] (post, shaded through the gradient stencil, float16) and [options3]
# (pre-integrated)
@pytest.mark.parametrize("options", [
    pytest.param({"order": "post"}, marks=pytest.mark.slow),
    {"order": "post", "shading": "phong", "data_format": "float16"},
    pytest.param({"order": "pre", "data_format": "uint8"}, marks=pytest.mark.slow),
    {"order": "preintegrated"},
])
def test_renders_equal_with_either_lookup(rng, options):
    """The packed lookup changes no pixel: whole renders (post, shaded through the gradient stencil,
    the pre-classified grid built from it, pre-integrated) equal those with DataLookup bit for bit."""
    data = _grid(rng, "float32", shape=(11, 13, 17))
    data = np.abs(data)
    integ = {"type": "raycast", "samples_per_voxel": 1.5, "tf": "linear",
             "tf_points": "0 0 0 0 0; 0.5 1 0.5 0 0.4; 3 0 0.5 1 0.9", **options}
    scene = mi.load_dict(grid_scene(data, integrator=integ, res=(16, 16)))
    if options.get("shading"):
        scene = mi.load_dict({**grid_scene(data, integrator=integ, res=(16, 16)),
                              "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.6]}})
    renderer = scene.integrator().renderer
    packed = render(scene)
    assert type(renderer._grid.lookup) is PackedLookup
    renderer._grid.packed = False
    renderer._grid.store(renderer._grid.data_format)
    for cache in renderer.caches.values():
        cache.clear()
    plain = render(scene)
    assert type(renderer._grid.lookup) is DataLookup
    assert np.abs(packed).max() > 0
    np.testing.assert_array_equal(packed, plain)


def test_too_many_bricked_voxels_is_refused():
    """The bricked index must stay below 2^32: refused before anything is allocated."""

    class Huge:  # a stand-in for a padded grid of 1700^3 voxels, never allocated
        shape = (1700, 1700, 1700)

    lut = PackedLookup.__new__(PackedLookup)
    lut.filter = "trilinear"
    with pytest.raises(OptionError, match="32-bit"):
        lut._store(Huge())


def _kernel_ops(scene):
    """Operation count of the largest kernel of one render (Dr.Jit's kernel history)."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = render(scene)
        return img, max(k.get("operation_count", 0) for k in dr.kernel_history())
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


# slow tier (session 36): seven of the ten; the default run keeps the read-ahead's image bit for bit and its kernel
# differing with a TF in [options0], without one under per-sample jumps and back-to-front compositing in [options6],
# and the shaded march's kernel unchanged in [options9]
_AHEAD = [
    {"tf": "linear"},
    {"tf": "linear", "compositing": "back_to_front", "jitter": True},
    {"tf": "linear", "accumulation_bits": 12, "opacity_correction": False},
    {"tf": "linear", "empty_space_skipping": False},
    {"tf": "linear", "per_sample_jumps": True},
    {"tf": "linear", "error_target": 1.0 / 255.0, "samples_per_voxel": 0.5},
    {"tf": "none", "per_sample_jumps": True, "compositing": "back_to_front"},
    {"tf": "none"},
    {"tf": "none", "albedo": 0.7},
    {"tf": "linear", "shading": "phong"},
]


@pytest.mark.parametrize("options", [o if i in (0, 6, 9) else pytest.param(o, marks=pytest.mark.slow)
                                     for i, o in enumerate(_AHEAD)])
def test_read_ahead_changes_no_pixel(rng, monkeypatch, options):
    """The march's read-ahead (the next segment's value looked up one iteration early) renders every
    option's image bit for bit as the plain march does; it is in the kernel where it applies (the
    kernels differ) and absent where it does not (shaded: the same kernel)."""
    import rcq.march.march as march
    from rcq.march.skip import Skipper

    options = dict(options)
    albedo = options.pop("albedo", 0.0)
    monkeypatch.setattr(Skipper, "per_sample", options.pop("per_sample_jumps", False))
    data = np.abs(_grid(rng, "float32", shape=(9, 14, 12)))
    data[:, :, :4] = 0.0  # an empty slab: skipping has gaps to jump
    integ = {"type": "raycast", "samples_per_voxel": 1.7, **options}
    if options["tf"] != "none":
        integ["tf_points"] = "0 0 0 0 0; 0.5 1 0.5 0 0.4; 3 0 0.5 1 0.9"
    d = grid_scene(data, integrator=integ, res=(16, 16), albedo=albedo, env=[0.3, 0.4, 0.5])
    d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6]}
    scene = mi.load_dict(d)
    ahead, ops_ahead = _kernel_ops(scene)
    monkeypatch.setattr(march, "READ_AHEAD", False)
    plain, ops_plain = _kernel_ops(scene)
    assert np.abs(plain).max() > 0
    np.testing.assert_array_equal(ahead, plain)
    if options.get("shading") == "phong":
        assert ops_ahead == ops_plain
    else:
        assert ops_ahead != ops_plain
