"""Phong coefficients and the pre-integration table's range as opaque kernel inputs (review7), against literals.

Before, ``blinn_phong_factors`` baked the Phong coefficients into the kernels and the pre-integration table's
build and lookup baked the data's range and f: a new value (``params.update()``, a fit's step) compiled new
kernels. Now they are opaque (an integral shininess stays a literal: Dr.Jit's power is a chain of multiplies
then). This measures, in one process, a render with the old literal versions (copied here) and with the
current code, alternated ``--repeats`` times (medians and their ratio), and the distinct kernels three new
values launch (literal: one set per value; opaque: one set).

    python benchmarks/opaque_inputs.py [--res 128] [--n 64] [--repeats 5] [--json results-opaque-inputs.json]
"""

from __future__ import annotations

import argparse
import time

from common import save_rows, volume_scene


def _literal_phong(g, V, x, lights, phong):
    import drjit as dr
    import mitsuba as mi

    from rcq.optics.shade import _specular_on

    g2 = dr.squared_norm(g)
    has_n = g2 > 0.0
    n = g * dr.select(has_n, dr.rsqrt(dr.select(has_n, g2, 1.0)), 0.0)
    n = dr.select(dr.dot(n, V) < 0.0, -n, n)
    diffuse = dr.zeros(mi.Color3f, dr.width(g2))
    spec = dr.zeros(mi.Color3f, dr.width(g2))
    for light in lights:
        L, E = light.at(x)
        diffuse += dr.maximum(dr.dot(n, L), 0.0) * E
        if _specular_on(phong):
            spec += dr.power(dr.maximum(dr.dot(n, dr.normalize(L + V)), 0.0), phong.shininess) * E
    return phong.ambient + phong.diffuse * diffuse, (phong.specular * spec if _specular_on(phong) else None)


def _literal_lookup(self, s_f, s_b):
    import drjit as dr
    import mitsuba as mi

    span = max(self.hi - self.lo, 1e-30)
    scale, off = (self.n - 1) / span / self.n, 0.5 / self.n
    r, g, b, alpha = self.texture.eval(mi.Point2f(dr.fma(s_b - self.lo, scale, off), dr.fma(s_f - self.lo, scale, off)))
    inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
    return mi.Color3f(r * inv, g * inv, b * inv), alpha


def _kernels(fn) -> set:
    import drjit as dr

    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        return {h["hash"] for h in dr.kernel_history((dr.KernelType.JIT,))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    from common import sphere_density

    import rcq
    import rcq.optics.shade as shade
    import rcq.volume.preintegrate as pre

    rcq.set_variant()  # $RCQ_VARIANT or llvm_ad_rgb
    pts = "0 0 0 0 0; 0.2 0.9 0.4 0.1 0.05; 0.5 0.8 0.7 0.6 0.3; 1 1 1 1 0.8"
    cases = {"post phong": {"shading": "phong"}, "pre phong": {"shading": "phong", "order": "pre"},
             "preintegrated": {"order": "preintegrated"}}
    data = sphere_density(args.n)
    rows = []
    for name, extra in cases.items():
        scene = mi.load_dict(volume_scene(data, res=args.res, integrator={"type": "raycast", "tf": "linear",
                                                                          "tf_points": pts, **extra}))
        now = (shade.blinn_phong_factors, pre.PreintegrationTable.lookup)
        versions = {"literal": (_literal_phong, _literal_lookup), "now": now}
        times = {k: [] for k in versions}
        for _rep in range(args.repeats):
            for k, (phong, lookup) in versions.items():
                # the march is traced afresh per render (its kernel found by its hash); the classified grid
                # and the table are cached, the same values either way (pre: its march does not shade)
                shade.blinn_phong_factors, pre.PreintegrationTable.lookup = phong, lookup
                with dr.suspend_grad():
                    dr.eval(mi.render(scene, seed=0))
                    dr.sync_thread()
                    t0 = time.perf_counter()
                    dr.eval(mi.render(scene, seed=1))
                    dr.sync_thread()
                    times[k].append(time.perf_counter() - t0)
        shade.blinn_phong_factors, pre.PreintegrationTable.lookup = now
        key = "integrator.samples_per_voxel" if name == "preintegrated" else "integrator.diffuse"
        per_render, union = [], set()
        for value in (2.3, 2.7, 3.1) if name == "preintegrated" else (0.5, 0.6, 0.8):
            params = mi.traverse(scene)
            params[key] = mi.Float(value)
            params.update()
            with dr.suspend_grad():
                k = _kernels(lambda s=scene: mi.render(s, seed=0))
            per_render.append(len(k))
            union |= k
        med = {k: float(np.median(v)) for k, v in times.items()}
        rows.append({"case": name, "ms": {k: [round(1e3 * t, 2) for t in v] for k, v in times.items()},
                     "ratio_now_over_literal": med["now"] / med["literal"], "changed": key,
                     "kernels_per_render": per_render, "distinct_kernels_three_values": len(union)})
        print(f"{name}: literal {1e3 * med['literal']:.1f} ms, now {1e3 * med['now']:.1f} ms, ratio "
              f"{med['now'] / med['literal']:.3f}; three values of {key}: kernels per render {per_render}, "
              f"{len(union)} distinct")
    save_rows(args.json, args, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
