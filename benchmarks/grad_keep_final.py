"""The gradient through ``mi.render`` with the render's kept final state against its primal marched again (review71).

``grad_cost_scan.py``'s cases (the MNI152 scan's TF colours and opacities, unshaded and Phong; its grid
data; the ``absorb`` scene's grid), each on one scene, in one process: the forward render (``mi.render``
under ``dr.suspend_grad``) and the gradient (``mi.render(scene, params)`` + ``dr.backward`` of the image's
mean squared error) with ``VolumeRenderer.keep_final`` on (the backward pass replays the image's rays from
the final state its render kept) and off (the same rays, the image's seed, their primal marched again in
``render_backward``, as before review71 on ``seed_grad``'s rays), alternated ``--repeats`` times after a
warm-up of each; medians and the ratios to the forward render. The TF cases keep nothing (their one pass
needs no primal): both columns are the same code there. Target (issue 17): gradient / forward <= 3.

    python benchmarks/grad_keep_final.py [--res 256] [--repeats 5] [--json results-grad-keep-final.json]
"""

from __future__ import annotations

from grad_cost_scan import cases
from grad_cost_tfadj import switched_main


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, "keep_final", ("kept", "marched"), ("kept state", "primal marched"),
                         "results-grad-keep-final.json")


if __name__ == "__main__":
    raise SystemExit(main())
