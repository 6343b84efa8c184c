"""The cost of a delta light's colour gradient (review290) against a forward render of the same image, and against
the constant albedo's gradient (review143's, the same kind of adjoint: one value at each march sample), alternated
in one process: forward render, the gradient's render alone (the
irradiance attached, no backward), reverse gradient of the sun's irradiance, of the albedo, of the hg's g, and forward
mode of the irradiance, each round in that order; medians over the rounds of each one's time over the round's
forward render.

The scene: a 32^3 gridvolume (a ball of density 2 with noise) in a cube, albedo 0.7, hg g 0.3, under a sun, no
environment (env_samples 0), 64x64 pixels, spp 4, samples_per_voxel 2.

Each timed call is followed by ``dr.sync_thread()`` (:data:`SYNC`): on the LLVM backend ``dr.eval`` returns once
its kernels are launched, not run, so without it each call's last kernel was paid by the call timed after it
(review301: the forward render, timed after the forward-mode derivative, took its tangent kernel and read 332.6 ms
against the gradient's render's 158.6 ms, which took the forward render's kernel in its turn).

    PYTHONPATH=.. python review290_light_gradient.py [--rounds 7] [--res 64] [--variant V] [--no-sync]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
import mitsuba as mi
import numpy as np
from common import add_variant

import rcq

#: review301: wait for each timed call's kernels (``dr.sync_thread()`` before the clock starts and before it
#: stops); False (``--no-sync``): the code before, the clock stopped when ``dr.eval`` had launched them
SYNC = True


def timed(fn, sync: bool | None = None) -> float:
    """Seconds ``fn()`` takes, its kernels run to the end where ``sync`` (default :data:`SYNC`)."""
    sync = SYNC if sync is None else sync
    if sync:
        dr.sync_thread()  # (what an earlier call launched is not this one's)
    t0 = time.perf_counter()
    fn()
    if sync:
        dr.sync_thread()
    return time.perf_counter() - t0


def scene(res: int):
    T = mi.ScalarTransform4f
    n = 32
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    rng = np.random.default_rng(0)
    data = (2.0 * (x * x + y * y + z * z < 0.8) * (0.75 + 0.5 * rng.random((n, n, n)))).astype(np.float32)
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "env_samples": 0, "samples_per_voxel": 2},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.3, -3.5, 0.8], target=[0, 0, 0], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "vol": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.7, "phase": {"type": "hg", "g": 0.3},
                             "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                         "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sun": {"type": "directional", "direction": [-0.3, 0.5, -1.0],
                "irradiance": {"type": "rgb", "value": [3.0, 2.0, 1.0]}}})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--no-sync", action="store_true", help="time as before review301: no dr.sync_thread()")
    add_variant(ap)
    args = ap.parse_args()
    sync = not args.no_sync
    rcq.set_variant(args.variant)
    sc = scene(args.res)
    keys = {"sun": "sun.irradiance.value", "albedo": "vol.interior_medium.albedo.value.value",
            "g": "vol.interior_medium.phase_function.g"}

    def forward():
        dr.eval(mi.render(sc, seed=1, spp=4))

    def reverse(key):
        def run():
            p = mi.traverse(sc)
            dr.enable_grad(p[key])
            p.update()
            img = mi.render(sc, p, seed=1, spp=4)
            dr.backward(dr.mean(img, axis=None))
            dr.eval(dr.grad(p[key]))
            dr.disable_grad(p[key])
            p.update()
        return run

    def fwd_mode():
        p = mi.traverse(sc)
        key = keys["sun"]
        dr.enable_grad(p[key])
        p.update()
        img = mi.render(sc, p, seed=1, spp=4)
        dr.set_grad(p[key], mi.Color3f(1.0, 0.0, 0.0))
        dr.forward_to(img)
        dr.eval(dr.grad(img))
        dr.disable_grad(p[key])
        p.update()

    def primal_ad():  # the gradient's own render alone (its parameter attached, no backward)
        p = mi.traverse(sc)
        key = keys["sun"]
        dr.enable_grad(p[key])
        p.update()
        dr.eval(mi.render(sc, p, seed=1, spp=4))
        dr.disable_grad(p[key])
        p.update()

    runs = {"forward": forward, "primal_ad": primal_ad, "rev_sun": reverse(keys["sun"]),
            "rev_albedo": reverse(keys["albedo"]),
            "rev_g": reverse(keys["g"]), "fwdmode_sun": fwd_mode}
    for f in runs.values():  # (compiles)
        f()
    times = {k: [] for k in runs}
    for _ in range(args.rounds):
        for k, f in runs.items():
            times[k].append(timed(f, sync))
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(f"load {' '.join(load)}; sync {sync}; forward median {statistics.median(times['forward']) * 1e3:.1f} ms")
    for k in runs:
        ratios = [t / f for t, f in zip(times[k], times["forward"], strict=True)]
        print(f"{k:12s} median {statistics.median(times[k]) * 1e3:8.1f} ms  over forward: median "
              f"{statistics.median(ratios):.2f} (range {min(ratios):.2f}-{max(ratios):.2f})")


if __name__ == "__main__":
    main()
