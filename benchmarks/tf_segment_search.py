"""The linear TF's segment: a chain over the K points against rcq's binary search (transfer.SEARCH_FROM).

K-entry TFs (evenly spaced points, random colours), 4M random values; each of rcq's two lookups, the forward's
``LinearTF.eval_with_slopes`` (a chain of K comparisons and nine selects) and the adjoint's
``LinearTF.lookup_arrays`` (K - 1 comparisons counted, then eight gathers), with the chain and with the search
(``SEARCH_FROM`` and ``COUNT_SEARCH_FROM`` set above K, then to 1), evaluated alternately ``--repeats``
times; medians, and whether the two give the same bits (they find the same segment).

    python benchmarks/tf_segment_search.py [--entries 7 16 32 64 128 256] [--repeats 7] [--json ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant, save_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--entries", type=int, nargs="+", default=[7, 16, 32, 64, 128, 256])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default="results-tf-segment-search.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi

    from rcq.optics import transfer

    rng = np.random.default_rng(0)
    V = mi.Float(rng.uniform(-0.1, 1.1, 1 << 22).astype(np.float32))
    rows = []
    for K in args.entries:
        tf = transfer.LinearTF(np.column_stack([np.linspace(0, 1, K), rng.uniform(0, 1, (K, 4))]))
        col = mi.Color3f(*tf.points[:, 1:4].T.astype(np.float32))
        al = mi.Float(tf.points[:, 4].astype(np.float32))
        fns = {"eval_with_slopes": lambda v, tf=tf: tf.eval_with_slopes(v),
               "lookup_arrays": lambda v, tf=tf, col=col, al=al: tf.lookup_arrays(v, col, al)}
        times = {f"{f}_{w}": [] for f in fns for w in ("chain", "search")}
        same = True
        for rep in range(args.repeats + 1):
            for f, fn in fns.items():
                outs = []
                for w, sf in (("chain", 10 ** 9), ("search", 1)):
                    transfer.SEARCH_FROM = transfer.COUNT_SEARCH_FROM = sf
                    out = fn(V + 0.0)
                    t0 = time.perf_counter()
                    dr.eval(out)
                    dr.sync_thread()
                    if rep:  # the first: tracing and compiling
                        times[f"{f}_{w}"].append(time.perf_counter() - t0)
                    else:
                        outs.append([np.array(o) for o in out])
                if not rep:
                    same &= all(np.array_equal(a, b) for a, b in zip(*outs, strict=True))
        transfer.SEARCH_FROM, transfer.COUNT_SEARCH_FROM = 32, 256
        med = {n: statistics.median(t) for n, t in times.items()}
        row = {"K": K, "same_bits": bool(same), "median_s": med, "all": times}
        rows.append(row)
        ms = {n: f"{t * 1e3:.1f} ms" for n, t in med.items()}
        print(f"K = {K:3d}: eval_with_slopes chain {ms['eval_with_slopes_chain']}, search "
              f"{ms['eval_with_slopes_search']}; lookup_arrays chain {ms['lookup_arrays_chain']}, search "
              f"{ms['lookup_arrays_search']} (same bits: {same})", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
