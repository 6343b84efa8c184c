"""What a reverse-mode TF gradient with ``order="preintegrated"`` costs against a forward render (review159).

The MNI152 scan (``mni.xml``, unshaded: pre-integration takes no shading) with the TF's colours and
opacities differentiated: its own 7-point TF, and that TF resampled at 64 points (the TF-reconstruction
experiment's size). In one process per case (a child each, so that its peak memory is its own): the forward
render (``mi.render`` under ``dr.suspend_grad``) and the gradient (``mi.render(scene, params)`` then
``dr.backward`` of the image's mean squared error to a black target: the primal, the replay and the table's
adjoint, ``rcq.volume.preintegrate.tf_adjoint``), alternated ``--repeats`` times after a warm-up of each;
medians and their ratio, the table adjoint's own share (its time in the gradient, median), and the process's
peak resident memory after the forward renders alone and after the gradients (``ru_maxrss``: Dr.Jit's LLVM
arrays live in it).

    python benchmarks/grad_cost_preintegrated.py [--res 256] [--repeats 5]
        [--adjoint auto|reverse|pieces|lanes|shared|both|M1,M2,...] [--json results-grad-cost-pre.json]

``--adjoint`` names the table adjoints (``tf_adjoint``'s ``method``) to alternate in each child: ``both`` is
``pieces,lanes`` (review171's comparison), a comma list any of them (review175: ``reverse,pieces``). review191: a
name with ``/old`` runs it with ``PACKET_SCATTER = False`` (review175's scatter-add per share), and ``#tag`` makes a
name its own entry (an A/A pair: ``reverse/old,auto,auto#2``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time

from common import add_variant, gradient_timers, save_rows


def _scene(res: int, points: int):
    import numpy as np

    import rcq.scenes
    from rcq.io.scene import load_scene

    path = rcq.scenes.path("mni.xml")
    if points == 0:
        return load_scene(path, res=str(res), shading="none", order="preintegrated")
    text = open(path, encoding="utf-8").read()
    rows = re.search(r'name="tf_points" value="([^"]*)"', text).group(1)
    pts = np.array([[float(x) for x in r.split()] for r in rows.split(";") if r.strip()])
    x = np.linspace(pts[0, 0], pts[-1, 0], points)
    new = np.column_stack([x] + [np.interp(x, pts[:, 0], pts[:, c]) for c in range(1, 5)])
    text = text.replace(rows, "; ".join(" ".join(f"{v:.6g}" for v in r) for r in new))
    text = text.replace('value="data/mni.vol"', f'value="{os.path.join(os.path.dirname(path), "data", "mni.vol")}"')
    folder = tempfile.mkdtemp()
    out = os.path.join(folder, "mni64.xml")
    with open(out, "w", encoding="utf-8") as f:
        f.write(text)
    return load_scene(out, res=str(res), shading="none", order="preintegrated")


def _modes(adjoint: str) -> list:
    modes = ["pieces", "lanes"] if adjoint == "both" else adjoint.split(",")
    for m in modes:
        if _method(m)[0] not in METHODS:
            raise SystemExit(f"--adjoint: {m!r} is not one of {', '.join(METHODS)} (or both; with /old, #tag)")
    if len(set(modes)) != len(modes):
        raise SystemExit(f"--adjoint: {adjoint!r} names one twice (tell them apart by #tag: auto,auto#2)")
    return modes


def _method(mode: str) -> tuple:
    """``(method, packet)`` of an ``--adjoint`` name: ``reverse/old#2`` is ``("reverse", False)``."""
    base = mode.split("#")[0]
    return base.split("/")[0], not base.endswith("/old")


#: tf_adjoint's methods
METHODS = ("auto", "reverse", "pieces", "lanes", "shared")


def child(res: int, points: int, repeats: int, adjoint: str = "pieces") -> dict:
    """One case's timings; ``adjoint`` ``"both"``: the gradient with review171's table adjoint (``"pieces"``) and
    review159's (``"lanes"``) alternated in this process, and the largest difference of their gradients; a comma
    list: those methods alternated (differences against the last)."""
    import drjit as dr
    import numpy as np

    from rcq.analysis import fit
    from rcq.volume import preintegrate

    scene = _scene(res, points)
    forward, gradient = gradient_timers(scene, fit.tf_keys(scene))
    modes = _modes(adjoint)
    adj = []
    orig = preintegrate.PreintegrationTable.tf_gradient

    def timed(self, *a, **k):  # (review192: tf_gradient(given) takes TableAdjoint's sums)
        t0 = time.perf_counter()
        out = orig(self, *a, **k)
        adj.append(time.perf_counter() - t0)
        return out

    preintegrate.PreintegrationTable.tf_gradient = timed
    own = []  # (review175) tf_adjoint's own time: tf_gradient's less its wait for the replay's gradient of the table
    own_cpu = []  # (review191) and the process's CPU seconds in it (all threads: less moved by other jobs' load)
    orig_adjoint = preintegrate.tf_adjoint

    def timed_adjoint(*a, **k):
        dr.sync_thread()
        t0, c0 = time.perf_counter(), time.process_time()
        out = orig_adjoint(*a, **k)
        dr.sync_thread()
        own.append(time.perf_counter() - t0)
        own_cpu.append(time.process_time() - c0)
        return out

    preintegrate.tf_adjoint = timed_adjoint
    for _ in range(2):
        forward()
    peak_forward = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    grads = {}
    for m in modes:  # warm-up of each, their gradients kept
        preintegrate.TF_ADJOINT, preintegrate.PACKET_SCATTER = _method(m)
        grads[m] = gradient(arrays=True)
    fw, gr, ad, ow = [], {m: [] for m in modes}, {m: [] for m in modes}, {m: [] for m in modes}
    fw_cpu, gr_cpu, ow_cpu = [], {m: [] for m in modes}, {m: [] for m in modes}
    del adj[:], own[:], own_cpu[:]
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        forward()
        fw.append(time.perf_counter() - t0)
        fw_cpu.append(time.process_time() - c0)
        for m in modes:
            preintegrate.TF_ADJOINT, preintegrate.PACKET_SCATTER = _method(m)
            t0, c0 = time.perf_counter(), time.process_time()
            gradient()
            gr[m].append(time.perf_counter() - t0)
            gr_cpu[m].append(time.process_time() - c0)
            ad[m].append(sum(adj))
            ow[m].append(sum(own))
            ow_cpu[m].append(sum(own_cpu))
            del adj[:], own[:], own_cpu[:]
    peak_gradient = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    R = scene.integrator().renderer
    table = R.plan(scene).table
    f = statistics.median(fw)
    out = {"points": points or 7, "table_n": table.n, "forward_s": f, "peak_rss_forward_mib": peak_forward,
           "peak_rss_gradient_mib": peak_gradient, "forward_all": fw, "forward_cpu_s": statistics.median(fw_cpu)}
    for m in modes:
        g = statistics.median(gr[m])
        out[m] = {"gradient_s": g, "ratio": g / f, "table_adjoint_s": statistics.median(ad[m]),
                  "gradient_all": gr[m], "table_adjoint_all": ad[m], "tf_adjoint_s": statistics.median(ow[m]),
                  "tf_adjoint_all": ow[m], "gradient_cpu_s": statistics.median(gr_cpu[m]),
                  "ratio_cpu": statistics.median(gr_cpu[m]) / max(out["forward_cpu_s"], 1e-9),
                  "tf_adjoint_cpu_s": statistics.median(ow_cpu[m]), "tf_adjoint_cpu_all": ow_cpu[m]}
    b = np.concatenate([np.ravel(v) for v in grads[modes[-1]]])
    for m in modes[:-1]:
        a = np.concatenate([np.ravel(v) for v in grads[m]])
        out["max_diff_over_max" if len(modes) == 2 else f"max_diff_over_max_{m}"] = float(
            np.abs(a - b).max() / np.abs(b).max())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default="results-grad-cost-pre.json")
    ap.add_argument("--adjoint", default="auto",
                    help="the table adjoint (rcq.volume.preintegrate.TF_ADJOINT): auto, reverse, shared, pieces or "
                         "lanes (/old: PACKET_SCATTER False; #tag: another entry); both: pieces,lanes alternated in "
                         "one process; a comma list: those alternated")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    add_variant(ap)
    args = ap.parse_args(argv)

    _modes(args.adjoint)
    import rcq

    rcq.set_variant(args.variant)
    if args.child is not None:
        print(json.dumps(child(args.res, args.child, args.repeats, args.adjoint)))
        return 0
    rows = []
    for points in (0, 64):
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(points), "--res", str(args.res),
               "--repeats", str(args.repeats), "--variant", args.variant, "--adjoint", args.adjoint]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        rows.append(r)
        for m in _modes(args.adjoint):
            q = r[m]
            print(f"mni preintegrated, {r['points']}-point TF, table {r['table_n']}, adjoint {m}: forward "
                  f"{r['forward_s']:.3f} s, gradient {q['gradient_s']:.3f} s: {q['ratio']:.2f}x (table adjoint "
                  f"{q['table_adjoint_s']:.3f} s, tf_adjoint {q['tf_adjoint_s']:.3f} s; CPU seconds: forward "
                  f"{r['forward_cpu_s']:.3f}, gradient {q['gradient_cpu_s']:.3f}, {q['ratio_cpu']:.2f}x, tf_adjoint "
                  f"{q['tf_adjoint_cpu_s']:.3f}); peak RSS "
                  f"{r['peak_rss_forward_mib']:.0f} MiB forward, {r['peak_rss_gradient_mib']:.0f} MiB with gradients",
                  flush=True)
        for k in sorted(r):
            if k.startswith("max_diff_over_max"):
                print(f"  gradients' largest difference ({k}): {r[k]:.2e} of the largest", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
