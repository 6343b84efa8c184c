"""review284: the single-scattering replay's shadow flush, less work an entry (issue 17, goal 3), gradient / forward.

review245_grad.py's blob (``grad_albedo_cost.py``, 24^3, constant albedo 0.6, 64^2 at 4 spp): ``sun`` (sigma_t.data
under its sun), ``const`` (its constant albedo + sigma_t.data), ``sky`` (sigma_t.data under a constant sky,
``env_samples`` 1, no sun). A gradient is ``common.gradient_timers``' (``mi.render(scene, params)`` +
``dr.backward``) against a forward render in the same process. Modes, each a setting of ``rcq.march.adjoint``'s
switches, alternated round by round after a warm-up (medians of ``--repeats``): ``off`` (``SHADOW_KEPT_MASKED`` and
``SHADOW_FOLDED_TERMS`` off: the code before), ``masked`` (as shipped), ``folded``, ``on`` (both), ``on2`` and
``off2`` (``on``'s and ``off``'s again: the A/A spread), ``none`` (no shadow scatter at all: the flush's whole cost,
wrong gradients). Prints the gradient's wall time and CPU time over the forward's (and the wall time's paired ratio
to ``off``'s), the replay's kernel (the gradient's largest, Dr.Jit's kernel history) and its paired ratio to
``off``'s, and the largest difference of each mode's gradient from ``off``'s.

``pad2``: the flush loop run to twice each lane's entries, the second half writing nothing (its weight 0; entries
read at ``i mod K``: a uniform index): the same shares with half the lanes of every packet iteration idle, what
idle lane-iterations cost (the sky's flush runs 0.41 of its lanes writing, the sun's 0.87: ``--count``).

``--profile``: every kernel over 0.3 ms of a forward render and of a gradient (ms / operations), three rounds.
``--dump DIR``: each mode's replay kernel's LLVM IR (Dr.Jit's kernel history) as ``DIR/CASE_MODE.ll``, counted by
``review274_ir.py --label rcq_shadow_kept`` (the flush loop) or ``--label rcq_shadow_march`` (the walk).
``--count M``: the flush loop's share of writing lanes (its packets of 16 run their lanes' most entries), and what it
would be were 2, 4, ... M consecutive flushes of a lane (its camera samples in turn) run as one loop (a queue).

    PYTHONPATH=<checkout> python benchmarks/review284_grad.py [--cases sun,sky] [--modes off,on,...] [--repeats 7]
    PYTHONPATH=<checkout> python benchmarks/review284_grad.py --profile | --count 4 | --dump DIR
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import drjit as dr
import mitsuba as mi
from common import add_variant

SETTINGS = {"off": (False, False), "masked": (True, False), "folded": (False, True), "on": (True, True),
            "on2": (True, True), "off2": (False, False), "none": (True, True), "pad2": (True, True)}
_NONE = [False]
_PAD = [False]
_STATS = {}


def _load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="sun,const,sky")
    ap.add_argument("--modes", default="off,on,masked,folded,on2")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--count", type=int, default=0)
    ap.add_argument("--dump", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    import numpy as np

    mi.set_variant(args.variant)
    from common import gradient_timers
    from grad_albedo_cost import scene as make_scene

    import rcq  # noqa: F401 (registers raycast)
    from rcq.march import adjoint

    warnings.simplefilter("ignore")
    orig_write, orig_flush = adjoint.ShadowShares.write, adjoint.flush_kept

    def write(self, *a, **k):  # (``none``: no scatter, the flush loop then dead code)
        return None if _NONE[0] else orig_write(self, *a, **k)

    adjoint.ShadowShares.write = write
    orig_one = adjoint._flush_one

    @dr.syntax
    def padded(kept, weight, active):
        """``adjoint._flush_one`` (the masked entries) over 2 n iterations, the last n writing nothing."""
        frame = kept.frame
        n = kept.count
        i = mi.UInt32(0)
        go = mi.Bool(active) & (n > 0)
        while dr.hint(go, label="rcq_shadow_kept"):
            k = i & (frame.size - 1)
            c = kept.entries[0].read(k)
            frame.shares.write(c[3], kept.entries[2].read(k), (c[0], c[1], c[2]), dr.select(i < n, weight, 0.0),
                               frame.scale, c[3])
            i += 1
            go &= i < 2 * n

    def flush_one(kept, weight, active):
        return (padded if _PAD[0] and kept.frame.masked else orig_one)(kept, weight, active)

    adjoint._flush_one = flush_one

    def counting_flush(kept, weight):
        """flush_kept, each lane's entries at each of its flushes stored (lane-major, up to S flushes)."""
        k = kept[0] if isinstance(kept, tuple) else kept
        n = dr.width(k.count)
        S = 512
        if "c" not in _STATS:
            _STATS["c"] = dr.zeros(mi.UInt32, n * S)
            _STATS["step"] = dr.zeros(mi.UInt32, n)
        lane = dr.arange(mi.UInt32, n)
        st = dr.scatter_inc(_STATS["step"], lane)
        dr.scatter(_STATS["c"], dr.minimum(k.count, k.frame.size) + 1, lane * S + dr.minimum(st, S - 1))
        return orig_flush(kept, weight)

    def sky():
        s = make_scene(args.n, args.res, constant=True)
        return mi.load_dict({"type": "scene", "integrator": {"type": "raycast", "env_samples": 1},
                             "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}},
                             "object": s.shapes()[0], "sensor": s.sensors()[0]})

    def history(fn):
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            fn()
            ks = dr.kernel_history((dr.KernelType.JIT,))
        return [(k.get("execution_time", 0.0), k.get("operation_count", 0)) for k in ks]

    med = "object.interior_medium."
    sigma = med + "sigma_t.data"
    builders = {"sun": (lambda: make_scene(args.n, args.res, constant=True), [sigma]),
                "const": (lambda: make_scene(args.n, args.res, constant=True), [med + "albedo.value.value", sigma]),
                "sky": (sky, [sigma])}
    for name in args.cases.split(","):
        build, keys = builders[name]
        forward, gradient = gradient_timers(build(), keys)

        def grad(mode, arrays=False, gradient=gradient):
            adjoint.SHADOW_KEPT_MASKED, adjoint.SHADOW_FOLDED_TERMS = SETTINGS[mode]
            _NONE[0] = mode == "none"
            _PAD[0] = mode == "pad2"
            try:
                return gradient(arrays=arrays)
            finally:
                adjoint.SHADOW_KEPT_MASKED = adjoint.SHADOW_FOLDED_TERMS = True
                _NONE[0] = _PAD[0] = False

        if args.count:
            _STATS.clear()
            adjoint.flush_kept = counting_flush
            try:
                grad("on")
            finally:
                adjoint.flush_kept = orig_flush
            c = np.array(_STATS["c"]).astype(np.int64).reshape(-1, 512)  # (lane, flush): entries + 1, 0: none
            c = np.where(c > 0, c - 1, 0)
            lanes = (c.shape[0] // 16) * 16
            c = c[:lanes]
            out = []
            for m in [2**k for k in range(args.count.bit_length()) if 2**k <= args.count]:
                f = c.shape[1] // m * m
                q = c[:, :f].reshape(lanes, -1, m).sum(axis=2)  # (m consecutive flushes of a lane as one)
                runs = 16 * q.reshape(lanes // 16, 16, -1).max(axis=1).sum()
                out.append(f"{m} flush{'es' if m > 1 else ''} as one: {q.sum() / max(runs, 1):.3f}")
            print(f"{name}: flushes a lane {np.array(_STATS['step']).mean():.1f}; entries {int(c.sum())}; the share "
                  f"of writing lanes, " + ", ".join(out), flush=True)
            continue
        if args.dump:
            import os

            os.makedirs(args.dump, exist_ok=True)
            for m in args.modes.split(","):
                grad(m)
                dr.kernel_history()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                    grad(m)
                    ks = dr.kernel_history((dr.KernelType.JIT,))
                ir = max(ks, key=lambda k: k.get("execution_time", 0.0)).get("ir")
                with open(f"{args.dump}/{name}_{m}.ll", "w") as f:
                    f.write(ir.getvalue() if hasattr(ir, "getvalue") else ir)
            continue
        if args.profile:
            grad("on")
            for r in range(3):
                for label, fn in (("forward", forward), ("gradient", lambda: grad("on")),
                                  ("gradient, off", lambda: grad("off")), ("gradient, none", lambda: grad("none"))):
                    ks = history(fn)
                    print(f"{name} round {r} {label} (load {_load()}): {len(ks)} kernels, "
                          f"{sum(t for t, _ in ks):.1f} ms; over 0.3 ms: "
                          + ", ".join(f"{t:.1f} ms/{o} ops" for t, o in ks if t > 0.3), flush=True)
            continue
        modes = args.modes.split(",")
        ref = grad("off", arrays=True)
        scale = max(float(np.max(np.abs(a))) for a in ref)
        diffs = {}
        for m in modes:  # (a warm-up of each, its gradient against off's)
            g = grad(m, arrays=True)
            diffs[m] = max(float(np.max(np.abs(a - b))) for a, b in zip(g, ref, strict=True))
        forward()
        wall = {m: [] for m in ["forward", *modes]}
        cpu = {m: [] for m in ["forward", *modes]}
        kern = {m: [] for m in modes}
        before = _load()
        for _ in range(args.repeats):
            for m in ["forward", *modes]:
                t0, c0 = time.perf_counter(), time.process_time()
                forward() if m == "forward" else grad(m)
                wall[m].append(time.perf_counter() - t0)
                cpu[m].append(time.process_time() - c0)
            for m in modes:
                kern[m].append(max(t for t, _ in history(lambda m=m: grad(m))))
        f, fc = statistics.median(wall["forward"]), statistics.median(cpu["forward"])
        print(f"{name} {keys}: load {before} -> {_load()}; forward {1e3 * f:.0f} ms; max |g| {scale:.3g}", flush=True)
        for m in modes:
            paired = (statistics.median(b / a for a, b in zip(kern["off"], kern[m], strict=True))
                      if "off" in kern else float("nan"))
            rel = (statistics.median(b / a for a, b in zip(wall["off"], wall[m], strict=True))
                   if "off" in wall else float("nan"))
            print(f"  {m:7s} gradient / forward {statistics.median(wall[m]) / f:.2f} (paired / off {rel:.3f}), CPU "
                  f"{statistics.median(cpu[m]) / fc:.2f}; replay kernel {statistics.median(kern[m]):.0f} ms (paired / "
                  f"off {paired:.3f}); max |g - g_off| {diffs[m]:.3g}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
