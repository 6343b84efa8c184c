"""The pre-integration table's build with and without review183's shared whole intervals, alternated in one
process, and a TF fit's step that rebuilds it (the MNI scan, ``grad_cost_preintegrated.py``'s scene).

``--points 64`` (default; 0: mni.xml's own 7): the reference build (``_build_table_linear``, review175's) and the
shared one (``_build_table_shared``) on the scene's own TF, range and length, ``--pairs`` times after a warm-up of
each, their medians and ratio, their largest difference and each one's largest error against the float64 twin
(``preintegral_ref``) on 20 000 random entries; then ``--steps`` pairs of fit steps (the opacities scaled by a new
factor each step, so the table is rebuilt; ``params.update()``, ``mi.render(scene, params)``, ``dr.backward`` of the
mean squared error, the gradients to NumPy) with ``SHARED_BUILD`` False and True alternated, and the gradients of
one TF through both builds.

    python benchmarks/build_shared_preintegrated.py [--points 64] [--res 256] [--pairs 5] [--steps 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from common import add_variant


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=3)
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import grad_cost_preintegrated as G
    import mitsuba as mi
    import numpy as np

    from rcq.analysis import fit
    from rcq.march.march_ref import preintegral_ref
    from rcq.volume import preintegrate as P

    scene = G._scene(args.res, args.points)
    table = scene.integrator().renderer.plan(scene).table
    tf, lo, hi, n, L = table.tf, table.lo, table.hi, table.n, table.length_over_h
    print(f"{len(tf.points)}-point TF, range [{lo:g}, {hi:g}], table {n}, length {L:g}")

    def build(f):
        t0 = time.perf_counter()
        out = f(tf, lo, hi, n, L, 64)
        dr.eval(out[0].array, out[1])
        dr.sync_thread()
        return time.perf_counter() - t0, out

    build(P._build_table_linear)
    build(P._build_table_shared)
    tr, ts = [], []
    for k in range(args.pairs):
        a, A = build(P._build_table_linear)
        b, B = build(P._build_table_shared)
        tr.append(a)
        ts.append(b)
        print(f"build pair {k}: reference {a:.3f} s, shared {b:.3f} s", flush=True)
    mr, ms = statistics.median(tr), statistics.median(ts)
    print(f"build median: reference {mr:.3f} s, shared {ms:.3f} s, ratio {mr / ms:.2f}")
    ta, tb = (np.array(X[0].array, np.float64).reshape(-1, 4) for X in (A, B))
    da, db = np.array(A[1]), np.array(B[1])
    rel = np.where(da < 20.0, np.abs(da - db) / np.maximum(da, 1e-30), 0.0)
    print(f"largest difference {np.abs(ta - tb).max():.2e}, depth relatively (below 20) {rel.max():.2e}")
    e = np.random.default_rng(0).choice(n * n, min(20000, n * n), replace=False)
    v = lo + (hi - lo) * np.arange(n) / (n - 1)
    C, Aa = preintegral_ref(tf, v[e // n], v[e % n], L)
    ref = np.c_[C, Aa]
    er, es = np.abs(ta[e] - ref).max(), np.abs(tb[e] - ref).max()
    print(f"against the float64 twin: reference {er:.2e}, shared {es:.2e}")

    keys = fit.tf_keys(scene)
    params = mi.traverse(scene)
    with dr.suspend_grad():
        target = mi.TensorXf(np.zeros(np.array(mi.render(scene)).shape, np.float32))
    a0 = np.array(params[keys[1]])

    def step(shared, k):
        P.SHARED_BUILD = shared
        t0 = time.perf_counter()
        params[keys[1]] = mi.Float(np.clip(a0 * (1.0 + 1e-3 * k), 0, 1).astype(np.float32))
        for key in keys:
            dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.mean(dr.square(img - target), axis=None))
        g = [np.array(dr.grad(params[key])) for key in keys]
        dr.sync_thread()
        for key in keys:
            dr.set_grad(params[key], 0)
        return time.perf_counter() - t0, g

    try:
        step(True, 0)
        step(False, -1)
        fr, fs = [], []
        for k in range(args.steps):
            a, _ = step(False, 2 * k + 1)
            b, _ = step(True, 2 * k + 2)
            fr.append(a)
            fs.append(b)
            print(f"fit step pair {k}: reference {a:.3f} s, shared {b:.3f} s", flush=True)
        mr, ms = statistics.median(fr), statistics.median(fs)
        print(f"fit step median: reference {mr:.3f} s, shared {ms:.3f} s, ratio {mr / ms:.2f}")
        _, ga = step(True, 100)
        step(False, 101)
        _, gb = step(False, 100)
        diff = max(np.abs(x - y).max() for x, y in zip(ga, gb, strict=True)) / max(np.abs(y).max() for y in gb)
        print(f"one TF through both builds: gradients' largest difference / largest {diff:.2e}")
    finally:
        P.SHARED_BUILD = True
    return 0


if __name__ == "__main__":
    sys.exit(main())
