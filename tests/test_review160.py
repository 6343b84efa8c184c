r"""review160 (issue 17, goal 3): TF mode's data gradient with one packet scatter-add per sample.

A user differentiates a TF-mode image (post-classified by a linear TF, unshaded) with respect to the grid's data
(``mi.render(scene, params)`` then ``dr.backward``; ``benchmarks/grad_cost_scan.py``'s "mni post none: grid data",
the MNI scan at 256^2). Before, the replay went through Dr.Jit's AD: eight scalar scatter-adds a sample into the
tensor's 35 MB gradient (``ReduceMode.Local``: a loop over each packet's lanes per scatter, plus an atomic), the
gradient 3.63 to 3.96 forward renders idle (session 20). Now (``VolumeRenderer.tf_compact_cells``, on), from a grid's
second gradient on (the first, as every step of a fit that sets new data, keeps AD), the gradient's render marks the
4^3-cell bricks its samples lie in (:class:`rcq.march.adjoint.CellMarks`), the replay writes each sample's eight corner
shares as one ``Expand`` packet into a compacted array of the bricks marked, with a cell in a non-empty skip block
and able to have an opacity (:class:`~rcq.march.adjoint.CellSlots`, :func:`~rcq.march.adjoint.block_bricks`,
:func:`~rcq.march.adjoint.opaque_bricks`; on the MNI scan 6 % of the bricks, 39 MB with Dr.Jit's two copies), the
values read from the tensor in place (:class:`~rcq.volume.packed.TensorCells`), and
:func:`~rcq.march.adjoint.compact_corner_sums` adds them per voxel into the tensor's gradient: the replay's kernel
about half of AD's, the gradient 0.85 to 0.93 of it (BENCHMARKS.md "review160").

**The rounding bound.** Against the replay by cells through the padded rows (``tf_by_cells`` with the packet flush,
review150's code: the same sample terms :math:`t = (dL/dv)\,w_k`, each formed by the same arithmetic), only the order
of the sums differs: per (cell, corner) over the samples and the threads' copies, then per voxel over its eight corners
and the padding's copies (review150's fold against this module's scatter). Any summation tree of n terms is within
:math:`\gamma_{n-1}\sum|t|` of the exact sum (Higham, sec. 4.2, :math:`\gamma_m = mu/(1 - mu)`, u = 2^-24), so per
voxel :math:`|g_{new} - g_{rows}| \le 2\gamma_{n+2} A`, A the terms' magnitudes and n their number, both written by the
replay itself (``Replay.term_magnitude``, tests only). Against AD (other products per term: AD's chain through the TF
and the nested lerps) the suite's bound for the replay by cells, 1e-6 of the largest entry (tests/test_gradients.py).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint
from rcq.march.adjoint import Replay

T = mi.ScalarTransform4f
DATA = "medium_shape.interior_medium.sigma_t.data"
U = 2.0**-24
PTS = "0 0.1 0.2 0.9 0; 0.3 0.3 0.8 0.5 0; 0.45 0.5 0.6 0.4 0.5; 1 0.95 0.9 0.2 0.9"


def _scene(n: int = 16, res: int = 32, seed: int = 4):
    """A 16^3 grid in a turned box, TF mode (a linear TF of opacity 0 up to 0.3), 32^2 at 1 spp: values in [0, 1]
    with exact 0 and 1 and the TF's points 0.3 and 0.45 among them, and a corner region of the grid below 0.3 (its
    bricks can have no opacity: no slot). (32^2: enough samples for the array to pay with two threads' copies.)"""
    rng = np.random.default_rng(seed)
    data = rng.uniform(0.0, 1.0, (n, n, n)).astype(np.float32)
    for v in (0.0, 1.0, 0.3, 0.45):
        data[rng.uniform(size=data.shape) < 0.05] = v
    data[: n // 2, : n // 2, :] *= 0.25  # (values below 0.3: transparent)
    g2w = T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8]).scale(1.6)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": PTS, "samples_per_voxel": 2.0},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": {"type": "cube", "bsdf": {"type": "null"}, "to_world": g2w,
                         "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0,
                                      "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                                  "accel": False, "to_world": g2w}}},
    })


def _gradient(mode: str, weights, magnitude=None, seen=None, monkeypatch=None):
    """d/d data of sum(weights * image) through mi.render and dr.backward: ``compact`` (the default now), ``rows``
    (the packet flush into the padded rows' array, review150), ``ad`` (the replay through AD, the code before).
    ``seen``: a list that receives the slots the replay by cells was given. Compact: the scene's second gradient
    (its first goes through AD)."""
    scene = _scene()
    R = scene.integrator().renderer
    if mode != "compact":  # (compact: the renderer's default)
        R.tf_compact_cells = False
    if mode == "rows":
        R.packed_cells, R.tf_by_cells = True, True
    if seen is not None:
        real = Replay.by_cells
        monkeypatch.setattr(Replay, "by_cells",
                            lambda self, *a, **k: seen.append(k.get("slots")) or real(self, *a, **k))
    Replay.term_magnitude = magnitude
    try:
        params = mi.traverse(scene)
        dr.enable_grad(params[DATA])
        params.update()
        for _ in range(2 if mode == "compact" else 1):  # (compact: from the grid's second gradient on)
            dr.set_grad(params[DATA], 0.0)
            img = mi.render(scene, params, seed=1)
            dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        return np.array(dr.grad(params[DATA]), np.float64).ravel()
    finally:
        Replay.term_magnitude = None


@pytest.fixture(autouse=True)
def _two_threads():
    """This file's tests on 2 Dr.Jit threads whatever the machine's cores (conftest's autouse fixture restores the
    count after): their premise is the compact path taken, which holds where ``expand_copies()`` (one copy per
    thread) copies of the compacted array fit its budget; at 3 threads or more they do not here and the replay
    rightly keeps the plain path (session 35's audit: three of these tests failed at RCQ_TEST_THREADS=3)."""
    dr.set_thread_count(2)


@pytest.fixture
def weights():
    return np.random.default_rng(9).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32)


def test_the_compact_flush_is_the_rows_flush_within_its_rounding_bound(one_thread, weights, monkeypatch):
    """The user's TF-mode data gradient through the compacted packet flush against review150's packet flush into the
    padded rows (the same terms), voxel by voxel within the module's derived bound 2 gamma_(n+2) A, which is tight
    (under 1e-4 of the largest entry); and the compact path was taken, with fewer slots than bricks (the transparent
    corner of the grid gets none)."""
    seen = []
    g_new = _gradient("compact", weights, seen=seen, monkeypatch=monkeypatch)
    assert seen and seen[-1] is not None, "the replay did not take the compacted array"
    slots = seen[-1]
    assert 0 < slots.count < dr.width(slots.table)
    g_rows = _gradient("rows", weights)
    A = _gradient("compact", weights, "abs")
    n = _gradient("compact", weights, "count")
    m = n + 2.0
    assert np.all(m * U < 0.01)
    bound = 2.0 * (m * U / (1.0 - m * U)) * A * (1.0 + 1e-6)
    ref = np.abs(g_rows).max()
    assert ref > 1e-4 and np.count_nonzero(g_rows) > 500
    assert np.all(np.abs(g_new - g_rows) <= bound), np.max(np.abs(g_new - g_rows) - bound)
    assert bound.max() < 1e-4 * ref
    assert np.all(A >= np.abs(g_new) * (1 - 1e-6)) and n.max() > 8


def test_the_compact_flush_equals_the_replay_through_ad(weights, monkeypatch):
    """The same gradient against the code before (the replay through Dr.Jit's AD, tf_compact_cells False), on the
    machine's threads (here 2: Dr.Jit's two copies of the compacted array), the compact path taken: within the
    suite's bound for the replay by cells against AD, 1e-6 of the largest entry; every voxel AD gives a gradient
    gets one here (no share dropped), none more (on 2 threads: :func:`_two_threads`)."""
    g_ad = _gradient("ad", weights)
    seen = []
    g_new = _gradient("compact", weights, seen=seen, monkeypatch=monkeypatch)
    assert seen and seen[-1] is not None, "the replay did not take the compacted array"
    ref = np.abs(g_ad).max()
    assert ref > 1e-4
    assert np.abs(g_new - g_ad).max() <= 1e-6 * ref, np.abs(g_new - g_ad).max() / ref
    assert np.array_equal(g_new != 0.0, g_ad != 0.0)


def test_a_brick_left_unmarked_or_a_corner_misplaced_is_detected(weights, monkeypatch):
    """The can-fail of the tests above: the slots given to the marked bricks of even index only (the replay's shares
    in the others dropped), or the packet's corners written mirrored (corner k's share to corner 7 - k), is far from
    AD."""
    g_ad = _gradient("ad", weights)
    ref = np.abs(g_ad).max()
    real_init = adjoint.CellSlots.__init__

    def half_marked(self, bricks, used):  # the marks of the bricks of odd index lost
        used = np.array(used, dtype=bool)
        used.ravel()[1::2] = False
        real_init(self, bricks, used)

    monkeypatch.setattr(adjoint.CellSlots, "__init__", half_marked)
    assert np.abs(_gradient("compact", weights) - g_ad).max() > 1e-2 * ref
    monkeypatch.setattr(adjoint.CellSlots, "__init__", real_init)
    real = adjoint.corner_weights
    monkeypatch.setattr(adjoint, "corner_weights", lambda w: tuple(reversed(real(w))))
    assert np.abs(_gradient("compact", weights) - g_ad).max() > 1e-2 * ref


def test_bricks_of_empty_blocks_get_no_slot():
    """:func:`rcq.march.adjoint.block_bricks` on a 16^3 grid (2^3 skip blocks of 8 voxels, bricks of 4^3 cells shifted
    by 3 places: 6 a side): the cells of block 0 along an axis are x0 = -1 (the clamped border) to 7, c = x0 + 1 in
    [0, 8], places c + 3 in [3, 11]: bricks 0 to 2; block 1's x0 = 8 to 16 (16 = N: the border clamped), places 12 to
    20: bricks 3 to 5; so one non-empty block gives exactly its 3^3 bricks, none shared, and an empty grid none."""
    from rcq.volume.lookup import DataLookup
    from rcq.volume.packed import CellBricks

    bricks = CellBricks(DataLookup(np.zeros((16, 16, 16), np.float32)), 4, origin=3)
    assert bricks.nb == [6, 6, 6]
    for block, (bz, by, bx) in (((0, 0, 0), (0, 0, 0)), ((0, 0, 1), (0, 0, 1)), ((1, 0, 1), (1, 0, 1))):
        empty = np.ones((2, 2, 2), bool)
        empty[block] = False
        used = adjoint.block_bricks(bricks, empty, 8)
        want = np.zeros((6, 6, 6), bool)
        want[3 * bz:3 * bz + 3, 3 * by:3 * by + 3, 3 * bx:3 * bx + 3] = True
        assert np.array_equal(used, want), np.argwhere(used)
    assert not adjoint.block_bricks(bricks, np.ones((2, 2, 2), bool), 8).any()


def test_bricks_that_cannot_have_an_opacity_get_no_slot():
    """:func:`rcq.march.adjoint.opaque_bricks` on hard values: a 12^3 grid of zeros (the TF's opacity 0 there) with one
    voxel at the TF's first point of nonzero opacity beyond (0.45) counts exactly the bricks of the cells with that
    voxel as a corner: along each axis the cells x0 = i - 1 and i (c = i, i + 1; with the grid's shift by 3, places
    i + 3 and i + 4): for i = 4 bricks 1 and 2 along every axis (2^3 bricks), for i = 0 bricks 0 and 1 (c = 0 is the
    cell x0 = -1, the clamped border: it reads voxel 0 too). A voxel at 0.3 (the TF's opacity 0 there, rising after
    it) counts through the float32 widening: 0.3 + 5e-7 * 0.3 lies past the point. An all-zero grid: none."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume.lookup import DataLookup
    from rcq.volume.packed import CellBricks

    tf = LinearTF(np.array([[0, 0.1, 0.2, 0.9, 0], [0.3, 0.3, 0.8, 0.5, 0], [0.45, 0.5, 0.6, 0.4, 0.5],
                            [1, 0.95, 0.9, 0.2, 0.9]]))
    for i, v, expect in ((4, 0.45, (1, 2)), (0, 0.45, (0, 1)), (4, 0.3, (1, 2))):
        data = np.zeros((12, 12, 12), np.float32)
        data[i, i, i] = v
        bricks = CellBricks(DataLookup(data), 4, origin=3)
        used = adjoint.opaque_bricks(bricks, data, tf)
        want = np.zeros_like(used)
        want[np.ix_(expect, expect, expect)] = True
        assert np.array_equal(used, want), np.argwhere(used)
    data = np.zeros((12, 12, 12), np.float32)
    assert not adjoint.opaque_bricks(CellBricks(DataLookup(data), 4, origin=3), data, tf).any()


def test_a_grids_first_gradient_goes_through_ad_and_its_second_is_compact(weights, monkeypatch):
    """A user's repeated gradients of one grid (as the benchmarks time them): the first goes through AD (no marks, no
    slots: a fit that sets new data every step pays nothing for the compact array), the second takes the compacted
    array with the bricks that cannot have an opacity left out (fewer slots than with the skip blocks' bricks alone,
    ``compact_opaque`` off, the third), all within the suite's bound of the first (1e-6 of the largest entry); new
    data: AD again, then compact. (The render marks every sample's brick here, ``MARK_OPACITY`` off: review193's marks
    of the samples with an opacity leave no brick that ``opaque_bricks`` could drop, tests/test_review193.py.)"""
    import rcq.march.march as march

    monkeypatch.setattr(march, "MARK_OPACITY", False)
    scene = _scene()
    R = scene.integrator().renderer
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    seen = []
    real = Replay.by_cells
    monkeypatch.setattr(Replay, "by_cells", lambda self, *a, **k: seen.append(k.get("slots")) or real(self, *a, **k))
    out, counts = [], []
    for step in range(5):
        R.compact_opaque = step != 2
        if step == 3:  # new data, as a fit's step sets it
            params[DATA] = mi.TensorXf(np.array(params[DATA]) * np.float32(1.001))
            dr.enable_grad(params[DATA])
            params.update()
        seen.clear()
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
        compact = bool(seen and seen[-1] is not None)
        assert compact == (step not in (0, 3)), (step, seen)
        counts.append(seen[-1].count if compact else None)
    assert 0 < counts[1] < counts[2] and counts[4] == counts[1]
    for a, b in ((0, 1), (0, 2), (3, 4)):
        ref = np.abs(out[a]).max()
        assert ref > 1e-4 and np.abs(out[b] - out[a]).max() <= 1e-6 * ref
