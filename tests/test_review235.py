"""review235: the throughput frame's block walk in two halves side by side (issue 19, the fixed part).

A user renders the throughput scene (256^3, 512^2, f = 2, post, unshaded). Before, each ray's block walk
(:func:`rcq.march.skip.occupied_interval`) stepped through every 8^3 block of its chord, one block an iteration:
35.2 iterations a 16-ray packet, each a chain of dependent operations (probe, block, exit planes, next state) that
the core could not overlap. Now (:data:`rcq.march.skip.SPLIT_WALK`) the chord is walked as two halves in one loop,
from the entry to c, the exit of the block at the chord's midpoint, and from c on, where the walk provably lands
on c: 19.8 iterations a packet, two independent chains each. The walk's results (its first and last non-empty
block, its longest gap), and so every image and every ray's sample count, must be the same bits.

Also here: :data:`rcq.march.march.FIRST_READ_IDLE` (a ray that visits no segment reads the cube's centre before the
march's loop) and :data:`rcq.march.skip.MACRO_WALK` (off: a macro cell of blocks all alike crossed in one step; it
took 0.60 of the iterations at 2.35 times the instructions each, BENCHMARKS.md "review235"): both must keep the
images and the counts too.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.march as march
import rcq.march.skip as skip
from rcq.march.skip import Skipper
from rcq.optics.clamp import max_of, min_of
from tests.conftest import grid_scene
from tests.test_review151 import _blobs, _box_rays

GRIDS = [(256, 256, 256), (100, 72, 136), (33, 200, 64), (19, 21, 18)]


def _flags(rng, nb, kind):
    """(BZ, BY, BX) empty flags of a kind: a few boxes of non-empty blocks, random blocks, a checkerboard, all
    empty, all non-empty, a ball (the throughput scene's shape)."""
    if kind == "blobs":
        return _blobs(rng, nb, 6)
    if kind == "random":
        return rng.uniform(size=nb) < rng.uniform(0.3, 0.9)
    if kind == "checker":
        z, y, x = np.indices(nb)
        return (x + y + z) % 2 == 0
    if kind == "empty":
        return np.ones(nb, bool)
    if kind == "full":
        e = np.zeros(nb, bool)
        e.flat[0] = True  # (a skipper with nothing to skip is not made: one empty block)
        return e
    z, y, x = np.indices(nb)
    r = np.sqrt(sum(((v + 0.5) / n - 0.5) ** 2 for v, n in zip((x, y, z), nb[::-1], strict=True)))
    return r > 0.45


def _results(skipper, a, b, t1, split):
    """occupied_interval's four results as uint32 bits, with SPLIT_WALK ``split``."""
    old = skip.SPLIT_WALK
    skip.SPLIT_WALK = split
    try:
        out = skip.occupied_interval(skipper, mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(np.zeros_like(t1)),
                                     mi.Float(t1), mi.Bool(t1 > 0))
        dr.eval(out)
        return [np.array(x).view(np.uint32) for x in out]
    finally:
        skip.SPLIT_WALK = old


@dr.syntax
def _lands(skipper, a, b, t1, target):
    """Whether the block walk from 0, by its own rule (written here again: the state max(exit, t + nudge), the
    probe min(t + nudge, t1)), takes the state ``target`` exactly, and how many steps it takes before it."""
    step = skipper.for_ray(a, b)
    res = skipper.res
    nudge = 0.25 * dr.rcp(dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2]))
    t = dr.zeros(mi.Float, dr.width(t1))
    hit = mi.Bool(False)
    steps = mi.Float(0.0)
    live = t < t1
    while live:
        _, t_exit, _ = step(a + b * min_of(t + nudge, t1))
        t = max_of(t_exit, t + nudge)
        steps += 1.0
        hit |= t == target
        live &= (t < t1) & (t < target)
    return hit, steps


def _split_points(skipper, a, b, t1):
    """Where the split walk splits each ray (c), and whether it does: the split's test (its conditions, as
    ``_split_walk`` states them: the block at c - nudge - 5 sigma leaves at c, the first probe before that, c < t1)."""
    step = skipper.for_ray(a, b)
    res = skipper.res
    nudge = 0.25 * dr.rcp(dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2]))
    sigma = dr.maximum(dr.maximum(*[dr.select(b[i] == 0.0, 0.0, (1.0 + dr.abs(a[i]) + dr.abs(b[i]) * t1)
                                              / dr.abs(dr.select(b[i] == 0.0, 1.0, b[i]))) for i in range(2)]),
                       dr.select(b[2] == 0.0, 0.0, (1.0 + dr.abs(a[2]) + dr.abs(b[2]) * t1)
                                 / dr.abs(dr.select(b[2] == 0.0, 1.0, b[2])))) * 2.0 ** -18
    c = step(a + b * (0.5 * t1))[1]
    t_b = c - (nudge + 5.0 * sigma)
    split = (t1 > 0.0) & (min_of(nudge, t1) < t_b) & (c < t1) & (step(a + b * t_b)[1] == c)
    return c, split


@pytest.mark.parametrize("res", GRIDS)
def test_split_walk_keeps_every_walk_result(rng, res, monkeypatch):
    """A user renders any grid with skipping on. Before, the walk went block by block over the whole chord; now in
    two halves side by side. Its results (first and last non-empty block, the longest gap) are the same float32
    bits for every ray (random; along an axis on block planes; almost parallel to an axis; through block edges and
    corners; starting inside) and every kind of flags (boxes, random blocks, a checkerboard, all empty, all
    non-empty, a ball; the lead off, which takes the one walk where it is on). The split is checked on its own:
    where it splits, the walk of the code before takes c as a state (so its two halves are the one walk's), and it
    splits most rays (else the check is empty)."""
    monkeypatch.setattr(Skipper, "LEAD", False)  # (a grid with the lead takes the one walk: the split on every grid)
    nb = tuple(-(-r // 8) for r in res[::-1])
    a, b, t1 = _box_rays(rng, 4000, res)
    for kind in ("blobs", "random", "checker", "empty", "full", "ball"):
        sk = Skipper(_flags(rng, nb, kind), res)
        assert sk.distance is None
        on, off = _results(sk, a, b, t1, True), _results(sk, a, b, t1, False)
        for x, y in zip(on, off, strict=True):
            assert np.array_equal(x, y), kind
    sk = Skipper(_flags(rng, nb, "ball"), res)
    args = (mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(t1))
    c, split = _split_points(sk, *args)
    hit, steps = _lands(sk, *args, c)
    split, hit = np.array(split), np.array(hit)
    assert np.all(hit[split])
    # (measured, seeds 0 to 2: 0.73 to 0.89 of the rays that cross the box split, by grid; the half before c 1.9
    # (the 19 x 21 x 18 grid: 3 blocks a side) to 13 steps on average)
    assert split[t1 > 0].mean() > 0.6 and np.array(steps)[split].mean() > 1.5


def test_split_walk_with_a_plane_just_before_the_midpoints_exit(rng, monkeypatch):
    """Rays where the split's test matters. Along (1, 1, 0.3) from (0, 8 + delta, 40) voxels, a ray crosses the
    block plane y = 128 delta voxels (along x) before x = 120; its chord is cut so that its midpoint lies eps voxels
    before x = 120 (delta 0 to 0.5, eps 1e-4 to 0.4). Where eps < delta the midpoint's block leaves at x = 120, c,
    and for delta under a nudge (a quarter voxel) the walk's probe from y = 128 lands past c: the walk never takes c
    as a state, and the split's test must refuse it. The results are the same bits on every ray (random flags); where
    the split is taken the walk of the code before lands on c; some rays are refused, more are split."""
    monkeypatch.setattr(Skipper, "LEAD", False)
    res = (256, 256, 256)
    sk = Skipper(rng.uniform(size=(32, 32, 32)) < 0.6, res)
    delta, eps = (x.ravel() for x in np.meshgrid(np.linspace(0.0, 0.5, 101), [1e-4, 0.05, 0.2, 0.4]))
    d = np.array([1.0, 1.0, 0.3]) / np.linalg.norm([1.0, 1.0, 0.3])
    start = np.stack([np.zeros_like(delta), 8.0 + delta, np.full_like(delta, 40.0)], 1) / 256.0
    t1 = 2.0 * (120.0 - eps) / 256.0 / d[0]  # (x = 240 - 2 eps at t1: inside the box, whose y = 256 is at 248 - delta)
    a, b = start.astype(np.float32), np.tile(d, (len(delta), 1)).astype(np.float32)
    t1 = t1.astype(np.float32)
    on, off = _results(sk, a, b, t1, True), _results(sk, a, b, t1, False)
    for x, y in zip(on, off, strict=True):
        assert np.array_equal(x, y)
    args = (mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(t1))
    c, split = _split_points(sk, *args)
    hit, _ = _lands(sk, *args, c)
    split, hit = np.array(split), np.array(hit)
    assert np.all(hit[split])
    refused = ~split
    assert refused.any() and split.mean() > 0.5
    # refused: the midpoint before y = 128 (delta >= eps) and that plane within the nudge and the test's margin
    # (5 sigma) of c; below 0.24 voxel the walk indeed never takes c (measured: refused for delta 0.005 to 0.27)
    assert np.all((delta[refused] >= eps[refused] - 1e-3) & (delta[refused] <= 0.3))
    assert not np.any(hit[refused & (delta < 0.24)]) and np.any(refused & (delta < 0.24))


def _render(scene, switches):
    """The image and the per-ray sample counts with the switches set ({(module, name): value})."""
    old = {k: getattr(*k) for k in switches}
    for (mod, name), v in switches.items():
        setattr(mod, name, v)
    try:
        r = scene.integrator().renderer
        r.count_samples = True
        img = np.array(mi.render(scene, spp=1))
        return img, np.array(r.last_steps)
    finally:
        for (mod, name), v in old.items():
            setattr(mod, name, v)


def _blob_data(rng, shape):
    data = np.zeros(shape, np.float32)
    for _ in range(5):
        c = [rng.integers(n // 5, n - n // 5) for n in shape]
        r = rng.integers(3, max(4, min(shape) // 4))
        z, y, x = np.ogrid[:shape[0], :shape[1], :shape[2]]
        data[(z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2 < r * r] = rng.uniform(0.3, 1.0)
    return data


SENSOR = {"type": "perspective", "fov": 40,
          "film": {"type": "hdrfilm", "width": 48, "height": 40, "rfilter": {"type": "box"}},
          "to_world": mi.ScalarTransform4f().look_at(origin=[2.6, 1.9, 3.1], target=[0, 0, 0], up=[0, 1, 0]),
          "sampler": {"type": "independent", "sample_count": 1}}
TF = "0 0 0 0 0; 0.2 0.3 0.5 0.9 0.1; 1 1 0.8 0.3 0.4"


def _scenes(rng, f, jitter):
    integ = {"type": "raycast", "tf": "linear", "tf_points": TF, "samples_per_voxel": f, "jitter": jitter}
    out = {"plain": grid_scene(_blob_data(rng, (96, 96, 96)), integrator=integ, env=[0.2, 0.2, 0.2],
                               sensor=SENSOR),
           "ragged": grid_scene(_blob_data(rng, (19, 45, 37)), integrator=integ, env=[0.2, 0.2, 0.2],
                                sensor=SENSOR),
           "rotated": grid_scene(_blob_data(rng, (64, 80, 72)), integrator=integ, env=[0.2, 0.2, 0.2], sensor=SENSOR,
                                 to_world=mi.ScalarTransform4f().rotate([0.3, 1.0, 0.2], 37.0))}
    # the grid smaller than its shape: the cube spans [-1, 1]^3, the grid [-0.7, 0.6]^3 inside it
    small = grid_scene(_blob_data(rng, (72, 64, 80)), integrator=integ, env=[0.2, 0.2, 0.2], sensor=SENSOR)
    small["cube"]["interior"]["sigma_t"]["to_world"] = (mi.ScalarTransform4f().translate([-0.7, -0.7, -0.7])
                                                        .scale(1.3))
    out["small"] = small
    return {k: mi.load_dict(v) for k, v in out.items()}


#: each switch tested, and the others it is tested with (the macro walk is the one walk's: the split walk off)
SWITCHES = {"split": ((skip, "SPLIT_WALK"),), "idle": ((march, "FIRST_READ_IDLE"),),
            "macro": ((skip, "MACRO_WALK"),)}
WITH = {"split": {}, "idle": {}, "macro": {(skip, "SPLIT_WALK"): False}}


def _on_off(scene, switch):
    on = _render(scene, {**WITH[switch], **{k: True for k in SWITCHES[switch]}})
    off = _render(scene, {**WITH[switch], **{k: False for k in SWITCHES[switch]}})
    return on, off


# slow tier (session 34): the default run keeps each switch's same bits and counts on the four grids, both
# compositing orders, in this test's [*-0.7-True] (jitter on, a rate below 1) and on the demo at f = 2 and 1.5 in
# tests/test_review235.py::test_demo_image_and_counts_equal
@pytest.mark.parametrize("f, jitter", [pytest.param(2.0, False, marks=pytest.mark.slow), (0.7, True),
                                       pytest.param(3.3, False, marks=pytest.mark.slow),
                                       pytest.param(1.0, True, marks=pytest.mark.slow)])
@pytest.mark.parametrize("switch", sorted(SWITCHES))
def test_images_and_counts_equal_with_the_switch_on_and_off(rng, f, jitter, switch, monkeypatch):
    """A user renders a sparse grid (blobs) with skipping on: plain, a grid of 19 x 45 x 37 (ragged blocks), a
    rotated grid, and a grid smaller than its shape (the medium's cube larger than the grid's box), at several f,
    jitter on and off, front to back and back to front. Each switch on and off gives the same image bits and the
    same sample count on every ray. (The lead off: where it is on, on grids with deep empty space, the walk is
    the one walk.)"""
    monkeypatch.setattr(Skipper, "LEAD", False)
    for name, scene in _scenes(rng, f, jitter).items():
        for comp in ("front_to_back", "back_to_front"):
            scene.integrator().renderer.set_options(compositing=comp)
            on, off = _on_off(scene, switch)
            assert np.array_equal(on[0].view(np.uint32), off[0].view(np.uint32)), (name, comp)
            assert np.array_equal(on[1], off[1]), (name, comp)
            assert on[1].sum() > 0


@pytest.mark.parametrize("switch", sorted(SWITCHES))
def test_demo_image_and_counts_equal(switch):
    """The bundled demo (its blobby object, gyroid core) at 64^2, jitter on, f = 2 and 1.5: each switch on and off
    gives the same image bits and counts."""
    import rcq.scenes
    from rcq.io.scene import load_scene_with

    for f in ("2", "1.5"):
        scene = load_scene_with(rcq.scenes.path("demo.xml"), {"res": "64", "spp": "1", "f": f})
        scene.integrator().renderer.set_options(jitter=True)
        on, off = _on_off(scene, switch)
        assert np.array_equal(on[0].view(np.uint32), off[0].view(np.uint32))
        assert np.array_equal(on[1], off[1]) and on[1].sum() > 0


# slow tier (session 35): m = 4 but on the 256^3 grid; the default run keeps m = 2 on the four grids, e.g. in
# [2-res1], and m = 4 in [4-res0]
@pytest.mark.parametrize("m, res", [pytest.param(m, r, id=f"{m}-res{i}", marks=[] if m == 2 or i == 0 else
                                                 [pytest.mark.slow]) for m in (2, 4) for i, r in enumerate(GRIDS)])
def test_macro_walk_keeps_every_walk_result(rng, res, m, monkeypatch):
    """The macro walk (off as shipped; the split walk off, the lead off): the one walk's results, with a macro cell
    of blocks all alike crossed in a step, are the same bits as block by block, for the longest gap, the 4
    longest and the first and last gap, on every kind of flags and ray (a ball's flags have cells of both kinds
    to cross, else the check is empty)."""
    monkeypatch.setattr(Skipper, "LEAD", False)
    monkeypatch.setattr(skip, "SPLIT_WALK", False)
    monkeypatch.setattr(skip, "MACRO", m)
    nb = tuple(-(-r // 8) for r in res[::-1])
    a, b, t1 = _box_rays(rng, 4000, res)
    args = (mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(np.zeros_like(t1)), mi.Float(t1), mi.Bool(t1 > 0))
    for kind in ("blobs", "random", "checker", "empty", "full", "ball"):
        sk = Skipper(_flags(rng, nb, kind), res)
        for kw in ({}, {"count": 4}, {"gaps": "ends"}):
            out = {}
            for on in (True, False):
                monkeypatch.setattr(skip, "MACRO_WALK", on)
                got = skip.occupied_interval(sk, *args, **kw)
                dr.eval(got)
                out[on] = [np.array(y).view(np.uint32) for x in got for y in (x if isinstance(x, tuple) else (x,))]
            for x, y in zip(out[True], out[False], strict=True):
                assert np.array_equal(x, y), (kind, kw)
    if min(nb) >= 2 * m:  # (a ball's cells: some all empty, some all not, where the grid has cells enough)
        cells = skip.macro_cells(_flags(rng, nb, "ball"), m)
        assert np.any(cells > 1.5) and np.any(cells < -0.5)


def test_macro_cells():
    """:func:`rcq.march.skip.macro_cells`: a block's flag (1 empty, 0 not), 2 and -1 where its cell of m^3 blocks
    (ragged at the grid's end) is all empty or all not empty; written out by hand on a 5 x 3 x 2 grid, m = 2."""
    empty = np.zeros((5, 3, 2), bool)
    empty[0:2, 0:2, :] = True  # cell (0, 0, 0): all empty
    empty[2, 0, 0] = True  # cell (1, 0, 0): mixed
    empty[4, 2, :] = True  # cell (2, 1, 0): ragged (z 4, y 2), all empty
    got = skip.macro_cells(empty, 2)
    expect = np.where(empty, 1.0, 0.0)
    expect[0:2, 0:2, :] = 2.0
    expect[4, 2, :] = 2.0
    expect[4, 0:2, :] = -1.0  # cell (2, 0, 0): z 4, y 0..1, all not empty
    expect[0:2, 2, :] = -1.0  # cell (0, 1, 0)
    expect[2:4, 2, :] = -1.0  # cell (1, 1, 0)
    assert np.array_equal(got, expect)
    assert np.array_equal(got > 0.5, empty) and np.array_equal(got > 0.0, empty)


def test_switch_defaults():
    """What ships: the split walk and the idle first read on, the macro walk off (it lost: BENCHMARKS.md)."""
    assert skip.SPLIT_WALK and march.FIRST_READ_IDLE and not skip.MACRO_WALK
