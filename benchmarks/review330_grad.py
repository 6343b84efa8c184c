"""The physical-mode data gradient without the eight gathers of a sample in an all-zero block (review330).

:data:`rcq.march.adjoint.ZERO_BLOCKS_NO_GATHER`: physical absorption's replay by cells takes v = 0 without its cell's
eight gathers where every voxel any cell of the sample's block of 8^3 cells reads is exactly 0 (one flag a block,
:func:`rcq.march.adjoint.zero_cell_blocks`). Per case, in one process: the forward render, the gradient with the switch
on (the gathers in a branch, :data:`~rcq.march.adjoint.ZERO_BLOCKS_BRANCH`), on with the gathers masked (``masked``) and
off (the code before), alternated ``--repeats`` times after two warm-ups of each; medians, their ratios to the forward
render (issue 17 goal 3: at most 3) and to ``off``, and the median of each round's own ratio; from Dr.Jit's kernel
history the replay's kernel (the gradient's longest) per variant; the process's CPU time (both threads: less moved by
the machine's other jobs than the wall time), the flags' host time (:func:`~rcq.march.adjoint.zero_cell_blocks`, in the
gradient's wall time) and the share of blocks flagged.

Cases as review305_grad.py's: the bundled absorb scene; the MNI scan and the demo with ``tf=none``; the MNI scan as
bundled (TF mode: the switch touches none of its code, on/off is the noise's).

    python benchmarks/review330_grad.py [--res 256] [--repeats 5] [--only TEXT] [--json results-review330.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, alternated, data_gradients, save_rows
from review305_grad import cases


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-review330.json")
    ap.add_argument("--only", default=None)
    ap.add_argument("--min-share", type=float, default=None,
                    help="ZERO_BLOCKS_MIN_SHARE (-1: the flags' path even where no block is flagged, its overhead)")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import numpy as np

    import rcq
    import rcq.march.adjoint as adjoint

    rcq.set_variant(args.variant)

    if args.min_share is not None:
        adjoint.ZERO_BLOCKS_MIN_SHARE = args.min_share

    flags_time, flagged = [], []
    real_flags = adjoint.zero_cell_blocks

    def timed_flags(*a, **k):
        t0 = time.perf_counter()
        out = real_flags(*a, **k)
        flags_time.append(time.perf_counter() - t0)
        flagged.append(float(np.mean(out)))
        return out

    adjoint.zero_cell_blocks = timed_flags
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    rows = []
    for name, forward, grad in data_gradients(cases(args.res), args.only):
        longest = {}

        def run(on, branch=True, grad=grad, longest=longest):
            adjoint.ZERO_BLOCKS_NO_GATHER, adjoint.ZERO_BLOCKS_BRANCH = on, branch
            dr.kernel_history()
            grad()
            ks = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
            top = max(ks, key=lambda k: k.get("execution_time", 0.0))
            longest.setdefault((on, branch), []).append((top.get("execution_time", 0.0) / 1000.0,
                                                        top.get("operation_count")))

        fns = (("forward", forward), ("on", lambda: run(True)), ("masked", lambda: run(True, False)),
               ("off", lambda: run(False)))
        def cleared(longest=longest):
            for v in longest.values():
                v.clear()
            flags_time.clear()

        times, cpu = alternated(fns, args.repeats, after_warm=cleared)
        adjoint.ZERO_BLOCKS_NO_GATHER, adjoint.ZERO_BLOCKS_BRANCH = True, True
        med = {n: statistics.median(t) for n, t in times.items()}
        mcpu = {n: statistics.median(t) for n, t in cpu.items()}
        # the median of each round's own ratio (on and off run one after the other: the load they saw alike)
        paired = {n: statistics.median(a / b for a, b in zip(times[n], times["off"], strict=True))
                  for n in ("on", "masked")}
        kpaired = statistics.median(a[0] / b[0] for a, b in zip(longest[(True, True)], longest[(False, True)],
                                                                  strict=True))
        replay = {n: (statistics.median(t for t, _ in longest[k]), longest[k][0][1])
                  for n, k in (("on", (True, True)), ("masked", (True, False)), ("off", (False, True)))}
        with open("/proc/loadavg") as f:
            load = f.read().split()[:3]
        r = {"case": name, **{f"{n}_s": v for n, v in med.items()},
             **{f"ratio_{n}": med[n] / med["forward"] for n in ("on", "masked", "off")},
             "on_over_off": med["on"] / med["off"], "masked_over_off": med["masked"] / med["off"], "all": times,
             "paired_on_over_off": paired["on"], "paired_masked_over_off": paired["masked"],
             "paired_replay_on_over_off": kpaired, "cpu_s": mcpu, "cpu_on_over_off": mcpu["on"] / mcpu["off"],
             "cpu_masked_over_off": mcpu["masked"] / mcpu["off"],
             "cpu_on_over_forward": mcpu["on"] / mcpu["forward"],
             "cpu_off_over_forward": mcpu["off"] / mcpu["forward"],
             "replay_kernel": replay, "flags_s": statistics.median(flags_time) if flags_time else None,
             "flagged": flagged[-1] if flags_time else None, "load": load}
        rows.append(r)
        fl = (f"flags {r['flags_s'] * 1e3:.0f} ms, {r['flagged']:.3f} of the blocks" if flags_time
              else "no flags (not physical)")
        print(f"{name:22s} forward {med['forward']:.3f} s; gradient on {med['on']:.3f} s ({r['ratio_on']:.2f}x), "
              f"masked {med['masked']:.3f} s ({r['ratio_masked']:.2f}x), off {med['off']:.3f} s "
              f"({r['ratio_off']:.2f}x); on/off {r['on_over_off']:.3f}, masked/off {r['masked_over_off']:.3f}; "
              f"CPU time forward {mcpu['forward']:.3f} on {mcpu['on']:.3f} masked {mcpu['masked']:.3f} "
              f"off {mcpu['off']:.3f} s, "
              f"on/off {r['cpu_on_over_off']:.3f}, masked/off {r['cpu_masked_over_off']:.3f}; paired rounds' median "
              f"on/off {paired['on']:.3f}, masked/off {paired['masked']:.3f}, replay kernel on/off {kpaired:.3f}; "
              f"longest kernel on {replay['on'][0]:.3f} s ({replay['on'][1]} ops), masked {replay['masked'][0]:.3f} s "
              f"({replay['masked'][1]}), off {replay['off'][0]:.3f} s ({replay['off'][1]}); {fl}; load {load}",
              flush=True)
        flagged.clear()
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
