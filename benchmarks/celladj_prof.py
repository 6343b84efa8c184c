"""The lead's profile of a gradient (forward, mi.render(params), backward and its primal and replay), kept
as it was given (issue 17, celladj): ``python benchmarks/celladj_prof.py 256 data|absorb|tf|tfphong``.
``RMODE=Local|Expand``: the scatters' ReduceMode; ``CELLADJ_OLD=1``: the gradient as main had it."""
# ruff: noqa: E402
import os
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())

_m = os.environ.get("RMODE")
if _m:
    from rcq.march.adjoint import Replay
    from rcq.volume.lookup import DataLookup

    if _m == "Expand":
        dr.set_expand_threshold(1 << 30)
    DataLookup.reduce_mode = getattr(dr.ReduceMode, _m)
    Replay.reduce_mode = getattr(dr.ReduceMode, _m)
import rcq.renderer as R
import rcq.scenes
from rcq.analysis import fit
from rcq.io.scene import load_scene

if os.environ.get("CELLADJ_OLD"):  # main's gradient before the celladj branch: scalar flush, AD padding adjoint
    R.VolumeRenderer.packed_cells, R.VolumeRenderer.explicit_fold = False, False
res = int(sys.argv[1]) if len(sys.argv) > 1 else 256
case = sys.argv[2] if len(sys.argv) > 2 else "tf"
if case == "absorb":
    scene = load_scene(rcq.scenes.path("absorb.xml"), res=str(res))
else:
    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading=("phong" if case == "tfphong" else "none"))
params = mi.traverse(scene)
keys = fit.tf_keys(scene) if case.startswith("tf") else [fit.find_key(params, "sigma_t.data")]
target = mi.TensorXf(np.zeros(np.array(mi.render(scene)).shape, np.float32))
for k in keys:
    dr.enable_grad(params[k])
params.update()
ren = scene.integrator().renderer

T = {}
orig_trace = R.VolumeRenderer.trace


def trace(self, *a, **kw):
    dr.eval()
    dr.sync_thread()
    t0 = time.perf_counter()
    out = orig_trace(self, *a, **kw)
    dr.eval([x for x in out if x is not None and not isinstance(x, (int, float))], kw.get("keep"))
    dr.sync_thread()
    name = "replay" if kw.get("replay") is not None else ("primal" if "keep" in kw else "trace")
    T.setdefault(name, []).append(time.perf_counter() - t0)
    return out


R.VolumeRenderer.trace = trace


def forward():
    with dr.suspend_grad():
        img = mi.render(scene, seed=1)
        dr.eval(img)
    dr.sync_thread()


def gradient():
    t0 = time.perf_counter()
    img = mi.render(scene, params, seed=1)
    dr.eval(img)
    dr.sync_thread()
    t1 = time.perf_counter()
    loss = dr.mean(dr.square(img - target), axis=None)
    dr.backward(loss)
    dr.eval([dr.grad(params[k]) for k in keys])
    dr.sync_thread()
    t2 = time.perf_counter()
    T.setdefault("render(params)", []).append(t1 - t0)
    T.setdefault("backward", []).append(t2 - t1)
    for k in keys:
        dr.set_grad(params[k], 0)



Cls = type(scene.integrator())
orig_rb = Cls.render_backward
orig_bw = R.VolumeRenderer.backward


def bw(self, *a, **kw):
    dr.eval()
    dr.sync_thread()
    t0 = time.perf_counter()
    orig_bw(self, *a, **kw)
    dr.sync_thread()
    T.setdefault("renderer.backward", []).append(time.perf_counter() - t0)


R.VolumeRenderer.backward = bw


def rb(self, *a, **kw):
    dr.sync_thread()
    t0 = time.perf_counter()
    orig_rb(self, *a, **kw)
    dr.sync_thread()
    T.setdefault("render_backward", []).append(time.perf_counter() - t0)


Cls.render_backward = rb
forward()
gradient()
T.clear()
fw = []
for _ in range(7):
    t0 = time.perf_counter()
    forward()
    fw.append(time.perf_counter() - t0)
    gradient()
f = statistics.median(fw)
print(case, res, "forward %.4f" % f)
for k, v in T.items():
    m = statistics.median(v)
    print("  %-16s %.4f  (%.2f x fwd)" % (k, m, m / f))
