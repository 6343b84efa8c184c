r"""review206: issue 17's optimisation loops compile their kernels once (``params.update()`` reuses them).

A user fits as Mitsuba's tutorials do: ``opt = mi.ad.Adam(lr)`` over keys of ``mi.traverse(scene)``, then per
iteration ``mi.render(scene, params, spp=1, seed=i)`` of each view, the loss's ``dr.backward``, ``opt.step()``, the
values clipped, ``params.update(opt)``. The property checked: the JIT kernels an iteration launches whose hash the
process has not launched before (Dr.Jit's kernel history; a ``cache_hit`` of False alone misses kernels another
process left in the on-disk cache, ~/.drjit, which still cost their codegen and a load).

- **Pre-integrated TF fit** (``order="preintegrated"``, the TF's colours and opacities): before, iterations 1 to 9
  launched 1 to 9 new kernels each (28 at iteration 0; 3,050-, 1,743-, 63-, 12-operation kernels again and again).
  The TF adjoint (:func:`rcq.volume.preintegrate.tf_adjoint`) made its arrays from NumPy, which Dr.Jit's LLVM backend
  maps in place and marks unaligned unless NumPy happened to allocate them on a 64-byte boundary; a kernel reading
  one loads with ``align 1``, another with ``align 64``: two hashes, chosen by where NumPy's malloc landed, and the
  points' gradients handed to the optimiser (``renderer.py``) likewise, so Adam's step recompiled too. Now those
  arrays are copied to aligned memory (:func:`rcq.backend.device_array`): no iteration after the first launches a new
  kernel (MNI and a 16^3 grid), and no kernel of the loop reads an unaligned input.
- **A density fit from views** (``sigma_t.data``, TF mode, 3 views an iteration): the second and third view of an
  iteration take the compacted packet flush (review160, review176), whose array's size (the marked bricks' count
  times 512 floats) is a literal of the replay kernel (Dr.Jit's ``ReduceMode.Expand`` offsets each thread's copy by
  it) and whose device slots' capacity was a literal too: the count moves with each step's data, and iterations 1 to
  9 compiled 3 kernels each on review206's benchmark grid (920-operation replays at 7,936 and 8,960 places). Now the
  slots are allocated rounded up (:func:`rcq.march.adjoint.slots_allocated`, at most an eighth more), never fewer
  than the renderer's largest so far for those bricks, and the capacity is opaque: no new kernel from the third
  iteration (the second may grow the allocation once); ``ROUND_SLOTS = False`` gives the code before, and the two
  give the same gradient bit for bit.
"""

from __future__ import annotations

import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint_module
from rcq.march.adjoint import slots_allocated

T = mi.ScalarTransform4f
TF_KEYS = ("integrator.tf_points_color", "integrator.tf_points_alpha")
#: every opacity above 0: the TF's opacity support stays unbounded through the fit (see the preintegrated tests)
PTS_OPEN = "0 0 0 0 0.05; 0.2 0.9 0.4 0.1 0.3; 0.5 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9"
#: the first point's opacity 0: the support starts bounded (the table's build skips sub-steps outside it)
PTS_ZERO = "0 0 0 0 0; 0.2 0.9 0.4 0.1 0.3; 0.5 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9"
#: an unaligned input's packet load in the LLVM IR (Dr.Jit writes ``align 1`` for a variable it marks unaligned)
UNALIGNED = re.compile(r"= load <\d+ x \w+>, ptr %\w+, align 1,")


def _data(n: int = 16):
    """A smooth blob in [0, 1], its maximum 1 at the centre (n^3)."""
    c = (np.arange(n) + 0.5) / n - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.clip(1.0 - ((x * x + y * y + z * z) / 0.16), 0.0, 1.0).astype(np.float32)


def _scene(res: int = 64, **integrator):
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", **integrator},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    })


def _views(n: int, res: int):
    out = []
    for k in range(n):
        a = 2.0 * np.pi * k / n
        out.append(mi.load_dict({
            "type": "perspective", "fov": 40,
            "to_world": T().look_at(origin=[3.4 * np.cos(a), 1.0, 3.4 * np.sin(a)], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}))
    return out


def _fit(scene, suffixes, iterations: int, views: int = 1, res: int = 64):
    """The user's loop (module docstring); per iteration: (the hashes of the JIT kernels it launched that no earlier
    iteration did, the number of its kernels that read an unaligned input)."""
    params = mi.traverse(scene)
    keys = [next(k for k in params.keys() if k.endswith(s)) for s in suffixes]
    sensors = [scene.sensors()[0]] if views == 1 else _views(views, res)
    with dr.suspend_grad():
        targets = [mi.render(scene, sensor=s, spp=4, seed=1000) for s in sensors]
        dr.eval(targets)
    for k in keys:  # (a start away from the target)
        params[k] = type(params[k])(params[k] * 0.7)
    params.update()
    opt = mi.ad.Adam(lr=0.02)
    for k in keys:
        opt[k] = params[k]
    params.update(opt)
    seen, out = set(), []
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)  # (on before mi.render: test_review98)
    try:
        for i in range(iterations):
            dr.kernel_history()  # (clears it)
            for sensor, target in zip(sensors, targets, strict=True):
                img = mi.render(scene, params, sensor=sensor, spp=1, seed=i)
                dr.backward(dr.mean(dr.square(img - target), axis=None))
            opt.step()
            for k in keys:
                opt[k] = dr.maximum(opt[k], 0.0) if k.endswith("data") else dr.clip(opt[k], 0.0, 1.0)
            params.update(opt)
            dr.sync_thread()
            hist = dr.kernel_history((dr.KernelType.JIT,))
            new = {k["hash"] for k in hist} - seen
            seen |= new
            unaligned = sum(1 for k in hist if UNALIGNED.search(_ir(k)))
            out.append((new, unaligned))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    return out


def _ir(entry) -> str:
    ir = entry.get("ir")
    return ir.getvalue() if hasattr(ir, "getvalue") else str(ir)


# -- the pre-integrated TF fit ------------------------------------------------------------------------------------
def test_a_preintegrated_tf_fit_compiles_nothing_after_its_first_iteration():
    """8 iterations of a pre-integrated TF's colours and opacities. Before: 1 to 9 new kernels in most iterations
    after the first (NumPy-mapped arrays, aligned or not by chance; a run of 10: [28, 8, 3, 2, 2, 0, 0, 0, 0, 2]),
    and 2 to 9 kernels an iteration read an unaligned input. Now: none after the first, none unaligned."""
    got = _fit(_scene(res=32, tf="linear", tf_points=PTS_OPEN, order="preintegrated"), TF_KEYS, 8, res=32)
    assert len(got[0][0]) > 0  # (the first iteration compiles: the count is of something)
    assert [len(new) for new, _ in got[1:]] == [0] * 7
    assert [u for _, u in got] == [0] * 8


def test_a_preintegrated_tf_whose_opacity_leaves_zero_compiles_its_table_once_more():
    """The first point's opacity starts at 0 (the TF's opacity support bounded: the table's build and the adjoint's
    walk take only the sub-steps that can reach it, rcq.volume.preintegrate._substeps_to_take); Adam's first step
    lifts it, the support becomes the whole line and the second iteration compiles that build's kernels (measured:
    6, the table's four and the adjoint walk's two), once: the third on compile nothing. (A point clipped back to 0
    takes the first variant again, compiled already.)"""
    got = _fit(_scene(res=32, tf="linear", tf_points=PTS_ZERO, order="preintegrated"), TF_KEYS, 7, res=32)
    assert len(got[1][0]) > 0
    assert [len(new) for new, _ in got[2:]] == [0] * 5
    assert [u for _, u in got] == [0] * 7


def test_a_post_tf_fit_from_views_compiles_nothing_after_its_first_iteration():
    """The post-classified TF's colours and opacities from 3 views: none before either (a guard: the loop the
    pre-integrated fix is measured with)."""
    got = _fit(_scene(res=32, tf="linear", tf_points=PTS_ZERO), TF_KEYS, 5, views=3, res=32)
    assert [len(new) for new, _ in got[1:]] == [0] * 4


# -- the density fit from views: the compacted slots ----------------------------------------------------------------
def test_slots_allocated_rounds_up_by_at_most_an_eighth():
    """For count in [2^k, 2^(k+1)) with k >= 3 the step is 2^(k-3) (count.bit_length() = k + 1): the count rounded
    up to a multiple of it, less than one step more, and a step is at most count/8. Exact below 8; hard inputs at
    the octaves' ends."""
    table = {0: 0, 1: 1, 7: 7, 8: 8, 9: 9, 15: 15, 16: 16, 17: 18, 31: 32, 32: 32, 33: 36, 124: 128, 140: 144,
             1000: 1024, 1025: 1152}
    assert {c: slots_allocated(c) for c in table} == table
    counts = np.arange(8, 5000)
    alloc = np.array([slots_allocated(int(c)) for c in counts])
    assert np.all(alloc >= counts) and np.all(alloc - counts < np.maximum(counts / 8.0, 1.0))
    for k in range(3, 12):  # an octave's counts take 2^k and the eight multiples of its step above it, to 2^(k+1)
        step = 2 ** (k - 3)  # (2^(k+1) - 1 rounds up to 2^(k+1) where the step is above 1)
        sizes = {2**k + j * step for j in range(8)} | ({2 ** (k + 1)} if step > 1 else set())
        assert {slots_allocated(c) for c in range(2**k, 2 ** (k + 1))} == sizes


def _density_fit(round_slots: bool, monkeypatch):
    monkeypatch.setattr(adjoint_module, "ROUND_SLOTS", round_slots)
    scene = _scene(tf="linear", tf_points=PTS_ZERO)
    got = _fit(scene, ("sigma_t.data",), 5, views=3)
    # (the compacted flush taken: the renderer kept the slots' size, else the test counts nothing of it)
    assert getattr(scene.integrator().renderer, "_slots_floor", None) is not None
    return [len(new) for new, _ in got]


def test_a_density_fit_from_views_compiles_nothing_from_its_third_iteration(monkeypatch):
    """sigma_t.data in TF mode from 3 views, 5 iterations. Before (ROUND_SLOTS off, the code before): the replays
    compiled again at most iterations, one per count of marked bricks (measured here [17, 2, 0, 2, 2, 2, 0, 0, 2, 2]
    over 10; the slots' table's kernel too, before its capacity was opaque). Now the second iteration may compile
    the replay once more (the allocation grows to the largest so far: here 72 slots in the first iteration, 80 in
    the second, the marked bricks 55 to 63 and the next capacity a sixteenth more), and from the third none ([16, 1,
    0, 0, 0, 0, 0, 0, 0, 0]). A growth is at least an eighth of an octave, so a whole fit compiles it a few times per
    doubling at most. (Session 35: 5 iterations, not 7; the code before compiled again at its 4th and 5th.)"""
    after = _density_fit(True, monkeypatch)
    assert after[0] > 0 and after[1] <= 2 and after[2:] == [0] * 3
    before = _density_fit(False, monkeypatch)
    assert sum(before[2:]) > 0


def test_rounded_slots_give_the_same_gradient_bit_for_bit(monkeypatch, one_thread):
    """Three gradients of one grid (the first through AD, the second the compacted flush of CellSlots, the third of
    DeviceSlots) with the slots rounded and not: the slots past the marked bricks' are never written, so each
    gradient is the same bit for bit (one thread: the scatter-adds in one order)."""
    def grads(round_slots):
        monkeypatch.setattr(adjoint_module, "ROUND_SLOTS", round_slots)
        scene = _scene(tf="linear", tf_points=PTS_ZERO)
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        dr.enable_grad(params[key])
        params.update()
        out = []
        for i in range(3):
            img = mi.render(scene, params, spp=1, seed=i)
            dr.backward(dr.sum(dr.square(img), axis=None))
            out.append(np.array(dr.grad(params[key])))
            dr.set_grad(params[key], 0.0)
        r = scene.integrator().renderer
        return out, r._slots_floor[1]
    on, alloc_on = grads(True)
    off, alloc_off = grads(False)
    assert alloc_on > alloc_off  # (the rounding did something: 124 marked bricks here, 128 and 144 slots)
    for a, b in zip(on, off, strict=True):
        assert np.abs(a).max() > 0.0
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind", ["CellSlots", "DeviceSlots"])
def test_the_slots_hold_what_they_allocate(kind):
    """The compacted array's places are the slots allocated (rounded, and raised by :meth:`reserve`) times brick^3,
    and a DeviceSlots' table gives no slot at or past its capacity (unrounded: the slots handed out as before)."""
    from types import SimpleNamespace

    bricks = SimpleNamespace(nb=(5, 4, 3), brick=4, shift=2)  # (the slots read the bricks' geometry alone)
    nb = tuple(int(n) for n in bricks.nb[::-1])
    used = np.zeros(nb, bool)
    used.ravel()[::3] = True
    count = int(used.sum())
    if kind == "CellSlots":
        s = adjoint_module.CellSlots(bricks, used)
        assert s.count == count and s.allocated == slots_allocated(count)
        table = np.array(s.table)
        assert table[table != s.NONE].max() == count - 1
    else:
        flags = mi.UInt32(used.ravel().astype(np.uint32))
        s = adjoint_module.DeviceSlots(bricks, flags, np.ones(nb, bool), count - 5)
        assert s.capacity == count - 5 and s.allocated == slots_allocated(count - 5)
        table = np.array(s.table)  # (no slot at or past the capacity: 5 marked bricks left without)
        assert table[table != s.NONE].max() == s.capacity - 1 and int((table != s.NONE).sum()) == count - 5
        assert not s.resolve()  # (more marked than the capacity: replayed again)
    assert s.places == s.allocated * bricks.brick**3
    s.reserve(count + 20)  # (a floor above: the array grows, the slots handed out stay)
    assert s.allocated == slots_allocated(count + 20) and s.places == s.allocated * bricks.brick**3


# -- the padding's index ------------------------------------------------------------------------------------------
def test_the_padding_index_is_read_aligned():
    """:func:`rcq.volume.lookup.padding_index` (the data gradient's fold of the edge padding, rebuilt where a grid of
    another size was folded last) was mapped from NumPy: a NumPy array this large comes from glibc's mmap'd chunks,
    16 bytes past a page, so every kernel reading it loaded with ``align 1`` (measured: the fold's gather and its
    scatter-add, 2 kernels an iteration of the sphere's density fit), and a smaller one by chance. Now none, for
    grids of several sizes taken in turn."""
    from rcq.volume.lookup import padding_index

    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        for res in [(32, 32, 32), (5, 7, 9), (32, 32, 32), (16, 8, 4), (33, 31, 29)]:
            dr.eval(padding_index(res) + 1)
        hist = dr.kernel_history((dr.KernelType.JIT,))
    assert len(hist) == 5
    assert [bool(UNALIGNED.search(_ir(k))) for k in hist] == [False] * 5


def test_the_third_gradient_of_one_grid_compiles_no_replay_again(monkeypatch):
    """Session 23's symptom: three gradients of one scene's unchanged data (a benchmark's warm-up, or a fit's views of
    one step): the first through AD, the second the compacted flush with CellSlots (its marks read back: 53 slots
    here), the third with DeviceSlots of the capacity 16 more (69). Before, the third compiled the replay again (the
    array's size a literal: 3,392 then 4,416 places; 920 operations on review206's benchmark grid) besides the device
    table's small kernels; now CellSlots allocate what the next DeviceSlots will (72 slots both), and the third
    compiles only the table's (9, 64, 10 operations). ROUND_SLOTS off: the replay again."""
    def third(round_slots):
        monkeypatch.setattr(adjoint_module, "ROUND_SLOTS", round_slots)
        scene = _scene(tf="linear", tf_points=PTS_ZERO)
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        dr.enable_grad(params[key])
        params.update()
        seen, new = set(), []
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            for i in range(3):
                img = mi.render(scene, params, spp=1, seed=i)
                dr.backward(dr.sum(dr.square(img), axis=None))
                dr.eval(dr.grad(params[key]))
                dr.set_grad(params[key], 0.0)
                hist = dr.kernel_history((dr.KernelType.JIT,))
                new.append({k["hash"]: int(k["operation_count"]) for k in hist if k["hash"] not in seen})
                seen |= set(new[-1])
        assert scene.integrator().renderer._slots_floor is not None  # (the compacted flush taken)
        return sorted(new[2].values())
    assert max(third(True)) < 100
    assert max(third(False)) > 500

