"""review142: raycast's physical mode pinned to float64 analytic values on a ball, a cube and a box.

review132 left a finding open: review76's "constvolume ball" (a unit ``sphere`` holding a ``heterogeneous`` medium
whose ``sigma_t`` is the float 1.5, Mitsuba's ``constvolume`` over world [0, 1]^3, so the medium is the ball's
octant; albedo 0.8, a sun of irradiance 3 along (-1, -1, -0.5), a 16x16 perspective view from (1, 2, 4)) rendered
by raycast "0.55 % under volpath at every f" (volpath 8 x 2048 spp, z = -4). Measured here against the
analytic value (:func:`_sun_mean`, a float64 integral sharing no code with rcq or Mitsuba):

    analytic                         0.0090440 (+-0.0000004, the integral's own film sampling)
    raycast f = 64 (stratified 256)  0.0090432 +- 0.0000008   -0.008 %
    volpath 64 x 2048 spp            0.0090442 +- 0.0000055   +0.002 %
    volpath 8 x 2048, seeds 1000-7   0.0090841 +- 0.0000138   +0.44 %  (review132's reference's protocol)

Neither renderer is off: review132's volpath reference was 0.44 % high by chance (its passes' spread is 0.56 % a
pass of 2048 spp on this view, where the medium covers a few pixels; eight groups of eight passes ranged over
0.9013e-2 to 0.9084e-2), and the same reference was used at every f. The tests below pin raycast to the analytic
values, so that a 0.1 % bias in the chord, the shadow ray's distance to the exit, the phase function's
normalisation, the light's units or the sky's sampling would fail here whatever volpath's noise.

What was wrong, found by these values: orthographic views parallel to an axis (or level with the medium: every
d_y = 0) drew a heterogeneous medium outside its box, where its shape is larger than the box: rcq took the box's
interval from Mitsuba's ``intersect_aabb`` and dropped its mask (:func:`rcq.march.extent.medium_box`), up to 24 %
dark on the image mean (:func:`test_a_view_parallel_to_an_axis_sees_the_medium_in_its_box_alone`). Along -z in a
cube volpath is the one off there (Mitsuba 3.9.1's box test itself).
Measurements: BENCHMARKS.md, "review142".
"""

import math

import mitsuba as mi
import numpy as np
import pytest
from numpy.polynomial.legendre import leggauss

T = mi.ScalarTransform4f
SIGMA, ALBEDO, SUN_E = 1.5, 0.8, 3.0
SUN_DIR = (-1.0, -1.0, -0.5)  # the direction the light travels


# --- float64 twins (NumPy only) ----------------------------------------------------------------------------------

def _sphere_segment(o, d):
    """Entry and exit distances of the lines o + t d (|d| = 1) through the unit sphere (inf, -inf where missed)."""
    b = np.sum(o * d, -1)
    disc = b * b - (np.sum(o * o, -1) - 1.0)
    s = np.sqrt(np.maximum(disc, 0.0))
    return np.where(disc > 0, -b - s, np.inf), np.where(disc > 0, -b + s, -np.inf)


def _box_segment(o, d, lo, hi):
    """The slab test of the box [lo, hi]^3 (a zero direction component: the slab is all or nothing)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    a, b = np.where(np.isnan(a), -np.inf, a), np.where(np.isnan(b), np.inf, b)
    return np.max(np.minimum(a, b), -1), np.min(np.maximum(a, b), -1)


def _segment(o, d, region):
    """The segment of o + t d inside a convex region: ("ball", box or None) is the unit ball intersected with an
    axis-aligned box; ("cube", box) is the box alone. Intersections of convex sets are convex: one segment."""
    shape, box = region
    t0, t1 = np.full(o.shape[:-1], -np.inf), np.full(o.shape[:-1], np.inf)
    if shape == "ball":
        a, b = _sphere_segment(o, d)
        t0, t1 = np.maximum(t0, a), np.minimum(t1, b)
    if box is not None:
        a, b = _box_segment(o, d, *box)
        t0, t1 = np.maximum(t0, a), np.minimum(t1, b)
    return t0, t1


def _sun_mean(region, n=512, m=32, seed=0):
    """The image mean of the 40-degree perspective view from (1, 2, 4) towards the origin of a medium of extinction
    SIGMA and albedo ALBEDO filling ``region``, lit only by a directional light of irradiance SUN_E, isotropic phase
    function, no environment (single scattering; the light that is not scattered is 0 here).

    Along a camera ray entering at t0 and leaving at t1 the radiance is
        L = int_{t0}^{t1} sigma_s / (4 pi) E exp(-sigma (t - t0)) exp(-sigma e(x(t))) dt,
    e(x) the distance from x to the region's exit towards the light (-SUN_DIR). The film mean is the mean of L over
    directions d = fwd + tan(20 deg) (u right + v up), u, v uniform on [-1, 1] (Mitsuba's fov is the x axis' and the
    film is square; the mean over the whole film does not depend on its orientation): one jittered ray on each of
    n x n cells; along each ray the exponent -sigma (t - t0) - sigma e is taken as linear between m + 1 nodes and
    its exponential integrated exactly on each piece (exact where e is linear, between a box's faces); the error,
    O(1/m^2), is the kinks' (where e's exit face changes) and a sphere's curvature, and a Richardson step on the
    nodes and every other node takes it out (m = 16, 32, 64 midpoints alone: +0.33, +0.10, +0.03 % on the cube)."""
    rng = np.random.default_rng(seed)
    o = np.array([1.0, 2.0, 4.0])
    fwd = -o / np.linalg.norm(o)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    to_sun = -np.array(SUN_DIR) / np.linalg.norm(SUN_DIR)
    k = math.tan(math.radians(20.0))
    j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    u = (i + rng.random(i.shape)) / n * 2 - 1
    v = (j + rng.random(j.shape)) / n * 2 - 1
    d = (fwd + k * (u[..., None] * right + v[..., None] * up)).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    oo = np.broadcast_to(o, d.shape)
    t0, t1 = _segment(oo, d, region)
    t0 = np.maximum(t0, 0.0)
    hit = t1 > t0
    d, t0, t1 = d[hit], t0[hit], t1[hit]
    length = t1 - t0
    t = t0[:, None] + np.arange(m + 1) / m * length[:, None]
    x = o + t[..., None] * d[:, None, :]
    _, e = _segment(x, np.broadcast_to(to_sun, x.shape), region)
    g = -SIGMA * (t - t0[:, None]) - SIGMA * np.maximum(e, 0.0)  # the exponent at the m + 1 nodes

    def pieces(g):  # int_0^1 exp(g) over [0, 1] of the ray, g linear between the nodes: exact on each piece
        dg = np.diff(g, axis=1)
        safe = np.where(np.abs(dg) > 1e-12, dg, 1.0)
        ratio = np.where(np.abs(dg) > 1e-12, np.expm1(dg) / safe, 1.0 + 0.5 * dg)
        return np.sum(np.exp(g[:, :-1]) * ratio, axis=1) / (g.shape[1] - 1)

    fine, coarse = pieces(g), pieces(g[:, ::2])
    inner = (4.0 * fine - coarse) / 3.0  # Richardson: the kinks' error is O(1/m^2) with a steady sign
    return float(np.sum(SIGMA * ALBEDO * SUN_E / (4 * math.pi) * inner * length) / (n * n))


def _ortho_transmittance(origin, target, up, half, region, n=1024, seed=0):
    """The image mean of an orthographic view (film [-half, half]^2 about the line from ``origin`` to ``target``)
    of a medium of extinction SIGMA, albedo 0, filling ``region``, under a sky of 1: the mean over the film of
    exp(-SIGMA chord), one jittered ray on each of n x n cells."""
    rng = np.random.default_rng(seed)
    o = np.asarray(origin, float)
    fwd = np.asarray(target, float) - o
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    u = ((i + rng.random(i.shape)) / n * 2 - 1).ravel()
    v = ((j + rng.random(j.shape)) / n * 2 - 1).ravel()
    oo = o + half * (u[:, None] * right + v[:, None] * up)
    t0, t1 = _segment(oo, np.broadcast_to(fwd, oo.shape), region)
    return float(np.mean(np.exp(-SIGMA * np.maximum(t1 - np.maximum(t0, 0.0), 0.0))))


def _sky_j(r, n=200):
    """(1 / 4 pi) int exp(-SIGMA s(r, w)) dw over all directions w, at radius r in the unit ball: the sky's light
    (radiance 1) reaching a point, per unit phase; by symmetry 1/2 int_{-1}^{1} exp(-SIGMA s) dmu with
    s = -r mu + sqrt(1 - r^2 (1 - mu^2)) the distance to the sphere along a direction at cosine mu to the radius."""
    x, w = leggauss(n)
    r = np.asarray(r, float)[..., None]
    s = -r * x + np.sqrt(1.0 - r * r * (1.0 - x * x))
    return 0.5 * np.sum(w * np.exp(-SIGMA * s), -1)


def _sky_mean(half, n=300):
    """The image mean of an orthographic view (film [-half, half]^2, half >= 1) of the homogeneous unit ball
    (SIGMA, ALBEDO, isotropic) under a constant sky of radiance 1: outside the disc 1; at impact parameter b the
    chord is 2u, u = sqrt(1 - b^2), and L(b) = exp(-2 SIGMA u) + sigma_s int_0^{2u} J(r(t)) exp(-SIGMA t) dt with
    r(t)^2 = b^2 + (u - t)^2 and J = :func:`_sky_j`. Gauss-Legendre in b (weight 2 pi b) and in t: the integrand
    is smooth inside the disc (200 and 300 points agree to 3e-11)."""
    xb, wb = leggauss(n)
    b, wb = 0.5 * (xb + 1.0), 0.5 * wb
    u = np.sqrt(1.0 - b * b)
    xt, wt = leggauss(n)
    t = 0.5 * (xt[None, :] + 1.0) * 2.0 * u[:, None]
    r = np.sqrt(b[:, None] ** 2 + (u[:, None] - t) ** 2)
    scattered = SIGMA * ALBEDO * np.sum(0.5 * wt * _sky_j(r) * np.exp(-SIGMA * t), -1) * 2.0 * u
    disc = np.sum(wb * 2 * math.pi * b * (np.exp(-2.0 * SIGMA * u) + scattered))
    area = (2.0 * half) ** 2
    return float((area - math.pi + disc) / area)


# --- scenes ------------------------------------------------------------------------------------------------------

def _medium(kind, albedo=ALBEDO):
    """"homogeneous": the shape's whole inside; "const": Mitsuba's constvolume of the float (world [0, 1]^3)."""
    return {"type": "homogeneous" if kind == "homogeneous" else "heterogeneous", "sigma_t": SIGMA, "albedo": albedo}


def _render(integrator, sensor, shape, medium, spp, seed=0, sun=True, sky=False):
    d = {"type": "scene", "integrator": integrator, "sensor": sensor,
         "body": {"type": shape, "bsdf": {"type": "null"}, "interior": medium}}
    if sun:
        d["sun"] = {"type": "directional", "direction": list(SUN_DIR), "irradiance": SUN_E}
    if sky:
        d["sky"] = {"type": "constant", "radiance": 1.0}
    return float(np.array(mi.render(mi.load_dict(d), spp=spp, seed=seed))[..., :3].mean())


def _perspective(spp, res=16):
    """review76's view; a stratified sampler: raycast is deterministic along a ray under a sun alone, so its only
    noise is the film's sampling (0.014 % an image at 16x16 x 256 against 0.2 % with ``independent``)."""
    return {"type": "perspective", "fov": 40,
            "to_world": T().look_at(origin=[1, 2, 4], target=[0, 0, 0], up=[0, 1, 0]),
            "sampler": {"type": "stratified", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


def _orthographic(half, sampler, spp, res=32):
    return {"type": "orthographic",
            "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([half, half, 1]),
            "sampler": {"type": sampler, "sample_count": spp},
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


# --- tests -------------------------------------------------------------------------------------------------------

# slow tier (session 35): the default run keeps both twins pinned by raycast renders that agree with them to 0.05 %
# (a twin off by more would fail there): the sun's in
# ::test_review76s_constvolume_ball_under_a_sun_is_the_single_scattering_integral, the sky's in
# ::test_single_scattering_of_a_constant_sky_in_a_ball_is_the_quadratures
@pytest.mark.slow
def test_the_twins_own_precision():
    """The integral's own error, so that the tolerances below are raycast's: the sun twin's film sampling moves
    its value by under 0.015 % between seeds (measured 0.0090443 to 0.0090444 on the ball at 512^2 rays; 1024^2
    rays give 0.0090441), and the sky twin at 200 and 300 Gauss points agrees to 2e-8 (3e-8 of the mean)."""
    ball = ("ball", (np.zeros(3), np.ones(3)))
    values = [_sun_mean(ball, seed=s) for s in range(3)]
    assert max(values) / min(values) - 1.0 < 1.5e-4, values
    assert abs(np.mean(values) / 0.0090440 - 1.0) < 1.5e-4, values
    assert abs(_sky_mean(1.25, 200) - _sky_mean(1.25, 300)) < 1e-7


def test_an_absorbing_ball_seen_orthographically_transmits_exp_minus_sigma_times_its_chord():
    """A user renders a unit sphere of extinction 1.5, albedo 0, in an orthographic view along -z (film
    [-1.25, 1.25]^2, 32x32, stratified 64 spp) under a constant sky of 1. The rays at distance b from the axis
    cross a chord of 2u, u = sqrt(1 - b^2), so (A = 2.5^2, b db = -u du)

        mean = (A - pi + 2 pi int_0^1 e^{-2 sigma u} u du) / A,
        the integral (1 - e^{-2 sigma}(1 + 2 sigma)) / (4 sigma^2), = 0.5868012.

    Measured: raycast 0.5867685 (-0.006 %, its film sampling); volpath 16 x 1024 spp independent
    0.58662 +- 0.00008 (-0.03 %). Every chord 0.1 % short moves the mean by +0.022 %, a sphere's radius off by
    1e-3 by +0.16 %; the tolerance is 0.02 %."""
    s, area = SIGMA, 2.5 ** 2
    want = (area - math.pi + 2 * math.pi * (1 - math.exp(-2 * s) * (1 + 2 * s)) / (4 * s * s)) / area
    got = _render({"type": "raycast"}, _orthographic(1.25, "stratified", 64), "sphere", _medium("homogeneous", 0.0),
                  64, sun=False, sky=True)
    assert abs(got / want - 1.0) < 2e-4, (got, want)


AXIS_VIEWS = {  # origin, up, film half-size: orthographic views whose rays are parallel to two axes, or to one
    "z": ([0.0, 0.0, 4.0], [0, 1, 0], 1.0),
    "y": ([0.0, 4.0, 0.0], [0, 0, 1], 1.0),
    "horizontal": ([3.2, 0.5, 2.4], [0, 1, 0], 1.3),  # towards (0, 0.5, 0): d = (-0.8, 0, -0.6)
}


def _axis_view(axis):
    """An orthographic view (32x32, stratified 64 spp) of :data:`AXIS_VIEWS`: along -z or -y (film [-1, 1]^2, the
    box's faces at 0 and 1 on pixel edges) or horizontal, towards (0, 0.5, 0) along (-0.8, 0, -0.6)."""
    origin, up, half = AXIS_VIEWS[axis]
    target = [0.0, 0.0, 0.0] if axis != "horizontal" else [0.0, 0.5, 0.0]
    return {"type": "orthographic",
            "to_world": T().look_at(origin=origin, target=target, up=up) @ T().scale([half, half, 1]),
            "sampler": {"type": "stratified", "sample_count": 64},
            "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}}}


def _grid_medium():
    return {"type": "heterogeneous", "albedo": 0.0,
            "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(np.full((2, 2, 2, 1), SIGMA, np.float32))}}


# slow tier (session 35): 6 of the 9 cases; the default run keeps each shape and medium once and each view once, in
# [sphere-const-z], [cube-const-horizontal] and [cube-grid-y]
_AXIS_CASES = [(shape, medium, axis) for shape, medium in [("sphere", "const"), ("cube", "const"), ("cube", "grid")]
               for axis in ["z", "y", "horizontal"]]
_AXIS_KEPT = {("sphere", "const", "z"), ("cube", "const", "horizontal"), ("cube", "grid", "y")}


@pytest.mark.parametrize("shape,medium,axis", [c if c in _AXIS_KEPT else pytest.param(*c, marks=pytest.mark.slow)
                                               for c in _AXIS_CASES], ids=["-".join(c) for c in _AXIS_CASES])
def test_a_view_parallel_to_an_axis_sees_the_medium_in_its_box_alone(shape, medium, axis):
    """A user renders, in an orthographic view along -z, along -y or horizontally (along (-0.8, 0, -0.6): every
    ray has d_y = 0, a camera level with its target), a unit ``sphere`` or the ``cube`` [-1, 1]^3 holding a
    heterogeneous medium whose box is [0, 1]^3: ``sigma_t`` the float 1.5 (Mitsuba's constvolume of the default
    to_world) or a 2^3 gridvolume of 1.5; albedo 0, a sky of 1. The medium is the box within the shape. Along -z
    the rays over x, y in [0, 1] cross it (along -y over x, z), along a chord of sqrt(1 - b^2) in the sphere (from
    the box's face at 0 to the sphere) and 1 in the cube, so, the film [-1, 1]^2 (A = 4):

        sphere: (A - pi/4 + pi/2 int_0^1 e^{-sigma u} u du) / A, the integral (1 - e^{-sigma}(1 + sigma)) / sigma^2
        cube:   (A - 1 + e^{-sigma}) / A

    (0.880824 and 0.805783); the horizontal view's mean is the float64 chord's (:func:`_ortho_transmittance`:
    0.92346 in the sphere, 0.87759 in the cube).

    Before: raycast drew the medium outside its box wherever a ray was parallel to one of the box's slabs and
    outside it: along -z 0.76166 (sphere) and 0.61157 (cube), along -y the same, horizontally 0.85203 and 0.77966
    (7.7 % and 11 % dark). Its box test was Mitsuba's ``intersect_aabb``, whose t's leave out a slab the ray is
    parallel to (its NaN-safe max and min drop the infinite t's) and say the miss only in the mask, which rcq
    dropped; and whose mask is wrong too for rays along z that lie inside the x slab and outside the y slab
    (``t_min.y > t_max.x`` is inf > inf). volpath keeps the mask, so it is right along -y and horizontally
    (0.80580; 0.92340 and 0.87752), wrong along -z in the cube (0.61159: its rays stay exactly axis-parallel through the
    cube's null faces) and right there in the sphere (0.88085: its null surface turns the direction off the axis
    by a rounding). Now the box test is rcq's own slab test for every medium: within 0.1 % of the analytic
    values (measured within 0.003 %)."""
    s, area = SIGMA, 4.0
    region = ("ball" if shape == "sphere" else "cube", (np.zeros(3), np.ones(3)))
    if axis == "horizontal":
        origin, up, half = AXIS_VIEWS[axis]
        want = _ortho_transmittance(origin, [0.0, 0.5, 0.0], up, half, region)
    elif shape == "sphere":
        want = (area - math.pi / 4 + math.pi / 2 * (1 - math.exp(-s) * (1 + s)) / (s * s)) / area
    else:
        want = (area - 1.0 + math.exp(-s)) / area
    med = _medium("const", 0.0) if medium == "const" else _grid_medium()
    got = _render({"type": "raycast"}, _axis_view(axis), shape, med, 64, sun=False, sky=True)
    assert abs(got / want - 1.0) < 1e-3, (got, want)


def test_the_chord_twin_is_the_closed_form():
    """:func:`_ortho_transmittance` along -z gives the closed forms of the test above (0.880824, 0.805783) to
    its film sampling (1024^2 rays: 2e-5)."""
    s, area = SIGMA, 4.0
    box = (np.zeros(3), np.ones(3))
    sphere = (area - math.pi / 4 + math.pi / 2 * (1 - math.exp(-s) * (1 + s)) / (s * s)) / area
    cube = (area - 1.0 + math.exp(-s)) / area
    assert abs(_ortho_transmittance([0, 0, 4], [0, 0, 0], [0, 1, 0], 1.0, ("ball", box)) - sphere) < 1e-4
    assert abs(_ortho_transmittance([0, 0, 4], [0, 0, 0], [0, 1, 0], 1.0, ("cube", box)) - cube) < 1e-4


def test_single_scattering_of_a_constant_sky_in_a_ball_is_the_quadratures():
    """The same view of the homogeneous ball given albedo 0.8 (single scattering of the sky: raycast draws
    ``env_samples=1`` direction a sample from the phase function, each with a shadow march to the sphere's exit).
    The analytic mean (:func:`_sky_mean`) is 0.7325737. Measured: raycast f = 64, 8 x 256 spp independent,
    0.7324983 +- 0.0000191 (-0.010 %); f = 16 -0.117 % (the step's quadrature loss); volpath (max_depth 2)
    16 x 1024 spp 0.73244 +- 0.00007 (-0.018 %). Here 4 x 128 spp (standard error about 0.005 %), tolerance
    0.05 %: the sky's scattered light is 0.146 of the mean, so a 0.35 % error in it (a phase function's
    normalisation, the sky's sampling weight) would fail. Since session 35, 2 x 128 spp (standard error about
    0.007 %, sqrt(2) that of 4 x 128): the tolerance less the -0.010 % of f = 64 is still 5.7 standard errors."""
    want = _sky_mean(1.25)
    got = np.mean([_render({"type": "raycast", "samples_per_voxel": 64}, _orthographic(1.25, "independent", 128),
                            "sphere", _medium("homogeneous"), 128, seed=5 + 7919 * k, sun=False, sky=True)
                   for k in range(2)])
    assert abs(got / want - 1.0) < 5e-4, (got, want)


REGIONS = {  # (shape, medium kind, the twin's region)
    "constvolume ball": ("sphere", "const", ("ball", (np.zeros(3), np.ones(3)))),
    "homogeneous sphere": ("sphere", "homogeneous", ("ball", None)),
    "homogeneous cube": ("cube", "homogeneous", ("cube", (-np.ones(3), np.ones(3)))),
    "constvolume box": ("cube", "const", ("cube", (np.zeros(3), np.ones(3)))),
}


# slow tier (session 34): the three regions but review76's ball (8.3 s cold: 1024 spp at two rates each); the default
# run keeps the sun's single scattering against the analytic integral in [constvolume ball], the homogeneous ball's
# single scattering against its quadrature in test_single_scattering_of_a_constant_sky_in_a_ball_is_the_quadratures,
# and the cube's and the constvolume box's extent in test_a_view_parallel_to_an_axis_sees_the_medium_in_its_box_alone
@pytest.mark.parametrize("name", [n if n == "constvolume ball" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in REGIONS])
def test_review76s_constvolume_ball_under_a_sun_is_the_single_scattering_integral(name):
    """A user renders review76's scene (a sun alone, 16x16 perspective, stratified 1024 spp) with raycast at
    samples_per_voxel 32 and 64, for the constvolume ball (the ball's octant), the homogeneous sphere, a homogeneous
    cube [-1, 1]^3 and a cube holding the constvolume (the medium is the constvolume's box [0, 1]^3, no shape
    boundary). review132 recorded the first 0.55 % under volpath; against the analytic value (:func:`_sun_mean`;
    raycast's figures the means of 4 seeds, its f = 32 ones at 256 spp):

        region             analytic    f = 32     f = 64     extrapolated   volpath 64 x 2048 spp
        constvolume ball   0.0090440   -0.029 %   -0.007 %   +0.000 %       +0.002 +- 0.061 %
        homogeneous sphere 0.0265197   -0.142 %   -0.033 %   +0.007 %       +0.023 +- 0.034 %
        homogeneous cube   0.0458481   -0.198 %   -0.046 %   +0.004 %       -0.031 +- 0.027 %
        constvolume box    0.0139217   -0.052 %   -0.004 %   +0.009 %       -0.006 +- 0.045 %

    raycast's deficit falls 4 times a doubling of f (the midpoint source's loss, review132) towards the analytic
    value; the Richardson value (4 R64 - R32) / 3 is within 0.01 % of it, and f = 64 alone within 0.05 %. Asserted
    on one seed: f = 64 within 0.1 %, the extrapolation within 0.05 % (the twin's film sampling, 0.011 %, and
    raycast's, 0.012 % a render, whose noise the two rates share: the same seed, the same rays)."""
    shape, kind, region = REGIONS[name]
    want = _sun_mean(region)
    r32, r64 = (_render({"type": "raycast", "samples_per_voxel": f}, _perspective(1024), shape, _medium(kind), 1024)
                for f in (32, 64))
    assert abs(r64 / want - 1.0) < 1e-3, (name, r64, want)
    assert abs((4 * r64 - r32) / 3 / want - 1.0) < 5e-4, (name, r32, r64, want)
    assert r32 < r64, (name, r32, r64)  # the step's loss, smaller at the finer rate
