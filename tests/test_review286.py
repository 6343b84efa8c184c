"""review286: the linear TF's register pressure in the throughput loop (issue 19, throughput).

The lead asked whether the default's TF, 45 opaque numbers (a 5-point TF's positions, colours and opacities,
slopes) selected by chains of 41 selects, which LLVM keeps as loop invariants beyond AVX-512's 32 vector registers
and spills (review274: 405 x86 instructions an iteration, 96 stack references), gets cheaper when the numbers are
read by the sample's piece index from a small array (fewer live registers, more gathers) or when fewer numbers are
live. ``benchmarks/review286_body.py`` times each such evaluation against the shipped chain in one process
(BENCHMARKS.md, "review286"). The gathers by piece index (8 scalar gathers, one packet of 8 or 16, a packet of 4
beside chains) took 1.00 to 1.22 of the frame's time, a lerp of 30 numbers (not the same bits) 1.08 to 1.16: not
kept, patched over :meth:`rcq.optics.transfer.LinearTF.eval_with_slopes` by the script. What was faster:
:data:`rcq.optics.transfer.SHARE_EQUAL_NUMBERS`, equal numbers one opaque value, on the benchmark's TF (21 distinct
values among its 45 numbers) the frame 0.93 to 0.99 of its time in seven runs at load 8 to 18 (CPU time 0.93 to
0.96, A/A 0.98 to 1.01), at a march kernel per equality pattern of the TF instead of one per number of points, so it
is shipped off.

These tests: the switch's colours, opacities, images and sample counts equal the code before's bit for bit; the
switch is taken and costs what its docstring says (a kernel per equality pattern); and the script's tried versions
keep its premises (the bit-for-bit ones give the chain's bits, so their images may be compared and their times per
sample; the lerp stays within its derived bound of the float64 twin).
"""

from __future__ import annotations

import os
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from rcq.optics import transfer
from rcq.optics.transfer import LinearTF
from tests.conftest import grid_scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: the versions whose colours and opacities are the chain's bit for bit (review286_body.py's SWITCHES; ``dedup`` is
#: :data:`rcq.optics.transfer.SHARE_EQUAL_NUMBERS` on)
EXACT = ("scalar", "packet8", "packet16", "gather_s", "gather_c", "dedup")
U = 2.0**-24  # float32's unit roundoff

#: 2, 5 and 31 points (the chain's range of K): opacities 0 and 1, colours 0 and 1, equal numbers (slope 0),
#: a point at 0.5 (a grid value), positions and values that are float32 numbers (multiples of 1/64 and 1/256)
_TFS = {
    2: "0 0 0 0 0; 1 1 1 1 1",
    5: "0 0 0 0 0; 0.15 0.2 0.3 0.8 0.02; 0.5 0.9 0.6 0.3 0.1; 0.9 1 1 0.9 0.5; 1 1 1 1 0.7",
}


def _bench():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    try:
        import review286_body
    finally:
        sys.path.pop(0)
    return review286_body


def _many(K: int, rng) -> LinearTF:
    """K points at distinct multiples of 1/64 in [0, 3], values multiples of 1/256 (0 and 1 among them)."""
    x = np.sort(rng.choice(np.arange(1, 192), K - 2, replace=False)) / 64.0
    x = np.concatenate([[0.0], x, [3.0]])
    x[K // 2] = 0.5 if 0.5 not in x else x[K // 2]
    x = np.sort(x)
    vals = rng.integers(0, 257, (K, 4)) / 256.0
    vals[rng.uniform(size=(K, 4)) < 0.2] = 0.0
    vals[rng.uniform(size=(K, 4)) < 0.1] = 1.0
    return LinearTF(np.column_stack([x, vals]))


def _tf(K: int, rng) -> LinearTF:
    if K in _TFS:
        return LinearTF([[float(c) for c in r.split()] for r in _TFS[K].split(";")])
    return _many(K, rng)


def _values(tf: LinearTF, rng) -> np.ndarray:
    """Each control point, its float32 neighbours, 0, -0, 1, below the first and beyond the last point, NaN,
    and 4000 random values."""
    x = tf.points[:, 0].astype(np.float32)
    hard = np.concatenate([x, np.nextafter(x, np.float32(-np.inf)), np.nextafter(x, np.float32(np.inf)),
                           np.float32([0.0, -0.0, 1.0, -5.0, 7.0, np.nan])])
    return np.concatenate([hard, rng.uniform(-0.5, 3.5, 4000).astype(np.float32)])


def _bits(x) -> np.ndarray:
    return np.array(x).view(np.uint32)


@pytest.mark.parametrize("K", [2, 5, 31])
@pytest.mark.parametrize("mode", EXACT)
def test_each_exact_version_gives_the_chains_bits(rng, K, mode):
    """The benchmark's bit-for-bit versions (the piece count n and gathers from the table of K + 1 pieces, or
    the chain of shared numbers): ``LinearTF.eval`` gives the shipped chain's colour and opacity bit for bit at
    the hard values (a control point takes the segment to its right; NaN takes row 0, as the chain's all-false
    masks do), with and without ``finite``."""
    bench = _bench()
    tf = _tf(K, rng)
    v = mi.Float(_values(tf, rng))
    dr.eval(v)
    for finite in (False, True):
        if finite:
            v = mi.Float(np.nan_to_num(np.array(v), nan=0.25))  # (finite: the caller's word that v is finite)
        c0, a0 = tf.eval(v, finite=finite)
        with bench.version(mode):
            c1, a1 = tf.eval(v, finite=finite)
        for p, q in ((a0, a1), *zip(c0, c1, strict=True)):
            assert np.array_equal(_bits(p), _bits(q)), (mode, K, finite)
        assert np.any(np.array(a0) > 0.0) and np.any(np.array(a0) == 0.0)


def _grid(rng, shape=(14, 12, 11)):
    """Values in [0, 1] with exact zeros and exact control-point values (0.15, 0.5, 0.9, 1) of the 5-point TF."""
    data = rng.uniform(0.0, 1.0, shape).astype(np.float32)
    for val, share in ((0.0, 0.2), (0.5, 0.1), (0.15, 0.05), (0.9, 0.05), (1.0, 0.05)):
        data[rng.uniform(size=shape) < share] = np.float32(val)
    data[:3] = 0.0
    return data


def _render(scene):
    renderer = scene.integrator().renderer
    renderer.count_samples, renderer.last_steps = True, None
    img = np.array(render(scene))
    return img, np.array(renderer.last_steps)


def test_each_exact_version_renders_the_chains_image(rng):
    """A user's post-classified, unshaded render (the march's read-ahead classifies with ``eval``, finite): under
    each bit-for-bit version the image and every ray's sample count are the shipped chain's bit for bit, with
    termination at f = 0.7 too (what review286_body.py checks of the throughput scene before timing it)."""
    bench = _bench()
    data = _grid(rng)
    for options in ({}, {"samples_per_voxel": 0.7, "termination": 0.2}):
        integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TFS[5], **options}
        scene = mi.load_dict(grid_scene(data, integrator=integ, res=(15, 12), env=[0.3, 0.4, 0.5]))
        before, steps = _render(scene)
        assert steps.sum() > 0 and np.any(before > 0.0)
        for mode in EXACT:
            with bench.version(mode):
                now, now_steps = _render(scene)
            assert np.array_equal(_bits(now), _bits(before)), mode
            assert np.array_equal(now_steps, steps), mode


def test_the_lerp_is_within_its_bound_of_the_twin_and_not_the_chain(rng):
    r"""The lerp version (not kept: slower) on a TF whose positions and values are float32 numbers (multiples of
    1/64 and 1/256), so the float64 twin's line through them is the one both kernels interpolate.

    On the segment :math:`[x_k, x_{k+1})` the exact value is :math:`L = c_k + t\,\Delta c`,
    :math:`t = (v - x_k)/w`. The kernel forms :math:`d' = \mathrm{fl}(v - x_k)` (relative error at most u),
    :math:`w' = \mathrm{fl}(1/w)` (u), :math:`t' = \mathrm{fl}(d' w')` (u), so :math:`|t' - t| \le 3.01\,u\,t`;
    :math:`\Delta c` is exact (a difference of multiples of 1/256 in [-1, 1]); the FMA rounds once:
    :math:`|\mathrm{fl}(t' \Delta c + c_k) - L| \le 3.01\,u\,|t \Delta c| + u\,|L| (1 + 3.01 u)`, and the clip to
    [0, 1] does not increase it. Dr.Jit's LLVM backend flushes subnormals to zero, which the twin does not: where
    v - x_k (v = 1.4e-45, the float32 neighbour of 0) or the product is below 2^-126 it is 0, an absolute error of
    at most 2^-126 (1 + |Δc| / w) more (seen at RCQ_SEED=1512009325 before this term: 1.2e-44). On the flat
    pieces (below the first point, from the last on) t' = 0: the end values exactly. The chain's own bound is
    2.01 u |t Δc| + u |L|; the lerp's values differ from it in the last bits (so the benchmark could not compare
    its image bit for bit, and reports the difference)."""
    bench = _bench()
    tf = _many(9, rng)
    v = _values(tf, rng)
    v = v[np.isfinite(v)]
    rgb, alpha = tf.eval_ref(v.astype(np.float64))
    ref = np.column_stack([rgb, alpha])
    x = tf.points[:, 0]
    k = np.clip(np.searchsorted(x, v, side="right") - 1, 0, len(x) - 1)
    base = tf.points[k, 1:]
    slope = np.abs(np.diff(tf.points[:, 1:], axis=0) / np.diff(x)[:, None])[np.clip(k, 0, len(x) - 2)]
    V = mi.Float(v)
    with bench.version("lerp"):
        c, a = tf.eval(V)
    got = np.column_stack([np.array(c[0]), np.array(c[1]), np.array(c[2]), np.array(a)]).astype(np.float64)
    bound = 3.01 * U * np.abs(ref - base) + U * np.abs(ref) * (1 + 3.01 * U) + 2.0**-126 * (1 + slope)
    assert np.all(np.abs(got - ref) <= bound)
    flat = (v < x[0]) | (v >= x[-1])
    assert flat.any() and np.array_equal(got[flat], ref[flat])  # the ends exactly
    c0, a0 = tf.eval(V)
    chain = np.column_stack([np.array(c0[0]), np.array(c0[1]), np.array(c0[2]), np.array(a0)])
    assert not np.array_equal(chain.astype(np.float32).view(np.uint32), got.astype(np.float32).view(np.uint32))


def _march_hashes(scene):
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        render(scene)
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    out = set()
    for h in hist:
        ir = h.get("ir")
        ir = ir if ir is None or isinstance(ir, str) else ir.getvalue()
        if ir is not None and "rcq_march" in ir:
            out.add(h["hash"])
    return out


def _pattern(points) -> tuple:
    """Which of the chain's 45 float32 numbers (positions, colours and opacities, slopes) equal an earlier one:
    each number's first index among them (as computed here, in NumPy, not by the benchmark)."""
    slopes = np.diff(points[:, 1:], axis=0) / np.diff(points[:, 0])[:, None]
    nums = np.concatenate([points[:, 0], points[:, 1:].ravel(), slopes.ravel(), np.zeros(4)]).astype(np.float32)
    return tuple(int(np.flatnonzero(nums == n)[0]) for n in nums)


def test_shared_numbers_cost_a_kernel_per_equality_pattern(rng, monkeypatch):
    """What :data:`SHARE_EQUAL_NUMBERS` costs (why it is off): a TF edit that keeps which of its numbers are equal
    (a blue 0.8 -> 0.85: its slopes change, no new coincidence) reuses the march kernel; one that makes two numbers
    equal (a red 0.2 -> 0.6, the next point's green) compiles another. Off (the code before), one kernel for all
    three (issue 17's kernel reuse, tests/march/test_kernel_reuse.py); on, the kernel is another than off's (the
    switch is taken: 21 distinct numbers of 45, not 45)."""
    pts = _tf(5, rng).points
    kept = pts.copy()
    kept[1, 3] = 0.85
    joined = pts.copy()
    joined[1, 1] = joined[2, 2]
    assert _pattern(kept) == _pattern(pts) != _pattern(joined)
    assert len(set(_pattern(pts))) == 21  # the benchmark's TF: 21 distinct numbers of 45
    data = _grid(rng)

    def hashes(points):
        tf = "; ".join(" ".join(f"{c:.9g}" for c in row) for row in points)
        integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": tf}
        return _march_hashes(mi.load_dict(grid_scene(data, integrator=integ, res=(9, 8))))

    monkeypatch.setattr(transfer, "SHARE_EQUAL_NUMBERS", False)
    off = [hashes(p) for p in (pts, kept, joined)]
    assert len(off[0]) == 1 and off[0] == off[1] == off[2]
    monkeypatch.setattr(transfer, "SHARE_EQUAL_NUMBERS", True)
    on = [hashes(p) for p in (pts, kept, joined)]
    assert len(on[0]) == 1 and on[0] == on[1] and on[2] != on[0]
    assert on[0] != off[0]


#: a TF with a colour of -0 beside opacities of +0 (equal as numbers, not as bits: the switch keeps them apart, though
#: the clip makes the colour +0 either way), two colours equal in float16, not in float32 (0.2501 and 0.25:
#: one float16, two float32 numbers), repeated 1s, equal slopes and the zero slopes past the last point
_SIGNED = "0.1 -0 0.5 1 0; 0.3 0.2501 0.5 1 0; 0.6 0.5 0.75 0.25 0.5; 0.9 1 1 0.5 1"


@pytest.mark.parametrize("K", [2, 4, 5, 31])
def test_shared_numbers_evaluate_the_same_bits(rng, monkeypatch, K):
    """``LinearTF.eval_with_slopes`` (colour, opacity and their slopes) with :data:`SHARE_EQUAL_NUMBERS` on equals
    it off bit for bit at each control point, its float32 neighbours, 0, -0, 1, beyond the ends, NaN and random
    values, with and without ``finite``: for TFs with 0s and 1s repeated (2, 5, 31 points) and one with a -0 beside
    +0s and two numbers that only a coarser key would share (4 points)."""
    tf = LinearTF([[float(c) for c in r.split()] for r in _SIGNED.split(";")]) if K == 4 else _tf(K, rng)
    x = _values(tf, rng)
    for finite in (False, True):
        v = mi.Float(np.nan_to_num(x, nan=0.25) if finite else x)
        dr.eval(v)
        out = {}
        for on in (False, True):
            monkeypatch.setattr(transfer, "SHARE_EQUAL_NUMBERS", on)
            c, a, dc, da = tf.eval_with_slopes(v, finite=finite)
            out[on] = [_bits(q) for q in (*c, a, *dc, da)]
        for p, q in zip(out[False], out[True], strict=True):
            assert np.array_equal(p, q), (K, finite)


# slow tier (session 36): [options1] and [options2] (f = 0.7 with termination, jitter: other sample positions of
# the same classification); the default run keeps the render's equal bits post-classified in [options0] and
# pre-classified in [options3], the TF's values at any v in ::test_shared_numbers_evaluate_the_same_bits
@pytest.mark.parametrize("options", [{}, pytest.param({"samples_per_voxel": 0.7, "termination": 0.2},
                                                      marks=pytest.mark.slow),
                                     pytest.param({"jitter": True}, marks=pytest.mark.slow), {"order": "pre"}])
def test_shared_numbers_render_the_same_image(rng, monkeypatch, options):
    """A user's render, post-classified (the march's read-ahead classifies with the chain, finite), with f = 0.7 and
    termination, with jitter, and pre-classified (every voxel by the same chain): with :data:`SHARE_EQUAL_NUMBERS`
    on, the image and every ray's sample count equal it off bit for bit, for the benchmark's TF and one of 31
    points with repeated 0s and 1s."""
    data = _grid(rng)
    tf31 = "; ".join(" ".join(f"{c:.9g}" for c in row) for row in _many(31, rng).points / [3, 1, 1, 1, 1])
    for tf in (_TFS[5], tf31):
        integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": tf, **options}
        scene = mi.load_dict(grid_scene(data, integrator=integ, res=(15, 12), env=[0.3, 0.4, 0.5]))
        got = {}
        for on in (False, True):
            monkeypatch.setattr(transfer, "SHARE_EQUAL_NUMBERS", on)
            got[on] = _render(scene)
        assert np.array_equal(_bits(got[True][0]), _bits(got[False][0]))
        assert np.array_equal(got[True][1], got[False][1])
        assert got[False][1].sum() > 0 and np.any(got[False][0] > 0.0)
