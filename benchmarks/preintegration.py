"""What pre-integrated classification and jitter buy (issue: beyond the report).

1. Error against a ``post`` reference at f = 64 as a function of f, for
   ``post``, ``pre``/Goss and ``preintegrated``, on the thin-window torus
   (``scenes/iso.xml``) and the tilted layers (``scenes/layers.xml``): one chart,
   ``preintegration_error.png``.
2. Table build time and memory for resolutions 256 and 1024 (window TF and a
   6-point linear TF).
3. Banding: the correlation between neighbouring pixels of the error image
   (1: structured wood-grain rings, 0: noise) at f = 1 without and with
   jitter, on the smooth absorption scene, and RMSE at 16 spp.

    python benchmarks/preintegration.py [--res 96] [--json out.json] [--png out.png]
"""

from __future__ import annotations

import argparse
import json
import time

from common import add_variant, git_rev, machine

RATES = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--json", default="results-preintegration.json")
    ap.add_argument("--png", default="preintegration_error.png")
    add_variant(ap)
    args = ap.parse_args(argv)

    import numpy as np

    import rcq
    import rcq.scenes

    rcq.set_variant(args.variant)
    from rcq.analysis.plots import _plt
    from rcq.io.scene import load_scene, render
    from rcq.optics.transfer import LinearTF, WindowTF
    from rcq.volume.preintegrate import PreintegrationTable

    def rmse(a, b):
        return float(np.sqrt(np.mean((a - b) ** 2)))

    res = str(args.res)
    out = {"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "res": args.res}
    curves = {}
    for scene in ("iso.xml", "layers.xml"):
        path = rcq.scenes.path(scene)
        ref = render(load_scene(path, f="64", res=res))
        for label, order, interp in (("post", "post", "trilinear"), ("pre/Goss", "pre", "goss"),
                                     ("preintegrated", "preintegrated", "trilinear")):
            errs = []
            for f in RATES:
                s = load_scene(path, f=repr(f), res=res, order=order)
                s.integrator().set_options(interpolation=interp)
                errs.append(rmse(render(s), ref))
            curves[f"{scene} {label}"] = errs
            print(f"{scene:11s} {label:14s} " + " ".join(f"{e:.4f}" for e in errs))
    out["error_vs_f"] = {"rates": RATES, "curves": curves}

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, errs in curves.items():
        ax.loglog(RATES, errs, "o-" if "iso" in name else "s--", label=name)
    ax.set_xlabel("samples per voxel f")
    ax.set_ylabel("RMSE against post at f = 64")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.png, dpi=100)

    builds = []
    tfs = {"window": WindowTF(69.2, 70.8),
           "linear": LinearTF(np.c_[np.linspace(0, 200, 6), np.random.default_rng(0).uniform(0, 1, (6, 4))])}
    for kind, tf in tfs.items():
        for n in (256, 1024):
            PreintegrationTable(tf, 1.0, 189.0, n, 1.0)  # compile
            t = PreintegrationTable(tf, 1.0, 189.0, n, 1.0)
            builds.append({"tf": kind, "n": n, "seconds": t.build_seconds, "mib": t.bytes / 2**20})
            print(f"table {kind} {n}x{n}: {t.build_seconds:.3f} s, {t.bytes / 2**20:.0f} MiB")
    out["table_builds"] = builds

    absorb = rcq.scenes.path("absorb.xml")

    def img(jitter, spp, f=1.0):
        s = load_scene(absorb, res="64", spp=str(spp))
        s.integrator().set_options(jitter=jitter, samples_per_voxel=f, termination=0.0)
        return render(s, seed=1)

    def corr(err):
        e = err.mean(axis=-1)
        e = e - e.mean()
        num = (e[:, 1:] * e[:, :-1]).mean() + (e[1:, :] * e[:-1, :]).mean()
        return float(num / (2 * (e * e).mean() + 1e-30))

    ref1, ref16 = img(False, 1, 32.0), img(False, 16, 32.0)
    band = {
        "correlation_plain": corr(img(False, 1) - ref1), "correlation_jitter": corr(img(True, 1) - ref1),
        "rmse_16spp_plain": rmse(img(False, 16), ref16), "rmse_16spp_jitter": rmse(img(True, 16), ref16),
    }
    out["banding"] = band
    print("banding (error neighbour correlation) at f=1: plain {correlation_plain:.3f}, jitter "
          "{correlation_jitter:.3f}; RMSE at 16 spp: plain {rmse_16spp_plain:.2e}, jitter "
          "{rmse_16spp_jitter:.2e}".format(**band))
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
