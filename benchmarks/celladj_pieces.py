"""Pieces of the reverse-mode replay by cells, alternated in one process (issue 17, celladj).

    python benchmarks/celladj_pieces.py [res] [absorb|data] [variants,...] [rounds] [json]

Variants (monkeypatched, timing only; the gradients of most are wrong on purpose):
``scalar`` (the replay by cells, eight scalar scatter-adds per flush), ``packed`` (one packet per
flush, rcq.march.adjoint.Replay.by_cells), ``noflush`` (no scatter at all), ``persample`` (8 scatters each
sample, no accumulation in registers), ``nograd`` (the replay's loop, lookup.cell included, no
gradient work), ``ad`` (VolumeRenderer.by_cells = False: Dr.Jit's AD in the loop), ``count``
(counts flushes and samples)."""
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import rcq.renderer as R  # noqa: E402
import rcq.scenes  # noqa: E402
from rcq.analysis import fit  # noqa: E402
from rcq.io.scene import load_scene  # noqa: E402
from rcq.march import adjoint as A  # noqa: E402
from rcq.volume.lookup import corner_weights  # noqa: E402

res = int(sys.argv[1]) if len(sys.argv) > 1 else 256
case = sys.argv[2] if len(sys.argv) > 2 else "absorb"
ROUNDS = int(sys.argv[4]) if len(sys.argv) > 4 else 7
variants = (sys.argv[3] if len(sys.argv) > 3 else "scalar,packed,noflush,persample,nograd,ad").split(",")
if case == "absorb":
    scene = load_scene(rcq.scenes.path("absorb.xml"), res=str(res))
else:
    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none")
params = mi.traverse(scene)
keys = [fit.find_key(params, "sigma_t.data")]
target = mi.TensorXf(np.zeros(np.array(mi.render(scene)).shape, np.float32))
for k in keys:
    dr.enable_grad(params[k])
params.update()

orig_stepper = A.Replay.stepper
COUNT = {}


def patched(mode):
    def stepper(self, comp):
        if self.cells is None:
            return orig_stepper(self, comp)
        inner, flush = comp.comp, self._flush
        dT, T_N = self.dT, self.T

        def step_cells(state, tau, color, cell):
            base, w, dtau_dv = cell
            new = inner.step(state.inner, tau, None)
            gv = (-dT * T_N) * dtau_dv
            same = base == state.base
            if mode == "noflush":
                g = tuple(dr.select(same, gk, 0.0) + gv * wk for gk, wk in zip(state.g, corner_weights(w), strict=True))
            elif mode == "persample":
                flush(base, tuple(gv * wk for wk in corner_weights(w)), mi.Bool(True))
                g = state.g
            elif mode == "nograd":
                g = (state.g[0] + dr.detach(tau),) + state.g[1:]
            elif mode == "count":
                dr.scatter_reduce(dr.ReduceOp.Add, COUNT["c"], 1.0, mi.UInt32(0), ~same & (state.base != A.NO_CELL))
                dr.scatter_reduce(dr.ReduceOp.Add, COUNT["c"], 1.0, mi.UInt32(1), mi.Bool(True))
                g = state.g
            if mode not in ("noflush", "persample", "nograd", "count"):
                raise ValueError(mode)
            if mode in ("noflush",):
                pass
            return A.CellState(new, base, g)
        return step_cells
    return stepper


def forward():
    with dr.suspend_grad():
        img = mi.render(scene, seed=1)
        dr.eval(img)
    dr.sync_thread()


def gradient():
    img = mi.render(scene, params, seed=1)
    dr.eval(img)
    dr.sync_thread()
    loss = dr.mean(dr.square(img - target), axis=None)
    t0 = time.perf_counter()
    dr.backward(loss)
    dr.eval([dr.grad(params[k]) for k in keys])
    dr.sync_thread()
    t1 = time.perf_counter()
    for k in keys:
        dr.set_grad(params[k], 0)
    return t1 - t0


orig_attached = R.DataLookup.attached.__func__


def attached_detached(cls, *a, **kw):
    """``noad``: the attached lookup cut from the graph (the replay's AD scatters vanish; timing only)."""
    out = orig_attached(cls, *a, **kw)
    out.array = dr.detach(out.array)
    return out


def setup(v):
    """``scalar``: the replay by cells with eight scalar scatters per flush; ``packed``: one packet;
    ``old``: scalar flush and the padding's adjoint through Dr.Jit's AD (main before this branch);
    ``new``: the defaults (the packet where it pays, the padding's adjoint through AD); ``fold``: the
    defaults with the explicit fold (VolumeRenderer.explicit_fold); ``gradprimal``: the defaults with the
    primal by the gradient plan (VolumeRenderer.forward_primal off); ``noad``: the defaults with the
    attached lookup cut from the AD graph (no scatter at all; TF mode: the replay's cost without them);
    ``carry``: the scalar flush carrying the shared corners over (Replay.share_corners);
    ``tfcells``: TF mode by cells (VolumeRenderer.tf_by_cells),
    ``tfcarry``: with the carry too."""
    R.VolumeRenderer.by_cells = v != "ad"
    R.VolumeRenderer.packed_cells = {"packed": True, "scalar": False, "carry": False, "old": False}.get(v)
    R.VolumeRenderer.explicit_fold = v == "fold"
    R.VolumeRenderer.forward_primal = v not in ("old", "gradprimal")
    A.Replay.share_corners = v in ("carry", "tfcarry")
    R.VolumeRenderer.tf_by_cells = v in ("tfcells", "tfcarry")
    R.DataLookup.attached = classmethod(attached_detached if v == "noad" else orig_attached)
    plain = ("scalar", "ad", "packed", "old", "new", "fold", "gradprimal", "noad", "carry", "tfcells", "tfcarry")
    A.Replay.stepper = orig_stepper if v in plain else patched(v)


if "count" in variants:
    COUNT["c"] = dr.zeros(mi.Float, 2)
    setup("count")
    gradient()
    c = np.array(COUNT["c"])
    print(f"flushes {c[0]:.0f}, samples {c[1]:.0f}: {c[0] / c[1]:.3f} flushes per sample")
    variants = [v for v in variants if v != "count"]

T = {v: [] for v in variants}
F = []
for v in variants:
    setup(v)
    gradient()
for _ in range(ROUNDS):
    t0 = time.perf_counter()
    forward()
    F.append(time.perf_counter() - t0)
    for v in variants:
        setup(v)
        T[v].append(gradient())
f = statistics.median(F)
print(case, res, f"forward {f * 1e3:.1f} ms (min {min(F) * 1e3:.1f})")
for v in variants:
    m = statistics.median(T[v])
    print(f"  {v:10s} backward {m * 1e3:6.1f} ms  ({m / f:.2f} x forward; min {min(T[v]) * 1e3:.1f} ms, "
          f"{min(T[v]) / min(F):.2f} x the fastest forward)")
if len(sys.argv) > 5:
    import json

    sys.path.insert(0, __import__("os").path.dirname(__file__))
    from common import git_rev, machine

    with open(sys.argv[5], "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
                   "commit": git_rev(), "argv": sys.argv[1:], "load_average": __import__("os").getloadavg(),
                   "forward_s": F, "backward_s": T}, fh, indent=1)
