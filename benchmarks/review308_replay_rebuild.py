"""review308: review188's two-media shadow gradient (``VolumeRenderer.backward``, 40 rays) with its rays and dL mapped
from NumPy rows as the tests built them before (``mi.Point3f(*o.T.astype(np.float32))``: each call's loads aligned or
not as NumPy placed the copy, so the replay kernel was built afresh) against ``_columns`` (64-byte aligned copies:
the kernel reused), alternated in one process after one warm-up call of each; medians of ``reps``.

    PYTHONPATH=. python benchmarks/review308_replay_rebuild.py [reps]
"""
import sys
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq

rcq.set_variant()


from tests.test_review167 import _columns  # noqa: E402
from tests.test_review181 import KEY, _rays  # noqa: E402
from tests.test_review188 import _scene  # noqa: E402


def _gradient(mapped: bool) -> float:
    scene = _scene()
    o, d, dL = _rays()
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY["A"]])
    params.update()
    if mapped:
        ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
        w = mi.Color3f(*dL.T.astype(np.float32))
    else:
        ray, w = mi.Ray3f(_columns(mi.Point3f, o), _columns(mi.Vector3f, d)), _columns(mi.Color3f, dL)
    t = time.perf_counter()
    scene.integrator().renderer.backward(scene, ray, None, w)
    g = np.array(dr.grad(params[KEY["A"]]))
    dr.sync_thread()
    assert np.any(g != 0.0)
    return time.perf_counter() - t


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    warnings.simplefilter("ignore")
    _gradient(True), _gradient(False)  # (warm-up: each way's first kernels)
    times = {True: [], False: []}
    for _ in range(reps):
        for mapped in (True, False):
            times[mapped].append(_gradient(mapped))
    old, new = (float(np.median(times[m])) for m in (True, False))
    print(f"two-media gradient: mapped NumPy rows {old:.2f} s, aligned columns {new:.2f} s (medians of {reps}), "
          f"ratio {new / old:.3f}; all: {[round(v, 2) for v in times[True]]} / {[round(v, 2) for v in times[False]]}")
    with open("/proc/loadavg") as f:
        print("load", f.read().strip())


if __name__ == "__main__":
    main()
