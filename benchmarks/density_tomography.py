"""Density reconstruction (absorption tomography): raycast (physical mode) against prbvolpath.

Mitsuba's volume-optimisation tutorial on an absorbing medium: 5 views at
64^2 around the volume (the tutorial's cameras: 45 degrees fov, radius 4,
azimuths -90..54 degrees about y), a constant emitter seen through a
heterogeneous medium with albedo 0, the true grid smooth blobs
(``rcq.scenes.generate.blobs``, 64^3, peak 1, ``scale`` 4). The targets are
rendered by Mitsuba's ``volpath`` (``--target-spp``, default 1024), so that
neither integrator fits its own forward model. Each integrator starts from the same 16^3 grid of 0.002
(the tutorial's level) times 1 + U[0, 1) (seeded): from the tutorial's
uniform grid prbvolpath's gradient is exactly zero on an absorbing medium
(its majorant is then the density itself, so delta tracking meets no null
collisions, which is where its absorption gradient comes from; measured,
and nonzero once the grid is not uniform). Adam with the same learning rate, one step per view, values
clamped to [1e-6, 1], the grid resampled to 64^3 at half the iterations.
Reported: seconds per iteration (median, the first two of each resolution
left out; and, after both fits, one more 64^3 iteration of each alternated
``--rounds`` times, the ratio to read on a shared machine), the final image
error against the targets (MSE, PSNR, rendered afresh at the evaluation
spp) and the volume's error (RMSE against the true grid, the fitted grid
resampled to 64^3).

    python benchmarks/density_tomography.py [--iterations 40] [--prb-spp 8] [--json results-density-tomography.json]

``--integrators prbvolpath`` runs only Mitsuba's (e.g. before raycast
differentiates).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from common import add_variant, git_rev, machine


def tutorial_sensors(res: int, count: int = 5):
    import mitsuba as mi

    T = mi.ScalarTransform4f
    out = []
    for i in range(count):
        angle = 180.0 / count * i - 90.0
        to_world = T().rotate([0, 1, 0], angle) @ T().look_at(target=[0, 0, 0], origin=[0, 0, 4], up=[0, 1, 0])
        out.append(mi.load_dict({"type": "perspective", "fov": 45, "to_world": to_world,
                                 "film": {"type": "hdrfilm", "width": res, "height": res,
                                          "rfilter": {"type": "box"}},
                                 "sampler": {"type": "independent", "sample_count": 1}}))
    return out


def scene_dict(grid: np.ndarray, integrator: dict, scale: float) -> dict:
    import mitsuba as mi

    T = mi.ScalarTransform4f
    return {
        "type": "scene",
        "integrator": integrator,
        "object": {
            "type": "cube", "bsdf": {"type": "null"},
            "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid[..., None].astype(np.float32)),
                                     "to_world": T().translate(-1).scale(2.0)}},
        },
        "emitter": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
    }


INTEGRATORS = {"raycast": {"type": "raycast"}, "prbvolpath": {"type": "prbvolpath", "max_depth": 64}}


def run(name: str, truth: np.ndarray, targets, sensors, *, iterations: int, lr: float, spp: int, scale: float,
        start_res: int = 16, eval_spp: int = 64, volpath_spp: int = 256, progress=None) -> dict:
    import drjit as dr
    import mitsuba as mi

    from rcq.analysis import fit

    start = (0.002 * (1.0 + np.random.default_rng(7).uniform(0, 1, (start_res,) * 3))).astype(np.float32)
    scene = mi.load_dict(scene_dict(start, INTEGRATORS[name], scale))
    key = fit.find_key(mi.traverse(scene), "sigma_t.data")
    n = truth.shape[0]
    half = iterations // 2
    res = fit.fit_parameters(scene, targets, [key], sensors=sensors, iterations=iterations, lr=lr, spp=spp,
                             bounds={key: (1e-6, 1.0)}, schedule={half: {key: (n, n, n, 1)}} if half else {},
                             step="view", progress=progress)
    params = mi.traverse(scene)
    grid = np.array(params[key])[..., 0]
    if grid.shape != truth.shape:
        grid = np.array(dr.resample(mi.TensorXf(grid[..., None]), (n, n, n, 1), filter="linear"))[..., 0]
    finals = fit.render_views(scene, sensors, spp=eval_spp, seed=12345)
    mse = float(np.mean([np.mean((a - b) ** 2) for a, b in zip(finals, targets, strict=True)]))
    # the same judge for both: the fitted grid rendered by volpath (an integrator's own render of its fit
    # carries its own noise: prbvolpath's at eval_spp, none for raycast)
    judged = fit.render_views(mi.load_dict(scene_dict(grid, {"type": "volpath", "max_depth": 64}, scale)), sensors,
                              spp=volpath_spp, seed=777) if volpath_spp else None
    mse_volpath = None if judged is None else float(np.mean([np.mean((a - b) ** 2)
                                                             for a, b in zip(judged, targets, strict=True)]))
    secs = res.seconds
    steady = secs[2:half] + secs[half + 2:] if half > 2 else secs[1:]
    return {"integrator": name, "spp": spp, "iterations": iterations, "lr": lr,
            "seconds_per_iteration": float(np.median(steady or secs)),
            "seconds_per_iteration_16": float(np.median(secs[2:half] or secs[:max(half, 1)])),
            "seconds_per_iteration_64": float(np.median(secs[half + 2:] or secs[half:])) if half else None,
            "total_seconds": float(sum(secs)), "loss": res.loss,
            "final_image_mse": mse, "final_image_mse_volpath": mse_volpath, "volpath_spp": volpath_spp,
            "final_psnr_db": float(np.mean([fit.psnr(a, b) for a, b in zip(finals, targets, strict=True)])),
            "volume_rmse": float(np.sqrt(np.mean((grid - truth) ** 2))),
            "volume_rmse_start": float(np.sqrt(np.mean((0.003 - truth) ** 2))),
            "_final_images": finals, "_grid": grid, "_scene": scene, "_key": key, "_spp": spp}


def alternate(rows, targets, sensors, lr: float, rounds: int) -> dict:
    """Seconds of one more 64^3 iteration of each fitted scene, alternated ``rounds`` times (medians):
    each round runs 3 iterations of a fresh fit call and takes the last (the first pays for a new optimiser)."""
    from rcq.analysis import fit

    times = {r["integrator"]: [] for r in rows}
    for _ in range(rounds):
        for r in rows:
            res = fit.fit_parameters(r["_scene"], targets, [r["_key"]], sensors=sensors, iterations=3, lr=lr,
                                     spp=r["_spp"], bounds={r["_key"]: (1e-6, 1.0)}, step="view")
            times[r["integrator"]].append(res.seconds[-1])
    return {k: float(np.median(v)) for k, v in times.items()} | {"all": times}


def figure(rows, truth, targets, path: str) -> None:
    from rcq.analysis.plots import _plt, _save

    plt = _plt()
    fig, ax = plt.subplots(1 + len(rows), 3, figsize=(9, 3 * (1 + len(rows))))
    z = truth.shape[0] // 2
    ax[0, 0].imshow(truth[z], vmin=0, vmax=1, cmap="magma")
    ax[0, 0].set_title("true grid, middle slice")
    ax[0, 1].imshow(np.clip(targets[0], 0, 1) ** (1 / 2.2))
    ax[0, 1].set_title("target, view 1")
    ax[0, 2].imshow(np.clip(targets[2], 0, 1) ** (1 / 2.2))
    ax[0, 2].set_title("target, view 3")
    for r, row in enumerate(rows, 1):
        ax[r, 0].imshow(row["_grid"][z], vmin=0, vmax=1, cmap="magma")
        ax[r, 0].set_title(f"{row['integrator']}: grid (RMSE {row['volume_rmse']:.3f})")
        ax[r, 1].imshow(np.clip(row["_final_images"][0], 0, 1) ** (1 / 2.2))
        ax[r, 1].set_title(f"view 1 (PSNR {row['final_psnr_db']:.1f} dB)")
        ax[r, 2].semilogy(row["loss"])
        ax[r, 2].set(title=f"loss, {row['seconds_per_iteration']:.2f} s/iteration", xlabel="iteration")
    for a in ax.ravel():
        if not a.get_title().startswith("loss"):
            a.axis("off")
    _save(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=40, help="total, the grid grows at half (tutorial: 20 + 20)")
    ap.add_argument("--lr", type=float, default=0.02)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--grid", type=int, default=64, help="true and final grid size (start: 16)")
    ap.add_argument("--scale", type=float, default=4.0)
    ap.add_argument("--prb-spp", type=int, default=8, help="prbvolpath's samples per pixel (tutorial: 8)")
    ap.add_argument("--judge", default="volpath", choices=("volpath", "own"),
                    help="equal image error judged on volpath's render of each fit (default) or each "
                         "integrator's own render (prbvolpath's then carries its noise)")
    ap.add_argument("--prb-search", default="",
                    help="more prbvolpath spp, e.g. 16,32,64: run in turn until one reaches raycast's final "
                         "image and volume errors (the comparison at equal error)")
    ap.add_argument("--raycast-spp", type=int, default=1)
    ap.add_argument("--target-spp", type=int, default=1024)
    ap.add_argument("--rounds", type=int, default=3,
                    help="then one more iteration of each, alternated this many times (0: none)")
    ap.add_argument("--integrators", default="raycast,prbvolpath")
    ap.add_argument("--json", default="results-density-tomography.json")
    ap.add_argument("--figure", default="density_tomography.png")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import mitsuba as mi

    from rcq.analysis import fit
    from rcq.scenes.generate import blobs

    truth = blobs((args.grid,) * 3, count=16, seed=5)
    sensors = tutorial_sensors(args.res)
    ref_scene = mi.load_dict(scene_dict(truth, {"type": "volpath", "max_depth": 64}, args.scale))
    t0 = time.perf_counter()
    targets = fit.render_views(ref_scene, sensors, spp=args.target_spp)
    print(f"targets (volpath, {args.target_spp} spp) in {time.perf_counter() - t0:.1f} s")
    rows = []
    for name in args.integrators.split(","):
        spp = args.prb_spp if name == "prbvolpath" else args.raycast_spp
        row = run(name, truth, targets, sensors, iterations=args.iterations, lr=args.lr, spp=spp, scale=args.scale)
        rows.append(row)
        print(f"{name:10s} spp {spp:3d}: {row['seconds_per_iteration']:.3f} s/iteration "
              f"(16^3 {row['seconds_per_iteration_16']:.3f}, 64^3 {row['seconds_per_iteration_64']:.3f}), "
              f"image MSE {row['final_image_mse']:.3g} (PSNR {row['final_psnr_db']:.1f} dB; volpath's render of the "
              f"fit {row['final_image_mse_volpath']:.3g}), "
              f"volume RMSE {row['volume_rmse']:.4f} (start {row['volume_rmse_start']:.4f})")
    search = [int(x) for x in args.prb_search.split(",") if x]
    ref = next((r for r in rows if r["integrator"] == "raycast"), None)
    equal = None
    for spp in search if ref is not None else ():
        row = run("prbvolpath", truth, targets, sensors, iterations=args.iterations, lr=args.lr, spp=spp,
                  scale=args.scale)
        row["integrator"] = f"prbvolpath@{spp}"
        rows.append(row)
        reached = row["volume_rmse"] <= ref["volume_rmse"] and (
            row["final_image_mse"] <= ref["final_image_mse"] if args.judge == "own" else
            row["final_image_mse_volpath"] <= ref["final_image_mse_volpath"])
        print(f"prbvolpath spp {spp:3d}: {row['seconds_per_iteration']:.3f} s/iteration, image MSE "
              f"{row['final_image_mse']:.3g} (volpath's render of the fit: {row['final_image_mse_volpath']:.3g}), "
              f"volume RMSE {row['volume_rmse']:.4f}: "
              f"{'reaches' if reached else 'does not reach'} raycast's errors; "
              f"{row['seconds_per_iteration'] / ref['seconds_per_iteration']:.1f}x raycast's time")
        if reached:
            equal = row["integrator"]
            break
    by = {r["integrator"]: r for r in rows}
    timed = [r for r in rows if r["integrator"] in ("raycast", "prbvolpath", equal)]
    alt = alternate(timed, targets, sensors, args.lr, args.rounds) if args.rounds else {}
    if "raycast" in by and "prbvolpath" in by:
        print(f"prbvolpath / raycast seconds per iteration: "
              f"{by['prbvolpath']['seconds_per_iteration'] / by['raycast']['seconds_per_iteration']:.1f}x")
        if alt:
            print(f"alternated, {args.rounds} rounds at 64^3: raycast {alt['raycast']:.3f} s, prbvolpath "
                  f"{alt['prbvolpath']:.3f} s per iteration: {alt['prbvolpath'] / alt['raycast']:.1f}x")
            if equal:
                print(f"alternated at equal error: {equal} {alt[equal]:.3f} s: {alt[equal] / alt['raycast']:.1f}x")
    if args.figure:
        figure(rows, truth, targets, args.figure)
    with open(args.json, "w", encoding="utf-8") as fh:
        json.dump({"date": time.strftime("%Y-%m-%d"), "machine": machine(), "commit": git_rev(),
                   "args": vars(args), "alternated": alt, "equal_error": equal,
                   "rows": [{k: v for k, v in r.items() if not k.startswith("_")}
                                                for r in rows]}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
