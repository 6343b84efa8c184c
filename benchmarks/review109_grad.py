"""review109: the gradient's cost on the two paths review109 moved to the cheap path, before against after.

In one process, alternated ``--repeats`` times after a warm-up (``common.switch_gradients``): a forward render
(under ``dr.suspend_grad``), and the gradient (``mi.render(scene, params)`` then ``dr.backward`` of the image's
mean squared error: ``common.gradient_timers``) with this branch's paths on (``after``) and off (``before``: the
code before review109 for these cases), medians and ratios to the forward render.

* ``mni pre goss phong``: the MNI152 scan pre-classified, Goss-interpolated, Phong-shaded, the TF's colours and
  opacities; ``before`` is ``VolumeRenderer.tf_final_plan`` off (the forward render keeps no state: the backward
  pass marches its primal, then replays); ``after`` the render marches the gradient plan and keeps its state.
* ``<shape> tf one pass``: ``grad_cost_shaped.py``'s 64^3 grid in a ``sphere``, a turned ``cube`` mesh or a
  ``torus`` mesh, a post-classified linear TF (its colours and opacities: the one-pass adjoint), with
  ``integrator.primal_rays = False`` (no pieces kept); ``before`` is ``VolumeRenderer.guess_one_pass`` off (the
  pieces counted first: a walk read back before the pass), ``after`` guessed and checked after the pass.

* ``--outer``: instead, forward renders of ``grad_cost_shaped.py``'s absorbing scenes (sphere, cube mesh, torus mesh)
  by Mitsuba's ``moment`` and ``aov`` (a depth channel) around raycast, ``VolumeRenderer.walk_first`` on (after: the
  pieces walked in a kernel of their own, read back, marched) and off (before: counted first, walked again in the
  march), alternated (each first in turn), medians of ``--repeats``.

    python benchmarks/review109_grad.py [--res 256] [--repeats 7] [--only NAME] [--json results-review109.json]
    python benchmarks/review109_grad.py --outer [--res 256] [--repeats 9] [--json results-review109-outer.json]
"""

from __future__ import annotations

from grad_cost_shaped import keys_of, scene_dict
from grad_cost_tfadj import switched_main


def cases(res: int):
    """(name, make the scene, the keys differentiated) of the cases measured."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    def mni():
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="phong", order="pre")
        scene.integrator().set_options(interpolation="goss")
        return scene

    out = [("mni pre goss phong: TF colours+opacities", mni, fit.tf_keys)]
    for shape in ("sphere", "cube", "torus"):
        def make(shape=shape):
            scene = mi.load_dict(scene_dict(shape, res, tf=True))
            scene.integrator().primal_rays = False
            return scene
        out.append((f"{shape} tf one pass, primal_rays off", make, lambda scene: keys_of(scene, True)))
    return out


def switch(renderer, on: bool) -> None:
    """This branch's two paths on (after) or off (before); each case reaches only its own."""
    renderer.tf_final_plan = on
    renderer.guess_one_pass = on


def outer(argv) -> int:
    """``--outer``: the outer integrators' forward renders, walk_first on against off."""
    import argparse
    import statistics
    import time

    from common import add_variant, save_rows

    ap = argparse.ArgumentParser(description="review109 --outer")
    ap.add_argument("--outer", action="store_true")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--json", default="results-review109-outer.json")
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi

    rows = []
    for wrap in ("moment", "aov"):
        for shape in ("sphere", "cube", "torus"):
            inner = mi.load_dict({"type": "raycast"})
            d = scene_dict(shape, args.res)
            d["integrator"] = ({"type": "moment"} if wrap == "moment" else {"type": "aov", "aovs": "dd:depth"})
            d["integrator"]["inner"] = inner
            scene = mi.load_dict(d)
            R = inner.renderer
            images = {}
            for on in (True, False):  # warm-up of each; their images compared
                R.walk_first = on
                images[on] = mi.render(scene, seed=1).numpy()
            times = {True: [], False: []}
            for i in range(args.repeats):
                for on in ((True, False) if i % 2 == 0 else (False, True)):
                    R.walk_first = on
                    t0 = time.perf_counter()
                    dr.eval(mi.render(scene, seed=i))
                    dr.sync_thread()
                    times[on].append(time.perf_counter() - t0)
            after, before = (statistics.median(times[k]) for k in (True, False))
            same = bool((images[True] == images[False]).all())
            rows.append({"case": f"{wrap} {shape}", "after_s": after, "before_s": before, "ratio": after / before,
                         "bit_for_bit": same, "all": {"after": times[True], "before": times[False]}})
            print(f"{wrap} {shape:7s} after {1e3 * after:.1f} ms, before {1e3 * before:.1f} ms "
                  f"(after/before {after / before:.3f}); images equal: {same}", flush=True)
    save_rows(args.json, args, rows)
    return 0


def main(argv=None) -> int:
    import sys

    argv = sys.argv[1:] if argv is None else argv
    if "--outer" in argv:
        return outer(argv)
    return switched_main(argv, __doc__, cases, switch, ("after", "before"), ("after", "before"),
                         "results-review109.json")


if __name__ == "__main__":
    raise SystemExit(main())
