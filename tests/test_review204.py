r"""review204 (issue 17, goal 3): the kept gradient's array cleared only where the new sums do not overwrite it.

A user differentiates a TF-mode image (post-classified by a linear TF, unshaded) with respect to the grid's data,
gradient after gradient on one grid (``benchmarks/grad_cost_scan.py``'s "mni post none: grid data": 53 to 57 ms
against a forward render of 15 in BENCHMARKS.md "review204"). review176's compacted flush writes the tensor's
gradient into the array of the grid's last gradient, and cleared that gradient's places first with a kernel of its
own: 855,616 lanes on the MNI scan, 1.0 ms idle (2.5 to 4.7 under load), every gradient, though the sums that follow
store (not add) at every place of their bricks whose voxel is interior, and a steady gradient's bricks are the last
one's. Now (:data:`rcq.march.adjoint.CLEAR_CHANGED_PLACES`) the last gradient's bricks are cleared but the new
one's that hold no place on the grid's border (the sums store at all of theirs; at a border voxel they add), after the
replay is traced, when the new places are known: a steady gradient of the MNI scan clears nothing (no kernel).

The array must be the code before's bit for bit (the same stores and the same additions in the same order): tested on
one thread, with TF edits between the gradients that take bricks out of the marked set and put them back (the
clearing of the bricks left out) and with a grid whose border cells take shares (the border bricks).

Second, what is left of the fixed part is mostly Dr.Jit's: the ``Expand`` copies of the compacted array (38.9 MB on
the MNI scan) cleared and reduced each gradient, 7.3 ms idle. With :data:`rcq.march.adjoint.PAIR_LAYOUT` the array
holds a slot's voxel rows in pairs (200 floats a slot of 4^3 cells instead of 512; 15.2 MB), four packets of two a
sample instead of one of eight; in the loaded runs of BENCHMARKS.md "review204" the copies' clearing and reduction
about 0.4 of before and the replay 5 to 20 % slower. The same terms regrouped: tested within their rounding bound.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint
from tests.test_review160 import DATA, _scene

#: the TF's opacities at its four points before the steps named (the others: as it was); the original TF is (0, 0,
#: 0.5, 0.9) (tests.test_review160.PTS): step 3 makes the values from the third point on opaque (the rays end sooner:
#: 375 bricks marked instead of 637, 117 of those left out off the border), step 5 gives the original back (more bricks
#: than the kept capacity: replayed again with the marks read back)
EDITS = {3: [0.0, 0.0, 1.0, 1.0], 5: [0.0, 0.0, 0.5, 0.9]}
N = 32  # (a grid of 32^3 in bricks of 4^3 with origin 3: bricks 2 to 7 along an axis hold no border place)


@pytest.fixture
def weights():
    return np.random.default_rng(204).uniform(0.2, 1.0, (40, 40, 3)).astype(np.float32)


def _run(weights, monkeypatch, changed_only: bool, steps: int = 7, to_clear=None):
    """The data gradients of ``steps`` successive gradients of one scene (float64 arrays, the TF edited before the
    steps of :data:`EDITS`), with :data:`~rcq.march.adjoint.CLEAR_CHANGED_PLACES` ``changed_only``, and per step the
    bricks each clearing cleared (the widths of the places' bricks given to :func:`~rcq.march.adjoint._place_voxels`
    by :func:`~rcq.march.adjoint.clear_kept_gradient`) and each compact sums' bricks. ``to_clear``: replaces
    :func:`~rcq.march.adjoint._bricks_to_clear` (a mutation)."""
    monkeypatch.setattr(adjoint, "CLEAR_CHANGED_PLACES", changed_only)
    if to_clear is not None:
        monkeypatch.setattr(adjoint, "_bricks_to_clear", to_clear)
    cleared, summed = [], []
    real_clear, real_sums = adjoint.clear_kept_gradient, adjoint.compact_corner_sums
    real_voxels = adjoint._place_voxels
    inside = {"clear": False}

    def clear(kept, res, slots=None):
        inside["clear"] = True
        try:
            return real_clear(kept, res, slots)
        finally:
            inside["clear"] = False

    def voxels(slots, coords):
        if inside["clear"]:
            cleared[-1].append(dr.width(slots.out_bricks))
        return real_voxels(slots, coords)

    def sums(packed, slots, kept=None):
        summed[-1].append(dr.width(slots.out_bricks))
        return real_sums(packed, slots, kept)

    monkeypatch.setattr(adjoint, "clear_kept_gradient", clear)
    monkeypatch.setattr(adjoint, "_place_voxels", voxels)
    monkeypatch.setattr(adjoint, "compact_corner_sums", sums)
    import rcq.renderer as renderer

    monkeypatch.setattr(renderer, "clear_kept_gradient", clear)
    scene = _scene(n=N, res=weights.shape[0])
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    out = []
    try:
        for s in range(steps):
            if s in EDITS:
                params["integrator.tf_points_alpha"] = mi.Float(EDITS[s])
                params.update()
            cleared.append([])
            summed.append([])
            img = mi.render(scene, params, seed=1)
            dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
            out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
            dr.set_grad(params[DATA], 0.0)
    finally:
        monkeypatch.undo()
    return out, cleared, summed


def test_the_changed_places_clearing_gives_the_code_befores_gradients(one_thread, weights, monkeypatch):
    """The user's seven data gradients of one 32^3 grid, the TF edited before the fourth (fewer bricks marked) and
    the sixth (the bricks back): each gradient equals the code before's (every last place cleared) bit for bit. The
    steady gradients (the third, the fifth, the seventh: the same bricks as the last) clear fewer bricks than the code
    before (only those on the border: 511 of 637 on this small grid whose faces the rays cross, none on the MNI scan);
    the fourth clears the bricks its TF left out too. Can fail: the bricks left out not cleared keep the third
    gradient's entries in the fourth; the border bricks not cleared add the sums of the voxels on the grid's faces
    onto the last gradient's."""
    new, cleared_new, summed = _run(weights, monkeypatch, True)
    old, cleared_old, _ = _run(weights, monkeypatch, False)
    for s, (a, b) in enumerate(zip(new, old, strict=True)):
        assert np.abs(b).max() > 1e-4, s
        assert np.array_equal(a, b), (s, np.abs(a - b).max())
    # (step 0 through AD, 1 the marks read back, from 2 on the compact sums into the kept array; 5 replayed again)
    assert [len(x) for x in summed] == [0, 1, 1, 1, 1, 1, 1], summed
    # the code before cleared every last place each time (the last sums' bricks), the new code never more, in the
    # steady gradients fewer
    assert [sum(x) for x in cleared_old[2:]] == [summed[s - 1][-1] for s in range(2, 7)], (cleared_old, summed)
    pairs = [(sum(c), sum(o)) for c, o in zip(cleared_new, cleared_old, strict=True)]
    assert all(c <= o for c, o in pairs[2:]) and all(pairs[s][0] < pairs[s][1] for s in (2, 4, 6)), pairs
    # the fourth gradient's TF marks fewer bricks: it clears those it left out too, more than the steady fifth (the
    # same bricks, their border alone)
    assert summed[3][-1] < summed[2][-1] and summed[4] == summed[3]
    assert sum(cleared_new[3]) > sum(cleared_new[4]) > 0, cleared_new
    # a voxel on the grid's faces has a gradient (the border bricks' clearing matters) and some voxels lose theirs at
    # the fourth gradient (the bricks left out matter)
    g = new[2].reshape(N, N, N)
    faces = np.concatenate([g[0].ravel(), g[-1].ravel(), g[:, 0].ravel(), g[:, -1].ravel(), g[..., 0].ravel(),
                            g[..., -1].ravel()])
    assert np.count_nonzero(faces) > 50
    assert np.count_nonzero((new[2] != 0) & (new[3] == 0)) > 50

    real = adjoint._bricks_to_clear

    def no_left_out(last, slots):  # (the last bricks that the new ones leave out not cleared)
        return np.intersect1d(real(last, slots), slots.out_bricks_host).astype(np.uint32)

    def no_border(last, slots):  # (the kept bricks with a border place not cleared)
        return np.setdiff1d(last.out_bricks_host, slots.out_bricks_host).astype(np.uint32)

    wrong, _, _ = _run(weights, monkeypatch, True, steps=4, to_clear=no_left_out)
    assert np.abs(wrong[3] - old[3]).max() > 1e-2 * np.abs(old[3]).max()
    wrong, _, _ = _run(weights, monkeypatch, True, steps=3, to_clear=no_border)
    assert np.abs(wrong[2] - old[2]).max() > 1e-2 * np.abs(old[2]).max()


def test_the_border_bricks_are_those_with_a_place_off_the_interior(monkeypatch):
    """:func:`~rcq.march.adjoint._border_bricks` against the places themselves: a brick is a border brick exactly
    where one of its places copies a voxel that is not its only place (``_place_voxels``' ``interior`` false at an
    inside place), on grids of 5, 8, 9 and 32 cells per axis (below, at and past a brick's multiple). Can fail: an
    off-by-one at N - 1 or at 1 names a brick with a border voxel interior."""
    for res in ((5, 8, 9), (32, 32, 32), (9, 5, 8)):
        nb = adjoint.CellBricks._bricks_per_axis(res, 4, 3)
        geometry = type("G", (), dict(brick=4, shift=2, nb=nb, origin=3, res=res))()
        every = np.arange(nb[0] * nb[1] * nb[2], dtype=np.uint32)
        slots = type("S", (), dict(bricks=geometry, B3=64, out_bricks=mi.UInt32(every)))()
        _, inside, interior = adjoint._place_voxels(slots, adjoint._place_coords(slots))
        off = np.array(inside & ~interior).reshape(-1, 64).any(axis=1)
        assert np.array_equal(adjoint._border_bricks(geometry), off), res
        assert off.any() and not off.all() or min(res) < 8


U = 2.0**-24


def _compact(weights, monkeypatch, pairs: bool, magnitude=None, brick: int = 4):
    """The 32^3 grid's second data gradient (the compacted flush; float64), :data:`~rcq.march.adjoint.PAIR_LAYOUT`
    ``pairs``, :attr:`~rcq.march.adjoint.Replay.term_magnitude` ``magnitude``, the slots' bricks of ``brick``^3 cells
    (``cell_brick``); and the floats of the replay's compacted array and its slots."""
    from rcq.march.adjoint import Replay

    monkeypatch.setattr(adjoint, "PAIR_LAYOUT", pairs)
    monkeypatch.setattr(Replay, "term_magnitude", magnitude)
    seen = []
    real = Replay.by_cells
    monkeypatch.setattr(Replay, "by_cells", lambda self, *a, **k: seen.append((self, k.get("slots"))) or real(
        self, *a, **k))
    scene = _scene(n=N, res=weights.shape[0])
    scene.integrator().renderer.cell_brick = brick
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    try:
        for _ in range(2):
            dr.set_grad(params[DATA], 0.0)
            img = mi.render(scene, params, seed=1)
            dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        out = np.array(dr.grad(params[DATA]), np.float64).ravel()
    finally:
        monkeypatch.undo()
    replay, slots = seen[-1]
    assert slots is not None, "the compacted flush was not taken"
    return out, dr.width(replay._packed), slots


# slow tier (session 35): bricks of 2^3; the default run keeps the pair layout's bound at the default 4^3 in [4] and
# at another size in [8]
@pytest.mark.parametrize("brick", [4, pytest.param(2, marks=pytest.mark.slow), 8])
def test_the_pair_layout_sums_the_same_terms_within_their_rounding(one_thread, weights, monkeypatch, brick):
    r"""The user's data gradient of a 32^3 grid through the compacted flush with the array in pairs (four packets of
    two floats a sample, 200 floats a slot of 4^3 cells instead of 512) against the cell-major array (the code
    before), voxel by voxel within :math:`2\gamma_m A`, :math:`\gamma_m = mu / (1 - mu)`, m = n + 2 (as
    tests/test_review160.py): both add the same n float32 terms :math:`g_v w_k` of each voxel (the same products,
    the layouts only regroup them: a pair's float holds the terms of up to four cells sharing the voxel's row before
    the corner sums add the rows), and two float32 sums of the same n terms in any order differ by at most
    :math:`2\gamma_{n-1}\sum|t|`; A (the terms' magnitudes) and n (their count) from the same replay with
    ``term_magnitude``; bricks of 4^3 cells (the default), 2^3 and 8^3 (``cell_brick``). Can fail: a voxel's row in
    the brick below counted where the voxel is not its brick's first along y or z (the same float twice) adds whole
    terms again, far outside the bound."""
    cells, n_cells, slots_cells = _compact(weights, monkeypatch, False, brick=brick)
    pairs, n_pairs, slots = _compact(weights, monkeypatch, True, brick=brick)
    assert slots.bricks.brick == brick and slots.places == slots_cells.places and n_cells == 8 * slots.places
    assert n_pairs == (slots.places // brick**3) * 2 * (brick + 1) ** 2 * brick  # (200 a slot of 4^3 against 512)
    A, _, _ = _compact(weights, monkeypatch, True, "abs", brick)
    n, _, _ = _compact(weights, monkeypatch, True, "count", brick)
    m = n + 2.0
    assert np.all(m * U < 0.01) and n.max() > 8
    bound = 2.0 * (m * U / (1.0 - m * U)) * A * (1.0 + 1e-6)
    ref = np.abs(cells).max()
    assert ref > 1e-4 and np.count_nonzero(cells) > 1000
    assert np.all(np.abs(pairs - cells) <= bound), np.max(np.abs(pairs - cells) - bound)
    assert bound.max() < 1e-4 * ref
