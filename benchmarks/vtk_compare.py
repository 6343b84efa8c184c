"""raycast against VTK's CPU ray caster, side by side, with each image's error.

VTK's ``vtkFixedPointVolumeRayCastMapper`` (15-bit fixed point, space
leaping, early ray termination, multi-threaded C++) and ``raycast`` render
the same volume (the 256^3 sphere density of the throughput benchmark), TF,
camera, image size and step (0.5 voxel, trilinear, post-classified), in one
process, alternating frame by frame after a warm-up frame each.

The optical model is matched term by term:

* the grid: VTK's points sit at rcq's voxel centres (origin -1 + h/2,
  spacing h = 2/n), inside the same [-1, 1]^3 box;
* the TF: the same control points for colour and opacity, and VTK's
  ``ScalarOpacityUnitDistance`` = h, so that both read the TF's opacity as
  that of one voxel length and correct it for the 0.5-voxel step;
* the camera: position, target, up and the 32 degree field of view, one ray
  through each pixel centre (rcq: a stratified sampler without jitter and a
  box filter), black background;
* shaded (``--shading phong``): VTK's headlight, a directional light along
  the view axis in rcq; ambient 0.2, diffuse 0.7, specular 0.3, power 32 in
  both. VTK shades with quantized per-voxel normals and interpolates the
  shaded colours, rcq computes the gradient at each sample, so their
  shaded models differ in more than precision.

The reference is the float64 NumPy twin of rcq's march
(:func:`rcq.march.march_ref.march_ref`) on the same pixel-centre rays, at
the same step, without early termination: it measures what precision,
termination and table look-ups cost, not the (shared) sampling error. VTK
reads its image back from the frame buffer in 8 bits; rcq's float image is
reported as is and rounded to 8 bits.

VTK is a benchmark-only dependency: ``pip install -e '.[bench]'`` plus the
Debian packages ``libegl1 libegl-mesa0 libgl1-mesa-dri`` (offscreen EGL).

    python benchmarks/vtk_compare.py [--shading none|phong] [--frames 7] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from common import BENCH_TF, add_variant, git_rev, machine, save_json, sphere_density, volume_scene

CAMERA = dict(origin=(2.2, 1.6, 3.4), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov=32.0)


def vtk_renderer(data, res: int, shading: str, threads: int):
    """(render(), read() -> (res, res, 3) uint8, version) for VTK's fixed-point mapper."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        import vtk
        from vtk.util import numpy_support
    except ImportError as exc:
        raise SystemExit(f"vtk_compare: VTK is not installed ({exc}); run: pip install -e '.[bench]' and "
                         "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri") from None
    import numpy as np

    n = data.shape[0]
    h = 2.0 / n
    img = vtk.vtkImageData()
    img.SetDimensions(data.shape[2], data.shape[1], data.shape[0])
    img.SetSpacing(h, h, h)
    img.SetOrigin(-1 + h / 2, -1 + h / 2, -1 + h / 2)
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(np.ascontiguousarray(data).ravel(), deep=True,
                                                             array_type=vtk.VTK_FLOAT))
    ctf, otf = vtk.vtkColorTransferFunction(), vtk.vtkPiecewiseFunction()
    for row in BENCH_TF.split(";"):
        v, r, g, b, a = map(float, row.split())
        ctf.AddRGBPoint(v, r, g, b)
        otf.AddPoint(v, a)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetInterpolationTypeToLinear()
    prop.SetScalarOpacityUnitDistance(h)
    if shading == "phong":
        prop.ShadeOn()
        prop.SetAmbient(0.2)
        prop.SetDiffuse(0.7)
        prop.SetSpecular(0.3)
        prop.SetSpecularPower(32.0)
    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(img)
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(h / 2)
    mapper.SetImageSampleDistance(1.0)
    mapper.SetNumberOfThreads(threads)
    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)
    ren = vtk.vtkRenderer()
    ren.AddVolume(volume)
    ren.SetBackground(0, 0, 0)
    win = vtk.vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.AddRenderer(ren)
    win.SetSize(res, res)
    cam = ren.GetActiveCamera()
    cam.SetPosition(*CAMERA["origin"])
    cam.SetFocalPoint(*CAMERA["target"])
    cam.SetViewUp(*CAMERA["up"])
    cam.SetViewAngle(CAMERA["fov"])
    ren.ResetCameraClippingRange()

    def read():
        grab = vtk.vtkWindowToImageFilter()
        grab.SetInput(win)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOff()
        grab.Update()
        out = numpy_support.vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars())
        return out.reshape(res, res, -1)[::-1, :, :3].copy()  # VTK's rows run bottom-up

    return win.Render, read, f"VTK {vtk.vtkVersion.GetVTKVersion()} ({win.GetClassName()})"


def rcq_scene(data, res: int, shading: str, f: float):
    import mitsuba as mi

    integ = {"type": "raycast", "samples_per_voxel": f, "tf": "linear", "tf_points": BENCH_TF,
             "shading": shading}
    d = volume_scene(data, res=res, integrator=integ, env=False)
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    o, t = CAMERA["origin"], CAMERA["target"]
    d["sun"]["direction"] = [t[i] - o[i] for i in range(3)]  # VTK's headlight
    return mi.load_dict(d)


def pixel_rays(scene):
    """float64 (N, 3) origins and directions of the rays through the pixel centres, row by row."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    sensor = scene.sensors()[0]
    W, H = sensor.film().crop_size()
    idx = dr.arange(mi.UInt32, W * H)
    pos = mi.Point2f((mi.Float(idx % W) + 0.5) / W, (mi.Float(idx // W) + 0.5) / H)
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    o = np.stack([np.array(ray.o[i], dtype=np.float64) for i in range(3)], axis=1)
    d = np.stack([np.array(ray.d[i], dtype=np.float64) for i in range(3)], axis=1)
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def reference_image(scene, res: int, chunk: int = 32768):
    """float64 twin of raycast on the pixel-centre rays, same step, no early termination."""
    import numpy as np

    from rcq.march.lights import scene_lights, view_direction
    from rcq.march.march_ref import march_ref

    renderer = scene.integrator().renderer
    grid = renderer.grid(scene)
    opts = renderer.options.with_(termination=0.0, empty_space_skipping=False)
    lights = scene_lights(scene) if opts.shading != "none" else ()
    view = view_direction(scene)
    o, d = pixel_rays(scene)
    out = np.zeros((o.shape[0], 3))
    for s in range(0, o.shape[0], chunk):
        C, _ = march_ref(grid, opts, o[s:s + chunk], d[s:s + chunk], lights=lights, view=view)
        out[s:s + chunk] = C
    return out.reshape(res, res, 3)


def errors(img, ref):
    import numpy as np

    diff = np.asarray(img, dtype=np.float64) - ref
    return {"rmse": float(np.sqrt(np.mean(diff ** 2))), "mae": float(np.mean(np.abs(diff))),
            "max_abs": float(np.max(np.abs(diff))), "max_lsb8": float(np.max(np.abs(diff)) * 255)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256, help="grid size n^3")
    ap.add_argument("--res", type=int, default=512, help="image size res^2")
    ap.add_argument("--shading", default="none", choices=["none", "phong"])
    ap.add_argument("--frames", type=int, default=7, help="timed frames of each, alternating")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--no-reference", action="store_true", help="time only (the float64 reference takes minutes)")
    ap.add_argument("--save", default=None, help="write the three images (.npy) into this folder")
    ap.add_argument("--json", default=None, help="write the results here")
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq

    rcq.set_variant(args.variant)
    data = sphere_density(args.n)
    vtk_render, vtk_read, vtk_version = vtk_renderer(data, args.res, args.shading, args.threads)
    scene = rcq_scene(data, args.res, args.shading, 2.0)

    def rcq_frame():
        img = mi.render(scene, spp=1)
        dr.eval(img)
        dr.sync_thread()
        return img

    def clock(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    first = {"vtk": clock(vtk_render), "rcq": clock(rcq_frame)}
    times = {"vtk": [], "rcq": []}
    for k in range(args.frames):
        order = ("vtk", "rcq") if k % 2 == 0 else ("rcq", "vtk")
        for name in order:
            times[name].append(clock(vtk_render if name == "vtk" else rcq_frame))
        print(f"  frame {k + 1}/{args.frames}: VTK {times['vtk'][-1]:.3f} s, rcq {times['rcq'][-1]:.3f} s",
              file=sys.stderr, flush=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    pair_ratios = [r / v for r, v in zip(times["rcq"], times["vtk"], strict=True)]
    result = {
        "benchmark": "vtk_compare", "date": time.strftime("%Y-%m-%d"), "machine": machine(),
        "commit": git_rev(), "vtk": vtk_version, "threads": args.threads, "grid": args.n, "image": args.res,
        "shading": args.shading, "step_voxels": 0.5, "first_frame_s": first, "frame_s_all": times,
        "frame_s": med, "ratio_rcq_over_vtk": med["rcq"] / med["vtk"],
        "ratio_per_pair_median": statistics.median(pair_ratios),
    }
    print(f"{args.shading}: VTK {med['vtk']:.3f} s/frame, rcq {med['rcq']:.3f} s/frame (median of "
          f"{args.frames}, alternating): rcq/VTK = {result['ratio_rcq_over_vtk']:.2f} "
          f"(median of per-pair ratios {result['ratio_per_pair_median']:.2f})")

    img_vtk = vtk_read().astype(np.float64) / 255.0
    img_rcq = np.array(rcq_frame(), dtype=np.float64)[..., :3]
    if args.save:
        os.makedirs(args.save, exist_ok=True)
        np.save(os.path.join(args.save, f"vtk-{args.shading}.npy"), img_vtk)
        np.save(os.path.join(args.save, f"rcq-{args.shading}.npy"), img_rcq)
    if not args.no_reference:
        t0 = time.perf_counter()
        ref = reference_image(scene, args.res)
        result["reference_s"] = time.perf_counter() - t0
        if args.save:
            np.save(os.path.join(args.save, f"ref-{args.shading}.npy"), ref)
        result["error"] = {"vtk": errors(img_vtk, ref), "rcq": errors(img_rcq, ref),
                           "rcq_8bit": errors(np.round(np.clip(img_rcq, 0, 1) * 255) / 255, ref)}
        for name, e in result["error"].items():
            print(f"  {name:8s} against the float64 reference: RMSE {e['rmse']:.2e}, max {e['max_abs']:.2e} "
                  f"({e['max_lsb8']:.2f} LSB of 8 bits)")
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
