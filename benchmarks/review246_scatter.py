"""review246: the replay's scatter-adds into the 64-point TF's table adjoint, bounded (issue 17, goal 3).

The MNI scan (``grad_cost_preintegrated._scene``, 256^2, the TF at ``--points``), the TF's colours and opacities
differentiated (``common.gradient_timers``). ``rcq.march.adjoint_tf.TableAdjoint.stepper`` replaced per arm, arms
alternated ``--repeats`` times (the order turning by one each repeat), each gradient with Dr.Jit's kernel history:
the replay's kernel (the second kernel over 1000 operations of one lane per ray), the clearing and sum of
``ReduceMode.Expand``'s copies (Memset and BlockReduce of at least 2^20 elements) and every kernel's time. Arms:
``real`` (the shipped stepper), ``one`` (one unweighted 4-wide scatter-add a sample, no depths: **wrong**, the bound
of any cut of the scatters), ``nodepth`` (the four corners' scatter-adds, none of the depths: **wrong**, the depths'
share), ``rare`` (the depths' adjoint scatter-added only by the samples whose depth is read from the table, by
atomics, ``ReduceMode.Auto``: no copies of it) and ``rare_x`` (the same, masked, ``Expand``).

    python benchmarks/review246_scatter.py [--points 64] [--repeats 9] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics

from common import add_variant, gradient_timers, save_rows

ARMS = ("real", "one", "nodepth", "rare", "rare_x")


def _stepper(arm, orig):
    import drjit as dr
    import mitsuba as mi

    from rcq.march.adjoint import segment_weights
    from rcq.optics.opacity import TAU_MAX
    from rcq.volume.preintegrate import _corner_indices

    if arm == "real":
        return orig

    def stepper(self, replay, comp):
        n, mode = self.table.n, self.default_mode(self.table.n)

        def step(acc, tau, color, info):
            p, inv, da, we = info
            new = comp.step(acc, tau, color)
            w_tau, w_c = segment_weights(replay, acc, new, tau, color)
            g_tau = dr.select(tau <= TAU_MAX, w_tau, 0.0)
            g_c = w_c * inv
            g_a = g_tau * da - dr.sum(g_c * color)
            idx, W = _corner_indices(p, n, n)
            live = inv > 0.0
            if arm == "one":
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(g_c.x, g_c.y, g_c.z, g_a), idx[0], live,
                                  mode=mode)
                return new
            for i_k, w_k in zip(idx, W, strict=True):
                dr.scatter_reduce(dr.ReduceOp.Add, self.grad, mi.Vector4f(g_c.x * w_k, g_c.y * w_k, g_c.z * w_k,
                                                                          g_a * w_k), i_k, live, mode=mode)
            if arm != "nodepth" and we is not None:
                read = live & (we[0] + we[1] + we[2] + we[3] != 0.0)
                for i_k, we_k in zip(idx, we, strict=True):
                    dr.scatter_reduce(dr.ReduceOp.Add, self.grad_tau, g_tau * we_k, i_k, read,
                                      mode=dr.ReduceMode.Auto if arm == "rare" else mode)
            return new

        return step

    return stepper


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--points", type=int, default=64, help="0: the scan's own 7-point TF")
    ap.add_argument("--json", default="results-review246-scatter.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    from grad_cost_preintegrated import _scene

    from rcq.analysis import fit
    from rcq.march import adjoint_tf as AT

    with open("/proc/loadavg") as f:
        load = " ".join(f.read().split()[:3])
    scene = _scene(args.res, args.points)
    _, gradient = gradient_timers(scene, fit.tf_keys(scene))
    rays = args.res * args.res
    orig = AT.TableAdjoint.stepper
    out = {a: {"replay": [], "expand": [], "kernels": []} for a in ARMS}
    try:
        for a in ARMS:
            AT.TableAdjoint.stepper = _stepper(a, orig)
            gradient()
        for r in range(args.repeats):
            for a in ARMS[r % len(ARMS):] + ARMS[:r % len(ARMS)]:
                AT.TableAdjoint.stepper = _stepper(a, orig)
                dr.sync_thread()
                dr.kernel_history_clear()
                dr.set_flag(dr.JitFlag.KernelHistory, True)
                gradient()
                h = dr.kernel_history()
                dr.set_flag(dr.JitFlag.KernelHistory, False)
                big = [k for k in h if k.get("type") == dr.KernelType.JIT and (k.get("operation_count") or 0) > 1000
                       and k.get("size") == rays]
                out[a]["replay"].append(big[1]["execution_time"] / 1e3)
                out[a]["expand"].append(sum(k["execution_time"] for k in h if k.get("type") in (
                    dr.KernelType.Memset, dr.KernelType.BlockReduce) and (k.get("size") or 0) >= 1 << 20) / 1e3)
                out[a]["kernels"].append(sum(k["execution_time"] for k in h) / 1e3)
    finally:
        AT.TableAdjoint.stepper = orig
    with open("/proc/loadavg") as f:
        load += " -> " + " ".join(f.read().split()[:3])
    med = {a: {k: statistics.median(v) for k, v in d.items()} for a, d in out.items()}
    print(f"mni preintegrated, {args.points or 7}-point TF (load {load}), medians of {args.repeats}:")
    for a in ARMS:
        m = med[a]
        print(f"  {a:8s} replay kernel {m['replay'] * 1e3:6.1f} ms ({m['replay'] / med['real']['replay']:.3f}), "
              f"Expand's copies cleared and summed {m['expand'] * 1e3:5.1f} ms, all kernels {m['kernels'] * 1e3:6.1f} "
              f"ms ({m['kernels'] / med['real']['kernels']:.3f})")
    save_rows(args.json, args, [{"points": args.points or 7, "load": load, "median_s": med, "all_s": out}])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
