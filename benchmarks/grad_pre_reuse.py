"""The pre-classified TF gradient with the forward render's classified grid against one classified afresh.

MNI scan, order=pre, unshaded, the TF's colours and opacities asked (``rcq fit``'s case): two copies of
the scene, ``VolumeRenderer.reuse_classified`` on and off; the forward render and both gradients
(``mi.render(scene, params)`` + ``dr.backward`` of the image's MSE) alternated ``--repeats`` times in one
process after a warm-up; medians, and the gradients' largest difference relative to the largest entry.

    cd benchmarks && ../.venv/bin/python grad_pre_reuse.py [--res 256] [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from common import add_variant, git_rev, gradient_timers, machine, save_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    timers = {}
    for reuse in (True, False):
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading="none")
        scene.integrator().renderer.set_options(order="pre")
        scene.integrator().renderer.reuse_classified = reuse
        timers[reuse] = gradient_timers(scene, fit.tf_keys(scene))
    forward = timers[True][0]

    def gradient(reuse):
        return np.concatenate([g.ravel() for g in timers[reuse][1](arrays=True)])

    forward()
    g_new, g_old = gradient(True), gradient(False)
    times = {"forward": [], "reuse": [], "afresh": []}
    for _ in range(args.repeats):
        for name, fn in (("forward", forward), ("reuse", lambda: gradient(True)),
                         ("afresh", lambda: gradient(False))):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    m = {k: statistics.median(v) for k, v in times.items()}
    diff = float(np.abs(g_new - g_old).max() / np.abs(g_old).max())
    print(f"MNI pre unshaded at {args.res}^2: forward {m['forward']:.3f} s; gradient with the forward's "
          f"classification {m['reuse']:.3f} s ({m['reuse'] / m['forward']:.1f}x), classified afresh "
          f"{m['afresh']:.3f} s ({m['afresh'] / m['forward']:.1f}x); gradients agree to {diff:.1e}")
    save_json(args.json, {"benchmark": "grad_pre_reuse", "date": time.strftime("%Y-%m-%d"), "machine": machine(),
                          "commit": git_rev(), "res": args.res, "medians_s": m, "times_s": times,
                          "relative_difference": diff})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
