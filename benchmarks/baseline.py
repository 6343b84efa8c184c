"""A plain recorded Dr.Jit ray march, the yardstick of the throughput benchmark.

Trilinear lookup in a Texture3f, a 256-entry RGBA Texture1f TF, naive
float32 front-to-back compositing, fixed step count, no early termination:
the least work a ray march can do. Timed in the same run as rcq so that the
ratio, not the absolute number, is what is compared across machines.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


@dr.syntax
def plain_march(tex, tf, o, d, steps: int, dt: float):
    C = dr.zeros(mi.Color3f, dr.width(o))
    T = dr.ones(mi.Float, dr.width(o))
    i = mi.UInt32(0)
    while i < steps:
        p = o + d * ((mi.Float(i) + 0.5) * dt)
        v = tex.eval(p)[0]
        rgba = tf.eval(mi.Point1f(v))
        a = rgba[3]
        C += T * a * mi.Color3f(rgba[0], rgba[1], rgba[2])
        T *= 1.0 - a
        i += 1
    return C, T


def run(data: np.ndarray, res: int, steps: int):
    """Time one frame of res^2 rays x steps samples; returns (seconds, samples)."""
    import time

    tex = mi.Texture3f(mi.TensorXf(data[..., None]), use_accel=False)
    lut = np.linspace(0, 1, 256, dtype=np.float32)
    tf = mi.Texture1f(mi.TensorXf(np.stack([lut, lut**2, 1 - lut, 0.02 * lut], -1)), use_accel=False)
    idx = dr.arange(mi.UInt32, res * res)
    x = (mi.Float(idx % res) + 0.5) / res
    y = (mi.Float(idx // res) + 0.5) / res
    o = mi.Point3f(x, y, 0.0)
    d = mi.Vector3f(0.05, 0.03, 1.0)

    def frame():
        C, T = plain_march(tex, tf, o, d, steps, 1.0 / steps)
        dr.eval(C, T)
        dr.sync_thread()

    frame()  # compile
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        frame()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(res * res * steps)
