"""A table's and a classified grid's four channels, one scatter against four (review220, ``channels.ONE_SCATTER``).

    cd <checkout> && PYTHONPATH=. python benchmarks/review220_channels.py [--repeats 7] [--grid 96] [--variant V]

Alternated in one process (ONE_SCATTER True, False, True, ...), kernels warm (one call of each first): the
wall of a pre-integration table's build (``build_tables``: a fit's step at every TF change; a random linear TF of
7 points at n = 256 and of 64 points at n = 1024, the renderer's automatic sizes for them) and of the
pre-classified grid (``classify_voxels`` with Phong, padded as the renderer takes it, a smooth random grid), the
JIT launches of each, and the median of the paired ratios new / old. Also asserts that both give the same bits.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

from rcq.optics.transfer import LinearTF  # noqa: E402
from rcq.volume import channels  # noqa: E402
from rcq.volume.classify import classify_voxels  # noqa: E402
from rcq.volume.grid import find_grid  # noqa: E402
from rcq.volume.preintegrate import build_tables  # noqa: E402


def _tf(K, seed):
    rng = np.random.default_rng(seed)
    x = np.r_[0.0, np.sort(rng.uniform(0.02, 0.98, K - 2)), 1.0]
    return LinearTF(np.c_[x, rng.uniform(0, 1, (K, 3)), rng.uniform(0, 0.6, K)].astype(np.float32).astype(np.float64))


def _scene(N):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, N)] * 3, indexing="ij")
    data = np.clip(1.0 - np.sqrt(x ** 2 + y ** 2 + z ** 2) + 0.1 * np.sin(7 * x) * np.cos(5 * y), 0, 1)
    tf = "0 0 0 0 0; 0.2 0.9 0.3 0.1 0.05; 0.6 0.2 0.8 0.3 0.4; 1 1 1 1 0.9"
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "order": "pre", "shading": "phong", "tf_points": tf},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
        "sun": {"type": "directional", "direction": [0.3, -1, -0.4], "irradiance": 3.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "sigma_t": {
                "type": "gridvolume", "data": mi.TensorXf(data.astype(np.float32)[..., None]),
                "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}},
    })


def _timed(fn):
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    dr.sync_thread()
    t0 = time.perf_counter()
    out = fn()
    dr.eval(out)
    dr.sync_thread()
    wall = time.perf_counter() - t0
    launches = sum(1 for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT)
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    return wall, launches, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--grid", type=int, default=96)
    args = ap.parse_args()
    sc = _scene(args.grid)
    mi.render(sc, spp=1)
    R = sc.integrator().renderer
    grid = find_grid(sc)
    lights, view = R._lights_and_view(sc)
    cases = {
        "table, 7 points, n 256": lambda: build_tables(_tf(7, 1), 0.0, 1.0, 256, 0.5)[0].array,
        "table, 64 points, n 1024": lambda: build_tables(_tf(64, 2), 0.0, 1.0, 1024, 0.5)[0].array,
        f"classify_voxels, Phong, {args.grid}^3 padded": lambda: classify_voxels(grid, R.options, lights, view, pad=3),
    }
    for name, fn in cases.items():
        walls = {True: [], False: []}
        launches, outs = {}, {}
        for switch in (True, False):  # warm: every kernel built once
            channels.ONE_SCATTER = switch
            _timed(fn)
        for _ in range(args.repeats):
            for switch in (True, False):
                channels.ONE_SCATTER = switch
                w, n, out = _timed(fn)
                walls[switch].append(w)
                launches[switch], outs[switch] = n, np.array(out, np.float32)
        channels.ONE_SCATTER = True
        assert np.array_equal(outs[True].view(np.uint32), outs[False].view(np.uint32)), name
        ratios = [a / b for a, b in zip(walls[True], walls[False], strict=True)]
        print(f"{name}: one scatter {statistics.median(walls[True]) * 1e3:.1f} ms ({launches[True]} launches), "
              f"four {statistics.median(walls[False]) * 1e3:.1f} ms ({launches[False]} launches), "
              f"paired new/old median {statistics.median(ratios):.3f} (range {min(ratios):.3f} to {max(ratios):.3f})")


if __name__ == "__main__":
    main()
