"""review225 (issue 17, goal 3): the replay's packet flush in a branch that a packet with no writing lane skips, and the
replay reads its next cell ahead.

A user differentiates the MNI scan's grid data in TF mode (``mi.render(scene, params)``, ``dr.backward``;
``benchmarks/grad_cost_scan.py``'s "mni post none: grid data"). From a grid's second gradient on the replay writes
each sample's eight corner shares, where dL/dv is not 0 (review193's ``Replay.flush_nonzero``), as four packets of two
floats (review204's ``PAIR_LAYOUT``) through Dr.Jit's ``Expand`` scatter-add, which walks a packet's 16 lanes one by
one and tests each lane's mask: 64 tests and their pointer and value shuffles at every sample, whether or not a lane
writes. Counted in the compiled replay loop (``benchmarks/review225_replay_asm.py``, LLVM 19 -O3, AVX-512): 938
instructions an iteration where no lane writes, 1253 where all 16 do, the forward render's loop 450; and 45.5 % of the
replay's packet iterations on the MNI scan have no lane that writes. Now (:data:`rcq.march.adjoint.FLUSH_BRANCH`) the
flush sits in a ``dr.if_stmt`` on the writing samples, a real branch on the LLVM backend that a packet with no writing
lane skips: 573 instructions there (1250 where all write). The same stores of the same values in the same order: the
gradient is the code before's bit for bit (on one thread: the threads' copies are summed in the threads' order).

Second (:data:`rcq.march.march.REPLAY_READ_AHEAD`): the replay by cells looked each visit's cell up (8 gathers of the
35 MB tensor) where it used it, while the forward march reads the next visit's value one iteration ahead, its cache
misses overlapping with the iteration's work. Now the replay in TF mode does the same (the next cell's value, place and
weights carried: 5 values of loop state a ray), from the loop's own expression of the next visit's bounds: the same
points, cells, and gradient bit for bit. On one thread at load 10 the replay's kernel took 0.90 of before's (paired).

Checked here on review160's scene (a 16^3 grid in a turned box, 32^2, values with exact 0 and 1 and on the TF's
points, a transparent corner whose rays' packets write nothing): five successive gradients (the grid's first through
AD, its second the compact flush from the marks read back, then review176's device slots) bit for bit against the
switch off, each switch apart; that each switch reaches the replay's kernel (its operation count differs); and the
gradient, with both on and with the branch off, against central differences.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adj
import rcq.march.march as mm
from tests.test_review160 import DATA, PTS, _scene


def _gradients(monkeypatch, on: bool, data=None, n: int = 5, weights_seed: int = 7,
               switch=(adj, "FLUSH_BRANCH")):
    """The grid data's gradient of ``n`` successive gradients of sum(w * image) (w in [0.2, 1] per pixel and channel)
    with ``switch`` (a module and a name: :data:`~rcq.march.adjoint.FLUSH_BRANCH`) ``on``, the number of replays that
    took the compact packet flush, and the operation counts of the JIT kernels the last gradient launched."""
    monkeypatch.setattr(*switch, on)
    flushed = []
    real = adj.Replay.by_cells
    monkeypatch.setattr(adj.Replay, "by_cells",
                        lambda self, *a, **k: flushed.append(k.get("slots") is not None) or real(self, *a, **k))
    scene = _scene()
    params = mi.traverse(scene)
    if data is not None:
        params[DATA] = mi.TensorXf(data.reshape(np.array(params[DATA]).shape))
    dr.enable_grad(params[DATA])
    params.update()
    w, grads, ops = None, [], []
    for i in range(n):
        if i == n - 1:
            dr.kernel_history_clear()
            dr.set_flag(dr.JitFlag.KernelHistory, True)
        img = mi.render(scene, params, seed=3)
        if w is None:
            shape = np.array(img).shape
            w = mi.TensorXf(np.random.default_rng(weights_seed).uniform(0.2, 1.0, shape).astype(np.float32))
        dr.backward(dr.sum(img * w, axis=None))
        grads.append(np.array(dr.grad(params[DATA])).ravel())
        if i == n - 1:
            ops = sorted(int(k.get("operation_count", 0)) for k in dr.kernel_history()
                         if str(k["type"]).endswith("JIT"))
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        dr.set_grad(params[DATA], 0)
    monkeypatch.undo()
    return grads, sum(flushed), ops


def test_the_same_gradients_bit_for_bit(one_thread, monkeypatch):
    """Five gradients, the switch on and off: the compact flush taken from the second on (four replays), each gradient
    nonzero and the same bits; the replay's kernel differs (the branch reaches it). Can fail: a branch that skipped a
    packet with a writing lane, or wrote a lane outside the mask, would drop or add shares (broken on purpose, the
    branch's condition ``write & (gv > 0)`` with the mask ``write``: this test failed, and the central differences
    below with the switch on, 4.15 against 3.59 at one voxel)."""
    new, n_new, ops_new = _gradients(monkeypatch, True)
    old, n_old, ops_old = _gradients(monkeypatch, False)
    assert n_new == n_old == 4, (n_new, n_old)
    for a, b in zip(new, old, strict=True):
        assert float(np.abs(a).max()) > 0.0 and np.count_nonzero(a) > 1000
        assert np.array_equal(a, b)
    assert ops_new != ops_old, (ops_new, ops_old)
    assert max(ops_new) > 500  # (the marches were in the history)


def test_reading_ahead_the_same_gradients_bit_for_bit(one_thread, monkeypatch):
    """Five gradients, :data:`~rcq.march.march.REPLAY_READ_AHEAD` on and off: the compact flush taken from the second
    on, each gradient nonzero and the same bits; the replay's kernel differs. Can fail: a read-ahead from another point
    than the visit's own gives other values and cells (broken on purpose, the cell read at the point scaled by 1.001 in
    the unit cube: this test failed)."""
    switch = (mm, "REPLAY_READ_AHEAD")
    new, n_new, ops_new = _gradients(monkeypatch, True, switch=switch)
    old, n_old, ops_old = _gradients(monkeypatch, False, switch=switch)
    assert n_new == n_old == 4, (n_new, n_old)
    for a, b in zip(new, old, strict=True):
        assert float(np.abs(a).max()) > 0.0 and np.count_nonzero(a) > 1000
        assert np.array_equal(a, b)
    assert ops_new != ops_old, (ops_new, ops_old)


def _loss(data, w):
    scene = _scene()
    params = mi.traverse(scene)
    params[DATA] = mi.TensorXf(data.reshape(np.array(params[DATA]).shape))
    params.update()
    with dr.suspend_grad():
        img = np.array(mi.render(scene, seed=3), np.float64)
    return float(np.sum(img * w))


# slow tier (session 35): [False] (the code before the switch); the default run keeps the central differences with
# the switch on in [True], and the switch off's gradients equal to those bit for bit in
# ::test_the_same_gradients_bit_for_bit
@pytest.mark.parametrize("on", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_gradient_against_central_differences(monkeypatch, on):
    """The compact flush's data gradient (the grid's fifth) against central differences of sum(w * image) at the 6
    voxels of the largest gradient and 6 others where the loss is smooth within h (not at 0, where max(v, 0) and the
    skip blocks kink, nor within 2h of a TF point): within 2 % of the largest entry plus 5 % of each (the float32
    image's rounding over 2h, about 1e-7 * sum(w * image) / 4e-3, is far below it)."""
    data = np.array(mi.traverse(_scene())[DATA], np.float32)[..., 0]
    # (session 35: two gradients, the second through the compact flush, not five: the last one's is checked; the
    # four of them, each the same bits, are test_the_same_gradients_bit_for_bit's)
    grads, n, _ = _gradients(monkeypatch, on, n=2)
    assert n == 1
    g = grads[-1].astype(np.float64)
    top = np.abs(g).max()
    assert top > 1e-2
    w = np.random.default_rng(7).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32)
    h = 2e-3
    flat = data.astype(np.float64).ravel()
    points = np.array([float(row.split()[0]) for row in PTS.split(";")])
    smooth = np.flatnonzero((flat > 0.05) & (np.min(np.abs(flat[:, None] - points), axis=1) > 2 * h) & (flat < 0.95))
    pick = list(smooth[np.argsort(-np.abs(g[smooth]))[:6]]) + list(np.random.default_rng(3).choice(smooth, 6))
    for i in pick:
        up, down = flat.copy(), flat.copy()
        up[i] += h
        down[i] -= h
        fd = (_loss(up.reshape(data.shape).astype(np.float32), w)
              - _loss(down.reshape(data.shape).astype(np.float32), w)) / (2 * h)
        assert abs(g[i] - fd) <= 0.02 * top + 0.05 * abs(fd), (i, g[i], fd, top)
