"""review239: Mitsuba's volume-optimisation tutorial as written, raycast against prbvolpath, seconds per iteration.

The tutorial's loop (``opt = mi.ad.Adam(lr=0.02)`` on ``object.interior_medium.sigma_t.data``, 5 views at 64^2
over half a circle, a step after each view, ``dr.clip(opt[key], 1e-6, 1)``, ``params.update(opt)``), from its
uniform 0.002 start, on two media:

- ``absorb``: albedo 0, scale 4 (``examples/density_tomography.py``'s medium): raycast at 1 spp against
  prbvolpath at the tutorial's 8;
- ``tutorial``: the tutorial's own medium, albedo left at Mitsuba's default 0.75 and scale 40, so that raycast
  renders single scattering of the constant environment (``env_samples`` 1, a shadow march per sample) where
  prbvolpath traces multiple scattering: raycast at 1 spp (its image has no noise but the pixel samples') and
  at the tutorial's 8, prbvolpath at 8.

Each row alternates the integrators one iteration at a time (A B A B ..., ``--rounds`` iterations each, the first
two left out as warm-up) on their own scenes and optimisers, at 16^3 (``--grid 16``) or at the 64^3 the tutorial
grows to (``--grid 64``: the start upsampled before timing). Printed: the median seconds per iteration and their
ratio, and ``/proc/loadavg``.

    python benchmarks/review239_tutorial.py [--grid 16|64] [--rounds 6] [--only absorb|tutorial]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--grid", type=int, default=16, choices=(16, 64))
ap.add_argument("--rounds", type=int, default=6)
ap.add_argument("--only", choices=("absorb", "tutorial"))
add_variant(ap)
args = ap.parse_args()

import rcq  # noqa: E402

rcq.set_variant(args.variant)
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

T = mi.ScalarTransform4f
KEY = "object.interior_medium.sigma_t.data"


def scene(integrator, albedo, scale):
    interior = {"type": "heterogeneous", "scale": scale,
                "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(dr.full(mi.TensorXf, 0.002, (16, 16, 16, 1))),
                            "to_world": T().translate(-1).scale(2.0)}}
    if albedo is not None:
        interior["albedo"] = albedo
    return mi.load_dict({"type": "scene", "integrator": integrator, "emitter": {"type": "constant"},
                         "object": {"type": "cube", "bsdf": {"type": "null"}, "interior": interior}})


sensors = [mi.load_dict({"type": "perspective", "fov": 45,
                         "to_world": T().rotate([0, 1, 0], 180.0 / 5 * i - 90.0)
                         @ T().look_at(target=[0, 0, 0], origin=[0, 0, 4], up=[0, 1, 0]),
                         "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}})
           for i in range(5)]


class Fit:
    def __init__(self, integrator, albedo, scale, spp, targets):
        self.scene, self.spp, self.targets = scene(integrator, albedo, scale), spp, targets
        self.params = mi.traverse(self.scene)
        self.opt = mi.ad.Adam(lr=0.02)
        self.opt[KEY] = self.params[KEY]
        if args.grid == 64:
            self.opt[KEY] = dr.resample(self.opt[KEY], (64, 64, 64, 1))
        self.params.update(self.opt)
        self.it = 0

    def iteration(self) -> float:
        t0 = time.perf_counter()
        for i, s in enumerate(sensors):
            img = mi.render(self.scene, self.params, sensor=s, spp=self.spp, seed=self.it)
            dr.backward(dr.mean(dr.square(img - self.targets[i]), axis=None))
            self.opt.step()
            self.opt[KEY] = dr.clip(self.opt[KEY], 1e-6, 1.0)
            self.params.update(self.opt)
        dr.eval()
        dr.sync_thread()
        self.it += 1
        return time.perf_counter() - t0


def targets_for(albedo, scale):
    from rcq.scenes.generate import blobs

    truth = blobs((64, 64, 64), count=16, seed=5)
    interior = {"type": "heterogeneous", "scale": scale,
                "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(mi.TensorXf(truth[..., None])),
                            "to_world": T().translate(-1).scale(2.0)}}
    if albedo is not None:
        interior["albedo"] = albedo
    ref = mi.load_dict({"type": "scene", "integrator": {"type": "volpath", "max_depth": 64},
                        "emitter": {"type": "constant"},
                        "object": {"type": "cube", "bsdf": {"type": "null"}, "interior": interior}})
    return [mi.render(ref, sensor=s, spp=64, seed=7) for s in sensors]


cases = {"absorb": (0.0, 4.0, [("raycast spp 1", {"type": "raycast"}, 1),
                                ("prbvolpath spp 8", {"type": "prbvolpath", "max_depth": 64}, 8)]),
         "tutorial": (None, 40.0, [("raycast spp 1", {"type": "raycast"}, 1),
                                   ("raycast spp 8", {"type": "raycast"}, 8),
                                   ("prbvolpath spp 8", {"type": "prbvolpath", "max_depth": 64}, 8)])}
for name, (albedo, scale, rows) in cases.items():
    if args.only and name != args.only:
        continue
    targets = targets_for(albedo, scale)
    fits = [(label, Fit(integ, albedo, scale, spp, targets)) for label, integ, spp in rows]
    times = {label: [] for label, _ in fits}
    for _ in range(args.rounds + 2):
        for label, f in fits:
            times[label].append(f.iteration())
    med = {label: statistics.median(t[2:]) for label, t in times.items()}
    base = med[rows[-1][0]]
    print(f"{name} (albedo {albedo if albedo is not None else 'default 0.75'}, scale {scale}, grid {args.grid}^3):")
    for label, m in med.items():
        print(f"  {label:18s} {m:7.3f} s/iteration  ({m / base:.2f} of prbvolpath's)  all: "
              + " ".join(f"{x:.2f}" for x in times[label][2:]))
with open("/proc/loadavg") as fh:
    print("loadavg", fh.read().strip())
