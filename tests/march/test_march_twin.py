"""The recorded march against its float64 twin on random rays and grids."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.march.intervals import local_ray, unit_box_interval, unit_box_interval_ref
from rcq.march.march import march
from rcq.march.march_ref import march_ref
from rcq.optics.shade import Light
from rcq.optics.transfer import LevoyTF, LinearTF, WindowTF
from rcq.options import RaycastOptions
from rcq.renderer import make_plan
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene


def _random_rays(rng, n, grid):
    """Rays from a sphere of radius 3 around the box, aimed near its centre."""
    centre = (grid.to_world @ np.array([0.5, 0.5, 0.5, 1.0]))[:3]
    o = rng.normal(size=(n, 3))
    o = centre + 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    target = centre + rng.uniform(-0.8, 0.8, (n, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d


LIGHTS = [Light("directional", (0.3, -1.0, -0.4), (0.8, 0.8, 0.7)),
          Light("point", (2.5, 2.0, 3.0), (6.0, 6.0, 6.0))]
VIEW = (0.0, 0.6, 0.8)


def _run(grid, opts, o, d, lights=(), view=VIEW):
    C, T, steps = march(make_plan(grid, opts, lights, view), mi.Point3f(*o.T.astype(np.float32)),
                        mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
    return (None if C is None else np.array(C, dtype=np.float64).T), np.array(T, dtype=np.float64), \
        np.array(steps, dtype=np.float64)


def _interval_gap(grid, o, d):
    """|t0 - t0_ref| + |t1 - t1_ref|: the kernel's box interval against float64's.

    The kernel's interval comes from its own float32 transform of the ray
    (``local_ray``), so that the rounding of a tiny direction component of a
    ray that runs along a face shows up here.
    """
    _, _, _, tn, tf = local_ray(grid.to_local, mi.Point3f(*o.T.astype(np.float32)),
                                 mi.Vector3f(*d.T.astype(np.float32)))
    M = grid.to_local
    _, tn_ref, tf_ref = unit_box_interval_ref(o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T)
    with np.errstate(invalid="ignore"):
        gap = np.abs(np.maximum(np.array(tn), 0) - np.maximum(tn_ref, 0)) + np.abs(np.array(tf) - tf_ref)
    return np.nan_to_num(gap, nan=0.0, posinf=0.0)


@pytest.mark.parametrize("mode, order, interpolation, shading", [
    ("physical", "post", "trilinear", "none"),
    ("linear", "post", "trilinear", "none"),
    ("window", "post", "trilinear", "none"),
    ("linear", "pre", "trilinear", "none"),
    ("linear", "pre", "goss", "none"),
    ("window", "pre", "goss", "none"),
    ("linear", "post", "trilinear", "phong"),
    ("linear", "pre", "trilinear", "phong"),
    ("linear", "pre", "goss", "phong"),
    ("levoy", "post", "trilinear", "none"),
    ("levoy", "pre", "goss", "phong"),
])
def test_march_matches_twin(rng, mode, order, interpolation, shading):
    shape = tuple(int(s) for s in rng.integers(2, 10, 3))
    data = rng.uniform(0, 1, shape).astype(np.float32)
    T4 = (mi.ScalarTransform4f().rotate(rng.normal(size=3).tolist(), float(rng.uniform(0, 90)))
          .scale(rng.uniform(0.5, 1.5, 3).tolist()))
    grid = find_grid(mi.load_dict(grid_scene(data, to_world=T4, scale=2.0)))
    tf = {
        "physical": None,
        "linear": LinearTF(np.c_[np.linspace(0, 1, 5), rng.uniform(0, 1, (5, 4))]),
        "window": WindowTF(0.4, 0.6, color=(1, 0.5, 0.2), alpha=0.6),
        "levoy": LevoyTF(0.5, radius=1.5, color=(0.9, 0.7, 0.5), alpha=0.8),
    }[mode]
    f = float(rng.choice([0.5, 1.0, 2.7, 8.0]))
    opts = RaycastOptions(order=order, interpolation=interpolation, samples_per_voxel=f,
                          termination=0.0, tf=tf, shading=shading)
    lights = LIGHTS if shading == "phong" else ()
    o, d = _random_rays(rng, 2000, grid)
    C, T, steps = _run(grid, opts, o, d, lights)
    if tf is None:
        sigma_max = grid.scale * float(data.max())
    else:
        alpha_max = 1.0 if mode == "levoy" else float(tf.eval_ref(np.linspace(0, 1, 1001))[1].max())
        sigma_max = -np.log1p(-min(alpha_max, 1 - 1e-7)) / grid.voxel_length
    C_ref, T_ref = march_ref(grid, opts, o, d, lights=lights, view=VIEW)
    # Shaded colours exceed 1: ambient + (diffuse + specular) * irradiance.
    c_max = 1.0
    if shading == "phong":
        E = 0.8 + 6.0 / (3.0 - 1.7) ** 2  # the point light is at least ~1.3 from the box
        c_max = opts.phong.ambient + (opts.phong.diffuse + opts.phong.specular) * E
    # Sources of difference: where the ray meets the box (below), float32
    # sample positions and float32 rounding of the sums. The window TF
    # turns a 1e-6 shift of a value across its edge into a whole sample, so
    # that mode compares the fraction of rays that differ.
    dT = np.abs(T - T_ref)
    if (mode == "window" and order == "post") or mode == "levoy":
        # Levoy's opacity is also a ramp of width r|g|, steep where |g| is small.
        assert np.mean(dT > 1e-4) < 0.01
        assert np.mean(np.abs(C - C_ref).max(axis=1) > 1e-4) < 0.01
    else:
        for err in (dT, None if C is None else np.abs(C - C_ref).max(axis=1)):
            if err is not None:
                # Moving a ray's entry or exit by dt changes its result by at
                # most sigma_max * dt (sigma_max: the largest extinction per
                # world unit; colours <= 1). The kernel's interval carries the
                # float32 rounding of its own ray transform, which for rays
                # running along a face (entry -a/b with a tiny b) is far
                # larger than elsewhere: so the bound is 2e-5 plus twice that.
                gap = _interval_gap(grid, o, d)
                bound = c_max * (2e-5 + 2.0 * sigma_max * gap)
                if shading == "phong":
                    # A shaded colour follows the normal, and the specular term its
                    # shininess-th power: the float32 position error (~1e-6 world at
                    # distance 3) moves the normal by (curvature / |g|) * 1e-6, up to
                    # ~1e-5 on these random grids, and the colour by s times that.
                    bound = bound + c_max * opts.phong.shininess * 3e-5
                assert np.all(err <= bound), np.max(err - bound)
                assert np.quantile(err, 0.99) < 1e-5 * c_max


def test_early_termination_matches_twin(rng):
    data = rng.uniform(0, 1, (6, 6, 6)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data, scale=20.0)))
    opts = RaycastOptions(samples_per_voxel=2.0, termination=0.05)
    o, d = _random_rays(rng, 1000, grid)
    _, T, _ = _run(grid, opts, o, d)
    _, T_ref = march_ref(grid, opts, o, d)
    assert np.mean(np.abs(T - T_ref) > 1e-4) < 0.01
    assert T.min() > 0  # rays stopped: the remaining light is kept, not lost


def test_box_interval_grazing_and_axis_parallel(rng):
    # Axis-parallel rays outside the box in y or z miss it (Mitsuba 3.9.1's
    # BoundingBox3f.ray_intersect reports hits for some of them); rays along
    # faces and edges, and random rays, agree with the twin.
    a = np.array([[0.5, -0.5, 2], [0.5, 0.5, 2], [1.0, 1.0, 2], [0.0, 0.5, 2], [0.5, 2.0, 0.5],
                  [1.0000001, 0.5, 2]])
    b = np.array([[0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, -1], [0, -1, 0], [0, 0, -1.0]])
    r = rng.uniform(-1, 2, (500, 3))
    a = np.r_[a, r]
    b = np.r_[b, rng.normal(size=(500, 3))]
    hit, tn, tf = unit_box_interval(mi.Point3f(*a.T.astype(np.float32)), mi.Vector3f(*b.T.astype(np.float32)))
    hit_ref, tn_ref, tf_ref = unit_box_interval_ref(a.astype(np.float32).astype(np.float64),
                                                    b.astype(np.float32).astype(np.float64))
    hit = np.array(hit)
    assert hit[:6].tolist() == [False, True, True, True, True, False]
    same = hit == hit_ref
    assert np.mean(same) > 0.99  # random rays can graze within float32 rounding
    both = hit & hit_ref
    np.testing.assert_allclose(np.array(tn)[both], tn_ref[both], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.array(tf)[both], tf_ref[both], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("interpolation", ["goss", "trilinear"])
def test_interpolation_twin_on_random_neighbourhoods(rng, interpolation):
    """Resampling of one pre-classified cell: kernel against the float64 formula.

    Includes cells whose eight opacities are all 0 (no division by zero:
    colour 0, opacity 0) and cells with a single opaque corner.
    """
    from rcq.march.march_ref import goss_or_trilinear_ref
    from rcq.volume.classify import pre_classifier

    rgba = rng.uniform(0, 1, (2, 2, 2, 4))
    rgba[..., 3] = np.where(rng.uniform(size=(2, 2, 2)) < 0.5, 0.0, rgba[..., 3])
    cases = [rgba, np.concatenate([rgba[..., :3], np.zeros((2, 2, 2, 1))], -1)]
    one = np.zeros((2, 2, 2, 4))
    one[1, 0, 1] = [1.0, 0.5, 0.25, 1.0]
    cases.append(one)
    for case in cases:
        pre = case.copy()
        if interpolation == "goss":
            pre[..., :3] *= pre[..., 3:]  # the stored, opacity-weighted form
        tex = mi.Texture3f(mi.TensorXf(pre.astype(np.float32)), use_accel=False)
        p = rng.uniform(0.25, 0.75, (500, 3))  # inside the cell between the 8 centres
        c, a = pre_classifier(tex, interpolation)(mi.Point3f(*p.T.astype(np.float32)), None, None)
        c_ref, a_ref = goss_or_trilinear_ref(pre, p, interpolation)
        c = np.array(c).T
        assert np.isfinite(c).all()
        assert np.abs(np.array(a) - a_ref).max() < 1e-6
        # Where the interpolated opacity is tiny the ratio is ill-conditioned
        # in float32; compare where it is above 1e-4.
        ok = a_ref > 1e-4
        assert np.abs(c[ok] - c_ref[ok]).max(initial=0.0) < 1e-4
        if interpolation == "goss":
            assert np.all(c[a_ref == 0] == 0)
