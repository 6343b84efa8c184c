"""review107: the null-collision estimate (:mod:`rcq.analysis.collisions`) against volpath's own count.

``old``: the estimate integrated over each camera ray's chord through the grid's box (before review107: its
code is kept as :func:`rcq.analysis.collisions.null_collisions_along`); ``new``: over the ray's pieces inside the
medium's shape (:func:`rcq.analysis.collisions.expected_null_collisions`, every pixel). ``volpath``: the null
collisions of volpath's camera segments counted, a Monte Carlo measurement that takes volpath's loop
(``src/integrators/volpath.cpp``, Mitsuba 3.9.1) with Mitsuba's own pieces: ``Medium::sample_interaction`` (the
tentative collision at the majorant), the collision dropped beyond the next surface (``si.t < mei.t``), real with
probability ``sigma_t / majorant``, else null (counted, the ray goes on from it); a null-BSDF medium transition
passed into its target medium, an opaque surface or an escape ending the segment. Each pixel centre's ray, N
paths a pixel. Printed: the means over the pixels of the film (a path a pixel), old / new / volpath (its standard
error), and the relative errors.

    PYTHONPATH=. python benchmarks/review107_null_collisions_shape.py [--variant llvm_ad_rgb] [res] [paths]
"""

import sys
import time

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import rcq.scenes  # noqa: E402
from rcq.analysis.collisions import (  # noqa: E402
    _camera_ray_stopped,
    expected_null_collisions,
    null_collisions_along,
)
from rcq.analysis.offsets import pixel_rays  # noqa: E402
from rcq.io.scene import load_scene_with  # noqa: E402

T = mi.ScalarTransform4f


def user(res, scale=50.0, shape="sphere"):
    """review94's user scene: a sphere of null BSDF holding a 48^3 grid (a Gaussian blob on 10 % noise), the grid's
    box rotated 30 degrees about (1, 1, 0) (``shape="cube"``: a cube on the same box, unrotated... its box)."""
    rng = np.random.default_rng(1)
    z, y, x = np.mgrid[0:48, 0:48, 0:48] / 47.0
    g = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.05) + 0.1 * rng.random((48, 48, 48))
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.5, 1.0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant"},
        "ball": {"type": shape, "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "scale": scale, "albedo": 0.6,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g.astype(np.float32)[..., None]), "accel": False,
                        "to_world": T().rotate([1, 1, 0], 30).translate([-1, -1, -1]).scale(2)}}}})


def old_estimate(scene, grids):
    """The estimate as before review107: each grid's box chord."""
    o, d, (H, W) = pixel_rays(scene)
    o, d = (np.array(a) for a in np.broadcast_arrays(o, d))
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    total = np.zeros(o.shape[0])
    for g in grids:
        total += null_collisions_along(g, o, d)
    total[_camera_ray_stopped(scene, 0, np.arange(H * W), W, H)] = 0.0
    return total.reshape(H, W)


def volpath_count(scene, paths: int, seed: int = 7) -> np.ndarray:
    """volpath's camera-segment null collisions a path, per pixel (H, W): ``paths`` paths through each pixel
    centre (see the module docstring)."""
    s = scene.sensors()[0]
    W, H = (int(v) for v in s.film().crop_size())
    n = W * H * paths
    idx = np.repeat(np.arange(W * H), paths)
    y, x = np.divmod(idx, W)
    pos = mi.Point2f(((x + 0.5) / W).astype(np.float32), ((y + 0.5) / H).astype(np.float32))
    ray, _ = s.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    ray = mi.Ray3f(ray)
    rng = mi.PCG32(n, mi.UInt64(np.arange(n, dtype=np.uint64) + seed))
    medium = dr.zeros(mi.MediumPtr, n) if s.get_medium() is None else mi.MediumPtr(s.get_medium())
    count = dr.zeros(mi.UInt32, n)
    active = dr.full(mi.Bool, True, n)
    needs = dr.full(mi.Bool, True, n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    channel = mi.UInt32(0)  # (the grid is grey: every channel's majorant is the same)
    for _ in range(100000):
        if not dr.any(active):
            break
        active_medium = active & (medium != mi.MediumPtr(None))
        active_surface = active & ~active_medium
        mei = medium.sample_interaction(ray, rng.next_float32(), channel, active_medium)
        intersect = needs & active_medium
        si[intersect] = scene.ray_intersect(ray, intersect)
        needs &= ~active_medium
        mei.t[active_medium & (si.t < mei.t)] = dr.inf
        escaped = active_medium & ~mei.is_valid()
        active_medium &= mei.is_valid()
        p_real = mei.sigma_t[0] / mei.combined_extinction[0]
        real = active_medium & (rng.next_float32() < p_real)
        null = active_medium & ~real
        count[null] += 1
        active &= ~real  # the camera segment ends at a real collision (absorbed or scattered)
        ray.o[null] = mei.p
        si.t[null] = si.t - mei.t
        active_surface |= escaped
        intersect = active_surface & needs
        si[intersect] = scene.ray_intersect(ray, intersect)
        valid = si.is_valid()
        transition = active_surface & valid & si.shape.is_medium_transition()
        null_bsdf = transition & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
        active &= ~(active_surface & ~null_bsdf)  # escaped, or an opaque surface: the segment ends
        medium[null_bsdf] = si.target_medium(ray.d)
        ray[null_bsdf] = si.spawn_ray(ray.d)
        needs |= null_bsdf
        dr.eval(ray, medium, count, active, needs, si, rng)
    c = np.array(count, dtype=np.float64).reshape(W * H, paths)
    return c.mean(axis=1).reshape(H, W), (c.std(axis=1, ddof=1) / np.sqrt(paths)).reshape(H, W)


args = [int(a) for a in sys.argv[1:] if a.isdigit()]
res = args[0] if args else 32
paths = args[1] if len(args) > 1 else 256
print(f"{mi.variant()}, {res}x{res}, {paths} volpath paths a pixel; means over the film's pixels (a path a pixel)")
for name in ["sphere, rotated grid", "cube, rotated grid", "absorb.xml"]:
    if name == "absorb.xml":
        sc = load_scene_with(rcq.scenes.path("absorb.xml"), {"res": str(res), "scale": "6"})
    else:
        sc = user(res, shape=name.split(",")[0])
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(sc)
    t = time.perf_counter()
    old = old_estimate(sc, grids)
    t_old = time.perf_counter() - t
    t = time.perf_counter()
    new = expected_null_collisions(sc, grids)
    t_new = time.perf_counter() - t
    t = time.perf_counter()
    vp, se = volpath_count(sc, paths)
    t_vp = time.perf_counter() - t
    v, e = vp.mean(), np.sqrt((se ** 2).sum()) / se.size
    print(f"{name:22s} old {old.mean():9.4f} ({old.mean() / v - 1:+7.2%})  new {new.mean():9.4f} "
          f"({new.mean() / v - 1:+7.2%})  volpath {v:9.4f} (se {e:.4f})   seconds old {t_old:.2f} new {t_new:.2f} "
          f"volpath {t_vp:.1f}")

# the time of compare's sampled estimate (sampled_null_collisions, thresholds 100 and 1000), the code before
# review107 (rcq/analysis/collisions.py at OLD_REV, loaded beside today's) and today's, alternated at TIME_RES^2
OLD_REV = "3676324"
TIME_RES = 512
if "--no-timing" not in sys.argv:
    import importlib.util
    import os
    import subprocess
    import tempfile

    from rcq.analysis.collisions import sampled_null_collisions  # noqa: E402
    from rcq.analysis.compare import NULL_COLLISIONS_REFUSED, NULL_COLLISIONS_SLOW, medium_pixels  # noqa: E402

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    src = subprocess.run(["git", "-C", root, "show", f"{OLD_REV}:rcq/analysis/collisions.py"], check=True,
                         capture_output=True, text=True).stdout
    with tempfile.NamedTemporaryFile("w", suffix="_collisions_old.py", delete=False) as fh:
        fh.write(src)
    spec = importlib.util.spec_from_file_location("collisions_old", fh.name)
    old_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old_mod)
    os.unlink(fh.name)
    th = (NULL_COLLISIONS_SLOW, NULL_COLLISIONS_REFUSED)
    print(f"sampled_null_collisions at {TIME_RES}x{TIME_RES} (thresholds {th}), old (at {OLD_REV}) / new, seconds, "
          "alternated, 3 repeats; the means over the medium's pixels")
    for name in ["sphere, rotated grid", "absorb.xml"]:
        if name == "absorb.xml":
            sc = load_scene_with(rcq.scenes.path("absorb.xml"), {"res": str(TIME_RES), "scale": "6"})
        else:
            sc = user(TIME_RES)
        grids = mi.load_dict({"type": "raycast"}).renderer.grids(sc)
        mask = medium_pixels(sc)
        times = {"old": [], "new": []}
        for _ in range(3):
            for which, fn in (("old", old_mod.sampled_null_collisions), ("new", sampled_null_collisions)):
                t = time.perf_counter()
                est = fn(sc, grids, mask, th)
                times[which].append(time.perf_counter() - t)
                means = est["mean"], est["se"], est["exact"]
                times.setdefault(which + "_mean", means)
        o, n = np.median(times["old"]), np.median(times["new"])
        print(f"{name:22s} old {o:.2f} s (mean {times['old_mean'][0]:.3f}, se {times['old_mean'][1]:.3f})  new "
              f"{n:.2f} s (mean {times['new_mean'][0]:.3f}, se {times['new_mean'][1]:.3f})  new/old {n / o:.2f}; "
              f"all old {[round(x, 2) for x in times['old']]} new {[round(x, 2) for x in times['new']]}")
