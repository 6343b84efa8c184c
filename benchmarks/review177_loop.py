"""Where the march loop's instructions go: versions of the throughput render with one part removed, counted and timed.

The throughput scene (256^3, f = 2, post, unshaded, ``throughput.py``'s), each version its own cached kernel,
alternated frame by frame in one process (each round starts with the next version), paired medians of time per
sample over ``now``'s (the frame's, and the march kernel's own from Dr.Jit's kernel history); ``same`` is
``now`` again (A/A). With ``--dump DIR`` each version's march kernel IR is written there, to be counted by
``kernel_asm.py`` (LLVM 19 -O3, the march's loop), beside the plain Dr.Jit march's (``baseline.plain_march``)
and the lookup-only loop's.

Versions named ``probe_*`` change the image (they measure a part's cost, nothing to keep):

* ``no_counter``: ``count_samples`` off (the per-ray sample counter, which throughput.py keeps on);
* ``before``: ``rcq.march.march.LEAN`` off, the loop as before review177 (the segment's bounds computed again
  beside the read-ahead's, the TF's infinity guard, the optical depth's second clip and ``TAU_MAX`` clamp, the
  logarithm's special cases);
* ``probe_no_readahead``: ``READ_AHEAD`` off (the same image, one iteration's latency exposed);
* ``probe_no_tf``: the TF replaced by colour v, opacity v / 4;
* ``probe_no_log``: :math:`\\tau = \\alpha r` for :math:`-\\ln(1-\\alpha) r`;
* ``probe_no_kahan``: the four compensated sums plain;
* ``probe_no_exp``: :math:`T = \\max(1 - \\tau, 0)` for :math:`e^{-\\tau}`, the weight :math:`T_k - T_{k+1}`;
* ``probe_no_lookup``: the lookup replaced by the sphere's formula (no index arithmetic, no gathers).

    python review177_loop.py [--rounds 9] [--res 512] [--versions now same ...] [--dump DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

VERSIONS = ["now", "same", "before", "no_counter", "probe_no_readahead", "probe_no_tf", "probe_no_log",
            "probe_no_kahan", "probe_no_exp", "probe_no_lookup"]


def patches(version, renderer):
    """A context manager that makes the render ``version``."""
    import drjit as dr
    import mitsuba as mi

    import rcq.march.march as march
    import rcq.optics.composite.floating as floating
    from rcq.optics import opacity
    from rcq.optics.transfer import LinearTF

    stack = contextlib.ExitStack()

    def setattr_(obj, name, value):
        old = obj.__dict__[name] if isinstance(obj, type) else getattr(obj, name)  # (a staticmethod as itself)
        setattr(obj, name, value)
        stack.callback(setattr, obj, name, old)

    if version == "no_counter":
        setattr_(renderer, "count_samples", False)
    elif version == "before":
        setattr_(march, "LEAN", False)
    elif version == "probe_no_readahead":
        setattr_(march, "READ_AHEAD", False)
    elif version == "probe_no_tf":
        def finish(v, x_sel, c_sel, s_sel, finite=False):
            z = mi.Float(0.0)
            return mi.Color3f(v, v, v), 0.25 * v, mi.Color3f(z, z, z), z
        setattr_(LinearTF, "_finish", staticmethod(finish))
        setattr_(LinearTF, "eval_with_slopes", lambda self, v, finite=False: finish(v, None, None, None))
    elif version == "probe_no_log":
        setattr_(march, "neg_log1m", lambda a, clipped=False: a)
    elif version == "probe_no_kahan":
        def plain(s, err, x, zero=None):
            return s + x, err
        setattr_(floating, "kahan_add", plain)
    elif version == "probe_no_exp":
        def step(state, tau_k, color_k=None):
            tau = state.tau + tau_k
            T = dr.maximum(1.0 - tau, 0.0)
            C = state.C + (state.T - T) * color_k
            return floating.FrontToBack(tau, state.tau_err, C, state.C_err, T)
        setattr_(floating, "ftb_step", step)
    elif version == "probe_no_lookup":
        grid = renderer._grid
        lk = grid.lookup

        class Sphere:
            read_ahead = True

            def eval(self, p):
                q = [c - 0.5 for c in p]
                r2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
                return [dr.clip(1.0 - r2 / (0.42 * 0.42), 0.0, 1.0)]
        setattr_(grid, "lookup", Sphere())
        del lk
    del opacity
    return stack


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--f", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--versions", nargs="+", default=VERSIONS, choices=VERSIONS)
    ap.add_argument("--dump", default=None, help="write each version's march kernel IR here (and the plain march's)")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": args.f, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    renderer = scene.integrator().renderer
    renderer.count_samples = True

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    def grab(fn, path, label=None):
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            fn()
            hist = dr.kernel_history((dr.KernelType.JIT,))
        irs = [h.get("ir") for h in hist]
        irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
        if label:
            irs = [ir for ir in irs if label in ir]
        with open(path, "w") as fh:
            fh.write(max(irs, key=len))

    images, samples = {}, {}
    for v in args.versions:
        with patches(v, renderer):
            renderer.last_steps = None
            images[v] = np.array(frame())
            if args.dump:
                grab(frame, f"{args.dump}/{v}.ll", "rcq_march")
        samples[v] = float(dr.sum(renderer.last_steps)[0]) if renderer.last_steps is not None else None
    base = samples["now"]
    samples = {v: (s if s is not None else base) for v, s in samples.items()}
    if args.dump:
        from baseline import lookup_frame, march_frame

        from rcq.volume.lookup import DataLookup
        pm, _ = march_frame(sphere_density(128), args.res, 256)
        grab(pm, f"{args.dump}/plain_march.ll")
        lk, _ = lookup_frame(DataLookup(sphere_density(args.n), "float32"), args.res, 256)
        grab(lk, f"{args.dump}/lookup_only.ll")
    t = {v: [] for v in args.versions}
    kt = {v: [] for v in args.versions}  # the march kernel's own time (the frame's longest kernel)
    order = list(args.versions)
    for r in range(args.rounds):
        for v in order[r % len(order):] + order[:r % len(order)]:
            with patches(v, renderer):
                dr.kernel_history()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                    t0 = time.perf_counter()
                    frame()
                    t[v].append(time.perf_counter() - t0)
                    hist = dr.kernel_history((dr.KernelType.JIT,))
                kt[v].append(max(h.get("execution_time", 0.0) for h in hist) / 1e3)

    def paired(a, b, t=t):
        return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

    result = {"benchmark": "review177_loop", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "variant": args.variant, "res": args.res, "rounds": args.rounds,
              "samples": samples, "times_s": t, "kernel_times_s": kt,
              "time_over_now": {v: paired(v, "now") for v in args.versions},
              "kernel_time_over_now": {v: paired(v, "now", kt) for v in args.versions},
              "time_per_sample_over_now": {v: paired(v, "now") * base / samples[v] for v in args.versions},
              "image_equal_to_now": {v: bool(np.array_equal(images[v], images["now"])) for v in args.versions},
              "image_max_diff_to_now": {v: float(np.abs(images[v] - images["now"]).max()) for v in args.versions}}
    for v in args.versions:
        print(f"{v:20s} time/now {result['time_over_now'][v]:.3f} (kernel {result['kernel_time_over_now'][v]:.3f})  "
              f"per sample {result['time_per_sample_over_now'][v]:.3f}"
              f"  samples {samples[v] / 1e6:.2f} M  image equal {result['image_equal_to_now'][v]}"
              f" (max diff {result['image_max_diff_to_now'][v]:.2e})")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
