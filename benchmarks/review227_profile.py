"""review227: review204's kernel-by-kernel profile of one gradient, on ``grad_cost_shaped.py``'s cases.

``review204_profile.py`` (the kernel table, the host's timeline, variants ``NAME:SETTING=VALUE,...`` alternated in one
process) with ``--case box|sphere|cube|torus``: the physical-mode grid-data gradient of that case's scene
(``grad_cost_shaped.scene_dict``; a 64^3 absorbing grid, 256^2, 1 spp) instead of the MNI scan.

    cd benchmarks && python review227_profile.py --case box [--repeats 7] [--json FILE] [VARIANT ...]
"""

from __future__ import annotations

import sys


def loader(case: str):
    def load(res: int, settings: dict):
        import mitsuba as mi
        from grad_cost_shaped import data_key, scene_dict

        scene = mi.load_dict(scene_dict(case, res))
        renderer = scene.integrator().renderer
        for k, v in settings.items():
            if "." not in k:
                if not hasattr(renderer, k):
                    raise SystemExit(f"review227_profile: the renderer has no setting {k!r}")
                setattr(renderer, k, v)
        return scene, data_key(scene)
    return load


def main(argv=None) -> int:
    import review176_ab
    import review204_profile

    argv = list(sys.argv[1:] if argv is None else argv)
    case = "box"
    if "--case" in argv:
        i = argv.index("--case")
        case = argv[i + 1]
        del argv[i:i + 2]
    review176_ab.load = loader(case)
    if not any(a.startswith("--json") for a in argv):
        argv += ["--json", f"results-review227-profile-{case}.json"]
    return review204_profile.main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
