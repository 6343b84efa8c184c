"""review203: a gradient's render and replay in tiles against rows at 1, 2 and 4 samples a pixel (the same ray count:
256^2 x 1, 182^2 x 2, 128^2 x 4), the process's CPU time on one Dr.Jit thread (on a shared machine the least moved
by others' time slices), the two alternated ``--rounds`` times after a warm-up (two gradients of each: the second
traces the compact flush); the paired median of tiles / rows. ``--case``: ``data`` (the MNI scan's grid data, TF mode
unshaded), ``tf`` (its TF colours and opacities), ``absorb`` (the absorb scene's grid data, physical absorption).
The tiles' arm raises ``TILE_GRADIENT_SPP`` so that every spp tiles (what the bound of 2 was set from).

    cd benchmarks && python review203_spp.py [--case data|tf|absorb] [--rounds 11] [--sizes 256:1 182:2 128:4]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", choices=("data", "tf", "absorb"), default="data")
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--sizes", nargs="+", default=["256:1", "182:2", "128:4"])
    add_variant(ap)
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    dr.set_thread_count(1)
    import rcq.renderer as R
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    print(machine())
    for size in args.sizes:
        res, spp = size.split(":")
        if args.case == "absorb":
            scene = load_scene(rcq.scenes.path("absorb.xml"), res=res, spp=spp)
        else:
            scene = load_scene(rcq.scenes.path("mni.xml"), res=res, spp=spp, shading="none")
        keys = fit.tf_keys(scene) if args.case == "tf" else [fit.find_key(mi.traverse(scene), "sigma_t.data")]
        forward, gradient = gradient_timers(scene, keys)

        def grad(on: bool, gradient=gradient):
            R.TILE_GRADIENT, R.TILE_GRADIENT_SPP = on, 1 << 20
            try:
                gradient()
            finally:
                R.TILE_GRADIENT, R.TILE_GRADIENT_SPP = True, 2

        forward()
        for _ in range(2):
            grad(True)
            grad(False)
        t = {True: [], False: []}
        for k in range(args.rounds):
            for on in ((True, False) if k % 2 else (False, True)):
                c = time.process_time()
                grad(on)
                t[on].append(time.process_time() - c)
        with open("/proc/loadavg") as fh:
            load = fh.read().split()[0]
        ratio = statistics.median([a / b for a, b in zip(t[True], t[False], strict=True)])
        print(f"{args.case} {res}^2 x {spp} spp (load {load}): tiles {1e3 * statistics.median(t[True]):.1f} ms CPU, "
              f"rows {1e3 * statistics.median(t[False]):.1f} ms; paired tiles / rows {ratio:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
