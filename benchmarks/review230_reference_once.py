"""review230: a sweep's reference rendered once (``REFERENCE_ONCE``) against the code before (a first render and
warm ones, only to time it).

The bundled demo at ``--res`` (default 160), one swept combination (samples_per_voxel=0.5) and ``--reference
samples_per_voxel=64``, each run into a fresh folder, ``REFERENCE_ONCE`` False and True alternated ``--repeats``
times after one warm-up of each (kernels compiled); per setting the median wall time of ``run_sweep`` and the
number of renders of the reference (the sweep's ``render`` wrapped).

    cd benchmarks && python review230_reference_once.py [--res 160] [--repeats 5]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time

from common import add_variant


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=160)
    ap.add_argument("--repeats", type=int, default=5)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import numpy as np

    import rcq.scenes
    from rcq.analysis import sweep as sw

    real, seen = sw.render, []

    def counting(scene, *a, **kw):
        integ = kw.get("integrator") or scene.integrator()
        seen.append(float(integ.renderer.options.samples_per_voxel))
        return real(scene, *a, **kw)

    sw.render = counting
    times: dict = {False: [], True: []}
    renders: dict = {}
    for rep in range(args.repeats + 1):
        for once in (False, True):
            sw.REFERENCE_ONCE = once
            out = tempfile.mkdtemp(prefix="rcq-r230-")
            seen.clear()
            t0 = time.perf_counter()
            sw.run_sweep(rcq.scenes.path("demo.xml"), [("samples_per_voxel", ["0.5"])], out,
                         defines={"res": str(args.res)}, reference={"samples_per_voxel": "64"},
                         progress=lambda *a, **k: None)
            dt = time.perf_counter() - t0
            shutil.rmtree(out, ignore_errors=True)
            renders[once] = seen.count(64.0)
            if rep:  # the first of each: the warm-up
                times[once].append(dt)
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    for once in (False, True):
        print(f"REFERENCE_ONCE={once}: sweep {np.median(times[once]):.3f} s (median of {args.repeats}; "
              f"{', '.join(f'{t:.2f}' for t in times[once])}), reference rendered {renders[once]} times")
    print(f"ratio once/before {np.median(times[True]) / np.median(times[False]):.3f}; load {' '.join(load)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
