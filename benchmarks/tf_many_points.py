"""Many-point TFs: a sample's TF segment by a chain of K selects against a binary search (rcq.optics.transfer).

The MNI152 scan (``mni.xml``) with its TF resampled to K evenly spaced points (``fit.resample_tf``), post-
classified, unshaded: the forward render and the TF gradient (``mi.render(scene, params)`` + ``dr.backward``
of the image's mean squared error, :func:`common.gradient_timers`) with the search
(``transfer.SEARCH_FROM`` and ``COUNT_SEARCH_FROM`` = 1) and with the chain (both above K), alternated
``--repeats`` times in one process after a warm-up of each; medians, the ratio search / chain, whether the
images are equal bit for bit (the same segment, the same arithmetic) and the gradients' largest difference,
beside the chain's against itself (the scatter-adds' order varies from run to run).

    python benchmarks/tf_many_points.py [--res 256] [--points 8 16 32 64 256] [--repeats 5] [--json ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant, gradient_timers, save_rows


def measure(res: int, K: int, repeats: int) -> dict:
    import drjit as dr
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene
    from rcq.optics import transfer

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res))
    integ = scene.integrator()
    pts = fit.resample_tf(integ.options.tf.points, K)
    integ.set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in pts))
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))

    def image():
        with dr.suspend_grad():
            return np.array(mi.render(scene, seed=1))

    out = {}
    for name, sf in (("search", 1), ("chain", 10 ** 9)):
        transfer.SEARCH_FROM = transfer.COUNT_SEARCH_FROM = sf
        out[name] = (image(), grad(arrays=True))
    equal = bool(np.array_equal(out["search"][0], out["chain"][0]))
    # the gradients' scatter-adds sum in an order that varies from run to run (threads): not bit for bit
    transfer.SEARCH_FROM = transfer.COUNT_SEARCH_FROM = 10 ** 9
    again = grad(arrays=True)
    diff = max(float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))
               for a, b in zip(out["search"][1], out["chain"][1], strict=True))
    rerun = max(float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))
                for a, b in zip(again, out["chain"][1], strict=True))
    times = {f"{w}_{n}": [] for w in ("forward", "gradient") for n in ("search", "chain")}
    for _ in range(repeats):
        for name, sf in (("search", 1), ("chain", 10 ** 9)):
            transfer.SEARCH_FROM = transfer.COUNT_SEARCH_FROM = sf
            for what, fn in (("forward", forward), ("gradient", grad)):
                t0 = time.perf_counter()
                fn()
                times[f"{what}_{name}"].append(time.perf_counter() - t0)
    transfer.SEARCH_FROM, transfer.COUNT_SEARCH_FROM = 32, 256
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"K": K, **{f"{k}_s": v for k, v in med.items()},
            "forward_search_over_chain": med["forward_search"] / med["forward_chain"],
            "gradient_search_over_chain": med["gradient_search"] / med["gradient_chain"],
            "images_equal_bit_for_bit": equal, "gradient_max_rel_diff": diff,
            "gradient_max_rel_diff_chain_rerun": rerun, "all": times}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--points", type=int, nargs="+", default=[8, 16, 32, 64, 256])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-tf-many-points.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    rows = []
    for K in args.points:
        r = measure(args.res, K, args.repeats)
        rows.append(r)
        print(f"K = {K:4d}: forward search {r['forward_search_s'] * 1e3:.1f} ms, chain {r['forward_chain_s'] * 1e3:.1f}"
              f" ms ({r['forward_search_over_chain']:.2f}); gradient search {r['gradient_search_s'] * 1e3:.1f} ms, "
              f"chain {r['gradient_chain_s'] * 1e3:.1f} ms ({r['gradient_search_over_chain']:.2f}); "
              f"images equal {r['images_equal_bit_for_bit']}, gradients {r['gradient_max_rel_diff']:.1e} "
              f"(chain against itself {r['gradient_max_rel_diff_chain_rerun']:.1e})", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
