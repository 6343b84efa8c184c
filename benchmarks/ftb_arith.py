"""The per-sample arithmetic of float front-to-back compositing, before and after review75, in one process.

The throughput benchmark's scene (256^3, 512^2, f = 2, post, unshaded, linear TF), rendered alternately,
frame by frame, by versions of the compositing step, each its own cached kernel:

* ``before``: the step as it was before review75 (two exponentials per sample: T = e^-tau and 1 - e^-tau_k;
  a zero test per Kahan sum), copied here;
* ``now``: the code as it is (T carried in the state, w_k = T_k - T_{k+1} from tau_k = 1/16 on: one
  exponential; one zero mask shared by the four sums);
* ``--extra``, experiments not kept: ``lean_log`` / ``lean_exp``: ``now`` with Dr.Jit's own float32 log
  (in the TF's optical depth) or exp (in the step) written out without the branches for arguments the march
  never sees (0, inf, negatives, denormals; overflow), equal to ``dr.log`` / ``dr.exp`` bit for bit there;
  ``branch_log``: the optical depth's log in a ``dr.if_stmt`` (skipped where a packet's opacities are all
  below 1/16); ``plain_colour``: the colour summed without compensation (less accurate: what the three
  Kahan sums cost).

Reports per-round paired time ratios (median) against ``before``, the images' largest difference, and the
march kernel's IR operation count (Dr.Jit's kernel history) per version.

    python benchmarks/ftb_arith.py [--rounds 9] [--res 512] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
from common import BENCH_TF, git_rev, machine, save_json, sphere_density, volume_scene

# Dr.Jit's float32 log and exp (Cephes, include/drjit/math.h), written out for the march's arguments
# (checked bit for bit against dr.log / dr.exp in tests/test_review75.py)
_LOG_P = (3.3333331174e-1, -2.4999993993e-1, 2.0000714765e-1, -1.6668057665e-1, 1.4249322787e-1,
          -1.2420140846e-1, 1.1676998740e-1, -1.1514610310e-1, 7.0376836292e-2)
_EXP_P = (5.0000001201e-1, 1.6666665459e-1, 4.1665795894e-2, 8.3334519073e-3, 1.3981999507e-3, 1.9875691500e-4)


def log_positive(x):
    r"""``dr.log(x)`` for float32 x in :math:`[2^{-126}, \infty)` (positive normal numbers) and NaN, bit for
    bit, without ``dr.log``'s cases for 0, +inf, negative numbers and denormals (a NaN stays NaN; 0, inf and
    denormals give a wrong finite value). :math:`x = m\,2^{e+1}`, :math:`m \in [1/2, 1)`; where
    :math:`m \ge 1/\sqrt 2`, :math:`\ln x = \ln m + (e+1)\ln 2`, else :math:`\ln 2m + e \ln 2`, with
    :math:`\ln(1+u) = u - u^2/2 + u^3 P(u)` and :math:`\ln 2` in two parts."""
    bits = dr.reinterpret_array(dr.uint32_array_t(x), x)
    m = dr.reinterpret_array(type(x), (bits & 0x807FFFFF) | 0x3F000000)
    e = type(x)(dr.int32_array_t(x)(bits >> 23) - 127)
    big = m >= 0.7071067811865476
    e = dr.select(big, e + 1.0, e)
    u = m + (dr.select(big, 0.0, m) - 1.0)
    u2 = u * u
    u4 = u2 * u2
    c = _LOG_P
    r = [dr.fma(u, c[2 * i + 1], c[2 * i]) for i in range(4)]  # Estrin's scheme, as Dr.Jit's
    y = dr.fma(u4 * u4, c[8], dr.fma(u4, dr.fma(u2, r[3], r[2]), dr.fma(u2, r[1], r[0])))
    y = dr.fma(e, -2.121944400546905827679e-4, y * (u * u2))
    return dr.fma(e, 0.693359375, u + dr.fma(-0.5, u2, y)) + (x - x)  # (x - x: a NaN stays NaN)


def exp_nonpositive(x):
    r"""``dr.exp(x)`` for float32 :math:`x \le 0` (and -inf, NaN), bit for bit, without ``dr.exp``'s overflow
    case (x above 88.38). :math:`e^x = e^y\,2^n`, :math:`n = \lfloor x/\ln 2 + 1/2\rfloor`, y = x - n ln 2
    in two parts, :math:`e^y = 1 + y + y^2 P(y)`; below -88.38 the result is 0."""
    n = dr.floor(dr.fma(1.4426950408889634, x, 0.5))
    y = dr.fma(n, 2.12194440e-4, dr.fma(n, -0.693359375, x))
    y2 = y * y
    c = _EXP_P
    r = [dr.fma(y, c[2 * i + 1], c[2 * i]) for i in range(3)]
    z = dr.fma(dr.fma(y2 * y2, r[2], dr.fma(y2, r[1], r[0])), y2, y + 1.0)
    scale = dr.reinterpret_array(type(x), (dr.int32_array_t(x)(n) + 127) << 23)
    return dr.select(x < -88.3762588501, 0.0, z * scale)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--json", default=None)
    ap.add_argument("--extra", nargs="*", default=[], choices=["lean_log", "lean_exp", "branch_log", "plain_colour"],
                    help="also the experiments (not kept): now with the lean log, with the lean exp")
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    import rcq.optics.composite.floating as fl
    import rcq.optics.opacity as op
    from rcq.analysis.kernels import largest

    def before_step(state, tau_k, color_k=None):
        """floating.ftb_step before review75 (with colour), on a state whose T is None."""
        def kahan(s, err, x):
            y = x - err
            t = s + y
            zero = x == 0.0
            return dr.select(zero, s, t), dr.select(zero, err, (t - s) - y)

        def one_minus_exp(tau):
            t = dr.maximum(tau, 0.0)
            return dr.select(t < op.EXPM1_SWITCH, op.one_minus_exp_series(t), 1.0 - dr.exp(-t))

        tau_k = dr.minimum(tau_k, op.TAU_MAX)
        weight = dr.exp(-state.tau) * one_minus_exp(tau_k)
        C, C_err = kahan(state.C, state.C_err, weight * color_k)
        tau, tau_err = kahan(state.tau, state.tau_err, tau_k)
        return fl.FrontToBack(tau, tau_err, C, C_err)

    def lean_neg_log1m(a):
        """op.neg_log1m with log_positive (1 - a >= 2^-24 for a < 1; a = 1 is replaced by the select)."""
        a = dr.clip(a, 0.0, 1.0)
        p = a * (1.0 / 7.0) + 1.0 / 6.0
        for c in (1.0 / 5.0, 1.0 / 4.0, 1.0 / 3.0, 1.0 / 2.0, 1.0):
            p = dr.fma(a, p, c)
        tau = dr.select(a < op.LOG1P_SWITCH, a * p, -log_positive(dr.maximum(1.0 - a, 2.0**-126)))
        return dr.select(a >= 1.0, op.TAU_MAX, dr.minimum(tau, op.TAU_MAX))

    def lean_exp_step(state, tau_k, color_k=None):
        """fl.ftb_step (with colour) with exp_nonpositive for T."""
        tau_k = dr.minimum(tau_k, op.TAU_MAX)
        empty = tau_k == 0.0
        tau, tau_err = fl.kahan_add(state.tau, state.tau_err, tau_k, empty)
        T = exp_nonpositive(-tau)
        C, C_err = fl.kahan_add(state.C, state.C_err, fl.ftb_weight(state.T, T, tau_k) * color_k, empty)
        return fl.FrontToBack(tau, tau_err, C, C_err, T)

    def branch_neg_log1m(a):
        """op.neg_log1m with the log in a branch: not evaluated where every lane of a packet is below 1/16."""
        a = dr.clip(a, 0.0, 1.0)
        p = a * (1.0 / 7.0) + 1.0 / 6.0
        for c in (1.0 / 5.0, 1.0 / 4.0, 1.0 / 3.0, 1.0 / 2.0, 1.0):
            p = dr.fma(a, p, c)
        big = a >= op.LOG1P_SWITCH
        tau = dr.if_stmt((a, p), big, lambda a, p: -dr.log(dr.maximum(1.0 - a, 1e-38)), lambda a, p: a * p)
        return dr.select(a >= 1.0, op.TAU_MAX, dr.minimum(tau, op.TAU_MAX))

    def plain_colour_step(state, tau_k, color_k=None):
        """fl.ftb_step (with colour) summing C without compensation (what the colours' Kahan sums cost)."""
        tau_k = dr.minimum(tau_k, op.TAU_MAX)
        empty = tau_k == 0.0
        tau, tau_err = fl.kahan_add(state.tau, state.tau_err, tau_k, empty)
        T = dr.exp(-tau)
        C = state.C + fl.ftb_weight(state.T, T, tau_k) * color_k
        return fl.FrontToBack(tau, tau_err, C, state.C_err, T)

    import rcq.march.march as march

    # (review177) the versions below replace the TF's eval and the optical depth of the loop before the lean one,
    # whose calls (eval(v, finite=True), neg_log1m(alpha, clipped=True)) they do not take: that loop is measured
    march.LEAN = False

    originals = (fl.FloatFrontToBack.init, fl.FloatFrontToBack.step, march.neg_log1m)

    def use(version):
        fl.FloatFrontToBack.init, fl.FloatFrontToBack.step, march.neg_log1m = originals
        if version == "before":
            fl.FloatFrontToBack.init = lambda self, n, background=None: fl.FrontToBack(  # T None
                dr.zeros(mi.Float, n), dr.zeros(mi.Float, n), dr.zeros(mi.Color3f, n), dr.zeros(mi.Color3f, n))
            fl.FloatFrontToBack.step = lambda self, state, tau, color, alpha=None: before_step(state, tau, color)
        elif version == "lean_log":
            march.neg_log1m = lean_neg_log1m
        elif version == "branch_log":
            march.neg_log1m = branch_neg_log1m
        elif version == "plain_colour":
            fl.FloatFrontToBack.step = lambda self, state, tau, color, alpha=None: plain_colour_step(state, tau, color)
        elif version == "lean_exp":
            fl.FloatFrontToBack.step = lambda self, state, tau, color, alpha=None: lean_exp_step(state, tau, color)

    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scene = mi.load_dict(volume_scene(data, res=args.res, integrator=integ))
    renderer = scene.integrator().renderer
    renderer.count_samples = True

    def frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    versions = ["before", "now"] + args.extra
    images, ops = {}, {}
    for v in versions:
        use(v)
        frame()  # compile
        images[v] = np.array(frame())
        ops[v] = largest(frame)["operation_count"]
    samples = float(dr.sum(renderer.last_steps)[0])
    t = {v: [] for v in versions}
    for _ in range(args.rounds):
        for v in versions:
            use(v)
            t0 = time.perf_counter()
            frame()
            t[v].append(time.perf_counter() - t0)
    use("now")

    def paired(a, b):
        return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

    result = {
        "benchmark": "ftb_arith", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(), "commit": git_rev(),
        "grid": args.n, "image": args.res, "samples": samples, "times_s": t,
        "frame_s": {v: statistics.median(t[v]) for v in versions},
        "msamples_per_s": {v: samples / statistics.median(t[v]) / 1e6 for v in versions},
        "time_over_before": {v: paired(v, "before") for v in versions},
        "kernel_operations": ops,
        "image_max_diff_to_before": {v: float(np.abs(images[v] - images["before"]).max()) for v in versions},
    }
    print(f"{samples / 1e6:.1f} M samples per frame, {args.rounds} alternating rounds; time / before's (paired "
          "median): " + ", ".join(f"{v} {result['time_over_before'][v]:.3f}" for v in versions)
          + "; M samples/s: " + ", ".join(f"{v} {result['msamples_per_s'][v]:.0f}" for v in versions)
          + "; kernel operations: " + ", ".join(f"{v} {ops[v]}" for v in versions)
          + "; image max diff to before: " + ", ".join(f"{v} {result['image_max_diff_to_before'][v]:.2g}"
                                                      for v in versions))
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
