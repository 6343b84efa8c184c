"""review92: a Mitsuba user renders raycast in the variant and lighting they already use, against volpath."""

import math

import mitsuba as mi
import numpy as np
import pytest

import rcq


def _cube_scene(sigma_t):
    """An orthographic camera looking down -z at [-0.5, 0.5]^2, a constant sky of 1 and a cube [-1, 1]^3 of
    homogeneous medium (albedo 0, ``sigma_t`` a <float>): every camera ray crosses 2 units of it."""
    d = {
        "type": "scene",
        "integrator": {"type": "raycast"},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
            "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "sky": {"type": "constant", "radiance": 1.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": sigma_t, "albedo": 0.0}},
    }
    return d


@pytest.mark.skipif("llvm_ad_spectral_polarized" not in mi.variants(), reason="variant not built")
def test_spectral_polarized_variant_renders_a_homogeneous_medium():
    """A user of llvm_ad_spectral_polarized renders a homogeneous medium (a <float> sigma_t) with raycast.
    Before: every render failed inside find_grids with nanobind's "(): incompatible function arguments ...
    (self, arg: mitsuba.UnpolarizedSpectrum) ... Invoked with types: mitsuba.SurfaceInteraction3f,
    mitsuba.Spectrum" (the constant's spectrum was read at wavelengths built as mi.Spectrum, a Mueller matrix
    there), also for `rcq compare absorb --variant llvm_ad_spectral_polarized`. Now it renders; by Beer-Lambert
    over the 2 units each ray crosses, sigma_t 0.75's pixels over sigma_t 0.25's are exp(-(0.75 - 0.25) * 2) =
    exp(-1) = 0.367879 (the sky's colour conversion cancels), and rcq compare absorb agrees with volpath there
    (p(image mean) 0.668)."""
    rcq.set_variant("llvm_ad_spectral_polarized")
    dense = np.array(mi.render(mi.load_dict(_cube_scene(0.75))), np.float64)
    thin = np.array(mi.render(mi.load_dict(_cube_scene(0.25))), np.float64)
    assert np.all(thin > 0.1)
    np.testing.assert_allclose(dense / thin, math.exp(-1.0), rtol=1e-5)


def _sun_grid_scene(g, travel):
    """A 4^3 grid of ones in [-1, 1]^3 (albedo 0.8, hg ``g``) under a sun of irradiance (3, 2, 1) travelling along
    ``travel``, seen by an orthographic camera looking down -z (every camera ray's direction (0, 0, -1))."""
    from tests.conftest import grid_scene

    d = grid_scene(np.ones((4, 4, 4)), albedo=0.8, res=(4, 4))
    d["cube"]["interior"]["phase"] = {"type": "hg", "g": g}
    d["sun"] = {"type": "directional", "direction": travel, "irradiance": {"type": "rgb", "value": [3, 2, 1]}}
    return mi.load_dict(d)


@pytest.mark.parametrize("g", [0.9, -0.9, 0.3])
def test_agreement_floor_takes_a_suns_phase_at_its_angle(g):
    """The agreement test's per-pixel floor (sample_bound_image) under a directional light. At max_depth 2
    volpath's one scattering vertex lies on the pixel's camera ray, and a directional light's next-event
    weight there is at most albedo * E * p(wi . wo), wi = -d back along the ray, wo = -travel towards the
    light: cos = d . travel, one value along the ray. Here d = (0, 0, -1) and the sun travels along +x, so
    cos = 0 exactly and p = (1 - g^2) / (4 pi (1 + g^2)^1.5): for g = +-0.9, 0.19 / (4 pi 2.4351) = 0.006209,
    and the bound 0.8 * 3 * 0.006209 = 0.014902. Before, the floor took the phase function's largest value
    over every angle, (1 + |g|) / (4 pi (1 - |g|)^2) = 15.12 at |g| = 0.9: 36.29, 2435 times the bound."""
    from rcq.analysis.compare import sample_bound_image

    scene = _sun_grid_scene(g, [1, 0, 0])
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    bound = sample_bound_image(scene, grids)
    expected = 0.8 * 3.0 * (1 - g * g) / (4 * math.pi * (1 + g * g) ** 1.5)
    assert bound.shape == (4, 4)
    np.testing.assert_allclose(bound, expected, rtol=1e-6)


def test_agreement_floor_of_a_sun_towards_the_camera_is_the_forward_peak():
    """The same floor with the sun travelling straight at the camera (+z, against d = (0, 0, -1)): Mitsuba's
    cos = d . travel = -1, the forward peak for g = 0.9, p = (1 - g^2) / (4 pi (1 - g)^3) = 0.19 / (4 pi 0.001)
    = 15.12, so the floor stays the largest value there (0.8 * 3 * 15.12 = 36.29), as before; for g = -0.9
    the same angle is its trough, (1 - g^2) / (4 pi (1 + |g|)^3) = 0.002204 (bound 0.005290)."""
    from rcq.analysis.compare import sample_bound_image

    for g, p in ((0.9, 0.19 / (4 * math.pi * 0.1**3)), (-0.9, 0.19 / (4 * math.pi * 1.9**3))):
        scene = _sun_grid_scene(g, [0, 0, 1])
        grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
        np.testing.assert_allclose(sample_bound_image(scene, grids), 0.8 * 3.0 * p, rtol=1e-6)


# slow tier (session 37): the default run keeps the per-pixel floor at the sun's angle, not the phase's peak (the
# fix: 2435 times too high at g = 0.9) in tests/test_review92.py::test_agreement_floor_takes_a_suns_phase_at_its_angle,
# and compare's FAIL of a wrong raycast in tests/test_review24.py::test_compare_checks_the_scenes_own_raycast_options
@pytest.mark.slow
def test_compare_sees_a_wrong_raycast_pixel_by_pixel_at_g_09(tmp_path):
    """A user compares scatter.xml with g = 0.9 (-D g=0.9; the camera sees the sun's light at 127 degrees)
    against volpath, with a raycast known to be wrong (opacity_correction=false, samples_per_voxel=4).
    Before: the per-pixel floor held the phase function's peak (15.1), 5000 times its value at that angle
    (0.0031): max|t| 0.04 over 850 pixels, p(pixel) = p(sum t^2) = p(regions) = 1 (res 32; only the image
    mean failed, 1.5e-5), where at g = 0 the same wrong raycast gives max|t| 53. Now max|t| 52 and every
    test fails (p(pixel) 2.5e-7, the others 0); the right raycast still agrees (max|t| 6.0, p(pixel) 0.59)."""
    from rcq.analysis.compare import run_compare
    from tests.conftest import scene_path

    # res 8 (16 before review216; the compare 5.7 s -> 3.5 s warm, loaded): the wrong raycast is still seen at
    # 8^2 (seeded): max|t| 29.7, p(pixel) 1.3e-7, p(regions) 1.5e-39 over 63 pixels (16^2: 41.5, 5.3e-7, 2.5e-159
    # over 223)
    result = run_compare(scene_path("scatter.xml"), str(tmp_path / "wrong"), res=8, quick=True,
                         defines={"g": "0.9"}, progress=lambda *a, **k: None,
                         raycast_options={"opacity_correction": False, "samples_per_voxel": 4.0})
    agree = result["agreement"]
    assert not agree["passed"]
    assert agree["max_abs_t"] > 10 and agree["p_pixel"] < 1e-3 and agree["p_region"] < 1e-3, agree


def _point_light_scene(tmp_path, g):
    """scatter.xml as a user edits it: its sun replaced by a point light of intensity (8, 7, 6) at (1.5, 2, 1.5),
    outside the medium's box [-1, 1]^3, and hg g = ``g``."""
    import re
    import shutil

    from tests.conftest import scene_path

    text = open(scene_path("scatter.xml"), encoding="utf-8").read()
    text = re.sub(r'<emitter type="directional">.*?</emitter>',
                  '<emitter type="point"><point name="position" x="1.5" y="2" z="1.5"/>'
                  '<rgb name="intensity" value="8, 7, 6"/></emitter>', text, flags=re.S)
    (tmp_path / "data").mkdir(exist_ok=True)
    shutil.copy(scene_path("data/absorb.vol"), tmp_path / "data" / "absorb.vol")
    path = tmp_path / "point.xml"
    path.write_text(text.replace('value="$g"', f'value="{g}"'), encoding="utf-8")
    return str(path)


# slow tier (session 36): [-0.9]; the default run keeps the floor bounding the twin's largest sample weight in every
# pixel in [0.9], its tight case (1.25 to 1.9 times the weight, where g = -0.9 leaves 5.6 to 11)
@pytest.mark.parametrize("g", [0.9, pytest.param(-0.9, marks=pytest.mark.slow)])
def test_agreement_floor_bounds_a_point_lights_samples(tmp_path, g):
    """The per-pixel floor under a point light outside the medium (sample_bound_image) must still bound what one
    volpath sample at max_depth 2 carries: albedo * p(wi . wo) * I / r^2 at a vertex x in the medium's box on
    one of the pixel's camera rays (wi = -d, wo = (light - x) / r). The twin draws 64 rays per pixel through
    Mitsuba's sensor (sample_ray at random film positions inside the pixel) and 200 depths on each between
    the ray's entry and exit of the box, and evaluates that weight in float64: the floor is at least its
    largest in every pixel (measured: 1.25 to 1.9 times it at g = 0.9, 5.6 to 11 at g = -0.9). And it is no
    longer the phase function's peak (15.1 at |g| = 0.9) times the light, as before in every pixel: in most
    pixels it is below a fifth of that now."""
    from rcq.analysis.compare import sample_bound_image

    scene = mi.load_file(_point_light_scene(tmp_path, g), res=8)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    bound = sample_bound_image(scene, grids)
    sensor = scene.sensors()[0]
    rng = np.random.default_rng(5)
    H = W = 8
    pos = np.array([1.5, 2.0, 1.5])
    albedo, inten = 0.8, 8.0
    worst = np.zeros((H, W))
    for i in range(H):
        for j in range(W):
            u = rng.uniform(size=(64, 2))
            px = mi.Point2f(mi.Float(((j + u[:, 0]) / W).astype(np.float32)),
                            mi.Float(((i + u[:, 1]) / H).astype(np.float32)))
            ray, _ = sensor.sample_ray(0.0, 0.5, px, mi.Point2f(0.5, 0.5))
            o = np.stack([np.array(c, np.float64) for c in (ray.o.x, ray.o.y, ray.o.z)], -1)
            d = np.stack([np.array(c, np.float64) for c in (ray.d.x, ray.d.y, ray.d.z)], -1)
            d = np.broadcast_to(d, o.shape) if d.shape != o.shape else d
            with np.errstate(divide="ignore"):
                ta, tb = (-1 - o) / d, (1 - o) / d
            t0, t1 = np.maximum(np.minimum(ta, tb).max(-1), 0), np.maximum(ta, tb).min(-1)
            for k in np.nonzero(t1 > t0)[0]:
                x = o[k] + np.linspace(t0[k], t1[k], 200)[:, None] * d[k]
                wo = pos - x
                rr = np.linalg.norm(wo, axis=1)
                c = (-d[k] @ wo.T) / rr
                p = (1 - g * g) / (4 * math.pi * (1 + g * g + 2 * g * c) ** 1.5)
                worst[i, j] = max(worst[i, j], float((albedo * p * inten / rr**2).max()))
    assert np.count_nonzero(worst) > 30
    assert np.all(bound >= worst), (bound / np.maximum(worst, 1e-30)).min()
    peak = albedo * 0.19 / (4 * math.pi * 0.01) * inten / np.linalg.norm(pos - 1) ** 2  # at the box's corner
    assert np.mean(bound < peak / 5) > 0.5, bound / peak


# slow tier (session 34; session 37: its keeper under a sun slow too): the default run keeps compare's FAIL of the
# wrong raycast in tests/test_review24.py::test_compare_checks_the_scenes_own_raycast_options (absorb), the
# point light's floor in test_agreement_floor_bounds_a_point_lights_samples (against its float64 twin)
@pytest.mark.slow
def test_compare_sees_a_wrong_raycast_pixel_by_pixel_under_a_point_light(tmp_path):
    """A user compares scatter.xml with its sun replaced by a point light and g = 0.9 against volpath, with a
    raycast known to be wrong (opacity_correction=false, samples_per_voxel=4). Before: the floor held the
    phase function's peak: max|t| 0.01 over 850 pixels, p(pixel) = p(sum t^2) = p(regions) = 1 (res 32; only
    the image mean failed, 2.1e-3); the right raycast had max|t| 0.00. Now max|t| 38.5 and every test fails
    (p(pixel) 1.4e-6, the others 0); the right raycast agrees (max|t| 4.9, p(pixel) 0.85)."""
    from rcq.analysis.compare import run_compare

    # res 8 (16 before review216; the compare 6.3 s -> 2.7 s warm, loaded): max|t| 31.3, p(pixel) 1.2e-6,
    # p(regions) 4.6e-51 over 63 pixels at 8^2 (16^2: 32.6, 1.6e-6, 2.0e-177 over 223)
    result = run_compare(_point_light_scene(tmp_path, 0.9), str(tmp_path / "wrong"), res=8, quick=True,
                         progress=lambda *a, **k: None,
                         raycast_options={"opacity_correction": False, "samples_per_voxel": 4.0})
    agree = result["agreement"]
    assert not agree["passed"]
    assert agree["max_abs_t"] > 10 and agree["p_pixel"] < 1e-3 and agree["p_region"] < 1e-3, agree


@pytest.mark.skipif("scalar_spectral" not in mi.variants(), reason="variant not built")
def test_a_scalar_variants_refusal_names_its_jit_twin_and_the_variants_built():
    """A user of scalar_spectral (mi.set_variant('scalar_spectral'), then a scene with raycast) and of
    `rcq render --variant scalar_spectral`. Before: both refusals named llvm_ad_rgb alone ("e.g.
    mi.set_variant('llvm_ad_rgb')"), whatever the scalar variant. Now each names the variant's JIT twin
    (llvm_ad_spectral for scalar_spectral, llvm_ad_rgb for scalar_rgb) and lists the JIT variants this Mitsuba
    has, the ones raycast can run in."""
    from rcq import backend
    from rcq.errors import BackendError

    built = [v for v in mi.variants() if v.startswith(("llvm_", "cuda_"))]
    try:
        mi.set_variant("scalar_spectral")
        with pytest.raises(Exception) as info:
            mi.load_dict({"type": "raycast"})
    finally:
        rcq.set_variant("llvm_ad_rgb")
    msg = str(info.value)
    assert "variant 'scalar_spectral' is not a JIT variant" in msg, msg
    assert "mi.set_variant('llvm_ad_spectral')" in msg and "built here: " + ", ".join(built) in msg, msg
    for variant, twin in (("scalar_spectral", "llvm_ad_spectral"), ("scalar_rgb", "llvm_ad_rgb")):
        with pytest.raises(BackendError) as info:
            backend.set_variant(variant)
        assert f"(e.g. {twin}; built here: " in str(info.value), str(info.value)
    assert mi.variant() == "llvm_ad_rgb"
