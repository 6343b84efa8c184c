"""The gradient's empty-block flags from a cache (issue 17), against rebuilt for each gradient.

A host-side cost of a post-classified TF gradient that does not grow with the samples: the gradient plan
rebuilt its empty-block flags (``empty_blocks``: a pass over the blocks, one ``np.where`` per TF point).
Now it takes the forward's (``VolumeRenderer.gradient_skip_cache``; physical mode: its own, cleared with
new data). The post-classified TF cases of ``grad_one_pass.py``, in one process: the forward render and
the gradient with the cache on and off, alternated ``--repeats`` times; medians, ratios to the forward
render, the largest difference of the two gradients (0: the same flags). The one pass's rows are zeroed
(``TFAdjoint.MASKED_FROM``'s default; ``grad_rows_by_points.py`` measures the mask against zeroing).

    python benchmarks/grad_skip_cache.py [--res 256] [--repeats 5] [--json results-skip-cache.json]
"""

from __future__ import annotations

from grad_cost_tfadj import switched_main
from grad_one_pass import cases


def switch(renderer, on: bool) -> None:
    renderer.gradient_skip_cache = on


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, switch, ("cached", "rebuilt"), ("cached", "rebuilt"),
                         "results-skip-cache.json")


if __name__ == "__main__":
    raise SystemExit(main())
