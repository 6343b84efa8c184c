r"""review227 (issue 17, goal 3): a physical-mode grid-data gradient no longer waits for its render's kernel before
its replay is traced.

A user differentiates the data of an absorbing ``gridvolume`` in a ``cube`` on its own box (physical mode, albedo 0;
``benchmarks/grad_cost_shaped.py``'s box: a 64^3 grid at 256^2) through ``mi.render(scene, params)`` and
``dr.backward``. The backward pass's first :meth:`rcq.renderer.VolumeRenderer.grids` read the medium's one-value
albedo back for its key (physical mode, review107), and a read waits for every kernel in flight: the host waited for
the render's kernel (56 ms of a 230 ms gradient under load 9) and only then traced the replay (9 ms), the cores idle
meanwhile. Now (:data:`rcq.renderer.HOLD_CONSTANT_READS`) the value is read once per JIT variable and kept with the
variable held (:class:`rcq.volume.grid.HeldArray`: Dr.Jit hands out a freed array's index again), so the backward's
key takes it without a read. Alternated in one process (``benchmarks/review227_profile.py --case box``, load 10 to
11): the gradient's wall time 1.095 with the switch off against on (A/A 0.980), its kernels the same (0.993).

The arithmetic is unchanged: the same images and gradients bit for bit on one thread; a new albedo through
``params.update()`` (a new variable) is read as before; the data gradient against central differences.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as R

W, H = 20, 16
DATA = "medium_shape.interior_medium.sigma_t.data"
ALBEDO = "medium_shape.interior_medium.albedo.value.value"


def _data(shape=(9, 10, 8)):
    rng = np.random.default_rng(227)
    data = rng.uniform(0.05, 1.0, shape).astype(np.float32)
    data[:, :3, :] = 0.0  # empty blocks (skipping at work), and exact zeros at max(v, 0)'s kink
    data[0, 5, 2] = 1.0  # an exact one
    return data


def _scene(data=None, albedo=0.0, integrator=None):
    T = mi.ScalarTransform4f
    data = _data() if data is None else data
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", **(integrator or {})},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": {"type": "cube", "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "albedo": albedo, "scale": 3.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.asarray(data, np.float32)[..., None]),
                        "accel": False, "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    })


def _reads(monkeypatch):
    """The albedo's read-backs (:func:`rcq.renderer._read_values` calls), counted."""
    n = [0]
    read = R._read_values

    def counted(array):
        n[0] += 1
        return read(array)

    monkeypatch.setattr(R, "_read_values", counted)
    return n


def _gradients(scene, n=3, weights=None):
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    out = []
    for _ in range(n):
        img = mi.render(scene, params, seed=5)
        w = 1.0 if weights is None else mi.TensorXf(weights.astype(np.float32))
        dr.backward(dr.sum(dr.square(img) * w, axis=None))
        out.append((np.array(img), np.array(dr.grad(params[DATA]))))
        dr.set_grad(params[DATA], 0)
    return out


def test_steady_gradients_read_the_albedo_once(monkeypatch):
    """Three gradients of one scene: the albedo is read back once (the first render's key) with the switch on,
    at each ``grids()`` without a hold (the code before: at least once per render and once per backward)."""
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", True)
    reads = _reads(monkeypatch)
    _gradients(_scene())
    assert reads[0] == 1
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", False)
    reads[0] = 0
    _gradients(_scene())
    assert reads[0] >= 6


def test_same_bits_with_and_without_the_hold(monkeypatch, one_thread):
    """The images and the data gradients of three gradients each, the switch on and off: equal bit for bit (the
    same key's values, the same kernels)."""
    runs = {}
    for hold in (True, False):
        monkeypatch.setattr(R, "HOLD_CONSTANT_READS", hold)
        runs[hold] = _gradients(_scene())
    for (img_a, g_a), (img_b, g_b) in zip(runs[True], runs[False], strict=True):
        assert np.abs(g_a).max() > 0.0
        np.testing.assert_array_equal(img_a, img_b)
        np.testing.assert_array_equal(g_a, g_b)


def test_a_new_albedo_is_read(monkeypatch, one_thread):
    """An albedo changed through ``params.update()`` between two renders (a new variable): the second render is a
    fresh scene's with that albedo, bit for bit, and not the first albedo's image (the albedo scatters the sky's
    light: single scattering). The albedo changed back to its first value is read again too."""
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", True)
    integ = {}
    scene = _scene(albedo=0.0, integrator=integ)
    params = mi.traverse(scene)
    first = np.array(mi.render(scene, seed=2))
    params[ALBEDO] = mi.Float(0.7)
    params.update()
    second = np.array(mi.render(scene, seed=2))
    expect = np.array(mi.render(_scene(albedo=0.7, integrator=integ), seed=2))
    assert np.abs(second - first).max() > 1e-3  # (the albedo shows in the image)
    np.testing.assert_array_equal(second, expect)
    params[ALBEDO] = mi.Float(0.0)
    params.update()
    np.testing.assert_array_equal(np.array(mi.render(scene, seed=2)), first)


def test_a_new_rgb_albedo_is_read(monkeypatch, one_thread):
    """An ``<rgb>`` albedo (``mi.Color3f``: three variables, whose own ``index`` is 0 for every colour) changed
    (0.6 to 0.3 in each channel: single scattering takes a grey albedo) through ``params.update()``: the render is a
    fresh scene's with that albedo, bit for bit, not the first's (a memo keyed by the colour's ``index`` took every
    colour for the first; test_review143's central differences of an rgb albedo then saw no change)."""
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", True)
    rgb = {"type": "rgb", "value": [0.6, 0.6, 0.6]}
    scene = _scene(albedo=rgb)
    params = mi.traverse(scene)
    first = np.array(mi.render(scene, seed=2))
    params[ALBEDO] = mi.Color3f(0.3, 0.3, 0.3)
    params.update()
    second = np.array(mi.render(scene, seed=2))
    expect = np.array(mi.render(_scene(albedo={"type": "rgb", "value": [0.3, 0.3, 0.3]}), seed=2))
    assert np.abs(second - first).max() > 1e-3
    np.testing.assert_array_equal(second, expect)


def test_a_freed_albedo_index_given_again_is_not_taken_for_the_old_value(monkeypatch):
    """Dr.Jit hands a freed variable's index to the next one made: a memo keyed by the index alone (the albedo 0.25
    freed, then 0.75 made, the same index) would return 0.25. The memo holds the variable, so its index is not
    given out again while it keeps it (without it, the switch off, Dr.Jit gave ``b`` the index of ``a``)."""
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", True)
    renderer = R.VolumeRenderer.__new__(R.VolumeRenderer)
    a = dr.opaque(mi.Float, 0.25, 1)
    dr.eval(a)
    assert renderer._constant_values(a) == (0.25,)
    index = R.HeldArray(a).index
    del a
    b = dr.opaque(mi.Float, 0.75, 1)
    dr.eval(b)
    assert renderer._constant_values(b) == (0.75,)
    assert renderer._constant_values(b) == (0.75,)
    assert R.HeldArray(b).index != index


def _loss(data, w):
    scene = _scene(data=data)
    with dr.suspend_grad():
        img = np.array(mi.render(scene, seed=5), np.float64)
    return float(np.sum(img ** 2 * w))


def test_box_data_gradient_against_central_differences(monkeypatch):
    """The physical box's data gradient (the replay by cells, its second and third gradient with the hold) against
    central differences of the loss sum(w * image^2), w uniform in [-1, 1] per pixel and channel, at the eight voxels
    of the largest gradient and eight others away from max(v, 0)'s kink: within 2 % of the largest entry plus 5 % of
    each (float32 renders differenced at h = 2e-3: their rounding, about 1e-7 of the loss over 4e-3, is far below)."""
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", True)
    data = _data().astype(np.float64)
    w = np.random.default_rng(9).uniform(-1.0, 1.0, (H, W, 3))
    runs = _gradients(_scene(), weights=w)
    g = runs[-1][1].ravel().astype(np.float64)
    top = np.abs(g).max()
    assert top > 1e-3
    h = 2e-3
    flat = data.ravel()
    smooth = np.flatnonzero(flat > 0.05)
    pick = list(smooth[np.argsort(-np.abs(g[smooth]))[:8]]) + list(np.random.default_rng(4).choice(smooth, 8))
    for i in pick:
        up, down = flat.copy(), flat.copy()
        up[i] += h
        down[i] -= h
        fd = (_loss(up.reshape(data.shape), w) - _loss(down.reshape(data.shape), w)) / (2 * h)
        assert abs(g[i] - fd) <= 0.02 * top + 0.05 * abs(fd), (i, g[i], fd, top)


@pytest.mark.parametrize("hold", [True, False])
def test_the_backward_traces_its_replay_before_the_render_kernel_ends(monkeypatch, hold):
    """Where the host is when the replay is traced: with the hold, no read-back came between the render's launch and
    the replay's trace (``_read_values`` not called during the backward); without it, one did."""
    monkeypatch.setattr(R, "HOLD_CONSTANT_READS", hold)
    scene = _scene()
    _gradients(scene, n=1)
    reads = _reads(monkeypatch)
    params = mi.traverse(scene)
    img = mi.render(scene, params, seed=5)
    before = reads[0]
    dr.backward(dr.sum(img, axis=None))
    assert (reads[0] - before == 0) == hold
