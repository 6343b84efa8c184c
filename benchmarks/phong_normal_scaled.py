"""Cost of the Phong normal taken through g / max|g_i| (review6): the demo scene with shading=phong,
256^2, 1 spp, the old normal (g * rsqrt(|g|^2)) and the new alternated in one process.

    cd benchmarks && ../.venv/bin/python phong_normal_scaled.py --reps 12 --json results-phong-normal-scaled.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from common import add_variant, variant_from_argv

import rcq

rcq.set_variant(variant_from_argv(strip=False))
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import rcq.optics.shade as shade  # noqa: E402
import rcq.scenes  # noqa: E402


def old_factors(g, V, x, lights, phong):
    """rcq.optics.shade.blinn_phong_factors before review6 (|g|^2 unscaled)."""
    g2 = dr.squared_norm(g)
    has_n = g2 > 0.0
    n = g * dr.select(has_n, dr.rsqrt(dr.select(has_n, g2, 1.0)), 0.0)
    n = dr.select(dr.dot(n, V) < 0.0, -n, n)
    diffuse = dr.zeros(mi.Color3f, dr.width(g2))
    spec = dr.zeros(mi.Color3f, dr.width(g2))
    for light in lights:
        L, E = light.at(x)
        diffuse += dr.maximum(dr.dot(n, L), 0.0) * E
        if shade._specular_on(phong):
            H = dr.normalize(L + V)
            spec += dr.power(dr.maximum(dr.dot(n, H), 0.0), phong.shininess) * E
    return phong.ambient + phong.diffuse * diffuse, (phong.specular * spec if shade._specular_on(phong) else None)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=12)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--json")
    add_variant(ap)  # read at import by variant_from_argv; listed here for --help
    a = ap.parse_args()
    new_factors = shade.blinn_phong_factors
    scene = mi.load_file(rcq.scenes.path("demo.xml"), res=str(a.res), spp="1")
    scene.integrator().set_options(shading="phong")
    times = {"old": [], "new": []}
    for rep in range(a.reps):
        for name, fn in (("old", old_factors), ("new", new_factors)):
            shade.blinn_phong_factors = fn
            dr.eval(mi.render(scene, spp=1, seed=rep))  # each kernel traced and compiled once
            dr.sync_thread()
            t = time.perf_counter()
            dr.eval(mi.render(scene, spp=1, seed=rep + 100))
            dr.sync_thread()
            times[name].append(time.perf_counter() - t)
    shade.blinn_phong_factors = new_factors
    ratio = float(np.median(np.array(times["new"]) / np.array(times["old"])))
    out = {"scene": "demo.xml", "res": a.res, "shading": "phong", "reps": a.reps, "seconds": times,
           "median_new_over_old": ratio}
    print(f"new / old median {ratio:.3f} (old {np.median(times['old']):.4f} s, new {np.median(times['new']):.4f} s)")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
