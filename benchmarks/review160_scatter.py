"""review160: what one packet scatter-add of 8 floats (``ReduceMode.Expand``) costs against 8 scalar scatter-adds.

M lanes (4 M, a sample each), each adding 8 values: as one packet into an array of 8 floats per cell of T cells
(``Expand``: a copy per thread, then reduced; Dr.Jit writes packets only there on the CPU), and as 8 scalar
scatter-adds (``Local``, what AD's gather adjoints take into a target above a million entries: into a 9 M-entry
target at the trilinear stencil's offsets; and ``Expand`` / ``Local`` into the same 8 T layout as the packet). Index
patterns: ``coh`` (a packet's lanes on neighbouring cells, packets spread over the target: rays' samples) and ``rnd``
(every lane anywhere). Each case evaluated and waited for, alternated ``repeats`` times after a warm-up; medians.

    python benchmarks/review160_scatter.py [T] [repeats] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import statistics
import sys
import time

from common import variant_from_argv


def main() -> int:
    variant = variant_from_argv()
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(variant)
    M = 4_000_000
    T = int(sys.argv[1]) if len(sys.argv) > 1 else 800_000
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 7
    F, U = mi.Float, mi.UInt32
    i = dr.arange(U, M)
    vals = [F(dr.arange(F, M) * 1e-7 + k) for k in range(8)]
    dr.eval(vals)
    offs = [0, 1, 300, 301, 90000, 90001, 90300, 90301]
    packet_t = sys.modules[type(vals[0]).__module__].ArrayXf

    def index(kind):
        if kind == "coh":
            return ((i // 64) * 2654435761) % U(T - 128) + (i % 64) // 2
        return (i * 2654435761) % U(T)

    def packet(kind):
        target = dr.zeros(F, 8 * T)
        dr.scatter_reduce(dr.ReduceOp.Add, target, packet_t(*vals), index(kind), mode=dr.ReduceMode.Expand)
        dr.eval(target)

    def scalar(kind, mode, n):
        target = dr.zeros(F, n)
        idx = index(kind)
        for k in range(8):
            dr.scatter_reduce(dr.ReduceOp.Add, target, vals[k], (idx + offs[k]) % U(n), mode=mode)
        dr.eval(target)

    def scalar8(kind, mode):
        target = dr.zeros(F, 8 * T)
        idx = index(kind)
        for k in range(8):
            dr.scatter_reduce(dr.ReduceOp.Add, target, vals[k], idx * 8 + k, mode=mode)
        dr.eval(target)

    def adds_only():
        s = F(0)
        for k in range(8):
            s += vals[k] * 2
        dr.eval(s)

    cases = {}
    for kind in ("coh", "rnd"):
        cases[f"packet of 8, Expand, {kind}"] = lambda k=kind: packet(k)
        cases[f"8 scalar, Local, 9M, {kind}"] = lambda k=kind: scalar(k, dr.ReduceMode.Local, 9_000_000)
        cases[f"8 scalar, Expand, 8T, {kind}"] = lambda k=kind: scalar8(k, dr.ReduceMode.Expand)
        cases[f"8 scalar, Local, 8T, {kind}"] = lambda k=kind: scalar8(k, dr.ReduceMode.Local)
    cases["no scatter (8 adds)"] = adds_only
    for f in cases.values():
        f()
    times = {k: [] for k in cases}
    for _ in range(reps):
        for k, f in cases.items():
            dr.sync_thread()
            t0 = time.perf_counter()
            f()
            dr.sync_thread()
            times[k].append(time.perf_counter() - t0)
    print(f"M={M} lanes, T={T} cells, threads={dr.thread_count()}")
    for k, v in times.items():
        print(f"{k:30s} {1e3 * statistics.median(v):8.1f} ms  {1e9 * statistics.median(v) / M:6.2f} ns/lane")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
