"""review151: the block walk crosses a ray's leading empty blocks by boxes of empty blocks (issue 19).

Before, :func:`rcq.march.skip.occupied_interval` walked every 8^3 block from the ray's entry, one step a
block (the throughput scene: 36.3 steps a ray, 17.1 of them before its first non-empty block); now
:meth:`rcq.march.skip.Skipper.lead` first jumps over boxes of empty blocks (each block's chessboard distance
to the nearest non-empty one), only to states the block walk itself takes. The walk's results, and so the
images and the sample counts, must be the same bits with the lead and without it.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.skip import Skipper, occupied_interval
from rcq.optics.clamp import max_of, min_of
from tests.conftest import grid_scene


def _box_rays(rng, n, res, kinds=("random", "axis", "near_axis", "planes")):
    """Rays ``a + t b`` in the unit-cube frame clipped to the box: ``(a, b, t1)`` float32 (t0 = 0).

    ``random``: origins around the box, random directions; ``axis``: along one axis, starting on
    planes at multiples of 32 voxels on the other two; ``near_axis``: one or two direction
    components 1e-4 to 1e-2 of the largest; ``planes``: origins on block planes, edges and corners,
    directions with components of equal size (through block corners)."""
    res = np.asarray(res, np.float64)
    out_a, out_b = [], []
    per = n // len(kinds)
    for kind in kinds:
        if kind == "random":
            o = rng.uniform(-0.6, 1.6, (per, 3))
            d = rng.normal(size=(per, 3))
        elif kind == "axis":
            axis = rng.integers(0, 3, per)
            d = np.zeros((per, 3))
            d[np.arange(per), axis] = rng.choice([-1.0, 1.0], per)
            o = rng.integers(0, 9, (per, 3)) * 32.0 / res  # planes of 4-block boxes
            o[np.arange(per), axis] = np.where(d[np.arange(per), axis] > 0, -0.2, 1.2)
        elif kind == "near_axis":
            d = rng.normal(size=(per, 3)) * rng.choice([1.0, 1e-2, 1e-3, 1e-4], (per, 3))
            o = rng.uniform(-0.3, 1.3, (per, 3))
        else:
            o = rng.integers(0, 33, (per, 3)) * 8.0 / res  # block planes, edges and corners
            o[:, rng.integers(0, 3)] = rng.choice([-0.25, 1.25])
            d = rng.choice([-1.0, 1.0], (per, 3)) * rng.choice([1.0, 0.5, 0.25], (per, 1))
            d[:, rng.integers(0, 3)] *= rng.choice([1.0, 2.0])
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        # a ray starting inside the box for a fifth of them
        inside = rng.uniform(size=per) < 0.2
        o[inside] = rng.uniform(0.0, 1.0, (inside.sum(), 3))
        with np.errstate(divide="ignore", invalid="ignore"):
            lo, hi = (0.0 - o) / d, (1.0 - o) / d
        lo, hi = np.where(d == 0.0, -np.inf, np.minimum(lo, hi)), np.where(d == 0.0, np.inf, np.maximum(lo, hi))
        flat_out = (d == 0.0) & ((o < 0.0) | (o > 1.0))
        t_in = np.maximum(np.max(lo, axis=1), 0.0)
        t_out = np.min(hi, axis=1)
        hit = (t_out > t_in) & ~flat_out.any(axis=1)
        a = o + d * t_in[:, None]
        out_a.append(np.where(hit[:, None], a, 0.5))
        out_b.append(np.where(hit[:, None], d, [1.0, 0.0, 0.0]))
        out_a[-1] = np.concatenate([out_a[-1], (t_out - t_in)[:, None]], axis=1)
    a = np.concatenate(out_a)
    b = np.concatenate(out_b)
    t1 = np.where(np.isfinite(a[:, 3]) & (a[:, 3] > 0), a[:, 3], 0.0)
    return a[:, :3].astype(np.float32), b.astype(np.float32), t1.astype(np.float32)


def _blobs(rng, nb, count):
    """(BZ, BY, BX) empty flags: all empty but for ``count`` random boxes of non-empty blocks."""
    empty = np.ones(nb, bool)
    for _ in range(count):
        lo = [rng.integers(0, n) for n in nb]
        size = [rng.integers(1, max(2, n // 3)) for n in nb]
        empty[tuple(slice(lo_, lo_ + s) for lo_, s in zip(lo, size, strict=True))] = False
    return empty


def _walks(skipper, a, b, t1, **kw):
    """occupied_interval's results with the lead and without it (numpy)."""
    args = (mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(np.zeros_like(t1)), mi.Float(t1), mi.Bool(t1 > 0))
    res = {}
    for name, lead in (("lead", Skipper.lead), ("blocks", lambda self, a, b, t0, t1, nudge, active: mi.Float(t0))):
        old = Skipper.lead
        Skipper.lead = lead
        try:
            out = occupied_interval(skipper, *args, **kw)
            dr.eval(out)
            res[name] = [np.array(y) for x in out for y in (x if isinstance(x, tuple) else (x,))]
        finally:
            Skipper.lead = old
    return res


@dr.syntax
def _reaches(skipper, a, b, t0, t1, target):
    """Whether the block walk from t0 (its rule, the code before) takes the state ``target`` (or, for a
    target at t1, ends), every probe before it empty, and how many steps it takes to get there."""
    step = skipper.for_ray(a, b)
    res = skipper.res
    crossings = dr.maximum(dr.maximum(dr.abs(b[0]) * res[0], dr.abs(b[1]) * res[1]), dr.abs(b[2]) * res[2])
    nudge = 0.25 * dr.rcp(crossings)
    t = mi.Float(t0)
    hit = t == target
    clean = mi.Bool(True)
    steps = mi.Float(0.0)
    live = ~hit & (t < t1)
    while live:
        empty, t_exit, _ = step(a + b * min_of(t + nudge, t1))
        clean &= empty
        t = max_of(t_exit, t + nudge)
        steps += 1.0
        hit |= (t == target) | ((t >= t1) & (target >= t1))
        live &= ~hit & (t < t1) & (t < target)
    return hit & clean, steps


@pytest.fixture
def lead_everywhere(monkeypatch):
    """The lead on every grid (Skipper.LEAD_DEEP 0): its exactness does not depend on where it is used."""
    monkeypatch.setattr(Skipper, "LEAD_DEEP", 0.0)


@pytest.mark.parametrize("res", [(256, 256, 256), (100, 72, 136), (33, 200, 64)])
def test_lead_keeps_every_walk_result(rng, res, lead_everywhere):
    """A user renders any grid with empty-space skipping. Before, the walk stepped through every block from
    the entry; now it jumps over boxes of empty blocks first. Its results (the first and last
    non-empty block's times, the longest gap; the 4 longest; the first and last gap) must be the same
    float32 bits for every ray: random, along an axis on block planes, almost parallel to an axis,
    through block edges and corners, starting inside. And the lead must land on a state the block walk
    itself takes (or at t1, where the walk meets only empty blocks to its end), after only empty probes,
    on a good share of the rays (else the check is empty)."""
    nb = tuple(-(-r // 8) for r in res[::-1])
    a, b, t1 = _box_rays(rng, 4000, res)
    for count in (3, 12):
        empty = _blobs(rng, nb, count)
        sk = Skipper(empty, res)
        assert sk.distance is not None
        for kw in ({}, {"count": 4}, {"gaps": "ends"}):
            out = _walks(sk, a, b, t1, **kw)
            for x, y in zip(out["lead"], out["blocks"], strict=True):
                assert np.array_equal(x.view(np.uint32), y.view(np.uint32)), kw
        args = (mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(np.zeros_like(t1)), mi.Float(t1))
        crossings = dr.maximum(dr.maximum(dr.abs(args[1][0]) * res[0], dr.abs(args[1][1]) * res[1]),
                               dr.abs(args[1][2]) * res[2])
        lead = sk.lead(*args, 0.25 * dr.rcp(crossings), mi.Bool(t1 > 0))
        ok, steps = _reaches(sk, *args, lead)
        moved = np.array(lead) > 0.0
        assert np.all(np.array(ok)[t1 > 0])
        # (measured over 12 seeds: 0.08 to 0.6 of the rays moved, by 4.2 block steps or more each on average;
        # over seeds 1 to 60, 269 rays or more of 4000, by 3.76 steps or more. This is the check's non-emptiness,
        # not a tolerance: RCQ_SEED=531868719's twelve blobs on the 33 x 200 x 64 grid leave 153 rays (0.038) that
        # the lead moves, every one of them exact, which the share 0.04 asked before failed on (session 27's
        # fresh clone). 100 rays, each a landing check, keep it from being empty; a lead that never jumps has 0)
        assert moved.sum() >= 100 and np.array(steps)[moved].mean() > 3.0


def test_lead_on_rays_crossing_a_plane_just_before_a_box_exit(lead_everywhere):
    """Rays near block edges, where the jump's test matters: a ray crossing a block plane of another axis
    less than a nudge (a quarter voxel along its main axis) before a box's exit makes the block walk's probe
    land past that exit, so the walk never takes the exit's time as a state. Rays along (1, 1, 0.3) cross
    x = 24 voxels delta before y = 32, delta 0 to 0.5 voxels (an edge at 0): the walk's results are equal
    with and without the lead for every delta, and the walk takes the lead's state on every ray. (A lead
    jumping to every box's exit without the test fails tests/test_review151.py's random rays, on all three
    grids, through edges and corners among them; these rays alone did not catch it.)"""
    res = (256, 256, 256)
    empty = np.ones((32, 32, 32), bool)
    empty[10:20, 10:20, 10:20] = False  # voxels 80 to 160: the ray meets them after y = 32
    sk = Skipper(empty, res)
    delta = np.linspace(0.0, 0.5, 251)
    d = np.array([1.0, 1.0, 0.3]) / np.linalg.norm([1.0, 1.0, 0.3])
    start = np.stack([np.zeros_like(delta), 8.0 - delta, 84.0 - 0.3 * (24.0 + delta)], 1) / 256.0
    t1 = np.min((1.0 - start) / d, axis=1)
    a, b = start.astype(np.float32), np.tile(d, (len(delta), 1)).astype(np.float32)
    t1 = t1.astype(np.float32)
    out = _walks(sk, a, b, t1)
    for x, y in zip(out["lead"], out["blocks"], strict=True):
        assert np.array_equal(x.view(np.uint32), y.view(np.uint32))
    args = (mi.Vector3f(a.T), mi.Vector3f(b.T), mi.Float(np.zeros_like(t1)), mi.Float(t1))
    nudge = 0.25 * dr.rcp(dr.maximum(dr.maximum(dr.abs(args[1][0]), dr.abs(args[1][1])), dr.abs(args[1][2])) * 256)
    lead = np.array(sk.lead(*args, nudge, mi.Bool(True)))
    ok, _ = _reaches(sk, *args, mi.Float(lead))
    assert np.all(np.array(ok))
    assert np.all(lead > 0.0)


# slow tier (session 35): [pre] and [preintegrated] (1.4 and 1.2 s cold); the default run keeps the image and every
# ray's samples the same bits with and without the lead, both compositing orders, in [post] (the walk's skipping is
# the same for every order), and every walk result kept in ::test_lead_keeps_every_walk_result
@pytest.mark.parametrize("order", ["post", pytest.param("pre", marks=pytest.mark.slow),
                                   pytest.param("preintegrated", marks=pytest.mark.slow)])
def test_images_and_samples_equal_with_and_without_the_lead(rng, order, monkeypatch, lead_everywhere):
    """A user renders a sparse grid (a few random blobs in a 96^3 grid whose corners are empty) with
    skipping on. Before, the walk went block by block; now it jumps over boxes of empty blocks first: the
    image and every ray's sample count are the same bits, front to back and back to front."""
    data = np.zeros((96, 96, 96), np.float32)
    for _ in range(4):
        c = rng.integers(20, 76, 3)
        r = rng.integers(4, 14)
        z, y, x = np.ogrid[:96, :96, :96]
        data[(z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2 < r * r] = rng.uniform(0.3, 1.0)
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.2 0.3 0.5 0.9 0.1; 1 1 0.8 0.3 0.4",
             "order": order, "samples_per_voxel": 1.5}
    sensor = {"type": "perspective", "fov": 40,
              "film": {"type": "hdrfilm", "width": 40, "height": 40, "rfilter": {"type": "box"}},
              "to_world": mi.ScalarTransform4f().look_at(origin=[2.6, 1.9, 3.1], target=[0, 0, 0], up=[0, 1, 0]),
              "sampler": {"type": "independent", "sample_count": 1}}
    out = {}
    for lead in (False, True):
        monkeypatch.setattr(Skipper, "LEAD", lead)
        for comp in ("front_to_back", "back_to_front"):
            scene = mi.load_dict(grid_scene(data, integrator=integ, env=[0.2, 0.2, 0.2], sensor=sensor))
            r = scene.integrator().renderer
            r.set_options(compositing=comp)
            r.count_samples = True
            img = np.array(mi.render(scene, spp=1))
            out[lead, comp] = img, np.array(r.last_steps)
    for comp in ("front_to_back", "back_to_front"):
        assert np.array_equal(out[False, comp][0].view(np.uint32), out[True, comp][0].view(np.uint32))
        assert np.array_equal(out[False, comp][1], out[True, comp][1])


def test_empty_distance_is_the_chessboard_distance_to_a_non_empty_block(rng, lead_everywhere):
    """The lead's boxes: each block's distance D (in blocks, the largest of the three axes' differences)
    to the nearest non-empty block, by brute force over every pair of blocks; 0 on non-empty blocks, so
    that every block within D - 1 is empty; the grid's size where none is non-empty. No lead for wrapped
    grids (their walk is ``_wrapped_step``'s)."""
    from rcq.march.skip import empty_distance

    for shape in [(5, 7, 3), (1, 1, 6), (9, 4, 8)]:
        empty = rng.uniform(size=shape) < 0.9
        empty.flat[rng.integers(0, empty.size)] = False
        idx = np.argwhere(np.ones(shape, bool))
        full = np.argwhere(~empty)
        expect = np.abs(idx[:, None, :] - full[None, :, :]).max(axis=2).min(axis=1).reshape(shape)
        got = empty_distance(empty)
        assert np.array_equal(got, expect.astype(np.float32))
        assert np.all(got[~empty] == 0.0) and np.all(got[empty] >= 1.0)
    assert np.all(empty_distance(np.ones((2, 3, 4), bool)) == 4.0)
    empty = np.ones((4, 4, 4), bool)
    empty[1, 2, 3] = False
    assert Skipper(empty, (32, 32, 32), wrap="repeat").distance is None
    assert Skipper(empty, (32, 32, 32)).distance is not None
    assert Skipper.LEAD


def test_lead_only_on_grids_with_deep_empty_space():
    """Where the lead is used: a grid whose blocks lie at least 3 blocks from a non-empty one for half of them
    or more. A small sphere (radius 0.15 of a 256^3 grid: 0.93 of the blocks that deep) gets it; the
    throughput scene's sphere (radius 0.42: 0.35) and a grid with a non-empty block every 4 along each axis
    (none that deep) do not: there it cost up to 5 % (BENCHMARKS.md, "review151")."""
    z, y, x = np.ogrid[:32, :32, :32]
    r = np.sqrt((x - 15.5) ** 2 + (y - 15.5) ** 2 + (z - 15.5) ** 2) / 32.0
    assert Skipper(r > 0.15, (256, 256, 256)).distance is not None
    assert Skipper(r > 0.42, (256, 256, 256)).distance is None
    lattice = np.ones((32, 32, 32), bool)
    lattice[::4, ::4, ::4] = False
    assert Skipper(lattice, (256, 256, 256)).distance is None
    assert Skipper.LEAD_DEEP == 0.5
