"""Empty-space skipping: the same image bit for bit, fewer samples."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import load_scene, render
from rcq.march.skip import _block_extrema, empty_blocks
from rcq.options import RaycastOptions
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene, scene_path


def _render(scene, skip):
    r = scene.integrator().renderer
    r.set_options(empty_space_skipping=skip)
    r.count_samples = True
    img = render(scene, seed=2)
    return img, float(dr.sum(r.last_steps)[0])


#: the configurations the iso scene's skipping is checked in (tests/march/test_every_gap.py takes them too)
ISO_CASES = [
    {"order": "post"},
    {"order": "post", "shading": "phong"},
    {"order": "pre"},
    {"order": "pre", "options": {"interpolation": "goss", "compositing": "back_to_front"}},
    {"order": "post", "options": {"accumulation_bits": 12}},
    {"order": "post", "options": {"jitter": True}},
    {"order": "preintegrated"},
    {"order": "preintegrated", "options": {"compositing": "back_to_front", "jitter": True}},
]


# slow tier (session 35): [d2] (pre), [d5] (post, jitter), [d6] (preintegrated, 0.7 s cold); the default run keeps
# pre's skipping in [d3] (with Goss and back to front), jitter's and preintegrated's in [d7] (with back to front)
@pytest.mark.parametrize("d", [pytest.param(d, marks=pytest.mark.slow) if i in (2, 5, 6) else d
                               for i, d in enumerate(ISO_CASES)], ids=[f"d{i}" for i in range(len(ISO_CASES))])
def test_skipping_changes_no_bit(d):
    scene = load_scene(scene_path("iso.xml"), res="48", **{k: v for k, v in d.items() if k != "options"})
    if "options" in d:
        scene.integrator().set_options(**d["options"])
    full, n_full = _render(scene, False)
    skipped, n_skip = _render(scene, True)
    assert np.array_equal(full, skipped)
    assert n_skip < 0.8 * n_full  # the torus leaves most blocks empty


def test_physical_mode_skips_exact_zeros(rng):
    data = np.zeros((64, 64, 64), np.float32)
    data[28:36, 24:40, 30:34] = rng.uniform(0.5, 2, (8, 16, 4))
    scene = mi.load_dict(grid_scene(data, env=[1, 1, 1], scale=3.0,
                                    integrator={"type": "raycast", "termination": 0.0}))
    full, n_full = _render(scene, False)
    skipped, n_skip = _render(scene, True)
    assert np.array_equal(full, skipped) and n_skip < 0.7 * n_full


def test_block_extrema_are_exact_over_the_block_and_its_border(rng):
    # Block b along an axis of length L holds voxels [bk, bk + k); its
    # samples read voxels bk - 1 .. bk + k (clamped): the bounds must be the
    # extrema over exactly that box, for ragged last blocks and any k.
    for shape in [(10, 9, 17), (1, 1, 1), (8, 8, 8), (9, 16, 3), (33, 7, 25)]:
        for k in (1, 2, 4, 8):
            v = rng.uniform(0, 1, shape)
            mn, mx = _block_extrema(v, k)
            assert mn.shape == tuple(-(-n // k) for n in shape)
            for idx in np.ndindex(mn.shape):
                box = tuple(slice(max(b * k - 1, 0), min(b * k + k + 1, n)) for b, n in zip(idx, shape, strict=True))
                assert mn[idx] == v[box].min() and mx[idx] == v[box].max()


def test_blocks_are_conservative_for_the_window():
    scene = load_scene(scene_path("layers.xml"))
    grid = find_grid(scene)
    empty = empty_blocks(grid, scene.integrator().options)
    # Values 2(i+j)+1: a block and its border hold a range of values; it may
    # be skipped only if [69.2, 70.8] lies outside that range.
    mn, mx = _block_extrema(grid.data.astype(np.float64), 8)
    touches = (mx >= 69.2) & (mn <= 70.8)
    assert not np.any(empty & touches)
    assert np.any(empty)
    assert RaycastOptions().empty_space_skipping  # on by default


def test_preintegrated_zero_corner_is_tight_and_safe(rng):
    from rcq.march.skip import _zero_corner
    from rcq.optics.transfer import LinearTF
    from rcq.volume.preintegrate import PreintegrationTable

    tf = LinearTF(np.array([[0, 0, 0, 0, 0], [0.3, 0, 0, 0, 0], [1, 1, 1, 1, 0.8]]))
    table = PreintegrationTable(tf, 0.0, 1.0, 256, 0.5)
    thr = _zero_corner(table)
    step = 1.0 / 255
    # Entries up to 0.3 hold no opacity: the corner ends one or two entries below it.
    assert 0.3 - 3 * step < thr < 0.3
    # Every segment with both ends below the threshold looks up exactly 0 ...
    v = rng.uniform(0, thr, (2, 20000)).astype(np.float32)
    v[:, :100] = np.float32(thr)
    _, alpha = table.lookup(mi.Float(v[0]), mi.Float(v[1]))
    assert np.all(np.array(alpha) == 0.0)
    # ... and a segment reaching past 0.3 does not.
    _, alpha = table.lookup(mi.Float(0.1), mi.Float(0.35))
    assert float(alpha[0]) > 0.0


@pytest.mark.parametrize("options", [{}, {"compositing": "back_to_front"}, {"jitter": True},
                                     {"samples_per_voxel": 1.0, "accumulation_bits": 12}])
def test_walk_and_gap_bounds_are_tight_enough(rng, options):
    # Two slabs with empty blocks between and around them. The block bounds
    # give up to half a voxel of slack, so at f = 0.5 (two voxels per
    # segment) a bound off by one segment moves a sample into or out of the
    # slabs: the image would change.
    data = np.zeros((40, 40, 64), np.float32)
    data[:, :, 4:9] = rng.uniform(0.3, 1.0, (40, 40, 5))
    data[:, :, 54:59] = rng.uniform(0.3, 1.0, (40, 40, 5))  # blocks 2 to 5 along x are empty
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.3 0.4",
             "samples_per_voxel": 0.5, "termination": 0.0}
    sensor = {"type": "perspective", "fov": 50,
              "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
              "to_world": mi.ScalarTransform4f().look_at(origin=[3.2, 0.7, 1.1], target=[0, 0, 0], up=[0, 1, 0]),
              "sampler": {"type": "independent", "sample_count": 1}}
    scene = mi.load_dict(grid_scene(data, integrator=integ, env=[0.2, 0.2, 0.2], sensor=sensor))
    scene.integrator().set_options(**options)
    full, n_full = _render(scene, False)
    skipped, n_skip = _render(scene, True)
    assert np.array_equal(full, skipped)
    assert n_skip < 0.8 * n_full


@pytest.mark.parametrize("options", [{}, {"compositing": "back_to_front"}, {"accumulation_bits": 12},
                                     {"jitter": True}])
def test_per_sample_jumps_change_no_bit_and_skip_every_gap(rng, monkeypatch, options):
    # Three slabs across the view: two interior gaps; the walk jumps only the
    # longer, the per-sample jump both. Random values inside the slabs.
    from rcq.march.skip import Skipper

    data = np.zeros((64, 16, 16), np.float32)
    for z0 in (4, 30, 52):
        data[z0:z0 + 6] = rng.uniform(0.2, 1.0, (6, 16, 16))
    sensor = {"type": "orthographic",
              "to_world": mi.ScalarTransform4f().look_at(origin=[0.05, 0.1, 5], target=[0, 0, 0], up=[0, 1, 0])
              @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
              "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    scene = mi.load_dict(grid_scene(data, sensor=sensor, env=[1, 1, 1], integrator={
        "type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.1 0.2 0.4 0.9 0.05; 1 1 0.8 0.3 0.3",
        "termination": 0.0}))
    # the walk's longest gap alone (skip_gaps 1; the default, auto, takes both gaps here: review208)
    scene.integrator().set_options(**options, skip_gaps=1)
    out = {}
    for name, skip, per_sample in (("off", False, False), ("walk", True, False), ("every", True, True)):
        monkeypatch.setattr(Skipper, "per_sample", per_sample)
        out[name] = _render(scene, skip)
    assert np.array_equal(out["off"][0], out["walk"][0]) and np.array_equal(out["off"][0], out["every"][0])
    # Blocks of 8 along z, each reading one voxel beyond: the slabs make blocks 0, 1 | 3, 4 | 6, 7
    # non-empty, 2 and 5 empty (equal gaps). The walk takes 7 of the 8 blocks, the jumps 6: 6/7.
    assert out["every"][1] < 0.9 * out["walk"][1]
    assert out["walk"][1] < 0.95 * out["off"][1]
