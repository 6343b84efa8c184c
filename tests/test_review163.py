r"""review163: the environment's single-scattering noise no longer depends on where the scene is.

A user renders a scattering medium under a sky (physical mode, albedo 0.8, a ``constant`` environment, a sun and a
point light), then the same scene translated by 1000 (camera, medium shape, grid, the point light; a sun and a sky
have no position), or moved by one float32 ulp (a finite difference in a position, an A/B comparison). Each march
sample's random stream, from which the environment's directions are drawn, was seeded by a hash of its world point's
float bits (``point_rng``): the translated scene drew other directions everywhere and rendered another noise
realization, pixels 4.0e-2 apart at 16x16, 4 spp, where the means agree. Now the state is TEA of the ray's seed and
the sample's name along its ray, (piece, segment index) (:func:`rcq.march.scatter.sample_rng`), which the adjoint's
replay has too: the two renders differ by what float32 rounds differently at 1000, 9.0e-6 here, within the bound
derived below (4.5e-3); before, 4.0e-2. Numbers measured on llvm_ad_rgb.

**The bound.** The scene is built so that float32 rounds its positions alike wherever possible: the camera origin
(1.25, 1.5, 3.5) + s (its rays start there: a near clip of 1e-8, :data:`NEAR_CLIP`), the point light at (2.5, 2, 3)
+ s, the grid's box [-1, 1]^3 + s and its ``to_local`` (scale 1/2, offset -(s - 1) / 2) are exact in float32 and
float64 for s = 0, 1000 and 1000 + 2^-14 (one ulp of 1000), and the camera's ``to_world`` is ``translate(s) @
look_at(...)``, whose rotation is the same float32 numbers for every s, so the camera rays' directions are the same
bits. Then:

* the camera rays' unit-cube origin ``M o`` in float64 is the same number for every s (each term exact), so is their
  box interval; the entry point ``a_0`` (:func:`rcq.march.intervals.point_at`) is formed in float64 (``x = o + t_0
  d`` rounded at 1000 to 5.7e-14) and rounded once to float32: the same, but where the two float64 values straddle a
  float32 rounding boundary, one ulp (at most 2^-24 of the unit cube, per coordinate). The camera march's segments
  are cut on ``[0, t_1 - t_0]``: the same. So each camera sample lies within :math:`\epsilon_c = \sqrt3\cdot 4\cdot
  2^{-24}\cdot 2` world units of its twin (two such ulps and the two sums' roundings, times the box side 2);
* a sample's world point ``x = fma(d, t, o_0)`` (the shadow rays' start), ``o_0`` the entry rounded to float32, is
  rounded twice at the scene's magnitude: within half an ulp of its coordinates twice, :math:`2\cdot 2^{-15}` per
  coordinate at 1000 (its coordinates are in [999, 1001], float32's ulp there 2^-14), :math:`2\cdot 2^{-23}` at the
  origin (coordinates below 4). The shadow ray's unit-cube origin (:func:`rcq.march.scatter._shadow_frame`, float64
  rounded once) and its samples ``a + b t`` (``b`` the same bits) add two roundings of numbers in [0, 1]:
  :math:`2\cdot 2^{-25}` of the unit cube per coordinate, :math:`2^{-23}` world. So each shadow sample lies within
  :math:`\epsilon_s = \sqrt3\,(e_1 + e_2)`, :math:`e = 2\,h(s) + 2^{-23}`, ``h(s)`` half float32's ulp at the
  scene's magnitude, of its twin;
* every shadow ray's segments are the same but its last one or two, which lie within a shadow step (h / 2, h = 1/8,
  the voxel's side) of where it leaves the box or the sphere, where sigma_t is 0 (the outer three layers of voxels
  are 0: sigma_t is 0 within 2.5 h of the faces, and beyond R + h sqrt3 = 0.77 of the centre, inside the sphere of
  radius 0.875);
* the same sample gets the same random numbers (the fix), so the same directions :math:`\omega_k` (``sample_hg`` of
  the same ``wi`` and the same u) with the same weights (a constant sky sampled by the phase function: each weight L
  / K exactly).

sigma_t is trilinear, so its world gradient is bounded by :math:`\mathrm{Lip} = \sqrt{\sum_i D_i^2}/h`, D_i the
data's largest difference between neighbours along axis i (each partial derivative is a weighted mean of such
differences over h). A shadow ray's optical depth :math:`\tau = s\sum_k \sigma(p_k)\ell_k` then changes by at most
:math:`\Delta\tau = s\,\mathrm{Lip}\,\epsilon_s\,\ell_{max} + s\,\ell_{max}\,2\delta_\sigma` (``scale`` s = 3;
:math:`\ell_{max}` the longest length of segments whose sigma_t can be nonzero: the support of the trilinear blob
lies in the ball of radius R + h sqrt3, R = 0.55 the blob's radius, plus a segment at either end;
:math:`\delta_\sigma` = 1e-6 the float32 lookup's rounding, taken at other points), and its transmittance by at most
that (:math:`|e^{-a} - e^{-b}| \le |a - b|`). The source :math:`J = \varpi(\sum_l p_l E_l T_l + \sum_k W_k T_k)`
changes by :math:`|\Delta J| \le \varpi(p_{max}E + L_{env})\Delta\tau`, :math:`p_{max} = (1+g)/(4\pi(1-g)^2)` the HG
phase function's largest value. The point light's share: ``P - x`` is exact at 1000 (Sterbenz) but for x's own
change, so its direction turns by at most 2 eps / r and its irradiance I / r^2 changes by 2 eps / r relatively (r at
least the light's distance to the box); its shadow ray's samples, at most the box's diagonal away, move by that turn
times their distance besides, and HG's value by its largest slope times the turn. A pixel :math:`L = \sum_i
T_i\alpha_i J_i + T_N L_{env}` changes by at most :math:`(1 - T_N)\max|\Delta J|` through the sources, plus
:math:`\max(J, L_{env})\sum_m|\Delta\tau_m|` through the camera's own depths (each :math:`|\partial
L/\partial\tau_m| \le \max(J, L_{env})`), :math:`\sum_m|\Delta\tau_m| \le s\,(\mathrm{Lip}\,\epsilon_c +
2\delta_\sigma)\,\ell_{max}`, and the compositing's float32 rounding of other inputs (1e-5). 4.5e-3 in all from the
origin to 1000 (8.9e-3 between two scenes at 1000); the renders differ by 9.0e-6 (0 to 1000) and 8.2e-5 (one ulp at
1000).
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

N = 16  # voxels a side; the grid fills [-1, 1]^3 + s
R = 0.55  # the blob's radius (world)
SCALE, ALBEDO, G = 3.0, 0.8, 0.3
SUN, SKY = 3.0, 1.0  # the sun's largest channel of irradiance; the sky's radiance
LAMP, LAMP_AT = 4.0, (2.5, 2.0, 3.0)  # a point light's intensity and position (+ s)
ONE_ULP_AT_1000 = 2.0 ** -14
#: the camera's near clip: Mitsuba 3.9.1's perspective camera starts its rays at the near plane (``ray.o +=
#: ray.d * near_t``, src/sensors/perspective.cpp), which float32 rounds at the camera's magnitude; at 1e-8 the
#: offset (near_t at most 1.2e-8 here) is below half an ulp of every coordinate of the camera (at least 1.25):
#: the rays start at the camera's position itself, exact at every s
NEAR_CLIP = 1e-8


def _data() -> np.ndarray:
    c = -1 + 2 * (np.arange(N) + 0.5) / N
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.maximum(0.0, 1.0 - (x * x + y * y + z * z) / R ** 2).astype(np.float32)


def _scene(s: float, shape: str = "cube", res: int = 16, spp: int = 4, dx: float = 0.0):
    """The scene translated by (s, s, s); ``dx``: the medium alone (its shape and grid) moved by dx along x besides."""
    T = mi.ScalarTransform4f().translate([s, s, s])
    M = mi.ScalarTransform4f().translate([s + dx, s, s])
    medium = {"type": "heterogeneous", "albedo": ALBEDO, "scale": SCALE, "phase": {"type": "hg", "g": G},
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                          "to_world": M @ mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}
    body = ({"type": "cube", "to_world": M} if shape == "cube" else
            {"type": "sphere", "center": [s + dx, s, s], "radius": 0.875})
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "jitter": True},
        "sensor": {"type": "perspective", "fov": 40, "near_clip": NEAR_CLIP,
                   "to_world": T @ mi.ScalarTransform4f().look_at(origin=[1.25, 1.5, 3.5], target=[0, 0, 0],
                                                                  up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "medium_shape": {**body, "bsdf": {"type": "null"}, "interior": medium},
        "sun": {"type": "directional", "direction": [-0.5, -1, -0.3],
                "irradiance": {"type": "rgb", "value": [SUN, 2.8, 2.5]}},
        "lamp": {"type": "point", "position": [c + s for c in LAMP_AT], "intensity": LAMP},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [SKY] * 3}}})


def _half_ulp(magnitude: float) -> float:
    return float(np.spacing(np.float32(magnitude))) / 2


#: the camera samples' float32 rounding against their twin's (the module's derivation), world units
EPS_CAMERA = math.sqrt(3) * 4 * 2.0 ** -24 * 2
H = 2.0 / N  # the voxel's side, world units


def _eps_shadow(s1: float, s2: float) -> float:
    """How far a shadow ray's samples lie from their twin's by float32 rounding, the scenes at s1 and s2 (each
    scene's largest coordinate is its box's far face, |s| + 1)."""
    return math.sqrt(3) * sum(2 * _half_ulp(abs(s) + 1.0) + 2.0 ** -23 for s in (s1, s2))


def _bound(s1: float, s2: float) -> float:
    """The largest change of a pixel between the scene at s1 and at s2 (the module's derivation)."""
    return _bound_for(_eps_shadow(s1, s2), EPS_CAMERA)


def _bound_for(eps_s: float, eps_c: float) -> float:
    """The largest change of a pixel where the shadow rays' samples move by at most ``eps_s`` against the medium
    and the camera's by at most ``eps_c`` (world units), the random numbers the same."""
    data = _data().astype(np.float64)
    h = H
    D = [np.abs(np.diff(data, axis=a)).max() for a in range(3)]
    lip = math.sqrt(sum(d * d for d in D)) / h
    l_max = 2 * (R + h * math.sqrt(3)) + 2 * h
    d_sigma = 1e-6
    d_tau = SCALE * (lip * eps_s + 2 * d_sigma) * l_max
    p_max = (1 + G) / (4 * math.pi * (1 - G) ** 2)
    # the lamp: P - x is exact (Sterbenz) but for x's own change, so its direction turns by at most 2 eps / r and
    # its E = I / r^2 changes by 2 eps / r relatively, r >= r_min (the lamp to the box); the shadow ray's samples,
    # up to the box's diagonal away, move by that turn times their distance besides; HG's slope at most dp_max
    r_min = float(np.linalg.norm(np.maximum(np.abs(LAMP_AT) - 1.0, 0.0)))
    turn = 2 * (eps_s + math.sqrt(3) * 2.0 ** -22) / r_min  # (and P - x's rounding at the origin, below 4)
    E_max = LAMP / r_min ** 2
    dp_max = 3 * G * (1 - G * G) / (4 * math.pi * (1 - G) ** 5)
    d_tau_lamp = SCALE * (lip * (eps_s + 2 * math.sqrt(3) * turn) + 2 * d_sigma) * l_max
    d_lamp = p_max * E_max * d_tau_lamp + p_max * E_max * (turn + 1e-6) + dp_max * turn * E_max
    d_J = ALBEDO * ((p_max * SUN + SKY) * d_tau + d_lamp)
    J_max = ALBEDO * (p_max * (SUN + E_max) + SKY)
    camera = max(J_max, SKY) * SCALE * (lip * eps_c + 2 * d_sigma) * l_max
    return d_J + camera + 1e-5


def _render(s: float, shape: str = "cube", seed: int = 3) -> np.ndarray:
    return np.array(mi.render(_scene(s, shape), seed=seed), np.float64)


def test_the_scene_is_exact_in_float32_where_the_bound_says():
    # The derivation's premises: the camera origin, the lamp, the box and the grid's placement are exact at every s
    # used, the camera rays' directions are the same bits and their origins the camera's position exactly, the outer
    # three layers of voxels are 0 on all six faces, and the nonzero voxels' centres lie within the ball of radius R.
    for s in (0.0, 1000.0, 1000.0 + ONE_ULP_AT_1000):
        for c in (1.25, 1.5, 3.5, -1.0, 1.0) + LAMP_AT:
            assert float(np.float32(s + c)) == s + c
        sc = _scene(s)
        m = np.array(mi.traverse(sc)["medium_shape.interior_medium.sigma_t.data"].shape)
        assert tuple(m) == (N, N, N, 1)
    # the camera rays: the same directions, bit for bit, and origins exactly s apart
    rays = {}
    for s in (0.0, 1000.0):
        sensor = _scene(s).sensors()[0]
        u = np.linspace(0.01, 0.99, 257, dtype=np.float32)
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(mi.Float(u), mi.Float(u[::-1].copy())), mi.Point2f(0.5, 0.5))
        rays[s] = (np.array(ray.o), np.array(ray.d))
    np.testing.assert_array_equal(rays[0.0][1], rays[1000.0][1])
    np.testing.assert_array_equal(rays[0.0][0] + 1000.0, rays[1000.0][0])
    data = _data()
    for axis in range(3):
        assert not np.take(data, [0, 1, 2, N - 3, N - 2, N - 1], axis=axis).any()
    c = -1 + 2 * (np.arange(N) + 0.5) / N
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    assert np.sqrt(x * x + y * y + z * z)[data > 0].max() < R
    assert data.max() > 0.9
    assert 1000.0 + ONE_ULP_AT_1000 == float(np.nextafter(np.float32(1000.0), np.float32(2000.0)))


# slow tier (session 35): [translated by 1000-sphere] and [moved by one ulp at 1000-cube]; the default run keeps each
# shape and each move once, in [translated by 1000-cube] and [moved by one ulp at 1000-sphere]
_MOVES = {"translated by 1000": (0.0, 1000.0), "moved by one ulp at 1000": (1000.0, 1000.0 + ONE_ULP_AT_1000)}
_MOVES_KEPT = {("translated by 1000", "cube"), ("moved by one ulp at 1000", "sphere")}


@pytest.mark.parametrize("s1, s2, shape", [
    pytest.param(*_MOVES[m], shape, id=f"{m}-{shape}", marks=() if (m, shape) in _MOVES_KEPT else pytest.mark.slow)
    for m in _MOVES for shape in ("cube", "sphere")])
def test_a_translated_scene_renders_the_same_image_to_float32_rounding(shape, s1, s2):
    """A user renders the scene, then the same scene translated by 1000 (or moved by one float32 ulp there). Before,
    every march sample drew its environment directions from its world point's bits: the images were two noise
    realizations, 4.0e-2 apart (the cube, 0 to 1000; 3.9e-2 for one ulp; the sphere 4.7e-2 and 3.4e-2), the means
    0.97285 and 0.97262. Now the same samples draw the same numbers: 9.0e-6 apart (one ulp at 1000: 8.2e-5; the
    sphere 1.5e-5 and 8.0e-5), within the derived bound of 4.5e-3 (8.9e-3 between two scenes at 1000; the
    sphere's pieces, walked in float64 from the same float32 rays, are the same too). Another seed's render is over
    3 times the bound away."""
    a, b = _render(s1, shape), _render(s2, shape)
    bound = _bound(s1, s2)
    diff = np.abs(a - b).max()
    print(f"{shape}, {s1} -> {s2}: max |diff| {diff:.3g}, bound {bound:.3g}, means {a.mean():.6f} {b.mean():.6f}")
    assert diff <= bound, (diff, bound)
    # the test can tell: another seed's noise (a redraw, as before) is far over the bound
    other = np.abs(_render(s1, shape, seed=4) - a).max()
    assert other > 3 * bound, (other, bound)


# -- medium_box's frame, kept with the grid's box ---------------------------------------------------------------


def _homogeneous_scene(x: float = 0.0):
    """A homogeneous sphere of sigma_t 2 (albedo 0.8, HG 0.3) at (x, 0, 0) under a sun and a sky: its box is its
    shape's (``shape_bbox``), read by ``medium_box`` at the camera's pieces and at every shadow march."""
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 16.0},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[1.25, 1.5, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 2}},
        "ball": {"type": "sphere", "to_world": mi.ScalarTransform4f().translate([x, 0, 0]).scale(0.8),
                 "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "albedo": 0.8, "sigma_t": 2.0, "phase": {"type": "hg", "g": 0.3}}},
        "sun": {"type": "directional", "direction": [-0.5, -1, -0.3], "irradiance": 3.0},
        "env": {"type": "constant", "radiance": 1.0}})


def test_a_homogeneous_mediums_box_is_read_once_per_grid_and_again_where_its_shape_moves(monkeypatch):
    """A user renders a homogeneous sphere under a sun and a sky frame after frame, then moves it by
    ``params.update()`` of its ``to_world``. Before, ``medium_box`` read the sphere's box (``shape_bbox``) and built
    its float64 unit frame at every call (the camera's pieces, the sun's and the sky's shadow marches): 10 reads a
    frame, every frame, measured. Now the frame is kept with the renderer's grid: 2 reads in the first frame, 0 in the
    next; the moved sphere makes a new grid (its box is in the grid's key), whose frame is read again, and
    the frame renders as a scene loaded with the sphere there (bit for bit)."""
    import rcq.march.extent as extent

    reads = []
    real = extent.shape_bbox
    monkeypatch.setattr(extent, "shape_bbox", lambda sh: reads.append(sh) or real(sh))

    def frame(scene):
        reads.clear()
        img = np.array(mi.render(scene, seed=2))
        print("shape_bbox reads", len(reads))
        return img, len(reads)

    scene = _homogeneous_scene()
    _, first = frame(scene)
    _, second = frame(scene)
    assert first >= 1 and second == 0, (first, second)
    params = mi.traverse(scene)
    params["ball.to_world"] = mi.ScalarTransform4f().translate([0.3, 0, 0]).scale(0.8)
    params.update()
    moved, third = frame(scene)
    assert third >= 1
    fresh = np.array(mi.render(_homogeneous_scene(0.3), seed=2))
    np.testing.assert_array_equal(moved, fresh)
    assert np.abs(moved - frame(_homogeneous_scene())[0]).max() > 0.05  # the move shows


def test_the_diagonal_slab_test_is_the_full_products_bits(rng):
    """``medium_box``'s float64 slab test now forms the ray's unit-frame origin and direction from the box's diagonal
    map alone (``o_i s_i + c_i``, ``d_i s_i``) where it traced the 4x4 product of
    :func:`rcq.march.intervals.local_ray64` (``o_0 M_i0 + o_1 M_i1 + o_2 M_i2 + M_i3``, off-diagonal M zero): a third
    of the float64 operations, the same t's bit for bit, boxes at the origin and far from it, rays parallel to an
    axis (zero components, -0 too) and starting on the box's corner."""
    from rcq.march import extent
    from rcq.march.intervals import local_ray64

    n = 20000
    for lo, hi in [((-1.0, -1, -1), (1.0, 1, 1)), ((999.0, 998.7, 1000.1), (1001.3, 1000.0, 1002.0)),
                   ((0.0, 0, 0), (1.0, 2, 3)), ((-0.3, 1e4, -5e3), (0.7, 1e4 + 2.6, -4e3))]:
        lo, hi = np.array(lo), np.array(hi)
        o = ((lo + hi) / 2 + rng.normal(size=(n, 3)) * (hi - lo)).astype(np.float32)
        d = rng.normal(size=(n, 3))
        d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        d[:500, 0] = 0.0
        d[500:1000, 1] = -0.0
        d[1000:1100, :2] = 0.0
        o[2000:2100] = lo.astype(np.float32)
        o[2100:2200, 0] = 0.0
        ray = mi.Ray3f(mi.Point3f(*o.T), mi.Vector3f(*d.T))
        to_local = np.eye(4)
        to_local[:3, :3] = np.diag(1.0 / (hi - lo))
        to_local[:3, 3] = -lo / (hi - lo)
        _, _, t_in, t_out = local_ray64(to_local, ray.o, ray.d)
        new_in, new_out = extent._box_interval(lo, hi, ray, True)
        for a, b in ((t_in, new_in), (t_out, new_out)):
            a, b = np.array(a, np.float64), np.array(b, np.float64)
            assert np.isfinite(a).sum() > n // 4  # rays that hit
            np.testing.assert_array_equal(a.view(np.uint64), b.view(np.uint64))


def test_a_medium_moved_by_one_ulp_draws_the_same_noise():
    """A user moves the medium alone (its sphere and its grid) by one float32 ulp of its coordinates, 2^-23 along x
    (a finite difference in its position), the camera and the lights where they were. Before, the camera's samples,
    now an ulp off in the medium's frame, hashed other bits: the image was another noise realization, 4.4e-2 apart
    (16x16, 4 spp). Now each sample keeps its (piece, j) and its numbers: 3.0e-7 apart, within the bound of the
    module's derivation (1.35e-4, mostly its float32 allowances) with the samples moved against the medium by the
    move itself and the shift of the piece's entry along the ray: delta (1 + 1 / cos), cos >= sqrt(1 - (r_s /
    0.875)^2) for a ray that reaches the blob's support (r_s = R + h sqrt3; rays that do not meet only sigma_t = 0
    and are unchanged), plus float32's rounding of the points at the origin. Another seed is over 100 times the
    bound away."""
    delta = 2.0 ** -23
    assert float(np.float32(-1.0 + delta)) == -1.0 + delta  # the grid's corner moves exactly
    a = np.array(mi.render(_scene(0.0, "sphere"), seed=3), np.float64)
    b = np.array(mi.render(_scene(0.0, "sphere", dx=delta), seed=3), np.float64)
    r_s = R + H * math.sqrt(3)
    shift = delta * (1 + 1 / math.sqrt(1 - (r_s / 0.875) ** 2))
    bound = _bound_for(shift + _eps_shadow(0.0, 0.0), shift + EPS_CAMERA)
    diff = np.abs(a - b).max()
    print(f"medium moved by {delta:.3g}: max |diff| {diff:.3g}, bound {bound:.3g}")
    assert diff <= bound, (diff, bound)
    assert np.abs(np.array(mi.render(_scene(0.0, "sphere"), seed=4), np.float64) - a).max() > 100 * bound
