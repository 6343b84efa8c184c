"""TF reconstruction from images (DiffDVR's experiment) on a real scan.

The MNI152 T1 template (scenes/mni.xml, 197 x 233 x 189, from nilearn's
wheel) with its T1 TF resampled to 64 evenly spaced control points (the
known TF) is rendered from 8 views around it (elevation 25 degrees, 30
degrees fov); from a flat start (every colour 0.5 grey, every opacity
0.05) the 64 colours and opacities are fitted with Adam (``mi.ad.Adam``,
one step per iteration on the gradient summed over the views) through
``mi.render(scene, params)`` and ``dr.backward``. Reported against the
iteration: the image loss (MSE), PSNR, FLIP (``flip-evaluator``, every
``--eval-every`` iterations), the TF's error (RMS of the opacity and of the
premultiplied colour over the value range, and weighted by the scan's
histogram: see :func:`rcq.analysis.fit.tf_error`), and the seconds per
iteration.

The anchor's size (8 views at 256^2, 200 iterations):

    python benchmarks/tf_reconstruction.py --res 256 --iterations 200

The default is smaller (128^2, 60 iterations) for a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from common import add_variant, git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128, help="image size (anchor: 256)")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=60, help="(anchor: 200)")
    ap.add_argument("--entries", type=int, default=64, help="control points of the TF")
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--shading", default="phong", choices=("none", "phong"))
    ap.add_argument("--eval-every", type=int, default=10)
    ap.add_argument("--json", default="results-tf-reconstruction.json")
    ap.add_argument("--figure", default="tf_reconstruction.png")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading=args.shading)
    integ = scene.integrator()
    truth = fit.resample_tf(integ.options.tf.points, args.entries)
    integ.set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in truth))
    truth = np.array(integ.options.tf.points)
    sensors = fit.orbit_sensors(args.views, args.res, radius=3.9, elevation=25.0, fov=30.0)
    data = np.array(mi.traverse(scene)[fit.find_key(mi.traverse(scene), "sigma_t.data")])[..., 0]
    t0 = time.perf_counter()
    targets = fit.render_views(scene, sensors, spp=max(args.spp, 4))
    t_target = time.perf_counter() - t0
    print(f"{args.views} targets at {args.res}^2 in {t_target:.1f} s")
    tf_errs = []

    def evaluate(_params):
        e = fit.tf_error(integ.options.tf.points, truth, data)
        tf_errs.append(e)
        return e["color_hist"]

    fit.set_flat_tf(scene, 0.5, 0.05)
    start = np.array(integ.options.tf.points)
    keys = fit.tf_keys(scene)
    res = fit.fit_parameters(scene, targets, keys, sensors=sensors, iterations=args.iterations, lr=args.lr,
                             spp=args.spp, bounds={k: (0.0, 1.0) for k in keys}, flip_every=args.eval_every,
                             evaluate=evaluate, progress=None)
    fitted = np.array(integ.options.tf.points)
    spi = res.seconds_per_iteration()
    final_flip = res.flip[-1][1]
    print(f"loss {res.loss[0]:.3g} -> {res.loss[-1]:.3g} ({res.loss[0] / res.loss[-1]:.0f}x), PSNR "
          f"{res.psnr_db[0]:.1f} -> {res.psnr_db[-1]:.1f} dB, FLIP {res.flip[0][1]:.3f} -> {final_flip:.3f}, "
          f"TF error (histogram-weighted premultiplied colour) {tf_errs[0]['color_hist']:.4f} -> "
          f"{tf_errs[-1]['color_hist']:.4f}, opacity {tf_errs[0]['alpha_hist']:.4f} -> "
          f"{tf_errs[-1]['alpha_hist']:.4f}; {spi:.2f} s/iteration")
    if args.figure:
        figure(res, targets, start, fitted, truth, tf_errs, args, args.figure)
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(), "args": vars(args),
                   "seconds_per_iteration": spi, "target_seconds": t_target, "loss": res.loss,
                   "psnr_db": res.psnr_db, "flip": res.flip, "tf_error": [[it, e] for (it, _), e in
                                                                         zip(res.extra, tf_errs, strict=True)],
                   "seconds": res.seconds, "fitted": fitted.tolist(), "truth": truth.tolist()}, fh, indent=1)
    return 0


def figure(res, targets, start, fitted, truth, tf_errs, args, path: str) -> None:
    from rcq.analysis.plots import _plt, _save

    plt = _plt()
    fig = plt.figure(figsize=(11, 6.5))
    gs = fig.add_gridspec(2, 4)
    for j, (img, title) in enumerate(((targets[0], "target (view 1)"), (res.initial_images[0], "flat start"),
                                      (res.final_images[0], f"fitted, {len(res.loss)} iterations"))):
        a = fig.add_subplot(gs[0, j])
        a.imshow(np.clip(img, 0, 1) ** (1 / 2.2))
        a.set_title(title, fontsize=9)
        a.axis("off")
    a = fig.add_subplot(gs[0, 3])
    v = np.linspace(truth[0, 0], truth[-1, 0], 256)
    for pts, name in ((truth, "true"), (start, "start"), (fitted, "fitted")):
        a.plot(v, np.interp(v, pts[:, 0], pts[:, 4]), label=name)
    a.set(title="opacity", xlabel="value")
    a.legend(fontsize=8)
    it = np.arange(len(res.loss))
    a = fig.add_subplot(gs[1, 0])
    a.semilogy(it, res.loss)
    a.set(title="image MSE", xlabel="iteration")
    a = fig.add_subplot(gs[1, 1])
    a.plot(it, res.psnr_db)
    a.set(title="PSNR (dB)", xlabel="iteration")
    a = fig.add_subplot(gs[1, 2])
    a.plot(*zip(*res.flip, strict=True), "o-")
    a.set(title="FLIP", xlabel="iteration")
    a = fig.add_subplot(gs[1, 3])
    its = [i for i, _ in res.extra]
    for key in ("color_hist", "alpha_hist", "color", "alpha"):
        a.semilogy(its, [e[key] for e in tf_errs], "o-", label=key, ms=3)
    a.set(title="TF error (RMS)", xlabel="iteration")
    a.legend(fontsize=7)
    fig.suptitle(f"TF reconstruction, MNI152 T1, {args.views} views at {args.res}^2, {args.entries} entries, "
                 f"{res.seconds_per_iteration():.2f} s/iteration", fontsize=10)
    _save(fig, path)


if __name__ == "__main__":
    raise SystemExit(main())
