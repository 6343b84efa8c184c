"""review160: a fit's steps (new data every gradient) with the compacted packet flush against the replay through AD.

The MNI scan (post-classified by its linear TF, unshaded, 256^2, 1 spp): each step sets new data (the scan times
1 + 1e-4 i), renders with the parameters and back-propagates the image's mean square, waited for; the steps
alternate ``VolumeRenderer.tf_compact_cells`` on and off (the order swapped every step), after one warm-up step each.
Medians of ``--steps`` steps a side.

    python benchmarks/review160_newdata.py [--steps 8] [--res 256] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, save_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--json", default="results-review160-newdata.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    rcq.set_variant(args.variant)
    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading="none")
    renderer = scene.integrator().renderer
    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    base = np.array(params[key])

    def step(i: int, compact: bool) -> float:
        renderer.tf_compact_cells = compact
        params[key] = mi.TensorXf(base * np.float32(1.0 + 1e-4 * i))
        dr.enable_grad(params[key])
        params.update()
        t0 = time.perf_counter()
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.mean(dr.square(img), axis=None))
        dr.eval(dr.grad(params[key]))
        dr.sync_thread()
        return time.perf_counter() - t0

    step(0, True)
    step(1, False)
    times = {True: [], False: []}
    for i in range(args.steps):
        for compact in ((True, False) if i % 2 else (False, True)):
            times[compact].append(step(2 + 2 * i + compact, compact))
    new, old = statistics.median(times[True]), statistics.median(times[False])
    print(f"new data every step: compact {new * 1e3:.1f} ms, AD {old * 1e3:.1f} ms, compact / AD {new / old:.3f}; "
          f"paired {statistics.median(a / b for a, b in zip(times[True], times[False], strict=True)):.3f}")
    save_rows(args.json, args, [{"compact_ms": new * 1e3, "ad_ms": old * 1e3, "compact": times[True],
                                 "ad": times[False]}])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
