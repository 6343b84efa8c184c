r"""review222: cleanups in the gradient code that session 24's final read left.

1. ``rcq.march.adjoint.clear_kept_gradient`` said it cleared the last gradient's places, but with review204's
   :data:`~rcq.march.adjoint.CLEAR_CHANGED_PLACES` (the default) a call without ``slots`` returned the kept array
   as it was, its entries kept; the renderer still made that call before every compact replay, for nothing. Now the
   renderer calls it only with the switch off (review176's clearing before the replay), and a call without
   ``slots`` clears every last place, as its docstring says.
2. A backward pass without a kept state (``primal_rays = False``) read the camera's position twice (the gradient
   plan's ``skip_gaps`` auto, then the primal's plan's) and its pose twice (the camera check of its primal march, then
   of its replay): now once each. A steady gradient's render read the position twice (the prepared plans, then the
   plans made again for the marks): now once. Counted by a sensor wrapper; the gradients the same bits.
(The dead switches ``JUMP_SUM`` and ``REPLAY_FRONT_ALWAYS`` were taken out with the tests that compared their two
paths: tests/test_review208.py and test_review192.py.)
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq.march.adjoint as adjoint
from tests.test_review160 import DATA, _scene


def _geometry(res, brick=4, origin=3):
    """A bricks' layout as the kept state holds it (:func:`rcq.march.adjoint.compact_corner_sums`): bricks of
    ``brick``^3 places, place q along an axis holding cell c = q - origin, enough bricks for the cells 0 .. N + 2."""
    shift = brick.bit_length() - 1
    nb = tuple(-(-(int(n) + 3 + origin) // brick) for n in res)
    return SimpleNamespace(brick=brick, shift=shift, nb=nb, origin=origin, res=tuple(int(n) for n in res))


def _voxels_of_bricks(geo, bricks) -> np.ndarray:
    """The (Z, Y, X) flat indices of the voxels the places of ``bricks`` copy, by NumPy (a twin of
    :func:`rcq.march.adjoint._place_voxels`, written from the layout's rule): along an axis the place q = b B + j
    holds c = q - origin, a corner place where c <= N + 2, copying voxel clip(c - 1, 0, N - 1)."""
    B, o = geo.brick, geo.origin
    X, Y, Z = geo.res
    out = set()
    for b in bricks:
        bx, by, bz = b % geo.nb[0], (b // geo.nb[0]) % geo.nb[1], b // (geo.nb[0] * geo.nb[1])
        per = []
        for q0, n in ((bx * B, X), (by * B, Y), (bz * B, Z)):
            c = q0 + np.arange(B) - o
            c = c[(c >= 0) & (c <= n + 2)]  # (below the origin: no place, refused by the wrap)
            per.append(np.unique(np.clip(c - 1, 0, n - 1)))
        for z in per[2]:
            for y in per[1]:
                for x in per[0]:
                    out.add((int(z) * Y + int(y)) * X + int(x))
    return np.array(sorted(out), np.int64)


def test_a_clearing_without_slots_clears_every_last_place(monkeypatch):
    """A kept gradient of a 10 x 9 x 11 grid whose last sums wrote the places of three bricks (a border one, an
    interior one and the far corner's) and left 1s at every voxel those copy, 2s elsewhere that no place reaches
    (outside the invariant, to see what is touched). ``clear_kept_gradient(kept, res)`` (no ``slots``) zeroes exactly
    the voxels of those bricks (the twin: NumPy from the layout's rule) under both settings of
    ``CLEAR_CHANGED_PLACES``, and forgets the places (a second call changes nothing). Before, with the switch on
    (the default), the call returned the array as it was: all 1s kept, the docstring's "cleared" not done."""
    res = (10, 9, 11)
    geo = _geometry(res)
    nbricks = geo.nb[0] * geo.nb[1] * geo.nb[2]
    bricks = np.array([0, nbricks // 2 + geo.nb[0] + 1, nbricks - 1], np.uint32)
    hit = _voxels_of_bricks(geo, bricks)
    assert 0 < hit.size < np.prod(res)
    for changed_only in (True, False):
        monkeypatch.setattr(adjoint, "CLEAR_CHANGED_PLACES", changed_only)
        start = np.full(int(np.prod(res)), 2.0, np.float32)
        start[hit] = 1.0
        kept = {"out": mi.Float(start), "slots": SimpleNamespace(bricks=geo, B3=geo.brick**3,
                                                                 out_bricks=mi.UInt32(bricks))}
        out = np.array(adjoint.clear_kept_gradient(kept, res), np.float32)
        want = start.copy()
        want[hit] = 0.0
        assert np.array_equal(out, want), (changed_only, int(np.count_nonzero(out != want)))
        assert kept["slots"] is None
        again = np.array(adjoint.clear_kept_gradient(kept, res), np.float32)
        assert np.array_equal(again, want)
    assert adjoint.clear_kept_gradient({"out": mi.Float(np.zeros(5, np.float32))}, res) is None  # (another grid)


def test_the_renderer_clears_the_kept_gradient_only_where_the_switch_is_off(one_thread, monkeypatch):
    """A user takes four data gradients of one grid (TF mode; the first through AD, from the second on by the compact
    sums, from the third on into the kept array). With ``CLEAR_CHANGED_PLACES`` (the default) the renderer makes no
    clearing call of its own (before: one a compact gradient, which did nothing): every clearing comes from the sums,
    with their ``slots``. Switched off, the renderer clears before each compact replay (review176). The gradients
    are the same bit for bit both ways (tests/test_review204.py: the two settings' arrays)."""
    import rcq.renderer as renderer

    weights = mi.TensorXf(np.random.default_rng(222).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32))
    real = adjoint.clear_kept_gradient
    grads = {}
    for changed_only in (True, False):
        monkeypatch.setattr(adjoint, "CLEAR_CHANGED_PLACES", changed_only)
        calls = []

        def from_renderer(kept, res, slots=None, calls=calls):
            calls.append(("renderer", slots is not None))
            return real(kept, res, slots)

        def from_sums(kept, res, slots=None, calls=calls):
            calls.append(("sums", slots is not None))
            return real(kept, res, slots)

        monkeypatch.setattr(renderer, "clear_kept_gradient", from_renderer)
        monkeypatch.setattr(adjoint, "clear_kept_gradient", from_sums)
        scene = _scene()
        params = mi.traverse(scene)
        dr.enable_grad(params[DATA])
        params.update()
        grads[changed_only] = []
        per_step = []
        for _ in range(4):
            del calls[:]
            img = mi.render(scene, params, seed=1)
            dr.backward(dr.sum(img * weights, axis=None))
            grads[changed_only].append(np.array(dr.grad(params[DATA]), np.float64).ravel())
            dr.set_grad(params[DATA], 0.0)
            per_step.append(list(calls))
        print(changed_only, per_step)
        # (the first gradient through AD, the second the marks read back: compact sums from there on)
        assert not per_step[0] and all(("sums", True) in s for s in per_step[1:]), per_step
        renderer_calls = [sum(c[0] == "renderer" for c in s) for s in per_step[1:]]
        assert renderer_calls == ([0, 0, 0] if changed_only else [1, 1, 1]), per_step
    for a, b in zip(grads[True], grads[False], strict=True):
        assert np.abs(a).max() > 1e-4
        assert np.array_equal(a, b)


class _CountingSensor:
    """A sensor whose ``world_transform()`` calls are counted by the caller's name while ``on``: what
    :meth:`rcq.renderer.VolumeRenderer._sensor` hands out (one wrapper per sensor, so that the renderer's ``is``
    check of the sensor holds); the rest is the sensor's."""

    def __init__(self, sensor):
        object.__setattr__(self, "_sensor", sensor)
        object.__setattr__(self, "on", False)
        object.__setattr__(self, "calls", [])

    def world_transform(self):
        if self.on:
            self.calls.append(sys._getframe(1).f_code.co_name)
        return self._sensor.world_transform()

    def __getattr__(self, name):
        return getattr(self._sensor, name)


def _counted_gradients(data, monkeypatch, steps=4, primal_rays=False, images=None):
    """``(gradients, K, reads)`` of ``steps`` data gradients of review215's slabs (skip_gaps auto chooses K from the
    camera) with ``primal_rays`` (False: no kept state, the backward marches its own primal), one thread; ``reads``:
    per backward pass the callers of the sensor's ``world_transform`` (with ``images``, a list: per render too, after
    the backward pass's, and each image appended there)."""
    import rcq.renderer as rr
    from tests.test_review215 import _scene as slabs_scene

    wrappers = {}
    real = rr.VolumeRenderer._sensor

    def sensor(self, scene):
        s = real(self, scene)
        return None if s is None else wrappers.setdefault(id(s), _CountingSensor(s))

    monkeypatch.setattr(rr.VolumeRenderer, "_sensor", sensor)
    scene = slabs_scene(data)
    scene.integrator().primal_rays = primal_rays
    sensor(scene.integrator().renderer, scene)  # (its wrapper, counting from the first render on)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    grads, ks, reads = [], [], []
    for _ in range(steps):
        for w in wrappers.values():
            w.calls.clear()
            w.on = images is not None
        img = mi.render(scene, params, seed=1)
        dr.eval(img)
        (w,) = wrappers.values()
        rendered = list(w.calls)
        w.calls.clear()
        w.on = True
        dr.backward(dr.mean(dr.square(img), axis=None))
        w.on = False
        reads.append(list(w.calls))
        if images is not None:
            reads.append(rendered)
            images.append(np.array(img))
        grads.append(np.array(dr.grad(params[key]), np.float64).ravel())
        ks.append(scene.integrator().renderer.last_skip_gaps)
        dr.set_grad(params[key], 0)
    return grads, ks, reads


def test_the_backward_without_a_kept_state_reads_the_camera_position_once(one_thread, monkeypatch):
    """A user's data gradient with ``integrator.primal_rays = False`` (the backward marches its own primal; TF mode,
    ``skip_gaps`` auto, whose K comes from the camera's position). Before, its backward read the camera's position
    twice (:meth:`~rcq.renderer.VolumeRenderer._gap_counts`: the gradient plan's, then the primal's plan's,
    :meth:`~rcq.renderer.VolumeRenderer._forward_primal`); now once, the primal's plan taking the gradient plan's
    (:data:`rcq.renderer.REUSE_RENDER_CAMERA`; False: the code before, twice). The gradients and K the same bits
    both ways."""
    import rcq.renderer as rr
    from tests.test_review215 import _slabs

    data = _slabs(np.random.default_rng(222))
    out = {}
    for reuse in (True, False):
        monkeypatch.setattr(rr, "REUSE_RENDER_CAMERA", reuse)
        out[reuse] = _counted_gradients(data, monkeypatch)
        monkeypatch.undo()
    print({r: o[2] for r, o in out.items()})
    for reuse, want in ((True, 1), (False, 2)):
        grads, ks, reads = out[reuse]
        assert all(k is not None and k > 1 for k in ks), ks  # (K chosen from the camera)
        assert [r.count("_gap_counts") for r in reads] == [want] * len(reads), (reuse, reads)
    assert out[True][1] == out[False][1]
    for a, b in zip(out[True][0], out[False][0], strict=True):
        assert np.abs(a).max() > 0.0
        assert np.array_equal(a, b)


def test_the_backward_without_a_kept_state_checks_the_camera_once(one_thread, monkeypatch):
    """The same user (``primal_rays = False``): the camera-outside check (:meth:`~rcq.renderer.VolumeRenderer.
    _warn_camera_outside`, keyed on the sensor's pose read back by :func:`~rcq.renderer._camera_pose`) ran in the
    backward's primal march and again in its replay, whose read-back waited for the primal's kernel; now the replay
    takes the primal's check, as it takes a kept state's (``backward_checks_camera`` False; True: the code before).
    One pose read a backward instead of two; the gradients the same bits. A camera moved between gradients is still
    checked where it is: the primal's check reads the new pose (tests/test_review96.py's pose test)."""
    import rcq.renderer as rr
    from tests.test_review215 import _slabs

    data = _slabs(np.random.default_rng(222))
    out = {}
    for check in (False, True):
        monkeypatch.setattr(rr.VolumeRenderer, "backward_checks_camera", check)
        out[check] = _counted_gradients(data, monkeypatch, steps=3)
        monkeypatch.undo()
    for check, want in ((False, 1), (True, 2)):
        assert [r.count("_camera_pose") for r in out[check][2]] == [want] * 3, (check, out[check][2])
    for a, b in zip(out[False][0], out[True][0], strict=True):
        assert np.abs(a).max() > 0.0
        assert np.array_equal(a, b)


def test_a_steady_gradients_render_reads_the_camera_position_once(one_thread, monkeypatch):
    """A user's steady data gradients (the render's state kept, its bricks marked for the compact replay: TF mode,
    ``skip_gaps`` auto). Before, each gradient's render read the camera's position twice: the plugin's
    :meth:`~rcq.renderer.VolumeRenderer.prepare_plans`, then :meth:`~rcq.renderer.VolumeRenderer._marked_plan`'s plans
    made again. Now the marks go on the prepared plan (:data:`rcq.renderer.MARK_PREPARED_PLAN`; False: the code
    before): one read a render (the first too, which makes the plan to learn the grid, then marks nothing); the
    backward passes none (review215). The images, K and gradients the same bits both ways."""
    import rcq.renderer as rr
    from tests.test_review215 import _slabs

    data = _slabs(np.random.default_rng(222))
    out, images = {}, {}
    for prepared in (True, False):
        monkeypatch.setattr(rr, "MARK_PREPARED_PLAN", prepared)
        images[prepared] = []
        out[prepared] = _counted_gradients(data, monkeypatch, primal_rays=True, images=images[prepared])
        monkeypatch.undo()
    for prepared, want in ((True, 1), (False, 2)):
        grads, ks, reads = out[prepared]
        backward, render = reads[0::2], reads[1::2]
        assert all(k is not None and k > 1 for k in ks), ks
        assert [r.count("_gap_counts") for r in backward] == [0] * 4, (prepared, backward)
        assert [r.count("_gap_counts") for r in render] == [want] * 4, (prepared, render)
    assert out[True][1] == out[False][1]
    for a, b in zip(out[True][0] + images[True], out[False][0] + images[False], strict=True):
        assert np.abs(a).max() > 0.0
        assert np.array_equal(a, b)
