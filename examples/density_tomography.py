"""Absorption tomography: recover a density grid from 5 views (Mitsuba's volume tutorial, absorbing).

Run:  python examples/density_tomography.py [--iterations 40] [--integrator raycast|prbvolpath]
      (RCQ_VARIANT=cuda_ad_rgb: on a GPU)

1. A true grid (smooth blobs, 64^3) in a cube with a ``heterogeneous``
   medium of albedo 0 (it only absorbs), lit by a constant environment: a
   pixel is the environment times the transmittance along its ray.
2. Five 64^2 views over half a circle (the tutorial's cameras); targets
   rendered by Mitsuba's ``volpath``.
3. The same scene with a 16^3 start grid (faint, slightly uneven: see
   below), the grid data ``...sigma_t.data`` fitted with Adam, one step per
   view as the tutorial does, values clamped to [1e-6, 1]; at half the
   iterations the grid is resampled to 64^3 (``dr.resample``) and the fit
   goes on.
4. Printed: the image error and the volume's error against the truth; the
   middle slices are written to ``density_tomography.png``.

With ``--integrator raycast`` (rcq's physical mode: opacity 1 - exp(-sigma_t
scale dt), no emission) the image is a deterministic quadrature of the
transmittance and its gradient an adjoint replay of the march;
``prbvolpath`` (Mitsuba's path replay backpropagation) estimates both by
delta tracking, whose absorption gradient comes from null collisions: from
a perfectly uniform start grid there are none and the gradient is exactly
zero, hence the uneven start.
"""

import argparse

import numpy as np

import rcq

rcq.set_variant()  # $RCQ_VARIANT (cuda_ad_rgb on an NVIDIA GPU), else llvm_ad_rgb on the CPU
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

from rcq.scenes.generate import blobs  # noqa: E402


def positive(kind):
    """An argparse type: a number of ``kind`` above 0 (0 views or iterations would fit nothing)."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {'an integer' if kind is int else 'a number'} "
                                             f"(got {text!r})") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be above 0 (got {text!r})")
        return value
    return parse


ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--iterations", type=positive(int), default=40)
ap.add_argument("--integrator", default="raycast", choices=("raycast", "prbvolpath"))
ap.add_argument("--lr", type=positive(float), default=0.02)
args = ap.parse_args()
T = mi.ScalarTransform4f

# 1. The medium.
truth = blobs((64, 64, 64), count=16, seed=5)  # (Z, Y, X), peak 1


def scene_with(grid, integrator):
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "object": {"type": "cube", "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid[..., None]),
                                            "to_world": T().translate(-1).scale(2.0)}}},
        "emitter": {"type": "constant"},
    })


# 2. Cameras and targets.
sensors = []
for i in range(5):
    angle = 180.0 / 5 * i - 90.0
    sensors.append(mi.load_dict({
        "type": "perspective", "fov": 45,
        "to_world": T().rotate([0, 1, 0], angle) @ T().look_at(target=[0, 0, 0], origin=[0, 0, 4], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}}))
reference = scene_with(truth, {"type": "volpath", "max_depth": 64})
targets = [mi.render(reference, sensor=s, spp=512) for s in sensors]

# 3. The fit.
start = (0.002 * (1 + np.random.default_rng(7).uniform(0, 1, (16, 16, 16)))).astype(np.float32)
integrator = {"type": "raycast"} if args.integrator == "raycast" else {"type": "prbvolpath", "max_depth": 64}
spp = 1 if args.integrator == "raycast" else 8
scene = scene_with(start, integrator)
params = mi.traverse(scene)
key = "object.interior_medium.sigma_t.data"
opt = mi.ad.Adam(lr=args.lr)
opt[key] = params[key]
params.update(opt)
for it in range(args.iterations):
    if it == args.iterations // 2:
        opt[key] = dr.resample(opt[key], shape=(64, 64, 64, 1), filter="linear")
        params.update(opt)
    total = 0.0
    for i, s in enumerate(sensors):
        img = mi.render(scene, params, sensor=s, spp=spp, seed=it * 5 + i)
        loss = dr.mean(dr.square(img - targets[i]), axis=None)
        dr.backward(loss)
        opt.step()
        opt[key] = dr.clip(opt[key], 1e-6, 1.0)
        params.update(opt)
        total += float(loss.array[0])
    print(f"iteration {it:3d}: image MSE {total / 5:.3g}")

# 4. Errors and a picture.
grid = np.array(params[key])[..., 0]
print(f"volume RMSE {np.sqrt(np.mean((grid - truth) ** 2)):.4f} (the start's "
      f"{np.sqrt(np.mean((0.003 - truth) ** 2)):.4f})")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

fig, ax = plt.subplots(1, 2, figsize=(6, 3))
for a, g, title in ((ax[0], truth, "true"), (ax[1], grid, f"fitted ({args.integrator})")):
    a.imshow(g[32], vmin=0, vmax=1, cmap="magma")
    a.set_title(title)
    a.axis("off")
fig.savefig("density_tomography.png", dpi=100, bbox_inches="tight")
print("wrote density_tomography.png")
