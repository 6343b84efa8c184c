r"""review305 (issue 17, goal 3): a physical-mode data gradient of a sparse scan takes the packet flush.

What a user did: differentiated the MNI scan's image in physical mode (``tf=none``, 256^2) with respect to its grid's
data (``mi.render(scene, params)``, ``dr.backward``; ``benchmarks/review305_grad.py``). What went wrong: since review289
a datum of exactly 0 has its derivative from above, so the replay marches the scan's blocks of zeros (78 % of its
voxels), where a ray changes cells at about every sample; the grid's packed corner array (9.46 M padded voxels, 8
floats each, a copy per thread: 605 MB on 2 threads) is over ``PACKED_BUDGET`` (64 MiB), so each change flushed eight
scalar scatter-adds (atomics): the replay's kernel took 2.1 to 2.9 s of a 2.8 to 3.6 s gradient, the forward 0.09 to
0.15 s (load 14-19; review289 measured 32 forward renders). Now (:data:`rcq.march.adjoint.PHYSICAL_PACKED`) physical
absorption's replay takes the packet flush where its array fits ``PHYSICAL_PACKED_BUDGET`` (1 GiB) and pays by its
own measure, written in pairs of the padded grid's voxels (:data:`rcq.march.adjoint.PHYSICAL_PAIRS`: four packets of
two a sample, 2 floats a voxel, 152 MB; 8 floats a cell took 605 MB), summed straight into the scene's tensor
(:data:`rcq.march.adjoint.PHYSICAL_FOLDED`: no padded gradient, no scatter-add of its 9.46 M elements): BENCHMARKS.md
"review305" for the figures.

The terms added per corner are the same; the order differs (one packet per sample, summed per voxel afterwards,
against a run of samples in one cell summed in registers and scatter-added), so the gradients differ by rounding.
The bound is test_review150's, derived: any summation tree of n terms t_j is within :math:`\gamma_{n-1} \sum |t_j|`
of the exact sum (:math:`\gamma_m = m u / (1 - m u)`, u = 2^-24; Higham sec. 4.2); both gradients are such trees over
the same products (each rounded once, or fused: one level more), through the corner sums and the padding's fold, so
per voxel :math:`|g_{on} - g_{off}| \le 2\gamma_{n+2} A`, A the sum of the terms' magnitudes and n their number, both
read from the packet replay made to write :math:`|t|` and 1 in place of t (``Replay.term_magnitude``). The test grids
are small, so ``PACKED_BUDGET`` is set to 0 to put them where the MNI scan is (over it), and their few rays would not
pay for the packed array (``PHYSICAL_PACKED_SAMPLES_PER_FLOAT`` set to 0; pairs wherever ``PHYSICAL_PAIRS``:
``PHYSICAL_PAIRS_BELOW`` infinite); the decisions themselves are checked at the MNI scan's and the demo's sizes.
The twin of a wrong flush (corner weights mirrored) exceeds the bound.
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

pytestmark = pytest.mark.filterwarnings("ignore:the sigma_t grid holds negative values")

KEY = "cube.interior_medium.sigma_t.data"
U = 2.0**-24


@pytest.fixture
def over_budget(monkeypatch):
    """The grid's packed array over ``PACKED_BUDGET`` (as the MNI scan's 605 MB against 64 MiB), and a record of
    each replay by cells: whether it took the packet flush."""
    monkeypatch.setattr(adjoint, "PACKED_BUDGET", 0)
    monkeypatch.setattr(adjoint, "PHYSICAL_PACKED_SAMPLES_PER_FLOAT", 0.0)  # (a few rays: it would not pay)
    monkeypatch.setattr(adjoint, "PHYSICAL_PAIRS_BELOW", float("inf"))  # (pairs wherever PHYSICAL_PAIRS)
    taken = []
    real = Replay.by_cells

    def by_cells(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        taken.append(self._packed is not None)
        return out

    monkeypatch.setattr(Replay, "by_cells", by_cells)
    saved = adjoint.PHYSICAL_PACKED
    yield taken
    adjoint.PHYSICAL_PACKED = saved
    Replay.term_magnitude = None


def _sparse():
    """An MNI-like sparse 32^3 grid (4^3 skip blocks of 8^3): a head of values in [0.1, 1.5] in an ellipsoid, with
    exact zeros (15 %) and ones (10 %) among them, zeros around it (about 70 % of the voxels exactly 0, whole zero
    blocks at the corners)."""
    rng = np.random.default_rng(11)
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, 32),) * 3, indexing="ij")
    inside = (x / 0.7) ** 2 + (y / 0.6) ** 2 + (z / 0.5) ** 2 < 1.0
    d = np.where(inside, rng.uniform(0.1, 1.5, inside.shape), 0.0).astype(np.float32)
    d[inside & (rng.uniform(size=d.shape) < 0.15)] = 0.0
    d[inside & (rng.uniform(size=d.shape) < 0.10)] = 1.0
    return d


def _odd():
    """:func:`_sparse` cut to 29 x 30 x 31 (Z, Y, X): the padded rows of odd length (PHYSICAL_PAIRS' even-row layout
    one voxel longer than the grid's rows)."""
    return _sparse()[:29, :30, :31].copy()


def _sparse_scene(res=24, data=None):
    sensor = {"type": "perspective", "fov": 45,
              "to_world": mi.ScalarTransform4f().look_at(origin=[1.2, 0.9, 3.2], target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    data = _sparse() if data is None else data
    return mi.load_dict(grid_scene(data, integrator={"type": "raycast", "termination": 0.0}, sensor=sensor,
                                   env=[1.0, 0.8, 0.6], scale=3.0))


def _gradient(scene, weights, on: bool, magnitude=None, spp=1):
    """d/d data of sum(weights * image), PHYSICAL_PACKED ``on`` or off; ``magnitude``: the replay's term magnitudes
    or counts in place of its terms (the packet's only)."""
    adjoint.PHYSICAL_PACKED = on
    Replay.term_magnitude = magnitude
    try:
        p = mi.traverse(scene)
        dr.enable_grad(p[KEY])
        p.update()
        img = mi.render(scene, p, seed=0, spp=spp)
        dr.backward(dr.sum(img * mi.TensorXf(weights.astype(np.float32)), axis=None))
        g = np.array(dr.grad(p[KEY]), np.float64).ravel()
        dr.disable_grad(p[KEY])
        p.update()
    finally:
        Replay.term_magnitude = None
    return g


def _bound(scene, weights, spp=1):
    """Per voxel :math:`2\\gamma_{n+2} A` (the module's docstring), A and n from the packet replay."""
    A = _gradient(scene, weights, True, "abs", spp)
    n = _gradient(scene, weights, True, "count", spp)
    m = n + 2.0
    assert np.all(m * U < 0.01)
    return 2.0 * (m * U / (1.0 - m * U)) * A * (1.0 + 1e-6), A, n


CASES = [("sparse", _sparse_scene, (24, 24, 3), 1, _sparse()),
         ("sparse odd rows", lambda: _sparse_scene(data=_odd()), (24, 24, 3), 1, _odd()),
         ("review289", r289._scene, (16, 16, 3), 4, r289._data())]


# slow tier (session 35): [sparse]; the default run keeps the sparse grid's packet against the scalar flush, its rows
# cut to odd ones in [sparse odd rows] (and its two switches in [odd rows, 8 floats a cell], [odd rows, not folded])
@pytest.mark.parametrize("name, make, shape, spp, data, pairs, folded",
                         [pytest.param(*CASES[0], True, True, marks=pytest.mark.slow)]
                         + [(*c, True, True) for c in CASES[1:]] + [(*CASES[1], False, True), (*CASES[1], True, False)],
                         ids=[c[0] for c in CASES] + ["odd rows, 8 floats a cell", "odd rows, not folded"])
def test_the_packet_is_the_scalar_flush_within_its_rounding_bound(over_budget, monkeypatch, name, make, shape, spp,
                                                                   data, pairs, folded):
    """On the MNI-like sparse grid (its padded rows even, and cut to odd ones), and on test_review289's grid (zeros
    beside data, all-zero cells, an all-zero block, a negative corner), the packet in pairs folded into the tensor
    (and once of 8 floats a cell, PHYSICAL_PAIRS off, once not folded, PHYSICAL_FOLDED off): the gradient with the
    switch on took the packet flush, the switch off the scalar one (the code before), and they agree voxel by voxel
    within the derived bound; the bound is under 1e-4 of the largest entry (measured: the sparse grid's 2.5e-6,
    review289's 6.1e-5; the differences 1.4e-7 and 4.3e-7 of that entry), the zero voxels have a gradient
    (review289's derivative from above) in both, and the voxels whose every cell is negative none."""
    monkeypatch.setattr(adjoint, "PHYSICAL_PAIRS", pairs)
    monkeypatch.setattr(adjoint, "PHYSICAL_FOLDED", folded)
    scene = make()
    weights = np.random.default_rng(5).uniform(0.5, 1.5, shape)
    g_off = _gradient(scene, weights, False, spp=spp)
    assert over_budget[-1] is False
    g_on = _gradient(scene, weights, True, spp=spp)
    assert over_budget[-1] is True
    bound, A, n = _bound(scene, weights, spp)
    ref = np.abs(g_off).max()
    assert ref > 1e-4 and np.count_nonzero(g_off) > 200
    zero = data.ravel() == 0.0
    assert np.count_nonzero(g_off[zero]) > 100 and np.count_nonzero(g_on[zero]) == np.count_nonzero(g_off[zero])
    assert np.all(np.abs(g_on - g_off) <= bound), np.max(np.abs(g_on - g_off) - bound)
    # (tight enough to mean something: review289's grid at f = 4 and 4 spp sums up to ~500 terms a voxel, so 2 gamma_n
    # is ~6e-5 there; every term of one sign in physical mode, A ~ |g|)
    assert bound.max() < 1e-4 * ref
    assert np.all(A >= np.abs(g_on) * (1 - 1e-6)) and n.max() > 8
    print(name, "max |on - off| / max |g|", np.abs(g_on - g_off).max() / ref, "bound", bound.max() / ref)
    if name == "review289":
        assert np.all(g_on.reshape(16, 16, 16)[8:, 8:, 8:] == 0.0)


def test_a_packet_into_the_wrong_corners_exceeds_the_bound(over_budget, monkeypatch):
    """The can-fail of the test above: the packet's corner weights written to the mirrored corners (corner k's to
    corner 7 - k) give a gradient outside the bound (the scalar flush keeps its own weights: it is read first)."""
    scene = _sparse_scene()
    weights = np.random.default_rng(5).uniform(0.5, 1.5, (24, 24, 3))
    g_off = _gradient(scene, weights, False)
    bound, _, _ = _bound(scene, weights)
    real = adjoint.corner_weights
    monkeypatch.setattr(adjoint, "corner_weights", lambda w: tuple(reversed(real(w))))
    g_bad = _gradient(scene, weights, True)
    assert over_budget[-1] is True
    assert np.any(np.abs(g_bad - g_off) > bound)
    assert np.abs(g_bad - g_off).max() > 1e-3 * np.abs(g_off).max()


def test_the_zero_voxels_keep_the_derivative_from_above_with_the_packet(over_budget):
    """review289's check against the render's own Richardson-extrapolated difference from above, at the voxels of
    datum 0 beside the data, in all-zero cells and deep in an all-zero block (and one positive voxel), with the
    packet flush taken: within 1e-3 relative (test_review289's derivation)."""
    d = r289._data()
    scene = r289._scene()
    adjoint.PHYSICAL_PACKED = True
    g = r289._gradient(scene)
    assert over_budget[-1] is True
    for vox, what in r289.VOXELS:
        fd = r289._from_above(scene, d, vox)
        assert abs(fd) > 1e-2, (what, fd)
        assert abs(g[vox] - fd) <= 1e-3 * abs(fd), (what, g[vox], fd)


def test_the_decision_at_the_mni_scans_and_the_demos_sizes(monkeypatch):
    """The MNI scan (9,460,815 padded voxels; the renderer's estimate of samples, rays x 1 sample a voxel x its
    longest side of 233 voxels: 1.53e7 at 256^2) on 2 threads: over PACKED_BUDGET (64 MiB) at every resolution; its
    8 floats a cell (605 MB) fit PHYSICAL_PACKED_BUDGET (1 GiB) but see 0.10 samples a float at 256^2, under
    PHYSICAL_PAIRS_BELOW (1/4): pairs (151 MB), 0.40 a float at 256^2, 0.10 at 128^2, 0.025 at 64^2 (under 1/20:
    the scalar flush). With PHYSICAL_PAIRS off, 8 floats at 256^2 only. The demo (128^3: 2,406,104 padded voxels,
    4 samples a voxel along 256: 6.7e7 at 256^2) sees 1.74 samples a float of 8: 8 floats a cell (154 MB). On 16
    threads the MNI's pairs take 1.2 GB: over the budget; with the switch off never."""
    monkeypatch.setattr(adjoint, "expand_copies", lambda: 2)
    n, demo = 9460815, 2406104

    def samples(res):
        return res * res * 233.0

    assert not any(adjoint.packed_pays(n, samples(r)) for r in (64, 128, 256))
    assert not adjoint.packed_pays(demo, 65536 * 4.0 * 256)
    monkeypatch.setattr(adjoint, "PHYSICAL_PACKED", True)
    monkeypatch.setattr(adjoint, "PHYSICAL_PAIRS", True)
    assert all(adjoint.physical_pairs(n, samples(r)) for r in (64, 128, 256))
    assert [adjoint.physical_packed_pays(n, samples(r)) for r in (64, 128, 256)] == [False, True, True]
    assert adjoint.physical_packed_pays(demo, 65536 * 4.0 * 256) and not adjoint.physical_pairs(demo, 65536 * 4.0 * 256)
    monkeypatch.setattr(adjoint, "PHYSICAL_PAIRS", False)
    assert not adjoint.physical_pairs(n, samples(256))
    assert [adjoint.physical_packed_pays(n, samples(r)) for r in (64, 128, 256)] == [False, False, True]
    monkeypatch.setattr(adjoint, "PHYSICAL_PAIRS", True)
    monkeypatch.setattr(adjoint, "expand_copies", lambda: 16)
    assert not adjoint.physical_packed_pays(n, samples(256))
    monkeypatch.setattr(adjoint, "expand_copies", lambda: 2)
    monkeypatch.setattr(adjoint, "PHYSICAL_PACKED", False)
    assert not adjoint.physical_packed_pays(n, samples(256))


def test_tf_mode_and_the_colour_keep_their_replay(over_budget, one_thread):
    """TF mode's data gradient by cells (colour: dC not None) does not take the physical packet: the same
    gradient bit for bit with the switch on and off (one thread: one summation order), the scalar flush both
    ways, and the same kernels (their operation counts)."""
    from tests.test_review150 import _scene as r150_scene

    scene = r150_scene("sphere", tf=True)
    R = scene.integrator().renderer
    R.by_cells, R.tf_by_cells = True, True
    weights = np.random.default_rng(9).uniform(0.2, 1.0, (16, 16, 3))
    key = "medium_shape.interior_medium.sigma_t.data"
    out, ops = [], []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for on in (False, True, False, True):  # (the first two warm the caches: the kernels compared are the last two)
            adjoint.PHYSICAL_PACKED = on
            p = mi.traverse(scene)
            dr.enable_grad(p[key])
            p.update()
            dr.kernel_history()
            img = mi.render(scene, p, seed=1)
            dr.backward(dr.sum(img * mi.TensorXf(weights.astype(np.float32)), axis=None))
            out.append(np.array(dr.grad(p[key]), np.float64))
            ops.append(sorted(k.get("operation_count", 0) for k in dr.kernel_history()
                              if k.get("type") == dr.KernelType.JIT))
            dr.disable_grad(p[key])
            p.update()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert over_budget and not any(over_budget)
    assert np.count_nonzero(out[0]) > 100
    assert np.array_equal(out[2], out[3]) and np.array_equal(out[0], out[1])
    assert ops[2] == ops[3] and max(ops[2]) > 200
