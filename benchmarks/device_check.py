"""The prepared GPU check: run it (once, briefly) when a GPU machine is lent.

1. Correctness: a small scene rendered with ``cuda_ad_rgb`` must match
   ``llvm_ad_rgb`` (the tested CPU variant) in every order, to float32
   rounding of the different backends (5e-5 here); also two volumes in one
   scene, and nearest filtering with repeat wrap and skipping.
   The bricked lookup (``rcq.volume.packed.PackedLookup``, the default)
   must equal ``DataLookup`` bit for bit on the device too: value and
   gradient stencil, every storage format and wrap mode.
   Physical single scattering with a constant environment in a sphere-shaped
   medium (shadow rays walked with ``scene.ray_intersect`` inside the march:
   nested recorded loops with ray tracing): Monte Carlo, so the image means
   must agree within 2 %, with no NaN. The same for two scattering volumes
   (a cube shadowing a sphere: the shadow walk through several volumes, one
   piece loop per volume inside the walk's loop).
2. Gradients: reverse mode (the adjoint replay) on a small scene must match
   the CPU's to 1e-4 of the largest entry (post, pre Goss; physical absorption by cells with the packet
   and the scalar flush against the CPU's replay through AD); the cost of
   image + gradient against a forward render (256^3 at 512^2).
3. Speed: the issue's GPU benchmark, 1024x1024 of a 512^3 grid (the sphere
   density), post-classified, f = 2, unshaded and shaded; frames per second
   after a warm-up frame, median of 10. Unshaded, the same frames as
   main's march renders them (row-by-row ``DataLookup``, no read-ahead),
   alternating: whether the bricks and the read-ahead pay on a GPU as they
   do on the CPU (issue 19).
4. Fitting (issue 17): ``rcq.analysis.fit.fit_tf`` on the demo scene (2
   views, 64^2, 40 iterations; 32^2 and 20 with ``--quick``): the image MSE
   must fall by 20x; seconds per iteration.

Writes a JSON (``--json``) and prints one line per result. On a machine
without CUDA it says so and exits 2. ``--variant llvm_ad_rgb`` dry-runs the
same script on the CPU (smaller sizes with ``--quick``).

    python benchmarks/device_check.py --json $OUT/device.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from common import BENCH_TF, git_rev, machine, sphere_density, volume_scene


def _render(variant: str, data, res: int, spp: int = 1, **integ):
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    options = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF, **integ}
    d = volume_scene(data, res=res, integrator=options)
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": spp, "jitter": False}
    scene = mi.load_dict(d)

    def frame():
        img = mi.render(scene, spp=spp)
        dr.eval(img)
        dr.sync_thread()
        return img

    t0 = time.perf_counter()
    img = frame()
    first = time.perf_counter() - t0
    return scene, frame, first, np.array(img, dtype=np.float64)


def _feature_scenes(data):
    """Scenes of the medium's features (issue 14), as builders run after the variant is set: two
    volumes side by side (each half of the grid its own cube), and nearest filtering with repeat
    wrap on a grid shrunk inside its cube (skipping on)."""
    import mitsuba as mi
    import numpy as np
    from volumes import _two_volumes

    options = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF}

    def nearest_repeat():
        d = volume_scene(np.minimum(data + 0.2, 1.0), res=32, integrator=dict(options))  # a border to wrap
        d["cube"]["interior"]["sigma_t"].update(
            filter_type="nearest", wrap_mode="repeat",
            to_world=mi.ScalarTransform4f().rotate([0, 0, 1], 20).translate([-0.6, -0.6, -0.6]).scale(1.2))
        return d

    return {"two volumes": lambda: _two_volumes(data, 32, dict(options)), "nearest, repeat": nearest_repeat}


def _render_built(variant: str, build):
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    d = build()
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    return np.array(mi.render(mi.load_dict(d), spp=1), dtype=np.float64)


def _scatter_mean(variant: str, data) -> float:
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 2.0, "env_samples": 2},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "sun": {"type": "directional", "direction": [-0.5, -1, -0.3], "irradiance": {"type": "rgb", "value": 3.0}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}},
        "ball": {"type": "sphere", "radius": 0.8, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.8, "scale": 6.0, "phase": {"type": "hg", "g": 0.3},
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
    img = np.array(mi.render(scene, spp=16, seed=3), dtype=np.float64)
    dr.sync_thread()
    return float(img.mean()) if np.isfinite(img).all() else float("nan")


def _two_volume_scatter_mean(variant: str, data) -> float:
    """Image mean of two scattering volumes (a cube shadowing a sphere along the sun), sun and a constant sky."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    T = mi.ScalarTransform4f

    def medium(cx, albedo, g):
        return {"type": "heterogeneous", "albedo": albedo, "scale": 3.0, "phase": {"type": "hg", "g": g},
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                            "to_world": T().translate([cx - 0.5, -0.5, -0.5])}}

    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 2.0, "env_samples": 1},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": T().look_at(origin=[0.3, -3.6, 0.9], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "sun": {"type": "directional", "direction": [1, 0.05, -0.1], "irradiance": {"type": "rgb", "value": 3.0}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}},
        "left": {"type": "cube", "to_world": T().translate([-0.6, 0, 0]).scale(0.5), "bsdf": {"type": "null"},
                 "interior": medium(-0.6, 0.7, 0.0)},
        "right": {"type": "sphere", "center": [0.6, 0, 0], "radius": 0.5, "bsdf": {"type": "null"},
                  "interior": medium(0.6, 0.9, 0.4)}})
    img = np.array(mi.render(scene, spp=16, seed=3), dtype=np.float64)
    dr.sync_thread()
    return float(img.mean()) if np.isfinite(img).all() else float("nan")


def _gradient(variant: str, data, res: int, **integ):
    """(gradient of sum(w * image) in sigma_t.data as NumPy, forward seconds, image + gradient seconds)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    options = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF, **integ}
    d = volume_scene(data, res=res, integrator=options)
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (res, res, 3)).astype(np.float32))
    times = {}
    for _ in range(3):  # the first compiles
        t0 = time.perf_counter()
        dr.eval(mi.render(scene, spp=1))
        dr.sync_thread()
        times["forward"] = time.perf_counter() - t0
        dr.enable_grad(params[key])
        params.update()
        t0 = time.perf_counter()
        img = mi.render(scene, params=params, spp=1)
        dr.backward(dr.sum(img * w))
        g = dr.grad(params[key])
        dr.eval(g)
        dr.sync_thread()
        times["gradient"] = time.perf_counter() - t0
        grad = np.array(g)
        dr.disable_grad(params[key])
        params.update()
    return grad, times["forward"], times["gradient"]


def _absorb_gradient(variant: str, mode: str):
    """The 32^2 absorb scene's gradient in sigma_t.data (physical absorption, the replay by cells) as
    NumPy: ``mode`` ``packed`` (the packet flush), ``scalar`` (eight scalar scatters) or ``ad`` (through
    Dr.Jit's AD) (issue 17, celladj)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    import rcq.scenes
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("absorb.xml"), res="32", spp="1")
    R = scene.integrator().renderer
    R.by_cells, R.packed_cells = mode != "ad", mode == "packed"
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=1, seed=3)
    w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, img.shape).astype(np.float32))
    dr.backward(dr.sum(img * w))
    return np.array(dr.grad(params[key]))


def _tf_gradient(variant: str, data, res: int, explicit: bool, one_pass: bool = True, masked=None, **integ):
    """The gradient of sum(w * image) in the TF's colours and opacities (NumPy, concatenated), by the explicit
    TF adjoint (rcq.march.adjoint_tf) or through AD (``VolumeRenderer.tf_explicit``); post-classified, in one
    pass or after a primal march (``VolumeRenderer.tf_one_pass``); ``masked`` True/False: the one pass's rows
    by the mask of written rows / zeroed, at any K (``TFAdjoint.MASKED_FROM``, ``MASKED_ROWS``)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq
    from rcq.march.adjoint_tf import TFAdjoint

    rcq.set_variant(variant)
    if masked is not None:
        TFAdjoint.MASKED_FROM, TFAdjoint.MASKED_ROWS = (1, 64) if masked else (65, 64)
    options = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF, **integ}
    d = volume_scene(data, res=res, integrator=options)
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    scene = mi.load_dict(d)
    scene.integrator().renderer.tf_explicit = explicit
    scene.integrator().renderer.tf_one_pass = one_pass
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith(("tf_points_color", "tf_points_alpha"))]
    w = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (res, res, 3)).astype(np.float32))
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params=params, spp=1)
    dr.backward(dr.sum(img * w))
    return np.concatenate([np.array(dr.grad(params[k])).ravel() for k in keys])


def _reuse(variant: str, data, **integ) -> bool:
    """Whether two new values of a traversed option (a Phong coefficient, or f pre-integrated: opaque kernel
    inputs, review7) launch the same kernels (their hashes)."""
    import drjit as dr
    import mitsuba as mi

    scene, frame, _, _ = _render(variant, data, 32, **integ)
    key = next(k for k in mi.traverse(scene).keys()
               if k.endswith(".samples_per_voxel" if integ.get("order") == "preintegrated" else ".diffuse"))
    hashes = []
    for value in (2.3, 2.7):
        params = mi.traverse(scene)
        params[key] = mi.Float(value if key.endswith("voxel") else value / 4)
        params.update()
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            frame()
            hashes.append(sorted(h["hash"] for h in dr.kernel_history((dr.KernelType.JIT,))))
    return hashes[0] == hashes[1]


def _record(out, passed: bool, fields: dict, line: str) -> bool:
    """One check: its fields and verdict into ``out["checks"]``, its line printed with ok or FAILED."""
    out["checks"].append({**fields, "passed": passed})
    print(f"{line} {'ok' if passed else 'FAILED'}", flush=True)
    return passed


def scene_of(frame):
    return frame.scene


def _check_packed(variant: str, out) -> bool:
    """PackedLookup against DataLookup on the device, bit for bit (value and gradient stencil)."""
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(variant)
    from rcq.volume.lookup import DATA_FORMATS, WRAPS, DataLookup
    from rcq.volume.packed import PackedLookup

    rng = np.random.default_rng(19)
    data = rng.uniform(-1, 3, (11, 13, 19)).astype(np.float32)
    data[rng.uniform(size=data.shape) < 0.2] = 0.0
    data[rng.uniform(size=data.shape) < 0.1] = rng.uniform(1e-7, 6e-5)
    u = rng.uniform(-1.3, 2.3, (3, 20000)).astype(np.float32)
    p = mi.Point3f(*[mi.Float(c) for c in u])
    ok = True
    for fmt in DATA_FORMATS:
        for wrap in WRAPS:
            a, b = DataLookup(data, fmt, wrap=wrap), PackedLookup(data, fmt, wrap=wrap)
            (va, ga), (vb, gb) = a.eval_gradient(p), b.eval_gradient(p)
            same = (np.array_equal(np.array(a.eval(p)[0]), np.array(b.eval(p)[0]))
                    and np.array_equal(np.array(va), np.array(vb))
                    and all(np.array_equal(np.array(x), np.array(y)) for x, y in zip(ga, gb, strict=True)))
            ok &= same
            out["checks"].append({"packed_lookup": fmt, "wrap": wrap, "equal_to_DataLookup": same, "passed": same})
            print(f"{variant} PackedLookup {fmt} {wrap}: equal to DataLookup bit for bit: "
                  f"{'ok' if same else 'FAILED'}", flush=True)
    return ok


def _bricks_vs_rows(scene, frame, frames: int, n: int, res: int):
    """Frame times with the bricked lookup (reading ahead) and with main's DataLookup swapped in, alternating."""
    from rcq.volume.lookup import DataLookup

    grid = scene.integrator().renderer._grid
    bricks = grid.lookup
    rows = DataLookup(grid.data, grid.data_format, wrap=grid.wrap)
    t = {"bricks": [], "rows": []}
    for lut in (rows, bricks):
        grid.lookup = lut
        frame()
    for i in range(frames):
        for name, lut in ((("bricks", bricks), ("rows", rows)) if i % 2 else (("rows", rows), ("bricks", bricks))):
            grid.lookup = lut  # main's march: DataLookup, which does not read ahead
            t0 = time.perf_counter()
            frame()
            t[name].append(time.perf_counter() - t0)
    grid.lookup = bricks
    ratio = statistics.median([b / r for b, r in zip(t["bricks"], t["rows"], strict=True)])
    print(f"  bricks + read-ahead / main's row-by-row DataLookup, frame time (paired median): {ratio:.3f}", flush=True)
    return {"grid": n, "image": res, "shading": "none", "lookup_ab": t, "bricks_over_rows": ratio}
def _fit(variant: str, res: int, iterations: int) -> dict:
    """The demo's TF fitted from a flat start to its own images (as tests/test_fit.py, on ``variant``)."""
    import rcq

    rcq.set_variant(variant)
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path("demo.xml"), res=str(res), f="1")
    sensors = fit.orbit_sensors(2, res, radius=4.5, elevation=20, fov=32, up=(0, 1, 0))
    targets = fit.render_views(scene, sensors, spp=4)
    res_, _ = fit.fit_tf(scene, targets, sensors=sensors, iterations=iterations, lr=0.05, spp=4)
    drop = res_.loss[0] / res_.loss[-1]
    return {"fit_res": res, "iterations": iterations, "loss_drop": drop, "passed": drop > 20,
            "seconds_per_iteration": res_.seconds_per_iteration()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", default="cuda_ad_rgb", help="the variant checked against llvm_ad_rgb (default "
                    "cuda_ad_rgb; llvm_ad_rgb: a dry run on the CPU)")
    ap.add_argument("--quick", action="store_true", help="small sizes (with --variant llvm_ad_rgb: a quick dry run "
                    "on the CPU)")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    if args.variant not in mi.variants():
        print(f"device_check: variant {args.variant} is not available here (have: {', '.join(mi.variants())})")
        return 2
    try:
        import drjit as dr

        if args.variant.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
            print("device_check: no CUDA device or driver on this machine (a dry run on the CPU: --variant "
                  "llvm_ad_rgb --quick)")
            return 2
    except Exception as exc:  # a broken driver: say so, never abort
        print(f"device_check: CUDA unusable: {exc}")
        return 2

    out = {"benchmark": "device_check", "date": time.strftime("%Y-%m-%d"), "machine": machine(),
           "commit": git_rev(), "variant": args.variant, "checks": [], "timings": []}
    small = sphere_density(48)
    ok = True
    for integ in ({"order": "post"}, {"order": "post", "shading": "phong"}, {"order": "pre", "interpolation": "goss"},
                  {"order": "preintegrated"}, {"order": "post", "accumulation_bits": 12},
                  # error_target (issue 19): each ray's step from the block walk's bound
                  {"order": "post", "error_target": 1.0 / 255.0, "samples_per_voxel": 0.5},
                  {"order": "post", "error_target": 1.0 / 255.0, "compositing": "back_to_front",
                   "empty_space_skipping": False}):
        _, _, _, ref = _render("llvm_ad_rgb", small, 32, **integ)
        _, _, _, img = _render(args.variant, small, 32, **integ)
        err = float(abs(img - ref).max())
        passed = err < 5e-5 or (integ.get("accumulation_bits") and err <= 2.0 ** -12 + 5e-5)
        ok &= _record(out, bool(passed), {"options": integ, "max_abs_vs_llvm": err},
                      f"{args.variant} against llvm_ad_rgb, {integ}: max |difference| {err:.2e}")

    for name, build in _feature_scenes(small).items():
        err = float(abs(_render_built(args.variant, build) - _render_built("llvm_ad_rgb", build)).max())
        passed = err < 5e-5
        ok &= _record(out, bool(passed), {"scene": name, "max_abs_vs_llvm": err},
                      f"{args.variant} against llvm_ad_rgb, {name}: max |difference| {err:.2e}")
    ok &= _check_packed(args.variant, out)

    ref, got = _scatter_mean("llvm_ad_rgb", small), _scatter_mean(args.variant, small)
    passed = bool(abs(got - ref) <= 0.02 * abs(ref))  # NaN fails
    ok &= _record(out, bool(passed), {"options": "physical, env scattering, sphere medium",
                   "mean_llvm": ref, "mean_variant": got},
                  f"{args.variant} against llvm_ad_rgb, environment scattering in a sphere: image mean {got:.5f} vs "
                  f"{ref:.5f}")
    ref, got = _two_volume_scatter_mean("llvm_ad_rgb", small), _two_volume_scatter_mean(args.variant, small)
    passed = bool(abs(got - ref) <= 0.02 * abs(ref))  # NaN fails
    ok &= _record(out, bool(passed), {"options": "physical, two scattering volumes, sun and sky",
                   "mean_llvm": ref, "mean_variant": got},
                  f"{args.variant} against llvm_ad_rgb, two scattering volumes: image mean {got:.5f} vs "
                  f"{ref:.5f}")
    # Gradients (issue 17): the replay's scatter-adds are atomics on the GPU; the same gradient as on the CPU.
    for integ in ({"order": "post"}, {"order": "pre", "interpolation": "goss"}):
        ref, _, _ = _gradient("llvm_ad_rgb", small, 32, **integ)
        g, _, _ = _gradient(args.variant, small, 32, **integ)
        err = float(abs(g - ref).max() / abs(ref).max())
        passed = err < 1e-4
        ok &= _record(out, bool(passed), {"gradient": integ, "max_rel_vs_llvm": err},
                      f"{args.variant} gradient against llvm_ad_rgb, {integ}: max |difference| / max |g| {err:.2e}")
    # The TF's explicit adjoint (issue 17, rcq.march.adjoint_tf): its scatter-adds are atomics on the GPU
    # (Auto); against the AD replay on the device, and against the CPU's
    for integ in ({"order": "post"}, {"order": "post", "shading": "phong"}, {"order": "pre"}):
        ad = _tf_gradient(args.variant, small, 32, False, **integ)
        ex = _tf_gradient(args.variant, small, 32, True, **integ)
        ref = _tf_gradient("llvm_ad_rgb", small, 32, True, **integ)
        err = float(abs(ex - ad).max() / abs(ad).max())
        err_cpu = float(abs(ex - ref).max() / abs(ref).max())
        passed = err < 1e-4 and err_cpu < 1e-4
        ok &= _record(out, bool(passed), {"tf_explicit": integ, "max_rel_vs_ad": err, "max_rel_vs_llvm": err_cpu},
                      f"{args.variant} explicit TF gradient, {integ}: against AD {err:.2e}, against llvm_ad_rgb "
                      f"{err_cpu:.2e}")
        if integ["order"] == "post":  # the one pass (float64 rows, NoConflicts scatters) against two passes
            two = _tf_gradient(args.variant, small, 32, True, one_pass=False, **integ)
            err = float(abs(ex - two).max() / abs(two).max())
            passed = err < 1e-4
            ok &= _record(out, bool(passed), {"tf_one_pass": integ, "max_rel_vs_two_pass": err},
                          f"{args.variant} explicit TF gradient in one pass, {integ}: against two passes {err:.2e}")
            # the rows by the mask of written rows (uninitialised memory, UInt64 masks) against zeroed rows
            m, z = (_tf_gradient(args.variant, small, 32, True, masked=flag, **integ) for flag in (True, False))
            from rcq.march.adjoint_tf import TFAdjoint
            TFAdjoint.MASKED_FROM, TFAdjoint.MASKED_ROWS = 65, 64  # the defaults again (the mask off)
            err = float(abs(m - z).max() / abs(z).max())
            passed = bool(err < 1e-5 and np.isfinite(m).all())
            ok &= _record(out, passed, {"tf_masked_rows": integ, "max_rel_vs_zeroed": err},
                          f"{args.variant} one pass, masked rows, {integ}: against zeroed rows {err:.2e}")
    # Gradients keep empty-space skipping where it is exact (rcq.march.skip.empty_blocks, "Gradients"): on the
    # device too the gradient with skipping is the one without (the same terms; atomics add them in any order)
    for integ in ({"order": "post"}, {"order": "pre"}):
        on, _, _ = _gradient(args.variant, small, 32, empty_space_skipping=True, **integ)
        off, _, _ = _gradient(args.variant, small, 32, empty_space_skipping=False, **integ)
        err = float(abs(on - off).max() / abs(off).max())
        passed = err < 1e-5
        ok &= _record(out, bool(passed), {"gradient_skipping": integ, "max_rel_vs_no_skipping": err},
                      f"{args.variant} gradient with skipping against without, {integ}: max |difference| / max |g| "
                      f"{err:.2e}")
    # Physical absorption's replay by cells (issue 17, celladj): the packet flush (Auto, atomics on the GPU)
    # and the scalar one against the CPU's replay through AD
    ref = _absorb_gradient("llvm_ad_rgb", "ad")
    for mode in ("packed", "scalar"):
        g = _absorb_gradient(args.variant, mode)
        err = float(abs(g - ref).max() / abs(ref).max())
        passed = err < 1e-4
        ok &= _record(out, bool(passed), {"absorb_gradient_by_cells": mode, "max_rel_vs_llvm_ad": err},
                      f"{args.variant} absorb gradient by cells ({mode} flush) against llvm_ad_rgb through AD: "
                      f"max |difference| / max |g| {err:.2e}")
    for integ in ({"shading": "phong"}, {"shading": "phong", "order": "pre"}, {"order": "preintegrated"}):
        passed = _reuse(args.variant, sphere_density(32), **integ)
        ok &= _record(out, bool(passed), {"kernel_reuse": integ},
                      f"{args.variant} two new values of a Phong coefficient / f, {integ}: the same kernels")
    gn, gres = (64, 128) if args.quick else (256, 512)
    _, t_fwd, t_grad = _gradient(args.variant, sphere_density(gn), gres)
    out["timings"].append({"gradient_grid": gn, "image": gres, "forward_s": t_fwd, "image_and_gradient_s": t_grad,
                           "ratio": t_grad / t_fwd})
    print(f"{args.variant} {gn}^3 at {gres}^2: forward {t_fwd * 1e3:.1f} ms, image + gradient "
          f"{t_grad * 1e3:.1f} ms ({t_grad / t_fwd:.2f}x)", flush=True)

    n, res = (64, 128) if args.quick else (512, 1024)
    data = sphere_density(n)
    for shading in ("none", "phong"):
        scene, frame, first, _ = _render(args.variant, data, res, shading=shading)
        frame.scene = scene
        times = []
        for _ in range(args.frames):
            t0 = time.perf_counter()
            frame()
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        out["timings"].append({"grid": n, "image": res, "shading": shading, "first_frame_s": first,
                               "frame_s": med, "fps": 1.0 / med, "frame_s_all": times})
        print(f"{args.variant} {n}^3 at {res}^2, post, {shading}: first frame {first:.2f} s, "
              f"then {med * 1e3:.1f} ms/frame = {1.0 / med:.1f} frames/s", flush=True)
        if shading == "none":
            out["timings"].append(_bricks_vs_rows(scene_of(frame), frame, args.frames, n, res))
    # issue 19: error_target's frame time beside f = 2, and the longest gap against the per-sample jumps over
    # every empty block, the lazy walk over every gap (Skipper.every_gap) and the 4 longest (skip_gaps=4)
    from rcq.march.skip import Skipper

    for label, integ in (("f=2", {}), ("error_target 1 LSB", {"error_target": 1.0 / 255.0,
                                                              "samples_per_voxel": 0.5})):
        for gaps, per_sample, every_gap, k in (("longest", False, False, 1), ("per-sample", True, False, 1),
                                                ("lazy", False, True, 1), ("4 longest", False, False, 4)):
            Skipper.per_sample, Skipper.every_gap = per_sample, every_gap
            _, frame, first, _ = _render(args.variant, data, res, skip_gaps=k, **integ)
            times = []
            for _ in range(max(3, args.frames // 2)):
                t0 = time.perf_counter()
                frame()
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            out["timings"].append({"grid": n, "image": res, "case": label, "per_sample_jumps": per_sample,
                                   "gaps": gaps, "first_frame_s": first, "frame_s": med})
            print(f"{args.variant} {n}^3 at {res}^2, {label}, gaps {gaps}: "
                  f"{med * 1e3:.1f} ms/frame", flush=True)
    Skipper.per_sample, Skipper.every_gap = False, False
    f = _fit(args.variant, *((32, 20) if args.quick else (64, 40)))
    out["checks"].append(f)
    ok = ok and f["passed"]
    print(f"{args.variant} TF fit, demo, 2 views at {f['fit_res']}^2: MSE down {f['loss_drop']:.0f}x in "
          f"{f['iterations']} iterations, {f['seconds_per_iteration']:.3f} s/iteration: "
          f"{'ok' if f['passed'] else 'FAILED'}", flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
