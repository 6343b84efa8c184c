"""The linear TF's segment search: K - 1 comparisons (rcq's LinearTF.lookup_arrays) against a binary search.

A 64-entry TF (the TF reconstruction's), 4M random values; the segment k and the interpolated colour and
opacity (eight gathers), evaluated alternately ``--repeats`` times; medians. The binary search finds the same
k (the positions increase strictly: checked here).

    python benchmarks/tf_segment_search.py [--entries 64] [--repeats 7] [--json results-tfadj-search.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
from common import git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--entries", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default="results-tfadj-search.json")
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant("llvm_ad_rgb")
    import drjit as dr
    import mitsuba as mi

    from rcq.optics.transfer import LinearTF

    rng = np.random.default_rng(0)
    K = args.entries
    tf = LinearTF(np.column_stack([np.linspace(0, 1, K), rng.uniform(0, 1, (K, 4))]))
    X = mi.Float(tf.points[:, 0].astype(np.float32))
    col = mi.Color3f(*rng.uniform(0, 1, (3, K)).astype(np.float32))
    al = mi.Float(rng.uniform(0, 1, K).astype(np.float32))
    V = mi.Float(rng.uniform(-0.1, 1.1, 1 << 22).astype(np.float32))

    def binary(v):
        k = mi.UInt32(0)
        step = 1 << ((K - 1).bit_length() - 1)
        while step >= 1:
            cand = k + step
            x = dr.gather(mi.Float, X, dr.minimum(cand, K - 1))
            k = dr.select((cand < K) & (v >= x), cand, k)
            step >>= 1
        return k

    def comparisons(v):
        k = mi.UInt32(0)
        for j in range(1, K):
            k += dr.select(v >= dr.opaque(mi.Float, float(tf.points[j, 0])), mi.UInt32(1), mi.UInt32(0))
        return k

    def lookup(search, v):
        k = search(v)
        k1 = dr.minimum(k + 1, K - 1)
        x0, x1 = dr.gather(mi.Float, X, k), dr.gather(mi.Float, X, k1)
        t = dr.clip((v - x0) / dr.select(x1 > x0, x1 - x0, 1.0), 0.0, 1.0)
        c0, c1 = dr.gather(mi.Color3f, col, k), dr.gather(mi.Color3f, col, k1)
        a0, a1 = dr.gather(mi.Float, al, k), dr.gather(mi.Float, al, k1)
        return dr.fma(t, c1 - c0, c0), dr.fma(t, a1 - a0, a0), k

    same = np.array_equal(np.array(binary(V)), np.array(comparisons(V)))
    times = {"comparisons": [], "binary": []}
    for rep in range(args.repeats + 1):
        for name, search in (("comparisons", comparisons), ("binary", binary)):
            c, a, k = lookup(search, V + 0.0)
            t0 = time.perf_counter()
            dr.eval(c, a, k)
            dr.sync_thread()
            if rep:  # the first: tracing and compiling
                times[name].append(time.perf_counter() - t0)
    med = {n: statistics.median(t) for n, t in times.items()}
    print(f"K = {K}: comparisons {med['comparisons'] * 1e3:.1f} ms, binary search {med['binary'] * 1e3:.1f} ms "
          f"(same k: {same})")
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "args": vars(args),
                   "same_k": same, "median_s": med, "all": times}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
