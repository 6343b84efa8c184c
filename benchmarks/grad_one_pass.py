"""The post-classified TF gradient in one pass (issue 17, rcq.march.adjoint_tf "One pass") against two passes.

The post-classified TF cases of ``grad_cost_tfadj.py`` (the MNI152 scan's 7-point TF, unshaded and Phong,
with the Phong coefficients, and the 64-entry TF of the TF reconstruction), each on one scene, in one
process: the forward render, the gradient (``mi.render(scene, params)`` + ``dr.backward`` of the image's
mean squared error, :func:`common.gradient_timers`) in one pass (``VolumeRenderer.tf_one_pass``, the
default) and in two (a primal march, then the replay), alternated ``--repeats`` times after a warm-up of
each; medians, the ratios to the forward render, and the largest difference of the two gradients relative
to the largest entry. Target (issue 17): gradient / forward <= 3.

    python benchmarks/grad_one_pass.py [--res 256] [--repeats 5] [--json results-one-pass.json]
"""

from __future__ import annotations

import argparse

from common import save_rows, switch_gradients
from grad_cost_tfadj import cases as tfadj_cases


def cases(res: int):
    """The post-classified TF cases of grad_cost_tfadj (the data and pre cases do not take this path)."""
    return [c for c in tfadj_cases(res) if "TF" in c[0] and " pre " not in c[0]]


def measure(make, keys_of, repeats: int) -> dict:
    scene = make()
    return switch_gradients(scene, keys_of(scene), "tf_one_pass", ("one_pass", "two_pass"), repeats)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default="", help="measure only the cases whose name contains this")
    ap.add_argument("--json", default="results-one-pass.json")
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    rows = []
    for name, make, keys_of in cases(args.res):
        if args.only not in name:
            continue
        r = measure(make, keys_of, args.repeats)
        r["case"] = name
        rows.append(r)
        print(f"{name:40s} forward {r['forward_s']:.4f} s; gradient one pass {r['one_pass_s']:.4f} s "
              f"({r['ratio_one_pass']:.2f}x), two passes {r['two_pass_s']:.4f} s ({r['ratio_two_pass']:.2f}x); "
              f"max rel diff {r['max_rel_diff']:.1e}", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
