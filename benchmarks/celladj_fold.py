"""The padding's adjoint on the MNI grid's size (197 x 233 x 189): Dr.Jit's adjoint of the attached lookup's
padding gather against rcq.volume.lookup.fold_padding, alternated (issue 17, celladj).

    python benchmarks/celladj_fold.py
"""
import statistics
import time

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

from rcq.volume.lookup import PAD, DataLookup, fold_padding  # noqa: E402

X, Y, Z = 197, 233, 189
n = (X + 2 * PAD) * (Y + 2 * PAD) * (Z + 2 * PAD)
t = mi.Float(np.random.default_rng(1).random(X * Y * Z).astype(np.float32))
w = mi.Float(np.random.default_rng(2).random(n).astype(np.float32))
dr.make_opaque(t, w)


def through_ad():
    tt = mi.Float(t)
    dr.enable_grad(tt)
    dr.backward_from(dr.sum(DataLookup.attached(tt, (X, Y, Z)).array * w))
    dr.eval(dr.grad(tt))
    dr.sync_thread()


def folded():
    tt = mi.Float(t)
    dr.enable_grad(tt)
    dr.backward_from(tt * fold_padding(w, (X, Y, Z)))
    dr.eval(dr.grad(tt))
    dr.sync_thread()


fns = {"gather adjoint (AD)": through_ad, "fold_padding": folded}
T = {k: [] for k in fns}
for f in fns.values():
    f()
for _ in range(7):
    for k, f in fns.items():
        t0 = time.perf_counter()
        f()
        T[k].append(time.perf_counter() - t0)
for k, v in T.items():
    print(f"{k:20s} {statistics.median(v) * 1e3:.1f} ms (min {min(v) * 1e3:.1f})")
