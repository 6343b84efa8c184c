r"""review176 (issue 17, goal 3): TF mode's compacted data gradient, its reads and its slots.

A user differentiates a TF-mode image (post-classified by a linear TF, unshaded) with respect to the grid's data,
several times on one grid (``mi.render(scene, params)`` then ``dr.backward``; ``benchmarks/grad_cost_scan.py``'s
"mni post none: grid data", the MNI scan at 256^2: 3.27 to 3.45 forward renders idle in session 21, over goal 3).
review160's compacted packet flush took two things from the render it follows that it could take more cheaply:

- **its values**: the replay read each sample's eight corners from the scene's (Z, Y, X) tensor, rows of 197 floats
  and slices 183 KB apart, while the render of the same samples read them from its own float32 bricks of 8^3 voxels
  (:class:`rcq.volume.packed.PackedLookup`). Now (``VolumeRenderer.compact_render_reads``) the replay reads that
  render's bricks (the render's lookup kept with its marks): the same values bit for bit, the replay's kernel 0.85 to
  0.90 of the tensor's in the loaded runs of BENCHMARKS.md "review176";
- **its slots**: the backward read the render's marks back before tracing the replay, so the host waited for the
  render's kernel and the cores waited for the replay's tracing. Now (``VolumeRenderer.compact_deferred``), from a
  grid's third gradient on, the slot table is formed on the device (:class:`rcq.march.adjoint.DeviceSlots`: an
  exclusive prefix sum of the marked and allowed bricks, as :class:`~rcq.march.adjoint.CellSlots` numbers them) with
  the array as large as the last gradient's slots and a sixteenth; the marks are read back after the replay is
  traced, and where they name more bricks than that the replay is run again with the slots of the marks read back
  (nothing dropped).

Each change leaves the gradient as it was: on one thread bit for bit (the same terms in the same order), tested here
against the code before (the switches off); the code before is itself tested against AD and against review150's
rows within derived bounds (tests/test_review160.py).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint
from rcq.march.adjoint import Replay
from rcq.volume.packed import PackedLookup
from tests.test_review160 import DATA, _scene


@pytest.fixture
def weights():
    return np.random.default_rng(9).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32)


def _gradients(weights, monkeypatch, n: int = 3, **settings):
    """The data gradients of ``n`` successive gradients of one scene (the renderer's ``settings`` set), each as a
    float64 array, and the slots each replay by cells was given (None: not compact)."""
    scene = _scene()
    R = scene.integrator().renderer
    for k, v in settings.items():
        assert hasattr(R, k)
        setattr(R, k, v)
    seen = []
    real = Replay.by_cells
    monkeypatch.setattr(Replay, "by_cells", lambda self, *a, **k: seen.append(k.get("slots")) or real(self, *a, **k))
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    out, slots = [], []
    for _ in range(n):
        seen.clear()
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
        slots.append(list(seen))
    monkeypatch.setattr(Replay, "by_cells", real)
    return out, slots, R


def test_the_replay_reads_the_renders_bricks_and_gets_the_same_gradient(one_thread, weights, monkeypatch):
    """The user's second gradient of a grid (the compacted flush): its replay reads the values from the very lookup
    the render read (a :class:`PackedLookup`, the forward's float32 bricks), not from the tensor; its gradient equals
    the tensor reads' (``compact_render_reads`` off, the code before) bit for bit on one thread. Can fail: a
    PackedLookup of data 0.1 % larger in the render's place gives another gradient (so the comparison sees the values
    the replay reads)."""
    new, s_new, _ = _gradients(weights, monkeypatch, n=2, compact_deferred=False)
    old, s_old, _ = _gradients(weights, monkeypatch, n=2, compact_deferred=False, compact_render_reads=False)
    slots = s_new[1][-1]
    assert slots is not None and s_old[1][-1] is not None, "the compacted flush was not taken"
    assert type(slots.bricks.tensor) is PackedLookup
    assert type(s_old[1][-1].bricks.tensor) is not PackedLookup
    assert np.abs(old[1]).max() > 1e-4 and np.count_nonzero(old[1]) > 500
    assert np.array_equal(new[1], old[1])

    from rcq.volume.packed import TensorCells

    real_cell = TensorCells.cell  # the can-fail: the values the replay reads from the render's bricks, off by 0.1 %

    def cell_scaled(self, p):
        v, place, w = real_cell(self, p)
        return v * 1.001 if type(self.tensor) is PackedLookup else v, place, w

    monkeypatch.setattr(TensorCells, "cell", cell_scaled)
    wrong, _, _ = _gradients(weights, monkeypatch, n=2, compact_deferred=False)
    monkeypatch.setattr(TensorCells, "cell", real_cell)
    assert np.abs(wrong[1] - old[1]).max() > 1e-3 * np.abs(old[1]).max()


def test_slots_formed_on_the_device_are_the_read_back_slots(one_thread, weights, monkeypatch):
    """The user's third gradient of a grid takes :class:`~rcq.march.adjoint.DeviceSlots` (the capacity from the
    second): every brick the render marked got the slot the marks read back give it (the tables equal where a slot
    is given), the array holds the count and a sixteenth (at least 16 more), and the gradient equals the read-back
    slots' (``compact_deferred`` off) bit for bit on one thread; the second gradient read the marks back."""
    new, s_new, _ = _gradients(weights, monkeypatch, n=3)
    old, s_old, _ = _gradients(weights, monkeypatch, n=3, compact_deferred=False)
    second, third = s_new[1][-1], s_new[2][-1]
    assert type(second) is adjoint.CellSlots and type(s_old[2][-1]) is adjoint.CellSlots
    assert type(third) is adjoint.DeviceSlots and not third.deferred, "the third gradient did not take device slots"
    exact = s_old[2][-1]
    assert third.count == exact.count > 0
    assert third.capacity == exact.count + max(16, exact.count // 16)
    assert np.array_equal(np.array(third.table), np.array(exact.table))
    assert np.array_equal(np.array(third.out_bricks), np.array(exact.out_bricks))
    assert np.abs(old[2]).max() > 1e-4
    assert np.array_equal(new[2], old[2])
    assert np.array_equal(new[1], old[1])


def test_too_few_slots_replay_again_with_the_marks(one_thread, weights, monkeypatch):
    """Where the render marks more bricks than the kept capacity holds (here the capacity forced to a quarter of the
    count: the camera moved, or new bricks came into view), the backward runs the replay again with the slots of the
    marks read back: the gradient is the read-back slots' bit for bit (nothing dropped; the sampler's state the
    same), and the next capacity is set from them. Can fail: that check left out (the overflow ignored), the
    gradient loses the shares of the bricks past the capacity."""
    old, _, _ = _gradients(weights, monkeypatch, n=3, compact_deferred=False)
    from rcq.renderer import VolumeRenderer

    count = {}
    real_cap = VolumeRenderer._capacity

    def small(c):
        count["n"] = c
        return max(1, c // 4)

    monkeypatch.setattr(VolumeRenderer, "_capacity", staticmethod(small))
    new, slots, R = _gradients(weights, monkeypatch, n=3)
    kinds = [type(s) for s in slots[2]]
    assert kinds == [adjoint.DeviceSlots, adjoint.CellSlots], kinds  # (the device slots overflowed: replayed)
    assert slots[2][0].count > slots[2][0].capacity
    assert np.array_equal(new[2], old[2])
    assert R._capacity_kept[2] == max(1, count["n"] // 4)

    def overflow_ignored(self):
        used = (np.array(self.flags).reshape(self.allowed.shape) != 0) & self.allowed
        self.count, self.deferred = int(used.sum()), False
        self._finish(used)
        self.places = self.capacity * self.B3
        dr.eval(self.out_bricks)
        return True

    monkeypatch.setattr(adjoint.DeviceSlots, "resolve", overflow_ignored)
    wrong, _, _ = _gradients(weights, monkeypatch, n=3)
    monkeypatch.setattr(VolumeRenderer, "_capacity", real_cap)
    assert np.abs(wrong[2] - old[2]).max() > 1e-2 * np.abs(old[2]).max()


def _rows(weights, lower: bool):
    """``weights`` with the image's lower half (``lower``) or upper half zeroed: another set of voxels gets a
    gradient."""
    w = weights.copy()
    if lower:
        w[16:] = 0.0
    else:
        w[:16] = 0.0
    return w


def test_the_kept_gradient_array_holds_only_this_gradient(one_thread, weights, monkeypatch):
    """A user's successive compacted gradients of one grid, each of another loss (the image's upper half weighted,
    then the lower, then the whole: other voxels get a gradient each time), with the tensor's gradient written into
    the last one's array (``compact_keep_gradient``, its last places cleared, no 35 MB memset): each equals the new
    array's (the switch off) bit for bit on one thread. The user's gradient held from the step before
    (``g = dr.grad(params[DATA])`` kept) keeps its values (Dr.Jit copies the array before writing), and two
    backward passes without a reset between them add up as before. Can fail: the clearing of the last places left
    out, the lower half's gradient keeps the upper half's entries."""
    losses = [_rows(weights, True), _rows(weights, False), weights, _rows(weights, True)]

    def run(keep: bool, held: bool = False, accumulate: bool = False):
        scene = _scene()
        R = scene.integrator().renderer
        R.compact_keep_gradient = keep
        params = mi.traverse(scene)
        dr.enable_grad(params[DATA])
        params.update()
        out, kept = [], []
        for i, w in enumerate(losses):
            img = mi.render(scene, params, seed=1)
            dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
            if accumulate and i == 2:  # (a second backward pass of the same image's loss, the gradient not reset)
                img = mi.render(scene, params, seed=1)
                dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
            g = dr.grad(params[DATA])
            out.append(np.array(g, np.float64).ravel())
            if held:
                kept.append((g, out[-1].copy()))
            dr.set_grad(params[DATA], 0.0)
        return out, kept, R

    old, _, _ = run(False)
    new, kept, R = run(True, held=True)
    assert "out" in R._compact_gradient, "the kept array was not used"
    # (what is kept between gradients: the array and its places' geometry, not the slots' lookup of the grid's bricks)
    from rcq.volume.packed import CellBricks

    kept_slots = R._compact_gradient["slots"]
    assert not isinstance(kept_slots.bricks, CellBricks) and not hasattr(kept_slots.bricks, "tensor")
    assert all(np.abs(o).max() > 1e-4 for o in old)
    assert np.count_nonzero((old[0] != 0) & (old[1] == 0)) > 50  # (voxels that lose their gradient)
    for a, b in zip(new, old, strict=True):
        assert np.array_equal(a, b)
    for g, values in kept:  # the user's held gradients: their own values still
        assert np.array_equal(np.array(g, np.float64).ravel(), values)
    acc_new, _, _ = run(True, accumulate=True)
    acc_old, _, _ = run(False, accumulate=True)
    assert np.array_equal(acc_new[2], acc_old[2]) and np.array_equal(acc_new[3], old[3])
    assert np.abs(acc_new[2] - 2.0 * old[2]).max() <= 1e-6 * np.abs(old[2]).max()

    real = adjoint._place_voxels
    state = {}

    def no_clearing(slots, coords):
        idx, inside, interior = real(slots, coords)
        if slots is state["R"]._compact_gradient.get("slots"):  # (the last call's places: the clearing)
            inside = inside & False
        return idx, inside, interior

    scene = _scene()
    R = state["R"] = scene.integrator().renderer
    monkeypatch.setattr(adjoint, "_place_voxels", no_clearing)
    # (the clearing of every last place, which this removes: review204's clears only the changed ones, its own test)
    monkeypatch.setattr(adjoint, "CLEAR_CHANGED_PLACES", False)
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    wrong = []
    for w in losses:
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
        wrong.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
    assert np.abs(wrong[3] - old[3]).max() > 1e-2 * np.abs(old[3]).max()


def test_the_render_marks_the_same_bricks_where_it_reads_ahead(one_thread, weights, monkeypatch):
    """The gradient's render marks each visit's brick where it reads the visit's value ahead (``MARK_AHEAD``: the
    cell's coordinates computed once for the read and the mark, the brick's index carried to the visit): the marks
    are those of each sample's own point (the switch off, review160's marks) bit for bit, none more (the brick of
    a ray's point past its last visit is not stored), and the gradient the same on one thread. Can fail: the
    carried index never moved on from the first visit's gives other marks."""
    import rcq.march.march as march

    def marks_and_gradient():
        seen = []
        real = adjoint.CellMarks.__init__

        def keep(self, *a, **k):
            real(self, *a, **k)
            seen.append(self)

        monkeypatch.setattr(adjoint.CellMarks, "__init__", keep)
        out, _, _ = _gradients(weights, monkeypatch, n=2, compact_deferred=False)
        monkeypatch.setattr(adjoint.CellMarks, "__init__", real)
        assert seen, "no render marked its bricks"
        return np.array(seen[-1].flags), out[1]

    flags_new, g_new = marks_and_gradient()
    monkeypatch.setattr(march, "MARK_AHEAD", False)
    flags_old, g_old = marks_and_gradient()
    monkeypatch.setattr(march, "MARK_AHEAD", True)
    assert flags_old.sum() > 20 and (flags_old == 0).sum() > 20
    assert np.array_equal(flags_new, flags_old)
    assert np.array_equal(g_new, g_old)

    real_index = adjoint.CellMarks.index
    state = {}

    def first_only(self, p):  # every visit stores the first visit's brick (the carried index never moved on)
        if state.get("first") is None:
            state["first"] = real_index(self, p)
        return state["first"]

    monkeypatch.setattr(adjoint.CellMarks, "index", first_only)
    try:
        flags_wrong, _ = marks_and_gradient()
    finally:
        monkeypatch.setattr(adjoint.CellMarks, "index", real_index)
    assert not np.array_equal(flags_wrong, flags_old)
