"""review215 (issue 17, goal 3): a steady grid-data gradient no longer waits for its render before tracing its replay.

A user differentiating the MNI scan's grid data (TF mode, ``mi.render(scene, params)`` + ``dr.backward``, the
default ``skip_gaps`` auto) had each gradient's backward pass build its plan with ``skip_gaps`` auto's K for the
camera: :meth:`rcq.renderer.VolumeRenderer._gap_counts` read the sensor's matrix back to NumPy, and a read back
waits for the kernels in flight, so the host sat idle for the render's march (the timeline of
``benchmarks/review215_host.py``: ``gradient_plan`` at 41 to 93 ms of a loaded 126 ms backward) and traced the
replay only after it. Now (:data:`rcq.renderer.REUSE_RENDER_CAMERA`) the backward pass of a render whose state it
keeps takes the position that render read before its launch: ``gradient_plan`` 0.7 ms, the replay traced while the
render runs. False: read again, the code before. The gradients are the same bits (K is the render's either way).
"""

from __future__ import annotations

import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as rr
from tests.conftest import grid_scene

TF = "0 0 0 0 0; 0.1 0.2 0.4 0.9 0.05; 1 1 0.8 0.3 0.3"
POSES = ([1.2, 0.9, 3.4], [3.4, 0.3, 0.2])  # the slabs across (K 3) and along the view (K 1), outside the box


def _slabs(rng):
    data = np.zeros((96, 24, 24), np.float32)
    for z0 in (2, 21, 40, 59, 80):  # five slabs across z, empty blocks between: several gaps per ray (K > 1)
        data[z0:z0 + 4] = rng.uniform(0.3, 1.0, (4, 24, 24))
    return data


def _scene(data):
    film = {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}}
    sensor = {"type": "perspective", "fov": 40, "film": film, "sampler": {"type": "independent", "sample_count": 1},
              "to_world": mi.ScalarTransform4f().look_at(origin=POSES[0], target=[0, 0, 0], up=[0, 1, 0])}
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0, "tf": "linear", "tf_points": TF}
    return mi.load_dict(grid_scene(data, sensor=sensor, env=[0.2, 0.2, 0.2], integrator=integ))


class _CountingNumpy:
    """``rcq.renderer``'s ``np`` with ``np.array`` of a Dr.Jit matrix (the sensor's world transform) counted where
    ``_gap_counts`` calls it while ``on`` (the backward pass)."""

    def __init__(self):
        self.on, self.reads = False, 0

    def __getattr__(self, name):
        return getattr(np, name)

    def array(self, value, *args, **kwargs):
        if self.on and isinstance(value, mi.Matrix4f) and sys._getframe(1).f_code.co_name == "_gap_counts":
            self.reads += 1
        return np.array(value, *args, **kwargs)


def _gradients(data, reuse: bool, monkeypatch, moves=(), counter=None):
    """The grid data's gradients of 6 steady gradients (the first two warm it: AD, then the compacted flush's
    compile) with :data:`~rcq.renderer.REUSE_RENDER_CAMERA` ``reuse``; before gradient i in ``moves`` the sensor moves
    to the other pose; ``counter``: the reads of the camera during the backward passes of gradients 2 on. Also each
    gradient's K (``last_skip_gaps`` after the backward pass)."""
    monkeypatch.setattr(rr, "REUSE_RENDER_CAMERA", reuse)
    scene = _scene(data)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    sensor_key = "sensor.to_world"
    dr.enable_grad(params[key])
    params.update()
    pose, out, ks = 0, [], []
    for i in range(6):
        if i in moves:
            pose = 1 - pose
            params[sensor_key] = mi.Transform4f().look_at(origin=POSES[pose], target=[0, 0, 0], up=[0, 1, 0])
            params.update()
        img = mi.render(scene, params, seed=1)
        if counter is not None:
            counter.on = i >= 2
        dr.backward(dr.mean(dr.square(img), axis=None))
        if counter is not None:
            counter.on = False
        out.append(np.array(dr.grad(params[key])))
        ks.append(scene.integrator().renderer.last_skip_gaps)
        dr.set_grad(params[key], 0)
    return out, ks


@pytest.mark.parametrize("reuse", [True, False])
def test_a_steady_gradient_does_not_read_the_camera_after_its_render(rng, monkeypatch, reuse):
    """The backward passes of gradients 2 to 5 (the render's state kept) read the camera: 0 times with the switch
    (the render's position), at least once each without (the code before: gradient_plan's and the primal plan's)."""
    counter = _CountingNumpy()
    monkeypatch.setattr(rr, "np", counter)
    # (review214, merged beside this, reads the matrix entry by entry where AUTO_SETTLE, not by np.array, which
    # _CountingNumpy counts: without the reuse the read that counts is review208's, AUTO_SETTLE off)
    monkeypatch.setattr(rr.skip, "AUTO_SETTLE", reuse)
    _, ks = _gradients(_slabs(rng), reuse, monkeypatch, counter=counter)
    assert all(k is not None and k > 1 for k in ks), ks  # skip_gaps auto chose its K from the camera
    if reuse:
        assert counter.reads == 0
    else:
        assert counter.reads >= 4, counter.reads


def test_the_gradients_are_the_code_befores_bits(one_thread, rng, monkeypatch):
    """Six gradients with the sensor moved before the third and back before the fifth: the same arrays, bit for bit,
    with the switch as without it, and the same K (the moved view's own where the view moved: the K is what a stale
    position would change: the images of two K are the same bits, tests/test_review208.py)."""
    data = _slabs(rng)
    new, k_new = _gradients(data, True, monkeypatch, moves=(2, 4))
    old, k_old = _gradients(data, False, monkeypatch, moves=(2, 4))
    assert k_new == k_old, (k_new, k_old)
    assert k_new[1] > 1 and k_new[2] == 1 and k_new[4] == k_new[1], k_new  # (measured 3, 3, 1, 1, 3, 3)
    for a, b in zip(new, old, strict=True):
        assert float(np.abs(a).max()) > 0.0
        assert np.array_equal(a, b)
    # the moved view's gradient is another one (the test moves the camera for real)
    assert not np.array_equal(new[1], new[2])


def test_a_camera_moved_before_the_backward_pass_is_read_again(one_thread, rng, monkeypatch):
    """A user renders, moves the camera, then calls dr.backward (the plugin warns): the render's kept state is not
    this view's, so the backward marches again and reads the camera; the gradient is the code before's bits and its
    K the moved view's."""
    data = _slabs(rng)
    grads, ks = [], []
    for reuse in (True, False):
        monkeypatch.setattr(rr, "REUSE_RENDER_CAMERA", reuse)
        scene = _scene(data)
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        sensor_key = "sensor.to_world"
        dr.enable_grad(params[key])
        params.update()
        for _ in range(3):  # steady
            img = mi.render(scene, params, seed=1)
            dr.backward(dr.mean(dr.square(img), axis=None))
            dr.set_grad(params[key], 0)
        img = mi.render(scene, params, seed=1)
        params[sensor_key] = mi.Transform4f().look_at(origin=POSES[1], target=[0, 0, 0], up=[0, 1, 0])
        params.update()
        with pytest.warns(UserWarning):
            dr.backward(dr.mean(dr.square(img), axis=None))
        grads.append(np.array(dr.grad(params[key])))
        ks.append(scene.integrator().renderer.last_skip_gaps)
    # the moved view's K (1: the slabs along its rays), not the render's (3); an image's bits do not tell K apart
    # (skipping takes only empty blocks, tests/test_review208.py), the K does
    assert ks == [1, 1], ks
    assert float(np.abs(grads[0]).max()) > 0.0
    assert np.array_equal(grads[0], grads[1])
