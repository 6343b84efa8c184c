"""review240: what a step that changes along the ray (per block) could save under error_target (issue 19).

Issue 19 asks error_target for at least 2x less time than the cheapest uniform f at 1 LSB; review141 measured
that a per-ray oracle saves only 1.9x to 4.9x in samples, and named a step per block as the one path not yet
measured. No march of rcq changes its step along a ray, so ``benchmarks/review240_per_block.py`` builds the
per-block allocation's colour from exact per-block composites (each block's chord of the walk marched at each
rate by its own midpoint segments, the pairs composited front to back) and finds how few samples any per-block
allocation needs (BENCHMARKS.md "review240"; no option of rcq changes): at 1 LSB and 128^2 an oracle that knows
each block's share of the error saves 2.8x (demo), 5.0x (MNI) and 5.2x (CT) of the cheapest uniform rate's
samples at rcq's floor f >= 0.5 (1.09 to 1.21x more than the per-ray oracle), and the strict bound's per-block
shape with its best constant 1.7x, 0.95x and 0.6x. These tests pin what those figures rest on: that the
chords tile the ray exactly as the walk of error_target's bound cuts it, that a chord's
composite is the plain march of its segments, that the composite of the pairs is the ray's march where the
layouts coincide, that the skipped blocks see nothing, and the selection rule of the per-block oracle.
"""

import os
import sys

import mitsuba as mi
import numpy as np

from rcq.march.intervals import unit_box_interval_ref
from rcq.march.march_ref import block_terms_ref, march_ref
from rcq.optics.transfer import LinearTF
from rcq.options import RaycastOptions
from rcq.volume.grid import find_grid, lookup_ref
from tests.conftest import grid_scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TF = LinearTF([[0.0, 0, 0, 0, 0], [0.3, 0.2, 0.5, 0.9, 0.0], [0.5, 1.0, 0.6, 0.2, 0.4], [1.0, 1, 1, 1, 0.8]])


def _bench():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    try:
        import review240_per_block
    finally:
        sys.path.pop(0)
    return review240_per_block


def _blob(rng, shape=(20, 19, 23)):
    z, y, x = np.meshgrid(*(np.linspace(0, 1, s) for s in shape), indexing="ij")
    c = rng.uniform(0.3, 0.7, 3)
    data = np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / 0.05).astype(np.float32)
    return find_grid(mi.load_dict(grid_scene(data, scale=3.0)))


def _rays(rng, grid, n):
    """World rays from a sphere of radius 3 around the box's centre towards points near it; their local (a, b)
    and [t0, t1] (float64)."""
    centre = (grid.to_world @ np.array([0.5, 0.5, 0.5, 1.0]))[:3]
    o = rng.normal(size=(n, 3))
    o = centre + 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = centre + rng.uniform(-0.6, 0.6, (n, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    M = np.asarray(grid.to_local, np.float64)
    a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
    hit, tn, tf_ = unit_box_interval_ref(a, b)
    t0, t1 = np.maximum(tn, 0.0), tf_
    on = hit & (t1 > t0)
    return o, d, a, b, np.where(on, t0, 0.0), np.where(on, t1, 0.0), on


def test_the_chords_tile_each_ray_as_the_bounds_walk_cuts_it(rng):
    """Each ray's chords start at t0, end at t1 and follow each other without a gap or an overlap (so the
    composite of the chords' pairs is a march of the whole ray), and their lengths are those of
    :func:`rcq.march.march_ref.block_terms_ref`, the float64 walk of error_target's bound, one for one (the
    script weighs the strict bound's terms by them). Fresh random blob and 300 rays, some missing the box."""
    bench = _bench()
    grid = _blob(rng)
    _, _, a, b, t0, t1, on = _rays(rng, grid, 300)
    tin, tout, blk = bench.block_walk(grid, a, b, t0, t1, on)
    opts = RaycastOptions(tf=TF, error_target=1e-3)
    Ls = np.stack([L for L, _, _ in block_terms_ref(grid, opts, a, b, t0, t1, on)], 1)
    assert Ls.shape == blk.shape
    assert np.array_equal(np.where(blk >= 0, tout - tin, 0.0), Ls)
    for i in np.flatnonzero(on):
        k = int((blk[i] >= 0).sum())
        assert np.all(blk[i, k:] == -1) and k >= 1
        assert tin[i, 0] == t0[i] and tout[i, k - 1] == t1[i]
        assert np.array_equal(tin[i, 1:k], tout[i, :k - 1])
    assert np.all(blk[~on] == -1)


def test_a_chords_composite_is_the_plain_march_of_its_own_segments(rng):
    """:func:`block_tables` (all chords of a rate in a few NumPy passes, the depth before each chord taken off a
    running sum) against a plain loop per chord: n = ceil(L f / h) midpoint segments of length L / n, each
    ``alpha`` from the TF at the trilinear value, ``tau = -log1p(-alpha) len / u``, C += T (1 - e^-tau) rgb,
    T *= e^-tau. 60 random chords of random rays at three rates (one of them a whole number of segments per
    voxel, one not); to 1e-12."""
    bench = _bench()
    grid = _blob(rng)
    _, _, a, b, t0, t1, on = _rays(rng, grid, 400)
    tin, tout, blk = bench.block_walk(grid, a, b, t0, t1, on)
    ri, si = np.nonzero(blk >= 0)
    pick = rng.choice(len(ri), 60, replace=False)
    ri, si = ri[pick], si[pick]
    opts = RaycastOptions(tf=TF, termination=0.0)
    rates = [0.5, 1.37, 8.0]
    tab, cnt = bench.block_tables(grid, opts, a, b, ri, tin[ri, si], tout[ri, si], rates)
    h, u = grid.voxel_length, opts.opacity_unit(grid.voxel_length)
    data = grid.stored_data()
    for m in range(len(ri)):
        s, e = tin[ri[m], si[m]], tout[ri[m], si[m]]
        for k, f in enumerate(rates):
            n = int(np.ceil((e - s) * f / h - 1e-9))
            n = max(n, 1)
            assert cnt[m, k] == n
            C, T = np.zeros(3), 1.0
            for j in range(n):
                t = s + (j + 0.5) * (e - s) / n
                v = lookup_ref(data, (a[ri[m]] + b[ri[m]] * t)[None], grid.wrap, grid.filter)
                rgb, alpha = TF.eval_ref(v)
                tau = -np.log1p(-alpha[0]) * ((e - s) / n / u)
                C += T * -np.expm1(-tau) * rgb[0]
                T *= np.exp(-tau)
            assert np.allclose(tab[m, k, :3], C, rtol=0, atol=1e-12)
            assert np.isclose(tab[m, k, 3], T, rtol=0, atol=1e-12)


def test_the_pairs_composite_is_the_rays_march_where_the_layouts_coincide():
    """Along the grid's x axis through a 16^3 grid (two blocks of 8 voxels along the ray, world box [-1, 1]^3,
    h = 1/8) a ray from x = -3 runs 1 world unit in each block; at f = 2 the chord of each block is 16
    segments of h/2 exactly, the same segments ``march_ref`` takes from the box's entry (32 of h/2), so the
    front-to-back composite of the two chords' pairs, with the background behind, is ``march_ref``'s C + T bg
    to rounding (1e-12). Random data (a fixed seed: a hard input's exact layout, not a random test), four
    rays at y, z off the cell centres."""
    bench = _bench()
    rng = np.random.default_rng(240)
    data = rng.uniform(0.0, 1.0, (16, 16, 16)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data, scale=3.0)))
    assert np.isclose(grid.voxel_length, 0.125)
    yz = np.array([[0.1, -0.3], [-0.77, 0.41], [0.5, 0.55], [-0.2, -0.9]])
    o = np.c_[np.full(4, -3.0), yz]
    d = np.tile([1.0, 0.0, 0.0], (4, 1))
    M = np.asarray(grid.to_local, np.float64)
    a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
    hit, tn, tf_ = unit_box_interval_ref(a, b)
    assert hit.all() and np.allclose(tn, 2.0) and np.allclose(tf_, 4.0)
    tin, tout, blk = bench.block_walk(grid, a, b, tn, tf_, hit)
    assert (blk >= 0).sum(1).tolist() == [2, 2, 2, 2]
    opts = RaycastOptions(tf=TF, termination=0.0, samples_per_voxel=2.0, empty_space_skipping=False)
    tab, cnt = bench.block_tables(grid, opts, a, b, np.repeat(np.arange(4), 2), tin[:, :2].ravel(),
                                  tout[:, :2].ravel(), [2.0])
    assert cnt.ravel().tolist() == [16] * 8
    bg = np.array([0.1, 0.1, 0.12])
    pix = bench.composite(tab[:, 0].reshape(4, 2, 4), np.ones((4, 2), bool), bg)
    C, T = march_ref(grid, opts, o, d)
    assert np.allclose(pix, C + T[:, None] * bg, rtol=0, atol=1e-12)


def test_a_skipped_block_sees_nothing_and_the_bound_holds_at_every_voxel(rng):
    """:func:`block_max_alpha` (the chords it marks empty cost no sample and keep C = 0, T = 1) is the TF's
    largest opacity over the block's data range, so at every voxel a block's samples read it is at least the
    voxel's opacity; a block whose values all lie under the TF's first opaque node (0.3: alpha 0 on [0, 0.3])
    gets exactly 0, and one whose range contains the node at 0.5 gets at least alpha(0.5) = 0.4. Random data
    in [0, 0.25] on 32^3 with block (1, 1, 1) lifted to [0.45, 0.55] (a block's stencil reaches a voxel past
    each face, so only blocks with an index 3 are clear of it)."""
    from rcq.march.skip import BLOCK

    bench = _bench()
    data = rng.uniform(0.0, 0.25, (32, 32, 32)).astype(np.float32)
    data[8:16, 8:16, 8:16] = rng.uniform(0.45, 0.55, (8, 8, 8))
    grid = find_grid(mi.load_dict(grid_scene(data, scale=3.0)))
    opts = RaycastOptions(tf=TF)
    amax = bench.block_max_alpha(grid, opts).reshape(4, 4, 4)
    _, alpha = TF.eval_ref(data.astype(np.float64).ravel())
    alpha = alpha.reshape(data.shape)
    for bz in range(4):
        for by in range(4):
            for bx in range(4):
                sl = tuple(slice(max(0, i * BLOCK - 1), i * BLOCK + BLOCK + 1) for i in (bz, by, bx))
                assert alpha[sl].max() <= amax[bz, by, bx] + 1e-12
    assert amax[1, 1, 1] >= 0.4
    far = [(3, 3, 3), (0, 3, 0), (3, 1, 1)]  # no voxel of their stencils is lifted
    assert all(amax[c] == 0.0 for c in far), [amax[c] for c in far]
    assert all(amax[c] > 0.0 for c in [(0, 0, 0), (2, 2, 2), (1, 2, 0)])  # each reaches a lifted voxel


def test_the_per_block_oracle_spends_its_budget_where_a_sample_buys_the_most():
    """The per-block oracle's rule (``lagrange_levels``): each block takes the rate that minimises n + lambda
    E, lambda per ray the least (by bisection) whose summed E meets the target. Two blocks of one ray, three
    rates with costs 1, 2, 4 each; block 0's errors 8, 2, 0 and block 1's 0.5, 0.25, 0 (units of the target's
    scale). With a budget of 1: every choice whose sum is <= 1 is (0, 2) + (1, any): block 0 must reach its
    finest rate (cost 4), block 1 may stay at its coarsest (cost 1): 5 samples, error 0.5. With a budget of
    3: block 0 at its middle rate (2) and block 1 at its coarsest (0.5): 2.5 <= 3, cost 3, the cheapest of
    the nine choices that meet it (by enumeration below). A second ray with no error anywhere takes the
    coarsest rates."""
    bench = _bench()
    cost = np.array([[[1.0, 2.0, 4.0], [1.0, 2.0, 4.0]], [[1.0, 2.0, 4.0], [1.0, 2.0, 4.0]]], np.float32)
    E = np.array([[[8.0, 2.0, 0.0], [0.5, 0.25, 0.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]], np.float32)
    for budget, want in ((1.0, [2, 0]), (3.0, [1, 0])):
        lv = bench.lagrange_levels(cost, E, np.array([budget, budget]))
        assert lv[0].tolist() == want, (budget, lv)
        assert lv[1].tolist() == [0, 0]
        best = min((cost[0, 0, i] + cost[0, 1, j], (i, j)) for i in range(3) for j in range(3)
                   if E[0, 0, i] + E[0, 1, j] <= budget)
        assert list(best[1]) == want
