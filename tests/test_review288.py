"""review288: a DiffDVR researcher's gradient findings (review281), on a synthetic CT differentiated from Python.

Each test is what the researcher did, what went wrong and the numbers before and after. The CT is review281's:
32 x 32 x 12 int16 HU (soft tissue 40, a bone rod 1200, noise 20), oblique in a sphere, a 6-point linear TF
whose top points are bone.
"""

import os
import traceback
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import fit
from rcq.errors import OptionError

T = mi.ScalarTransform4f
KA = "integrator.tf_points_alpha"
DATA = "vol.interior_medium.sigma_t.data"
#: review281's TF: value, r, g, b, opacity
TF_POINTS = np.array([[-1000, 0, 0, 0, 0], [-200, 0, 0, 0, 0], [0, 0.8, 0.4, 0.3, 0.05],
                      [200, 0.9, 0.5, 0.4, 0.08], [700, 0.95, 0.85, 0.75, 0.3], [1500, 1, 1, 1, 0.9]])
#: the float32 just below 1
BELOW_ONE = float(np.nextafter(np.float32(1.0), np.float32(0.0)))


def _ct():
    """review281's CT as (z, y, x) float32 HU and its grid-to-world transform."""
    nx, ny, nz, sp = 32, 32, 12, np.array([0.7, 0.7, 2.5])
    x, y, z = np.meshgrid(*[(np.arange(n) + 0.5) * s for n, s in zip((nx, ny, nz), sp, strict=True)], indexing="ij")
    c = np.array([nx * 0.7, ny * 0.7, nz * 2.5]) / 2
    hu = np.full((nx, ny, nz), -1000.0)
    hu[np.sqrt(((x - c[0]) / 10) ** 2 + ((y - c[1]) / 9) ** 2) < 1.0] = 40.0
    hu[np.sqrt((x - c[0] - 3) ** 2 + (y - c[1]) ** 2) < 3.0] = 1200.0
    hu = (hu + np.random.default_rng(0).normal(0, 20, hu.shape)).astype(np.int16)
    ext, origin = np.array(hu.shape) * sp, np.array([-11.0, 7.0, 30.0])
    tw = (T().scale(1 / 20) @ T().rotate([0, 0, 1], 20.0) @ T().translate((-(origin + ext / 2)).tolist())
          @ T().translate(origin.tolist()) @ T().scale(ext.tolist()))
    return np.transpose(hu, (2, 1, 0)).astype(np.float32), tw


def _tf(points):
    return "; ".join(" ".join(str(float(v)) for v in row) for row in points)


def _scene(integrator, data=None, res=24, albedo=0.0, scale=1.0, light=False, tw=None):
    if data is None:
        data, tw = _ct()
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 35,
                    "to_world": T().look_at(origin=[0.3, -4.0, 1.0], target=[0, 0, 0], up=[0, 0, 1]),
                    "sampler": {"type": "independent", "sample_count": 1},
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
         "sky": {"type": "constant", "radiance": 0.3 if "tf" in integrator else 1.0},
         "vol": {"type": "sphere", "radius": 0.75, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": albedo, "scale": scale,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": tw}}}}
    if light:
        d["sun"] = {"type": "directional", "direction": [-0.3, 0.5, -1.0], "irradiance": 3.0}
    return mi.load_dict(d)


def _tf_scene(points=TF_POINTS, res=24, **options):
    return _scene({"type": "raycast", "tf": "linear", "tf_points": _tf(points), **options}, res=res)


def _weights(res):
    return np.random.default_rng(1).uniform(0.5, 1.5, (res, res, 3))


def _loss(scene, W, params=None, **kw):
    """review281's loss: the image weighted by W, summed, over the pixels (float64 for the differences)."""
    img = mi.render(scene, params, seed=0, **kw) if params is not None else mi.render(scene, seed=0, **kw)
    if params is not None:
        return dr.sum(img * mi.TensorXf(W.astype(np.float32)), axis=None) / W.shape[0] / W.shape[1]
    return float(np.sum(np.array(img, dtype=np.float64) * W) / W.shape[0] / W.shape[1])


def _alpha_gradient(scene, W):
    p = mi.traverse(scene)
    dr.enable_grad(p[KA])
    p.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dr.backward(_loss(scene, W, p))
    g = np.array(dr.grad(p[KA]))
    dr.disable_grad(p[KA])
    p.update()
    return g, [str(w.message) for w in caught]


def _set_alpha(scene, i, value):
    p = mi.traverse(scene)
    a = np.array(p[KA], dtype=np.float32)
    a[i] = value
    p[KA] = mi.Float(a)
    p.update()


# -- 1. a TF opacity of exactly 1 ------------------------------------------------------------------------------
def test_an_opacity_of_exactly_1_warns_and_one_float_below_it_the_gradient_is_the_image_s():
    """review281 set the top two points' opacity to exactly 1 (as ``dr.clip(a, 0, 1)`` and ``rcq fit`` leave
    them) and took point 4's gradient at f = 2: -0.00874, where the one-sided difference over the last float32
    step is -11.7 and one float below 1 the gradient is -4.967 (central differences -4.853), silently: an opaque
    sample's optical depth is the constant 1e6, which transmits exactly 0, so its share is 0. Now the gradient
    warns, once per integrator, naming the recipe (clip to 0.99999994), and not for points one float below; the
    recipe is checked here: at 1 - 2^-24 and 1 - 2^-23 the gradients bracket the difference over the float32
    step between them (at 24^2: 170.1 and 313.6 around 264.6), and at exactly 1 the gradient is far from it (the
    convention the README states: the opaque samples' share left out), at termination 0 where the image is
    smooth."""
    res = 24
    W = _weights(res)
    P = TF_POINTS.copy()
    P[4:, 4] = 1.0
    scene = _tf_scene(P, res=res, termination=0.0)
    g1, said = _alpha_gradient(scene, W)
    opaque = [m for m in said if "at opacity exactly 1" in m]
    assert len(opaque) == 1 and "[4, 5]" in opaque[0] and "0.99999994" in opaque[0], said
    assert not any("at opacity exactly 1" in m for m in _alpha_gradient(scene, W)[1])  # once per integrator
    for i in (4, 5):
        _set_alpha(scene, i, BELOW_ONE)
    g, said = _alpha_gradient(scene, W)
    assert not any("at opacity exactly 1" in m for m in said)
    # a fresh integrator one float below: no warning either
    P[4:, 4] = BELOW_ONE
    fresh = _tf_scene(P, res=res, termination=0.0)
    g_fresh, said = _alpha_gradient(fresh, W)
    assert not any("at opacity exactly 1" in m for m in said), said
    np.testing.assert_array_equal(g, g_fresh)
    # the difference over the last float32 step below 1 - 2^-24, [1 - 2u, 1 - u], lies between the gradients at
    # its ends (the mean value theorem; the slope r (1-a)^(r-1) grows by sqrt(2) over it at r = 1/2: review281's
    # -4.853 between -3.534 and -4.967), 5 % of slack each side
    u = 2.0 ** -24
    _set_alpha(fresh, 4, np.float32(1 - 2 * u))
    L_lo, g_lo = _loss(fresh, W), _alpha_gradient(fresh, W)[0][4]
    _set_alpha(fresh, 4, np.float32(1 - u))
    fd = (_loss(fresh, W) - L_lo) / u
    lo, hi = sorted((g_lo, g[4]), key=abs)
    assert np.sign(lo) == np.sign(hi) == np.sign(fd) and 0.95 * abs(lo) <= abs(fd) <= 1.05 * abs(hi), (g_lo, fd, g[4])
    assert abs(g1[4] - fd) > 0.5 * abs(fd), (g1[4], fd)  # at exactly 1: the convention, not the image's slope


def test_rcq_fit_keeps_opacities_one_float_below_1():
    """``rcq fit`` clamped opacities to [1e-6, 1]: a point that reached 1 stayed there with the gradient of the
    other samples alone (above). Now its ceiling is 1 - 2^-24 (``fit.ALPHA_CEILING``): a fit from a TF with
    points at exactly 1, its target its own render (a zero gradient: Adam's step is 0), leaves those points at
    0.99999994 after the first step's clamp, where before they stayed at 1.0 (a learning rate of 1e-9: a step
    either way from 1 rounds back to 1 in float32, so the clamp alone decides, whatever the gradient's sign)."""
    assert fit.ALPHA_CEILING == 1.0 - 2.0 ** -24 == BELOW_ONE
    P = TF_POINTS.copy()
    P[4:, 4] = 1.0
    scene = _tf_scene(P, res=8, termination=0.0)
    target = [np.array(mi.render(scene, seed=0), dtype=np.float32)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, points = fit.fit_tf(scene, target, parts=("alpha",), iterations=2, lr=1e-9, start=None)
    assert points[:, 4].max() == BELOW_ONE, points[:, 4]
    assert np.all(points[4:, 4] == BELOW_ONE), points[:, 4]
    # a floor above the ceiling (0.99999997: in [0, 1) as the check had it) is refused, naming the ceiling
    with pytest.raises(OptionError, match=r"alpha_floor .* at most 0\.99999994"):
        fit.fit_tf(scene, target, parts=("alpha",), iterations=1, start=None, alpha_floor=0.99999997)


# -- 2. early termination -------------------------------------------------------------------------------------
def test_a_gradient_with_early_termination_warns_once_where_rays_terminate():
    """review281 took the opacity points' gradient at the default termination 1e-3: the bone points' were +45 %
    and +21 % off those at termination 0, which the README documents (review239) but nothing said. Now: a
    gradient whose render's rays end at or below the threshold warns, once per integrator, naming
    ``termination=0``; the same at termination 0 does not, nor the data's gradient on a thin TF whose rays never
    fall below 1e-3 (the render's kept final state tells), nor the TF points' one pass on it (review297: its own
    final state, after it; before, it warned at its first); forward mode through ``mi.render`` reads the render's
    state too.
    The bias itself is checked so that the warning has something to warn of: at 1e-3 point 4's gradient is off
    that at termination 0 by over 10 % (review281: 45 %)."""
    res = 24
    W = _weights(res)
    g_cut, said = _alpha_gradient(_tf_scene(res=res), W)
    cut = [m for m in said if "a gradient with termination=0.001" in m]
    assert len(cut) == 1 and "termination=0 gives the gradient of the uncut image" in cut[0], said
    g0, said = _alpha_gradient(_tf_scene(res=res, termination=0.0), W)
    assert not any("a gradient with termination" in m for m in said), said
    assert abs(g_cut[4] - g0[4]) > 0.1 * abs(g0[4]), (g_cut[4], g0[4])
    thin = TF_POINTS.copy()
    thin[:, 4] *= 1e-4
    # the data's replay has the render's state; the TF's one pass its own, after it (review297: warned before it)
    for key, warns in ((DATA, False), (KA, False)):
        scene = _tf_scene(thin, res=res)
        p = mi.traverse(scene)
        dr.enable_grad(p[key])
        p.update()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            dr.backward(_loss(scene, W, p))
        assert any("a gradient with termination" in str(w.message) for w in caught) == warns, (key, caught)
    scene = _tf_scene(res=res)
    p = mi.traverse(scene)
    dr.enable_grad(p[KA])
    p.update()
    img = mi.render(scene, p, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dr.forward(p[KA])
        dr.eval(dr.grad(img))
    assert sum("a gradient with termination=0.001" in str(w.message) for w in caught) == 1


# -- 3. seed_grad=0 --------------------------------------------------------------------------------------------
def test_seed_grad_0_is_not_given_and_the_integrator_s_own_render_pins_the_samples():
    """review281 checked a single-scattering gradient (``env_samples=1``, the albedo) against central differences
    of ``mi.render(scene, seed=0)`` and passed ``seed_grad=0`` to pin the gradient's samples to the image's: the
    gradient was 7.7e-3 off, the same as without it (Mitsuba's ``mi.render`` takes 0 for "not given" and derives
    an independent seed; ``seed_grad=seed`` it refuses). The README now gives the recipe that works: central
    differences of ``scene.integrator().render(scene, sensor, seed=s)`` against ``render_backward(scene,
    params, dL, sensor, seed=s)`` (review288 measured 2e-6 apart; bound 1e-4). Session 36: an 8^2 film, not 16^2:
    measured seed_grad=0 1.1e-6 off (bound 1e-5), seed_grad=1 0.25 (over 1e-4), render_backward 8.6e-7 off the
    central difference (bound 1e-4)."""
    res = 8
    data, tw = _ct()
    scene = _scene({"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0, "env_samples": 1},
                   data=np.maximum(data + 1000, 0), tw=tw, res=res, albedo=0.8, scale=2e-3, light=True)
    key = "vol.interior_medium.albedo.value.value"
    W = _weights(res)

    def grad_of(**kw):
        p = mi.traverse(scene)
        dr.enable_grad(p[key])
        p.update()
        dr.backward(_loss(scene, W, p, **kw))
        g = float(dr.grad(p[key])[0])
        dr.disable_grad(p[key])
        p.update()
        return g

    # 0: not given (the same rays; the threads' scatter-adds sum in any order: 4e-7 apart measured), where
    # another seed_grad draws other rays (1: 3e-3 apart at 48^2)
    g_none = grad_of()
    assert abs(grad_of(seed_grad=0) - g_none) <= 1e-5 * abs(g_none)
    assert abs(grad_of(seed_grad=1) - g_none) > 1e-4 * abs(g_none)
    integrator, sensor, p = scene.integrator(), scene.sensors()[0], mi.traverse(scene)

    def render(a):
        p[key] = mi.Float(a)
        p.update()
        return float(np.sum(np.array(integrator.render(scene, sensor, seed=3), dtype=np.float64) * W) / res / res)

    fd = (render(0.81) - render(0.79)) / 0.02
    render(0.8)
    p = mi.traverse(scene)
    dr.enable_grad(p[key])
    p.update()
    integrator.render_backward(scene, p, mi.TensorXf((W / res / res).astype(np.float32)), sensor, seed=3)
    g = float(dr.grad(p[key])[0])
    assert abs(g - fd) <= 1e-4 * abs(fd), (g, fd)


# -- 4. a medium's scale assigned an mi.Float --------------------------------------------------------------------
def test_assigning_an_mi_float_to_the_scale_fails_in_mitsuba_before_any_rcq_code():
    """review281 assigned ``mi.Float`` to a medium's ``scale`` and got a bare ``RuntimeError: std::bad_cast``.
    It is raised by the assignment itself, in Mitsuba's ``SceneParameters.__setitem__`` (the traversed value
    is a Python float), with no rcq frame on the stack: rcq cannot catch it to name the ``data * s`` recipe. The
    README said it failed in ``params.update()``; it now says where it fails and what the message is."""
    scene = _tf_scene(res=4)
    p = mi.traverse(scene)
    key = "vol.interior_medium.scale"
    assert isinstance(p[key], float)
    with pytest.raises(RuntimeError, match="bad_cast") as info:
        p[key] = mi.Float(2.0)
    frames = [os.path.realpath(f.filename) for f in traceback.extract_tb(info.value.__traceback__)]
    rcq_dir = os.path.dirname(os.path.realpath(fit.__file__)).rsplit(os.sep, 1)[0]
    assert frames[-1].endswith(os.path.join("mitsuba", "python", "util.py")), frames
    assert not any(f.startswith(rcq_dir) for f in frames), frames
    readme = os.path.join(os.path.dirname(__file__), "..", "README.md")
    if os.path.exists(readme):
        assert "std::bad_cast`" in open(readme, encoding="utf-8").read()


# -- 5. prbvolpath's gradient from a constant start --------------------------------------------------------------
def test_prbvolpath_s_absorption_gradient_from_a_constant_grid_is_exactly_0():
    """review281's tomography comparison: prbvolpath's gradient of an absorbing medium's data from a constant
    start was exactly 0 (0 of 4096 voxels at 64 spp). Its source (Mitsuba 3.9.1, ``prbvolpath.py``) samples
    free flights against the majorant (the grid's maximum times scale), and the data's derivative enters only
    through the collisions' weights: sigma_n = majorant - sigma_t at null collisions, sigma_s at real ones,
    sigma_n / majorant in the shadow rays' ratio tracking. A constant grid is its own majorant: no null collision
    is ever drawn and every ratio is 0, and with albedo 0 sigma_s is 0 too. An uneven start or an albedo gives
    gradients; raycast's replay gives one from the constant start (every voxel a ray crosses)."""
    data, tw = _ct()
    g_const = np.full((8, 8, 8), 0.04, np.float32)
    g_noisy = (0.04 + 0.01 * np.random.default_rng(0).uniform(0, 1, (8, 8, 8))).astype(np.float32)
    target = mi.TensorXf(np.full((12, 12, 3), 0.5, np.float32))

    def nonzero(grid, integrator, albedo=0.0, spp=16):
        scene = _scene(integrator, data=grid, tw=tw, res=12, albedo=albedo)
        p = mi.traverse(scene)
        dr.enable_grad(p[DATA])
        p.update()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            dr.backward(dr.mean(dr.square(mi.render(scene, p, spp=spp, seed=1) - target), axis=None))
        return int(np.count_nonzero(np.array(dr.grad(p[DATA]))))

    prb = {"type": "prbvolpath", "max_depth": 2}
    assert nonzero(g_const, prb) == 0
    assert nonzero(g_noisy, prb) > 0
    assert nonzero(g_const, prb, albedo=0.5) > 0
    assert nonzero(g_const, {"type": "raycast", "termination": 0.0}, spp=1) > 0
