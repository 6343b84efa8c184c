r"""review316: a head-on ray an ulp off unit length marches what the exact ray marches, on any CPU.

Mitsuba normalises a camera ray's direction with Dr.Jit's FastMath ``dr.rsqrt`` (the CPU's estimate and a
Newton step). On AVX-512 and on this machine (AMD EPYC, Zen 3, AVX2) the head-on ray of test_review36's
orthographic camera is (0, 0, -1); under Intel's AVX2 rounding (review300: ``RCQ_TEST_LLVM_TARGET=haswell`` on
an Intel core) it is (0, 0, -0.99999994), every t along it 2^-24 long. The march counted its segments as
:math:`\lceil (t_1 - t_0)/\Delta t\rceil`, so a chord of whole steps (N whole voxels at f = 0.5, N even:
:math:`(t_1 - t_0)/\Delta t = N/2` exactly) took a sliver of a segment more, weighed as a whole voxel without
opacity correction: T = 0.7^5 for 0.7^4 (test_review36's slab). The count now has a relative slack of 2^-20
(:data:`rcq.march.segments.COUNT_SLACK`), a last segment within it of a whole step is coded as whole in fixed
point, and a light within 2^-20 of straight behind the sample adds no highlight
(:data:`rcq.optics.shade.BACKLIGHT_H2`).

The rays here are built with the ulp in them (directions (0, 0, -(1 - 2^-24)) and (0, 0, -(1 + 2^-23)), the
float32 numbers either side of 1), so each test checks the property on this machine whatever its own rsqrt.
Each failed before review316 (checked by setting ``COUNT_SLACK`` and ``BACKLIGHT_H2`` to 0, the code before:
see each test).
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from rcq.march import segments
from rcq.march.march import march
from rcq.march.march_ref import march_ref
from rcq.optics.shade import Light, Phong, blinn_phong, blinn_phong_ref
from rcq.optics.transfer import LinearTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene

#: the z component of head-on directions: exact, an ulp short of unit length (Intel AVX2's rsqrt), an ulp long
HEAD_ON = {"exact": 1.0, "short": 1.0 - 2.0**-24, "long": 1.0 + 2.0**-23}
A = float(np.float32(0.3))  # the TF's opacity as the kernel holds it


def _slab(N: int):
    """test_review36's slab: N voxels of one value along z, 4 x 4 across, filling [-1, 1]^3: h = min(2/N, 1/2)."""
    return find_grid(mi.load_dict(grid_scene(np.full((N, 4, 4), 0.5, np.float32))))


def _rays(rng, n: int, z: float):
    """n rays from z = 5 through random (x, y) in [-0.9, 0.9]^2 of the box's face, along (0, 0, -z)."""
    o = np.c_[rng.uniform(-0.9, 0.9, (n, 2)), np.full(n, 5.0)]
    d = np.tile([0.0, 0.0, -z], (n, 1))
    return o, d


def _march(grid, opts, o, d, lights=(), view=(0.0, 0.0, 1.0)):
    C, T, steps = march(make_plan(grid, opts, lights, view), mi.Point3f(*o.T.astype(np.float32)),
                        mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    return (None if C is None else np.array(C, np.float64).T), np.array(T, np.float64), np.array(steps, np.float64)


# slow tier (session 35): the exact and long rays but at N = 8, f = 0.5; the default run keeps the short ray (the
# fault's: n + 1 samples at N = 8, 16 and 6) at every N and f in both modes, e.g. in [linear-16-0.5-short], and all
# three rays in [linear-8-0.5-exact] and [physical-8-0.5-long]
@pytest.mark.parametrize("mode, N, f, ray", [
    pytest.param(mode, N, f, ray, id=f"{mode}-{N}-{f}-{ray}",
                 marks=[] if ray == "short" or (N, f) == (8, 0.5) else [pytest.mark.slow])
    for mode in ("linear", "physical") for N, f in [(8, 0.5), (8, 4.0), (16, 0.5), (6, 0.5), (5, 0.5)]
    for ray in sorted(HEAD_ON)])
def test_a_head_on_ray_through_whole_voxels_takes_the_derived_count(rng, ray, N, f, mode):
    r"""A head-on ray through the slab's N whole voxels at rate f, opacity correction off: the chord is 2, the step
    :math:`\Delta t = h/f`, so :math:`n = \lceil 2 f / h\rceil` samples (h = 2/N for N >= 4: n = N f, and
    :math:`\lceil N/2\rceil` at f = 0.5, N = 5 with a half-length last segment), each weighing one voxel:
    TF mode T = (1 - a)^n (a = float32(0.3)), physical mode (sigma = 0.5 per unit length) T = exp(-0.5 h n).
    The same on the exact ray and on the rays an ulp short or long of unit length, in the kernel and in the
    float64 twin on the same ray.

    Before (``COUNT_SLACK = 0``): the short ray (t runs 2^-24 long) took n + 1 samples at N = 8, 16 and 6 (0.7^5
    for 0.7^4 at N = 8, f = 0.5, review300's 0.0121 off the twin in test_review36), the twin on it too."""
    grid = _slab(N)
    h = grid.voxel_length
    assert abs(h - 2.0 / N) < 1e-12
    n = int(np.ceil(N * f - 1e-9))  # the chord 2 over the step h / f = 2 / (N f)
    if mode == "linear":
        opts = RaycastOptions(tf=LinearTF(np.array([[0.0, 1.0, 0.5, 0.25, A], [1.0, 1.0, 0.5, 0.25, A]])),
                              samples_per_voxel=f, opacity_correction=False, termination=0.0)
        T_exact = (1.0 - A) ** n
    else:
        opts = RaycastOptions(tf=None, samples_per_voxel=f, opacity_correction=False, termination=0.0)
        T_exact = np.exp(-0.5 * h * n)
    o, d = _rays(rng, 64, HEAD_ON[ray])
    _, T, steps = _march(grid, opts, o, d)
    assert np.all(steps == n), (np.unique(steps), n)
    # float32: n products of (1 - a) (or n exponentials), each rounded: 1e-6 relatively is 2^-24 (6e-8) times 16
    assert np.abs(T / T_exact - 1.0).max() < 1e-6
    _, T_ref = march_ref(grid, opts, o, d)
    assert np.abs(T_ref / T_exact - 1.0).max() < 1e-12  # the twin on the same rays, in float64


@pytest.mark.parametrize("xp", ["drjit", "numpy"])
def test_the_count_takes_a_ratio_within_its_slack_above_k_as_k(rng, xp):
    r""":func:`rcq.march.segments.count` on intervals of k whole steps rounded up by m ulps (:math:`r = k(1 + m
    2^{-24})`, m <= 8: the CPU's normalised direction and the chord's, the step's and the division's roundings,
    derived at :data:`~rcq.march.segments.COUNT_SLACK`) gives k; a ratio :math:`k(1 + 2^{-18})` above the slack
    (4 times it) still gives k + 1, a ratio below k gives k. Before (``COUNT_SLACK = 0``): k + 1 at every m >= 1."""
    k = rng.integers(1, 2**15, 2000).astype(np.float64)
    m = rng.integers(1, 9, 2000).astype(np.float64)
    dt = np.float32(0.25)  # a power of 2: r = length / dt exact in float32 and float64
    cases = [(k * (1.0 + m * 2.0**-24), k), (k * (1.0 + 2.0**-18), k + 1), (k * (1.0 - m * 2.0**-24), k)]
    for r, expected in cases:
        length = (r * float(dt)).astype(np.float32).astype(np.float64)  # float32 lengths (the kernel's)
        if xp == "drjit":
            n = np.array(segments.count(mi.Float(0.0), mi.Float(length), mi.Float(float(dt))), np.float64)
        else:
            n = segments.count(0.0, length, float(dt), xp=segments.NUMPY)
        # (float32 rounding of the length moves r by at most 2^-24 r: m >= 1 stays above k, 2^-18 below the slack)
        assert np.array_equal(n, expected)


# slow tier (session 35): four of the eight; the default run keeps each pair of two factors' values once (an
# orthogonal array of rounding x compositing x ray) in [nearest-front_to_back-short], [nearest-back_to_front-long],
# [truncate-front_to_back-long] and [truncate-back_to_front-short]
@pytest.mark.parametrize("rounding, compositing, ray", [
    pytest.param(r, c, ray, id=f"{r}-{c}-{ray}",
                 marks=[] if (r == "nearest") == ((c == "front_to_back") == (ray == "short")) else [pytest.mark.slow])
    for r in ("nearest", "truncate") for c in ("front_to_back", "back_to_front") for ray in ("short", "long")])
def test_fixed_point_codes_a_last_whole_step_an_ulp_off_as_whole(ray, compositing, rounding):
    r"""test_review103's fixed-point slab (8 voxels, f = 4: 32 whole segments of opacity
    :math:`a' = 1 - (1 - a)^{1/4}`, a = 0.3) at 24 and 32 bits, on the rays an ulp short and long: the image is the
    exact ray's, bit for bit (every segment whole: the last one's length differs from dt by the chord's rounding).

    Before (``COUNT_SLACK = 0``): the short ray's 33rd segment (a sliver, coded from its length) and the long
    ray's last segment 2 ulps short of dt (its a' from that length) moved the 24-bit buffer by one LSB: 1 ulp of
    0.754, the image's red (review300: test_review103 under haswell)."""
    grid = find_grid(mi.load_dict(grid_scene(np.full((8, 2, 2), 0.5, np.float32))))
    c = [float(np.float32(x)) for x in (0.8, 0.5, 0.25)]
    tf = LinearTF(np.array([[0.0, *c, A], [1.0, *c, A]]))
    o = np.array([[0.1, -0.2, 5.0]])
    for bits in (24, 32):
        opts = RaycastOptions(tf=tf, samples_per_voxel=4.0, termination=0.0, accumulation_bits=bits,
                              rounding=rounding, compositing=compositing)
        out = {}
        for key in ("exact", ray):
            C, T, steps = _march(grid, opts, o, np.array([[0.0, 0.0, -HEAD_ON[key]]]))
            assert steps[0] == 32
            out[key] = np.r_[C[0], [] if T is None else T]
        assert np.array_equal(out[ray], out["exact"], equal_nan=True), (bits, out)  # (T: NaN where none)


@pytest.mark.parametrize("z", [HEAD_ON["short"], HEAD_ON["long"], 1.0 + 2.0**-22])
def test_a_backlight_an_ulp_off_the_view_adds_no_highlight(rng, z):
    r"""A directional light shining straight into the camera (direction of travel (0, 0, 1): L = (0, 0, -1)
    towards it) and a view V = (0, 0, z) an ulp or two off unit length (the camera ray's -d): L = -V to float32's
    rounding of unit vectors, so no half vector and no highlight (test_review36's backlight: only the ambient
    and, n facing V, no diffuse term). Kernel and twin give :math:`c\,k_a` to float32 rounding, for random
    gradients and colours. A light 0.05 rad off straight behind still has its highlight (the threshold, 2^-20
    in :math:`|L + V|`, is not what removes it): there the kernel agrees with the twin to 5e-5 (float32's
    :math:`L_z + V_z` cancels: its rounding, 2 x 6e-8, over :math:`|L + V|` = 0.05 turns H by 2.4e-6 rad, and
    :math:`k_s (n\cdot H)^{32}` by at most 0.3 x 32 x 2.4e-6 = 2.3e-5; measured 2e-5 at a tilt of 1e-3, where the
    bound is 1.2e-3).

    Before (``BACKLIGHT_H2 = 0``): at z = 1 + 2^-23 (and 1 + 2^-22) H = V itself, n.H = n.V, and the highlight
    k_s (n.V)^32 E: up to k_s = 0.2 above the ambient colour (test_review36's 0.283 with its colours)."""
    ph = Phong(ambient=0.2, diffuse=0.6, specular=0.3, shininess=32.0)
    n = 256
    c = rng.uniform(0.1, 1.0, (n, 3))
    g = rng.normal(size=(n, 3))  # (of 256 random normals about 11 lie within 0.3 rad of V, and of -x)
    x = np.zeros((n, 3))
    V = np.tile([0.0, 0.0, z], (n, 1))

    def kernel(lights):
        out = blinn_phong(mi.Color3f(*c.T), mi.Vector3f(*g.T), mi.Vector3f(*V.T.astype(np.float32)),
                          mi.Point3f(*x.T), lights, ph)
        return np.array(out, np.float64).T

    behind = [Light("directional", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0))]
    out = kernel(behind)
    assert np.abs(out - ph.ambient * c).max() < 1e-6
    assert np.abs(blinn_phong_ref(c, g, V, x, behind, ph) - ph.ambient * c).max() < 1e-12
    tilted = [Light("directional", (0.05, 0.0, 1.0), (1.0, 1.0, 1.0))]
    out, ref = kernel(tilted), blinn_phong_ref(c, g, V, x, tilted, ph)
    assert (ref - ph.ambient * c).max() > 0.05  # a highlight there
    assert np.abs(out - ref).max() < 5e-5
