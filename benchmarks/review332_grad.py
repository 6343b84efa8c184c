"""The physical-mode data gradient without any value read on the lanes whose ray ran to its end (review332).

:data:`rcq.march.adjoint.FREE_LANES_NO_GATHER`: on a grid with no negative voxel, physical absorption's replay by
cells reads no value on the lanes whose primal ray was not terminated early (the value enters there only through
[v >= 0] = 1 and an early termination that did not happen), beside review330's all-zero blocks
(:data:`~rcq.march.adjoint.ZERO_BLOCKS_NO_GATHER`). Per case, in one process: the forward render, the gradient with
both (``both``), with review330's blocks alone (``blocks``) and with neither (``off``), alternated ``--repeats`` times
after two warm-ups of each; medians, their ratios to the forward render (issue 17 goal 3: at most 3), the median of
each round's own ratio to ``blocks`` and ``off``, the process's CPU time, the replay's kernel (the gradient's longest,
Dr.Jit's kernel history) and the share of lanes free.

Cases as review305_grad.py's: the bundled absorb scene; the MNI scan and the demo with ``tf=none``; the MNI scan as
bundled (TF mode: untouched, its ratios are the noise's).

    python benchmarks/review332_grad.py [--res 256] [--repeats 5] [--only TEXT] [--json results-review332.json]
"""

from __future__ import annotations

import argparse
import statistics

from common import add_variant, alternated, data_gradients, save_rows
from review305_grad import cases

ARMS = {"both": (True, True), "blocks": (True, False), "off": (False, False)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-review332.json")
    ap.add_argument("--only", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr

    import rcq
    import rcq.march.adjoint as adjoint

    rcq.set_variant(args.variant)

    shares = []
    real_free = adjoint.Replay._free_lanes

    def counted(self, padded, compositor):
        out = real_free(self, padded, compositor)
        if out is not None:
            shares.append(dr.count(out)[0] / dr.width(out))
        return out

    adjoint.Replay._free_lanes = counted
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    rows = []
    for name, forward, grad in data_gradients(cases(args.res), args.only):
        longest = {n: [] for n in ARMS}

        def run(arm, grad=grad, longest=longest):
            adjoint.ZERO_BLOCKS_NO_GATHER, adjoint.FREE_LANES_NO_GATHER = ARMS[arm]
            dr.kernel_history()
            grad()
            ks = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
            top = max(ks, key=lambda k: k.get("execution_time", 0.0))
            longest[arm].append((top.get("execution_time", 0.0) / 1000.0, top.get("operation_count")))

        fns = [("forward", forward)] + [(n, lambda n=n: run(n)) for n in ARMS]
        def cleared(longest=longest):
            for v in longest.values():
                v.clear()

        times, cpu = alternated(fns, args.repeats, after_warm=cleared)
        adjoint.ZERO_BLOCKS_NO_GATHER, adjoint.FREE_LANES_NO_GATHER = True, True
        med = {n: statistics.median(t) for n, t in times.items()}
        mcpu = {n: statistics.median(t) for n, t in cpu.items()}

        def paired(a, b, t=times):
            return statistics.median(x / y for x, y in zip(t[a], t[b], strict=True))

        replay = {n: (statistics.median(t for t, _ in longest[n]), longest[n][0][1]) for n in ARMS}
        with open("/proc/loadavg") as f:
            load = f.read().split()[:3]
        r = {"case": name, **{f"{n}_s": v for n, v in med.items()},
             **{f"ratio_{n}": med[n] / med["forward"] for n in ARMS},
             "paired_both_over_blocks": paired("both", "blocks"), "paired_both_over_off": paired("both", "off"),
             "cpu_s": mcpu, "cpu_both_over_blocks": mcpu["both"] / mcpu["blocks"],
             "cpu_both_over_off": mcpu["both"] / mcpu["off"],
             "replay_kernel": replay, "free_share": shares[-1] if shares else None, "all": times, "load": load}
        rows.append(r)
        print(f"{name:22s} forward {med['forward']:.3f} s; gradient both {med['both']:.3f} s ({r['ratio_both']:.2f}x), "
              f"blocks {med['blocks']:.3f} s ({r['ratio_blocks']:.2f}x), "
              f"off {med['off']:.3f} s ({r['ratio_off']:.2f}x); "
              f"paired both/blocks {r['paired_both_over_blocks']:.3f}, both/off {r['paired_both_over_off']:.3f}; CPU "
              f"both/blocks {r['cpu_both_over_blocks']:.3f}, both/off {r['cpu_both_over_off']:.3f}; replay kernel "
              + ", ".join(f"{n} {t:.3f} s ({o} ops)" for n, (t, o) in replay.items())
              + f"; free lanes {r['free_share']}; load {load}", flush=True)
        shares.clear()
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
