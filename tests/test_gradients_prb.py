"""Physical mode's gradient against prbvolpath's, in expectation, on an absorption scene.

With albedo 0 and a constant environment, a pixel is L_env times the mean
transmittance over the pixel's rays. prbvolpath (path replay backpropagation
through delta tracking) gives unbiased but noisy estimates of the gradient of
sum(w * image) with respect to sigma_t.data; raycast gives its quadrature's
gradient (midpoint rule at f = 8: its bias, O(dt^2) on this smooth field, is
far below the noise here) with its own pixel-sampling noise. Per voxel, the
difference of the means of K independent estimates of each is a z-score;
with the Sidak-corrected level for all voxels, every |z| must stay below the
bound. A gradient 10 % too large is detected by the same test.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy import stats

from tests.conftest import grid_scene

KEY = "cube.interior_medium.sigma_t.data"
K = 16


def _scene(integrator):
    z, y, x = np.mgrid[0:6, 0:6, 0:6] / 5.0
    data = (0.5 + 1.5 * np.exp(-((x - 0.5) ** 2 + (y - 0.4) ** 2 + (z - 0.6) ** 2) / 0.1)).astype(np.float32)
    return mi.load_dict(grid_scene(data, integrator=integrator, res=(12, 12), env=[1.0, 1.0, 1.0]))


def _estimates(integrator, spp, w, seed0):
    out = []
    scene = _scene(integrator)
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    for k in range(K):
        dr.set_grad(params[KEY], 0.0)
        img = mi.render(scene, params=params, spp=spp, seed=seed0 + k, seed_grad=seed0 + 1000 + k)
        dr.backward(dr.sum(img * w))
        out.append(np.array(dr.grad(params[KEY]), dtype=np.float64).ravel())
    return np.array(out)


def test_physical_gradient_agrees_with_prbvolpath_in_expectation():
    w = mi.TensorXf(np.random.default_rng(2).uniform(0, 1, (12, 12, 3)).astype(np.float32))
    # (session 37) prbvolpath at 128 spp, not 256 (its 16 estimates were 8.1 of the test's 8.8 s, warm): the bound
    # is the t distribution's of the K estimates' own spread (Sidak over the voxels), whatever their spp, so the
    # false-failure rate is the same; the power check's measured max |z| at a gradient 10 % off: 13.7 (256 spp:
    # 13.8; 0.9 times: 10.2 and 12.6) against the bound 6.95
    prb = _estimates({"type": "prbvolpath", "max_depth": 8}, 128, w, 100)
    ray = _estimates({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, 16, w, 500)

    def z_scores(scale=1.0):
        diff = prb.mean(axis=0) - scale * ray.mean(axis=0)
        se = np.sqrt(prb.var(axis=0, ddof=1) / K + scale**2 * ray.var(axis=0, ddof=1) / K)
        return diff / np.maximum(se, 1e-12)

    n = prb.shape[1]
    level = 1.0 - (1.0 - 0.001) ** (1.0 / n)  # Sidak: 0.1 % for all voxels together
    bound = stats.t.ppf(1.0 - level / 2.0, df=K - 1)
    z = z_scores()
    print(f"max |z| {np.abs(z).max():.2f} (bound {bound:.2f}); mean gradient prb {prb.mean():.4g}, "
          f"raycast {ray.mean():.4g}")
    assert np.abs(z).max() < bound
    assert np.abs(z_scores(1.1)).max() > bound  # a gradient 10 % off is seen
