"""review211: a density fit's iteration, timed by part: the update, the render and the backward (issue 17).

A user's density fit (absorption tomography, Mitsuba's volume optimisation tutorial): ``opt = mi.ad.Adam(lr)`` on
``sigma_t.data`` of ``mi.traverse(scene)``, ``--views`` views (``rcq.analysis.fit.orbit_sensors``) at ``--res``^2;
each iteration renders every view (``mi.render(scene, params, sensor=s, spp=1, seed=i)``), the MSE to its target
(rendered once before from the true data), ``dr.backward``, then ``opt.step()``, the data clipped at 0 and
``params.update(opt)``. Scenes: MNI (``scenes/mni.xml`` in TF mode, unshaded) and a 64^3 absorbing grid
(``rcq.scenes.generate.absorb``, physical mode). Per iteration: the seconds of the update (step, clip,
``params.update``), of the renders and of the backwards (each followed by ``dr.eval``/``dr.sync_thread``, so that
its kernels are its own), and from Dr.Jit's kernel history the kernel time (``execution_time``, ms) and the
launches of each part; the host time is the part's seconds less its kernels'. Also: the steady gradient of the
same views (``--steady``: the data held, the same loop without the step: what a gradient costs when nothing
changed), for the issue's target (an iteration within about 3x of render + steady gradient).

``--switch MODULE.NAME`` (repeatable): alternate runs with that module-level switch True / False in one process
(A B A B ..., ``--rounds`` rounds), the per-iteration medians of iterations 2 to N of each.

    python benchmarks/review211_fit_step.py [--res 128] [--views 3] [--iterations 10] [--only mni|absorb]
        [--switch rcq.volume.grid.FOO] [--rounds 3] [--profile FILE] [--json FILE]
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time

from common import add_variant, save_rows


def absorb_scene(res: int, n: int = 64):
    """A 64^3 absorbing grid in a cube (physical mode), constant sky, perspective camera."""
    import mitsuba as mi
    import numpy as np

    import rcq.scenes.generate as gen

    T = mi.ScalarTransform4f
    data = gen.absorb((n, n, n)).astype(np.float32)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
    })


def make(name: str, res: int):
    import rcq.scenes
    from rcq.io.scene import load_scene

    if name == "mni":
        return load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none")
    return absorb_scene(res)


def _kernels(t0_hist):
    import drjit as dr

    hist = dr.kernel_history((dr.KernelType.JIT,))
    return sum(k.get("execution_time", 0.0) for k in hist), len(hist)


def run_fit(scene, views: int, iterations: int, lr: float = 0.02, steady: bool = False) -> dict:
    """The user's loop (module docstring); per iteration and part (update, render, backward): seconds, kernel ms,
    launches. ``steady``: no step (the data held): a steady gradient's loop."""
    import drjit as dr
    import mitsuba as mi

    from rcq.analysis.fit import film_size, orbit_sensors

    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    sensors = orbit_sensors(views, film_size(scene.sensors()[0])[0], radius=3.6)
    with dr.suspend_grad():
        targets = [mi.render(scene, sensor=s, spp=4, seed=1000) for s in sensors]
        dr.eval(targets)
    params[key] = type(params[key])(params[key] * 0.7)
    params.update()
    opt = mi.ad.Adam(lr=lr)
    opt[key] = params[key]
    params.update(opt)
    rows = []
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for i in range(iterations):
            row = {p: [0.0, 0.0, 0] for p in ("update", "render", "backward")}
            per_view = []  # each view's backward seconds (the first after a step: the grid's first gradient)

            def part(name, fn, row=row):
                dr.kernel_history()
                t = time.perf_counter()
                out = fn()
                dr.sync_thread()
                dt = time.perf_counter() - t
                ms, n = _kernels(None)
                r = row[name]
                r[0] += dt
                r[1] += ms / 1000.0
                r[2] += n
                return out

            for sensor, target in zip(sensors, targets, strict=True):
                def render(sensor=sensor, target=target, i=i):
                    img = mi.render(scene, params, sensor=sensor, spp=1, seed=i)
                    loss = dr.mean(dr.square(img - target), axis=None)
                    dr.eval(loss)
                    return loss
                loss = part("render", render)
                before = row["backward"][0]
                part("backward", lambda loss=loss: dr.backward(loss))
                per_view.append(row["backward"][0] - before)
            if not steady:
                def update():
                    opt.step()
                    opt[key] = dr.maximum(opt[key], 0.0)
                    params.update(opt)
                part("update", update)
            else:
                def clear():
                    dr.clear_grad(opt[key])
                part("update", clear)
            rows.append({p: {"s": v[0], "kernel_s": v[1], "host_s": v[0] - v[1], "launches": v[2]}
                         for p, v in row.items()})
            rows[-1]["backward_views"] = per_view
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    return {"iterations": rows}


def summary(rows, skip: int = 1) -> dict:
    later = rows[skip:] or rows
    out = {}
    for p in ("update", "render", "backward"):
        for f in ("s", "kernel_s", "host_s"):
            out[f"{p}.{f}"] = statistics.median(r[p][f] for r in later)
        out[f"{p}.launches"] = statistics.median(r[p]["launches"] for r in later)
    out["backward.views"] = [statistics.median(r["backward_views"][v] for r in later)
                             for v in range(len(later[0]["backward_views"]))]
    out["total.s"] = statistics.median(sum(r[p]["s"] for p in ("update", "render", "backward")) for r in later)
    return out


def _set(switch: str, value: bool):
    mod, name = switch.rsplit(".", 1)
    m = importlib.import_module(mod)
    if not hasattr(m, name):
        raise SystemExit(f"no switch {switch}")
    setattr(m, name, value)


def fmt(s: dict) -> str:
    return (f"it {s['total.s']:.3f} s | update {s['update.s']:.3f} (kern {s['update.kernel_s']:.3f}) | render "
            f"{s['render.s']:.3f} (kern {s['render.kernel_s']:.3f}, {s['render.launches']:.0f} launches) | backward "
            f"{s['backward.s']:.3f} (kern {s['backward.kernel_s']:.3f}, {s['backward.launches']:.0f} launches; by view "
            f"{', '.join(f'{v:.3f}' for v in s['backward.views'])})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--only", default=None, choices=[None, "mni", "absorb"])
    ap.add_argument("--switch", action="append", default=[])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--steady", action="store_true", help="also the steady gradient's loop (data held)")
    ap.add_argument("--profile", default=None, help="cProfile the fit (one run) into this file")
    ap.add_argument("--json", default="results-review211-fit-step.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    out = []
    for name in ("mni", "absorb"):
        if args.only and args.only != name:
            continue
        settings = [True, False] if args.switch else [None]
        for rnd in range(args.rounds):
            for on in settings:
                for sw in args.switch:
                    _set(sw, on)
                if args.profile:
                    import cProfile
                    prof = cProfile.Profile()
                    prof.enable()
                r = run_fit(make(name, args.res), args.views, args.iterations)
                if args.profile:
                    prof.disable()
                    prof.dump_stats(f"{args.profile}.{name}.{on}")
                s = summary(r["iterations"])
                r.update(case=name, switch=on, round=rnd, summary=s)
                out.append(r)
                print(f"{name:6s} round {rnd} switch {on}: {fmt(s)}", flush=True)
        if args.steady:
            r = run_fit(make(name, args.res), args.views, args.iterations, steady=True)
            s = summary(r["iterations"])
            r.update(case=name, switch="steady", summary=s)
            out.append(r)
            print(f"{name:6s} steady gradient: {fmt(s)}", flush=True)
    save_rows(args.json, args, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
