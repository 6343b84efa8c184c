"""review203 (issue 17, goal 3): a reverse-mode gradient's render and replay in review194's 4 x 4 tiles
(``rcq.renderer.TILE_GRADIENT`` True) against Mitsuba's rows (False, the code before), alternated in one process.

The cases of ``grad_cost_scan.py`` (the MNI scan's TF colours and opacities, unshaded and Phong; its grid data in
TF mode; the ``absorb`` scene's grid data, physical absorption) and of ``grad_cost_shaped.py`` (physical absorption
of a 64^3 grid in a sphere, a cube mesh, its own box). Per case, after a warm-up (two gradients of each switch: the
second traces the compact flush), ``--repeats`` rounds of: the forward render (always tiled, as before), the
gradient with the switch on and off, the pair's order turned every round. Printed: medians of the forward render's
and both gradients' ms, gradient / forward for each (the forward timed in the same round: a per-round ratio, its
median), the paired median of tiles / rows, the same of the process's CPU time (its threads' together: less moved
by a shared machine's time slices than the wall clock), and the largest difference of the two gradients over
their largest entry (the scatter-adds' order: see tests/test_review203.py). The shaped cases' rays keep pieces and
are not tiled (their pair is an A/A), nor by default a wavefront of more than ``TILE_GRADIENT_SPP`` (2) samples a
pixel (the absorb scene's 4: an A/A), which ``--any-spp`` tiles in the tiles' arm.

    cd benchmarks && python review203_tiles.py [--res 256] [--repeats 5] [--only TEXT] [--json FILE] [--threads N]
        [--any-spp]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, machine, save_rows


def cases(res: int):
    """(name, make scene, keys of scene) of grad_cost_scan.py's and grad_cost_shaped.py's cases."""
    import grad_cost_scan
    import grad_cost_shaped
    import mitsuba as mi

    out = list(grad_cost_scan.cases(res))
    for shape in grad_cost_shaped.CASES:
        out.append((f"{shape} (shaped, physical): grid data",
                    lambda s=shape: mi.load_dict(grad_cost_shaped.scene_dict(s, res)),
                    lambda scene: grad_cost_shaped.keys_of(scene, False)))
    return out


def measure(make, keys_of, repeats: int, any_spp: bool = False) -> dict:
    import numpy as np

    import rcq.renderer as R

    scene = make()
    forward, gradient = gradient_timers(scene, keys_of(scene))

    def grad(on: bool, arrays=False):
        R.TILE_GRADIENT, R.TILE_GRADIENT_SPP = on, (1 << 20) if any_spp else 2
        try:
            return gradient(arrays)
        finally:
            R.TILE_GRADIENT, R.TILE_GRADIENT_SPP = True, 2

    forward()
    for _ in range(2):
        for on in (True, False):
            grad(on)
    g_on, g_off = grad(True, True), grad(False, True)
    top = max(float(np.abs(g).max()) for g in g_off)
    diff = max(float(np.abs(a.astype(np.float64) - b).max()) for a, b in zip(g_on, g_off, strict=True))
    t = {"forward": [], True: [], False: []}
    cpu = {"forward": [], True: [], False: []}
    for r in range(repeats):
        for what in ("forward", *((True, False) if r % 2 == 0 else (False, True))):
            t0, c0 = time.perf_counter(), time.process_time()
            forward() if what == "forward" else grad(what)
            t[what].append(time.perf_counter() - t0)
            cpu[what].append(time.process_time() - c0)
    out = {"max_diff_over_top": diff / top if top else 0.0}
    for label, x in (("", t), ("cpu_", cpu)):  # wall-clock, and the process's CPU time (its threads' together)
        per_round = {on: [g / fw for g, fw in zip(x[on], x["forward"], strict=True)] for on in (True, False)}
        out.update({f"{label}forward_ms": 1e3 * statistics.median(x["forward"]),
                    f"{label}tiles_ms": 1e3 * statistics.median(x[True]),
                    f"{label}rows_ms": 1e3 * statistics.median(x[False]),
                    f"{label}tiles_ratio": statistics.median(per_round[True]),
                    f"{label}rows_ratio": statistics.median(per_round[False]),
                    f"{label}tiles_over_rows": statistics.median([a / b for a, b in zip(x[True], x[False],
                                                                                         strict=True)]),
                    f"{label}forward_all": x["forward"], f"{label}tiles_all": x[True], f"{label}rows_all": x[False]})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default=None, help="measure only the cases whose name contains this text")
    ap.add_argument("--json", default="results-review203-tiles.json")
    ap.add_argument("--any-spp", action="store_true",
                    help="tiles on: at any spp (TILE_GRADIENT_SPP raised; by default 2, the absorb scene's 4 an A/A)")
    ap.add_argument("--threads", type=int, default=0,
                    help="Dr.Jit's CPU threads (0: its default); 1 on a shared machine, with the CPU-time figures")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    if args.threads:
        import drjit as dr

        dr.set_thread_count(args.threads)
    print(machine(), flush=True)
    rows = []
    for name, make, keys_of in cases(args.res):
        if args.only and args.only not in name:
            continue
        with open("/proc/loadavg") as fh:
            load = fh.read().split()[0]
        r = measure(make, keys_of, args.repeats, args.any_spp)
        r.update(case=name, load=load)
        rows.append(r)
        print(f"{name:42s} load {load}: forward {r['forward_ms']:.1f} ms; gradient tiles {r['tiles_ms']:.1f} ms "
              f"({r['tiles_ratio']:.2f}x), rows {r['rows_ms']:.1f} ms ({r['rows_ratio']:.2f}x); tiles/rows "
              f"{r['tiles_over_rows']:.3f}; CPU time: forward {r['cpu_forward_ms']:.1f} ms, tiles "
              f"{r['cpu_tiles_ratio']:.2f}x, rows {r['cpu_rows_ratio']:.2f}x, "
              f"tiles/rows {r['cpu_tiles_over_rows']:.3f}; "
              f"max |diff| / top {r['max_diff_over_top']:.1e}", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
