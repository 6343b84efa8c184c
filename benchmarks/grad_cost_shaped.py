"""What a reverse-mode gradient costs against a forward render on media the project did not shape as boxes.

Issue 17's goal 3 (a reverse-mode gradient costs at most 3 forward renders of the same image) on a
heterogeneous medium held by a shape that is not its grid's box, so that the march follows the ray's
intersections with the shape (``rcq.march.extent``) rather than the box test:

* ``sphere``: a ``sphere`` (radius 1) whose interior is an absorbing medium (physical mode, albedo 0),
  its 64^3 ``gridvolume`` (``scenes/generate.py``'s ``absorb`` blobs) on [-0.8, 0.8]^3 rotated 30
  degrees about y and 20 about x (``to_world`` on the volume), under a constant sky;
* ``cube``: the same grid in a ``cube`` shape stretched (1.1, 0.9, 1.0) and rotated 25 degrees about z
  (not the grid's box: a mesh walked by ray tracing, 12 triangles);
* ``box``: the same grid in a ``cube`` on its own box (the box test: no ray tracing), the reference;
* ``torus`` (not in the default ``--cases``): the same grid in a torus mesh (``scenes/generate.py``'s
  ``torus_obj``, R 0.55, r 0.3, 48 x 24 quads, written to a temporary folder) turned 80 degrees about x:
  non-convex, a ray through the sides of its hole has two pieces (review93).

Perspective camera, ``--res`` squared, 1 spp; the gradient of the grid's data (``mi.traverse(scene)``'s
``...sigma_t.data``) through ``mi.render(scene, params)`` and ``dr.backward`` of the image's mean squared
error (``common.gradient_timers``). For each case, in one process: the forward render (under
``dr.suspend_grad``), the gradient, the gradient with ``VolumeRenderer.keep_intervals`` off (the shape walked
again in the replay, as before review87; where the renderer has the switch) and the gradient with
``integrator.primal_rays = False`` (Mitsuba's way: its primal marched again, other rays), alternated
``--repeats`` times after a warm-up (each first in turn); medians and ratios to the forward render, of the
wall-clock time and of the process's CPU time (its threads' together), and the median of each repeat's own
ratio (its gradient over the forward render timed beside it: the least moved by a shared machine's drift).
``--kernels``: instead, Dr.Jit's kernel history of the forward render and the gradients (the kernels of 0.5 ms
or more, medians over ``--repeats`` alternated runs; no timings saved). ``--tf``: TF mode
(a linear TF, post-classified) and the gradient of its colours and opacities (one pass: no final state is
kept, since review87 the pieces inside the shape alone).

    python benchmarks/grad_cost_shaped.py [--res 256] [--repeats 7] [--json results-grad-cost-shaped.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, gradient_timers, save_rows

CASES = ("sphere", "cube", "box")
#: every case :func:`scene_dict` builds (``torus``: a non-convex mesh, two pieces on some rays)
SHAPES = (*CASES, "torus")


#: ``--tf``: a linear TF over the blobs' values (0 to 1), whose colours and opacities are differentiated
TF_POINTS = "0 0.1 0.2 0.9 0; 0.05 0.9 0.4 0.1 0.3; 0.3 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9"


def scene_dict(shape: str, res: int, n: int = 64, tf: bool = False) -> dict:
    """The scene of case ``shape`` (see the module's docstring) as a dict for ``mi.load_dict``; ``tf``: TF mode
    (post-classified, :data:`TF_POINTS`) instead of physical absorption."""
    import mitsuba as mi
    import numpy as np

    import rcq.scenes.generate as gen

    T = mi.ScalarTransform4f
    if shape not in SHAPES:
        raise ValueError(f"shape: one of {', '.join(SHAPES)}, not {shape!r}")
    data = gen.absorb((n, n, n)).astype(np.float32)
    if shape == "box":
        grid_to_world = T().translate([-1, -1, -1]).scale(2)
        shape_to_world = T()
    else:
        grid_to_world = (T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8])
                         .scale(1.6))
        shape_to_world = T() if shape == "sphere" else T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])
    if shape == "torus":
        import os
        import tempfile

        path = os.path.join(tempfile.mkdtemp(prefix="rcq-torus-"), "torus.obj")
        held = {"type": "obj", "filename": gen.torus_obj(path, R=0.55, r=0.3), "to_world": T().rotate([1, 0, 0], 80)}
    else:
        held = {"type": "sphere" if shape == "sphere" else "cube", "to_world": shape_to_world}
    return {
        "type": "scene",
        "integrator": {"type": "raycast", "id": "integrator",
                       **({"tf": "linear", "tf_points": TF_POINTS} if tf else {})},
        "sensor": {
            "type": "perspective", "fov": 40,
            "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": {
            **held,
            "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous", "albedo": 0.0, "scale": 1.0 if tf else 6.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]), "accel": False,
                            "to_world": grid_to_world},
            },
        },
    }


def data_key(scene) -> str:
    import mitsuba as mi

    return next(k for k in mi.traverse(scene).keys() if k.endswith("sigma_t.data"))


def keys_of(scene, tf: bool) -> list:
    """The parameters differentiated: the grid's data (physical mode), or the TF's colours and opacities."""
    return ["integrator.tf_points_color", "integrator.tf_points_alpha"] if tf else [data_key(scene)]


def measure(shape: str, res: int, repeats: int, tf: bool = False) -> dict:
    """Forward, gradient, the gradient with ``VolumeRenderer.keep_intervals`` off (where the renderer has it:
    the shape walked again in the replay, as before review87) and with ``primal_rays`` off, alternated
    ``repeats`` times."""
    import mitsuba as mi
    import numpy as np

    scene = mi.load_dict(scene_dict(shape, res, tf=tf))
    integ = scene.integrator()
    R = integ.renderer
    forward, grad = gradient_timers(scene, keys_of(scene, tf))
    switch = hasattr(R, "keep_intervals")

    def gradient(arrays=False):
        integ.primal_rays = True
        return grad(arrays=arrays)

    def gradient_walked(arrays=False):
        R.keep_intervals = False
        try:
            return gradient(arrays)
        finally:
            R.keep_intervals = True

    def gradient_again():
        integ.primal_rays = False
        try:
            return grad(arrays=False)
        finally:
            integ.primal_rays = True

    forward()
    g = gradient(arrays=True)  # warm-up of each; the gradients with the shape walked again compared
    diff = None
    if switch:
        g_walked = gradient_walked(arrays=True)
        diff = max(float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30)) for a, b in zip(g, g_walked, strict=True))
    gradient_again()
    fns = [("forward", forward), ("gradient", gradient)]
    if switch:
        fns.append(("gradient_walked", gradient_walked))
    fns.append(("gradient_again", gradient_again))
    times = {name: [] for name, _ in fns}
    cpu = {name: [] for name, _ in fns}
    for i in range(repeats):
        for name, fn in fns[i % len(fns):] + fns[:i % len(fns)]:  # (each first in turn: no order's bias)
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    med = {k: statistics.median(v) for k, v in times.items()}
    mcpu = {k: statistics.median(v) for k, v in cpu.items()}
    out = {"case": shape + (" tf" if tf else ""), "forward_s": med["forward"], "forward_cpu_s": mcpu["forward"]}
    for name in times:
        if name != "forward":
            out[f"{name}_s"], out[f"ratio_{name}"] = med[name], med[name] / med["forward"]
            out[f"{name}_cpu_s"], out[f"cpu_ratio_{name}"] = mcpu[name], mcpu[name] / mcpu["forward"]
            # each gradient over the forward render timed beside it (the machine's speed drifts on a shared host)
            out[f"paired_ratio_{name}"] = statistics.median(g / f for g, f in zip(times[name], times["forward"],
                                                                                  strict=True))
    out.update(max_rel_diff_walked=diff, grad_abs_sum=[float(np.abs(x).sum()) for x in g], all=times, all_cpu=cpu)
    return out


def kernels(shape: str, res: int, tf: bool = False, repeats: int = 9) -> list:
    """Dr.Jit's kernel history of a forward render and of a gradient (and, where the renderer has the switch,
    of the gradient with ``keep_intervals`` off: the shape walked again), alternated ``repeats`` times after a
    warm-up (each first in turn): per variant ``(name, wall ms, kernels, ms in kernels, [(ms, kind, size, ops),
    ...] of the kernels of 0.5 ms or more)``, medians per kernel (the same sequence every repeat)."""
    import drjit as dr
    import mitsuba as mi

    scene = mi.load_dict(scene_dict(shape, res, tf=tf))
    R = scene.integrator().renderer
    forward, grad = gradient_timers(scene, keys_of(scene, tf))
    switch = hasattr(R, "keep_intervals")
    names = ["forward", "gradient"] + (["gradient_walked"] if switch else [])
    forward()
    for name in names[1:]:  # warm-up
        if switch:
            R.keep_intervals = name == "gradient"
        grad()
    hist, wall = {n: [] for n in names}, {n: [] for n in names}
    for i in range(repeats):
        for name in names[i % len(names):] + names[:i % len(names)]:
            if switch:
                R.keep_intervals = name != "gradient_walked"
            dr.kernel_history_clear()
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            t0 = time.perf_counter()
            (forward if name == "forward" else grad)()
            wall[name].append(time.perf_counter() - t0)
            h = dr.kernel_history()
            dr.set_flag(dr.JitFlag.KernelHistory, False)
            hist[name].append([(float(k.get("execution_time", 0.0)), str(k["type"]).split(".")[-1],
                                int(k.get("size", 0)), int(k.get("operation_count", 0))) for k in h])
    if switch:
        R.keep_intervals = True
    out = []
    for name in names:
        rows = hist[name]
        n = min(len(r) for r in rows)
        med = [(statistics.median(r[i][0] for r in rows), *rows[0][i][1:]) for i in range(n)]
        out.append((name, statistics.median(wall[name]) * 1e3, n,
                    statistics.median(sum(k[0] for k in r) for r in rows), [k for k in med if k[0] >= 0.5]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=SHAPES)
    ap.add_argument("--kernels", action="store_true", help="print the kernel history of the forward and the gradients")
    ap.add_argument("--tf", action="store_true", help="TF mode: the gradient of the TF's colours and opacities")
    ap.add_argument("--json", default="results-grad-cost-shaped.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    rows = []
    for shape in args.cases:
        if args.kernels:
            for name, wall, n, total, big in kernels(shape, args.res, args.tf, args.repeats):
                print(f"  {shape} {name}: wall {wall:.1f} ms, {n} kernels, {total:.1f} ms in kernels; "
                      + "; ".join(f"{ms:.1f} ms ({kind} {size}, {ops} ops)" for ms, kind, size, ops in big), flush=True)
            continue
        r = measure(shape, args.res, args.repeats, args.tf)
        rows.append(r)
        walked = ""
        if "gradient_walked_s" in r:
            walked = (f"; shape walked again {r['gradient_walked_s'] * 1e3:.1f} ms: {r['ratio_gradient_walked']:.2f}x "
                      f"(gradients differ by {r['max_rel_diff_walked']:.1e} of the largest)")
        print(f"{r['case']:6s} forward {r['forward_s'] * 1e3:.1f} ms, gradient {r['gradient_s'] * 1e3:.1f} ms: "
              f"{r['ratio_gradient']:.2f}x{walked}; primal marched again (primal_rays off) "
              f"{r['gradient_again_s'] * 1e3:.1f} ms: {r['ratio_gradient_again']:.2f}x", flush=True)
        names = [n for n in ("gradient", "gradient_walked", "gradient_again") if f"cpu_ratio_{n}" in r]
        cpu = "".join(f", {n} {r[f'cpu_ratio_{n}']:.2f}x" for n in names)
        paired = ", ".join(f"{n} {r[f'paired_ratio_{n}']:.2f}x" for n in names)
        print(f"{'':6s} CPU time (the process's threads): forward {r['forward_cpu_s'] * 1e3:.1f} ms{cpu}; "
              f"paired (median of each repeat's ratio): {paired}", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
