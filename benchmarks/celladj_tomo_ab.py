"""One short raycast fit of the density tomography (issue 17, celladj): the seconds per iteration at 16^3
and 64^3, printed as JSON. Run by the checkout being timed, alternated with another checkout's run:

    for i in 1 2 3; do old/.venv/bin/python new/benchmarks/celladj_tomo_ab.py old/benchmarks;
                       new/.venv/bin/python new/benchmarks/celladj_tomo_ab.py new/benchmarks; done
"""
import json
import sys
import time

from common import variant_from_argv

VARIANT = variant_from_argv()  # taken out of sys.argv first: the checkout stays sys.argv[1]
sys.path.insert(0, sys.argv[1])
import rcq  # noqa: E402

rcq.set_variant(VARIANT)
import mitsuba as mi  # noqa: E402
from density_tomography import run, scene_dict, tutorial_sensors  # noqa: E402

from rcq.analysis import fit  # noqa: E402
from rcq.scenes.generate import blobs  # noqa: E402

iterations = int(sys.argv[2]) if len(sys.argv) > 2 else 16
truth = blobs((64,) * 3, count=16, seed=5)
sensors = tutorial_sensors(64)
targets = fit.render_views(mi.load_dict(scene_dict(truth, {"type": "volpath", "max_depth": 64}, 4.0)), sensors,
                           spp=256)
t0 = time.perf_counter()
row = run("raycast", truth, targets, sensors, iterations=iterations, lr=0.02, spp=1, scale=4.0, eval_spp=1,
          volpath_spp=0)
print(json.dumps({"rcq": rcq.__file__, "per_iteration_16": row["seconds_per_iteration_16"],
                  "per_iteration_64": row["seconds_per_iteration_64"], "volume_rmse": row["volume_rmse"],
                  "final_image_mse": row["final_image_mse"], "seconds": time.perf_counter() - t0}))
