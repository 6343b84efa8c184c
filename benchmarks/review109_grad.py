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

    python benchmarks/review109_grad.py [--res 256] [--repeats 7] [--only NAME] [--json results-review109.json]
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


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, switch, ("after", "before"), ("after", "before"),
                         "results-review109.json")


if __name__ == "__main__":
    raise SystemExit(main())
