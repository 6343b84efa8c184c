"""The physical-mode data gradient's packet flush over PACKED_BUDGET (review305; from review289_grad.py).

Since review289 a physical-mode gradient of ``sigma_t.data`` marches and replays the blocks of zeros, where its
replay by cells flushed eight scalar scatter-adds at nearly every sample (the MNI grid's packed array over
``PACKED_BUDGET``). :data:`rcq.march.adjoint.PHYSICAL_PACKED` takes the packet flush there where its array fits
``PHYSICAL_PACKED_BUDGET``. Per case, in one process: the forward render, the gradient with the switch on (the packet in
pairs, :data:`~rcq.march.adjoint.PHYSICAL_PAIRS`), on with 8 floats a cell (``cells``) and off, alternated
``--repeats`` times after two warm-ups of each (the first gradient with the switch on touches the packed
array's memory for the first time: on this sandbox's VM a first touch costs about 27 ms a MB, 16 s for numpy's
605 MB, so it is a warm-up); medians, their ratios to the forward render (issue 17 goal 3: at most 3), the
process's peak resident memory after the case and the packed array's copies (this machine's threads).

Cases: the bundled absorb scene; the MNI scan and the demo with ``tf=none`` (physical mode on their data: the
scan's background and the demo's surroundings are 0); the MNI scan as bundled (TF mode, grad_cost_scan.py's
"mni post none: grid data"), which the switch leaves alone.

    python benchmarks/review305_grad.py [--res 256] [--repeats 5] [--only TEXT] [--json results-review305.json]
"""

from __future__ import annotations

import argparse
import statistics

from common import add_variant, alternated, data_gradients, save_rows


def cases(res: int):
    import rcq.scenes
    from rcq.io.scene import load_scene

    def physical(name, scale=None):
        def make():
            scene = load_scene(rcq.scenes.path(name), res=str(res))
            R = scene.integrator().renderer
            R.set_options(tf="none", shading="none")
            return scene
        return make

    return [("absorb physical", lambda: load_scene(rcq.scenes.path("absorb.xml"), res=str(res))),
            ("mni tf=none", physical("mni.xml")), ("demo tf=none", physical("demo.xml")),
            # TF mode: the switch touches none of its code (the same kernels): on/off is the noise's
            ("mni TF post, unshaded", lambda: load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none"))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-review305.json")
    ap.add_argument("--only", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import resource

    import rcq
    import rcq.march.adjoint as adjoint

    rcq.set_variant(args.variant)

    rows = []
    for name, forward, grad in data_gradients(cases(args.res), args.only):

        def run(packed, pairs=True, grad=grad):
            adjoint.PHYSICAL_PACKED, adjoint.PHYSICAL_PAIRS = packed, pairs
            grad()

        # on: the packet in pairs (the default); cells: the packet of 8 floats a cell (PHYSICAL_PAIRS off); off: the
        # scalar flush (the code before)
        fns = (("forward", forward), ("on", lambda: run(True)), ("cells", lambda: run(True, False)),
               ("off", lambda: run(False)))
        times, _ = alternated(fns, args.repeats)
        adjoint.PHYSICAL_PACKED, adjoint.PHYSICAL_PAIRS = True, True
        med = {n: statistics.median(t) for n, t in times.items()}
        with open("/proc/loadavg") as f:
            load = f.read().split()[:3]
        r = {"case": name, **{f"{n}_s": v for n, v in med.items()},
             **{f"ratio_{n}": med[n] / med["forward"] for n in ("on", "cells", "off")},
             "on_over_off": med["on"] / med["off"], "cells_over_off": med["cells"] / med["off"], "all": times,
             "load": load, "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
             "copies": adjoint.expand_copies()}
        rows.append(r)
        print(f"{name:18s} forward {med['forward']:.3f} s; gradient on {med['on']:.3f} s ({r['ratio_on']:.2f}x), "
              f"cells {med['cells']:.3f} s ({r['ratio_cells']:.2f}x), off {med['off']:.3f} s ({r['ratio_off']:.2f}x); "
              f"on/off {r['on_over_off']:.3f}, cells/off {r['cells_over_off']:.3f}; load {load}; "
              f"peak RSS {r['maxrss_mb']:.0f} MB", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
