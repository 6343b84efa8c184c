r"""A density of exactly 0 gets its gradient from above (review289; review281's finding 2).

What a user did: a tomography fit in physical mode clipping the density at 0 after each step
(``dr.clip(data, 0, ...)``, as Mitsuba's volume tutorial does). What went wrong: raycast differentiated
:math:`\tau = \max(v, 0)\,s\,\ell` from the clamped side, :math:`[v > 0]`, and its gradient march skipped the blocks
whose data are all <= 0, so a voxel at 0 inside a region of zeros got no gradient (and one beside nonzero data half
or less of it): those voxels stuck at 0, where prbvolpath (:math:`\sigma_t = s\,v`, no clamp) moves them. review281
measured on the CT at 32^2: the gradient's sum over the voxels of data exactly 0, raycast -1.830e-4, prbvolpath
-1.912e-4 +- 3e-7 (27 standard errors). Now (:data:`rcq.optics.clamp.DENSITY_SLOPE_AT_ZERO`):
:math:`\partial\tau/\partial v = s\,\ell\,[v \ge 0]`, the derivative from above, and a data gradient's march visits
the zero blocks (blocks of data all < 0 are still skipped: the derivative is 0 on both sides there).

Checks: (1) the reverse-mode gradient at voxels of data 0, beside nonzero data and deep in a region of zeros (an
all-zero skip block), against the render's own one-sided difference from above, Richardson-extrapolated
(:math:`2 D(h) - D(2h)`, :math:`D(h) = (L(x + h) - L(x)) / h`, error :math:`O(h^2)`): for :math:`x \ge 0` every
optical depth is linear in the voxel (every corner of its cells is >= 0, so max(v, 0) = v) and the image is smooth
there; h = 1e-2 moves the loss by ~6e-3 against its float32 rounding of ~2e-6, so 1e-3 relative holds both (measured
3e-5). Before: 0 in the region of zeros (the difference -0.0649), -0.308 beside the data (the difference -0.616).
(2) a voxel of positive data keeps its gradient bit for bit (one ray; its terms are the same, the zero-weight terms
added are zeros), the negative block stays skipped, and a gradient of the scale alone keeps skipping the zero blocks
(:math:`\partial\tau/\partial s = \max(v, 0)\,\ell = 0` there). (3) prbvolpath's gradient in expectation on an
absorbing scene with a region of zeros (the way of tests/test_gradients_prb.py): per voxel within the Sidak bound,
and the sum over the zero voxels within 4.5 standard errors, which the switch off (the code before) misses.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy import stats

import rcq.optics.clamp as clamp
from tests.conftest import columns, grid_scene

pytestmark = pytest.mark.filterwarnings("ignore:the sigma_t grid holds negative values")

KEY = "cube.interior_medium.sigma_t.data"
SCALE = "cube.interior_medium.scale"


@pytest.fixture
def switch():
    saved = clamp.DENSITY_SLOPE_AT_ZERO
    yield
    clamp.DENSITY_SLOPE_AT_ZERO = saved


def _data():
    """16^3 (2^3 skip blocks of 8^3): a box of values in [0.5, 2] in blocks (0, 0..1, 0..1), zeros elsewhere but
    a negative corner that covers block (1, 1, 1) with the voxel beyond it on every side."""
    d = np.zeros((16, 16, 16), np.float32)
    d[2:7, 3:9, 4:10] = np.random.default_rng(3).uniform(0.5, 2.0, (5, 6, 6))
    d[7:, 7:, 7:] = -1.0
    return d


def _scene(res=16, f=4.0):
    return mi.load_dict(grid_scene(_data(), integrator={"type": "raycast", "termination": 0.0,
                                                        "samples_per_voxel": f},
                                   res=(res, res), env=[1.0, 1.0, 1.0], scale=2.0))


W = np.random.default_rng(4).uniform(0.5, 1.5, (16, 16, 3))


def _gradient(scene):
    p = mi.traverse(scene)
    dr.enable_grad(p[KEY])
    p.update()
    img = mi.render(scene, p, seed=0, spp=4)
    dr.backward(dr.sum(img * mi.TensorXf(W.astype(np.float32))))
    g = np.array(dr.grad(p[KEY]), np.float64).reshape(16, 16, 16)
    dr.disable_grad(p[KEY])
    p.update()
    return g


def _loss(scene, d):
    p = mi.traverse(scene)
    p[KEY] = mi.TensorXf(d[..., None].astype(np.float32))
    p.update()
    return float(np.sum(np.array(mi.render(scene, p, seed=0, spp=4), np.float64) * W))


#: (voxel (z, y, x), what it is): the orthographic camera looks down z, so (4, 4, 5)'s column crosses the box
VOXELS = [((4, 4, 5), "positive"), ((7, 4, 5), "zero beside the box"), ((8, 4, 5), "zero, all-zero cells"),
          ((12, 12, 3), "zero, deep in a zero block"), ((4, 4, 12), "zero beside the box's side")]


def _from_above(scene, d, vox, h=1e-2):
    base = _loss(scene, d)
    out = []
    for step in (h, 2 * h):
        dd = d.copy()
        dd[vox] += step
        out.append((_loss(scene, dd) - base) / step)
    return 2.0 * out[0] - out[1]


def test_zero_voxels_get_the_derivative_from_above(switch):
    d = _data()
    scene = _scene()
    g = _gradient(scene)
    for vox, what in VOXELS:
        fd = _from_above(scene, d, vox)
        assert abs(fd) > 1e-2, (what, fd)
        assert abs(g[vox] - fd) <= 1e-3 * abs(fd), (what, g[vox], fd)
    # the negative corner away from the box (every cell's corners <= 0: v <= 0, and where v = 0 the negative
    # corners' weights are 0): 0 from both sides
    assert np.all(g[8:, 8:, 8:] == 0.0) and np.all(d[7:, 7:, 7:] < 0)


def test_the_switch_off_is_the_clamped_side(switch):
    """The code before: the all-zero cells and block give 0, the voxel beside the box half of its derivative."""
    clamp.DENSITY_SLOPE_AT_ZERO = False
    g = _gradient(_scene())
    assert g[8, 4, 5] == 0.0 and g[12, 12, 3] == 0.0
    assert abs(g[7, 4, 5] / g[4, 4, 5] - 0.5) < 0.05  # (its cells below the box: half the samples' v > 0)


def _one_ray(seed, on):
    """The data's gradient of one ray's dL . L (R.backward, as tests/test_gradients_skip.py)."""
    clamp.DENSITY_SLOPE_AT_ZERO = on
    scene = _scene()
    R = scene.integrator().renderer
    rng = np.random.default_rng(seed)
    o = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 3.0])
    t = np.array([-1.0 + 11 / 16, -1.0 + 9 / 16, -0.5]) + rng.uniform(-0.05, 0.05, 3)  # through the box
    dvec = (t - o) / np.linalg.norm(t - o)
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    plan = R.gradient_plan(scene)
    ray = mi.Ray3f(mi.Point3f(*[float(x) for x in o]), mi.Vector3f(*[float(x) for x in dvec]))
    R.backward(scene, ray, None, mi.Color3f(0.3, 0.5, 0.7), plan=plan)
    return np.array(dr.grad(params[KEY]), np.float64).reshape(16, 16, 16), plan


def test_positive_voxels_keep_their_gradient_bit_for_bit(switch):
    d = _data()
    for seed in (1, 2, 3):
        on, plan_on = _one_ray(seed, True)
        off, plan_off = _one_ray(seed, False)
        assert np.abs(on[d > 0]).max() > 1e-3
        assert np.array_equal(on[d > 0], off[d > 0])
        assert np.abs(on[d == 0]).max() > 1e-3  # (its zero voxels have theirs now)
    # the flags: the data's gradient keeps the zero blocks and skips the negative one; the forward's skip both
    assert plan_on.skipper is not None and plan_on.skipper.empty.sum() == 1 and plan_on.skipper.empty[1, 1, 1]
    assert plan_off.skipper.empty.sum() == 4


def test_a_scale_gradient_keeps_skipping_the_zero_blocks(switch):
    """d tau / d s = max(v, 0) l is 0 on both sides at v = 0: the scale's plan skips the blocks of data <= 0, and its
    gradient equals the one without skipping."""
    out = {}
    for skipping in (True, False):
        scene = _scene()
        R = scene.integrator().renderer
        R.set_options(empty_space_skipping=skipping)
        inputs = {"scale": mi.Float(mi.traverse(scene)[SCALE])}
        dr.enable_grad(inputs["scale"])
        plan = R.gradient_plan(scene, inputs)
        rng = np.random.default_rng(7)
        o = rng.normal(size=(64, 3))
        o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
        dv = rng.uniform(-0.5, 0.5, (64, 3)) - o
        dv /= np.linalg.norm(dv, axis=1, keepdims=True)
        ray = mi.Ray3f(columns(mi.Point3f, o), columns(mi.Vector3f, dv))
        R.backward(scene, ray, None, columns(mi.Color3f, rng.uniform(0, 1, (3, 64)).T), plan=plan)
        out[skipping] = (float(dr.grad(inputs["scale"])[0]), plan)
    assert out[True][1].skipper.empty.sum() == 4
    assert abs(out[False][0]) > 1e-3
    assert abs(out[True][0] - out[False][0]) <= 1e-5 * abs(out[False][0])


K = 16


def _estimates(integrator, spp, w, seed0, on=True):
    clamp.DENSITY_SLOPE_AT_ZERO = on
    # (no negative corner: prbvolpath does not clamp sigma_t)
    scene = mi.load_dict(grid_scene(np.maximum(_data(), 0.0), integrator=integrator, res=(12, 12),
                                    env=[1.0, 1.0, 1.0], scale=2.0))
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    out = []
    for k in range(K):
        dr.set_grad(params[KEY], 0.0)
        img = mi.render(scene, params=params, spp=spp, seed=seed0 + k, seed_grad=seed0 + 1000 + k)
        dr.backward(dr.sum(img * w))
        out.append(np.array(dr.grad(params[KEY]), dtype=np.float64).ravel())
    return np.array(out)


# slow tier (session 34): the default run keeps the zero voxels' derivative from above in
# tests/test_review289.py::test_zero_voxels_get_the_derivative_from_above (against one-sided differences of the
# renders, voxel by voxel) and the code before's miss in test_the_switch_off_is_the_clamped_side; prbvolpath's
# expectation (an independent estimator, 100 x 256 spp) in the slow tier alone
@pytest.mark.slow
def test_the_zero_voxels_gradient_agrees_with_prbvolpath_in_expectation(switch):
    w = mi.TensorXf(np.random.default_rng(2).uniform(0, 1, (12, 12, 3)).astype(np.float32))
    prb = _estimates({"type": "prbvolpath", "max_depth": 8}, 256, w, 100)
    ray_on = _estimates({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, 16, w, 500)
    ray_off = _estimates({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, 16, w, 500, on=False)
    zero = (_data() <= 0).ravel()

    def z_sum(ray, mask):
        a, b = prb[:, mask].sum(axis=1), ray[:, mask].sum(axis=1)
        return (a.mean() - b.mean()) / np.sqrt(a.var(ddof=1) / K + b.var(ddof=1) / K)

    n = prb.shape[1]
    level = 1.0 - (1.0 - 0.001) ** (1.0 / n)
    bound = stats.t.ppf(1.0 - level / 2.0, df=K - 1)
    se = np.sqrt(prb.var(axis=0, ddof=1) / K + ray_on.var(axis=0, ddof=1) / K)
    z = (prb.mean(axis=0) - ray_on.mean(axis=0)) / np.maximum(se, 1e-12)
    print(f"max |z| {np.abs(z).max():.2f} (bound {bound:.2f}); zero voxels' sum: z on {z_sum(ray_on, zero):.2f}, "
          f"off {z_sum(ray_off, zero):.2f}; positive {z_sum(ray_on, ~zero):.2f}")
    assert np.abs(z).max() < bound
    assert abs(z_sum(ray_on, zero)) < 4.5 and abs(z_sum(ray_on, ~zero)) < 4.5
    assert abs(z_sum(ray_off, zero)) > 4.5  # the code before: the zero voxels' gradient missed


def test_tf_mode_gradients_are_unchanged_bit_for_bit(switch):
    """TF mode's opacity is 0 below its first rise whatever the switch (the TF's clamped side is kept:
    rcq.march.skip.empty_blocks, "TF modes"), and its march calls none of the changed code: the data's and the
    opacities' gradients with the switch on and off are the same bits (one ray through the box and the zeros)."""
    pts = "0 0.1 0.2 0.9 0; 0.3 0.9 0.4 0.1 0.2; 1 0.95 0.9 0.2 0.9"
    d = np.maximum(_data(), 0.0) / 2.0
    outs = []
    for on in (True, False):
        clamp.DENSITY_SLOPE_AT_ZERO = on
        scene = mi.load_dict(grid_scene(d, integrator={"type": "raycast", "termination": 0.0, "tf": "linear",
                                                       "tf_points": pts}, res=(16, 16), env=[1.0, 1.0, 1.0]))
        R = scene.integrator().renderer
        params = mi.traverse(scene)
        keys = (KEY, "integrator.tf_points_alpha")
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        plan = R.gradient_plan(scene)
        ray = mi.Ray3f(mi.Point3f(0.1, -0.2, 3.0), dr.normalize(mi.Vector3f(-0.45, -0.2, -3.5)))
        R.backward(scene, ray, None, mi.Color3f(0.3, 0.5, 0.7), plan=plan)
        outs.append([np.array(dr.grad(params[k]), np.float64).ravel() for k in keys])
    for a, b in zip(*outs, strict=True):
        assert np.abs(b).max() > 1e-4 and np.array_equal(a, b)


def test_single_scattering_forward_and_reverse_take_the_derivative_from_above(switch):
    """Under a directional light (test_review143's scene: albedo 0.6, half its grid exact zeros), a tangent |t| on
    the zero voxels alone (raising them): the image's derivative from above is the emission the new density
    scatters in, less what it absorbs. Forward mode (its compensated sums' guard ``kahan_add`` passed no derivative
    where the sample's depth is 0: now ``s + (x - detach(x))``, rcq.optics.composite.floating) and reverse mode
    both give the render's one-sided difference, Richardson-extrapolated (h = 1e-3: measured 2.54641, 2.54641 and
    2.54642); before, both gave 0.30576 (the zero voxels beside the data alone)."""
    import warnings

    from tests import test_review143 as t143

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = t143._scene(0.6, "directional", "cube", True)
        params = mi.traverse(scene)
        sig = np.array(params[t143.SIGMA])
        t = np.abs(np.random.default_rng(5).standard_normal(sig.shape)).astype(np.float32) * (sig == 0)
        assert (sig == 0).mean() > 0.3
        fwd = float((t143._forward(scene, {t143.SIGMA: t}, False, "directional") * t143.W).sum())
        rev = float((t143._reverse(scene, params, t143.SIGMA, "directional") * t).sum())
        base = t143._loss(scene, params)
        fd = []
        for h in (1e-3, 2e-3):
            params[t143.SIGMA] = mi.TensorXf(sig + h * t)
            params.update()
            fd.append((t143._loss(scene, params) - base) / h)
        params[t143.SIGMA] = mi.TensorXf(sig)
        params.update()
    rich = 2.0 * fd[0] - fd[1]
    print(f"forward {fwd:.5f} reverse {rev:.5f} from above {rich:.5f}")
    assert abs(rich) > 1.0
    assert abs(fwd - rich) <= 1e-3 * abs(rich) and abs(rev - rich) <= 1e-3 * abs(rich)
