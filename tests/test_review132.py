"""review132: single scattering's quadrature error on small grids, and the warning computed from it.

raycast composites a segment of length L as (1 - exp(-sigma L)) J(L/2): exact in the camera's transmittance for a
constant extinction, but the source J (the light scattered towards the camera, the shadow march's transmittance
times the phase function) is taken at the segment's middle. With a = sigma L (the step's optical depth) and b = k L
(the change of the shadow depth along the step), the segment's light is I = J_m a e^{b/2} (1 - e^{-(a+b)})/(a+b)
and raycast's R/I - 1 = -(ab/12 + b^2/24) + O(3): the loss follows the step's optical depth, sigma h / f, not the
number of voxels; at a = b = x it is 1 - sech(x/2) ~ x^2/8. A ray through n voxels at f samples a voxel (N = nf
samples, optical depth tau) has x = tau/N: a 3^3 grid of tau = 4 across at f = 2 has N = 6, x = 2/3, and loses
5.3 % of its scattered light at b = a.

Before, only one-voxel media (homogeneous, or a 1x1x1 grid) were warned of, and only below f = 16; now the warning
follows the step's optical depth (rcq.renderer.scatter_step_error, the target 0.5 %) for every grid.
Measurements: BENCHMARKS.md, "review132".
"""

import math
import warnings

import mitsuba as mi
import numpy as np
import pytest

from rcq.renderer import SCATTER_ERROR_TARGET, _rate_to_say, scatter_samples_per_voxel, scatter_step_error

T = mi.ScalarTransform4f


def _segment_ratio(a: float, b: float, m: int = 200000) -> float:
    """R/I of one segment of unit length, I by the midpoint rule on m pieces (independent of rcq's closed form):
    sigma = a, J(u) = exp(-b (u - 1/2)), R = (1 - e^{-a}) J(1/2) = 1 - e^{-a}."""
    u = (np.arange(m) + 0.5) / m
    exact = np.sum(a * np.exp(-a * u) * np.exp(-b * (u - 0.5))) / m
    return (1.0 - math.exp(-a)) / exact


@pytest.mark.parametrize("x", [0.0625, 0.25, 2.0 / 3.0, 1.5, 4.0])
def test_the_closed_form_is_the_segments_own_ratio(x):
    """The derivation at a = b = x: R/I = 2 e^{x/2} / (e^x + 1) = sech(x/2); checked against a fine numerical
    integral of the segment (200000 pieces), to 1e-6; and its second-order term x^2/8 (ab/12 + b^2/24)."""
    assert abs((1.0 - _segment_ratio(x, x)) - scatter_step_error(x)) < 1e-6
    if x < 0.3:
        assert abs(scatter_step_error(x) / (x * x / 8.0) - 1.0) < x * x / 4.0


@pytest.mark.parametrize("a,b", [(0.1, 0.05), (0.1, 0.3), (0.05, -0.1), (0.2, 0.0)])
def test_the_second_order_term_for_other_shadow_rates(a, b):
    """For b != a (a light whose shadow depth changes at another rate than the ray's own depth), the loss is
    ab/12 + b^2/24 to second order: a sun behind the medium (b < 0) gains at first and loses at b < -2a;
    b = 0 (the source constant along the step) is exact to second order."""
    loss = 1.0 - _segment_ratio(a, b)
    second = a * b / 12.0 + b * b / 24.0
    assert abs(loss - second) < 0.2 * max(abs(second), 1e-4) + 2e-5, (loss, second)


def test_the_rate_that_meets_the_target_is_the_inverse():
    """scatter_samples_per_voxel(sigma h) is the f at which the step's loss is the target: 0.5 % at a step depth of
    2 arccosh(1/0.995) = 0.2004; the sphere of sigma_t 1.5, one voxel of h = 2 across (sigma h = 3), needs 14.97
    and is told 16, the next of the rates users set (1, 1.5, 2, 3, 4, 6, 8, 12, 16, ...)."""
    for sigma_h in (0.25, 3.0, 7.2, 40.0):
        f = scatter_samples_per_voxel(sigma_h)
        assert abs(scatter_step_error(sigma_h / f) - SCATTER_ERROR_TARGET) < 1e-12
    assert abs(scatter_samples_per_voxel(3.0) - 14.969) < 1e-3
    assert [_rate_to_say(v) for v in (1.0, 1.01, 2.49, 3.0, 6.65, 14.98, 16.0, 20.0, 36.0)] == \
        [1.0, 1.5, 3.0, 3.0, 8.0, 16.0, 16.0, 24.0, 48.0]


def _cube(n: int, tau: float, integrator: dict, sun: bool = True, albedo: float = 0.8, res: int = 12):
    """A cube [-1, 1]^3 holding an n^3 grid of ones at scale tau / 2 (optical depth tau across a side), albedo
    0.8, isotropic, under a sky of 1 and (sun) a sun of irradiance 3 from (0.5, 1, 0.3); the camera on
    (0.9, 1.1, 3.4)."""
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "sampler": {"type": "independent"},
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": albedo, "phase": {"type": "isotropic"},
                               "scale": tau / 2.0,
                               "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(np.ones((n, n, n, 1),
                                                                                              np.float32)),
                                           "to_world": T().translate([-1, -1, -1]).scale(2)}}}}
    if sun:
        d["sun"] = {"type": "directional", "direction": [-0.5, -1, -0.3], "irradiance": {"type": "rgb", "value": 3.0}}
    return mi.load_dict(d)


def _said(scene, spp=1, seed=1):
    """(the image mean, the single-scattering warnings raycast gave)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mean = float(np.array(mi.render(scene, spp=spp, seed=seed))[..., :3].mean())
    return mean, [str(w.message) for w in caught if "single scattering" in str(w.message)]


def _volpath(n, tau, sun=True, spp=1024, passes=4):
    """volpath's image mean (single scattering, max_depth 2) over ``passes`` seeds and its standard error."""
    scene = _cube(n, tau, {"type": "volpath", "max_depth": 2}, sun)
    m = [float(np.array(mi.render(scene, spp=spp, seed=1000 + k))[..., :3].mean()) for k in range(passes)]
    return float(np.mean(m)), float(np.std(m, ddof=1) / math.sqrt(passes))


def test_a_3x3x3_grid_at_the_default_rate_is_warned_of_and_its_advice_converges():
    """A user renders a 3^3 constant grid of optical depth 4 across (scale 2 on a cube of side 2) under a sky and
    a sun at raycast's defaults (samples_per_voxel=2): 6 samples cross the cube, each step of optical depth 2/3.
    Before: no warning, and the image 3.7 % darker than volpath's (0.533 against 0.553, z = -33; 8.2 % of the
    scattered light). Now a warning names the 3x3x3-voxel medium, the step's depth (0.667), the loss at b = a
    (5.31 %) and samples_per_voxel=8 (6.65 meets 0.5 %); at 8 there is none, and the image is within 0.5 % of
    volpath's (measured -0.4 % at f = 8, -0.18 % at 16)."""
    vp, se = _volpath(3, 4.0)
    # (samples_per_voxel=2 given: review277 marches a constant grid left at the default at the rate that meets
    # the target, here 8, tests/test_review277.py)
    dark, said = _said(_cube(3, 4.0, {"type": "raycast", "samples_per_voxel": 2}), spp=16)
    assert len(said) == 1 and "3x3x3-voxel medium of 'cube'" in said[0], said
    assert "optical depth of 0.667 where the medium is" in said[0] and "loses about 5.31 %" in said[0], said
    assert "set samples_per_voxel to 8 or more (6.65 meets 0.5 %)" in said[0], said
    fine, quiet = _said(_cube(3, 4.0, {"type": "raycast", "samples_per_voxel": 8}), spp=16)
    assert quiet == [], quiet
    assert dark < vp * 0.975 and dark < vp - 10 * se, (dark, vp, se)
    assert abs(fine / vp - 1.0) < 0.006, (fine, vp, se)


def test_an_8x8x8_grid_is_warned_of_at_2_and_not_at_4_and_a_64_cubed_one_never():
    """The same cube as an 8^3 grid: at f = 2 each step's depth is 0.25 (loss 0.78 % at b = a; measured 0.69 %
    of the image, 1.55 % of the scattered light, z = -4): warned, samples_per_voxel=3 named; at f = 4 (0.195 %)
    none. A 64^3 grid (the size of the demo's and the bundled scenes' grids) at f = 2: a step of depth 0.031,
    loss 0.012 %, no warning (measured 0.03 % from volpath, z = -0.2)."""
    _, said = _said(_cube(8, 4.0, {"type": "raycast", "samples_per_voxel": 2}))  # (given: review277)
    assert len(said) == 1 and "8x8x8-voxel" in said[0] and "samples_per_voxel to 3 or more" in said[0], said
    assert _said(_cube(8, 4.0, {"type": "raycast", "samples_per_voxel": 4}))[1] == []
    assert _said(_cube(64, 4.0, {"type": "raycast"}, res=4))[1] == []
    assert _said(_cube(3, 4.0, {"type": "raycast"}, albedo=0.0))[1] == []  # absorption alone: exact, no warning


def test_review121s_homogeneous_medium_at_16_is_warned_of():
    """review121's case: ``<float name="sigma_t" value="1.2"/>`` in a homogeneous medium of scale 3 (extinction
    3.6) in a unit cube under a sun: one voxel of 2 across, optical depth 7.2. Before: at samples_per_voxel=16 no
    warning (the rule was f < 16 alone), and the image 1.39 % too dark (z = -5.7). Now: at 16 each step's depth is
    0.45, a loss of 2.5 % at b = a: warned, naming 48 (35.9 meets 0.5 %); at 48 none."""
    def scene(f):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": f},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 4, "height": 4}},
            "sun": {"type": "directional", "direction": [-0.5, -1, -0.3], "irradiance": 3.0},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "homogeneous", "sigma_t": 1.2, "scale": 3.0, "albedo": 0.8}}})
    _, said = _said(scene(16))
    assert len(said) == 1 and "homogeneous medium of 'cube'" in said[0], said
    assert "optical depth of 0.45 where the medium is" in said[0], said
    assert "samples_per_voxel to 48 or more (35.9 meets" in said[0], said
    assert _said(scene(48))[1] == []


def test_a_medium_too_dense_for_the_largest_rate_is_told_so():
    """An extinction of 20 in a one-voxel box of 2 (depth 40): even samples_per_voxel=64 (the largest) leaves
    steps of depth 0.625, a loss of 4.69 %; the warning says so and what to change (the scale or extinction),
    naming 200 as the rate that would meet 0.5 %."""
    _, said = _said(_cube(1, 40.0, {"type": "raycast"}, res=4))
    assert len(said) == 1 and "samples_per_voxel=64, the largest, loses 4.69 % (200 would meet 0.5 %)" in said[0], \
        said


def test_a_step_of_huge_optical_depth_loses_everything_without_an_overflow():
    """A medium of scale 1e7 (review73's null-collision scenes): the step's depth is about 1e7, where cosh
    overflows a float; the loss is 1 (all of the step's scattered light), not an OverflowError that stopped
    ``rcq compare`` before it could refuse the scene (review73's tests caught it)."""
    assert scatter_step_error(1e7) == 1.0 and scatter_step_error(2000.0) == 1.0
    assert scatter_step_error(1399.0) == 1.0  # 1 - 1/cosh(699.5): 1 in float64 already


def _twin_sun_light(sigma: float, dt: float | None, rays: int = 16, m: int = 1000) -> float:
    """The sun's single scattering summed over ``rays`` random rays a pixel of the 12x12 view of :func:`_cube`
    (an isotropic phase and the irradiance left out: they cancel in a ratio), in NumPy float64, sharing no code
    with rcq: ``dt`` None, the integral itself (m midpoint pieces a ray); else raycast's rule, segments of dt from
    the box's entry, each (1 - e^{-sigma l}) J(middle) times the camera's transmittance to its start."""
    rng = np.random.default_rng(5)
    o = np.array([0.9, 1.1, 3.4])
    fwd = -o / np.linalg.norm(o)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    k = math.tan(math.radians(20.0))
    px = (np.arange(12)[None, :, None] + rng.random((12, 12, rays))) / 12 * 2 - 1
    py = 1 - (np.arange(12)[:, None, None] + rng.random((12, 12, rays))) / 12 * 2
    d = (fwd + k * (px[..., None] * right + py[..., None] * up)).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sun = np.array([0.5, 1.0, 0.3]) / np.linalg.norm([0.5, 1.0, 0.3])  # towards the sun

    def box(p, w):  # the slab test of [-1, 1]^3: entry and exit along p + t w
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-1 - p) / w, (1 - p) / w
        return np.nanmax(np.minimum(t1, t2), axis=-1), np.nanmin(np.maximum(t1, t2), axis=-1)

    t0, t1 = box(o[None], d)
    hit = t1 > t0
    d, t0, t1 = d[hit], t0[hit], t1[hit]

    def source(t):  # J along each ray at the times t (rays, points): the transmittance to the sun
        x = o + t[..., None] * d[:, None, :]
        return np.exp(-sigma * box(x, np.broadcast_to(sun, x.shape))[1])

    if dt is None:
        length = (t1 - t0)[:, None]
        u = t0[:, None] + (np.arange(m) + 0.5) / m * length
        return float(np.sum(sigma * np.exp(-sigma * (u - t0[:, None])) * source(u) * length / m))
    n = int(np.ceil((t1 - t0).max() / dt))
    s = np.minimum(t0[:, None] + np.arange(n) * dt, t1[:, None])
    e = np.minimum(s + dt, t1[:, None])
    return float(np.sum(np.exp(-sigma * (s - t0[:, None])) * (1 - np.exp(-sigma * (e - s))) * source(0.5 * (s + e))))


# slow tier (session 34): [8-2] (2.4 s cold: an 8^3 grid at f = 64 three times); the default run keeps raycast's loss
# against the twin's midpoint rule and the warning's factor in [3-2] and [3-4]
@pytest.mark.parametrize("n,f", [pytest.param(8, 2, marks=pytest.mark.slow), (3, 2), (3, 4)])
def test_raycasts_loss_is_the_midpoint_sources_on_this_view(n, f):
    """The derivation checked on raycast itself: the cube of optical depth 4 under the sun alone (env_samples=0,
    the sky's scattering left out), raycast at f against its own f = 64 image (the unscattered light, albedo 0,
    taken off both), and a NumPy twin of the rule on the same view (random rays in the same pixels) against its
    own exact integral and f = 64. They agree to 3 % of the loss (measured: 8^3 at f = 2, 2.32 % against the
    twin's 2.30; 3^3 at 2, 11.7 against 11.6; at 4, 3.91 against 3.89): the loss is the midpoint source's alone.
    It is 2.2 (at x = 2/3) to 3 times 1 - sech(x/2), the estimate at b = a that the warning gives: here the sun
    grazes the cube's front face (its shadow depth changes 3.7 times as fast as the camera ray's own depth there), the
    case the warning's text names."""
    sigma, h = 2.0, 2.0 / n

    def scattered(f_, albedo=0.8):
        scene = _cube(n, 4.0, {"type": "raycast", "samples_per_voxel": f_, "env_samples": 0}, albedo=albedo)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return float(np.array(mi.render(scene, spp=64, seed=3))[..., :3].mean())

    bare = scattered(64, albedo=0.0)
    got = 1.0 - (scattered(f) - bare) / (scattered(64) - bare)
    exact = _twin_sun_light(sigma, None)
    want = (_twin_sun_light(sigma, h / 64) - _twin_sun_light(sigma, h / f)) / exact
    assert abs(got / want - 1.0) < 0.03, (got, want)
    assert 2.0 < want / scatter_step_error(sigma * h / f) < 3.2, (want, scatter_step_error(sigma * h / f))


def _grid_scene(data, scale, f, res=8):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": f},
        "sun": {"type": "directional", "direction": [-0.3, -1.0, -0.2], "irradiance": 3.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.6, "scale": scale,
                              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}})


def test_the_depth_is_the_mediums_where_it_is_not_its_largest_value():
    """review69's 8^3 blob (exp(-r^2/0.08), scale 4, largest extinction 4, h = 0.25) under a sun at f = 4: the
    largest extinction's step (depth 0.25) would lose 0.78 %, but the blob's light comes from its thin edges:
    measured 0.020 % off its own f = 64 image (0.036 % at f = 2). The warning takes the extinction's rms weighted
    by itself (sqrt(sum s^3 / sum s) = 1.76, a step of 0.11, 0.15 %): none. The weighting counts where the medium
    is, not the grid's empty voxels: a 4^3 core of extinction 16 in an otherwise empty 64^3 grid (h = 1/32, a
    step of 0.25 at f = 2, 0.78 %; its rms over all voxels, 0.0039 a step, would say 2e-4 %) is warned of,
    naming 3 (2.49 meets 0.5 %)."""
    n = 8
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1.0) - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    w = math.sqrt(float(np.sum(blob.astype(np.float64) ** 3) / np.sum(blob))) * 4.0
    assert abs(w - 1.764) < 1e-3 and scatter_step_error(w * 0.25 / 4) < SCATTER_ERROR_TARGET
    assert _said(_grid_scene(blob, 4.0, 4))[1] == []
    core = np.zeros((64, 64, 64, 1), np.float32)
    core[30:34, 30:34, 30:34] = 1.0
    _, said = _said(_grid_scene(core, 16.0, 2))
    assert len(said) == 1 and "64x64x64-voxel" in said[0] and "optical depth of 0.25 where" in said[0], said
    assert "samples_per_voxel to 3 or more (2.49 meets 0.5 %)" in said[0], said
