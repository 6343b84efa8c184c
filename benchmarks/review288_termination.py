"""review288: the cost of ``termination=0`` against the default 1e-3 for a TF-opacity gradient (reverse mode) on
review281's synthetic CT (32 x 32 x 12 int16 HU, a bone rod in soft tissue, 40^2 pixels, its 6-point TF), and the
gradient's bias at the default (the bone points' opacity gradients against those at termination 0).

Alternated in one process (A B A B ..., 7 pairs), medians; prints the ratio and ``/proc/loadavg``.
Run: PYTHONPATH=. python benchmarks/review288_termination.py [--variant cuda_ad_rgb]
"""

import time

import drjit as dr
import mitsuba as mi
import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
T = mi.ScalarTransform4f

TF_POINTS = np.array([[-1000, 0, 0, 0, 0], [-200, 0, 0, 0, 0], [0, 0.8, 0.4, 0.3, 0.05],
                      [200, 0.9, 0.5, 0.4, 0.08], [700, 0.95, 0.85, 0.75, 0.3], [1500, 1, 1, 1, 0.9]])


def ct():
    """review281's CT (tests/test_review288.py builds the same)."""
    nx, ny, nz, sp = 32, 32, 12, np.array([0.7, 0.7, 2.5])
    x, y, z = np.meshgrid(*[(np.arange(n) + 0.5) * s for n, s in zip((nx, ny, nz), sp, strict=True)], indexing="ij")
    c = np.array([nx * 0.7, ny * 0.7, nz * 2.5]) / 2
    hu = np.full((nx, ny, nz), -1000.0)
    hu[np.sqrt(((x - c[0]) / 10) ** 2 + ((y - c[1]) / 9) ** 2) < 1.0] = 40.0
    hu[np.sqrt((x - c[0] - 3) ** 2 + (y - c[1]) ** 2) < 3.0] = 1200.0
    hu += np.random.default_rng(0).normal(0, 20, hu.shape)
    hu = hu.astype(np.int16)
    ext = np.array(hu.shape) * sp
    origin = np.array([-11.0, 7.0, 30.0])
    tw = (T().scale(1 / 20) @ T().rotate([0, 0, 1], 20.0) @ T().translate((-(origin + ext / 2)).tolist())
          @ T().translate(origin.tolist()) @ T().scale(ext.tolist()))
    return np.transpose(hu, (2, 1, 0)).astype(np.float32), tw


def scene(termination, res=40):
    data, tw = ct()
    tf = "; ".join(" ".join(str(float(v)) for v in row) for row in TF_POINTS)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": tf, "termination": termination},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.3, -4.0, 1.0], target=[0, 0, 0], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant", "radiance": 0.3},
        "vol": {"type": "sphere", "radius": 0.75, "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0,
                             "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]), "to_world": tw}}}})


def gradient(sc, W):
    p = mi.traverse(sc)
    k = "integrator.tf_points_alpha"
    dr.enable_grad(p[k])
    p.update()
    t = time.perf_counter()
    dr.backward(dr.sum(mi.render(sc, p, seed=0) * W, axis=None))
    g = np.array(dr.grad(p[k]))
    elapsed = time.perf_counter() - t
    dr.disable_grad(p[k])
    p.update()
    return g, elapsed


def main():
    import warnings
    warnings.simplefilter("ignore")
    W = mi.TensorXf(np.random.default_rng(1).uniform(0.5, 1.5, (40, 40, 3)).astype(np.float32) / 1600)
    scenes = {t: scene(t) for t in (0.0, 1e-3)}
    for t in scenes:  # warm-up: the kernels compiled
        gradient(scenes[t], W)
    times = {t: [] for t in scenes}
    grads = {}
    for _ in range(7):
        for t in scenes:
            grads[t], e = gradient(scenes[t], W)
            times[t].append(e)
    m = {t: float(np.median(v)) for t, v in times.items()}
    print(f"gradient time, median of 7: termination 0 {m[0.0]:.4f} s, 1e-3 {m[1e-3]:.4f} s, "
          f"ratio {m[0.0] / m[1e-3]:.3f}")
    rel = (grads[1e-3] - grads[0.0]) / np.abs(grads[0.0])
    print("opacity gradient at 1e-3 relative to termination 0, points 2..5:", np.round(rel[2:], 3).tolist())
    print("loadavg", open("/proc/loadavg").read().strip())


if __name__ == "__main__":
    main()
