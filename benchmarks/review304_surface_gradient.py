"""review304: the gradients of a TF scene with a floor (and a wall, a point light) in view against its forward
render, and against the same scene with surfaces="none" (the floor not drawn: the gradient before review304's
only way), and the floor's with rcq.renderer.SURFACE_LIGHT_ONCE and SURFACE_KEPT off ("lit, again": the surfaces
searched and their light drawn again in the backward pass), alternated in one process (the order turned each round,
medians): the render, reverse mode of the TF points' colours and opacities (the one pass), reverse mode of the
grid's data (the kept state's replay) and forward mode of the data, each timed with its kernels (dr.sync_thread).

    PYTHONPATH=. python benchmarks/review304_surface_gradient.py [res] [reps]
"""
import sys
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq

rcq.set_variant()

import rcq.renderer as renderer_module  # noqa: E402
from tests.test_review304 import KEYS, PTS, _scene  # noqa: E402


def main():
    res = int(sys.argv[1]) if len(sys.argv) > 1 else 64
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    warnings.simplefilter("ignore")
    scenes = {s: _scene({"tf": "linear", "tf_points": PTS, "surfaces": s}, res=res) for s in ("lit", "none")}
    scenes["again"] = _scene({"tf": "linear", "tf_points": PTS}, res=res)
    w = mi.TensorXf(np.random.default_rng(1).uniform(0, 1, (res, res, 3)).astype(np.float32))

    def render(scene):
        dr.eval(mi.render(scene, spp=1, seed=1))

    def reverse(scene, keys):
        p = mi.traverse(scene)
        for k in keys:
            dr.enable_grad(p[k])
        p.update()
        dr.backward(dr.sum(mi.render(scene, p, spp=1, seed=1) * w, axis=None))
        dr.eval([dr.grad(p[k]) for k in keys])

    def forward(scene):
        p = mi.traverse(scene)
        k = KEYS["data"]
        dr.enable_grad(p[k])
        p.update()
        dr.set_grad(p[k], dr.full(mi.TensorXf, 1.0, p[k].shape))
        img = mi.render(scene, p, spp=1, seed=1)
        dr.forward_to(img)
        dr.eval(dr.grad(img))

    tasks = {"render": render, "reverse TF": lambda s: reverse(s, [KEYS["color"], KEYS["alpha"]]),
             "reverse data": lambda s: reverse(s, [KEYS["data"]]), "forward data": forward}
    times = {(t, s): [] for t in tasks for s in scenes}
    order = ["lit", "none", "again"]
    for i in range(reps + 1):
        for t, f in tasks.items():
            for s in order[i % 3:] + order[:i % 3]:
                renderer_module.SURFACE_LIGHT_ONCE = renderer_module.SURFACE_KEPT = s != "again"
                dr.sync_thread()
                t0 = time.perf_counter()
                f(scenes[s])
                dr.sync_thread()
                if i > 0:  # (the first round compiles)
                    times[(t, s)].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"res {res}^2, spp 1, {reps} rounds, load {open('/proc/loadavg').read().split()[:3]}")
    for t in tasks:
        lit, none, again = med[(t, "lit")], med[(t, "none")], med[(t, "again")]
        print(f"  {t:13s} lit {lit * 1e3:7.1f} ms ({lit / med[('render', 'lit')]:.2f} of its render)  "
              f"none {none * 1e3:7.1f} ms ({none / med[('render', 'none')]:.2f})  lit/none {lit / none:.2f}  "
              f"lit/again {lit / again:.2f}")


if __name__ == "__main__":
    main()
