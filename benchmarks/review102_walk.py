"""What following volpath's rule at every medium-transition surface costs the one-medium walks (review102).

The walk of the camera rays through a medium's shape (``rcq.march.extent._walk``) and the shadow rays' walk
(``rcq.march.scatter.shape_shadow_transmittance``) took the medium's own shape alone before review102; they
now take the interior or exterior of every medium-transition surface (``next_medium`` over the scene's
transition table: one row in these scenes). The old walks, copied here, are put back by monkeypatching and
alternated with the new ones in one process, ``--repeats`` times after a warm-up of each, on the scenes of
``grad_cost_shaped.py`` (``sphere``: its rotated grid in a sphere; ``cube``: in a stretched, rotated cube
mesh), absorption alone at ``--res`` squared and with a sun (single scattering, shadow rays walked) at half
that, 1 spp.
Medians of the wall-clock time of a render (``dr.eval`` of the image) and the new over the old.

    python benchmarks/review102_walk.py [--res 128] [--repeats 7] [--variant llvm_ad_rgb]
"""

from __future__ import annotations

import argparse
import statistics
import time

import drjit as dr
import mitsuba as mi
from common import add_variant, machine
from grad_cost_shaped import scene_dict


def _old_walks():
    return _walk_old, _shadow_old


@dr.syntax
def _walk_old(scene, table, o, d, maxt, active, inside0, k_max: int):
    shape_ptr = table[0][0]  # (these scenes' only transition shape)
    width = dr.width(o)
    t_in = [dr.full(mi.Float, dr.inf, width) for _ in range(k_max)]
    t_out = [dr.full(mi.Float, -dr.inf, width) for _ in range(k_max)]
    count = mi.UInt32(0)
    inside = mi.Bool(inside0)
    start = mi.Float(0.0)
    ray = mi.Ray3f(o, d)
    t_acc = mi.Float(0.0)
    clip = mi.Float(maxt)
    live = mi.Bool(active)
    while dr.hint(live, label="rcq_medium_walk"):
        si = scene.ray_intersect(ray, live)
        t_hit = dr.select(si.is_valid(), t_acc + si.t, dr.inf)
        ours = si.is_valid() & (si.shape == shape_ptr)
        entering = ours & (dr.dot(si.n, ray.d) < 0.0)
        leaving = ours & ~entering
        ends = inside & (leaving | (t_hit >= clip) | ~si.is_valid())
        t_end = dr.minimum(t_hit, clip)
        for k in range(k_max):
            here = ends & (count == k)
            t_in[k] = dr.select(here, start, t_in[k])
            t_out[k] = dr.select(here, t_end, t_out[k])
        count = dr.select(ends, count + 1, count)
        start = dr.select(entering & ~inside, t_hit, start)
        inside = dr.select(entering, True, dr.select(leaving, False, inside))
        live &= si.is_valid() & (t_hit < clip)
        clip = dr.select(live, dr.inf, clip)
        t_acc = dr.select(live, t_hit, t_acc)
        ray = dr.select(live, si.spawn_ray(ray.d), ray)
    return t_in, t_out, count

@dr.syntax
def _shadow_old(grid, exit, x, w, t_max, dt, M, weight=None):
    from rcq.march.extent import medium_box
    from rcq.march.scatter import _piece_depth

    a = M @ mi.Point3f(x)
    b = M @ mi.Vector3f(w)
    ray = mi.Ray3f(mi.Point3f(x), mi.Vector3f(w))
    box_in, box_out = medium_box(exit.medium, [exit.shape], ray)
    lo = dr.maximum(box_in, 0.0)
    hi = dr.minimum(box_out, t_max)
    shape_ptr = mi.ShapePtr(exit.shape)
    scene = exit.scene
    sigma_scale = dr.opaque(mi.Float, grid.scale) if grid.scale_ad is None else grid.scale_ad
    lookup = grid.lookup
    tau = mi.Float(0.0)
    t_acc = mi.Float(0.0)
    start = mi.Float(0.0)
    inside = mi.Bool(True)
    live = hi > lo
    while dr.hint(live, label="rcq_shadow_walk"):
        si = scene.ray_intersect(ray, live)
        valid = si.is_valid()
        t_hit = dr.select(valid, t_acc + si.t, dr.inf)
        ours = valid & (si.shape == shape_ptr)
        entering = ours & (dr.dot(si.n, ray.d) < 0.0)
        leaving = ours & ~entering
        ends = live & inside & (leaving | (t_hit >= hi) | ~valid)
        p0 = dr.maximum(start, lo)
        p1 = dr.minimum(t_hit, hi)
        piece = ends & (p1 > p0)
        tau += _piece_depth(lookup, a, b, p0, p1, dt, sigma_scale, piece, weight)
        start = dr.select(entering & ~inside, t_hit, start)
        inside = dr.select(entering, True, dr.select(leaving, False, inside))
        live &= valid & (t_hit < hi)
        t_acc = dr.select(live, t_hit, t_acc)
        ray = dr.select(live, si.spawn_ray(ray.d), ray)
    return dr.exp(-tau)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=7)
    add_variant(ap)
    args = ap.parse_args()
    import rcq

    rcq.set_variant(args.variant)
    import rcq.march.extent as extent
    import rcq.march.scatter as scatter

    new = {"walk": extent._walk, "shadow": scatter.shape_shadow_transmittance}
    walk, shadow = _old_walks()
    old = {"walk": walk, "shadow": shadow}

    def use(fns):
        extent._walk = fns["walk"]
        scatter.shape_shadow_transmittance = fns["shadow"]

    print(f"{machine()}; {args.variant}; {args.res}^2, 1 spp, {args.repeats} alternated repeats")
    for shape in ("sphere", "cube"):
        for sun in (False, True):
            d = scene_dict(shape, args.res // 2 if sun else args.res)  # (single scattering: 40x slower)
            if sun:
                d["sun"] = {"type": "directional", "direction": [0.3, -1, -0.2], "irradiance": 3.0}
                d[next(k for k, v in d.items() if isinstance(v, dict) and "interior" in v)]["interior"]["albedo"] = 0.7
            scene = mi.load_dict(d)
            times = {"old": [], "new": []}

            def run(which, scene=scene):
                use(old if which == "old" else new)
                t0 = time.perf_counter()
                dr.eval(mi.render(scene, spp=1, seed=0))
                return time.perf_counter() - t0

            imgs = {}
            for which in ("old", "new"):  # warm-up (compilation), and the two images compared
                run(which)
                use(old if which == "old" else new)
                imgs[which] = mi.render(scene, spp=1, seed=0).numpy()
            for r in range(args.repeats):
                for which in (("old", "new") if r % 2 == 0 else ("new", "old")):
                    times[which].append(run(which))
            use(new)
            mo, mn = statistics.median(times["old"]), statistics.median(times["new"])
            same = "identical" if (imgs["old"] == imgs["new"]).all() else \
                f"max |diff| {abs(imgs['old'] - imgs['new']).max():.2e}"
            print(f"{shape:6s} {'sun' if sun else 'absorption':10s} old {mo * 1e3:8.1f} ms  new {mn * 1e3:8.1f} ms  "
                  f"new/old {mn / mo:.3f}  (images {same})")


if __name__ == "__main__":
    main()
