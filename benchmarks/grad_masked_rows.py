"""The one pass's rows by a mask of written rows, against zeroed rows (issue 17).

The one pass's per-ray rows (16 bytes per ray and TF point, 67 MB at 256^2 with 64 points) are zeroed
before each gradient; a ray may instead keep a 64-bit mask of the rows it has written
(``TFAdjoint.MASKED_FROM`` to ``MASKED_ROWS`` points), store where it writes first and add after. The
post-classified TF cases of ``grad_one_pass.py``, in one process: the forward render and the gradient with
the mask (``MASKED_FROM`` 40) and with zeroed rows (65, the default), alternated ``--repeats`` times; the
skip flags' cache on in both; medians, ratios to the forward render, the largest difference of the two.

    python benchmarks/grad_masked_rows.py [--res 256] [--repeats 5] [--only 64] [--json results-masked-rows.json]
"""

from __future__ import annotations

from grad_cost_tfadj import switched_main
from grad_one_pass import cases


def switch(renderer, on: bool) -> None:
    from rcq.march.adjoint_tf import TFAdjoint

    renderer.gradient_skip_cache = True
    TFAdjoint.MASKED_FROM = 40 if on else 65


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, switch, ("masked", "zeroed"), ("masked", "zeroed"),
                         "results-masked-rows.json")


if __name__ == "__main__":
    raise SystemExit(main())
