"""The TF's register pressure in the throughput loop (review286, issue 19): the linear TF's 45 opaque numbers
(5 points' positions, colours and opacities, slopes) selected by chains against the same numbers gathered by the
sample's piece index from a small array, each version's march kernel's LLVM IR (``--dump DIR``, counted by
``review274_ir.py`` and ``kernel_asm.py``) and its frame alternated in one process with the lookup-only trilinear
loop and the plain Dr.Jit march (``baseline.py``), issue 19's two yardsticks.

Versions: ``default`` (the chains, ``kernel_tf="parameter"``), ``same`` (``default`` again: A/A), ``literal``
(``kernel_tf="literal"``); patched over :meth:`rcq.optics.transfer.LinearTF.eval_with_slopes` (tried, not in rcq):
the piece index n (a chain of 5 compares against the 5 opaque positions, the position itself selected by the same
masks) then ``scalar`` (8 gathers, one per channel's base and slope, from arrays of K + 1 pieces), ``packet8`` (one
packet gather of the 8), ``packet16`` (one packet of 16 floats: the position too, padded), ``gather_s`` /
``gather_c`` (the slopes / the bases as a packet of 4, the others by chains); ``lerp`` and ``lerp_div`` (30 and 25
numbers, not the same bits); and ``dedup``: :data:`rcq.optics.transfer.SHARE_EQUAL_NUMBERS` on (equal numbers one
opaque value). ``--tf distinct``: a TF whose numbers are distinct but for its zeros.

The throughput scene: 256^3, 512^2, f = 2, post, unshaded (``throughput.py``'s); every round starts with the next
version; paired medians over ``default``; images compared bit for bit with ``default``'s.

    PYTHONPATH=.. python review286_body.py [--rounds 15] [--versions ...] [--dump DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

SWITCHES = {"default": {}, "same": {}, "literal": {"literal": True},
            "scalar": {"mode": "scalar"}, "packet8": {"mode": "packet8"},
            "packet16": {"mode": "packet16"}, "gather_s": {"mode": "gather_s"},
            "gather_c": {"mode": "gather_c"}, "lerp": {"mode": "lerp"}, "lerp_div": {"mode": "lerp_div"},
            "dedup": {"SHARE_EQUAL_NUMBERS": True}}
VERSIONS = list(SWITCHES)


# -- the tried evaluations (review286), each patched over LinearTF.eval_with_slopes for its version ----------------
# (each the opaque chain's path only: K of 2 to SEARCH_FROM - 1 points, not literal; colours and opacities as
# eval_with_slopes returns them, its slopes where the march would not read them left as the chain's or None)


def _rows(pts, slopes):
    """(K + 1, 9) float32: row n = the numbers the chain selects when n of the K positions are <= v (position,
    colour and opacity, slopes); row 0 (below the first point, or NaN): the first point's, slopes 0."""
    import numpy as np

    K = pts.shape[0]
    rows = np.zeros((K + 1, 9))
    rows[0, 0], rows[0, 1:5] = pts[0, 0], pts[0, 1:]
    rows[1:, 0], rows[1:, 1:5], rows[1:, 5:] = pts[:, 0], pts[:, 1:], slopes
    return rows.astype(np.float32)


def _count(v, X):
    """(n, x_sel): n = how many of the positions X are <= v (one select chain of integers on the piece's masks),
    the position selected by the same masks (the chain's own x_sel)."""
    import drjit as dr
    import mitsuba as mi

    n, x_sel = mi.UInt32(0), X[0]
    for k, xk in enumerate(X):
        m = v >= xk
        n = dr.select(m, mi.UInt32(k + 1), n)
        x_sel = dr.select(m, xk, x_sel)
    return n, x_sel


def eval_gathered(tf, v, finite, mode, cache):
    """``scalar``: 8 gathers, one per channel's base and slope, from arrays of K + 1 pieces by n;
    ``packet8``: one packet gather of the 8; ``packet16``: one of 16 (the position too, padded);
    ``gather_s`` / ``gather_c``: the slopes / the bases in one packet of 4, the other four by chains."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from rcq.backend import device_array

    pts, K = tf.points, tf.points.shape[0]
    key = (id(tf), mode)
    if key not in cache:
        slopes = np.vstack([np.diff(pts[:, 1:], axis=0) / np.diff(pts[:, 0])[:, None], np.zeros((1, 4))])
        rows = _rows(pts, slopes)
        X = [dr.opaque(mi.Float, float(x)) for x in pts[:, 0]]
        if mode == "scalar":
            table = [device_array(mi.Float, rows[:, j].copy()) for j in range(9)]
        elif mode == "packet8":
            table = device_array(mi.Float, rows[:, 1:].ravel())
        elif mode == "packet16":
            pad = np.zeros((K + 1, 16), np.float32)
            pad[:, :9] = rows
            table = device_array(mi.Float, pad.ravel())
        else:
            cols, other = (slice(5, 9), slice(1, 5)) if mode == "gather_s" else (slice(1, 5), slice(5, 9))
            table = ([[dr.opaque(mi.Float, float(c)) for c in row] for row in rows[:, other]],
                     device_array(mi.Float, rows[:, cols].ravel()))
        cache[key] = (tf, X, table)
    _, X, table = cache[key]
    n, x_sel = _count(v, X)
    if mode == "scalar":
        g = [dr.gather(mi.Float, table[j], n) for j in range(1, 9)]
    elif mode in ("packet8", "packet16"):
        a = dr.gather(mi.ArrayXf, table, n, shape=(8 if mode == "packet8" else 16, dr.width(n)))
        if mode == "packet16":
            x_sel, a = a[0], [a[j] for j in range(1, 9)]
        g = [a[j] for j in range(8)]
    else:
        chain, arr = table
        ch = list(chain[0])
        for k in range(K):
            m = v >= X[k]
            ch = [dr.select(m, chain[k + 1][j], ch[j]) for j in range(4)]
        gv = dr.gather(mi.Vector4f, arr, n)
        g = ch + [gv[j] for j in range(4)] if mode == "gather_s" else [gv[j] for j in range(4)] + ch
    return tf._finish(v, x_sel, g[:4], g[4:], finite)


def eval_lerp(tf, v, finite, cache, divide=False):
    """Not the same bits: each channel as fma(t, c_k+1 - c_k, c_k), t = (v - x_k) / w_k by the piece's 1/w_k
    (0 on the flat pieces), c_k and c_k+1 selected from the same 20 numbers: 30 numbers, not 45. ``divide``
    (``lerp_div``): t = (v - x_k) / (x_k+1 - x_k), x_k+1 selected from the positions: 25 numbers, a division."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from rcq.optics.clamp import clip_of

    pts, K = tf.points, tf.points.shape[0]
    key = (id(tf), "lerp")
    if key not in cache:
        x32 = pts[:, 0].astype(np.float32).astype(np.float64)
        w = np.r_[1.0 / np.diff(x32), 0.0]
        cache[key] = (tf, [dr.opaque(mi.Float, float(x)) for x in pts[:, 0]],
                      [[dr.opaque(mi.Float, float(c)) for c in row] for row in pts[:, 1:]],
                      [dr.opaque(mi.Float, float(q)) for q in w])
    _, X, Cs, W = cache[key]
    x_sel, c_sel, n_sel, w_sel = X[0], list(Cs[0]), list(Cs[0]), mi.Float(0.0)
    for k in range(K):
        m = v >= X[k]
        x_sel, w_sel = dr.select(m, X[k], x_sel), dr.select(m, W[k], w_sel)
        c_sel = [dr.select(m, Cs[k][j], c_sel[j]) for j in range(4)]
        n_sel = [dr.select(m, Cs[min(k + 1, K - 1)][j], n_sel[j]) for j in range(4)]
    dv = v - x_sel if finite else dr.select(dr.isinf(v), 0.0, v - x_sel)
    t = dv * w_sel
    if divide:
        xn_sel = X[0]
        for k in range(K):
            xn_sel = dr.select(v >= X[k], X[min(k + 1, K - 1)], xn_sel)
        span = xn_sel - x_sel
        t = dr.select(span > 0.0, dv / dr.select(span > 0.0, span, 1.0), 0.0)
    out = [clip_of(dr.fma(t, n_sel[j] - c_sel[j], c_sel[j]), 0.0, 1.0) for j in range(4)]
    return mi.Color3f(out[0], out[1], out[2]), out[3], None, None


def patched_eval(mode, original, cache):
    """LinearTF.eval_with_slopes with ``mode``'s evaluation on the opaque chain's path, ``original`` elsewhere."""
    from rcq.optics import transfer

    def eval_with_slopes(self, v, finite=False, literal=False):
        K = self.points.shape[0]
        if literal or K == 1 or K >= transfer.SEARCH_FROM:
            return original(self, v, finite, literal)
        if mode in ("lerp", "lerp_div"):
            return eval_lerp(self, v, finite, cache, divide=mode == "lerp_div")
        return eval_gathered(self, v, finite, mode, cache)

    return eval_with_slopes


#: ``bench``: throughput.py's TF (its 45 numbers hold 21 distinct float32 values: 0, 1, 2 repeat);
#: ``distinct``: 5 points whose positions, colours, opacities and slopes are distinct but for the opacity 0 of
#: the first point and the zero slopes past the last
TFS = {"bench": BENCH_TF,
       "distinct": "0.02 0.05 0.11 0.16 0; 0.17 0.26 0.34 0.81 0.03; 0.48 0.88 0.61 0.37 0.12; "
                   "0.83 0.97 0.93 0.69 0.44; 1.0 0.99 0.985 0.96 0.66"}


@contextlib.contextmanager
def version(v):
    """Version ``v``'s evaluation patched over :meth:`rcq.optics.transfer.LinearTF.eval_with_slopes`, or its
    switch set, restored after (``literal`` is a scene of its own)."""
    from rcq.optics import transfer
    from rcq.optics.transfer import LinearTF

    mode = SWITCHES[v].get("mode")
    original, shared = LinearTF.eval_with_slopes, transfer.SHARE_EQUAL_NUMBERS
    if mode:
        LinearTF.eval_with_slopes = patched_eval(mode, original, _CACHE)
    transfer.SHARE_EQUAL_NUMBERS = SWITCHES[v].get("SHARE_EQUAL_NUMBERS", shared)
    try:
        yield
    finally:
        LinearTF.eval_with_slopes, transfer.SHARE_EQUAL_NUMBERS = original, shared


_CACHE: dict = {}  # each TF's opaque numbers and tables per mode, made once (as transfer.CACHE_OPAQUE does)

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--versions", nargs="+", default=VERSIONS, choices=list(SWITCHES))
    ap.add_argument("--dump", default=None, help="write each march kernel's LLVM IR here")
    ap.add_argument("--no-time", action="store_true")
    ap.add_argument("--tf", default="bench", choices=list(TFS), help="the TF: the benchmark's (21 distinct numbers "
                    "of 45) or one whose numbers are all distinct but for its structural zeros")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    versions = list(dict.fromkeys(["default", *args.versions]))
    load = [open("/proc/loadavg").read().split()[:3]]
    result = {"benchmark": "review286_body", "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine(),
              "commit": git_rev(), "variant": args.variant, "versions": versions, "rounds": args.rounds,
              "tf": TFS[args.tf]}
    data = sphere_density(args.n)
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": TFS[args.tf],
             "order": "post", "interpolation": "trilinear", "shading": "none"}
    scenes = {k: mi.load_dict(volume_scene(data, res=args.res, integrator={**integ, "kernel_tf": k}))
              for k in ("parameter", "literal")}

    def scene_of(v):
        return scenes["literal" if SWITCHES[v].get("literal") else "parameter"]

    def frame(v):
        with version(v):
            img = mi.render(scene_of(v), spp=1)
            dr.eval(img)
            dr.sync_thread()
        return img

    def grab(fn, path, key=None):
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            fn()
            hist = dr.kernel_history((dr.KernelType.JIT,))
        irs = [h.get("ir") for h in hist]
        irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
        irs = [ir for ir in irs if key is None or key in ir]
        with open(path, "w") as fh:
            fh.write(max(irs, key=len))

    images, samples = {}, {}
    for v in versions:
        r = scene_of(v).integrator().renderer
        r.count_samples = True
        with version(v):
            images[v] = np.array(frame(v))
            samples[v] = float(dr.sum(r.last_steps)[0])
        r.count_samples = False
    result["samples"] = samples
    result["image_equal_to_default"] = {v: bool(np.array_equal(images[v].view(np.uint32),
                                                               images["default"].view(np.uint32)))
                                        for v in versions}
    result["max_abs_diff_to_default"] = {v: float(np.abs(images[v] - images["default"]).max()) for v in versions}
    result["samples_equal_to_default"] = {v: samples[v] == samples["default"] for v in versions}
    print("images equal (bits) to default's:", result["image_equal_to_default"])
    print("largest |difference| from default's image:", result["max_abs_diff_to_default"],
          "samples equal:", result["samples_equal_to_default"])
    from baseline import lookup_frame, march_frame

    from rcq.volume.lookup import DataLookup

    lookup_only, lookup_samples = lookup_frame(DataLookup(sphere_density(args.n), "float32"), args.res, 256)
    plain, base_samples = march_frame(sphere_density(128), args.res, 256)
    lookup_only()
    plain()
    if args.dump:
        for v in versions:
            grab(lambda v=v: frame(v), f"{args.dump}/rcq_{v}.ll", "rcq_march")
    if not args.no_time:
        runs = {v: (lambda v=v: frame(v)) for v in versions}
        runs["lookup_only"], runs["plain_march"] = lookup_only, plain
        names = list(runs)
        t = {k: [] for k in names}
        cpu = {k: [] for k in names}
        for r in range(args.rounds):
            for k in names[r % len(names):] + names[:r % len(names)]:
                c0, t0 = time.process_time(), time.perf_counter()
                runs[k]()
                t[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
            load.append(open("/proc/loadavg").read().split()[:3])

        def paired(a, b, t=t):
            return statistics.median([x / y for x, y in zip(t[a], t[b], strict=True)])

        # (the process's CPU time, every thread's: at a load above the 2 cores, a frame's wall time holds the
        # other jobs' time slices, its CPU time less so; both are reported)
        result["cpu_s"] = cpu
        result["cpu_time_over_default"] = {v: paired(v, "default", cpu) for v in versions}

        result["times_s"] = t
        result["msamples_per_s"] = {v: samples[v] / statistics.median(t[v]) / 1e6 for v in versions}
        result["time_over_default"] = {v: paired(v, "default") for v in versions}
        result["vs_lookup_only"] = {v: paired("lookup_only", v) * samples[v] / lookup_samples for v in versions}
        result["vs_plain_march"] = {v: paired("plain_march", v) * samples[v] / base_samples for v in versions}
        result["lookup_only_msamples_per_s"] = lookup_samples / statistics.median(t["lookup_only"]) / 1e6
        result["plain_march_msamples_per_s"] = base_samples / statistics.median(t["plain_march"]) / 1e6
        print(f"lookup-only {result['lookup_only_msamples_per_s']:.0f} M/s, plain march "
              f"{result['plain_march_msamples_per_s']:.0f} M/s")
        for v in versions:
            print(f"{v:15s} time/default {result['time_over_default'][v]:.3f} (cpu "
                  f"{result['cpu_time_over_default'][v]:.3f})  "
                  f"{result['msamples_per_s'][v]:.0f} M/s  /lookup-only {result['vs_lookup_only'][v]:.3f}  "
                  f"/plain march {result['vs_plain_march'][v]:.3f}")
    result["load"] = load
    print("load", load[0], "->", load[-1])
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
