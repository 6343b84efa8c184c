r"""review330 (issue 17, goal 3): physical mode's replay takes v = 0 without its eight gathers in all-zero blocks.

What a user did: differentiated the MNI scan's image in physical mode (``tf=none``) with respect to its grid's data.
Since review289 its replay marches the scan's zero blocks (the derivative at 0 is from above), and review305 measured
the eight gathers of a sample as ~40 % of the replay's kernel. Now (:data:`rcq.march.adjoint.ZERO_BLOCKS_NO_GATHER`)
the replay gathers one flag a sample, of its block of 8^3 cells (:func:`rcq.march.adjoint.zero_cell_blocks`: 1 where
every voxel any of the block's cells reads is exactly 0, their support one voxel past the block), and there takes
v = +0 without the cell's gathers (:class:`rcq.march.adjoint.ZeroBlockCells`); the corner weights and the flush stay.

Why bit for bit: the trilinear lerps of eight zeros give +0 whatever their signs (fma(t, b - a, a) with a, b in
{+0, -0} and t in [0, 1): b - a is -0 only for b = -0, a = +0, and then the sum is -0 + +0 = +0 or t (b - a) = +0),
so every sample's value, tau, compositing step and share are the same bits, in the same order: on one thread the
gradient is the switch off's bit for bit.

The gradient reads a sample's value only through [v >= 0] (physical mode: dL/dv = -dT T_N s l [v >= 0]) and its
compositing (early termination, off in these scenes), so a flag that wrongly marks a block whose cells read a
positive voxel changes no share there; a negative one does (review289's grid, its negative corner). The value itself
is checked directly: :meth:`ZeroBlockCells.cell` against the lookup's own ``cell`` at random points (rng fixture),
bit for bit, and the planted fault (each block's window one voxel short, ``reach=0``: the cells of its last row read
a corner the flag never saw) gives wrong values there and a wrong gradient on review289's grid.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint
from rcq.march.adjoint import Replay, ZeroBlockCells, zero_cell_blocks
from rcq.volume.lookup import DataLookup
from rcq.volume.packed import CellBricks
from tests import test_review289 as r289
from tests import test_review305 as r305
from tests.conftest import grid_scene

pytestmark = pytest.mark.filterwarnings("ignore:the sigma_t grid holds negative values")


def _twin_flags(d: np.ndarray, k: int = 8) -> np.ndarray:
    """The flags by their definition, cell by cell (shares no code with :func:`zero_cell_blocks`): along an axis of N
    voxels a cell's lower corner x0 is in [-1, N], its block (x0 + 1) // k; a block is flagged where every corner
    (x0 and x0 + 1, clamped to [0, N - 1]) of every one of its cells holds exactly 0."""
    Z, Y, X = d.shape
    reads = []
    for n in (Z, Y, X):
        per = {}
        for x0 in range(-1, n + 1):
            per.setdefault((x0 + 1) // k, set()).update({min(max(x0, 0), n - 1), min(max(x0 + 1, 0), n - 1)})
        reads.append([sorted(per[b]) for b in range(len(per))])
    out = np.zeros([len(r) for r in reads], np.uint32)
    for bz, zs in enumerate(reads[0]):
        for by, ys in enumerate(reads[1]):
            for bx, xs in enumerate(reads[2]):
                out[bz, by, bx] = np.all(d[np.ix_(zs, ys, xs)] == 0.0)
    return out


def _padded(d):
    lookup = DataLookup(d)
    X, Y, Z = lookup.res
    return lookup, np.asarray(lookup.array, np.float32).reshape(Z + 6, Y + 6, X + 6)


def _moved():
    """review289's grid with its negative corner from voxel 9 on (not 7): all-zero cell blocks beside the data and
    beside the negative corner (review289's own corner reaches every cell block's support: none is flagged there)."""
    d = r289._data()
    d[7:, 7:, 7:] = 0.0
    d[9:, 9:, 9:] = -1.0
    return d


def _grids():
    """review305's sparse 32^3 (zeros, exact zeros among the data), its odd cut, review289's 16^3 (a negative corner
    on voxels 7 to 15 beside data: no cell block flagged, but the planted fault's), :func:`_moved`, and a 17 x 9 x 23
    grid (ragged last blocks) of zeros with -0 planes and a few data voxels on the blocks' edges."""
    g = np.zeros((17, 9, 23), np.float32)
    g[:, 4, :] = -0.0
    g[7, 3, 15] = 0.5  # on the edge of cell blocks 0/1 in z (voxel 7) and 1/2 in x (voxel 15)
    g[16, 8, 22] = -2.0  # the last voxel: read by the last cells' clamped corners
    g[8, 0, 0] = 1.0
    return [("sparse", r305._sparse()), ("sparse odd", r305._odd()), ("review289", r289._data()),
            ("moved corner", _moved()), ("ragged", g)]


@pytest.mark.parametrize("name, d", _grids(), ids=[g[0] for g in _grids()])
def test_the_flags_are_their_definition(name, d):
    """:func:`zero_cell_blocks` of the padded rows is the cell-by-cell twin's, with some blocks flagged and some not;
    the planted fault (``reach=0``) flags more on grids with data on a block's far edge (a generous flag)."""
    _, padded = _padded(d)
    flags = zero_cell_blocks(padded, d.shape[::-1])
    twin = _twin_flags(d)
    assert flags.shape == twin.shape and np.array_equal(flags, twin)
    assert (flags.sum() == 0) if name == "review289" else (0 < flags.sum() < flags.size)
    if name in ("review289", "ragged", "sparse"):
        assert zero_cell_blocks(padded, d.shape[::-1], reach=0).sum() > flags.sum()


def _points(rng, d, n=8000):
    """Random unit-cube points, half of them at a cell block's lower or upper cell row along a random axis (where a
    flag's support matters), a few beyond the box (clamped) and NaN (a missed ray's)."""
    Z, Y, X = d.shape
    p = rng.uniform(-0.1, 1.1, (n, 3))  # (x, y, z)
    m = n // 2
    axis = rng.integers(0, 3, m)
    N = np.array((X, Y, Z))[axis]
    b = rng.integers(0, (N + 1) // 8 + 1)  # (per point: its axis's blocks)
    x0 = b * 8 - 1 + rng.choice([0, 7], m)  # the block's first or last cell
    p[np.arange(m), axis] = (x0 + rng.uniform(0, 1, m) + 0.5) / N
    p[:10] = np.nan
    return mi.Point3f(*[mi.Float(p[:, i].astype(np.float32)) for i in range(3)])


@pytest.mark.parametrize("name, d", _grids(), ids=[g[0] for g in _grids()])
@pytest.mark.parametrize("bricks", [False, True], ids=["rows", "bricks"])
@pytest.mark.parametrize("branch", [True, False], ids=["branch", "masked"])
def test_the_cells_value_is_the_lookups_bit_for_bit(rng, monkeypatch, name, d, bricks, branch):
    """At random points (many on the blocks' edge rows, some outside the box, some NaN) :class:`ZeroBlockCells`
    gives the inner lookup's (rows, or their :class:`CellBricks`) value, base and weights bit for bit, with the gathers
    in a branch and masked; some points are in flagged blocks. The planted fault (the flags of ``reach=0``) gives
    another value at some point of review289's and the ragged grid (their data on a block's far edge)."""
    monkeypatch.setattr(adjoint, "ZERO_BLOCKS_BRANCH", branch)
    rows, padded = _padded(d)
    inner = CellBricks(rows, 4) if bricks else rows
    p = _points(rng, d)
    v0, b0, w0 = inner.cell(p)
    cells = ZeroBlockCells(inner, rows, zero_cell_blocks(padded, rows.res))
    v1, b1, w1 = cells.cell(p)
    assert np.count_nonzero(np.asarray(cells.zero(p))) > (-1 if name == "review289" else 400)
    assert np.array_equal(np.asarray(v1).view(np.uint32), np.asarray(v0).view(np.uint32))
    assert np.array_equal(np.asarray(b1), np.asarray(b0))
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(w1, w0, strict=True))
    assert np.count_nonzero(np.asarray(v0)) > 20
    if name in ("review289", "ragged"):
        bad = ZeroBlockCells(inner, rows, zero_cell_blocks(padded, rows.res, reach=0))
        assert np.any(np.asarray(bad.cell(p)[0]) != np.asarray(v0))


@pytest.fixture
def record(monkeypatch):
    """Each replay by cells' :class:`ZeroBlockCells` (or None), in order."""
    seen = []
    real = Replay.by_cells

    def by_cells(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        seen.append(self.zero_cells)
        return out

    monkeypatch.setattr(Replay, "by_cells", by_cells)
    return seen


def _ops():
    return sorted(k.get("operation_count", 0) for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT)


def _gradient_and_ops(scene, weights, on, spp):
    adjoint.ZERO_BLOCKS_NO_GATHER = on
    dr.kernel_history()
    g = r305._gradient(scene, weights, adjoint.PHYSICAL_PACKED, spp=spp)
    return g, _ops()


def _moved_scene():
    return mi.load_dict(grid_scene(_moved(), integrator={"type": "raycast", "termination": 0.0,
                                                         "samples_per_voxel": 4.0},
                                   res=(16, 16), env=[1.0, 1.0, 1.0], scale=2.0))


CASES = [*r305.CASES, ("moved corner", _moved_scene, (16, 16, 3), 4, _moved())]


# flush: the packet in pairs (review305's over_budget), the scalar flush
@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("flush", ["pairs", "scalar"])
def test_the_gradient_is_the_switch_offs_bit_for_bit(one_thread, record, monkeypatch, case, flush):
    """On review305's MNI-like sparse 32^3 grid, its odd cut, review289's grid (zeros beside data, a negative corner
    that reaches every cell block's support: none flagged) and :func:`_moved` (flagged blocks beside the data and the
    negative corner), with the packet in pairs and the scalar flush: the gradient with the switch on is the switch
    off's bit for bit (one thread), the switch took effect where blocks are flagged (another replay kernel) and the
    zero voxels keep their derivative from above. The can-fail: the planted fault (flags of ``reach=0``) on
    review289's grid gives another gradient (a sample whose negative corner the flag never saw takes v = 0, and a
    share where it had none)."""
    name, make, shape, spp, data = case
    monkeypatch.setattr(adjoint, "PACKED_BUDGET", 0)
    monkeypatch.setattr(adjoint, "PHYSICAL_PACKED_SAMPLES_PER_FLOAT", 0.0)
    monkeypatch.setattr(adjoint, "PHYSICAL_PAIRS_BELOW", float("inf"))
    monkeypatch.setattr(adjoint, "PHYSICAL_PACKED", flush == "pairs")
    monkeypatch.setattr(adjoint, "ZERO_BLOCKS_NO_GATHER", True)
    scene = make()
    weights = np.random.default_rng(5).uniform(0.5, 1.5, shape)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        _gradient_and_ops(scene, weights, False, spp)  # (warms the kernels the first gradient alone launches)
        g_off, ops_off = _gradient_and_ops(scene, weights, False, spp)
        assert record[-1] is None
        g_on, ops_on = _gradient_and_ops(scene, weights, True, spp)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    if name == "review289":  # (no block flagged: the replay of before)
        assert record[-1] is None and ops_on == ops_off
    else:
        assert record[-1] is not None and record[-1].zero_blocks > 0 and ops_on != ops_off
    assert np.count_nonzero(g_off[data.ravel() == 0.0]) > 100
    assert np.array_equal(g_on.view(np.uint64), g_off.view(np.uint64))
    if name == "review289":
        real = adjoint.zero_cell_blocks
        monkeypatch.setattr(adjoint, "zero_cell_blocks", lambda padded, res: real(padded, res, reach=0))
        g_bad, _ = _gradient_and_ops(scene, weights, True, spp)
        assert not np.array_equal(g_bad, g_off)
        assert np.abs(g_bad - g_off).max() > 1e-3 * np.abs(g_off).max()


def test_tf_mode_single_scattering_and_the_forward_keep_their_kernels(one_thread, record):
    """The switch on and off: TF mode's data gradient by cells (colour), a single-scattering data gradient (the split
    replay and the walk of the depths; test_review143's scene under a sun) and a forward render give the same
    results bit for bit and the same kernels (their operation counts), and no replay of theirs is given flags."""
    from tests import test_review143 as t143
    from tests.test_review150 import _scene as r150_scene

    tf_scene = r150_scene("sphere", tf=True)
    R = tf_scene.integrator().renderer
    R.by_cells, R.tf_by_cells = True, True
    ss_scene = t143._scene(0.6, "directional", "cube", True)
    weights = np.random.default_rng(9).uniform(0.2, 1.0, (16, 16, 3))

    def tf_grad():
        key = "medium_shape.interior_medium.sigma_t.data"
        p = mi.traverse(tf_scene)
        dr.enable_grad(p[key])
        p.update()
        img = mi.render(tf_scene, p, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights.astype(np.float32)), axis=None))
        g = np.array(dr.grad(p[key]))
        dr.disable_grad(p[key])
        p.update()
        return g

    def ss_grad():
        p = mi.traverse(ss_scene)
        return np.array(t143._reverse(ss_scene, p, t143.SIGMA, "directional"))

    def forward():
        return np.array(mi.render(r305._sparse_scene(res=8), seed=0))

    saved = adjoint.ZERO_BLOCKS_NO_GATHER
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for fn in (tf_grad, ss_grad, forward):
            out, ops = [], []
            # (the first two warm the caches and TF mode's slots, whose allocation grows over its first gradients,
            # review160's ROUND_SLOTS: its sums' order with it; the last four compared)
            for on in (False, False, False, True, False, True):
                adjoint.ZERO_BLOCKS_NO_GATHER = on
                dr.kernel_history()
                out.append(fn())
                ops.append(_ops())
            assert all(np.array_equal(out[2], o) for o in out[3:]), fn.__name__
            assert all(ops[2] == o for o in ops[3:]) and max(ops[2]) > 200, fn.__name__
            assert np.count_nonzero(out[-1]) > 10, fn.__name__
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        adjoint.ZERO_BLOCKS_NO_GATHER = saved
    assert record and all(z is None for z in record)


def test_a_grid_with_few_zero_blocks_keeps_the_replay_of_before(one_thread, record, monkeypatch):
    """Where no more than ``ZERO_BLOCKS_MIN_SHARE`` of the blocks is flagged the replay takes no flags: on
    :func:`_moved` (0.56 of its blocks flagged) with the share set to 0.6 the switch on gives no
    :class:`ZeroBlockCells` and the switch off's kernels; at 0.5 it takes them (another kernel)."""
    monkeypatch.setattr(adjoint, "ZERO_BLOCKS_NO_GATHER", True)  # (restored after: _gradient_and_ops sets it)
    scene = _moved_scene()
    weights = np.random.default_rng(5).uniform(0.5, 1.5, (16, 16, 3))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        _gradient_and_ops(scene, weights, False, 4)
        g_off, ops_off = _gradient_and_ops(scene, weights, False, 4)
        monkeypatch.setattr(adjoint, "ZERO_BLOCKS_MIN_SHARE", 0.6)
        g_few, ops_few = _gradient_and_ops(scene, weights, True, 4)
        assert record[-1] is None
        monkeypatch.setattr(adjoint, "ZERO_BLOCKS_MIN_SHARE", 0.5)
        g_on, ops_on = _gradient_and_ops(scene, weights, True, 4)
        assert record[-1] is not None
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert ops_few == ops_off and ops_on != ops_off
    assert np.array_equal(g_few, g_off) and np.array_equal(g_on, g_off)
