"""Many-point linear TFs: the sample's segment by binary search (rcq.optics.transfer.SEARCH_FROM and more points)
gives the chain of selects' segment, so the same bits, and changing the TF reuses the kernel.

The search's count is checked against NumPy's ``searchsorted(side="right")`` (how many sorted values are <= v:
an independent twin), on values that tie with the points exactly, fall one float32 below them, lie
outside the TF, are infinite or NaN, and on positions that float32 rounding makes equal.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

import rcq.optics.transfer as transfer
from rcq.io.scene import render
from rcq.optics.transfer import LinearTF, _count_at_most
from tests.conftest import grid_scene
from tests.march.test_kernel_reuse import _launch


def _points(K: int, rng, tie: bool = True):
    x = np.sort(rng.uniform(0.05, 0.95, K))
    while np.any(np.diff(x) <= 0):
        x = np.sort(rng.uniform(0.05, 0.95, K))
    if tie and K > 3:  # two positions that differ in float64 and round to one float32
        x[2] = np.nextafter(x[1], 1.0)
    return np.column_stack([x, rng.uniform(0, 1, (K, 4))])


def _hard_values(pts, rng):
    x32 = pts[:, 0].astype(np.float32)
    return np.r_[rng.uniform(-0.1, 1.1, 3000).astype(np.float32), x32, np.nextafter(x32, np.float32(-1)),
                 np.nextafter(x32, np.float32(2)), 0.0, 1.0, -np.inf, np.inf, np.nan].astype(np.float32)


@pytest.mark.parametrize("K", [1, 2, 3, 5, 16, 31, 32, 33, 64, 100, 256])
def test_the_count_is_numpys(K, rng):
    x = np.sort(rng.uniform(0, 1, K)).astype(np.float32)
    if K > 3:
        x[3] = x[2]  # a tie in float32
    v = np.r_[rng.uniform(-0.1, 1.1, 2000).astype(np.float32), x, np.nextafter(x, np.float32(-1)),
              -np.inf, np.inf, np.nan].astype(np.float32)
    got = np.array(_count_at_most(mi.Float(v), mi.Float(x), K))
    want = np.searchsorted(x, v, side="right")  # NaN sorts last in NumPy: count it 0, as no x <= NaN
    want[np.isnan(v)] = 0
    np.testing.assert_array_equal(got, want)


# slow tier (session 35): [256] (1.9 s cold: a chain of 256 points to build); the default run keeps the search
# against the chain and the twin on a power of two of points in [64], one past it in [33]
@pytest.mark.parametrize("K", [2, 3, 7, 33, 64, pytest.param(256, marks=pytest.mark.slow)])
def test_search_and_chain_give_the_same_bits(K, rng, monkeypatch):
    pts = _points(K, rng)
    tf = LinearTF(pts)
    v = mi.Float(_hard_values(pts, rng))
    color = mi.Color3f(*(mi.Float(pts[:, j].astype(np.float32)) for j in (1, 2, 3)))
    alpha = mi.Float(pts[:, 4].astype(np.float32))
    out = []
    for search_from in (10 ** 9, 1):  # the chain, then the search
        monkeypatch.setattr(transfer, "SEARCH_FROM", search_from)
        monkeypatch.setattr(transfer, "COUNT_SEARCH_FROM", search_from)
        out.append([np.array(o) for o in (*tf.eval_with_slopes(v), *tf.lookup_arrays(v, color, alpha))])
    for a, b in zip(*out, strict=True):
        np.testing.assert_array_equal(a, b)
    # and both are the float64 twin's TF to float32 rounding where v is finite and not at the tie (there the
    # float32 TF jumps, and the twin's float64 ramp, one float64 ulp wide, puts v on either side)
    rgb, a = tf.eval_ref(np.array(v, dtype=np.float64))
    fin = np.isfinite(np.array(v)) & (np.abs(np.array(v, dtype=np.float64) - pts[1, 0]) > 1e-6)
    # float32: the positions, colours and slopes each rounded (2^-24 relative), v - x_k and the fma too;
    # with |x| <= 1 and |c| <= 1 the error is below 4 * 2^-24 (1 + |s|), s the steepest slope
    dx = np.diff(pts[:, 0])
    s = np.abs(np.diff(pts[:, 1:], axis=0)[dx > 1e-9] / dx[dx > 1e-9, None]).max()  # but the tie's jump
    tol = 4 * 2.0 ** -24 * (1 + s)
    np.testing.assert_allclose(out[1][0].T[fin], rgb[fin], rtol=0, atol=tol)
    np.testing.assert_allclose(out[1][1][fin], a[fin], rtol=0, atol=tol)


def _scene(pts):
    data = np.random.default_rng(5).uniform(0, 1, (8, 9, 10)).astype(np.float32)
    tf_points = "; ".join(" ".join(f"{c:.9g}" for c in row) for row in pts)
    return mi.load_dict(grid_scene(data, integrator={"type": "raycast", "tf": "linear", "tf_points": tf_points,
                                                     "jitter": True}, res=(16, 12), env=[0.1, 0.1, 0.1]))


@pytest.mark.parametrize("order", ["post", "pre"])
def test_a_64_point_render_is_the_chains_and_reuses_its_kernel(order, rng, monkeypatch):
    pts = _points(64, rng, tie=False)
    scene = _scene(pts)
    scene.integrator().set_options(order=order)
    monkeypatch.setattr(transfer, "SEARCH_FROM", 10 ** 9)
    chain = np.array(render(scene))
    monkeypatch.setattr(transfer, "SEARCH_FROM", 32)
    h0, _ = _launch(lambda: render(scene))
    np.testing.assert_array_equal(np.array(render(scene)), chain)
    params = mi.traverse(scene)
    params["integrator.tf_points_alpha"] = params["integrator.tf_points_alpha"] * 0.5  # (no new empty blocks)
    params.update()
    h1, hit = _launch(lambda: render(scene))
    assert (h1, hit) == (h0, True)  # new values, the same compiled kernel
    assert not np.array_equal(np.array(render(scene)), chain)
