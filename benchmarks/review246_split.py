"""review246: the pre-integrated TF gradient's split, forward and gradient alternated (issue 17, goal 3).

The MNI scan (``grad_cost_preintegrated._scene``: unshaded, f = 1, 256^2, ``order="preintegrated"``), its own 7-point
TF (``--points 0``) or that TF resampled at 64 points, the TF's colours and opacities differentiated
(``common.gradient_timers``). ``--repeats`` times, alternated: a forward render, then a gradient, each with Dr.Jit's
kernel history (every kernel type) and the main thread's CPU time. Each gradient's kernels are put in parts by their
order and size: the **primal** (the first kernel over 1000 operations, one lane per ray), the **replay** (the next of
them, the rays' lanes again: the march replayed, the entries' adjoint scatter-added, ``TableAdjoint.stepper``), the
**entries** (the kernels between the replay and the walk: the used entries' mask over the n^2 entries, their
compress and gathers, ``_device_entries``), the **expand** (Dr.Jit's ``ReduceMode.Expand`` copies of the entries'
adjoint, one per thread of 4 n^2 + n^2 floats: cleared before the replay and summed after it), the **walk** (the
kernels over 1000 operations after the replay: the fused walks of ``_tf_adjoint_shared``, ``_walk_fused``, the
composites' walk), the **rest** (every other kernel:
set-up, the composites, the points' gradients to the traversed arrays), and the **host** (the wall time less the
kernels': tracing, Python and NumPy, waits; Dr.Jit runs kernels on the main thread's pool too, so the parts overlap
a little). Medians, and each over the forward render's median wall time (the "forward renders" goal 3 counts in).
The same for the forward (its march: the kernel over 1000 operations).

``--table-build``: each forward and gradient after a TF edit (the most opaque point's opacity times 1 - 2^-20 and put
back alternately, ``params.update()``), as a TF fit's step would: the table is built again in both (what the benchmark
leaves out; the build's kernels counted as **build**). ``--table-build forward``: the edit before each forward alone,
so that each gradient renders the TF whose table the forward just built (whether the gradient builds it again).

    python benchmarks/review246_split.py [--points 64] [--repeats 7] [--table-build [forward]] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows

PARTS = ("primal", "replay", "expand", "entries", "walk", "rest", "host")


def _history(fn):
    import drjit as dr

    dr.sync_thread()
    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    t0, c0 = time.perf_counter(), time.thread_time()
    fn()
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    h = [(k.get("operation_count", 0) or 0, k["execution_time"] / 1e3, k.get("size", 0) or 0, k.get("type"))
         for k in dr.kernel_history()]
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    return wall, cpu, h


def _split_gradient(wall, h, rays: int, n: int) -> dict:
    import drjit as dr

    out = dict.fromkeys(PARTS, 0.0)
    out["build"] = 0.0
    stage = "before"
    for ops, t, size, kind in h:
        if kind != dr.KernelType.JIT:
            # Expand's copies of the entries' adjoint (4 n^2 floats, n^2 of depths) cleared before the replay
            # (Memset, in bytes: a copy per thread) and summed after it (BlockReduce)
            if (kind == dr.KernelType.Memset and size >= 4 * n * n and stage == "primal") or (
                    kind == dr.KernelType.BlockReduce and size in (4 * n * n, n * n) and stage == "entries"):
                out["expand"] += t
            elif stage == "entries":
                out["entries"] += t
            else:
                out["rest"] += t
            continue
        if ops > 1000 and size == rays and stage == "before":
            out["primal"] += t
            stage = "primal"
        elif ops > 1000 and size == rays and stage == "primal":
            out["replay"] += t
            stage = "entries"
        elif ops > 1000 and stage in ("entries", "walk"):
            out["walk"] += t
            stage = "walk"
        elif stage == "entries":
            out["entries"] += t
        elif ops > 1000 and stage == "before":  # (a table build before the primal)
            out["build"] += t
        else:
            out["rest"] += t
    out["host"] = wall - sum(out[p] for p in PARTS if p != "host") - out["build"]
    return out


def measure(points: int, res: int, repeats: int, table_build: bool) -> dict:
    import drjit as dr
    import mitsuba as mi
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit

    scene = _scene(res, points)
    keys = fit.tf_keys(scene)
    forward, gradient = gradient_timers(scene, keys)
    params = mi.traverse(scene)
    akey = [k for k in keys if k.endswith("alpha")][0]
    values = [float(x) for x in dr.detach(params[akey])]
    top = max(range(len(values)), key=values.__getitem__)  # (the most opaque point: a point of opacity 0 moved
    base = values[top]  # off 0 would make every value visible, no empty space skipped, another march)
    flip = [0]

    def edit():  # (--table-build) the TF moved by a few float32 steps and back, alternately: the table built again
        flip[0] ^= 1
        v = dr.detach(params[akey])
        v[top] = base * (1.0 - 2.0**-20 if flip[0] else 1.0)
        params[akey] = v
        dr.enable_grad(params[akey])
        params.update()

    def fw():
        if table_build:
            edit()
        forward()

    def gr():
        if table_build == "both":
            edit()
        gradient()

    for _ in range(2):
        fw()
        gr()
    rays = res * res
    n = scene.integrator().renderer.plan(scene).table.n
    F, G = [], []
    for _ in range(repeats):
        wall, cpu, h = _history(fw)
        march = sum(t for ops, t, size, kind in h if kind == dr.KernelType.JIT and ops > 1000 and size == rays)
        build = sum(t for ops, t, size, kind in h if kind == dr.KernelType.JIT and ops > 1000 and size != rays)
        F.append({"wall": wall, "cpu": cpu, "march": march, "build": build,
                  "kernels": sum(t for _, t, _, _ in h)})
        wall, cpu, h = _history(gr)
        s = _split_gradient(wall, h, rays, n)
        s.update(wall=wall, cpu=cpu, kernels=sum(t for _, t, _, _ in h))
        G.append(s)
    med = {k: statistics.median(r[k] for r in F) for k in F[0]}
    gmed = {k: statistics.median(r[k] for r in G) for k in G[0]}
    f = med["wall"]
    table = scene.integrator().renderer.plan(scene).table
    return {"points": points or 7, "table_n": table.n, "table_build": table_build, "forward": med, "gradient": gmed,
            "ratio": gmed["wall"] / f, "over_forward": {k: v / f for k, v in gmed.items()},
            "ratio_all": sorted(g["wall"] / f["wall"] for g, f in zip(G, F, strict=True))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--points", type=int, default=64, help="0: the scan's own 7-point TF")
    ap.add_argument("--table-build", nargs="?", const="both", default=None, choices=("both", "forward"),
                    help="a TF edit before each forward and gradient (both), or before each forward alone (forward: "
                         "the gradient renders the TF the forward built its table for)")
    ap.add_argument("--json", default="results-review246-split.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    r = measure(args.points, args.res, args.repeats, args.table_build)
    with open("/proc/loadavg") as f:
        load += " -> " + " ".join(f.read().split()[:3])
    r["load"] = load
    fm, gm, o = r["forward"], r["gradient"], r["over_forward"]
    edited = {"both": ", TF edited before each call", "forward": ", TF edited before each forward"}
    print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']}{edited.get(args.table_build, '')} "
          f"(load {load}): forward {fm['wall'] * 1e3:.1f} ms (march {fm['march'] * 1e3:.1f}, build "
          f"{fm['build'] * 1e3:.1f}, kernels {fm['kernels'] * 1e3:.1f}, main CPU {fm['cpu'] * 1e3:.1f}); gradient "
          f"{gm['wall'] * 1e3:.1f} ms = {r['ratio']:.2f}x (main CPU {gm['cpu'] * 1e3:.1f} ms; ratios "
          + ", ".join(f"{x:.2f}" for x in r["ratio_all"]) + ")")
    print("  gradient's parts, ms (over the forward): " + ", ".join(
        f"{p} {gm[p] * 1e3:.1f} ({o[p]:.2f})" for p in ("build",) + PARTS))
    save_rows(args.json, args, [r])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
