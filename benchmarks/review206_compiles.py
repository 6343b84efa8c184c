"""review206: the kernels an optimisation loop compiles at each iteration, and its seconds per iteration.

Issue 17 asks that ``params.update()`` reuse the compiled kernels, and its fits run 200 iterations. Each case
runs a user's loop of ``--iterations`` iterations (default 10): ``opt = mi.ad.Adam(lr)`` over the case's keys of
``mi.traverse(scene)``, then at iteration i ``img = mi.render(scene, params, spp=1, seed=i)``, the mean squared
error to a target (rendered once before, from other values), ``dr.backward``, ``opt.step()``, the values clipped
to their range, ``params.update(opt)``. Per iteration: the JIT kernels launched whose hash no earlier iteration
launched (Dr.Jit's kernel history: compiled, or loaded from the disk cache, either way a new kernel: its codegen
and a load at least), the launches compiled (``cache_hit`` False: not in ~/.drjit either; with ``HOME`` an empty
folder, a first user's), the LLVM backend's compile time of those (ms), the kernels that read an input Dr.Jit marks
unaligned (a NumPy array mapped in place: its kernels' hashes depend on where NumPy allocated it) and the
iteration's wall-clock seconds.

Cases: MNI (``scenes/mni.xml``, as ``grad_cost_scan.py`` builds it) and a small 16^3 grid: TF colours and opacities
(``tf_points_color``, ``tf_points_alpha``); the grid's ``sigma_t.data`` in TF mode and in physical mode; an
``order="preintegrated"`` TF's colours and opacities; Phong's coefficients (``ambient``, ``diffuse``,
``specular``); a sphere-shaped medium (``grad_cost_shaped.py``'s ``sphere``, physical, its grid's data).

    python benchmarks/review206_compiles.py [--res 64] [--iterations 10] [--only TEXT] [--json FILE]
"""

from __future__ import annotations

import argparse
import re
import time

from common import add_variant, save_rows

PTS = "0 0 0 0 0; 0.2 0.9 0.4 0.1 0.3; 0.5 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9"


def small(res: int, **integrator):
    """A 16^3 smooth grid in a cube, perspective camera, constant sky."""
    import mitsuba as mi
    import numpy as np

    import rcq.scenes.generate as gen

    T = mi.ScalarTransform4f
    data = gen.absorb((16, 16, 16)).astype(np.float32)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", **integrator},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    })


def cases(res: int):
    """(name, make scene, keys of the params[, views per iteration])."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.io.scene import load_scene

    sys_path = __import__("sys").path
    sys_path.insert(0, __import__("os").path.dirname(__file__))
    from grad_cost_shaped import scene_dict

    mni = rcq.scenes.path("mni.xml")
    tf = ["integrator.tf_points_color", "integrator.tf_points_alpha"]
    data = ["sigma_t.data"]
    phong = ["integrator.ambient", "integrator.diffuse", "integrator.specular"]
    tfs = {"tf": "linear", "tf_points": PTS}
    return [
        ("mni TF colours+opacities", lambda: load_scene(mni, res=str(res), shading="none"), tf),
        ("small TF colours+opacities", lambda: small(res, **tfs), tf),
        ("mni data, TF mode", lambda: load_scene(mni, res=str(res), shading="none"), data),
        ("small data, TF mode", lambda: small(res, **tfs), data),
        ("small data, physical", lambda: small(res), data),
        ("mni preintegrated TF colours+opacities",
         lambda: load_scene(mni, res=str(res), shading="none", order="preintegrated"), tf),
        ("small preintegrated TF colours+opacities", lambda: small(res, order="preintegrated", **tfs), tf),
        ("mni phong coefficients", lambda: load_scene(mni, res=str(res), shading="phong"), phong),
        ("small phong coefficients", lambda: small(res, shading="phong", **tfs), phong),
        ("sphere data, physical", lambda: mi.load_dict(scene_dict("sphere", res, n=32)), data),
        ("mni data, TF mode, 3 views", lambda: load_scene(mni, res=str(res), shading="none"), data, 3),
        ("small data, TF mode, 3 views", lambda: small(res, **tfs), data, 3),
        ("small data, physical, 3 views", lambda: small(res), data, 3),
        ("small TF colours+opacities, 3 views", lambda: small(res, **tfs), tf, 3),
        ("small preintegrated TF colours+opacities, 3 views", lambda: small(res, order="preintegrated", **tfs), tf, 3),
        ("small phong, TF colours+opacities", lambda: small(res, shading="phong", **tfs), tf),
        ("sphere data, physical, 3 views", lambda: mi.load_dict(scene_dict("sphere", res, n=32)), data, 3),
    ]


#: a packet load of an input Dr.Jit marks unaligned, in a kernel's LLVM IR
UNALIGNED = re.compile(r"= load <\d+ x \w+>, ptr %\w+, align 1,")


def _ir(entry) -> str:
    ir = entry.get("ir")
    return ir.getvalue() if hasattr(ir, "getvalue") else str(ir)


def _full_keys(params, suffixes):
    return [next(k for k in params.keys() if k.endswith(s)) for s in suffixes]


def run_loop(scene, suffixes, iterations: int, lr: float = 0.02, views: int = 1) -> dict:
    """The user's loop (module docstring); per iteration, the kernels not seen before in the process, those not in
    the cache, and the seconds. ``views`` > 1: each iteration renders and back-propagates that many views
    (``rcq.analysis.fit.orbit_sensors`` at the scene's film size) before the step, as a reconstruction from views
    does: the grid's second and later gradients of an iteration see the same data."""
    import drjit as dr
    import mitsuba as mi

    from rcq.analysis.fit import film_size, orbit_sensors

    params = mi.traverse(scene)
    keys = _full_keys(params, suffixes)
    sensors = [scene.sensors()[0]] if views == 1 else orbit_sensors(views, film_size(scene.sensors()[0])[0],
                                                                    radius=3.6)
    with dr.suspend_grad():
        targets = [mi.render(scene, sensor=s, spp=4, seed=1000) for s in sensors]
        dr.eval(targets)
    # start away from the target: every value scaled by 0.7 (the user's flat-ish start)
    for k in keys:
        params[k] = type(params[k])(params[k] * 0.7)
    params.update()
    opt = mi.ad.Adam(lr=lr)
    for k in keys:
        opt[k] = params[k]
    params.update(opt)
    compiles, missed, seconds, hashes, seen, build_ms, unaligned = [], [], [], [], set(), [], []
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for i in range(iterations):
            dr.kernel_history()  # (clears it)
            t0 = time.perf_counter()
            for sensor, target in zip(sensors, targets, strict=True):
                img = mi.render(scene, params, sensor=sensor, spp=1, seed=i)
                loss = dr.mean(dr.square(img - target), axis=None)
                dr.backward(loss)
            opt.step()
            for k in keys:
                opt[k] = dr.clip(opt[k], 0.0, 1.0) if "data" not in k else dr.maximum(opt[k], 0.0)
            params.update(opt)
            dr.eval(loss)
            dr.sync_thread()
            seconds.append(time.perf_counter() - t0)
            hist = dr.kernel_history((dr.KernelType.JIT,))
            missed.append(sum(1 for k in hist if not k["cache_hit"]))
            # the LLVM backend's compile time (ms) of the kernels not cached (codegen, every launch's, left out)
            build_ms.append(sum(k.get("backend_time", 0.0) for k in hist))
            # the kernels reading an input Dr.Jit marks unaligned (NumPy's memory mapped in place: "align 1" loads)
            unaligned.append(sum(1 for k in hist if UNALIGNED.search(_ir(k))))
            new = list({k["hash"]: k for k in hist if k["hash"] not in seen}.values())  # (distinct)
            seen.update(k["hash"] for k in hist)
            compiles.append(len(new))
            hashes.append([f"{k['hash'][:8]}/{k['operation_count']}ops/{k['size']}" for k in new])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    return {"compiles": compiles, "cache_misses": missed, "seconds": seconds, "hashes": hashes, "build_ms": build_ms,
            "unaligned": unaligned}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--json", default="results-review206-compiles.json")
    ap.add_argument("--only", default=None, help="only the cases whose name contains this text")
    add_variant(ap)
    args = ap.parse_args(argv)

    import statistics

    import rcq

    rcq.set_variant(args.variant)
    rows = []
    for name, make, keys, *views in cases(args.res):
        if args.only and args.only not in name:
            continue
        r = run_loop(make(), keys, args.iterations, views=views[0] if views else 1)
        r["case"] = name
        rows.append(r)
        later = r["seconds"][1:] or r["seconds"]
        print(f"{name:42s} new kernels {r['compiles']} (compiled: {r['cache_misses']})  s/it after the first: "
              f"median {statistics.median(later):.4f}, mean {statistics.mean(later):.4f}; first "
              f"{r['seconds'][0]:.2f}; LLVM compile ms after the first {sum(r['build_ms'][1:]):.0f}; kernels reading "
              f"unaligned inputs {sum(r['unaligned'])}", flush=True)
        for i, h in enumerate(r["hashes"]):
            if i > 0 and h:
                print(f"    iteration {i}: {h}", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
