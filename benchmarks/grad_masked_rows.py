"""The one pass's rows without zeroing, and the gradient's skip flags from a cache (issue 17), against both off.

Two host-side costs of a post-classified TF gradient that do not grow with the samples: the one pass's
per-ray rows (16 bytes per ray and TF point, 67 MB at 256^2 with 64 points) were zeroed before each
gradient, and the gradient plan rebuilt its empty-block flags (``empty_blocks``: a host pass over the
blocks, one ``np.where`` per TF point). Now a ray keeps a 64-bit mask of the rows it has written
(``TFAdjoint.MASKED_FROM`` to ``MASKED_ROWS`` points: 40 to 64) and the gradient takes the forward's flags
(``VolumeRenderer.gradient_skip_cache``). The post-classified TF cases of ``grad_one_pass.py``, in one
process: the forward render and the gradient with both on and both off, alternated ``--repeats`` times;
medians, ratios to the forward render, the largest difference of the two gradients.

    python benchmarks/grad_masked_rows.py [--res 256] [--repeats 5] [--json results-masked-rows.json]
"""

from __future__ import annotations

from grad_cost_tfadj import switched_main
from grad_one_pass import cases


def switch(renderer, on: bool) -> None:
    from rcq.march.adjoint_tf import TFAdjoint

    renderer.gradient_skip_cache = on
    TFAdjoint.MASKED_FROM = 40 if on else 65  # (65: zeroed rows, in one pass up to MASKED_ROWS = 64)


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, switch, ("now", "before"), ("now", "before"),
                         "results-masked-rows.json")


if __name__ == "__main__":
    raise SystemExit(main())
