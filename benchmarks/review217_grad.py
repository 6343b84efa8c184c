"""review217: the pre-integrated TF gradient (grad_cost_preintegrated.py's MNI scenes) with review217's switches on and
off, alternated in one process.

For the MNI scan with its own 7-point TF and that TF resampled at 64 points (``grad_cost_preintegrated._scene``:
unshaded, f = 1, ``order="preintegrated"``), in a child process each: the forward render and the gradient of the TF's
colours and opacities (``common.gradient_timers``) in each arm, after a warm-up of each, then per repeat the forward
render and the arms' gradients, their order turning by one each repeat. An arm is ``name`` (the code as it is) or
``name:module.ATTR=VALUE,...`` (those switches set for its gradients alone, e.g.
``old:rcq.volume.preintegrate.DEVICE_ENTRIES=False``); two arms alike (``new new2``) give the A/A spread. Printed and
saved: medians (and every time), each arm's ratio to the forward render and to the first arm, ``tf_adjoint``'s own
time in each gradient (synced around it, median), and each arm's gradient's largest difference from the first's
over its largest.

``--error-target E`` adds ``error_target`` E to the integrator (a leveled table: one table per step length,
``rcq.volume.preintegrate.LeveledTable``; its arms ``new old:rcq.volume.preintegrate.LEVELED_FUSED=False``).

    python benchmarks/review217_grad.py [--res 256] [--repeats 9] [--points 0 64] [--arms new old:...]
        [--error-target E] [--json FILE]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import subprocess
import sys
import time

from common import add_variant, gradient_timers, save_rows

DEFAULT_ARMS = ["new", "old:rcq.volume.preintegrate.DEVICE_ENTRIES=False", "new2"]


def parse_arm(spec: str):
    """``(name, [(module, attr, value)])`` of an arm's spec."""
    name, _, rest = spec.partition(":")
    sets = []
    for item in filter(None, rest.split(",")):
        target, _, value = item.partition("=")
        mod, _, attr = target.rpartition(".")
        sets.append((mod, attr, {"True": True, "False": False, "None": None}.get(value, value)))
    return name, sets


def _scene_with(res: int, points: int, error_target: float):
    """``grad_cost_preintegrated._scene``, with ``error_target`` added to the integrator where it is above 0."""
    import re
    import tempfile

    from grad_cost_preintegrated import _scene

    import rcq.scenes
    from rcq.io.scene import load_scene

    if error_target <= 0.0:
        return _scene(res, points)
    path = rcq.scenes.path("mni.xml")
    text = open(path, encoding="utf-8").read()
    if points:
        import numpy as np

        rows = re.search(r'name="tf_points" value="([^"]*)"', text).group(1)
        pts = np.array([[float(x) for x in r.split()] for r in rows.split(";") if r.strip()])
        x = np.linspace(pts[0, 0], pts[-1, 0], points)
        new = np.column_stack([x] + [np.interp(x, pts[:, 0], pts[:, c]) for c in range(1, 5)])
        text = text.replace(rows, "; ".join(" ".join(f"{v:.6g}" for v in r) for r in new))
    text = text.replace('value="data/mni.vol"', f'value="{os.path.join(os.path.dirname(path), "data", "mni.vol")}"')
    tag = '<integrator type="raycast" id="integrator">'
    text = text.replace(tag, f'{tag}\n        <float name="error_target" value="{error_target}"/>')
    out = os.path.join(tempfile.mkdtemp(), "mni_et.xml")
    with open(out, "w", encoding="utf-8") as f:
        f.write(text)
    return load_scene(out, res=str(res), shading="none", order="preintegrated")


def measure(points: int, res: int, repeats: int, arms: list, error_target: float = 0.0) -> dict:
    import drjit as dr
    import numpy as np

    from rcq.analysis import fit
    from rcq.volume import preintegrate as P

    scene = _scene_with(res, points, error_target)
    forward, grad = gradient_timers(scene, fit.tf_keys(scene))
    adj = []
    orig_adj = P.tf_adjoint

    def timed_adjoint(*a, **k):
        dr.sync_thread()
        t0 = time.perf_counter()
        out = orig_adj(*a, **k)
        dr.sync_thread()
        adj.append(time.perf_counter() - t0)
        return out

    P.tf_adjoint = timed_adjoint

    def arm(sets):
        def run(arrays=False):
            saved = []
            for mod, attr, value in sets:
                m = importlib.import_module(mod)
                saved.append((m, attr, getattr(m, attr)))
                setattr(m, attr, value)
            try:
                return grad(arrays=arrays)
            finally:
                for m, attr, value in reversed(saved):
                    setattr(m, attr, value)
        return run

    names = [parse_arm(a)[0] for a in arms]
    fns = {"forward": forward}
    fns.update({parse_arm(a)[0]: arm(parse_arm(a)[1]) for a in arms})
    forward()
    g = {n: np.concatenate([np.ravel(x) for x in fns[n](arrays=True)]) for n in names}
    for n in names:
        fns[n]()
    times = {n: [] for n in fns}
    adj_s = {n: [] for n in names}
    for i in range(repeats):
        k = i % len(names)
        for name in ["forward"] + names[k:] + names[:k]:
            adj.clear()
            dr.sync_thread()
            t0 = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - t0)
            if name != "forward":
                adj_s[name].append(sum(adj))
    med = {n: statistics.median(v) for n, v in times.items()}
    first = names[0]
    table = scene.integrator().renderer.plan(scene).table
    out = {"points": points or 7, "table_n": table.n, "levels": getattr(table, "count", 1),
           "error_target": error_target, "forward_s": med["forward"], "times": times}
    for n in names:
        out[n] = {"gradient_s": med[n], "ratio": med[n] / med["forward"], "over_first": med[n] / med[first],
                  "tf_adjoint_s": statistics.median(adj_s[n]),
                  "max_diff_over_max": float(np.abs(g[n] - g[first]).max() / np.abs(g[first]).max())}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--points", type=int, nargs="+", default=[0, 64], help="0: the scan's own 7-point TF")
    ap.add_argument("--arms", nargs="+", default=DEFAULT_ARMS)
    ap.add_argument("--error-target", type=float, default=0.0)
    ap.add_argument("--json", default="results-review217-grad.json")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    add_variant(ap)
    args = ap.parse_args(argv)
    import rcq

    rcq.set_variant(args.variant)
    if args.child is not None:
        print(json.dumps(measure(args.child, args.res, args.repeats, args.arms, args.error_target)))
        return 0
    rows = []
    for points in args.points:
        with open("/proc/loadavg") as f:
            load = " ".join(f.read().split()[:3])
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(points), "--res", str(args.res),
               "--repeats", str(args.repeats), "--variant", args.variant, "--error-target", str(args.error_target),
               "--arms", *args.arms]
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        with open("/proc/loadavg") as f:
            r["load"] = [load, " ".join(f.read().split()[:3])]
        rows.append(r)
        print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']} x {r['levels']} (load {r['load'][0]} "
              f"-> "
              f"{r['load'][1]}): forward {r['forward_s'] * 1e3:.1f} ms", flush=True)
        for spec in args.arms:
            n = parse_arm(spec)[0]
            q = r[n]
            print(f"  {n}: gradient {q['gradient_s'] * 1e3:.1f} ms = {q['ratio']:.2f}x, {q['over_first']:.3f} of the "
                  f"first arm's; tf_adjoint {q['tf_adjoint_s'] * 1e3:.1f} ms; largest difference "
                  f"{q['max_diff_over_max']:.1e} of the largest; every gradient (ms): "
                  + ", ".join(f"{t * 1e3:.0f}" for t in r["times"][n]), flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
