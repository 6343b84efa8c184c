r"""review103: numerical stability on hard cases, through the integrator as a user sets it up (``mi.load_dict``
with ``raycast``), against the float64 twins or analytic answers.

The view (``tests.conftest.grid_scene``'s default): an orthographic camera on +z looking down -z at the cube
[-1, 1]^3, its 4 x 4 pixels' rays within [-0.5, 0.5]^2, each crossing the whole box head-on (chord 2). The
grids vary along z alone (shape (Z, 1, 1) or (Z, 2, 2) with equal columns), so every pixel's ray sees the same
values at the same depths, whatever its x, y: every pixel is the one ray ``o = (0.1, -0.2, 5)``,
``d = (0, 0, -1)`` that the twin marches (the image's spread over its pixels is checked to be 0 where it
matters).

The finding (fixed): the float64 twin of ``order="preintegrated"`` (:func:`rcq.march.march_ref.preintegral_ref`)
formed ``w = 1 - alpha`` and the piece's colour as ``e^-tau_a c_a - e^-tau_b c_b + (c_b - c_a) S``, differences
of numbers near 1: on a fog-thin TF (opacity 1e-12 per voxel) it was 7e-5 off relatively, 400 times the
kernel's error, so no test could check the kernel's pre-integrated fog tighter than that. It now takes the
opacities themselves (``log1p``) and the two differences from the depths within the piece (``expm1``).

The rest held, and is kept here with its measured error against its bound (see each test).
"""

from __future__ import annotations

import re
import warnings
from fractions import Fraction

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref, preintegral_ref
from rcq.optics.composite.twins import composite_int_ref
from rcq.optics.transfer import LinearTF
from tests.conftest import camera_direction, grid_scene

O = np.array([[0.1, -0.2, 5.0]])
D = np.array([[0.0, 0.0, -1.0]])
ENV = np.array([0.5, 0.7, 1.0])
W = np.array([0.3, 0.5, 0.2])
OPAQUE = 1.0 - 2.0**-23  # float32's largest below 1: the kernel and the twin see the same number
PROFILE = np.array([0.15, 0.3, 0.55, 0.8, 0.45, 0.25], np.float32)[:, None, None]  # (6, 1, 1): z alone


def _f32(x) -> float:
    return float(np.float32(x))


def _points(rows) -> str:
    """A tf_points string of float32-exact numbers (the kernel's TF is float32: the twin gets the same)."""
    return "; ".join(" ".join(repr(_f32(x)) for x in r) for r in rows)


def _scene(data, integrator, env=None, scale=1.0):
    return mi.load_dict(grid_scene(data, integrator={"type": "raycast", **integrator},
                                   env=None if env is None else list(env), res=(4, 4), scale=scale))


def _image(scene, spp=1, seed=0):
    img = np.array(mi.render(scene, spp=spp, seed=seed), np.float64)
    return img.reshape(-1, img.shape[-1])


def _twin(scene, env=None):
    R = scene.integrator().renderer
    C, T = march_ref(R.grid(scene), R.options, O, D)
    C = np.zeros(3) if C is None else C[0]
    return C + (0.0 if env is None else T[0] * np.asarray(env)), T[0]


# -- the finding: the pre-integrated twin in fog ---------------------------------------------------------------

@pytest.mark.parametrize("alpha", [1e-12, 1e-9, 1e-6, 0.3, OPAQUE])
def test_the_preintegrated_twin_of_a_constant_tf_is_the_closed_form(alpha):
    r"""The twin's pre-integral of a segment whose value runs from 0.2 to 0.8 through a TF of constant colour c
    and opacity a per unit (``preintegral_ref(tf, 0.2, 0.8, Lambda)``): the opacity along it is constant, so
    :math:`\tau = -\Lambda \ln(1 - a)`, :math:`\alpha = 1 - (1 - a)^\Lambda` and :math:`C = c\,\alpha` (the
    integral of :math:`e^{-\tau(u)}\tau' c` over the segment). Before, at a = 1e-12 (Lambda = 8) the twin's
    opacity was 2.2e-5 and its colour 1.1e-5 off relatively (3.2e-9 at 1e-9: from ``w = 1 - a`` and the
    differences of ``e^-tau`` near 1); now within 1.2e-16 at every a here (bound 1e-12)."""
    a = _f32(alpha)
    c = np.array([_f32(0.6), _f32(0.5), _f32(0.25)])
    tf = LinearTF(np.array([[0.0, *c, a], [0.5, *c, a], [1.0, *c, a]]))
    lam = 8.0
    C, A = preintegral_ref(tf, [0.2], [0.8], lam)
    exact_alpha = -np.expm1(lam * np.log1p(-a))
    assert abs(A[0] - exact_alpha) <= 1e-12 * exact_alpha
    assert np.abs(C[0] - c * exact_alpha).max() <= 1e-12 * exact_alpha


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
def test_a_preintegrated_fog_renders_as_its_twin(compositing):
    """A user renders a fog of opacity 1e-12 per voxel (colour ramp (1, 0.5, 0.25) to (0.2, 0.5, 1) over the
    values) with ``order="preintegrated"``, f = 4, no environment, through a ramp of 8 voxels: the image is the
    fog's emission, about 5e-12. Before, the image and the twin differed by 6.9e-5 to 8.9e-5 relatively (the
    twin's error: the post-classified render of the same fog agreed with the twin to 2.6e-8); now within
    2e-7 per channel (measured 2.6e-8 to 7.6e-8). review316: the twin's emission over the camera ray's length
    |d|: a fog's emission is its optical depth, which the march takes along t, and a camera ray an ulp short of
    unit length (Intel's AVX2 rsqrt, review300) runs t 2^-24 long: against the twin on (0, 0, -1) the kernel read
    1.1e-7 to 1.6e-7 off there, over the bound in blue (the float64 twin on that ray itself read 1e-5 off the
    kernel in the 1e-12 fog below, not looked into: its last segment is then 1 + 1.9e-6 steps long)."""
    data = np.tile(np.linspace(0, 1, 8)[:, None, None], (1, 2, 2)).astype(np.float32)
    pts = _points([[0, 1, 0.5, 0.25, 1e-12], [1, 0.2, 0.5, 1, 1e-12]])
    scene = _scene(data, {"tf": "linear", "tf_points": pts, "order": "preintegrated", "samples_per_voxel": 4.0,
                          "termination": 0.0, "compositing": compositing})
    img = _image(scene)[:, :3]
    ref, _ = _twin(scene)
    ref = ref / np.linalg.norm(camera_direction(scene))  # (1 on AVX-512 and Zen 3: the check as before)
    assert np.ptp(img, axis=0).max() == 0.0
    assert 3.9e-12 < ref.min() and ref.max() < 6e-12
    assert np.abs(img - ref).max() <= 2e-7 * ref.min()


# -- what held --------------------------------------------------------------------------------------------------

# slow tier (session 35): 7 of the 16 (order, opacity) pairs; the default run keeps each opacity under two orders or
# more and each order under two opacities or more, pre-integration under its three hard ones (the measured worst),
# in [1e-12-post-trilinear], [1.0-post-trilinear], [1e-08-pre-trilinear], [0.9999998807907104-pre-trilinear],
# [1e-12-pre-goss], [1.0-pre-goss], [1e-08-preintegrated-trilinear], [1e-12-preintegrated-trilinear],
# [0.9999998807907104-preintegrated-trilinear]
FOG_DEFAULT = {("post", 1e-12), ("post", 1.0), ("pre-trilinear", 1e-8), ("pre-trilinear", OPAQUE), ("pre-goss", 1e-12),
               ("pre-goss", 1.0), ("preintegrated", 1e-8), ("preintegrated", 1e-12), ("preintegrated", OPAQUE)}


@pytest.mark.parametrize("alpha, order, interpolation", [
    pytest.param(alpha, order, interp, id=f"{alpha}-{order}-{interp}",
                 marks=[] if (key, alpha) in FOG_DEFAULT else [pytest.mark.slow])
    for alpha in (1e-8, 1e-12, OPAQUE, 1.0)
    for key, order, interp in (("post", "post", "trilinear"), ("pre-trilinear", "pre", "trilinear"),
                               ("pre-goss", "pre", "goss"), ("preintegrated", "preintegrated", "trilinear"))])
def test_fog_thin_and_near_opaque_tfs_render_as_the_twin(order, interpolation, alpha):
    """Constant opacities of 1e-8, 1e-12, 1 - 2^-23 and exactly 1 over a colour ramp, front to back, f = 4,
    opacity AOV on, no environment: the emission (5e-8, 5e-12, or the front colour) against the twin,
    relatively. Measured at most 1.5e-7 (1e-8, preintegrated; 5.4e-8 the others), 7.6e-8 (1e-12, with the
    pre-integrated twin fixed above), 5.1e-7 (near-opaque, preintegrated; 4e-8 the others), 7.5e-8 (exactly
    1); bound 1e-6. The opacity AOV against the closed form 1 - (1 - a)^8 (the twin's float64 1 - T loses
    1e-16 / (1 - T) relatively: 8.9e-5 at 8e-12): measured 1.4e-7 (1e-8), 3.5e-12 (1e-12), 0 (near-opaque,
    1); bound 1e-6."""
    data = np.tile(np.linspace(0, 1, 8)[:, None, None], (1, 2, 2)).astype(np.float32)
    a = _f32(alpha)
    pts = _points([[0, 1, 0.5, 0.25, a], [1, 0.2, 0.5, 1, a]])
    scene = _scene(data, {"tf": "linear", "tf_points": pts, "order": order, "interpolation": interpolation,
                          "samples_per_voxel": 4.0, "termination": 0.0, "opacity_aov": True})
    img = _image(scene)
    assert np.all(np.isfinite(img)) and np.ptp(img, axis=0).max() == 0.0
    ref, _ = _twin(scene)
    assert np.all(np.abs(img[0, :3] - ref) <= 1e-6 * ref)
    opacity = 1.0 if a == 1.0 else -np.expm1(8 * np.log1p(-a))
    assert abs(img[0, 3] - opacity) <= 1e-6 * opacity


FIXED_ALPHAS = [1e-8, 0.3, OPAQUE, 1.0]
#: slow tier (session 34): the default run keeps each compositing with each rounding on two opacities, each opacity
#: under both compositings and both roundings (front to back: nearest 1e-8 and 1 - 2^-23, truncate 0.3 and 1;
#: back to front: nearest 0.3 and 1, truncate 1e-8 and 1 - 2^-23), every bit count in each; the other eight in -m slow
FIXED_DEFAULT = {("front_to_back", "nearest", 0), ("front_to_back", "nearest", 2), ("front_to_back", "truncate", 1),
                 ("front_to_back", "truncate", 3), ("back_to_front", "nearest", 1), ("back_to_front", "nearest", 3),
                 ("back_to_front", "truncate", 0), ("back_to_front", "truncate", 2)}


@pytest.mark.parametrize("alpha, rounding, compositing", [
    pytest.param(alpha, rounding, compositing, id=f"{alpha}-{rounding}-{compositing}",
                 marks=[] if (compositing, rounding, k) in FIXED_DEFAULT else [pytest.mark.slow])
    for k, alpha in enumerate(FIXED_ALPHAS) for rounding in ("nearest", "truncate")
    for compositing in ("front_to_back", "back_to_front")])
def test_fixed_point_from_1_to_32_bits_is_the_integer_twin(compositing, rounding, alpha):
    r"""A slab of constant colour c and opacity a per voxel (8 voxels, f = 4: 32 whole segments of opacity
    :math:`a' = 1 - (1 - a)^{1/4}`), fixed point of N = 1, 2, 3, 8, 16, 24, 32 bits: the buffer is
    :func:`~rcq.optics.composite.twins.composite_int_ref`'s on exact rationals, fed the same 32 samples (a' in
    float64; the kernel codes it from its float64 value). The image is float32: the bound is half an ulp of
    the twin's value. Measured: equal to within that at every N, both orders and roundings (the fog of 1e-8
    rounds to nothing below 24 bits, 2.5e-9 a sample, as section 3.5 says)."""
    data = np.full((8, 2, 2), 0.5, np.float32)
    c = [_f32(0.8), _f32(0.5), _f32(0.25)]
    a = _f32(alpha)
    ap = Fraction(1) if a == 1.0 else -np.expm1(np.log1p(-a) / 4)
    for bits in (1, 2, 3, 8, 16, 24, 32):
        scene = _scene(data, {"tf": "linear", "tf_points": _points([[0, *c, a], [1, *c, a]]),
                              "samples_per_voxel": 4.0, "termination": 0.0, "accumulation_bits": bits,
                              "rounding": rounding, "compositing": compositing,
                              "opacity_aov": compositing == "front_to_back"})
        img = _image(scene)
        C, A = composite_int_ref([[c] * 32], [[ap] * 32], None, compositing=compositing, accumulation_bits=bits,
                                 rounding=rounding)
        ref = np.r_[C[0], [] if A is None else [A[0]]]
        half_ulp = np.spacing(ref.astype(np.float32)).astype(np.float64) / 2
        assert np.all(np.abs(img - ref) <= half_ulp), (bits, img[0], ref)


SLAB_SHAPES = [(1, 1, 1), (3, 1, 1), (8, 2, 2)]
#: slow tier (session 34): the default run keeps each order on one grid and each grid under one order (post on 1
#: voxel, pre on 3, preintegrated on 8 x 2 x 2: every rate, jitter, unit and opacity of the loop in each), the other
#: six pairs in -m slow
SLAB_DEFAULT = {("post", 0), ("pre", 1), ("preintegrated", 2)}


@pytest.mark.parametrize("shape, order", [
    pytest.param(shape, order, id=f"{order}-shape{k}",
                 marks=[] if (order, k) in SLAB_DEFAULT else [pytest.mark.slow])
    for order in ("post", "pre", "preintegrated") for k, shape in enumerate(SLAB_SHAPES)])
def test_a_constant_slab_is_exact_at_any_rate_jitter_and_unit(shape, order):
    r"""A constant TF (colour c, opacity a per unit u) on constant data: whatever the segments (f = 0.5, 3, 64;
    jitter shortening the first; the last cut short), their corrected opacities multiply to
    :math:`T = (1 - a)^{2/u}` over the chord 2 and :math:`C = c\,(1 - T)`: the closed form. Grids of 1, 3 and 8
    voxels along the ray; u = h and 1e-3 (``opacity_unit_distance``); a from 1e-12 to exactly 1; 4 spp with
    jitter. Measured at most 2e-7 relatively (post, pre) and 4.8e-7 (preintegrated; opacity 1 - T and
    colour, printed by ``-s``), bound 1e-5."""
    data = np.full(shape, 0.5, np.float32)
    c = np.array([_f32(0.8), _f32(0.5), _f32(0.25)])
    worst = 0.0
    for a in (1e-12, 1e-8, 0.3, OPAQUE, 1.0):
        a = _f32(a)
        for f, jitter, unit in ((0.5, False, 0.0), (3.0, True, 0.0), (64.0, True, 1e-3)):
            scene = _scene(data, {"tf": "linear", "tf_points": _points([[0, *c, a], [1, *c, a]]), "order": order,
                                  "samples_per_voxel": f, "termination": 0.0, "jitter": jitter,
                                  "opacity_aov": True, "opacity_unit_distance": unit})
            img = _image(scene, spp=4, seed=1)
            u = unit if unit > 0 else scene.integrator().renderer.grid(scene).voxel_length
            one_T = 1.0 if a == 1.0 else -np.expm1(np.log1p(-a) * 2.0 / u)
            ref = np.r_[c * one_T, one_T]
            assert np.all(np.isfinite(img))
            worst = max(worst, float((np.abs(img - ref) / ref).max()))
    print(f"{shape} {order}: worst relative error {worst:.2e}")
    assert worst <= 1e-5


@pytest.mark.parametrize("integrator, match", [
    ({"samples_per_voxel": 1e-3}, r"'samples_per_voxel' must lie in \[0.5, 64\] \(got 0.001\)"),
    ({"samples_per_voxel": 1000.0}, r"'samples_per_voxel' must lie in \[0.5, 64\] \(got 1000"),
    ({"termination": 1.0}, r"'termination' must lie in \[0, 1\)"),
    ({"termination": float("nan")}, r"'termination' must be finite \(got nan\)"),
    ({"tf": "linear", "tf_points": "0 0 0 0 nan; 1 1 1 1 1"}, r"control point 1 \(value 0\): alpha must be finite"),
    ({"tf": "linear", "tf_points": "0 0 0 0 0; inf 1 1 1 1"}, r"control point 2: its value must be finite"),
    ({"tf": "linear", "tf_points": "0 0 0 0 0; 0.5 0 0 0 0; 0.5 1 1 1 1"},
     r"control point 3 \(value 0.5\) is not above control point 2"),
    ({"tf": "window", "tf_lo": float("nan"), "tf_hi": 0.5}, r"'tf_lo' must be finite"),
    ({"tf": "levoy", "tf_iso": float("inf")}, r"'tf_iso' must be finite"),
    ({"tf": "window", "tf_lo": 0.2, "tf_hi": 0.5, "tf_alpha": float("nan")}, r"'tf_alpha' must be finite"),
    ({"tf": "window", "tf_lo": 0.2, "tf_hi": 0.5, "opacity_unit_distance": float("nan")},
     r"'opacity_unit_distance' must be finite"),
])
def test_bad_numbers_in_the_options_are_refused_naming_them(integrator, match):
    """NaN, infinity and out-of-range rates in the integrator's options: refused at load, the parameter named
    (Mitsuba's parser raises a RuntimeError whose text ends with raycast's OptionError and its message), never
    a NaN image."""
    with pytest.raises(RuntimeError) as info:
        _scene(PROFILE, integrator)
    text = str(info.value)
    # (a TF control point's refusal is a PointError, review100's OptionError that carries the point's row and column)
    assert re.search(r"\b(OptionError|PointError)\b", text) and re.search(match, text), text[-400:]


@pytest.mark.parametrize("what, match", [
    ("nan", r"NaN|nan"), ("inf", r"inf"), ("scale nan", r"the medium's 'scale' must be a finite number \(got nan\)"),
    ("scale inf", r"the medium's 'scale' must be a finite number \(got inf\)"),
    ("scale 1e38", r"'sigma_t' grid's largest magnitude .* beyond the 1.701e\+38"),
])
def test_bad_numbers_in_the_grid_or_scale_are_refused_naming_them(what, match):
    """A NaN or infinity in the grid, a NaN or infinite ``scale``, a scale that overflows float32's lookups
    (data 0.8 x 1e38 x 1000): refused by the render with a SceneError that names what (the first bad voxel,
    the scale, the product); never a NaN image."""
    data = PROFILE.copy()
    scale = 1.0
    if what == "nan":
        data[2, 0, 0] = np.nan
    elif what == "inf":
        data[2, 0, 0] = np.inf
    elif what == "scale nan":
        scale = float("nan")
    elif what == "scale inf":
        scale = float("inf")
    else:
        data, scale = data * 1000, 1e38
    with pytest.raises(RuntimeError) as info:
        _image(_scene(data, {}, scale=scale))
    cause = info.value
    while cause.__cause__ is not None:
        cause = cause.__cause__
    assert type(cause).__name__ == "SceneError"
    assert re.search(match, str(cause)), str(cause)


@pytest.mark.parametrize("scale", [1e-30, 1e-4, 1e30])
def test_very_small_and_large_scales_in_physical_mode(scale):
    r"""Physical mode, the ramp ``PROFILE`` (6 voxels), ``scale`` 1e-30, 1e-4 and 1e30: the opacity AOV is
    :math:`1 - e^{-\tau}` with :math:`\tau` = scale times the twin's optical depth at scale 1 (linear in
    scale; the twin's own 1 - T at 1e-30 is 0 in float64). Measured 8.8e-9 relatively (1e-30: 8.3e-31 kept in
    float32, the kernel's compensated depth), 9.2e-8 (1e-4), exactly 1 (1e30, no NaN); bound 1e-6."""
    scene = _scene(PROFILE, {"samples_per_voxel": 2.0, "termination": 0.0, "opacity_aov": True}, scale=scale)
    img = _image(scene)
    unit = _scene(PROFILE, {"samples_per_voxel": 2.0, "termination": 0.0})
    _, T1 = _twin(unit)
    one_T = -np.expm1(scale * np.log(T1))
    assert np.all(np.isfinite(img))
    assert abs(img[0, 3] - one_T) <= 1e-6 * one_T


# -- gradients (issue 17) through mi.render and dr.backward ------------------------------------------------------

def _grad(scene, key):
    """dL/d(key) for L = sum over pixels of W . image (RGB), by dr.backward through mi.render."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=1, seed=0)
    weights = mi.TensorXf(np.tile(W, (4, 4, 1)).astype(np.float32))
    dr.backward(dr.sum(dr.ravel(img[..., :3] * weights)))
    return np.array(dr.grad(params[key]), np.float64)


def _twin_loss(scene, grid=None, opts=None, env=None):
    R = scene.integrator().renderer
    C, T = march_ref(grid or R.grid(scene), opts or R.options, O, D)
    L = (0.0 if C is None else C[0]) + (0.0 if env is None else T[0] * env)
    return 16.0 * float(np.dot(W, L))


def _central(f, x0, h):
    out = np.zeros(x0.shape)
    for idx in np.ndindex(x0.shape):
        p, m = x0.copy(), x0.copy()
        p[idx] += h
        m[idx] -= h
        out[idx] = (f(p) - f(m)) / (2 * h)
    return out


def _fd_tf(scene, kind, h, env):
    opts = scene.integrator().renderer.options
    pts = opts.tf.points
    x0 = (pts[:, 1:4].T if kind == "tf_points_color" else pts[:, 4]).astype(np.float64)
    return _central(lambda x: _twin_loss(scene, opts=opts.with_traversed(
        {kind: x.T if kind == "tf_points_color" else x}), env=env), x0, h)


def _fd_data(scene, h, env):
    grid = scene.integrator().renderer.grid(scene)
    d0 = grid.data.copy()

    def f(x):
        grid.data = x
        try:
            return _twin_loss(scene, grid=grid, env=env)
        finally:
            grid.data = d0
    return _central(f, d0.astype(np.float64), h)


GRAD_CASES = [  # (label, opacity, termination, f, environment)
    ("near-opaque", OPAQUE, 0.0, 1.0, ENV),
    ("terminated at 0.5", 0.3, 0.5, 2.0, ENV),
    ("terminated after one segment", 0.3, 0.999999, 2.0, ENV),
    ("fog", 1e-9, 0.0, 2.0, None),
]


GRAD_ORDERS = [("post", "trilinear"), ("pre", "trilinear"), ("pre", "goss")]
#: slow tier (session 34): the default run keeps near-opaque rays (the steps' hardest case, Richardson's differences)
#: under every order and interpolation, and each other case under one (terminated at 0.5: post; after one segment:
#: pre, trilinear; fog: pre, Goss); the other six pairs in -m slow
GRAD_DEFAULT = {("near-opaque", 0), ("near-opaque", 1), ("near-opaque", 2), ("terminated at 0.5", 0),
                ("terminated after one segment", 1), ("fog", 2)}


@pytest.mark.parametrize("order, interpolation, case", [
    pytest.param(order, interpolation, case, id=f"{case[0]}-{order}-{interpolation}",
                 marks=[] if (case[0], k) in GRAD_DEFAULT else [pytest.mark.slow])
    for case in GRAD_CASES for k, (order, interpolation) in enumerate(GRAD_ORDERS)])
def test_tf_and_data_gradients_match_central_differences_of_the_twin(order, interpolation, case):
    r"""A user differentiates the weighted sum of a 4 x 4 image (weights (0.3, 0.5, 0.2) per channel) with
    respect to a 3-point TF's colours, opacities and the grid's data, by ``dr.backward`` through ``mi.render``,
    on rays that end near-opaque (every opacity 1 - 2^-23 at f = 1: T = 2.9e-42, below float32's range), are
    terminated early (at T < 0.5, and at T < 0.999999: after the first segment), or cross a fog of 1e-9 (no
    environment: the loss is the fog's emission, 1e-8). Against central differences of the float64 twin:
    colours with h = 0.05 (the loss is linear in them), fog opacities h = 1e-10, other opacities h = 1e-5,
    near-opaque opacities Richardson's (4 D(h/2) - D(h)) / 3 at h = 8e-9 (tests/test_gradients.py derives the
    steps: truncation at the scale 1 - a = 1.2e-7), data h = 1e-5 (fog: 1e-4). The data's values 0.15 ... 0.8
    lie 0.05 or more from the control points 0, 0.5, 1 and the stencils from every termination threshold.
    Bound: 5e-5 of the largest |difference|. Measured at most 9.0e-6 (near-opaque opacities), 1.0e-6
    otherwise (printed by ``-s``)."""
    _, alpha, term, f, env = case
    pts = _points([[0, 0.2, 0.5, 0.9, alpha], [0.5, 0.6, 0.3, 0.1, alpha], [1, 0.9, 0.6, 0.3, alpha]])
    make = lambda: _scene(PROFILE, {"tf": "linear", "tf_points": pts, "order": order,  # noqa: E731
                                    "interpolation": interpolation, "samples_per_voxel": f, "termination": term},
                          env=env)
    for kind in ("tf_points_color", "tf_points_alpha", "data"):
        scene = make()
        g = _grad(scene, "cube.interior_medium.sigma_t.data" if kind == "data" else f"integrator.{kind}")
        if kind == "tf_points_color":
            fd = _fd_tf(scene, kind, 0.05, env)
        elif kind == "data":
            fd = _fd_data(scene, 1e-4 if alpha < 1e-6 else 1e-5, env)
        elif alpha == OPAQUE:
            fd = (4 * _fd_tf(scene, kind, 4e-9, env) - _fd_tf(scene, kind, 8e-9, env)) / 3
        else:
            fd = _fd_tf(scene, kind, 1e-10 if alpha < 1e-6 else 1e-5, env)
        g = g.reshape(fd.shape)
        assert np.all(np.isfinite(g))
        err = np.abs(g - fd).max() / np.abs(fd).max()
        print(f"{order} {interpolation} {case[0]} {kind}: {err:.2e} of max|fd|")
        assert err <= 5e-5, (kind, g.ravel(), fd.ravel())


@pytest.mark.parametrize("scale, term, h", [(40.0, 0.0, 1e-4), (40.0, 0.5, 1e-4), (1e-9, 0.0, 0.1)],
                         ids=["near-opaque", "terminated", "fog"])
def test_physical_data_gradients_match_central_differences_of_the_twin(scale, term, h):
    r"""Physical mode in front of an environment (0.5, 0.7, 1): the data's gradient by ``dr.backward`` against
    central differences of the twin. Scale 40 (T = 3.3e-15), with termination at 0.5 (the ray stops after its
    first segment: every voxel behind has gradient 0 in both), and 1e-9 (fog: the loss is
    :math:`e^{-10^{-9}\int\sigma}` times the environment, whose second derivative in the data is 1e-18 of
    it, so a step of 0.1 has no truncation error to speak of and the rounding of the loss, 1e-15, over 0.2 is
    1e-14 against entries of 3.7e-9). Bound 5e-5 of the largest |difference|; measured 2.2e-6, 6.0e-7 and
    7.1e-7."""
    scene = _scene(PROFILE, {"samples_per_voxel": 2.0, "termination": term}, env=ENV, scale=scale)
    g = _grad(scene, "cube.interior_medium.sigma_t.data")
    fd = _fd_data(scene, h, ENV)
    g = g.reshape(fd.shape)
    assert np.all(np.isfinite(g))
    err = np.abs(g - fd).max() / np.abs(fd).max()
    print(f"physical scale {scale} termination {term}: {err:.2e} of max|fd|")
    assert err <= 5e-5


@pytest.mark.parametrize("order", ["post", "pre"])
def test_opacity_exactly_1_gives_finite_gradients(order):
    r"""Every control point's opacity exactly 1, f = 1: the image is the first sample's colour, the TF's colour
    at the front voxel's value 0.25 (halfway between the points at 0 and 0.5), so the colour gradient is
    analytic: 16 pixels x the channel's weight x 1/2 for each of the two points (2.4, 4, 1.6), 0 for the third;
    the opacities' gradient is finite (no 0 x inf): 0, the derivative through the clamp at opacity 1
    (``rcq.march.adjoint_tf``'s :math:`[\hat a < 1]`; at f > 1 the derivative from below is infinite, as
    :math:`1 - (1 - a)^{1/f}` is). Measured: the colours' within 3.6e-6 (the sample's float32 position puts
    its value 1e-6 of a voxel off 0.25), bound 1e-5; the opacities' exactly 0."""
    pts = _points([[0, 0.2, 0.5, 0.9, 1], [0.5, 0.6, 0.3, 0.1, 1], [1, 0.9, 0.6, 0.3, 1]])
    integrator = {"tf": "linear", "tf_points": pts, "order": order, "samples_per_voxel": 1.0, "termination": 0.0}
    g_c = _grad(_scene(PROFILE, integrator, env=ENV), "integrator.tf_points_color")
    g_a = _grad(_scene(PROFILE, integrator, env=ENV), "integrator.tf_points_alpha")
    expected = np.array([[2.4, 2.4, 0.0], [4.0, 4.0, 0.0], [1.6, 1.6, 0.0]])  # (3 channels, 3 points)
    assert np.abs(g_c.reshape(3, 3) - expected).max() <= 1e-5
    assert np.all(g_a == 0.0)


# -- the finding: a pre-integrated TF through an isolated opacity of exactly 1 ----------------------------------

TENT = [[0.25, 0.3486, 0.2124, 0.8679, 0.0], [0.5, 0.2170, 0.7886, 0.8541, 1.0], [1.0, 0.9674, 0.1164, 0.1561, 0.001]]


@pytest.mark.parametrize("lam", [3.9e-4, 1.0 / 64.0, 1.0 / 3.0])
def test_a_tables_entries_through_an_opacity_1_point_are_finite(lam):
    r"""The pre-integration table of a tent TF whose middle point has opacity exactly 1 (0 at 0.25, 1 at 0.5,
    0.001 at 1), 32^2 entries over [0, 1], a step of ``lam`` opacity units, against the twin
    (``preintegral_ref``; the depth through an isolated opacity-1 point is finite: :math:`-\ln w` with w linear
    to 0 is integrable). Before, every entry whose values cross 0.5 came out opaque (alpha 1 against the
    twin's 4e-4 at lam = 3.9e-4, 0.29 at 1/3; colour 0.85 off): the piece builder cut a sliver, an ulp wide,
    between the uniform cut 14/64 and the break, both its quarter points read opacity 1 in float32, and the
    mean of -ln(1 - alpha) over it was taken as infinite. Now the opacities within 8.2e-7 and the colours
    within 6.4e-7 of the twin (measured 2.4e-9 / 2e-9 at lam = 3.9e-4, 6.4e-8 / 6.7e-8 at 1/64); bound 2e-6."""
    from rcq.volume.preintegrate import build_table

    n = 32
    tf = LinearTF(np.array(TENT, np.float32).astype(np.float64))
    table = np.array(build_table(tf, 0.0, 1.0, n, lam), np.float64).reshape(-1, 4)
    v = np.arange(n) / (n - 1)
    C, A = preintegral_ref(tf, np.repeat(v, n), np.tile(v, n), lam)
    assert np.abs(table[:, 3] - A).max() <= 2e-6
    assert np.abs(table[:, :3] - C).max() <= 2e-6


# slow tier (session 36): [64.0-10.0]; the default run keeps the tent through an opacity of 1 pre-integrated at the
# default unit in [3.0-0.0], and at unit 10 (combination 266, the table fix's case) in
# ::test_combined_hard_cases_render_as_the_twin
@pytest.mark.parametrize("f, unit", [pytest.param(64.0, 10.0, marks=pytest.mark.slow), (3.0, 0.0)])
def test_a_tent_tf_peaking_at_opacity_1_renders_preintegrated_as_its_twin(f, unit):
    """A user renders a grid whose values cross 0.5 (0.25, 0.75, 1, 0 along the ray) through the tent TF,
    pre-integrated. Before: at f = 64 with ``opacity_unit_distance`` 10 the opacity AOV was 0.971 where the twin
    says 0.1635 (post-classification at f = 64, converged, 0.1630), the colour 3.7 to 7.4 times the twin's
    (0.219, 0.758, 0.823 against 0.0590, 0.102, 0.120); at the default unit and f = 3 the colour 1.1 to 3.3 %
    off. Now within 1e-6 relatively of the twin (measured 2.6e-7 and 4.0e-7)."""
    data = np.tile(np.array([0.25, 0.75, 0.75, 0.25, 1.0, 0.25, 1.0, 0.0], np.float32)[:, None, None], (1, 2, 2))
    scene = _scene(data, {"tf": "linear", "tf_points": _points(TENT), "order": "preintegrated",
                          "samples_per_voxel": f, "termination": 0.0, "opacity_unit_distance": unit,
                          "opacity_aov": True})
    img = _image(scene)
    C, T = _twin(scene)
    ref = np.r_[C, 1.0 - T]
    assert np.ptp(img, axis=0).max() == 0.0
    assert np.all(np.abs(img[0] - ref) <= 1e-6 * ref)


@pytest.mark.parametrize("tf, front", [
    ([[0.0, 0.9, 0.05, 0.27, 0.99], [0.5, 0.87, 0.03, 0.18, 0.3], [1.0, 0.76, 0.22, 0.26, 1.0]], 1.0),
    ([[0.0, 0.55, 0.51, 0.76, 1e-8], [0.25, 0.66, 0.29, 0.09, 1.0]], 0.63),
], ids=["at the last point", "beyond it"])
def test_a_constant_entry_of_opacity_1_stays_opaque(tf, front):
    """The ray enters the grid at a value whose TF opacity is exactly 1 (the last control point's, at it or
    beyond it), held for half a voxel (the clamped border): the first segment is opaque from its start, so
    the image is the last point's colour and the opacity 1 (pre-integrated, f = 64, ``opacity_unit_distance``
    10). The table's constant entries (front value = back value) are one piece of the TF's own opacity, not a
    sliver of an interval: the fix's first version took an interval index for them and gave such entries a
    finite depth (here colours off by up to 19 and 1.3; on review103's combined random cases 0.24 against 0.76,
    an opacity of 0.69 against 1). Main before the fix passes this too. Measured: the colour to float32
    rounding, the opacity exactly 1; bound 1e-6."""
    data = np.tile(np.array([0.25, 0.5, 0.75, front], np.float32)[:, None, None], (1, 2, 2))
    scene = _scene(data, {"tf": "linear", "tf_points": _points(tf), "order": "preintegrated",
                          "samples_per_voxel": 64.0, "termination": 0.0, "opacity_unit_distance": 10.0,
                          "opacity_aov": True})
    img = _image(scene)
    last = np.array([_f32(x) for x in tf[-1][1:4]])
    assert np.abs(img[:, :3] - last).max() <= 1e-6
    assert np.all(img[:, 3] == 1.0)


# slow: [rest] (review280 ran the even half of the 300 draws, 27 of 54 s loaded; review319 measured that half at
# 184 s, load 17, 130 s of it the float64 twins, 118 s those at f = 64); [sixth] checks the same property on every
# sixth draw from the third (50, combination 266 of review103's table fix among them: 49 s of the 184); session 34:
# [twelfth], every twelfth from the third (25, 266 still among them: 266 = 22 x 12 + 2), the other 275 in [rest]
@pytest.mark.parametrize("part", [pytest.param(0, id="twelfth"), pytest.param(1, id="rest", marks=pytest.mark.slow)])
def test_combined_hard_cases_render_as_the_twin(part):
    r"""300 combinations drawn with a fixed seed (7), each a user's scene: a grid of 1, 2, 3, 8 or 17 voxels
    along the ray whose values are exactly 0, 1, 0.25, 0.5, 0.75 (ties with the TF's control points, which sit
    at those values) or a random one; a linear TF of 2 to 4 points with opacities 0, 1e-12, 1e-8, 1e-3, 0.3 or
    exactly 1; ``order`` post / pre (trilinear, Goss) / preintegrated, both compositings, f = 0.5, 1, 3, 64,
    opacity correction on or off, termination 0, 0.5 or 0.999999 (front to back), skipping on or off,
    ``opacity_unit_distance`` h, 1e-3 or 10, the opacity AOV front to back. Each image against the twin:
    bound 2e-6 + 2e-5 |ref| per channel (measured: at most 0.47 of it). Before review103's table fix,
    combination 266 (a tent through an isolated opacity of 1, pre-integrated, unit 10) was off by 0.65 in
    opacity (0.818 against 0.172). Opacities of 1 - 2^-23 or 0.99 next to a point of opacity 1 are left out:
    there float32 rounds the TF's opacity to 1 over a quarter of the interval (1 - 2^-23 (1 - t) is 1 in
    float32 for 1 - t < 1/4), and a sample there is opaque at any step where the exact TF has a finite depth
    (errors up to 23 % measured from a camera 500 box sizes away; the data's own rounding, 1e-7, moves the
    twin by up to 30 % on such rays): an ill-conditioned input, not the kernel's error. The default run renders
    the 25 draws ``it % 12 == 2`` (266 among them), ``-m slow`` the other 275."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for it in range(300):
        Z = int(rng.choice([1, 2, 3, 8, 17]))
        vals = rng.choice([0.0, 1.0, 0.25, 0.5, 0.75, rng.uniform()], Z).astype(np.float32)
        data = np.tile(vals[:, None, None], (1, 2, 2))
        K = int(rng.integers(2, 5))
        xs = np.sort(rng.choice([0.0, 0.25, 0.5, 0.75, 1.0], K, replace=False))
        al = rng.choice([0.0, 1e-12, 1e-8, 1e-3, 0.3, 1.0], K)
        pts = np.c_[xs, rng.uniform(0, 1, (K, 3)), al]
        order = str(rng.choice(["post", "pre", "pre", "preintegrated"]))
        interp = str(rng.choice(["trilinear", "goss"])) if order == "pre" else "trilinear"
        comp = str(rng.choice(["front_to_back", "back_to_front"]))
        f = float(rng.choice([0.5, 1, 3, 64]))
        oc = bool(rng.integers(0, 2)) if order != "preintegrated" else True
        term = float(rng.choice([0.0, 0.5, 0.999999])) if comp == "front_to_back" else 0.0
        skip = bool(rng.integers(0, 2))
        unit = float(rng.choice([0.0, 0.0, 1e-3, 10.0])) if oc else 0.0
        if (it % 12 == 2) != (part == 0):  # (every draw made, so that each combination is the same in both parts)
            continue
        scene = _scene(data, {"tf": "linear", "tf_points": _points(pts), "order": order, "interpolation": interp,
                              "compositing": comp, "samples_per_voxel": f, "opacity_correction": oc,
                              "termination": term, "empty_space_skipping": skip, "opacity_unit_distance": unit,
                              "opacity_aov": comp == "front_to_back"})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the drawn TFs' opacities flushed to 0 at some step, said once each
            img = _image(scene)
        C, T = _twin(scene)
        ref = np.r_[C, [1.0 - T] if comp == "front_to_back" else []]
        assert np.all(np.isfinite(img)) and np.ptp(img, axis=0).max() == 0.0, it
        ratio = float((np.abs(img[0] - ref) / (2e-6 + 2e-5 * np.abs(ref))).max())
        worst = max(worst, ratio)
        assert ratio <= 1.0, (it, img[0], ref)
    print(f"worst error / bound {worst:.3f}")

