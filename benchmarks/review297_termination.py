"""review297: the time of the TF points' one-pass gradient with the termination warning decided after the pass
(VolumeRenderer.termination_after_one_pass, a read-back of its final T) against before (warned before the pass),
alternated in one process, on review281's CT under a thin TF (opacities x 1e-4: never warned, so read every time).

    PYTHONPATH=. python benchmarks/review297_termination.py [res] [reps]
"""
import sys
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq

rcq.set_variant()


from rcq.renderer import VolumeRenderer  # noqa: E402
from tests.test_review288 import KA, TF_POINTS, _loss, _tf_scene, _weights  # noqa: E402


def main():
    res = int(sys.argv[1]) if len(sys.argv) > 1 else 64
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 7
    thin = TF_POINTS.copy()
    thin[:, 4] *= 1e-4
    scene, W = _tf_scene(thin, res=res), _weights(res)
    p = mi.traverse(scene)
    dr.enable_grad(p[KA])
    p.update()
    times = {True: [], False: []}
    warnings.simplefilter("ignore")
    for i in range(2 * reps + 2):
        after = i % 2 == 0
        VolumeRenderer.termination_after_one_pass = after
        t0 = time.perf_counter()
        dr.backward(_loss(scene, W, p))
        dr.eval(dr.grad(p[KA]))
        dr.sync_thread()
        if i >= 2:
            times[after].append(time.perf_counter() - t0)
        dr.clear_grad(p[KA])
    a, b = np.median(times[True]), np.median(times[False])
    print(f"res {res}, {reps} each: after {a * 1e3:.1f} ms, before {b * 1e3:.1f} ms, ratio {a / b:.3f}")


if __name__ == "__main__":
    main()
