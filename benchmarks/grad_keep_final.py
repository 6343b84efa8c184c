"""The gradient through ``mi.render`` with the render's kept final state against its primal marched again (review71).

``grad_cost_scan.py``'s cases (the MNI152 scan's TF colours and opacities, unshaded and Phong; its grid
data; the ``absorb`` scene's grid), each on one scene, in one process: the forward render (``mi.render``
under ``dr.suspend_grad``) and the gradient (``mi.render(scene, params)`` + ``dr.backward`` of the image's
mean squared error) with ``VolumeRenderer.keep_final`` on (the backward pass replays the image's rays from
the final state its render kept) and off (the same rays, the image's seed, their primal marched again in
``render_backward``, as before review71 on ``seed_grad``'s rays), alternated ``--repeats`` times after a
warm-up of each; medians and the ratios to the forward render; also ``grad_cost_tfadj.py``'s pre-classified
TF cases and one view of ``density_tomography.py``'s fit. The post-classified TF cases keep nothing (their
one pass needs no primal): both columns are the same code there; but for the TF of 128 points (review82:
its opacities take two passes, and the render marches the gradient plan to keep their primal's state).
Target (issue 17): gradient / forward <= 3.

    python benchmarks/grad_keep_final.py [--res 256] [--repeats 5] [--json results-grad-keep-final.json]
"""

from __future__ import annotations

from grad_cost_scan import cases as scan_cases
from grad_cost_tfadj import switched_main


def cases(res: int):
    """grad_cost_scan's cases, and one view of density_tomography.py's fit at its final size (64^2, the true
    64^3 grid of blobs, physical absorption: a step of the fit, whose cost is mostly overhead)."""
    import mitsuba as mi

    from rcq.analysis import fit

    def tomography():
        from density_tomography import scene_dict, tutorial_sensors

        from rcq.scenes.generate import blobs

        d = scene_dict(blobs((64,) * 3, count=16, seed=5), {"type": "raycast"}, 4.0)
        d["sensor"] = tutorial_sensors(64)[2]
        return mi.load_dict(d)

    from grad_cost_tfadj import cases as tfadj_cases

    data = lambda scene: [fit.find_key(mi.traverse(scene), "sigma_t.data")]  # noqa: E731
    pre = [c for c in tfadj_cases(res) if c[0].startswith("mni pre")]
    def tf128(shading):  # above TFAdjoint.MASKED_ROWS: the opacities take two passes (review82)
        import rcq.scenes
        from rcq.io.scene import load_scene

        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading=shading)
        integ = scene.integrator()
        pts = fit.resample_tf(integ.options.tf.points, 128)
        integ.set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in pts))
        return scene

    big = [(f"mni post {s}: TF 128 points colours+opacities", lambda s=s: tf128(s), fit.tf_keys)
           for s in ("none", "phong")]
    return (list(scan_cases(res)) + pre + [("density tomography: one 64^2 view, 64^3", tomography, data)]
            + big)


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, "keep_final", ("kept", "marched"), ("kept state", "primal marched"),
                         "results-grad-keep-final.json")


if __name__ == "__main__":
    raise SystemExit(main())
