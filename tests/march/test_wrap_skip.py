"""Empty-space skipping and order='pre' under wrap_mode repeat and mirror.

The march leaves the grid's box inside a larger cube, where the lookup reads
the wrapped grid; the block bounds cover the wrapped reads and the block
walk maps points beyond the box to their wrapped blocks. The property is
exactness: skipping on renders the image of skipping off, bit for bit.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as renderer_module
from rcq.io.scene import render
from rcq.march import skip
from rcq.march.skip import Skipper, _block_extrema
from rcq.volume.grid import _wrap_ref, trilinear_ref
from rcq.volume.lookup import PAD, ChannelLookup

T = mi.ScalarTransform4f
BOX = T().translate([-1, -1, -1]).scale(2)


def _data(rng, n=(20, 18, 22)):
    """Zero but for two blobs, one touching the faces x = 0 and z = max (where repeat reads across)."""
    z, y, x = n
    data = np.zeros(n, np.float32)
    data[2:9, 5:12, 0:6] = rng.uniform(0.3, 1.0, (7, 7, 6))
    data[z - 6:, 9:15, 12:19] = rng.uniform(0.3, 1.0, (6, 6, 7))
    return data


def _scene(data, wrap, integrator):
    small = T().rotate([0, 0, 1], 25).rotate([1, 0, 0], 15).scale([0.45, 0.4, 0.5]) @ BOX
    sensor = {"type": "perspective", "fov": 45,
              "to_world": T().look_at(origin=[0.6, 3.4, 2.2], target=[0, 0, 0], up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": 28, "height": 28, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    return mi.load_dict({
        "type": "scene", "integrator": integrator, "sensor": sensor,
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}},
        "vol": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                             "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                         "to_world": small, "wrap_mode": wrap}}}})


def _render(scene, skip):
    r = scene.integrator().renderer
    r.set_options(empty_space_skipping=skip)
    r.count_samples = True
    img = render(scene, seed=2)
    return img, float(dr.sum(r.last_steps)[0])


TF = {"tf": "linear", "tf_points": "0 0 0 0 0; 0.1 0 0 0 0; 0.3 0.9 0.5 0.2 0.3; 1 1 1 1 0.9", "termination": 0.0}
CASES = {
    "physical": {"termination": 0.0},
    "post": TF,
    "post, back to front, jitter": {**TF, "compositing": "back_to_front", "jitter": True},
    "post, fixed point": {**TF, "accumulation_bits": 14, "samples_per_voxel": 1.0},
    "pre": {**TF, "order": "pre"},
    "pre, goss": {**TF, "order": "pre", "interpolation": "goss"},
    "preintegrated": {**TF, "order": "preintegrated"},
}


# slow tier (session 34): each case under one wrap mode here, the other mode's in
# tests/march/test_every_gap.py::test_wrap_skipping_with_every_gap (this test's body with every gap skipped, which keeps
# the pairs left out here: physical-repeat, post-mirror, ...), so the default run keeps every case under both modes
@pytest.mark.parametrize("case,wrap", [
    pytest.param(c, w, id=f"{c}-{w}", marks=() if (i + j) % 2 == 1 else pytest.mark.slow)
    for i, c in enumerate(CASES) for j, w in enumerate(("repeat", "mirror"))])
def test_skipping_changes_no_bit_under_wrap(rng, wrap, case):
    scene = _scene(_data(rng), wrap, {"type": "raycast", **CASES[case]})
    assert scene.integrator().renderer.grid(scene).wrap == wrap
    full, n_full = _render(scene, False)
    skipped, n_skip = _render(scene, True)
    assert scene.integrator().renderer.plan(scene).skipper is not None
    assert np.array_equal(full, skipped)
    assert n_skip < 0.8 * n_full  # most blocks are empty
    assert float(np.abs(full).max()) > 0.0


@pytest.mark.parametrize("wrap", ["repeat", "mirror"])
def test_the_clamped_walk_is_detected_under_wrap(rng, wrap, monkeypatch):
    # The same renders with the walk that keeps points beyond the box in the border blocks (clamp's walk)
    # and clamp's bounds: samples in the wrapped copies are dropped, and the image changes.
    scene = _scene(_data(rng), wrap, {"type": "raycast", **TF})
    full, _ = _render(scene, False)

    def clamped(empty, res, wrap):
        return Skipper(empty, res, wrap="clamp")

    clamped_ends = skip._outside_ends
    monkeypatch.setattr(renderer_module, "Skipper", clamped)
    monkeypatch.setattr(skip, "_outside_ends", lambda a, axis, k, wrap="clamp": clamped_ends(a, axis, k))
    scene.integrator().renderer.caches["skip"].clear()
    scene.integrator().renderer.grid(scene).block_bounds.clear()
    wrong, _ = _render(scene, True)
    assert not np.array_equal(full, wrong)


@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
def test_block_extrema_cover_the_wrapped_reads(rng, wrap):
    # Block b along an axis of length L holds voxels [bk, bk + k); its samples read voxels bk - 1 .. bk + k,
    # wrapped as the lookup wraps them (_wrap_ref, the twin's rule): the bounds are the extrema over those.
    # review317: every block that touches the grid's border (first or last along an axis: where the reads wrap)
    # and 100 of the others at random (whose reads do not wrap: one rule for all), in place of every block (5775
    # of them at (33, 7, 25), k = 1; this loop of NumPy calls took 7 s a wrap mode on a loaded machine)
    for shape in [(10, 9, 17), (1, 1, 1), (8, 8, 8), (9, 16, 3), (33, 7, 25)]:
        for k in (1, 2, 4, 8):
            v = rng.uniform(0, 1, shape)
            mn, mx = _block_extrema(v, k, wrap)
            blocks = list(np.ndindex(mn.shape))
            edge = [b for b in blocks if any(i in (0, n - 1) for i, n in zip(b, mn.shape, strict=True))]
            edge_set = set(edge)
            inner = [b for b in blocks if b not in edge_set]
            picked = [inner[i] for i in rng.choice(len(inner), min(100, len(inner)), replace=False)] if inner else []
            for idx in edge + picked:
                axes = [np.unique(_wrap_ref(np.arange(b * k - 1, min(b * k + k, n) + 1), n, wrap))
                        for b, n in zip(idx, shape, strict=True)]
                box = v[np.ix_(*axes)]
                assert mn[idx] == box.min() and mx[idx] == box.max(), (shape, k, idx)


@pytest.mark.parametrize("wrap", ["repeat", "mirror"])
def test_wrapped_channel_lookup_matches_its_twin(rng, wrap):
    # The pre-classified grid's lookup (4 interleaved channels) against the float64 twin far beyond the box.
    rgba = rng.uniform(0, 1, (5, 6, 7, 4)).astype(np.float32)
    padded = np.pad(rgba, ((PAD, PAD),) * 3 + ((0, 0),), mode="edge")
    look = ChannelLookup(mi.Float(padded.ravel()), (7, 6, 5), 4, wrap=wrap)
    u = rng.uniform(-3, 4, (3000, 3))
    u[:4] = [[0, 0, 0], [1, 1, 1], [-1, 0.5, 0.5], [2 + 0.5 / 7, -1.5, 3.0]]
    u32 = u.astype(np.float32)
    got = look.eval(mi.Point3f(*u32.T))
    for c in range(4):
        ref = trilinear_ref(rgba[..., c], u32.astype(np.float64), wrap)
        np.testing.assert_allclose(np.array(got[c], dtype=np.float64), ref, atol=2e-5, err_msg=f"{wrap} {c}")


# slow tier (session 36): [trilinear-mirror] and [goss-mirror] (inside the box mirror reads what clamp reads); the
# default run keeps the pre-classified march under wrap against its twin in [trilinear-repeat] and [goss-repeat],
# mirror's reads beyond the box against the float64 twin in ::test_wrapped_channel_lookup_matches_its_twin
@pytest.mark.parametrize("wrap", ["repeat", pytest.param("mirror", marks=pytest.mark.slow)])
@pytest.mark.parametrize("interpolation", ["trilinear", "goss"])
def test_pre_classified_march_under_wrap_matches_its_twin(rng, wrap, interpolation):
    # order='pre' on a grid whose border voxels differ from the opposite face's: samples within half a voxel
    # of a face read the wrapped neighbour (repeat: the far face). Against march_ref, which resamples the
    # float64 RGBA grid with the twin's wrap rule.
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.options import RaycastOptions
    from rcq.renderer import make_plan
    from rcq.volume.grid import find_grid
    from tests.conftest import grid_scene

    data = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    data[:, :, 0] = 0.05  # x = 0 face faint, x = max face dense: repeat reads one across the other
    data[:, :, -1] = 0.95
    scene = grid_scene(data)
    scene["cube"]["interior"]["sigma_t"]["wrap_mode"] = wrap
    grid = find_grid(mi.load_dict(scene))
    assert grid.wrap == wrap
    opts = RaycastOptions(order="pre", interpolation=interpolation, samples_per_voxel=4.0, termination=0.0,
                          tf="linear", tf_points="0 0.1 0.2 0.9 0.05; 1 1 0.6 0.1 0.8")
    n = 2000
    o = np.c_[rng.uniform(-0.9, 0.9, (n, 2)), np.full(n, 3.0)]
    d = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), -np.ones(n)]
    o[:, 0] = -3.0  # along x mostly: through both x faces
    d[:, 0] = 1.0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    C, Tr, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)),
                     mi.Float(np.inf), True)
    C = np.array(C, dtype=np.float64).T
    o64, d64 = o.astype(np.float32).astype(np.float64), d.astype(np.float32).astype(np.float64)
    C_ref, T_ref = march_ref(grid, opts, o64, d64)
    np.testing.assert_allclose(C, C_ref, atol=1e-4)
    np.testing.assert_allclose(np.array(Tr, dtype=np.float64), T_ref, atol=1e-4)
    # Inside the box mirror reads what clamp reads (voxel -1 is voxel 0; beyond the box it differs, which
    # the channel lookup's twin test covers); under repeat the twin resampling clamped is told apart.
    if wrap == "repeat":
        grid.wrap = "clamp"
        C_clamp, _ = march_ref(grid, opts, o64, d64)
        assert np.abs(C - C_clamp).max() > 1e-2
