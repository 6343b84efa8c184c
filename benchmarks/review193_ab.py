"""review193: TF mode's compacted data gradient (the MNI scan) with the packet written only by the samples whose shares
are not 0 and the render marking only the samples with an opacity, against the code before, alternated in one process.

``review176_ab.py``'s run (its scene, warm-up, rotation, paired ratios and ``--kernels`` pass), with a variant's
``module.Class.NAME=VALUE`` setting a class attribute as well as a module global (``rcq.march.adjoint.Replay.
flush_nonzero=False``: the replay's packet from every active sample; ``rcq.march.march.MARK_OPACITY=False``: every
sample's brick marked), set around each of the variant's gradients (its kernels are traced at each call).

    cd benchmarks && python review193_ab.py --repeats 21 --kernels new old:OLD new2 old2:OLD
    (OLD = rcq.march.adjoint.Replay.flush_nonzero=False,rcq.march.march.MARK_OPACITY=False)

``--case box`` (anywhere among the arguments): ``grad_cost_shaped.py``'s box instead (its 64^3
absorbing grid in a cube on its own box, physical mode: the replay by cells' packet flush into the bricks' array, no
marks), the same run.
"""

from __future__ import annotations

import importlib

import review176_ab


def _target(path: str):
    """``(object, name)`` of a dotted ``module[.Class].NAME``: the longest importable module prefix, then attributes."""
    parts = path.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:-1]:
            obj = getattr(obj, name)
        if not hasattr(obj, parts[-1]):
            raise SystemExit(f"review193_ab: {path!r} names no setting")
        return obj, parts[-1]
    raise SystemExit(f"review193_ab: no module in {path!r}")


def with_settings(fn, settings: dict):
    if not settings:
        return fn
    targets = [(*_target(k), v) for k, v in settings.items()]

    def run(*a, **kw):
        before = [(o, n, getattr(o, n)) for o, n, _ in targets]
        for o, n, v in targets:
            setattr(o, n, v)
        try:
            return fn(*a, **kw)
        finally:
            for o, n, v in before:
                setattr(o, n, v)
    return run


def load_box(res: int, settings: dict):
    """``grad_cost_shaped.py``'s box scene and its data's key, the renderer's settings set (``review176_ab.load``'s)."""
    import mitsuba as mi
    from grad_cost_shaped import data_key, scene_dict

    scene = mi.load_dict(scene_dict("box", res))
    renderer = scene.integrator().renderer
    for k, v in settings.items():
        if "." not in k:
            setattr(renderer, k, v)
    return scene, data_key(scene)


if __name__ == "__main__":
    review176_ab.with_globals = with_settings
    import sys

    if "--case" in sys.argv:
        i = sys.argv.index("--case")
        case = sys.argv[i + 1]
        del sys.argv[i:i + 2]
        if case == "box":
            review176_ab.load = load_box
        elif case != "mni":
            raise SystemExit(f"review193_ab: --case mni or box, not {case!r}")

    if not any(a.startswith("--json") for a in sys.argv[1:]):
        sys.argv += ["--json", "results-review193-ab.json"]
    raise SystemExit(review176_ab.main())
