"""The cost of the storage rounding (``rcq.volume.classify._store``, set-up code: once a classification) with
the sqrt encoding's root and square taken in float64 (review100) against the float32 root and square before,
alternated in one process on the same 128^3 voxels (8 bits, sqrt encoding).

    python benchmarks/store_float64.py [--n 128] [--repeats 31] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import add_variant, git_rev, machine


def _float32_root(color, alpha, bits: int, encoding: str):
    """``_store`` as it was before review100: the root and the square in float32 (the code in float64)."""
    import drjit as dr
    import mitsuba as mi

    F = dr.float64_array_t(mi.Float)
    levels = float(2**bits - 1)

    def q(v, top):
        y = dr.clip(F(v), 0.0, top) * levels
        k = dr.floor(y)
        return mi.Float(dr.select(y - k >= 0.5, k + 1.0, k) / levels)

    color = mi.Color3f(*(q(color[j], dr.inf) for j in range(3)))
    alpha = dr.square(q(dr.sqrt(alpha), 1.0)) if encoding == "sqrt" else q(alpha, 1.0)
    return color, alpha


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=31)
    add_variant(ap)
    args = ap.parse_args()
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(args.variant)
    from rcq.volume.classify import _store

    n = args.n**3
    rng = np.random.default_rng(1)
    c = mi.Color3f(*(mi.Float(rng.random(n).astype(np.float32)) for _ in range(3)))
    a = mi.Float(rng.random(n).astype(np.float32))
    dr.eval(c, a)
    times = {"float32 root (before)": [], "float64 root (now)": []}
    for _ in range(args.repeats):
        for name, f in zip(times, (_float32_root, _store), strict=True):
            t0 = time.perf_counter()
            cc, aa = f(c, a, 8, "sqrt")
            dr.eval(cc, aa)
            dr.sync_thread()
            times[name].append(time.perf_counter() - t0)
    print(f"{machine()}, {args.variant}, commit {git_rev()}, {args.n}^3 voxels, {args.repeats} alternated repeats "
          "(the first, compiling, left out)")
    before, now = (v[1:] for v in times.values())
    for name, v in times.items():
        print(f"  {name}: median {1e3 * np.median(v[1:]):.2f} ms, least {1e3 * min(v[1:]):.2f} ms")
    print(f"  now / before: median {np.median(now) / np.median(before):.2f}, least {min(now) / min(before):.2f}")


if __name__ == "__main__":
    main()
