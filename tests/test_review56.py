"""Review 56: numerical stability on hard cases (extreme data, scales, opacities), against the twins and
analytic answers."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import SceneError
from tests.conftest import grid_scene

F32_MAX = float(np.finfo(np.float32).max)


def _error_chain(exc):
    """The messages of an exception and of its causes (mi.render wraps the plugin's error)."""
    out = []
    while exc is not None:
        out.append(str(exc))
        exc = exc.__cause__ or exc.__context__
    return " | ".join(out)


def _render(data, scale=1.0, res=4, **opts):
    integrator = {"type": "raycast", "termination": 0.0, **opts}
    scene = mi.load_dict(grid_scene(np.asarray(data, np.float32), scale=scale, integrator=integrator,
                                    res=(res, res)))
    return np.array(mi.render(scene), dtype=np.float64)


def test_extinction_beyond_float32_is_refused_by_name():
    """A user renders a gridvolume whose values reach float32's largest (3.4028235e38, e.g. a mask written
    as "opaque" = FLT_MAX), or values of 1e38 with the medium's ``scale`` 1e30. Mitsuba's own medium returns
    inf there (a product beyond float32; at FLT_MAX its trilinear weights round up: 481 of 2000 lookups of a
    constant 2^3 grid were inf). Before: the render failed with "the grid as reconstructed disagrees with
    Mitsuba's own gridvolume ... (max differences trilinear/clamp inf, ...); please report this scene",
    which blames rcq's placement of the grid. Now: refused naming the largest value, the scale and the
    bound (FLT_MAX / 2); just below it (1e38 at scale 1) the render is finite and opaque (T = 0)."""
    for value, scale in [(F32_MAX, 1.0), (-F32_MAX, 1.0), (1e38, 1e30), (F32_MAX, 1e-30)]:
        with pytest.raises(Exception) as e:
            _render(np.full((2, 2, 2), value), scale)
        msg = _error_chain(e.value)
        assert "please report" not in msg
        assert "'sigma_t' grid's largest magnitude" in msg and "'scale'" in msg and "1.701e+38" in msg
        assert isinstance(e.value.__cause__, SceneError)
    img = _render(np.full((2, 2, 2), 1e38), 1.0, opacity_aov=True)
    assert np.all(np.isfinite(img))
    assert np.all(img[..., -1] == 1.0)  # every pixel crosses the cube: opaque


def test_pre_classification_reads_each_voxels_own_value():
    """A user classifies first (``order="pre"``) a 13 x 11 x 7 grid whose voxels hold 0, 0.5, the next
    value above 0.5 and 1, with a linear TF that jumps from opacity 0 at 0.5 to 1 at that next value (a
    threshold written as two points). Each voxel's RGBA must be the TF of its own value. Before: the kernel
    looked the voxels up trilinearly at the float32 centres (i + 0.5) / N, which for N not a power of two
    misses i by an ulp and mixes in a neighbour (up to 1.4e-6 on values in [0, 1]): 99 of the 257 voxels of
    0.5 read a little more and were classified opaque (float16: 91 of 263), and rays through them differed
    from march_ref by up to 0.15 in T (a quarter of the rays by more than 1e-5). Now the voxels are read as
    stored: the classified grid equals the twin's (float32, float16; row and bricked lookups), and T is
    within 1.7e-6 of march_ref."""
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.optics.transfer import LinearTF
    from rcq.options import RaycastOptions
    from rcq.renderer import make_plan
    from rcq.volume.classify import classify_voxels, classify_voxels_ref
    from rcq.volume.grid import find_grid
    from rcq.volume.packed import PackedLookup

    rng = np.random.default_rng(5)
    x0 = np.float32(0.5)
    # the next value above 0.5 that each format holds: float32's ulp, float16's 2^-11
    for fmt, x1 in (("float32", np.nextafter(x0, np.float32(1))), ("float16", np.float32(0.5 + 2.0**-11))):
        data = rng.choice([0.0, x0, x1, 1.0], size=(7, 11, 13)).astype(np.float32)
        tf = LinearTF(np.array([[0, 0, 0, 0, 0], [x0, 0, 0, 0, 0], [x1, 1, 0.5, 0.25, 1], [1, 1, 0.5, 0.25, 1]],
                               dtype=np.float64))
        opts = RaycastOptions(order="pre", tf=tf, termination=0.0, samples_per_voxel=2.0)
        grid = find_grid(mi.load_dict(grid_scene(data)), fmt)
        ref = classify_voxels_ref(grid, opts, (), (0.0, 0.0, 1.0))
        assert 0 < np.sum(ref[..., 3] == 1.0) < np.sum(data >= x0)  # both classes present
        for lookup in (grid.lookup, PackedLookup(grid.data, fmt)):
            grid.lookup = lookup
            got = np.array(classify_voxels(grid, opts, (), (0.0, 0.0, 1.0)), dtype=np.float64)
            assert np.array_equal(got[..., 3], ref[..., 3]), (fmt, np.sum(got[..., 3] != ref[..., 3]))
            assert np.abs(got - ref).max() < 1e-7
    data = rng.choice([0.0, x0, np.nextafter(x0, np.float32(1)), 1.0], size=(7, 11, 13)).astype(np.float32)
    tf = LinearTF(np.array([[0, 0, 0, 0, 0], [x0, 0, 0, 0, 0], [np.nextafter(x0, np.float32(1)), 1, 0.5, 0.25, 1],
                            [1, 1, 0.5, 0.25, 1]], dtype=np.float64))
    opts = RaycastOptions(order="pre", tf=tf, termination=0.0, samples_per_voxel=2.0)
    grid = find_grid(mi.load_dict(grid_scene(data)))
    n = 300
    o = np.c_[rng.uniform(-0.95, 0.95, (n, 2)), np.full(n, 5.0)]
    d = np.c_[rng.normal(0, 0.2, (n, 2)), -np.ones(n)]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    _, T, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                    mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    _, T_ref = march_ref(grid, opts, o, d)
    assert np.quantile(np.abs(np.array(T, dtype=np.float64) - T_ref), 0.99) < 1e-5


def test_a_grid_of_values_near_float32s_smallest_normal_is_refused_by_name():
    """A user stores extinction in tiny units (voxels of 0, 1e-45, 1e-40 and 1e-38: float32 subnormals and
    its smallest normals) and brings it to 0.1 per world unit with the medium's ``scale`` 1e37. Mitsuba's
    gridvolume flushes every weight-times-value product below 1.2e-38 to 0, so its own lookups lose whole
    values (it read 0 where the trilinear value was 0.1 after scaling). Before: "the grid as reconstructed
    disagrees with Mitsuba's own gridvolume ... (max differences trilinear/clamp 0.1, ...); please report
    this scene". Now: refused naming the largest magnitude, the floor 2^-106 and the remedy (a power of
    two into the data, out of the scale); the same grid times 2^100 at scale 1e37 / 2^100 renders, finite,
    equal to march_ref within 1e-6 (and a grid with 1.0 besides subnormals is taken, as before)."""
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.options import RaycastOptions
    from rcq.renderer import make_plan
    from rcq.volume.grid import find_grid

    rng = np.random.default_rng(11)
    data = rng.choice([0.0, 1e-45, 1e-40, 1e-38], size=(5, 6, 7)).astype(np.float32)
    with pytest.raises(SceneError) as e:
        find_grid(mi.load_dict(grid_scene(data, scale=1e37)))
    msg = str(e.value)
    assert "please report" not in msg and "largest magnitude is 1e-38" in msg and "2^-106" in msg
    assert "'scale'" in msg
    up = (data.astype(np.float64) * 2.0**100).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(up, scale=1e37 / 2.0**100)))
    opts = RaycastOptions(termination=0.0)
    n = 200
    o = np.c_[rng.uniform(-0.9, 0.9, (n, 2)), np.full(n, 5.0)]
    d = np.tile([0.0, 0.0, -1.0], (n, 1))
    _, T, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                    mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    T = np.array(T, dtype=np.float64)
    _, T_ref = march_ref(grid, opts, o, d)
    assert np.all(np.isfinite(T)) and T.min() < 0.99
    assert np.abs(T - T_ref).max() < 1e-6
    mixed = data.copy()
    mixed[0, 0, 0] = 1.0
    find_grid(mi.load_dict(grid_scene(mixed)))


def test_shading_of_data_whose_gradient_overflows_float32_is_refused_not_nan():
    """A user renders a 6^3 grid of -1e38, 0 and 1e38 (within what a gridvolume holds) with a window TF and
    ``shading="phong"`` under a directional light. The central differences reach 2e38 x 6 / 2 = 6e38,
    beyond float32: a gradient component is inf and the normal g / max|g_i| is inf * 0 = NaN. Before: the
    image held NaN pixels, silently (post and pre alike; a levoy TF, which reads |g|, the same). Now:
    refused naming the option, the data's span and the gradient bound; values of 1e30 render, finite."""
    from rcq.errors import OptionError

    rng = np.random.default_rng(0)
    for top, ok in ((1e38, False), (1e30, True)):
        data = rng.choice([-top, 0.0, top], size=(6, 6, 6))
        for order in ("post", "pre"):
            integrator = {"type": "raycast", "termination": 0.0, "tf": "window", "tf_lo": 0.5 * top,
                          "tf_hi": top, "tf_alpha": 0.5, "shading": "phong", "order": order}
            d = grid_scene(np.asarray(data, np.float32), integrator=integrator, res=(8, 8))
            d["light"] = {"type": "directional", "direction": [0.3, -1.0, -0.5], "irradiance": 1.0}
            scene = mi.load_dict(d)
            if ok:
                img = np.array(mi.render(scene), dtype=np.float64)
                assert np.all(np.isfinite(img)) and img.max() > 0.1
                continue
            with pytest.raises(Exception) as e:
                mi.render(scene)
            assert isinstance(e.value.__cause__, OptionError)
            msg = str(e.value.__cause__)
            assert "shading='phong' needs the data's gradient" in msg and "spanning 2e+38" in msg


def test_preintegration_of_data_spanning_above_1e30_is_not_black():
    """A user renders a 6^3 grid of -1e38, 0 and 1e38 with a window TF [0.5e38, 1e38] and
    ``order="preintegrated"``. The table's lookup scale (N - 1) / span / N was 255 / 2e38 / 256 = 5e-39, a
    float32 subnormal that the backend flushes to 0: every segment read the table's first column (back
    value -1e38: opacity 0). Before: the image was black (max 0) while post gave 0.94. Now the power of
    two 2^64 is taken out of the scale first: the image equals that of the same grid and window times
    2^-100 (values of 8e7, where the scale was normal) within 1e-5, and its max is 0.936."""
    rng = np.random.default_rng(0)
    data = rng.choice([-1e38, 0.0, 1e38], size=(6, 6, 6))
    imgs = []
    for k in (1.0, 2.0**-100):
        integrator = {"type": "raycast", "termination": 0.0, "tf": "window", "tf_lo": 0.5e38 * k,
                      "tf_hi": 1e38 * k, "tf_alpha": 0.5, "order": "preintegrated"}
        scene = mi.load_dict(grid_scene(np.asarray(data * k, np.float32), integrator=integrator, res=(8, 8)))
        imgs.append(np.array(mi.render(scene), dtype=np.float64))
    assert np.all(np.isfinite(imgs[0])) and imgs[1].max() > 0.5
    assert np.abs(imgs[0] - imgs[1]).max() < 1e-5
