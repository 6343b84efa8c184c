"""review84: the cost of ``rcq render``'s dense-medium warning before a volpath render (rcq.analysis.collisions
.render_warning) with the media's bound first (now) against the full estimate alone (before), alternated in one
process on one scene: a random n^3 grid (scale 1) in a cube, a 256x256 film, 16 spp (no warning either way).

    PYTHONPATH=. python benchmarks/review84_render_warning.py 192
"""

import resource
import sys
import time
import warnings

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import mitsuba as mi  # noqa: E402

import rcq.analysis.collisions as col  # noqa: E402

T = mi.ScalarTransform4f
n = int(sys.argv[1]) if len(sys.argv) > 1 else 192
g = np.random.default_rng(0).random((n, n, n, 1), dtype=np.float32)
scene = mi.load_dict({
    "type": "scene",
    "sensor": {"type": "perspective", "fov": 40, "film": {"type": "hdrfilm", "width": 256, "height": 256},
               "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
    "cube": {"type": "cube", "bsdf": {"type": "null"},
             "interior": {"type": "heterogeneous", "scale": 1.0,
                          "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g),
                                      "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
del g
vp = mi.load_dict({"type": "volpath"})


def before():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = col.render_estimate(scene, 16)
    return est is not None and est["per_path"] > col.WARN_PER_PATH and est["seconds"] > col.WARN_SECONDS


def now():
    return col.render_warning(scene, vp, 16) is not None


times = {"before": [], "now": []}
for _ in range(3):
    for name, f in (("now", now), ("before", before)):
        t = time.perf_counter()
        assert f() is False
        times[name].append(time.perf_counter() - t)
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
b, w = min(times["before"]), min(times["now"])
print(f"{n}^3: before {b:.3f} s, now {w * 1e3:.2f} ms (best of 3 each, alternated): {b / w:.0f}x; "
      f"process peak RSS {rss:.0f} MiB")
