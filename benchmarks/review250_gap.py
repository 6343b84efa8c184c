"""review250: raycast's physical mode against volpath (single scattering, max_depth 2) under a point light, a
directional light and ``sunsky`` (its sun alone, its sky alone, both), at several camera and shadow rates, with
standard errors of both sides; and the quadrature's order (raycast against itself at one seed).

    PYTHONPATH=. python benchmarks/review250_gap.py --variant llvm_ad_rgb [--lights point,dir,sun,sky,sunsky]
        [--rates 2:2,8:2,8:8,32:32] [--vp-passes 24] [--rc-passes 8] [--order] [--out FILE]
        [--albedo 0.8] [--scale 4] [--g 0] [--env-samples 1] [--hour 15]

The scene: test_review52's 16^3 Gaussian blob (exp(-r^2/0.08) on the grid's unit cube, scale 4, albedo 0.8,
isotropic) in a cube on [-1, 1]^3, camera at (0.9, 1.1, 3.4) looking at the centre, 16x16, box filter. volpath:
``--vp-passes`` renders of 4096 spp; raycast: ``--rc-passes`` renders of 256 spp (termination 0); each side's +-
is its standard error over its renders, the gap's the two combined. ``--order``: the point light's image at one
seed (the same pixel samples, so the differences carry no pixel noise) at shadow rates 1..32 (camera 64) and
camera rates 1..32 (shadow 1), against the 64 / 64 and 64 / 1 images.
"""
import argparse
import json
import time
import warnings

import numpy as np
from common import add_variant

p = argparse.ArgumentParser()
add_variant(p)
p.add_argument("--lights", default="point,dir,sun,sky,sunsky")
p.add_argument("--rates", default="2:2,8:2,8:8,32:32")
p.add_argument("--albedo", type=float, default=0.8)
p.add_argument("--scale", type=float, default=4.0)
p.add_argument("--g", type=float, default=0.0, help="the medium's HG g (0: isotropic)")
p.add_argument("--env-samples", type=int, default=1)
p.add_argument("--hour", type=float, default=15.0, help="sunsky's hour (Mitsuba's default date and place)")
p.add_argument("--dir-from-sun", action="store_true", help="the directional light from sunsky's sun at --hour")
p.add_argument("--vp-passes", type=int, default=24)
p.add_argument("--rc-passes", type=int, default=8)
p.add_argument("--order", action="store_true")
p.add_argument("--out", default="")
a = p.parse_args()

import mitsuba as mi  # noqa: E402

mi.set_variant(a.variant)
import rcq  # noqa: E402,F401  (registers raycast)

warnings.simplefilter("ignore")
T = mi.ScalarTransform4f


def scene(integrator, light, albedo=a.albedo, scale=a.scale):
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    d = {"type": "scene", "integrator": integrator,
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": albedo, "scale": scale,
                               **({"phase": {"type": "hg", "g": a.g}} if a.g else {}),
                               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob),
                                           "to_world": T().translate([-1, -1, -1]).scale(2)}}},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}}}
    if light == "point":
        d["light"] = {"type": "point", "position": [2.0, 2.5, 1.5], "intensity": {"type": "rgb", "value": [10] * 3}}
    elif light == "dir":
        w = [-0.5, -0.8, -0.3]
        if a.dir_from_sun:
            sky = mi.load_dict({"type": "sunsky", "hour": a.hour})
            w = [-float(c) for c in np.array(mi.traverse(sky)["sun_direction"]).ravel()]
        d["light"] = {"type": "directional", "direction": w, "irradiance": {"type": "rgb", "value": [1] * 3}}
    else:
        env = {"type": "sunsky", "hour": a.hour}
        if light == "sky":
            env["sun_scale"] = 0.0
        if light == "sun":
            env["sky_scale"] = 0.0
        d["env"] = env
    return mi.load_dict(d)


def mean_se(sc, spp, seeds):
    v = [np.array(mi.render(sc, spp=spp, seed=s), np.float64).mean() for s in seeds]
    return float(np.mean(v)), float(np.std(v, ddof=1) / np.sqrt(len(v)))


rows = []
for light in a.lights.split(","):
    t = time.time()
    m, se = mean_se(scene({"type": "volpath", "max_depth": 2}, light), 4096, range(100, 100 + a.vp_passes))
    print(f"{light}: volpath {m:.7g} +- {se:.2g} [{time.time() - t:.0f} s]", flush=True)
    if m == 0.0:  # (albedo 0 under sunsky: this view's background is the black ground below the horizon)
        print("  volpath's image is 0: no gap to take", flush=True)
        continue
    for rate in a.rates.split(","):
        f, fs = (float(v) for v in rate.split(":"))
        t = time.time()
        rc = scene({"type": "raycast", "samples_per_voxel": f, "shadow_samples_per_voxel": fs, "termination": 0.0,
                    "env_samples": a.env_samples}, light)
        r, rse = mean_se(rc, 256, range(a.rc_passes))
        gap, gse = (r / m - 1) * 100, np.hypot(se / m, rse / m) * 100
        print(f"  f {f:g} / shadow {fs:g}: {r:.7g} +- {rse:.2g}  gap {gap:+.3f} % +- {gse:.3f} (z {gap / gse:+.1f})"
              f" [{time.time() - t:.0f} s]", flush=True)
        rows.append(dict(light=light, f=f, fs=fs, albedo=a.albedo, scale=a.scale, g=a.g, env_samples=a.env_samples,
                         hour=a.hour, volpath=m, volpath_se=se, raycast=r, raycast_se=rse, gap_pct=gap,
                         gap_se_pct=gse))

if a.order:
    def one(f, fs):
        sc = scene({"type": "raycast", "samples_per_voxel": f, "shadow_samples_per_voxel": fs, "termination": 0.0},
                   "point")
        return float(np.array(mi.render(sc, spp=64, seed=7), np.float64).mean())
    ref = one(64, 64)
    for fs in (1, 2, 4, 8, 16, 32):
        print(f"order: shadow {fs:g} (camera 64): {(one(64, fs) / ref - 1) * 100:+.5f} %", flush=True)
    ref1 = one(64, 1)
    for f in (1, 2, 4, 8, 16, 32):
        print(f"order: camera {f:g} (shadow 1): {(one(f, 1) / ref1 - 1) * 100:+.5f} %", flush=True)

if a.out:
    with open(a.out, "w", encoding="utf-8") as fh:
        json.dump(rows, fh, indent=1)
