"""The per-block bounds of empty-space skipping, as a data fit rebuilds them for each iteration's data.

A data fit (gradients w.r.t. ``sigma_t.data``) hands rcq a new grid every iteration, whose per-block
(min, max) with their one-voxel halo (:func:`rcq.march.skip._block_extrema`) are computed afresh. Timed,
alternated, at N^3: the former reduceat form (one small reduction per block, written out here as it was),
rcq's strided form of both bounds, and the maxima alone (what physical mode and pre-integration read,
:func:`rcq.march.skip.data_max`). The three are checked equal first.

    python benchmarks/block_bounds.py [--n 128] [--rounds 15]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def reduceat_extrema(values: np.ndarray, k: int = 8, wrap: str = "clamp"):
    """The former form of rcq.march.skip._block_extrema (before review27): np.minimum/maximum.reduceat."""
    from rcq.march.skip import _outside_ends

    mn, mx = values, values
    for axis in (2, 1, 0):
        starts = np.arange(0, values.shape[axis], k)
        b_mn, a_mn = _outside_ends(mn, axis, k, wrap)
        b_mx, a_mx = _outside_ends(mx, axis, k, wrap)
        mn = np.minimum(np.minimum.reduceat(mn, starts, axis=axis), np.minimum(b_mn, a_mn))
        mx = np.maximum(np.maximum.reduceat(mx, starts, axis=axis), np.maximum(b_mx, a_mx))
    return mn, mx


def main() -> None:
    from rcq.march import skip

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()
    data = np.random.default_rng(0).random((args.n,) * 3, dtype=np.float32)
    old, new = reduceat_extrema(data), skip._block_extrema(data, 8)
    assert all(np.array_equal(a, b) for a, b in zip(old, new, strict=True))
    assert np.array_equal(skip._block_bound(data, 8, "clamp", np.maximum), old[1])
    runs = {"reduceat (before)": lambda: reduceat_extrema(data), "strided, both": lambda: skip._block_extrema(data, 8),
            "strided, max alone": lambda: skip._block_bound(data, 8, "clamp", np.maximum)}
    times = {k: [] for k in runs}
    for _ in range(args.rounds):
        for k, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    base = statistics.median(times["reduceat (before)"])
    for k, ts in times.items():
        med = statistics.median(ts)
        print(f"{k:20s} {1e3 * med:8.2f} ms  ({base / med:.2f}x the former)")


if __name__ == "__main__":
    main()
