"""The linear TF's evaluation in the march kernel, by versions, in one process (review86, issue 19).

The throughput benchmark's scene (256^3, 512^2, f = 2, post, unshaded, the 5-point linear TF), rendered
alternately, frame by frame, with :meth:`rcq.optics.transfer.LinearTF.eval` swapped for versions of it, each
its own cached kernel:

* ``now``: the code as it is (the TF's 45 values as opaque scalars, a chain of 5 comparisons and 9 selects
  per point);
* ``lean_depth``: the optical depth -ln(1 - alpha) (:func:`rcq.optics.opacity.neg_log1m`) without its
  guards that no alpha in [0, 1] needs (``max(1 - a, 1e-38)``: a = 1 is replaced by the last select;
  ``min(tau, TAU_MAX)``: tau <= 16.7 for a < 1) and without its clip (the TF's alpha is clipped already);
  ``lean_depth_clip``: the same with the clip kept (both the same bits as ``now``);
* ``same``: ``now`` again (the same kernel: the harness's own spread, A/A);
* ``literal``: the same chain with the values as literals (not opaque: a TF edit would recompile the kernel,
  which issue 17 forbids; the bound on what the opaque values' registers cost);
* ``gather``: the segment's index counted by the 5 comparisons, its row (x, 4 values, 4 slopes) read by 9
  gathers from a table of K + 1 rows (bit for bit ``now``'s segment);
* ``gather_packet``: the same row read as one scalar and two 4-wide packets (``dr.gather(mi.Vector4f)``);
* ``hinge``: the prefix form c_0 + sum_k d_k max(v - x_k, 0) on v clamped to [x_0, x_K-1] (d_k the slope's
  change at point k: 4 fma per channel, no selects; not bit for bit, and its cancellation grows with
  the slopes times the data's magnitude);
* ``twice``: ``now`` and a second evaluation at another value added times 1e-30 (the same bits, the TF's
  work twice: its marginal cost, with the same samples taken);
* ``no_memory``: ``now`` with the grid's lookup replaced by the ripple-free sphere 1 - r^2/0.42^2 (clipped)
  computed from the point (no gathers, no index arithmetic, no interpolation; other images and samples:
  compare time per sample): the bound on what any layout of the data could gain;
* ``probe_noexp``: the transmittance's exponential e^-tau replaced by max(1 - tau, 0) (wrong; the same
  samples, as the termination tests tau): what the exponential's place on the sample's chain costs;
* ``probe_nolog``: -ln(1 - alpha) replaced by alpha (1 + alpha / 2) (wrong; other samples: compare time
  per sample): what the optical depth's logarithm costs;
* ``none``: no TF (opacity 0.5 clip(v), colour v): other opacities, so other samples are taken (fewer:
  compare time per sample, and with care: the rays' set-up is shared by fewer samples).

Reports per-round paired time ratios (median) against ``now``, the images' largest difference and the march
kernel's IR operation count per version.

    python benchmarks/tf_eval.py [--rounds 9] [--res 512] [--versions ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
from common import BENCH_TF, git_rev, machine, save_json, sphere_density, volume_scene

VERSIONS = ["now", "same", "probe_noexp", "probe_nolog", "literal", "lean_depth", "lean_depth_clip", "gather",
            "gather_packet", "hinge", "twice", "no_memory", "none"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--versions", nargs="*", default=VERSIONS, choices=VERSIONS)
    ap.add_argument("--json", default=None)
    ap.add_argument("--dump", default=None, help="write each version's march kernel IR into this folder")
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    from rcq.analysis.kernels import largest
    from rcq.backend import device_array
    from rcq.optics.transfer import LinearTF

    original = LinearTF.eval

    def rows(tf):
        pts = tf.points
        slopes = np.diff(pts[:, 1:], axis=0) / np.diff(pts[:, 0])[:, None]
        return pts, np.vstack([slopes, np.zeros((1, 4))])

    def literal(self, v):
        pts, slopes = rows(self)
        X, Cs, S = [float(x) for x in pts[:, 0]], pts[:, 1:].tolist(), slopes.tolist()
        x_sel, c_sel, s_sel = mi.Float(X[0]), [mi.Float(c) for c in Cs[0]], [mi.Float(0.0)] * 4
        for k in range(len(X)):
            m = v >= X[k]
            x_sel = dr.select(m, X[k], x_sel)
            for j in range(4):
                c_sel[j] = dr.select(m, Cs[k][j], c_sel[j])
                s_sel[j] = dr.select(m, S[k][j], s_sel[j])
        return LinearTF._finish(v, x_sel, c_sel, s_sel)[:2]

    def counted(self, v):
        pts, _ = rows(self)
        n = mi.UInt32(0)
        for x in pts[:, 0]:
            n += dr.select(v >= dr.opaque(mi.Float, float(x)), mi.UInt32(1), mi.UInt32(0))
        return n

    def table(self):
        pts, slopes = rows(self)
        K = pts.shape[0]
        x = np.r_[pts[0, 0], pts[:, 0]].astype(np.float32)
        c = np.vstack([pts[:1, 1:], pts[:, 1:]]).astype(np.float32)
        s = np.vstack([np.zeros((1, 4)), slopes]).astype(np.float32)
        return K, x, c, s

    def gather(self, v):
        K, x, c, s = table(self)
        n = counted(self, v)
        X = mi.Float(x)
        C = [mi.Float(c[:, j]) for j in range(4)]
        S = [mi.Float(s[:, j]) for j in range(4)]
        x_sel = dr.gather(mi.Float, X, n)
        return LinearTF._finish(v, x_sel, [dr.gather(mi.Float, C[j], n) for j in range(4)],
                                [dr.gather(mi.Float, S[j], n) for j in range(4)])[:2]

    def gather_packet(self, v):
        K, x, c, s = table(self)
        n = counted(self, v)
        X = mi.Float(x)
        T = device_array(mi.Float, np.hstack([c, s]).astype(np.float32).ravel())
        cs, ss = dr.gather(mi.Vector4f, T, 2 * n), dr.gather(mi.Vector4f, T, 2 * n + 1)
        return LinearTF._finish(v, dr.gather(mi.Float, X, n), [cs[j] for j in range(4)],
                                [ss[j] for j in range(4)])[:2]

    def hinge(self, v):
        pts, slopes = rows(self)
        K = pts.shape[0]
        op = lambda z: dr.opaque(mi.Float, float(z))  # noqa: E731
        X = [op(z) for z in pts[:, 0]]
        vc = dr.clip(v, X[0], X[-1])
        d = np.diff(np.vstack([np.zeros((1, 4)), slopes]), axis=0)  # d_k = s_k - s_(k-1)
        out = [op(c) for c in pts[0, 1:]]
        for k in range(K - 1):
            r = vc - X[k] if k == 0 else dr.maximum(vc - X[k], 0.0)
            out = [dr.fma(op(d[k, j]), r, out[j]) for j in range(4)]
        out = [dr.clip(o, 0.0, 1.0) for o in out]
        return mi.Color3f(out[0], out[1], out[2]), out[3]

    def none(self, v):
        a = dr.clip(v, 0.0, 1.0)
        return mi.Color3f(a, a, a), 0.5 * a

    def twice(self, v):
        c, a = original(self, v)
        c2, a2 = original(self, v * 0.999 + 1e-3)
        return mi.Color3f(*(dr.fma(c2[j], 1e-30, c[j]) for j in range(3))), dr.fma(a2, 1e-30, a)

    import rcq.march.march as march

    # (review177) the versions below replace the TF's eval and the optical depth of the loop before the lean one,
    # whose calls (eval(v, finite=True), neg_log1m(alpha, clipped=True)) they do not take: that loop is measured
    march.LEAN = False
    import rcq.optics.opacity as opacity

    def lean_depth(a, clip=False):
        if clip:
            a = dr.clip(a, 0.0, 1.0)
        p = dr.fma(a, 1.0 / 7.0, 1.0 / 6.0)
        for c in (1.0 / 5.0, 1.0 / 4.0, 1.0 / 3.0, 1.0 / 2.0, 1.0):
            p = dr.fma(a, p, c)
        tau = dr.select(a < opacity.LOG1P_SWITCH, a * p, -dr.log(1.0 - a))
        return dr.select(a >= 1.0, opacity.TAU_MAX, tau)

    import rcq.optics.composite.floating as fl

    ftb_step = fl.ftb_step

    def noexp_step(state, tau_k, color_k=None):
        tau_k = dr.minimum(tau_k, opacity.TAU_MAX)
        empty = tau_k == 0.0
        tau, tau_err = fl.kahan_add(state.tau, state.tau_err, tau_k, empty)
        T = dr.maximum(1.0 - tau, 0.0)
        C, C_err = fl.kahan_add(state.C, state.C_err, fl.ftb_weight(state.T, T, tau_k) * color_k, empty)
        return fl.FrontToBack(tau, tau_err, C, C_err, T)

    depth_of = {"probe_nolog": lambda a: dr.clip(a, 0.0, 1.0) * dr.fma(dr.clip(a, 0.0, 1.0), 0.5, 1.0),
                "lean_depth": lean_depth, "lean_depth_clip": lambda a: lean_depth(a, True)}
    impl = {"twice": twice, "now": original, "literal": literal, "gather": gather, "gather_packet": gather_packet,
            "hinge": hinge, "none": none}

    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    renderer = scene.integrator().renderer
    renderer.count_samples = True

    def sphere(p):
        c = p - 0.5
        return [dr.clip(1.0 - dr.squared_norm(c) * (1.0 / 0.42**2), 0.0, 1.0)]

    def use(version):
        lookup = getattr(renderer, "_grid", None) and renderer._grid.lookup  # (built by the first render: now's)
        if version == "no_memory":
            lookup.eval = sphere
        elif lookup:
            lookup.__dict__.pop("eval", None)
        LinearTF.eval = impl.get(version, original)
        march.neg_log1m = depth_of.get(version, opacity.neg_log1m)
        fl.ftb_step = noexp_step if version == "probe_noexp" else ftb_step

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    versions = args.versions if "now" in args.versions else ["now"] + args.versions
    images, ops, samples_of = {}, {}, {}
    for v in versions:
        use(v)
        frame()  # compile
        images[v] = np.array(frame())
        ops[v] = largest(frame)["operation_count"]
        samples_of[v] = float(dr.sum(renderer.last_steps)[0])
        if args.dump:
            dr.kernel_history()
            with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
                frame()
                hist = dr.kernel_history((dr.KernelType.JIT,))
            irs = [h.get("ir") for h in hist]
            irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
            with open(f"{args.dump}/{v}.ll", "w") as fh:
                fh.write(max((ir for ir in irs if "rcq_march" in ir), key=len))
    samples = samples_of["now"]
    t = {v: [] for v in versions}
    for _ in range(args.rounds):
        for v in versions:
            use(v)
            t0 = time.perf_counter()
            frame()
            t[v].append(time.perf_counter() - t0)
    use("now")
    restored = bool(np.array_equal(np.array(frame()), images["now"]))  # the swaps undone: now's image again

    def paired(a, b):
        return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

    result = {
        "benchmark": "tf_eval", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(), "commit": git_rev(),
        "grid": args.n, "image": args.res, "samples": samples, "times_s": t,
        "frame_s": {v: statistics.median(t[v]) for v in versions},
        "msamples_per_s": {v: samples_of[v] / statistics.median(t[v]) / 1e6 for v in versions},
        "time_over_now": {v: paired(v, "now") for v in versions},
        "samples_per_version": samples_of,
        "time_per_sample_over_now": {v: paired(v, "now") * samples / samples_of[v] for v in versions},
        "kernel_operations": ops,
        "restored": restored,
        "image_max_diff_to_now": {v: float(np.abs(images[v] - images["now"]).max()) for v in versions},
    }
    print(f"{samples / 1e6:.1f} M samples per frame, {args.rounds} alternating rounds; time / now's (paired "
          "median): " + ", ".join(f"{v} {result['time_over_now'][v]:.3f}" for v in versions)
          + "; per sample: " + ", ".join(f"{v} {result['time_per_sample_over_now'][v]:.3f}" for v in versions)
          + "; M samples/s: " + ", ".join(f"{v} {result['msamples_per_s'][v]:.0f}" for v in versions)
          + "; kernel operations: " + ", ".join(f"{v} {ops[v]}" for v in versions)
          + "; image max diff to now: " + ", ".join(f"{v} {result['image_max_diff_to_now'][v]:.2g}"
                                                    for v in versions))
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
