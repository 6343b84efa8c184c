r"""review184: a render that cannot be differentiated traces the plain forward kernel.

A user fitting a TF-mode grid (post-classified by a linear TF, unshaded, the grid's data asked) takes gradients with
``mi.render(scene, params)`` + ``dr.backward`` and looks at a preview between them, ``mi.render(scene)`` under
``dr.suspend_grad()`` (``benchmarks/common.py``'s ``forward()``). That preview's image has no derivative (Mitsuba's
render op sees the parameters ``mi.render`` is given, here none), yet before this fix raycast kept the preview's final
state for a replay and, from the grid's first gradient on, marked the bricks its samples read for review160's
compacted flush: its kernel here had 1629 ops (1585 before any gradient) against the 1582 of the render with no
gradient enabled (the MNI scan's: 1252 / 1259 against 1209). And the preview taken before the first gradient counted
as the grid's first gradient (``_marked_plan`` noted the grid), so the first real gradient took the compacted flush
instead of AD. Now (``plugins/raycast.py`` ``_differentiable``) such a render traces the kernel of the render with no
gradient enabled: the same hash, the same image bit for bit, and the gradients around it are the gradients without it.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.adjoint import Replay
from tests.test_review160 import DATA, _scene


def _kernels(f):
    """``(result, [(hash, ops), ...])``: the JIT kernels ``f()`` and its evaluation launch."""
    dr.eval()
    dr.sync_thread()
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        out = f()
        dr.eval(out)
        dr.sync_thread()
    return out, [(k["hash"], k["operation_count"]) for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]


def _preview(scene):
    with dr.suspend_grad():
        return _kernels(lambda: mi.render(scene, seed=1))


def _march(kernels):
    """The render's march kernel: the largest it launches."""
    return max(kernels, key=lambda k: k[1])


@pytest.fixture
def weights():
    return np.random.default_rng(5).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32)


def test_a_preview_between_gradients_traces_the_plain_kernel(weights):
    """The user renders a preview (``mi.render(scene)`` under ``dr.suspend_grad``) before enabling the data's
    gradient, after enabling it, and after each of three gradients: every preview launches the march kernel of the
    first (no gradient enabled: 1582 ops here), the same hash, and the same image bit for bit. Before: 1585 ops
    (the state kept for a replay) before the first gradient and 1629 (the bricks marked too) after it. Can fail: the
    marked render's kernel is another (its ops counted here differ by 47)."""
    scene = _scene()
    params = mi.traverse(scene)
    plain, k0 = _preview(scene)
    plain = np.array(plain)
    ref = _march(k0)
    dr.enable_grad(params[DATA])
    params.update()
    seen = []
    img, k = _preview(scene)
    seen.append((k, np.array(img)))
    for _ in range(3):
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        dr.eval(dr.grad(params[DATA]))
        dr.set_grad(params[DATA], 0.0)
        img, k = _preview(scene)
        seen.append((k, np.array(img)))
    for i, (k, img) in enumerate(seen):
        assert _march(k) == ref, f"preview {i}: march kernel {_march(k)} against the plain {ref}"
        assert np.array_equal(img, plain), f"preview {i}: another image"
    assert np.abs(plain).max() > 0.1  # (an image, not black)


def _gradients(weights, monkeypatch, previews: bool, n: int = 3):
    """The data gradients (float64) of ``n`` gradients of one scene, with or without a preview before each, and
    whether each gradient's replay took the compacted flush (slots given)."""
    scene = _scene()
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    seen = []
    real = Replay.by_cells
    monkeypatch.setattr(Replay, "by_cells", lambda self, *a, **k: seen.append(k.get("slots")) or real(self, *a, **k))
    out, compact = [], []
    for _ in range(n):
        if previews:
            with dr.suspend_grad():
                dr.eval(mi.render(scene, seed=2))
        seen.clear()
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
        compact.append(any(s is not None for s in seen))
    monkeypatch.setattr(Replay, "by_cells", real)
    return out, compact


def test_previews_leave_the_gradients_as_they_were(one_thread, weights, monkeypatch):
    """Three gradients of the grid's data, each after a preview (``mi.render(scene)`` under ``dr.suspend_grad``),
    equal the three without previews bit for bit on one thread, and take the same paths: the first through AD, the
    second and third review160's compacted flush. Before: the preview before the first gradient noted the grid as
    differentiated once, so the first gradient took the compacted flush (not AD: its terms summed in another order)."""
    plain, c_plain = _gradients(weights, monkeypatch, previews=False)
    with_previews, c_prev = _gradients(weights, monkeypatch, previews=True)
    assert c_plain == [False, True, True], c_plain
    assert c_prev == c_plain, f"compacted flush taken at {c_prev}, without previews at {c_plain}"
    assert np.abs(plain[0]).max() > 1e-4 and np.count_nonzero(plain[0]) > 500
    for a, b in zip(plain, with_previews, strict=True):
        assert np.array_equal(a, b)
