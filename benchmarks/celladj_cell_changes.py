"""How often a camera ray changes trilinear cells between consecutive samples at the scene's f (geometry
only: every segment of the box, no skipping, no termination), for the profile's scenes (issue 17, celladj).

    python benchmarks/celladj_cell_changes.py [absorb|mni ...]
"""
import sys

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import mitsuba as mi  # noqa: E402

import rcq.scenes  # noqa: E402
from rcq.io.scene import load_scene  # noqa: E402


def changes(name: str, n: int = 64) -> tuple[float, float]:
    scene = load_scene(rcq.scenes.path(f"{name}.xml"), res=str(n))
    R = scene.integrator().renderer
    grid = R.grid(scene)
    f = R.options.samples_per_voxel
    sensor = scene.sensors()[0]
    u = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) / n
    ray, _ = sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(u[:, 0], u[:, 1]), mi.Point2f(0.5, 0.5))
    o = np.broadcast_to(np.array(ray.o, np.float64).reshape(3, -1).T, (n * n, 3))
    d = np.broadcast_to(np.array(ray.d, np.float64).reshape(3, -1).T, (n * n, 3))
    M = grid.to_local  # world -> unit cube
    a = o @ M[:3, :3].T + M[:3, 3]
    b = d @ M[:3, :3].T
    res = np.array(grid.resolution, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lo = np.nanmax(np.minimum(-a / b, (1 - a) / b), axis=1)
        t_hi = np.nanmin(np.maximum(-a / b, (1 - a) / b), axis=1)
    dt = grid.voxel_length / f
    flips = samples = corners = 0
    for i in np.nonzero(t_hi > np.maximum(t_lo, 0))[0]:
        t = np.arange(max(t_lo[i], 0) + dt / 2, t_hi[i], dt)
        cell = np.floor((a[i] + np.outer(t, b[i])) * res - 0.5)
        samples += len(t)
        step = np.diff(cell, axis=0)
        moved = np.count_nonzero(step != 0, axis=1)
        flips += int(np.count_nonzero(moved))
        # corners a flush writes if the corners shared with the next cell were carried over: 8 - 2^(3 - axes)
        # for a step of one cell along `axes` axes, all 8 for a longer jump
        near = np.all(np.abs(step) <= 1, axis=1)
        corners += int(np.sum(np.where(moved == 0, 0, np.where(near, 8 - 2 ** (3 - moved), 8))))
    return flips / max(samples, 1), f, corners / max(samples, 1)


if __name__ == "__main__":
    for name in sys.argv[1:] or ["absorb", "mni"]:
        rate, f, corners = changes(name)
        print(f"{name}: f = {f:g}, {rate:.3f} cell changes per sample: {8 * rate:.2f} corner scatters per "
              f"sample, {corners:.2f} if the corners shared with the next cell were carried over")
