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

from grad_cost_tfadj import cases as tfadj_cases
from grad_cost_tfadj import switched_main


def cases(res: int):
    """The post-classified TF cases of grad_cost_tfadj (the data and pre cases do not take this path)."""
    return [c for c in tfadj_cases(res) if "TF" in c[0] and " pre " not in c[0]]


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, "tf_one_pass", ("one_pass", "two_pass"), ("one pass", "two passes"),
                         "results-one-pass.json")


if __name__ == "__main__":
    raise SystemExit(main())
