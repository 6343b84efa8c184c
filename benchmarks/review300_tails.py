"""review300: the tails of float32 bounds measured over many seeds, on this machine's LLVM target or another's.

    python benchmarks/review300_tails.py CHECK SEEDS [START] [--target haswell[:8]] [--threads N]

CHECK is one of the tests below (each prints, per seed, the statistic over its bound: a ratio above 1 fails the
test). ``--target`` builds Dr.Jit's kernels for another CPU (tests/conftest.py's RCQ_TEST_LLVM_TARGET, e.g. an
AVX2 machine's 8 lanes and its ``rsqrt``/``rcp``), ``--threads`` sets Dr.Jit's thread count. The tail (the
largest ratio, and the 99th percentile) is printed at the end.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _module(name):
    spec = importlib.util.spec_from_file_location(f"_r300_{name}", ROOT / "tests" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _MP:
    """A stand-in for pytest's monkeypatch: setattr, undone by undo()."""

    def __init__(self):
        self._undo = []

    def setattr(self, obj, name, value):
        self._undo.append((obj, name, getattr(obj, name)))
        setattr(obj, name, value)

    def undo(self):
        for obj, name, value in reversed(self._undo):
            setattr(obj, name, value)
        self._undo.clear()


def check_232_tf_adjoint(rng, case, method):
    """test_review232::test_tf_adjoint_with_the_switch_within_its_bound_of_the_ad: the opacities' difference over
    the largest component (away from opacities of 1), over 2^-18 (and over 2^-20, the bound before 4df1489)."""
    import numpy as np

    from rcq.volume import preintegrate as P
    from rcq.volume.preintegrate import PreintegrationTable

    t232 = _module("test_review232")
    mod = t232._review185()
    if case == "K64":
        tf, n, length = t232._tf64(rng), 48, 1.3
    else:
        K, n, length, hard, x = mod.CASES[case]
        tf = mod._tf(rng, K, hard, x)
    g, gt = mod._adjoints(rng, n)
    table = PreintegrationTable(tf, 0.0, 1.0, n, length)
    totals = (table.texture.tensor().array, None if table.depth is None else table.depth.tensor().array)
    gt = gt if table.depth is not None else None
    mp = _MP()
    mp.setattr(P, "HAND_REVERSE", False)
    before = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    mp.setattr(P, "HAND_REVERSE", True)
    after = P.tf_adjoint(tf, 0.0, 1.0, n, length, g, gt, method=method, totals=totals)
    mp.undo()
    big = max(np.abs(before[0]).max(), np.abs(before[1]).max())
    one = tf.points[:, 4] >= 1.0
    diff = np.abs(after[1] - before[1])[~one].max() / big
    at_one = np.abs(after[1] - before[1])[one].max() / big if one.any() else 0.0
    return {"diff/2^-18": diff / 2.0 ** -18, "diff/2^-20": diff / 2.0 ** -20, "at_one/2^-14": at_one / 2.0 ** -14}


def check_183_shared(rng, i):
    """test_review183::test_the_shared_build_is_as_near_the_float64_twin_as_the_reference, CASES[i]: the shared
    build's excess error over the reference's over 4e-6, the builds' distance over 1e-5, the depths' over 1e-4."""
    import numpy as np

    from rcq.march.march_ref import preintegral_ref

    t = _module("test_review183")
    case, n, length, lo, hi = t.CASES[i]
    tf = t._tf(rng, case)
    (T_r, tau_r), (T_s, tau_s) = t._builds(tf, n, length, lo, hi)
    v = lo + (hi - lo) * np.arange(n) / (n - 1)
    C, A = preintegral_ref(tf, np.repeat(v, n), np.tile(v, n), length)
    ref = np.c_[C, A]
    eps_d = 2.0 ** -24 * (abs(lo) + abs(hi)) * (n - 1) / (hi - lo)
    err_r = np.abs(T_r - ref).max(axis=1)
    err_s = np.abs(T_s - ref).max(axis=1)
    low = tau_r < 20.0
    dep = (np.abs(tau_s[low] - tau_r[low]) - 1e-12) / tau_r[low]
    return {"excess/4e-6": max(0.0, float((err_s - err_r - eps_d).max())) / 4e-6,
            "builds/1e-5": (np.abs(T_s - T_r).max() - eps_d) / 1e-5,
            "depth/1e-4": float(dep.max() if dep.size else 0.0) / (1e-4 + eps_d)}


def check_171_pieces(rng, i):
    """test_review171::test_pieces_adjoint_equals_review159s_lanes, its case i: the pieces' adjoint against the
    lanes', over TOL (1e-5) of the largest component (at least 1)."""
    import mitsuba as mi
    import numpy as np

    from rcq.volume.preintegrate import tf_adjoint

    t = _module("test_review171")
    K, n, length, hard = [(9, 24, 1.7, False), (5, 32, 0.5, True), (7, 40, 6.0, False), (6, 16, 3.0, True)][i]
    tf = t._tf(rng, K, hard)
    keep = rng.uniform(size=n * n) < 0.67
    g = (rng.normal(size=(n * n, 4)) * keep[:, None]).astype(np.float32).ravel()
    gt = (rng.normal(size=n * n) * keep).astype(np.float32)
    ref_c, ref_a = tf_adjoint(tf, 0.0, 1.0, n, length, mi.Float(g), mi.Float(gt), method="lanes")
    gc, ga = tf_adjoint(tf, 0.0, 1.0, n, length, mi.Float(g), mi.Float(gt), method="pieces")
    scale = max(1.0, np.abs(ref_c).max(), np.abs(ref_a).max())
    return {"colour/TOL": np.abs(gc - ref_c).max() / (t.TOL * scale),
            "opacity/TOL": np.abs(ga - ref_a).max() / (t.TOL * scale)}


def check_75_sequences(rng):
    """test_review75::test_error_against_float64_on_hard_sequences: each case's colour errors over 5e-7 (absolute)
    and 1e-6 (relative), its transmittance's ratio over 4; the largest over the five cases."""
    import numpy as np

    t = _module("test_review75")
    rays = 64
    cases = {
        "switch": (1 - np.exp(-1 / 16)) * (1 + rng.uniform(-0.05, 0.05, (rays, 300))),
        "moderate": rng.uniform(0.06, 0.3, (rays, 100)),
        "near-opaque": 1.0 - 10.0 ** rng.uniform(-7, -1, (rays, 50)),
        "mixed": np.where(rng.uniform(size=(rays, 400)) < 0.5, 10.0 ** rng.uniform(-9, -3, (rays, 400)),
                          rng.uniform(0.06, 0.5, (rays, 400))),
        "random": np.where(rng.uniform(size=(rays, 200)) < 0.1, 0.0, 10.0 ** rng.uniform(-12, -0.01, (rays, 200))),
    }
    cases["near-opaque"][0, 3] = 1.0
    out = {"c_abs/5e-7": 0.0, "c_rel/1e-6": 0.0, "t_ratio/4": 0.0}
    for a in cases.values():
        c_abs, c_rel, t_ratio = t._errors(a, rng.uniform(size=a.shape + (3,)))
        out = {"c_abs/5e-7": max(out["c_abs/5e-7"], c_abs / 5e-7), "c_rel/1e-6": max(out["c_rel/1e-6"], c_rel / 1e-6),
               "t_ratio/4": max(out["t_ratio/4"], t_ratio / 4.0)}
    return out


CHECKS = {
    "75": check_75_sequences,
    **{f"171-{i}": (lambda i: lambda rng: check_171_pieces(rng, i))(i) for i in range(4)},
    **{f"232-{c}-{m}": (lambda c, m: lambda rng: check_232_tf_adjoint(rng, c, m))(c, m)
       for c in [*range(6), "K64"] for m in ("shared", "reverse")},
    **{f"183-{i}": (lambda i: lambda rng: check_183_shared(rng, i))(i) for i in range(8)},
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("check", help="a prefix of: " + ", ".join(CHECKS))
    ap.add_argument("seeds", type=int)
    ap.add_argument("start", type=int, nargs="?", default=0)
    ap.add_argument("--target", default="")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("-v", action="store_true", help="print each seed's figures (to compare two targets' bits)")
    args = ap.parse_args()
    if args.target:
        os.environ["RCQ_TEST_LLVM_TARGET"] = args.target
    t = _module("conftest")  # (the variant, the O0 pipeline and the target, as the tests have them)
    print("target", t.llvm_target()[::2], "pipeline", t.llvm_pipeline(), flush=True)
    import drjit as dr
    import numpy as np

    if args.threads:
        dr.set_thread_count(args.threads)
    names = [k for k in CHECKS if k == args.check or k.startswith(args.check + "-")]
    worst = {}
    for name in names:
        for seed in range(args.start, args.start + args.seeds):
            out = CHECKS[name](np.random.default_rng(seed))
            if args.v:
                print(name, seed, " ".join(f"{k} {v!r}" for k, v in out.items()), flush=True)
            for k, v in out.items():
                worst.setdefault((name, k), []).append((v, seed))
    for (name, k), vals in worst.items():
        v = np.array([x for x, _ in vals])
        top = max(vals)
        print(f"{name:16s} {k:14s} n {len(v):5d}  p50 {np.median(v):.3f}  p99 {np.quantile(v, 0.99):.3f}  "
              f"max {top[0]:.3f} (seed {top[1]})", flush=True)


if __name__ == "__main__":
    main()
