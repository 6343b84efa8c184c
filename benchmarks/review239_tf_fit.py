"""review239: DiffDVR's TF reconstruction the Dr.Jit way, seconds per iteration against a forward render of the views.

A synthetic CT (40 x 36 x 32 voxels in HU: air, a body of soft tissue, a bone rod, a lung; an oblique placement of
0.9, 1.1, 1.7 mm voxels turned 20 degrees about z and 10 about x), 8 views around it at ``--res``^2, a 64-point
linear TF (Slicer's CT-Bone resampled, its opacities tripled) as the truth; the fit starts flat (grey 0.5,
opacity 0.05) and each iteration renders every view (``mi.render(scene, params, sensor=s, spp=1, seed=...)``),
``dr.backward`` of its mean squared error over 8 (the gradient accumulated over the views), then one
``opt.step()`` (``mi.ad.Adam(lr=0.02)``), the clamps and ``params.update(opt)``. Rows, alternated one iteration
at a time with a forward render of the 8 views (``mi.render(scene, sensor=s, spp=1)``, the baseline): ``post``
with Phong shading and ``preintegrated`` (unshaded: it takes no shading). Printed: the medians (the first two
rounds left out) and each row's iteration in forward renders of the views, and ``/proc/loadavg``.

    python benchmarks/review239_tf_fit.py [--res 64] [--rounds 6]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--res", type=int, default=64)
ap.add_argument("--rounds", type=int, default=6)
add_variant(ap)
args = ap.parse_args()

import rcq  # noqa: E402

rcq.set_variant(args.variant)
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402
from scipy.ndimage import gaussian_filter  # noqa: E402

T = mi.ScalarTransform4f


def ct() -> np.ndarray:
    """(Z, Y, X) float32 HU."""
    rng = np.random.default_rng(3)
    n = (40, 36, 32)  # x, y, z
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, k) for k in n], indexing="ij")
    hu = np.full(n, -1000.0)
    body = (x / 0.9) ** 2 + (y / 0.8) ** 2 + (z / 0.95) ** 2 < 1
    hu[body] = 40 + 20 * rng.standard_normal(body.sum())
    bone = ((x - 0.2) ** 2 + (y + 0.1) ** 2 < 0.08) & (np.abs(z) < 0.8)
    hu[bone] = 700 + 100 * z[bone]
    hu[(x + 0.4) ** 2 / 0.1 + y ** 2 / 0.2 + z ** 2 / 0.3 < 1] = -800
    return np.ascontiguousarray(gaussian_filter(hu, 0.8).transpose(2, 1, 0)).astype(np.float32)


def placement():
    """The grid's unit cube to world: the voxels' sizes, then the oblique turn, centred on the origin."""
    size = np.array([40 * 0.9, 36 * 1.1, 32 * 1.7])
    return T().rotate([0, 0, 1], 20) @ T().rotate([1, 0, 0], 10) @ T().scale(size.tolist()) @ T().translate(-0.5)


CT_BONE = np.array([[-3024, 0, 0, 0, 0], [-16.4458, 0.729412, 0.254902, 0.301961, 0],
                    [641.385, 0.905882, 0.815686, 0.552941, 0.715686], [3071, 1, 1, 1, 0.705882]])
values = np.linspace(-1000, 760, 64)
truth = np.stack([values] + [np.interp(values, CT_BONE[:, 0], CT_BONE[:, c]) for c in range(1, 5)], axis=1)
truth[:, 4] = np.clip(truth[:, 4] * 3, 0, 1)
to_world = placement()
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "raycast", "id": "integrator", "tf": "linear",
                   "tf_points": "; ".join(" ".join(f"{v:.9g}" for v in row) for row in truth)},
    "object": {"type": "cube", "to_world": to_world, "bsdf": {"type": "null"},
               "interior": {"type": "heterogeneous", "albedo": 0.0,
                            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(ct()[..., None]),
                                        "to_world": to_world @ T().translate(-1).scale(2.0)}}},
    "light": {"type": "directional", "direction": [0, -0.9, -0.45]},
})
sensors = [mi.load_dict({"type": "perspective", "fov": 30,
                         "to_world": T().look_at(origin=[140 * np.cos(a), 140 * np.sin(a), 30], target=[0, 0, 0],
                                                 up=[0, 0, 1]),
                         "film": {"type": "hdrfilm", "width": args.res, "height": args.res,
                                  "rfilter": {"type": "box"}}})
           for a in np.linspace(0, 2 * np.pi, 9)[:8]]
integ = scene.integrator()
KC, KA = "integrator.tf_points_color", "integrator.tf_points_alpha"


class Fit:
    def __init__(self, order, shading):
        self.options = {"order": order, "shading": shading}
        integ.set_options(**self.options, tf="linear", tf_points=truth)
        self.targets = [mi.render(scene, sensor=s, spp=4) for s in sensors]
        self.colour = mi.Color3f(*(np.full(64, 0.5, np.float32),) * 3)
        self.alpha = mi.Float(np.full(64, 0.05, np.float32))
        self.opt = mi.ad.Adam(lr=0.02)
        self.it = 0

    def enter(self):
        """This row's options and TF (the rows share the scene, one after the other)."""
        integ.set_options(**self.options)
        params = mi.traverse(scene)
        params[KC], params[KA] = self.colour, self.alpha
        params.update()
        if KC not in self.opt:
            self.opt[KC], self.opt[KA] = params[KC], params[KA]
        params.update(self.opt)
        return params

    def iteration(self) -> float:
        params = self.enter()
        t0 = time.perf_counter()
        for i, s in enumerate(sensors):
            img = mi.render(scene, params, sensor=s, spp=1, seed=self.it * 8 + i)
            dr.backward(dr.mean(dr.square(img - self.targets[i]), axis=None) / len(sensors))
        self.opt.step()
        self.opt[KC] = dr.clip(self.opt[KC], 0.0, 1.0)
        self.opt[KA] = dr.clip(self.opt[KA], 1e-6, 1.0)
        params.update(self.opt)
        dr.eval()
        dr.sync_thread()
        self.it += 1
        self.colour, self.alpha = mi.Color3f(params[KC]), mi.Float(params[KA])
        return time.perf_counter() - t0

    def forward(self) -> float:
        self.enter()
        t0 = time.perf_counter()
        for s in sensors:
            dr.eval(mi.render(scene, sensor=s, spp=1))
        dr.sync_thread()
        return time.perf_counter() - t0


rows = {"post + phong": Fit("post", "phong"), "preintegrated": Fit("preintegrated", "none")}
times = {name: ([], []) for name in rows}
for _ in range(args.rounds + 2):
    for name, f in rows.items():
        times[name][0].append(f.iteration())
        times[name][1].append(f.forward())
print(f"TF fit, 8 views at {args.res}^2, 64 points:")
for name, (its, fwd) in times.items():
    it, fw = statistics.median(its[2:]), statistics.median(fwd[2:])
    print(f"  {name:14s} iteration {it:.3f} s, forward of the 8 views {fw:.3f} s: {it / fw:.2f} forward renders "
          f"(iterations: {' '.join(f'{x:.2f}' for x in its[2:])})")
with open("/proc/loadavg") as fh:
    print("loadavg", fh.read().strip())
