"""What marching the zero blocks costs a data gradient in physical mode (review289).

A physical-mode gradient of ``sigma_t.data`` differentiates max(v, 0) from above at v = 0
(:data:`rcq.optics.clamp.DENSITY_SLOPE_AT_ZERO`), so its march and replay visit the skip blocks whose data are
all 0, which the forward render (and the switch off, the code before) skips. Per case, in one process: the forward
render, the gradient with the switch on and off, alternated ``--repeats`` times after two warm-ups of each
(a grid's first gradient runs on AD, its second compiles the compact flush: grad_cost_scan.py); medians, their
ratios to the forward render (issue 17 goal 3: at most 3), and the skip flags' empty fraction each way.

Cases: the bundled absorb scene; the MNI scan and the demo with ``tf=none`` (physical mode on their data: the
scan's background and the demo's surroundings are 0); the MNI scan as bundled (TF mode, grad_cost_scan.py's
"mni post none: grid data"), which the switch leaves alone.

    python benchmarks/review289_grad.py [--res 128] [--repeats 5] [--only TEXT] [--json results-review289.json]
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
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-review289.json")
    ap.add_argument("--only", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)


    import rcq
    import rcq.optics.clamp as clamp

    rcq.set_variant(args.variant)

    rows = []
    for name, forward, grad in data_gradients(cases(args.res), args.only):

        def run(on, grad=grad):
            clamp.DENSITY_SLOPE_AT_ZERO = on
            grad()

        fns = (("forward", forward), ("on", lambda: run(True)), ("off", lambda: run(False)))
        times, _ = alternated(fns, args.repeats)
        clamp.DENSITY_SLOPE_AT_ZERO = True
        med = {n: statistics.median(t) for n, t in times.items()}
        with open("/proc/loadavg") as f:
            load = f.read().split()[:3]
        r = {"case": name, **{f"{n}_s": v for n, v in med.items()}, "ratio_on": med["on"] / med["forward"],
             "ratio_off": med["off"] / med["forward"], "on_over_off": med["on"] / med["off"], "all": times,
             "load": load}
        rows.append(r)
        print(f"{name:18s} forward {med['forward']:.3f} s; gradient on {med['on']:.3f} s ({r['ratio_on']:.2f}x), "
              f"off {med['off']:.3f} s ({r['ratio_off']:.2f}x); on/off {r['on_over_off']:.3f}; load {load}",
              flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
