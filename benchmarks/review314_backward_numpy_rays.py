"""review314: review188's two-media shadow gradient (``VolumeRenderer.backward``, 40 rays) on rays and dL a user mapped
from NumPy rows (``mi.Point3f(*o.T.astype(np.float32))``: each call's loads aligned or not as NumPy placed the copy),
with :data:`rcq.renderer.BACKWARD_RAYS_ALIGNED` False (the code before: the replay kernel built afresh whenever the
placement changed) and True (the evaluated leaves copied to aligned memory: one kernel, reused), alternated in one
process after one warm-up call of each; medians of ``reps``.

    PYTHONPATH=. python benchmarks/review314_backward_numpy_rays.py [reps]
"""
import sys
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq

rcq.set_variant()

import rcq.renderer as renderer_module  # noqa: E402
from tests.test_review181 import KEY, _rays  # noqa: E402
from tests.test_review188 import _scene  # noqa: E402


def _gradient(aligned: bool) -> float:
    renderer_module.BACKWARD_RAYS_ALIGNED = aligned
    scene = _scene()
    o, d, dL = _rays()
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY["A"]])
    params.update()
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    w = mi.Color3f(*dL.T.astype(np.float32))
    t = time.perf_counter()
    scene.integrator().renderer.backward(scene, ray, None, w)
    g = np.array(dr.grad(params[KEY["A"]]))
    dr.sync_thread()
    assert np.any(g != 0.0)
    return time.perf_counter() - t


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    warnings.simplefilter("ignore")
    _gradient(False), _gradient(True)  # (warm-up: each way's first kernels)
    times = {False: [], True: []}
    for _ in range(reps):
        for aligned in (False, True):
            times[aligned].append(_gradient(aligned))
    old, new = (float(np.median(times[a])) for a in (False, True))
    print(f"two-media gradient on NumPy-mapped rays: BACKWARD_RAYS_ALIGNED False {old:.2f} s, True {new:.2f} s "
          f"(medians of {reps}), ratio {new / old:.3f}; all: {[round(v, 2) for v in times[False]]} / "
          f"{[round(v, 2) for v in times[True]]}")
    with open("/proc/loadavg") as f:
        print("load", f.read().strip())


if __name__ == "__main__":
    main()
