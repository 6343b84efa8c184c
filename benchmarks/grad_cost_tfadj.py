"""The TF gradient's explicit adjoint (issue 17, rcq.march.adjoint_tf) against the AD replay and a forward render.

The cases of ``grad_cost_scan.py`` (the MNI152 scan's TF colours and opacities, unshaded and Phong; its grid
data; the ``absorb`` scene's grid), each on one scene, in one process: the forward render (``mi.render``
under ``dr.suspend_grad``), the gradient (``mi.render(scene, params)`` + ``dr.backward`` of the image's
mean squared error) with ``VolumeRenderer.tf_explicit`` on (the explicit adjoint) and off (Dr.Jit's AD
inside the replay), alternated ``--repeats`` times after a warm-up of each; medians and the ratios to the
forward render. The data cases do not take the TF's path: both gradients are the same code (a check
that nothing else moved). Target (issue 17): gradient / forward <= 3.

    python benchmarks/grad_cost_tfadj.py [--res 256] [--repeats 5] [--json results-tfadj.json]
"""

from __future__ import annotations

import argparse

from common import add_variant, save_rows, switch_gradients
from grad_cost_scan import cases as scan_cases


def cases(res: int):
    """grad_cost_scan's cases, and the MNI scan with the 64-entry TF of tf_reconstruction.py (its TF
    resampled to 64 evenly spaced points), unshaded and Phong."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    def tf64(shading):
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading=shading)
        integ = scene.integrator()
        pts = fit.resample_tf(integ.options.tf.points, 64)
        integ.set_options(tf_points="; ".join(" ".join(f"{x:.9g}" for x in row) for row in pts))
        return scene

    out = list(scan_cases(res))
    phong = lambda scene: fit.tf_keys(scene) + [fit.find_key(mi.traverse(scene), k)  # noqa: E731
                                               for k in ("ambient", "diffuse", "specular", "shininess")]
    for shading in ("none", "phong"):
        out.append((f"mni pre {shading}: TF colours+opacities", lambda s=shading: load_scene(
            rcq.scenes.path("mni.xml"), res=str(res), shading=s, order="pre"), fit.tf_keys))

    def goss():
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="none", order="pre")
        scene.integrator().set_options(interpolation="goss")
        return scene

    out.append(("mni pre goss none: TF colours+opacities", goss, fit.tf_keys))
    out.append(("mni post phong: TF + Phong coefficients",
                lambda: load_scene(rcq.scenes.path("mni.xml"), res=str(res), shading="phong"), phong))
    for shading in ("none", "phong"):
        out.append((f"mni post {shading}: 64-entry TF", lambda s=shading: tf64(s), fit.tf_keys))
    return out


def switched_main(argv, doc: str, cases_of, switch, names, labels, default_json: str) -> int:
    """A command-line benchmark of the renderer's ``switch`` on (``names[0]``, printed ``labels[0]``) against off,
    over ``cases_of(res)`` (:func:`common.switch_gradients` per case); this one's and ``grad_one_pass.py``'s."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default="", help="measure only the cases whose name contains this")
    ap.add_argument("--json", default=default_json)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    rows = []
    for name, make, keys_of in cases_of(args.res):
        if args.only not in name:
            continue
        scene = make()
        r = switch_gradients(scene, keys_of(scene), switch, names, args.repeats)
        r["case"] = name
        rows.append(r)
        on, off = names
        print(f"{name:40s} forward {r['forward_s']:.4f} s; gradient {labels[0]} {r[on + '_s']:.4f} s "
              f"({r['ratio_' + on]:.2f}x), {labels[1]} {r[off + '_s']:.4f} s ({r['ratio_' + off]:.2f}x); "
              f"max rel diff {r['max_rel_diff']:.1e}", flush=True)
    save_rows(args.json, args, rows)
    return 0


def main(argv=None) -> int:
    return switched_main(argv, __doc__, cases, "tf_explicit", ("explicit", "ad"), ("explicit", "AD"),
                         "results-tfadj.json")


if __name__ == "__main__":
    raise SystemExit(main())
