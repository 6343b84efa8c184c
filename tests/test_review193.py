r"""review193 (issue 17, goal 3): TF mode's compacted data gradient writes and marks only what can be nonzero.

A user differentiates a TF-mode image (post-classified by a linear TF, unshaded) with respect to the grid's data
(``mi.render(scene, params)`` then ``dr.backward``; ``benchmarks/grad_cost_scan.py``'s "mni post none: grid data").
From a grid's second gradient on the replay writes each sample's eight corner shares :math:`(dL/dv)\,w_k` as one packet
into review160's compacted array, whose slots are the bricks the gradient's render marked.

**Why the samples of opacity 0 carry nothing.** In :func:`rcq.march.march._segment`'s replay by cells,
:math:`dL/dv = w_\tau\,[\tau < \tau_{max}]\,d\tau/dv + w_c\cdot dc/dv` with :math:`d\tau/dv` selected 0 unless
:math:`0 < \alpha < 1`, and :math:`w_c = \delta C\,T_i a_i` (:func:`rcq.optics.composite.floating.ftb_weight`), where
:math:`\alpha = 0` gives :math:`\tau = -\ln(1 - 0) = 0` exactly (:func:`rcq.optics.opacity.neg_log1m`'s series, a
product with a) and :math:`a_i = 0` (``one_minus_exp_series(0)``, a product with 0): so :math:`dL/dv = 0` and all eight
shares are :math:`\pm 0`. The render's value and opacity are the replay's bits (review176: the replay reads the
render's own bricks; the TF's finite form is :meth:`~rcq.optics.transfer.LinearTF.eval_with_slopes`' bits).

Before, every active sample wrote its packet (on the MNI scan at 256^2: 836,083 packet lanes with a slot, of which
594,688 nonzero, of 1,278,190 replayed samples) and the render marked every sample's brick (the array 10,120 slots).
Now (``Replay.flush_nonzero``) only the samples whose dL/dv is not 0 write, and (``rcq.march.march.MARK_OPACITY``) the
render marks only the samples whose opacity is not 0 (not ``alpha <= 0``), 9,488 slots: the same sums (adding
:math:`\pm 0` changes no sum but a zero's sign), the same gradient bit for bit on one thread.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint
import rcq.march.march as march
from rcq.march.adjoint import Replay
from tests.test_review160 import DATA, _scene


@pytest.fixture
def weights():
    return np.random.default_rng(9).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32)


def _run(weights, monkeypatch, n: int = 2, count_lanes: bool = False, keep_marks: bool = False):
    """The ``n`` successive data gradients of review160's scene (float64), the slots of each replay by cells, the
    number of packet lanes each gradient's replay wrote (``count_lanes``: the flush's active lanes with a slot, summed
    by a scatter-add of 1 beside the packet) and each render's marks (``keep_marks``)."""
    scene = _scene()
    seen, lanes, marks = [], [], []
    real_cells = Replay.by_cells
    monkeypatch.setattr(Replay, "by_cells",
                        lambda self, *a, **k: seen.append(k.get("slots")) or real_cells(self, *a, **k))
    real_flush = Replay._flush
    counter = {}

    def counting(self, base, g, active):
        if count_lanes and self._slots is not None:
            _, ok = self._slots.compact(base, active)
            dr.scatter_reduce(dr.ReduceOp.Add, counter["n"], mi.UInt32(1), mi.UInt32(0), ok,
                              mode=dr.ReduceMode.Local)
        return real_flush(self, base, g, active)

    monkeypatch.setattr(Replay, "_flush", counting)
    real_marks = adjoint.CellMarks.__init__

    def keep(self, *a, **k):
        real_marks(self, *a, **k)
        marks.append(self)

    if keep_marks:
        monkeypatch.setattr(adjoint.CellMarks, "__init__", keep)
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    out, slots = [], []
    for _ in range(n):
        seen.clear()
        counter["n"] = dr.zeros(mi.UInt32, 1)
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
        slots.append(seen[-1] if seen else None)
        lanes.append(int(counter["n"][0]))
    monkeypatch.setattr(Replay, "by_cells", real_cells)
    monkeypatch.setattr(Replay, "_flush", real_flush)
    monkeypatch.setattr(adjoint.CellMarks, "__init__", real_marks)
    return out, slots, lanes, [np.array(m.flags) != 0 for m in marks]


def test_only_the_samples_with_nonzero_shares_write_the_packet(one_thread, weights, monkeypatch):
    """The user's second gradient of a grid (the compacted flush, review160's 16^3 scene with a transparent corner and
    values at the TF's points): the replay's packet is written by fewer lanes than before (11,433 against 14,611 with
    ``flush_nonzero`` off: every active sample with a slot), and the gradient is the code before's bit for bit on one
    thread. Can fail: the code before (the switch off) writes as many lanes as itself; a mask that drops the samples
    of negative dL/dv too gives another gradient (so the comparison sees dropped shares)."""
    monkeypatch.setattr(march, "MARK_OPACITY", False)  # (the marks as before: this test's switch alone)
    new, s_new, lanes_new, _ = _run(weights, monkeypatch, count_lanes=True)
    monkeypatch.setattr(Replay, "flush_nonzero", False)
    old, s_old, lanes_old, _ = _run(weights, monkeypatch, count_lanes=True)
    assert s_new[1] is not None and s_old[1] is not None, "the compacted flush was not taken"
    assert s_new[1].count == s_old[1].count
    assert np.abs(old[1]).max() > 1e-4 and np.count_nonzero(old[1]) > 500
    assert np.array_equal(new[1], old[1])
    assert 0 < lanes_new[1] < lanes_old[1], (lanes_new, lanes_old)
    # (the first gradient goes through AD: no packet)
    assert lanes_new[0] == lanes_old[0] == 0

    real = Replay._flush  # the can-fail: dropping the samples whose shares are negative changes the gradient

    def positive_only(self, base, g, active):
        return real(self, base, g, active & (g[0] + g[1] + g[2] + g[3] + g[4] + g[5] + g[6] + g[7] > 0.0))

    monkeypatch.setattr(Replay, "_flush", positive_only)
    wrong, _, _, _ = _run(weights, monkeypatch)
    monkeypatch.setattr(Replay, "_flush", real)
    assert np.abs(wrong[1] - old[1]).max() > 1e-3 * np.abs(old[1]).max()


def test_the_render_marks_only_the_samples_with_an_opacity(one_thread, weights, monkeypatch):
    """The user's second gradient of a grid: its render marks the bricks of the samples with an opacity alone, a strict
    subset of every sample's bricks (``MARK_OPACITY`` off, the code before; the scene's transparent corner and its
    values under the TF's first opaque point are sampled; 96 of the 216 bricks against 119), the compacted array takes
    fewer slots (96 against 100), and the gradient is
    the code before's bit for bit on one thread. Can fail: the code before marks as many bricks as itself; marks that
    miss the bricks of odd index drop shares and give another gradient (the comparison sees an unmarked brick)."""
    new, s_new, _, m_new = _run(weights, monkeypatch, keep_marks=True)
    monkeypatch.setattr(march, "MARK_OPACITY", False)
    old, s_old, _, m_old = _run(weights, monkeypatch, keep_marks=True)
    assert s_new[1] is not None and s_old[1] is not None, "the compacted flush was not taken"
    assert len(m_new) == len(m_old) == 1  # (the second gradient's render; the first marks nothing)
    a, b = m_new[0], m_old[0]
    assert not (a & ~b).any(), "a brick marked now that every sample's marks leave out"
    assert 0 < a.sum() < b.sum(), (a.sum(), b.sum())
    assert s_new[1].count < s_old[1].count
    assert np.abs(old[1]).max() > 1e-4 and np.count_nonzero(old[1]) > 500
    assert np.array_equal(new[1], old[1])

    monkeypatch.setattr(march, "MARK_OPACITY", True)
    real = adjoint.CellMarks.store  # the can-fail: the bricks of odd index never marked

    def even_only(self, idx, active):
        return real(self, idx, active & ((idx & 1) == 0))

    monkeypatch.setattr(adjoint.CellMarks, "store", even_only)
    wrong, s_wrong, _, _ = _run(weights, monkeypatch)
    monkeypatch.setattr(adjoint.CellMarks, "store", real)
    assert s_wrong[1] is not None
    assert np.abs(wrong[1] - old[1]).max() > 1e-3 * np.abs(old[1]).max()
