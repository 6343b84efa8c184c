"""Review 250: physical mode's single scattering against volpath under a point light and ``sunsky``: the recorded
gaps (-0.36 % for point and spot lights in test_review52; 0.3-0.4 % under sunsky, 4 standard errors, in the
session's notes) measured again with standard errors below 0.05 % on both sides, and the quadrature's error
derived and measured (BENCHMARKS.md, "review250")."""

import math
import warnings

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f

#: test_review52's blob: a 16^3 Gaussian on the grid's unit cube, exp(-r^2/0.08), in a cube on [-1, 1]^3
_Z, _Y, _X = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
BLOB = np.exp(-(_X ** 2 + _Y ** 2 + _Z ** 2) / 0.08)
SCALE = 4.0
LIGHT = np.array([2.0, 2.5, 1.5])
#: the voxel length h (world units): 2 / 16
H = 0.125


def _scene(integrator, light="point", film=16):
    d = {"type": "scene", "integrator": integrator,
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": SCALE,
                               "sigma_t": {"type": "gridvolume",
                                           "data": mi.TensorXf(BLOB.astype(np.float32)[..., None]),
                                           "to_world": T().translate([-1, -1, -1]).scale(2)}}},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": film, "height": film, "rfilter": {"type": "box"}}}}
    if light == "point":
        d["light"] = {"type": "point", "position": LIGHT.tolist(), "intensity": {"type": "rgb", "value": [10] * 3}}
    else:  # sunsky's sun alone
        d["sky"] = {"type": "sunsky", "sky_scale": 0.0}
    return mi.load_dict(d)


def _raycast(f, fs, spp, seed, light="point", film=16):
    sc = _scene({"type": "raycast", "samples_per_voxel": f, "shadow_samples_per_voxel": fs, "termination": 0.0},
                light, film)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(np.array(mi.render(sc, spp=spp, seed=seed), np.float64).mean())


def _trilinear(p):
    """NumPy twin of the gridvolume's lookup (scale times the trilinear blob), at world points p (..., 3): cell
    centred samples at (i + 0.5) / 16 of the unit cube, clamped at the border."""
    u = (p + 1.0) / 2.0 * 16 - 0.5
    i0 = np.clip(np.floor(u), 0, 15).astype(int)
    i1 = np.minimum(i0 + 1, 15)
    w = np.clip(u - i0, 0.0, 1.0)
    out = 0.0
    for cz in (0, 1):
        for cy in (0, 1):
            for cx in (0, 1):
                iz = (i0, i1)[cz][..., 2]
                iy = (i0, i1)[cy][..., 1]
                ix = (i0, i1)[cx][..., 0]
                wt = ((w[..., 2] if cz else 1 - w[..., 2]) * (w[..., 1] if cy else 1 - w[..., 1])
                      * (w[..., 0] if cx else 1 - w[..., 0]))
                out = out + wt * BLOB[iz, iy, ix]
    return SCALE * out


def _shadow_tv_max(n=10, step=H / 64):
    r"""The largest total variation of :math:`\sigma'(t)` along the shadow rays from an n^3 lattice of points in the
    cube to the point light, up to where they leave it (finite differences at ``step``)."""
    g = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    w = LIGHT - pts
    w /= np.linalg.norm(w, axis=1)[:, None]
    with np.errstate(divide="ignore"):  # the exit of the box [-1, 1]^3 along w
        t_exit = np.min(np.where(w > 0, (1.0 - pts) / w, (-1.0 - pts) / w), axis=1)
    t = np.arange(0.0, float(t_exit.max()) + step, step)
    inside = t[None, :] <= t_exit[:, None]
    sig = _trilinear(pts[:, None, :] + t[None, :, None] * w[:, None, :])
    d = np.diff(sig, axis=1) / step
    jumps = np.abs(np.diff(d, axis=1)) * inside[:, 2:]
    return float(jumps.sum(axis=1).max())


def test_the_shadow_marchs_error_is_the_midpoint_rules_h_squared_within_its_bound():
    r"""The shadow march's quadrature, derived and measured (the error test_review52 put its -0.36 % down to,
    never checked).

    The march's optical depth :math:`\tau_h` sums :math:`\sigma` at the midpoints of segments of length
    :math:`h_s = h/f_s`. On a segment :math:`[s, e]` of midpoint m, :math:`\int(\sigma(t) - \sigma(m))\,dt =
    \int(\sigma(t) - \sigma(m) - c\,(t - m))\,dt` for any c (the linear term integrates to 0); with c =
    :math:`\sigma'(m)` the integrand is at most :math:`|t - m|` times the total variation of :math:`\sigma'` on
    that side of m, so the segment's error is at most :math:`h_s^2/8` times :math:`\sigma'`'s variation over it
    (kinks of the trilinear field at the cells' faces included), and the ray's

    .. math:: |\tau_h - \tau| \le \frac{h_s^2}{8}\,\mathrm{TV}(\sigma'),

    O(h^2) (for a smooth :math:`\sigma` the composite rule's leading term is :math:`-\frac{h_s^2}{24}
    [\sigma'(e) - \sigma'(s)]`, the same order). The camera march's samples being the same at every shadow rate
    (camera f = 32, one seed: the same pixel samples), the image's change is a non-negative mix of
    :math:`T_h/T - 1 = e^{-(\tau_h - \tau)} - 1`, so :math:`|I_h/I - 1| \le e^{B} - 1`, B the bound's largest
    over the shadow rays (taken here from a 10^3 lattice of points to the light, on a NumPy twin of the
    trilinear lookup). Measured (1 spp; 4 spp the same to two digits): 0.071 %, 0.018 %, 0.0043 %, 0.0010 % at
    f_s = 1, 2, 4, 8 against f_s = 32 (ratios 4.0 each: h^2), far inside the bounds (TV = 35 a world unit,
    B = 1.9 % at f_s = 2; the rays' errors, of both signs, average out over the image). At the default f_s = 2
    the shadow march's share of the gap is +0.018 % of the image: not the -0.36 % recorded."""
    fs_list = (1, 2, 4, 8)
    ref = _raycast(32, 32, 1, 7)  # (session 34: 1 spp, was 4: the same d to two digits, a quarter of the samples)
    d = {fs: _raycast(32, fs, 1, 7) / ref - 1.0 for fs in fs_list}
    for fs in fs_list[:-1]:  # h^2: each halving of the step divides the error by 4 (the reference's own 1/1024 off)
        want = (1 / fs ** 2 - 1 / 32 ** 2) / (1 / (2 * fs) ** 2 - 1 / 32 ** 2)
        assert abs(d[fs] / d[2 * fs] / want - 1.0) < 0.1, (fs, d)
    tv = 1.1 * _shadow_tv_max()  # (differences at h/64 read the variation from below: 34.67, at h/256 35.40)
    for fs in fs_list:
        bound = math.expm1((H / fs) ** 2 / 8 * tv) + math.expm1((H / 32) ** 2 / 8 * tv)
        assert abs(d[fs]) <= bound, (fs, d[fs], bound, tv)
    assert 0.0 < d[2] < 3e-4, d  # the default rate's share: +0.017 %, brighter (the light's side of the blob)


def test_the_camera_marchs_step_error_falls_with_the_step():
    r"""The camera march's part at shadow rate 1 (camera f = 1..32 against f = 64, one seed): its source is
    taken at each segment's middle and its own depth by the midpoint rule, both O(h^2) per unit length
    (review132's :math:`1 - \mathrm{sech}(x/2) \approx x^2/8`, x the step's optical depth, at most
    :math:`\sigma_{max} h/f` = 0.25 here at f = 2: a bound of 0.78 %). Measured (4 spp) -0.016 %, -0.0067 %, -0.0020 %,
    -0.00035 % at f = 2, 4, 8, 16 (an h^4 term shows below f = 8: the ratio over two octaves, 4 to 16, is 18);
    at test_review52's f = 8 -0.002 %: not the -0.36 % either."""
    from rcq.renderer import scatter_step_error

    ref = _raycast(64, 1, 4, 7)
    d = {f: _raycast(f, 1, 4, 7) / ref - 1.0 for f in (2, 4, 8, 16)}
    assert all(abs(d[f]) <= scatter_step_error(SCALE * H / f) for f in d), d
    assert abs(d[2]) > abs(d[4]) > abs(d[8]) > abs(d[16]), d
    assert abs(d[4]) / abs(d[16]) > 8.0, d  # at least h^1.5 over two octaves (h^2 gives 16)
    assert abs(d[8]) < 1e-4, d


def _agreement(light, f, fs, vp_passes, vp_spp, rc_passes, rc_spp):
    vp_scene = _scene({"type": "volpath", "max_depth": 2}, light)
    vp = [np.array(mi.render(vp_scene, spp=vp_spp, seed=100 + k), np.float64).mean() for k in range(vp_passes)]
    rc = [_raycast(f, fs, rc_spp, k, light) for k in range(rc_passes)]
    m, r = np.mean(vp), np.mean(rc)
    se = math.hypot(np.std(vp, ddof=1) / math.sqrt(vp_passes), np.std(rc, ddof=1) / math.sqrt(rc_passes)) / m
    return r / m - 1.0, se


# slow tier (session 34): the default run keeps a point light's single scattering against volpath (max_depth 2, this
# blob and the light's place, within 1 % and 5 standard errors) in
# tests/test_review52.py::test_single_scattering_of_a_spot_light_is_volpaths (a spot: a point light times its falloff)
# (this one: 12 x 4096 spp of volpath, 98 s cold in a process of its own)
@pytest.mark.slow
def test_a_point_lights_single_scattering_is_volpaths_to_its_standard_error():
    """test_review52's scene and rates (a point light at (2, 2.5, 1.5), f = 8, the shadow march at its default
    2): it recorded raycast 0.009333 against volpath 0.009367 (-0.36 %) and put it down to the shadow march.
    That raycast figure was one render of 16 spp, whose image mean carries its own pixel-sampling noise: 0.223 %
    over 32 seeds (seed 1 is 0.33 % below the 32 seeds' mean), which the check's standard error (volpath's
    alone) left out. With both sides' noise counted and below 0.05 %: raycast 4 x 256 spp against volpath
    24 x 4096 spp, -0.006 % +- 0.051 % (f = 8, shadow 2), -0.022 % +- 0.051 % (8 / 8), -0.020 % (2 / 2)
    (BENCHMARKS.md, "review250"). Here 16 x 256 against 12 x 4096: the gap within 4 standard errors, and the
    old -0.36 % outside them."""
    gap, se = _agreement("point", 8, 2, 12, 4096, 16, 256)
    print(f"point light: gap {gap:+.5f} +- {se:.5f}")
    assert se < 8.5e-4, se  # (expected 0.06 %: volpath's 0.055 %, raycast's 0.023 %)
    assert abs(gap) < 4 * se, (gap, se)
    assert 0.0036 > 4 * se, se  # the recorded gap would fail this check


@pytest.mark.slow  # (12 x 4096 spp of volpath under the sun: 100 to 300 s on the shared 2-core machine)
def test_sunskys_sun_scatters_as_in_volpath_to_its_standard_error():
    """``sunsky``'s sun alone (its sky_scale 0; Mitsuba 3.9.1's default date and place, the sun 46 degrees above
    its horizon), the blob, albedo 0.8: the gap recorded under sunsky (0.3-0.4 % low, 4 standard errors) is not there at
    f = 8, shadow 2: raycast 8 x 256 spp 0.01280363 +- 0.000004 against volpath 24 x 4096 spp 0.01280264 +-
    0.000004, +0.008 % +- 0.045 % (shadow 8: -0.012 %; sky alone and sun and sky: BENCHMARKS.md, "review250").
    Both integrators take the sun through Mitsuba's own ``sample_direction`` and ``pdf_direction`` (the balance
    heuristic with the phase function's samples), so they share sunsky's float32 disc: its pdf's solid angle
    (6.8535e-5 sr) is 0.49 % below the disc where its ``eval`` is non-zero (6.8875e-5 sr; the cosine of the
    0.268-degree half-aperture is 183 float32 ulps below 1), and both read the sun 0.5 % below the integral of
    its own ``eval``: a float64 twin integrating ``eval`` would see that, volpath does not. Here 16 x 256 spp
    against 12 x 4096: within 4 standard errors (about 0.05 %)."""
    gap, se = _agreement("sun", 8, 2, 12, 4096, 16, 256)
    print(f"sunsky's sun: gap {gap:+.5f} +- {se:.5f}")
    assert se < 7e-4, se  # (expected 0.05 %: volpath's 0.045 %, raycast's 0.022 %)
    assert abs(gap) < 4 * se, (gap, se)
    assert 0.003 > 4 * se, se  # the recorded 0.3 % would fail this check


def test_sunskys_sun_is_sampled_over_a_disc_half_a_percent_smaller_than_its_eval():
    """Why a twin that integrates ``sunsky``'s ``eval`` over the sun would read 0.5 % above raycast and volpath
    alike (both sample the sun with Mitsuba's ``sample_direction`` and weigh by its pdf): in Mitsuba 3.9.1's
    float32 sun (aperture 0.5358 degrees, the cosine of its half, 1 - 1.09e-5, 183 float32 ulps below 1) the
    pdf is uniform over 6.8535e-5 sr, while ``eval`` (and ``pdf_direction``) are non-zero over 6.8875e-5 sr
    (their edge blurred by the float32 dot product, from 0.2675 to 0.2688 degrees); the float64 cone of the
    half-aperture is 6.8683e-5. So E[L/pdf] = L x 6.8535e-5, 0.49 % below L times eval's disc (a Monte Carlo of
    raycast's sun directions, 2^24 of them, against a quadrature of eval: 0.497 % below). Measured here on
    rings of 2^14 directions each, 0.26 to 0.27 degrees from the sun's centre (inside 0.26 every direction is
    on the disc)."""
    import drjit as dr

    env = mi.load_dict({"type": "sunsky", "sky_scale": 0.0})
    n = 1 << 14
    u = (np.arange(n) + 0.5) / n
    ds, _ = env.sample_direction(dr.zeros(mi.Interaction3f, n), mi.Point2f(u, np.roll(u, 7)), True)
    pdf = np.array(ds.pdf, np.float64)
    assert np.all(pdf == pdf[0]), (pdf.min(), pdf.max())
    sun = np.array(mi.traverse(env)["sun_direction"], np.float64).ravel()
    sun /= np.linalg.norm(sun)
    a = np.cross(sun, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(sun, a)
    t0, t1, m = math.radians(0.26), math.radians(0.27), 200
    phi = (np.arange(n) + 0.5) / n * 2 * np.pi
    ring = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b
    rim = 0.0
    for t in t0 + (np.arange(m) + 0.5) / m * (t1 - t0):
        d = (math.cos(t) * sun + math.sin(t) * ring).astype(np.float32)
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.wi = mi.Vector3f(-d[:, 0], -d[:, 1], -d[:, 2])
        si.t = dr.inf
        lit = np.array(env.eval(si), np.float64)[0] > 0.0
        rim += lit.mean() * 2 * np.pi * math.sin(t) * (t1 - t0) / m
    disc = 2 * np.pi * (1 - math.cos(t0)) + rim
    assert abs(1.0 / pdf[0] / 6.8535e-5 - 1.0) < 1e-3, 1.0 / pdf[0]
    print(f"disc {disc:.6g} sr, 1/pdf {1.0 / pdf[0]:.6g} sr: {(disc * pdf[0] - 1.0) * 100:.3f} %")
    assert 0.003 < disc * pdf[0] - 1.0 < 0.007, (disc, 1.0 / pdf[0])


def test_a_low_sunsky_suns_sampled_directions_weigh_what_volpaths_do():
    r"""A user renders the blob (scale 16, HG g = 0.7) under ``sunsky`` at hour 18.5, the sun 4.5 degrees above its
    horizon: raycast read the sun's scattered light 0.22 % +- 0.06 % below volpath (z -3.8; f = 8, shadow 2,
    8 x 256 spp against 8 x 4096; the whole sunsky -0.18 % +- 0.04 %, z -4.2, and -0.22 % at shadow 8: no
    quadrature's, a directional light along the same sun 0.015 % +- 0.055 %). Mitsuba 3.9.1's sun returns its
    radiance over the pdf for every direction its ``sample_direction`` draws, while its float32 ``eval`` is 0 on
    0.26 % of them there (0.002 % at hour 15), and raycast took ``eval`` at the sampled direction; volpath's
    emitter sampling takes the returned weight. Now raycast takes it too
    (:data:`rcq.march.scatter.EMITTER_WEIGHT`): the sun 0.046 % +- 0.059 % of volpath.

    Checked here on the environment's directions themselves (env_samples 1: one from HG, one from the sun,
    balance heuristic) at one point, 2^20 of them: their weights' mean against :math:`E[p\,W_e]` of the same
    sun samples, :math:`W_e` Mitsuba's weight and p a NumPy twin of HG (the balance heuristic's
    :math:`p_e/(p_p + p_e)` differs from 1 by :math:`p_p/p_e` < 1e-3 and the HG samples put back about as much).
    Before: 0.99737 (the lost 0.26 %); now 1.000003."""
    import drjit as dr

    from rcq.march import scatter
    from rcq.optics.phase import hg_ref

    env = mi.load_dict({"type": "sunsky", "sky_scale": 0.0, "hour": 18.5})
    n, g = 1 << 20, 0.7
    rng = np.random.default_rng(5)
    u = rng.random((n, 4)).astype(np.float32)
    pairs = iter([mi.Point2f(u[:, 0], u[:, 1]), mi.Point2f(u[:, 2], u[:, 3])])
    wi = np.array([0.9, 1.1, 3.4]) / np.linalg.norm([0.9, 1.1, 3.4])
    W = mi.Vector3f(*(dr.full(mi.Float, float(c), n) for c in wi))
    out = scatter.env_directions(env, W, mi.Point3f(0.0, 0.0, 0.0), g, lambda: next(pairs), 1, mi.Bool(True))
    got = sum(np.array(w, np.float64) for _, w in out).mean(axis=1)
    ds, w_e = env.sample_direction(dr.zeros(mi.Interaction3f, n), mi.Point2f(u[:, 2], u[:, 3]), True)
    p = hg_ref(np.array(ds.d, np.float64).T @ wi, g)
    want = (p * np.array(w_e, np.float64)).mean(axis=1)
    print("got / want", got / want)
    assert np.all(np.abs(got / want - 1.0) < 1e-3), (got, want, got / want)
