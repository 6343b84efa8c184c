"""review109: Dr.Jit's kernel history of the three paths review109 looked at, its switches on and off in turn.

* ``mni``: the MNI152 scan pre-classified, Goss-interpolated, Phong-shaded; ``mi.render(scene, params)`` of the TF's
  colours and opacities, then ``dr.backward`` of the image's sum: its kernels, ``VolumeRenderer.tf_final_plan`` on
  (the render's state kept, the backward replays) and off (the backward marches its primal first);
* ``one-pass``: ``grad_cost_shaped.py``'s sphere, cube mesh and torus mesh in TF mode, ``primal_rays = False``: the
  backward pass's kernels, ``guess_one_pass`` on and off;
* ``outer``: the same shapes' absorbing scenes rendered by ``moment`` and ``aov`` around raycast: one frame's
  kernels, ``walk_first`` on and off, and raycast alone.

Each line: (lanes, operations, ms) of the kernels of at least ``--min-ms`` (one frame or one backward pass; on a
shared machine single kernels' times move by half).

    python benchmarks/review109_kernels.py [--res 256] [--cases mni one-pass outer] [--min-ms 3]
"""

from __future__ import annotations

import argparse

from common import add_variant
from grad_cost_shaped import keys_of, scene_dict


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--cases", nargs="+", default=["mni", "one-pass", "outer"])
    ap.add_argument("--min-ms", type=float, default=3.0)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi

    dr.set_flag(dr.JitFlag.KernelHistory, True)  # before mi.render (review98: else the derivative's are missed)

    def kernels(fn):
        dr.kernel_history()
        fn()
        dr.sync_thread()
        return [(int(k["size"]), int(k["operation_count"]), round(float(k["execution_time"]), 1))
                for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT and k["execution_time"] >= args.min_ms]

    if "mni" in args.cases:
        import rcq.scenes
        from rcq.analysis import fit
        from rcq.io.scene import load_scene

        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading="phong", order="pre")
        scene.integrator().set_options(interpolation="goss")
        params = mi.traverse(scene)
        keys = fit.tf_keys(scene)
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        for on in (True, False, True, False):
            scene.integrator().renderer.tf_final_plan = on
            img = mi.render(scene, params, seed=1)
            dr.eval(img)
            ks = kernels(lambda img=img: dr.backward(dr.sum(img, axis=None)))
            print(f"mni pre goss phong, tf_final_plan {on}: backward {ks}", flush=True)
    if "one-pass" in args.cases:
        for shape in ("sphere", "cube", "torus"):
            scene = mi.load_dict(scene_dict(shape, args.res, tf=True))
            scene.integrator().primal_rays = False
            params = mi.traverse(scene)
            for k in keys_of(scene, True):
                dr.enable_grad(params[k])
            params.update()
            for on in (True, False, True, False):
                scene.integrator().renderer.guess_one_pass = on
                img = mi.render(scene, params, seed=1)
                dr.eval(img)
                ks = kernels(lambda img=img: dr.backward(dr.sum(img, axis=None)))
                print(f"{shape} one pass, guess_one_pass {on}: backward {ks}", flush=True)
    if "outer" in args.cases:
        for wrap in ("moment", "aov", None):
            for shape in ("sphere", "cube", "torus"):
                d = scene_dict(shape, args.res)
                inner = None
                if wrap is not None:
                    inner = mi.load_dict({"type": "raycast"})
                    d["integrator"] = {"type": "moment"} if wrap == "moment" else {"type": "aov", "aovs": "dd:depth"}
                    d["integrator"]["inner"] = inner
                scene = mi.load_dict(d)
                R = (inner or scene.integrator()).renderer
                for on in ((True, False) if wrap else (True,)):
                    R.walk_first = on
                    dr.eval(mi.render(scene))  # a first frame: its pieces remembered
                    ks = kernels(lambda scene=scene: dr.eval(mi.render(scene, seed=2)))
                    print(f"{wrap or 'raycast'} {shape}, walk_first {on}: {ks}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
