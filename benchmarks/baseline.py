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


def march_frame(data: np.ndarray, res: int, steps: int):
    """``(frame, samples)``: one frame of the plain march (res^2 rays x steps samples), evaluated."""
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

    return frame, float(res * res * steps)


def run(data: np.ndarray, res: int, steps: int):
    """Time one frame of res^2 rays x steps samples; returns (seconds, samples)."""
    import time

    frame, samples = march_frame(data, res, steps)
    frame()  # compile
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        frame()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), samples


@dr.syntax
def _lookup_loop(lookup, o, d, steps: int, dt: float, nearest: bool):
    acc = dr.zeros(mi.Float, dr.width(o))
    i = mi.UInt32(0)
    while i < steps:
        p = o + d * ((mi.Float(i) + 0.5) * dt)
        if dr.hint(nearest, mode="scalar"):
            acc += lookup.nearest(p)
        else:
            acc += lookup.eval(p)[0]
        i += 1
    return acc


@dr.syntax
def _lookup_fn_loop(fn, o, d, steps: int, dt: float):
    """The lookup-only loop for any ``fn(p) -> [v]`` (benchmarks/packing.py's layouts)."""
    acc = dr.zeros(mi.Float, dr.width(o))
    i = mi.UInt32(0)
    while i < steps:
        p = o + d * ((mi.Float(i) + 0.5) * dt)
        acc += fn(p)[0]
        i += 1
    return acc


class _Nearest:
    """One gather per sample from rcq's padded layout: the floor of any march."""

    def __init__(self, lookup):
        self.lookup = lookup

    def nearest(self, p):
        base, _ = self.lookup._cell(p)
        return dr.gather(mi.Float, self.lookup.array, base)


def lookup_frame(lookup, res: int, steps: int, nearest: bool = False):
    """``(frame, samples)``: one frame of the loop that only looks ``lookup`` up (res^2 rays x steps)."""
    idx = dr.arange(mi.UInt32, res * res)
    o = mi.Point3f((mi.Float(idx % res) + 0.5) / res, (mi.Float(idx // res) + 0.5) / res, 0.0)
    d = mi.Vector3f(0.05, 0.03, 1.0)
    src = _Nearest(lookup) if nearest else lookup

    def frame():
        dr.eval(_lookup_loop(src, o, d, steps, 1.0 / steps, nearest))
        dr.sync_thread()

    return frame, float(res * res * steps)


def lookup_ceiling(data: np.ndarray, res: int, steps: int):
    """Samples/s of loops that only look the data up (rcq's trilinear lookup; one gather).

    Returns ``{"trilinear": M samples/s, "nearest": M samples/s}``: what a
    march on this machine could reach if classifying and compositing were free.
    The trilinear loop reads main's :class:`rcq.volume.lookup.DataLookup`
    (eight gathers), the yardstick issue 19 states its goal against.
    """
    import time

    from rcq.volume.lookup import DataLookup

    lookup = DataLookup(data, "float32")
    out = {}
    for name, nearest in (("trilinear", False), ("nearest", True)):
        frame, samples = lookup_frame(lookup, res, steps, nearest)
        frame()
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            frame()
            times.append(time.perf_counter() - t0)
        out[name] = samples / float(np.median(times)) / 1e6
    return out
