"""The pre-classified voxels' central differences (``order='pre'`` with Phong or a gradient TF): review178's exact
differences of the voxels (``rcq.volume.classify._centre_differences``) against the trilinear lookups at the
float32 centres plus and minus a voxel (``rcq.volume.gradient.gradient``, the code before), alternated in one
process on a smooth ``--res``^3 grid, padded as the renderer classifies it (the points and voxels that
``voxel_values`` reads either way made first); medians of ``--repeats``.

    cd benchmarks && ../.venv/bin/python voxel_normals.py [--res 96] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import add_variant, git_rev, machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--repeats", type=int, default=5)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import numpy as np

    from rcq.volume.classify import _centre_differences, _matrix3, _voxel_points
    from rcq.volume.gradient import gradient, world_gradient
    from rcq.volume.grid import Grid
    from rcq.volume.lookup import PAD

    n = args.res
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    data = np.clip(1.0 - np.sqrt(x ** 2 + y ** 2 + z ** 2), 0, None).astype(np.float32)
    grid = Grid(data, np.eye(4))
    grid.store("float32")
    A = _matrix3(grid)

    # what voxel_values reads either way (the points for the world positions, the voxels for the values)
    u, _ = _voxel_points(grid, PAD)
    v = grid.lookup.voxels(PAD)
    dr.eval(u, v)

    def before():
        return gradient(grid.lookup, u, grid.resolution, A)

    def after():
        return world_gradient(_centre_differences(v, grid.resolution, PAD), A)

    times = {"before": [], "after": []}
    for rep in range(args.repeats + 1):
        pair = (("before", before), ("after", after))
        for name, fn in pair if rep % 2 == 0 else pair[::-1]:
            t0 = time.perf_counter()
            g = fn()
            dr.eval(g)
            dr.sync_thread()
            if rep:
                times[name].append(time.perf_counter() - t0)
    m = {k: statistics.median(v) for k, v in times.items()}
    gb, ga = before(), after()
    diff = max(float(np.abs(np.array(ga[i]) - np.array(gb[i])).max()) for i in range(3))
    print(f"{machine()}, {args.variant}, at {git_rev()}: {n}^3 padded by {PAD}: lookups (before) {m['before']:.3f} s, "
          f"exact differences (after) {m['after']:.3f} s, after/before {m['after'] / m['before']:.3f} (runs "
          f"{[round(t, 3) for t in times['before']]} / {[round(t, 3) for t in times['after']]}); largest difference "
          f"{diff:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
