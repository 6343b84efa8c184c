"""review215: the host's steps of one steady MNI grid-data gradient (TF mode), and the switches that cut them.

``grad_cost_scan.py``'s "mni post none: grid data" (the MNI scan post-classified by its linear TF, unshaded, 256^2,
1 spp; ``gradient_timers``' gradient from the grid's fifth on). ``--timeline``: the host's wrapped calls (the
plugin's ``render``/``render_backward``, the renderer's ``backward``, ``gradient_plan``, ``_gap_counts``, ``trace``,
``DeviceSlots.resolve``, ``compact_corner_sums``) as ms from the gradient's start, medians of ``--repeats``.
The A/B: variants (``NAME:SETTING=VALUE,...`` as ``review204_profile.py``'s), each on its own scene, the gradient and
the forward render alternated, the variants' order rotated each repeat; medians, and each repeat's gradient over the
first variant's beside it.

    cd benchmarks && python review215_host.py [--repeats 9] [--timeline] [--json FILE] [VARIANT ...]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

from common import add_variant, gradient_timers, save_rows


def make_case(res: int):
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none")
    return (*gradient_timers(scene, [fit.find_key(mi.traverse(scene), "sigma_t.data")]), scene)


def parse_variant(text: str):
    name, _, spec = text.partition(":")
    settings = []
    for item in filter(None, spec.split(",")):
        key, _, value = item.partition("=")
        settings.append((key, {"True": True, "False": False}.get(value, value)))
    return name, settings


def apply(settings):
    """Set the dotted module globals ``settings``; return the old values (to restore)."""
    import importlib

    old = []
    for key, value in settings:
        mod, _, attr = key.rpartition(".")
        m = importlib.import_module(mod)
        old.append((m, attr, getattr(m, attr)))
        setattr(m, attr, value)
    return old


def restore(old):
    for m, attr, value in reversed(old):
        setattr(m, attr, value)


def timeline(gradient, scene, repeats: int):
    import sys

    import drjit as dr

    import rcq.march.adjoint as adj
    import rcq.renderer as rr

    events, t0, patched = [], [0.0], []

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

    cls = type(scene.integrator())
    pr = sys.modules[cls.__module__]
    # (not the plugin's render nor render_backward: they find Mitsuba's render op by their caller's frame)
    for owner, attr in ((cls, "_final_key"), (cls, "_refuse_underived"),
                        (pr, "_held_values"), (pr, "_image_inputs"), (pr, "_sensor_changes"), (pr, "_input_changes"),
                        (rr.VolumeRenderer, "check_gradients"), (rr.VolumeRenderer, "prepare_plans"),
                        (dr, "eval"), (dr, "backward"),
                        (rr.VolumeRenderer, "backward"), (rr.VolumeRenderer, "gradient_plan"),
                        (rr.VolumeRenderer, "_gap_counts"), (rr.VolumeRenderer, "trace"),
                        (rr.VolumeRenderer, "_forward_primal"), (rr.VolumeRenderer, "_classified_for_gradient"),
                        (adj.DeviceSlots, "resolve"), (adj, "compact_corner_sums")):
        if hasattr(owner, attr):
            wrap(owner, attr, f"{getattr(owner, '__name__', owner).split('.')[-1]}.{attr}")
    runs = []
    try:
        for _ in range(repeats):
            events.clear()
            t0[0] = time.perf_counter()
            gradient()
            end = (time.perf_counter() - t0[0]) * 1e3
            runs.append((list(events), end))
    finally:
        for owner, attr, orig in reversed(patched):
            setattr(owner, attr, orig)
    shapes = [tuple(e[0] for e in r) for r, _ in runs]
    seq = max(set(shapes), key=shapes.count)
    ok = [r for (r, _), s in zip(runs, shapes, strict=True) if s == seq]
    rows = [(seq[i], statistics.median(r[i][1] for r in ok), statistics.median(r[i][2] for r in ok))
            for i in range(len(seq))]
    return rows, statistics.median(e for _, e in runs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--timeline", action="store_true")
    ap.add_argument("--json", default="results-review215-host.json")
    ap.add_argument("variants", nargs="*", default=["new"])
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    variants = [parse_variant(v) for v in args.variants]
    cases = []
    for name, settings in variants:
        old = apply(settings)
        try:
            fw, gr, scene = make_case(args.res)
            fw()
            for _ in range(4):
                gr()
        finally:
            restore(old)
        cases.append((name, settings, fw, gr, scene))
    rows = []
    if args.timeline:
        for name, settings, _, gr, scene in cases:
            old = apply(settings)
            try:
                tl, end = timeline(gr, scene, args.repeats)
            finally:
                restore(old)
            print(f"{name}: timeline (ms from the gradient's start, medians of {args.repeats}); end {end:.1f}")
            for label, s, e in tl:
                print(f"  {label:50s} {s:7.2f} {e:7.2f}")
            rows.append({"variant": name, "timeline": tl, "end_ms": end})
    fwd = {n: [] for n, *_ in cases}
    grad = {n: [] for n, *_ in cases}
    for r in range(args.repeats):
        order = cases[r % len(cases):] + cases[:r % len(cases)]
        for name, settings, fw, gr, _ in order:
            old = apply(settings)
            try:
                t = time.perf_counter()
                fw()
                fwd[name].append(time.perf_counter() - t)
                t = time.perf_counter()
                gr()
                grad[name].append(time.perf_counter() - t)
            finally:
                restore(old)
    base = cases[0][0]
    for name, *_ in cases:
        f, g = statistics.median(fwd[name]), statistics.median(grad[name])
        over = statistics.median(a / b for a, b in zip(grad[name], grad[base], strict=True))
        print(f"{name:10s} forward {f * 1e3:6.1f} ms, gradient {g * 1e3:6.1f} ms: {g / f:.2f}x; "
              f"gradient over {base}'s, paired: {over:.3f}", flush=True)
        rows.append({"variant": name, "forward_s": f, "gradient_s": g, "ratio": g / f, "over_base": over,
                     "forward_all": fwd[name], "gradient_all": grad[name]})
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
