"""Review 36: numerical stability on hard cases, through the integrator as a user sets it up.

Each case is a scene of ``mi.load_dict`` (or an XML file) rendered by ``mi.render`` and checked against
an analytic value derived in the docstring or against the float64 twin :func:`rcq.march.march_ref.march_ref`
(:func:`rcq.optics.composite.twins.composite_int_ref` for fixed point) on the camera's rays. The camera is
orthographic along -z through a box of [-1, 1]^3 whose data varies along z alone, so every pixel's ray
sees the same profile and the twin's ray through (0.1, 0.05) stands for all of them.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from rcq.volume.grid import find_grid
from tests.conftest import camera_direction

BG = np.array([0.9, 0.7, 0.5])
C0 = np.array([1.0, 0.5, 0.25])


def _scene(data, integrator, env=True, lights=None, res=4):
    """One cube of gridvolume ``data`` (Z, Y, X) filling [-1, 1]^3, seen head-on along -z."""
    d = {
        "type": "scene",
        "integrator": {"type": "raycast", "termination": 0.0, **integrator},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "cube": {
            "type": "cube", "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous", "albedo": 0.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.asarray(data, np.float32)[..., None]),
                            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)},
            },
        },
    }
    if env:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": BG.tolist()}}
    for k, light in enumerate(lights or []):
        d[f"light{k}"] = light
    return d


def _profile(zvals, xy=4):
    """Data varying along z alone: (Z, xy, xy)."""
    z = np.asarray(zvals, np.float32)
    return np.broadcast_to(z[:, None, None], (len(z), xy, xy)).copy()


def _render(d, spp=1, seed=0):
    scene = mi.load_dict(d)
    return scene, np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)


def _twin(scene, env=True, lights=(), d=((0.0, 0.0, -1.0),)):
    """The float64 twin's radiance on the ray through (0.1, 0.05) along ``d`` (the ideal (0, 0, -1); review316:
    or the camera's own, :func:`tests.conftest.camera_direction`), with the scene's resolved options."""
    C, T = march_ref(find_grid(scene), scene.integrator().options, np.array([[0.1, 0.05, 5.0]]),
                     np.array(d, np.float64), lights=lights, view=(0.0, 0.0, 1.0))
    C = np.zeros(3) if C is None else C[0]
    return C + T[0] * (BG if env else 0.0), T[0]


def _flat_tf(alpha, c=C0):
    a = float(np.float32(alpha))
    return f"0 {c[0]} {c[1]} {c[2]} {a!r}; 10 {c[0]} {c[1]} {c[2]} {a!r}"


# --------------------------------------------------------------------------
# Phong: a backlight straight along the view, and a zero gradient


# slow tier (session 36): five of the eight; the default run keeps the integral shininess with a gradient in
# [ramp-32.0-post], the non-integral one in [ramp-7.5-pre], the zero gradient in [constant-32.0-pre]
@pytest.mark.parametrize("data, shininess, order", [
    ('ramp', 32.0, 'post'),
    pytest.param('ramp', 32.0, 'pre', marks=pytest.mark.slow),
    pytest.param('ramp', 7.5, 'post', marks=pytest.mark.slow),
    ('ramp', 7.5, 'pre'),
    pytest.param('constant', 32.0, 'post', marks=pytest.mark.slow),
    ('constant', 32.0, 'pre'),
    pytest.param('constant', 7.5, 'post', marks=pytest.mark.slow),
    pytest.param('constant', 7.5, 'pre', marks=pytest.mark.slow)])
def test_phong_backlight_along_the_view_is_finite(order, shininess, data):
    """A directional light shining straight into the camera (``direction`` (0, 0, 1), the camera on +z
    looking down -z: L = -V at every sample) behind a shaded volume.

    User's steps: ``mi.load_dict`` of a grid with ``tf=linear``, ``shading=phong`` and a
    ``directional`` emitter of direction (0, 0, 1); ``mi.render``.

    Before: every pixel NaN with an integral shininess (the default 32): the half vector
    ``dr.normalize(L + V)`` of L + V = 0 is 0 * inf; 7.5 hid it behind a select. The float64 twin was NaN
    too. After: the half vector is 0 there (no highlight), and n, turned towards V, gives n . L <= 0 (no
    diffuse): only the ambient term, c' = 0.2 c. Analytic: 8 voxels of opacity 0.3 head-on,
    C = 0.2 c (1 - 0.7^8) + BG 0.7^8; measured equal to 3e-8, and to the twin to 3e-8. A zero gradient
    (constant data) gives the same ambient-only colour.
    """
    prof = np.linspace(0.0, 1.0, 8) if data == "ramp" else np.full(8, 0.5)
    sun = {"type": "directional", "direction": [0.0, 0.0, 1.0], "irradiance": {"type": "rgb", "value": [1, 1, 1]}}
    integ = {"tf": "linear", "tf_points": _flat_tf(0.3), "shading": "phong", "shininess": shininess,
             "order": order, "samples_per_voxel": 2.0}
    scene, img = _render(_scene(_profile(prof), integ, lights=[sun]))
    assert np.all(np.isfinite(img))
    T = (1.0 - float(np.float32(0.3)))**8  # the TF's opacity as the scene holds it (float32)
    expected = 0.2 * C0 * (1 - T) + BG * T
    assert np.abs(img[..., :3] - expected).max() < 1e-6
    from rcq.optics.shade import Light
    twin, _ = _twin(scene, lights=[Light("directional", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0))])
    assert np.abs(twin - expected).max() < 1e-12


def test_phong_backlight_gradient_is_finite():
    """The Phong coefficients' gradient under the same backlight (through Dr.Jit's AD).

    User's steps: the scene above (post, shininess 32), ``dr.enable_grad`` on ``integrator.specular`` and
    ``integrator.ambient``, ``dr.backward`` of the image's mean. Before the fix the image was NaN while
    these gradients were not (measured: specular 0, ambient 0.549705); checked here so that the fix keeps
    them: d/d specular = 0 (no highlight), d/d ambient = mean over channels of c (1 - T) = (1 + 0.5 +
    0.25)/3 (1 - 0.7^8),
    measured within 1e-6.
    """
    sun = {"type": "directional", "direction": [0.0, 0.0, 1.0], "irradiance": {"type": "rgb", "value": [1, 1, 1]}}
    integ = {"tf": "linear", "tf_points": _flat_tf(0.3), "shading": "phong", "samples_per_voxel": 2.0}
    scene = mi.load_dict(_scene(_profile(np.linspace(0.0, 1.0, 8)), integ, lights=[sun]))
    params = mi.traverse(scene)
    keys = {name: next(k for k in params.keys() if k.endswith("." + name)) for name in ("specular", "ambient")}
    for k in keys.values():
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params=params, spp=1, seed=1)
    dr.backward(dr.mean(img, axis=None))
    g = {name: float(np.ravel(dr.grad(params[k]))[0]) for name, k in keys.items()}
    assert np.isfinite(g["specular"]) and np.isfinite(g["ambient"])
    assert g["specular"] == 0.0
    T = (1.0 - float(np.float32(0.3)))**8
    assert abs(g["ambient"] - C0.mean() * (1 - T)) < 1e-6


# --------------------------------------------------------------------------
# opacity correction under sub- and supersampling; the twin without it


@pytest.mark.parametrize("mode", ["linear", "physical"])
@pytest.mark.parametrize("f", [0.5, 4.0])
@pytest.mark.parametrize("corrected", [True, False])
def test_opacity_correction_under_sub_and_supersampling_matches_the_twin(mode, f, corrected):
    """A smooth z profile (8 voxels, 0.5 + 0.4 sin 6z) at f = 0.5 and 4, with and without
    ``opacity_correction``, against :func:`march_ref` on the camera's ray; a uniform slab against the
    analytic value.

    User's steps: ``mi.load_dict`` with ``samples_per_voxel`` f and ``opacity_correction`` (a TF, or
    physical mode); ``mi.render``; the twin with ``scene.integrator().options``.

    Before: ``march_ref`` ignored ``opacity_correction=false`` (it weighed every sample by its length):
    it disagreed with the kernel by 0.060 (TF, f = 0.5), 0.0016 (TF, f = 4), 0.21 and 0.32 (physical,
    f = 0.5 and 4; the kernel's T at f = 4 is 0.017, the twin's 0.33). After: every sample weighs one
    voxel length h in the twin too: agreement within 3e-8 in all eight cases (measured). The uniform
    slab (opacity a = 0.3, 8 voxels, head-on): n = 8 f samples; corrected T = 0.7^8 at any f,
    uncorrected T = 0.7^n (n = 4 at f = 0.5: 0.24; 32 at f = 4: 1.1e-5).
    """
    prof = 0.5 + 0.4 * np.sin(6 * np.linspace(0.0, 1.0, 8))
    integ = {"samples_per_voxel": f, "opacity_correction": corrected}
    if mode == "linear":
        integ.update(tf="linear", tf_points="0 1 0.5 0.25 0.3; 1 0.2 0.5 1 0.6")
    scene, img = _render(_scene(_profile(prof), integ))
    assert np.all(np.isfinite(img))
    twin, _ = _twin(scene)
    assert np.abs(img[..., :3] - twin).max() < 1e-6
    if mode == "linear":
        scene, img = _render(_scene(_profile(np.full(8, 0.5)), {**integ, "tf_points": _flat_tf(0.3)}))
        a = float(np.float32(0.3))
        T = (1 - a) ** (8 if corrected else 8 * f)
        assert np.abs(img[..., :3] - (C0 * (1 - T) + BG * T)).max() < 1e-6
        assert np.abs(_twin(scene)[1] - T) < 1e-12


# --------------------------------------------------------------------------
# fog and near-opaque samples, every order and both compositings


@pytest.mark.parametrize("alpha", [1e-7, 1 - 1e-7])
# slow tier (session 35): [samples_per_voxel=64.0-*] (plain post at f = 64, 0.4 s cold each); the default run keeps
# fog's 512 samples and the near-opaque slab at f = 64 in [samples_per_voxel=64.0-compositing=back_to_front-1e-07]
# and [samples_per_voxel=64.0-error_target=1e-06-1e-07] (and their 0.9999999 twins)
@pytest.mark.parametrize("extra", [
    {"samples_per_voxel": 0.5}, pytest.param({"samples_per_voxel": 64.0}, marks=pytest.mark.slow),
    {"samples_per_voxel": 0.5, "jitter": True},
    {"samples_per_voxel": 64.0, "compositing": "back_to_front"}, {"samples_per_voxel": 0.7, "order": "pre"},
    {"samples_per_voxel": 0.7, "order": "preintegrated"}, {"samples_per_voxel": 64.0, "error_target": 1e-6},
], ids=lambda e: "-".join(f"{k}={v}" for k, v in e.items()))
def test_fog_and_near_opaque_slab(alpha, extra):
    """A uniform slab of 8 voxels, head-on, of TF opacity alpha per voxel: alpha = 1e-7 (fog: 512
    samples of 2e-9 each at f = 64) and 1 - 1e-7, on a black background so that the emission is the whole
    image.

    Analytic: T = (1 - a)^8 whatever the step (a = float32(alpha), as the scene holds it), C = c (1 - T).
    Measured: fog's emission C / (c (1 - T)) within 8e-8 relatively (post, pre, jitter, back to front,
    error_target 1e-6), 5e-7 pre-integrated (its table); near-opaque within 6e-8 absolutely. Stated:
    1e-6 relatively (fog), 1e-6 absolutely (opaque), and the twin's T to 1e-8 relatively.
    """
    a = float(np.float32(alpha))
    integ = {"tf": "linear", "tf_points": _flat_tf(alpha), **extra}
    scene, img = _render(_scene(_profile(np.full(8, 5.0)), integ, env=False), spp=2 if extra.get("jitter") else 1)
    assert np.all(np.isfinite(img))
    T = np.exp(8 * np.log1p(-a))
    expected = C0 * (1 - T)
    if alpha < 0.5:
        assert np.abs(img[..., :3] / expected - 1).max() < 1e-6
    else:
        assert np.abs(img[..., :3] - expected).max() < 1e-6
    if extra.get("order") != "preintegrated":  # the twin classifies at midpoints: post's rule
        assert abs(_twin(scene, env=False)[1] / T - 1) < 1e-8  # pre: 1.3e-9 (its classified grid)


def test_fog_slab_from_an_xml_scene(tmp_path):
    """The fog slab as a user writes it in XML (``mi.load_file``): a gridvolume of 8^3 voxels from a
    ``.vol`` file, ``tf_points`` of opacity 1e-7, f = 64 (512 samples of 1.6e-9 each), no environment.

    Analytic as above: C = c (1 - (1 - a)^8) = 8e-7 c; measured within 8e-8 relatively; stated 1e-6.
    """
    from rcq.io.volfile import write_vol

    write_vol(str(tmp_path / "slab.vol"), np.full((8, 8, 8), 5.0, np.float32))
    a = float(np.float32(1e-7))
    (tmp_path / "fog.xml").write_text(f"""<scene version="3.0.0">
    <integrator type="raycast">
        <string name="tf" value="linear"/>
        <string name="tf_points" value="0 1 0.5 0.25 {a!r}; 10 1 0.5 0.25 {a!r}"/>
        <float name="samples_per_voxel" value="64"/><float name="termination" value="0"/>
    </integrator>
    <sensor type="orthographic">
        <transform name="to_world">
            <scale x="0.5" y="0.5"/><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="slab.vol"/>
                <transform name="to_world"><scale value="2"/><translate x="-1" y="-1" z="-1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>""", encoding="utf-8")
    img = np.array(mi.render(mi.load_file(str(tmp_path / "fog.xml")), spp=1), dtype=np.float64)
    expected = C0 * (1 - np.exp(8 * np.log1p(-a)))
    assert np.all(np.isfinite(img))
    assert np.abs(img[..., :3] / expected - 1).max() < 1e-6


# --------------------------------------------------------------------------
# few bits of fixed point, both orders


@pytest.mark.parametrize("bits, compositing, rounding", [
    (1, "front_to_back", "nearest"), (1, "back_to_front", "truncate"), (2, "back_to_front", "nearest"),
    (2, "front_to_back", "truncate"), (3, "front_to_back", "nearest"), (3, "back_to_front", "nearest"),
])
@pytest.mark.parametrize("alpha", [0.3, 1 - 1e-7])
def test_few_bits_match_the_integer_twin(bits, compositing, rounding, alpha):
    """1, 2 and 3 fractional bits, front to back and back to front, at f = 3 (24 samples of the
    corrected opacity 1 - (1 - a)^(1/3)), against :func:`composite_int_ref` (exact rationals).

    User's steps: ``mi.load_dict`` with ``accumulation_bits``, ``compositing``, ``rounding``; ``mi.render``.
    Measured: equal to the integer twin in every case (the whole sweep of 1-3 bits x both orders x both
    roundings x opacities 0, 1e-7, 0.3, 0.5, 0.75, 1 - 1e-7, 1 x f 0.5, 1, 3 x with and without a
    background: 0 of 168 differ by more than 1e-6); stated 1e-6 (the front-to-back background is added in
    float32).
    """
    from rcq.optics.composite.twins import composite_int_ref

    a = float(np.float32(alpha))
    integ = {"tf": "linear", "tf_points": _flat_tf(alpha), "accumulation_bits": bits, "compositing": compositing,
             "rounding": rounding, "samples_per_voxel": 3.0}
    _, img = _render(_scene(_profile(np.full(8, 5.0)), integ))
    assert np.all(np.isfinite(img))
    corrected = -np.expm1(np.log1p(-a) / 3.0)
    C, _ = composite_int_ref([[C0.tolist()] * 24], [[corrected] * 24], BG.tolist(), compositing=compositing,
                             accumulation_bits=bits, rounding=rounding)
    assert np.abs(img[..., :3] - C[0]).max() < 1e-6


# --------------------------------------------------------------------------
# steep TFs, TF points at grid values, data at 0 and 1, grids of 1 x 1 x N and 2 x 2 x 2

STEP = "0 0 0 0 0; 0.5 0 0 0 0; 0.5000001 1 0.5 0.25 0.9; 1 1 0.5 0.25 0.9"
NODES = "0 1 0 0 0.7; 0.2 1 0.5 0 0.4; 0.8 0 1 0.5 0.05; 1 0 0 1 0.2"


@pytest.mark.parametrize("case", ["step between neighbours", "data at the TF's nodes, 0 and 1",
                                  "1x1xN at nodes", "2x2x2 step", "2x2x2 physical"])
@pytest.mark.parametrize("order", ["post", "pre"])
# slow tier (session 35): [64.0-*] (the heaviest, 0.4 to 0.5 s cold each); the default run keeps the hard TFs and tiny
# grids against the twin at f = 0.5 and 2 in [0.5-post-step between neighbours] and the others of f 0.5 and 2, and
# the rate's end f = 64 against the twin in ::test_extreme_rates_and_termination_match_the_twin
@pytest.mark.parametrize("f", [0.5, 2.0, pytest.param(64.0, marks=pytest.mark.slow)])
def test_steep_tf_and_tiny_grids_match_the_twin(case, order, f):
    """Hard TFs and grids against :func:`march_ref` on the camera's ray.

    * step between neighbours: voxels alternate 0.2 and 0.8 along z and the TF jumps from 0 to 0.9 between
      0.5 and 0.5000001 (a slope of 9e6 per unit value), half-way between two neighbouring voxels' values;
    * data at the TF's nodes, 0 and 1: voxels 0, 0.2, 0.8, 1 (every one a control point, the ends the TF's
      first and last);
    * 1 x 1 x N: the same values in a grid one voxel wide and high;
    * 2 x 2 x 2: values 0 and 1 along z (the step TF; physical mode, sigma 0 and 3).

    Measured: within 1e-6 of the twin, post and pre, at f = 0.5, 1, 2 and 64, but for one ill-conditioned
    case: post at f = 0.5 samples the step scene exactly half-way between two voxels, at the value 0.5
    that the kernel's float32 gives (alpha 0: the image is the background) while the twin's float64 mean
    of float32(0.2) and float32(0.8) is 0.5 + 7.5e-9, where the TF's slope of 9e6 gives alpha 0.067
    (0.35 apart). There the kernel is checked against the twins of the step moved by one float32 ulp
    (6e-8) either way: it lies between them, and they lie more than 0.1 apart (the ill-conditioned case it is;
    review316: the twins on the camera's own ray (:func:`tests.conftest.camera_direction`), whose samples under
    Intel's AVX2 rsqrt, where the head-on ray is an ulp short of unit length, lie up to 2.5e-7 in value past the
    half-way point, and there with the step moved by 4e-7, the kernel's float32 rounding of such points: on the
    exact ray's twins the kernel's image was 0.23 above their range there, and the kernel's and the twin's 0.35
    apart on the exact ray is not a fact of that CPU). Stated 2e-6.
    """
    if case == "2x2x2 physical" and order == "pre":
        pytest.skip("pre classifies with a TF")
    prof, xy, integ = {
        "step between neighbours": ([0.2, 0.8] * 4, 4, {"tf": "linear", "tf_points": STEP}),
        "data at the TF's nodes, 0 and 1": ([0, 0.2, 0.8, 1, 1, 0.8, 0.2, 0], 4, {"tf": "linear", "tf_points": NODES}),
        "1x1xN at nodes": ([0, 0.2, 0.8, 1, 1, 0.8, 0.2, 0], 1, {"tf": "linear", "tf_points": NODES}),
        "2x2x2 step": ([0, 1], 2, {"tf": "linear", "tf_points": STEP}),
        "2x2x2 physical": ([0, 3], 2, {}),
    }[case]
    if integ:
        integ["order"] = order
    scene, img = _render(_scene(_profile(prof, xy), {**integ, "samples_per_voxel": f}))
    assert np.all(np.isfinite(img))
    twin, _ = _twin(scene)
    if case == "step between neighbours" and order == "post" and f == 0.5:
        cam = camera_direction(scene)  # (review316) the twins on the kernel's ray: its samples' values are the case
        from rcq.optics.transfer import LinearTF

        integ = scene.integrator()
        pts = np.array(integ.options.tf.points)
        ends = []
        # (review316) one ulp of the step either way on the exact ray, whose samples sit on binary fractions (the
        # kernel's float32 points exact); on a ray an ulp off unit length the kernel rounds each point a + b t to
        # float32 (half an ulp of z < 1, 3e-8, for the product and for the sum: 6e-8 of the unit cube, 4.8e-7 of
        # a voxel, 2.9e-7 of a value that changes by 0.6 a voxel): the step moved by 4e-7 either way
        step = 6e-8 if np.array_equal(cam, [[0.0, 0.0, -1.0]]) else 4e-7
        for shift in (-step, step):
            moved = pts.copy()
            moved[1:3, 0] += shift
            integ.set_options(tf_points="; ".join(" ".join(map(repr, row)) for row in moved.tolist()))
            assert isinstance(integ.options.tf, LinearTF)
            ends.append(_twin(scene, d=cam)[0])
        lo, hi = np.minimum(*ends), np.maximum(*ends)
        assert np.all((img[..., :3] >= lo - 2e-6) & (img[..., :3] <= hi + 2e-6))
        assert np.max(hi - lo) > 0.1  # the ill-conditioned case it is: an ulp of the TF moves the twin by that
        return
    assert np.abs(img[..., :3] - twin).max() < 2e-6


def test_tf_ties_are_refused_naming_tf_points():
    """Two control points at the same value (a tie) are refused, naming the values; a step written one
    float32 apart (0.5, 0.50000006) is taken and renders finite."""
    with pytest.raises(Exception, match="strictly increasing"):
        mi.load_dict(_scene(_profile([0.5] * 4), {"tf": "linear", "tf_points": "0 0 0 0 0; 0.5 0 0 0 0; "
                                                 "0.5 1 1 1 1; 1 1 1 1 1"}))
    _, img = _render(_scene(_profile([0.5, 0.50000006] * 4), {
        "tf": "linear", "tf_points": "0 0 0 0 0; 0.5 0 0 0 0; 0.50000006 1 1 1 0.9; 1 1 1 1 0.9"}))
    assert np.all(np.isfinite(img))


# --------------------------------------------------------------------------
# pre-integrated: against a float64 pre-integrated twin, a zero-width (constant) segment included


def _preintegrated_twin(scene, f, n):
    """float64 pre-integration along the camera's ray: n whole segments of h/f from the entry face, each
    :func:`rcq.volume.preintegrate.segment_ref` of its end values (the closed form where they are equal:
    the zero-width segment), composited."""
    from rcq.volume.grid import lookup_ref
    from rcq.volume.preintegrate import segment_ref

    grid, opts = find_grid(scene), scene.integrator().options
    ends = np.linspace(1.0, 0.0, n + 1)  # local z of the segment ends, front first (the ray runs down z)
    v = [lookup_ref(grid.stored_data(), np.array([[0.55, 0.525, z]]), grid.wrap, grid.filter)[0] for z in ends]
    C, T = np.zeros(3), 1.0
    for k in range(n):
        c, a = segment_ref(opts.tf, float(v[k]), float(v[k + 1]), 1.0 / f)
        C, T = C + T * c, T * (1 - a)
    return C + T * BG


# slow tier (session 36): six of the nine; the default run keeps each profile and each rate against the float64
# twin once, in [0.5-ramp] (the loosest: 3.4e-5), [2.0-nodes] and [1.0-constant] (Engel's 0/0 diagonal)
@pytest.mark.parametrize("f, prof", [
    (0.5, 'ramp'),
    pytest.param(0.5, 'nodes', marks=pytest.mark.slow),
    pytest.param(0.5, 'constant', marks=pytest.mark.slow),
    pytest.param(1.0, 'ramp', marks=pytest.mark.slow),
    pytest.param(1.0, 'nodes', marks=pytest.mark.slow),
    (1.0, 'constant'),
    pytest.param(2.0, 'ramp', marks=pytest.mark.slow),
    (2.0, 'nodes'),
    pytest.param(2.0, 'constant', marks=pytest.mark.slow)])
def test_preintegrated_matches_its_float64_twin(prof, f):
    """``order=preintegrated`` on a linear ramp, on data at the TF's nodes, and on constant data (every
    segment zero-width in value: s_f = s_b, Engel's 0/0, the table's diagonal), 8 voxels, f = 0.5, 1, 2
    (whole segments: 8 f of them), against a float64 pre-integration of the same segments.

    Measured: within 3.4e-5 (ramp, f = 0.5: the table's bilinear lookup and its 64 sub-steps), 3e-7 at
    f = 1, 5e-6 at f = 2; constant data within 2e-7; stated 1e-4. (Against the converged image, the dense
    twin at f = 64, pre-integration errs by 0.09 at f = 0.5 on the ramp: its segments assume the value
    linear between their ends, which the clamped half voxels at the faces are not; 1e-5 at f = 2.)
    """
    z = np.linspace(0.0, 1.0, 8)
    values = {"ramp": z, "nodes": [0, 0.2, 0.6, 1, 1, 0.6, 0.2, 0], "constant": np.full(8, 0.6)}[prof]
    integ = {"tf": "linear", "tf_points": "0 1 0 0 0.1; 0.2 1 0.5 0 0.4; 0.6 0 1 0.5 0.05; 1 0 0 1 0.8",
             "order": "preintegrated", "samples_per_voxel": f}
    scene, img = _render(_scene(_profile(values), integ))
    assert np.all(np.isfinite(img))
    assert np.abs(img[..., :3] - _preintegrated_twin(scene, f, int(round(8 * f)))).max() < 1e-4


# --------------------------------------------------------------------------
# rates, termination and error_target at their ends


@pytest.mark.parametrize("name, value, allowed", [
    ("samples_per_voxel", 1e-3, r"\[0.5, 64\]"), ("samples_per_voxel", 1e3, r"\[0.5, 64\]"),
    ("termination", 1.0, r"\[0, 1\)"), ("error_target", 1e-7, r"\[1e-06, 1\]"),
    ("error_target", 10.0, r"\[1e-06, 1\]"),
])
def test_rates_and_targets_out_of_range_are_refused_naming_them(name, value, allowed):
    """samples_per_voxel 1e-3 and 1e3, termination 1, error_target 1e-7 and 10: refused with the parameter
    and its range named, from ``mi.load_dict`` and from ``params.update()`` (which keeps the old value)."""
    with pytest.raises(Exception, match=f"'{name}' must .*{allowed}"):
        mi.load_dict(_scene(_profile([1.0] * 4), {name: value}))
    scene = mi.load_dict(_scene(_profile([1.0] * 4), {}))
    params = mi.traverse(scene)
    key = next((k for k in params.keys() if k.endswith("." + name)), None)
    if key is None:  # not traversed (error_target): set_options validates as XML does
        with pytest.raises(Exception, match=f"'{name}' must .*{allowed}"):
            scene.integrator().set_options(**{name: value})
        return
    params[key] = value
    with pytest.raises(Exception, match=f"'{name}' must .*{allowed}"):
        params.update()


# slow tier (session 36): [0.0-64.0] and [1e-30-64.0]; the default run keeps f = 64 in [0.999999-64.0] and each
# termination at f = 0.5 in [0.0-0.5], [1e-30-0.5], [0.999999-0.5]
@pytest.mark.parametrize("termination, f", [
    (0.0, 0.5),
    pytest.param(0.0, 64.0, marks=pytest.mark.slow),
    (1e-30, 0.5),
    pytest.param(1e-30, 64.0, marks=pytest.mark.slow),
    (0.999999, 0.5),
    (0.999999, 64.0)])
def test_extreme_rates_and_termination_match_the_twin(f, termination):
    """The rates' ends (f = 0.5, 64) with termination off (0), at 1e-30 and at 0.999999 (every ray stops
    after its first sample whose T falls below it) on a smooth profile, TF and physical mode, against
    :func:`march_ref` (which stops rays by the same rule). Measured within 7e-8; stated 1e-6."""
    prof = _profile(0.5 + 0.4 * np.sin(6 * np.linspace(0.0, 1.0, 16)))
    for integ, data in (({"tf": "linear", "tf_points": "0 0 0 0 0; 0.3 1 0.2 0.1 0.2; 0.6 0.2 1 0.3 0.6; "
                          "1 0.1 0.2 1 0.9"}, prof), ({}, 4 * prof)):
        scene, img = _render(_scene(data, {**integ, "samples_per_voxel": f, "termination": termination}))
        assert np.all(np.isfinite(img))
        assert np.abs(img[..., :3] - _twin(scene)[0]).max() < 1e-6


@pytest.mark.parametrize("target", [1e-6, 1.0])
@pytest.mark.parametrize("mode", ["linear", "physical"])
def test_error_target_at_its_ends_matches_the_twin(target, mode):
    """``error_target`` 1e-6 (every step clipped at h/64) and 1 (the coarsest, h/f at f = 2) on a smooth
    profile, against :func:`march_ref` with the same target (its own float64 block walk picks the steps).
    Measured within 1.9e-8 (1e-6) and 4.2e-8 (1) with a TF, 1e-9 physical; stated 1e-6."""
    prof = _profile(0.5 + 0.4 * np.sin(6 * np.linspace(0.0, 1.0, 16)))
    integ = {"error_target": target}
    if mode == "linear":
        integ.update(tf="linear", tf_points="0 0 0 0 0; 0.3 1 0.2 0.1 0.2; 0.6 0.2 1 0.3 0.6; 1 0.1 0.2 1 0.9")
    scene, img = _render(_scene(prof if mode == "linear" else 4 * prof, integ))
    assert np.all(np.isfinite(img))
    assert np.abs(img[..., :3] - _twin(scene)[0]).max() < 1e-6


@pytest.mark.parametrize("bits", [0, 12])
def test_jitter_below_one_sample_per_voxel_on_a_uniform_slab(bits):
    """``jitter`` at f = 0.5 (steps of two voxels, the first shortened to a random fraction): on a uniform
    slab the opacity correction by each segment's length makes every jittered layout give the same
    T = (1 - a)^8, a = 0.5, 8 voxels: C = c (1 - T) + BG T, in float and in 12-bit fixed point (each
    segment's corrected opacity coded: within n 2^-12 = 1.2e-3 for the n <= 5 samples). Measured: float
    within 8e-8 over 4 spp, 12 bits within 1.8e-4."""
    integ = {"tf": "linear", "tf_points": _flat_tf(0.5), "samples_per_voxel": 0.5, "jitter": True,
             "accumulation_bits": bits}
    _, img = _render(_scene(_profile(np.full(8, 5.0)), integ), spp=4, seed=3)
    assert np.all(np.isfinite(img))
    T = 0.5**8
    assert np.abs(img[..., :3] - (C0 * (1 - T) + BG * T)).max() < (1e-6 if bits == 0 else 5 * 2.0**-12)


# (fixed point back to front before an environment brighter than 1: rendered now, tests/test_review43.py)
