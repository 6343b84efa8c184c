r"""review332 (issue 17, goal 3): physical mode's replay reads no value on the lanes whose ray ran to its end.

What a user did: differentiated the absorb scene's and the demo's images in physical mode with respect to their
grids' data. review330 took v = 0 without gathers in all-zero blocks; these dense grids have none, and every sample
of their replays gathered its cell's eight corners.

In physical mode (no colour) a sample's share is :math:`-\delta T\,T_N\,s\,\ell\,[v \ge 0]\,w_k`
(:meth:`rcq.march.adjoint.Replay.by_cells`): the value enters only through :math:`[v \ge 0]` and through the
compositing state, whose only use in the replay is early termination. On a grid with no negative voxel (and no NaN)
every trilinear value is a sum of products of non-negative numbers, so :math:`[v \ge 0] = 1` at every sample. A lane
whose primal ray was not terminated (its final transmittance at least :math:`1 + 2^{-7}` times the termination) had,
at every sample, a transmittance above it (the replay's are the primal's own operations, and they only fall), so it
runs to the same last segment whether the replay reads v or takes v = +0 (T = 1 then). The shares and their order are
the same: on one thread the gradient is the switch off's bit for bit
(:data:`rcq.march.adjoint.FREE_LANES_NO_GATHER`).

Can-fail (each checked here): the lanes taken free regardless of termination (a terminated ray then runs past its
cut and takes shares behind it), and the grid's sign not checked (review289's negative corner: its samples' [v >= 0] is
0, and v = +0 gives 1).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint
from rcq.march.adjoint import Replay
from tests import test_review289 as r289
from tests.conftest import grid_scene

pytestmark = pytest.mark.filterwarnings("ignore:raycast. a gradient with termination",
                                        "ignore:the sigma_t grid holds negative values")

KEY = "cube.interior_medium.sigma_t.data"


def _dense():
    """12^3, dense and non-negative: a ramp along x (rays on the dense side are cut by the termination, the others
    run to their end) with exact 0s and 1s among the values, and a zero plane at the grid's far edge."""
    rng = np.random.default_rng(332)
    x = np.arange(12, dtype=np.float64) / 11.0
    d = 1.6 * x[None, None, :] + rng.uniform(0.0, 0.4, (12, 12, 12))
    d[rng.uniform(size=d.shape) < 0.1] = 0.0
    d[rng.uniform(size=d.shape) < 0.05] = 1.0
    d[:, :, -1] = 0.0
    return d.astype(np.float32)


def _scene(data, termination):
    return mi.load_dict(grid_scene(data, integrator={"type": "raycast", "termination": termination,
                                                     "samples_per_voxel": 2.0},
                                   res=(16, 16), env=[1.0, 1.0, 1.0], scale=1.7))


@pytest.fixture
def free(monkeypatch):
    """The share of each replay by cells' free lanes (None where it took none), in order."""
    seen = []
    real = Replay._free_lanes

    def counted(self, padded, compositor):
        out = real(self, padded, compositor)
        seen.append(None if out is None else dr.count(out)[0] / dr.width(out))
        return out

    monkeypatch.setattr(Replay, "_free_lanes", counted)
    return seen


def _gradient(scene, on):
    adjoint.FREE_LANES_NO_GATHER = on
    p = mi.traverse(scene)
    dr.enable_grad(p[KEY])
    p.update()
    img = mi.render(scene, p, seed=0)
    w = np.random.default_rng(7).uniform(0.5, 1.5, (16, 16, 3)).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    g = np.array(dr.grad(p[KEY]), np.float64).ravel()
    dr.disable_grad(p[KEY])
    p.update()
    return g


def _ops():
    return sorted(k.get("operation_count", 0) for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT)


@pytest.mark.parametrize("termination", [0.05, 0.0])
def test_the_gradient_is_the_switch_offs_bit_for_bit(one_thread, free, monkeypatch, termination):
    """The dense non-negative grid, terminated at 0.05 (some of the rays cut, most not) and uncut: the gradient with
    free lanes is the switch off's bit for bit on one thread, in another replay kernel, and the zero voxels keep
    their derivative from above. The planted fault, every lane free even where its ray was cut, gives another
    gradient at 0.05 (the cut rays' shares behind their cut)."""
    monkeypatch.setattr(adjoint, "ZERO_BLOCKS_NO_GATHER", True)
    monkeypatch.setattr(adjoint, "FREE_LANES_NO_GATHER", True)  # (restored after: _gradient sets it)
    data = _dense()
    scene = _scene(data, termination)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        _gradient(scene, False)  # (warms the kernels the first gradient alone launches)
        dr.kernel_history()
        g_off = _gradient(scene, False)
        ops_off = _ops()
        g_on = _gradient(scene, True)
        ops_on = _ops()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    share = free[-1]
    if termination:
        assert share is not None and 0.3 < share < 0.95, share  # (0.52: cut rays gather, the others not)
    else:
        assert share == 1.0
    assert ops_on != ops_off
    assert np.count_nonzero(g_off[data.ravel() == 0.0]) > 50
    assert np.array_equal(g_on.view(np.uint64), g_off.view(np.uint64))
    if termination:
        def every_lane(self, padded, compositor):
            return dr.full(mi.Bool, True, dr.width(self.T))

        monkeypatch.setattr(Replay, "_free_lanes", every_lane)
        g_bad = _gradient(scene, True)
        assert np.abs(g_bad - g_off).max() > 1e-2 * np.abs(g_off).max()


def test_a_negative_voxel_keeps_every_lanes_gathers(one_thread, free, monkeypatch):
    """review289's grid (a negative corner beside data, no all-zero block, uncut): no lane is free, so the replay of
    before; the planted fault, its lanes free without the sign's check, gives another gradient (the negative corner's
    samples take [v >= 0] = 1 where they had 0)."""
    monkeypatch.setattr(adjoint, "ZERO_BLOCKS_NO_GATHER", True)
    monkeypatch.setattr(adjoint, "FREE_LANES_NO_GATHER", True)
    scene = r289._scene(res=16, f=2.0)
    g_off = _gradient(scene, False)
    g_on = _gradient(scene, True)
    assert free[-1] is None and np.array_equal(g_on.view(np.uint64), g_off.view(np.uint64))
    real = np.all
    monkeypatch.setattr(adjoint.np, "all", lambda a, *k, **kw: True if a.dtype == bool and a.ndim == 3 else real(a))
    g_bad = _gradient(scene, True)
    assert free[-1] == 1.0
    assert np.abs(g_bad - g_off).max() > 1e-3 * np.abs(g_off).max()
