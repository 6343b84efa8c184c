"""review283: the cost of a floor's shadow rays through a shaped medium against the box case.

A diffuse floor under a homogeneous fog (sigma_t 1, albedo 0.5, a point light) held by its grid's box (review272's
box march) or by a sphere of the same size (review283's walk: the camera ray's medium at the floor, then the shadow
rays through the scene), each rendered at 64^2, 4 spp, alternated (A B A B ...), medians of REPS; and the sphere with
``surfaces="none"`` (no floor drawn), the box likewise, for the floor's own share, and the sphere without the camera
ray's walk to the floor (``medium_at``) for that walk's. Prints the ratios and the load.

    PYTHONPATH=. .venv/bin/python benchmarks/review283_surface_shadows.py [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import time

import drjit as dr
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import mitsuba as mi  # noqa: E402

REPS = 7
T4 = mi.ScalarTransform4f


def scene(shape: str, surfaces: str = "lit"):
    fog = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.5}
    body = ({"type": "cube", "bsdf": {"type": "null"}, "interior": fog} if shape == "box" else
            {"type": "sphere", "radius": 1.0, "bsdf": {"type": "null"}, "interior": fog})
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "surfaces": surfaces},
        "sensor": {"type": "perspective", "fov": 55.0,
                   "to_world": T4().look_at(origin=[0.9, 1.6, 4.4], target=[0, -0.5, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 64, "height": 64}},
        "floor": {"type": "rectangle", "to_world": T4().translate([0, -1.2, 0]).rotate([1, 0, 0], -90).scale(4),
                  "bsdf": {"type": "diffuse", "reflectance": 0.5}},
        "light": {"type": "point", "position": [0.5, 3.0, 0.5], "intensity": 5.0}, "fog": body})


def timed(s) -> float:
    t = time.perf_counter()
    img = mi.render(s, spp=4)
    dr.eval(img)
    dr.sync_thread()
    return time.perf_counter() - t


def no_walk(s) -> float:
    """The sphere's render with the camera ray's walk to the floor (``medium_at``) left out, its start -1 (the
    floor here is outside the medium: the same image), for that walk's share."""
    import rcq.renderer as renderer

    walk = renderer.medium_at
    renderer.medium_at = lambda scene, table, o, d, t_stop, active, start, refiners=None: mi.Int32(-1)
    try:
        return timed(s)
    finally:
        renderer.medium_at = walk


def main() -> None:
    global REPS
    import argparse

    from common import add_variant

    ap = argparse.ArgumentParser()
    add_variant(ap)
    ap.add_argument("--reps", type=int, default=REPS)
    args = ap.parse_args()
    REPS = args.reps
    scenes = {"box": scene("box"), "sphere": scene("sphere"), "box_no_floor": scene("box", "none"),
              "sphere_no_floor": scene("sphere", "none"), "sphere_no_walk": scene("sphere")}
    run = {k: (no_walk if k == "sphere_no_walk" else timed) for k in scenes}
    for k, s in scenes.items():  # compile
        run[k](s)
        run[k](s)
    times = {k: [] for k in scenes}
    for _ in range(REPS):
        for k, s in scenes.items():
            times[k].append(run[k](s))
    med = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
    ratios = sorted(a / b for a, b in zip(times["sphere"], times["box"], strict=True))
    print({k: round(v, 4) for k, v in med.items()})
    print("sphere / box (alternated pairs):", [round(r, 3) for r in ratios], "median", round(ratios[REPS // 2], 3))
    r2 = sorted(a / b for a, b in zip(times["sphere"], times["sphere_no_floor"], strict=True))
    print("sphere lit / sphere surfaces=none:", [round(r, 3) for r in r2], "median", round(r2[REPS // 2], 3))
    floor_box = sorted(a - b for a, b in zip(times["box"], times["box_no_floor"], strict=True))[REPS // 2]
    floor_sphere = sorted(a - b for a, b in zip(times["sphere"], times["sphere_no_floor"], strict=True))[REPS // 2]
    print("the floor's own time (lit - none), box %.4f s, sphere %.4f s, ratio %.3g"
          % (floor_box, floor_sphere, floor_sphere / floor_box))
    r3 = sorted(a / b for a, b in zip(times["sphere"], times["sphere_no_walk"], strict=True))
    print("sphere lit / without the walk to the floor:", [round(r, 3) for r in r3], "median", round(r3[REPS // 2], 3))
    with open("/proc/loadavg") as f:
        print("load", f.read().strip())


if __name__ == "__main__":
    main()
