"""review220: a table's or a classified grid's four channels written by one kernel (``rcq.volume.channels``).

A user fitting a pre-integrated TF rebuilds its table at every step, and a pre-classified render classifies and
shades every voxel again at every TF edit. Both wrote their four channels (r, g, b, alpha) by four
``dr.scatter`` calls into one array, and Dr.Jit 1.5 evaluates a scatter's target before the next scatter into it:
four kernels, each computing the whole pre-integration walk (or the classification and Phong shading of every
voxel) again, and each compiled on its own. Measured here (load 10): the tent TF's 32^2 table was 4 kernels of
3233, 3235, 3235 and 987 operations (3.9 ms of kernel time), now 1 of 3518 (1.4 ms); the test suite's cold-cache
files build fewer kernels accordingly (BENCHMARKS "review220"). ``channels.ONE_SCATTER = False`` is the code
before; every comparison below is bit for bit between the two.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.optics.transfer import LinearTF
from rcq.volume import channels
from tests.conftest import grid_scene

#: review103's tent: opacity exactly 0 at its first point and exactly 1 at its middle one
TENT = [[0.25, 0.3486, 0.2124, 0.8679, 0.0], [0.5, 0.2170, 0.7886, 0.8541, 1.0], [1.0, 0.9674, 0.1164, 0.1561, 0.001]]


def _launches(fn, width):
    """``(result as float32 arrays, JIT launches of ``width`` lanes)`` of ``fn()``, every output evaluated."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # (clears it)
        out = fn()
        arrays = [np.array(x, np.float32) for x in (out if isinstance(out, tuple) else (out,))]
        hist = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return arrays, sum(1 for k in hist if k["type"] == dr.KernelType.JIT and k["size"] == width)


def _both(monkeypatch, fn, width):
    """``fn`` under ``ONE_SCATTER`` True and False: the arrays' bits (equal) and the launches of each."""
    monkeypatch.setattr(channels, "ONE_SCATTER", False)
    before, n_before = _launches(fn, width)
    monkeypatch.setattr(channels, "ONE_SCATTER", True)
    after, n_after = _launches(fn, width)
    assert len(before) == len(after)
    for a, b in zip(after, before, strict=True):
        assert a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))
    return n_after, n_before


def _tfs():
    rng = np.random.default_rng(220)
    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, 3)), 1.0]
    random = np.c_[x, rng.uniform(0, 1, (5, 3)), rng.uniform(0, 0.8, 5)]
    ones = [[0.0, 0.0, 0.0, 0.0, 0.0], [0.5, 1.0, 1.0, 1.0, 1.0], [1.0, 0.0, 1.0, 0.0, 1.0]]  # exact 0s and 1s
    return {"tent": TENT, "random": random, "zeros and ones": ones}


# slow tier (session 35): [0.00039-tent] and [0.00039-random] (0.5 and 0.8 s cold); the default run keeps the short
# segment's table, one kernel and the same bits, in [0.00039-zeros and ones], and every TF at 1/3 and 4
@pytest.mark.parametrize("lam, name", [
    pytest.param(lam, name, id=f"{lam:.2g}-{name}",
                 marks=[pytest.mark.slow] if lam == 3.9e-4 and name != "zeros and ones" else [])
    for lam in (3.9e-4, 1.0 / 3.0, 4.0) for name in ("tent", "random", "zeros and ones")])
def test_a_preintegration_table_is_one_kernel_and_the_same_bits(monkeypatch, name, lam):
    """``build_table`` (n = 32, over [0, 1]) of the tent (opacities exactly 0 and 1), a random 5-point TF and one
    of only 0s and 1s: the same bits with one scatter as with four, and one kernel of the n^2 entries where
    there were four (the walk computed once, not once per channel). Without the fix: 4 launches."""
    from rcq.volume.preintegrate import build_table

    n = 32
    tf = LinearTF(np.asarray(_tfs()[name], np.float32).astype(np.float64))
    after, before = _both(monkeypatch, lambda: build_table(tf, 0.0, 1.0, n, lam), n * n)
    assert before == 4 and after == 1, (before, after)


def test_the_tables_range_tangents_are_the_same_bits(monkeypatch):
    """``range_derivatives`` (forward-mode AD of the table along the data range's ends: the scatter carries
    tangents): the same bits under both switches, fewer launches of the entries' width."""
    from rcq.volume.preintegrate import range_derivatives

    n = 16
    tf = LinearTF(np.asarray(TENT, np.float32).astype(np.float64))
    after, before = _both(monkeypatch, lambda: range_derivatives(tf, 0.1, 0.9, n, 0.5), n * n)
    assert after < before, (before, after)


def test_the_tables_tf_tangents_are_the_same_bits(monkeypatch):
    """``tf_tangents`` (the table's derivative along a direction of the TF's colours and opacities, four
    channels per entry): the same bits under both switches, fewer launches of the entries' width."""
    from rcq.volume.preintegrate import tf_tangents

    n, K = 16, 3
    tf = LinearTF(np.asarray(TENT, np.float32).astype(np.float64))
    d_color = mi.Color3f(*np.full((3, K), 0.5, np.float32))
    d_alpha = mi.Float(np.array([0.0, 1.0, -0.5], np.float32))
    after, before = _both(monkeypatch, lambda: tf_tangents(tf, 0.0, 1.0, n, 0.5, d_color, d_alpha), n * n)
    assert after < before, (before, after)


def _pre_phong_scene(order="pre"):
    """test_review178's pre-classified Phong blob: 12^3, a background of exact zeros, a sun (pre-integrated:
    unshaded, which that order takes only)."""
    N = 12
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, N)] * 3, indexing="ij")
    data = np.clip(1.0 - np.sqrt((x - 0.2) ** 2 + y ** 2 + z ** 2), 0, None).astype(np.float32)
    d = grid_scene(data, integrator={"type": "raycast", "tf": "linear", "order": order,
                                     **({"shading": "phong"} if order == "pre" else {}),
                                     "tf_points": "0 0 0 0 0; 0.2 0.9 0.3 0.1 0.05; 0.6 0.2 0.8 0.3 0.4; "
                                                  "1 1 1 1 0.9"}, res=(8, 8))
    d["sun"] = {"type": "directional", "direction": [0.3, -1, -0.4], "irradiance": 3.0}
    return mi.load_dict(d), N


@pytest.mark.parametrize("pad", [0, 3])
def test_a_pre_classified_grid_is_one_kernel_and_the_same_bits(monkeypatch, pad):
    """``classify_voxels`` (classification and Phong shading of every voxel of a 12^3 blob, unpadded and padded
    by 3 as the renderer's lookup takes it): the same bits, one kernel of the voxels' width where there were
    four (each classifying and shading every voxel again). Without the fix: 4 launches."""
    from rcq.volume.classify import classify_voxels
    from rcq.volume.grid import find_grid

    sc, N = _pre_phong_scene()
    mi.render(sc, spp=1)
    R = sc.integrator().renderer
    grid = find_grid(sc)
    lights, view = R._lights_and_view(sc)
    width = (N + 2 * pad) ** 3
    after, before = _both(monkeypatch, lambda: classify_voxels(grid, R.options, lights, view, pad=pad), width)
    assert before == 4 and after == 1, (before, after)


def test_the_voxels_phong_factors_are_the_same_bits(monkeypatch):
    """``voxel_shading`` (the pre-classified TF adjoint's per-voxel Phong factors, r, g, b and a 0 as the fourth
    channel): the same bits, the fourth channel 0 under both switches."""
    from rcq.march.adjoint_tf import voxel_shading
    from rcq.volume.grid import find_grid

    sc, N = _pre_phong_scene()
    mi.render(sc, spp=1)
    R = sc.integrator().renderer
    lights, view = R._lights_and_view(sc)
    after, before = _both(monkeypatch, lambda: voxel_shading(find_grid(sc), R.options, lights, view), (N + 6) ** 3)
    assert after < before, (before, after)
    monkeypatch.setattr(channels, "ONE_SCATTER", True)
    flat = np.array(voxel_shading(find_grid(sc), R.options, lights, view)).reshape(-1, 4)
    assert np.all(flat[:, 3] == 0.0) and flat[:, :3].max() > 0.0


# slow tier (session 35): [preintegrated] (1.6 s cold); the default run keeps a render's TF gradient the same bits
# under both switches in [pre], the pre-integration table's bits in
# ::test_a_preintegration_table_is_one_kernel_and_the_same_bits and its TF tangents' in
# ::test_the_tables_tf_tangents_are_the_same_bits
@pytest.mark.parametrize("order", ["pre", pytest.param("preintegrated", marks=pytest.mark.slow)])
def test_a_tf_gradient_is_the_same_bits(monkeypatch, one_thread, order):
    """A user's render and reverse-mode gradient of the TF's colours and opacities (pre-classified with Phong,
    and pre-integrated, unshaded), on one thread (the gradient's scatter-adds in one order): image and gradients
    the same bits under both switches."""
    def run():
        sc, _ = _pre_phong_scene(order)
        params = mi.traverse(sc)
        keys = ("integrator.tf_points_color", "integrator.tf_points_alpha")
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        img = mi.render(sc, params, spp=1, seed=3)
        w = np.linspace(0.5, 1.5, dr.width(img)).astype(np.float32).reshape(img.shape)
        dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
        return [np.array(img, np.float32)] + [np.array(dr.grad(params[k]), np.float32) for k in keys]

    monkeypatch.setattr(channels, "ONE_SCATTER", False)
    before = run()
    monkeypatch.setattr(channels, "ONE_SCATTER", True)
    after = run()
    for a, b in zip(after, before, strict=True):
        assert a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))
    assert np.abs(after[1]).max() > 0.0 and np.abs(after[2]).max() > 0.0


def test_four_channels_are_asked_for():
    """``scatter_channels`` takes the four channels of an entry; three is a mistake of the caller."""
    flat = dr.zeros(mi.Float, 8)
    with pytest.raises(ValueError, match="4 channels"):
        channels.scatter_channels(flat, (mi.Float(1, 2), mi.Float(1, 2), mi.Float(1, 2)), dr.arange(mi.UInt32, 2))
