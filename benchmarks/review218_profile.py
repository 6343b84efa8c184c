"""review218: one MNI grid-data gradient (TF mode), kernel by kernel, and the host's time between them (review204's
script, with each kernel's least time beside its median and ``--case box``).

review218: on this shared 2-core machine a kernel's median moves by 2x between runs at load 5 to 8 (other helpers'
jobs preempt Dr.Jit's workers); the least of ``--repeats`` times of a fixed kernel is the steadier figure, so the
table gives both (``min`` column). ``--case box``: ``grad_cost_shaped.py``'s box scene (physical mode) instead.

The rest as review204's:

``grad_cost_scan.py``'s "mni post none: grid data" (the MNI scan post-classified by its linear TF, unshaded, 256^2,
1 spp; the data's gradient through ``mi.render(scene, params)`` + ``dr.backward``, from the grid's fifth gradient on:
review176's device slots). In one process, after a warm-up:

1. the kernel table: Dr.Jit's kernel history (``dr.JitFlag.KernelHistory``) of ``--repeats`` gradients, each
   kernel of the gradient's sequence (the same every gradient) by its place in it, kind, operation count and size,
   its median execution time (ms) and a name (the renderer's kernels, found by their shape: see ``name_of``); the
   memsets of 64 bytes or less summed in one row;
2. the host: the gradient's wall time without the history (alternated with the forward render), against the sum of
   its kernels' times (the device busy; wall - busy: the pool idle, the host's part not overlapped), and a timeline
   of the host's calls (wrapped: the renderer's ``trace``, ``DeviceSlots.resolve``, ``compact_corner_sums``,
   ``clear_kept_gradient``, ``dr.eval``, ``dr.sync_thread``), ms from the gradient's start, medians.

A variant ``NAME:SETTING=VALUE,...`` (as ``review193_ab.py``'s: a module global or class attribute by its dotted
name, a renderer setting by its own) profiles the gradient with those settings, each variant on its own scene.

    cd benchmarks && python review218_profile.py [--case mni|box] [--repeats 7] [--json FILE] [VARIANT ...]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def name_of(seq, i) -> str:
    """What kernel ``i`` of a gradient's history ``seq`` ((kind, ops, size) each) is, by its shape and its place
    relative to the two marches (the two JIT kernels of the rays' size with the most operations: the render with its
    marks first, the replay second)."""
    kind, ops, size = seq[i]
    rays = [j for j, (k, o, s) in enumerate(seq) if k == "JIT" and o > 500]
    render, replay = (rays + [None, None])[:2]
    if i == render:
        return "render (primal march, marks)"
    if i == replay:
        return "replay (adjoint march, packet flush)"
    if replay is not None and i == replay + 1 and kind == "BlockReduce":
        return "Expand copies' reduction"
    if replay is not None and kind == "JIT" and i > replay and ops > 200:
        return "corner sums into the tensor"
    if kind == "Memset" and size > 8_000_000:
        return "Expand copies' clearing"
    if kind == "JIT" and 50 <= ops < 200 and size > 500_000 and (replay is None or i < replay):
        return "clearing the kept gradient's places"
    if kind == "JIT" and ops < 20 and 100_000 < size < 200_000:
        return "device slots (table)"
    if kind == "BlockPrefixReduce":
        return "device slots (prefix sum)"
    if kind == "Memset" and size > 64:
        return "memset"
    return ""


def history(fn):
    import drjit as dr

    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    fn()
    h = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    return [(str(k["type"]).split(".")[-1], int(k.get("operation_count", 0)), int(k.get("size", 0)),
             float(k.get("execution_time", 0.0))) for k in h]


def kernel_table(runs):
    """``(rows, busy, n)`` of the kernel histories ``runs`` of one variant: per kernel of the usual sequence (name,
    kind, ops, size, median ms), the median of each run's summed kernel time, and how many runs had that sequence."""
    shapes = [tuple((k, o, s) for k, o, s, _ in r if not (k == "Memset" and s <= 64)) for r in runs]
    seq = max(set(shapes), key=shapes.count)  # (the usual sequence; a run that differs is left out)
    times = [[t for k, o, s, t in r if not (k == "Memset" and s <= 64)] for r, sh in zip(runs, shapes, strict=True)
             if sh == seq]
    small = [sum(t for k, o, s, t in r if k == "Memset" and s <= 64) for r in runs]
    nsmall = statistics.median(sum(1 for k, o, s, _ in r if k == "Memset" and s <= 64) for r in runs)
    rows = [(name_of(seq, i), *seq[i], statistics.median(t[i] for t in times), min(t[i] for t in times))
            for i in range(len(seq))]
    rows.append((f"{nsmall:.0f} memsets of <= 64 bytes", "Memset", 0, 0, statistics.median(small), min(small)))
    busy = statistics.median(sum(t) for t in times) + statistics.median(small)
    return rows, busy, len(times)


def timeline(fn, repeats: int):
    """The host's wrapped calls during a gradient: (label, start ms, end ms) medians over ``repeats``."""
    import drjit as dr

    import rcq.march.adjoint as adj
    import rcq.renderer as rr

    events, t0 = [], [0.0]
    patched = []

    def wrap(owner, attr, label):
        orig = getattr(owner, attr)

        @functools.wraps(orig)
        def run(*a, **kw):
            s = time.perf_counter()
            try:
                return orig(*a, **kw)
            finally:
                events.append((label, (s - t0[0]) * 1e3, (time.perf_counter() - t0[0]) * 1e3))
        patched.append((owner, attr, orig))
        setattr(owner, attr, run)

    counter = {}

    def trace_label(*a, **kw):
        counter["trace"] = counter.get("trace", 0) + 1
        return "replay traced" if kw.get("replay") is not None else "render traced"

    orig_trace = rr.VolumeRenderer.trace

    @functools.wraps(orig_trace)
    def trace(self, *a, **kw):
        s = time.perf_counter()
        try:
            return orig_trace(self, *a, **kw)
        finally:
            events.append((trace_label(*a, **kw), (s - t0[0]) * 1e3, (time.perf_counter() - t0[0]) * 1e3))
    rr.VolumeRenderer.trace = trace
    wrap(adj.DeviceSlots, "resolve", "DeviceSlots.resolve (marks read back)")
    wrap(adj, "compact_corner_sums", "compact_corner_sums traced")
    wrap(adj, "clear_kept_gradient", "clear_kept_gradient")
    wrap(dr, "eval", "dr.eval")
    wrap(dr, "sync_thread", "dr.sync_thread")
    runs = []
    try:
        for _ in range(repeats):
            events.clear()
            t0[0] = time.perf_counter()
            fn()
            runs.append((list(events), (time.perf_counter() - t0[0]) * 1e3))
    finally:
        rr.VolumeRenderer.trace = orig_trace
        for owner, attr, orig in patched:
            setattr(owner, attr, orig)
    shapes = [tuple(e[0] for e in ev) for ev, _ in runs]
    seq = max(set(shapes), key=shapes.count)
    keep = [ev for (ev, _), sh in zip(runs, shapes, strict=True) if sh == seq]
    out = [(seq[i], statistics.median(ev[i][1] for ev in keep), statistics.median(ev[i][2] for ev in keep))
           for i in range(len(seq))]
    return out, statistics.median(w for _, w in runs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="*", default=["base"])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default="results-review218-profile.json")
    ap.add_argument("--case", choices=("mni", "box"), default="mni")
    add_variant(ap)
    args = ap.parse_args(argv)

    import review176_ab
    import review193_ab

    import rcq

    rcq.set_variant(args.variant)
    specs = [review176_ab.parse(s) for s in (args.variants or ["base"])]
    load = review193_ab.load_box if args.case == "box" else review176_ab.load
    fns, forward = [], None
    for name, settings in specs:
        scene, key = load(args.res, settings)
        fwd, grad = gradient_timers(scene, [key])
        grad = review193_ab.with_settings(grad, review176_ab.module_settings(settings))
        forward = forward or fwd
        for _ in range(4):  # (the grid's first goes through AD, its second reads the marks back, the third compiles)
            grad()
        fns.append((name, settings, grad))
    forward()
    walls = {name: [] for name, _, _ in fns}
    walls["forward"] = []
    for i in range(args.repeats):
        order = [("forward", forward)] + [(n, g) for n, _, g in fns]
        for name, fn in order[i % len(order):] + order[:i % len(order)]:
            t0 = time.perf_counter()
            fn()
            walls[name].append((time.perf_counter() - t0) * 1e3)
    fw = statistics.median(walls["forward"])
    # the kernel histories and the host's timelines, the variants alternated (the order rotated each repeat)
    hist = {name: [] for name in walls}
    lines = {name: [] for name in walls}
    order = [("forward", forward)] + [(n, g) for n, _, g in fns]
    for i in range(args.repeats):
        for name, fn in order[i % len(order):] + order[:i % len(order)]:
            hist[name].append(history(fn))
    for i in range(args.repeats):
        for name, fn in order[i % len(order):] + order[:i % len(order)]:
            lines[name].append(timeline(fn, 1))
    out = {"forward_ms": fw, "walls": walls}
    for name, settings in [("forward", {})] + [(n, s) for n, s, _ in fns]:
        rows, busy, n = kernel_table(hist[name])
        seqs = [tuple(e[0] for e in ev) for (ev, _) in lines[name]]
        seq = max(set(seqs), key=seqs.count)
        keep = [ev for (ev, _), sq in zip(lines[name], seqs, strict=True) if sq == seq]
        events = [(seq[j], statistics.median(ev[j][1] for ev in keep), statistics.median(ev[j][2] for ev in keep))
                  for j in range(len(seq))]
        wall = statistics.median(walls[name])
        ratio = statistics.median(g / f for g, f in zip(walls[name], walls["forward"], strict=True))
        busy_ratio = statistics.median(sum(t for *_, t in g) / sum(t for *_, t in f)
                                       for g, f in zip(hist[name], hist["forward"], strict=True))
        first = fns[0][0]  # the first variant, each repeat's gradient over its (timed beside it)
        over = statistics.median(g / f for g, f in zip(walls[name], walls[first], strict=True))
        busy_over = statistics.median(sum(t for *_, t in g) / sum(t for *_, t in f)
                                      for g, f in zip(hist[name], hist[first], strict=True))
        print(f"\n== {name} {settings}: wall {wall:.1f} ms, paired {ratio:.2f}x the forward's; kernels {busy:.1f} ms "
              f"({n} of {args.repeats} runs with the usual sequence; paired {busy_ratio:.2f}x the forward's); wall - "
              f"kernels {wall - busy:.1f} ms; over {first}: wall {over:.3f}, kernels {busy_over:.3f}")
        print(f"{'#':>3s}  {'kernel':38s} {'kind':17s} {'ops':>5s} {'size':>9s} {'ms':>7s} {'min':>7s}")
        for i, (label, kind, ops, size, t, tmin) in enumerate(rows):
            if t >= 0.05 or label:
                print(f"{i:3d}  {label:38s} {kind:17s} {ops:5d} {size:9d} {t:7.2f} {tmin:7.2f}")
        print("  host timeline (ms from the call's start, medians):")
        for label, s, e in events:
            if e - s >= 0.2 or "resolve" in label or "traced" in label:
                print(f"    {s:7.2f} .. {e:7.2f}  {label}")
        out[name] = {"settings": settings, "wall_ms": wall, "paired_ratio": ratio, "kernels_ms": busy,
                     "over_first": over, "kernels_over_first": busy_over,
                     "kernels_paired_ratio": busy_ratio, "kernels": rows, "timeline": events}
    save_rows(args.json, args, [out])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
