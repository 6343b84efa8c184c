"""review186: the table builds before and after their piece loops shared one body, alternated in one process.

The code before is ``rcq/volume/preintegrate.py`` at ``--before`` (a git revision of this checkout, default 5957127:
review183's two copies of the loop body), loaded as its own module next to the current one. On the MNI scan's TF
(``grad_cost_preintegrated.py``'s scene, the TF resampled at 64 points, table 1024, and mni.xml's own 7 points,
table 256): ``_build_table_shared`` (the forward table) and ``_build_table_linear`` (review175's, the derivatives'
build), each before and after, ``--pairs`` rounds after a warm-up of each (``dr.eval`` and ``dr.sync_thread()`` in
the time); their medians, the ratios after / before, whether the tables are the same bits, and each build's largest
kernel's operation count and whether its kernels' hashes are the same (Dr.Jit's kernel history: the same hash, the
same kernel).

    cd benchmarks && python review186_builds.py [--pairs 3] [--points 64,0] [--before REV] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time

from common import add_variant

HERE = os.path.dirname(os.path.abspath(__file__))


def _module_at(rev: str):
    """``rcq/volume/preintegrate.py`` at git revision ``rev``, imported as a module of its own."""
    try:
        text = subprocess.run(["git", "show", f"{rev}:rcq/volume/preintegrate.py"], cwd=HERE, check=True,
                              capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"--before: cannot read rcq/volume/preintegrate.py at {rev!r} with git ({e})") from e
    path = os.path.join(tempfile.mkdtemp(), "preintegrate_before.py")
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
    spec = importlib.util.spec_from_file_location("preintegrate_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--points", default="64,0", help="comma list: 64 (resampled, table 1024), 0 (mni.xml's own)")
    ap.add_argument("--before", default="5957127")
    ap.add_argument("--res", type=int, default=64, help="the scene's image (the table alone is timed)")
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import grad_cost_preintegrated as G
    import numpy as np

    from rcq.volume import preintegrate as after

    before = _module_at(args.before)
    for points in (int(p) for p in args.points.split(",")):
        scene = G._scene(args.res, points)
        table = scene.integrator().renderer.plan(scene).table
        case = (table.tf, table.lo, table.hi, table.n, table.length_over_h, 64)
        print(f"{len(case[0].points)}-point TF, range [{case[1]:g}, {case[2]:g}], table {case[3]}, length "
              f"{case[4]:g}", flush=True)
        for name in ("_build_table_shared", "_build_table_linear"):
            _compare(dr, np, case, name, getattr(before, name), getattr(after, name), args.pairs)
    return 0


def _build(dr, np, f, case):
    """(seconds, (the largest kernel's operation count, every kernel's hash in launch order), (table, tau) as NumPy) of
    one build ``f(*case)``."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        t0 = time.perf_counter()
        out = f(*case)
        dr.eval(out[0].array, out[1])
        dr.sync_thread()
        dt = time.perf_counter() - t0
    jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    ops = (max((k["operation_count"] for k in jit), default=0), [str(k["hash"]) for k in jit])
    return dt, ops, (np.array(out[0].array, np.float32), np.array(out[1], np.float32))


def _compare(dr, np, case, name, fb, fa, pairs):
    _, ops_a, A = _build(dr, np, fa, case)
    _, ops_b, B = _build(dr, np, fb, case)
    same = all(np.array_equal(x.view(np.uint32), y.view(np.uint32)) for x, y in zip(A, B, strict=True))
    ta, tb = [], []
    for k in range(pairs):
        if k % 2 == 0:  # (the order alternates: before first on odd pairs)
            a, b = _build(dr, np, fa, case)[0], _build(dr, np, fb, case)[0]
        else:
            b, a = _build(dr, np, fb, case)[0], _build(dr, np, fa, case)[0]
        ta.append(a)
        tb.append(b)
        print(f"  {name} pair {k}: before {b:.3f} s, after {a:.3f} s", flush=True)
    ma, mb = statistics.median(ta), statistics.median(tb)
    print(f"{name}: before {mb:.3f} s, after {ma:.3f} s (median of {pairs}), after / before {ma / mb:.3f}; same "
          f"bits: {same}; largest kernel's ops before {ops_b[0]}, after {ops_a[0]}, the same kernels "
          f"(hashes, {len(ops_a[1])} and {len(ops_b[1])}): {ops_a[1] == ops_b[1]}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
