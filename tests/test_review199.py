r"""review199 (issue 17, goal 3): the host's work per TF-mode data gradient, what does not change between frames kept.

A user differentiates a TF-mode image (post-classified by a linear TF, unshaded) with respect to the grid's data
(``mi.render(scene, params)`` then ``dr.backward``; ``benchmarks/grad_cost_scan.py``'s "mni post none: grid data"),
frame after frame.

1. :attr:`rcq.volume.grid.Grid.to_world` (and :attr:`~rcq.volume.grid.Grid.voxel_size`, :attr:`~rcq.volume.grid.
   Grid.voxel_length` through it) was an ``np.linalg.inv`` of ``to_local`` at each read: 12 a gradient, 4 a forward
   render on the MNI scan. Now computed once per grid, keyed by ``to_local``'s values (and the data's shape), so a
   ``to_local`` assigned or written in place is seen; new data through ``params.update()`` make a new grid
   (:func:`rcq.volume.grid._rebound`), and the gridvolume's ``to_world`` is not a traversed parameter.
2. :func:`rcq.march.adjoint.opaque_bricks` (a NumPy pass over the data per grid and TF: 0.1 to 0.4 s idle, 2.3 s
   under load 8 on the MNI scan) and the skip blocks' :func:`~rcq.march.adjoint.block_bricks` filtered the render's
   marks; since review193 the render marks only the samples of nonzero opacity (``MARK_OPACITY``), and a brick holding
   such a sample has a nonzero opacity over its cells' range (the filters' rule): on the MNI scan 8,930 marked bricks,
   none dropped by either. Now both are left out there (``VolumeRenderer.compact_opaque`` None); the slots and the
   gradient are the code before's bit for bit.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.march as march
import rcq.renderer as renderer_module
import rcq.volume.grid as grid_module
from rcq.march.adjoint import Replay
from rcq.volume.grid import Grid

T = mi.ScalarTransform4f
DATA = "medium_shape.interior_medium.sigma_t.data"
PTS = "0 0.1 0.2 0.9 0; 0.3 0.3 0.8 0.5 0; 0.45 0.5 0.6 0.4 0.5; 1 0.95 0.9 0.2 0.9"
G2W = T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8]).scale(1.6)


@pytest.fixture
def weights():
    return np.random.default_rng(7).uniform(0.2, 1.0, (32, 32, 3)).astype(np.float32)


def _data(n: int = 16, seed: int = 4) -> np.ndarray:
    """Values in [0, 1] with exact 0, 1 and the TF's points 0.3, 0.45 among them, a transparent corner below 0.3."""
    rng = np.random.default_rng(seed)
    data = rng.uniform(0.0, 1.0, (n, n, n)).astype(np.float32)
    for v in (0.0, 1.0, 0.3, 0.45):
        data[rng.uniform(size=data.shape) < 0.05] = v
    data[: n // 2, : n // 2, :] *= 0.25
    return data


def _scene(g2w=G2W, data=None):
    """A 16^3 grid (``data``, else :func:`_data`) in a turned box (``g2w``), TF mode, 32^2 at 1 spp."""
    data = _data() if data is None else data
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": PTS, "samples_per_voxel": 2.0},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": {"type": "cube", "bsdf": {"type": "null"}, "to_world": g2w,
                         "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0,
                                      "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                                  "accel": False, "to_world": g2w}}},
    })


def _gradients(scene, weights, n: int, seen=None, before_each=None):
    """``n`` successive data gradients of ``scene`` (float64, flat); ``before_each(step, params)`` runs before each;
    ``seen`` receives each replay by cells' slots (None: through AD)."""
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    out = []
    for step in range(n):
        if before_each is not None:
            before_each(step, params)
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
    return out


def _counting_inv(monkeypatch):
    calls = {"n": 0}
    real = np.linalg.inv

    def inv(m):
        calls["n"] += 1
        return real(m)

    monkeypatch.setattr(np.linalg, "inv", inv)
    return calls


def test_a_grids_placement_is_inverted_once_and_follows_to_local(monkeypatch):
    """A grid's ``to_world`` and ``voxel_length`` read again and again, as a render reads them (4 times a forward, 12 a
    gradient on the MNI scan): before, each read inverted ``to_local`` (``np.linalg.inv``: 12 inversions for 12
    reads here); now one. A ``to_local`` assigned anew or written in place gives the new inverse at the next read.
    Exact figures: to_world translate(1, 2, 3) scale(2, 4, 0.5) of an (X, Y, Z) = 4 x 2 x 8 grid has voxel edges
    2/4, 4/2, 0.5/8 = 0.5, 2, 0.0625 (length: the smallest, 0.0625); x's scale 0.5 instead: edge 0.125; then y's
    scale 1 written into to_local in place: edge 1/2. The arrays are read-only (a caller that wrote into them would
    change the kept values)."""
    to_world = np.array([[2.0, 0, 0, 1], [0, 4, 0, 2], [0, 0, 0.5, 3], [0, 0, 0, 1]])
    g = Grid(data=np.zeros((8, 2, 4), np.float32), to_local=np.linalg.inv(to_world))
    calls = _counting_inv(monkeypatch)
    for _ in range(6):
        assert np.allclose(g.to_world, to_world, rtol=0, atol=1e-15)
        assert g.voxel_length == 0.0625
    assert calls["n"] == 1, calls
    assert np.allclose(g.voxel_size, [2 / 4, 4 / 2, 0.5 / 8], rtol=1e-15, atol=0)
    with pytest.raises(ValueError):
        g.to_world[0, 0] = 5.0
    # assigned anew: x's scale 0.5 (edge 0.5 / 4 = 0.125)
    moved = to_world.copy()
    moved[0, 0] = 0.5
    g.to_local = np.linalg.inv(moved)
    calls["n"] = 0
    assert np.allclose(g.to_world, moved, rtol=0, atol=1e-15) and calls["n"] == 1
    assert np.allclose(g.voxel_size, [0.5 / 4, 4 / 2, 0.5 / 8], rtol=1e-15, atol=0)
    # written in place: y's scale 4 -> 1 (to_local's 1/4 -> 1, its translation -2/4 -> -2), edge 1/2
    g.to_local[1, 1] = 1.0
    g.to_local[1, 3] = -2.0
    assert np.allclose(g.voxel_size, [0.5 / 4, 1 / 2, 0.5 / 8], rtol=1e-15, atol=0)
    assert g.voxel_length == 0.0625


def test_a_gradient_inverts_no_placement_per_frame(weights, monkeypatch):
    """The user's data gradients frame after frame: before, each gradient inverted the grid's ``to_local`` 12 times
    (``Grid.to_world`` through ``voxel_length`` and its like; the MNI scan's figure, this scene's the same code), each
    forward render 4; now none after the grid's first frame."""
    scene = _scene()
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    for _ in range(3):  # (the grid's first gradient through AD, its second and third compact)
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
        dr.set_grad(params[DATA], 0.0)
    calls = _counting_inv(monkeypatch)
    img = mi.render(scene, params, seed=1)
    dr.backward(dr.sum(img * mi.TensorXf(weights), axis=None))
    dr.eval(dr.grad(params[DATA]))
    with dr.suspend_grad():
        dr.eval(mi.render(scene, seed=1))
    assert calls["n"] == 0, calls


def test_new_data_between_gradients_gives_the_new_scenes_gradient(one_thread, weights):
    """A user sets new data (``params.update()`` of the gridvolume's data, as a fit's step does) between data gradients:
    each gradient after it is, bit for bit, that of a scene loaded afresh with those data, its first through AD and its
    second compact alike (the new data make a new grid, :func:`rcq.volume.grid._rebound`, with the old placement and
    its own kept inverse). The new data's gradient differs from the old's by more than 1 % of its largest entry: the
    comparison can see a gradient of the old data. (The gridvolume's ``to_world`` is not in ``mi.traverse``: Mitsuba
    3.9.1's gridvolume exposes its data alone; a new placement is a new gridvolume, a new grid.)"""
    new_data = np.clip(_data() * np.float32(0.9) + np.float32(0.05), 0.0, 1.0).astype(np.float32)

    def change(step, params):
        if step == 2:
            params[DATA] = mi.TensorXf(new_data[..., None])
            dr.enable_grad(params[DATA])
            params.update()

    got = _gradients(_scene(), weights, 4, before_each=change)
    fresh = _gradients(_scene(data=new_data), weights, 2)
    scale = np.abs(fresh[0]).max()
    assert scale > 1e-4 and np.abs(got[1] - fresh[1]).max() > 0.01 * scale  # (the new data change the gradient)
    for a, b in ((got[2], fresh[0]), (got[3], fresh[1])):
        assert np.array_equal(a, b), np.abs(a - b).max() / scale


def test_the_marks_by_opacity_take_no_opaque_bricks_pass_and_the_same_slots(one_thread, weights, monkeypatch):
    """The user's data gradients with the TF's opacities changed between them (a TF edited, the data's gradient
    asked): before, each new TF cost an ``opaque_bricks`` pass over the data (3 calls for the 3 TFs here; 0.1 to 2.3 s
    a call on the MNI scan) and the skip blocks' filter (where they skip); now neither runs where the render marks by
    opacity (``MARK_OPACITY``), and the compacted array's slots (4 compact gradients) and the gradient are the code
    before's (``compact_opaque`` True) bit for bit. Can fail: a filter that dropped a marked brick would leave fewer
    slots and another gradient; the filters still run where the render marks every sample's brick (``MARK_OPACITY``
    off)."""
    calls = {"opaque": 0, "block": 0}
    real_opaque, real_block = renderer_module.opaque_bricks, renderer_module.block_bricks

    def opaque(*a):
        calls["opaque"] += 1
        return real_opaque(*a)

    def block(*a):
        calls["block"] += 1
        return real_block(*a)

    monkeypatch.setattr(renderer_module, "opaque_bricks", opaque)
    monkeypatch.setattr(renderer_module, "block_bricks", block)
    alphas = ([0.0, 0.0, 0.5, 0.9], [0.0, 0.0, 0.7, 0.9], [0.0, 0.1, 0.7, 0.9])

    def tf_change(step, params):
        if step >= 2:  # (the grid's first gradient through AD; from the second compact, a new TF each time)
            params["integrator.tf_points_alpha"] = mi.Float(alphas[(step - 2) % 3])
            params.update()

    def run(compact_opaque="default", mark_opacity=True):
        monkeypatch.setattr(march, "MARK_OPACITY", mark_opacity)
        scene = _scene()
        if compact_opaque != "default":
            scene.integrator().renderer.compact_opaque = compact_opaque
        seen = []
        real = Replay.by_cells
        monkeypatch.setattr(Replay, "by_cells", lambda self, *a, **k: seen.append(k.get("slots")) or real(self, *a,
                                                                                                             **k))
        for k in calls:
            calls[k] = 0
        out = _gradients(scene, weights, 5, before_each=tf_change)
        monkeypatch.setattr(Replay, "by_cells", real)
        return out, [s.count for s in seen if s is not None], dict(calls)

    new, slots_new, calls_new = run()  # (the renderer's default)
    old, slots_old, calls_old = run(True)
    assert calls_new == {"opaque": 0, "block": 0}, calls_new
    assert calls_old["opaque"] == 3, calls_old  # (a call per TF; this small grid's skip blocks skip nothing)
    assert len(slots_new) == 4 and slots_new == slots_old, (slots_new, slots_old)
    for a, b in zip(new[1:], old[1:], strict=True):
        assert np.abs(b).max() > 1e-4 and np.array_equal(a, b)
    _, _, calls_every = run(mark_opacity=False)  # (every sample's brick marked: the filters run)
    assert calls_every["opaque"] >= 3, calls_every


def test_keep_placement_off_inverts_at_each_read(monkeypatch):
    """``KEEP_PLACEMENT`` False is the code before (each read an inversion), for the benchmarks' A/B."""
    monkeypatch.setattr(grid_module, "KEEP_PLACEMENT", False)
    g = Grid(data=np.zeros((2, 2, 2), np.float32), to_local=np.eye(4))
    calls = _counting_inv(monkeypatch)
    for _ in range(3):
        assert g.voxel_length == 0.5
    assert calls["n"] == 3


def test_a_tf_edited_between_gradients_keeps_the_device_slots(one_thread, weights, monkeypatch):
    """The user edits the TF's opacities between data gradients (the original TF, then a small opacity 0.02 at every
    value below the TF's second point, then the original again): before, each edit's gradient read the render's marks
    back before its replay was traced (``CellSlots``: the host idle until the render's kernel is done); now the slots
    are formed on the device (``DeviceSlots``) with the capacity of the grid's last gradient (112: 96 slots and 16),
    and where the edit marked more bricks than that (the small opacity everywhere) the replay runs again with the marks
    read back. Each gradient is the code before's (``compact_opaque`` True) bit for bit. Can fail: a capacity too small
    whose overflow went unseen would drop the shares of the bricks past it (another gradient); the code before reads
    the marks back at each edit (its slots' kinds differ)."""
    alphas = {2: [0.02, 0.02, 0.5, 0.9], 4: [0.0, 0.0, 0.5, 0.9]}

    def run(compact_opaque="default"):
        scene = _scene()
        if compact_opaque != "default":
            scene.integrator().renderer.compact_opaque = compact_opaque
        seen, step = [], {"n": 0}
        real = Replay.by_cells

        def by_cells(self, *a, **k):
            seen.append((step["n"], type(k.get("slots")).__name__))
            return real(self, *a, **k)

        monkeypatch.setattr(Replay, "by_cells", by_cells)

        def edit(s, params):
            step["n"] = s
            if s in alphas:
                params["integrator.tf_points_alpha"] = mi.Float(alphas[s])
                params.update()

        out = _gradients(scene, weights, 6, before_each=edit)
        monkeypatch.setattr(Replay, "by_cells", real)
        return out, seen

    new, seen_new = run()
    old, seen_old = run(True)
    # (step 0 through AD; 1 the marks read back; from 2 on the device's slots, step 2's overflow replayed again)
    assert seen_new == [(1, "CellSlots"), (2, "DeviceSlots"), (2, "CellSlots"), (3, "DeviceSlots"),
                        (4, "DeviceSlots"), (5, "DeviceSlots")], seen_new
    assert seen_old == [(1, "CellSlots"), (2, "CellSlots"), (3, "DeviceSlots"), (4, "CellSlots"),
                        (5, "DeviceSlots")], seen_old
    for a, b in zip(new, old, strict=True):
        assert np.abs(b).max() > 1e-4 and np.array_equal(a, b)
