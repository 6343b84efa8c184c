r"""review273: the kept shadow segments hold their cells (issue 17, goal 3 with single scattering).

A user differentiates a scattering medium (physical mode, albedo > 0, a sun or the sky) in reverse mode. The replay
keeps each shadow segment of a camera sample in local memory (review260's :data:`rcq.march.adjoint.SHADOW_KEPT`) and,
once the ray's transmittance is known, writes each entry's eight corner shares (:meth:`ShadowShares.write`). That
flush was thought to cost its packet scatter-adds; measured (BENCHMARKS.md, "review273";
``benchmarks/review273_scatter.py``), the lanes' loads, adds and stores were 0.07 to 0.35 of it, the loop around them
the rest, and forming each entry's cell and corner weights again from its midpoint t a quarter to a third of that. Now
(:data:`rcq.march.adjoint.SHADOW_KEPT_CELLS`) the walk keeps the cell its lookup formed (base, fractions) with the
length and the value, and the flush reads them: on review245_grad.py's blob at 64^2 the replay's kernel about 0.93
of before under the sun and the sky (the median of 14 runs' paired medians, 0.885 to 1.28; load 9 to 16;
``benchmarks/review273_grad.py``), the gradient's CPU time 0.93 to 1.03; goal 3 still missed.

**Why the gradient is the same bits.** An entry held (t, length, v) and the flush formed p = a + b t and the cell of p
by the lookup's ``_cell``; now the walk forms the same ``_cell`` of the same p = a + b t (the floats of its own
midpoint t, a and b: the operations the flush did, on the same inputs) and keeps its base and fractions, and the
flush gives :meth:`ShadowShares.write` the same (v, base, f, weight, scale, length) as before. So each term is the
same float and the entries are flushed in the same order: where the order of the packet scatter's sums is fixed (one
thread: one copy of the packed array, the packets in order) the whole gradient equals the switch off's bit for bit,
in every walk that keeps segments (the grid's box, a shape's pieces, several media, a turned grid's frame, lamps). On
more threads the sums' order is Dr.Jit's per-thread copies' (test_review260's bound, which holds for both switches:
its tests run with this one on). A wrong cell kept (its base one voxel over) breaks both.
"""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

import rcq.march.adjoint as adjoint_module
from tests.test_review245 import MED, _gradient
from tests.test_review260 import CASES, _kept_and_two_walks, _shadow_gradient
from tests.test_review260 import test_two_scattering_media_match_the_float64_twin as _twin_260

pytestmark = [pytest.mark.filterwarnings("ignore:the medium's scale"),
              pytest.mark.filterwarnings("ignore:albedo 0.6 and an environment emitter"),
              pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium"),
              pytest.mark.filterwarnings("ignore:raycast draws media only")]


def _cells_flushed(monkeypatch):
    """A list of each traced flush's ``frame.cells`` (which layout of entries the kept path took)."""
    seen = []
    real = adjoint_module._flush_one

    def flush(kept, weight, active):
        seen.append(kept.frame.cells)
        return real(kept, weight, active)

    monkeypatch.setattr(adjoint_module, "_flush_one", flush)
    return seen


def _one_thread(fn):
    threads = dr.thread_count()
    dr.set_thread_count(1)
    try:
        return fn()
    finally:
        dr.set_thread_count(threads)


def _both(case, monkeypatch, keys=None):
    """(on, off): the gradient of ``case`` on one thread with :data:`SHADOW_KEPT_CELLS` on and off (its data's, or
    ``keys``' through mi.render), each checked to have taken its layout."""
    seen = _cells_flushed(monkeypatch)

    def grad():
        if keys is None:
            return [_shadow_gradient(case)]
        return _gradient(CASES[case]()[0], keys)

    out = []
    for on in (True, False):
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_CELLS", on)
        seen.clear()
        out.append(_one_thread(grad))
        assert seen and set(seen) == {on}
    monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_CELLS", True)
    return out


# slow tier (session 34): [two media] (3.0 s cold); the default run keeps the cells kept on review188's two media (an
# array per medium) against the float64 twin in
# tests/test_review260.py::test_two_scattering_media_match_the_float64_twin
# ([A-None], SHADOW_KEPT_CELLS on as shipped; session 35), the same bits in the six other cases here
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c == "two media" else c for c in CASES])
def test_on_one_thread_the_kept_cells_give_the_same_bits(case, monkeypatch):
    """The data gradient (camera samples and shadow walks) with the cells kept is the switch off's bit for bit on one
    thread (the module docstring): the grid's box under a sun and under the sky, both in a sphere (a shape's pieces),
    a turned and unevenly scaled grid, a point light, an area light, review188's two media (an array per medium)."""
    on, off = _both(case, monkeypatch)
    assert np.max(np.abs(off[0])) > 0.0
    assert np.array_equal(on[0], off[0])


def test_the_albedo_and_data_gradients_are_the_same_bits(monkeypatch):
    """Under a sun, the albedo's and the data's gradients through mi.render together: the same bits both ways."""
    on, off = _both("sun", monkeypatch, [MED + "albedo.value.value", MED + "sigma_t.data"])
    for a, b in zip(on, off, strict=True):
        assert np.max(np.abs(b)) > 0.0
        assert np.array_equal(a, b)


def _wrong_cell(monkeypatch):
    """Planted: every kept entry's cell base one voxel over in x (its shares written to the neighbouring corners)."""
    real = adjoint_module.keep_segment

    def wrong(kept, mid, length, v):
        kept = real(kept, mid, length, v)
        i = dr.minimum(kept.count - 1, kept.frame.size - 1)
        kept.entries[2].write(kept.entries[2].read(i) + 1, i, kept.count <= kept.frame.size)
        return kept

    monkeypatch.setattr(adjoint_module, "keep_segment", wrong)


# slow tier (session 34): [two media] (3.8 s cold: the two media's bound); the default run keeps the wrong cell
# breaking the bits and the bound in [sun], the two media's cells against the twin in
# tests/test_review260.py::test_two_scattering_media_match_the_float64_twin ([A-None]; session 35)
@pytest.mark.parametrize("case", ["sun", pytest.param("two media", marks=pytest.mark.slow)])
def test_a_wrong_cell_kept_breaks_the_bits_and_the_order_bound(case, monkeypatch):
    """With the cells on, the shadow adjoint alone (camera depths detached) is within test_review260's order bound of
    the second walks' (2 m_v eps S_v per voxel); with every entry's base one voxel over it is not the same bits on
    one thread and leaves that bound."""
    kept, two, bound, _ = _kept_and_two_walks(case, monkeypatch)
    assert adjoint_module.SHADOW_KEPT_CELLS
    assert np.max(np.abs(two)) > 0.0 and np.all(np.abs(kept - two) <= bound)
    right = _one_thread(lambda: _shadow_gradient(case))
    _wrong_cell(monkeypatch)
    wrong = _one_thread(lambda: _shadow_gradient(case))
    excess = np.max(np.abs(wrong - two) / np.maximum(bound, 1e-300))
    print(f"{case}, a wrong cell kept: max diff / bound {excess:.3g}")
    assert not np.array_equal(wrong, right)
    assert excess > 1.0


# slow tier (session 35): 8.1 s cold; the default run keeps review188's two media against the float64 twin with the
# cells kept (SHADOW_KEPT_CELLS is on as shipped) in
# tests/test_review260.py::test_two_scattering_media_match_the_float64_twin ([A-None]), and the kept cells'
# layout taken and equal to the switch off's bits in the six other cases of
# test_on_one_thread_the_kept_cells_give_the_same_bits
@pytest.mark.slow
def test_two_media_match_the_float64_twin_with_the_cells_kept(monkeypatch):
    """review188's two media against the float64 twin's central difference (test_review260's check, review188's 2e-4;
    the twin shares no kernel code), the cells kept and taken."""
    monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_CELLS", True)
    seen = _cells_flushed(monkeypatch)
    _twin_260("A", None, monkeypatch)
    assert seen and set(seen) == {True}
