"""review222: the backward pass without a kept state (``integrator.primal_rays = False``) reads the camera once.

The MNI scan's grid-data gradient (``grad_cost_scan.py``'s "mni post none: grid data": TF mode, unshaded,
``skip_gaps`` auto) with the forward render's rays not replayed, so that the backward pass marches its own primal:
``new`` (the defaults: the primal's plan takes the gradient plan's camera position, ``REUSE_RENDER_CAMERA``, and the
replay takes the primal march's camera check, ``backward_checks_camera`` False) against ``old`` (the code before:
``REUSE_RENDER_CAMERA = False`` and ``backward_checks_camera = True``, which with no kept state are exactly the
reads before: two of the position, two of the pose), alternated ``--repeats`` times in one process after a warm-up
(``common.switch_gradients``): medians, their ratio, and the gradients' largest difference (two threads: the
scatter-adds' order; one thread, tests/test_review222.py, the same bits). Second (``kept``), the steady gradient with
the render's state kept (the default ``primal_rays``): ``new`` the marks on the prepared plan
(``rcq.renderer.MARK_PREPARED_PLAN``), ``old`` the plans made again (a second read of the camera's position a render).

    cd benchmarks && python review222_camera_reads.py [--res 256] [--repeats 9] [--json results-review222-camera.json]
"""

from __future__ import annotations

import argparse

from common import add_variant, save_rows, switch_gradients


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--json", default="results-review222-camera.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    import mitsuba as mi

    import rcq

    rcq.set_variant(args.variant)
    import rcq.renderer as rr
    import rcq.scenes
    from rcq.analysis import fit
    from rcq.io.scene import load_scene

    def unkept(R, on):
        rr.REUSE_RENDER_CAMERA = on
        R.backward_checks_camera = not on

    def kept(R, on):
        rr.MARK_PREPARED_PLAN = on

    rows = []
    for case, switch in (("no kept state", unkept), ("kept", kept)):
        scene = load_scene(rcq.scenes.path("mni.xml"), res=str(args.res), shading="none")
        scene.integrator().primal_rays = case == "kept"
        keys = [fit.find_key(mi.traverse(scene), "sigma_t.data")]
        r = switch_gradients(scene, keys, switch, ("new", "old"), args.repeats)
        switch(scene.integrator().renderer, True)
        r["case"] = case
        rows.append(r)
        print(f"{case}: forward {r['forward_s'] * 1e3:.1f} ms; gradient new {r['new_s'] * 1e3:.1f} ms, old "
              f"{r['old_s'] * 1e3:.1f} ms: new / old {r['new_s'] / r['old_s']:.3f}; largest difference "
              f"{r['max_rel_diff']:.3g}", flush=True)
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
