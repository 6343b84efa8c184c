"""The share of a ray's samples the forward render marches where empty-space skipping is on (issue 17, goal 3).

A physical-mode gradient of ``sigma_t.data`` must visit every sample of the ray, those in empty blocks included
(the image's derivative with respect to a zero density is not zero: review289), while the forward render skips the
empty blocks. If the forward marches a share ``s`` of the samples, the gradient (a primal render, then a replay
that visits all of them) costs at least ``1 + c/s`` forward renders, where ``c`` is the replay's cost per sample
relative to the forward's: ``c >= 1`` where the replay recomputes the sample and scatters eight corner terms
besides. Goal 3's ratio of 3 needs ``c/s <= 2``, so ``s >= c/2 >= 1/2``. In TF mode the floor does not hold: where
the TF is zero over a block's whole data range, so is its derivative, and the gradient skips the block as the forward
render does (the MNI scan's TF-mode data gradient meets goal 3 with a share of 0.16).

Per scene, the per-ray sample counts (``renderer.count_samples``, summed) with skipping on and off.

    python benchmarks/skip_share.py [--res 256] [--json results-skip-share.json]
"""

from __future__ import annotations

import argparse

from common import add_variant, save_json

CASES = (("mni.xml", "physical (tf=none)"), ("mni.xml", "TF (bundled), unshaded"), ("demo.xml", "physical (tf=none)"),
         ("absorb.xml", "physical (bundled)"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import rcq
    import rcq.scenes

    rcq.set_variant(args.variant)
    from rcq.io.scene import load_scene

    rows = []
    for name, mode in CASES:
        n = {}
        for skip in (True, False):
            scene = load_scene(rcq.scenes.path(name), res=str(args.res))
            R = scene.integrator().renderer
            if mode.startswith("physical (tf"):
                R.set_options(tf="none", shading="none")
            elif mode.startswith("TF"):
                R.set_options(shading="none")
            R.set_options(empty_space_skipping=skip)
            R.count_samples = True
            mi.render(scene)
            n[skip] = float(np.sum(np.asarray(R.last_steps, dtype=np.float64)))  # (float64: 1e7 samples)
        s = n[True] / n[False]
        physical = mode.startswith("physical")
        rows.append({"scene": name, "mode": mode, "samples_skipping": n[True], "samples_all": n[False], "share": s,
                     "gradient_floor_c1": 1 + 1 / s if physical else None})
        floor = f"; the data gradient at least {1 + 1 / s:.2f} forward renders (c = 1)" if physical else ""
        print(f"{name:10s} {mode:24s} marched {n[True]:12.0f} of {n[False]:12.0f}: share {s:.3f}{floor}")
    save_json(args.json, {"res": args.res, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
