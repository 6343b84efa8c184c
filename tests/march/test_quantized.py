"""Quantized compositing and storage precision inside the integrator."""

from decimal import Decimal, localcontext

import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import load_scene, render
from rcq.march.march import march
from rcq.optics.composite.twins import composite_int_ref
from rcq.optics.transfer import LinearTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.classify import classify_voxels, classify_voxels_ref
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene, scene_path


def _fog(**d):
    return render(load_scene(scene_path("fog.xml"), **{k: str(v) for k, v in d.items()}))


def test_back_to_front_equals_front_to_back_in_float():
    ftb = _fog(f=4, fog=0.001)
    btf = _fog(f=4, fog=0.001, compositing="back_to_front")
    # Same segments, same samples, the same analytic sum: float rounding only.
    assert np.abs(ftb - btf).max() < 2e-6


def test_fixed_point_converges_to_float():
    flt = _fog(f=4, fog=0.001)
    errs = [np.abs(_fog(f=4, fog=0.001, bits=b) - flt).max() for b in (8, 12, 16, 24)]
    assert errs[0] > errs[1] > errs[2] > errs[3]
    assert errs[3] < 1e-4  # 512 samples, each within an LSB of 2^-24


def test_8_bit_buffer_loses_the_fog_and_brightens_the_far_object():
    # Section 3.5: fog opacity 0.001 per voxel at f = 4 is 2.5e-4 per sample,
    # below half the 8-bit LSB (1/512): every fog sample rounds to 0, so the
    # tunnel's walls vanish and the far block loses its veil.
    flt = _fog(f=4, fog=0.001)
    b8 = _fog(f=4, fog=0.001, bits=8)
    block, wall = (32, 32), (32, 20)
    assert b8[block].sum() > flt[block].sum() + 0.05
    assert np.all(b8[wall] == 0.0) and flt[wall].min() > 0.03


def test_storage_quantization_matches_twin(rng):
    scene = load_scene(scene_path("fog.xml"), order="pre")
    grid = scene.integrator().renderer.grid(scene)
    from rcq.optics.transfer import LinearTF

    tf = LinearTF(np.c_[np.linspace(0, 200, 6), rng.uniform(0, 1, (6, 4)) ** 3])
    # The twin's channel values before storage, float32-rounded as store_ref rounds them
    x32 = classify_voxels_ref(grid, RaycastOptions(order="pre", tf=tf), (), (0, 0, 1)).astype(np.float32)
    x32 = x32.astype(np.float64)
    for bits, enc in ((6, "linear"), (8, "sqrt"), (12, "linear"), (16, "sqrt")):
        opts = RaycastOptions(order="pre", tf=tf, storage_bits=bits, alpha_encoding=enc)
        got = np.array(classify_voxels(grid, opts, (), (0, 0, 1)), dtype=np.float64)
        ref = classify_voxels_ref(grid, opts, (), (0, 0, 1))
        levels = 2**bits - 1
        y = x32 * levels  # each channel's code position, rounded to the nearest code
        # Where float32 and float64 round a value lying within rounding of a code boundary differently the
        # codes differ, by one code, and only there. The kernel's channel value fma(s_k, v - x_k, c_k) of
        # float32 c_k and s_k (|s_k (v - x_k)| <= 1 here) differs from the twin's float32 one by at most four
        # half-ulps of a value <= 1 (c_k, s_k, the fma, the twin's own rounding): E = 2^-23, i.e. a code
        # position within levels E of the boundary k + 1/2. The sqrt encoding codes sqrt(alpha), taken in
        # float64 (half an ulp of it, 2^-53 sqrt(alpha); float32's 2^-24 before review100), a's error E halved
        # over sqrt(alpha) to first order.
        # (Before: a mismatch in fewer than 0.1 % of the voxels; but fog.xml's grid holds two values, 1 and
        # 200, so one value's code at a boundary changes 1/32 or 31/32 of the voxels: seed 2933741072, 16 bits
        # sqrt, alpha at v = 200 at code position 7328.49994 (7328.50005 after the float32 sqrt), 3.1 % of
        # the voxels; 2 of 470 seeds. Measured over 1000 seeds: |kernel - twin| at most 0.50
        # of E, the sqrt's at most 0.55 of its bound; the mismatches 0.06 and 0.18 of delta from the boundary.)
        E = 2.0**-23
        delta = np.full(y.shape, levels * E)
        if enc == "sqrt":
            got[..., 3], ref[..., 3] = np.sqrt(got[..., 3]), np.sqrt(ref[..., 3])
            root = np.sqrt(x32[..., 3])
            y[..., 3] = root * levels
            delta[..., 3] = levels * (2.0**-53 * root + E / (2 * np.maximum(root, 1e-30)))
        codes = np.abs(got - ref)
        assert codes.max() <= 1.0 / levels + 1e-7
        off = codes > 1e-7
        tie = np.abs(y - np.floor(y) - 0.5)
        assert np.all(tie[off] <= delta[off]), (bits, enc, np.argwhere(off)[:3], (tie[off] / delta[off]).max())


def test_sqrt_encoding_keeps_thin_fog():
    # Fog of opacity 1e-4 per voxel: 8-bit linear storage (LSB 1/255) rounds
    # it to 0; sqrt encoding stores sqrt(1e-4) = 0.01 = 2.55 LSB -> 3/255,
    # squared 1.4e-4: the fog stays, about as 16-bit linear storage has it.
    kw = dict(order="pre", f=2, fog=1e-4)
    ref = _fog(**kw)
    lin8 = _fog(**kw, storage=8)
    sqrt8 = _fog(**kw, storage=8, encoding="sqrt")
    lin16 = _fog(**kw, storage=16)
    wall = (32, 20)
    assert np.all(lin8[wall] == 0.0) and ref[wall].min() > 0
    e = {name: np.abs(img - ref).mean() for name, img in (("lin8", lin8), ("sqrt8", sqrt8), ("lin16", lin16))}
    assert e["sqrt8"] < 0.5 * e["lin8"], e
    assert e["lin16"] < e["sqrt8"], e


@pytest.mark.parametrize("d, words", [
    ({"order": "post", "storage": 8}, "'storage_bits' quantizes the pre-classified RGBA grid"),
    ({"order": "pre", "encoding": "sqrt"}, "alpha_encoding='sqrt' stores sqrt(alpha)"),
    ({"bits": 40}, "'accumulation_bits' must be 0 (float) or an integer from 1 to 32"),
    ({"order": "pre", "storage": 4}, "'storage_bits' must be 0 (float) or an integer from 6 to 16"),
    ({"rounding": "up"}, "'rounding' must be one of 'nearest', 'truncate'"),
])
def test_bad_precision_options(d, words):
    from rcq.errors import OptionError

    with pytest.raises(OptionError) as err:
        load_scene(scene_path("fog.xml"), **{k: str(v) for k, v in d.items()})
    assert words in str(err.value)


# --------------------------------------------------------------------------
# The march's fixed point against the integer twin, ray by ray.
#
# An 8^3 grid on [-1, 1]^3 (h = 1/4) of integer values 0 .. K-1, seen head-on
# along -z through voxel centres: t runs from 4 to 6 exactly in float32, so
# at f = 1 the 8 segments are whole, each samples a voxel centre (value
# exactly an integer, no interpolation weight), and a linear TF with a
# control point at each integer returns that point's (colour, alpha)
# exactly. The samples of ray (y, x), front first, are data[7 .. 0, y, x].


def _hard_rgba(rng, bits, k):
    """k float32 (r, g, b, alpha) rows from grid values, ties, 0, 1, 2^-N, 1 - 2^-N and random floats."""
    one = 2**bits
    top = min(one, 2**22)  # ties (j + 1/2)/2^N are float32 for j < 2^23
    pick = [
        lambda n: rng.integers(0, one + 1, n) / one,
        lambda n: (rng.integers(0, top, n) + 0.5) / one,
        lambda n: rng.choice([0.0, 1.0, 1.0 / one, 1.0 - 1.0 / one], n),
        lambda n: rng.uniform(0, 1, n),
    ]
    vals = np.stack([p(4 * k) for p in pick])[rng.integers(0, 4, 4 * k), np.arange(4 * k)]
    vals = vals.astype(np.float32).astype(np.float64)  # what the kernel's TF holds
    return vals.reshape(k, 4)


def _columns(grid, opts, shape):
    Z, Y, X = shape
    iy, ix = np.meshgrid(np.arange(Y), np.arange(X), indexing="ij")
    x, y = -1 + (ix.ravel() + 0.5) * 2 / X, -1 + (iy.ravel() + 0.5) * 2 / Y
    o = np.c_[x, y, np.full(x.size, 5.0)].astype(np.float32)
    d = np.tile(np.float32([0, 0, -1]), (x.size, 1))
    C, T, steps = march(make_plan(grid, opts), mi.Point3f(*o.T), mi.Vector3f(*d.T), mi.Float(np.inf), True)
    C = np.array(C, dtype=np.float64).T
    T = None if T is None else np.array(T, dtype=np.float64)
    return C, T, np.array(steps), iy.ravel(), ix.ravel()


def _check_against_twin(C, T, colors, alphas, bits, rounding, compositing):
    Ci, Ai = composite_int_ref(colors, alphas, compositing=compositing, accumulation_bits=bits, rounding=rounding)
    # k / 2^N (N <= 24) and 1 - k / 2^N are exact in the march's float32 output.
    assert np.array_equal(C, Ci)
    if compositing == "front_to_back":
        assert np.array_equal(1.0 - T, Ai)


def _pairwise(bits_list):
    """(bits, rounding, compositing) over every combination, as pytest params: in the default run the rows that
    cover every pair of two factors' values (each buffer size with both roundings and both orders, each
    rounding with both orders; review317), the others marked slow (``-m slow``). Each row builds kernels of its
    own (the three are branches taken at trace time): 16 + 12 rows took 120 s of a 2-core machine at a load
    of 25; 8 + 6 of them are in the default run (since session 35 4 + 6: the f = 1 test takes :func:`_one_each`)."""
    kept = {("nearest", "front_to_back"), ("truncate", "back_to_front")}
    out = []
    for i, bits in enumerate(bits_list):
        for rounding in ("nearest", "truncate"):
            for compositing in ("front_to_back", "back_to_front"):
                # even rows of bits: the pairs (nearest, front to back) and (truncate, back to front); odd: the others
                pick = ((rounding, compositing) in kept) == (i % 2 == 0)
                out.append(pytest.param(bits, rounding, compositing, id=f"{bits}-{rounding}-{compositing}",
                                        marks=() if pick else pytest.mark.slow))
    return out


def _one_each(bits_list):
    """As :func:`_pairwise`, the default run keeping fewer rows (session 35): buffer size i with the i-th of the four
    (rounding, compositing) pairs, so that each size and each pair is kept once (rows :func:`_pairwise` kept)."""
    pairs = [("nearest", "front_to_back"), ("nearest", "back_to_front"), ("truncate", "back_to_front"),
             ("truncate", "front_to_back")]
    return [pytest.param(bits, rounding, compositing, id=f"{bits}-{rounding}-{compositing}",
                         marks=() if (rounding, compositing) == pairs[i % 4] else pytest.mark.slow)
            for i, bits in enumerate(bits_list) for rounding in ("nearest", "truncate")
            for compositing in ("front_to_back", "back_to_front")]


# slow tier (session 35): 4 of review317's 8 rows; the default run keeps the march against the integer twin with each
# buffer size and each (rounding, compositing) pair once here (:func:`_one_each`), and each buffer size with both
# roundings and both orders at f = 2 in ::test_march_fixed_point_at_f_2_codes_the_corrected_opacity
@pytest.mark.parametrize("bits, rounding, compositing", _one_each([8, 12, 16, 24]))
def test_march_fixed_point_equals_integer_twin_at_f_1(rng, bits, rounding, compositing):
    K = 64
    rgba = _hard_rgba(rng, bits, K)
    tf = LinearTF(np.c_[np.arange(K), rgba])
    data = rng.integers(0, K, (8, 8, 8)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data)))
    opts = RaycastOptions(tf=tf, samples_per_voxel=1.0, termination=0.0, accumulation_bits=bits,
                          rounding=rounding, compositing=compositing)
    C, T, steps, iy, ix = _columns(grid, opts, data.shape)
    assert np.all(steps == 8)
    idx = data[::-1, iy, ix].T.astype(np.int64)  # (rays, 8), front sample first
    _check_against_twin(C, T, rgba[idx, :3], rgba[idx, 3], bits, rounding, compositing)


def _corrected_exact(alpha: float, r: float) -> Decimal:
    with localcontext() as ctx:
        ctx.prec = 60
        return 1 - ((1 - Decimal(alpha)).ln() * Decimal(r)).exp()


@pytest.mark.parametrize("bits, rounding, compositing", _pairwise([8, 16, 24]))
def test_march_fixed_point_at_f_2_codes_the_corrected_opacity(rng, bits, rounding, compositing):
    # f = 2: 16 segments of h/2 per column; the grid is constant along z, so
    # each sample of column (y, x) has opacity alpha' = 1 - (1 - alpha)^(1/2)
    # of that column's alpha. Columns whose exact alpha' lies within 2^-40 of
    # a code boundary are left out: elsewhere the derived bound (2^-48
    # relative) leaves the code no room to move, and the twin, given alpha'
    # to float64 precision, must agree bit for bit.
    K = 16
    rgba = _hard_rgba(rng, bits, K)
    rgba[:, 3] = np.r_[rng.uniform(0, 1, K - 2), 0.0, 1.0].astype(np.float32)
    shift = 0.5 if rounding == "nearest" else 0.0
    a_exact = [_corrected_exact(a, 0.5) for a in rgba[:, 3]]
    far = [abs((y * 2**bits + Decimal(shift)) - round(y * 2**bits + Decimal(shift))) > Decimal(2.0**-40) * 2**bits
           or a in (0.0, 1.0) for y, a in zip(a_exact, rgba[:, 3], strict=True)]
    col = rng.integers(0, K, (8, 8))
    data = np.broadcast_to(col, (8, 8, 8)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data)))
    opts = RaycastOptions(tf=LinearTF(np.c_[np.arange(K), rgba]), samples_per_voxel=2.0, termination=0.0,
                          accumulation_bits=bits, rounding=rounding, compositing=compositing)
    C, T, steps, iy, ix = _columns(grid, opts, data.shape)
    assert np.all(steps == 16)
    k = col[iy, ix]
    keep = np.array(far)[k]
    alphas = np.repeat(np.array([float(y) for y in a_exact])[k][:, None], 16, axis=1)
    colors = np.repeat(rgba[k, None, :3], 16, axis=1)
    _check_against_twin(C[keep], None if T is None else T[keep], colors[keep], alphas[keep], bits, rounding,
                        compositing)
    assert keep.mean() > 0.8  # the exclusions are rare: the test still sees most columns


def test_march_alpha_three_quarters_at_f_2_is_a_boundary_case():
    # alpha = 3/4 at f = 2: alpha' = 1 - sqrt(1/4) = 1/2 exactly, on the grid
    # (code 2^(N-1)). The float64 correction may land an ulp either side, so
    # the code may be 2^(N-1) - 1 under truncate, never further off; here it
    # comes out exact (segment_opacity_f64(0.75, 0.5) == 0.5).
    data = np.zeros((8, 8, 8), np.float32)
    tf = LinearTF([[0, 1, 1, 1, 0.75], [1, 1, 1, 1, 0.75]])
    grid = find_grid(mi.load_dict(grid_scene(data)))
    opts = RaycastOptions(tf=tf, samples_per_voxel=2.0, termination=0.0, accumulation_bits=16,
                          rounding="truncate")
    C, T, steps, _, _ = _columns(grid, opts, data.shape)
    # One sample: A = 1/2. Sixteen: the exact buffer has A_k = 1 - 2^-k to 16 bits,
    # A_16 = 1 - 2^-16 (each step halves the transmittance exactly).
    assert np.all(1.0 - T == 1 - 2.0**-16)


# slow tier (session 35): [d2] (preintegrated with jitter, 0.9 s cold); the default run keeps the jittered first
# segment in [d0] and preintegrated's partial last segment in [d3]
@pytest.mark.parametrize("d", [
    {"order": "post", "f": 2, "jitter": True},
    {"order": "pre", "f": 0.5},
    pytest.param({"order": "preintegrated", "f": 2, "jitter": True}, marks=pytest.mark.slow),
    {"order": "preintegrated", "f": 1, "compositing": "back_to_front"},
], ids=[f"d{i}" for i in range(4)])
def test_fixed_point_segments_converge_to_float(d):
    # Partial segments (the jittered first one, the last) carry r = length/h
    # (or length/dt pre-integrated): a wrong exponent there would leave an
    # error of a whole sample's opacity, far above the 24-bit rounding
    # (512 samples at most, each within 2^-24: 3e-5).
    kw = {k: v for k, v in d.items() if k not in ("jitter",)}
    scene = load_scene(scene_path("fog.xml"), fog="0.01", res="24", **{k: str(v) for k, v in kw.items()})
    # A 256^2 table: float and fixed point share it, and the auto size for the
    # fog's step (4096^2) would cost seconds to build.
    scene.integrator().set_options(jitter=d.get("jitter", False), preintegration_table=256)
    flt = render(scene, seed=3)
    scene.integrator().set_options(accumulation_bits=24)
    b24 = render(scene, seed=3)
    assert np.abs(b24 - flt).max() < 1e-4
