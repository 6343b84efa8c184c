"""review249: what a per-channel transmittance would cost in the absorbing physical march (a non-grey RGB sigma_t).

rcq composites one opacity for every channel, so a coloured extinction is refused (review238: the message gives the
exact recipe, one render per channel). This measures what the march itself would pay to carry three: a stand-alone
Dr.Jit kernel shaped as rcq's absorbing physical march (``rcq.march.march._march_interval``'s physical branch: a
trilinear lookup at each segment's middle, tau = max(v, 0) s l, T *= exp(-tau), early termination on T), with
rcq's own lookups, in three variants, alternated one kernel at a time, ROUNDS rounds, medians:

* ``grey``: one channel (:class:`rcq.volume.lookup.DataLookup`, 8 gathers a sample), one exp, T a Float;
* ``rgb interleaved``: three channels side by side (:class:`rcq.volume.lookup.ChannelLookup`, C = 3: 24 gathers, the
  three of a corner adjacent), three exps, T a Color3f, terminated on its largest channel;
* ``rgb planar``: three DataLookups of three grids (24 gathers, three cache lines a corner), the same compositing;

and ``grey x 3``: three grey kernels, the render-per-channel recipe rcq's refusal gives. A GRID^3 blob, RES^2
rays from a camera at 1.5 box lengths, f samples per voxel length, termination 1e-3. ``/proc/loadavg`` before and
after. rcq's own absorbing frame is a superset of the grey kernel (camera rays, box test, jitter, empty-space
skipping): its fixed part makes the ratios below upper bounds for a frame.

    PYTHONPATH=<checkout> python benchmarks/review249_rgb_sigma.py [--res 256] [--grid 64] [--f 2] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
import mitsuba as mi
from common import add_variant


def _load() -> str:
    with open("/proc/loadavg", encoding="utf-8") as fh:
        return " ".join(fh.read().split()[:3])


@dr.syntax
def _march_grey(lookup, O, D, T0, N, dt, s_dt, stop):
    T = mi.Float(1.0)
    i = mi.Float(0.0)
    active = i < N
    while active:
        p = dr.fma(D, T0 + (i + 0.5) * dt, O)
        v = lookup(p)[0]
        T *= dr.exp(-dr.maximum(v, 0.0) * s_dt)
        i += 1.0
        active = (i < N) & (T > stop)
    return T


@dr.syntax
def _march_rgb(lookup3, O, D, T0, N, dt, s_dt, stop):
    T = mi.Color3f(1.0)
    i = mi.Float(0.0)
    active = i < N
    while active:
        p = dr.fma(D, T0 + (i + 0.5) * dt, O)
        v = lookup3(p)
        T *= mi.Color3f(dr.exp(-dr.maximum(v[0], 0.0) * s_dt), dr.exp(-dr.maximum(v[1], 0.0) * s_dt),
                        dr.exp(-dr.maximum(v[2], 0.0) * s_dt))
        i += 1.0
        active = (i < N) & (dr.max(T) > stop)
    return T


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--grid", type=int, default=64)
    ap.add_argument("--f", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=7)
    add_variant(ap)
    args = ap.parse_args(argv)

    import numpy as np

    mi.set_variant(args.variant)
    from rcq.volume.lookup import PAD, ChannelLookup, DataLookup

    n = args.grid
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1.0) - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)
    scales = (6.0, 4.0, 2.0)  # a coloured extinction: red dies first
    grey = DataLookup(blob)
    planar = [DataLookup(blob * np.float32(s / scales[0])) for s in scales]
    padded = np.pad(blob, PAD, mode="edge")
    inter = np.stack([padded * np.float32(s / scales[0]) for s in scales], axis=-1).astype(np.float32)
    channels = ChannelLookup(mi.Float(inter.ravel()), (n, n, n), 3)

    # camera rays through the unit cube [0, 1]^3 from (0.5, 0.5, -1.5), a RES^2 fan over the cube's face
    W = args.res
    u = (np.arange(W) + 0.5) / W
    gx, gy = np.meshgrid(u, u)
    o = np.array([0.5, 0.5, -1.5])
    tgt = np.stack([gx.ravel(), gy.ravel(), np.zeros(W * W)], axis=-1)
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        inv = 1.0 / d
    ta, tb = (0.0 - o) * inv, (1.0 - o) * inv
    t0 = np.maximum(np.minimum(ta, tb).max(axis=1), 0.0)
    t1 = np.maximum(ta, tb).min(axis=1)
    dt = 1.0 / (n * args.f)
    steps = np.maximum(np.ceil((t1 - t0) / dt), 0.0)
    O = mi.Point3f(*(mi.Float(np.full(W * W, c, np.float32)) for c in o))
    D = mi.Vector3f(*(mi.Float(d[:, i].astype(np.float32)) for i in range(3)))
    T0, N = mi.Float(t0.astype(np.float32)), mi.Float(steps.astype(np.float32))
    s0 = scales[0]
    stop = 1e-3

    rays = (O, D, T0, N, dt, s0 * dt, stop)

    def march_grey():
        return _march_grey(grey.eval, *rays)

    def rgb(lookup3):
        return lambda: _march_rgb(lookup3, *rays)

    kernels = {
        "grey": march_grey,
        "rgb interleaved": rgb(lambda p: channels.eval(p)),
        "rgb planar": rgb(lambda p: [g.eval(p)[0] for g in planar]),
    }

    def timed(fn, repeat=1):
        t = time.perf_counter()
        for _ in range(repeat):
            out = fn()
            dr.eval(out)
        dr.sync_thread()
        return time.perf_counter() - t

    samples = float(np.minimum(steps, steps).sum())
    print(f"load before: {_load()}; {W}x{W} rays, {n}^3 grid, f = {args.f:g}, at most {samples:.3g} samples")
    for fn in kernels.values():  # compiled
        timed(fn)
    times = {k: [] for k in kernels}
    times["grey x 3"] = []
    for _ in range(args.rounds):
        for k, fn in kernels.items():
            times[k].append(timed(fn))
        times["grey x 3"].append(timed(march_grey, 3))
    base = statistics.median(times["grey"])
    for k, v in times.items():
        m = statistics.median(v)
        print(f"{k:16s} median {m * 1e3:8.1f} ms  ratio to grey {m / base:5.2f}  "
              f"(min {min(v) * 1e3:.1f}, max {max(v) * 1e3:.1f})")
    Tg = np.asarray(march_grey())
    Tc = np.asarray(kernels["rgb interleaved"]())
    Tp = np.asarray(kernels["rgb planar"]())
    print(f"check: interleaved and planar agree to {np.abs(Tc - Tp).max():.2g}; grey = red to "
          f"{np.abs(Tg - Tc[0]).max():.2g} (red's termination is later: max over channels)")
    print(f"load after: {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
